"""
The options of the closed-loop scenario in the simulated lab (prb_estimator.lab.closed_loop).

Variants: `fixtures` (the two fixtures at 30 and 60 mm, where the rod rests at zero field; the
controller's model gets their positions from sim_rig_node's `constraints`), `realism` `ideal`
(the truth is the nominal rod and coil model: model-form error only) or `lab` (the truth is
drawn from `realism_seed` within the lab's uncertainties, coil_field_node uses the Hall-probe
field map; see prb_estimator.core.sim.realism), the loop closed on the tracker
(`tracker/tip_pose`) or on the estimator (`prb/tip_pose`), any `feedback` mode (`none` gives the
feed-forward-only baseline).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

REALISMS = ('ideal', 'lab')
MEASUREMENTS = ('tracker', 'estimator')


@dataclass
class ClosedLoopOptions:
    """One run of the scenario: the path, the controller, the simulated lab, the outputs."""

    out: Path = Path('out/closed_loop')
    domain_id: int = 80
    # m (None: 5 mm, a 10 mm circle; 2 mm with fixtures, all the field reaches)
    radius: float | None = None
    # (y, z) of its centre in prb_base, m (None: (0, -5) mm; (0, -10) mm with fixtures)
    center: tuple | None = None
    period: float = 40.0               # s per turn
    turns: float = 1.0
    # s of the step phase (target fixed at the circle's start) at least, and until
    # step_measurements measurements arrived after the step (at most 10 settle)
    settle: float = 12.0
    step_measurements: int = 40
    measurement: str = 'tracker'       # 'tracker' (tracker/tip_pose) or 'estimator' (prb/tip_pose)
    # the controller's tracker registration: 'clamp' or 'none' (None: 'clamp' with the tracker;
    # the estimator's tip is not registered)
    registration: str | None = None
    fixtures: bool = False             # the two fixtures (FIXTURE_ARCS) or a free manipulator
    realism: str = 'ideal'             # the simulated lab's profile: 'ideal' or 'lab'
    realism_seed: int = 1              # the lab draw ('lab')
    prb_set: str = 'table1'
    ki: float = 1.0
    kp: float = 0.0
    # s: the sim's actuation latency (the rod's solve per step, the cameras)
    target_lead: float = 0.8
    # s, for the predictor: command → measured motion (None: 0.7 through the rig and tracker,
    # 0.05 with the estimator)
    actuation_delay: float | None = None
    delay_spread: float | None = None  # s, ± its uncertainty (None: 0.4 with the tracker, 0.05)
    feedback: str = 'predictor'
    # lead by the controller's latency estimate (None: with the tracker only; the estimator sees
    # the field at once, not the rig's latency)
    adaptive_lead: bool | None = None
    b_max: float = 0.02
    max_field_rate: float = 0.02
    # Hz: the tracker's CPU time per image pair bounds its rate, faster frames only take CPU from
    # the rig
    camera_rate: float = 5.0
    # Hz of the controller's commands and the coil node's currents (both above the tracker's
    # rate; the coils' watchdog is 0.5 s)
    loop_rate: float = 20.0
    rod_steps: int = 8                 # RK4 steps of the simulated rod
    target_rate: float = 10.0          # Hz of target_tip messages
    settle_band: float = 0.05          # settling: |error| stays within this fraction of the step
    settle_floor: float = 3e-4         # m, but never a band narrower than this
    plot: bool = True
    quiet: bool = False
    params: dict = field(default_factory=dict)   # extra tip_controller_node parameters


def circle_of(opts: ClosedLoopOptions) -> tuple[float, tuple]:
    """Return the circle's radius and centre (the defaults depend on the fixtures)."""
    if opts.radius is None:
        radius = 0.002 if opts.fixtures else 0.005
    else:
        radius = float(opts.radius)
    if opts.center is None:
        center = (0.0, -0.010) if opts.fixtures else (0.0, -0.005)
    else:
        center = tuple(opts.center)
    return radius, center


def registration_of(opts: ClosedLoopOptions) -> str:
    """Return the controller's registration: 'clamp' on the tracker unless told, never else."""
    if opts.registration is None:
        return 'clamp' if opts.measurement == 'tracker' else 'none'
    if opts.registration not in ('clamp', 'none'):
        raise ValueError(f"registration must be 'clamp' or 'none', got {opts.registration!r}")
    return opts.registration
