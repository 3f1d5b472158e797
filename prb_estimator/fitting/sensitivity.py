"""Derivatives of a solved PRB equilibrium with respect to its dimensionless parameters.

At a solution x = (Θ, λ) of G(x, q) = 0 (Eqs. 14–15 and the fixture rows), the implicit function
theorem gives dx/dq = −(∂G/∂x)⁻¹ ∂G/∂q. Here q = (γ_1..γ_n, k_η2..k_ηn, k_θ2..k_θn) of one segment
(every segment of the chain shares them), and:

- ∂G_j/∂k: K_j = k_j EI/L_k (Eqs. 17–18), so the joint row j changes by (EI/L_k) Θ_j;
- ∂G/∂γ: through the link lengths l_I = γ_i L_k (Eq. 16). Lengthening link I moves every point
  beyond it by x_I (the link's axis), which changes the lever arm of the loads distal to it:
  ∂τ_j/∂l_I = a_j · (x_I × Σ_{k ≥ seg(I)} F_k) for links I distal to joint j; a fixture row moves
  by Hᵀ x_I for links proximal to its load point. The joint axes do not depend on lengths.

`Equilibrium.evaluate` gives the Jacobian of the row- and column-scaled system; at a solution the
row scale's own derivative multiplies a zero residual, so dz/dq = −J⁻¹ (row_scale ∘ ∂G/∂q).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from prb_estimator.model.chain import Chain, cross
from prb_estimator.model.equilibrium import Equilibrium, Loads, Solution


@dataclass
class Sensitivity:
    dx_dq: np.ndarray     # (B, n_unknowns, nq): unscaled (Θ, λ)
    dtip_dq: np.ndarray   # (B, 3, nq)
    dpts_dq: np.ndarray | None = None   # (B, n_pts, 3, nq) of every joint point, if asked


def parameter_sensitivity(chain: Chain, loads: Loads, sol: Solution, points: bool = False) -> Sensitivity:
    """dx/dq and d(tip)/dq (optionally of every joint point) at the solution `sol`."""
    eq = Equilibrium(chain, loads)
    z = sol.x / eq.col_scale
    _, J, kin, F, M = eq.evaluate(z)
    B = z.shape[0]
    n, nl, m = chain.n_dof, chain.params.n_links, chain.n_seg
    NL = nl * m
    nq = 3 * nl - 2
    theta = sol.x[:, :n]
    links = kin.link_frames[..., :, 0]                          # (B, NL, 3): x_I of every link
    seg_of_link = np.repeat(np.arange(m), nl)
    # ∂G/∂l (B, n_unknowns, NL)
    Fdist = np.cumsum(F[:, ::-1], axis=1)[:, ::-1]              # Σ_{k ≥ s} F_k (B, m, 3)
    c = cross(links, Fdist[:, seg_of_link])                     # x_I × F_distal(I)
    dG_dl = np.zeros((B, eq.n_unknowns, NL))
    distal = (np.arange(NL)[None, :] >= chain.point_of_joint.repeat(2)[:, None]).astype(float)  # (n, NL)
    dG_dl[:, :n] = -(kin.axes @ np.swapaxes(c, 1, 2)) * distal
    for k, f in enumerate(loads.fixtures):
        prox = (np.arange(NL) < chain.load_point_index[f.point]).astype(float)
        dG_dl[:, n + 2 * k:n + 2 * k + 2] = np.einsum('kh,bik->bhi', np.asarray(f.held), links) * prox
    # chain rule to q: l_I = γ_(I mod nl) L_seg(I)
    dl_dq = np.zeros((NL, nq))
    dl_dq[np.arange(NL), np.arange(NL) % nl] = np.repeat(chain.segment_lengths, nl)
    dG_dq = dG_dl @ dl_dq
    # ∂G_j/∂k: dof j = 2 (seg (nl − 1) + i) + {0: η, 1: θ}
    EI_L = chain.EI / chain.segment_lengths[np.repeat(np.arange(m), 2 * (nl - 1))]   # (n,)
    joint = np.tile(np.repeat(np.arange(nl - 1), 2), m)
    kind = np.tile([0, 1], m * (nl - 1))
    col = nl + kind * (nl - 1) + joint
    dG_dq[:, np.arange(n), col] += theta * EI_L
    rhs = dG_dq * eq.row_scale[None, :, None]
    try:
        dz = -np.linalg.solve(J, rhs)
    except np.linalg.LinAlgError:       # a singular case (e.g. not converged): least-squares sense
        dz = -(np.linalg.pinv(J) @ rhs)
    dx = dz * eq.col_scale[None, :, None]
    # tip: dP/dΘ_i = a_i × (P − r_i) (the point's space Jacobian), ∂P/∂l_I = x_I
    tip = kin.tip
    Jp = cross(kin.axes, tip[:, None, :] - kin.origins)         # (B, n, 3)
    dtip = np.swapaxes(Jp, 1, 2) @ dx[:, :n] + np.swapaxes(links, 1, 2) @ dl_dq
    dpts = None
    if points:
        P = kin.joints                                          # (B, NL + 1, 3)
        npt = P.shape[1]
        # dof i moves point p when the joint lies proximal to it: point index > point_of_joint
        before = (np.arange(npt)[:, None] > chain.point_of_joint.repeat(2)[None, :]).astype(float)  # (npt, n)
        Jpp = cross(kin.axes[:, None], P[:, :, None] - kin.origins[:, None]) * before[None, :, :, None]
        lprox = (np.arange(npt)[:, None] > np.arange(NL)[None, :]).astype(float)                  # (npt, NL)
        dpts = (np.einsum('bpik,biq->bpkq', Jpp, dx[:, :n])
                + np.einsum('pI,bIk,Iq->bpkq', lprox, links, dl_dq))
    return Sensitivity(dx, dtip, dpts)
