"""
Contact forces from a measured shape, with the fixture positions unknown.

This is the open problem of the paper's Sec. 4.4. Unknowns: the joint angles Θ and the two
lateral force components λ_k at every contact arc length. Θ follows from λ through the
equilibrium g(Θ, λ) = 0 (Eq. 15 with the contact forces as loads); λ minimises
Σ_p ||r_p(Θ) − m_p||² over the PRB joint points r_p, with m_p the measured curve at the joints'
arc lengths. Gauss–Newton (Levenberg-damped) on λ, with the implicit function theorem for
dΘ/dλ = −(∂g/∂Θ)⁻¹ ∂g/∂λ and the analytic point Jacobian ∂r_p/∂Θ_i = a_i × (r_p − r_i).
"""
from __future__ import annotations

import time

import numpy as np

from prb_estimator.core import compiled
from prb_estimator.core.estimation.config import ManipulatorConfig
from prb_estimator.core.estimation.estimate import Estimate
from prb_estimator.core.estimation.fixtures import FixtureForceEstimator
from prb_estimator.core.model.loads import HELD_YZ, Loads, MagneticTip
from prb_estimator.core.model.solvers import SolverOptions, out_of_time, solve
from prb_estimator.core.model.sensitivity import EquilibriumSensitivity
from prb_estimator.core.model.shape import resample_curve, shape_poses


# most points of the dense resampling whose polyline gives a measured curve's arc length: four
# per measured point, up to this (on a 0.1 m arc tracked by 2000 points, 1000 samples give its
# length within 6 nm of 8000 samples: far below the tracker's noise)
MAX_ARC_SAMPLES = 1000


def sample_at_arc_lengths(points: np.ndarray, s: np.ndarray) -> np.ndarray:
    """
    Points of a measured curve (base to tip) at arc lengths s from its first point.

    With the compiled kernels active at the call (prb_estimator.core.compiled), one compiled
    kernel (prb_estimator.core.kernels.curve) with the same spline, samples and interpolation;
    otherwise the pure path below, its reference.
    """
    if compiled.active():
        from prb_estimator.core.kernels import curve
        return curve.sample_at_arc_lengths(points, s, MAX_ARC_SAMPLES)
    P = np.asarray(points, dtype=float)
    dense, _ = resample_curve(P, n=max(200, min(4 * len(P), MAX_ARC_SAMPLES)))
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(dense, axis=0), axis=1))])
    return np.stack([np.interp(s, arc, dense[:, k]) for k in range(3)], axis=1)


class TrackedShapeForceEstimator:
    """Least-squares contact forces from a tracked shape (no fixture positions needed)."""

    def __init__(self, config: ManipulatorConfig, options: SolverOptions | None = None,
                 damping: float = 1e-6, max_iter: int = 20, tol: float = 1e-7):
        if not config.contact_arc_lengths:
            raise ValueError('shape-based force estimation needs contact arc lengths')
        self.config = config
        self.base = FixtureForceEstimator(config, options)
        self.chain = self.base.chain
        self.options = options or SolverOptions()
        self.damping, self.max_iter, self.tol = damping, max_iter, tol
        # arc length of every joint point
        self.arc = np.concatenate([[0.0], np.cumsum(self.chain.link_len)])
        self.lam = np.zeros(2 * len(config.contact_arc_lengths))
        self.theta = np.zeros(self.chain.n_dof)

    def _loads(self, lam, field, gradient) -> Loads:
        cfg, m = self.config, self.chain.n_seg
        F = np.zeros((m, 3))
        for k in range(len(cfg.contact_arc_lengths)):
            F[k] = HELD_YZ @ lam[2 * k:2 * k + 2]
        mag = MagneticTip(
            np.asarray(field, float),
            np.asarray(gradient, float),
            cfg.dipole_moment,
            cfg.magnet_mass,
            np.asarray(cfg.gravity, float),
            cfg.dipole_direction,
        )
        return Loads(forces=F, moments=np.zeros((m, 3)), magnet=mag)

    def estimate(self, measured_points, field, gradient=None) -> Estimate:
        t0 = time.perf_counter()
        gradient = np.zeros((3, 3)) if gradient is None else gradient
        ch, nc = self.chain, len(self.config.contact_arc_lengths)
        # joints past the base
        target = sample_at_arc_lengths(measured_points, self.arc)[1:]
        lam, theta = self.lam.copy(), self.theta.copy()
        cost_prev, converged, it = np.inf, False, 0
        mu = self.damping
        for it in range(1, self.max_iter + 1):
            if out_of_time():                    # the estimate's TimeBudget: given up
                break
            loads = self._loads(lam, field, gradient)
            sol = solve(ch, loads, x0=theta[None], options=self.options)
            if not sol.converged[0]:
                break
            theta = sol.theta[0]
            kin = sol.kin
            e = (kin.joints[0, 1:] - target).ravel()
            cost = float(e @ e)
            # implicit function theorem: dΘ/dλ, then the joint points' ∂r_p/∂Θ
            sens = EquilibriumSensitivity(ch, loads, theta)
            dth_dl = sens.wrt_point_forces(range(nc), [HELD_YZ] * nc, singular='lstsq')[0]
            # ∂(joint points)/∂λ
            Jp = np.einsum('pki,il->pkl', sens.point_jacobian()[0, 1:], dth_dl).reshape(-1, 2 * nc)
            H = Jp.T @ Jp
            step = -np.linalg.solve(H + mu * np.trace(H) / len(H) * np.eye(len(H)), Jp.T @ e)
            lam = lam + step
            if (abs(cost_prev - cost) <= self.tol * max(cost, 1e-30)
                    or np.linalg.norm(step) < 1e-9 * (1 + np.linalg.norm(lam))):
                converged = True
                break
            cost_prev = cost
        sol = solve(ch, self._loads(lam, field, gradient), x0=theta[None], options=self.options)
        converged = converged and bool(sol.converged[0])
        if converged:
            self.lam, self.theta = lam, sol.theta[0]
        kin = sol.kin
        joints = kin.joints[0]
        P, R = shape_poses(joints, self.config.shape_points, ch.base_rotation)
        rms = float(np.sqrt(np.mean(np.sum((joints[1:] - target) ** 2, axis=1))))
        return Estimate(
            contact_forces=np.array([HELD_YZ @ lam[2 * k:2 * k + 2] for k in range(nc)]),
            tip_position=kin.tip[0],
            tip_rotation=kin.tip_frame[0],
            joint_positions=joints,
            shape_points=P,
            shape_frames=R,
            tip_force=sol.tip_force[0],
            tip_moment=sol.tip_moment[0],
            converged=converged,
            residual=rms,
            iterations=it,
            solve_time=time.perf_counter() - t0,
            message=f'shape fit rms {rms * 1e3:.3f} mm',
            theta=sol.theta[0],
        )
