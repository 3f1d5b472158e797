"""Equilibrium of a PRB chain under known, magnetic and fixture loads, and its Newton solver.

Unknowns x = (Θ, λ): the joint angles and, for every fixture, the two lateral reaction-force
components λ_k (F_k = H_k λ_k, H_k = the fixture's two held directions; Sec. 4.3).
Equations: K Θ − Jᵀ W(Θ, λ) = 0 (Eq. 14–15) and H_kᵀ (P_k(Θ) − c_k) = 0 for every fixture.
The magnetic tip load (Eqs. 25–28) follows the tip: μ = |μ| R_tip e1, F = Gᵀ μ + m g, M = μ × B.
Beyond the paper (issue 15): the magnet may be a rigid body of finite length over the chain's end,
its centre `offset` h beyond the tip along the tip axis x: its force and weight act there (a tip
moment h x × F) and the field there is B + (h − e) G x when B, G were evaluated `field_offset` e
beyond the tip (the coil node evaluates them at the tracked tube end); and the tube's own weight
may be given as forces fixed in space at the joint points (`Loads.point_forces`: half of every
rigid link's weight at each of its ends, which is exact for a rigid link's torques).
Rows are scaled (joint rows by 1/K_j, constraint rows by 1/L) so one tolerance fits all.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from prb_estimator.core.model.chain import Chain, Kinematics, cross


@dataclass
class MagneticTip:
    """Field B (T) and gradient G[i][j] = ∂B_i/∂x_j (T/m) at the magnet, in the chain's base frame;
    dipole |μ| (A·m²) along `direction` (a unit vector in the tip frame: the tip x axis unless the
    magnet is mounted tilted, as `prb calibrate` estimates); magnet mass (kg) under gravity g
    (m/s², base frame). A finite magnet: its centre `offset` (m) beyond the tip along the tip x
    axis, where its force and weight act; B and G given at `field_offset` (m) beyond the tip
    (the field at the centre is B + (offset − field_offset) G x_tip, a linear field)."""

    field: np.ndarray
    gradient: np.ndarray = field(default_factory=lambda: np.zeros((3, 3)))
    dipole_moment: float = 0.0
    mass: float = 0.0
    gravity: np.ndarray = field(default_factory=lambda: np.array([0.0, 0.0, -9.81]))
    direction: tuple = (1.0, 0.0, 0.0)
    offset: float = 0.0
    field_offset: float = 0.0

    def centre_field(self, tip_frame: np.ndarray) -> np.ndarray:
        """B at the magnet's centre (B, 3): B + (h − e) G x_tip (the given B when h = e)."""
        B = np.broadcast_to(self.field, tip_frame.shape[:-1])
        d = float(self.offset) - float(self.field_offset)
        if d == 0.0:
            return B
        G = np.broadcast_to(self.gradient, tip_frame.shape[:-2] + (3, 3))
        return B + d * np.einsum('...ik,...k->...i', G, tip_frame[..., :, 0])

    def wrench(self, tip_frame: np.ndarray):
        """(μ, F, M) for tip frames (B, 3, 3), the wrench at the tip; B, G broadcast (3,) / (B, 3)."""
        mu = self.dipole_moment * tip_frame.dot(np.asarray(self.direction, dtype=float))
        B = self.centre_field(tip_frame)
        G = np.broadcast_to(self.gradient, mu.shape[:-1] + (3, 3))
        F = np.einsum('...l,...lk->...k', mu, G) + self.mass * np.asarray(self.gravity)   # Eq. 25, 27
        M = cross(mu, B)                                                                   # Eq. 26, 28
        if self.offset:
            M = M + float(self.offset) * cross(tip_frame[..., :, 0], F)     # F acts at the centre
        return mu, F, M


@dataclass
class Fixture:
    """A lateral displacement constraint at the end of segment `point` (0-based load point):
    the manipulator passes through `position` in the two `held` directions (3, 2)."""

    point: int
    position: np.ndarray
    held: np.ndarray = field(default_factory=lambda: np.array([[0.0, 0], [1, 0], [0, 1]]))


