"""
The tip controller against a plant that is not its model, without ROS.

The Cosserat rod (prb_estimator.core.rod) with its stiffness, |μ|, dipole direction or gravity off
the controller's PRB model, free or with fixtures, in a uniform field commanded `delay` steps
earlier. The controller's model is the nominal PRB (Table 1) with the plant's fixture positions (as
`constraints` reports them). Used by test/test_sim_mismatch.py and bench/bench_control.py.

The target of a step is a tip the plant reaches (its tip at a chosen field), so a controller
that removes steady-state error must get there exactly.
"""
from __future__ import annotations

import collections
from dataclasses import dataclass, field

import numpy as np

from prb_estimator.core.control.loop import ControllerSettings, TipController
from prb_estimator.core.control.tip import TipStatics
from prb_estimator.core.estimation.config import ManipulatorConfig
from prb_estimator.core.model import catheter
from prb_estimator.core.model.params import TABLE1, RodSpec
from prb_estimator.core.rod import cosserat as rod

# the model's rod
LENGTH, YOUNGS, SECOND_MOMENT = catheter.LENGTH, catheter.YOUNGS_MODULUS, catheter.SECOND_MOMENT
DIPOLE, MASS, GRAVITY = catheter.DIPOLE_MOMENT, catheter.MAGNET_MASS, np.array(catheter.GRAVITY)
FIXTURE_ARCS = catheter.CONTACT_ARC_LENGTHS


@dataclass(frozen=True)
class Mismatch:
    """How the plant differs from the model (1.0 / 0.0 / True: as the model)."""

    stiffness: float = 1.0          # E_plant / E_model
    dipole: float = 1.0             # |μ|_plant / |μ|_model
    # the plant's dipole tilted from the tube axis (towards the end's d2)
    tilt_deg: float = 0.0
    gravity_in_model: bool = True   # False: the plant has gravity, the model none
    fixtures: bool = False
    tube_density: float = 0.0       # kg/m, the tube's own weight (the model has none)
    # m, a rigid magnet over the end of the tube (the model: a point magnet)
    magnet_length: float = 0.0
    # m/N, the fixtures yield to their reactions (the model: rigid)
    fixture_compliance: float = 0.0

    def label(self) -> str:
        parts = [f'E ×{self.stiffness:g}' if self.stiffness != 1 else '',
                 f'|μ| ×{self.dipole:g}' if self.dipole != 1 else '',
                 f'dipole tilted {self.tilt_deg:g}°' if self.tilt_deg else '',
                 'unmodelled gravity' if not self.gravity_in_model else '',
                 f'tube weight {self.tube_density * 1e3:g} g/m' if self.tube_density else '',
                 f'{self.magnet_length * 1e3:g} mm rigid magnet' if self.magnet_length else '',
                 f'fixtures yield {self.fixture_compliance * 1e3:g} mm/N'
                 if self.fixture_compliance else '']
        return ', '.join(p for p in parts if p) + (' (fixtures)' if self.fixtures else ' (free)')


class RodPlant:
    """
    The 'true' catheter.

    A Cosserat rod with the mismatch, fixtures where it rests at zero field, seen `delay` steps
    late (commands queue).
    """

    def __init__(self, mismatch: Mismatch = Mismatch(), delay: int = 1, steps: int = 8):
        m = self.mismatch = mismatch
        # the flexible tube and the rigid magnet over its end make up the length (as sim/rig.py)
        self.rod = rod.Rod(LENGTH - m.magnet_length, YOUNGS * m.stiffness, SECOND_MOMENT,
                           linear_density=m.tube_density)
        self.mu = DIPOLE * m.dipole
        a = np.radians(m.tilt_deg)
        self.direction = (np.cos(a), np.sin(a), 0.0)
        self.steps = steps
        zero = rod.TipMagnet(0.0, field=np.zeros(3), gradient=np.zeros((3, 3)),
                             offset=0.5 * m.magnet_length)
        rest = rod.solve(self.rod, magnet=zero, tip_mass=MASS, gravity=GRAVITY)
        self.held = rest.sample(FIXTURE_ARCS)[0] if m.fixtures else np.zeros((0, 3))
        self.fixtures = [rod.Fixture(s, p, compliance=m.fixture_compliance)
                         for s, p in zip(FIXTURE_ARCS, self.held)]
        self.queue = collections.deque([np.zeros(3)] * delay)
        self.guess = None

    def tip(self, B) -> np.ndarray:
        """Return the plant's equilibrium tip position in the uniform field B (T); m, prb_base."""
        magnet = rod.TipMagnet(self.mu, field=np.asarray(B, dtype=float),
                               gradient=np.zeros((3, 3)),
                               direction=self.direction, offset=0.5 * self.mismatch.magnet_length)
        sol = rod.solve(self.rod, fixtures=self.fixtures, magnet=magnet, tip_mass=MASS,
                        gravity=GRAVITY,
                        steps=self.steps, tol=1e-9, initial_guess=self.guess, store_shape=False)
        if not sol.converged[0]:
            raise RuntimeError(f'the plant rod did not converge at B = {np.asarray(B).tolist()} T')
        self.guess = sol
        return sol.tip_position[0] + self.mismatch.magnet_length * sol.tip_rotation[0][:, 0]

    def step(self, B) -> np.ndarray:
        """
        Command B (None: no command, zero field).

        Returns the tip of the command `delay` steps old.
        """
        self.queue.append(np.zeros(3) if B is None else np.asarray(B, dtype=float))
        return self.tip(self.queue.popleft())


