"""
Equilibrium equations of a PRB chain under loads: residual and analytic Jacobian.

Unknowns x = (Θ, λ): the joint angles and, for every fixture, the two lateral reaction-force
components λ_k (F_k = H_k λ_k, H_k = the fixture's two held directions; Sec. 4.3).
Equations: K Θ − Jᵀ W(Θ, λ) = 0 (Eq. 14–15) and H_kᵀ (P_k(Θ) − c_k) = 0 for every fixture.
Rows are scaled (joint rows by 1/K_j, constraint rows by 1/L) so one tolerance fits all.
The loads are described in :mod:`prb_estimator.core.model.loads`, the solvers in
:mod:`prb_estimator.core.model.solvers`.
"""
from __future__ import annotations

import weakref

import numpy as np

from prb_estimator.core.model.chain import Chain
from prb_estimator.core.model.loads import Fixture, Loads, array_ndim
from prb_estimator.core.screw import cross


def _read_only(a) -> bool:
    return isinstance(a, np.ndarray) and not a.flags.writeable


class ChainCache:
    """
    What the equilibrium of one chain keeps from solve to solve.

    The row and column scales per number of fixtures (they depend on nothing else), the
    inverse Jacobian of the unloaded chain per fixture layout, and plain-float copies of load
    objects, each kept while the same object (identity) comes again.
    """

    def __init__(self):
        self.scales = {}            # n_fixtures -> (row, col, K, K list, col list)
        self.unloaded_jinv = {}     # fixture layout -> inverse Jacobian or None
        self._floats = {}           # name -> (object, its floats)

    def floats(self, name: str, obj, to_floats):
        """Return the floats `to_floats` makes of `obj`, kept while the same object comes again."""
        kept = self._floats.get(name)
        if kept is None or kept[0] is not obj:
            kept = self._floats[name] = (obj, to_floats(obj))
        return kept[1]


