"""The live estimation step without ROS: the one code path shared by estimator_node and the
offline bag replay (the robot_localization pattern: a pure filter inside a thin node).

Inputs arrive as numpy values with their frame names; the frame `world` is converted into
`prb_base` with the base pose. Every input is validated: a bad one raises :class:`InputError`
with a reason and leaves the state untouched, so nothing wrong is ever estimated from it.
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

import numpy as np

from prb_estimator.estimator import Estimate, ManipulatorConfig, ShapeEstimator, dipole_direction
from prb_estimator.fused import ContactMeasurement, FusedEstimator, Measurements
from prb_estimator.model.equilibrium import SolverOptions
from prb_estimator.model.params import RodSpec, prb_from_values as params_from_values  # noqa: F401
from prb_estimator.shape_fit import ShapeForceEstimator

BASE_FRAME, WORLD_FRAME = 'prb_base', 'world'


class InputError(ValueError):
    """An input that must not be used; the message says why."""


@dataclass
class BasePose:
    """Pose of prb_base in world: x_world = R x_base + p."""

    position: np.ndarray = field(default_factory=lambda: np.zeros(3))
    rotation: np.ndarray = field(default_factory=lambda: np.eye(3))

    @staticmethod
    def _in_world(frame: str) -> bool:
        """True for `world`, False for `prb_base`; InputError for any other frame."""
        if frame in (BASE_FRAME, WORLD_FRAME):
            return frame == WORLD_FRAME
        raise InputError(f'unknown frame {frame!r} (expected {WORLD_FRAME!r} or {BASE_FRAME!r})')

    def vector_to_base(self, v, frame: str) -> np.ndarray:
        v = np.asarray(v, dtype=float)
        return self.rotation.T @ v if self._in_world(frame) else v

    def gradient_to_base(self, G, frame: str) -> np.ndarray:
        """∂B/∂x transforms as Rᵀ G R between frames."""
        G = np.asarray(G, dtype=float)
        return self.rotation.T @ G @ self.rotation if self._in_world(frame) else G

    def point_to_base(self, p, frame: str) -> np.ndarray:
        p = np.asarray(p, dtype=float)
        return self.rotation.T @ (p - self.position) if self._in_world(frame) else p

    def rotation_to_base(self, R, frame: str) -> np.ndarray:
        R = np.asarray(R, dtype=float)
        return self.rotation.T @ R if self._in_world(frame) else R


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



class LiveEstimator:
    """Holds the latest gradient and constraints; turns each field into an estimate."""

    MODES = ('constraints', 'tracked_shape', 'fused')

    def __init__(self, config: ManipulatorConfig, base: BasePose | None = None,
                 options: SolverOptions | None = None, mode: str = 'constraints',
                 constraint_sigma: float = 0.2e-3, shape_sigma: float = 0.1e-3):
        if mode not in self.MODES:
            raise ValueError(f'mode must be one of {self.MODES}, got {mode!r}')
        for name, v in (('constraint_sigma', constraint_sigma), ('shape_sigma', shape_sigma)):
            if not (math.isfinite(v) and v >= 0) or (name == 'shape_sigma' and v == 0):
                raise ValueError(f'{name} must be finite and {"positive" if name == "shape_sigma" else "≥ 0"} (m), got {v}')
        self.base = base or BasePose()
        self.options = options
        self.mode = mode
        self.constraint_sigma, self.shape_sigma = float(constraint_sigma), float(shape_sigma)
        self.tracked = None          # measured shape (n, 3) in prb_base (tracked_shape mode)
        self.configure(config)
        self.gradient = np.zeros((3, 3))
        self.gradient_received = False
        self.constraints = None      # list of (position, held (3, 2)) in prb_base, or None before any
        self.last: Estimate | None = None

    def configure(self, config: ManipulatorConfig) -> None:
        """New model parameters (applied between estimates; the warm start restarts)."""
        self.config = config
        self.estimator = ShapeEstimator(config, self.options)
        self._no_fixture = None
        self.shape_fit = None
        self.fused = None
        if self.mode == 'tracked_shape':
            self.shape_fit = ShapeForceEstimator(config, self.options)
        elif self.mode == 'fused':
            self.fused = FusedEstimator(config, self.options)

    def set_gradient(self, G, frame: str) -> None:
        G = np.asarray(G, dtype=float)
        if G.shape != (3, 3) or not np.all(np.isfinite(G)):
            raise InputError('field_gradient must be nine finite values')
        self.gradient = self.base.gradient_to_base(G, frame)
        self.gradient_received = True

    def set_constraints(self, positions, rotations, frame: str) -> None:
        """One pose per fixture (base to tip): position = the held point, the pose's y and z axes
        are the held directions (x slides)."""
        P = np.asarray(positions, dtype=float).reshape(-1, 3)
        R = np.asarray(rotations, dtype=float).reshape(-1, 3, 3)
        if not (np.all(np.isfinite(P)) and np.all(np.isfinite(R))):
            raise InputError('constraints contain NaN or infinite values')
        n_arc = len(self.config.contact_arc_lengths)
        if len(P) and len(P) != n_arc:
            raise InputError(f'constraints hold {len(P)} fixture(s) but contact_arc_lengths has {n_arc}')
        out = []
        for k, (p, r) in enumerate(zip(P, R)):
            pb, rb = self.base.point_to_base(p, frame), self.base.rotation_to_base(r, frame)
            s = self.config.contact_arc_lengths[k]
            if np.linalg.norm(pb) > s:
                raise InputError(f'fixture {k + 1} at {np.round(pb, 5).tolist()} m is farther from the base than '
                                 f'its arc length {s} m: unreachable')
            out.append((pb, rb[:, 1:3].copy()))
        self.constraints = out

    def set_tracked_shape(self, points, frame: str) -> None:
        """The measured centreline (base to tip), for the tracked_shape and fused modes; None
        forgets it (a stale shape is not used)."""
        if points is None:
            self.tracked = None
            return
        P = np.asarray(points, dtype=float).reshape(-1, 3)
        if len(P) < 5 or not np.all(np.isfinite(P)):
            raise InputError('tracked shape needs at least 5 finite points')
        self.tracked = np.stack([self.base.point_to_base(p, frame) for p in P])

    @property
    def ready(self) -> tuple[bool, str]:
        if self.mode == 'tracked_shape':
            return (True, '') if self.tracked is not None else (False, 'waiting for tracker/shape')
        if self.mode == 'fused' and self.config.contact_arc_lengths and self.constraints is None \
                and self.tracked is None:
            return False, 'waiting for constraints or tracker/shape'
        if self.mode == 'fused':
            return True, ''
        if self.config.contact_arc_lengths and self.constraints is None:
            return False, 'waiting for constraints'
        return True, ''

    def on_field(self, B, frame: str) -> Estimate:
        """Estimate for one field message; raises InputError for bad input or when not ready, and
        returns an Estimate whose `converged` must be checked before publishing."""
        B = np.asarray(B, dtype=float)
        if B.shape != (3,) or not np.all(np.isfinite(B)):
            raise InputError('field is NaN or infinite')
        ok, why = self.ready
        if not ok:
            raise InputError(why)
        Bb = self.base.vector_to_base(B, frame)
        constraints, G = self.constraints, self.gradient      # one snapshot per estimate
        if self.mode == 'tracked_shape':
            est = self.shape_fit.estimate(self.tracked, Bb, G)
        elif self.mode == 'fused' and constraints != []:      # [] = no fixture in place: free below
            est = self.fused.estimate(self.measurements(Bb, G, constraints, self.tracked))
        elif constraints:
            est = self.estimator.estimate(constraints, field=Bb, gradient=G)
        else:
            est = self._free_estimator().estimate([], field=Bb, gradient=G)
        if est.converged:
            self.last = est
        return est

    def measurements(self, B, G, constraints, tracked) -> Measurements:
        """The fused problem's inputs (prb_base): fixtures with `constraint_sigma` (positions
        unknown when no constraints arrived, or the array is empty), the tracked shape with
        `shape_sigma` when there is one."""
        nc = len(self.config.contact_arc_lengths)
        if constraints:
            contacts = [ContactMeasurement(p, self.constraint_sigma, h) for p, h in constraints]
        else:
            contacts = [ContactMeasurement(None, 0.0) for _ in range(nc)]
        if not constraints and tracked is None and nc:
            raise InputError('fused mode without constraints needs tracker/shape')
        return Measurements(B, G, contacts, tracked, self.shape_sigma if tracked is not None else 0.0)

    def _free_estimator(self) -> ShapeEstimator:
        """No fixture in place (an empty constraints array): one segment of the whole length."""
        if not self.config.contact_arc_lengths:
            return self.estimator
        if self._no_fixture is None:
            c = self.config
            self._no_fixture = ShapeEstimator(dataclasses.replace(c, contact_arc_lengths=()), self.options)
        return self._no_fixture


def finite_age(now: float, t: float | None) -> float:
    return math.inf if t is None else max(0.0, now - t)
