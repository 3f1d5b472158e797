"""
The two frames of docs/interfaces.md and the conversion between them (pure numpy).

`world` is the coil system's frame; `prb_base` the manipulator's clamp frame (x along the
undeformed axis). The pose of prb_base in world is a parameter ([x, y, z, qx, qy, qz, qw]):
x_world = R x_base + p. Conversions take single values or stacks (leading dimensions).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from prb_estimator.core.screw import quaternion_to_rotation

BASE_FRAME, WORLD_FRAME = 'prb_base', 'world'


class FrameError(ValueError):
    """An input in a frame other than `world` or `prb_base`."""


def pose7(values) -> tuple[np.ndarray, np.ndarray]:
    """Return (p (3,), R (3, 3)) of the parameter form [x, y, z, qx, qy, qz, qw]; or ValueError."""
    v = np.asarray(values, dtype=float)
    if v.shape != (7,):
        raise ValueError(f'a pose parameter has 7 values [x,y,z,qx,qy,qz,qw], got {v.size}')
    return v[:3].copy(), quaternion_to_rotation(v[3:])


@dataclass(frozen=True)
class BasePose:
    """Pose of prb_base in world: x_world = R x_base + p."""

    position: np.ndarray = field(default_factory=lambda: np.zeros(3))
    rotation: np.ndarray = field(default_factory=lambda: np.eye(3))

    @classmethod
    def from_pose7(cls, values) -> 'BasePose':
        return cls(*pose7(values))

    @staticmethod
    def _in_world(frame: str) -> bool:
        """Return True for `world`, False for `prb_base`; FrameError for any other frame."""
        if frame in (BASE_FRAME, WORLD_FRAME):
            return frame == WORLD_FRAME
        raise FrameError(f'unknown frame {frame!r} (expected {WORLD_FRAME!r} or {BASE_FRAME!r})')

    def vector_to_base(self, v, frame: str) -> np.ndarray:
        v = np.asarray(v, dtype=float)
        # Rᵀ v, row-wise (v: (3,) or (n, 3))
        return v.dot(self.rotation) if self._in_world(frame) else v

    def gradient_to_base(self, G, frame: str) -> np.ndarray:
        """∂B/∂x transforms as Rᵀ G R between frames."""
        G = np.asarray(G, dtype=float)
        return self.rotation.T @ G @ self.rotation if self._in_world(frame) else G

    def point_to_base(self, p, frame: str) -> np.ndarray:
        p = np.asarray(p, dtype=float)
        return (p - self.position) @ self.rotation if self._in_world(frame) else p

    def rotation_to_base(self, R, frame: str) -> np.ndarray:
        R = np.asarray(R, dtype=float)
        return self.rotation.T @ R if self._in_world(frame) else R
