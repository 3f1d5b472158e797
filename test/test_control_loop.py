"""
The pure tip controller against a simulated plant with a model error and a delay.

Integral action, hold on a stale measurement, magnitude and rate limits, target lead.
"""
import collections

import numpy as np
import pytest

from prb_estimator.core.control.loop import ControllerSettings, TipController
from prb_estimator.core.control.tip import TipStatics
from prb_estimator.core.estimation.config import ManipulatorConfig
from prb_estimator.core.model.params import TABLE1, RodSpec

ROD = RodSpec(0.082, 300e6, 6.836e-13)


def model() -> TipStatics:
    return TipStatics(ManipulatorConfig(ROD, TABLE1, (), 0.176, 1.52e-3, (0.0, 0.0, -9.81)))


class Plant:
    """
    The 'true' manipulator.

    The model with an unknown tip force and a stiffer rod, seen `delay` steps late.
    """

    def __init__(self, delay: int = 3):
        rod = RodSpec(ROD.length, ROD.youngs_modulus * 1.08, ROD.second_moment)
        self.st = TipStatics(ManipulatorConfig(rod, TABLE1, (), 0.176, 1.52e-3, (0.0, 0.0, -9.81)))
        self.force = np.array([0.0, 1e-3, -1e-3])
        self.queue = collections.deque([np.zeros(3)] * delay)

    def step(self, B):
        self.queue.append(np.zeros(3) if B is None else B)
        return self.st.tip(self.queue.popleft(), force=self.force)


def run(ctl, plant, target, t0, n, dt=0.1, measure=True):
    out = []
    for k in range(n):
        t = t0 + k * dt
        ctl.set_target(target(t) if callable(target) else target, t)
        cmd = ctl.update(t)
        tip = plant.step(None if cmd is None else cmd.field)
        if measure:
            ctl.set_measurement(tip, t)
        out.append((t, None if cmd is None else cmd.field.copy(), tip))
    return out


def surface_point(y, z):
    from prb_estimator.core.control.tip import inverse_statics
    return inverse_statics(
        model(), np.array([0.08, y, z]), 0.02, weights=(0, 1, 1), tolerance=1e-7
    ).tip


TARGET = surface_point(0.004, -0.006)           # a reachable target (on the reachable surface)


@pytest.mark.parametrize('feedback', ['predictor', 'integral'])
def test_feedback_removes_a_model_error(feedback):
    plant = Plant()
    ff_only = TipController(model(), ControllerSettings(feedback='none'))
    res = run(ff_only, plant, TARGET, 0.0, 40)
    ff_err = np.linalg.norm(res[-1][2] - TARGET)
    # the model error the feedback must remove
    assert ff_err > 3e-4
    plant = Plant()
    ctl = TipController(
        model(), ControllerSettings(feedback=feedback, ki=0.5, actuation_delay=0.3)
    )
    res = run(ctl, plant, TARGET, 0.0, 150)
    err = [np.linalg.norm(tip - TARGET) for _, _, tip in res]
    assert err[-1] < 2e-5
    assert max(err[100:]) < 0.1 * ff_err
    assert ctl.st.feedforward.reachable


def test_predictor_steps_without_overshoot_despite_the_delay():
    """
    Step with a 0.8 s delay.

    The predictor compares the measurement with the model tip of the field commanded 0.8 s before,
    so the step does not wind it up (the plain integral overshoots).
    """
    start = surface_point(0.0, -0.012)
    overshoot = {}
    for feedback in ('predictor', 'integral'):
        plant = Plant(delay=8)
        ctl = TipController(
            model(), ControllerSettings(feedback=feedback, ki=1.0, actuation_delay=0.8)
        )
        run(ctl, plant, start, 0.0, 100)                   # settled at the start point
        res = run(ctl, plant, TARGET, 10.0, 120)
        u = (TARGET - start) / np.linalg.norm(TARGET - start)
        along = np.array([(tip - TARGET) @ u for _, _, tip in res])
        overshoot[feedback] = along.max() / np.linalg.norm(TARGET - start)
        assert np.linalg.norm(res[-1][2] - TARGET) < 5e-5, feedback
    assert overshoot['predictor'] < 0.02
    assert overshoot['integral'] > 2 * overshoot['predictor']


