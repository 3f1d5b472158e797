"""
Actuation models of an electromagnetic coil system (pure numpy, no rclpy).

Without ferromagnetic saturation the field of a coil system is linear in the coil currents, so at
a point p

    B(p)     = A_B(p) I          A_B: (3, n)      T/A
    ∂B/∂x(p) = A_G(p) I          A_G: (3, 3, n)   T/(m·A),  G[i][j] = ∂B_i/∂x_j

(the nine gradient rows flattened row-major, index 3 i + j, are ``gradient_rows(A_G)``: (9, n)).
Every model takes one point (3,) or a batch (P, 3) and returns (3, n)/(3, 3, n) or
(P, 3, n)/(P, 3, 3, n) accordingly.

Two models share the :class:`CoilModel` interface:

* :class:`DipoleCoilModel`: each coil is a point dipole m_k = k_k I_k â_k (k in A·m²/A) with its
  analytic field and gradient; accurate far from the coil (see test_coils_model.py for the range).
* :class:`FieldMapCoilModel`: a calibrated model from a measured per-ampere field map on a
  regular grid, interpolated (tricubic Catmull-Rom or trilinear) with the analytic derivative of
  the interpolant as gradient.

The wrench on a dipole μ in the field (paper Eqs. 25–26) is :func:`dipole_wrench`.
"""
from __future__ import annotations

import abc
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

MU0 = 1.25663706212e-6  # vacuum permeability, T·m/A (CODATA 2018)
_EYE3 = np.eye(3)


# --------------------------------------------------------------------------------------------
# wrench on a dipole (Eqs. 25–26)
# --------------------------------------------------------------------------------------------
def dipole_wrench(moment, B, G):
    """
    Force and torque on a point dipole μ (A·m²) in field B (T) with gradient G (T/m).

    F = ∇(μ·B) = Gᵀ μ, i.e. F_j = Σ_i μ_i ∂B_i/∂x_j (Eq. 25);  M = μ × B (Eq. 26).
    Broadcasts over leading dimensions: moment/B (..., 3), G (..., 3, 3).
    """
    moment, B, G = (np.asarray(a, dtype=float) for a in (moment, B, G))
    F = np.einsum('...i,...ij->...j', moment, G)
    M = np.cross(moment, B)
    return F, M


def force_matrix(A_G, moment) -> np.ndarray:
    """
    Force rows per ampere on a dipole μ: A_F[j, k] = Σ_i μ_i A_G[i, j, k] (so F = A_F I).

    A_G (..., 3, 3, n), moment (..., 3) → (..., 3, n).
    """
    return np.einsum('...i,...ijk->...jk', np.asarray(moment, dtype=float),
                     np.asarray(A_G, dtype=float))


def gradient_rows(A_G) -> np.ndarray:
    """(..., 3, 3, n) → (..., 9, n), row index 3 i + j for G[i][j] = ∂B_i/∂x_j (row-major)."""
    A_G = np.asarray(A_G)
    return A_G.reshape(A_G.shape[:-3] + (9, A_G.shape[-1]))


class OutsideModelError(ValueError):
    """A point where the model is not valid (inside a coil's exclusion sphere, off the map)."""


