"""The result every force estimator returns: contact forces, tip load and shape."""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass
class Estimate:
    # (n_contacts, 3) N, force each fixture exerts on the manipulator
    contact_forces: np.ndarray
    tip_position: np.ndarray
    tip_rotation: np.ndarray
    joint_positions: np.ndarray     # every PRB joint, base to tip
    shape_points: np.ndarray        # (N, 3)
    shape_frames: np.ndarray        # (N, 3, 3)
    tip_force: np.ndarray           # applied tip load (magnetic + weight, or given)
    tip_moment: np.ndarray
    converged: bool
    residual: float
    iterations: int
    solve_time: float
    message: str = ''
    theta: np.ndarray = field(default=None, repr=False)
    # (N + 1, 4) x, y, z, w: the tip rotation's quaternion, then every shape frame's (the tip
    # pose's and the path's; None: the messages compute them from the rotations)
    shape_quaternions: np.ndarray = field(default=None, repr=False)
