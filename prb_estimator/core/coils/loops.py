"""
Coils as finite current loops (Biot–Savart), the simulated lab's truth of a coil system.

Each coil is a winding pack of circular loops around its axis (radii and axial positions spread
over the pack's cross-section), the turns shared equally so that the pack's dipole moment per
ampere, Σ turns π a², equals the coil's nominal `moment_per_ampere` (times an optional gain). Far
from the coil this is the point dipole of :class:`~prb_estimator.core.coils.model.DipoleCoilModel`;
near it the finite size shows (about 4 % on the axis at 6 loop radii).

Field and gradient per ampere of one loop of radius a, centre c, unit axis n, by the
Biot–Savart law on the loop parametrised x(φ) = c + a (cos φ u + sin φ v):

    B(p)       = μ0 / (4π) ∮ dl × r / |r|³
    ∂B_i/∂p_j  = μ0 / (4π) ∮ (ε_ikj dl_k / |r|³ − 3 (dl × r)_i r_j / |r|⁵)

with r = p − x(φ), dl = a (−sin φ u + cos φ v) dφ,

evaluated with the trapezoidal rule in φ (spectrally accurate for a periodic integrand: with
`segments` nodes the relative error falls like exp(−segments · d/a) for a point at distance d
from the wire), vectorised over points, loops and nodes.
"""
from __future__ import annotations

import numpy as np

from prb_estimator.core.screw import skew

from .model import MU0, CoilModel, CoilSystemConfig, _per_coil


