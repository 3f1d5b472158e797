"""
Parametrisations of the PRB parameters for fitting (the paper's Sec. 3, Eqs. 19–24).

A model maps a free vector p (bounded) to the full dimensionless parameters of one segment,
q = (γ_1..γ_n, k_η2..k_ηn, k_θ2..k_θn) (Eqs. 16–18), and gives dq/dp for the chain rule.
Every model keeps Σγ = 1 by construction, so only simple bounds remain:

- ``Symmetric4``: the paper's five parameters (γ1, k_η2, k_η3, k_θ2, k_θ3) with γ1 = γ4,
  γ2 = γ3 = 0.5 − γ1, k_η4 = k_η2, k_θ4 = k_θ2 (Eqs. 21–23), γ1 ∈ (0, 0.5) (Eq. 24).
- ``General``: all link fractions and stiffnesses free (the non-symmetric problem). The link
  fractions are γ_i = w_i / Σ_j w_j with w_n = 1 fixed, so Σγ = 1 holds exactly and every γ_i > 0.
- ``SymmetricN``: n links, mirror-symmetric about the middle (as ``PRBParams.symmetric_n``), with
  the half of the link weights (the middle one fixed at 1) and the half of the stiffnesses free.
"""
from __future__ import annotations

import numpy as np

from prb_estimator.core.model.params import TABLE1, PRBParams

K_BOUNDS = (0.05, 200.0)     # dimensionless joint stiffness k (K = k EI/L)
W_BOUNDS = (0.02, 50.0)      # link weights relative to the fixed one


def _mirror_matrix(n_full: int) -> np.ndarray:
    """
    Return the (n_full, ceil(n_full/2)) 0/1 matrix that mirrors a half list about the middle.

    The same way ``PRBParams.symmetric_n`` does (the middle entry of an odd count appears once).
    """
    h = (n_full + 1) // 2
    Mx = np.zeros((n_full, h))
    for i in range(n_full):
        Mx[i, min(i, n_full - 1 - i)] = 1.0
    return Mx


def uniform_params(n_links: int) -> PRBParams:
    """
    Return the plain discretisation used as the start for n links.

    Joints at n − 1 equally spaced nodes with half links at the ends, γ = (½, 1, …, 1, ½)/(n − 1),
    and each joint the stiffness of the beam length it represents, k = n − 1 (K = EI/(L/(n − 1))).
    """
    if n_links < 2:
        raise ValueError('a PRB segment needs at least two links')
    g = np.ones(n_links)
    g[0] = g[-1] = 0.5
    g /= g.sum()
    k = np.full(n_links - 1, float(n_links - 1))
    return PRBParams(tuple(g), tuple(k), tuple(k))


