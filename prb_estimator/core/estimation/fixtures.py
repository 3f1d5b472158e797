"""
The paper's estimate: contact forces and shape from known fixture positions (Sec. 4.3).

Inputs are in the `prb_base` frame (the estimator session converts from `world`). Forces from a
tracked shape instead of fixture positions: :mod:`prb_estimator.core.estimation.tracked_shape`;
both at once: :mod:`prb_estimator.core.estimation.fused`.
"""
from __future__ import annotations

import time

import numpy as np

from prb_estimator.core.estimation.config import ManipulatorConfig
from prb_estimator.core.estimation.estimate import Estimate
from prb_estimator.core.model.chain import Chain
from prb_estimator.core.model.loads import HELD_YZ, Fixture, Loads
from prb_estimator.core.model.shape import ChainShape, chord_knots, shape_poses
from prb_estimator.core.model.solvers import SolverOptions, WarmSolver


def unreachable(position, held, arc_length: float, k: int = 0) -> str | None:
    """
    Return why fixture k (0-based) cannot hold the tube at `arc_length`, or None.

    The fixture holds the tube only along its held directions (3, 2), the pose's y and z axes;
    the tube slides along x. So it is reachable when the held components of its position are
    within the arc length (the tube's point there is at most that far from the base), wherever
    the position lies along the free axis.
    """
    held_part = float(np.linalg.norm(np.asarray(held, dtype=float).T @ position))
    if held_part > arc_length * (1 + 1e-9):
        return (f'fixture {k + 1} at {np.round(position, 5).tolist()} m is {held_part:.5g} m from '
                f'the base across its free axis, more than its arc length {arc_length} m: '
                'unreachable')
    return None


class EstimateShape:
    """
    shape_poses of one chain's spline points as (points, frames), at the estimate's rate.

    The spline points are ManipulatorConfig.shape_knots: the joints and the tube's end. The
    operators (ChainShape) are kept from the first call: the chord lengths between these points
    are the chain's own links, so the knots never change.
    """

    def __init__(self, config: ManipulatorConfig, base_rotation: np.ndarray):
        self.config, self.base_rotation = config, base_rotation
        self._shape = None

    def __call__(self, points: np.ndarray):
        return self.poses(points)[:2]

    def poses(self, points: np.ndarray, tip_rotation: np.ndarray | None = None):
        """
        Return (points, frames, quaternions) of the spline, as ChainShape.poses.

        The quaternions (the tip rotation's, then every frame's) only with `tip_rotation`;
        None otherwise.
        """
        if self._shape is None:
            kept, knots = chord_knots(points)
            # a zero-length link (or tube): shape_poses drops the repeat
            if len(kept) < len(points):
                P, R = shape_poses(points, self.config.shape_points, self.base_rotation)
                return P, R, None
            self._shape = ChainShape(knots, self.config.shape_points, self.base_rotation)
        if tip_rotation is None:
            return (*self._shape(points), None)
        return self._shape.poses(points, tip_rotation)