def model_for(plant: RodPlant, mismatch: Mismatch) -> TipStatics:
    """
    Return the controller's model.

    Nominal PRB, |μ| along the tangent, the plant's fixture positions.
    """
    cfg = ManipulatorConfig(RodSpec(LENGTH, YOUNGS, SECOND_MOMENT), TABLE1,
                            FIXTURE_ARCS if mismatch.fixtures else (),
                            DIPOLE, MASS,
                            tuple(GRAVITY) if mismatch.gravity_in_model else (0.0, 0.0, 0.0))
    return TipStatics(cfg, list(plant.held))


@dataclass
class StepRun:
    """One step response: times (s), commands (T; None = nothing commanded), plant tips (m)."""

    t: np.ndarray
    commands: list
    tips: np.ndarray
    start: np.ndarray
    target: np.ndarray
    controller: TipController
    ff_miss: float = float('nan')       # m, |plant tip at the feed-forward field − target|
    extra: dict = field(default_factory=dict)

    @property
    def error(self) -> np.ndarray:
        return np.linalg.norm(self.tips - self.target, axis=1)

    def overshoot(self) -> float:
        """Return the largest excursion past the target along the step, as a fraction of it."""
        step = self.target - self.start
        u = step / np.linalg.norm(step)
        return max(0.0, float(((self.tips - self.target) @ u).max())) / float(np.linalg.norm(step))

    def settling_time(self, band: float) -> float:
        """Return the first time from which the error stays within band (nan if never)."""
        e = self.error
        if e[-1] > band:
            return float('nan')
        out = np.flatnonzero(e > band)
        return float(self.t[out[-1] + 1] if len(out) else self.t[0])


def run(ctl: TipController, plant: RodPlant, target, n: int, dt: float, t0: float = 0.0):
    """Run n steps of dt: target, command, plant, measurement. Returns (times, commands, tips)."""
    ts, cmds, tips = [], [], []
    for k in range(n):
        t = t0 + k * dt
        ctl.set_target(target, t)
        cmd = ctl.update(t)
        tip = plant.step(None if cmd is None else cmd.field)
        ctl.set_measurement(tip, t)
        ts.append(t)
        cmds.append(None if cmd is None else cmd.field.copy())
        tips.append(tip)
    return np.array(ts), cmds, np.array(tips)


def step_response(mismatch: Mismatch, field_at_target, settings: ControllerSettings, n: int,
                  dt: float, delay: int = 1) -> StepRun:
    """Step from rest (zero field) to the plant's tip at `field_at_target` (T), n steps of dt."""
    plant = RodPlant(mismatch, delay)
    reference = RodPlant(mismatch, 0)
    target = reference.tip(np.asarray(field_at_target, dtype=float))
    start = reference.tip(np.zeros(3))
    ctl = TipController(model_for(plant, mismatch), settings)
    t, cmds, tips = run(ctl, plant, target, n, dt)
    ff = ctl.st.feedforward
    ff_miss = (float(np.linalg.norm(reference.tip(ff.field) - target)) if ff is not None
               else float('nan'))
    return StepRun(t, cmds, tips, start, target, ctl, ff_miss)


