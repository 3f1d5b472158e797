"""
tip_controller_node: closed-loop tip position control (docs/interfaces.md).

Subscribes `target_tip` (geometry_msgs/PointStamped, `prb_base`; `world` is converted with
`base_pose`), the measured tip pose on the topic the parameter `measurement_topic` names
(geometry_msgs/PoseStamped; `tracker/tip_pose` by default, e.g. `prb/tip_pose` to close the loop
on the estimator) and `constraints` (geometry_msgs/PoseArray, latched, as estimator_node: the
fixture positions; an empty array means no fixture). Publishes at `rate` Hz `field_command`
(sensor_msgs/MagneticField, T, `world`) and, with `publish_force`, `force_command`
(geometry_msgs/Vector3Stamped, N, `world`: the force wanted on the magnet, `force_command`
parameter; zero by default, so the coils cancel the gradient force the model does not know), and
`/diagnostics`. Commands are stamped with the time they were computed: the controller is
periodic, and a measurement's stamp passed on would circle the loop (field_command → coil
`field` → estimator → `prb/tip_pose` → field_command) without ever advancing.

Thin glue around :class:`prb_estimator.core.control.loop.TipController` (feed-forward from the PRB
inverse statics, a Smith predictor with integral action in the least-squares sense of ∂tip/∂B,
magnitude and rate limits with anti-windup, an "unreachable" report with the remaining error,
hold on a stale measurement). Nothing is commanded before a target and a measurement
arrived; with a stale measurement the last field is held (and diagnostics say so). A target or
measured tip in another frame, non-finite, farther from the clamp than `max_extent` × `length`, or
stamped outside `max_stamp_age` behind / `max_stamp_lead` ahead of the node's clock (a zero stamp
is not stamped), and a measured pose with a non-unit quaternion, are rejected with the reason on
/diagnostics and not used (prb_estimator.core.input_limits); so are a registration shape and
constraints beyond `max_extent` (the estimator's checks of a tracked shape and of a fixture).
"""
from __future__ import annotations

import dataclasses
import time

import numpy as np
from geometry_msgs.msg import PointStamped, PoseArray, PoseStamped, Vector3Stamped
from nav_msgs.msg import Path
from rcl_interfaces.msg import SetParametersResult
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import MagneticField

from msg_adapters import geometry as geo, magnetic as mag, time as tm
from prb_estimator.core import input_limits as limits
from prb_estimator.core import compiled
from prb_estimator.core.control.loop import ControllerSettings, TipController
from prb_estimator.core.control.registration import ClampRegistration
from prb_estimator.core.control.tip import TipStatics
from prb_estimator.core.diagnostics import ERROR, OK, STALE, WARN, RejectionLog
from prb_estimator.core.estimation.frames import BASE_FRAME, WORLD_FRAME, BasePose
from prb_estimator.core.estimation.config import config_from_values
from prb_estimator.core.estimation.plausibility import PlausibilityLimits
from prb_estimator.core.model.solvers import SolverOptions
from prb_estimator.core.parameters.schema import ParameterError
from prb_estimator.ros.diagnostics import DiagnosticsPublisher
from prb_estimator.ros.node_runner import run_node
from prb_estimator.ros.parameters import declare_schema, merge_parameter_changes
from prb_estimator.ros.qos_watch import watch_qos
from prb_estimator.core.parameters.tip_controller_node import GAINS, SCHEMA

RELIABLE = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE,
                      history=HistoryPolicy.KEEP_LAST)
LATCHED = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL, history=HistoryPolicy.KEEP_LAST)

PARAMS = SCHEMA.params


def settings_from_values(v: dict) -> ControllerSettings:
    def conv(p):
        if isinstance(p.default, (bool, str)):
            return type(p.default)(v[p.name])
        return float(v[p.name])
    s = ControllerSettings(**{p.name: conv(p) for p in GAINS})
    try:
        s.validate()
    except ValueError as exc:
        raise ParameterError(str(exc)) from exc
    return s


