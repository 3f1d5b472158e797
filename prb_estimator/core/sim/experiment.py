"""
The scripted experiment of the demo, like the paper's Sec. 4.3.

A sequence of field (and force) commands at the magnet that sweeps the field direction and the
gradient within the ranges of the paper's Table 2 (fields of a few to ~15 mT, forces of some mN).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Step:
    index: int
    field: np.ndarray        # T, world
    force: np.ndarray        # N, world (force wanted on the magnet)


def paper_sequence(n: int = 169, b_min: float = 0.004, b_max: float = 0.010,
                   force_max: float = 0.003, turns: float = 2.0) -> list[Step]:
    """
    Return the experiment's n steps.

    The field direction spirals around the manipulator's axis (x) while its tilt from that axis
    swings between 40° and 140°; the magnitude and a force command vary slowly.

    The defaults keep the moment |μ × B| within Table 2's range (about ±1.7 N·mm) and the currents
    within the default coils' 20 A for the tip directions this sequence produces: a command the
    coils cannot make would be scaled down by the coil node and couple to the tracked tip pose.
    """
    if n < 1:
        raise ValueError('the experiment needs at least one step')
    u = np.linspace(0.0, 1.0, n)
    beta = 2 * np.pi * turns * u                      # around x
    alpha = np.deg2rad(90 + 50 * np.sin(2 * np.pi * 1.5 * u))   # tilt from x
    b = b_min + (b_max - b_min) * 0.5 * (1 - np.cos(2 * np.pi * 3 * u))
    fields = b[:,
               None] * np.stack([np.cos(alpha), np.sin(alpha) * np.cos(beta),
                                 np.sin(alpha) * np.sin(beta)], 1)
    f = force_max * np.sin(2 * np.pi * 2 * u)
    forces = np.stack([0.3 * f, f * np.cos(3 * beta), f * np.sin(3 * beta)], 1)
    return [Step(k, fields[k], forces[k]) for k in range(n)]


def calibration_sequence(n: int = 24, b_min: float = 0.003, b_max: float = 0.009,
                         force_max: float = 0.002) -> list[Step]:
    """
    Return the calibration run's field sweep (`prb calibrate`).

    The n steps, different from the experiment's (phase-shifted, one turn, a faster tilt swing),
    that load the fixtures in every direction, with a zero-field step first (the magnet's weight
    alone: the mass against the stiffness).
    """
    if n < 2:
        raise ValueError('the calibration run needs at least two steps')
    u = np.linspace(0.0, 1.0, n - 1)
    beta = 2 * np.pi * u + 0.7
    alpha = np.deg2rad(90 + 45 * np.sin(2 * np.pi * 2.5 * u))
    b = b_min + (b_max - b_min) * 0.5 * (1 - np.cos(2 * np.pi * 2 * u))
    fields = b[:,
               None] * np.stack([np.cos(alpha), np.sin(alpha) * np.cos(beta),
                                 np.sin(alpha) * np.sin(beta)], 1)
    f = force_max * np.sin(2 * np.pi * 1.5 * u + 0.4)
    forces = np.stack([0.3 * f, f * np.cos(2 * beta), f * np.sin(2 * beta)], 1)
    return [Step(0, np.zeros(3), np.zeros(3))] + [Step(k + 1, fields[k], forces[k])
                                                  for k in range(n - 1)]
