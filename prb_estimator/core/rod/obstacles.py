"""
Rigid obstacles for the reference rod, and the rod's equilibrium pressed against them.

Obstacles (`prb_base`, SI). An :class:`Obstacle` is a rigid solid given by its signed distance
d(x) (> 0 outside, < 0 inside) and the gradient of d, the unit normal pointing away from the
solid. The tube is a round section of radius r around the centreline r(s), so its gap to an
obstacle at s is g(s) = d(r(s)) − r and the contact normal is n = ∇d(r(s)): the tube's surface
touches the obstacle when g = 0, and the force of a frictionless contact, λ n, passes through the
centreline (a round section: no moment about it). Shapes: :class:`Wall` (a plane half-space) and
:class:`Ring` (a rigid torus: a circular hole of inner radius a around an axis, the rim a round
wire of radius ρ; a tube threaded through it touches the rim from inside).

The equilibrium (:func:`solve_with_obstacles`). Frictionless unilateral point contacts whose arc
lengths are found, on the Kirchhoff rod of :mod:`.cosserat`. A contact k of obstacle o_k at s_k
is a :class:`~.cosserat.PointLoad` F_k (3 unknowns) with

    g(s_k) = 0,   g'(s_k) = n_k · d1(s_k) = 0   (the tube touches where its gap is least),
    F_k · e_1 = F_k · e_2 = 0   (e_1, e_2 ⊥ n_k: no friction),   λ_k = F_k · n_k ≥ 0,
    g(s) ≥ −tol everywhere else,

or, at the rod's end, s_k = L with g(L) = 0 and g'(L) ≤ 0. The unknowns (F_k, s_k) of the active
set are found by Newton; the normal's dependence on the contact point (a ring's rim) is in the
equations, so Newton converges on it too. Its Jacobian is by finite differences from one batched
rod solve (one case per column): a force column perturbs F_k; an s column moves the load by δ,
which to first order is the moment δ d1(s_k) × F_k at s_k (the segment between s_k and s_k + δ
carries F_k), so every column keeps the knots and shares one batch; the move of the evaluation
point adds the residuals' derivatives along the rod (d1 and d1' = R K⁻¹ Rᵀ m × d1 at s_k). The
Jacobian is kept while it converges fast (a chord method), Newton steps are damped by a line
search and may not take a contact to the other side of its obstacle (its normal turning by more
than 60°). The active set: start with no contact; after each Newton solve release the contact of
the most negative λ, merge two contacts of one obstacle closer than `merge_distance`, and add a
contact at the deepest point of every run of samples (every `check_spacing` along s) where the
tube penetrates by more than `tol`; stop when none of these applies.

The load ramp. A thin obstacle (a ring) can be skipped by a large displacement, and a contact
can settle on the wrong side of a rim; the field is therefore ramped from the rest state (no
field: the dipole moment scaled by α from 0 to 1), the contacts and the rod extrapolated from the
two steps before (a secant), a step halved when it fails or when a point of the tube may have
passed through a thin obstacle in it, doubled after one that worked: a quasi-static loading, as
the lab applies the field. With walls only the first step is usually the whole load.

What it models: point contacts of a round tube's centreline distance against smooth rigid
obstacles, without friction (the force is along the normal, no tangential or axial part). What it
does not: friction (stick or slip), the tube's ovalisation or any contact stiffness (the obstacle
and the section are rigid), the magnet body at the end beyond the tube (its `offset` part is not
tested against the obstacles; only the tube from s = 0 to L is), contacts along the clamp side
of s = `min_arc`. A line contact (the tube lying along a flat wall over an interval) appears as
two point contacts at the ends of the interval; for a weightless rod that is exact (on the wall
the tube is straight, the shear force vanishes and the wall pushes only at the ends); with the
tube's own weight (`Rod.linear_density`), the distributed reaction along the interval is lumped
into its ends.

Truth frames (:func:`contact_frame`): walls or rings near the tube that the field bends the tube
into, with 0, 1 or 2 contacts at 15–72 mm with 8–40 mN each: the lab's truth for an estimator
that is not told the obstacles (see the function for how they are drawn). A wall (a plane) can
take the tube only where the tube bulges towards it; pressed by the field's loads at the tip,
the tube bends towards a wall and meets it with its end, so most wall draws are rejected (the
tube at rest would cross the plane); rings take it anywhere.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field, replace
from typing import Optional, Sequence

import numpy as np

from prb_estimator.core.model import catheter
from prb_estimator.core.rod import cosserat as rm

__all__ = ['Obstacle', 'Wall', 'Ring', 'Contact', 'ObstacleSolution', 'solve_with_obstacles',
           'ContactFrameSpec', 'ContactFrame', 'contact_frame', 'catheter_rod', 'TUBE_RADIUS',
           'GAP_TOL']

TUBE_RADIUS = catheter.TUBE_RADIUS     # m, the catheter's outer radius (OD 2 mm)
GAP_TOL = 1e-6                         # m, the gaps' tolerance
GRAVITY = np.array(catheter.GRAVITY)   # m/s², prb_base


def catheter_rod(stiffness_scale: float = 1.0, tube_weight: bool = False) -> rm.Rod:
    """Return the 82 mm catheter of :mod:`~prb_estimator.core.model.catheter` as a rod."""
    return rm.Rod(catheter.LENGTH, catheter.YOUNGS_MODULUS * stiffness_scale,
                  catheter.SECOND_MOMENT, poisson=catheter.POISSON,
                  linear_density=catheter.TUBE_LINEAR_DENSITY if tube_weight else 0.0)


def _unit(v, name) -> np.ndarray:
    a = np.asarray(v, dtype=float).reshape(-1)
    n = np.linalg.norm(a) if a.shape == (3,) else np.nan
    if not (np.isfinite(n) and n > 0):
        raise ValueError(f'{name} must be a non-zero finite 3-vector, got {v!r}')
    return a / n


def _point(v, name) -> np.ndarray:
    a = np.asarray(v, dtype=float).reshape(-1)
    if a.shape != (3,) or not np.all(np.isfinite(a)):
        raise ValueError(f'{name} must be a finite 3-vector, got {v!r}')
    return a


# ----------------------------------------------------------------------------------------------
# Obstacles
# ----------------------------------------------------------------------------------------------

class Obstacle:
    """
    A rigid obstacle: its signed distance d(x) (m, > 0 outside) and unit normal ∇d(x).

    Subclasses give `distance` and `gradient` for points (..., 3), `thickness` (m: the narrowest
    width of the solid, inf for a half-space: how far a point may move in one load step without
    skipping it) and `to_dict`.
    """

    thickness = math.inf
    kind = 'obstacle'

    def distance(self, x) -> np.ndarray:
        """Return the signed distances to the surface (m, shape (...,)) of points (..., 3)."""
        raise NotImplementedError

    def gradient(self, x) -> np.ndarray:
        """Return the unit normal (..., 3), ∇d, at points x (..., 3)."""
        raise NotImplementedError

    def gap(self, x, radius: float = 0.0) -> np.ndarray:
        """Return the gaps d − radius (...,) of a tube of `radius` (m) around the points."""
        return self.distance(x) - radius

    def normal_curvature(self, x, t, h: float = 1e-6) -> np.ndarray:
        """Return t · (∇²d) t (1/m) at points x (..., 3) along unit t (..., 3), by differences."""
        x, t = np.asarray(x, dtype=float), np.asarray(t, dtype=float)
        dg = self.gradient(x + h * t) - self.gradient(x - h * t)
        return np.sum(dg * t, axis=-1) / (2.0 * h)

    def to_dict(self) -> dict:
        """Return the obstacle as JSON values (SI)."""
        raise NotImplementedError


@dataclass(frozen=True, eq=False)
class Wall(Obstacle):
    """A plane wall: the half-space behind `point` (m), `normal` its outward normal (unit)."""

    point: np.ndarray
    normal: np.ndarray
    kind = 'wall'

    def __post_init__(self):
        object.__setattr__(self, 'point', _point(self.point, 'wall point'))
        object.__setattr__(self, 'normal', _unit(self.normal, 'wall normal'))

    def distance(self, x) -> np.ndarray:
        """Return n · (x − point)."""
        return (np.asarray(x, dtype=float) - self.point) @ self.normal

    def gradient(self, x) -> np.ndarray:
        """Return the wall's normal at every point."""
        x = np.asarray(x, dtype=float)
        return np.broadcast_to(self.normal, x.shape).copy()

    def normal_curvature(self, x, t, h: float = 1e-6) -> np.ndarray:
        """Return zeros: a plane."""
        return np.zeros(np.asarray(x, dtype=float).shape[:-1])

    def to_dict(self) -> dict:
        """Return the wall as JSON values (SI)."""
        return {'kind': self.kind, 'point': self.point.tolist(), 'normal': self.normal.tolist()}