@pytest.mark.parametrize('plant_delay', [3, 11])
def test_predictor_tolerates_an_uncertain_delay(plant_delay):
    """
    Check the predictor when the latency is 0.3 or 1.1 s, the controller assumes 0.7 ± 0.4 s.

    The command that best explains each measurement is taken, so the step shows no bump beyond the
    model error left by the feed-forward (an exact-delay predictor with the wrong delay does).
    """
    start = surface_point(0.0, -0.012)
    worst = {}
    for spread in (0.0, 0.4):
        plant = Plant(delay=plant_delay)
        ctl = TipController(
            model(), ControllerSettings(ki=1.0, actuation_delay=0.7, delay_spread=spread)
        )
        run(ctl, plant, start, 0.0, 100)
        res = run(ctl, plant, TARGET, 10.0, 100)
        err = np.array([np.linalg.norm(tip - TARGET) for _, _, tip in res])
        worst[spread] = err[plant_delay + 5:].max()        # after the rig has had time to move
        assert err[-1] < 2e-5
    ff_only = TipController(model(), ControllerSettings(feedback='none'))
    plant = Plant(delay=plant_delay)
    run(ff_only, plant, TARGET, 0.0, 40)
    ff_err = np.linalg.norm(plant.step(ff_only.st.command) - TARGET)
    assert worst[0.4] < 1.1 * ff_err
    assert worst[0.0] > 1.5 * ff_err


def test_adaptive_lead_finds_the_delay_of_a_moving_target():
    """
    Follow a target moving at 1 mm/s, a rig 0.5 s late; the controller assumes 0.7 ± 0.4 s.

    The predictor's best matches date the motion: the delay estimate converges to 0.5 s and, used
    as the lead, keeps the tip on the moving target.
    """
    plant = Plant(delay=5)
    ctl = TipController(model(), ControllerSettings(ki=1.0, actuation_delay=0.7, delay_spread=0.4,
                                                    adaptive_lead=True, target_lead=0.7))
    path = {}

    def target(t):
        y = round(-0.004 + 1e-3 * max(0.0, t - 3.0), 5)
        if y not in path:
            path[y] = surface_point(y, -0.006)
        return path[y]
    res = run(ctl, plant, target, 0.0, 110)
    assert abs(ctl.st.delay_estimate - 0.5) < 0.1
    err = [np.linalg.norm(tip - target(t)) for t, _, tip in res[-20:]]
    # 0.17 mm while moving at 1 mm/s behind a 0.5 s lag: the integral's velocity error (the model
    # error changes along the path at a rate r, the integral lags it by r / k_i)
    assert max(err) < 3e-4


def test_stale_measurement_holds_the_field_then_stops():
    plant = Plant(delay=1)
    ctl = TipController(model(), ControllerSettings(ki=0.5, stale_timeout=0.5, max_hold=2.0))
    res = run(ctl, plant, TARGET, 0.0, 30)
    held = res[-1][1]
    t_last = res[-1][0]
    # no more measurements: within the timeout the loop still runs, then the field is held exactly
    outs = []
    for k in range(1, 40):
        t = t_last + 0.1 * k
        ctl.set_target(TARGET + [0, 0.002, 0], t)          # even a new target does not move it
        cmd = ctl.update(t)
        outs.append((t, cmd))
    stale = [(t, c) for t, c in outs if 0.5 < t - t_last <= 2.5]
    assert stale and all(c is not None and c.state == 'holding' for _, c in stale)
    hold_value = stale[0][1].field
    assert all(np.array_equal(c.field, hold_value) for _, c in stale)
    assert 'holding' in ctl.st.state or 'stopped' in ctl.st.state
    t_hold = stale[0][0]                                   # the first update that found it stale
    late = [c for t, c in outs if t - t_hold > 2.0 + 0.05]
    assert late and all(c is None for c in late)           # max_hold passed: no command
    assert 'stopped' in ctl.st.state
    # measurements return: tracking resumes
    ctl.set_measurement(plant.step(hold_value), t_last + 5.0)
    cmd = ctl.update(t_last + 5.0)
    assert cmd is not None and cmd.state == 'tracking'
    assert np.linalg.norm(held - hold_value) < 1e-3


