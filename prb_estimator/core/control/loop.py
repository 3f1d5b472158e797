"""
The tip controller without ROS (tip_controller_node is the ROS glue around it).

Holds the settings (ControllerSettings), the feedback modes' errors, the integral with its
anti-windup, the field limits, the "unreachable" watch and the controller (TipController):
feed-forward from inverse statics plus feedback on the measured tip. The control law, the
modes, the anti-windup, the unreachable report and the reasons for the default gains are
explained in docs/control.md. Time is passed in (s, any monotonic clock); positions and fields
are in the manipulator's base frame.
"""
from __future__ import annotations

import collections
import math
import time
from dataclasses import dataclass, field

import numpy as np

from prb_estimator.core.control.tip import InverseResult, TipStatics, damped_pinv, inverse_statics


FEEDBACK = ('predictor', 'integral', 'none')
# s, time constant of the model-error estimate (diagnostics, latency candidate choice)
MODEL_ERROR_FILTER = 1.0


@dataclass
class ControllerSettings:
    """Settings of the tip controller, with units (docs/control.md explains each)."""

    b_max: float = 0.02             # T, largest |B| commanded
    max_field_rate: float = 0.02    # T/s, largest |dB/dt| of the command (0: unlimited)
    feedback: str = 'predictor'     # 'predictor', 'integral' or 'none'
    ki: float = 0.5                 # 1/s, integral gain (inverse time constant)
    kp: float = 0.0                 # proportional gain (fraction of the error corrected at once)
    stale_timeout: float = 0.5      # s, older is stale: hold (or feed-forward only)
    hold_on_stale: bool = True      # stale: hold the field, or (False) feed-forward only
    max_hold: float = 0.0           # s, stop commanding after holding this long (0: never)
    tolerance: float = 2e-4         # m, a larger remaining error (or model miss) is "unreachable"
    damping: float = 0.05           # J⁺ damping, fraction of the largest singular value
    integral_limit: float = 0.01    # T, largest |ΔB|
    actuation_delay: float = 0.0    # s, command → tip motion latency ('predictor')
    delay_spread: float = 0.0       # s, ± uncertainty of that latency ('predictor')
    adaptive_lead: bool = False     # lead by the estimated delay (target_lead until there is one)
    max_dt: float = 1.0             # s, longest integration step per measurement (ki max_dt < 2)
    feedforward: bool = True        # False: feedback only (around the last field)
    retarget_distance: float = 1e-6  # m, a target closer than this to the last is not re-solved
    target_lead: float = 0.0        # s, feed-forward lead on the target velocity (latency)
    velocity_filter: float = 0.3    # s, time constant of the target velocity estimate
    max_target_speed: float = 0.02  # m/s, a faster target change is a jump (resets the velocity)
    unreachable_after: float = 1.0  # s, blocked this long with error > tolerance: unreachable

    def validate(self) -> None:
        for name in ('b_max', 'stale_timeout', 'tolerance', 'max_dt'):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f'{name} must be positive, got {v}')
        if self.feedback not in FEEDBACK:
            raise ValueError(f'feedback must be one of {FEEDBACK}, got {self.feedback!r}')
        if self.ki * self.max_dt >= 2:
            raise ValueError('ki × max_dt must be < 2 (one measurement would overcorrect), '
                             f'got {self.ki * self.max_dt:g}')
        if self.feedback == 'predictor' and not self.feedforward:
            raise ValueError("feedback 'predictor' needs the feed-forward "
                             "(use 'integral' without it)")
        for name in ('max_field_rate', 'ki', 'kp', 'max_hold', 'damping', 'integral_limit',
                     'retarget_distance', 'target_lead', 'velocity_filter', 'max_target_speed',
                     'actuation_delay', 'delay_spread', 'unreachable_after'):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f'{name} must be ≥ 0, got {v}')


# -- the feedback modes: the error the integral acts on ------------------------------------------
def tracking_error(target: np.ndarray, measured: np.ndarray) -> np.ndarray:
    """'integral': target(t_k) − p_k, m."""
    return target - measured