@dataclass(frozen=True, eq=False)
class Ring(Obstacle):
    """
    A rigid ring: a torus around `axis` through `centre` (m), hole radius `inner_radius` (m).

    The rim is a round wire of radius `rim_radius` (m) whose centre circle has radius
    inner_radius + rim_radius: d(x) = √((ρ − R_c)² + h²) − ρ_rim with h = (x − c)·a and ρ the
    distance from the axis. A tube threaded through the hole touches the rim from inside. On the
    axis itself (ρ = 0, normal undefined) the normal is taken along a fixed perpendicular.
    """

    centre: np.ndarray
    axis: np.ndarray
    inner_radius: float
    rim_radius: float = 0.5e-3
    kind = 'ring'

    def __post_init__(self):
        object.__setattr__(self, 'centre', _point(self.centre, 'ring centre'))
        object.__setattr__(self, 'axis', _unit(self.axis, 'ring axis'))
        for name in ('inner_radius', 'rim_radius'):
            v = float(getattr(self, name))
            if not (np.isfinite(v) and v > 0):
                raise ValueError(f'ring {name} must be positive, got {getattr(self, name)!r}')
            object.__setattr__(self, name, v)

    @property
    def thickness(self) -> float:
        """Return the rim wire's diameter (m)."""
        return 2.0 * self.rim_radius

    @property
    def circle_radius(self) -> float:
        """Return the radius of the rim wire's centre circle (m)."""
        return self.inner_radius + self.rim_radius

    def _parts(self, x):
        q = np.asarray(x, dtype=float) - self.centre
        h = q @ self.axis
        radial = q - h[..., None] * self.axis
        rho = np.linalg.norm(radial, axis=-1)
        # on the axis: any perpendicular (the distance does not depend on it)
        perp = np.cross(self.axis, [1.0, 0.0, 0.0] if abs(self.axis[0]) < 0.9 else [0.0, 1.0, 0.0])
        perp /= np.linalg.norm(perp)
        safe = rho > 1e-15
        e_r = np.where(safe[..., None], radial / np.where(safe, rho, 1.0)[..., None], perp)
        return h, rho, e_r

    def distance(self, x) -> np.ndarray:
        """Return the distance to the rim wire's surface."""
        h, rho, _ = self._parts(x)
        return np.hypot(rho - self.circle_radius, h) - self.rim_radius

    def gradient(self, x) -> np.ndarray:
        """Return the unit vector from the nearest point of the rim's centre circle."""
        h, rho, e_r = self._parts(x)
        v = (rho - self.circle_radius)[..., None] * e_r + h[..., None] * self.axis
        return v / np.linalg.norm(v, axis=-1, keepdims=True)

    def to_dict(self) -> dict:
        """Return the ring as JSON values (SI)."""
        return {'kind': self.kind, 'centre': self.centre.tolist(), 'axis': self.axis.tolist(),
                'inner_radius': self.inner_radius, 'rim_radius': self.rim_radius}


# ----------------------------------------------------------------------------------------------
# Results
# ----------------------------------------------------------------------------------------------

@dataclass(frozen=True, eq=False)
class Contact:
    """
    One contact of the solved rod (SI, `prb_base`).

    `point` is the centreline's point at `arc_length`, `surface_point` where the tube touches the
    obstacle (point − r n), `normal` the obstacle's normal there (from the obstacle towards the
    tube), `magnitude` λ ≥ 0 and `force` = λ n the force the obstacle exerts on the rod,
    `obstacle` the index of the obstacle in the list given, `gap` the solved gap (≈ 0), `at_end`
    a contact at the rod's end s = L.
    """

    arc_length: float
    point: np.ndarray
    surface_point: np.ndarray
    normal: np.ndarray
    force: np.ndarray
    obstacle: int
    gap: float
    at_end: bool = False

    @property
    def magnitude(self) -> float:
        """Return λ = F · n (N)."""
        return float(self.force @ self.normal)

    def to_dict(self) -> dict:
        """Return the contact as JSON values (SI)."""
        return {'arc_length': self.arc_length, 'point': self.point.tolist(),
                'surface_point': self.surface_point.tolist(), 'normal': self.normal.tolist(),
                'force': self.force.tolist(), 'magnitude': self.magnitude,
                'obstacle': self.obstacle, 'gap': self.gap, 'at_end': self.at_end}