@dataclass
class Loads:
    """Known loads fixed in space at the load points, (B, n_seg, 3) or (n_seg, 3); a magnetic tip;
    fixtures; forces fixed in space at every joint point (n_pts, 3), one case (the tube's weight:
    :func:`link_weights`)."""

    forces: np.ndarray | None = None
    moments: np.ndarray | None = None
    magnet: MagneticTip | None = None
    fixtures: list = field(default_factory=list)
    point_forces: np.ndarray | None = None

    def batch_size(self) -> int:
        """Number of cases the batched arrays hold (1 when nothing is batched)."""
        pairs = [(self.forces, 3), (self.moments, 3)] + [(f.position, 2) for f in self.fixtures]
        if self.magnet is not None:
            pairs += [(self.magnet.field, 2), (self.magnet.gradient, 3)]
        return max((np.shape(a)[0] for a, nd in pairs if a is not None and _ndim(a) == nd), default=1)

    def take(self, rows) -> 'Loads':
        """The cases `rows` of batched loads (arrays with a leading batch dimension)."""
        def sel(a, ndim):
            return a if a is None or np.ndim(a) < ndim else np.asarray(a)[rows]
        mag = None
        if self.magnet is not None:
            m = self.magnet
            mag = MagneticTip(sel(m.field, 2), sel(m.gradient, 3), m.dipole_moment, m.mass, m.gravity, m.direction,
                              m.offset, m.field_offset)
        return Loads(sel(self.forces, 3), sel(self.moments, 3), mag,
                     [Fixture(f.point, sel(f.position, 2), f.held) for f in self.fixtures], self.point_forces)

    def scaled(self, alpha: float, straight_points: np.ndarray) -> 'Loads':
        """Loads × α and fixture targets moved from the straight configuration (continuation)."""
        mag = None
        if self.magnet is not None:
            m = self.magnet
            mag = MagneticTip(alpha * np.asarray(m.field), alpha * np.asarray(m.gradient), m.dipole_moment,
                              alpha * m.mass, m.gravity, m.direction, m.offset, m.field_offset)
        fx = [Fixture(f.point, (1 - alpha) * straight_points[f.point] + alpha * np.asarray(f.position), f.held)
              for f in self.fixtures]
        return Loads(None if self.forces is None else alpha * np.asarray(self.forces),
                     None if self.moments is None else alpha * np.asarray(self.moments), mag, fx,
                     None if self.point_forces is None else alpha * np.asarray(self.point_forces))


def _read_only(a) -> bool:
    return isinstance(a, np.ndarray) and not a.flags.writeable


def _ndim(a) -> int:
    return a.ndim if isinstance(a, np.ndarray) else np.ndim(a)     # (np.ndim is a Python call per array)


def link_weights(chain: Chain, linear_density: float, gravity) -> np.ndarray | None:
    """The tube's own weight as forces at the joint points (n_pts, 3): each rigid link of length l
    carries ρ l g, half at each of its ends (its torque about any proximal joint is exactly that
    of the weight at the link's centre). None for ρ = 0."""
    rho = float(linear_density)
    if not (math.isfinite(rho) and rho >= 0):
        raise ValueError(f'linear density must be finite and ≥ 0, got {linear_density}')
    if rho == 0.0:
        return None
    w = np.zeros(chain.link_len.size + 1)
    w[:-1] += 0.5 * chain.link_len
    w[1:] += 0.5 * chain.link_len
    return rho * w[:, None] * np.asarray(gravity, dtype=float)[None, :]


@dataclass
class Solution:
    """Result of a batch of equilibrium solves. Never use `theta` where `converged` is False."""

    theta: np.ndarray          # (B, n_dof)
    reactions: np.ndarray      # (B, n_fixtures, 3): force each fixture exerts on the manipulator
    converged: np.ndarray      # (B,) bool
    residual: np.ndarray       # (B,) scaled max-norm residual
    iterations: int
    kin: Kinematics
    tip_force: np.ndarray      # (B, 3) applied tip force (known + magnetic + weight)
    tip_moment: np.ndarray     # (B, 3)
    solve_time: float = 0.0
    message: str = ''

    @property
    def x(self) -> np.ndarray:
        return np.concatenate([self.theta, self.lambdas], axis=1)

    lambdas: np.ndarray = None  # (B, 2 n_fixtures)