def test_stale_measurement_without_hold_follows_the_target_by_the_feed_forward():
    """
    `hold_on_stale` false (a tracker that delivers sparsely).

    Once the measurement is stale a moving target is still followed, by the model's inverse
    statics, with the integral frozen at what the last measurement left (so the model error it
    learnt is still corrected).
    """
    plant = Plant(delay=1)
    ctl = TipController(
        model(), ControllerSettings(ki=0.5, stale_timeout=0.5, max_hold=3.0, hold_on_stale=False)
    )
    res = run(ctl, plant, TARGET, 0.0, 60)
    t_last = res[-1][0]
    ctl.update(t_last + 0.01)                              # integrates the last measurement
    frozen = ctl.st.integral.copy()
    assert np.linalg.norm(frozen) > 1e-5                   # it has learnt the plant's model error
    new = surface_point(0.006, -0.004)
    outs = []
    for k in range(1, 41):
        t = t_last + 0.1 * k
        ctl.set_target(new, t)
        outs.append((t, ctl.update(t)))
    stale = [c for t, c in outs if 0.5 < t - t_last <= 3.0]
    assert stale and all(c is not None and c.state == 'tracking' for c in stale)
    ctl.update(t_last + 2.0)
    assert 'feed-forward only' in ctl.st.state
    # no measurement: the integral stays
    np.testing.assert_array_equal(ctl.st.integral, frozen)
    # the command is the new target's feed-forward plus the frozen integral: the model tip at
    # (command − integral) is the new target
    B = stale[-1].field
    # (to the inverse statics' convergence, tolerance/10 = 20 µm: measured 13 µm)
    assert np.linalg.norm(model().tip(B - frozen) - new) < 2e-5 + 1e-6
    # and the correction learnt at the old target still helps at the new one (plant: 8 % stiffer, a
    # tip force; 2.8 mm away): the plant tip closer to it than with the feed-forward alone
    # (measured 0.22 against 0.67 mm)
    p_fb, p_ff = plant.st.tip(B, force=plant.force), plant.st.tip(B - frozen, force=plant.force)
    assert np.linalg.norm(p_fb - new) < 0.6 * np.linalg.norm(p_ff - new), (p_fb - new, p_ff - new)
    late = [c for t, c in outs if t - t_last > 0.5 + 3.0 + 0.15]
    assert late and all(c is None for c in late)            # max_hold still ends it


def test_no_command_without_target_or_measurement():
    ctl = TipController(model())
    assert ctl.update(0.0) is None and ctl.st.state == 'waiting for target'
    ctl.set_target(TARGET, 0.0)
    assert ctl.update(0.1) is None and ctl.st.state == 'waiting for measurement'
    with pytest.raises(ValueError):
        ctl.set_target([np.nan, 0, 0], 0.2)
    with pytest.raises(ValueError):
        ctl.set_measurement([0, 0], 0.2)


@pytest.mark.parametrize('feedback', ['predictor', 'integral'])
def test_magnitude_and_rate_limits_and_no_windup(feedback):
    s = ControllerSettings(feedback=feedback, ki=2.0, max_dt=0.2, b_max=0.004, max_field_rate=0.01,
                           actuation_delay=0.2)
    plant = Plant(delay=2)
    ctl = TipController(model(), s)
    far = np.array([0.070, 0.030, -0.005])                 # needs far more than 4 mT
    res = run(ctl, plant, far, 0.0, 60)
    fields = [np.zeros(3)] + [B for _, B, _ in res if B is not None]
    for a, b in zip(fields, fields[1:]):
        assert np.linalg.norm(b - a) <= 0.01 * 0.1 * (1 + 1e-9)       # rate limit
        assert np.linalg.norm(b) <= 0.004 * (1 + 1e-9)                 # magnitude limit
    assert not ctl.st.feedforward.reachable
    assert 'unreachable' in ctl.st.state
    assert np.linalg.norm(ctl.st.integral) < 0.004                      # bounded, not wound up
    assert ctl.st.integral_held == 'field limit'                        # anti-windup holding it
    # reported, with what is left
    assert 'field at its limit' in ctl.st.unreachable
    assert ctl.st.remaining_error > 0.02
    # back to a reachable target: converges as from scratch
    res = run(ctl, plant, TARGET, 6.0, 150)
    assert np.linalg.norm(res[-1][2] - TARGET) < 5e-5