class ContactList:
    """The contacts' arrays of a result that holds `contacts` (:class:`Contact`, base to tip)."""

    @property
    def n_contacts(self) -> int:
        return len(self.contacts)

    @property
    def arc_lengths(self) -> np.ndarray:
        return np.array([c.arc_length for c in self.contacts])

    @property
    def forces(self) -> np.ndarray:
        """Return the contacts' forces on the rod (n, 3), N."""
        return np.array([c.force for c in self.contacts]).reshape(-1, 3)

    @property
    def points(self) -> np.ndarray:
        """Return where the contacts act on the centreline, m (n, 3)."""
        return np.array([c.point for c in self.contacts]).reshape(-1, 3)


@dataclass
class ObstacleSolution(ContactList):
    """
    The rod against the obstacles: the rod (one case) and the contacts found, base to tip.

    `converged`: every step's Newton converged and the last active set is consistent (gaps
    ≥ −tol, contacts' gaps within tol, λ ≥ 0). `min_gap`: the least gap over the checked
    samples of all obstacles (m). `newton_iterations` counts Newton steps over all stages,
    `active_set_changes` the contacts added, dropped or merged, `rod_solves` the calls of
    :func:`~.cosserat.solve` (each a batch). `warm_started`: solved from the `warm_start` given
    at the full load (one stage), not by the ramp from rest.
    """

    solution: rm.RodSolution
    contacts: tuple
    converged: bool
    stages: int
    newton_iterations: int
    active_set_changes: int
    rod_solves: int
    min_gap: float
    seconds: float
    message: str = ''
    warm_started: bool = False


# ----------------------------------------------------------------------------------------------
# The solver
# ----------------------------------------------------------------------------------------------

@dataclass
class _Active:
    """A contact of the active set: obstacle, arc length, force (3,), at the end or not."""

    obstacle: int
    s: float
    force: np.ndarray
    at_end: bool = False
    side: Optional[np.ndarray] = None    # the normal when last solved: the side it touches


class _Problem:
    """The rod, its loads and the obstacles; rod solves with the contacts as point loads."""

    EPS_F = 1e-4         # N, the force columns' step
    EPS_S = 1e-4         # m, the arc length columns' step (as the moment δ d1 × F)
    EPS_EVAL = 1e-6      # m, the step along s of the evaluation point's derivative

    def __init__(self, rod, obstacles, radius, magnet, solve_kw, point_loads, check_spacing,
                 min_arc, tol, max_force):
        self.rod, self.obstacles, self.radius = rod, list(obstacles), float(radius)
        self.magnet, self.kw, self.point_loads = magnet, solve_kw, list(point_loads)
        self.L = rod.length
        n = max(2, int(math.ceil(self.L / check_spacing)) + 1)
        self.grid = np.linspace(0.0, self.L, n)
        self.min_arc, self.tol, self.max_force = float(min_arc), float(tol), float(max_force)
        self.kinv = 1.0 / rod.stiffness
        self.alpha = 1.0
        self.solves = 0

    def magnet_at(self, alpha):
        if self.magnet is None or alpha == 1.0:
            return self.magnet
        return replace(self.magnet,
                       dipole_moment=alpha * np.asarray(self.magnet.dipole_moment, dtype=float))

    def solve(self, active, forces, moments=None, warm=None):
        """Solve B cases with forces (B, K, 3) (and moments) at the active contacts."""
        B = forces.shape[0]

        def per(a):
            return None if a is None else (a if B > 1 else a[0])
        loads = []
        for pl in self.point_loads:
            loads.append(pl if B == 1 else rm.PointLoad(
                pl.arc_length, None if pl.force is None else np.broadcast_to(
                    np.asarray(pl.force, float), (B, 3)),
                None if pl.moment is None else np.broadcast_to(
                    np.asarray(pl.moment, float), (B, 3))))
        for k, c in enumerate(active):
            loads.append(rm.PointLoad(c.s, per(forces[:, k]),
                                      None if moments is None else per(moments[:, k])))
        guess = None
        if warm is not None:
            guess = np.repeat(np.asarray(warm, dtype=float).reshape(1, -1), B, axis=0)
        self.solves += 1
        return rm.solve(self.rod, point_loads=loads, magnet=self.magnet_at(self.alpha),
                        initial_guess=guess, **self.kw)

    def node(self, sol, s):
        return int(np.argmin(np.abs(sol.s - s)))

    def at(self, sol, c, case=0):
        """Return the centreline point, tangent and curvature vector d1' at a contact."""
        i = self.node(sol, c.s)
        R = sol.rotations[case, i]
        m = sol.internal_moment[case, i]
        w = R @ (self.kinv * (R.T @ m))        # spatial curvature R K^-1 R^T m
        t = R[:, 0]
        return sol.positions[case, i], t, np.cross(w, t)

    def equations(self, c, p, t, F):
        """
        Return a contact's residuals at point p, tangent t with force F.

        The gap, the slope n·t (not at the end) and the force's two components normal to n
        (scaled by FORCE_SCALE to metres of gap).
        """
        o = self.obstacles[c.obstacle]
        n = o.gradient(p)
        e1 = t - (t @ n) * n
        ne = np.linalg.norm(e1)
        e1 = e1 / ne if ne > 1e-12 else np.cross(n, [1.0, 0.0, 0.0])
        e1 /= np.linalg.norm(e1)
        e2 = np.cross(n, e1)
        out = [float(o.gap(p, self.radius))]
        if not c.at_end:
            out.append(float(n @ t))
        out += [float(F @ e1), float(F @ e2)]
        return np.array(out)

    def residual(self, sol, active, forces, case=0):
        """Return the active set's residuals (stacked per contact)."""
        if not active:
            return np.zeros(0)
        return np.concatenate([self.equations(c, *self.at(sol, c, case)[:2], F)
                               for c, F in zip(active, forces)])

    def along(self, sol, c, F):
        """Return d(residual)/ds of a contact as its evaluation point moves along the rod."""
        p, t, kappa = self.at(sol, c)
        h = self.EPS_EVAL
        up = self.equations(c, p + h * t, t + h * kappa, F)
        down = self.equations(c, p - h * t, t - h * kappa, F)
        return (up - down) / (2.0 * h)

    def gaps(self, sol):
        """Return the tube's gaps on the grid (n_obstacles, n_grid) and its points (n_grid, 3)."""
        P = sol.sample(self.grid)[0]
        G = np.array([o.gap(P, self.radius) for o in self.obstacles]).reshape(-1, len(self.grid))
        return G, P


# residuals per contact: gap (m), slope (scaled to m over S_SCALE), force normal to n (N)
_SCALES = {'gap': 1e-3, 'slope': 1.0, 'force': 1e-2}


def _layout(active):
    """Return per contact its kinds of residual rows and of unknowns."""
    rows, cols = [], []
    for k, c in enumerate(active):
        rows += [(k, 'gap')] + ([] if c.at_end else [(k, 'slope')]) + [(k, 'force')] * 2
        cols += [(k, 'F', i) for i in range(3)] + ([] if c.at_end else [(k, 's', 0)])
    return rows, cols


