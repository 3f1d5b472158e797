"""The default tip controller (issue 17) against a plant that is not its model: the Cosserat rod
(prb_estimator.rod) 15 % stiffer and 15 % softer than the PRB model, free and with fixtures,
|μ| ±5 %, a tilted dipole and gravity the model leaves out, seen 0.2 s late. The targets are
tips the plant reaches (its tip at a chosen field), so the steady-state error must go to zero;
a step does not overshoot by more than 20 %; |B| and dB/dt stay within their limits; a target the
plant cannot reach within b_max is reported unreachable with the remaining error, and the
integral does not wind up meanwhile."""
import collections

import numpy as np
import pytest

from prb_estimator.control.loop import ControllerSettings, TipController
from prb_estimator.control.tip import TipStatics
from prb_estimator.manipulator import ManipulatorConfig
from prb_estimator.model.params import TABLE1, RodSpec
from prb_estimator.rod import cosserat as rod

LENGTH, E, I = 0.082, 300e6, 6.836e-13          # the model's rod (config/tip_controller.yaml)
MU, MASS, G = 0.176, 1.52e-3, np.array([0.0, 0.0, -9.81])
ARCS = (0.030, 0.060)
DT, DELAY = 0.2, 1                              # s per step (5 Hz measurements), plant latency in steps
SETTINGS = dict(actuation_delay=DELAY * DT)     # the default controller, told the latency


class RodPlant:
    """The 'true' catheter: a Cosserat rod with the stiffness, |μ| and dipole direction scaled or
    tilted, with or without gravity, fixtures where it rests at zero field, in a uniform field
    commanded `delay` steps earlier."""

    def __init__(self, stiffness=1.0, mu=1.0, tilt_deg=0.0, gravity=True, fixtures=False, delay=DELAY):
        self.rod = rod.Rod(LENGTH, E * stiffness, I)
        self.mu = MU * mu
        a = np.radians(tilt_deg)
        self.direction = (np.cos(a), np.sin(a), 0.0)
        self.g = G if gravity else np.zeros(3)
        rest = rod.solve(self.rod, tip_mass=MASS, gravity=self.g)
        self.held = rest.sample(ARCS)[0] if fixtures else np.zeros((0, 3))
        self.fixtures = [rod.Fixture(s, p) for s, p in zip(ARCS, self.held)]
        self.queue = collections.deque([np.zeros(3)] * delay)
        self.guess = None

    def tip(self, B) -> np.ndarray:
        magnet = rod.TipMagnet(self.mu, field=np.asarray(B, dtype=float), gradient=np.zeros((3, 3)),
                               direction=self.direction)
        sol = rod.solve(self.rod, fixtures=self.fixtures, magnet=magnet, tip_mass=MASS, gravity=self.g,
                        steps=8, tol=1e-9, initial_guess=self.guess, store_shape=False)
        assert sol.converged[0]
        self.guess = sol
        return sol.tip_position[0].copy()

    def step(self, B) -> np.ndarray:
        self.queue.append(np.zeros(3) if B is None else np.asarray(B, dtype=float))
        return self.tip(self.queue.popleft())


def model(plant: RodPlant, gravity=True) -> TipStatics:
    """The controller's PRB model: nominal stiffness, |μ| along the tangent, fixtures where the
    plant's are (as the constraints topic reports them)."""
    cfg = ManipulatorConfig(RodSpec(LENGTH, E, I), TABLE1, ARCS if len(plant.held) else (), MU, MASS,
                            tuple(G) if gravity else (0.0, 0.0, 0.0))
    return TipStatics(cfg, list(plant.held))


def run(ctl, plant, target, n, t0=0.0):
    """n steps: target, command, plant, measurement. Returns times, commands (None = no command), tips."""
    ts, cmds, tips = [], [], []
    for k in range(n):
        t = t0 + k * DT
        ctl.set_target(target, t)
        cmd = ctl.update(t)
        tip = plant.step(None if cmd is None else cmd.field)
        ctl.set_measurement(tip, t)
        ts.append(t), cmds.append(None if cmd is None else cmd.field.copy()), tips.append(tip)
    return np.array(ts), cmds, np.array(tips)


def check_limits(cmds, s: ControllerSettings):
    """|B| ≤ b_max and |ΔB| ≤ max_field_rate Δt for every command (from zero field)."""
    fields = [np.zeros(3)] + [B for B in cmds if B is not None]
    for a, b in zip(fields, fields[1:]):
        assert np.linalg.norm(b) <= s.b_max * (1 + 1e-9)
        assert np.linalg.norm(b - a) <= s.max_field_rate * DT * (1 + 1e-9)


def step_figures(tips, start, target):
    """Final error (m), overshoot past the target along the step (fraction of the step)."""
    step = target - start
    u = step / np.linalg.norm(step)
    return np.linalg.norm(tips[-1] - target), max(0.0, ((tips - target) @ u).max()) / np.linalg.norm(step)


N = 75                                          # 15 s: 7.5 time constants of the default k_i = 0.5 1/s


def check_convergence(tips, target, ff_miss):
    """The error decays to zero (exponentially, no plateau) from the feed-forward's model error:
    measured at 15 s 0.1–3 µm (2e-4–2e-3 of the miss) for stiffness and |μ| errors, 10 µm from
    13 mm unmodelled gravity; from 10 s to 15 s it shrinks 9–22x."""
    err = np.linalg.norm(tips - target, axis=1)
    assert ff_miss > 2e-4                      # a model error the feedback has to remove
    assert err[-1] < 2e-5 and err[-1] < 5e-3 * ff_miss
    assert err[-1] < 0.25 * err[int(10 / DT) - 1]