_CACHES: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def chain_cache(chain: Chain) -> ChainCache:
    """Return the :class:`ChainCache` of `chain` (made on first use, dropped with the chain)."""
    cache = _CACHES.get(chain)
    if cache is None:
        cache = _CACHES[chain] = ChainCache()
    return cache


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
        self.cache = chain_cache(chain)
        scales = self.cache.scales
        if self.nf not in scales:
            row = np.concatenate(
                [1.0 / chain.stiffness, np.full(2 * self.nf, 1.0 / chain.total_length)]
            )
            col = np.concatenate([np.ones(n), np.full(2 * self.nf, self.force_scale)])
            scales[self.nf] = (
                row,
                col,
                np.diag(chain.stiffness),
                chain.stiffness.tolist(),
                col.tolist(),
            )
        (self.row_scale, self.col_scale, self._K, self._K_list,
         self.col_scale_floats) = scales[self.nf]
        self._single_case = None
        self._scalar_ready = False
        self._kernel_loads = None

    @property
    def single_case(self) -> bool:
        """Whether the loads hold one unbatched case (what :meth:`residual_scalar` takes)."""
        one = self._single_case
        if one is None:
            ld = self.loads
            one = self._single_case = ld.batch_size() == 1 and not any(
                array_ndim(a) > 2 for a in (ld.forces, ld.moments) if a is not None)
        return one

    def inverse_jacobian(self, z) -> np.ndarray | None:
        """
        Inverse of the analytic Jacobian at one case's scaled unknowns z.

        None when singular or not finite.
        """
        J = self.evaluate(np.asarray(z, dtype=float)[None])[1][0]
        if not np.all(np.isfinite(J)):
            return None
        try:
            return np.linalg.inv(J)
        except np.linalg.LinAlgError:
            return None

    def unloaded_inverse_jacobian(self) -> np.ndarray | None:
        """
        Inverse Jacobian of the straight, unloaded chain with these fixtures.

        The linear (small-deflection) stiffness, independent of the loads and the fixture
        positions, so it is kept in the chain's cache. A cold solve starts its quasi-Newton steps
        from it (the first step is the linear solution; Broyden's update adds the geometric and
        magnetic stiffness).
        """
        key = tuple(
            (f.point, np.asarray(f.held, dtype=float).tobytes()) for f in self.loads.fixtures
        )
        cache = self.cache.unloaded_jinv
        if key not in cache:
            if len(cache) >= 16:
                cache.clear()
            fixtures = [Fixture(f.point, np.zeros(3), f.held) for f in self.loads.fixtures]
            cache[key] = Equilibrium(self.chain, Loads(fixtures=fixtures)).inverse_jacobian(
                np.zeros(self.n_unknowns)
            )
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
            return (
                np.broadcast_to(a.reshape(-1, 3), (m, 3)) if a.size != 3 * m else a.reshape(m, 3)
            ).tolist()
        # a read-only load array (an estimator's shared zero loads) cannot change: its floats
        # are kept
        self._F0, self._M0 = (self.cache.floats(name, a, rows3) if _read_only(a) else rows3(a)
                              for name, a in (('force', ld.forces), ('moment', ld.moments)))
        # the fixtures as floats, kept in the chain's cache while the same list comes again
        # (a live estimator passes one list per constraints message; Fixture positions are not
        # changed in place)
        self.fixture_floats = self.cache.floats('fixtures', ld.fixtures, lambda fixtures: [
            (f.point, np.asarray(f.position, dtype=float).ravel().tolist(),
             *np.asarray(f.held, dtype=float).T.tolist()) for f in fixtures])
        self._mag = None
        if ld.magnet is not None:
            mg = ld.magnet
            self._mag = (
                np.asarray(mg.field, dtype=float).ravel().tolist(),
                np.asarray(mg.gradient, dtype=float).reshape(3, 3).tolist(),
                float(mg.dipole_moment),
                (float(mg.mass) * np.asarray(mg.gravity, dtype=float).ravel()).tolist(),
                [float(v) for v in mg.direction],
                float(mg.offset),
                float(mg.offset) - float(mg.field_offset),
            )
        # one weight array per estimator
        self._W = (
            None
            if ld.point_forces is None
            else self.cache.floats(
                'point_forces',
                ld.point_forces,
                lambda W: np.asarray(W, dtype=float).reshape(-1, 3).tolist(),
            )
        )
        self._inv_L = 1.0 / self.chain.total_length
        self._scalar_ready = True

    def kernel_loads(self) -> tuple:
        """
        Return the loads of one unbatched case as the compiled kernels take them.

        (F0, M0, fixture points, positions, held directions, magnet vector, point forces): see
        prb_estimator.core.kernels.equilibrium. Arrays of read-only loads, the fixtures list and
        the weight are kept in the chain's cache while the same objects come again.
        """
        if self._kernel_loads is not None:
            return self._kernel_loads
        from prb_estimator.core.kernels import equilibrium as kernels
        ld, m = self.loads, self.chain.n_seg
        if not self.single_case:
            raise ValueError('the compiled kernels take one unbatched load case')

        def rows3(a):
            if a is None:
                return np.zeros((m, 3))
            a = np.asarray(a, dtype=float)
            # a writable copy: numba types a read-only array apart (another compilation)
            return np.array(
                np.broadcast_to(a.reshape(-1, 3), (m, 3)) if a.size != 3 * m else a.reshape(m, 3),
                dtype=np.float64, order='C')
        F0, M0 = (self.cache.floats('k' + name, a, rows3) if _read_only(a) else rows3(a)
                  for name, a in (('force', ld.forces), ('moment', ld.moments)))
        fixtures = self.cache.floats('kfixtures', ld.fixtures, kernels.fixture_arrays)
        npt = self.chain.link_len.size + 1
        W = (self.cache.floats('kpoint_forces', ld.point_forces, lambda w: np.array(
            np.broadcast_to(np.asarray(w, dtype=float).reshape(-1, 3), (npt, 3)), order='C'))
            if ld.point_forces is not None else self.cache.floats('kno_weight', None,
                                                                  lambda _: np.zeros((npt, 3))))
        self._kernel_loads = (F0, M0, *fixtures, kernels.magnet_vector(ld.magnet), W)
        return self._kernel_loads

    def residual_scalar(self, z, fk=None):
        """
        Return the scaled residual of :meth:`evaluate` for one unbatched case in plain floats.

        A list, with the FK lists and the tip load; `evaluate` is the reference it is tested
        against. `fk`: chain.forward_kinematics_floats of z's angles when the caller has it (it
        depends on the configuration only, not on the loads).
        """
        if not self._scalar_ready:
            self._prepare_scalar()
        ch, n = self.chain, self.chain.n_dof
        x = [zi * ci for zi, ci in zip(z, self.col_scale_floats)]
        pts, axes, origins, frames = ch.forward_kinematics_floats(x[:n]) if fk is None else fk
        m = ch.n_seg
        F = [f[:] for f in self._F0]
        M = [mo[:] for mo in self._M0]
        for k, (pt, _, h1, h2) in enumerate(self.fixture_floats):
            l1, l2 = x[n + 2 * k], x[n + 2 * k + 1]
            f = F[pt]
            f[0] += l1 * h1[0] + l2 * h2[0]
            f[1] += l1 * h1[1] + l2 * h2[1]
            f[2] += l1 * h1[2] + l2 * h2[2]
        # Eqs. 25–28 with μ = |μ| R_tip d (d = e1 unless tilted)
        if self._mag is not None:
            B, G, mu_abs, mg, (d0, d1, d2), h, dh = self._mag
            tx, ty, tz = frames[-1]
            mu = tuple(mu_abs * (d0 * tx[k] + d1 * ty[k] + d2 * tz[k]) for k in range(3))
            if dh:                             # the field at the magnet's centre: B + (h − e) G x
                B = [
                    B[i] + dh * (G[i][0] * tx[0] + G[i][1] * tx[1] + G[i][2] * tx[2])
                    for i in range(3)
                ]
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
                mx, my, mz = (
                    mx + d + Py * c - Pz * b,
                    my + e + Pz * a - Px * c,
                    mz + g + Px * b - Py * a,
                )
                Fs[k], Ms[k] = (fx, fy, fz), (mx, my, mz)
            sums = [(Fs[k], Ms[k]) for k in ch.seg_of_dof]
        else:
            # with forces at every joint point: sums over the points beyond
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
                mx, my, mz = (
                    mx + d + Py * c - Pz * b,
                    my + e + Pz * a - Px * c,
                    mz + g + Px * b - Py * a,
                )
                cum[p] = ((fx, fy, fz), (mx, my, mz))
            sums = [cum[int(p) + 1] for p in np.repeat(ch.point_of_joint, 2)]
        r = [0.0] * len(x)
        for j, ((fx, fy, fz), (mx, my, mz)) in enumerate(sums):   # τ_j = a_j · (Mo − r_j × Fo)
            (qx, qy, qz), (ax, ay, az) = origins[j], axes[j]
            tau = (
                ax * (mx - qy * fz + qz * fy)
                + ay * (my - qz * fx + qx * fz)
                + az * (mz - qx * fy + qy * fx)
            )
            r[j] = (self._K_list[j] * x[j] - tau) / self._K_list[j]
        for k, (pt, c, h1, h2) in enumerate(self.fixture_floats):
            P = pts[lp[pt]]
            d0, d1, d2 = P[0] - c[0], P[1] - c[1], P[2] - c[2]
            r[n + 2 * k] = (d0 * h1[0] + d1 * h1[1] + d2 * h1[2]) * self._inv_L
            r[n + 2 * k + 1] = (d0 * h2[0] + d1 * h2[1] + d2 * h2[2]) * self._inv_L
        return r, (pts, axes, origins, frames), F[-1], M[-1]

    def evaluate(self, z: np.ndarray, jacobian: bool = True, rows=None):
        """
        Scaled residual (B, N) and Jacobian (B, N, N) at scaled unknowns z = x / col_scale.

        `rows` selects the cases of batched loads that z holds (None: all).
        """
        ch, n = self.chain, self.chain.n_dof
        x = z * self.col_scale
        theta, lam = x[:, :n], x[:, n:]
        B = x.shape[0]
        kin = ch.forward_kinematics_one(theta[0]) if B == 1 else ch.forward_kinematics(theta)
        loads = self.loads if rows is None else self.loads.take(rows)
        m = ch.n_seg
        F = (
            np.zeros((B, m, 3))
            if loads.forces is None
            else np.broadcast_to(loads.forces, (B, m, 3)).copy()
        )
        M = (
            np.zeros((B, m, 3))
            if loads.moments is None
            else np.broadcast_to(loads.moments, (B, m, 3)).copy()
        )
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
            r[:, n + 2 * k:n + 2 * k + 2] = (
                kin.load_points[:, f.point] - f.position
            ) @ np.asarray(f.held)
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
            # a finite magnet: ∂x/∂Θ_i = a_i × x; B_c = B + (h − e) G x; M += h x × F
            if h or dh:
                xt = kin.tip_frame[..., :, 0]
                dx = cross(A, xt[:, None, :])
                if dh:
                    dM = dM + dh * cross(mu[:, None, :], dx @ np.swapaxes(Gm, 1, 2))
                if h:
                    # Fm with the weight
                    dM = dM + h * (cross(dx, Fm[:, None, :]) + cross(xt[:, None, :], dF))
            C = cross(A, kin.tip[:, None, :] - Q)
            # a_j·∂M_i + (a_j × (p − r_j))·∂F_i
            Jtt -= A @ np.swapaxes(dM, 1, 2) + C @ np.swapaxes(dF, 1, 2)
        J[:, :n, :n] = Jtt
        for k, f in enumerate(fix):
            H = np.asarray(f.held)
            Dk = ch.distal[:, f.point]
            # (a_j × (P_k − r_j))·h
            lever = (cross(A, kin.load_points[:, None, f.point] - Q) @ H) * Dk[None, :, None]
            # ∂τ_j/∂λ_k (reaction at P_k)
            J[:, :n, n + 2 * k:n + 2 * k + 2] = -lever
            # ∂(Hᵀ P_k)/∂Θ_i = Hᵀ (a_i × (P_k − r_i))
            J[:, n + 2 * k:n + 2 * k + 2, :n] = np.swapaxes(lever, 1, 2)
        J *= self.row_scale[None, :, None]
        J *= self.col_scale[None, None, :]
        return r, J, kin, F, M