class _Newton:
    """Newton on the active set's forces and arc lengths; its Jacobian kept while it works."""

    S_TOL = 1e-7         # m, the arc lengths' tolerance (as predicted from the slope)
    F_TOL = 1e-9         # N, the forces' part normal to the obstacle

    def __init__(self, prob: _Problem, max_iter: int):
        self.prob, self.max_iter = prob, max_iter
        self.J, self.key = None, None
        self.iterations = 0

    def evaluate(self, active, warm):
        forces = np.array([c.force for c in active]).reshape(1, len(active), 3)
        sol = self.prob.solve(active, forces, warm=warm)
        if not sol.converged[0]:
            return None
        return sol, self.prob.residual(sol, active, forces[0])

    def normals(self, sol, active):
        return [self.prob.obstacles[c.obstacle].gradient(self.prob.at(sol, c)[0])
                for c in active]

    def same_side(self, sol, active, start) -> bool:
        """Return whether no contact turned to another side of its obstacle (over 60°)."""
        return all(float(a @ b) > 0.5 for a, b in zip(self.normals(sol, active), start))

    def merit(self, res, rows):
        return float(np.sqrt(sum((r / _SCALES[kind]) ** 2 for r, (_, kind) in zip(res, rows))))

    def done(self, sol, active, res, rows):
        prob = self.prob
        for r, (k, kind) in zip(res, rows):
            if kind == 'gap' and abs(r) > 0.1 * prob.tol:
                return False
            if kind == 'force' and abs(r) > self.F_TOL:
                return False
            if kind == 'slope':
                curv = max(prob.along(sol, active[k], active[k].force)[1], 1.0 / prob.L)
                if abs(r) > curv * self.S_TOL:
                    return False
        return True

    def jacobian(self, sol, active, res, rows, cols):
        prob = self.prob
        K = len(active)
        F = np.array([c.force for c in active])
        C = len(cols)
        Fb = np.repeat(F[None], C, axis=0)
        Mb = np.zeros_like(Fb)
        for col, (k, kind, i) in enumerate(cols):
            if kind == 'F':
                Fb[col, k, i] += prob.EPS_F
            else:          # moving the load by δ is the moment δ d1 × F there
                Mb[col, k] = prob.EPS_S * np.cross(prob.at(sol, active[k])[1], F[k])
        fd = prob.solve(active, Fb, Mb, warm=sol.unknowns[0])
        if not fd.converged.all():
            return None
        J = np.empty((len(res), C))
        for col, (k, kind, i) in enumerate(cols):
            Fc = F.copy()
            if kind == 'F':
                Fc[k, i] += prob.EPS_F
            rc = prob.residual(fd, active, Fc, case=col)
            J[:, col] = (rc - res) / (prob.EPS_F if kind == 'F' else prob.EPS_S)
        first = {k: rows.index((k, 'gap')) for k in range(K)}
        for col, (k, kind, i) in enumerate(cols):
            if kind == 's':    # the evaluation point moves with s_k
                d = prob.along(sol, active[k], F[k])
                J[first[k]:first[k] + len(d), col] += d
        return J

    def apply(self, active, base, step, cols, t):
        """Set the active set to base (force, s, at_end) plus t step."""
        prob = self.prob
        for c, (F, s, end) in zip(active, base):
            c.force, c.s, c.at_end = F.copy(), s, end
        ds = np.array([step[j] for j, col in enumerate(cols) if col[1] == 's'])
        big = np.max(np.abs(t * ds), initial=0.0)
        shrink = min(1.0, 2e-3 / big) if big > 0 else 1.0     # at most 2 mm of arc per step
        for j, (k, kind, i) in enumerate(cols):
            if kind == 'F':
                active[k].force[i] += t * step[j]
            else:
                s = base[k][1] + shrink * t * step[j]
                if s >= prob.L:
                    s, active[k].at_end = prob.L, True
                active[k].s = float(max(prob.min_arc, s))

    def solve(self, active, warm):
        """Return (ok, solution): the active set's gaps, slopes and tangential forces zero."""
        prob = self.prob
        ev = self.evaluate(active, warm)
        if ev is None:
            return False, None
        sol, res = ev
        if not active:
            return True, sol
        start = [c.side for c in active]
        now = self.normals(sol, active)
        start = [n if a is None else a for a, n in zip(start, now)]
        if not self.same_side(sol, active, start):
            return False, sol
        fresh = False
        for _ in range(self.max_iter):
            rows, cols = _layout(active)
            if self.key != tuple(cols):
                self.J, self.key = None, tuple(cols)
            if self.done(sol, active, res, rows):
                for c, n in zip(active, self.normals(sol, active)):
                    c.side = n
                return True, sol
            if self.J is None:
                self.J = self.jacobian(sol, active, res, rows, cols)
                fresh = True
                if self.J is None:
                    return False, sol
            try:
                step = np.linalg.solve(self.J, -res)
            except np.linalg.LinAlgError:
                step = np.linalg.lstsq(self.J, -res, rcond=None)[0]
            if not np.all(np.isfinite(step)):
                return False, sol
            self.iterations += 1
            base = [(c.force.copy(), c.s, c.at_end) for c in active]
            m0 = self.merit(res, rows)
            t, accepted = 1.0, None
            for _ls in range(6):
                self.apply(active, base, step, cols, t)
                if max(np.linalg.norm(c.force) for c in active) <= prob.max_force:
                    ev = self.evaluate(active, sol.unknowns[0])
                    # a contact that reached the end changes the equations: taken as it is
                    if ev is not None and self.same_side(ev[0], active, start) and (
                            len(ev[1]) != len(res) or
                            self.merit(ev[1], rows) < (1.0 - 1e-4 * t) * m0):
                        accepted = ev
                        break
                if not fresh:
                    break          # an old Jacobian: make a new one before shortening
                t *= 0.5
            if accepted is None:
                self.apply(active, base, np.zeros_like(step), cols, 0.0)
                if fresh:
                    return False, sol
                self.J = None
                continue
            if len(accepted[1]) != len(res) or \
                    self.merit(accepted[1], _layout(active)[0]) > 0.25 * m0:
                self.J = None      # new equations, or the chord converges slowly
            sol, res = accepted
            fresh = False
        return False, sol