def test_target_lead_and_jumps():
    s = ControllerSettings(ki=0.0, target_lead=0.5, velocity_filter=0.0, max_field_rate=0.0)
    ctl = TipController(model(), s)
    v = np.array([0.0, 1e-3, 0.0])                        # 1 mm/s
    for k in range(5):
        ctl.set_target(TARGET + v * 0.1 * k, 0.1 * k)
    ctl.set_measurement(TARGET, 0.4)
    ctl.update(0.4)
    np.testing.assert_allclose(ctl.st.target_velocity, v, atol=1e-12)
    np.testing.assert_allclose(
        ctl.st.feedforward.tip[1:], (TARGET + v * 0.4 + v * 0.5)[1:], atol=2e-5
    )
    step = surface_point(0.009, -0.006)
    ctl.set_target(step, 0.5)                              # 5 mm in 0.1 s: a step
    ctl.set_measurement(TARGET, 0.5)
    ctl.update(0.5)
    assert np.all(ctl.st.target_velocity == 0)
    np.testing.assert_allclose(ctl.st.feedforward.tip, step, atol=2e-5)


def test_error_uses_the_target_of_the_observation_time():
    ctl = TipController(model(), ControllerSettings(ki=1.0))
    ctl.set_target(TARGET, 0.0)
    ctl.set_target(TARGET + [0, 0.003, 0], 1.0)
    ctl.set_measurement(TARGET, now=1.2, observed=0.9)     # seen before the target moved
    ctl.update(1.2)
    np.testing.assert_allclose(ctl.st.error, 0.0, atol=1e-15)


def test_settings_are_validated():
    for bad in (
        dict(b_max=0.0),
        dict(ki=-1.0),
        dict(stale_timeout=float('nan')),
        dict(feedback='pid'),
        dict(feedback='predictor', feedforward=False),
        dict(ki=2.5, max_dt=1.0),
    ):
        with pytest.raises(ValueError):
            TipController(model(), ControllerSettings(**bad))


# -- the update law's units -------------------------------------------------------------------
def test_smith_error_is_the_tracking_error_once_the_command_is_steady():
    from prb_estimator.core.control.loop import smith_error, tracking_error
    r, p = np.array([1.0, 2.0, 3.0]), np.array([0.5, 2.5, 2.0])
    np.testing.assert_array_equal(tracking_error(r, p), r - p)
    then = np.array([0.1, 0.2, 0.3])
    np.testing.assert_allclose(smith_error(r, p, then, then), r - p, atol=1e-15)
    # the rig has not moved yet but the model has reached the target: nothing left to integrate
    # beyond the model error p − p̂_then seen before the step
    now = r.copy()
    np.testing.assert_allclose(smith_error(r, p, now, then), then - p)


def test_integrate_and_its_limit():
    from prb_estimator.core.control.loop import integrate
    pinv = np.diag([2.0, 3.0, 0.0])
    v, clamped = integrate(
        np.zeros(3), pinv, np.array([1e-3, 1e-3, 1.0]), ki=0.5, dt=0.1, limit=1.0
    )
    # k_i Δt J⁺ e; the null direction moves nothing
    np.testing.assert_allclose(v, [1e-4, 1.5e-4, 0.0])
    assert not clamped
    v, clamped = integrate(
        np.array([0.0, 0.9, 0.0]), pinv, np.array([0.0, 1.0, 0.0]), 1.0, 0.1, limit=1.0
    )
    assert clamped and np.linalg.norm(v) == pytest.approx(1.0)


