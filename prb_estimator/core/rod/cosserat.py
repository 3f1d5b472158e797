"""
Geometrically exact reference rod: Kirchhoff rod statics (inextensible, unshearable) by shooting.

The rod is clamped at the origin of `prb_base` with its undeformed axis along x. The state along
the arc length s is y = (r, R, n, m):

    r' = R e1                  (x is the material tangent d1)
    R' = R [u]x,  u = K^-1 R^T m,   K = diag(GJ, EI_y, EI_z)
    n' = -f                    (f: distributed force per length, spatial)
    m' = -r' x n

with n, m the internal force and moment (spatial frame) that the distal part exerts on the proximal
part, so n(s) = sum of loads beyond s. Point loads make n and m jump, n(s_k+) = n(s_k-) - F_k.

Tip loads: a fixed force and moment, a weight m g, and the magnetic dipole mu = |mu| d1(L) with
F = G^T mu, M = mu x B (paper Eqs. 25-28), which depends on the solved tip pose. Beyond the paper
(for the simulated lab's truth): the dipole may be tilted in the tip's body frame
(mu = |mu| R(L) m_hat), and the magnet may be a rigid body of finite length glued to the end, its
centre `offset` beyond r(L) along d1(L): the field is evaluated there and the magnetic force and
the tip weight act there (moment arm offset d1 x F). The tube's own weight is a distributed load
(`Rod.linear_density` times gravity, added to `distributed_force`).

Shooting unknowns: n(0), m(0) and two lateral reaction components per fixture. Residuals: the tip
wrench equals the applied one (evaluated at the integrated tip pose), and each
fixture's held coordinates equal its target. Everything is integrated with fixed-step RK4 on the
packed state, together with the exact tangent of the discrete map (so Newton gets the exact
Jacobian of what it solves), vectorised over a batch of load cases (arrays of shape (B, ...)).
Newton is damped by a per-case backtracking line search and falls back to load continuation.

Fixtures follow the paper's reading (Sec. 4.3): the material point at the known arc length s_k is
held, r(s_k) . h = target . h for the two held directions h (default y and z of `prb_base`),
while the fixture lets it slide along its free axis (default x): the reaction force lies in the
held plane and the fixture exerts no moment. A compliant fixture (compliance c, m/N) yields to its
reaction F: r(s_k) . h = (target - c F) . h.

Internally the problem is made dimensionless with L, EI_y (lengths / L, forces * L^2/EI,
moments * L/EI); inputs and outputs are SI.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Optional, Sequence

import numpy as np

from prb_estimator.core import compiled

__all__ = ['Rod', 'PointLoad', 'Fixture', 'TipMagnet', 'RodSolution', 'solve', 'PAPER_ROD',
           'DEFAULT_STEPS']

#: default number of RK4 steps over the whole length: on the paper's load grid the tip error
#: against a finer solution is far below the PRB model's own error (bench/bench_rod.py checks it),
#: with margin for larger loads (the error of the order-4 scheme grows like (curvature * h)^4).
DEFAULT_STEPS = 64

_NY = 18  # packed state: r(0:3), directors d1,d2,d3 as rows (3:12), n(12:15), m(15:18)


# ----------------------------------------------------------------------------------------------
# Inputs
# ----------------------------------------------------------------------------------------------

def _positive(name, value):
    v = float(value)
    if not np.isfinite(v) or v <= 0.0:
        raise ValueError(f'{name} must be a positive finite number, got {value!r}')
    return v


@dataclass(frozen=True)
class Rod:
    """
    Material and geometry of a straight rod with a uniform cross section (SI units).

    `second_moment` is I about the body y axis; `second_moment_z` defaults to it (round section).
    The polar moment J defaults to I_y + I_z (= 2I for a round section) and the shear modulus to
    G = E / (2 (1 + poisson)).
    """

    length: float
    youngs_modulus: float
    second_moment: float
    poisson: float = 0.4
    second_moment_z: Optional[float] = None
    polar_moment: Optional[float] = None
    shear_modulus: Optional[float] = None
    # kg/m: the tube's own weight, linear_density * gravity per length
    linear_density: float = 0.0

    def __post_init__(self):
        _positive('length', self.length)
        _positive('youngs_modulus', self.youngs_modulus)
        _positive('second_moment', self.second_moment)
        nu = float(self.poisson)
        if not (-1.0 < nu <= 0.5):
            raise ValueError(f'poisson must be in (-1, 0.5], got {self.poisson!r}')
        rho = float(self.linear_density)
        if not (np.isfinite(rho) and rho >= 0.0):
            raise ValueError(
                f'linear_density must be finite and >= 0, got {self.linear_density!r}'
            )
        for name in ('second_moment_z', 'polar_moment', 'shear_modulus'):
            if getattr(self, name) is not None:
                _positive(name, getattr(self, name))

    @property
    def EI_y(self) -> float:
        return self.youngs_modulus * self.second_moment

    @property
    def EI_z(self) -> float:
        iz = self.second_moment if self.second_moment_z is None else self.second_moment_z
        return self.youngs_modulus * iz

    @property
    def GJ(self) -> float:
        iz = self.second_moment if self.second_moment_z is None else self.second_moment_z
        j = self.second_moment + iz if self.polar_moment is None else self.polar_moment
        g = (self.youngs_modulus / (2.0 * (1.0 + self.poisson)) if self.shear_modulus is None
             else self.shear_modulus)
        return g * j

    @property
    def stiffness(self) -> np.ndarray:
        """K = diag(GJ, EI_y, EI_z) in the body frame (d1 = tangent), N m^2."""
        return np.array([self.GJ, self.EI_y, self.EI_z])


#: the FEA rod of the paper's Sec. 3.2: L = 50 mm, E = 350 MPa, I = 4.91e-2 mm^4
PAPER_ROD = Rod(length=0.050, youngs_modulus=350e6, second_moment=4.91e-14)


@dataclass(frozen=True)
class PointLoad:
    """
    A force (N) and optional moment (N m), fixed in `prb_base`, applied at arc length s (m).

    `force` / `moment` are (3,) or one per case (B, 3).
    """

    arc_length: float
    force: object = None
    moment: object = None


@dataclass(frozen=True)
class Fixture:
    """
    A lateral displacement constraint.

    The material point at arc length s is held so that its coordinates across `free_axis` equal
    those of `target` ((3,) or (B, 3), m); it slides freely along `free_axis` (default x of
    `prb_base`). The reaction has no component along the free axis and the fixture exerts no
    moment. `compliance` (m/N, >= 0): the fixture yields to its reaction F, holding the point at
    target - compliance * F instead (a spring mount).
    """

    arc_length: float
    target: object
    free_axis: object = (1.0, 0.0, 0.0)
    compliance: float = 0.0


@dataclass(frozen=True)
class TipMagnet:
    """
    Tip dipole mu = |mu| d1(L) (along the tip tangent): F = G^T mu, M = mu x B (Eqs. 25-26).

    `field` B (T) and `gradient` G[i][j] = dB_i/dx_j (T/m) are (3,)/(3, 3) or per case; or give
    `field_fn(positions (B, 3)) -> (B (B, 3), G (B, 3, 3))` to evaluate them at the solved tip
    position (the Jacobian then uses dB = G dr and neglects the change of G).

    A finite magnet: `offset` (m, >= 0) puts its centre that far beyond the rod's end along the
    end tangent d1(L) (a rigid body of length 2 offset glued to the end); the field is evaluated
    there and the magnetic force and the tip weight (`tip_mass`) act there. `direction`: the
    dipole's unit direction in the end's body frame (d1, d2, d3), default d1; a tilted
    magnetisation is mu = |mu| (m1 d1 + m2 d2 + m3 d3).
    """

    dipole_moment: object
    field: object = None
    gradient: object = None
    field_fn: Optional[Callable] = None
    offset: float = 0.0
    direction: object = (1.0, 0.0, 0.0)


# ----------------------------------------------------------------------------------------------
# Result
# ----------------------------------------------------------------------------------------------

@dataclass
class RodSolution:
    """
    Solved rod for B load cases (SI units, `prb_base` frame).

    Along-s quantities are sampled at the integration nodes `s` (N+1 values, load points included);
    at a load point, `internal_force`/`internal_moment` are the limits from the proximal side.
    `fixture_forces` and `base_force`/`base_moment` are forces the fixtures / the clamp exert on
    the rod (base moment about the origin). `tip_force`/`tip_moment` are the applied tip loads as
    solved (magnetic load evaluated at the solved tip pose, plus weight and any fixed tip wrench).
    `residual` is the max-norm of the dimensionless shooting residual (force / (EI/L^2), moment /
    (EI/L), position / L).
    """

    s: np.ndarray
    positions: Optional[np.ndarray]
    rotations: Optional[np.ndarray]
    internal_force: Optional[np.ndarray]
    internal_moment: Optional[np.ndarray]
    tip_position: np.ndarray
    tip_rotation: np.ndarray
    tip_force: np.ndarray
    tip_moment: np.ndarray
    fixture_positions: np.ndarray
    fixture_forces: np.ndarray
    base_force: np.ndarray
    base_moment: np.ndarray
    unknowns: np.ndarray
    converged: np.ndarray
    residual: np.ndarray
    iterations: np.ndarray
    steps: int

    @property
    def n_cases(self) -> int:
        return self.tip_position.shape[0]

    @property
    def tip_tangent(self) -> np.ndarray:
        return self.tip_rotation[..., :, 0]

    def sample(self, arc_lengths) -> np.ndarray:
        """
        Return positions (B, n, 3) at the given arc lengths (m).

        Cubic Hermite interpolation between the nodes with the tangents d1 (error O(h^4), like the
        integration).
        """
        if self.positions is None:
            raise ValueError('this solution was computed with store_shape=False')
        q = np.asarray(arc_lengths, dtype=float).reshape(-1)
        if not np.all(np.isfinite(q)) or q.min() < 0 or q.max() > self.s[-1] * (1 + 1e-12):
            raise ValueError(f'arc lengths must lie in [0, {self.s[-1]}]')
        i = np.clip(np.searchsorted(self.s, q, side='right') - 1, 0, len(self.s) - 2)
        h = self.s[i + 1] - self.s[i]
        t = ((q - self.s[i]) / h)[None, :, None]
        p0, p1 = self.positions[:, i], self.positions[:, i + 1]
        m0 = self.rotations[:, i][..., 0] * h[None, :, None]
        m1 = self.rotations[:, i + 1][..., 0] * h[None, :, None]
        t2, t3 = t * t, t * t * t
        return ((2 * t3 - 3 * t2 + 1) * p0 + (t3 - 2 * t2 + t) * m0 + (-2 * t3 + 3 * t2) * p1
                + (t3 - t2) * m1)


# ----------------------------------------------------------------------------------------------
# Internal dimensionless batch problem
# ----------------------------------------------------------------------------------------------

def _cross(a, b):
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    return np.stack((a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0), axis=-1)


def _cross0(a, b):
    """Cross product over the leading axis (component-major arrays)."""
    a0, a1, a2 = a[0], a[1], a[2]
    b0, b1, b2 = b[0], b[1], b[2]
    x = a1 * b2
    out = np.empty((3,) + x.shape)
    np.subtract(x, a2 * b1, out=out[0])
    np.subtract(a2 * b0, a0 * b2, out=out[1])
    np.subtract(a0 * b1, a1 * b0, out=out[2])
    return out


def _held_directions(free_axis) -> np.ndarray:
    """
    (3, 2) orthonormal columns spanning the plane perpendicular to the free axis.

    For the default free x axis these are exactly e_y and e_z, so reaction components are (F_y,
    F_z).
    """
    a = np.asarray(free_axis, dtype=float).reshape(3)
    na = np.linalg.norm(a)
    if not np.isfinite(na) or na == 0.0:
        raise ValueError(
            f'fixture free_axis must be a non-zero finite 3-vector, got {free_axis!r}'
        )
    a = a / na
    if np.allclose(a, [1.0, 0.0, 0.0]):
        return np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]])
    h1 = np.cross(a, [0.0, 0.0, 1.0]) if abs(a[2]) < 0.9 else np.cross(a, [0.0, 1.0, 0.0])
    h1 /= np.linalg.norm(h1)
    h2 = np.cross(a, h1)
    return np.stack((h1, h2), axis=1)


class _Problem:
    """One batch of cases sharing the breakpoint structure, dimensionless, loads scaled by lam."""

    def __init__(self, *, kinv, knots, steps_per_interval, jump_f, jump_m, fix_index, fix_H,
                 fix_target, fix_straight, tip_f, tip_m, fdist, mag_mu, mag_B, mag_G, mag_fn,
                 weight, L, EI, lam=1.0, fix_c=None, mag_dir=None, mag_off=0.0, kernel=None):
        self.kinv = kinv                      # (3,)
        self._kinv_col = np.asarray(kinv, dtype=float).reshape(3, 1)
        self.knots = knots                    # (P,) dimensionless breakpoints, 0 and 1 included
        self.steps_per_interval = steps_per_interval
        # (B, P, 3) point loads at knots (unscaled by lam)
        self.jump_f, self.jump_m = jump_f, jump_m
        self.fix_index = fix_index            # knot index of each fixture
        self.fix_H = fix_H                    # (K, 3, 2)
        self.fix_target = fix_target          # (B, K, 2) held coordinates of the targets
        self.fix_straight = fix_straight      # (K, 2) held coordinates of the straight rod
        self.tip_f, self.tip_m, self.fdist = tip_f, tip_m, fdist  # (B, 3) dimensionless
        self.fdist_c = np.ascontiguousarray(fdist.T)                # (3, B) for the RHS
        self.mag_mu, self.mag_B, self.mag_G, self.mag_fn = mag_mu, mag_B, mag_G, mag_fn  # SI
        self.weight = weight                  # (B, 3) tip weight, dimensionless
        self.L, self.EI = L, EI
        self.lam = lam
        # (K,) dimensionless compliance
        self.fix_c = np.zeros(len(fix_index)) if fix_c is None else fix_c
        # body frame, unit
        self.mag_dir = np.array([1.0, 0.0, 0.0]) if mag_dir is None else mag_dir
        self.mag_off = mag_off                # magnet centre beyond the end, dimensionless
        self.kernel = kernel                  # the compiled march (kernels.rod) or None
        self.B = tip_f.shape[0]
        self.K = len(fix_index)
        self.nu = 6 + 2 * self.K

    def take(self, idx, lam=None):
        g = (lambda a: None if a is None else a[idx])
        return _Problem(
            kinv=self.kinv,
            knots=self.knots,
            steps_per_interval=self.steps_per_interval,
            jump_f=self.jump_f[idx],
            jump_m=self.jump_m[idx],
            fix_index=self.fix_index,
            fix_H=self.fix_H,
            fix_target=self.fix_target[idx],
            fix_straight=self.fix_straight,
            tip_f=self.tip_f[idx],
            tip_m=self.tip_m[idx],
            fdist=self.fdist[idx],
            mag_mu=g(self.mag_mu),
            mag_B=g(self.mag_B),
            mag_G=g(self.mag_G),
            mag_fn=self.mag_fn,
            weight=self.weight[idx],
            L=self.L,
            EI=self.EI,
            lam=self.lam if lam is None else lam,
            fix_c=self.fix_c,
            mag_dir=self.mag_dir,
            mag_off=self.mag_off,
            kernel=self.kernel,
        )

    # -- loads at the tip, possibly pose dependent ------------------------------------------
    def tip_wrench(self, r, D, dr=None, dD=None):
        """
        Return the applied tip force and moment (dimensionless) at the rod's end.

        The end is r with directors D (B, 3, 3), rows d1, d2, d3; also their tangents for
        directions dr (B, D, 3), dD (B, D, 3, 3).

        Magnet (Eqs. 25-26): mu = |mu| m_hat . D, centre c = r + a d1; F_mag = G(c)^T mu,
        M = mu x B(c) + a d1 x (F_mag + W) (force and weight act at the centre).
        """
        lam = self.lam
        d1 = D[:, 0]
        F = lam * (self.tip_f + self.weight)
        M = lam * self.tip_m
        dF = dM = None
        if dr is not None:
            dF = np.zeros_like(dr)
            dM = np.zeros_like(dr)
        if self.mag_mu is not None:
            cF = self.L ** 2 / self.EI
            cM = self.L / self.EI
            a = self.mag_off
            c = r + a * d1 if a else r
            if self.mag_fn is not None:
                Bf, G = self.mag_fn(c * self.L)
                Bf = np.asarray(Bf, dtype=float).reshape(r.shape)
                G = np.asarray(G, dtype=float).reshape(r.shape + (3,))
            else:
                Bf, G = self.mag_B, self.mag_G
            mu = lam * self.mag_mu[:, None]                                  # (B, 1)
            tilted = not np.array_equal(self.mag_dir, (1.0, 0.0, 0.0))
            m_hat = np.einsum('i,bic->bc', self.mag_dir, D) if tilted else d1
            F_mag = cF * mu * np.einsum('bji,bj->bi', G, m_hat)              # G^T mu
            W = lam * self.weight
            F = F + F_mag
            M = M + cM * mu * _cross(m_hat, Bf)                              # mu x B
            if a:
                M = M + a * _cross(d1, F_mag + W)
            if dr is not None:
                dd1 = dD[:, :, 0]
                dm = np.einsum('i,bkic->bkc', self.mag_dir, dD) if tilted else dd1
                dF_mag = cF * mu[:, None] * np.einsum('bji,bkj->bki', G, dm)
                dF = dF + dF_mag
                dM = dM + cM * mu[:, None] * _cross(dm, Bf[:, None, :])
                if self.mag_fn is not None:  # dB = G dc (L-scaled position of the centre)
                    dc = dr + a * dd1 if a else dr
                    dB = self.L * np.einsum('bij,bkj->bki', G, dc)
                    dM = dM + cM * mu[:, None] * _cross(m_hat[:, None, :], dB)
                if a:
                    dM = dM + a * (
                        _cross(dd1, (F_mag + W)[:, None, :]) + _cross(d1[:, None, :], dF_mag)
                    )
        return F, M, dF, dM

    # -- ODE right-hand side and its tangent -----------------------------------------------
    # Component-major layout for speed: Y is (18, B), the tangent T is (18, nu, B). The three
    # directors are one axis of every product (d[i, c]), so each line below is one numpy call for
    # all three: with B = 1 (the simulated rig) the cost is the number of calls, not their size.
    def rhs(self, Y, T):
        kinv = self._kinv_col                  # (3, 1)
        d = Y[3:12].reshape(3, 3, -1)          # d[i, c]: component c of director i
        n, m = Y[12:15], Y[15:18]
        u = kinv * (d[:, 0] * m[0] + d[:, 1] * m[1] + d[:, 2] * m[2])    # u = K^-1 R^T m
        w = u[0] * d[0] + u[1] * d[1] + u[2] * d[2]                      # spatial curvature R u
        out = np.empty_like(Y)
        out[0:3] = d[0]
        od = out[3:12].reshape(3, 3, -1)                                 # d_i' = w x d_i
        np.subtract(w[1] * d[:, 2], w[2] * d[:, 1], out=od[:, 0])
        np.subtract(w[2] * d[:, 0], w[0] * d[:, 2], out=od[:, 1])
        np.subtract(w[0] * d[:, 1], w[1] * d[:, 0], out=od[:, 2])
        out[12:15] = -self.lam * self.fdist_c
        d0 = d[0]                                                        # m' = -d1 x n = n x d1
        np.subtract(n[1] * d0[2], n[2] * d0[1], out=out[15])
        np.subtract(n[2] * d0[0], n[0] * d0[2], out=out[16])
        np.subtract(n[0] * d0[1], n[1] * d0[0], out=out[17])
        if T is None:
            return out, None
        dd = T[3:12].reshape(3, 3, T.shape[1], -1)                       # dd[i, c, j]
        dn, dm = T[12:15], T[15:18]
        dc = d[:, :, None]                                               # (3, 3, 1, B)
        kc = kinv[:, :, None]
        du = kc * (dd[:, 0] * m[0] + dd[:, 1] * m[1] + dd[:, 2] * m[2]
                   + dc[:, 0] * dm[0] + dc[:, 1] * dm[1] + dc[:, 2] * dm[2])   # (3, nu, B)
        dw = (du[0] * dc[0] + du[1] * dc[1] + du[2] * dc[2]
              + u[0] * dd[0] + u[1] * dd[1] + u[2] * dd[2])              # (3, nu, B)
        tout = np.empty_like(T)
        tout[0:3] = dd[0]
        td = tout[3:12].reshape(3, 3, T.shape[1], -1)                    # w x dd_i + dw x d_i
        wb = w[:, None]
        np.subtract(wb[1] * dd[:, 2] + dw[1] * dc[:, 2], wb[2] * dd[:, 1] + dw[2] * dc[:, 1],
                    out=td[:, 0])
        np.subtract(wb[2] * dd[:, 0] + dw[2] * dc[:, 0], wb[0] * dd[:, 2] + dw[0] * dc[:, 2],
                    out=td[:, 1])
        np.subtract(wb[0] * dd[:, 1] + dw[0] * dc[:, 1], wb[1] * dd[:, 0] + dw[1] * dc[:, 0],
                    out=td[:, 2])
        tout[12:15] = 0.0
        nb, d0b, dd0 = n[:, None], d0[:, None], dd[0]          # -(dd1 x n + d1 x dn)
        np.subtract(nb[1] * dd0[2] + dn[1] * d0b[2], nb[2] * dd0[1] + dn[2] * d0b[1],
                    out=tout[15])
        np.subtract(nb[2] * dd0[0] + dn[2] * d0b[0], nb[0] * dd0[2] + dn[0] * d0b[2],
                    out=tout[16])
        np.subtract(nb[0] * dd0[1] + dn[0] * d0b[1], nb[1] * dd0[0] + dn[1] * d0b[0],
                    out=tout[17])
        return out, tout

    # -- shooting ---------------------------------------------------------------------------
    def march(self, x, tangent=True, store=False):
        """
        Integrate the state (and its tangent) from the base with unknowns x (B, nu), RK4.

        Returns (Y_end (B, 18), T_end (B, nu, 18) or None, fix_r (B, K, 3), fix_dr
        (B, K, nu, 3) or None, nodes (B, N + 1, 18) or None): the state at the end, the
        fixtures' points and their tangents, and with `store` the state at every node (the
        proximal side at a knot). The compiled kernel (kernels.rod) when the problem was built
        with it, else the numpy loop below.
        """
        if self.kernel is not None:
            Yb, Tb, fix_r, fix_dr, nodes = self.kernel.shoot(
                np.ascontiguousarray(x, dtype=float), *self.kernel.arrays(self), float(self.lam),
                np.ascontiguousarray(self.kinv, dtype=float),
                np.ascontiguousarray(self.fdist, dtype=float), bool(tangent), bool(store))
            return (Yb, Tb if tangent else None, fix_r, fix_dr if tangent else None,
                    nodes if store else None)
        B, nu, lam = x.shape[0], self.nu, self.lam
        Y = np.zeros((_NY, B))
        Y[3] = Y[7] = Y[11] = 1.0
        Y[12:18] = x[:, 0:6].T
        T = None
        if tangent:
            T = np.zeros((_NY, nu, B))
            T[12 + np.arange(6), np.arange(6)] = 1.0
        fix_r = np.zeros((B, self.K, 3))
        fix_dr = np.zeros((B, self.K, nu, 3)) if tangent else None
        fix_at = {}
        for k, pi in enumerate(self.fix_index):
            fix_at.setdefault(pi, []).append(k)
        nodes = [] if store else None
        P = len(self.knots)
        for pi in range(P):
            if pi > 0:  # integrate the interval (knots[pi-1], knots[pi]) with RK4
                nst = self.steps_per_interval[pi - 1]
                h = (self.knots[pi] - self.knots[pi - 1]) / nst
                for step in range(nst):
                    k1, t1 = self.rhs(Y, T)
                    k2, t2 = self.rhs(Y + 0.5 * h * k1, None if T is None else T + 0.5 * h * t1)
                    k3, t3 = self.rhs(Y + 0.5 * h * k2, None if T is None else T + 0.5 * h * t2)
                    k4, t4 = self.rhs(Y + h * k3, None if T is None else T + h * t3)
                    Y = Y + (h / 6.0) * (k1 + 2.0 * (k2 + k3) + k4)
                    if T is not None:
                        T = T + (h / 6.0) * (t1 + 2.0 * (t2 + t3) + t4)
                    if store and step < nst - 1:
                        nodes.append(Y.T.copy())
            if store:
                nodes.append(Y.T.copy())  # proximal-side value at the knot
            # jumps at the knot: point loads and fixture reactions (n(s+) = n(s-) - F)
            Y = Y.copy()
            Y[12:15] -= lam * self.jump_f[:, pi].T
            Y[15:18] -= lam * self.jump_m[:, pi].T
            for k in fix_at.get(pi, ()):
                H = self.fix_H[k]
                fix_r[:, k] = Y[0:3].T
                p = x[:, 6 + 2 * k: 8 + 2 * k]
                Y[12:15] -= (p @ H.T).T
                if T is not None:
                    fix_dr[:, k] = T[0:3].transpose(2, 1, 0)
                    T = T.copy()
                    T[12:15, 6 + 2 * k] -= H[:, 0:1]
                    T[12:15, 7 + 2 * k] -= H[:, 1:2]
        return (np.ascontiguousarray(Y.T), None if T is None else T.transpose(2, 1, 0), fix_r,
                fix_dr, None if nodes is None else np.stack(nodes, axis=1))

    def shoot(self, x, tangent=True, store=False):
        """
        Integrate from the base with unknowns x (B, nu).

        Returns residual (B, nu), Jacobian (B, nu, nu) or None, and a dict of outputs.
        """
        B, nu, lam = x.shape[0], self.nu, self.lam
        Yb, Tb, fix_r, fix_dr, nodes = self.march(x, tangent, store)
        r, D = Yb[:, 0:3], Yb[:, 3:12].reshape(B, 3, 3)
        dr = dD = Tn = Tm = None
        if Tb is not None:               # (B, nu, 18)
            dr, Tn, Tm = Tb[:, :, 0:3], Tb[:, :, 12:15], Tb[:, :, 15:18]
            dD = Tb[:, :, 3:12].reshape(B, nu, 3, 3)
        F, M, dF, dM = self.tip_wrench(r, D, dr, dD)
        res = np.empty((B, nu))
        res[:, 0:3] = Yb[:, 12:15] - F
        res[:, 3:6] = Yb[:, 15:18] - M
        tgt = (1.0 - lam) * self.fix_straight[None] + lam * self.fix_target   # (B, K, 2)
        for k in range(self.K):      # held coordinates = target - compliance * reaction
            res[:, 6 + 2 * k: 8 + 2 * k] = (fix_r[:, k] @ self.fix_H[k] - tgt[:, k]
                                            + self.fix_c[k] * x[:, 6 + 2 * k: 8 + 2 * k])
        J = None
        if Tb is not None:
            J = np.empty((B, nu, nu))
            J[:, 0:3, :] = np.swapaxes(Tn - dF, 1, 2)
            J[:, 3:6, :] = np.swapaxes(Tm - dM, 1, 2)
            for k in range(self.K):
                J[:, 6 + 2 * k: 8 + 2 * k, :] = np.swapaxes(fix_dr[:, k] @ self.fix_H[k], 1, 2)
                if self.fix_c[k]:
                    J[:, 6 + 2 * k, 6 + 2 * k] += self.fix_c[k]
                    J[:, 7 + 2 * k, 7 + 2 * k] += self.fix_c[k]
        out = {'Y_end': Yb, 'F': F, 'M': M, 'fix_r': fix_r, 'nodes': nodes}
        return res, J, out

    def load_measure(self):
        """
        Return a dimensionless size of the loads per case (~ the tip rotation they cause).

        Used to choose the number of continuation stages.
        """
        def e(a):
            return np.linalg.norm(a, axis=-1)

        meas = (e(self.tip_f + self.weight) + e(self.tip_m) + e(self.jump_f).sum(axis=1)
                + e(self.jump_m).sum(axis=1) + 0.5 * e(self.fdist))
        if self.mag_mu is not None:
            if self.mag_fn is not None:
                Bf, G = self.mag_fn(np.tile([self.L, 0.0, 0.0], (self.B, 1)))
                Bf = np.asarray(Bf, dtype=float).reshape(self.B, 3)
                G = np.asarray(G, dtype=float).reshape(self.B, 3, 3)
            else:
                Bf, G = self.mag_B, self.mag_G
            meas = meas + np.abs(self.mag_mu) * (
                self.L / self.EI * e(Bf) + self.L**2 / self.EI * np.linalg.norm(G, axis=(1, 2))
            )
        if self.K:
            meas = meas + 5.0 * e(self.fix_target - self.fix_straight[None]).sum(axis=1)
        return self.lam * meas

    def straight_guess(self):
        """Unknowns for the straight rod in equilibrium (rigid statics), fixtures unloaded."""
        lam = self.lam
        B = self.B
        e1 = np.array([1.0, 0.0, 0.0])
        F, M, _, _ = self.tip_wrench(
            np.broadcast_to(e1, (B, 3)).copy(), np.tile(np.eye(3), (B, 1, 1))
        )
        n0 = F + lam * (self.jump_f.sum(axis=1) + self.fdist)
        arm = self.knots[None, :, None] * e1
        m0 = (M + _cross(np.broadcast_to(e1, (B, 3)), F)
              + lam * (self.jump_m.sum(axis=1) + _cross(arm, self.jump_f).sum(axis=1)
                       + 0.5 * _cross(np.broadcast_to(e1, (B, 3)), self.fdist)))
        x = np.zeros((B, self.nu))
        x[:, 0:3], x[:, 3:6] = n0, m0
        return x


def _solve_linear(J, b):
    try:
        return np.linalg.solve(J, b[..., None])[..., 0]
    except np.linalg.LinAlgError:
        out = np.full(b.shape, np.nan)
        for i in range(J.shape[0]):
            try:
                out[i] = np.linalg.lstsq(J[i], b[i], rcond=None)[0]
            except np.linalg.LinAlgError:
                pass
        return out


def _newton(prob: _Problem, x0, tol, max_iter):
    """Damped Newton, per case. Returns x, residual max-norm, converged flags, iterations."""
    B = x0.shape[0]
    x = x0.copy()
    res, J, _ = prob.shoot(x, tangent=True)
    norm = np.max(np.abs(res), axis=1)
    norm[~np.isfinite(norm)] = np.inf
    iters = np.zeros(B, dtype=int)
    alive = np.isfinite(norm)
    quadratic = np.sqrt(tol)
    for _ in range(max_iter):
        act = np.nonzero(alive & (norm > tol))[0]
        if act.size == 0:
            break
        dx = _solve_linear(J[act], -res[act])
        bad = ~np.all(np.isfinite(dx), axis=1)
        alive[act[bad]] = False
        act, dx = act[~bad], dx[~bad]
        iters[act] += 1
        alpha = np.ones(act.size)
        pend = np.arange(act.size)
        sub = prob.take(act)
        for _ls in range(12):
            if pend.size == 0:
                break
            idx = act[pend]
            xt = x[idx] + alpha[pend, None] * dx[pend]
            p = sub.take(pend) if pend.size != act.size else sub
            # near the solution (quadratic convergence puts the next residual below tol) the trial
            # is shot without the tangent, which only a case still above tol then needs
            cheap = bool(np.all(norm[idx] < quadratic))
            rt, Jt, _ = p.shoot(xt, tangent=not cheap)
            nt = np.max(np.abs(rt), axis=1)
            ok = np.isfinite(nt) & (nt < (1.0 - 1e-4 * alpha[pend]) * norm[idx])
            ok |= np.isfinite(nt) & (nt <= tol)
            acc = idx[ok]
            x[acc], res[acc], norm[acc] = xt[ok], rt[ok], nt[ok]
            if Jt is not None:
                J[acc] = Jt[ok]
            else:
                more = np.flatnonzero(ok & (nt > tol))
                if more.size:
                    q = p.take(more) if more.size != pend.size else p
                    J[idx[more]] = q.shoot(xt[more], tangent=True)[1]
            alpha[pend[~ok]] *= 0.5
            pend = pend[~ok]
        if pend.size:  # line search failed: stop iterating these
            alive[act[pend]] = False
    conv = norm <= tol
    return x, norm, conv, iters


def _per_case(value, tail, B, name):
    """Broadcast None / (tail) / (B, tail) to (B, tail) float."""
    if value is None:
        return np.zeros((B,) + tail)
    a = np.asarray(value, dtype=float)
    if a.shape == tail:
        a = np.broadcast_to(a, (B,) + tail)
    if a.shape != (B,) + tail:
        raise ValueError(f'{name} must have shape {tail} or {(B,) + tail}, got {a.shape}')
    if not np.all(np.isfinite(a)):
        raise ValueError(f'{name} contains non-finite values')
    return np.array(a, dtype=float)


def _batch_size(*items):
    B = None
    for name, value, tail in items:
        if value is None:
            continue
        a = np.asarray(value, dtype=float)
        if a.shape == tail:
            continue
        if a.ndim == len(tail) + 1 and a.shape[1:] == tail:
            if B is not None and a.shape[0] != B:
                raise ValueError(f'inconsistent batch sizes: {name} has {a.shape[0]} cases, '
                                 f'others {B}')
            B = a.shape[0]
        else:
            raise ValueError(f'{name} must have shape {tail} or (B,) + {tail}, got {a.shape}')
    return 1 if B is None else B


def _build(rod: Rod, tip_force, tip_moment, point_loads, fixtures, distributed_force, magnet,
           tip_mass, gravity, steps):
    L, EI = rod.length, rod.EI_y
    cF, cM, cq = L ** 2 / EI, L / EI, L ** 3 / EI
    point_loads = list(point_loads or ())
    fixtures = list(fixtures or ())
    items = [('tip_force', tip_force, (3,)), ('tip_moment', tip_moment, (3,)),
             ('distributed_force', distributed_force, (3,))]
    for i, pl in enumerate(point_loads):
        if not isinstance(pl, PointLoad):
            raise TypeError(f'point_loads[{i}] must be a PointLoad')
        items += [(f'point_loads[{i}].force', pl.force, (3,)),
                  (f'point_loads[{i}].moment', pl.moment, (3,))]
    for i, fx in enumerate(fixtures):
        if not isinstance(fx, Fixture):
            raise TypeError(f'fixtures[{i}] must be a Fixture')
        items.append((f'fixtures[{i}].target', fx.target, (3,)))
    if magnet is not None:
        if not isinstance(magnet, TipMagnet):
            raise TypeError('magnet must be a TipMagnet')
        items += [
            ('magnet.field', magnet.field, (3,)),
            ('magnet.gradient', magnet.gradient, (3, 3)),
        ]
        mu = np.asarray(magnet.dipole_moment, dtype=float)
        if mu.ndim == 1:
            items.append(('magnet.dipole_moment', mu[:, None], (1,)))
    tm = np.asarray(tip_mass, dtype=float)
    if tm.ndim == 1:
        items.append(('tip_mass', tm[:, None], (1,)))
    B = _batch_size(*items)

    if not (isinstance(steps, (int, np.integer)) and steps >= 1):
        raise ValueError(f'steps must be a positive integer, got {steps!r}')
    # knots: 0, load points, 1 (dimensionless)
    svals = [0.0, 1.0]
    for pl in point_loads:
        s = float(pl.arc_length)
        if not (np.isfinite(s) and 0.0 <= s <= L):
            raise ValueError(f'point load arc length {pl.arc_length!r} outside [0, {L}]')
        svals.append(s / L)
    for fx in fixtures:
        s = float(fx.arc_length)
        if not (np.isfinite(s) and 0.0 < s <= L):
            raise ValueError(f'fixture arc length {fx.arc_length!r} outside (0, {L}]')
        svals.append(s / L)
    knots = np.unique(np.round(np.array(svals), 12))
    lengths = np.diff(knots)
    spi = [max(1, int(np.ceil(steps * li - 1e-9))) for li in lengths]

    def knot_of(s):
        return int(np.argmin(np.abs(knots - s / L)))

    P = len(knots)
    jump_f = np.zeros((B, P, 3))
    jump_m = np.zeros((B, P, 3))
    for i, pl in enumerate(point_loads):
        k = knot_of(pl.arc_length)
        jump_f[:, k] += cF * _per_case(pl.force, (3,), B, f'point_loads[{i}].force')
        jump_m[:, k] += cM * _per_case(pl.moment, (3,), B, f'point_loads[{i}].moment')
    fix_index, fix_H, fix_target, fix_straight, fix_c = [], [], [], [], []
    order = sorted(range(len(fixtures)), key=lambda i: fixtures[i].arc_length)
    for i in order:
        fx = fixtures[i]
        H = _held_directions(fx.free_axis)
        fix_index.append(knot_of(fx.arc_length))
        fix_H.append(H)
        tgt = _per_case(fx.target, (3,), B, f'fixtures[{i}].target') / L
        fix_target.append(tgt @ H)
        fix_straight.append(np.array([fx.arc_length / L, 0.0, 0.0]) @ H)
        c = float(fx.compliance)
        if not (np.isfinite(c) and c >= 0.0):
            raise ValueError(
                f'fixtures[{i}].compliance must be finite and >= 0, got {fx.compliance!r}'
            )
        fix_c.append(c * EI / L ** 3)
    if len(set(fix_index)) != len(fix_index):
        raise ValueError('two fixtures at the same arc length')
    K = len(fixtures)
    fix_H = np.array(fix_H).reshape(K, 3, 2)
    fix_target = np.stack(fix_target, axis=1) if K else np.zeros((B, 0, 2))
    fix_straight = np.array(fix_straight).reshape(K, 2)

    mag_mu = mag_B = mag_G = mag_fn = None
    mag_dir, mag_off = np.array([1.0, 0.0, 0.0]), 0.0
    if magnet is not None:
        mag_off = float(magnet.offset)
        if not (np.isfinite(mag_off) and mag_off >= 0.0):
            raise ValueError(f'magnet.offset must be finite and >= 0, got {magnet.offset!r}')
        mag_off /= L
        mag_dir = np.asarray(magnet.direction, dtype=float).reshape(-1)
        nd = np.linalg.norm(mag_dir) if mag_dir.shape == (3,) else np.nan
        if not (np.isfinite(nd) and nd > 0):
            raise ValueError(
                f'magnet.direction must be a non-zero finite 3-vector, got {magnet.direction!r}'
            )
        mag_dir = mag_dir / nd
        mag_mu = np.broadcast_to(np.asarray(magnet.dipole_moment, dtype=float), (B,)).copy()
        if not np.all(np.isfinite(mag_mu)):
            raise ValueError('magnet.dipole_moment must be finite')
        mag_fn = magnet.field_fn
        if mag_fn is None:
            mag_B = _per_case(magnet.field, (3,), B, 'magnet.field')
            mag_G = _per_case(magnet.gradient, (3, 3), B, 'magnet.gradient')
        elif magnet.field is not None or magnet.gradient is not None:
            raise ValueError('give either magnet.field/gradient or magnet.field_fn, not both')
    mass = np.broadcast_to(np.asarray(tip_mass, dtype=float), (B,))
    g = np.asarray(gravity, dtype=float).reshape(3)
    if not (np.all(np.isfinite(mass)) and np.all(mass >= 0) and np.all(np.isfinite(g))):
        raise ValueError('tip_mass must be finite and >= 0 and gravity a finite 3-vector')
    weight = cF * mass[:, None] * g[None, :]
    qdist = (
        _per_case(distributed_force, (3,), B, 'distributed_force') + float(rod.linear_density) * g
    )
    prob = _Problem(kinv=EI / rod.stiffness, knots=knots, steps_per_interval=spi,
                    jump_f=jump_f, jump_m=jump_m, fix_index=fix_index, fix_H=fix_H,
                    fix_target=fix_target, fix_straight=fix_straight,
                    tip_f=cF * _per_case(tip_force, (3,), B, 'tip_force'),
                    tip_m=cM * _per_case(tip_moment, (3,), B, 'tip_moment'),
                    fdist=cq * qdist,
                    mag_mu=mag_mu, mag_B=mag_B, mag_G=mag_G, mag_fn=mag_fn, weight=weight,
                    L=L, EI=EI, fix_c=np.array(fix_c), mag_dir=mag_dir, mag_off=mag_off,
                    kernel=_march_kernel())
    return prob, order


def _march_kernel():
    """Return the compiled march's module when the compiled kernels are active, else None."""
    if not compiled.active():
        return None
    from prb_estimator.core.kernels import rod as rod_kernel
    return rod_kernel


