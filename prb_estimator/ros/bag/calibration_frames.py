"""
Frames of a calibration run read from a bag, as fused-problem Measurements.

At each settled step (`experiment/frame`, by the messages' stamps; else at each
tracked shape) the latest field, gradient, constraints and tracked shape, and the force sensors'
mean over their last samples, as fused-problem
:class:`~prb_estimator.core.estimation.fused.Measurements` in prb_base. What the estimator would
see, nothing of the simulated truth (`sim/*`).
"""
from __future__ import annotations

import numpy as np

from msg_adapters import geometry as geo, magnetic as mag
from prb_estimator.core.bagfile.errors import BagError
from prb_estimator.ros.bag.extract import BagIndex, BagTopics
from prb_estimator.core.bagfile.topics import (FLOAT64_ARRAY, HEADER, MAGNETIC_FIELD, PATH,
                                               POSE_ARRAY)
from prb_estimator.core.evaluation.report import ReportOptions
from prb_estimator.core.evaluation.sampling import (by_stamp, latest_usable, sample_mean, usable,
                                                    value)
from prb_estimator.core.estimation.fused import ContactMeasurement, Measurements
from prb_estimator.core.estimation.frames import BasePose
from prb_estimator.core.screw import rotation_to_quaternion


def calibration_frames(bag_path, n_contacts: int, base: BasePose, constraint_sigma: float,
                       shape_sigma: float,
                       sensor_sigma: float | None, namespace: str | None = None,
                       sensor_window: int = 5, max_age: float = 1.0, sensor_sign: float = -1.0,
                       registration: tuple = (0.0, 0.0), shape_point_spacing: float = 0.0,
                       frame_topic: str = 'experiment/frame',
                       index: BagIndex | None = None) -> tuple[list, list]:
    """
    Return (frames, notes) of the calibration run in `bag_path`.

    Frames without a fresh field, gradient-free steps aside (gradient zero until one arrives, as in
    the node), or without a tracked shape, are left out and counted in the notes. `sensor_sigma`
    None: the force sensors are not used. `registration`: prior sigmas (m, rad) of the tracked
    shape's unknown rigid offset and rotation (0: none); `shape_point_spacing`: the arc length
    over which the tracked points' errors are independent (Measurements). `frame_topic`: the step
    marks (the demo's calibration run marks `calibration/frame`). `index`: the bag's BagIndex
    (default: read here); only the messages at the marks are decoded.
    """
    opts = ReportOptions(namespace=namespace, sensor_sign=sensor_sign, sensor_window=sensor_window,
                         max_age=max_age,
                         base_pose=tuple(np.concatenate([base.position, _quat(base.rotation)])))
    idx = index if index is not None else BagIndex(bag_path, topics=())
    ex = BagTopics(idx, opts)
    wanted = (('field', MAGNETIC_FIELD), ('field_gradient', FLOAT64_ARRAY),
              ('constraints', POSE_ARRAY), ('tracker/shape', PATH), (frame_topic, HEADER))
    names = {k: ex.topic(k, ty) for k, ty in wanted}
    for need in ('field', 'tracker/shape'):
        if names[need] is None:
            raise BagError(f'{bag_path}: a calibration needs {need} (topics: '
                           f'{", ".join(sorted(idx.topics))})')
    if n_contacts and names['constraints'] is None:
        raise BagError(f'{bag_path}: {n_contacts} contact(s) but no constraints in the bag')
    sen_t = ex.indexed('fixture_{i}/wrench') if sensor_sigma is not None else {}
    idx.prefetch([t for t in names.values() if t] + list(sen_t.values()))
    shapes = ex.shapes(names['tracker/shape'])
    notes = []
    if names[frame_topic] and len(idx.log(names[frame_topic])):
        # at each mark by the messages' own stamps: a recorder may log a mark late, after the
        # next step's field (a message without a header is taken at its log time)
        t, at = idx.headers(names[frame_topic])[0], by_stamp
    else:
        t, at = usable(shapes).log, (lambda s: s)
        notes.append(f'no {frame_topic}: one frame per tracked shape')
    age = int(max_age * 1e9)
    shapes = at(shapes)
    fields = at(ex.messages(names['field']))
    grads = at(ex.messages(names['field_gradient'])) if names['field_gradient'] else None
    cons = at(ex.messages(names['constraints'])) if names['constraints'] else None
    sensors = {i: at(ex.vectors(tp, 'force', sensor_sign, np.eye(3)))
               for i, tp in sen_t.items()}
    if sensor_sigma is not None and sorted(sensors) != list(range(1, n_contacts + 1)):
        raise BagError(f'{bag_path}: force sensors fixture_<i>/wrench for {sorted(sensors)}, the '
                       f'model has {n_contacts} contact(s) (or calibrate without sensors)')
    fi, gi = latest_usable(fields, t, age), latest_usable(grads, t, None)
    si, ci = latest_usable(shapes, t, age), latest_usable(cons, t, None)
    F = {i: sample_mean(s, t, sensor_window, age) for i, s in sensors.items()}
    frames, skipped = [], 0
    for k in range(len(t)):
        if fi[k] < 0 or si[k] < 0 or (n_contacts and ci[k] < 0):
            skipped += 1
            continue
        fmsg = value(fields, fi[k])
        frame = fmsg.header.frame_id or 'world'
        B = base.vector_to_base(mag.field_to_np(fmsg), frame)
        G = base.gradient_to_base(mag.gradient_to_np(value(grads, gi[k])),
                                  frame) if gi[k] >= 0 else np.zeros((3, 3))
        contacts = []
        if n_contacts:
            pa = value(cons, ci[k])
            P, R = geo.pose_array_to_np(pa)
            cframe = pa.header.frame_id or 'prb_base'
            if len(P) != n_contacts:
                skipped += 1
                continue
            for j in range(n_contacts):
                f = F[j + 1][k] if sensor_sigma is not None else None
                if f is not None and not np.all(np.isfinite(f)):
                    f = None
                contacts.append(ContactMeasurement(base.point_to_base(P[j], cframe),
                                                   constraint_sigma,
                                                   base.rotation_to_base(R[j], cframe)[:,
                                                                                       1:3].copy(),
                                                   f, sensor_sigma or 0.0))
        frames.append(Measurements(B, G, contacts, value(shapes, si[k]), shape_sigma,
                                   shape_point_spacing=shape_point_spacing,
                                   shape_offset_sigma=registration[0],
                                   shape_rotation_sigma=registration[1]))
    notes = idx.problems_of(ex.used) + ex.notes + notes
    if skipped:
        notes.append(f'{skipped} of {len(t)} step(s) left out: no fresh field, tracked shape or '
                     'constraints')
    if not frames:
        raise BagError(f'{bag_path}: no usable calibration frame ({"; ".join(notes)})')
    return frames, notes


def _quat(R) -> np.ndarray:
    return np.asarray(rotation_to_quaternion(np.asarray(R)), dtype=float)
