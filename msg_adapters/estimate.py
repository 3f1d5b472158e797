"""
The estimator node's messages ↔ the estimator session, for the node and the replay.

estimator_node's messages ↔ the estimator session (prb_estimator.core.estimation.session), shared
by the node and the offline replay (prb_estimator.ros.bag.replay): both feed every input message
through :data:`FEED` and publish exactly the bytes of :class:`EstimateMessages` (the messages of
:func:`estimate_messages`, serialized from templates refilled in bulk), so a replayed bag holds
what the live node would publish.

An input without a frame_id is taken as `world` for the field (and its gradient) and as
`prb_base` for constraints and the tracked shape (docs/interfaces.md). Every feed takes
`now_ns`, the caller's clock on the stamps' time base (the node's clock, a bag's log time), for
the session's stamp window (None: not checked).
"""
from __future__ import annotations

import numpy as np

from nav_msgs.msg import Path
from rclpy.serialization import deserialize_message, serialize_message

from msg_adapters import geometry as geo, magnetic as mag, markers, serialized, time as tm
from prb_estimator.core import compiled
from prb_estimator.core.estimation.frames import BASE_FRAME, WORLD_FRAME
from prb_estimator.core.screw import quaternion_to_rotation, rotation_to_quaternion
from prb_estimator.core.estimation.rejections import Rejection
from prb_estimator.core.estimation.session import EstimatorSession, SessionEstimate

MARKERS_TOPIC = 'prb/markers'


def contact_topic(i: int) -> str:
    """Topic of contact i (1-based, base to tip)."""
    return f'prb/contact_{i}/wrench'


def covariance_topic(i: int) -> str:
    """Force covariance of contact i (fused mode): 9 values, row-major, N², prb_base."""
    return f'prb/contact_{i}/force_covariance'


def found_topic(i: int, what: str) -> str:
    """Topic `what` (wrench, point, arc_length, state, force_covariance) of found slot i."""
    return f'prb/found_{i}/{what}'


def found_contact_messages(slots, stamp_ns: int) -> list:
    """
    Return [(relative topic, message)] of the found contacts' slots (docs/interfaces.md).

    Per slot i: `prb/found_<i>/wrench` (force on the tube, N, prb_base; zero when empty),
    `point` (m, prb_base), `arc_length` (Vector3: x arc length m, y its sigma m, z the evidence
    Δχ² of its last detection, 0 while it coasts), `state` (Vector3: x track id, 0 = empty; y 1
    in the frame of its onset, else 0; z frames detected) and `force_covariance` (9 values, N²).
    """
    f, stamp, zero = BASE_FRAME, tm.ns_to_stamp(stamp_ns), np.zeros(3)
    out = []
    for s in slots:
        i = s.index
        out += [(found_topic(i, 'wrench'), geo.wrench_stamped(s.force, zero, stamp, f)),
                (found_topic(i, 'point'), geo.point_stamped(s.point, stamp, f)),
                (found_topic(i, 'arc_length'), geo.vector3_stamped(
                    (s.arc_length, s.arc_length_sigma, s.evidence), stamp, f)),
                (found_topic(i, 'state'), geo.vector3_stamped(
                    (float(s.track_id), float(s.new), float(s.frames)), stamp, f)),
                (found_topic(i, 'force_covariance'),
                 mag.np_to_matrix3(s.force_covariance, 'F_i', 'F_j'))]
    return out


def feed_field(session: EstimatorSession, msg, received: float,
               now_ns: int | None = None) -> SessionEstimate | Rejection:
    """sensor_msgs/MagneticField → one estimate or the rejection saying why there is none."""
    return session.on_field(mag.field_to_np(msg), msg.header.frame_id or WORLD_FRAME,
                            tm.stamp_to_ns(msg.header.stamp), received, now_ns)


def feed_field_cdr(session: EstimatorSession, raw: bytes, received: float,
                   now_ns: int | None = None) -> SessionEstimate | Rejection:
    """
    Feed a serialized MagneticField (a raw subscription's bytes), as :func:`feed_field`.

    The field is read in place (msg_adapters.serialized.magnetic_field_from_cdr), no message
    object built.
    """
    try:
        B, frame, stamp = serialized.magnetic_field_from_cdr(raw)
    except ValueError as exc:
        return session.reject_input('field', str(exc), None)
    return session.on_field(B, frame or WORLD_FRAME, stamp, received, now_ns)


