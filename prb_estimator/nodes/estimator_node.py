"""estimator_node: field and constraint topics → PRB shape and contact wrenches (interfaces.md).

Thin glue around :class:`prb_estimator.live.LiveEstimator`. One estimate per field message; the
solve runs on a worker thread fed by a one-slot mailbox, so it always takes the newest field and
never builds a queue (the messages it skips are counted as coalesced).
"""
from __future__ import annotations

import threading
import time

from geometry_msgs.msg import PoseArray, PoseStamped, WrenchStamped
from nav_msgs.msg import Path
from rcl_interfaces.msg import SetParametersResult
from rclpy.node import Node
from rclpy.qos import (DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy,
                       qos_profile_sensor_data)
from sensor_msgs.msg import MagneticField
from std_msgs.msg import Float64MultiArray
from visualization_msgs.msg import MarkerArray

from msg_adapters import geometry as geo, magnetic as mag
from prb_estimator.diagnostics import ERROR, OK, STALE, WARN, RateMeter, Stats
from prb_estimator.live import BASE_FRAME, InputError, LiveEstimator, finite_age
from prb_estimator.nodes.common import (DiagnosticsPublisher, LatestWorker, ParameterError, declare_schema,
                                        merge_parameter_changes, run_node)
from prb_estimator.nodes.estimate_msgs import (MARKERS_TOPIC, build_live, contact_topic, covariance_topic,
                                               estimate_messages)
from prb_estimator.parameters.estimator_node import NOT_MODEL, SCHEMA

RELIABLE = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST)
LATCHED = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL,
                     history=HistoryPolicy.KEEP_LAST)

PARAMS = SCHEMA.params
MODEL_KEYS = set(SCHEMA.names) - NOT_MODEL

