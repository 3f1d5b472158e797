"""estimator_node's messages ↔ the estimator session (prb_estimator.session), shared by the node
and the offline replay (prb_estimator.bag.replay): both feed every input message through
:data:`FEED` and publish exactly the messages of :func:`estimate_messages`, so a replayed bag
holds what the live node would publish.

An input without a frame_id is taken as `world` for the field (and its gradient) and as
`prb_base` for constraints and the tracked shape (interfaces.md)."""
from __future__ import annotations

import numpy as np

from msg_adapters import geometry as geo, magnetic as mag, markers, time as tm
from prb_estimator.frames import BASE_FRAME, WORLD_FRAME
from prb_estimator.session import EstimatorSession, Rejection, SessionEstimate

MARKERS_TOPIC = 'prb/markers'


def contact_topic(i: int) -> str:
    """Topic of contact i (1-based, base to tip)."""
    return f'prb/contact_{i}/wrench'


def covariance_topic(i: int) -> str:
    """Force covariance of contact i (fused mode): 9 values, row-major, N², prb_base."""
    return f'prb/contact_{i}/force_covariance'


def feed_field(session: EstimatorSession, msg, received: float) -> SessionEstimate | Rejection:
    """sensor_msgs/MagneticField → one estimate or the rejection saying why there is none."""
    return session.on_field(mag.field_to_np(msg), msg.header.frame_id or WORLD_FRAME,
                            tm.stamp_to_ns(msg.header.stamp), received)


def feed_gradient(session: EstimatorSession, msg, received: float) -> Rejection | None:
    """std_msgs/Float64MultiArray (nine values after data_offset, no header: the field's frame)."""
    return session.on_gradient(mag.array_to_np(msg), None, received)


def feed_constraints(session: EstimatorSession, msg, received: float) -> Rejection | None:
    """geometry_msgs/PoseArray, one pose per fixture."""
    stamp = tm.stamp_to_ns(msg.header.stamp)
    try:
        P, R = geo.pose_array_to_np(msg)
    except ValueError as exc:                   # a zero quaternion
        return session.reject_input('constraints', str(exc), stamp)
    return session.on_constraints(P, R, msg.header.frame_id or BASE_FRAME, stamp, received)


def feed_tracked_shape(session: EstimatorSession, msg, received: float) -> Rejection | None:
    """nav_msgs/Path of the tracker (positions only)."""
    stamp = tm.stamp_to_ns(msg.header.stamp)
    try:
        P, _ = geo.path_to_np(msg)
    except ValueError as exc:
        return session.reject_input('tracker/shape', str(exc), stamp)
    return session.on_tracked_shape(P, msg.header.frame_id or BASE_FRAME, stamp, received)


FEED = {'field': feed_field, 'field_gradient': feed_gradient, 'constraints': feed_constraints,
        'tracker/shape': feed_tracked_shape}


def estimate_messages(result: SessionEstimate, force_scale: float, markers_too: bool = True,
                      reuse_path=None) -> list:
    """[(relative topic, message)] of one converged estimate, in publishing order: the contact
    wrenches (force the fixture exerts on the manipulator, prb_base), tip wrench, tip pose,
    shape and (if asked) the markers. All carry the field's stamp. `reuse_path`: a Path message
    to refill (see msg_adapters.geometry.np_to_path)."""
    f, est = BASE_FRAME, result.estimate
    stamp = tm.ns_to_stamp(result.stamp_ns)
    n_fix = len(est.contact_forces)
    zero = np.zeros(3)
    out = [(contact_topic(k + 1), geo.wrench_stamped(est.contact_forces[k], zero, stamp, f)) for k in range(n_fix)]
    cov = getattr(est, 'force_covariance', None)            # fused estimates only
    if cov is not None:         # Float64MultiArray has no header: published right after its wrench
        out += [(covariance_topic(k + 1), mag.np_to_matrix3(cov[k], 'F_i', 'F_j')) for k in range(n_fix)]
    out.append(('prb/tip_wrench', geo.wrench_stamped(est.tip_force, est.tip_moment, stamp, f)))
    out.append(('prb/tip_pose', geo.pose_stamped(est.tip_position, est.tip_rotation, stamp, f)))
    out.append(('prb/shape', geo.np_to_path(est.shape_points, est.shape_frames, stamp, f, reuse=reuse_path)))
    if markers_too:
        out.append((MARKERS_TOPIC, markers.shape_markers(
            stamp, f, shape=est.shape_points, joints=est.joint_positions,
            forces=list(zip(result.contact_points, est.contact_forces[:n_fix])), force_scale=force_scale,
            force_covariances=None if cov is None else cov[:n_fix])))
    return out
