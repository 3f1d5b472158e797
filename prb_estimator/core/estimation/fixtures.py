"""The manipulator (ManipulatorConfig, also from node parameter values) and the paper's estimate:
contact forces and shape from known fixture positions (Sec. 4.3), without ROS.

The manipulator of length L is cut at the fixtures' arc lengths into segments (Fig. 2a); each
segment is a PRB with the same dimensionless parameters. Inputs are in the `prb_base` frame
(the estimator session converts from `world`). Forces from a tracked shape instead of fixture
positions: :mod:`prb_estimator.core.estimation.tracked_shape`; both at once: :mod:`prb_estimator.core.estimation.fused`.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from prb_estimator.core.model.chain import Chain
from prb_estimator.core.model.loads import Fixture, Loads, MagneticTip, link_weights
from prb_estimator.core.model.solvers import SolverOptions, WarmSolver, solve
from prb_estimator.core.estimation.frames import WORLD_FRAME, BasePose
from prb_estimator.core.model import catheter
from prb_estimator.core.model.params import PRBParams, RodSpec, prb_from_values
from prb_estimator.core.model.shape import ChainShape, chord_knots, shape_poses

HELD_YZ = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]])


def dipole_direction(tilt_y: float, tilt_z: float) -> tuple:
    """Unit dipole axis in the tip frame tilted from the tip x axis by t_y about y, then t_z
    about the new z: d = R_y(t_y) R_z(t_z) e1 (the tilt `prb calibrate` estimates)."""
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
    dipole_direction: tuple = (1.0, 0.0, 0.0)   # unit dipole axis in the tip frame (tilt from `prb calibrate`)
    # beyond the paper (issue 15; 0 = the paper's model): the magnet a rigid body of this length
    # over the end of the tube (the PRB models the flexible length L − magnet_length; the magnet's
    # force and weight act at its centre; field and gradient are given at the tube's end, where the
    # tracker's tip pose puts them), and the tube's own weight per length (kg/m) as link weights
    magnet_length: float = 0.0          # m
    tube_linear_density: float = 0.0    # kg/m

    def __post_init__(self):
        s = np.asarray(self.contact_arc_lengths, dtype=float)
        if s.size and (np.any(~np.isfinite(s)) or np.any(np.diff(s) <= 0) or s[0] <= 0
                       or s[-1] >= self.rod.length):
            raise ValueError(f'contact arc lengths must increase strictly within (0, L = {self.rod.length}), '
                             f'got {s.tolist()}')
        for name in ('magnet_length', 'tube_linear_density'):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f'{name} must be finite and ≥ 0, got {v}')
        flex = self.rod.length - self.magnet_length
        if s.size and s[-1] >= flex or not flex > 0.5 * self.rod.length:
            raise ValueError(f'magnet_length {self.magnet_length} m leaves a flexible tube of {flex} m: it must '
                             f'exceed L/2 and hold every fixture')
        if self.shape_points < 25:
            raise ValueError('shape_points must be at least 25')
        d = np.asarray(self.dipole_direction, dtype=float)
        if d.shape != (3,) or not np.all(np.isfinite(d)) or abs(np.linalg.norm(d) - 1.0) > 1e-6:
            raise ValueError(f'dipole_direction must be a unit 3-vector in the tip frame, got {d.tolist()}')

    @property
    def segment_lengths(self) -> np.ndarray:
        """The PRB segments: cut at the fixtures, up to the flexible tube's end (L − magnet_length)."""
        s = np.concatenate([[0.0], np.asarray(self.contact_arc_lengths, dtype=float),
                            [self.rod.length - self.magnet_length]])
        return np.diff(s)

    def magnet(self, field, gradient) -> MagneticTip:
        """The magnetic tip load for B (3,) and G (3, 3) measured at the tube's end (prb_base)."""
        return MagneticTip(np.asarray(field, dtype=float), np.asarray(gradient, dtype=float), self.dipole_moment,
                           self.magnet_mass, np.asarray(self.gravity, dtype=float), self.dipole_direction,
                           offset=0.5 * self.magnet_length, field_offset=self.magnet_length)

    def tube_weight(self, chain: Chain) -> np.ndarray | None:
        """The tube's weight at the chain's joint points (None when tube_linear_density is 0)."""
        return link_weights(chain, self.tube_linear_density, self.gravity)

    def tube_end(self, tip: np.ndarray, tip_rotation: np.ndarray) -> np.ndarray:
        """The tube's end (the magnet's far end) from the chain's tip and its frame."""
        return np.asarray(tip) + self.magnet_length * np.asarray(tip_rotation)[..., :, 0]

    def shape_knots(self, joints: np.ndarray, tip_rotation: np.ndarray, end: np.ndarray | None = None) -> np.ndarray:
        """The points the shape's spline passes through: the PRB joints, then the tube's end
        (`end`: tube_end of these joints when the caller has it)."""
        if not self.magnet_length:
            return joints
        return np.concatenate([joints, (self.tube_end(joints[-1], tip_rotation) if end is None else end)[None]])