def _penetrations(prob: _Problem, G, active, merge):
    """Return new contacts: the deepest sample of every run of penetration (gap < −tol)."""
    grid = prob.grid
    new = []
    for o in range(G.shape[0]):
        bad = G[o] < -prob.tol
        near = np.zeros_like(bad)
        for c in active:
            if c.obstacle == o:
                near |= np.abs(grid - c.s) < merge
        bad &= ~near
        idx = np.flatnonzero(bad)
        if idx.size == 0:
            continue
        for run in np.split(idx, np.flatnonzero(np.diff(idx) > 1) + 1):
            j = run[np.argmin(G[o, run])]
            s = float(grid[j])
            at_end = j == len(grid) - 1
            if 0 < j < len(grid) - 1:      # a parabola through the neighbours
                g0, g1, g2 = G[o, j - 1], G[o, j], G[o, j + 1]
                den = g0 - 2 * g1 + g2
                if den > 0:
                    s += 0.5 * (g0 - g2) / den * (grid[1] - grid[0])
            s = float(min(max(s, prob.min_arc), prob.L))
            new.append(_Active(o, s, np.zeros(3), bool(at_end)))
    return new


def _skipped(prob: _Problem, P0, G0, P1, G1) -> bool:
    """
    Return whether a point of the tube may have passed through a thin obstacle between steps.

    A straight move shorter than its two ends' gaps together cannot touch the solid (the balls
    of those radii around the ends are free of it); a longer one is sampled, and a skip is a
    sample deeper than a quarter of the solid's half-width (a contact sliding along a convex
    rim cuts only its chord's sagitta).
    """
    move = np.linalg.norm(P1 - P0, axis=1)
    for o, obs in enumerate(prob.obstacles):
        if not np.isfinite(obs.thickness):
            continue
        unsafe = np.flatnonzero(move > np.maximum(G0[o], 0) + np.maximum(G1[o], 0) + prob.tol)
        if unsafe.size == 0:
            continue
        band = 0.5 * obs.thickness + prob.radius
        m = int(math.ceil(move[unsafe].max() / (0.25 * band))) + 2
        f = np.linspace(0.0, 1.0, m)[1:-1, None, None]
        pts = P0[unsafe][None] + f * (P1[unsafe] - P0[unsafe])[None]
        if obs.gap(pts, prob.radius).min() < -0.25 * band:
            return True
    return False


def _magnitude(prob, sol, c):
    return float(c.force @ prob.obstacles[c.obstacle].gradient(prob.at(sol, c)[0]))


def _active_set(prob, newton, active, warm, merge, max_changes):
    """Return (ok, solution, gaps, message, changes) of the active set's loop at one load."""
    changes = 0
    for _ in range(max_changes + 1):
        ok, sol = newton.solve(active, warm)
        if not ok:
            return False, sol, None, 'Newton did not converge', changes
        warm = sol.unknowns[0]
        lam = np.array([_magnitude(prob, sol, c) for c in active])
        if lam.size and lam.min() < -1e-9:       # a pulling contact is released
            del active[int(np.argmin(lam))]
            changes += 1
            continue
        order = sorted(range(len(active)), key=lambda k: active[k].s)
        pair = next(((a, b) for a, b in zip(order, order[1:])
                     if active[a].obstacle == active[b].obstacle
                     and abs(active[a].s - active[b].s) < merge), None)
        if pair is not None:                     # two contacts of one obstacle met
            a, b = pair if lam[pair[0]] >= lam[pair[1]] else pair[::-1]
            active[a].force = active[a].force + active[b].force
            del active[b]
            changes += 1
            continue
        moved = False
        for c in active:                         # the gap least inside, not at the end
            if c.at_end:
                p, t, _ = prob.at(sol, c)
                if prob.obstacles[c.obstacle].gradient(p) @ t > 1e-6:
                    c.at_end, c.s = False, prob.L - merge
                    moved = True
        if moved:
            changes += 1
            continue
        G, P = prob.gaps(sol)
        new = _penetrations(prob, G, active, merge)
        if not new:
            return True, sol, (G, P), '', changes
        active.extend(new)
        changes += len(new)
    return False, sol, None, f'no consistent active set after {max_changes} changes', changes


def _predict(active, unknowns, last, step, prob):
    """
    Return the next load step's start: contacts and rod unknowns extrapolated (a secant).

    A contact is extrapolated from the one of its obstacle within 2 mm of arc in the step
    before; the others start as they are.
    """
    trial = [replace(c, force=c.force.copy()) for c in active]
    if last is None:
        return trial, unknowns
    size, before, u0 = last
    ratio = step / size
    for c in trial:
        prev = [b for b in before if b.obstacle == c.obstacle and abs(b.s - c.s) < 2e-3]
        if len(prev) == 1:
            c.force = c.force + ratio * (c.force - prev[0].force)
            if not c.at_end:
                c.s = float(min(max(c.s + ratio * (c.s - prev[0].s), prob.min_arc), prob.L))
    return trial, unknowns + ratio * (unknowns - u0)


def _warm(prob: _Problem, newton: _Newton, warm: Optional[ObstacleSolution], merge: float,
          max_changes: int):
    """
    Return (ok, solution, active set, changes) at the full load from `warm`, or None.

    The warm solution's contacts (their sides the normals it solved) and rod unknowns start the
    active set's loop at α = 1: one load step from that state. None (the caller ramps from rest)
    when there is no usable warm solution (not converged, another rod length, fixture count or
    obstacle list), when the loop fails, or when a point of the tube may have passed through a
    thin obstacle between the warm state and the new one (the check of a ramp step).
    """
    if warm is None or not warm.converged:
        return None
    w = warm.solution
    if (w.positions is None or w.unknowns.shape[0] != 1 or abs(w.s[-1] - prob.L) > 1e-12
            or any(c.obstacle >= len(prob.obstacles) for c in warm.contacts)):
        return None
    if w.fixture_forces.shape[1] != len(prob.kw['fixtures']):
        return None
    prob.alpha = 1.0
    active = [_Active(c.obstacle, float(c.arc_length), np.array(c.force, dtype=float),
                      bool(c.at_end), np.array(c.normal, dtype=float)) for c in warm.contacts]
    try:
        ok, sol, gp, _msg, changes = _active_set(prob, newton, active, w.unknowns[0], merge,
                                                 max_changes)
    except ValueError:          # a warm state the rod's solver refuses: ramp from rest
        return None
    if not ok:
        return None
    G0, P0 = prob.gaps(w)
    if _skipped(prob, P0, G0, gp[1], gp[0]):
        return None
    return True, sol, active, changes