# --------------------------------------------------------------------------------------------
# interface
# --------------------------------------------------------------------------------------------
class CoilModel(abc.ABC):
    """Linear map from coil currents to field and gradient at points."""

    names: tuple[str, ...]

    @property
    def n_coils(self) -> int:
        return len(self.names)

    @abc.abstractmethod
    def contains(self, points) -> np.ndarray | bool:
        """Where the model is valid: bool for one point (3,), bool array (P,) for (P, 3)."""

    @abc.abstractmethod
    def _matrices(self, P: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Map (P, 3) finite points to A_B (P, 3, n), A_G (P, 3, 3, n) and inside (P,) bool."""

    def matrices(self, points, check: bool = True) -> tuple[np.ndarray, np.ndarray]:
        """
        Per-ampere field and gradient matrices A_B, A_G at one point or a batch.

        Raises OutsideModelError for non-finite points or (with check) points the model does not
        cover (inside a coil, off the map).
        """
        P, single = _as_points(points)
        A_B, A_G, inside = self._matrices(P)
        if check and not inside.all():
            bad = P[~inside][0]
            raise OutsideModelError(
                f'{int((~inside).sum())} point(s) outside the valid region of the coil model, '
                f'first {bad.tolist()} m')
        return (A_B[0], A_G[0]) if single else (A_B, A_G)

    def field_matrix(self, points, check: bool = True) -> np.ndarray:
        return self.matrices(points, check)[0]

    def gradient_matrix(self, points, check: bool = True) -> np.ndarray:
        return self.matrices(points, check)[1]

    def field(self, points, currents, check: bool = True) -> np.ndarray:
        """Return B (T) at points for currents (n,): (3,) or (P, 3)."""
        return self.field_matrix(points, check) @ _currents(currents, self.n_coils)

    def gradient(self, points, currents, check: bool = True) -> np.ndarray:
        """Return G (T/m), G[i][j] = ∂B_i/∂x_j, at points: (3, 3) or (P, 3, 3)."""
        return self.gradient_matrix(points, check) @ _currents(currents, self.n_coils)


def _as_points(points) -> tuple[np.ndarray, bool]:
    P = np.asarray(points, dtype=float)
    single = P.ndim == 1
    if single:
        P = P[None]
    if P.ndim != 2 or P.shape[1] != 3:
        raise ValueError(f'points must have shape (3,) or (P, 3), got {np.shape(points)}')
    if not math.isfinite(P.sum()):
        raise OutsideModelError('points must be finite')
    return P, single


def _currents(currents, n: int) -> np.ndarray:
    cur = np.asarray(currents, dtype=float)
    if cur.shape != (n,):
        raise ValueError(f'currents must have shape ({n},), got {cur.shape}')
    return cur


def _per_coil(value, n: int, what: str) -> np.ndarray:
    v = np.asarray(value, dtype=float)
    v = np.full(n, float(v)) if v.ndim == 0 else v
    if v.shape != (n,):
        raise ValueError(f'{what}: need a scalar or {n} values, got shape {v.shape}')
    return v


# --------------------------------------------------------------------------------------------
# (a) point dipoles
# --------------------------------------------------------------------------------------------
class DipoleCoilModel(CoilModel):
    """
    Each coil k a point dipole at c_k with unit axis â_k and moment k_k (A·m²/A) per ampere.

    Per ampere, with r = p − c, d = |r|, r̂ = r/d, K = μ0 k / (4π):
        B   = K/d³ (3 (â·r̂) r̂ − â)
        ∂B_i/∂x_j = K/d⁴ (3 (â_j r̂_i + â_i r̂_j + (â·r̂) δ_ij) − 15 (â·r̂) r̂_i r̂_j)
    The model is valid outside each coil's exclusion sphere (its physical size: a dipole is only
    a far-field description).
    """

    def __init__(self, positions, axes, moment_per_ampere, names=None, exclusion_radius=0.05):
        self.positions = np.array(positions, dtype=float).reshape(-1, 3)
        n = self.positions.shape[0]
        axes = np.array(axes, dtype=float).reshape(-1, 3)
        if axes.shape != (n, 3):
            raise ValueError(f'need one axis per coil ({n}), got {axes.shape[0]}')
        norms = np.linalg.norm(axes, axis=1)
        if not (np.isfinite(axes).all() and np.all(norms > 1e-12)):
            raise ValueError('coil axes must be finite and non-zero')
        self.axes = axes / norms[:, None]
        self.moment_per_ampere = _per_coil(moment_per_ampere, n, 'moment_per_ampere')
        self.exclusion_radius = _per_coil(exclusion_radius, n, 'exclusion_radius')
        if not np.isfinite(self.positions).all() or not np.isfinite(self.moment_per_ampere).all():
            raise ValueError('coil positions and strengths must be finite')
        self.names = (tuple(names) if names is not None
                      else tuple(f'coil_{k + 1}' for k in range(n)))
        if len(self.names) != n or len(set(self.names)) != n:
            raise ValueError(f'need {n} distinct coil names, got {self.names}')
        self._K = MU0 * self.moment_per_ampere / (4.0 * np.pi)

    def contains(self, points):
        P, single = _as_points(points)
        d = np.linalg.norm(P[:, None, :] - self.positions[None], axis=-1)   # (P, n)
        ok = np.all(d > self.exclusion_radius, axis=1)
        return bool(ok[0]) if single else ok

    def _matrices(self, P):
        # plain broadcasting (not einsum): this runs for every tip pose, mostly on one point
        r = P[:, None, :] - self.positions                   # (P, n, 3)
        d2 = (r * r).sum(-1)                                 # (P, n)
        d = np.sqrt(d2)
        inside = np.all(d > self.exclusion_radius, axis=1)
        if not d.all():                                      # on a coil centre: outside anyway
            d2, d = np.where(d > 0, d2, np.inf), np.where(d > 0, d, np.inf)
        rh = r / d[..., None]
        a = self.axes
        ad = (rh * a).sum(-1)                                # â·r̂
        B = (self._K / (d2 * d))[..., None] * (3.0 * ad[..., None] * rh - a)   # (P, n, 3)
        a_r = a[:, None, :] * rh[..., :, None]               # [i, j] = â_j r̂_i
        G = (3.0 * (a_r + np.swapaxes(a_r, -1, -2))
             - 15.0 * (ad[..., None, None] * rh[..., :, None]) * rh[..., None, :])
        G += 3.0 * ad[..., None, None] * _EYE3
        G *= (self._K / (d2 * d2))[..., None, None]          # (P, n, 3(i), 3(j))
        return B.transpose(0, 2, 1), G.transpose(0, 2, 3, 1), inside


# --------------------------------------------------------------------------------------------
# (b) calibrated field map
# --------------------------------------------------------------------------------------------
def _catmull_rom(t):
    """Cubic-convolution (Keys, a = −1/2) weights and their t-derivatives for nodes −1, 0, 1, 2."""
    t2, t3 = t * t, t * t * t
    w = np.stack([(-t3 + 2 * t2 - t), (3 * t3 - 5 * t2 + 2), (-3 * t3 + 4 * t2 + t),
                  (t3 - t2)], -1) * 0.5
    dw = np.stack([(-3 * t2 + 4 * t - 1), (9 * t2 - 10 * t), (-9 * t2 + 8 * t + 1),
                   (3 * t2 - 2 * t)], -1) * 0.5
    return w, dw


def _linear(t):
    return np.stack([1.0 - t, t], -1), np.stack([-np.ones_like(t), np.ones_like(t)], -1)


class FieldMapCoilModel(CoilModel):
    """
    Calibrated model: per-ampere field vectors of every coil measured on a regular grid.

    field_per_ampere has shape (n, nx, ny, nz, 3) (T/A) at nodes origin + (i, j, l) · spacing.
    method 'cubic' (default): separable Catmull-Rom interpolation, C¹, exact for quadratics, with
    ghost nodes from quadratic extrapolation at the faces; 'linear': trilinear. The gradient is the
    analytic derivative of the interpolant (for 'linear' it is piecewise constant per axis and
    jumps across cells). Note that an interpolated measured map is only approximately
    divergence- and curl-free.
    """

    def __init__(self, origin, spacing, field_per_ampere, names=None, method='cubic'):
        self.origin = np.array(origin, dtype=float).reshape(3)
        self.spacing = _per_coil(spacing, 3, 'spacing')
        F = np.array(field_per_ampere, dtype=float)
        if F.ndim != 5 or F.shape[-1] != 3:
            raise ValueError(f'field_per_ampere must be (n, nx, ny, nz, 3), got {F.shape}')
        if method not in ('cubic', 'linear'):
            raise ValueError(f"method must be 'cubic' or 'linear', got {method!r}")
        if not (np.isfinite(F).all() and np.isfinite(self.origin).all()
                and np.all(self.spacing > 0)):
            raise ValueError('field map, origin and spacing must be finite (spacing > 0)')
        self.method = method
        self.field_per_ampere = F
        self.shape = F.shape[1:4]
        if min(self.shape) < (3 if method == 'cubic' else 2):
            raise ValueError(f'grid {self.shape} too small for {method} interpolation')
        n = F.shape[0]
        self.names = (tuple(names) if names is not None
                      else tuple(f'coil_{k + 1}' for k in range(n)))
        if len(self.names) != n or len(set(self.names)) != n:
            raise ValueError(f'need {n} distinct coil names, got {self.names}')
        V = np.moveaxis(F, 0, -1)                           # (nx, ny, nz, 3, n)
        for ax in range(3):                                 # ghost nodes: f[-1] = 3f0 − 3f1 + f2
            f = np.moveaxis(V, ax, 0)
            lo = 3 * f[0] - 3 * f[1] + f[2]
            hi = 3 * f[-1] - 3 * f[-2] + f[-3]
            V = np.moveaxis(np.concatenate([lo[None], f, hi[None]], 0), 0, ax)
        self._V = V                                         # (nx+2, ny+2, nz+2, 3, n)
        self.upper = self.origin + (np.array(self.shape) - 1) * self.spacing

    def contains(self, points):
        P, single = _as_points(points)
        tol = 1e-9 * self.spacing
        ok = np.all((P >= self.origin - tol) & (P <= self.upper + tol), axis=1)
        return bool(ok[0]) if single else ok

    def _matrices(self, P):
        u = (P - self.origin) / self.spacing                # grid coordinates
        cell = np.clip(np.floor(u).astype(int), 0, np.array(self.shape) - 2)
        t = np.clip(u - cell, 0.0, 1.0)                     # (P, 3)
        if self.method == 'cubic':
            w, dw = _catmull_rom(t)                         # (P, 3, 4)
            idx = cell[:, :, None] + np.arange(4)           # padded index of nodes −1..2
        else:
            w, dw = _linear(t)
            idx = cell[:, :, None] + 1 + np.arange(2)
        vals = self._V[idx[:, 0, :, None, None], idx[:, 1, None, :, None],
                       idx[:, 2, None, None, :]]
        # vals (P, a, b, c, 3, n): contract z, then y, then x
        vz, dvz = (np.einsum('pabcqk,pc->pabqk', vals, x) for x in (w[:, 2], dw[:, 2]))
        vyz = np.einsum('pabqk,pb->paqk', vz, w[:, 1])
        dy = np.einsum('pabqk,pb->paqk', vz, dw[:, 1])
        dz = np.einsum('pabqk,pb->paqk', dvz, w[:, 1])
        B = np.einsum('paqk,pa->pqk', vyz, w[:, 0])
        gx = np.einsum('paqk,pa->pqk', vyz, dw[:, 0]) / self.spacing[0]
        gy = np.einsum('paqk,pa->pqk', dy, w[:, 0]) / self.spacing[1]
        gz = np.einsum('paqk,pa->pqk', dz, w[:, 0]) / self.spacing[2]
        G = np.stack([gx, gy, gz], axis=2)                  # (P, 3(i), 3(j), n)
        return B, G, self.contains(P)

    # ---- files -------------------------------------------------------------------------------
    def save_npz(self, path) -> None:
        """Write the map (keys: origin, spacing, field_per_ampere, names)."""
        np.savez(path, origin=self.origin, spacing=self.spacing,
                 field_per_ampere=self.field_per_ampere, names=np.array(self.names))

    @classmethod
    def load_npz(cls, path, method='cubic') -> 'FieldMapCoilModel':
        """
        Read a map written by save_npz.

        Or any .npz with the keys origin (3,), spacing (3,) or scalar, field_per_ampere
        (n, nx, ny, nz, 3) in T/A, optional names (n,).
        """
        try:
            with np.load(Path(path), allow_pickle=False) as z:
                missing = {'origin', 'spacing', 'field_per_ampere'} - set(z.files)
                if missing:
                    raise ValueError(f'field map {path}: missing keys {sorted(missing)}')
                names = [str(s) for s in z['names']] if 'names' in z.files else None
                return cls(z['origin'], z['spacing'], z['field_per_ampere'], names, method)
        except OSError as exc:
            raise ValueError(f'cannot read field map {path}: {exc}') from exc


def sample_field_map(model: CoilModel, origin, spacing, shape,
                     method='cubic') -> FieldMapCoilModel:
    """
    Build a FieldMapCoilModel by sampling another model's per-ampere field on a grid.

    Used to emulate a calibration from the dipole model in tests.
    """
    origin = np.asarray(origin, dtype=float)
    spacing = _per_coil(spacing, 3, 'spacing')
    axes = [origin[i] + spacing[i] * np.arange(int(shape[i])) for i in range(3)]
    X = np.stack(np.meshgrid(*axes, indexing='ij'), -1).reshape(-1, 3)
    A_B = model.field_matrix(X)                                   # (P, 3, n)
    F = np.moveaxis(A_B, -1, 0).reshape((model.n_coils,) + tuple(int(s) for s in shape) + (3,))
    return FieldMapCoilModel(origin, spacing, F, model.names, method)


# --------------------------------------------------------------------------------------------
# configuration
# --------------------------------------------------------------------------------------------
@dataclass
class CoilSystemConfig:
    """A coil layout as read from config/coils.yaml."""

    name: str
    names: tuple[str, ...]
    positions: np.ndarray           # (n, 3) m, world
    axes: np.ndarray                # (n, 3) unit
    moment_per_ampere: np.ndarray   # (n,) A·m²/A
    max_current: np.ndarray         # (n,) A
    exclusion_radius: np.ndarray    # (n,) m
    workspace_center: np.ndarray    # (3,) m
    workspace_radius: float         # m

    def dipole_model(self) -> DipoleCoilModel:
        return DipoleCoilModel(self.positions, self.axes, self.moment_per_ampere, self.names,
                               self.exclusion_radius)


def default_coils_path() -> Path:
    """Return config/coils.yaml of the source tree, else of the installed package share."""
    from prb_estimator.core.parameters.files import config_path
    return config_path('coils.yaml')


def load_coil_config(path=None) -> CoilSystemConfig:
    """Parse a coils.yaml (see config/coils.yaml); raises ValueError with the reason."""
    import yaml
    path = Path(path) if path else default_coils_path()
    try:
        doc = yaml.safe_load(path.read_text())
    except (OSError, yaml.YAMLError) as exc:
        raise ValueError(f'cannot read coil config {path}: {exc}') from exc
    try:
        coils = doc['coils']
        n = len(coils)
        if n == 0:
            raise ValueError('no coils')
        dflt = doc.get('defaults', {})

        def get(c, key):
            if key in c:
                return c[key]
            if key in dflt:
                return dflt[key]
            raise KeyError(f'coil {c.get("name", "?")}: {key}')

        cfg = CoilSystemConfig(
            name=str(doc.get('name', path.stem)),
            names=tuple(str(c['name']) for c in coils),
            positions=np.array([get(c, 'position') for c in coils], dtype=float).reshape(n, 3),
            axes=np.array([get(c, 'axis') for c in coils], dtype=float).reshape(n, 3),
            moment_per_ampere=np.array([get(c, 'moment_per_ampere') for c in coils], dtype=float),
            max_current=np.array([get(c, 'max_current') for c in coils], dtype=float),
            exclusion_radius=np.array([get(c, 'exclusion_radius') for c in coils], dtype=float),
            workspace_center=np.array(doc.get('workspace_center', [0, 0, 0]),
                                      dtype=float).reshape(3),
            workspace_radius=float(doc.get('workspace_radius', 0.05)))
    except (KeyError, TypeError, ValueError) as exc:
        raise ValueError(f'coil config {path}: {exc}') from exc
    cfg.axes = cfg.axes / np.linalg.norm(cfg.axes, axis=1, keepdims=True)
    if not np.all(cfg.max_current > 0):
        raise ValueError(f'coil config {path}: max_current must be > 0')
    return cfg