def _unknown_scale(prob: _Problem):
    s = np.empty(prob.nu)
    s[0:3] = prob.EI / prob.L ** 2
    s[3:6] = prob.EI / prob.L
    s[6:] = prob.EI / prob.L ** 2
    return s


def _continuation(prob: _Problem, stages, tol, max_iter):
    """
    Follow lam = 1/stages, 2/stages, ..., 1 from the unloaded rod (a quasi-static loading).

    A secant predictor from the previous two load levels.
    """
    B = prob.B
    x_prev = np.zeros((B, prob.nu))       # unknowns of the unloaded rod
    x = None
    ok = np.ones(B, dtype=bool)
    iters = np.zeros(B, dtype=int)
    norm = np.full(B, np.inf)
    for j in range(1, stages + 1):
        pj = prob if (j == stages and prob.lam == 1.0) else prob.take(np.arange(B), lam=j / stages)
        if x is None:
            xg = pj.straight_guess()
        else:
            xg = 2.0 * x - x_prev
            xg[~ok] = x[~ok]
        xn, norm, cb, ib = _newton(pj, xg, tol if j == stages else 1e3 * tol, max_iter)
        ok &= cb
        iters += ib
        x_prev, x = (x if x is not None else x_prev), xn
    return x, norm, ok, iters