def smith_error(target: np.ndarray, measured: np.ndarray, model_now: np.ndarray,
                model_then: np.ndarray) -> np.ndarray:
    """
    Return the error of 'predictor' (Smith predictor): target − (p_k + p̂_now − p̂_then), m.

    The measured tip moved on by the model's response to the
    commands issued after the one that produced it (model_then, the model tip of that command;
    model_now, of the latest one), i.e. the tip predicted for when the latest command has acted,
    compared with the target for then (the led target). Equal to the tracking error once the
    command and the target are steady.
    """
    return target - (measured + model_now - model_then)


def integrate(integral: np.ndarray, pinv: np.ndarray, error: np.ndarray, ki: float, dt: float,
              limit: float) -> tuple[np.ndarray, bool]:
    """
    Integrate one step: ΔB + k_i Δt J⁺ e (T), scaled back to |ΔB| ≤ limit.

    Returns (value, clamped at the limit).
    """
    new = integral + ki * dt * (pinv @ error)
    n = float(np.linalg.norm(new))
    if n > limit:
        return new * (limit / n), True
    return new, False


def anti_windup(b_ff: np.ndarray, old: np.ndarray, new: np.ndarray, fb: np.ndarray, b_max: float,
                rate_limited: bool) -> tuple[np.ndarray, str]:
    """
    Return the integral to keep and why it differs from the new one ('' if it does not).

    Held while the command is rate limited (it has not caught up yet); when B_ff + new + fb is
    beyond b_max, taken back to the value that puts the command on the limit (back-calculation: the
    integral never holds more than the field can give, it slides along |B| = b_max towards the
    closest point and unwinds at once when the target comes back into reach).
    """
    if rate_limited:
        return old, 'rate limit'
    wanted = b_ff + new + fb
    n = float(np.linalg.norm(wanted))
    if n > b_max:
        return wanted * (b_max / n) - b_ff - fb, 'field limit'
    return new, ''


def limit_field(wanted: np.ndarray, last: np.ndarray | None, dt: float, b_max: float,
                max_rate: float) -> tuple[np.ndarray, bool, bool]:
    """
    Limit the field: |B| ≤ b_max, then |B − last| ≤ max_rate dt.

    The first command starts from zero and ramps; max_rate 0 is unlimited. Returns (field,
    magnitude limited, rate limited).
    """
    n = float(np.linalg.norm(wanted))
    limited = n > b_max
    if limited:
        wanted = wanted * (b_max / n)
    if max_rate <= 0:
        return wanted, limited, False
    start = np.zeros(3) if last is None else last
    step = wanted - start
    big = float(np.linalg.norm(step))
    allowed = max_rate * max(0.0, dt) if last is not None else 0.0
    if big > allowed:
        return start + step * (allowed / big), limited, True
    return wanted, limited, False


def range_fraction(jacobian: np.ndarray, error: np.ndarray, rcond: float = 1e-6) -> float:
    """
    Return |P e| / |e| with P the projector on the range of ∂tip/∂B.

    The range is what a field change can move; the fraction is near 0 when the error is normal to
    the reachable surface.
    """
    n = float(np.linalg.norm(error))
    if n == 0:
        return 1.0
    U, s, _ = np.linalg.svd(jacobian)
    Ur = U[:, s > rcond * max(s[0], 1e-300)]
    return float(np.linalg.norm(Ur.T @ error)) / n