class Equilibrium:
    """Residual and analytic Jacobian of the equilibrium equations of a chain under loads."""

    def __init__(self, chain: Chain, loads: Loads):
        self.chain, self.loads = chain, loads
        n, m = chain.n_dof, chain.n_seg
        self.nf = len(loads.fixtures)
        for f in loads.fixtures:
            if not 0 <= f.point < m:
                raise ValueError(f'fixture at load point {f.point} outside 0..{m - 1}')
        self.n_unknowns = n + 2 * self.nf
        self.force_scale = chain.EI / chain.total_length ** 2
        cache = chain.__dict__.setdefault('_scale_cache', {})
        if self.nf not in cache:  # scales depend only on the chain and the number of fixtures
            row = np.concatenate([1.0 / chain.stiffness, np.full(2 * self.nf, 1.0 / chain.total_length)])
            col = np.concatenate([np.ones(n), np.full(2 * self.nf, self.force_scale)])
            cache[self.nf] = (row, col, np.diag(chain.stiffness), chain.stiffness.tolist(), col.tolist())
        self.row_scale, self.col_scale, self._K, self._K_list, self._cs_list = cache[self.nf]

    @property
    def single_case(self) -> bool:
        """True when the loads hold one unbatched case (what :meth:`residual_scalar` takes)."""
        one = self.__dict__.get('_single_case')
        if one is None:
            ld = self.loads
            one = self._single_case = ld.batch_size() == 1 and not any(
                _ndim(a) > 2 for a in (ld.forces, ld.moments) if a is not None)
        return one

    def inverse_jacobian(self, z) -> np.ndarray | None:
        """Inverse of the analytic Jacobian at one case's scaled unknowns z; None when singular
        or not finite."""
        J = self.evaluate(np.asarray(z, dtype=float)[None])[1][0]
        if not np.all(np.isfinite(J)):
            return None
        try:
            return np.linalg.inv(J)
        except np.linalg.LinAlgError:
            return None

    def unloaded_inverse_jacobian(self) -> np.ndarray | None:
        """Inverse Jacobian of the straight, unloaded chain with these fixtures: the linear
        (small-deflection) stiffness, independent of the loads and the fixture positions, so it
        is kept on the chain. A cold solve starts its quasi-Newton steps from it (the first step
        is the linear solution; Broyden's update adds the geometric and magnetic stiffness)."""
        key = tuple((f.point, np.asarray(f.held, dtype=float).tobytes()) for f in self.loads.fixtures)
        cache = self.chain.__dict__.setdefault('_unloaded_jinv', {})
        if key not in cache:
            if len(cache) >= 16:
                cache.clear()
            fixtures = [Fixture(f.point, np.zeros(3), f.held) for f in self.loads.fixtures]
            cache[key] = Equilibrium(self.chain, Loads(fixtures=fixtures)).inverse_jacobian(np.zeros(self.n_unknowns))
        return cache[key]

    def _prepare_scalar(self):
        """Plain-float copies of one unbatched load case for :meth:`residual_scalar`."""
        ld, m = self.loads, self.chain.n_seg
        if not self.single_case:
            raise ValueError('residual_scalar needs one unbatched load case')

        def rows3(a):
            if a is None:
                return [[0.0, 0.0, 0.0] for _ in range(m)]
            a = np.asarray(a, dtype=float)
            return (np.broadcast_to(a.reshape(-1, 3), (m, 3)) if a.size != 3 * m else a.reshape(m, 3)).tolist()
        # a read-only load array (an estimator's shared zero loads) cannot change: its floats are kept
        self._F0, self._M0 = (self._kept_floats(f'_{name}_floats', a, rows3) if _read_only(a) else rows3(a)
                              for name, a in (('force', ld.forces), ('moment', ld.moments)))
        # the fixtures as floats, kept on the chain while the same list comes again (a live estimator
        # passes one list per constraints message; Fixture positions are not changed in place)
        self._fix = self._kept_floats('_fixture_floats', ld.fixtures, lambda fixtures: [
            (f.point, np.asarray(f.position, dtype=float).ravel().tolist(),
             *np.asarray(f.held, dtype=float).T.tolist()) for f in fixtures])
        self._mag = None
        if ld.magnet is not None:
            mg = ld.magnet
            self._mag = (np.asarray(mg.field, dtype=float).ravel().tolist(),
                         np.asarray(mg.gradient, dtype=float).reshape(3, 3).tolist(), float(mg.dipole_moment),
                         (float(mg.mass) * np.asarray(mg.gravity, dtype=float).ravel()).tolist(),
                         [float(v) for v in mg.direction], float(mg.offset), float(mg.offset) - float(mg.field_offset))
        self._W = None if ld.point_forces is None else self._kept_floats(   # one weight array per estimator
            '_point_force_floats', ld.point_forces, lambda W: np.asarray(W, dtype=float).reshape(-1, 3).tolist())
        self._inv_L = 1.0 / self.chain.total_length

    def _kept_floats(self, name: str, obj, to_floats):
        """to_floats(obj), kept on the chain under `name` while the same object (identity) comes again."""
        kept = self.chain.__dict__.get(name)
        if kept is None or kept[0] is not obj:
            kept = self.chain.__dict__[name] = (obj, to_floats(obj))
        return kept[1]

    def residual_scalar(self, z, fk=None):
        """The scaled residual of :meth:`evaluate` for one unbatched case in plain floats (a list),
        with the FK lists and the tip load; `evaluate` is the reference it is tested against.
        `fk`: chain.forward_kinematics_floats of z's angles when the caller has it (it depends on
        the configuration only, not on the loads)."""
        if not hasattr(self, '_F0'):
            self._prepare_scalar()
        ch, n = self.chain, self.chain.n_dof
        x = [zi * ci for zi, ci in zip(z, self._cs_list)]
        pts, axes, origins, frames = ch.forward_kinematics_floats(x[:n]) if fk is None else fk
        m = ch.n_seg
        F = [f[:] for f in self._F0]
        M = [mo[:] for mo in self._M0]
        for k, (pt, _, h1, h2) in enumerate(self._fix):
            l1, l2 = x[n + 2 * k], x[n + 2 * k + 1]
            f = F[pt]
            f[0] += l1 * h1[0] + l2 * h2[0]
            f[1] += l1 * h1[1] + l2 * h2[1]
            f[2] += l1 * h1[2] + l2 * h2[2]
        if self._mag is not None:              # Eqs. 25–28 with μ = |μ| R_tip d (d = e1 unless tilted)
            B, G, mu_abs, mg, (d0, d1, d2), h, dh = self._mag
            tx, ty, tz = frames[-1]
            mu = tuple(mu_abs * (d0 * tx[k] + d1 * ty[k] + d2 * tz[k]) for k in range(3))
            if dh:                             # the field at the magnet's centre: B + (h − e) G x
                B = [B[i] + dh * (G[i][0] * tx[0] + G[i][1] * tx[1] + G[i][2] * tx[2]) for i in range(3)]
            f, mo = F[-1], M[-1]
            fm = [mu[0] * G[0][k] + mu[1] * G[1][k] + mu[2] * G[2][k] + mg[k] for k in range(3)]
            for k in range(3):
                f[k] += fm[k]
            mo[0] += mu[1] * B[2] - mu[2] * B[1]
            mo[1] += mu[2] * B[0] - mu[0] * B[2]
            mo[2] += mu[0] * B[1] - mu[1] * B[0]
            if h:                              # the force acts at the centre: + h x × F
                mo[0] += h * (tx[1] * fm[2] - tx[2] * fm[1])
                mo[1] += h * (tx[2] * fm[0] - tx[0] * fm[2])
                mo[2] += h * (tx[0] * fm[1] - tx[1] * fm[0])
        # distal sums of the spatial wrench (Eq. 13 summed as in Eq. 15), tip to base
        lp = ch.load_point_index
        fx = fy = fz = mx = my = mz = 0.0
        if self._W is None:
            Fs, Ms = [None] * m, [None] * m
            for k in range(m - 1, -1, -1):
                (Px, Py, Pz), (a, b, c), (d, e, g) = pts[lp[k]], F[k], M[k]
                fx, fy, fz = fx + a, fy + b, fz + c
                mx, my, mz = mx + d + Py * c - Pz * b, my + e + Pz * a - Px * c, mz + g + Px * b - Py * a
                Fs[k], Ms[k] = (fx, fy, fz), (mx, my, mz)
            sums = [(Fs[k], Ms[k]) for k in ch.seg_of_dof]
        else:                                  # with forces at every joint point: sums over the points beyond
            seg_at = {int(i): k for k, i in enumerate(lp)}
            cum = [None] * len(pts)
            for p in range(len(pts) - 1, 0, -1):
                (Px, Py, Pz), (a, b, c) = pts[p], self._W[p]
                d = e = g = 0.0
                k = seg_at.get(p)
                if k is not None:
                    a, b, c = a + F[k][0], b + F[k][1], c + F[k][2]
                    d, e, g = M[k]
                fx, fy, fz = fx + a, fy + b, fz + c
                mx, my, mz = mx + d + Py * c - Pz * b, my + e + Pz * a - Px * c, mz + g + Px * b - Py * a
                cum[p] = ((fx, fy, fz), (mx, my, mz))
            sums = [cum[int(p) + 1] for p in np.repeat(ch.point_of_joint, 2)]
        r = [0.0] * len(x)
        for j, ((fx, fy, fz), (mx, my, mz)) in enumerate(sums):   # τ_j = a_j · (Mo − r_j × Fo)
            (qx, qy, qz), (ax, ay, az) = origins[j], axes[j]
            tau = (ax * (mx - qy * fz + qz * fy) + ay * (my - qz * fx + qx * fz) + az * (mz - qx * fy + qy * fx))
            r[j] = (self._K_list[j] * x[j] - tau) / self._K_list[j]
        for k, (pt, c, h1, h2) in enumerate(self._fix):
            P = pts[lp[pt]]
            d0, d1, d2 = P[0] - c[0], P[1] - c[1], P[2] - c[2]
            r[n + 2 * k] = (d0 * h1[0] + d1 * h1[1] + d2 * h1[2]) * self._inv_L
            r[n + 2 * k + 1] = (d0 * h2[0] + d1 * h2[1] + d2 * h2[2]) * self._inv_L
        return r, (pts, axes, origins, frames), F[-1], M[-1]

    def evaluate(self, z: np.ndarray, jacobian: bool = True, rows=None):
        """Scaled residual (B, N) and Jacobian (B, N, N) at scaled unknowns z = x / col_scale.
        `rows` selects the cases of batched loads that z holds (None: all)."""
        ch, n = self.chain, self.chain.n_dof
        x = z * self.col_scale
        theta, lam = x[:, :n], x[:, n:]
        B = x.shape[0]
        kin = ch.forward_kinematics_one(theta[0]) if B == 1 else ch.forward_kinematics(theta)
        loads = self.loads if rows is None else self.loads.take(rows)
        m = ch.n_seg
        F = np.zeros((B, m, 3)) if loads.forces is None else np.broadcast_to(loads.forces, (B, m, 3)).copy()
        M = np.zeros((B, m, 3)) if loads.moments is None else np.broadcast_to(loads.moments, (B, m, 3)).copy()
        fix = loads.fixtures
        for k, f in enumerate(fix):
            F[:, f.point] += lam[:, 2 * k:2 * k + 2] @ np.asarray(f.held).T
        mag = loads.magnet
        if mag is not None:
            mu, Fm, Mm = mag.wrench(kin.tip_frame)
            F[:, -1] += Fm
            M[:, -1] += Mm
        if jacobian:
            tau, dtau = ch.joint_torques(kin, F, M)
        else:
            tau = ch.joint_torques_only(kin, F, M)
        if loads.point_forces is not None:          # the tube's weight at the joint points
            tau_w, dtau_w = ch.point_torques(kin, loads.point_forces)
            tau = tau + tau_w
            if jacobian:
                dtau = dtau + dtau_w
        r = np.empty((B, self.n_unknowns))
        r[:, :n] = ch.stiffness * theta - tau
        for k, f in enumerate(fix):
            r[:, n + 2 * k:n + 2 * k + 2] = (kin.load_points[:, f.point] - f.position) @ np.asarray(f.held)
        r *= self.row_scale
        if not jacobian:
            return r, None, kin, F, M
        A, Q = kin.axes, kin.origins
        J = np.zeros((B, self.n_unknowns, self.n_unknowns))
        Jtt = self._K - dtau
        if mag is not None:  # the dipole turns with every joint: ∂μ/∂Θ_i = a_i × μ
            dmu = cross(A, mu[:, None, :])
            Gm = np.broadcast_to(mag.gradient, (B, 3, 3))
            dM = cross(dmu, mag.centre_field(kin.tip_frame)[..., None, :])
            dF = dmu @ Gm
            h, dh = float(mag.offset), float(mag.offset) - float(mag.field_offset)
            if h or dh:      # a finite magnet: ∂x/∂Θ_i = a_i × x; B_c = B + (h − e) G x; M += h x × F
                xt = kin.tip_frame[..., :, 0]
                dx = cross(A, xt[:, None, :])
                if dh:
                    dM = dM + dh * cross(mu[:, None, :], dx @ np.swapaxes(Gm, 1, 2))
                if h:
                    dM = dM + h * (cross(dx, Fm[:, None, :]) + cross(xt[:, None, :], dF))   # Fm with the weight
            C = cross(A, kin.tip[:, None, :] - Q)
            Jtt -= A @ np.swapaxes(dM, 1, 2) + C @ np.swapaxes(dF, 1, 2)   # a_j·∂M_i + (a_j × (p − r_j))·∂F_i
        J[:, :n, :n] = Jtt
        for k, f in enumerate(fix):
            H = np.asarray(f.held)
            Dk = ch.distal[:, f.point]
            lever = (cross(A, kin.load_points[:, None, f.point] - Q) @ H) * Dk[None, :, None]  # (a_j × (P_k − r_j))·h
            J[:, :n, n + 2 * k:n + 2 * k + 2] = -lever                  # ∂τ_j/∂λ_k (reaction at P_k)
            J[:, n + 2 * k:n + 2 * k + 2, :n] = np.swapaxes(lever, 1, 2)  # ∂(Hᵀ P_k)/∂Θ_i = Hᵀ (a_i × (P_k − r_i))
        J *= self.row_scale[None, :, None]
        J *= self.col_scale[None, None, :]
        return r, J, kin, F, M