@dataclass
class Estimate:
    contact_forces: np.ndarray      # (n_contacts, 3) N, force each fixture exerts on the manipulator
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


class FixtureForceEstimator:
    """Warm-started estimates for one manipulator configuration."""

    def __init__(self, config: ManipulatorConfig, options: SolverOptions | None = None):
        self.config = config
        self.chain = Chain(config.params, config.segment_lengths, config.rod.EI)
        self._weight = config.tube_weight(self.chain)
        self.solver = WarmSolver(self.chain, options)
        self._shape = None          # ChainShape of this chain, from its first estimate's joints
        self._kept_fixtures = None  # (the contacts tuple, its Fixtures)
        self._no_loads = np.zeros((self.chain.n_seg, 3))
        self._no_loads.flags.writeable = False      # shared by every field's Loads: read-only

    def shape(self, points: np.ndarray):
        """shape_poses of this chain's spline points (ManipulatorConfig.shape_knots: the joints and
        the tube's end), as (points, frames): on operators kept from the first estimate (the
        chord lengths between these points are the chain's own links, so the knots never change)."""
        if self._shape is None:
            kept, knots = chord_knots(points)
            if len(kept) < len(points):         # a zero-length link (or tube): shape_poses drops the repeat
                return shape_poses(points, self.config.shape_points, self.chain.base_rotation)
            self._shape = ChainShape(knots, self.config.shape_points, self.chain.base_rotation)
        return self._shape(points)

    def loads(self, contacts=(), tip_force=None, tip_moment=None, field=None, gradient=None) -> Loads:
        """Build the loads. contacts: fixture positions (n, 3) or (position, held (3, 2)) pairs in
        base-to-tip order, one per contact arc length. Either tip_force/tip_moment or field (and
        gradient) for the magnetic tip."""
        cfg, m = self.config, self.chain.n_seg
        fixtures = self._fixtures(contacts)
        F = Mo = self._no_loads             # the magnetic tip: no other load at the load points
        magnet = None
        if field is not None:
            B = np.asarray(field, dtype=float)
            G = np.zeros((3, 3)) if gradient is None else np.asarray(gradient, dtype=float)
            if B.shape != (3,) or G.shape != (3, 3) or not (np.isfinite(B).all() and np.isfinite(G).all()):
                raise ValueError('field must be 3 finite values and gradient 3×3 finite values')
            magnet = cfg.magnet(B, G)
        else:
            F, Mo = np.zeros((m, 3)), np.zeros((m, 3))
            F[-1] = 0.0 if tip_force is None else np.asarray(tip_force, dtype=float)
            Mo[-1] = 0.0 if tip_moment is None else np.asarray(tip_moment, dtype=float)
            if not (np.all(np.isfinite(F)) and np.all(np.isfinite(Mo))):
                raise ValueError('tip force and moment must be finite')
        return Loads(forces=F, moments=Mo, magnet=magnet, fixtures=fixtures, point_forces=self._weight)

    def _fixtures(self, contacts) -> list:
        """Checked Fixtures of `contacts`. Those of a tuple are kept while the caller passes that same
        tuple again (the session holds one tuple per constraints message and every field reuses
        it); a list is checked on every call (it may have been changed in place)."""
        kept = self._kept_fixtures
        if kept is not None and kept[0] is contacts:
            return kept[1]
        cfg = self.config
        items = list(contacts)
        if len(items) != len(cfg.contact_arc_lengths):
            raise ValueError(f'{len(items)} fixture position(s) for {len(cfg.contact_arc_lengths)} '
                             'contact arc length(s)')
        fixtures = []
        for k, c in enumerate(items):
            pos, held = c if isinstance(c, tuple) and len(c) == 2 else (c, HELD_YZ)
            pos, held = np.array(pos, dtype=float), np.array(held, dtype=float)
            if pos.shape != (3,) or not np.all(np.isfinite(pos)) or held.shape != (3, 2) or not np.all(np.isfinite(held)):
                raise ValueError(f'fixture {k + 1}: position must be 3 finite values and held directions (3, 2)')
            if np.linalg.norm(pos) > cfg.contact_arc_lengths[k] * (1 + 1e-9):
                raise ValueError(f'fixture {k + 1} at {pos.tolist()} is farther from the base than its arc '
                                 f'length {cfg.contact_arc_lengths[k]} m: unreachable')
            fixtures.append(Fixture(k, pos, held))
        self._kept_fixtures = (contacts, fixtures) if isinstance(contacts, tuple) else None
        return fixtures

    def estimate(self, contacts=(), tip_force=None, tip_moment=None, field=None, gradient=None,
                 warm: bool = True) -> Estimate:
        loads = self.loads(contacts, tip_force, tip_moment, field, gradient)
        if not warm:
            self.solver.reset()
        sol = self.solver.solve(loads)
        return self._estimate(sol)

    def _estimate(self, sol) -> Estimate:
        kin, cfg = sol.kin, self.config
        joints = kin.joints[0]
        converged = bool(sol.converged[0])
        tip_rotation = kin.tip_frame[0]
        end = cfg.tube_end(joints[-1], tip_rotation)
        P, R = self.shape(cfg.shape_knots(joints, tip_rotation, end)) if converged else \
            (np.full((cfg.shape_points, 3), np.nan), np.full((cfg.shape_points, 3, 3), np.nan))
        return Estimate(contact_forces=sol.reactions[0], tip_position=end, tip_rotation=tip_rotation,
                        joint_positions=joints, shape_points=P, shape_frames=R, tip_force=sol.tip_force[0],
                        tip_moment=sol.tip_moment[0], converged=converged, residual=float(sol.residual[0]),
                        iterations=int(sol.iterations), solve_time=float(sol.solve_time), message=sol.message,
                        theta=sol.theta[0])