class ReachWatch:
    """
    Watch for the "unreachable" report.

    Reported when the feedback is blocked (held by a limit, or the error normal to the reachable
    surface) with the error above tolerance and no longer shrinking (not below 90 % of what it was
    when the block began), continuously for `after` s.
    """

    def __init__(self):
        self.since, self.reason, self.start_error = None, '', math.inf

    def update(self, t: float, error: float, blocked: str, tolerance: float, after: float) -> str:
        """Return the reason the target is unreachable ('' while it is not)."""
        if error <= tolerance or not blocked:
            self.since, self.reason = None, ''
            return ''
        if self.since is None or blocked != self.reason or error < 0.9 * self.start_error:
            self.since, self.reason, self.start_error = t, blocked, error
        return blocked if t - self.since >= after else ''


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
    error: np.ndarray = field(default_factory=lambda: np.full(3, np.nan))  # target − measured, m
    feedback_error: np.ndarray = field(default_factory=lambda: np.zeros(3))  # e_fb of the mode, m
    feedforward: InverseResult | None = None
    integral: np.ndarray = field(default_factory=lambda: np.zeros(3))  # ΔB, T
    model_error: np.ndarray = field(default_factory=lambda: np.zeros(3))  # m, p − p̂ low-passed
    # m, p̂ of the last measurement ('predictor')
    predicted: np.ndarray = field(default_factory=lambda: np.full(3, np.nan))
    command: np.ndarray | None = None
    measurement_age: float = math.inf
    magnitude_limited: bool = False
    rate_limited: bool = False
    integral_held: str = ''        # why the last integral step was refused or clamped ('' if not)
    unreachable: str = ''          # why the target is unreachable ('' while it is not)
    remaining_error: float = math.nan   # m, |target − measured| when reported unreachable
    holding_since: float | None = None
    measurements: int = 0
    targets: int = 0
    ff_solves: int = 0
    ff_time_s: float = math.nan
    target_velocity: np.ndarray = field(default_factory=lambda: np.zeros(3))  # m/s
    ff_rejected: int = 0           # feed-forward solves not used (no or an unstable equilibrium)
    ff_message: str = ''
    ff_ok: bool = True             # the last feed-forward solve was used
    delay_estimate: float = math.nan   # s, actuation delay dated from the measured motion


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
        self._jac = None               # ∂tip/∂B the feedback uses
        self._t_out = None
        # [time, command, model tip or None] (predictor)
        self._history = collections.deque(maxlen=2000)
        self._prev_obs = None                            # (tip, time) of the last measurement used
        self._delay_cost, self._delay_updates = None, 0
        self._reach = ReachWatch()

    # -- inputs -------------------------------------------------------------------------------
    def set_target(self, p, now: float) -> None:
        """Set a new target (m) at time `now` and update the target velocity estimate."""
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
                    a = (min(1.0, dt / self.s.velocity_filter) if self.s.velocity_filter > 0
                         else 1.0)
                    self.st.target_velocity = (self.st.target_velocity
                                               + a * (v - self.st.target_velocity))
        self.target = p
        self._targets.append((now, p))
        self.st.targets += 1

    def target_at(self, t: float) -> np.ndarray:
        """Return the target active at time t (the latest one if t is older than the history)."""
        for tk, pk in reversed(self._targets):
            if tk <= t:
                return pk
        return self._targets[0][1] if self._targets else self.target

    def set_measurement(self, p, now: float, observed: float | None = None) -> None:
        """
        Set a measured tip (m) received at `now`.

        `observed` is when the tip was there, e.g. now − the measurement's latency (default: now).
        """
        p = np.asarray(p, dtype=float)
        if p.shape != (3,) or not np.all(np.isfinite(p)):
            raise ValueError('measured tip must be three finite values (m)')
        self._meas = (p, float(now), float(now if observed is None else min(observed, now)))
        self.st.measurements += 1

    def reset(self) -> None:
        """Forget the feedback state and the last command (e.g. after the coils were disabled)."""
        self.st.integral = np.zeros(3)
        self.st.model_error = np.zeros(3)
        self.st.command = None
        self.st.unreachable, self.st.integral_held = '', ''
        self._t_out = None
        self._history.clear()
        self._prev_obs = None
        self._reach = ReachWatch()

    def command_at(self, t: float) -> np.ndarray:
        """Return the field commanded at time t (zero before the first command)."""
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
        """Return the model tip of a history entry (cached); None without a model equilibrium."""
        if entry[2] is None:
            try:
                entry[2] = self.statics.tip(entry[1], self.gradient, self.force)
            except ValueError:
                return None
        return entry[2]

    def _delay_grid(self) -> np.ndarray:
        s = self.s
        n = 1 if s.delay_spread <= 0 else 17
        return np.maximum(0.0,
                          np.linspace(s.actuation_delay - s.delay_spread,
                                      s.actuation_delay + s.delay_spread, n))

    def predicted_tip(self, p_meas: np.ndarray, t_obs: float):
        """
        Return the model tip of the command that produced the tip observed at t_obs.

        Among the commands issued actuation_delay ± delay_spread earlier (the latency is not known
        exactly), the one whose model tip is closest to the measurement; once the delay is
        estimated, only within 0.1 s of the estimate. None when the model has no equilibrium.
        """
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

    def _estimate_delay(self, p_meas: np.ndarray, t_obs: float, p_prev: np.ndarray,
                        t_prev: float) -> None:
        """
        Estimate the actuation latency from the measured motion.

        The estimate is the latency τ over the grid whose predicted tip displacement between two
        observations, p̂(t_k − τ) − p̂(t_k−1 − τ), best matches the measured one (a static model
        error cancels in the difference); the squared mismatch is averaged per τ with forgetting
        and its minimum is the estimate. Only updates while the commands change within the window.
        """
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
        if np.ptp(pred, axis=0).max() < 1e-6:  # nothing moved differently across the window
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
    def led_target(self) -> np.ndarray:
        """
        Return the target led by its velocity over the actuation latency.

        Where it will be when the present command has moved the tip (target_lead, or the estimated
        delay).
        """
        lead = self.s.target_lead
        if self.s.adaptive_lead and not math.isnan(self.st.delay_estimate):
            lead = self.st.delay_estimate
        return self.target + lead * self.st.target_velocity

    def _feedforward(self) -> None:
        """Re-solve the inverse statics when the (led) target moved (warm-started)."""
        goal = self.led_target()
        if self._ff_target is not None \
                and np.linalg.norm(goal - self._ff_target) <= self.s.retarget_distance:
            return
        last = self.st.feedforward
        field0 = last.field if last is not None and np.all(np.isfinite(last.tip)) else None
        t0 = time.perf_counter()
        res = inverse_statics(self.statics, goal, self.s.b_max, gradient=self.gradient,
                              force=self.force, field0=field0, tolerance=self.s.tolerance)
        self.st.ff_time_s = time.perf_counter() - t0
        self.st.ff_solves += 1
        self._ff_target = goal.copy()
        # no (stable) equilibrium: keep the last feed-forward
        if res.jacobian is None or not res.stable:
            self.st.ff_rejected += 1
            self.st.ff_message = res.message or 'no equilibrium'
            self.st.ff_ok = False
            return
        self.st.ff_message, self.st.ff_ok = res.message, True
        self.st.feedforward = res
        self._jac = res.jacobian.d_field
        self._pinv = damped_pinv(res.jacobian.d_field, self.s.damping)

    def _linearisation(self, new_meas: bool) -> bool:
        """
        Update J and J⁺ for the feedback.

        At the feed-forward equilibrium, or (feedback only) at the present command for every new
        measurement. False when the model has no equilibrium.
        """
        if self._pinv is not None and (self.s.feedforward or not new_meas):
            return True
        B0 = np.zeros(3) if self.st.command is None else self.st.command
        try:
            jac = self.statics.jacobian(B0, self.gradient, self.force)
        except ValueError:
            return False
        self._jac = jac.d_field
        self._pinv = damped_pinv(jac.d_field, self.s.damping)
        return True

    def _feedback_error(self, p_meas: np.ndarray, t_obs: float, dt: float) -> np.ndarray | None:
        """Return e_fb of the mode for a new measurement (None: no model equilibrium)."""
        s, st = self.s, self.st
        if s.feedback == 'integral':
            return tracking_error(self.target_at(t_obs), p_meas)
        if s.feedback == 'none':
            return np.zeros(3)
        if self._prev_obs is not None:
            self._estimate_delay(p_meas, t_obs, *self._prev_obs)
        self._prev_obs = (p_meas, t_obs)
        then = self.predicted_tip(p_meas - st.model_error, t_obs)
        now = self._model_tip(self._history[-1] if self._history else self._zero_entry())
        if then is None or now is None:
            return None
        st.predicted = then
        a = dt / (dt + MODEL_ERROR_FILTER)
        st.model_error = st.model_error + a * (p_meas - then - st.model_error)
        return smith_error(self.led_target(), p_meas, now, then)

    def update(self, now: float) -> Command | None:
        """Return the command for time `now`, or None when there is nothing to command."""
        st, s = self.st, self.s
        if self.target is None:
            st.state = 'waiting for target'
            return None
        if self._meas is None:
            st.state = 'waiting for measurement'
            return None
        p_meas, t_meas, t_obs = self._meas
        st.measurement_age = max(0.0, now - t_meas)
        stale = st.measurement_age > s.stale_timeout
        if stale:
            if st.command is None:
                st.state = 'measurement stale: no field commanded yet'
                return None
            if st.holding_since is None:
                st.holding_since = now
            if s.max_hold > 0 and now - st.holding_since > s.max_hold:
                st.state = f'measurement lost for > {s.max_hold:g} s: command stopped'
                return None
            if s.hold_on_stale or not s.feedforward:
                st.state = f'measurement stale ({st.measurement_age:.2f} s): holding the field'
                self._t_out = now
                return Command(st.command.copy(), 'holding', st.magnitude_limited, False)
            # feed-forward only: the target is followed by the model, the feedback (integral)
            # is frozen at its last value (no new measurement integrates), so a sparse tracker
            # does not stop the path
        else:
            st.holding_since = None
        if s.feedforward:
            self._feedforward()
        new_meas = self._meas_used != t_obs
        if not self._linearisation(new_meas):
            st.state = 'no model equilibrium at the present field'
            return None
        B_ff = (st.feedforward.field if (s.feedforward and st.feedforward is not None)
                else np.zeros(3))
        e = self.target_at(t_obs) - p_meas
        st.error = e
        dt = (0.0 if (self._meas_used is None or not new_meas)
              else min(s.max_dt, max(0.0, t_obs - self._meas_used)))
        proposed, clamped = st.integral, False
        if new_meas:
            self._meas_used = t_obs
            e_fb = self._feedback_error(p_meas, t_obs, dt)
            if e_fb is not None:
                st.feedback_error = e_fb
                if s.feedback != 'none' and dt > 0:
                    proposed, clamped = integrate(st.integral, self._pinv, e_fb, s.ki, dt,
                                                  s.integral_limit)
        fb = s.kp * (self._pinv @ st.feedback_error) if s.feedback != 'none' else np.zeros(3)
        integral, held = anti_windup(B_ff, st.integral, proposed, fb, s.b_max, st.rate_limited)
        if new_meas and s.feedback != 'none':
            st.integral_held = held or ('integral limit' if clamped else '')
        st.integral = integral
        dt_out = 0.0 if self._t_out is None else now - self._t_out
        out, limited, rate_limited = limit_field(B_ff + integral + fb, st.command, dt_out, s.b_max,
                                                 s.max_field_rate)
        self._t_out = now
        st.command = out.copy()
        last = self._history[-1] if self._history else None
        # an unchanged command keeps its entry
        if last is None or not np.array_equal(last[1], st.command):
            self._history.append([now, st.command, None])
        st.magnitude_limited, st.rate_limited = limited, rate_limited
        if new_meas:
            self._watch_reach(t_obs, e, limited)
        ff = st.feedforward
        err = float(np.linalg.norm(e))
        if stale:
            st.state = (f'measurement stale ({st.measurement_age:.2f} s): '
                        'feed-forward only, feedback frozen')
        elif st.unreachable:
            st.state = f'target unreachable ({st.unreachable}): remaining error {err * 1e3:.3f} mm'
        elif ff is not None and not ff.reachable and err > s.tolerance:
            st.state = 'tracking (the model cannot reach the target: commanding its closest point)'
        else:
            st.state = 'tracking'
        return Command(out, 'tracking', limited, rate_limited)

    def _watch_reach(self, t_obs: float, e: np.ndarray, limited: bool) -> None:
        """
        Update the unreachable report from whether the feedback is blocked.

        Blocked: by the field or integral limit, or nothing left it can move (the error normal to
        the reachable surface); reported once that lasted `unreachable_after`.
        """
        st, s = self.st, self.s
        blocked = ''
        if s.feedback == 'none':
            blocked = ''
        elif st.integral_held in ('field limit', 'integral limit') \
                or (limited and st.integral_held != 'rate limit'):
            blocked = ('field at its limit b_max' if st.integral_held != 'integral limit'
                       else 'model correction at its limit integral_limit')
        elif self._jac is not None and range_fraction(self._jac, e) < 0.2:
            blocked = 'off the reachable surface'
        err = float(np.linalg.norm(e))
        st.unreachable = self._reach.update(t_obs, err, blocked, s.tolerance, s.unreachable_after)
        st.remaining_error = err if st.unreachable else math.nan