def feed_gradient(session: EstimatorSession, msg, received: float,
                  now_ns: int | None = None) -> Rejection | None:
    """std_msgs/Float64MultiArray (nine values after data_offset, no header: the field's frame)."""
    return session.on_gradient(mag.array_to_np(msg), None, received)


def feed_constraints(session: EstimatorSession, msg, received: float,
                     now_ns: int | None = None) -> Rejection | None:
    """geometry_msgs/PoseArray, one pose per fixture (latched and static: no stamp window)."""
    stamp = tm.stamp_to_ns(msg.header.stamp)
    try:
        P, R = geo.pose_array_to_np(msg)
    except ValueError as exc:                   # a zero quaternion
        return session.reject_input('constraints', str(exc), stamp)
    return session.on_constraints(P, R, msg.header.frame_id or BASE_FRAME, stamp, received)


def feed_tracked_shape(session: EstimatorSession, msg, received: float,
                       now_ns: int | None = None) -> Rejection | None:
    """
    Feed a nav_msgs/Path of the tracker (positions only).

    Its pose count is checked before any pose is converted.
    """
    stamp = tm.stamp_to_ns(msg.header.stamp)
    rej = session.check_tracked_shape_size(len(msg.poses), stamp)
    if rej is not None:
        return rej
    try:
        P, _ = geo.path_to_np(msg)
    except ValueError as exc:
        return session.reject_input('tracker/shape', str(exc), stamp)
    return session.on_tracked_shape(P, msg.header.frame_id or BASE_FRAME, stamp, received,
                                    now_ns)


def feed_tracked_shape_cdr(session: EstimatorSession, raw: bytes, received: float,
                           now_ns: int | None = None) -> Rejection | None:
    """
    Feed a serialized nav_msgs/Path (a raw subscription's bytes), as :func:`feed_tracked_shape`.

    The pose count is read from the bytes first, so an oversized shape is refused before it is
    read; plain CDR is then read in place (serialized.path_from_cdr), anything else deserialized.
    """
    n = serialized.path_length_from_cdr(raw)
    if n is not None:
        rej = session.check_tracked_shape_size(n, serialized.header_stamp_from_cdr(raw))
        if rej is not None:
            return rej
    read = serialized.path_from_cdr(raw)
    if read is None:                    # not plain CDR: the middleware reads it
        try:
            msg = deserialize_message(bytes(raw), Path)
        except Exception as exc:        # rclpy raises its own error types for bad bytes
            return session.reject_input('tracker/shape', f'not a nav_msgs/Path: {exc}', None)
        return feed_tracked_shape(session, msg, received, now_ns)
    P, Q, frame, stamp = read
    try:
        quaternion_to_rotation(Q)       # the poses' orientations are checked as path_to_np does
    except ValueError as exc:
        return session.reject_input('tracker/shape', str(exc), stamp)
    return session.on_tracked_shape(P, frame or BASE_FRAME, stamp, received, now_ns)


FEED = {'field': feed_field, 'field_gradient': feed_gradient, 'constraints': feed_constraints,
        'tracker/shape': feed_tracked_shape}


def estimate_messages(result: SessionEstimate, force_scale: float, markers_too: bool = True,
                      reuse_path=None) -> list:
    """
    Return [(relative topic, message)] of one converged estimate, in publishing order.

    They are the contact wrenches (force the fixture exerts on the manipulator, prb_base), tip
    wrench, tip pose, shape, with a new tracked shape's found contacts (contact search) their
    slots' messages (:func:`found_contact_messages`) and markers, and (if asked) the markers.
    All carry the field's stamp.
    `reuse_path`: a Path message to refill (see msg_adapters.geometry.np_to_path).
    """
    f, est = BASE_FRAME, result.estimate
    stamp = tm.ns_to_stamp(result.stamp_ns)
    n_fix = len(est.contact_forces)
    zero = np.zeros(3)
    out = [(contact_topic(k + 1), geo.wrench_stamped(est.contact_forces[k], zero, stamp, f))
           for k in range(n_fix)]
    cov = getattr(est, 'force_covariance', None)            # fused estimates only
    if cov is not None:         # Float64MultiArray has no header: published right after its wrench
        out += [(covariance_topic(k + 1), mag.np_to_matrix3(cov[k], 'F_i', 'F_j'))
                for k in range(n_fix)]
    out.append(('prb/tip_wrench', geo.wrench_stamped(est.tip_force, est.tip_moment, stamp, f)))
    out.append(('prb/tip_pose', geo.pose_stamped(est.tip_position, est.tip_rotation, stamp, f)))
    out.append(('prb/shape',
                geo.np_to_path(est.shape_points, est.shape_frames, stamp, f, reuse=reuse_path)))
    if getattr(est, 'update', None) is not None:          # a new tracked shape's found contacts
        out += found_contact_messages(est.slots, result.stamp_ns)
        if markers_too:
            out.append((MARKERS_TOPIC, markers.found_contact_markers(stamp, f, est.slots,
                                                                     force_scale)))
    if markers_too:
        out.append((MARKERS_TOPIC, markers.shape_markers(
            stamp, f, shape=est.shape_points, joints=est.joint_positions,
            forces=list(zip(result.contact_points, est.contact_forces[:n_fix])),
            force_scale=force_scale, force_covariances=None if cov is None else cov[:n_fix])))
    return out


