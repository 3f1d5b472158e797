"""
Coil currents for a wanted field at a point, optionally also a wanted force on a dipole there.

Stack the rows (Eqs. 25–26 with B = A_B I, ∂B/∂x = A_G I):

    [ A_B / b_s ]       [ B* / b_s ]        A_F[j, k] = Σ_i μ_i A_G[i, j, k]   (F = Gᵀ μ)
    [ A_F / f_s ] I  =  [ F* / f_s ]        b_s, f_s: field and force scales (T, N)

and take the minimum-norm least-squares solution through the SVD A = U S Vᵀ. The rows are scaled
so the condition number is meaningful across units. Near singular configurations (condition above
``max_condition``) the solve is Tikhonov-damped with λ² = (σ_max/κ_max)² − σ_min², which is zero
at the threshold (continuous) and bounds the gain on the weakest direction by κ_max/σ_max.

The per-coil current limits are enforced by scaling the whole current vector by
s = min(1, min_k I_max,k / |I_k|): the direction in current space (hence the direction of the
produced field and force, both linear in I) is kept and only the magnitude shrinks.

Per point (and dipole moment) everything but one small matrix-vector product is precomputed in a
:class:`StackedInverse`; :class:`CurrentSolver` caches it for the last point.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from prb_estimator.core.coils.model import CoilModel


class InvalidCommand(ValueError):
    """A command that cannot be solved (non-finite, wrong shape, force without a dipole)."""


@dataclass(frozen=True)
class CurrentSolution:
    """Result of one inverse solve. Fields and forces are what the (limited) currents produce."""

    currents: np.ndarray             # (n,) A, applied (after limiting)
    requested_currents: np.ndarray   # (n,) A, the unlimited least-squares solution
    field: np.ndarray                # (3,) T achieved at the point
    gradient: np.ndarray             # (3, 3) T/m achieved, G[i][j] = ∂B_i/∂x_j
    force: np.ndarray | None         # (3,) N achieved on the dipole (None without a dipole)
    torque: np.ndarray | None        # (3,) N·m achieved on the dipole, μ × B
    field_error: float               # |B − B*| T
    force_error: float               # |F − F*| N (nan when no force was asked for)
    residual: float                  # norm of the scaled stacked residual (dimensionless)
    limited: bool                    # currents were scaled down to respect the limits
    scale: float                     # the factor applied (1.0 when not limited)
    condition: float                 # condition number of the scaled stacked system
    regularized: bool                # Tikhonov damping was active


def _pinv(A: np.ndarray, max_condition: float, w: np.ndarray) -> tuple[np.ndarray, float, bool]:
    """
    Return the (damped) pseudo-inverse of the row-scaled system diag(w) A.

    Returned with the scaling folded in: I = P y solves diag(w) A I ≈ diag(w) y.
    → (P (n, m), condition, damped).

    Undamped and of full row rank, row scaling changes neither the exact solution (square) nor
    the minimum-norm one (wide), so then P = A⁻¹ or Aᵀ (A Aᵀ)⁻¹ and the SVD is only needed for
    the singular values (the condition number).
    """
    m, n = A.shape
    s = np.linalg.svd(A * w[:, None], compute_uv=False)
    smax, smin = float(s[0]), float(s[-1])
    if smax <= 0.0:
        return np.zeros((n, m)), math.inf, True
    cond = smax / smin if smin > 0 else math.inf
    if cond <= max_condition:
        if m == n:
            return np.linalg.inv(A), cond, False
        if m < n:
            return A.T @ np.linalg.inv(A @ A.T), cond, False
    U, s, Vt = np.linalg.svd(A * w[:, None], full_matrices=False)
    lam2 = (smax / max_condition) ** 2 - smin ** 2 if cond > max_condition else 0.0
    f = s / (s * s + lam2)
    return (Vt.T * f) @ (U.T * w), cond, cond > max_condition


def _limits(max_current, n: int) -> np.ndarray:
    lim = np.asarray(max_current, dtype=float)
    lim = np.full(n, float(lim)) if lim.ndim == 0 else lim
    if lim.shape != (n,) or not (np.isfinite(lim).all() and np.all(lim > 0)):
        raise ValueError(f'max_current must be a positive scalar or {n} positive values, '
                         f'got {max_current!r}')
    return lim


_FF_ROWS = np.array([0, 1, 2, 12, 13, 14])     # B rows and F rows of the output matrix


class StackedInverse:
    """
    Precomputed inverse at one point for one dipole moment (or none: field only).

    A_B (3, n) and A_G (3, 3, n) per ampere at the point; moment μ (3,) A·m² or None. The
    field-only and the field+force pseudo-inverses are computed on first use.
    """

    def __init__(self, A_B, A_G, moment=None, *, max_current, field_scale: float = 0.01,
                 force_scale: float = 0.01, max_condition: float = 1e3):
        A_B = np.asarray(A_B, dtype=float)
        A_G = np.asarray(A_G, dtype=float)
        n = A_B.shape[-1]
        if A_B.shape != (3, n) or A_G.shape != (3, 3, n):
            raise ValueError(f'A_B must be (3, n) and A_G (3, 3, n), got {A_B.shape}, {A_G.shape}')
        self.n = n
        self.max_current = lim = _limits(max_current, n)
        self._inv_limit = 1.0 / lim
        if not (field_scale > 0 and force_scale > 0 and max_condition >= 1):
            raise ValueError('field_scale, force_scale must be > 0 and max_condition >= 1')
        self.field_scale, self.force_scale = float(field_scale), float(force_scale)
        self.max_condition = float(max_condition)
        self._w = np.array([1 / self.field_scale] * 3 + [1 / self.force_scale] * 3)
        # one matvec → B (3), G (9) [, F (3)]
        out = np.empty((15 if moment is not None else 12, n))
        out[:3] = A_B
        out[3:12] = A_G.reshape(9, n)
        self.moment = None
        if moment is not None:
            m = np.asarray(moment, dtype=float).reshape(3)
            if not math.isfinite(m.sum()):
                raise InvalidCommand('dipole moment must be finite')
            self.moment = m
            # A_F[j, k] = Σ_i μ_i A_G[i, j, k]
            out[12:] = (m @ A_G.reshape(3, 3 * n)).reshape(3, n)
        self._out = out
        self._ff = None                      # (pinv (n, 6), cond, reg)
        self._fo = None                      # (pinv (n, 3), cond, reg)

    @property
    def A_B(self) -> np.ndarray:
        return self._out[:3]

    @property
    def A_G(self) -> np.ndarray:
        return self._out[3:12].reshape(3, 3, self.n)

    @property
    def A_F(self) -> np.ndarray | None:
        return self._out[12:] if self.moment is not None else None

    def _field_only(self):
        if self._fo is None:
            self._fo = _pinv(self._out[:3], self.max_condition, self._w[:3])
        return self._fo

    def _field_force(self):
        if self._ff is None:
            if self.moment is None or not self._out[12:].any():
                raise InvalidCommand('a force command needs a non-zero dipole moment at the point')
            self._ff = _pinv(self._out[_FF_ROWS], self.max_condition, self._w)
        return self._ff

    @property
    def condition_field(self) -> float:
        return self._field_only()[1]

    @property
    def condition_force(self) -> float:
        return (self._field_force()[1] if self.moment is not None and self._out[12:].any()
                else math.inf)

    def solve(self, field, force=None) -> CurrentSolution:
        """Solve the currents for field B* (3,) T and optionally force F* (3,) N on the moment."""
        b = np.asarray(field, dtype=float)
        if b.shape != (3,) or not math.isfinite(b[0] + b[1] + b[2]):
            raise InvalidCommand(f'field command must be three finite values, got {field!r}')
        if force is None:
            P, cond, reg = self._field_only()
            y = b
        else:
            f = np.asarray(force, dtype=float)
            if f.shape != (3,) or not math.isfinite(f[0] + f[1] + f[2]):
                raise InvalidCommand(f'force command must be three finite values, got {force!r}')
            P, cond, reg = self._field_force()
            y = np.concatenate([b, f])
        requested = P @ y
        peak = float((np.abs(requested) * self._inv_limit).max())
        limited = peak > 1.0
        scale = 1.0 / peak if limited else 1.0
        cur = requested * scale if limited else requested
        out = self._out @ cur
        B, G = out[:3], out[3:12].reshape(3, 3)
        eB = B - b
        field_error = math.sqrt(float(eB @ eB))
        r2 = (field_error / self.field_scale) ** 2
        F = M = None
        force_error = math.nan
        if self.moment is not None:
            F = out[12:]
            m = self.moment
            M = np.array([m[1] * B[2] - m[2] * B[1], m[2] * B[0] - m[0] * B[2],
                          m[0] * B[1] - m[1] * B[0]])
            if force is not None:
                eF = F - y[3:]
                force_error = math.sqrt(float(eF @ eF))
                r2 += (force_error / self.force_scale) ** 2
        return CurrentSolution(currents=cur, requested_currents=requested, field=B, gradient=G,
                               force=F, torque=M,
                               field_error=field_error, force_error=force_error,
                               residual=math.sqrt(r2),
                               limited=limited, scale=scale, condition=cond, regularized=reg)

    def produced(self, currents) -> tuple[np.ndarray, np.ndarray]:
        """Return the field (3,) and gradient (3, 3) that currents (n,) produce at the point."""
        out = self._out[:12] @ np.asarray(currents, dtype=float)
        return out[:3], out[3:12].reshape(3, 3)


class CurrentSolver:
    """Inverse for a coil model: caches the StackedInverse of the last point and moment."""

    def __init__(self, model: CoilModel, max_current, *, field_scale: float = 0.01,
                 force_scale: float = 0.01, max_condition: float = 1e3):
        self.model = model
        self.kwargs = dict(max_current=_limits(max_current, model.n_coils),
                           field_scale=field_scale,
                           force_scale=force_scale, max_condition=max_condition)
        # validate
        StackedInverse(np.eye(3, model.n_coils), np.zeros((3, 3, model.n_coils)), **self.kwargs)
        self._key = None
        self._inv: StackedInverse | None = None

    def at(self, position, moment=None) -> StackedInverse:
        """
        Return the StackedInverse at position (3,) m for moment (3,) A·m² or None (cached).

        Raises InvalidCommand for a non-finite input and OutsideModelError (a ValueError) for a
        point the model does not cover.
        """
        p = np.asarray(position, dtype=float).reshape(3)
        m = None if moment is None else np.asarray(moment, dtype=float).reshape(3)
        if not np.isfinite(p).all() or (m is not None and not np.isfinite(m).all()):
            raise InvalidCommand('position and dipole moment must be finite')
        key = (p.tobytes(), None if m is None else m.tobytes())
        if key != self._key:
            A_B, A_G = self.model.matrices(p)
            self._inv = StackedInverse(A_B, A_G, m, **self.kwargs)
            self._key = key
        return self._inv

    def solve(self, field, position, force=None, moment=None) -> CurrentSolution:
        """Solve the currents for field (3,) T at position (3,) m, optionally force (3,) N."""
        if force is not None and moment is None:
            raise InvalidCommand('a force command needs the dipole moment')
        return self.at(position, moment).solve(field, force)