def _basis(n: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit vectors u, v with (u, v, n) right-handed."""
    h = np.array([0.0, 0.0, 1.0]) if abs(n[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
    u = np.cross(h, n)
    u /= np.linalg.norm(u)
    return u, np.cross(n, u)


class LoopCoilModel(CoilModel):
    """
    Coils as packs of circular current loops (CoilModel interface: per-ampere A_B, A_G).

    positions (n, 3), axes (n, 3): coil centres and axes (positive current = dipole along the
    axis); moment_per_ampere (n,): Σ turns π a² per coil, A·m²/A; radius (n,) mean winding radius;
    radial_width and length: the pack's extent across and along the axis (0 = one thin loop);
    rings × layers loops per coil; gains (n,) scale each coil's field (an amplifier's gain error,
    1 = none); exclusion_radius: where the model is declared invalid (inside the coil body).
    """

    def __init__(self, positions, axes, moment_per_ampere, radius, *, radial_width=0.0, length=0.0,
                 rings: int = 3, layers: int = 3, segments: int = 96, gains=1.0, names=None,
                 exclusion_radius=0.05):
        self.positions = np.array(positions, dtype=float).reshape(-1, 3)
        n = self.positions.shape[0]
        axes = np.array(axes, dtype=float).reshape(-1, 3)
        if axes.shape != (n, 3) or not np.all(np.isfinite(axes)) \
                or np.any(np.linalg.norm(axes, axis=1) < 1e-12):
            raise ValueError(f'need one finite non-zero axis per coil ({n})')
        self.axes = axes / np.linalg.norm(axes, axis=1, keepdims=True)
        self.moment_per_ampere = _per_coil(moment_per_ampere, n, 'moment_per_ampere')
        self.radius = _per_coil(radius, n, 'radius')
        self.radial_width = _per_coil(radial_width, n, 'radial_width')
        self.length = _per_coil(length, n, 'length')
        self.gains = _per_coil(gains, n, 'gains')
        self.exclusion_radius = _per_coil(exclusion_radius, n, 'exclusion_radius')
        if not (np.all(self.radius > 0) and np.all(self.radial_width >= 0)
                and np.all(self.length >= 0) and np.all(self.radial_width < 2 * self.radius)
                and np.all(np.isfinite(self.gains))):
            raise ValueError('loop radius must be > 0, radial_width in [0, 2 radius), '
                             'length >= 0, gains finite')
        if int(rings) < 1 or int(layers) < 1 or int(segments) < 8:
            raise ValueError('need rings, layers >= 1 and segments >= 8')
        self.names = (tuple(names) if names is not None
                      else tuple(f'coil_{k + 1}' for k in range(n)))
        if len(self.names) != n or len(set(self.names)) != n:
            raise ValueError(f'need {n} distinct coil names, got {self.names}')
        # quadrature nodes of every loop: x (n, Q, 3) on the wire, dl (n, Q, 3) times turns·dφ
        phi = np.arange(int(segments)) * (2 * np.pi / int(segments))
        fr = np.linspace(-0.5, 0.5, int(rings)) if rings > 1 else np.zeros(1)
        fl = np.linspace(-0.5, 0.5, int(layers)) if layers > 1 else np.zeros(1)
        X, DL = [], []
        for k in range(n):
            u, v = _basis(self.axes[k])
            radii = self.radius[k] + self.radial_width[k] * fr
            turns = self.moment_per_ampere[k] / (np.pi * (radii ** 2).sum() * len(fl))   # per loop
            xs, dls = [], []
            for z in self.length[k] * fl:
                for a in radii:
                    ring = self.positions[k] + z * self.axes[k] + a * (np.cos(phi)[:, None] * u
                                                                       + np.sin(phi)[:, None] * v)
                    xs.append(ring)
                    dls.append(turns * a * (2 * np.pi / len(phi))
                               * (-np.sin(phi)[:, None] * u + np.cos(phi)[:, None] * v))
            X.append(np.concatenate(xs))
            DL.append(np.concatenate(dls) * self.gains[k])
        self._x = np.stack(X)                      # (n, Q, 3)
        self._dl = np.stack(DL)                    # (n, Q, 3)
        self._K = MU0 / (4 * np.pi)

    @classmethod
    def from_config(cls, cfg: CoilSystemConfig, radius, **kw) -> 'LoopCoilModel':
        """Build loops at the layout of a coils.yaml, with its dipole strengths and exclusions."""
        kw.setdefault('exclusion_radius', cfg.exclusion_radius)
        return cls(cfg.positions, cfg.axes, cfg.moment_per_ampere, radius, names=cfg.names, **kw)

    def contains(self, points):
        from .model import _as_points
        P, single = _as_points(points)
        d = np.linalg.norm(P[:, None, :] - self.positions[None], axis=-1)
        ok = np.all(d > self.exclusion_radius, axis=1)
        return bool(ok[0]) if single else ok

    def _matrices(self, P):
        n = self.n_coils
        B = np.empty((P.shape[0], 3, n))
        G = np.empty((P.shape[0], 3, 3, n))
        for k in range(n):                          # (P, Q, 3) per coil keeps memory small
            r = P[:, None, :] - self._x[k][None]
            d2 = (r * r).sum(-1)
            inv3 = d2 ** -1.5
            c = np.cross(self._dl[k][None], r)      # dl × r
            B[:, :, k] = self._K * np.einsum('pq,pqi->pi', inv3, c)
            # ε_ikj dl_k / |r|³ (= [Σ dl/|r|³]×)  −  3 (dl × r)_i r_j / |r|⁵
            t1 = skew(inv3 @ self._dl[k])
            t2 = np.einsum('pqi,pqj->pij', c * (3.0 * inv3 / d2)[..., None], r)
            G[:, :, :, k] = self._K * (t1 - t2)
        d = np.linalg.norm(P[:, None, :] - self.positions[None], axis=-1)
        return B, G, np.all(d > self.exclusion_radius, axis=1)


def on_axis_loop_field(current_turns: float, radius: float, z) -> np.ndarray:
    """
    Return |B| on the axis of one thin loop at distance z from its centre.

    |B| = μ0 N I a² / (2 (a² + z²)^{3/2}).
    """
    z = np.asarray(z, dtype=float)
    return MU0 * current_turns * radius ** 2 / (2.0 * (radius ** 2 + z ** 2) ** 1.5)