def solve_with_obstacles(rod: rm.Rod, obstacles: Sequence[Obstacle], *,
                         magnet: Optional[rm.TipMagnet] = None, tip_mass=0.0,
                         gravity=(0.0, 0.0, -9.81), fixtures: Sequence[rm.Fixture] = (),
                         point_loads: Sequence[rm.PointLoad] = (), distributed_force=None,
                         tube_radius: float = TUBE_RADIUS, tol: float = GAP_TOL,
                         stages: Optional[int] = None, steps: int = rm.DEFAULT_STEPS,
                         check_spacing: float = 0.25e-3, merge_distance: float = 0.5e-3,
                         min_arc: float = 0.5e-3, max_newton: int = 25,
                         max_changes: int = 20, max_force: float = 1.0,
                         min_step: float = 1.0 / 512, rod_tol: Optional[float] = None,
                         warm_start: Optional[ObstacleSolution] = None) -> ObstacleSolution:
    """
    Solve the clamped rod pressed against rigid obstacles by frictionless point contacts.

    One load case (SI, `prb_base`); the loads are those of :func:`~.cosserat.solve` (magnet, tip
    weight, gravity, fixtures, fixed point loads, distributed force). The contacts' arc lengths
    and forces are found (module docstring): λ ≥ 0, the contacts' gaps within `tol` of zero and
    every other gap of the tube (radius `tube_radius`) at least −tol, checked every
    `check_spacing` of arc length from the base to the rod's end.

    The field is ramped from rest (the dipole moment scaled by α from 0 to 1): `stages` equal
    steps, or (None) adaptive steps, halved (down to `min_step`) when Newton fails or a point
    of the tube may have passed through a thin obstacle (a ring) in a step, doubled after a
    step that worked. Not converged (with a `message`) when a contact's λ exceeds `max_force`
    (N), no consistent active set is found or the ramp stalls. ValueError when the clamp is
    inside an obstacle. `rod_tol`: the rod solves' tolerance (:func:`~.cosserat.solve`'s `tol`;
    None: its default).

    `warm_start`: a converged solution of the same rod, obstacles and fixtures under nearby loads
    (a live rig's previous state): its contacts and rod unknowns start the active set at the full
    load, without the ramp, as one quasi-static load step from that state. It is taken when its
    active set converges and no point of the tube passed through a thin obstacle between the two
    states; otherwise the ramp from rest runs as without it (`warm_started` says which).
    """
    if not isinstance(rod, rm.Rod):
        raise TypeError('rod must be a Rod')
    obstacles = list(obstacles)
    for i, o in enumerate(obstacles):
        if not isinstance(o, Obstacle):
            raise TypeError(f'obstacles[{i}] must be an Obstacle')
    if not (np.isfinite(tube_radius) and tube_radius >= 0 and tol > 0 and check_spacing > 0):
        raise ValueError('tube_radius must be >= 0, tol and check_spacing > 0')
    if stages is not None and int(stages) < 1:
        raise ValueError(f'stages must be >= 1, got {stages!r}')
    clamped = [i for i, o in enumerate(obstacles) if o.gap(np.zeros(3), tube_radius) < -tol]
    if clamped:
        raise ValueError(f'the clamp (the origin) is inside obstacle(s) {clamped}')
    t0 = time.perf_counter()
    kw = dict(fixtures=fixtures, distributed_force=distributed_force, tip_mass=tip_mass,
              gravity=gravity, steps=steps)
    if rod_tol is not None:
        kw['tol'] = float(rod_tol)
    prob = _Problem(rod, obstacles, tube_radius, magnet, kw, point_loads, check_spacing,
                    min_arc, tol, max_force)
    newton = _Newton(prob, max_newton)
    fixed = stages is not None
    warmed = _warm(prob, newton, warm_start, merge_distance, max_changes)
    if warmed is not None:
        ok, sol, active, changes = warmed
        message, n_steps, done = '', 1, 1.0
    else:
        # the rest (no field), then the ramp
        iterations = newton.iterations        # those of a warm start that failed count too
        newton = _Newton(prob, max_newton)
        newton.iterations = iterations
        prob.alpha = 0.0 if magnet is not None else 1.0
        active: list = []
        ok, sol, gp, message, changes = _active_set(prob, newton, active, None, merge_distance,
                                                    max_changes)
        done, n_steps = prob.alpha, 0
    step = 1.0 / int(stages) if fixed else 1.0
    last = None          # the step before: (its size, its contacts, its rod's unknowns)
    while ok and done < 1.0:
        a = min(1.0, done + step)
        prob.alpha = a
        trial, warm = _predict(active, sol.unknowns[0], last, a - done, prob)
        ok_a, sol_a, gp_a, msg, ch = _active_set(prob, newton, trial, warm,
                                                 merge_distance, max_changes)
        changes += ch
        skip = ok_a and not fixed and _skipped(prob, gp[1], gp[0], gp_a[1], gp_a[0])
        if not ok_a or skip:
            if fixed or step <= min_step:
                ok, message = False, (msg or 'a step passed through an obstacle') + \
                    f' at field fraction {a:.4g}'
                break
            step *= 0.5
            continue
        last = (a - done, active, sol.unknowns[0])
        done, active, sol, gp, n_steps = a, trial, sol_a, gp_a, n_steps + 1
        if not fixed:
            step = min(1.0, 2.0 * step)
    if sol is None:
        raise RuntimeError('the rod did not converge at rest')
    min_gap = float(prob.gaps(sol)[0].min()) if obstacles else math.inf
    contacts = []
    for c in sorted(active, key=lambda c: c.s):
        p = prob.at(sol, c)[0]
        o = obstacles[c.obstacle]
        n = o.gradient(p)
        contacts.append(Contact(float(c.s), p.copy(), p - tube_radius * n, n, c.force.copy(),
                                c.obstacle, float(o.gap(p, tube_radius)), bool(c.at_end)))
    ok = ok and bool(sol.converged[0]) and min_gap >= -tol and all(
        abs(c.gap) <= tol and c.magnitude >= -1e-9 for c in contacts)
    return ObstacleSolution(sol, tuple(contacts), bool(ok), max(n_steps, 1),
                            newton.iterations, changes, prob.solves, min_gap,
                            time.perf_counter() - t0, message, warmed is not None)


