"""
estimator_node: field and constraint topics → PRB shape and contact wrenches (docs/interfaces.md).

A thin adapter over :class:`prb_estimator.core.estimation.session.EstimatorSession` (which owns
frames, staleness, rejection rules, mode and reconfiguration): messages go in through
msg_adapters.estimate.FEED, as in `prb bag replay`. Estimates run on the executor's thread, always
for the newest field: the field's callback only keeps its bytes (replacing any field still
waiting) and wakes the estimate (a timer's callback). However fast
fields come, at most one estimate waits among the executor's other work (services, parameters,
diagnostics, SIGINT), each taking its turn: an executor that queues an event per message (the
EventsExecutor) would otherwise queue fields faster than they are estimated, and everything else
behind them.

Which fields were estimated thus depends on timing, and each solve starts from the previous
solution: after each field it takes the node publishes what that estimate used on
`prb/estimate_inputs` (msg_adapters.estimate_inputs: the field, the gradient, the stamps of the
constraints and the tracked shape, the outcome, the parameters in effect), so that `prb bag
replay` estimates the same fields in the same order with the same inputs.

The node estimates only once its compiled kernels are warm (prb_estimator.core.compiled): at
start a thread of its own compiles them or loads them from numba's cache while the executor
serves everything else; until then a field is answered by a `kernels_warming` rejection (recorded
on `prb/estimate_inputs` as not estimated) and the diagnostics say so. A warm-up that fails
leaves the node refusing every field (`kernels_failed`, ERROR).
"""
from __future__ import annotations

import threading
import time

from geometry_msgs.msg import PointStamped, PoseArray, PoseStamped, Vector3Stamped, WrenchStamped
from nav_msgs.msg import Path
from rcl_interfaces.msg import SetParametersResult
from rclpy.node import Node
from rclpy.qos import (DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy,
                       qos_profile_sensor_data)
from sensor_msgs.msg import MagneticField
from std_msgs.msg import Float64MultiArray
from std_srvs.srv import Trigger
from visualization_msgs.msg import MarkerArray

from msg_adapters import estimate_inputs as record, serialized
from msg_adapters.estimate import (FEED, MARKERS_TOPIC, EstimateMessages, contact_topic,
                                   covariance_topic, feed_field_cdr, feed_tracked_shape_cdr)
from msg_adapters.time import stamp_to_ns
from prb_estimator.core import compiled
from prb_estimator.core.diagnostics import (ERROR, OK, STALE, WARN, RateMeter, RejectionLog,
                                            Stats)
from prb_estimator.core.parameters.schema import ParameterError
from prb_estimator.ros.diagnostics import DiagnosticsPublisher
from prb_estimator.ros.executors import ESTIMATOR_EXECUTOR
from prb_estimator.ros.node_runner import run_node
from prb_estimator.ros.parameters import declare_schema, merge_parameter_changes
from prb_estimator.ros.qos_watch import watch_qos
from prb_estimator.core.parameters.estimator_node import NOT_MODEL, SCHEMA
from prb_estimator.core.estimation.rejections import Reason, Rejection
from prb_estimator.core.estimation.session import EstimatorSession
from prb_estimator.core.estimation.settings import settings_from_values

RELIABLE = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE,
                      history=HistoryPolicy.KEEP_LAST)
# the newest field only: a field arriving during an estimate replaces the one still waiting
FIELD_QOS = QoSProfile(depth=1, reliability=ReliabilityPolicy.BEST_EFFORT,
                       durability=DurabilityPolicy.VOLATILE, history=HistoryPolicy.KEEP_LAST)
LATCHED = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL, history=HistoryPolicy.KEEP_LAST)