class FixtureForceEstimator:
    """Warm-started estimates for one manipulator configuration."""

    def __init__(self, config: ManipulatorConfig, options: SolverOptions | None = None):
        self.config = config
        self.chain = Chain(config.params, config.segment_lengths, config.rod.EI)
        self._weight = config.tube_weight(self.chain)
        self.solver = WarmSolver(self.chain, options)
        self._shape = EstimateShape(config, self.chain.base_rotation)
        self._kept_fixtures = None  # (the contacts tuple, its Fixtures)
        # (its Fixtures, the compiled kernels' load arrays for them)
        self._kernel_fixtures = None
        self._no_loads = np.zeros((self.chain.n_seg, 3))
        self._no_loads.flags.writeable = False      # shared by every field's Loads: read-only

    def shape(self, points: np.ndarray):
        """Return shape_poses of this chain's spline points as (points, frames) (EstimateShape)."""
        return self._shape(points)

    def loads(
        self, contacts=(), tip_force=None, tip_moment=None, field=None, gradient=None
    ) -> Loads:
        """
        Build the loads.

        contacts: fixture positions (n, 3) or (position, held (3, 2)) pairs in base-to-tip order,
        one per contact arc length. Either tip_force/tip_moment or field (and gradient) for the
        magnetic tip.
        """
        cfg, m = self.config, self.chain.n_seg
        fixtures = self._fixtures(contacts)
        F = Mo = self._no_loads             # the magnetic tip: no other load at the load points
        magnet = None
        if field is not None:
            B = np.asarray(field, dtype=float)
            G = np.zeros((3, 3)) if gradient is None else np.asarray(gradient, dtype=float)
            if (
                B.shape != (3,)
                or G.shape != (3, 3)
                or not (np.isfinite(B).all() and np.isfinite(G).all())
            ):
                raise ValueError('field must be 3 finite values and gradient 3×3 finite values')
            magnet = cfg.magnet(B, G)
        else:
            F, Mo = np.zeros((m, 3)), np.zeros((m, 3))
            F[-1] = 0.0 if tip_force is None else np.asarray(tip_force, dtype=float)
            Mo[-1] = 0.0 if tip_moment is None else np.asarray(tip_moment, dtype=float)
            if not (np.all(np.isfinite(F)) and np.all(np.isfinite(Mo))):
                raise ValueError('tip force and moment must be finite')
        return Loads(
            forces=F, moments=Mo, magnet=magnet, fixtures=fixtures, point_forces=self._weight
        )

    def _fixtures(self, contacts) -> list:
        """
        Return the checked Fixtures of `contacts`.

        Those of a tuple are kept while the caller passes that same tuple again (the session holds
        one tuple per constraints message and every field reuses it); a list is checked on every
        call (it may have been changed in place).
        """
        kept = self._kept_fixtures
        if kept is not None and kept[0] is contacts:
            return kept[1]
        cfg = self.config
        items = list(contacts)
        if len(items) != len(cfg.contact_arc_lengths):
            raise ValueError(
                f'{len(items)} fixture position(s) for {len(cfg.contact_arc_lengths)} '
                'contact arc length(s)'
            )
        fixtures = []
        for k, c in enumerate(items):
            pos, held = c if isinstance(c, tuple) and len(c) == 2 else (c, HELD_YZ)
            pos, held = np.array(pos, dtype=float), np.array(held, dtype=float)
            if (
                pos.shape != (3,)
                or not np.all(np.isfinite(pos))
                or held.shape != (3, 2)
                or not np.all(np.isfinite(held))
            ):
                raise ValueError(
                    f'fixture {k + 1}: position must be 3 finite values and held directions (3, 2)'
                )
            why = unreachable(pos, held, cfg.contact_arc_lengths[k], k)
            if why:
                raise ValueError(why)
            fixtures.append(Fixture(k, pos, held))
        self._kept_fixtures = (contacts, fixtures) if isinstance(contacts, tuple) else None
        return fixtures

    def estimate(self, contacts=(), tip_force=None, tip_moment=None, field=None, gradient=None,
                 warm: bool = True) -> Estimate:
        if warm and field is not None and tip_force is None and tip_moment is None \
                and self.solver.kernels:
            est = self._estimate_compiled(contacts, field, gradient)
            if est is not None:
                return est
        loads = self.loads(contacts, tip_force, tip_moment, field, gradient)
        if not warm:
            self.solver.reset()
        sol = self.solver.solve(loads)
        return self._estimate(sol)

    def _estimate_compiled(self, contacts, field, gradient) -> Estimate | None:
        """
        Return the warm estimate of a field in one compiled call, or None (then the usual path).

        The loads go to the kernel as arrays (WarmSolver.solve_warm_compiled): the fixtures' kept
        once per contacts tuple, the magnet's from a template with this field and gradient; no
        Loads, Equilibrium or Solution is built.
        """
        t0 = time.perf_counter()
        fixtures = self._fixtures(contacts)
        B = np.asarray(field, dtype=float)
        G = np.zeros((3, 3)) if gradient is None else np.asarray(gradient, dtype=float)
        if B.shape != (3,) or G.shape != (3, 3) or not (np.isfinite(B).all()
                                                        and np.isfinite(G).all()):
            raise ValueError('field must be 3 finite values and gradient 3×3 finite values')
        kept = self._kernel_fixtures
        if kept is None or kept[0] is not fixtures:
            from prb_estimator.core.kernels import equilibrium as kernels
            npt = self.chain.link_len.size + 1
            W = (np.zeros((npt, 3)) if self._weight is None
                 else np.array(np.broadcast_to(self._weight, (npt, 3)), order='C'))
            zeros = np.zeros((self.chain.n_seg, 3))
            mag = kernels.magnet_vector(self.config.magnet(np.zeros(3), np.zeros((3, 3))))
            kept = self._kernel_fixtures = (fixtures, zeros, zeros.copy(),
                                            kernels.fixture_arrays(fixtures), mag, W)
        _, F0, M0, fix, template, W = kept
        mag = template.copy()
        mag[1:4] = B
        mag[4:13] = G.reshape(9)
        out = self.solver.solve_warm_compiled((F0, M0, *fix, mag, W), len(fixtures))
        if out is None:
            return None
        x, reactions, pts, frames, Ft, Mt, res, it = out
        return self._estimate_of(pts, frames[-1], reactions, Ft.copy(), Mt.copy(), True, res, it,
                                 time.perf_counter() - t0, 'chord', x[:self.chain.n_dof])

    def _estimate(self, sol) -> Estimate:
        return self._estimate_of(sol.kin.joints[0], sol.kin.tip_frame[0], sol.reactions[0],
                                 sol.tip_force[0], sol.tip_moment[0], bool(sol.converged[0]),
                                 float(sol.residual[0]), int(sol.iterations),
                                 float(sol.solve_time), sol.message, sol.theta[0])

    def _estimate_of(self, joints, tip_rotation, reactions, tip_force, tip_moment,
                     converged: bool, residual: float, iterations: int, solve_time: float,
                     message: str, theta) -> Estimate:
        cfg = self.config
        end = cfg.tube_end(joints[-1], tip_rotation)
        P, R, Q = self._shape.poses(cfg.shape_knots(joints, tip_rotation, end), tip_rotation) \
            if converged else (np.full((cfg.shape_points, 3), np.nan),
                               np.full((cfg.shape_points, 3, 3), np.nan), None)
        return Estimate(
            contact_forces=reactions,
            tip_position=end,
            tip_rotation=tip_rotation,
            joint_positions=joints,
            shape_points=P,
            shape_frames=R,
            tip_force=tip_force,
            tip_moment=tip_moment,
            converged=converged,
            residual=residual,
            iterations=iterations,
            solve_time=solve_time,
            message=message,
            theta=theta,
            shape_quaternions=Q,
        )