class Model:
    """Base class: p ↔ PRBParams, bounds, names and dq/dp."""

    name = 'model'
    n_links = 4

    def names(self) -> list:
        raise NotImplementedError

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        raise NotImplementedError

    def q_and_jacobian(self, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Return q = (γ, k_η, k_θ) (3n − 2,) and dq/dp (3n − 2, len(p))."""
        raise NotImplementedError

    def from_params(self, params: PRBParams) -> np.ndarray:
        """Return the free vector that best represents `params` (exact for this model's kind)."""
        raise NotImplementedError

    @property
    def n_free(self) -> int:
        return len(self.names())

    def params(self, p) -> PRBParams:
        q, _ = self.q_and_jacobian(np.asarray(p, dtype=float))
        n = self.n_links
        g = q[:n] / q[:n].sum()            # exact Σγ = 1 against round-off
        return PRBParams(tuple(g), tuple(q[n:2 * n - 1]), tuple(q[2 * n - 1:]))

    def clip(self, p) -> np.ndarray:
        lo, hi = self.bounds()
        return np.clip(np.asarray(p, dtype=float), lo, hi)

    def default_start(self) -> PRBParams:
        return uniform_params(self.n_links)


class Symmetric4(Model):
    """The paper's five-parameter model (Eqs. 21–24)."""

    name = 'symmetric'
    n_links = 4

    def names(self):
        return ['gamma1', 'k_eta2', 'k_eta3', 'k_theta2', 'k_theta3']

    def bounds(self):
        lo = np.array([0.01, K_BOUNDS[0], K_BOUNDS[0], K_BOUNDS[0], K_BOUNDS[0]])
        hi = np.array([0.49, K_BOUNDS[1], K_BOUNDS[1], K_BOUNDS[1], K_BOUNDS[1]])
        return lo, hi

    def q_and_jacobian(self, p):
        g1, ke2, ke3, kt2, kt3 = p
        q = np.array([g1, 0.5 - g1, 0.5 - g1, g1, ke2, ke3, ke2, kt2, kt3, kt2])
        D = np.zeros((10, 5))
        D[[0, 3], 0], D[[1, 2], 0] = 1.0, -1.0
        D[[4, 6], 1] = D[5, 2] = D[[7, 9], 3] = D[8, 4] = 1.0
        return q, D

    def from_params(self, params):
        if params.n_links != 4:
            raise ValueError('the symmetric five-parameter model has four links')
        g = params.gamma
        return self.clip(
            [
                0.5 * (g[0] + g[3]),
                0.5 * (params.k_eta[0] + params.k_eta[2]),
                params.k_eta[1],
                0.5 * (params.k_theta[0] + params.k_theta[2]),
                params.k_theta[1],
            ]
        )

    def default_start(self):
        return TABLE1


class General(Model):
    """All γ_i, k_η, k_θ free (Σγ = 1 through γ_i = w_i / Σw, w_n = 1)."""

    name = 'general'

    def __init__(self, n_links: int = 4):
        if n_links < 2:
            raise ValueError('a PRB segment needs at least two links')
        self.n_links = int(n_links)

    def names(self):
        n = self.n_links
        return ([f'w{i}' for i in range(1, n)] + [f'k_eta{i}' for i in range(2, n + 1)]
                + [f'k_theta{i}' for i in range(2, n + 1)])

    def bounds(self):
        n = self.n_links
        lo = np.concatenate([np.full(n - 1, W_BOUNDS[0]), np.full(2 * (n - 1), K_BOUNDS[0])])
        hi = np.concatenate([np.full(n - 1, W_BOUNDS[1]), np.full(2 * (n - 1), K_BOUNDS[1])])
        return lo, hi

    def q_and_jacobian(self, p):
        n = self.n_links
        w = np.concatenate([p[:n - 1], [1.0]])
        S = w.sum()
        g = w / S
        nq = 3 * n - 2
        D = np.zeros((nq, p.size))
        # ∂γ_i/∂w_j = (δ_ij − γ_i)/S for the free weights j < n
        D[:n, :n - 1] = (np.eye(n)[:, :n - 1] - g[:, None]) / S
        D[n:, n - 1:] = np.eye(2 * (n - 1))
        return np.concatenate([g, p[n - 1:]]), D

    def from_params(self, params):
        if params.n_links != self.n_links:
            raise ValueError(
                f'start parameters have {params.n_links} links, the model {self.n_links}'
            )
        g = np.asarray(params.gamma)
        return self.clip(np.concatenate([g[:-1] / g[-1], params.k_eta, params.k_theta]))

    def default_start(self):
        return TABLE1 if self.n_links == 4 else uniform_params(self.n_links)


class SymmetricN(Model):
    """Model of n links, symmetric about the middle (γ_i = γ_{n+1−i}, k_i = k_{n−i})."""

    name = 'links'

    def __init__(self, n_links: int):
        if n_links < 2:
            raise ValueError('a PRB segment needs at least two links')
        self.n_links = n = int(n_links)
        self.Mg = _mirror_matrix(n)            # (n, hg)
        self.Mk = _mirror_matrix(n - 1)        # (n − 1, hk)
        self.hg, self.hk = self.Mg.shape[1], self.Mk.shape[1]

    def names(self):
        return ([f'w{i}' for i in range(1, self.hg)] + [f'k_eta{i}' for i in range(2, self.hk + 2)]
                + [f'k_theta{i}' for i in range(2, self.hk + 2)])

    def bounds(self):
        nw = self.hg - 1
        lo = np.concatenate([np.full(nw, W_BOUNDS[0]), np.full(2 * self.hk, K_BOUNDS[0])])
        hi = np.concatenate([np.full(nw, W_BOUNDS[1]), np.full(2 * self.hk, K_BOUNDS[1])])
        return lo, hi

    def q_and_jacobian(self, p):
        nw, n = self.hg - 1, self.n_links
        wh = np.concatenate([p[:nw], [1.0]])   # the middle-most link weight is the reference
        w = self.Mg @ wh
        S = w.sum()
        g = w / S
        ke = self.Mk @ p[nw:nw + self.hk]
        kt = self.Mk @ p[nw + self.hk:]
        nq = 3 * n - 2
        D = np.zeros((nq, p.size))
        dw = self.Mg[:, :nw]                                           # ∂w/∂p_w
        D[:n, :nw] = dw / S - g[:, None] * dw.sum(axis=0)[None, :] / S  # quotient rule
        D[n:2 * n - 1, nw:nw + self.hk] = self.Mk
        D[2 * n - 1:, nw + self.hk:] = self.Mk
        return np.concatenate([g, ke, kt]), D

    def from_params(self, params):
        if params.n_links != self.n_links:
            raise ValueError(
                f'start parameters have {params.n_links} links, the model {self.n_links}'
            )
        g = np.asarray(params.gamma)
        # least-squares projection onto the symmetric family (exact when params are symmetric)
        gh = np.linalg.lstsq(self.Mg, g, rcond=None)[0]
        kh_e = np.linalg.lstsq(self.Mk, np.asarray(params.k_eta), rcond=None)[0]
        kh_t = np.linalg.lstsq(self.Mk, np.asarray(params.k_theta), rcond=None)[0]
        return self.clip(np.concatenate([gh[:-1] / gh[-1], kh_e, kh_t]))

    def default_start(self):
        return TABLE1 if self.n_links == 4 else uniform_params(self.n_links)


def make_model(kind: str, n_links: int = 4) -> Model:
    """
    Return the model of a name.

    'symmetric' (the paper's five parameters), 'general' (non-symmetric) or 'links' (symmetric
    with n_links links).
    """
    if kind == 'symmetric':
        if n_links != 4:
            raise ValueError("the 'symmetric' model has four links; use --model links --links N")
        return Symmetric4()
    if kind == 'general':
        return General(n_links)
    if kind == 'links':
        return SymmetricN(n_links)
    raise ValueError(f"unknown model {kind!r} (symmetric, general or links)")