def solve_tip_loads(params: PRBParams, rod: RodSpec, forces: np.ndarray, moments: np.ndarray,
                    options: SolverOptions | None = None):
    """One clamped segment under a batch of tip loads (B, 3) each: returns the batched Solution."""
    forces, moments = np.atleast_2d(forces).astype(float), np.atleast_2d(moments).astype(float)
    chain = Chain(params, [rod.length], rod.EI)
    return solve(chain, Loads(forces=forces[:, None, :], moments=moments[:, None, :]), options=options)


def config_from_values(values: dict, base: BasePose) -> ManipulatorConfig:
    """ManipulatorConfig from the estimator's parameters (gravity is given in world)."""
    rod = RodSpec(float(values['length']), float(values['youngs_modulus']), float(values['second_moment']))
    g_world = np.asarray(values['gravity'], dtype=float)
    if g_world.shape != (3,) or not np.all(np.isfinite(g_world)):
        raise ValueError('gravity must be three finite values (m/s², world)')
    return ManipulatorConfig(rod=rod, params=prb_from_values(values),
                             contact_arc_lengths=tuple(float(s) for s in values['contact_arc_lengths']),
                             dipole_moment=float(values['dipole_moment']), magnet_mass=float(values['magnet_mass']),
                             gravity=tuple(base.vector_to_base(g_world, WORLD_FRAME)),
                             shape_points=int(values['shape_points']),
                             dipole_direction=dipole_direction(*_tilt(values.get('dipole_tilt', (0.0, 0.0)))),
                             magnet_length=float(values.get('magnet_length', 0.0)),
                             tube_linear_density=float(values.get('tube_linear_density', 0.0)))


def _tilt(tilt) -> tuple:
    t = np.asarray(tilt, dtype=float)
    if t.shape != (2,) or not np.all(np.isfinite(t)):
        raise ValueError('dipole_tilt must be two finite angles (rad)')
    return float(t[0]), float(t[1])