@dataclass
class SolverOptions:
    tol: float = 1e-9           # scaled residual: rad for joints, fraction of L for fixtures
    max_iter: int = 30
    max_step: float = 0.5       # rad per Newton step on any angle (scaled units)
    continuation_steps: int = 8
    line_search: int = 12


def solve(chain: Chain, loads: Loads, x0: np.ndarray | None = None, batch: int = 1,
          options: SolverOptions | None = None) -> Solution:
    """Solve the equilibrium for a batch (B = batch, or x0's first dimension).

    Warm start from x0 (unscaled Θ and λ), else from the straight, unloaded configuration. One
    case: quasi-Newton (:func:`_quasi_newton`: Broyden updates from the Jacobian of the unloaded
    chain when cold, from the analytic Jacobian at x0 when warm; residuals in plain floats). Batches, and a case that fails there: damped Newton with a backtracking
    line search; cases that still fail get load continuation from the straight configuration.
    `converged` says which cases reached `tol`; the others keep their last iterate and must not
    be used."""
    return _solve(chain, loads, x0, batch, options)[0]


def _solve(chain: Chain, loads: Loads, x0, batch: int, options: SolverOptions | None):
    """:func:`solve`, and the inverse Jacobian of a one-case quasi-Newton solve (else None)."""
    opt = options or SolverOptions()
    t0 = time.perf_counter()
    eq = Equilibrium(chain, loads)
    if x0 is None:
        z = np.zeros((max(batch, loads.batch_size()), eq.n_unknowns))
    else:
        x0 = np.atleast_2d(np.asarray(x0, dtype=float))
        if x0.shape[1] != eq.n_unknowns:
            raise ValueError(f'warm start has {x0.shape[1]} unknowns, the problem {eq.n_unknowns}')
        z = x0 / eq.col_scale
        z = np.where(np.isfinite(z), z, 0.0)
    if z.shape[0] == 1 and eq.single_case:
        one = _quasi_newton(eq, z[0].tolist(), opt, jinv=eq.unloaded_inverse_jacobian() if x0 is None else None)
        if one.res <= opt.tol:
            return one.solution(eq, opt.tol, time.perf_counter() - t0), one.jinv
    z, res, it = _newton(eq, z, opt)
    bad = ~(res <= opt.tol)
    message = ''
    if np.any(bad):
        zb, resb, itb = _continuation(chain, loads, z[bad], opt, np.flatnonzero(bad))
        better = resb < res[bad]
        idx = np.flatnonzero(bad)
        z[idx[better]], res[idx[better]] = zb[better], resb[better]
        it += itb
        message = 'load continuation used'
    r, _, kin, F, M = eq.evaluate(z, jacobian=False)
    res = np.max(np.abs(r), axis=1) if r.shape[1] else np.zeros(len(z))
    converged = res <= opt.tol
    x = z * eq.col_scale
    n = chain.n_dof
    reactions = np.zeros((x.shape[0], eq.nf, 3))
    for k, f in enumerate(loads.fixtures):
        reactions[:, k] = x[:, n + 2 * k:n + 2 * k + 2] @ np.asarray(f.held).T
    if not np.all(converged):
        message = (message + '; ' if message else '') + f'{int((~converged).sum())} case(s) did not converge'
    sol = Solution(theta=x[:, :n], reactions=reactions, converged=converged, residual=res, iterations=it,
                   kin=kin, tip_force=F[:, -1], tip_moment=M[:, -1], solve_time=time.perf_counter() - t0,
                   message=message, lambdas=x[:, n:])
    return sol, None


