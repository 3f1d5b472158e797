"""The manipulator model from estimator-style parameter values (PRB set, rod, contacts, magnet,
gravity in world), shared by the estimator session and tip_controller_node. The estimation
itself is :mod:`prb_estimator.session`."""
from __future__ import annotations

import numpy as np

from prb_estimator.estimator import ManipulatorConfig, dipole_direction
from prb_estimator.frames import BASE_FRAME, WORLD_FRAME, BasePose  # noqa: F401 (re-exported)
from prb_estimator.model.params import RodSpec, prb_from_values as params_from_values  # noqa: F401


def config_from_values(values: dict, base: BasePose) -> ManipulatorConfig:
    """ManipulatorConfig from the estimator's parameters (gravity is given in world)."""
    rod = RodSpec(float(values['length']), float(values['youngs_modulus']), float(values['second_moment']))
    g_world = np.asarray(values['gravity'], dtype=float)
    if g_world.shape != (3,) or not np.all(np.isfinite(g_world)):
        raise ValueError('gravity must be three finite values (m/s², world)')
    return ManipulatorConfig(rod=rod, params=params_from_values(values),
                             contact_arc_lengths=tuple(float(s) for s in values['contact_arc_lengths']),
                             dipole_moment=float(values['dipole_moment']), magnet_mass=float(values['magnet_mass']),
                             gravity=tuple(base.vector_to_base(g_world, WORLD_FRAME)),
                             shape_points=int(values['shape_points']),
                             dipole_direction=dipole_direction(*_tilt(values.get('dipole_tilt', (0.0, 0.0)))))


def _tilt(tilt) -> tuple:
    t = np.asarray(tilt, dtype=float)
    if t.shape != (2,) or not np.all(np.isfinite(t)):
        raise ValueError('dipole_tilt must be two finite angles (rad)')
    return float(t[0]), float(t[1])