class EstimatorNode(Node):
    def __init__(self):
        super().__init__('estimator_node')
        self.values = declare_schema(self, SCHEMA)
        self._lock = threading.Lock()
        self.live = self._build(self.values)
        self._reconfigure = None
        self._constraints_raw = None
        self._path_msg = None
        self.field_rx = self.gradient_rx = self.constraints_rx = None
        self.rate = RateMeter(5.0)
        self.solve_ms = Stats()
        self.n_estimates = self.n_failed = self.n_rejected = 0
        self.last_error, self.last_error_level = '', OK
        self.last_residual, self.last_iterations = float('nan'), 0
        self.pub_tip_wrench = self.create_publisher(WrenchStamped, 'prb/tip_wrench', RELIABLE)
        self.pub_tip_pose = self.create_publisher(PoseStamped, 'prb/tip_pose', RELIABLE)
        self.pub_shape = self.create_publisher(Path, 'prb/shape', RELIABLE)
        self.pub_markers = self.create_publisher(MarkerArray, 'prb/markers', RELIABLE)
        self.pub_contacts = []
        self.pub_covariances = []
        self._ensure_contact_publishers(len(self.live.config.contact_arc_lengths))
        self.create_subscription(MagneticField, 'field', self.on_field, qos_profile_sensor_data)
        self.create_subscription(Float64MultiArray, 'field_gradient', self.on_gradient, qos_profile_sensor_data)
        self.create_subscription(PoseArray, 'constraints', self.on_constraints, LATCHED)
        self.shape_rx = None
        if self.values['mode'] in ('tracked_shape', 'fused'):
            self.create_subscription(Path, 'tracker/shape', self.on_tracked_shape, RELIABLE)
        self.add_on_set_parameters_callback(self.on_set_parameters)
        self.diag = DiagnosticsPublisher(self, 'prb_estimator', self.values['diagnostics_period'])
        self.diag.add('estimator', self.diagnose)
        # one-slot mailbox: the newest field wins, the skipped ones are counted
        self.worker = LatestWorker(self._process, 'prb_solver', self._worker_error)
        self.get_logger().info(f'PRB estimator ready: L = {self.values["length"]} m, '
                               f'contacts at {list(self.values["contact_arc_lengths"])} m')

    # -- configuration -----------------------------------------------------------------------------
    def _build(self, values) -> LiveEstimator:
        return build_live(values)

    def on_set_parameters(self, params) -> SetParametersResult:
        """Every model parameter applies live (the estimator is rebuilt between two estimates and
        its warm start restarts); a value that makes no valid model is refused with the reason."""
        values, why = merge_parameter_changes(self.values, params, SCHEMA)
        if values is None:
            return SetParametersResult(successful=False, reason=why)
        if any(prm.name in MODEL_KEYS for prm in params):
            try:
                new = self._build(values)
            except ParameterError as exc:
                return SetParametersResult(successful=False, reason=str(exc))
            with self._lock:
                self._reconfigure = new
        self.values = values
        return SetParametersResult(successful=True)

    def _ensure_contact_publishers(self, n: int) -> None:
        while len(self.pub_contacts) < n:
            i = len(self.pub_contacts) + 1
            self.pub_contacts.append(self.create_publisher(WrenchStamped, contact_topic(i), RELIABLE))
            if self.values['mode'] == 'fused':
                self.pub_covariances.append(self.create_publisher(Float64MultiArray, covariance_topic(i), RELIABLE))

    # -- inputs ------------------------------------------------------------------------------------
    def _now(self) -> float:
        return time.monotonic()

    def on_field(self, msg: MagneticField) -> None:
        self.field_rx = self._now()
        self.worker.put(msg)

    def on_gradient(self, msg: Float64MultiArray) -> None:
        try:
            G = mag.gradient_to_np(msg)
            with self._lock:
                self.live.set_gradient(G, self._gradient_frame())
            self.gradient_rx = self._now()
        except (ValueError, InputError) as exc:
            self._reject(f'field_gradient rejected: {exc}')

    def _gradient_frame(self) -> str:
        # Float64MultiArray has no header: "same frame as field" (interfaces.md)
        return getattr(self, '_field_frame', 'world')

    def on_constraints(self, msg: PoseArray) -> None:
        try:
            P, R = geo.pose_array_to_np(msg)
            raw = (P, R, msg.header.frame_id or BASE_FRAME)
            with self._lock:
                self._constraints_raw = raw
                self.live.set_constraints(*raw)
            self.constraints_rx = self._now()
            self.last_error, self.last_error_level = '', OK
        except (ValueError, InputError) as exc:
            with self._lock:
                self.live.constraints = None
            self._reject(f'constraints rejected: {exc}', ERROR)

    def on_tracked_shape(self, msg: Path) -> None:
        try:
            P, _ = geo.path_to_np(msg)
            with self._lock:
                self.live.set_tracked_shape(P, msg.header.frame_id or BASE_FRAME)
            self.shape_rx = self._now()
        except (ValueError, InputError) as exc:
            self._reject(f'tracker/shape rejected: {exc}')

    def _reject(self, why: str, level: int = WARN) -> None:
        self.n_rejected += 1
        self.last_error, self.last_error_level = why, level
        self.get_logger().warn(why, throttle_duration_sec=2.0)

    # -- the solve ---------------------------------------------------------------------------------
    def _process(self, msg: MagneticField) -> None:
        """One estimate for the newest field (on the LatestWorker thread)."""
        with self._lock:
            if self._reconfigure is not None:
                new, self._reconfigure = self._reconfigure, None
                new.gradient, new.gradient_received = self.live.gradient, self.live.gradient_received
                self.live = new
                self._ensure_contact_publishers(len(new.config.contact_arc_lengths))
                if self._constraints_raw is not None:   # re-read them under the new model
                    try:
                        new.set_constraints(*self._constraints_raw)
                    except InputError as exc:
                        self._reject(f'constraints do not fit the new parameters: {exc}', ERROR)
                self.get_logger().info('model parameters changed; warm start restarted')
            live = self.live
        if live.mode == 'tracked_shape' and finite_age(self._now(), self.shape_rx) > \
                self.values['tracked_shape_timeout']:
            self._reject('tracker/shape is stale: no estimate for this field')
            return
        if live.mode == 'fused' and live.tracked is not None and finite_age(self._now(), self.shape_rx) > \
                self.values['tracked_shape_timeout']:
            with self._lock:
                live.set_tracked_shape(None, BASE_FRAME)   # stale: fixtures and field only until a new one
        # solve outside the lock so callbacks keep filling the mailbox; LiveEstimator reads
        # its gradient and constraints once per estimate (attribute swaps are atomic)
        try:
            self._field_frame = msg.header.frame_id or 'world'
            est = live.on_field(mag.field_to_np(msg), self._field_frame)
        except (InputError, ValueError) as exc:
            self._reject(f'field not used: {exc}', ERROR if 'NaN' in str(exc) else WARN)
            return
        self.solve_ms.add(est.solve_time * 1e3)
        self.last_residual, self.last_iterations = est.residual, est.iterations
        self.last_cost = getattr(est, 'cost', None)
        if not est.converged:
            self.n_failed += 1
            self.last_error, self.last_error_level = (f'solver did not converge (residual {est.residual:.2e}): '
                                                      'nothing published for this field', ERROR)
            return
        self.n_estimates += 1
        self.rate.tick(self._now())
        self.last_error, self.last_error_level = '', OK
        self._publish(msg.header.stamp, est, live)

    def _publish(self, stamp, est, live) -> None:
        pubs = dict(zip((contact_topic(k + 1) for k in range(len(self.pub_contacts))), self.pub_contacts))
        pubs.update(zip((covariance_topic(k + 1) for k in range(len(self.pub_covariances))), self.pub_covariances))
        pubs.update({'prb/tip_wrench': self.pub_tip_wrench, 'prb/tip_pose': self.pub_tip_pose,
                     'prb/shape': self.pub_shape, MARKERS_TOPIC: self.pub_markers})
        for topic, msg in estimate_messages(stamp, est, live, self.values['marker_force_scale'],
                                            markers_too=self.pub_markers.get_subscription_count() > 0,
                                            reuse_path=self._path_msg):
            pubs[topic].publish(msg)            # serialised here, so the Path object can be refilled
            if topic == 'prb/shape':
                self._path_msg = msg

    # -- diagnostics -------------------------------------------------------------------------------
    def diagnose(self, st) -> None:
        now = self._now()
        ages = {'field': finite_age(now, self.field_rx), 'field_gradient': finite_age(now, self.gradient_rx),
                'constraints': finite_age(now, self.constraints_rx)}
        if self.values['mode'] in ('tracked_shape', 'fused'):
            ages['tracked_shape'] = finite_age(now, self.shape_rx)
        for k, a in ages.items():
            st.add(f'{k}_age_s', 'never' if a == float('inf') else f'{a:.3f}')
        st.add('estimates', self.n_estimates)
        st.add('not_converged', self.n_failed)
        st.add('rejected_inputs', self.n_rejected)
        st.add('coalesced_inputs', self.worker.coalesced)
        st.add('rate_hz', self.rate.rate(now))
        st.add('solve_time_ms_last', self.solve_ms.last)
        st.add('solve_time_ms_mean', self.solve_ms.mean())
        st.add('solve_time_ms_max', self.solve_ms.max())
        st.add('iterations', self.last_iterations)
        st.add('residual', self.last_residual)
        if getattr(self, 'last_cost', None) is not None:
            st.add('fused_cost', self.last_cost)            # ½Σe²: ~ half the number of measurements
        st.summary(OK, 'estimating')
        ok, why = self.live.ready
        if not ok:
            st.merge_summary(WARN, why)
        if ages['field'] == float('inf'):
            st.merge_summary(STALE if ok else WARN, 'no field received yet')
        elif ages['field'] > self.values['field_timeout']:
            st.merge_summary(WARN, f'field is stale ({ages["field"]:.2f} s old)')
        if self.last_error:
            st.merge_summary(self.last_error_level, self.last_error)

    def _worker_error(self, exc: Exception) -> None:
        self.n_failed += 1
        self.last_error, self.last_error_level = f'estimate failed: {type(exc).__name__}: {exc}', ERROR
        self.get_logger().error(self.last_error, throttle_duration_sec=2.0)

    def on_shutdown(self) -> None:
        self.worker.stop()


def main(args=None) -> int:
    return run_node(EstimatorNode, args)


if __name__ == '__main__':
    raise SystemExit(main())
