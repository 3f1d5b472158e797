"""
Field-map calibration from Hall-probe measurements: a least-squares fit of a source-free field.

Inside a workspace free of currents and iron the field of every coil is B = −∇Φ with Φ harmonic,
so a coil's measured per-ampere field is fitted with the gradients of the harmonic polynomials of
degree ≤ `degree` in (p − centre)/scale ((degree + 1)² − 1 basis fields; the basis is the null
space of the Laplacian on the monomials). The fit is divergence- and curl-free by construction and
averages the probe noise over all measurements; it is then sampled onto a (finer) regular grid as
a :class:`~prb_estimator.core.coils.model.FieldMapCoilModel`, the model coil_field_node loads.
"""
from __future__ import annotations

from itertools import product

import numpy as np

from .model import FieldMapCoilModel


def _monomials(degree: int) -> list[tuple[int, int, int]]:
    return [(a, b, c) for a, b, c in product(range(degree + 1), repeat=3) if a + b + c <= degree]


def harmonic_basis(degree: int) -> tuple[list, np.ndarray]:
    """
    Return the harmonic polynomials of degree 1..degree on the monomials.

    As the monomial exponents and the coefficient columns (n_mono, n_harm); the constant is
    dropped (its gradient is zero).
    """
    mons = _monomials(degree)
    index = {m: i for i, m in enumerate(mons)}
    lap = np.zeros((len(mons), len(mons)))       # Laplacian: monomial -> monomial coefficients
    for j, (a, b, c) in enumerate(mons):
        for k, e in enumerate((a, b, c)):
            if e >= 2:
                m = [a, b, c]
                m[k] -= 2
                lap[index[tuple(m)], j] += e * (e - 1)
    cols = []
    for d in range(1, degree + 1):               # harmonic polynomials degree by degree
        sel = [j for j, m in enumerate(mons) if sum(m) == d]
        _, s, vt = np.linalg.svd(lap[:, sel])
        rank = int((s > 1e-9 * s.max()).sum()) if s.size else 0
        for v in vt[rank:]:
            col = np.zeros(len(mons))
            col[sel] = v
            cols.append(col)
    return mons, np.array(cols).T


def _gradients(mons, u: np.ndarray) -> np.ndarray:
    """(P, 3, n_mono): ∂(u^m)/∂u_k for every monomial m at scaled points u (P, 3)."""
    P = u.shape[0]
    out = np.zeros((P, 3, len(mons)))
    pw = [np.stack([u[:, k] ** e for e in range(max(max(m) for m in mons) + 1)], 1)
          for k in range(3)]
    for j, m in enumerate(mons):
        for k in range(3):
            if m[k] == 0:
                continue
            term = m[k] * pw[k][:, m[k] - 1]
            for q in range(3):
                if q != k:
                    term = term * pw[q][:, m[q]]
            out[:, k, j] = term
    return out


class HarmonicField:
    """A fitted source-free field per coil: B_k(p) = Σ_i c_ik ∇h_i((p − centre)/scale)."""

    def __init__(self, centre, scale: float, degree: int, coefficients: np.ndarray):
        self.centre, self.scale, self.degree = np.asarray(centre, float), float(scale), int(degree)
        self.mons, self.basis = harmonic_basis(self.degree)
        self.coefficients = coefficients             # (n_harm, n_coils)

    def design(self, points) -> np.ndarray:
        """(P, 3, n_harm): the basis fields at the points."""
        u = (np.asarray(points, float).reshape(-1, 3) - self.centre) / self.scale
        return np.einsum('pkm,mh->pkh', _gradients(self.mons, u), self.basis) / self.scale

    def field_matrix(self, points) -> np.ndarray:
        """(P, 3, n_coils) per-ampere field."""
        return self.design(points) @ self.coefficients

    @classmethod
    def fit(cls, points, measured, degree: int = 6, centre=None, scale=None) -> 'HarmonicField':
        """Least squares of measured (P, 3, n_coils) per-ampere fields at points (P, 3)."""
        X = np.asarray(points, float).reshape(-1, 3)
        Bm = np.asarray(measured, float)
        if Bm.shape[:2] != (X.shape[0], 3) or not np.all(np.isfinite(Bm)):
            raise ValueError('measurements must be finite, (points, 3, coils)')
        centre = X.mean(0) if centre is None else np.asarray(centre, float)
        scale = float(np.abs(X - centre).max()) if scale is None else float(scale)
        self = cls(centre, scale, degree, None)
        A = self.design(X).reshape(-1, self.basis.shape[1])
        if A.shape[0] < 2 * A.shape[1]:
            raise ValueError(f'{X.shape[0]} measurement points are too few for degree {degree}')
        self.coefficients = np.linalg.lstsq(A, Bm.reshape(A.shape[0], -1), rcond=None)[0]
        return self

    def to_field_map(self, origin, spacing: float, shape, names,
                     method: str = 'cubic') -> FieldMapCoilModel:
        axes = [origin[i] + spacing * np.arange(int(shape[i])) for i in range(3)]
        X = np.stack(np.meshgrid(*axes, indexing='ij'), -1).reshape(-1, 3)
        A = self.field_matrix(X)                                           # (P, 3, n)
        F = np.moveaxis(A, -1, 0).reshape((A.shape[-1],) + tuple(int(s) for s in shape) + (3,))
        return FieldMapCoilModel(origin, spacing, F, names, method)
