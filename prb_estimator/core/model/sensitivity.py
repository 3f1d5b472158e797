"""
The one sensitivity of a solved PRB equilibrium (implicit function theorem).

At a solution x = (Θ, λ) of G(x, p) = 0 (Eqs. 14–15 and the fixture rows Hᵀ(P_k − c_k) of
Sec. 4.3), any quantity p the equilibrium depends on moves it by

    dx/dp = −(∂G/∂x)⁻¹ ∂G/∂p                                   (implicit function theorem)

with ∂G/∂x the analytic Jacobian of :class:`Equilibrium` (unscaled here). This module writes that
once; every caller (parameter fitting, tip control, shape-based force estimation, fused MAP
estimation) builds one :class:`EquilibriumSensitivity` at its solution and asks for the ∂G/∂p it
needs:

- ``d_parameters()``: p = q = (γ_1..γ_n, k_η2..k_ηn, k_θ2..k_θn) of one segment (shared by every
  segment). ∂G_j/∂k: K_j = k_j EI/L_k (Eqs. 17–18), so joint row j changes by (EI/L_k) Θ_j.
  ∂G/∂γ: through the link lengths l_I = γ_i L_k (Eq. 16): lengthening link I moves every point
  beyond it along the link's axis x_I, so ∂τ_j/∂l_I = a_j · (x_I × Σ_{k ≥ seg(I)} F_k) for links
  distal to joint j, and a fixture row moves by Hᵀ x_I for links proximal to its load point.
- ``d_actuation()``: p = (B (3), G (9, row-major: index 3 i + j for ∂B_i/∂x_j), F (3) a force
  fixed in space at the tip). (A finite magnet: G also moves the field at its centre and its
  force acts h beyond the tip, the terms in the code.) μ is fixed by Θ, so only the joint rows
  depend on p (Eqs. 25–28): ∂τ_j/∂B = (a_j × μ)ᵀ, ∂τ_j/∂G_ik = μ_i (a_j × (p_tip − r_j))_k,
  ∂τ_j/∂F = (a_j × (p_tip − r_j))ᵀ.
- ``d_magnet()``: p = (|μ|, t_y, t_z, m), the magnet's parameters (`prb calibrate`'s): through
  μ = |μ| R_tip d(t) and the weight, the joint rows move by
  −(a_j · ∂M + (a_j × (p_tip − r_j)) · ∂F).
- ``d_point_forces(points, directions)``: p = λ, the components of forces H λ fixed in space at
  load points: ∂τ_j/∂λ = D_jk (a_j × (P_k − r_j))ᵀ H (joint j feels the loads distal to it).

``sensitivity(dG_dp)`` turns any of them into dx/dp; ``point_jacobian()`` / ``tip_lever()`` give
∂(joint points)/∂Θ and ∂tip/∂Θ (a_i × (P − r_i), the space Jacobian's linear part at P), so
d(points)/dp = point_jacobian @ dx/dp[:n_dof]. The convenience methods ``wrt_parameters``,
``wrt_actuation`` and ``wrt_point_forces`` do both steps.

Everything is batched over load cases (leading dimension B) and in SI units.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from prb_estimator.core.model.chain import Chain
from prb_estimator.core.model.equilibrium import Equilibrium
from prb_estimator.core.model.loads import Loads
from prb_estimator.core.screw import cross


class SingularEquilibrium(ValueError):
    """
    ∂G/∂x is singular at the point (a bifurcation).

    The solution is not a smooth function of p.
    """


@dataclass
class ParameterSensitivity:
    """Return d(solution)/dq of :meth:`EquilibriumSensitivity.wrt_parameters`."""

    dx_dq: np.ndarray                   # (B, n_unknowns, nq): unscaled (Θ, λ)
    dtip_dq: np.ndarray                 # (B, 3, nq)
    dpts_dq: np.ndarray | None = None   # (B, n_pts, 3, nq) of every joint point, if asked


class EquilibriumSensitivity:
    """
    Linearisation of the equilibrium G(x, p) = 0 of `chain` under `loads` at its solution x.

    x is (n_unknowns,) or (B, n_unknowns), unscaled Θ and λ. x must be converged: the derivative at
    an arbitrary point means nothing.
    """

    def __init__(self, chain: Chain, loads: Loads, x):
        self.chain, self.loads = chain, loads
        self.eq = eq = Equilibrium(chain, loads)
        x = np.atleast_2d(np.asarray(x, dtype=float))
        if x.ndim != 2 or x.shape[1] != eq.n_unknowns:
            raise ValueError(f'x has {x.shape[-1]} unknowns, the problem {eq.n_unknowns}')
        self.x = x
        self.n_dof = chain.n_dof
        _, self._J_scaled, self.kin, self.F, self.M = eq.evaluate(x / eq.col_scale)

    @property
    def batch(self) -> int:
        return self.x.shape[0]

    @property
    def dG_dx(self) -> np.ndarray:
        """∂G/∂x of the unscaled residual (B, N, N)."""
        return self._J_scaled / self.eq.row_scale[None, :, None] / self.eq.col_scale[None, None, :]

    # -- the implicit function theorem ----------------------------------------------------------
    def sensitivity(self, dG_dp: np.ndarray, singular: str = 'raise') -> np.ndarray:
        """
        Return dx/dp = −(∂G/∂x)⁻¹ ∂G/∂p (B, N, P) for ∂G/∂p (B, N, P) or (N, P).

        ∂G/∂p is that of the unscaled residual.

        On a singular ∂G/∂x: 'raise' → :class:`SingularEquilibrium`, 'lstsq' → the least-squares
        (pseudo-inverse) solution.
        """
        eq = self.eq
        dG_dp = np.broadcast_to(np.asarray(dG_dp, dtype=float),
                                (self.batch,) + np.shape(dG_dp)[-2:])
        # scaled system: ∂r/∂z = J, r = S_r G, x = S_c z
        rhs = dG_dp * eq.row_scale[None, :, None]
        try:   # the scaled J is O(1): a condition number beyond 1e12 is a bifurcation, not data
            dz = -np.linalg.solve(self._J_scaled, rhs)
            ok = bool(np.all(np.isfinite(dz))) and bool(
                np.all(np.linalg.cond(self._J_scaled) < 1e12)
            )
        except np.linalg.LinAlgError:
            ok = False
        if not ok:
            if singular == 'raise':
                raise SingularEquilibrium(
                    'the equilibrium Jacobian is singular here (bifurcation)'
                )
            dz = -(np.linalg.pinv(self._J_scaled) @ rhs)
        return dz * eq.col_scale[None, :, None]

    # -- point Jacobians ∂P/∂Θ -------------------------------------------------------------------
    def tip_lever(self) -> np.ndarray:
        """
        `C_j` = a_j × (p_tip − r_j) (B, n_dof, 3).

        ∂tip/∂Θ_j and the tip force's lever about joint j.
        """
        return cross(self.kin.axes, self.kin.tip[:, None, :] - self.kin.origins)

    def point_jacobian(self) -> np.ndarray:
        """
        ∂(joint points)/∂Θ (B, n_pts, 3, n_dof).

        a_i × (r_p − r_i) for dofs proximal to point p.
        """
        kin, ch = self.kin, self.chain
        npt = kin.joints.shape[1]
        # (npt, n)
        moves = (np.arange(npt)[:, None] > ch.point_of_joint.repeat(2)[None, :]).astype(float)
        # (B, npt, n, 3)
        Jp = cross(kin.axes[:, None], kin.joints[:, :, None] - kin.origins[:, None])
        return np.swapaxes(Jp * moves[None, :, :, None], 2, 3)

    # -- ∂G/∂p ----------------------------------------------------------------------------------
    def _link_length_map(self) -> np.ndarray:
        """Return dl/dq (NL, nq): l_I = γ_(I mod nl) L_seg(I) (Eq. 16)."""
        ch = self.chain
        nl, m = ch.params.n_links, ch.n_seg
        NL, nq = nl * m, 3 * nl - 2
        dl_dq = np.zeros((NL, nq))
        dl_dq[np.arange(NL), np.arange(NL) % nl] = np.repeat(ch.segment_lengths, nl)
        return dl_dq

    def d_parameters(self) -> np.ndarray:
        """∂G/∂q (B, N, nq) for q = (γ, k_η, k_θ) of one segment (module docstring)."""
        ch, kin, eq = self.chain, self.kin, self.eq
        B, n, nl, m = self.batch, ch.n_dof, ch.params.n_links, ch.n_seg
        NL = nl * m
        links = kin.link_frames[..., :, 0]                          # (B, NL, 3): x_I of every link
        seg_of_link = np.repeat(np.arange(m), nl)
        Fdist = np.cumsum(self.F[:, ::-1], axis=1)[:, ::-1]         # Σ_{k ≥ s} F_k (B, m, 3)
        c = cross(links, Fdist[:, seg_of_link])                     # x_I × F_distal(I)
        dG_dl = np.zeros((B, eq.n_unknowns, NL))
        # (n, NL)
        distal = (np.arange(NL)[None, :] >= ch.point_of_joint.repeat(2)[:, None]).astype(float)
        dG_dl[:, :n] = -(kin.axes @ np.swapaxes(c, 1, 2)) * distal
        for k, f in enumerate(self.loads.fixtures):
            prox = (np.arange(NL) < ch.load_point_index[f.point]).astype(float)
            dG_dl[:, n + 2 * k:n + 2 * k + 2] = (
                np.einsum('kh,bik->bhi', np.asarray(f.held), links) * prox
            )
        dG_dq = dG_dl @ self._link_length_map()
        # ∂G_j/∂k: dof j = 2 (seg (nl − 1) + i) + {0: η, 1: θ}
        EI_L = ch.EI / ch.segment_lengths[np.repeat(np.arange(m), 2 * (nl - 1))]   # (n,)
        joint = np.tile(np.repeat(np.arange(nl - 1), 2), m)
        kind = np.tile([0, 1], m * (nl - 1))
        dG_dq[:, np.arange(n), nl + kind * (nl - 1) + joint] += self.x[:, :n] * EI_L
        return dG_dq

    def dipole(self) -> np.ndarray:
        """Return μ at the solution (B, 3), A·m² (turning with the tip frame, Eqs. 25–28)."""
        if self.loads.magnet is None:
            raise ValueError(
                'the loads have no magnetic tip: the tip does not depend on the field'
            )
        return self.loads.magnet.wrench(self.kin.tip_frame)[0]

    def d_actuation(self) -> np.ndarray:
        """
        ∂G/∂p (B, N, 15) for p = (B, G row-major, F at the tip) (module docstring).

        Fixture rows 0.
        """
        n = self.n_dof
        mu, C = self.dipole(), self.tip_lever()
        aμ = cross(self.kin.axes, mu[:, None, :])
        dG = np.zeros((self.batch, self.eq.n_unknowns, 15))
        # −(a_j × μ)ᵀ
        dG[:, :n, 0:3] = -aμ
        mag = self.loads.magnet
        h, dh = float(mag.offset), float(mag.offset) - float(mag.field_offset)
        Cg = C
        if h:           # a finite magnet: its force acts h beyond the tip, lever C_j + h a_j × x
            Cg = C + h * cross(self.kin.axes, self.kin.tip_frame[:, None, :, 0])
        # μ_i C_jk
        dGG = mu[:, None, :, None] * Cg[:, :, None, :]
        if dh:          # and the field at its centre B + (h − e) G x: (a_j × μ)_i (h − e) x_k
            dGG = dGG + dh * aμ[:, :, :, None] * self.kin.tip_frame[:, None, None, :, 0]
        dG[:, :n, 3:12] = -dGG.reshape(self.batch, n, 9)
        dG[:, :n, 12:15] = -C
        return dG

    MAGNET_NAMES = ('dipole_moment', 'dipole_tilt_y', 'dipole_tilt_z', 'magnet_mass')

    def d_magnet(self) -> np.ndarray:
        """
        Return ∂G/∂p (B, N, 4) for the magnet's own parameters p = (|μ|, t_y, t_z, m).

        These are what `prb calibrate` estimates; μ = |μ| R_tip d, d = R_y(t_y) R_z(t_z) e1. With
        ∂μ, the tip load moves by ∂F = Gᵀ ∂μ (+ g ∂m), ∂M = ∂μ × B_c + h x × ∂F (B_c the field at
        the magnet's centre h beyond the tip), and the joint rows by −(a_j · ∂M + C_j · ∂F);
        fixture rows 0.
        """
        mag = self.loads.magnet
        if mag is None:
            raise ValueError('the loads have no magnetic tip')
        kin, n, Bn = self.kin, self.n_dof, self.batch
        R = kin.tip_frame
        d = np.asarray(mag.direction, dtype=float)
        tz = float(np.arcsin(np.clip(d[1], -1.0, 1.0)))
        ty = float(np.arctan2(-d[2], d[0]))
        cy, sy, cz, sz = np.cos(ty), np.sin(ty), np.cos(tz), np.sin(tz)
        # ∂d/∂(|μ|·, t_y, t_z), rows
        dd = np.array([d, [-sy * cz, 0.0, -cy * cz], [-cy * sz, cz, sy * sz]])
        dmu = (
            np.einsum('bij,pj->bpi', R, dd)
            * np.array([1.0, mag.dipole_moment, mag.dipole_moment])[None, :, None]
        )
        G = np.broadcast_to(mag.gradient, (Bn, 3, 3))
        dF = np.concatenate(
            [dmu @ G, np.broadcast_to(np.asarray(mag.gravity, float), (Bn, 1, 3))], axis=1
        )  # (B, 4, 3)
        Bc = mag.centre_field(R)
        dM = np.concatenate([cross(dmu, Bc[:, None, :]), np.zeros((Bn, 1, 3))], axis=1)
        if mag.offset:
            dM = dM + float(mag.offset) * cross(R[:, None, :, 0], dF)
        dG = np.zeros((Bn, self.eq.n_unknowns, 4))
        dG[:, :n] = -(kin.axes @ np.swapaxes(dM, 1, 2) + self.tip_lever() @ np.swapaxes(dF, 1, 2))
        return dG

    def d_point_forces(self, points, directions=None) -> np.ndarray:
        """
        Return ∂G/∂λ (B, N, Σ d_k) for forces H_k λ_k fixed in space at load points `points`.

        `points` are indices; H_k = `directions[k]` (3, d_k) (default: the three axes).
        """
        kin, ch, n = self.kin, self.chain, self.n_dof
        cols = []
        for i, k in enumerate(points):
            H = np.eye(3) if directions is None else np.asarray(directions[i], dtype=float)
            lever = (
                cross(kin.axes, kin.load_points[:, None, k] - kin.origins)
                * ch.distal[None, :, k, None]
            )
            block = np.zeros((self.batch, self.eq.n_unknowns, H.shape[1]))
            block[:, :n] = -(lever @ H)
            cols.append(block)
        return (
            np.concatenate(cols, axis=2) if cols else np.zeros((self.batch, self.eq.n_unknowns, 0))
        )

    # -- dx/dp and the points' derivatives --------------------------------------------------------
    def wrt_parameters(
        self, points: bool = False, singular: str = 'lstsq'
    ) -> ParameterSensitivity:
        """
        Return dx/dq, d(tip)/dq and (optionally) d(joint points)/dq.

        The link lengths move the points directly as well (∂P/∂l_I = x_I for links proximal to P).
        """
        kin = self.kin
        dx = self.sensitivity(self.d_parameters(), singular)
        dl_dq = self._link_length_map()
        links = kin.link_frames[..., :, 0]
        n = self.n_dof
        dtip = np.swapaxes(self.tip_lever(), 1, 2) @ dx[:, :n] + np.swapaxes(links, 1, 2) @ dl_dq
        dpts = None
        if points:
            npt = kin.joints.shape[1]
            # (npt, NL)
            lprox = (np.arange(npt)[:, None] > np.arange(dl_dq.shape[0])[None, :]).astype(float)
            dpts = (np.einsum('bpki,biq->bpkq', self.point_jacobian(), dx[:, :n])
                    + np.einsum('pI,bIk,Iq->bpkq', lprox, links, dl_dq))
        return ParameterSensitivity(dx, dtip, dpts)

    def wrt_actuation(self, singular: str = 'raise') -> np.ndarray:
        """Return dx/dp (B, N, 15) for p = (B, G, F) of :meth:`d_actuation`."""
        return self.sensitivity(self.d_actuation(), singular)

    def wrt_point_forces(self, points, directions=None, singular: str = 'raise') -> np.ndarray:
        """Return dx/dλ (B, N, Σ d_k) for the forces of :meth:`d_point_forces`."""
        return self.sensitivity(self.d_point_forces(points, directions), singular)

    # -- second order -----------------------------------------------------------------------------
    def stable(self) -> np.ndarray:
        """
        (B,) bool: the equilibrium is a minimum of the potential.

        The loads (magnetic, gravity, fixture reactions) are conservative, so H = ∂G_Θ/∂Θ is the
        Hessian of the potential (of the Lagrangian with fixtures); stable when Zᵀ H Z > 0 with Z
        spanning the null space of the constraint rows ∂G_λ/∂Θ.
        """
        n = self.n_dof
        out = np.ones(self.batch, dtype=bool)
        for b, Ju in enumerate(self.dG_dx):
            H = Ju[:n, :n]
            if Ju.shape[0] > n:
                _, sv, Vt = np.linalg.svd(Ju[n:, :n])
                rank = int(np.sum(sv > 1e-12 * max(sv[0], 1e-300)))
                Z = Vt[rank:].T
                H = Z.T @ H @ Z
            out[b] = H.size == 0 or bool(np.linalg.eigvalsh(0.5 * (H + H.T)).min() > 0)
        return out
