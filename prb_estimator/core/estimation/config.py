"""
The manipulator's configuration: rod, PRB model, fixtures' arc lengths, magnet and tube weight.

The manipulator of length L is cut at the fixtures' arc lengths into segments (Fig. 2a); each
segment is a PRB with the same dimensionless parameters. :func:`config_from_values` builds the
configuration from estimator_node parameter values.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from prb_estimator.core.estimation.frames import WORLD_FRAME, BasePose
from prb_estimator.core.model import catheter
from prb_estimator.core.model.chain import Chain
from prb_estimator.core.model.loads import MagneticTip, link_weights
from prb_estimator.core.model.params import PRBParams, RodSpec, prb_from_values


def dipole_direction(tilt_y: float, tilt_z: float) -> tuple:
    """
    Return the unit dipole axis in the tip frame for the tilt (t_y, t_z).

    The axis is tilted from the tip x axis by t_y about y, then t_z about the new z:
    d = R_y(t_y) R_z(t_z) e1 (the tilt `prb calibrate` estimates).
    """
    cy, sy, cz, sz = math.cos(tilt_y), math.sin(tilt_y), math.cos(tilt_z), math.sin(tilt_z)
    return (cy * cz, sz, -sy * cz)


@dataclass
class ManipulatorConfig:
    rod: RodSpec
    params: PRBParams
    contact_arc_lengths: tuple = ()
    dipole_moment: float = catheter.DIPOLE_MOMENT   # A·m² (Sec. 4.1)
    magnet_mass: float = 0.0            # kg
    gravity: tuple = (0.0, 0.0, 0.0)    # m/s², prb_base frame
    shape_points: int = 25
    # unit dipole axis in the tip frame (tilt from `prb calibrate`)
    dipole_direction: tuple = (1.0, 0.0, 0.0)
    # beyond the paper (0 = the paper's model): the magnet a rigid body of this length
    # over the end of the tube (the PRB models the flexible length L − magnet_length; the magnet's
    # force and weight act at its centre; field and gradient are given at the tube's end, where the
    # tracker's tip pose puts them), and the tube's own weight per length (kg/m) as link weights
    magnet_length: float = 0.0          # m
    tube_linear_density: float = 0.0    # kg/m

    def __post_init__(self):
        s = np.asarray(self.contact_arc_lengths, dtype=float)
        if s.size and (np.any(~np.isfinite(s)) or np.any(np.diff(s) <= 0) or s[0] <= 0
                       or s[-1] >= self.rod.length):
            raise ValueError(
                f'contact arc lengths must increase strictly within (0, L = {self.rod.length}), '
                f'got {s.tolist()}'
            )
        for name in ('magnet_length', 'tube_linear_density'):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f'{name} must be finite and ≥ 0, got {v}')
        flex = self.rod.length - self.magnet_length
        if s.size and s[-1] >= flex or not flex > 0.5 * self.rod.length:
            raise ValueError(
                f'magnet_length {self.magnet_length} m leaves a flexible tube of {flex} m: '
                f'it must exceed L/2 and hold every fixture'
            )
        if self.shape_points < 25:
            raise ValueError('shape_points must be at least 25')
        d = np.asarray(self.dipole_direction, dtype=float)
        if d.shape != (3,) or not np.all(np.isfinite(d)) or abs(np.linalg.norm(d) - 1.0) > 1e-6:
            raise ValueError(
                f'dipole_direction must be a unit 3-vector in the tip frame, got {d.tolist()}'
            )

    @property
    def segment_lengths(self) -> np.ndarray:
        """
        Return the PRB segments.

        Cut at the fixtures, up to the flexible tube's end (L − magnet_length).
        """
        s = np.concatenate([[0.0], np.asarray(self.contact_arc_lengths, dtype=float),
                            [self.rod.length - self.magnet_length]])
        return np.diff(s)

    def magnet(self, field, gradient) -> MagneticTip:
        """Return the magnetic tip load for B (3,) and G (3, 3) at the tube's end (prb_base)."""
        return MagneticTip(
            np.asarray(field, dtype=float),
            np.asarray(gradient, dtype=float),
            self.dipole_moment,
            self.magnet_mass,
            np.asarray(self.gravity, dtype=float),
            self.dipole_direction,
            offset=0.5 * self.magnet_length,
            field_offset=self.magnet_length,
        )

    def tube_weight(self, chain: Chain) -> np.ndarray | None:
        """Return the tube's weight at the chain's joint points (None: tube_linear_density 0)."""
        return link_weights(chain, self.tube_linear_density, self.gravity)

    def tube_end(self, tip: np.ndarray, tip_rotation: np.ndarray) -> np.ndarray:
        """Return the tube's end (the magnet's far end) from the chain's tip and its frame."""
        return np.asarray(tip) + self.magnet_length * np.asarray(tip_rotation)[..., :, 0]

    def shape_knots(
        self, joints: np.ndarray, tip_rotation: np.ndarray, end: np.ndarray | None = None
    ) -> np.ndarray:
        """
        Return the points the shape's spline passes through.

        The PRB joints, then the tube's end (`end`: tube_end of these joints when the caller has
        it).
        """
        if not self.magnet_length:
            return joints
        return np.concatenate(
            [joints, (self.tube_end(joints[-1], tip_rotation) if end is None else end)[None]]
        )


def config_from_values(values: dict, base: BasePose) -> ManipulatorConfig:
    """Return the ManipulatorConfig from the estimator's parameters (gravity is given in world)."""
    rod = RodSpec(
        float(values['length']), float(values['youngs_modulus']), float(values['second_moment'])
    )
    g_world = np.asarray(values['gravity'], dtype=float)
    if g_world.shape != (3,) or not np.all(np.isfinite(g_world)):
        raise ValueError('gravity must be three finite values (m/s², world)')
    return ManipulatorConfig(
        rod=rod,
        params=prb_from_values(values),
        contact_arc_lengths=tuple(float(s) for s in values['contact_arc_lengths']),
        dipole_moment=float(values['dipole_moment']),
        magnet_mass=float(values['magnet_mass']),
        gravity=tuple(base.vector_to_base(g_world, WORLD_FRAME)),
        shape_points=int(values['shape_points']),
        dipole_direction=dipole_direction(*_tilt(values.get('dipole_tilt', (0.0, 0.0)))),
        magnet_length=float(values.get('magnet_length', 0.0)),
        tube_linear_density=float(values.get('tube_linear_density', 0.0)),
    )


def _tilt(tilt) -> tuple:
    t = np.asarray(tilt, dtype=float)
    if t.shape != (2,) or not np.all(np.isfinite(t)):
        raise ValueError('dipole_tilt must be two finite angles (rad)')
    return float(t[0]), float(t[1])