PARAMS = SCHEMA.params
# s a rejection keeps the summary at its level after the newest one of its reason
REJECTION_HOLD = 5.0
MODEL_KEYS = set(SCHEMA.names) - NOT_MODEL
# the compiled kernels' state (EstimatorNode.kernels: (state, seconds or the failure's text))
WARMING, WARM, FAILED = 'warming', 'warm', 'failed'
# reasons the diagnostics' summary states itself (not held there as rejections)
KERNEL_REASONS = {Reason.KERNELS_WARMING.code, Reason.KERNELS_FAILED.code}


class EstimatorNode(Node):
    def __init__(self):
        super().__init__('estimator_node')
        watch_qos(self)                 # qos_overrides.* parameters, incompatible-QoS diagnostics
        self.values = declare_schema(self, SCHEMA)
        self.session = EstimatorSession(self._settings(self.values))
        self.messages = EstimateMessages(self._marker_period(self.values))
        # every reason shown, logged apart
        self.rejections = RejectionLog(hold=REJECTION_HOLD, log_period=2.0)
        self.rate = RateMeter(5.0)
        self.solve_ms = Stats()
        self.last_residual, self.last_iterations = float('nan'), 0
        self.pub_tip_wrench = self.create_publisher(WrenchStamped, 'prb/tip_wrench', RELIABLE)
        self.pub_tip_pose = self.create_publisher(PoseStamped, 'prb/tip_pose', RELIABLE)
        self.pub_shape = self.create_publisher(Path, 'prb/shape', RELIABLE)
        self.pub_markers = self.create_publisher(MarkerArray, 'prb/markers', RELIABLE)
        # what each estimate used (prb bag replay follows it)
        self.pub_inputs = self.create_publisher(Float64MultiArray, record.TOPIC, RELIABLE)
        self._record = record.EstimateInputsWriter()
        self._fields_taken = 0
        self._reconfigurations = 0      # session.reconfigure calls (the warm start restarts)
        # stamps (ns) of the constraints and the tracked shape last accepted
        self._constraints_stamp: int | None = None
        self._tracked_stamp: int | None = None
        self.pub_contacts = []
        self.pub_covariances = []
        self._pubs_by_topic = {}
        self.last_cost = None
        self.last_scales = None         # fused: (stiffness error, field gain, conditioning)
        self._ensure_contact_publishers(len(self.session.config.contact_arc_lengths))
        # max_contacts > 0: every slot's found-contact topics (msg_adapters.estimate
        # .found_contact_messages; read-only: fixed at start)
        self.found_rate, self.search_ms = RateMeter(5.0), Stats()
        self.last_found = None          # the last new shape's FinderUpdate
        self.search_misfits = 0         # searched shapes the model did not fit (their χ² test)
        self._found_pubs = {}
        for i in range(1, int(self.values['max_contacts']) + 1):
            self._found_pubs.update({
                f'prb/found_{i}/wrench': self.create_publisher(
                    WrenchStamped, f'prb/found_{i}/wrench', RELIABLE),
                f'prb/found_{i}/point': self.create_publisher(
                    PointStamped, f'prb/found_{i}/point', RELIABLE),
                f'prb/found_{i}/arc_length': self.create_publisher(
                    Vector3Stamped, f'prb/found_{i}/arc_length', RELIABLE),
                f'prb/found_{i}/state': self.create_publisher(
                    Vector3Stamped, f'prb/found_{i}/state', RELIABLE),
                f'prb/found_{i}/force_covariance': self.create_publisher(
                    Float64MultiArray, f'prb/found_{i}/force_covariance', RELIABLE)})
        # the field arrives at up to 1 kHz: taken as its bytes and read in place (no message
        # object); the newest waits here for the estimate the wake timer runs
        self._field_waiting: tuple[bytes, float] | None = None
        # a zero-period timer, reset per wake (the EventsExecutor has no guard conditions)
        self._wake_estimate = self.create_timer(0.0, self.estimate_newest_field)
        self._wake_estimate.cancel()
        self.create_subscription(MagneticField, 'field', self.on_field, FIELD_QOS, raw=True)
        self.create_subscription(Float64MultiArray, 'field_gradient',
                                 self._feeder('field_gradient'), qos_profile_sensor_data)
        self.create_subscription(PoseArray, 'constraints', self.on_constraints, LATCHED)
        if self.session.mode.uses_tracked_shape:
            # as bytes: an oversized shape is refused by its pose count before it is deserialized
            self.create_subscription(Path, 'tracker/shape', self.on_tracked_shape, RELIABLE,
                                     raw=True)
        self.create_service(Trigger, '~/reset_session_scales', self._on_reset_session_scales)
        self.add_on_set_parameters_callback(self.on_set_parameters)
        self.diag = DiagnosticsPublisher(self, 'prb_estimator', self.values['diagnostics_period'])
        self.diag.add('estimator', self.diagnose)
        self.get_logger().info(f'PRB estimator started: L = {self.values["length"]} m, '
                               f'contacts at {list(self.values["contact_arc_lengths"])} m')
        # the kernels the estimator objects use (each keeps the choice it was built with)
        self.kernels_in_use, self._compiled = compiled.describe(), compiled.active()
        self.kernels: tuple[str, float | str] = (WARMING, '')
        self._warm_thread = None
        if compiled.is_warm():              # the pure path, or warmed in this process before
            self._warm_kernels()
        else:                               # (a daemon: a stop during the warm-up ends it)
            self._warm_thread = threading.Thread(target=self._warm_kernels,
                                                 name='kernels warm-up', daemon=True)
            self._warm_thread.start()

    # -- configuration ----------------------------------------------------------------------------
    @staticmethod
    def _marker_period(values) -> float:
        rate = float(values['marker_rate'])
        return 1.0 / rate if rate > 0 else 0.0

    @staticmethod
    def _settings(values):
        try:
            return settings_from_values(values)
        except ValueError as exc:
            raise ParameterError(str(exc)) from exc

    def on_set_parameters(self, params) -> SetParametersResult:
        """
        Apply every model parameter live.

        The session swaps models between two estimates and the warm start restarts; a value that
        makes no valid model is refused with the reason.
        """
        values, why = merge_parameter_changes(self.values, params, SCHEMA)
        if values is None:
            return SetParametersResult(successful=False, reason=why)
        try:
            settings = self._settings(values)
        except ParameterError as exc:
            return SetParametersResult(successful=False, reason=str(exc))
        old = self.session.settings
        if any(prm.name in MODEL_KEYS for prm in params) or (
                settings.tracked_shape_timeout, settings.limits, settings.time_budget) != (
                old.tracked_shape_timeout, old.limits, old.time_budget):
            self.session.reconfigure(settings)
            self._reconfigurations += 1
        self.values = values
        self.messages.marker_period_ns = int(round(self._marker_period(values) * 1e9))
        return SetParametersResult(successful=True)

    def _ensure_contact_publishers(self, n: int) -> None:
        while len(self.pub_contacts) < n:
            i = len(self.pub_contacts) + 1
            self.pub_contacts.append(self.create_publisher(WrenchStamped, contact_topic(i),
                                                           RELIABLE))
            if self.values['mode'] == 'fused':
                self.pub_covariances.append(
                    self.create_publisher(Float64MultiArray, covariance_topic(i), RELIABLE))

    def _warm_kernels(self) -> None:
        """Compile or load the kernels and run each once (on a thread of its own at start)."""
        try:
            seconds = compiled.warm_up()
        except Exception as exc:        # noqa: BLE001 (numba broken, a kernel failing to build)
            text = compiled.failure_text(exc)
            self.kernels = (FAILED, text)
            if self.context.ok():
                self.get_logger().error(f'kernels: {text}')
            return
        self.kernels = (WARM, seconds)
        if self.context.ok():
            self.get_logger().info(f'kernels: {self.kernels_in_use}'
                                   + (f', warm in {seconds:.1f} s' if self._compiled else ''))

    # -- inputs -----------------------------------------------------------------------------------
    def _now(self) -> float:
        return time.monotonic()

    def _clock_ns(self) -> int:
        """Return the node's clock (sim time with use_sim_time), for the stamp window."""
        return self.get_clock().now().nanoseconds

    def on_field(self, raw: bytes) -> None:
        """Keep this field as the newest (the one waiting is dropped), waking its estimate."""
        self._field_waiting = (raw, self._now())
        self._wake_estimate.reset()

    def estimate_newest_field(self) -> None:
        """
        Estimate for the newest field (the wake timer's callback).

        An unexpected error is reported as a solver failure on /diagnostics and the node goes on
        with the next field.
        """
        self._wake_estimate.cancel()
        field, self._field_waiting = self._field_waiting, None
        if field is None:
            return
        state, info = self.kernels
        if state != WARM:
            self._refuse_cold(*field, state, info)
            return
        try:
            self._process(*field)
        except Exception as exc:        # noqa: BLE001 (never let one field end the node)
            self._log_rejection(self.session.solver_failed('estimate failed: '
                                                           f'{type(exc).__name__}: {exc}'))

    def _refuse_cold(self, raw: bytes, received: float, state: str, info: str) -> None:
        """Answer a field that arrived before the kernels are warm (or after they failed)."""
        stamp = serialized.header_stamp_from_cdr(raw)
        if state == WARMING:
            rej = Rejection(Reason.KERNELS_WARMING,
                            f'field not used: warming up the kernels ({self.kernels_in_use})',
                            'field', stamp)
        else:
            rej = Rejection(Reason.KERNELS_FAILED, f'field not used: {info}', 'field', stamp)
        self.session.received['field'] = received       # (its age on the diagnostics)
        self._log_rejection(rej)
        self._publish_inputs(raw, rej)

    def _feeder(self, name: str):
        feed = FEED[name]

        def callback(msg) -> None:
            self._log_rejection(feed(self.session, msg, self._now(), self._clock_ns()))
        return callback

    def on_constraints(self, msg: PoseArray) -> None:
        """Take the constraints, noting the stamp of the ones in use."""
        rej = FEED['constraints'](self.session, msg, self._now(), self._clock_ns())
        if rej is None:
            self._constraints_stamp = stamp_to_ns(msg.header.stamp)
        self._log_rejection(rej)

    def on_tracked_shape(self, raw: bytes) -> None:
        """Take a tracked shape's bytes (refused by its pose count before it is read)."""
        rej = feed_tracked_shape_cdr(self.session, raw, self._now(), self._clock_ns())
        if rej is None:
            stamp = serialized.header_stamp_from_cdr(raw)
            if stamp is None:           # not plain CDR: the session took it deserialized
                from rclpy.serialization import deserialize_message
                stamp = stamp_to_ns(deserialize_message(bytes(raw), Path).header.stamp)
            self._tracked_stamp = stamp
        self._log_rejection(rej)

    def _log_rejection(self, rej: Rejection | None) -> None:
        if rej is not None:
            line = self.rejections.record(rej.code, rej.text, rej.level, self._now())
            if line is not None:
                self.get_logger().warn(line)

    # -- the solve --------------------------------------------------------------------------------
    def _process(self, raw: bytes, received: float) -> None:
        """One estimate for a field: its serialized bytes and when it was received."""
        res = feed_field_cdr(self.session, raw, received, self._clock_ns())
        est = res.estimate
        if est is not None:
            self.solve_ms.add(est.solve_time * 1e3)
            self.last_residual, self.last_iterations = est.residual, est.iterations
            self.last_cost = getattr(est, 'cost', None)
            if hasattr(est, 'conditioning'):
                self.last_scales = (est.stiffness_error, est.field_gain_error, est.conditioning)
            update = getattr(est, 'update', None)
            if update is not None:          # contact search: a new tracked shape was searched
                self.found_rate.tick(self._now())
                self.search_ms.add(update.seconds * 1e3)
                self.last_found = update
                self.search_misfits += not update.search.fits
        if isinstance(res, Rejection):
            self._log_rejection(res)
            self._publish_inputs(raw, res)
            return
        self._ensure_contact_publishers(len(est.contact_forces))
        self.rate.tick(self._now())
        self._publish(res)
        self._publish_inputs(raw, res)
        self.session.prepare_next()         # off the next field's path: done while no field waits

    def _publish_inputs(self, raw: bytes, res) -> None:
        """
        Publish what the estimate of this field used, after its outputs (prb/estimate_inputs).

        The gradient, constraints and tracked shape are those the session holds once the field is
        estimated: callbacks of this node never run during another, and the session drops a
        stale tracked shape (or refuses the field) before it estimates.
        """
        if isinstance(res, Rejection):
            outcome = {Reason.NOT_CONVERGED: record.NOT_CONVERGED,
                       Reason.SOLVER_BUDGET: record.GIVEN_UP}.get(res.reason,
                                                                  record.NOT_ESTIMATED)
        else:
            outcome = record.PUBLISHED
        try:
            B, frame, stamp = serialized.magnetic_field_from_cdr(raw)
        except ValueError:
            B, frame, stamp = (float('nan'),) * 3, None, 0
        ses = self.session
        snapshot = getattr(self, 'parameter_snapshot', None)
        data = self._record.cdr(
            self._fields_taken, outcome, stamp, B, frame, ses.gradient,
            None if ses.constraints is None else self._constraints_stamp,
            None if ses.tracked is None else self._tracked_stamp,
            self._reconfigurations, snapshot.digest if snapshot is not None else 0)
        self._fields_taken += 1
        self.pub_inputs.publish(data)

    def _publish(self, result) -> None:
        """
        Publish every output of the estimate as serialized bytes (EstimateMessages).

        Each is published raw as soon as it is built; the markers last, only with a subscriber and
        at most at marker_rate.
        """
        pubs = self._pubs_by_topic
        n = len(self.pub_contacts) + len(self.pub_covariances) + 4 + len(self._found_pubs)
        if len(pubs) != n:
            pubs = self._pubs_by_topic = dict(zip(
                (contact_topic(k + 1) for k in range(len(self.pub_contacts))), self.pub_contacts))
            pubs.update(zip((covariance_topic(k + 1) for k in range(len(self.pub_covariances))),
                            self.pub_covariances))
            pubs.update({'prb/tip_wrench': self.pub_tip_wrench, 'prb/tip_pose': self.pub_tip_pose,
                         'prb/shape': self.pub_shape, MARKERS_TOPIC: self.pub_markers})
            pubs.update(self._found_pubs)
        markers_too = self.pub_markers.get_subscription_count() > 0
        for topic, data in self.messages.each_serialized(result, self.values['marker_force_scale'],
                                                         markers_too=markers_too):
            pubs[topic].publish(data)

    def _on_reset_session_scales(self, _request, response):
        """~/reset_session_scales: the carried stiffness error and field gain from their priors."""
        reset = getattr(self.session.mode, 'reset_scales', None)
        if reset is None:
            response.success, response.message = False, (
                f'mode {self.session.mode.name!r} carries no session scales (fused mode does)')
            return response
        reset()
        response.success, response.message = True, 'session scales reset to their priors'
        self.get_logger().info(response.message)
        return response

    # -- diagnostics ------------------------------------------------------------------------------
    def diagnose(self, st) -> None:
        now, ses, c = self._now(), self.session, self.session.counters
        ages = ses.ages(now)
        for k, a in ages.items():
            st.add(f'{k.replace("tracker/shape", "tracked_shape")}_age_s',
                   'never' if a == float('inf') else f'{a:.3f}')
        st.add('estimates', c.estimates)
        st.add('not_converged', c.not_converged)
        st.add('rejected_inputs', c.rejected_inputs)
        # what a test (or an operator) can wait for
        for k, v in c.accepted.items():
            st.add(f'accepted.{k.replace("tracker/shape", "tracked_shape")}', v)
        st.add('rate_hz', self.rate.rate(now))
        st.add('solve_time_ms_last', self.solve_ms.last)
        st.add('solve_time_ms_mean', self.solve_ms.mean())
        st.add('solve_time_ms_max', self.solve_ms.max())
        st.add('iterations', self.last_iterations)
        st.add('residual', self.last_residual)
        if self.last_cost is not None:
            # ½Σe²: ~ half the number of measurements
            st.add('fused_cost', self.last_cost)
        if self.last_scales is not None:
            stiffness, gain, conditioning = self.last_scales
            for key, value in (('stiffness_error', stiffness), ('field_gain_error', gain)):
                st.add(key, 'not estimated' if value is None else f'{value[0]:+.4f}')
                st.add(f'{key}_sigma', 'not estimated' if value is None else f'{value[1]:.4f}')
            st.add('force_conditioning', f'{conditioning:.3g}')
        if self._found_pubs:
            st.add('contact_searches', self.search_ms.count)
            st.add('contact_search_rate_hz', self.found_rate.rate(now))
            st.add('contact_search_ms_mean', self.search_ms.mean())
            st.add('contact_search_ms_max', self.search_ms.max())
            upd = self.last_found
            st.add('contacts_found', 'none yet' if upd is None else
                   sum(not s.empty for s in upd.slots))
            st.add('contact_search_misfits', self.search_misfits)
            if upd is not None:
                st.add('contacts_found_arc_lengths_mm', ', '.join(
                    f'{s.arc_length * 1e3:.1f}' for s in upd.slots if not s.empty) or 'none')
                fit = upd.search
                st.add('contact_search_chi2', f'{fit.chi2:.1f}')
                st.add('contact_search_chi2_limit', f'{fit.chi2_limit:.1f}')
                held = fit.distal_load
                st.add('contact_search_distal_load_mN',
                       'none' if held is None else f'{held["force"] * 1e3:.2f}')
        state, info = self.kernels
        st.add('kernels', self.kernels_in_use)
        st.add('kernels_warm_s', f'{info:.3f}' if state == WARM else state)
        if state == WARM:
            st.summary(OK, 'estimating')
        elif state == WARMING:
            st.summary(WARN, 'warming up the compiled kernels')
        else:
            st.summary(ERROR, info)
        ok, why = ses.ready()
        if not ok:
            st.merge_summary(WARN, why)
        upd = self.last_found
        if upd is not None and not upd.search.fits:
            st.merge_summary(WARN, f'the last tracked shape does not fit the model with the '
                             f'contacts found (χ² {upd.search.chi2:.0f} > '
                             f'{upd.search.chi2_limit:.0f}): they are uncertain beyond their '
                             f'covariance{upd.search.distal_load_note}')
        if ages['field'] == float('inf'):
            st.merge_summary(STALE if ok and state == WARM else WARN, 'no field received yet')
        elif ages['field'] > self.values['field_timeout']:
            st.merge_summary(WARN, f'field is stale ({ages["field"]:.2f} s old)')
        standing = list(ses.standing.values())      # inputs refused and not replaced by a good one
        for rej in standing:
            st.merge_summary(rej.level, rej.text)
        # every reason within the hold
        self.rejections.report(st, now, shown={r.code for r in standing} | KERNEL_REASONS)
        problem = ses.problem
        if problem is not None:
            st.add('last_rejection', problem.code)


def main(args=None) -> int:
    return run_node(EstimatorNode, args, default_executor=ESTIMATOR_EXECUTOR)


if __name__ == '__main__':
    raise SystemExit(main())