class EstimateMessages:
    """
    The messages of :func:`estimate_messages` as the bytes to publish.

    Publisher.publish and the bag writer take them, at a fraction of the cost: the full-rate
    messages (the wrenches, the fused covariances, the tip pose and the shape) are serialized
    templates side by side in one block (msg_adapters.serialized.CdrBlock), refilled together by
    a handful of indexed assignments, so no message object is built at the field's rate; the
    markers too (msg_adapters.markers.ShapeMarkersTemplate), and only when due: at most one per
    `marker_period_s` of field-stamp time (0: with every estimate), so live and replay throttle
    alike.

    The quaternions are the estimate's own when it carries them (`shape_quaternions`, as
    shape.ChainShape.poses gives them); else they come from its tip rotation and frames, by the
    compiled kernel (prb_estimator.core.kernels.shape.frame_quaternions) when the compiled kernels
    are active as this is built (prb_estimator.core.compiled), by rotation_to_quaternion if not.
    """

    def __init__(self, marker_period_s: float = 0.0):
        self.marker_period_ns = int(round(max(0.0, float(marker_period_s)) * 1e9))
        self._last_markers_ns = None
        self._wrench = serialized.wrench_stamped_template(BASE_FRAME)
        self._pose = serialized.pose_stamped_template(BASE_FRAME)
        self._covariance = serialized.matrix3_template('F_i', 'F_j')
        self._paths = {}            # shape points -> path template
        self._blocks = {}           # (contacts, fused, shape points) -> _EstimateBlock
        # (shape points, joints, forces, ellipsoids) -> ShapeMarkersTemplate
        self._markers = {}
        # the compiled kernel chosen now, imported at its first use (after the node's warm-up,
        # which loads it: building this never compiles)
        self._compiled = compiled.active()
        self._kernel = None

    @property
    def compiled(self) -> bool:
        """Whether the quaternions not carried by an estimate come from the compiled kernel."""
        return self._compiled

    def quaternions(self, tip_rotation, frames) -> np.ndarray:
        """Return the tip rotation's (3, 3) and the frames' (n, 3, 3) quaternions: (n + 1, 4)."""
        if self._compiled and self._kernel is None:
            from prb_estimator.core.kernels import shape as shape_kernels
            self._kernel = shape_kernels.frame_quaternions
        if self._kernel is not None:
            try:
                return self._kernel(tip_rotation, frames)
            except TypeError:               # not float64 arrays: the kernel takes no other type
                pass
        return rotation_to_quaternion(
            np.concatenate([np.asarray(tip_rotation, dtype=float)[None], frames]))

    def markers_due(self, stamp_ns: int) -> bool:
        """
        Tell whether the markers of an estimate stamped `stamp_ns` are to be published.

        A stamp older than the last markers' starts the period again.
        """
        last = self._last_markers_ns
        return last is None or not 0 <= stamp_ns - last < self.marker_period_ns

    def serialized(self, result: SessionEstimate, force_scale: float,
                   markers_too: bool = True) -> list:
        """
        Return [(relative topic, bytes)] in :func:`estimate_messages`' order.

        The markers only when asked and due.
        """
        return list(self.each_serialized(result, force_scale, markers_too))

    def each_serialized(self, result: SessionEstimate, force_scale: float,
                        markers_too: bool = True):
        """
        Yield :meth:`serialized` one message at a time.

        The full-rate messages are filled together and yielded in order; the markers are built
        only once every one of them has been taken: the node publishes every full-rate output
        before the markers are even built.

        The quaternions are the estimate's `shape_quaternions` (n + 1, 4: the tip rotation's,
        then every frame's, as shape.ChainShape.poses gives them) when it carries them, else
        those of its tip rotation and frames.
        """
        f, est = BASE_FRAME, result.estimate
        forces = est.contact_forces
        n_fix = len(forces)
        cov = getattr(est, 'force_covariance', None)            # fused estimates only
        if cov is not None:
            cov = cov[:n_fix]
        P = est.shape_points
        layout = (n_fix, cov is not None, len(P))
        block = self._blocks.get(layout)
        if block is None:
            block = self._blocks[layout] = _EstimateBlock(self, *layout)
        sec, nsec = divmod(int(result.stamp_ns), 1_000_000_000)
        if not -2**31 <= sec < 2**31:
            raise ValueError(f'stamp {result.stamp_ns} ns is beyond a message stamp (int32 s)')
        Q = getattr(est, 'shape_quaternions', None)
        if Q is None:
            Q = self.quaternions(est.tip_rotation, est.shape_frames)
        out = block.fill(sec, nsec, forces, cov, est.tip_force, est.tip_moment, est.tip_position,
                         Q, P)
        yield from zip(block.topics, out)
        if getattr(est, 'update', None) is not None:      # a new tracked shape's found contacts
            for topic, msg in found_contact_messages(est.slots, result.stamp_ns):
                yield topic, serialize_message(msg)
            if markers_too:
                yield MARKERS_TOPIC, serialize_message(markers.found_contact_markers(
                    tm.ns_to_stamp(result.stamp_ns), f, est.slots, force_scale))
        if markers_too and self.markers_due(result.stamp_ns):
            self._last_markers_ns = result.stamp_ns
            J = est.joint_positions
            forces = list(zip(result.contact_points, est.contact_forces[:n_fix]))
            layout = (len(P), len(J), len(forces), cov is not None)
            tpl = self._markers.get(layout)
            if tpl is None:
                tpl = self._markers[layout] = markers.ShapeMarkersTemplate(f, *layout)
            yield MARKERS_TOPIC, tpl.fill(tm.ns_to_stamp(result.stamp_ns), P, J, forces,
                                          force_scale, cov)


