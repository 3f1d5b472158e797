"""The tip controller without ROS: feed-forward from inverse statics plus feedback on the
measured tip, with field magnitude and rate limits and a hold when the measurement goes stale.
Time is passed in (seconds, any monotonic clock), frames are the manipulator's base frame;
tip_controller_node is the thin ROS glue around it.

Feed-forward: B_ff = inverse_statics(target + v̂ t_lead): the model field for the target, led by
the estimated target velocity v̂ to make up for the actuation latency (coils, rig, camera) when
the target moves; v̂ is a low-pass estimate from successive targets and is reset by a jump
faster than `max_target_speed` (a step is commanded as a step). t_lead is `target_lead`, or with
`adaptive_lead` the latency the predictor estimates from the measured motion (below).

Feedback (J⁺: damped least-squares inverse of ∂tip/∂B at the feed-forward equilibrium; it acts
only in the range of ∂tip/∂B, so an error normal to the reachable surface, which no field can
remove, moves nothing), once per measurement k observed at t_k:
- 'predictor' (default; a Smith predictor / disturbance observer): the model tip p̂ of the field
  that was commanded `actuation_delay` before t_k (± `delay_spread`: of the commands in that
  window, the one whose model tip is closest to the measurement, as the latency varies) is
  compared with the measurement, and the model error is low-pass filtered,
  d̂ ← d̂ + min(1, k_i Δt)(p_k − p̂ − d̂); the command is B = B_ff − J⁺ d̂. In steady state
  p = p̂ + d̂ = target. The loop latency is inside the prediction, so a step does not wind the
  correction up while the rig has not yet moved. The latency itself is estimated over the same
  window by matching the measured tip displacement between observations with the predicted one
  (a static model error cancels in the difference).
- 'integral': ΔB_i ← ΔB_i + k_i Δt J⁺ (target(t_k) − p_k) and B = B_ff + ΔB_i, with
  conditional integration at the magnitude and rate limits (also works without feed-forward).
Both add k_p J⁺ (target(t_k) − p_k); comparing a measurement with the target of its own
observation time keeps the pipeline latency out of the error.

Then B is clipped to |B| ≤ B_max and rate limited (|ΔB| ≤ max_field_rate Δt). With the
measurement older than `stale_timeout` the last command is held unchanged (no feedback, no
feed-forward update) for `max_hold` s (0: indefinitely), after which no command is given (the
coils' own watchdog then zeroes them).
"""
from __future__ import annotations

import collections
import math
import time
from dataclasses import dataclass, field

import numpy as np

from prb_estimator.control.tip import InverseResult, TipStatics, damped_pinv, inverse_statics


FEEDBACK = ('predictor', 'integral', 'none')


@dataclass
class ControllerSettings:
    b_max: float = 0.02             # T, largest |B| commanded
    max_field_rate: float = 0.02    # T/s, largest |dB/dt| of the command (0: unlimited)
    feedback: str = 'predictor'     # 'predictor', 'integral' or 'none'
    ki: float = 0.5                 # 1/s, feedback gain (inverse time constant)
    kp: float = 0.0                 # proportional gain (fraction of the error corrected at once)
    stale_timeout: float = 0.5      # s, a measurement older than this is stale: hold
    max_hold: float = 0.0           # s, stop commanding after holding this long (0: hold indefinitely)
    tolerance: float = 2e-4         # m, a target whose model tip is farther is unreachable
    damping: float = 0.05           # J⁺ damping, fraction of the largest singular value
    integral_limit: float = 0.01    # T, largest |ΔB_i| ('integral')
    max_correction: float = 0.005   # m, largest |d̂| ('predictor')
    actuation_delay: float = 0.0    # s, command → tip motion latency ('predictor')
    delay_spread: float = 0.0       # s, ± uncertainty of that latency ('predictor')
    adaptive_lead: bool = False     # lead by the estimated delay (target_lead until there is one)
    max_dt: float = 0.2             # s, longest integration interval per measurement
    feedforward: bool = True        # False: feedback only (around the last field)
    retarget_distance: float = 1e-6  # m, a target closer than this to the last one is not re-solved
    target_lead: float = 0.0        # s, feed-forward lead on the target velocity (actuation latency)
    velocity_filter: float = 0.3    # s, time constant of the target velocity estimate
    max_target_speed: float = 0.02  # m/s, a faster target change is a jump (velocity estimate reset)

    def validate(self) -> None:
        for name in ('b_max', 'stale_timeout', 'tolerance', 'max_dt'):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f'{name} must be positive, got {v}')
        if self.feedback not in FEEDBACK:
            raise ValueError(f'feedback must be one of {FEEDBACK}, got {self.feedback!r}')
        if self.feedback == 'predictor' and not self.feedforward:
            raise ValueError("feedback 'predictor' needs the feed-forward (use 'integral' without it)")
        for name in ('max_field_rate', 'ki', 'kp', 'max_hold', 'damping', 'integral_limit', 'retarget_distance',
                     'target_lead', 'velocity_filter', 'max_target_speed', 'max_correction', 'actuation_delay', 'delay_spread'):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f'{name} must be ≥ 0, got {v}')


