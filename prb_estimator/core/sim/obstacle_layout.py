"""
Obstacles for the simulated lab, placed by a seed, and a field sequence pressing the tube on them.

The lab's truth for the estimator's mode that finds contacts of unknown location: rigid rings the
tube is threaded through, and/or a wall, that the field bends the tube into for part of a field
sequence (:func:`contact_sequence`) and that leave it free for the rest. Nothing here reads a
parameter of the estimator: the obstacles are placed on the rig's own truth (its rod, fixtures,
magnet and gravity, :class:`~prb_estimator.core.sim.rig.SimRig`).

How :func:`place_obstacles` places them (SI, `prb_base`). The tube's free shapes (no obstacle)
are solved for a subsample of the sequence, the field at the magnet taken as commanded (uniform,
no gradient: what coil_field_node aims at). A ring at arc length s_k (drawn in [first, last],
`spacing` apart, `fixture_clearance` of arc from every fixture) is threaded on the tube at rest:
its axis the rest tangent there, its centre moved from the rest centreline (`ring_offset`, drawn,
times the largest swing of the tube there) away from the side the tube swings to at a drawn
design step (one of the steps where it swings farthest there), so that the tube meets the rim on
that side only: the contact appears as the field turns towards it, slides along the rim and
releases. A wall is a plane across the direction
the tube's end swings to at its design step; the tube meets it with its end (a plane takes a
tube bent by loads at its end only where it bulges, which is the end). Each obstacle's clearance
is then set so that at its design step the truth's contact force is a drawn `design_force`: first
from the free tube's interference and the tube's compliance there, then corrected by solving the
contacts (:func:`~prb_estimator.core.rod.obstacles.solve_with_obstacles`) at the design steps.
A draw is kept when, through the subsampled sequence, the tube touches on a share of the steps in
`contact_share`, is free on the others, and every contact's force stays below the top of
`force_range`; else drawn again (RuntimeError after `attempts`).

What it does not do: obstacles that the tube touches at rest, friction, the magnet body beyond
the flexible tube (not tested against the obstacles, see :mod:`~prb_estimator.core.rod.obstacles`).
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field, replace
from typing import Optional, Sequence

import numpy as np

from prb_estimator.core.rod import cosserat as rm
from prb_estimator.core.rod import obstacles as ob
from prb_estimator.core.sim.experiment import Step

__all__ = ['KINDS', 'LayoutSpec', 'Layout', 'contact_sequence', 'place_obstacles',
           'ring_outline']

# the obstacle sets: 'rings' (`count` rings), 'wall' (one wall), 'mixed' (a ring and a wall)
KINDS = ('rings', 'wall', 'mixed')


def contact_sequence(n: int = 120, b: float = 0.008, turns: float = 1.0, ramp: int = 12,
                     start: float = 0.0, tilt_deg: float = 90.0,
                     tilt_swing_deg: float = 15.0) -> list[Step]:
    """
    Return a contact demo's n field steps (world, T; no force command).

    The field's magnitude rises from 0 to `b` over the first `ramp` steps, its direction at
    `start` (rad) around the tube's axis (world x), then the direction turns by `turns` full
    turns around x (tilted `tilt_deg` from x, swinging ± `tilt_swing_deg`), then the magnitude
    falls back to 0 over the last `ramp` steps. The tube, bent towards the field, sweeps round:
    it meets an obstacle of :func:`place_obstacles` as it turns towards it, slides along its rim
    and leaves it, and is free at the start and the end. 8 mT across the tube is within the
    demo's field range (4–10 mT) and the default coils' 20 A.
    """
    if n < 2 * ramp + 2 or ramp < 1:
        raise ValueError(f'the contact sequence needs ramp >= 1 and n >= 2 ramp + 2, got n={n}, '
                         f'ramp={ramp}')
    k = np.arange(n)
    mag = np.full(n, float(b))
    mag[:ramp] = b * (k[:ramp] + 1) / (ramp + 1)
    mag[n - ramp:] = b * (ramp - np.arange(ramp)) / (ramp + 1)
    mag[-1] = 0.0
    u = np.clip((k - ramp) / max(1, n - 2 * ramp - 1), 0.0, 1.0)
    beta = start + 2 * math.pi * turns * u
    alpha = np.deg2rad(tilt_deg + tilt_swing_deg * np.sin(2 * math.pi * 2 * u))
    fields = mag[:, None] * np.stack([np.cos(alpha), np.sin(alpha) * np.cos(beta),
                                      np.sin(alpha) * np.sin(beta)], 1)
    return [Step(int(i), fields[i], np.zeros(3)) for i in range(n)]


@dataclass(frozen=True)
class LayoutSpec:
    """How :func:`place_obstacles` draws obstacles (SI; see the module docstring)."""

    first: float = 0.015                  # m, the rings' arc lengths from ...
    last: float = 0.072                   # ... to (and at most the flexible length − 2 mm)
    spacing: float = 0.015                # m, between two rings
    fixture_clearance: float = 0.008      # m of arc between a ring and a fixture
    force_range: tuple = (0.008, 0.040)   # N, the contacts of interest; none above the top
    design_force: tuple = (0.018, 0.030)  # N, drawn: an obstacle's force at its design step
    # drawn: the ring's centre off the rest centreline, times the tube's largest swing there
    ring_offset: tuple = (0.8, 2.0)
    min_ring_offset: float = 1e-3       # m
    rim_radius: float = 0.5e-3            # m, the ring's wire radius
    min_rest_gap: float = 0.3e-3          # m, the least gap of the tube at rest
    swing_fraction: float = 0.6           # design steps: swing at least this of the largest
    contact_share: tuple = (0.15, 0.85)   # share of the sequence's steps with a contact
    design_steps: int = 24                # the sequence's steps solved to place and check
    corrections: int = 3                  # contact solves correcting the clearances
    attempts: int = 12
    tube_radius: float = ob.TUBE_RADIUS


@dataclass
class Layout:
    """
    Obstacles placed by :func:`place_obstacles` and what the sequence does with them.

    `steps` are the indices of the sequence's steps checked, `counts` the number of contacts at
    each, `forces` the largest contact force at each (N, 0 when free), `per_obstacle` the largest
    force on each obstacle over them (N); `info` the draw (design arc lengths and steps, forces,
    attempts, seconds).
    """

    obstacles: tuple
    kind: str
    steps: np.ndarray
    counts: np.ndarray
    forces: np.ndarray
    per_obstacle: np.ndarray
    info: dict = field(default_factory=dict)

    @property
    def contact_share(self) -> float:
        """Return the share of the checked steps with at least one contact."""
        return float(np.mean(self.counts > 0)) if len(self.counts) else 0.0


def ring_outline(ring: ob.Ring, n: int = 48) -> np.ndarray:
    """Return n + 1 points (m) round the centre circle of a ring's rim wire, closed."""
    a = ring.axis
    e1 = np.cross(a, [1.0, 0.0, 0.0] if abs(a[0]) < 0.9 else [0.0, 1.0, 0.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(a, e1)
    phi = np.linspace(0.0, 2 * math.pi, n + 1)
    return ring.centre + ring.circle_radius * (np.cos(phi)[:, None] * e1 +
                                               np.sin(phi)[:, None] * e2)


def _fields_base(rig, fields_world) -> np.ndarray:
    return np.asarray(fields_world, dtype=float).reshape(-1, 3) @ rig.R


def _free_shapes(rig, fields_base):
    """Return the free rod (no obstacle) for each field, warm-started along the sequence."""
    out, guess = [], None
    for B in fields_base:
        sol = rm.solve(rig.rod, initial_guess=guess, tol=rig.cfg.tol,
                       **rig.loads(B, np.zeros((3, 3))))
        if not sol.converged[0]:
            raise RuntimeError('the free rod did not converge for a field of the sequence')
        out.append(sol)
        guess = sol
    return out


def _tangent(sol, s):
    return sol.rotations[0, int(np.argmin(np.abs(sol.s - s)))][:, 0]


def _draw_arcs(spec, rig, n, rng) -> Optional[np.ndarray]:
    """Return n ring arc lengths `spacing` apart, clear of the fixtures, or None."""
    last = min(spec.last, rig.flex_length - 2e-3)
    grid = np.arange(spec.first, last + 1e-12, 0.5e-3)
    fixtures = np.asarray(rig.cfg.contact_arc_lengths, dtype=float)
    if fixtures.size:
        grid = grid[np.min(np.abs(grid[:, None] - fixtures[None]), axis=1)
                    >= spec.fixture_clearance]
    arcs = []
    for _ in range(n):
        ok = grid[np.all(np.abs(grid[:, None] - np.asarray(arcs)[None]) >= spec.spacing,
                         axis=1)] if arcs else grid
        if ok.size == 0:
            return None
        arcs.append(float(rng.choice(ok)))
    return np.sort(arcs)


def _design_step(swing, rng, fraction) -> int:
    """Return a drawn step among those that swing at least `fraction` of the largest."""
    top = float(np.max(swing))
    return int(rng.choice(np.flatnonzero(swing >= fraction * top)))


class _Draft:
    """
    One obstacle being placed, as a function of its clearance g (m): the rest tube's gap to it.

    `make(g)` returns the obstacle, `depth(sol, g)` how deep (m) the tube of a solution reaches
    into it (across the design direction, at the arc length `arc` where it meets it), `normal`
    its normal there (from the obstacle towards the tube), `j` the design step.
    """

    def __init__(self, make, depth, normal, arc, j):
        self.make, self.depth, self.normal, self.arc, self.j = make, depth, normal, arc, j
        self.g, self.compliance, self.target = 0.0, None, None

    def obstacle(self):
        return self.make(self.g)


def _ring_draft(spec, rest, free, s, rng):
    p0 = rest.sample([s])[0, 0]
    t0 = _tangent(rest, s)
    d = np.array([f.sample([s])[0, 0] - p0 for f in free])
    d -= (d @ t0)[:, None] * t0
    swing = np.linalg.norm(d, axis=1)
    j = _design_step(swing, rng, spec.swing_fraction)
    u = d[j] / swing[j]
    eps = max(spec.min_ring_offset, rng.uniform(*spec.ring_offset) * float(swing.max()))
    r = spec.tube_radius

    def make(g):
        return ob.Ring(p0 - eps * u, t0, r + eps + g, spec.rim_radius)

    def depth(sol, g):
        q = sol.sample([s])[0, 0] - p0
        q -= (q @ t0) * t0
        return float(np.linalg.norm(q + eps * u)) - eps - g
    return _Draft(make, depth, -u, s, j)


def _wall_draft(spec, rest, free, rng):
    L = rest.s[-1]
    p0 = rest.tip_position[0]
    t0 = rest.tip_tangent[0]
    d = np.array([f.tip_position[0] - p0 for f in free])
    d -= (d @ t0)[:, None] * t0
    swing = np.linalg.norm(d, axis=1)
    j = _design_step(swing, rng, spec.swing_fraction)
    u = d[j] / swing[j]
    grid = np.linspace(0.0, L, 165)
    reach = float(np.max(rest.sample(grid)[0] @ u))    # the rest tube's farthest towards u
    r = spec.tube_radius

    def make(g):
        return ob.Wall((reach + r + g) * u, -u)

    def depth(sol, g):
        return float(np.max(sol.sample(grid)[0] @ u)) - reach - g
    arc = float(grid[int(np.argmax(free[j].sample(grid)[0] @ u))])
    return _Draft(make, depth, -u, arc, j)


def _compliance(rig, sol, B, s, n, f0=5e-3):
    """Return the tube's compliance (m/N) at arc length s along n, loaded as in sol."""
    s = min(s, rig.flex_length)
    loaded = rm.solve(rig.rod, point_loads=[rm.PointLoad(s, f0 * n)], initial_guess=sol,
                      tol=rig.cfg.tol, **rig.loads(B, np.zeros((3, 3))))
    if not loaded.converged[0]:
        return None
    c = float((loaded.sample([s])[0, 0] - sol.sample([s])[0, 0]) @ n) / f0
    return c if c > 0 else None


def _solve(rig, obstacles, B, warm=None):
    return ob.solve_with_obstacles(rig.rod, obstacles, tube_radius=rig.cfg.tube_radius,
                                   rod_tol=rig.cfg.tol, warm_start=warm,
                                   **rig.loads(B, np.zeros((3, 3))))


def _run(rig, obstacles, fields_base):
    """Return per step (count, largest force, forces per obstacle) through the fields, or None."""
    counts, largest, per = [], [], np.zeros(len(obstacles))
    warm = None
    for B in fields_base:
        res = _solve(rig, obstacles, B, warm)
        if not res.converged:
            return None
        warm = res
        mags = [c.magnitude for c in res.contacts]
        counts.append(len(mags))
        largest.append(max(mags, default=0.0))
        for c in res.contacts:
            per[c.obstacle] = max(per[c.obstacle], c.magnitude)
    return np.array(counts), np.array(largest), per


def place_obstacles(rig, seed, kind: str = 'rings', count: int = 2,
                    fields_world: Optional[Sequence] = None,
                    spec: LayoutSpec = LayoutSpec()) -> Layout:
    """
    Return obstacles for `rig` drawn from `seed` that the field sequence presses the tube on.

    `rig`: a :class:`~prb_estimator.core.sim.rig.SimRig` (its obstacles are ignored: the layout
    is placed on the free tube). `kind`: 'rings' (`count` rings, 1 or 2), 'wall' (one wall) or
    'mixed' (a ring and a wall). `fields_world`: the field at the magnet for each step (T,
    world), default :func:`contact_sequence`'s. The same seed, rig and fields give the same
    obstacles. See the module docstring for how they are placed and checked.
    """
    if kind not in KINDS:
        raise ValueError(f'kind must be one of {KINDS}, got {kind!r}')
    if kind == 'rings' and count not in (1, 2):
        raise ValueError(f'count must be 1 or 2 rings, got {count!r}')
    t0 = time.perf_counter()
    rng = seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)
    if fields_world is None:
        fields_world = [st.field for st in contact_sequence()]
    fields_world = np.asarray(fields_world, dtype=float).reshape(-1, 3)
    idx = np.unique(np.linspace(0, len(fields_world) - 1,
                                min(spec.design_steps, len(fields_world))).round().astype(int))
    fb = _fields_base(rig, fields_world[idx])
    bare = rig if not rig.obstacles else type(rig)(replace(rig.cfg, obstacles=()), rig.coils)
    rest = bare.rest
    free = _free_shapes(bare, fb)
    kinds = {'rings': ['ring'] * count, 'wall': ['wall'], 'mixed': ['ring', 'wall']}[kind]
    n_rings = kinds.count('ring')
    reasons: dict = {}

    def reject(why):
        reasons[why] = reasons.get(why, 0) + 1

    for attempt in range(1, spec.attempts + 1):
        arcs = _draw_arcs(spec, bare, n_rings, rng) if n_rings else np.zeros(0)
        if arcs is None:
            raise RuntimeError('no arc lengths for the rings clear of the fixtures')
        drafts = []
        for k, what in enumerate(kinds):
            d = (_ring_draft(spec, rest, free, float(arcs[k]), rng) if what == 'ring'
                 else _wall_draft(spec, rest, free, rng))
            d.target = rng.uniform(*spec.design_force)
            # the free tube's reach into it at the design step, and the compliance there
            depth = d.depth(free[d.j], 0.0)
            d.compliance = _compliance(bare, free[d.j], fb[d.j], d.arc, d.normal)
            if d.compliance is None or depth <= 0:
                break
            d.g = depth - d.target * d.compliance
            drafts.append(d)
        if len(drafts) != len(kinds):
            reject('design')
            continue
        if any(d.g < spec.min_rest_gap for d in drafts):
            reject('reach')        # the field does not swing the tube far enough there
            continue
        # the free tube's reach into the obstacles along the sequence: a contact needs one
        free_share = float(np.mean([any(d.depth(f, d.g) > 0 for d in drafts) for f in free]))
        if not spec.contact_share[0] <= free_share <= spec.contact_share[1]:
            reject('share')
            continue
        # correct the clearances by the contacts' forces at the design steps
        failed = False
        for _ in range(spec.corrections):
            obstacles = [d.obstacle() for d in drafts]
            errs = []
            for k, d in enumerate(drafts):
                res = _solve(bare, obstacles, fb[d.j])
                if not res.converged:
                    failed = True
                    break
                f = max((c.magnitude for c in res.contacts if c.obstacle == k), default=0.0)
                if f <= 0.0:       # not touched: from the solved tube's reach into it
                    d.g += d.depth(res.solution, d.g) - d.target * d.compliance
                else:
                    d.g += (f - d.target) * d.compliance
                errs.append(abs(f - d.target) / d.target)
            if failed or any(d.g < spec.min_rest_gap for d in drafts) or max(errs) < 0.1:
                break
        if failed:
            reject('solve')
            continue
        if any(d.g < spec.min_rest_gap for d in drafts):
            reject('reach')
            continue
        obstacles = tuple(d.obstacle() for d in drafts)
        P = rest.sample(np.linspace(0.0, rest.s[-1], 329))[0]
        if min(float(o.gap(P, spec.tube_radius).min()) for o in obstacles) < \
                spec.min_rest_gap - 1e-9:
            reject('rest')
            continue
        if any(o.gap(np.zeros(3), spec.tube_radius) <= 0 for o in obstacles):
            reject('clamp')
            continue
        run = _run(bare, obstacles, fb)
        if run is None:
            reject('sequence solve')
            continue
        counts, largest, per = run
        share = float(np.mean(counts > 0))
        if not spec.contact_share[0] <= share <= spec.contact_share[1]:
            reject('share')
            continue
        if largest.max() > spec.force_range[1] or per.min() < spec.force_range[0]:
            reject('force')
            continue
        info = {'attempts': attempt, 'rejected': dict(reasons), 'kinds': kinds,
                'design_steps': [int(idx[d.j]) for d in drafts],
                'design_forces': [d.target for d in drafts],
                'design_arcs': [d.arc for d in drafts],
                'clearances': [d.g for d in drafts],
                'seconds': time.perf_counter() - t0}
        return Layout(obstacles, kind, idx, counts, largest, per, info)
    raise RuntimeError(f'no obstacle layout in {spec.attempts} attempts (rejected: {reasons})')