def _solve_chunk(prob: _Problem, x0, tol, max_iter, continuation_step):
    """
    Newton from the warm start or from the straight rod.

    Large loads by load continuation (stages ~ load measure / continuation_step, a power of two);
    failures retried with 4x and 16x as many stages.
    """
    B = prob.B
    x = np.zeros((B, prob.nu))
    norm = np.full(B, np.inf)
    conv = np.zeros(B, dtype=bool)
    iters = np.zeros(B, dtype=int)
    if continuation_step:
        meas = prob.load_measure() / float(continuation_step)
        stages = 2 ** np.ceil(np.log2(np.maximum(meas, 1.0))).astype(int)
    else:
        stages = np.ones(B, dtype=int)
    if x0 is not None:
        x, norm, conv, iters = _newton(prob, x0.copy(), tol, max_iter)
        stages[conv] = 0
    for mult in ([1, 4, 16] if continuation_step else [1]):
        for st in np.unique(stages[~conv & (stages > 0)]):
            idx = np.nonzero(~conv & (stages == st))[0]
            xb, nb, cb, ib = _continuation(prob.take(idx), int(st * mult), tol, max_iter)
            better = cb | (nb < norm[idx])
            sel = idx[better]
            x[sel], norm[sel], conv[sel] = xb[better], nb[better], cb[better]
            iters[idx] += ib
        if conv.all():
            break
    return x, norm, conv, iters