@dataclass
class Command:
    field: np.ndarray              # (3,) T, base frame
    state: str                     # 'tracking', 'holding', ...
    limited: bool                  # |B| clipped at b_max
    rate_limited: bool


@dataclass
class ControllerState:
    """What diagnostics report (a snapshot)."""

    state: str = 'waiting for target'
    error: np.ndarray = field(default_factory=lambda: np.full(3, np.nan))     # target − measured, m
    feedforward: InverseResult | None = None
    integral: np.ndarray = field(default_factory=lambda: np.zeros(3))          # T ('integral')
    disturbance: np.ndarray = field(default_factory=lambda: np.zeros(3))       # m, d̂ ('predictor')
    predicted: np.ndarray = field(default_factory=lambda: np.full(3, np.nan))  # m, p̂ of the last measurement
    command: np.ndarray | None = None
    measurement_age: float = math.inf
    magnitude_limited: bool = False
    rate_limited: bool = False
    holding_since: float | None = None
    measurements: int = 0
    targets: int = 0
    ff_solves: int = 0
    ff_time_s: float = math.nan
    target_velocity: np.ndarray = field(default_factory=lambda: np.zeros(3))   # m/s
    ff_rejected: int = 0           # feed-forward solves not used (no or an unstable equilibrium)
    ff_message: str = ''
    ff_ok: bool = True             # the last feed-forward solve was used
    delay_estimate: float = math.nan   # s, actuation delay dated from the measured motion ('predictor')


