"""
estimator_node's record of what each estimate used (`prb/estimate_inputs`) ↔ numpy.

For every field it hands to its session, estimator_node publishes one std_msgs/Float64MultiArray
on `prb/estimate_inputs` right after that field's outputs: which field it was (its stamp, its
values and frame), the gradient in use, the stamps of the constraints and tracked shape in use,
how the estimate ended, and which parameters were in effect. The node estimates only the newest
field (one arriving during an estimate replaces the one waiting) and warm-starts each solve from
the previous one, so its estimates depend on which fields it took; `prb bag replay` follows this
record to estimate exactly those fields, in that order, with those inputs.

The array has one dimension labelled :data:`LABEL` (the layout's version) of :data:`SIZE` values,
in the order of :data:`FIELDS`; a stamp is two values (sec, nanosec: exact as doubles), -1 for
none. Each record is the bytes of a serialized template with its data refilled
(:class:`EstimateInputsWriter`): no message object is built at the field's rate.
"""
from __future__ import annotations

import struct
from dataclasses import dataclass

import numpy as np
from rclpy.serialization import serialize_message
from std_msgs.msg import Float64MultiArray, MultiArrayDimension

from prb_estimator.core.estimation.frames import BASE_FRAME, WORLD_FRAME

TOPIC = 'prb/estimate_inputs'
LABEL = 'prb_estimate_inputs_v1'
FIELDS = (
    'index',                    # fields taken by the node since it started, from 0
    'outcome',                  # OUTCOMES
    'field_sec', 'field_nanosec',
    'field_x', 'field_y', 'field_z',    # T, as received, in the field's frame
    'field_frame',              # FRAME_CODES (-1: another frame)
    'gradient_00', 'gradient_01', 'gradient_02', 'gradient_10', 'gradient_11', 'gradient_12',
    'gradient_20', 'gradient_21', 'gradient_22',    # T/m, the one in use, row-major
    'constraints_sec', 'constraints_nanosec',       # the constraints in use (-1: none)
    'tracked_shape_sec', 'tracked_shape_nanosec',   # the tracked shape used (-1: none)
    'reconfigurations',         # times the node's parameter changes rebuilt the model
    'parameters_crc32',         # CRC-32 of the node's ~/parameters text in effect
)
SIZE = len(FIELDS)

# how the estimate of the field ended
PUBLISHED, NOT_CONVERGED, GIVEN_UP, NOT_ESTIMATED = 0, 1, 2, 3
OUTCOMES = {PUBLISHED: 'published', NOT_CONVERGED: 'not converged',
            GIVEN_UP: 'given up after solver_time_budget',
            NOT_ESTIMATED: 'not estimated (rejected or waiting for an input)'}
FRAME_CODES = {WORLD_FRAME: 0, '': 0, BASE_FRAME: 1}
FRAMES = {0: WORLD_FRAME, 1: BASE_FRAME}
NO_STAMP = (-1.0, -1.0)


def _stamp(ns: int | None) -> tuple[float, float]:
    if ns is None:
        return NO_STAMP
    sec, nsec = divmod(int(ns), 1_000_000_000)
    return float(sec), float(nsec)


def _ns(sec: float, nsec: float) -> int | None:
    return None if sec < 0 else int(sec) * 1_000_000_000 + int(nsec)


@dataclass(frozen=True)
class EstimateInputs:
    """One record: what the node's estimate of one field used, and how it ended."""

    index: int
    outcome: int
    field_stamp_ns: int
    field: np.ndarray                   # (3,) T, in `frame`
    frame: str | None                   # None: a frame the session refuses
    gradient: np.ndarray                # (3, 3) T/m, in the field's frame
    constraints_stamp_ns: int | None
    tracked_shape_stamp_ns: int | None
    reconfigurations: int
    parameters_crc32: int

    @property
    def solved(self) -> bool:
        """Tell whether the node's solver ran for this field (published or not converged)."""
        return self.outcome in (PUBLISHED, NOT_CONVERGED)


class EstimateInputsWriter:
    """The serialized record, its data refilled per estimate (the node's side)."""

    def __init__(self):
        msg = Float64MultiArray()
        msg.layout.dim = [MultiArrayDimension(label=LABEL, size=SIZE, stride=SIZE)]
        msg.data = [0.0] * SIZE
        buf = bytes(serialize_message(msg))
        if buf[:2] != b'\x00\x01' or buf[-8 * SIZE:] != bytes(8 * SIZE):
            raise RuntimeError(f'unexpected Float64MultiArray layout {buf[:4].hex()} (expected '
                               'little-endian CDR ending in the data)')
        self._head = buf[:-8 * SIZE]
        self._pack = struct.Struct(f'<{SIZE}d').pack

    def cdr(self, index: int, outcome: int, field_stamp_ns: int, field, frame: str,
            gradient, constraints_stamp_ns: int | None, tracked_shape_stamp_ns: int | None,
            reconfigurations: int, parameters_crc32: int) -> bytes:
        """Return the bytes of one record (Publisher.publish takes them)."""
        return self._head + self._pack(
            index, outcome, *_stamp(field_stamp_ns), *field, FRAME_CODES.get(frame, -1),
            *np.asarray(gradient, dtype=float).ravel().tolist(), *_stamp(constraints_stamp_ns),
            *_stamp(tracked_shape_stamp_ns), reconfigurations, parameters_crc32)


def from_msg(msg) -> EstimateInputs | None:
    """Return the record of a Float64MultiArray, or None when it has another layout."""
    dims = msg.layout.dim
    if len(dims) != 1 or dims[0].label != LABEL or len(msg.data) != SIZE:
        return None
    d = np.asarray(msg.data, dtype=float)
    return EstimateInputs(
        index=int(d[0]), outcome=int(d[1]), field_stamp_ns=int(d[2]) * 1_000_000_000 + int(d[3]),
        field=d[4:7].copy(), frame=FRAMES.get(int(d[7])), gradient=d[8:17].reshape(3, 3).copy(),
        constraints_stamp_ns=_ns(d[17], d[18]), tracked_shape_stamp_ns=_ns(d[19], d[20]),
        reconfigurations=int(d[21]), parameters_crc32=int(d[22]))


def from_cdr(data: bytes) -> EstimateInputs | None:
    """Return the record of a serialized Float64MultiArray, or None (another layout, bad CDR)."""
    from rclpy.serialization import deserialize_message
    try:
        return from_msg(deserialize_message(bytes(data), Float64MultiArray))
    except Exception:       # noqa: BLE001 - rclpy raises several types for bad CDR
        return None
