"""
Managed (lifecycle) driver nodes: the ROS 2 managed-node state machine for the drivers.

The state machine of ROS 2 managed nodes (REP 2001 style:
unconfigured → inactive → active and back, shutdown from any state, on_error to a safe state) for
the hardware drivers, with rclpy.lifecycle's standard services `<node>/change_state`,
`<node>/get_state`, `<node>/get_available_states`, `<node>/get_available_transitions` and the
`<node>/transition_event` topic.

A driver subclasses :class:`ManagedDriver` and fills in five steps, each with no rclpy
lifecycle details:

- ``configure_device()``: load and validate the model, open the port. Raise
  :class:`ConfigureError` (or ValueError / OSError) with the reason: the transition fails, the
  node returns to unconfigured, the reason is logged and shown on /diagnostics; the node stays up.
- ``activate_device()`` / ``deactivate_device()``: start and stop streaming or commanding
  (deactivate of the coils publishes zero currents first).
- ``cleanup_device()``: release what configure took (close the port).
- ``make_safe()``: called on shutdown from any state, on error and before the process exits:
  leave the hardware safe (zero currents, port closed). Must be idempotent.

Parameters are declared in the constructor (so they can be read and set in every state) from the
node's schema, which must have ``start_active``: true brings the node up to active at start (the
standalone convenience), false leaves it unconfigured for a lifecycle manager (recommended on a
real rig). ``lifecycle_summary(st)`` puts the lifecycle state into a diagnostics status.

Any process on the domain may call these services (there is no access control without DDS
security), so every request gets an answer and none ends the node: a transition that is not one
of the current state's (activate while unconfigured, cleanup while active, an unknown label or id,
an internal transition such as transition_success) is answered ``success: false`` and the node
stays in its state; so is every service the driver creates (its own, e.g. ``enable`` and
``tare``, and rclpy's parameter services) whose callback raises. Each refusal is logged (throttled
per kind) and counted on /diagnostics with its reason (``refused_requests``,
``last_refused_request``).
"""
from __future__ import annotations

import time

from lifecycle_msgs.msg import Transition
from rclpy.lifecycle import LifecycleNode, LifecycleState, TransitionCallbackReturn

from prb_estimator.core.diagnostics import ERROR, OK, WARN, RejectionLog
from prb_estimator.ros.parameters import declare_schema
from prb_estimator.ros.qos_watch import watch_qos

UNCONFIGURED, INACTIVE, ACTIVE, FINALIZED = 'unconfigured', 'inactive', 'active', 'finalized'

# the transitions a change_state request may ask for (lifecycle_msgs/Transition ids): the
# primary ones; the transition_success / _failure / _error ones end a transition inside the node
REQUESTABLE = (Transition.TRANSITION_CONFIGURE, Transition.TRANSITION_CLEANUP,
               Transition.TRANSITION_ACTIVATE, Transition.TRANSITION_DEACTIVATE,
               Transition.TRANSITION_UNCONFIGURED_SHUTDOWN,
               Transition.TRANSITION_INACTIVE_SHUTDOWN, Transition.TRANSITION_ACTIVE_SHUTDOWN)


class ConfigureError(Exception):
    """Raised when configure cannot load the model or open the device; the message says why."""


