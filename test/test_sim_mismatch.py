"""
The default tip controller against a plant that is not its model (prb_estimator.core.sim.mismatch).

The Cosserat rod 15 % stiffer and 15 % softer than the PRB model, free and with fixtures, |μ| ±5 %,
a tilted dipole and gravity the model leaves out, seen 0.2 s late. The targets are tips the plant
reaches, so the steady-state error must go to zero; a step from rest does not overshoot by more
than 20 %; |B| and dB/dt stay within their limits; a target the plant cannot reach within b_max is
reported unreachable with the remaining error, and the integral does not wind up meanwhile.
"""
import numpy as np
import pytest

from prb_estimator.core.control.loop import ControllerSettings, TipController
from prb_estimator.core.sim.mismatch import Mismatch, RodPlant, model_for, run, step_response

DT, DELAY = 0.2, 1                    # s per step (5 Hz measurements), plant latency in steps
N = 75                                # 15 s: 7.5 time constants of the default k_i = 0.5 1/s
SETTINGS = dict(actuation_delay=DELAY * DT)     # the default controller, told the latency


def check_limits(cmds, s: ControllerSettings):
    """|B| ≤ b_max and |ΔB| ≤ max_field_rate Δt for every command (from zero field)."""
    fields = [np.zeros(3)] + [B for B in cmds if B is not None]
    for a, b in zip(fields, fields[1:]):
        assert np.linalg.norm(b) <= s.b_max * (1 + 1e-9)
        assert np.linalg.norm(b - a) <= s.max_field_rate * DT * (1 + 1e-9)


def check_convergence(r):
    """
    Check that the error decays to zero from the model error.

    The error decays to zero (exponentially, no plateau) from the feed-forward's model error:
    measured at 15 s 0.1–3 µm (2e-4–2e-3 of the miss) for stiffness and |μ| errors, 10 µm from
    13 mm unmodelled gravity; from 10 s to 15 s it shrinks 9–22x.
    """
    err = r.error
    assert r.ff_miss > 2e-4                    # a model error the feedback has to remove
    assert err[-1] < 2e-5 and err[-1] < 5e-3 * r.ff_miss
    assert err[-1] < 0.25 * err[int(10 / DT) - 1]


@pytest.mark.parametrize('fixtures', [False, True], ids=['free', 'fixtures'])
@pytest.mark.parametrize('stiffness', [0.85, 1.15])
def test_steady_state_error_vanishes_on_a_stiffer_or_softer_rod(stiffness, fixtures):
    s = ControllerSettings(**SETTINGS)
    B_true = [0.0, 8e-3, 6e-3] if fixtures else [0.0, 4e-3, 3e-3]
    r = step_response(Mismatch(stiffness=stiffness, fixtures=fixtures), B_true, s, N, DT, DELAY)
    check_convergence(r)
    assert r.overshoot() <= 0.20               # measured ≤ 0.14 (the softer rod with fixtures)
    check_limits(r.commands, s)
    assert r.controller.st.state == 'tracking' and not r.controller.st.unreachable


@pytest.mark.parametrize(
    'mismatch',
    [
        Mismatch(dipole=0.95),
        Mismatch(dipole=1.05),
        Mismatch(tilt_deg=8.0),
        Mismatch(gravity_in_model=False),
    ],
    ids=['mu-5%', 'mu+5%', 'tilt8deg', 'unmodelled-gravity'],
)
def test_steady_state_error_vanishes_under_other_model_errors(mismatch):
    s = ControllerSettings(**SETTINGS)
    r = step_response(mismatch, [0.0, -4e-3, 4e-3], s, N, DT, DELAY)
    check_convergence(r)
    assert r.overshoot() <= 0.20
    check_limits(r.commands, s)


def test_feedback_modes_on_the_stiffer_rod():
    """
    Check the feedback modes 'none' and 'integral' on the stiffer rod.

    'none' keeps the model error, 'integral' removes it but overshoots behind the latency more
    than the default predictor does.
    """
    out = {}
    for feedback in ('none', 'integral', 'predictor'):
        s = ControllerSettings(feedback=feedback, ki=1.0, actuation_delay=3 * DT)
        r = step_response(Mismatch(stiffness=1.15), [0.0, 4e-3, 3e-3], s, 50, DT, delay=3)
        out[feedback] = (r.error[-1], r.overshoot())
    assert out['none'][0] > 5e-4
    assert out['predictor'][0] < 1e-5 and out['integral'][0] < 1e-4
    assert out['integral'][1] > 2 * out['predictor'][1]