def _newton(eq: Equilibrium, z: np.ndarray, opt: SolverOptions, rows=None):
    """Batched damped Newton on the cases `rows` of the loads; returns (z, residual, iterations)."""
    rows = np.arange(z.shape[0]) if rows is None else np.asarray(rows)
    it = 0
    r, J, *_ = eq.evaluate(z, rows=rows)
    res = np.max(np.abs(r), axis=1)
    for it in range(1, opt.max_iter + 1):
        active = res > opt.tol
        if not np.any(active):
            return z, res, it - 1
        idx = np.flatnonzero(active)
        try:
            dz = -np.linalg.solve(J[idx], r[idx][..., None])[..., 0]
        except np.linalg.LinAlgError:
            dz = -np.stack([np.linalg.lstsq(Jk, rk, rcond=None)[0] for Jk, rk in zip(J[idx], r[idx])])
        dz = np.where(np.isfinite(dz), dz, 0.0)
        big = np.max(np.abs(dz[:, :eq.chain.n_dof]), axis=1, keepdims=True)   # angles only
        dz *= np.minimum(1.0, opt.max_step / np.maximum(big, 1e-300))
        # backtracking on ||r||: accept the full step when it reduces the residual
        step = np.ones(idx.size)
        f0 = np.sum(r[idx] ** 2, axis=1)
        zi = z[idx] + dz
        ri, Ji, *_ = eq.evaluate(zi, rows=rows[idx])
        f1 = np.sum(ri ** 2, axis=1)
        for _ in range(opt.line_search):
            worse = ~(f1 < f0)  # includes NaN
            if not np.any(worse):
                break
            w = np.flatnonzero(worse)
            step[w] *= 0.5
            zi[w] = z[idx[w]] + step[w, None] * dz[w]
            rw, Jw, *_ = eq.evaluate(zi[w], rows=rows[idx[w]])
            ri[w], Ji[w], f1[w] = rw, Jw, np.sum(rw ** 2, axis=1)
        z[idx], r[idx], J[idx] = zi, ri, Ji
        res[idx] = np.max(np.abs(ri), axis=1)
    return z, res, opt.max_iter