@dataclass
class CircleRun:
    """
    A step to a circle's first point, then one turn.

    Sample times (s), plant tips and targets (m).
    """

    t: np.ndarray
    tips: np.ndarray
    targets: np.ndarray
    t_circle: float
    controller: TipController

    def circle_rms(self, axes=slice(0, 3)) -> float:
        """Return the RMS of |plant tip − target| over the turn (m); axes=slice(1, 3): y, z."""
        m = self.t >= self.t_circle
        return float(np.sqrt(np.mean(np.sum((self.tips[m] - self.targets[m])[:, axes] ** 2,
                                            axis=1))))

    def step_error(self, window: float = 2.0) -> float:
        """Return the mean |plant tip − target| over the last `window` s before the turn (m)."""
        m = (self.t >= self.t_circle - window) & (self.t < self.t_circle)
        # and the state in effect at its start
        m[np.flatnonzero(self.t < self.t_circle - window)[-1:]] = True
        return float(np.mean(np.linalg.norm(self.tips[m] - self.targets[m], axis=1)))


def circle_points(model: TipStatics, radius: float = 0.005, center=(0.0, -0.005),
                  n: int = 120) -> np.ndarray:
    """Return n points of a circle in a y–z plane of prb_base, x on the reachable surface."""
    from prb_estimator.core.control.tip import inverse_statics
    pts, B = [], None
    for phi in np.linspace(0.0, 2 * np.pi, n, endpoint=False):
        y, z = center[0] + radius * np.cos(phi), center[1] + radius * np.sin(phi)
        r = inverse_statics(model, np.array([0.08, y, z]), 0.02, weights=(0.0, 1.0, 1.0), field0=B,
                            tolerance=1e-6)
        B = r.field
        pts.append(r.tip)
    return np.array(pts)


def circle_response(mismatch: Mismatch, settings: ControllerSettings, latency: float = 0.5,
                    intervals=(0.4,), processing: float = 0.3, settle: float = 12.0,
                    period: float = 40.0,
                    dt: float = 0.05, bias=(0.0, 0.0, 0.0), noise: float = 2e-5,
                    seed: int = 0) -> CircleRun:
    """
    Run the closed-loop scenario of prb_estimator.lab.closed_loop without its pipeline.

    The plant (the rod with the mismatch) shows at time t the field commanded at t − latency; a
    measurement of it (plus a constant tracker `bias` and Gaussian `noise` per axis, m) is taken at
    t and reaches the controller `processing` s later; the interval to the next measurement is
    drawn from `intervals` (s; e.g. mostly 0.4 with an occasional 4 s stall, as a loaded tracker).
    The controller updates every dt. The target steps from rest to the first point of a 10 mm
    circle (on the model's reachable surface) and goes round it once in `period` s.
    """
    rng = np.random.default_rng(seed)
    plant = RodPlant(mismatch, 0)
    model = model_for(plant, mismatch)
    path = circle_points(model)
    ext, phase = np.vstack([path, path[:1]]), np.linspace(0.0, 1.0, len(path) + 1)

    def target(t):
        u = max(0.0, t - settle) / period % 1.0
        return np.array([np.interp(u, phase, ext[:, k]) for k in range(3)])
    ctl = TipController(model, settings)
    history = collections.deque()          # (time, commanded field)
    pending = collections.deque()          # (receipt time, observation time, measured tip)
    ts, tips, targets = [], [], []
    t_next, n = 0.0, int(round((settle + period) / dt))
    applied = np.zeros(3)
    for k in range(n + 1):
        t = k * dt
        ctl.set_target(target(t), t)
        while pending and pending[0][0] <= t + 1e-12:
            ctl.set_measurement(*(lambda r, o, p: (p, r, o))(*pending.popleft()))
        cmd = ctl.update(t)
        history.append((t, np.zeros(3) if cmd is None else cmd.field.copy()))
        if t >= t_next - 1e-12:
            while history and history[0][0] <= t - latency + 1e-12:
                applied = history.popleft()[1]
            tip = plant.tip(applied)
            ts.append(t)
            tips.append(tip)
            targets.append(target(t))
            pending.append((t + processing, t, tip + np.asarray(bias) + rng.normal(0.0, noise, 3)))
            t_next = t + float(rng.choice(intervals))
    return CircleRun(np.array(ts), np.array(tips), np.array(targets), settle, ctl)