def test_unreachable_target_is_reported_without_windup():
    """
    Check with a plant 15 % stiffer.

    The model reaches the target within b_max, the plant would need 1.08 b_max. The field stays at
    its limit, the integral slides along it (not wound up), diagnostics say 'unreachable' with the
    remaining error; back to a reachable target it converges as from scratch.
    """
    s = ControllerSettings(b_max=6e-3, **SETTINGS)
    m = Mismatch(stiffness=1.15)
    plant, reference = RodPlant(m, DELAY), RodPlant(m, 0)
    B_need = np.array([0.0, 4e-3, 4e-3]) * (1.08 * s.b_max / np.linalg.norm([0.0, 4e-3, 4e-3]))
    target = reference.tip(B_need)
    ctl = TipController(model_for(plant, m), s)
    _, cmds, tips = run(ctl, plant, target, 40, DT)
    assert ctl.st.feedforward.reachable                  # the model thinks it can
    check_limits(cmds, s)
    assert np.linalg.norm(cmds[-1]) > 0.99 * s.b_max      # at the limit
    assert 'field at its limit' in ctl.st.unreachable and 'unreachable' in ctl.st.state
    best = np.linalg.norm(reference.tip(B_need * (s.b_max / np.linalg.norm(B_need))) - target)
    # measured 0.77 mm, the limit in B_need's direction 1.09
    assert s.tolerance < ctl.st.remaining_error <= 1.05 * best
    # the remaining error is the measured one (of the last measurement the controller used)
    assert ctl.st.remaining_error == pytest.approx(np.linalg.norm(tips[-2] - target), rel=1e-9)
    assert np.linalg.norm(ctl.st.integral) < s.integral_limit
    # a reachable target again: no wound-up integral to unwind
    reach = reference.tip(B_need * 0.6)
    _, _, tips = run(ctl, plant, reach, 50, DT, t0=8.0)
    assert np.linalg.norm(tips[-1] - reach) < 1e-5
    assert not ctl.st.unreachable and ctl.st.state == 'tracking'


def test_a_circle_with_a_sparse_stalling_tracker_is_followed_by_the_feed_forward_and_corrected():
    """
    Run the closed-loop circle without the pipeline (sim.mismatch.circle_response).

    The lab's seed-1 rod (E ×1.091, |μ| ×1.013, dipole 2.16°, tube weight, 8 mm magnet), 0.5 s
    latency, the tracker 0.3 s late, mostly every 0.4 s with 1 s gaps and 4 s stalls. With
    hold_on_stale false the feed-forward follows the circle through the stalls and the integral
    removes the model's error: against feedback 'none' (the model error alone) the RMS falls by
    more than half, and holding the field in every stall (the node's default) is worse than either.
    """
    from prb_estimator.core.sim.mismatch import circle_response
    lab1 = Mismatch(
        stiffness=1.091, dipole=1.013, tilt_deg=2.16, tube_density=2.03e-3, magnet_length=0.008
    )
    gains = dict(
        ki=1.0, target_lead=0.8, actuation_delay=0.7, delay_spread=0.4, adaptive_lead=True
    )
    loaded = (0.4,) * 6 + (1.0,) * 3 + (4.0,)

    def run_(**kw):
        return circle_response(lab1, ControllerSettings(**{**gains, **kw}), intervals=loaded,
                               seed=1, settle=8.0, period=20.0, dt=0.1)

    fb, none, hold = run_(hold_on_stale=False), run_(hold_on_stale=False, feedback='none'), run_()
    rms = {k: r.circle_rms() for k, r in (('fb', fb), ('none', none), ('hold', hold))}
    # measured: 0.29 (feedback), 1.16 (none), 1.31 mm (holding)
    assert rms['fb'] < 0.5 * rms['none'], rms
    assert rms['hold'] > rms['fb'], rms
    assert fb.step_error() < 0.5 * none.step_error()
    check_limits([None] + [fb.controller.command_at(t) for t in fb.t], fb.controller.s)