@dataclass
class _OneCase:
    """Where :func:`_quasi_newton` ended for one case: scaled unknowns z and residual r (lists),
    the FK lists and tip load of z, max-norm residual, steps taken, and the inverse Jacobian it
    kept (exact at its last refresh, Broyden-updated since)."""

    z: list
    r: list
    fk: tuple
    tip_force: list
    tip_moment: list
    res: float
    iterations: int
    jinv: np.ndarray | None
    jacobians: int = 0
    pending: tuple | None = None      # (step, residual change): the last step's deferred Broyden update

    def solution(self, eq: Equilibrium, tol: float, solve_time: float, message: str = '') -> Solution:
        n = eq.chain.n_dof
        x = [zi * ci for zi, ci in zip(self.z, eq._cs_list)]          # x = z col_scale, as residual_scalar
        reactions = np.array([[[x[n + 2 * k] * a + x[n + 2 * k + 1] * b for a, b in zip(h1, h2)]
                               for k, (_, _, h1, h2) in enumerate(eq._fix)]]).reshape(1, eq.nf, 3)   # λ₁h₁ + λ₂h₂
        x = np.array(x)[None]
        return Solution(theta=x[:, :n], reactions=reactions, converged=np.array([self.res <= tol]),
                        residual=np.array([self.res]), iterations=self.iterations,
                        kin=eq.chain.kinematics_from_floats(*self.fk), tip_force=np.array([self.tip_force]),
                        tip_moment=np.array([self.tip_moment]), solve_time=solve_time, message=message,
                        lambdas=x[:, n:])