def test_anti_windup_holds_while_rate_limited_and_back_calculates_at_the_field_limit():
    from prb_estimator.core.control.loop import anti_windup
    b_ff, old, fb = np.array([0.009, 0.0, 0.0]), np.zeros(3), np.zeros(3)
    new = np.array([0.003, 0.001, 0.0])
    kept, why = anti_windup(b_ff, old, new, fb, 0.01, rate_limited=True)
    assert why == 'rate limit' and np.array_equal(kept, old)
    kept, why = anti_windup(b_ff, old, new, fb, 0.01, rate_limited=False)
    assert why == 'field limit'
    # the command exactly on the limit
    assert np.linalg.norm(b_ff + kept + fb) == pytest.approx(0.01)
    # in the wanted direction
    np.testing.assert_allclose(np.cross(b_ff + kept, b_ff + new), 0.0, atol=1e-15)
    kept, why = anti_windup(b_ff, old, np.array([-0.001, 0.0, 0.0]), fb, 0.01, rate_limited=False)
    assert why == '' and kept[0] == -0.001                              # inside: taken as is


def test_limit_field():
    from prb_estimator.core.control.loop import limit_field
    out, lim, rate = limit_field(
        np.array([0.03, 0.0, 0.0]), np.array([0.0, 0.0, 0.0]), 0.1, 0.02, 0.05
    )
    # clipped to 20 mT, then 5 mT per 0.1 s
    assert lim and rate and np.linalg.norm(out) == pytest.approx(0.005)
    out, lim, rate = limit_field(np.array([0.03, 0.0, 0.0]), None, 0.1, 0.02, 0.05)
    # the first command starts from zero
    assert rate and np.array_equal(out, np.zeros(3))
    out, lim, rate = limit_field(np.array([0.0, 0.03, 0.0]), np.zeros(3), 0.1, 0.02, 0.0)
    assert lim and not rate and np.allclose(out, [0.0, 0.02, 0.0])


def test_range_fraction_and_reach_watch():
    from prb_estimator.core.control.loop import ReachWatch, range_fraction
    J = np.diag([1.0, 2.0, 0.0])                                          # z cannot be moved
    assert range_fraction(J, np.array([0.0, 0.0, 1.0])) == pytest.approx(0.0)
    assert range_fraction(J, np.array([1.0, 0.0, 0.0])) == pytest.approx(1.0)
    w = ReachWatch()
    assert w.update(0.0, 1e-3, 'field at its limit b_max', 2e-4, 1.0) == ''
    assert w.update(0.5, 0.95e-3, 'field at its limit b_max', 2e-4, 1.0) == ''
    assert (
        w.update(1.0, 0.95e-3, 'field at its limit b_max', 2e-4, 1.0) == 'field at its limit b_max'
    )
    # still improving: not stuck
    assert w.update(1.1, 0.5e-3, 'field at its limit b_max', 2e-4, 1.0) == ''
    assert w.update(1.2, 1e-4, 'field at its limit b_max', 2e-4, 1.0) == ''     # within tolerance


def test_a_target_off_the_reachable_surface_is_reported_unreachable():
    """
    Check that the field alone moves the tip on a surface.

    A target 1.1 mm off it stays 1.1 mm away (the closest point), and the controller says so once
    the feedback has nothing left to move.
    """
    from prb_estimator.core.control.tip import inverse_statics
    off = np.array([0.075, 0.03, -0.005])
    closest = inverse_statics(model(), off, 0.02, tolerance=1e-4)
    assert not closest.reachable and not closest.limited
    plant = Plant(delay=1)
    plant.force = np.zeros(3)
    # the plant is the model: only the geometry stops it
    plant.st = model()
    ctl = TipController(model(), ControllerSettings(ki=1.0, actuation_delay=0.1))
    res = run(ctl, plant, off, 0.0, 60)
    assert np.linalg.norm(res[-1][2] - closest.tip) < 5e-5
    assert ctl.st.unreachable == 'off the reachable surface'
    assert ctl.st.remaining_error == pytest.approx(closest.error, rel=0.02)
    assert 'target unreachable (off the reachable surface)' in ctl.st.state