@pytest.mark.parametrize('fixtures', [False, True], ids=['free', 'fixtures'])
@pytest.mark.parametrize('stiffness', [0.85, 1.15])
def test_steady_state_error_vanishes_on_a_stiffer_or_softer_rod(stiffness, fixtures):
    plant = RodPlant(stiffness=stiffness, fixtures=fixtures)
    B_true = np.array([0.0, 4e-3, 3e-3]) if not fixtures else np.array([0.0, 8e-3, 6e-3])
    target = RodPlant(stiffness=stiffness, fixtures=fixtures).tip(B_true)     # a tip the plant reaches
    start = plant.tip(np.zeros(3))
    s = ControllerSettings(**SETTINGS)
    ctl = TipController(model(plant), s)
    _, cmds, tips = run(ctl, plant, target, N)
    # the model error the feedback must remove: the plant at the feed-forward field misses by mm
    ff_miss = np.linalg.norm(RodPlant(stiffness=stiffness, fixtures=fixtures).tip(ctl.st.feedforward.field) - target)
    check_convergence(tips, target, ff_miss)
    assert step_figures(tips, start, target)[1] <= 0.20     # measured ≤ 0.14 (the softer rod with fixtures)
    check_limits(cmds, s)
    assert ctl.st.state == 'tracking' and not ctl.st.unreachable


@pytest.mark.parametrize('mismatch', [dict(mu=0.95), dict(mu=1.05), dict(tilt_deg=8.0), dict(gravity=False)],
                         ids=['mu-5%', 'mu+5%', 'tilt8deg', 'unmodelled-gravity'])
def test_steady_state_error_vanishes_under_other_model_errors(mismatch):
    gravity_in_model = mismatch.pop('gravity', None) is None
    kw = dict(mismatch, gravity=True)
    plant = RodPlant(**kw)
    target = RodPlant(**kw).tip(np.array([0.0, -4e-3, 4e-3]))
    start = plant.tip(np.zeros(3))
    s = ControllerSettings(**SETTINGS)
    ctl = TipController(model(plant, gravity=gravity_in_model), s)
    _, cmds, tips = run(ctl, plant, target, N)
    ff_miss = np.linalg.norm(RodPlant(**kw).tip(ctl.st.feedforward.field) - target)
    check_convergence(tips, target, ff_miss)
    assert step_figures(tips, start, target)[1] <= 0.20
    check_limits(cmds, s)


def test_feedback_modes_on_the_stiffer_rod():
    """'none' keeps the model error, 'integral' removes it but overshoots behind the latency more
    than the default predictor does."""
    B_true = np.array([0.0, 4e-3, 3e-3])
    target = RodPlant(stiffness=1.15).tip(B_true)
    out = {}
    for feedback in ('none', 'integral', 'predictor'):
        plant = RodPlant(stiffness=1.15, delay=3)
        start = plant.tip(np.zeros(3))
        ctl = TipController(model(plant), ControllerSettings(feedback=feedback, ki=1.0, actuation_delay=3 * DT))
        _, _, tips = run(ctl, plant, target, 50)
        out[feedback] = step_figures(tips, start, target)
    assert out['none'][0] > 5e-4
    assert out['predictor'][0] < 1e-5 and out['integral'][0] < 1e-4
    assert out['integral'][1] > 2 * out['predictor'][1]


def test_unreachable_target_is_reported_without_windup():
    """The plant is 15 % stiffer: the model reaches the target within b_max, the plant would need
    1.08 b_max. The field stays at its limit, the integral is held (not wound up), diagnostics say
    'unreachable' with the remaining error; back to a reachable target it converges at once."""
    s = ControllerSettings(b_max=6e-3, **SETTINGS)
    plant = RodPlant(stiffness=1.15)
    B_need = np.array([0.0, 4e-3, 4e-3]) * (1.08 * s.b_max / np.linalg.norm([0.0, 4e-3, 4e-3]))
    target = RodPlant(stiffness=1.15).tip(B_need)
    ctl = TipController(model(plant), s)
    _, cmds, tips = run(ctl, plant, target, 40)
    assert ctl.st.feedforward.reachable                  # the model thinks it can
    check_limits(cmds, s)
    assert np.linalg.norm(cmds[-1]) > 0.99 * s.b_max              # at the limit (the integral held there)
    assert 'field at its limit' in ctl.st.unreachable and 'unreachable' in ctl.st.state
    best = np.linalg.norm(RodPlant(stiffness=1.15).tip(B_need * (s.b_max / np.linalg.norm(B_need))) - target)
    assert s.tolerance < ctl.st.remaining_error <= 1.05 * best   # measured 0.77 mm, the limit in B_need's direction 1.09
    # the remaining error is the measured one (of the last measurement the controller used)
    assert ctl.st.remaining_error == pytest.approx(np.linalg.norm(tips[-2] - target), rel=1e-9)
    assert np.linalg.norm(ctl.st.integral) < s.integral_limit
    # a reachable target again: no wound-up integral to unwind
    reach = RodPlant(stiffness=1.15).tip(B_need * 0.6)
    _, _, tips = run(ctl, plant, reach, 50, t0=8.0)
    assert np.linalg.norm(tips[-1] - reach) < 1e-5
    assert not ctl.st.unreachable and ctl.st.state == 'tracking'