class TipController:
    def __init__(self, statics: TipStatics, settings: ControllerSettings | None = None,
                 gradient=None, force=None):
        self.statics = statics
        self.s = settings or ControllerSettings()
        self.s.validate()
        self.gradient = None if gradient is None else np.asarray(gradient, dtype=float)
        self.force = None if force is None else np.asarray(force, dtype=float)
        self.st = ControllerState()
        self.target = None             # (3,) m
        self._targets = collections.deque(maxlen=400)    # (time, target) history
        self._ff_target = None
        self._meas = None              # (p, receipt time, observation time)
        self._meas_used = None         # observation time of the last measurement integrated
        self._pinv = None
        self._t_out = None
        self._history = collections.deque(maxlen=2000)   # [time, command, model tip or None] (predictor)
        self._prev_obs = None                            # (tip, time) of the last measurement used
        self._delay_cost, self._delay_updates = None, 0

    # -- inputs -------------------------------------------------------------------------------
    def set_target(self, p, now: float) -> None:
        """A new target (m) at time `now`; updates the target velocity estimate."""
        p = np.asarray(p, dtype=float)
        if p.shape != (3,) or not np.all(np.isfinite(p)):
            raise ValueError('target must be three finite values (m)')
        now = float(now)
        if self._targets:
            t_last, p_last = self._targets[-1]
            dt = now - t_last
            if dt > 0:
                v = (p - p_last) / dt
                if np.linalg.norm(v) > self.s.max_target_speed:
                    self.st.target_velocity = np.zeros(3)             # a jump, not a motion
                else:
                    a = min(1.0, dt / self.s.velocity_filter) if self.s.velocity_filter > 0 else 1.0
                    self.st.target_velocity = self.st.target_velocity + a * (v - self.st.target_velocity)
        self.target = p
        self._targets.append((now, p))
        self.st.targets += 1

    def target_at(self, t: float) -> np.ndarray:
        """The target that was active at time t (the latest one if t is older than the history)."""
        for tk, pk in reversed(self._targets):
            if tk <= t:
                return pk
        return self._targets[0][1] if self._targets else self.target

    def set_measurement(self, p, now: float, observed: float | None = None) -> None:
        """A measured tip (m) received at `now`, observed (the time the tip was there, e.g.
        now − the measurement's latency) at `observed` (default: now)."""
        p = np.asarray(p, dtype=float)
        if p.shape != (3,) or not np.all(np.isfinite(p)):
            raise ValueError('measured tip must be three finite values (m)')
        self._meas = (p, float(now), float(now if observed is None else min(observed, now)))
        self.st.measurements += 1

    def reset(self) -> None:
        """Forget the feedback state and the last command (e.g. after the coils were disabled)."""
        self.st.integral = np.zeros(3)
        self.st.disturbance = np.zeros(3)
        self.st.command = None
        self._t_out = None
        self._history.clear()

    def command_at(self, t: float) -> np.ndarray:
        """The field commanded at time t (zero before the first command)."""
        entry = self._entry_at(t)
        return np.zeros(3) if entry is None else entry[1]

    def _entry_at(self, t: float):
        for entry in reversed(self._history):
            if entry[0] <= t:
                return entry
        return None

    def _zero_entry(self):
        if not hasattr(self, '_zero'):
            self._zero = [-math.inf, np.zeros(3), None]
        return self._zero

    def _model_tip(self, entry):
        """The model tip of a history entry (cached); None without a model equilibrium."""
        if entry[2] is None:
            try:
                entry[2] = self.statics.tip(entry[1], self.gradient, self.force)
            except ValueError:
                return None
        return entry[2]

    def _delay_grid(self) -> np.ndarray:
        s = self.s
        n = 1 if s.delay_spread <= 0 else 17
        return np.maximum(0.0, np.linspace(s.actuation_delay - s.delay_spread, s.actuation_delay + s.delay_spread, n))

    def predicted_tip(self, p_meas: np.ndarray, t_obs: float):
        """The model tip of the command that produced the tip observed at t_obs: among the commands
        issued actuation_delay ± delay_spread earlier (the latency is not known exactly), the one
        whose model tip is closest to the measurement; once the delay is estimated, only within
        0.1 s of the estimate. None when the model has no equilibrium."""
        best, best_d = None, math.inf
        grid = self._delay_grid()
        if not math.isnan(self.st.delay_estimate):          # dated: search only near the estimate
            near = grid[np.abs(grid - self.st.delay_estimate) <= 0.1 + 1e-9]
            grid = near if near.size else grid
        for tau in grid:
            tip = self._model_tip(self._entry_at(t_obs - tau) or self._zero_entry())
            if tip is not None:
                d = float(np.linalg.norm(p_meas - tip))
                if d < best_d:
                    best, best_d = tip, d
        return best

    def _estimate_delay(self, p_meas: np.ndarray, t_obs: float, p_prev: np.ndarray, t_prev: float) -> None:
        """Date the motion: the latency τ over the grid whose predicted tip displacement between two
        observations, p̂(t_k − τ) − p̂(t_k−1 − τ), best matches the measured one (a static model
        error cancels in the difference); the squared mismatch is averaged per τ with forgetting and
        its minimum is the estimate. Only updates while the commands change within the window."""
        grid = self._delay_grid()
        if grid.size < 2 or t_obs <= t_prev:
            return
        dp = p_meas - p_prev
        pred = []
        for tau in grid:
            a = self._model_tip(self._entry_at(t_obs - tau) or self._zero_entry())
            b = self._model_tip(self._entry_at(t_prev - tau) or self._zero_entry())
            if a is None or b is None:
                return
            pred.append(a - b)
        pred = np.array(pred)
        if np.ptp(pred, axis=0).max() < 1e-6:            # nothing moved differently across the window
            return
        cost = np.sum((pred - dp) ** 2, axis=1)
        if self._delay_cost is None or self._delay_cost.shape != cost.shape:
            self._delay_cost = cost
        else:
            self._delay_cost = 0.9 * self._delay_cost + 0.1 * cost
        self._delay_updates += 1
        if self._delay_updates >= 5:
            self.st.delay_estimate = float(grid[int(np.argmin(self._delay_cost))])

    # -- the loop -----------------------------------------------------------------------------
    def _feedforward(self) -> None:
        """Re-solve the inverse statics when the (led) target moved (warm from the last solution)."""
        lead = self.s.target_lead
        if self.s.adaptive_lead and not math.isnan(self.st.delay_estimate):
            lead = self.st.delay_estimate
        goal = self.target + lead * self.st.target_velocity
        if self._ff_target is not None and np.linalg.norm(goal - self._ff_target) <= self.s.retarget_distance:
            return
        last = self.st.feedforward
        field0 = last.field if last is not None and np.all(np.isfinite(last.tip)) else None
        t0 = time.perf_counter()
        res = inverse_statics(self.statics, goal, self.s.b_max, gradient=self.gradient, force=self.force,
                              field0=field0, tolerance=self.s.tolerance)
        self.st.ff_time_s = time.perf_counter() - t0
        self.st.ff_solves += 1
        self._ff_target = goal.copy()
        if res.jacobian is None or not res.stable:     # no (stable) equilibrium: keep the last feed-forward
            self.st.ff_rejected += 1
            self.st.ff_message = res.message or 'no equilibrium'
            self.st.ff_ok = False
            return
        self.st.ff_message, self.st.ff_ok = res.message, True
        self.st.feedforward = res
        self._pinv = damped_pinv(res.jacobian.d_field, self.s.damping)

    def update(self, now: float) -> Command | None:
        """The command for time `now`, or None when there is nothing to command."""
        st, s = self.st, self.s
        if self.target is None:
            st.state = 'waiting for target'
            return None
        if self._meas is None:
            st.state = 'waiting for measurement'
            return None
        p_meas, t_meas, t_obs = self._meas
        st.measurement_age = max(0.0, now - t_meas)
        if st.measurement_age > s.stale_timeout:
            if st.command is None:
                st.state = 'measurement stale: no field commanded yet'
                return None
            if st.holding_since is None:
                st.holding_since = now
            if s.max_hold > 0 and now - st.holding_since > s.max_hold:
                st.state = f'measurement lost for > {s.max_hold:g} s: command stopped'
                return None
            st.state = f'measurement stale ({st.measurement_age:.2f} s): holding the field'
            self._t_out = now
            return Command(st.command.copy(), 'holding', st.magnitude_limited, False)
        st.holding_since = None
        if s.feedforward:
            self._feedforward()
        new_meas = self._meas_used != t_obs
        if self._pinv is None or (not s.feedforward and new_meas):   # feedback only: linearise at the command
            B0 = np.zeros(3) if st.command is None else st.command
            try:
                jac = self.statics.jacobian(B0, self.gradient, self.force)
            except ValueError:
                st.state = 'no model equilibrium at the present field'
                return None
            self._pinv = damped_pinv(jac.d_field, s.damping)
        B_ff = st.feedforward.field if (s.feedforward and st.feedforward is not None) else np.zeros(3)
        e = self.target_at(t_obs) - p_meas
        st.error = e
        dt = 0.0 if (self._meas_used is None or not new_meas) else min(s.max_dt, max(0.0, t_obs - self._meas_used))
        if new_meas:
            self._meas_used = t_obs
        integral = st.integral
        if s.feedback == 'predictor' and new_meas:
            if self._prev_obs is not None:
                self._estimate_delay(p_meas, t_obs, *self._prev_obs)
            self._prev_obs = (p_meas, t_obs)
            p_hat = self.predicted_tip(p_meas, t_obs)   # None: no model equilibrium, skip this update
            if p_hat is not None:
                st.predicted = p_hat
                a = min(1.0, s.ki * dt)
                d = st.disturbance + a * (p_meas - p_hat - st.disturbance)
                n = float(np.linalg.norm(d))
                st.disturbance = d * (s.max_correction / n) if n > s.max_correction else d
        elif s.feedback == 'integral' and new_meas and not st.rate_limited:   # conditional integration
            integral = st.integral + s.ki * dt * (self._pinv @ e)
            n = float(np.linalg.norm(integral))
            if n > s.integral_limit:
                integral *= s.integral_limit / n
        fb = s.kp * (self._pinv @ e)
        if s.feedback == 'predictor':
            fb = fb - self._pinv @ st.disturbance
        wanted = B_ff + integral + fb
        n = float(np.linalg.norm(wanted))
        limited = n > s.b_max
        if limited:
            # conditional integration: keep the integrator where it was if this step pushes further out
            if new_meas and np.linalg.norm(B_ff + integral) > np.linalg.norm(B_ff + st.integral):
                integral = st.integral
            wanted = B_ff + integral + fb
            n = float(np.linalg.norm(wanted))
            wanted = wanted * (s.b_max / n) if n > s.b_max else wanted
        st.integral = integral
        out = wanted
        rate_limited = False
        if st.command is not None and s.max_field_rate > 0:
            dt_out = max(0.0, now - (self._t_out if self._t_out is not None else now))
            step = wanted - st.command
            allowed = s.max_field_rate * dt_out
            big = float(np.linalg.norm(step))
            if big > allowed:
                out = st.command + step * (allowed / big) if big > 0 else st.command
                rate_limited = True
        elif st.command is None and s.max_field_rate > 0:
            # the first command starts from zero field and ramps
            out = np.zeros(3)
            rate_limited = bool(np.any(wanted))
        self._t_out = now
        st.command = out.copy()
        last = self._history[-1] if self._history else None
        if last is None or not np.array_equal(last[1], st.command):   # an unchanged command keeps its entry
            self._history.append([now, st.command, None])
        st.magnitude_limited, st.rate_limited = limited, rate_limited
        ff = st.feedforward
        st.state = 'tracking' if ff is None or ff.reachable else 'tracking (target unreachable: closest point)'
        return Command(out, 'tracking', limited, rate_limited)