class _EstimateBlock:
    """
    The full-rate messages of one estimate layout in one CdrBlock, and where each value goes.

    Layout: `n_fix` contacts, `fused` (with their force covariances) and `n` shape points. The
    index arrays have the shapes of the values they take (a contact force's torque slots are set
    to zero once, here).
    """

    def __init__(self, msgs: EstimateMessages, n_fix: int, fused: bool, n: int):
        path = msgs._paths.get(n)
        if path is None:
            path = msgs._paths[n] = serialized.path_template(BASE_FRAME, n)
        n_cov = n_fix if fused else 0
        self.topics = ([contact_topic(k + 1) for k in range(n_fix)]
                       + [covariance_topic(k + 1) for k in range(n_cov)]
                       + ['prb/tip_wrench', 'prb/tip_pose', 'prb/shape'])
        self.block = b = serialized.CdrBlock(
            [msgs._wrench] * n_fix + [msgs._covariance] * n_cov + [msgs._wrench, msgs._pose, path])
        slots = b.slots
        self.forces = np.array([slots[k][:3] for k in range(n_fix)], dtype=np.int64).reshape(-1, 3)
        for k in range(n_fix):
            b.words[slots[k][3:]] = 0.0
        self.covariances = np.array(
            [slots[n_fix + k] for k in range(n_cov)], dtype=np.int64).reshape(-1, 3, 3)
        tip, pose, poses = slots[n_fix + n_cov:]
        self.tip_force, self.tip_moment, self.tip_position = tip[:3], tip[3:], pose[:3]
        poses = poses.reshape(n, 7)
        self.quaternions = np.vstack([pose[None, 3:], poses[:, 3:]])
        self.points = poses[:, :3].copy()

    def fill(self, sec: int, nanosec: int, forces, covariances, tip_force, tip_moment,
             tip_position, quaternions, points) -> list:
        """Write one estimate's values and stamp; return the messages' bytes, in topic order."""
        b = self.block
        w = b.words
        b.set_stamp(sec, nanosec)
        w[self.forces] = forces
        if covariances is not None:
            w[self.covariances] = covariances
        w[self.tip_force] = tip_force
        w[self.tip_moment] = tip_moment
        w[self.tip_position] = tip_position
        w[self.quaternions] = quaternions
        w[self.points] = points
        return b.messages()
