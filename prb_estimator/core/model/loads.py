"""
Loads on a PRB chain: known forces and moments, the magnetic tip, fixtures, the tube's weight.

Known loads act fixed in space at the load points (the segment ends). The magnetic tip load
(Eqs. 25–28) follows the tip: μ = |μ| R_tip d, F = Gᵀ μ + m g, M = μ × B. Beyond the
paper's model, the magnet may be a rigid body of finite length over the chain's end, its centre
`offset` h beyond the tip along the tip axis x: its force and weight act there (a tip moment
h x × F), and the field there is B + (h − e) G x when B, G were evaluated `field_offset` e beyond
the tip (the coil node evaluates them at the tracked tube end). A fixture holds a load point in
two lateral directions (Sec. 4.3). The tube's own weight may be given as forces fixed in space at
the joint points (`Loads.point_forces`: half of every rigid link's weight at each of its ends,
which is exact for a rigid link's torques).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from prb_estimator.core.model.chain import Chain
from prb_estimator.core.screw import cross


# a fixture's default held directions: the base frame's y and z (it slides along x)
HELD_YZ = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]])


@dataclass
class MagneticTip:
    """
    Field B (T) and gradient G[i][j] = ∂B_i/∂x_j (T/m) at the magnet, in the chain's base frame.

    Dipole |μ| (A·m²) along `direction` (a unit vector in the tip frame: the tip x axis unless the
    magnet is mounted tilted, as `prb calibrate` estimates); magnet mass (kg) under gravity g
    (m/s², base frame). A finite magnet: its centre `offset` (m) beyond the tip along the tip x
    axis, where its force and weight act; B and G given at `field_offset` (m) beyond the tip (the
    field at the centre is B + (offset − field_offset) G x_tip, a linear field).
    """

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
        """
        (μ, F, M) for tip frames (B, 3, 3), the wrench at the tip.

        B, G broadcast (3,) / (B, 3).
        """
        mu = self.dipole_moment * tip_frame.dot(np.asarray(self.direction, dtype=float))
        B = self.centre_field(tip_frame)
        G = np.broadcast_to(self.gradient, mu.shape[:-1] + (3, 3))
        # Eq. 25, 27
        F = np.einsum('...l,...lk->...k', mu, G) + self.mass * np.asarray(self.gravity)
        # Eq. 26, 28
        M = cross(mu, B)
        if self.offset:
            M = M + float(self.offset) * cross(tip_frame[..., :, 0], F)     # F acts at the centre
        return mu, F, M


@dataclass
class Fixture:
    """
    A lateral displacement constraint at the end of segment `point` (0-based load point).

    The manipulator passes through `position` in the two `held` directions (3, 2).
    """

    point: int
    position: np.ndarray
    held: np.ndarray = field(default_factory=HELD_YZ.copy)


@dataclass
class Loads:
    """
    Known loads fixed in space at the load points, (B, n_seg, 3) or (n_seg, 3).

    A magnetic tip; fixtures; forces fixed in space at every joint point (n_pts, 3), one case (the
    tube's weight: :func:`link_weights`).
    """

    forces: np.ndarray | None = None
    moments: np.ndarray | None = None
    magnet: MagneticTip | None = None
    fixtures: list = field(default_factory=list)
    point_forces: np.ndarray | None = None

    def batch_size(self) -> int:
        """Return the number of cases the batched arrays hold (1 when nothing is batched)."""
        pairs = [(self.forces, 3), (self.moments, 3)] + [(f.position, 2) for f in self.fixtures]
        if self.magnet is not None:
            pairs += [(self.magnet.field, 2), (self.magnet.gradient, 3)]
        return max(
            (np.shape(a)[0] for a, nd in pairs if a is not None and array_ndim(a) == nd), default=1
        )

    def take(self, rows) -> 'Loads':
        """Return the cases `rows` of batched loads (arrays with a leading batch dimension)."""
        def sel(a, ndim):
            return a if a is None or np.ndim(a) < ndim else np.asarray(a)[rows]
        mag = None
        if self.magnet is not None:
            m = self.magnet
            mag = MagneticTip(
                sel(m.field, 2),
                sel(m.gradient, 3),
                m.dipole_moment,
                m.mass,
                m.gravity,
                m.direction,
                m.offset,
                m.field_offset,
            )
        return Loads(
            sel(self.forces, 3),
            sel(self.moments, 3),
            mag,
            [Fixture(f.point, sel(f.position, 2), f.held) for f in self.fixtures],
            self.point_forces,
        )

    def scaled(self, alpha: float, straight_points: np.ndarray) -> 'Loads':
        """Return loads × α, fixture targets moved from the straight shape (continuation)."""
        mag = None
        if self.magnet is not None:
            m = self.magnet
            mag = MagneticTip(
                alpha * np.asarray(m.field),
                alpha * np.asarray(m.gradient),
                m.dipole_moment,
                alpha * m.mass,
                m.gravity,
                m.direction,
                m.offset,
                m.field_offset,
            )
        fx = [
            Fixture(
                f.point,
                (1 - alpha) * straight_points[f.point] + alpha * np.asarray(f.position),
                f.held,
            )
            for f in self.fixtures
        ]
        return Loads(None if self.forces is None else alpha * np.asarray(self.forces),
                     None if self.moments is None else alpha * np.asarray(self.moments), mag, fx,
                     None if self.point_forces is None else alpha * np.asarray(self.point_forces))


def array_ndim(a) -> int:
    # (np.ndim is a Python call per array)
    return a.ndim if isinstance(a, np.ndarray) else np.ndim(a)


def link_weights(chain: Chain, linear_density: float, gravity) -> np.ndarray | None:
    """
    Return the tube's own weight as forces at the joint points (n_pts, 3).

    Each rigid link of length l carries ρ l g, half at each of its ends (its torque about any
    proximal joint is exactly that of the weight at the link's centre). None for ρ = 0.
    """
    rho = float(linear_density)
    if not (math.isfinite(rho) and rho >= 0):
        raise ValueError(f'linear density must be finite and ≥ 0, got {linear_density}')
    if rho == 0.0:
        return None
    w = np.zeros(chain.link_len.size + 1)
    w[:-1] += 0.5 * chain.link_len
    w[1:] += 0.5 * chain.link_len
    return rho * w[:, None] * np.asarray(gravity, dtype=float)[None, :]
