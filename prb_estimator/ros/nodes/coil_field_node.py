"""
coil_field_node: coil currents for a commanded field (and force) at the tip magnet.

Subscribes `field_command` (sensor_msgs/MagneticField, T, `world`), optional `force_command`
(geometry_msgs/Vector3Stamped, N, `world`: the force wanted on the magnet) and optional
`tip_pose` (geometry_msgs/PoseStamped in `world` or `prb_base`: the magnet position; its dipole
points along the pose's x axis; a pose in `prb_base` is mapped to world with `base_pose`). Until a
tip pose arrives the parameters `magnet_position` and `dipole_direction` (world) are used; after
that the last valid pose (it does not expire). A force command older than `command_timeout` is
dropped (field only); a force command alone, without a field command, does nothing.

Publishes at `publish_rate` Hz: `coil_currents` (std_msgs/Float64MultiArray, A, in the order of
`coil_names`, layout dim "coils"), `field` and `field_gradient` (what the applied currents produce
at the magnet, in `world`: sensor_msgs/MagneticField and nine row-major values
G[i][j] = ∂B_i/∂x_j; the magnet is at its newest tip pose, which the currents' aim follows
`tip_pose_gain` of the way), and `/diagnostics`. Service `enable` (std_srvs/SetBool). `field`
carries the stamp of the field command that produced it (the publish time when idle or
unstamped).

Safety: currents are zero until enabled, on disable, on shutdown (zeros are published before
exit), when no valid field command arrived for `command_timeout` s, and while the magnet is
outside the region the coil model covers. Stopping is immediate; changes while running are
limited to `max_current_rate` A/s on the coil that moves most (the whole step vector is scaled,
so the field moves along a straight line in current space). A command beyond the coils'
capability is scaled down with its direction kept (prb_estimator.core.coils.inverse); a non-finite
command, one in another frame, one beyond the plausibility limits (`max_field_command`,
`max_force_command`) or one stamped outside `max_stamp_age` behind / `max_stamp_lead` ahead of the
node's clock (a zero stamp is not stamped) is rejected (it does not count as a command: the last
good one stays, until the watchdog) with a diagnostic; so is a `tip_pose` farther from the clamp
than `max_extent` × `tube_length`, with a non-unit quaternion or out of the stamp window (the last
good pose stays; prb_estimator.core.input_limits).
No current ever exceeds `max_current`. With `require_heartbeat` the currents follow commands only
while `heartbeat` (std_msgs/Header) arrives within `heartbeat_timeout`, each with a newer stamp
than the last and within `heartbeat_window` of the node's clock (one stamped far in the future
cannot lock out the later ones; prb_estimator.core.coils.heartbeat); a refused heartbeat is on
/diagnostics with the reason.

A managed (lifecycle) node (prb_estimator.ros.managed_driver): configure loads and checks the coil
model (layout file or field map, coil_names, max_current against the rating, the default magnet
position inside the model; a failure returns to unconfigured with the reason on /diagnostics);
only an active node drives the coils: inactive, it publishes zero currents at `publish_rate`;
deactivate publishes zeros at once; cleanup drops the model; shutdown from any state publishes
zeros. `active` and `enable` both gate the currents: active = may drive (the operator's or the
lifecycle manager's bring-up), enable = armed (the experiment's switch, e.g. the demo's
conductor); either one off means zero currents.
"""
from __future__ import annotations

import math
import time

import numpy as np
from geometry_msgs.msg import PoseStamped, Vector3Stamped
from rclpy.duration import Duration
from rclpy.qos import (DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy,
                       qos_profile_sensor_data)
from sensor_msgs.msg import MagneticField
from std_msgs.msg import Float64MultiArray, Header, String
from std_srvs.srv import SetBool

from msg_adapters.geometry import pose7_to_np, pose_to_np, quaternion_to_np, vector3_to_np
from msg_adapters.magnetic import field_to_np, np_to_array, np_to_field, np_to_gradient
from msg_adapters.time import stamp_to_ns
from prb_estimator.core import input_limits as limits
from prb_estimator.core.coils.aim import MagnetAim
from prb_estimator.core.coils.heartbeat import COMMANDING, HeartbeatGate
from prb_estimator.core.coils.inverse import CurrentSolver, InvalidCommand
from prb_estimator.core.coils.model import FieldMapCoilModel, OutsideModelError, load_coil_config
from prb_estimator.core.diagnostics import ERROR, OK, WARN, RateMeter, RejectionLog, Stats
from prb_estimator.core.parameters.schema import ParameterError
from prb_estimator.ros.diagnostics import DiagnosticsPublisher
from prb_estimator.ros.managed_driver import ConfigureError, ManagedDriver
from prb_estimator.ros.node_runner import run_node
from prb_estimator.core.parameters.coil_field_node import SCHEMA