def _quasi_newton(eq: Equilibrium, z: list, opt: SolverOptions, jinv: np.ndarray | None = None,
                  min_rate: float = 0.5, max_steps: int | None = None, start: tuple | None = None,
                  defer_last_update: bool = False) -> _OneCase:
    """Newton's method for one unbatched case with few Jacobians: each step uses an inverse
    Jacobian that is exact at its last refresh and kept current by Broyden's update after every
    step; residuals are evaluated in plain floats (:meth:`Equilibrium.residual_scalar`). A step
    that does not reduce ‖r‖² with a fresh Jacobian is halved (backtracking); with a stale one,
    the Jacobian is refreshed first. A step contracting the max-norm residual by less than
    `min_rate` refreshes the Jacobian at the new point. Steps on the angles are limited to
    `max_step`. `jinv`: an inverse Jacobian to start from (e.g. the previous solve's; not
    modified). At most `max_steps` steps (default opt.max_iter). `start`: residual_scalar(z) when
    the caller has it already. `defer_last_update`: the Broyden update of the step that converged
    is returned in `pending` (step, residual change) instead of applied to `jinv`."""
    n = eq.chain.n_dof
    r, fk, Ft, Mt = eq.residual_scalar(z) if start is None else start
    ra = np.array(r)
    res = max(map(abs, r), default=0.0)
    f = float(ra.dot(ra))
    fresh, jacobians = jinv is None, 0
    if jinv is None and res > opt.tol and math.isfinite(res):
        jinv, jacobians = eq.inverse_jacobian(z), 1
    za = np.array(z, dtype=float)
    pending = None
    it, limit = 0, opt.max_iter if max_steps is None else max_steps
    while jinv is not None and res > opt.tol and it < limit and math.isfinite(res):
        dz = jinv.dot(ra)
        big = float(np.abs(dz[:n]).max()) if n else 0.0
        if not big <= opt.max_step:        # also NaN: a NaN step fails the descent test below
            dz *= opt.max_step / big
        t = 1.0
        it += 1
        for _ in range(opt.line_search + 1 if fresh else 1):
            z_new = za - t * dz
            r_new, fk_new, Ft_new, Mt_new = eq.residual_scalar(z_new.tolist())
            ra_new = np.array(r_new)
            f_new = float(ra_new.dot(ra_new))
            if f_new < f:                  # False for NaN
                break
            t *= 0.5
        else:
            if fresh:                      # no descent along a fresh Newton direction
                break
            jinv, fresh, jacobians = eq.inverse_jacobian(za), True, jacobians + 1
            continue
        res_new = max(map(abs, r_new))
        if t == 1.0 and res_new <= min_rate * res:
            if defer_last_update and res_new <= opt.tol:
                pending = (dz, ra_new - ra)    # the last step's update: the caller applies it later
            else:
                jinv = broyden_inverse_update(jinv, dz, ra_new - ra)
            fresh = False
        elif res_new > opt.tol:
            jinv, fresh, jacobians = eq.inverse_jacobian(z_new), True, jacobians + 1
        za, ra, fk, Ft, Mt, res, f = z_new, ra_new, fk_new, Ft_new, Mt_new, res_new, f_new
    return _OneCase(za.tolist(), ra.tolist(), fk, Ft, Mt, res, it, jinv, jacobians, pending)


def broyden_inverse_update(jinv: np.ndarray, dz: np.ndarray, dr: np.ndarray) -> np.ndarray:
    """'Good' Broyden update of an inverse Jacobian (Sherman–Morrison) after the step z → z − dz
    changed the residual by dr; `jinv` itself when the update is undefined."""
    jy = jinv.dot(dr)
    den = float(dz.dot(jy))
    if den != 0.0 and math.isfinite(den):
        return jinv - ((dz + jy) / den)[:, None] * dz.dot(jinv)
    return jinv


