"""
PRB parameters (Eqs. 16–24) and the rod's material and geometry.

A segment has ``n_links`` rigid links of lengths l_i = γ_i L (Eq. 16) and ``n_links − 1`` joints,
each with two springs K_η = k_η EI/L and K_θ = k_θ EI/L (Eqs. 17–18). The paper's model is the
symmetric four-link one (Eqs. 21–24) with five free parameters.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import yaml

from prb_estimator.core.input_files import InputFileError, check_keys, number, numbers

SYMMETRIC_NAMES = ('gamma1', 'k_eta2', 'k_eta3', 'k_theta2', 'k_theta3')
LIST_NAMES = ('gamma', 'k_eta', 'k_theta')


@dataclass(frozen=True)
class PRBParams:
    """Dimensionless PRB parameters of one segment (any number of links)."""

    gamma: tuple          # (n_links,), sums to 1
    k_eta: tuple          # (n_links − 1,)
    k_theta: tuple        # (n_links − 1,)

    def __post_init__(self):
        g, ke, kt = (np.asarray(v, dtype=float) for v in (self.gamma, self.k_eta, self.k_theta))
        if g.ndim != 1 or g.size < 2:
            raise ValueError('a PRB segment needs at least two links')
        if ke.shape != (g.size - 1,) or kt.shape != (g.size - 1,):
            raise ValueError(f'{g.size} links need {g.size - 1} k_eta and k_theta values')
        if not (np.all(np.isfinite(g)) and np.all(g > 0) and abs(g.sum() - 1.0) < 1e-9):
            raise ValueError(
                f'link fractions gamma must be positive and sum to 1, got {g.tolist()}'
            )
        if not (
            np.all(np.isfinite(ke))
            and np.all(ke > 0)
            and np.all(np.isfinite(kt))
            and np.all(kt > 0)
        ):
            raise ValueError('joint stiffnesses k_eta, k_theta must be positive and finite')
        object.__setattr__(self, 'gamma', tuple(float(v) for v in g))
        object.__setattr__(self, 'k_eta', tuple(float(v) for v in ke))
        object.__setattr__(self, 'k_theta', tuple(float(v) for v in kt))

    @property
    def n_links(self) -> int:
        return len(self.gamma)

    @classmethod
    def symmetric(cls, gamma1, k_eta2, k_eta3, k_theta2, k_theta3) -> 'PRBParams':
        """
        Return the paper's five-parameter model.

        γ1 = γ4, γ2 = γ3 = 0.5 − γ1, k_η4 = k_η2, k_θ4 = k_θ2 (Eqs. 21–24 as corrected in
        model-notes.md).
        """
        g2 = 0.5 - gamma1
        return cls(
            (gamma1, g2, g2, gamma1), (k_eta2, k_eta3, k_eta2), (k_theta2, k_theta3, k_theta2)
        )

    @classmethod
    def symmetric_n(cls, n_links: int, gammas_half, k_eta_half, k_theta_half) -> 'PRBParams':
        """
        Return a symmetric model with any number of links, from the base half of each list.

        gammas_half has ceil(n/2) entries (the middle one, for odd n, appears once) and must make
        the whole sum to 1 once mirrored; k_*_half has ceil((n−1)/2) entries likewise.
        """
        def mirror(half, n):
            half = list(half)
            return half + half[: n // 2][::-1] if n % 2 == 0 else half + half[:-1][::-1]
        return cls(tuple(mirror(gammas_half, n_links)), tuple(mirror(k_eta_half, n_links - 1)),
                   tuple(mirror(k_theta_half, n_links - 1)))

    def symmetric_vector(self) -> np.ndarray:
        """(γ1, k_η2, k_η3, k_θ2, k_θ3) of a four-link symmetric model."""
        if self.n_links != 4:
            raise ValueError('the five-parameter vector is defined for four links')
        return np.array(
            [self.gamma[0], self.k_eta[0], self.k_eta[1], self.k_theta[0], self.k_theta[1]]
        )

    def to_dict(self) -> dict:
        d = {'gamma': list(self.gamma), 'k_eta': list(self.k_eta), 'k_theta': list(self.k_theta)}
        if self.n_links == 4 and self == PRBParams.symmetric(*self.symmetric_vector()):
            d.update(dict(zip(SYMMETRIC_NAMES, self.symmetric_vector().tolist())))
        return d

    @classmethod
    def from_dict(cls, d: dict) -> 'PRBParams':
        """
        Read either the five symmetric names or full lists gamma, k_eta, k_theta.

        Checked by :func:`prb_from_mapping`.
        """
        return prb_from_mapping(d, 'prb')

    @classmethod
    def from_string(cls, text: str) -> 'PRBParams':
        """'GAMMA1,K_ETA2,K_ETA3,K_THETA2,K_THETA3' (the --prb option)."""
        vals = [float(v) for v in text.split(',')]
        if len(vals) != 5:
            raise ValueError(
                '--prb takes five comma-separated values GAMMA1,K_ETA2,K_ETA3,K_THETA2,K_THETA3'
            )
        return cls.symmetric(*vals)


TABLE1 = PRBParams.symmetric(0.1699, 2.5064, 4.8339, 2.4914, 5.0303)  # fit to FEA
TABLE3 = PRBParams.symmetric(0.1184, 1.8895, 5.6053, 2.0106, 5.0667)  # fit to experiment
NAMED = {'table1': TABLE1, 'table3': TABLE3}


def prb_from_values(values: dict) -> PRBParams:
    """
    Return PRB parameters from (estimator_node) parameter values, the one rule for every door.

    `prb_set` names Table 1 or 3, or is empty to use the lists prb.gamma, prb.k_eta, prb.k_theta
    when given (general and n-link models), else the five symmetric prb.gamma1 … prb.k_theta3.
    """
    name = str(values.get('prb_set', '')).strip().lower()
    if name:
        if name not in NAMED:
            raise ValueError(
                f'prb_set {name!r} is not one of {sorted(NAMED)} (or empty for prb.*)'
            )
        return NAMED[name]
    lists = [list(values.get(f'prb.{k}') or []) for k in ('gamma', 'k_eta', 'k_theta')]
    if any(lists):
        return PRBParams(*(tuple(v) for v in lists))
    return PRBParams.symmetric(*(float(values[f'prb.{k}']) for k in SYMMETRIC_NAMES))


def prb_from_mapping(prb, where: str) -> PRBParams:
    """
    Return PRB parameters from a validated mapping.

    The five symmetric names or the lists gamma, k_eta, k_theta (both only if they describe the
    same model); InputFileError otherwise.
    """
    check_keys(prb, SYMMETRIC_NAMES + LIST_NAMES, where)
    five = [k for k in SYMMETRIC_NAMES if k in prb]
    lists = [k for k in LIST_NAMES if k in prb]
    by_lists = by_five = None
    try:
        if lists:
            if len(lists) < 3:
                raise InputFileError(
                    f'{where}: the lists gamma, k_eta, k_theta go together (missing '
                    f'{", ".join(k for k in LIST_NAMES if k not in prb)})'
                )
            by_lists = PRBParams(
                *(tuple(numbers(prb[k], where, k, min_size=1)) for k in LIST_NAMES)
            )
        if five or not lists:
            missing = [k for k in SYMMETRIC_NAMES if k not in prb]
            if missing:
                raise InputFileError(
                    f'{where}: missing {", ".join(missing)} (the five parameters '
                    f'{", ".join(SYMMETRIC_NAMES)}, or the lists gamma, k_eta, k_theta)'
                )
            by_five = PRBParams.symmetric(
                *(number(prb[k], where, k, positive=True) for k in SYMMETRIC_NAMES)
            )
    except InputFileError:
        raise
    except ValueError as exc:
        raise InputFileError(f'{where}: {exc}') from None
    if by_lists is not None and by_five is not None:
        a, b = (np.concatenate([p.gamma, p.k_eta, p.k_theta]) for p in (by_lists, by_five))
        if a.shape != b.shape or not np.allclose(a, b, rtol=1e-9, atol=0):
            raise InputFileError(
                f'{where}: the five parameters and the lists gamma, k_eta, k_theta describe '
                'different models; give one of them'
            )
    return by_lists if by_lists is not None else by_five


@dataclass(frozen=True)
class RodSpec:
    """Length L (m), Young's modulus E (Pa), second moment of area I (m⁴)."""

    length: float
    youngs_modulus: float
    second_moment: float

    def __post_init__(self):
        for name in ('length', 'youngs_modulus', 'second_moment'):
            v = getattr(self, name)
            if not (np.isfinite(v) and v > 0):
                raise ValueError(f'{name} must be positive and finite, got {v}')

    @property
    def EI(self) -> float:
        return self.youngs_modulus * self.second_moment


# The paper's FEA rod (Sec. 3.2) in SI.
PAPER_FEA_ROD = RodSpec(0.050, 350e6, 4.91e-2 * 1e-12)


def params_yaml(params: PRBParams, rod: RodSpec | None = None, extra: dict | None = None) -> str:
    d = {'prb': params.to_dict()}
    if rod is not None:
        d.update(
            length=rod.length, youngs_modulus=rod.youngs_modulus, second_moment=rod.second_moment
        )
    d.update(extra or {})
    return yaml.safe_dump(d, sort_keys=False)
