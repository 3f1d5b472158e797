"""
Tip statics for control, without ROS.

The tip's sensitivity to the field, the gradient and a tip force (implicit function theorem on
the PRB equilibrium), and inverse statics (the field that puts the tip at a target point, with a
field-magnitude limit), with or without fixtures.

Everything is in the chain's base frame (`prb_base`). The equilibrium g(x, p) = 0 has unknowns
x = (Θ, λ) (joint angles, fixture reactions) and actuation p = (B, G, F):
  g_Θ = K Θ − τ(Θ, λ, p),  τ_j = a_j · (M + (p_tip − r_j) × F_tip) summed over distal loads
  (Eqs. 13–15), with the magnetic tip load M = μ × B, F = Gᵀ μ (+ m g + a commanded force F_c)
  (Eqs. 25–28); g_λ = Hᵀ (P_k(Θ) − c_k) (fixtures, Sec. 4.3).
Only g_Θ depends on p, and analytically (μ is fixed by Θ):
  ∂τ_j/∂B = (a_j × μ)ᵀ                 (a·(μ×B) = B·(a×μ))
  ∂τ_j/∂G_ik = μ_i (a_j × (p_tip − r_j))_k
  ∂τ_j/∂F_c = (a_j × (p_tip − r_j))ᵀ.
Implicit function theorem: dx/dp = −(∂g/∂x)⁻¹ ∂g/∂p, and the tip moves with the joints as
d p_tip = Σ_j (a_j × (p_tip − r_j)) dΘ_j.

The field component along the dipole exerts no torque, so ∂tip/∂B has the null vector μ̂ (with
G and F fixed): tip positions reachable with the field alone form a surface, and a target off it
is reached in the least-squares sense. Inverse statics therefore keeps only the field component
normal to μ (the same equilibrium with the smallest |B|) and reports a target as unreachable when
the closest tip it finds is farther than the tolerance.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from prb_estimator.core.estimation.config import ManipulatorConfig
from prb_estimator.core.estimation.fixtures import FixtureForceEstimator
from prb_estimator.core.model.chain import Chain
from prb_estimator.core.model.loads import Loads
from prb_estimator.core.model.solvers import Solution, SolverOptions, solve
from prb_estimator.core.model.sensitivity import EquilibriumSensitivity


@dataclass
class TipJacobian:
    """Tip position and its derivatives at one equilibrium (base frame, SI)."""

    tip: np.ndarray            # (3,) m
    d_field: np.ndarray        # (3, 3) ∂tip/∂B, m/T
    # (3, 9) ∂tip/∂G, G flattened row-major (index 3 i + j for ∂B_i/∂x_j), m/(T/m)
    d_gradient: np.ndarray
    d_force: np.ndarray        # (3, 3) ∂tip/∂F of a force fixed in space at the tip, m/N
    d_state: np.ndarray        # (N, 15) dx/dp of the unknowns x = (Θ, λ) for p = (B, G, F)
    dipole: np.ndarray         # (3,) μ at the equilibrium, A·m²
    # the equilibrium is a minimum of the potential (on the fixtures' constraints)
    stable: bool = True


def tip_field_jacobian(chain: Chain, loads: Loads, x) -> TipJacobian:
    """
    Return ∂tip/∂B (3×3), ∂tip/∂G (3×9) and ∂tip/∂F (3×3) at the equilibrium x = (Θ, λ).

    For `loads` (one case with a magnetic tip; fixtures allowed), by the implicit function theorem
    (:class:`EquilibriumSensitivity`): dx/dp = −(∂g/∂x)⁻¹ ∂g/∂p, d tip = C dΘ.

    x must be a converged equilibrium (the derivative of an arbitrary point means nothing).
    Raises ValueError when ∂g/∂x is singular (a bifurcation: the tip is not a smooth function
    of the field there).
    """
    if loads.magnet is None:
        raise ValueError('the loads have no magnetic tip: the tip does not depend on the field')
    if loads.batch_size() != 1:
        raise ValueError('tip_field_jacobian takes one unbatched load case')
    x = np.asarray(x, dtype=float).ravel()
    sens = EquilibriumSensitivity(chain, loads, x)
    dx = sens.wrt_actuation()[0]                                       # raises SingularEquilibrium
    dtip = sens.tip_lever()[0].T @ dx[:chain.n_dof]                    # (3, 15)
    return TipJacobian(tip=sens.kin.tip[0].copy(), d_field=dtip[:, 0:3], d_gradient=dtip[:, 3:12],
                       d_force=dtip[:, 12:15], d_state=dx, dipole=sens.dipole()[0],
                       stable=bool(sens.stable()[0]))


@dataclass
class InverseResult:
    """
    The field for a target tip (base frame).

    `reachable` is False when the closest tip found is farther than the tolerance from the target
    (off the reachable surface or beyond the field limit); `field` then gives that closest tip and
    must be used knowingly.
    """

    field: np.ndarray          # (3,) T, normal to the dipole
    tip: np.ndarray            # (3,) m, model tip at that field
    error: float               # |tip − target|, m
    reachable: bool
    limited: bool              # |field| at the limit
    iterations: int
    x: np.ndarray              # equilibrium unknowns (Θ, λ) at `field`
    jacobian: TipJacobian | None
    solve_time: float = 0.0
    message: str = ''

    @property
    def stable(self) -> bool:
        """Whether the model equilibrium at `field` is stable; never command an unstable one."""
        return self.jacobian is not None and self.jacobian.stable


class TipStatics:
    """
    Forward and inverse tip statics of one manipulator (a PRB chain cut at the fixtures).

    Everything in its base frame. `contacts`: fixture positions (one per contact arc length of the
    config, as for :meth:`FixtureForceEstimator.loads`); gravity and magnet mass come from the
    config.
    """

    def __init__(self, config: ManipulatorConfig, contacts=(),
                 options: SolverOptions | None = None):
        self.config = config
        self._builder = FixtureForceEstimator(config, options)
        self.chain = self._builder.chain
        self.options = options or SolverOptions()
        self.contacts = list(contacts)
        self._builder.loads(self.contacts, field=np.zeros(3))        # validates the fixtures now
        self._x = None                                                # warm start
        self.kernels = self._builder.solver.kernels                  # compiled or pure, once

    def loads(self, field, gradient=None, force=None) -> Loads:
        """
        Return the loads for field B (3,) T, gradient G (3, 3) T/m and an extra tip force F (3,) N.

        F is fixed in space at the tip (for example a commanded magnetic force); all in the base
        frame.
        """
        ld = self._builder.loads(self.contacts, field=field, gradient=gradient)
        if force is not None:
            F = np.asarray(force, dtype=float)
            if F.shape != (3,) or not np.all(np.isfinite(F)):
                raise ValueError('tip force must be three finite values')
            ld.forces = ld.forces.copy()          # the builder's zero loads are shared (read-only)
            ld.forces[-1] += F
        return ld

    def reset(self) -> None:
        self._x = None

    def solve(self, field, gradient=None, force=None, x0=None) -> Solution:
        """Solve the equilibrium at this actuation, warm-started from x0 or the last good one."""
        ld = self.loads(field, gradient, force)
        warm = self._x if x0 is None else np.asarray(x0, dtype=float)
        sol = solve(self.chain, ld, x0=warm, options=self.options, kernels=self.kernels)
        if not sol.converged[0] and warm is not None:                  # a cold start may find it
            sol = solve(self.chain, ld, options=self.options, kernels=self.kernels)
        if sol.converged[0]:
            self._x = sol.x
        return sol

    def tip(self, field, gradient=None, force=None, x0=None) -> np.ndarray:
        sol = self.solve(field, gradient, force, x0)
        if not sol.converged[0]:
            raise ValueError(f'no equilibrium for field {np.asarray(field).tolist()} T '
                             f'(residual {sol.residual[0]:.2e})')
        return sol.kin.tip[0].copy()

    def jacobian(self, field, gradient=None, force=None, x0=None) -> TipJacobian:
        sol = self.solve(field, gradient, force, x0)
        if not sol.converged[0]:
            raise ValueError(f'no equilibrium for field {np.asarray(field).tolist()} T '
                             f'(residual {sol.residual[0]:.2e})')
        return tip_field_jacobian(self.chain, self.loads(field, gradient, force), sol.x[0])

    def inverse(self, target, b_max: float, gradient=None, force=None, field0=None,
                tolerance: float = 1e-4, max_iter: int = 40, max_step: float | None = None,
                weights=None) -> InverseResult:
        return inverse_statics(self, target, b_max, gradient=gradient, force=force, field0=field0,
                               tolerance=tolerance, max_iter=max_iter, max_step=max_step,
                               weights=weights)


def damped_pinv(J: np.ndarray, damping: float = 1e-3, rcond: float = 1e-6) -> np.ndarray:
    """
    Damped least-squares inverse V diag(σ/(σ² + δ²)) Uᵀ with δ = damping·σ_max.

    Singular values below rcond·σ_max are dropped (the field along the dipole, which does nothing).
    """
    U, s, Vt = np.linalg.svd(np.asarray(J, dtype=float), full_matrices=False)
    if s.size == 0 or s[0] <= 0:
        return np.zeros(J.shape[::-1])
    d2 = (damping * s[0]) ** 2
    keep = s > rcond * s[0]
    f = np.zeros_like(s)
    f[keep] = s[keep] / (s[keep] ** 2 + d2)
    return (Vt.T * f) @ U.T


def _normal_part(B: np.ndarray, mu: np.ndarray) -> np.ndarray:
    """
    Return B without its component along μ.

    Same torque μ × B (and force Gᵀμ), so the same equilibrium, with the smallest |B| (and no
    destabilising anti-parallel part).
    """
    m = np.linalg.norm(mu)
    if m == 0:
        return B
    u = mu / m
    return B - (B @ u) * u


def _normal_jacobian(statics: TipStatics, B, x, gradient, force):
    """
    Return B's part normal to μ at the equilibrium x and the tip Jacobian at that field.

    The normal part is still an equilibrium there; the Jacobian is taken at it because the
    magnetic stiffness depends on the parallel part.
    """
    kin = statics.chain.forward_kinematics_one(x[:statics.chain.n_dof])
    Bp = _normal_part(np.asarray(B, dtype=float), kin.tip_frame[0][:, 0])
    return Bp, tip_field_jacobian(statics.chain, statics.loads(Bp, gradient, force), x)


def _clip(B: np.ndarray, b_max: float) -> tuple[np.ndarray, bool]:
    n = float(np.linalg.norm(B))
    if n > b_max:
        return B * (b_max / n), True
    return B, False


def inverse_statics(statics: TipStatics, target, b_max: float, *, gradient=None, force=None,
                    field0=None,
                    tolerance: float = 1e-4, max_iter: int = 40, max_step: float | None = None,
                    weights=None) -> InverseResult:
    """
    Return the field B (|B| ≤ b_max) that puts the model tip closest to `target` (base frame, m).

    Projected damped Gauss–Newton on ½|tip(B) − target|² with the analytic ∂tip/∂B (IFT): each
    step δB = −J⁺ e (damped least squares, the null direction μ̂ dropped), limited to `max_step`
    T (default b_max/4, so the warm-started equilibrium follows its branch), then B is replaced by
    its part normal to μ at the new equilibrium (same tip, smallest |B|) and projected onto
    |B| ≤ b_max; a step that does not reduce the error is halved. Stops when the error is below
    tolerance/10, when no step improves it, or after max_iter. `reachable` = error ≤ tolerance.
    The gradient and the extra tip force are held fixed. `weights` (3,) ≥ 0 weight the error
    components (e.g. (0, 1, 1): only y and z matter, x is wherever the reachable surface puts it);
    `error` is then the weighted norm.
    """
    t0 = time.perf_counter()
    target = np.asarray(target, dtype=float)
    if target.shape != (3,) or not np.all(np.isfinite(target)):
        raise ValueError('target must be three finite values (m, base frame)')
    if not (math.isfinite(b_max) and b_max > 0):
        raise ValueError(f'b_max must be positive, got {b_max}')
    if not (math.isfinite(tolerance) and tolerance > 0):
        raise ValueError(f'tolerance must be positive, got {tolerance}')
    step_cap = b_max / 4 if max_step is None else float(max_step)
    w = np.ones(3) if weights is None else np.asarray(weights, dtype=float)
    if w.shape != (3,) or not np.all(np.isfinite(w)) or np.any(w < 0) or not np.any(w > 0):
        raise ValueError('weights must be three non-negative values, not all zero')
    B = np.zeros(3) if field0 is None else np.asarray(field0, dtype=float).copy()
    if B.shape != (3,) or not np.all(np.isfinite(B)):
        raise ValueError('field0 must be three finite values (T)')
    B, _ = _clip(B, b_max)
    sol = statics.solve(B, gradient, force)
    if not sol.converged[0] and field0 is not None:                    # fall back to zero field
        B = np.zeros(3)
        sol = statics.solve(B, gradient, force)
    if not sol.converged[0]:
        return InverseResult(B, np.full(3, np.nan), math.inf, False, False, 0, sol.x[0], None,
                             time.perf_counter() - t0, 'no equilibrium at the start field')
    x = sol.x[0]
    B, jac = _normal_jacobian(statics, B, x, gradient, force)
    e = w * (jac.tip - target)
    err = float(np.linalg.norm(e))
    it = 0
    message = ''
    for it in range(1, max_iter + 1):
        if err <= 0.1 * tolerance:
            message = 'converged'
            break
        step = -damped_pinv(w[:, None] * jac.d_field) @ e
        big = float(np.linalg.norm(step))
        if big > step_cap:
            step *= step_cap / big
        improved = False
        for _ in range(8):                                             # backtracking
            Bn, _ = _clip(B + step, b_max)
            sn = statics.solve(Bn, gradient, force, x0=x[None])
            if sn.converged[0]:
                try:
                    Bp, jn = _normal_jacobian(statics, Bn, sn.x[0], gradient, force)
                except ValueError:
                    jn = None
                if jn is not None:
                    en = w * (jn.tip - target)
                    errn = float(np.linalg.norm(en))
                    if errn < err * (1 - 1e-6):
                        B, x, jac, e, err = Bp, sn.x[0], jn, en, errn
                        improved = True
                        break
            step *= 0.5
        if not improved:
            message = 'no further progress (closest point found)'
            break
    else:
        message = f'stopped after {max_iter} iterations'
    statics._x = x[None]
    limited = bool(np.linalg.norm(B) >= b_max * (1 - 1e-6))
    reachable = err <= tolerance
    if not jac.stable:
        message = f'the equilibrium found is unstable; {message}'
    if not reachable:
        message = (f'unreachable: the closest tip is {err * 1e3:.3f} mm from the target'
                   + (' with |B| at the limit' if limited else ' (off the reachable surface)')
                   + f'; {message}')
    return InverseResult(field=B, tip=jac.tip, error=err, reachable=reachable, limited=limited,
                         iterations=it,
                         x=x, jacobian=jac, solve_time=time.perf_counter() - t0, message=message)
