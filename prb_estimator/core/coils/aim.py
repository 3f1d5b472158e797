"""
The magnet pose the coil currents aim at, following the tracked tip.

The currents make the commanded field (and force) at a magnet pose, and the magnet moves with the
field they make. Aiming at each tracked pose is thus a fixed-point iteration p ← f(p), f the
magnet's equilibrium pose under the currents for the command at p; it converges where f's slope
λ (along the motion) has |λ| < 1. Under a field command alone it does (|λ| ≤ 0.45 on the contact
demo's free tube and field sequence). Under a field and a zero-force command on the same tube,
λ is −1.5 to −1.9 at 6 mT: the zero-force currents are several times larger and their field at
the magnet turns fast with its position and direction, so aiming at each tracked pose swings the
currents by amperes at the camera rate and never settles. The relaxation

    p ← p + g (p_tracked − p),   d ← (d + g (d_tracked − d)) / |…|,   0 < g ≤ 1

has slope 1 − g + g λ; with one frame of tracking latency the loop p_(k+1) = (1 − g) p_k +
g f(p_(k−1)) converges for λ ≥ −1.9 at g = 0.3 (0.75 per frame at λ = −1.9, measured on the
free tube). g = 1 aims at every pose as it comes. The first tracked pose is taken whole (the
pose before it is the parameters' guess).

Deadbands: a pose within `deadband` (m) of the aim and turned less than `turn` (rad) from it
does not move it, so that tracker noise does not make the currents chatter.
"""
from __future__ import annotations

import math

import numpy as np


def check_gain(gain: float) -> float:
    """Return the aim's gain, or raise ValueError when it is not in (0, 1]."""
    g = float(gain)
    if not (0.0 < g <= 1.0):
        raise ValueError(f'tip_pose_gain must be in (0, 1], got {gain}')
    return g


class MagnetAim:
    """The aimed magnet pose (world): position (m) and unit dipole direction."""

    def __init__(self, position, direction):
        self.position = np.asarray(position, dtype=float).copy()
        d = np.asarray(direction, dtype=float)
        self.direction = d / np.linalg.norm(d)
        self.used = 0               # tracked poses that moved the aim
        self.held = 0               # tracked poses within the deadbands

    def follow(self, position, direction, deadband: float = 0.0, turn: float = 0.0,
               gain: float = 1.0) -> bool:
        """Move the aim towards a tracked pose; return whether it moved (see the module)."""
        g = check_gain(gain)
        p = np.asarray(position, dtype=float)
        d = np.asarray(direction, dtype=float)
        d = d / np.linalg.norm(d)
        if self.used == 0:          # the first pose: the parameters' guess replaced whole
            g = 1.0
        elif (deadband or turn) and (np.linalg.norm(p - self.position) <= deadband
                                     and float(d @ self.direction) >= math.cos(turn)):
            self.held += 1
            return False
        self.used += 1
        self.position = self.position + g * (p - self.position)
        blend = self.direction + g * (d - self.direction)
        n = float(np.linalg.norm(blend))
        self.direction = blend / n if n > 1e-9 else d      # (opposite: take the tracked one)
        return True