# ----------------------------------------------------------------------------------------------
# Truth frames: the field bends the tube into obstacles
# ----------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class ContactFrameSpec:
    """
    How :func:`contact_frame` draws a frame (SI).

    Contacts at arc lengths within [first, last], `spacing` apart when drawn, with forces in
    `force_range` (the truth's, checked). The field as the validation set draws it (a direction
    mostly across the tube, axial part at most `field_axial` of the lateral; a random symmetric
    traceless gradient of up to `gradient_max` 1/m times |B|), |B| scaled as there: the force of
    a fixture holding the tube at rest at the (distal) contact is linear in |B|, and |B| makes it
    `hold` (a uniform draw) times a drawn target force, which the designed contact exerts; at
    most `field_max`. A ring's hole radius leaves the tube a clearance of `ring_clearance` (a
    uniform fraction) times the rest point's distance from the contact point, at least
    `min_ring_clearance`. A second, proximal obstacle touches the tube `second_fraction` of the
    way from rest to where the first contact's load puts it. With no contact the obstacle is
    drawn as for one and moved `free_clearance` away. The tube at rest keeps `rest_clearance`.
    """

    first: float = 0.015
    last: float = 0.072
    spacing: float = 0.015
    min_separation: float = 0.008        # between the truth's contacts
    force_range: tuple = (8e-3, 40e-3)
    field_axial: float = 0.3
    gradient_max: float = 10.0           # 1/m
    field_max: float = 0.020             # T
    trial_field: float = 2e-3            # T, the field whose holding forces scale the field
    hold: tuple = (1.3, 3.0)
    ring_clearance: tuple = (0.6, 1.0)
    second_fraction: tuple = (0.3, 0.8)
    min_ring_clearance: float = 0.3e-3   # m, the least clearance of the tube in a ring's hole
    rim_radius: float = 0.5e-3
    free_clearance: tuple = (0.3e-3, 2e-3)
    rest_clearance: float = 0.1e-3       # m, the least gap of the tube at rest
    dipole_moment: float = catheter.DIPOLE_MOMENT
    magnet_mass: float = catheter.MAGNET_MASS
    tube_radius: float = TUBE_RADIUS
    shape_points: int = 41
    shape_sigma: float = 0.1e-3
    steps: int = 32
    tol: float = GAP_TOL
    attempts: int = 40


@dataclass
class ContactFrame(ContactList):
    """
    One truth frame: the field, the obstacles, the rod's contacts and its tracked shape (SI).

    `shape` is the true centreline at `shape_arc_lengths` (equal steps base to end), `tracked`
    it with N(0, shape_sigma) per coordinate; `contacts` the truth (:class:`Contact`, base to
    tip; the forces on the rod). The estimator is given `tracked`, `field` and `gradient` only.
    """

    field: np.ndarray
    gradient: np.ndarray
    obstacles: tuple
    contacts: tuple
    shape: np.ndarray
    shape_arc_lengths: np.ndarray
    tracked: np.ndarray
    result: ObstacleSolution
    info: dict = field(default_factory=dict)

    def to_dict(self) -> dict:
        """Return the frame as JSON values (SI): what the lab publishes and its truth."""
        return {'field': self.field.tolist(), 'gradient': self.gradient.tolist(),
                'tracked': self.tracked.tolist(), 'shape': self.shape.tolist(),
                'shape_arc_lengths': self.shape_arc_lengths.tolist(),
                'obstacles': [o.to_dict() for o in self.obstacles],
                'contacts': [c.to_dict() for c in self.contacts],
                'info': {k: v for k, v in self.info.items()
                         if isinstance(v, (int, float, str, bool, list))}}


def draw_field_direction(rng, field_axial: float, gradient_max: float) -> tuple:
    """
    Return a unit field direction u (3,) and a gradient per tesla of field (3, 3), 1/m.

    u mostly across the tube (its x component uniform in ±field_axial before normalising), the
    gradient a random symmetric traceless matrix (Maxwell: curl- and divergence-free) of norm
    uniform in [0, gradient_max]: how the lab-like truth frames draw a field.
    """
    psi = rng.uniform(0.0, 2 * math.pi)
    u = np.array([rng.uniform(-field_axial, field_axial), math.cos(psi), math.sin(psi)])
    u /= np.linalg.norm(u)
    A = rng.normal(size=(3, 3))
    S = 0.5 * (A + A.T)
    S -= np.trace(S) / 3.0 * np.eye(3)
    return u, rng.uniform(0.0, gradient_max) * S / np.linalg.norm(S)


def _draw_arcs(spec: ContactFrameSpec, n: int, rng) -> np.ndarray:
    slack = spec.last - spec.first - (n - 1) * spec.spacing
    return spec.first + np.sort(rng.uniform(0.0, slack, n)) + spec.spacing * np.arange(n)


def _tangent(sol, s, case=0):
    return sol.rotations[case, int(np.argmin(np.abs(sol.s - s)))][:, 0]


def _ring_at(spec, rng, p, n, t, delta, shift=0.0):
    """Return a ring touching the tube at centreline point p with normal n, axis t."""
    r = spec.tube_radius
    clear = max(spec.min_ring_clearance, rng.uniform(*spec.ring_clearance) * delta)
    return Ring(p + clear * n, t, r + clear + shift, spec.rim_radius)


def _design(spec, rod, rng, n, kinds, u, G, rest, loads_kw, arcs=None):
    """
    Return (obstacles, b, magnet, design info) for n ≤ 1 contacts, or None (a rejected draw).

    The contact is designed first: a point load f n at s on the rod under the field, n the
    direction of the force that would hold the tube at rest there, kept normal to the loaded
    tangent (a fixed point); the obstacle then touches the loaded tube there.
    """
    r = spec.tube_radius
    m = max(n, 1)
    arcs = _draw_arcs(spec, m, rng) if arcs is None else np.asarray(arcs, dtype=float)
    target = rng.uniform(*spec.force_range)
    hold = rng.uniform(*spec.hold)
    p_rest = rest.sample(arcs)[0]
    fixtures = [rm.Fixture(float(s), p, free_axis=_tangent(rest, s)) for s, p in zip(arcs, p_rest)]
    trial = rm.solve(rod, fixtures=fixtures, magnet=rm.TipMagnet(
        spec.dipole_moment, field=spec.trial_field * u, gradient=spec.trial_field * G),
        initial_guess=None, **loads_kw)
    if not trial.converged[0]:
        return None
    R = trial.fixture_forces[0]
    Rn = np.linalg.norm(R, axis=1)
    if np.any(Rn <= 0):
        return None
    # the largest contact force is the target: the holding forces scale with the field
    b = spec.trial_field * hold * target / float(Rn.max())
    if b > spec.field_max:
        return None
    f = Rn * (b / spec.trial_field) / hold
    magnet = rm.TipMagnet(spec.dipole_moment, field=b * u, gradient=b * G)
    normals = R / Rn[:, None]
    if n == 0:
        f = np.zeros(1)
    sol = None
    for _ in range(12):
        loads = [rm.PointLoad(float(s), fk * nk) for s, fk, nk in zip(arcs, f, normals)]
        sol = rm.solve(rod, point_loads=loads, magnet=magnet, initial_guess=sol, **loads_kw)
        if not sol.converged[0]:
            return None
        t = np.array([_tangent(sol, s) for s in arcs])
        new = normals - np.sum(normals * t, axis=1)[:, None] * t
        new /= np.linalg.norm(new, axis=1)[:, None]
        moved = float(np.max(np.abs(new - normals)))
        normals = new
        if moved < 1e-10:
            break
    p = sol.sample(arcs)[0]
    obstacles = []
    for k in range(m):
        shift = rng.uniform(*spec.free_clearance) if n == 0 else 0.0
        if kinds[k] == 'wall':
            obstacles.append(Wall(p[k] - (r + shift) * normals[k], normals[k]))
        else:
            delta = float(normals[k] @ (p_rest[k] - p[k]))     # the rest point's lateral offset
            obstacles.append(_ring_at(spec, rng, p[k], normals[k], t[k], delta, shift))
    return obstacles, b, magnet, {'design_arcs': arcs.tolist(), 'design_forces': (
        f[:, None] * normals).tolist() if n else [], 'hold': hold, 'design': sol}