def solve(rod: Rod, tip_force=None, tip_moment=None, *, point_loads: Sequence[PointLoad] = (),
          fixtures: Sequence[Fixture] = (), distributed_force=None,
          magnet: Optional[TipMagnet] = None, tip_mass=0.0, gravity=(0.0, 0.0, -9.81),
          steps: int = DEFAULT_STEPS, tol: float = 1e-10, max_iter: int = 30,
          continuation_step: Optional[float] = 3.0, initial_guess=None, chunk_size: int = 2048,
          store_shape: bool = True, progress: Optional[Callable[[int, int], None]] = None
          ) -> RodSolution:
    """
    Solve the clamped rod for a batch of load cases (SI units, `prb_base` frame).

    tip_force (N), tip_moment (N m), distributed_force (N/m) and the point loads' / fixtures' /
    magnet's arrays are each one value for all cases or one per case (leading dimension B).
    `steps` RK4 steps cover the length (split between load points). `initial_guess` is a previous
    RodSolution (or its `unknowns`, (B, 6 + 2K)) to warm start Newton. `progress(done, total)` is
    called after each chunk of `chunk_size` cases.
    """
    if not isinstance(rod, Rod):
        raise TypeError('rod must be a Rod')
    prob, order = _build(rod, tip_force, tip_moment, point_loads, fixtures, distributed_force,
                         magnet, tip_mass, gravity, steps)
    B, K = prob.B, prob.K
    scale = _unknown_scale(prob)
    x0 = None
    if initial_guess is not None:
        u = initial_guess.unknowns if isinstance(initial_guess, RodSolution) else initial_guess
        u = np.asarray(u, dtype=float)
        if u.shape != (B, prob.nu):
            raise ValueError(f'initial_guess must have shape {(B, prob.nu)}, got {u.shape}')
        x0 = u.copy()
        # reaction unknowns are stored in `unknowns` as held components in fixture order
        xr = x0[:, 6:].reshape(B, K, 2)[:, order] if K else x0[:, 6:]
        x0 = np.concatenate([x0[:, :6], xr.reshape(B, -1)], axis=1) / scale
    chunk = max(1, int(chunk_size))
    xs, norms, convs, its = [], [], [], []
    for a in range(0, B, chunk):
        idx = np.arange(a, min(B, a + chunk))
        sub = prob.take(idx) if (a > 0 or idx.size < B) else prob
        with np.errstate(over='ignore', invalid='ignore', divide='ignore'):
            x, nrm, cv, it = _solve_chunk(sub, None if x0 is None else x0[idx], tol, max_iter,
                                          continuation_step)
        xs.append(x)
        norms.append(nrm)
        convs.append(cv)
        its.append(it)
        if progress is not None:
            progress(int(idx[-1]) + 1, B)
    x = np.concatenate(xs)
    conv, iters = np.concatenate(convs), np.concatenate(its)

    # final pass: outputs (no tangent)
    res, _, out = prob.shoot(x, tangent=False, store=store_shape)
    L, EI = prob.L, prob.EI
    Yend = out['Y_end']
    tipR = Yend[:, 3:12].reshape(B, 3, 3).transpose(0, 2, 1)
    s_nodes = np.concatenate([[0.0], *[np.linspace(prob.knots[i], prob.knots[i + 1],
                                                   prob.steps_per_interval[i] + 1)[1:]
                                       for i in range(len(prob.knots) - 1)]]) * L
    pos = rot = nf = nm = None
    if store_shape:
        Ys = out['nodes']  # (B, N+1, 18)
        pos = Ys[:, :, 0:3] * L
        rot = Ys[:, :, 3:12].reshape(B, -1, 3, 3).transpose(0, 1, 3, 2).copy()
        nf = Ys[:, :, 12:15] * (EI / L ** 2)
        nm = Ys[:, :, 15:18] * (EI / L)
    # fixture outputs in the caller's fixture order
    inv = np.argsort(order)
    fr = np.stack([x[:, 6 + 2 * k: 8 + 2 * k] @ prob.fix_H[k].T for k in range(K)], axis=1) \
        if K else np.zeros((B, 0, 3))
    fpos = out['fix_r'] * L
    unknowns = x * scale
    if K:
        unknowns = np.concatenate(
            [unknowns[:, :6], unknowns[:, 6:].reshape(B, K, 2)[:, inv].reshape(B, -1)], axis=1
        )
    return RodSolution(
        s=s_nodes,
        positions=pos,
        rotations=rot,
        internal_force=nf,
        internal_moment=nm,
        tip_position=Yend[:, 0:3] * L,
        tip_rotation=tipR,
        tip_force=out['F'] * (EI / L**2),
        tip_moment=out['M'] * (EI / L),
        fixture_positions=fpos[:, inv],
        fixture_forces=fr[:, inv] * (EI / L**2),
        base_force=-x[:, 0:3] * (EI / L**2),
        base_moment=-x[:, 3:6] * (EI / L),
        unknowns=unknowns,
        converged=conv & (np.max(np.abs(res), axis=1) <= 10 * tol),
        residual=np.max(np.abs(res), axis=1),
        iterations=iters,
        steps=int(sum(prob.steps_per_interval)),
    )