class ManagedDriver(LifecycleNode):
    """Lifecycle glue shared by coil_field_node, k3d40_node and stereo_tracker_node."""

    def __init__(self, node_name: str, schema, **kw):
        # (create_service, below, needs it while Node.__init__ makes the parameter services)
        self.refusals = RejectionLog(hold=5.0, log_period=1.0)
        self.last_refusal = ''
        super().__init__(node_name, **kw)
        self._guard_lifecycle_services()
        watch_qos(self)                 # qos_overrides.* parameters, incompatible-QoS diagnostics
        self.values = declare_schema(self, schema)
        self.lifecycle = UNCONFIGURED
        self.lifecycle_failure = ''          # reason of the last failed transition ('' = none)
        self._error_pending = ''             # fail_active's reason, until on_error has run

    # ----------------------------------------------------------------- the steps a driver fills in
    def configure_device(self) -> None:
        pass

    def activate_device(self) -> None:
        pass

    def deactivate_device(self) -> None:
        pass

    def cleanup_device(self) -> None:
        pass

    def make_safe(self) -> None:
        pass

    # ------------------------------------------------------------------ start-up and exit
    def bring_up(self) -> None:
        """End of the constructor: configure and activate when ``start_active`` is set."""
        if self.values.get('start_active', True):
            if self.trigger_configure() == TransitionCallbackReturn.SUCCESS:
                self.trigger_activate()

    def before_exit(self) -> None:
        """
        Run the shutdown transition: run_node's last call before the node is destroyed.

        The shutdown transition is safe from any state; once finalized, make_safe runs again.
        """
        if self.lifecycle != FINALIZED:
            try:
                self.trigger_shutdown()
            except Exception:  # noqa: BLE001 - e.g. a transition in progress; be safe regardless
                pass
        self.make_safe()

    @property
    def active(self) -> bool:
        return self.lifecycle == ACTIVE

    # ------------------------------------------------------------------ requests from anyone
    def refuse(self, kind: str, reason: str, level: int = WARN) -> None:
        """
        Note a refused request: counted and shown on /diagnostics, logged (throttled per kind).

        `kind` is a short stable key (e.g. 'change_state'), `reason` the one-line text.
        """
        self.last_refusal = reason
        line = self.refusals.record(kind, reason, level, time.monotonic())
        if line is not None:
            log = self.get_logger()
            (log.error if level >= ERROR else log.warning)(line)

    def _answering(self, name: str, callback):
        """
        Wrap the service callback `callback` so that every request gets an answer.

        A request the callback raises on is answered with the response as it stands
        (``success: false`` and the reason in ``message`` where the type has them); the node
        goes on.
        """
        def answer(request, response):
            try:
                return callback(request, response)
            except Exception as exc:  # noqa: BLE001 - a request must never end the node
                reason = f'{name}: request failed: {type(exc).__name__}: {exc}'
                self.refuse(f'service.{name.strip("/")}', reason, ERROR)
                if hasattr(response, 'success'):
                    response.success = False
                if hasattr(response, 'message'):
                    response.message = reason
                return response
        return answer

    def create_service(self, srv_type, srv_name, callback, **kw):
        """Create a service as rclpy does, whose requests are always answered (_answering)."""
        return super().create_service(srv_type, srv_name, self._answering(srv_name, callback),
                                      **kw)

    def _guard_lifecycle_services(self) -> None:
        """
        Answer every lifecycle request; change_state refuses what the current state cannot do.

        rclpy's change_state runs a transition given by id without checking it against the
        current state and raises (ending the process) for one that is not registered there.
        (Private members of the pinned rclpy: the lifecycle services `_service_*` and the
        `_state_machine`.)
        """
        change = self._service_change_state
        change.callback = self._answering(change.srv_name, self._on_change_state)
        for srv in (self._service_get_state, self._service_get_available_states,
                    self._service_get_available_transitions,
                    self._service_get_transition_graph):
            srv.callback = self._answering(srv.srv_name, srv.callback)

    def requestable_transition(self, transition) -> tuple[int | None, str]:
        """
        Return the id of the transition a change_state request asks for, or None and why not.

        By label when it has one (as rclpy does), else by id; only the primary transitions
        (REQUESTABLE) that start from the current state.
        """
        _, state = self._state_machine.current_state
        available = {tid: label for tid, label, *_ in self._state_machine.available_transitions
                     if tid in REQUESTABLE}
        label = str(transition.label)
        if label:
            match = [tid for tid, lab in available.items() if lab == label]
            asked = repr(label)
        else:
            match = [tid for tid in available if tid == transition.id]
            asked = f'id {transition.id}'
        if match:
            return match[0], ''
        allowed = ', '.join(f'{lab} (id {tid})' for tid, lab in sorted(available.items()))
        return None, (f'transition {asked} refused: not a transition from state {state!r} '
                      f'(available: {allowed or "none"})')

    def _on_change_state(self, request, response):
        """Serve `<node>/change_state`: run a transition of the current state, else refuse it."""
        tid, why = self.requestable_transition(request.transition)
        if tid is None:
            self.refuse('change_state', why)
            response.success = False
            return response
        trigger = {Transition.TRANSITION_CONFIGURE: self.trigger_configure,
                   Transition.TRANSITION_CLEANUP: self.trigger_cleanup,
                   Transition.TRANSITION_ACTIVATE: self.trigger_activate,
                   Transition.TRANSITION_DEACTIVATE: self.trigger_deactivate}.get(
                       tid, self.trigger_shutdown)
        response.success = trigger() == TransitionCallbackReturn.SUCCESS
        return response

    def lifecycle_summary(self, st) -> bool:
        """
        Add the lifecycle state to a diagnostics status; return True when active.

        The summary is set here when the node is not active (ERROR with the reason after a failed
        configure); when active the caller goes on with its own summary.
        """
        st.add('lifecycle_state', self.lifecycle)
        if self.lifecycle_failure:
            st.add('lifecycle_failure', self.lifecycle_failure)
        st.add('refused_requests', self.refusals.total)
        if self.last_refusal:
            st.add('last_refused_request', self.last_refusal)
        if self.lifecycle == ACTIVE:
            return True
        if self.lifecycle == UNCONFIGURED and self.lifecycle_failure:
            st.summary(ERROR, f'unconfigured: {self.lifecycle_failure}')
        elif self.lifecycle == UNCONFIGURED:
            st.summary(OK, 'unconfigured (waiting for the configure transition)')
        elif self.lifecycle == INACTIVE:
            st.summary(OK, 'inactive (configured; waiting for the activate transition)')
        else:
            st.summary(WARN, f'{self.lifecycle}')
        return False

    # ---------------------------------------------------------------- rclpy's transition callbacks
    def _fail(self, transition: str, exc: Exception) -> None:
        self.lifecycle_failure = f'{transition} failed: {exc}'
        self.get_logger().error(self.lifecycle_failure)

    def on_configure(self, state: LifecycleState) -> TransitionCallbackReturn:
        try:
            self.configure_device()
        except (ConfigureError, ValueError, OSError) as exc:
            self._fail('configure', exc)
            try:
                self.cleanup_device()          # release whatever was taken before the failure
            except Exception:  # noqa: BLE001
                pass
            return TransitionCallbackReturn.FAILURE
        self.lifecycle, self.lifecycle_failure = INACTIVE, ''
        self.get_logger().info('configured (inactive)')
        return TransitionCallbackReturn.SUCCESS

    def on_activate(self, state: LifecycleState) -> TransitionCallbackReturn:
        try:
            self.activate_device()
        except (ConfigureError, ValueError, OSError) as exc:
            self._fail('activate', exc)
            self.deactivate_device()
            return TransitionCallbackReturn.FAILURE
        self.lifecycle, self.lifecycle_failure = ACTIVE, ''
        self.get_logger().info('active')
        return super().on_activate(state)

    def on_deactivate(self, state: LifecycleState) -> TransitionCallbackReturn:
        self.lifecycle = INACTIVE             # first: no tick may drive or publish any more
        self.deactivate_device()
        if self._error_pending:               # fail_active: on to on_error (ErrorProcessing)
            return TransitionCallbackReturn.ERROR
        self.get_logger().info('deactivated (inactive)')
        return super().on_deactivate(state)

    def on_cleanup(self, state: LifecycleState) -> TransitionCallbackReturn:
        self.cleanup_device()
        self.lifecycle = UNCONFIGURED
        self.get_logger().info('cleaned up (unconfigured)')
        return TransitionCallbackReturn.SUCCESS

    def on_shutdown(self, state: LifecycleState) -> TransitionCallbackReturn:
        was = self.lifecycle
        self.lifecycle = FINALIZED
        self.make_safe()
        if was != UNCONFIGURED:
            try:
                self.cleanup_device()
            except Exception as exc:  # noqa: BLE001 - shutting down: report, never raise
                self.get_logger().error(f'cleanup at shutdown failed: {exc}')
        return TransitionCallbackReturn.SUCCESS

    def on_error(self, state: LifecycleState) -> TransitionCallbackReturn:
        """
        Make the hardware safe and release it after a transition callback raised.

        The node goes back to unconfigured.
        """
        self.lifecycle = UNCONFIGURED
        self.lifecycle_failure = (self._error_pending or self.lifecycle_failure
                                  or f'error in state {state.label}')
        self._error_pending = ''
        self.get_logger().error(f'{self.lifecycle_failure}: made safe, back to unconfigured')
        self.make_safe()
        try:
            self.cleanup_device()
        except Exception:  # noqa: BLE001
            pass
        return TransitionCallbackReturn.SUCCESS

    def fail_active(self, reason: str) -> None:
        """
        Leave the active state on an error (e.g. the device vanished for good).

        An error while active (e.g. the device vanished for good): made safe at once, then the
        deactivate transition ends in ERROR, so the state machine goes through on_error (safe
        state, device released) to unconfigured. Call from an executor callback.
        """
        self.make_safe()
        if self.lifecycle != ACTIVE:
            return
        self._error_pending = reason
        self.get_logger().error(reason)
        self.trigger_deactivate()