def _design_two(spec, rod, rng, kinds, u, G, rest, loads_kw):
    """
    Return (obstacles, b, magnet, info) for two contacts, or None.

    The distal contact is designed as a single one (:func:`_design`); the tube pressed on it
    moves at the proximal arc length s_1 by Δ from rest (with the field, or levered against it
    over the distal contact); the proximal obstacle is put in its way, touching the tube at a
    uniform fraction `second_fraction` of Δ from rest (normal −Δ̂ across the tangent). The
    contacts' forces then come from the solve.
    """
    arcs = _draw_arcs(spec, 2, rng)
    one = _design(spec, rod, rng, 1, kinds[1:], u, G, rest, loads_kw, arcs=arcs[1:])
    if one is None:
        return None
    obstacles, b, magnet, info = one
    sol = info['design']
    s1 = float(arcs[0])
    p_rest = rest.sample([s1])[0, 0]
    t = _tangent(sol, s1)
    d = sol.sample([s1])[0, 0] - p_rest
    d -= (d @ t) * t
    nd = float(np.linalg.norm(d))
    if nd < 2 * spec.rest_clearance:
        return None
    n = -d / nd
    phi = rng.uniform(*spec.second_fraction)
    q = p_rest + phi * d             # where the tube's centreline touches
    if kinds[0] == 'wall':
        first = Wall(q - spec.tube_radius * n, n)
    else:
        first = _ring_at(spec, rng, q, n, t, phi * nd)
    info['design_arcs'] = [s1] + info['design_arcs']
    info['second_fraction'] = phi
    return [first] + obstacles, b, magnet, info


def contact_frame(seed, n_contacts: int, kind: str = 'mixed', *, rod: Optional[rm.Rod] = None,
                  spec: ContactFrameSpec = ContactFrameSpec()) -> ContactFrame:
    """
    Draw a truth frame with `n_contacts` (0, 1 or 2) contacts of the tube on rigid obstacles.

    `seed` (an int, a sequence of ints or a numpy Generator) fixes the draw; `kind` is 'wall',
    'ring' or 'mixed' (each obstacle a wall or a ring, drawn). The rod is `rod` (default the
    nominal catheter, no tube weight) with the spec's magnet at its end, the tip weight and
    gravity. Each attempt draws the contacts' arc lengths and forces, the field (scaled, see
    :class:`ContactFrameSpec`) and one obstacle per contact placed where it touches the tube
    pressed by that force (with no contact: moved away from the tube); the truth is then solved
    by :func:`solve_with_obstacles` from the obstacles alone. An attempt is rejected and drawn
    again when the tube at rest is not clear of the obstacles, the solve does not converge, or
    its contacts are not `n_contacts` at [first, last] with forces in `force_range` and at
    least `min_separation` apart; RuntimeError after `attempts`.
    """
    if n_contacts not in (0, 1, 2):
        raise ValueError(f'n_contacts must be 0, 1 or 2, got {n_contacts!r}')
    if kind not in ('wall', 'ring', 'mixed'):
        raise ValueError(f"kind must be 'wall', 'ring' or 'mixed', got {kind!r}")
    rng = seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)
    rod = catheter_rod() if rod is None else rod
    t0 = time.perf_counter()
    loads_kw = dict(tip_mass=spec.magnet_mass, gravity=GRAVITY, steps=spec.steps)
    rest = rm.solve(rod, **loads_kw)
    reasons: dict = {}
    for attempt in range(1, spec.attempts + 1):
        m = max(n_contacts, 1)
        kinds = [kind if kind != 'mixed' else ('wall', 'ring')[rng.integers(2)]
                 for _ in range(m)]
        u, G = draw_field_direction(rng, spec.field_axial, spec.gradient_max)
        if n_contacts < 2:
            designed = _design(spec, rod, rng, n_contacts, kinds, u, G, rest, loads_kw)
        else:
            designed = _design_two(spec, rod, rng, kinds, u, G, rest, loads_kw)
        if designed is None:
            reasons['design'] = reasons.get('design', 0) + 1
            continue
        obstacles, b, magnet, info = designed
        P = rest.sample(np.linspace(0.0, rod.length, 329))[0]
        if min(float(o.gap(P, spec.tube_radius).min()) for o in obstacles) < spec.rest_clearance:
            reasons['rest'] = reasons.get('rest', 0) + 1
            continue
        res = solve_with_obstacles(rod, obstacles, magnet=magnet, tube_radius=spec.tube_radius,
                                   tol=spec.tol, **loads_kw)
        why = None
        if not res.converged:
            why = 'solve'
        elif res.n_contacts != n_contacts:
            why = 'count'
        elif any(c.at_end or not (spec.first <= c.arc_length <= spec.last)
                 for c in res.contacts):
            why = 'arc'
        elif any(not (spec.force_range[0] <= c.magnitude <= spec.force_range[1])
                 for c in res.contacts):
            why = 'force'
        elif n_contacts == 2 and np.diff(res.arc_lengths)[0] < spec.min_separation:
            why = 'separation'
        if why:
            reasons[why] = reasons.get(why, 0) + 1
            continue
        s_shape = np.linspace(0.0, rod.length, spec.shape_points)
        shape = res.solution.sample(s_shape)[0]
        tracked = shape + rng.normal(0.0, spec.shape_sigma, shape.shape)
        design = info.pop('design')
        dev = {}
        if n_contacts == 1:
            d_arcs = np.array(info['design_arcs'])
            dev = {'design_arc_error': float(np.max(np.abs(res.arc_lengths - d_arcs))),
                   'design_force_error': float(np.max(np.abs(
                       res.forces - np.array(info['design_forces']))))}
        info.update(dev, attempts=attempt, rejected=dict(reasons), kinds=kinds,
                    field_magnitude=b, seconds=time.perf_counter() - t0,
                    solve_seconds=res.seconds, stages=res.stages,
                    newton_iterations=res.newton_iterations,
                    design_shape_error=float(np.max(np.abs(design.sample(s_shape)[0] - shape))))
        return ContactFrame(b * u, b * G, tuple(obstacles), res.contacts, shape, s_shape, tracked,
                            res, info)
    raise RuntimeError(f'no frame with {n_contacts} contact(s) in {spec.attempts} attempts '
                       f'(rejected: {reasons})')