WORLD, BASE = 'world', 'prb_base'
LATCHED = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL, history=HistoryPolicy.KEEP_LAST)

PARAMS = SCHEMA.params


def _vec3(values, name: str) -> np.ndarray:
    v = np.asarray(values, dtype=float)
    if v.shape != (3,) or not np.isfinite(v).all():
        raise ParameterError(f'parameter {name!r} needs three finite values, got {list(values)}')
    return v


class CoilFieldNode(ManagedDriver):
    def __init__(self, **kw):
        super().__init__('coil_field_node', SCHEMA, **kw)
        p = self.p = self.values
        self.rate = float(p['publish_rate'])
        self.period = 1.0 / self.rate
        self.timeout = float(p['command_timeout'])
        self.max_rate = float(p['max_current_rate'])
        self.mu_abs = float(p['dipole_moment'])
        self.default_position = _vec3(p['magnet_position'], 'magnet_position')
        u = _vec3(p['dipole_direction'], 'dipole_direction')
        self.default_direction = u / np.linalg.norm(u)
        try:
            self.base_p, self.base_R = pose7_to_np(p['base_pose'])
        except ValueError as exc:
            raise ParameterError(f'parameter base_pose: {exc}') from exc
        self.max_field_command = float(p['max_field_command'])
        self.max_force_command = float(p['max_force_command'])
        self.tube_length, self.max_extent = float(p['tube_length']), float(p['max_extent'])
        self.stamps = limits.stamp_window(p['max_stamp_age'], p['max_stamp_lead'])
        self.model = self.solver = None            # configure loads them
        self.names = list(p['coil_names'])

        # state
        self.enabled = bool(p['start_enabled'])
        # the magnet pose the currents aim at (prb_estimator.core.coils.aim): the parameters'
        # until a tip pose arrives, then following the tip poses
        self.aim = MagnetAim(self.default_position, self.default_direction)
        self.magnet = None              # the newest tip pose (world position, direction)
        self.pose_source = 'parameters'
        self.pose_fault = ''                      # non-empty: magnet outside the model → zero
        self.field_cmd = None                     # (B (3,), stamp, monotonic receipt time)
        self.force_cmd = None                     # (F (3,), monotonic receipt time)
        self.applied = self.target = np.zeros(0)  # model order
        self.state = 'unconfigured: currents zero'
        self.solution = None
        self.rejections = RejectionLog(hold=5.0, log_period=1.0)
        self.heartbeat = HeartbeatGate(p['require_heartbeat'], p['heartbeat_timeout'],
                                       p['heartbeat_window'])
        self.limited_count = 0
        self.timeouts = 0
        self.cmd_rate = RateMeter(2.0)
        self.solve_stats = Stats(1000)
        self._t_last_tick = time.monotonic()
        self._stopped = False

        self.pub_currents = self.create_publisher(Float64MultiArray, 'coil_currents', 10)
        self.pub_field = self.create_publisher(MagneticField, 'field', 10)
        self.pub_gradient = self.create_publisher(Float64MultiArray, 'field_gradient', 10)
        self.create_subscription(MagneticField, 'field_command', self._on_field, 10)
        self.create_subscription(Vector3Stamped, 'force_command', self._on_force, 10)
        self.create_subscription(PoseStamped, 'tip_pose', self._on_pose, 10)
        # on every change of state
        self.pub_state = self.create_publisher(String, 'coil_state', LATCHED)
        self._published_state = None
        if self.heartbeat.required:
            self.create_subscription(Header, 'heartbeat', self._on_heartbeat,
                                     qos_profile_sensor_data)
        self.create_service(SetBool, 'enable', self._on_enable)
        self.diag = DiagnosticsPublisher(self, hardware_id='coil system',
                                         period=p['diagnostics_period'])
        self.diag.add('coil currents', self._diagnose)
        self.timer = self.create_timer(self.period, self._tick)
        self.bring_up()

    # ------------------------------------------------------------------ lifecycle
    def configure_device(self) -> None:
        """Load and check the coil model; publish zero currents (inactive)."""
        p = self.p
        try:
            cfg = load_coil_config(p['coil_config'] or None)
            if p['field_map']:
                model = FieldMapCoilModel.load_npz(p['field_map'], method=p['field_map_method'])
            else:
                model = cfg.dipole_model()
        except (ValueError, OSError) as exc:
            raise ConfigureError(f'coil model: {exc}') from exc
        names = list(p['coil_names']) or list(model.names)
        if sorted(names) != sorted(model.names):
            raise ConfigureError(f'parameter coil_names {names} must be a permutation of the '
                                 f'model coils {list(model.names)}')
        # output k = model coil order[k]
        self.order = np.array([model.names.index(n) for n in names])
        self.names = names
        self.max_current = self._max_current(p['max_current'], cfg, model)       # in model order
        try:
            solver = CurrentSolver(model, self.max_current, field_scale=p['field_scale'],
                                   force_scale=p['force_scale'], max_condition=p['max_condition'])
            if not model.contains(self.default_position):
                raise ValueError(f'magnet_position {self.default_position.tolist()} is outside '
                                 'the coil model')
        except ValueError as exc:
            raise ConfigureError(str(exc)) from exc
        self.model, self.solver = model, solver
        self.diag.hardware_id = f'coil system {cfg.name}'
        self.applied = np.zeros(model.n_coils)
        self.target = np.zeros(model.n_coils)
        self._zero('inactive: currents zero')
        self.get_logger().info(
            f'{model.n_coils} coils {names} ({type(model).__name__}), max current '
            f'{self.max_current[self.order].tolist()} A, '
            f'{"enabled" if self.enabled else "disabled until the enable service is called"}'
            + (f'; currents only while heartbeats arrive within {self.heartbeat.timeout:g} s'
               if self.heartbeat.required else ''))

    def activate_device(self) -> None:
        self._t_last_tick = time.monotonic()      # ramps start from zero (max_current_rate)

    def deactivate_device(self) -> None:
        self._zero('inactive: currents zero')     # at once, before the next tick

    def cleanup_device(self) -> None:
        self.make_safe()
        self.model = self.solver = None
        self.state = 'unconfigured: currents zero'

    def make_safe(self) -> None:
        """Zero currents published and delivered (when a model is loaded)."""
        if self.model is None:
            return
        try:
            self._zero(self.state if self.state.endswith('currents zero')
                       else 'stopped: currents zero')
            # deliver before the writers are deleted
            for pub in (self.pub_currents, self.pub_field, self.pub_gradient):
                pub.wait_for_all_acked(Duration(seconds=0.5))
        except Exception as exc:  # noqa: BLE001 - context may already be gone
            self.get_logger().error(f'could not publish zero currents: {exc}')

    def _max_current(self, value, cfg, model) -> np.ndarray:
        """
        Return max_current, one value per coil (in coil_names order), A.

        The parameter is one value for all coils or one per coil, never above the coil rating of
        the layout file (when it describes the same coils). Left at its default it is the layout's
        lowest rating.
        """
        n = model.n_coils
        rating = np.full(n, np.inf)
        if set(cfg.names) == set(model.names):
            rating = cfg.max_current[[cfg.names.index(m) for m in model.names]]
        if 'max_current' not in (getattr(self, '_parameter_overrides', None) or {}):
            value = float(np.min(cfg.max_current))
        try:
            v = np.asarray(value, dtype=float)
        except (TypeError, ValueError):
            raise ConfigureError(f'parameter max_current must be numbers, got {value!r}') from None
        v = np.full(n, float(v)) if v.ndim == 0 else v
        if v.shape != (n,) or not np.isfinite(v).all() or np.any(v <= 0):
            raise ConfigureError(f'parameter max_current must be one positive value or {n}, got '
                                 f'{value!r}')
        model_order = np.empty(n)
        model_order[self.order] = v
        if np.any(model_order > rating + 1e-12):
            raise ConfigureError(f'parameter max_current {v.tolist()} exceeds the coil rating '
                                 f'{rating[self.order].tolist()} A of the coil config')
        return model_order

    # ------------------------------------------------------------------ inputs
    def _reject(self, what: str, kind: str, reason: str) -> None:
        """
        Refuse an input: shown in the diagnostics summary for the hold, logged per kind.

        The log is throttled per kind.
        """
        line = self.rejections.record(f'{what}.{kind}', f'rejected {what}: {reason}', WARN,
                                      time.monotonic())
        if line is not None:
            self.get_logger().warn(line)

    def _on_heartbeat(self, msg: Header) -> None:
        """Take a heartbeat: its stamp must be newer and within heartbeat_window of our clock."""
        why = self.heartbeat.beat(time.monotonic(), stamp_to_ns(msg.stamp),
                                  self.get_clock().now().nanoseconds)
        if why is not None:
            self._reject('heartbeat', self.heartbeat.last_refusal, why)

    def _stamp_problem(self, stamp) -> str | None:
        """Check a stamp against the window of the node's clock (a zero stamp: not stamped)."""
        return self.stamps.stamp_problem(limits.stamp_ns_or_none(stamp.sec, stamp.nanosec),
                                         self.get_clock().now().nanoseconds)

    def _on_field(self, msg: MagneticField) -> None:
        if msg.header.frame_id != WORLD:
            return self._reject('field_command', 'frame',
                                f'frame_id {msg.header.frame_id!r} is not {WORLD!r}')
        B = field_to_np(msg)
        if not np.isfinite(B).all():
            return self._reject('field_command', 'non_finite', f'non-finite field {B.tolist()}')
        why = limits.vector_problem(B, self.max_field_command, 'field_command',
                                    'max_field_command', 'T')
        if why is not None:
            return self._reject('field_command', 'implausible', why)
        why = self._stamp_problem(msg.header.stamp)
        if why is not None:
            return self._reject('field_command', 'stamp_out_of_window', why)
        now = time.monotonic()
        # unset → now
        stamp = msg.header.stamp if (msg.header.stamp.sec or msg.header.stamp.nanosec) else None
        self.field_cmd = (B, stamp, now)
        self.cmd_rate.tick(now)

    def _on_force(self, msg: Vector3Stamped) -> None:
        if msg.header.frame_id != WORLD:
            return self._reject('force_command', 'frame',
                                f'frame_id {msg.header.frame_id!r} is not {WORLD!r}')
        F = vector3_to_np(msg.vector)
        if not np.isfinite(F).all():
            return self._reject('force_command', 'non_finite', f'non-finite force {F.tolist()}')
        why = limits.vector_problem(F, self.max_force_command, 'force_command',
                                    'max_force_command', 'N')
        if why is not None:
            return self._reject('force_command', 'implausible', why)
        why = self._stamp_problem(msg.header.stamp)
        if why is not None:
            return self._reject('force_command', 'stamp_out_of_window', why)
        self.force_cmd = (F, time.monotonic())

    def _on_pose(self, msg: PoseStamped) -> None:
        frame = msg.header.frame_id
        if frame not in (WORLD, BASE):
            return self._reject('tip_pose', 'frame',
                                f'frame_id {frame!r} is neither {WORLD!r} nor {BASE!r}')
        why = limits.quaternion_problem(quaternion_to_np(msg.pose.orientation))
        if why is not None:
            return self._reject('tip_pose', 'bad_pose', why)
        try:
            p, R = pose_to_np(msg.pose)
        except ValueError as exc:
            return self._reject('tip_pose', 'bad_pose', str(exc))
        if not (np.isfinite(p).all() and np.isfinite(R).all()):
            return self._reject('tip_pose', 'non_finite', 'non-finite pose')
        if frame == BASE:
            p, R = self.base_p + self.base_R @ p, self.base_R @ R
        why = limits.reach_problem(p, self.base_p, self.tube_length, self.max_extent, 'tip_pose')
        if why is not None:
            return self._reject('tip_pose', 'implausible', why)
        why = self._stamp_problem(msg.header.stamp)
        if why is not None:
            return self._reject('tip_pose', 'stamp_out_of_window', why)
        self.pose_source = f'tip_pose ({frame})'
        self.magnet = (p, R[:, 0])
        v = self.values
        if not self.aim.follow(p, R[:, 0], v['tip_pose_deadband'], v['tip_direction_deadband'],
                               v['tip_pose_gain']):
            return
        p = self.aim.position
        inside = self.model is None or bool(self.model.contains(p))    # configure checks it again
        self.pose_fault = ('' if inside else
                           f'magnet at {np.round(p, 4).tolist()} m is outside the coil model')

    @property
    def position(self) -> np.ndarray:
        """Return the magnet position the currents aim at (world, m)."""
        return self.aim.position

    def magnet_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """
        Return where the magnet is (world position, unit direction): its newest tip pose.

        The aim before any, or while the newest is outside the coil model (its field is not
        known there).
        """
        if self.magnet is not None and (self.model is None
                                        or bool(self.model.contains(self.magnet[0]))):
            return self.magnet
        return self.aim.position, self.aim.direction

    @property
    def direction(self) -> np.ndarray:
        """Return the dipole direction the currents aim at (world, unit)."""
        return self.aim.direction

    def _on_enable(self, request, response):
        self.enabled = bool(request.data)
        if not self.enabled:
            self._zero('disabled')
        response.success = True
        response.message = 'enabled' if self.enabled else 'disabled: currents zero'
        if self.enabled and not self.active:
            response.message += f' (node {self.lifecycle}: currents stay zero until it is active)'
        self.get_logger().info(response.message)
        return response

    # ------------------------------------------------------------------ control loop
    def _zero(self, state: str) -> None:
        if self.model is None:
            return
        self.state = state
        self.target = np.zeros_like(self.target)
        self.applied = np.zeros_like(self.applied)
        self.solution = None
        self._publish(self.applied, None)

    def _tick(self) -> None:
        if self._stopped or self.model is None:          # unconfigured: nothing to drive
            return
        if not self.active:                               # inactive: zero currents, published
            self._zero('inactive: currents zero')
            return
        try:
            self._drive()
        except Exception as exc:  # noqa: BLE001 - an unexpected fault while driving: safe state
            self.fail_active(f'coil loop error: {type(exc).__name__}: {exc}')

    def _drive(self) -> None:
        now = time.monotonic()
        dt = min(now - self._t_last_tick, 2.0 * self.period)
        self._t_last_tick = now
        target, stamp = self._target(now)
        if target is None:
            self.target = np.zeros_like(self.applied)
            self.applied = np.zeros_like(self.applied)             # stop at once
            self._publish(self.applied, None)
            return
        self.target = target
        step = target - self.applied
        if self.max_rate > 0:
            big = float(np.max(np.abs(step)))
            allowed = self.max_rate * dt
            if big > allowed:
                step = step * (allowed / big)
        # belt and braces
        self.applied = np.clip(self.applied + step, -self.max_current, self.max_current)
        self._publish(self.applied, stamp)

    def _target(self, now: float):
        """Return the wanted currents (model order) and the producing command's stamp, or Nones."""
        if not self.enabled:
            self.state = 'disabled'
            return None, None
        closed = self.heartbeat.closed_because(now)
        if closed:
            self.state = f'no heartbeat: {closed}'
            return None, None
        if self.pose_fault:
            self.state = 'fault: ' + self.pose_fault
            return None, None
        if self.field_cmd is None:
            self.state = 'waiting for field_command'
            return None, None
        B, stamp, t_cmd = self.field_cmd
        if now - t_cmd > self.timeout:
            if not self.state.startswith('timeout'):
                self.timeouts += 1
                self.get_logger().warn(f'no field_command for {now - t_cmd:.3f} s: currents zero')
            self.state = f'timeout: no field_command for > {self.timeout:g} s'
            return None, None
        F = None
        if self.force_cmd is not None and now - self.force_cmd[1] <= self.timeout:
            F = self.force_cmd[0]
        t0 = time.perf_counter()
        try:
            sol = self.solver.solve(B, self.position, force=F,
                                    moment=self.mu_abs * self.direction)
        except (InvalidCommand, OutsideModelError, ValueError) as exc:
            self._reject('command', 'infeasible', str(exc))
            self.state = f'fault: {exc}'
            return None, None
        self.solve_stats.add(time.perf_counter() - t0)
        if sol.limited and (self.solution is None or not self.solution.limited):
            self.limited_count += 1
        self.solution = sol
        self.state = f'{COMMANDING} (field + force)' if F is not None else f'{COMMANDING} (field)'
        return sol.currents, stamp

    def _publish(self, currents, stamp) -> None:
        """Publish currents (model order) and the field and gradient they produce at the magnet."""
        if stamp is None:
            stamp = self.get_clock().now().to_msg()
        if np.any(currents) and not self.pose_fault:
            p, d = self.magnet_pose()
            B, G = self.solver.at(p, self.mu_abs * d).produced(currents)
        else:
            B, G = np.zeros(3), np.zeros((3, 3))
        if self.state != self._published_state:
            self._published_state = self.state
            self.pub_state.publish(String(data=self.state))
        self.pub_currents.publish(np_to_array(currents[self.order], label='coils'))
        self.pub_field.publish(np_to_field(B, stamp, WORLD))
        self.pub_gradient.publish(np_to_gradient(G))

    def before_exit(self) -> None:
        """Zero currents published and delivered before the node goes away (any state)."""
        super().before_exit()
        self._stopped = True
        self.enabled = False

    # ------------------------------------------------------------------ diagnostics
    def _diagnose(self, st) -> None:
        now = time.monotonic()
        st.add('enabled', self.enabled)
        st.add('state', self.state)
        active = self.lifecycle_summary(st)
        if self.model is None:
            self.rejections.report(st, now)
            return
        currents = self.applied[self.order]
        st.add('coil_names', ','.join(self.names))
        st.add('currents_A', ', '.join(f'{x:.3f}' for x in currents))
        st.add('peak_current_fraction', float(np.max(np.abs(self.applied) / self.max_current)))
        st.add('magnet_position_m', np.round(self.position, 5).tolist())
        st.add('tip_poses_used', self.aim.used)
        st.add('tip_poses_within_deadband', self.aim.held)
        st.add('dipole_direction', np.round(self.direction, 4).tolist())
        st.add('pose_source', self.pose_source)
        st.add('commands_per_s', float(self.cmd_rate.rate(now)))
        st.add('command_age_s', float(now - self.field_cmd[2]) if self.field_cmd else math.nan)
        st.add('require_heartbeat', self.heartbeat.required)
        if self.heartbeat.required:
            age = self.heartbeat.age(now)
            st.add('heartbeat_age_s', 'never' if age == math.inf else f'{age:.3f}')
            st.add('heartbeats', self.heartbeat.beats)
            st.add('heartbeat_lapses', self.heartbeat.lapses)
            st.add('heartbeat_window_s', self.heartbeat.window)
            st.add('heartbeats_outside_window', self.heartbeat.outside_window)
        st.add('timeouts', self.timeouts)
        st.add('limited_events', self.limited_count)
        st.add('solve_time_s_mean', float(self.solve_stats.mean()))
        st.add('solve_time_s_max', float(self.solve_stats.max()))
        sol = self.solution
        if sol is not None:
            st.add('condition', float(sol.condition))
            st.add('regularized', sol.regularized)
            st.add('limit_scale', float(sol.scale))
            st.add('field_error_T', float(sol.field_error))
            st.add('force_error_N', float(sol.force_error))
        if not active:
            pass
        elif self.state.startswith('fault'):
            st.summary(ERROR, self.state)
        elif self.state.startswith('timeout') or self.state.startswith('no heartbeat'):
            st.summary(WARN, self.state + ': currents zero')
        elif not self.enabled:
            st.summary(OK, 'disabled: currents zero')
        elif sol is None:
            st.summary(OK, self.state + ': currents zero')
        else:
            st.summary(OK, self.state)
            if sol.limited:
                k = int(np.argmax(np.abs(sol.requested_currents) / self.max_current))
                st.merge_summary(WARN, 'command beyond capability: scaled to '
                                       f'{100 * sol.scale:.1f} % ({self.model.names[k]} at its '
                                       'limit)')
            if sol.regularized:
                st.merge_summary(WARN, 'near-singular configuration (condition '
                                       f'{sol.condition:.3g}): damped')
            if not np.allclose(self.applied, self.target, rtol=0, atol=1e-9):
                st.merge_summary(OK, 'ramping (max_current_rate)')
        self.rejections.report(st, now)


def main(args=None) -> int:
    return run_node(CoilFieldNode, args=args)


if __name__ == '__main__':
    raise SystemExit(main())