class TipControllerNode(Node):
    def __init__(self):
        super().__init__('tip_controller_node')
        watch_qos(self)                 # qos_overrides.* parameters, incompatible-QoS diagnostics
        v = self.values = declare_schema(self, SCHEMA)
        try:
            p, R = geo.pose7_to_np(v['base_pose'])
            self.base = BasePose(p, R)
            self.config = config_from_values(v, self.base)
            F = np.asarray(v['force_command'], dtype=float)
            if F.shape != (3,):
                raise ValueError('force_command needs three values (N, world)')
        except ValueError as exc:
            raise ParameterError(str(exc)) from exc
        self.force_world = F
        self.max_extent = float(v['max_extent'])
        # the estimator's checks of a tracked shape and a fixture against max_extent
        self.shape_limits = PlausibilityLimits(max_extent=self.max_extent)
        self.stamps = limits.stamp_window(v['max_stamp_age'], v['max_stamp_lead'])
        self.publish_force = bool(v['publish_force'])
        self.options = SolverOptions(tol=float(v['solver_tolerance']),
                                     max_iter=int(v['solver_max_iterations']))
        # the compiled kernels loaded (from numba's cache, built at install) before the first
        # target: a failure is one line and the controller runs the pure path
        try:
            compiled.warm_up()
            self._forced_pure = False
        except Exception as exc:        # noqa: BLE001 (numba broken)
            self.get_logger().error(f'{compiled.failure_text(exc)}: the controller runs the pure '
                                    'path')
            self._forced_pure = True
        # the model: no fixture until constraints say where they are (if the config has any)
        self.contacts = None if self.config.contact_arc_lengths else []
        force_base = self.base.vector_to_base(F, WORLD_FRAME) if self.publish_force else None
        self.ctl = TipController(self._statics(self.contacts or []), settings_from_values(v),
                                 force=force_base)
        # every reason in diagnostics, logged apart
        self.rejections = RejectionLog(hold=5.0, log_period=2.0)
        self.pub_field = self.create_publisher(MagneticField, 'field_command', 10)
        self.pub_force = self.create_publisher(Vector3Stamped, 'force_command',
                                               10) if self.publish_force else None
        self.create_subscription(PointStamped, 'target_tip', self.on_target, RELIABLE)
        self.create_subscription(PoseStamped, v['measurement_topic'], self.on_measurement,
                                 RELIABLE)
        self.create_subscription(PoseArray, 'constraints', self.on_constraints, LATCHED)
        self.registration = None
        if v['registration'] == 'clamp':
            try:
                self.registration = ClampRegistration(v['registration_window'],
                                                      float(v['registration_time_constant']))
            except ValueError as exc:
                raise ParameterError(f'registration_window: {exc}') from exc
            self.create_subscription(Path, v['registration_topic'], self.on_registration_shape,
                                     RELIABLE)
        self.add_on_set_parameters_callback(self.on_set_parameters)
        self.create_timer(1.0 / float(v['rate']), self.on_timer)
        self.diag = DiagnosticsPublisher(self, 'prb_tip_controller', v['diagnostics_period'])
        self.diag.add('tip controller', self.diagnose)
        self.get_logger().info(f'tip controller: measurement {v["measurement_topic"]}, |B| ≤ '
                               f'{v["b_max"]} T, ki {v["ki"]} 1/s, contacts at '
                               f'{list(v["contact_arc_lengths"])} m')

    def _statics(self, contacts) -> TipStatics:
        cfg = self.config
        # an empty constraints array: no fixture in place
        if not contacts and cfg.contact_arc_lengths:
            cfg = dataclasses.replace(cfg, contact_arc_lengths=())
        if self._forced_pure:
            with compiled.forced(False):
                return TipStatics(cfg, contacts, self.options)
        return TipStatics(cfg, contacts, self.options)

    # -- inputs --------------------------------------------------------------------------------
    def _reject(self, why: str, reason: str) -> None:
        line = self.rejections.record(reason, why, WARN, time.monotonic())
        if line is not None:
            self.get_logger().warn(line)

    def _to_base(self, p, header, what: str):
        """
        Return the point p of a message with `header` in prb_base, or None if it is rejected.

        Rejected: another frame, a non-finite point, one farther from the clamp than max_extent ×
        length, a stamp outside the window of the node's clock (a zero stamp: not stamped).
        """
        frame = header.frame_id or BASE_FRAME
        if frame not in (BASE_FRAME, WORLD_FRAME):
            self._reject(f'{what} rejected: frame {frame!r} is neither {BASE_FRAME!r} nor '
                         f'{WORLD_FRAME!r}', f'{what}.frame')
            return None
        p = self.base.point_to_base(p, frame)
        if not np.all(np.isfinite(p)):
            self._reject(f'{what} rejected: NaN or infinite position', f'{what}.non_finite')
            return None
        why = limits.reach_problem(p, np.zeros(3), self.config.rod.length, self.max_extent, what)
        if why is not None:
            self._reject(f'{what} rejected: {why}', f'{what}.implausible')
            return None
        why = self.stamps.stamp_problem(limits.stamp_ns_or_none(header.stamp.sec,
                                                                header.stamp.nanosec),
                                        self.get_clock().now().nanoseconds)
        if why is not None:
            self._reject(f'{what} rejected: {why}', f'{what}.stamp_out_of_window')
            return None
        return p

    def _observed(self, stamp, now: float) -> float:
        """
        Return the monotonic time a stamped input refers to.

        That is now − (ROS now − stamp), crediting at most max_latency s (an unset or future stamp
        counts as now).
        """
        t = tm.stamp_to_sec(stamp)
        if t <= 0:
            return now
        latency = self.get_clock().now().nanoseconds * 1e-9 - t
        return now - min(max(latency, 0.0), float(self.values['max_latency']))

    def on_target(self, msg: PointStamped) -> None:
        p = self._to_base(geo.vector3_to_np(msg.point), msg.header, 'target_tip')
        if p is not None:
            now = time.monotonic()
            self.ctl.set_target(p, self._observed(msg.header.stamp, now))

    def on_measurement(self, msg: PoseStamped) -> None:
        why = limits.quaternion_problem(geo.quaternion_to_np(msg.pose.orientation))
        if why is not None:
            return self._reject(f'measured tip rejected: {why}', 'measured tip.bad_pose')
        p = self._to_base(geo.vector3_to_np(msg.pose.position), msg.header, 'measured tip')
        if p is not None:
            if self.registration is not None:
                # not registered yet: no measurement to close on
                if self.registration.frames == 0:
                    return self._reject('measured tip not used: no tracked shape registered yet '
                                        f'({self.values["registration_topic"]})',
                                        'measured tip.unregistered')
                p = self.registration.correct(p)
            now = time.monotonic()
            self.ctl.set_measurement(p, now, self._observed(msg.header.stamp, now))

    def on_registration_shape(self, msg: Path) -> None:
        """Update the registration ('clamp') from a tracked shape's offset from the clamp."""
        if (msg.header.frame_id or BASE_FRAME) != BASE_FRAME:
            return self._reject(f'registration shape rejected: frame {msg.header.frame_id!r} is '
                                f'not {BASE_FRAME!r}', 'registration.frame')
        try:
            P, _ = geo.path_to_np(msg)
        except ValueError as exc:
            return self._reject(f'registration shape rejected: {exc}', 'registration.shape')
        why = (self.shape_limits.shape_problem(P, self.config.rod.length) if len(P)
               else 'no points')
        if why is not None:
            return self._reject(f'registration shape rejected: {why}',
                                'registration.implausible')
        if not self.registration.update(P, time.monotonic()):
            self._reject(f'registration shape rejected: {self.registration.last_error}',
                         'registration.shape')

    def on_constraints(self, msg: PoseArray) -> None:
        try:
            P, R = geo.pose_array_to_np(msg)
        except ValueError as exc:
            return self._reject(f'constraints rejected: {exc}', 'constraints')
        frame = msg.header.frame_id or BASE_FRAME
        n_arc = len(self.config.contact_arc_lengths)
        if len(P) and len(P) != n_arc:
            return self._reject(f'constraints hold {len(P)} fixture(s) but contact_arc_lengths '
                                f'has {n_arc}', 'constraints.count')
        for k, (p, s) in enumerate(zip(P, self.config.contact_arc_lengths)):
            why = self.shape_limits.fixture_problem(self.base.point_to_base(p, frame), s, k)
            if why is not None:
                return self._reject(f'constraints rejected: {why}', 'constraints.implausible')
        try:
            contacts = [(self.base.point_to_base(p, frame),
                         self.base.rotation_to_base(r, frame)[:, 1:3].copy())
                        for p, r in zip(P, R)]
            statics = self._statics(contacts)
        except ValueError as exc:
            return self._reject(f'constraints rejected: {exc}', 'constraints')
        self.contacts = contacts
        self.ctl.statics = statics
        self.ctl._ff_target = None              # re-solve the feed-forward with the new fixtures
        self.get_logger().info(f'{len(contacts)} fixture(s) in the model')

    def on_set_parameters(self, params) -> SetParametersResult:
        values, why = merge_parameter_changes(self.values, params, GAINS)
        if values is None:
            return SetParametersResult(successful=False, reason=why)
        if any(prm.name in {g.name for g in GAINS} for prm in params):
            try:
                self.ctl.s = settings_from_values(values)
            except (ParameterError, TypeError, ValueError) as exc:
                return SetParametersResult(successful=False, reason=str(exc))
        self.values = values
        return SetParametersResult(successful=True)

    # -- the loop ------------------------------------------------------------------------------
    def on_timer(self) -> None:
        if self.contacts is None:
            self.ctl.st.state = 'waiting for constraints'
            return
        try:
            cmd = self.ctl.update(time.monotonic())
        except ValueError as exc:            # the model refused (e.g. a bad target for it)
            return self._reject(f'no command: {exc}', 'no_command')
        if cmd is None:
            return
        # stamped when decided: the measurement's stamp would travel round the loop unchanged
        # (command → coil field → estimator → prb/tip_pose → command) and freeze
        stamp = self.get_clock().now().to_msg()
        self.pub_field.publish(mag.np_to_field(self.base.rotation @ cmd.field, stamp, WORLD_FRAME))
        if self.pub_force is not None:
            self.pub_force.publish(geo.vector3_stamped(self.force_world, stamp, WORLD_FRAME))

    # -- diagnostics ---------------------------------------------------------------------------
    def diagnose(self, st) -> None:
        c = self.ctl.st
        st.add('state', c.state)
        st.add('measurement_topic', self.values['measurement_topic'])
        st.add('measurement_age_s',
               'never' if c.measurement_age == float('inf') else f'{c.measurement_age:.3f}')
        st.add('measurements', c.measurements)
        st.add('targets', c.targets)
        st.add('tip_error_mm', float(np.linalg.norm(c.error)) * 1e3)
        st.add('tip_error_xyz_mm', np.round(c.error * 1e3, 3).tolist())
        if self.ctl.target is not None:
            st.add('target_m', np.round(self.ctl.target, 5).tolist())
        if c.command is not None:
            Bw = self.base.rotation @ c.command
            st.add('field_command_mT', np.round(Bw * 1e3, 3).tolist())
            st.add('field_magnitude_mT', float(np.linalg.norm(Bw)) * 1e3)
        st.add('delay_estimate_s', c.delay_estimate)
        st.add('target_velocity_mm_s', np.round(c.target_velocity * 1e3, 3).tolist())
        st.add('model_error_mm', np.round(c.model_error * 1e3, 3).tolist())
        st.add('integral_mT', np.round(self.base.rotation @ c.integral * 1e3, 3).tolist())
        st.add('integral_held', c.integral_held or 'no')
        st.add('unreachable', c.unreachable or 'no')
        st.add('remaining_error_mm',
               float(np.linalg.norm(c.error)) * 1e3 if c.unreachable else 'n/a')
        ff = c.feedforward
        if ff is not None:
            st.add('feedforward_mT', np.round(self.base.rotation @ ff.field * 1e3, 3).tolist())
            st.add('feedforward_reachable', ff.reachable)
            st.add('feedforward_model_error_mm', ff.error * 1e3)
            st.add('feedforward_solve_ms', c.ff_time_s * 1e3)
        st.add('feedforward_solves', c.ff_solves)
        st.add('feedforward_rejected', c.ff_rejected)
        st.add('feedforward_message', c.ff_message)
        st.add('magnitude_limited', c.magnitude_limited)
        st.add('rate_limited', c.rate_limited)
        st.add('fixtures',
               'waiting for constraints' if self.contacts is None else len(self.contacts))
        st.add('rejected_inputs', self.rejections.total)
        st.add('registration', self.values['registration'])
        if self.registration is not None:
            st.add('registration_offset_mm', np.round(self.registration.offset * 1e3, 4).tolist())
            st.add('registration_frames', self.registration.frames)
        st.summary(OK, c.state)
        if c.state.startswith('waiting for measurement'):
            st.merge_summary(STALE, c.state)
        elif 'stale' in c.state:
            st.merge_summary(WARN, c.state)
        elif 'lost' in c.state or 'no model' in c.state:
            st.merge_summary(ERROR, c.state)
        elif c.unreachable:
            st.merge_summary(WARN, f'target unreachable ({c.unreachable}): remaining error '
                                   f'{c.remaining_error * 1e3:.3f} mm (commanding the closest '
                                   'point)')
        elif 'cannot reach' in c.state:
            st.merge_summary(WARN, 'the model cannot reach the target: its tip misses it by '
                                   f'{ff.error * 1e3:.2f} mm (commanding its closest point)')
        if not c.ff_ok:
            st.merge_summary(WARN, f'feed-forward for the new target not used ({c.ff_message}): '
                                   'keeping the last one')
        if c.magnitude_limited:
            st.merge_summary(WARN, f'field at its limit b_max = {self.ctl.s.b_max * 1e3:.1f} mT')
        self.rejections.report(st, time.monotonic())


def main(args=None) -> int:
    return run_node(TipControllerNode, args)


if __name__ == '__main__':
    raise SystemExit(main())