def _continuation(chain: Chain, loads: Loads, z_fail: np.ndarray, opt: SolverOptions, rows):
    """Ramp the loads from zero (and fixtures from the straight shape) to full, warm-starting
    each step from the last."""
    straight = chain.forward_kinematics(np.zeros((1, chain.n_dof))).load_points[0]
    z = np.zeros_like(z_fail)
    total = 0
    res = np.full(len(z), np.inf)
    for alpha in np.linspace(0, 1, opt.continuation_steps + 1)[1:]:
        sub = Equilibrium(chain, loads.scaled(alpha, straight))
        z, res, it = _newton(sub, z, opt, rows)
        total += it
    return z, res, total


class WarmSolver:
    """Sequential solves of one chain under slowly varying loads (live estimation).

    Each solve starts from the previous solution (linearly extrapolated along the sequence) and
    takes quasi-Newton steps (:func:`_quasi_newton`) with the inverse Jacobian kept from the
    previous solve: residuals only, while the steps contract by `min_rate`; a fresh Jacobian
    where they stop doing so. After `max_chord` + 1 steps without convergence (a jump in the
    loads) it goes on from there with the full step budget, never from the straight configuration:
    with a magnetic load there can be several equilibria, and the estimate must stay on the branch
    the manipulator follows (a restart from straight after a jump chose another one in the demo).
    Failing that, it falls back to :func:`solve`: a fresh Jacobian at the previous solution, then
    damped Newton and load continuation."""

    def __init__(self, chain: Chain, options: SolverOptions | None = None, max_chord: int = 4,
                 min_rate: float = 0.25, extrapolate: bool = True):
        self.chain, self.opt = chain, options or SolverOptions()
        self.max_chord, self.min_rate = max_chord, min_rate
        self.x = None
        self._x_prev = None
        self.extrapolate = extrapolate
        self._Jinv = None
        self._pending = None       # the last solve's deferred Broyden update (step, residual change)
        self._col_scale = None     # of the last solve's unknowns
        self._next = None          # (z_start list, its FK lists): the next solve's start, prepared
        self.chord_solves = 0      # solves finished by quasi-Newton steps from the kept Jacobian
        self.refreshes = 0         # fresh Jacobians taken on that path
        self.full_solves = 0       # fallbacks to the robust solver
        self.jumps = 0             # solves the kept Jacobian's first steps did not finish

    def reset(self) -> None:
        self.x, self._x_prev, self._Jinv, self._pending, self._next = None, None, None, None, None

    def _accept(self, x: np.ndarray, col_scale: np.ndarray) -> None:
        self._x_prev = self.x if self.x is not None and self.x.shape == x.shape else None
        self.x, self._col_scale, self._next = x, col_scale, None

    def prepare(self) -> None:
        """The work of the next solve that does not depend on its loads, done now (a live node calls
        this after publishing an estimate, so the next field waits for less): the last step's
        Broyden update, the start (the previous solution, linearly extrapolated along the
        sequence) and its forward kinematics. :meth:`solve` does it first when it was not done;
        the results are the same either way."""
        if self._pending is not None:
            self._Jinv = broyden_inverse_update(self._Jinv, *self._pending)
            self._pending = None
        if self._next is None and self.x is not None and self._Jinv is not None:
            x_start = self.x[0]
            if self.extrapolate and self._x_prev is not None:
                x_start = 2.0 * x_start - self._x_prev[0]     # linear predictor along the sequence
            z_start = (x_start / self._col_scale).tolist()
            self._next = (z_start, self.chain.forward_kinematics_floats(z_start[:self.chain.n_dof]))

    def solve(self, loads: Loads) -> Solution:
        t0 = time.perf_counter()
        eq = Equilibrium(self.chain, loads)
        self.prepare()
        warm = self.x if self.x is not None and self.x.shape[1] == eq.n_unknowns else None
        if warm is not None and self._Jinv is not None and self._Jinv.shape[0] == eq.n_unknowns and eq.single_case:
            z_start, fk = self._next
            one = _quasi_newton(eq, z_start, self.opt, jinv=self._Jinv, min_rate=self.min_rate,
                                max_steps=self.max_chord + 1, start=eq.residual_scalar(z_start, fk),
                                defer_last_update=True)
            self.refreshes += one.jacobians
            if not one.res <= self.opt.tol:    # a jump: go on from there with the full budget
                one = _quasi_newton(eq, one.z, self.opt, jinv=one.jinv, defer_last_update=True)
                self.jumps += 1
            if one.res <= self.opt.tol:
                self.chord_solves += 1
                sol = one.solution(eq, self.opt.tol, 0.0, 'chord')
                self._accept(sol.x, eq.col_scale)
                self._Jinv, self._pending = one.jinv, one.pending
                sol.solve_time = time.perf_counter() - t0
                return sol
        sol, jinv = _solve(self.chain, loads, warm, 1, self.opt)
        self.full_solves += 1
        self._next = None
        if sol.converged[0]:
            self._accept(sol.x, eq.col_scale)
            self._Jinv = jinv if jinv is not None else eq.inverse_jacobian(sol.x[0] / eq.col_scale)
        sol.solve_time = time.perf_counter() - t0
        return sol
