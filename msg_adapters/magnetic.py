"""
sensor_msgs/MagneticField and the nine-value field-gradient Float64MultiArray ↔ numpy.

Gradient layout (docs/interfaces.md): row-major G[i][j] = ∂B_i/∂x_j, T/m.
"""
from __future__ import annotations

import numpy as np
from sensor_msgs.msg import MagneticField
from std_msgs.msg import Float64MultiArray, MultiArrayDimension

from msg_adapters.geometry import header, np_to_vector3, vector3_to_np


def field_to_np(msg: MagneticField) -> np.ndarray:
    return vector3_to_np(msg.magnetic_field)


def np_to_field(B, stamp, frame_id: str, covariance=None) -> MagneticField:
    msg = MagneticField(header=header(stamp, frame_id), magnetic_field=np_to_vector3(B))
    if covariance is not None:
        msg.magnetic_field_covariance = [float(c) for c in np.asarray(covariance).ravel()]
    return msg


def gradient_to_np(msg: Float64MultiArray) -> np.ndarray:
    """
    Convert a Float64MultiArray (nine values after data_offset) to G (3, 3).

    Raises ValueError otherwise.
    """
    data = np.asarray(msg.data, dtype=float)[msg.layout.data_offset:]
    if data.size != 9:
        raise ValueError('field_gradient needs nine values (row-major dB_i/dx_j), got '
                         f'{data.size}')
    return data.reshape(3, 3).copy()


def np_to_gradient(G) -> Float64MultiArray:
    return np_to_matrix3(G, 'B_i', 'x_j')


def np_to_matrix3(M, row_label: str = 'row', col_label: str = 'col') -> Float64MultiArray:
    """Return a 3×3 matrix as a row-major Float64MultiArray (the gradient, a force covariance)."""
    M = np.asarray(M, dtype=float).reshape(3, 3)
    msg = Float64MultiArray()
    msg.layout.dim = [MultiArrayDimension(label=row_label, size=3, stride=9),
                      MultiArrayDimension(label=col_label, size=3, stride=3)]
    msg.data = [float(v) for v in M.ravel()]
    return msg


def array_to_np(msg: Float64MultiArray) -> np.ndarray:
    """Any Float64MultiArray (for example coil currents) → 1-D array."""
    return np.asarray(msg.data, dtype=float)[msg.layout.data_offset:].copy()


def np_to_array(values, label: str = '') -> Float64MultiArray:
    values = np.asarray(values, dtype=float).ravel()
    msg = Float64MultiArray()
    msg.layout.dim = [MultiArrayDimension(label=label, size=values.size, stride=values.size)]
    msg.data = [float(v) for v in values]
    return msg
