"""
Solvers of the PRB equilibrium (:mod:`prb_estimator.core.model.equilibrium`).

:func:`solve`: one case by quasi-Newton steps (Broyden updates of an analytic inverse Jacobian,
residuals in plain floats), batches by damped Newton with a backtracking line search, and load
continuation from the straight configuration for the cases that still fail.
:class:`WarmSolver`: sequential solves under slowly varying loads, each warm-started from the
previous solution with the inverse Jacobian it kept (live estimation).
:class:`TimeBudget`: a wall-time limit on every solve made inside it (one estimate's work).
"""
from __future__ import annotations

import contextvars
import math
import time
from dataclasses import dataclass

import numpy as np

from prb_estimator.core import compiled
from prb_estimator.core.model.chain import Chain, Kinematics
from prb_estimator.core.model.equilibrium import Equilibrium
from prb_estimator.core.model.loads import Loads
from prb_estimator.core.model.params import PRBParams, RodSpec


@dataclass
class SolverOptions:
    tol: float = 1e-9           # scaled residual: rad for joints, fraction of L for fixtures
    max_iter: int = 30
    max_step: float = 0.5       # rad per Newton step on any angle (scaled units)
    continuation_steps: int = 8
    line_search: int = 12


@dataclass
class Solution:
    """Result of a batch of equilibrium solves. Never use `theta` where `converged` is False."""

    theta: np.ndarray          # (B, n_dof)
    reactions: np.ndarray      # (B, n_fixtures, 3): force each fixture exerts on the manipulator
    converged: np.ndarray      # (B,) bool
    residual: np.ndarray       # (B,) scaled max-norm residual
    iterations: int
    kin: Kinematics
    tip_force: np.ndarray      # (B, 3) applied tip force (known + magnetic + weight)
    tip_moment: np.ndarray     # (B, 3)
    solve_time: float = 0.0
    message: str = ''

    @property
    def x(self) -> np.ndarray:
        return np.concatenate([self.theta, self.lambdas], axis=1)

    lambdas: np.ndarray = None  # (B, 2 n_fixtures)


# perf_counter time after which the solves in this context stop (inf: no budget)
_DEADLINE = contextvars.ContextVar('prb_solver_deadline', default=math.inf)


def out_of_time() -> bool:
    """Tell whether the innermost :class:`TimeBudget` around this call has run out."""
    return time.perf_counter() > _DEADLINE.get()


class TimeBudget:
    """
    Limit the wall time of every solve made inside ``with TimeBudget(seconds):``.

    The iterations of the solvers (and of the estimators built on them) stop once the budget has
    run out, leaving the case not converged; `expired` tells afterwards whether it did. Budgets
    nest (the earlier deadline holds); `seconds` inf or 0 means none.
    """

    def __init__(self, seconds: float):
        self.seconds = float(seconds) if seconds and seconds > 0 else math.inf
        self.expired = False
        self._token = None

    def __enter__(self) -> 'TimeBudget':
        outer = _DEADLINE.get()
        self._token = _DEADLINE.set(min(outer, time.perf_counter() + self.seconds))
        return self

    def __exit__(self, *exc) -> None:
        self.expired = out_of_time()
        _DEADLINE.reset(self._token)


def solve(chain: Chain, loads: Loads, x0: np.ndarray | None = None, batch: int = 1,
          options: SolverOptions | None = None, kernels: bool | None = None) -> Solution:
    """
    Solve the equilibrium for a batch (B = batch, or x0's first dimension).

    Warm start from x0 (unscaled Θ and λ), else from the straight, unloaded configuration. One
    case: quasi-Newton (:func:`_quasi_newton`: Broyden updates from the Jacobian of the unloaded
    chain when cold, from the analytic Jacobian at x0 when warm; residuals in plain floats).
    Batches, and a case that fails there: damped Newton with a backtracking line search; cases that
    still fail get load continuation from the straight configuration. `converged` says which cases
    reached `tol`; the others keep their last iterate and must not be used. `kernels`: the
    one-case quasi-Newton steps compiled (None: as prb_estimator.core.compiled.active()).
    """
    return _solve(chain, loads, x0, batch, options, kernels)[0]


def solve_tip_loads(params: PRBParams, rod: RodSpec, forces: np.ndarray, moments: np.ndarray,
                    options: SolverOptions | None = None):
    """One clamped segment under a batch of tip loads (B, 3) each: returns the batched Solution."""
    forces, moments = np.atleast_2d(forces).astype(float), np.atleast_2d(moments).astype(float)
    chain = Chain(params, [rod.length], rod.EI)
    return solve(
        chain, Loads(forces=forces[:, None, :], moments=moments[:, None, :]), options=options
    )


def _solve(chain: Chain, loads: Loads, x0, batch: int, options: SolverOptions | None,
           kernels: bool | None = None):
    """:func:`solve`, and the inverse Jacobian of a one-case quasi-Newton solve (else None)."""
    opt = options or SolverOptions()
    kernels = compiled.active() if kernels is None else kernels
    t0 = time.perf_counter()
    eq = Equilibrium(chain, loads)
    if x0 is None:
        z = np.zeros((max(batch, loads.batch_size()), eq.n_unknowns))
    else:
        x0 = np.atleast_2d(np.asarray(x0, dtype=float))
        if x0.shape[1] != eq.n_unknowns:
            raise ValueError(f'warm start has {x0.shape[1]} unknowns, the problem {eq.n_unknowns}')
        z = x0 / eq.col_scale
        z = np.where(np.isfinite(z), z, 0.0)
    if z.shape[0] == 1 and eq.single_case:
        one = (_quasi_newton_compiled if kernels else _quasi_newton)(
            eq, z[0].tolist(), opt, jinv=eq.unloaded_inverse_jacobian() if x0 is None else None
        )
        if one.res <= opt.tol:
            return one.solution(eq, opt.tol, time.perf_counter() - t0), one.jinv
    z, res, it = _newton(eq, z, opt)
    bad = ~(res <= opt.tol)
    message = ''
    if np.any(bad):
        zb, resb, itb = _continuation(chain, loads, z[bad], opt, np.flatnonzero(bad))
        better = resb < res[bad]
        idx = np.flatnonzero(bad)
        z[idx[better]], res[idx[better]] = zb[better], resb[better]
        it += itb
        message = 'load continuation used'
    r, _, kin, F, M = eq.evaluate(z, jacobian=False)
    res = np.max(np.abs(r), axis=1) if r.shape[1] else np.zeros(len(z))
    converged = res <= opt.tol
    x = z * eq.col_scale
    n = chain.n_dof
    reactions = np.zeros((x.shape[0], eq.nf, 3))
    for k, f in enumerate(loads.fixtures):
        reactions[:, k] = x[:, n + 2 * k:n + 2 * k + 2] @ np.asarray(f.held).T
    if not np.all(converged):
        message = (
            message + '; ' if message else ''
        ) + f'{int((~converged).sum())} case(s) did not converge'
    sol = Solution(
        theta=x[:, :n],
        reactions=reactions,
        converged=converged,
        residual=res,
        iterations=it,
        kin=kin,
        tip_force=F[:, -1],
        tip_moment=M[:, -1],
        solve_time=time.perf_counter() - t0,
        message=message,
        lambdas=x[:, n:],
    )
    return sol, None


def _newton(eq: Equilibrium, z: np.ndarray, opt: SolverOptions, rows=None):
    """
    Batched damped Newton on the cases `rows` of the loads.

    Returns (z, residual, iterations).
    """
    rows = np.arange(z.shape[0]) if rows is None else np.asarray(rows)
    it = 0
    r, J, *_ = eq.evaluate(z, rows=rows)
    res = np.max(np.abs(r), axis=1)
    for it in range(1, opt.max_iter + 1):
        active = res > opt.tol
        if not np.any(active):
            return z, res, it - 1
        if out_of_time():
            return z, res, it - 1
        idx = np.flatnonzero(active)
        try:
            dz = -np.linalg.solve(J[idx], r[idx][..., None])[..., 0]
        except np.linalg.LinAlgError:
            dz = -np.stack(
                [np.linalg.lstsq(Jk, rk, rcond=None)[0] for Jk, rk in zip(J[idx], r[idx])]
            )
        dz = np.where(np.isfinite(dz), dz, 0.0)
        big = np.max(np.abs(dz[:, :eq.chain.n_dof]), axis=1, keepdims=True)   # angles only
        dz *= np.minimum(1.0, opt.max_step / np.maximum(big, 1e-300))
        # backtracking on ||r||: accept the full step when it reduces the residual
        step = np.ones(idx.size)
        f0 = np.sum(r[idx] ** 2, axis=1)
        zi = z[idx] + dz
        ri, Ji, *_ = eq.evaluate(zi, rows=rows[idx])
        f1 = np.sum(ri ** 2, axis=1)
        for _ in range(opt.line_search):
            worse = ~(f1 < f0)  # includes NaN
            if not np.any(worse) or out_of_time():
                break
            w = np.flatnonzero(worse)
            step[w] *= 0.5
            zi[w] = z[idx[w]] + step[w, None] * dz[w]
            rw, Jw, *_ = eq.evaluate(zi[w], rows=rows[idx[w]])
            ri[w], Ji[w], f1[w] = rw, Jw, np.sum(rw ** 2, axis=1)
        z[idx], r[idx], J[idx] = zi, ri, Ji
        res[idx] = np.max(np.abs(ri), axis=1)
    return z, res, opt.max_iter


@dataclass
class _OneCase:
    """
    Where :func:`_quasi_newton` ended for one case.

    Scaled unknowns z and residual r (lists), the FK lists and tip load of z, max-norm residual,
    steps taken, and the inverse Jacobian it kept (exact at its last refresh, Broyden-updated
    since).
    """

    z: list
    r: list
    fk: tuple
    tip_force: list
    tip_moment: list
    res: float
    iterations: int
    jinv: np.ndarray | None
    jacobians: int = 0
    # (step, residual change): the last step's deferred Broyden update
    pending: tuple | None = None

    def solution(
        self, eq: Equilibrium, tol: float, solve_time: float, message: str = ''
    ) -> Solution:
        n = eq.chain.n_dof
        # x = z col_scale, as residual_scalar
        x = [zi * ci for zi, ci in zip(self.z, eq.col_scale_floats)]
        reactions = np.array(
            [
                [
                    [x[n + 2 * k] * a + x[n + 2 * k + 1] * b for a, b in zip(h1, h2)]
                    for k, (_, _, h1, h2) in enumerate(eq.fixture_floats)
                ]
            ]
        ).reshape(
            1, eq.nf, 3
        )  # λ₁h₁ + λ₂h₂
        return _one_case_solution(np.array(x), reactions, self.res, tol, self.iterations,
                                  eq.chain.kinematics_from_floats(*self.fk),
                                  np.array(self.tip_force), np.array(self.tip_moment), n,
                                  solve_time, message)


def _one_case_solution(x, reactions, res, tol, iterations, kin, tip_force, tip_moment, n,
                       solve_time, message) -> Solution:
    """Return the Solution (a batch of one) of one case's unscaled unknowns x and results."""
    x = x[None]
    return Solution(
        theta=x[:, :n],
        reactions=reactions,
        converged=np.array([res <= tol]),
        residual=np.array([res]),
        iterations=iterations,
        kin=kin,
        tip_force=tip_force[None],
        tip_moment=tip_moment[None],
        solve_time=solve_time,
        message=message,
        lambdas=x[:, n:],
    )


def _quasi_newton(eq: Equilibrium, z: list, opt: SolverOptions, jinv: np.ndarray | None = None,
                  min_rate: float = 0.5, max_steps: int | None = None, start: tuple | None = None,
                  defer_last_update: bool = False) -> _OneCase:
    """
    Newton's method for one unbatched case with few Jacobians.

    Each step uses an inverse Jacobian that is exact at its last refresh and kept current by
    Broyden's update after every step; residuals are evaluated in plain floats
    (:meth:`Equilibrium.residual_scalar`). A step that does not reduce ‖r‖² with a fresh Jacobian
    is halved (backtracking); with a stale one, the Jacobian is refreshed first. A step contracting
    the max-norm residual by less than `min_rate` refreshes the Jacobian at the new point. Steps on
    the angles are limited to `max_step`. `jinv`: an inverse Jacobian to start from (e.g. the
    previous solve's; not modified). At most `max_steps` steps (default opt.max_iter). `start`:
    residual_scalar(z) when the caller has it already. `defer_last_update`: the Broyden update of
    the step that converged is returned in `pending` (step, residual change) instead of applied to
    `jinv`.
    """
    n = eq.chain.n_dof
    r, fk, Ft, Mt = eq.residual_scalar(z) if start is None else start
    ra = np.array(r)
    res = max(map(abs, r), default=0.0)
    f = float(ra.dot(ra))
    fresh, jacobians = jinv is None, 0
    if jinv is None and res > opt.tol and math.isfinite(res):
        jinv, jacobians = eq.inverse_jacobian(z), 1
    za = np.array(z, dtype=float)
    pending = None
    it, limit = 0, opt.max_iter if max_steps is None else max_steps
    while jinv is not None and res > opt.tol and it < limit and math.isfinite(res) \
            and not out_of_time():
        dz = jinv.dot(ra)
        big = float(np.abs(dz[:n]).max()) if n else 0.0
        if not big <= opt.max_step:        # also NaN: a NaN step fails the descent test below
            dz *= opt.max_step / big
        t = 1.0
        it += 1
        for _ in range(opt.line_search + 1 if fresh else 1):
            z_new = za - t * dz
            r_new, fk_new, Ft_new, Mt_new = eq.residual_scalar(z_new.tolist())
            ra_new = np.array(r_new)
            f_new = float(ra_new.dot(ra_new))
            if f_new < f:                  # False for NaN
                break
            t *= 0.5
        else:
            if fresh:                      # no descent along a fresh Newton direction
                break
            jinv, fresh, jacobians = eq.inverse_jacobian(za), True, jacobians + 1
            continue
        res_new = max(map(abs, r_new))
        if t == 1.0 and res_new <= min_rate * res:
            if defer_last_update and res_new <= opt.tol:
                # the last step's update: the caller applies it later
                pending = (dz, ra_new - ra)
            else:
                jinv = broyden_inverse_update(jinv, dz, ra_new - ra)
            fresh = False
        elif res_new > opt.tol:
            jinv, fresh, jacobians = eq.inverse_jacobian(z_new), True, jacobians + 1
        za, ra, fk, Ft, Mt, res, f = z_new, ra_new, fk_new, Ft_new, Mt_new, res_new, f_new
    return _OneCase(za.tolist(), ra.tolist(), fk, Ft, Mt, res, it, jinv, jacobians, pending)


def broyden_inverse_update(jinv: np.ndarray, dz: np.ndarray, dr: np.ndarray) -> np.ndarray:
    """
    Return the 'good' Broyden update of an inverse Jacobian (Sherman–Morrison).

    After the step z → z − dz changed the residual by dr; `jinv` itself when the update is
    undefined.
    """
    jy = jinv.dot(dr)
    den = float(dz.dot(jy))
    if den != 0.0 and math.isfinite(den):
        return jinv - ((dz + jy) / den)[:, None] * dz.dot(jinv)
    return jinv


@dataclass
class _KernelCase:
    """Where :func:`_quasi_newton_compiled` ended: the kernel's outputs, as :class:`_OneCase`."""

    z: np.ndarray
    res: float
    iterations: int
    jinv: np.ndarray | None
    jacobians: int
    pending: tuple | None
    kinematics: tuple          # (pts, frames, axes, origins) of z
    tip_force: np.ndarray
    tip_moment: np.ndarray

    def solution(
        self, eq: Equilibrium, tol: float, solve_time: float, message: str = ''
    ) -> Solution:
        n, nf = eq.chain.n_dof, eq.nf
        x = self.z * eq.col_scale
        held = eq.kernel_loads()[4]
        reactions = np.einsum('kac,kc->ka', held, x[n:].reshape(nf, 2))[None]   # λ₁h₁ + λ₂h₂
        return _one_case_solution(x, reactions, self.res, tol, self.iterations,
                                  eq.chain.kinematics_of_arrays(*self.kinematics),
                                  self.tip_force, self.tip_moment, n, solve_time, message)


def _quasi_newton_compiled(eq: Equilibrium, z, opt: SolverOptions,
                           jinv: np.ndarray | None = None, min_rate: float = 0.5,
                           max_steps: int | None = None,
                           defer_last_update: bool = False) -> _KernelCase:
    """
    :func:`_quasi_newton` in one compiled call (prb_estimator.core.kernels.equilibrium).

    The same steps, Jacobian refreshes and Broyden updates; the time budget is checked before the
    call only (the steps are bounded by `max_steps`, microseconds each).
    """
    from prb_estimator.core.kernels import equilibrium as kernels
    N = eq.n_unknowns
    z = np.ascontiguousarray(z, dtype=np.float64)
    have = jinv is not None
    limit = 0 if out_of_time() else opt.max_iter if max_steps is None else max_steps
    out = kernels.quasi_newton(
        z, np.ascontiguousarray(jinv) if have else np.eye(N), have, opt.tol, opt.max_step,
        opt.line_search, min_rate, limit, defer_last_update, *kernels.chain_arrays(eq.chain),
        *eq.kernel_loads(), eq.col_scale, eq.row_scale)
    (z, _, res, it, jinv, valid, jacobians, pending, p_dz, p_dr, pts, frames, axes, origins,
     F, M) = out
    return _KernelCase(z, float(res), int(it), jinv if valid else None, int(jacobians),
                       (p_dz, p_dr) if pending else None, (pts, frames, axes, origins),
                       F[-1], M[-1])


def _continuation(chain: Chain, loads: Loads, z_fail: np.ndarray, opt: SolverOptions, rows):
    """
    Ramp the loads from zero (and fixtures from the straight shape) to full.

    Each step is warm-started from the last.
    """
    straight = chain.forward_kinematics(np.zeros((1, chain.n_dof))).load_points[0]
    z = np.zeros_like(z_fail)
    total = 0
    res = np.full(len(z), np.inf)
    for alpha in np.linspace(0, 1, opt.continuation_steps + 1)[1:]:
        if out_of_time():               # not the full loads: no residual of theirs
            return z, np.full(len(z), np.inf), total
        sub = Equilibrium(chain, loads.scaled(alpha, straight))
        z, res, it = _newton(sub, z, opt, rows)
        total += it
    return z, res, total


class WarmSolver:
    """
    Sequential solves of one chain under slowly varying loads (live estimation).

    Each solve starts from the previous solution (linearly extrapolated along the sequence) and
    takes quasi-Newton steps (:func:`_quasi_newton`) with the inverse Jacobian kept from the
    previous solve: residuals only, while the steps contract by `min_rate`; a fresh Jacobian
    where they stop doing so. After `max_chord` + 1 steps without convergence (a jump in the
    loads) it goes on from there with the full step budget, never from the straight configuration:
    with a magnetic load there can be several equilibria, and the estimate must stay on the branch
    the manipulator follows (a restart from straight after a jump can land on another one).
    Failing that, it falls back to :func:`solve`: a fresh Jacobian at the previous solution, then
    damped Newton and load continuation.
    """

    def __init__(self, chain: Chain, options: SolverOptions | None = None, max_chord: int = 4,
                 min_rate: float = 0.25, extrapolate: bool = True, kernels: bool | None = None):
        self.chain, self.opt = chain, options or SolverOptions()
        # the compiled kernels (prb_estimator.core.compiled), chosen once
        self.kernels = compiled.active() if kernels is None else bool(kernels)
        self._qn = _quasi_newton_compiled if self.kernels else _quasi_newton
        self.max_chord, self.min_rate = max_chord, min_rate
        self.x = None
        self._x_prev = None
        self.extrapolate = extrapolate
        self._Jinv = None
        # the last solve's deferred Broyden update (step, residual change)
        self._pending = None
        self._col_scale = None     # of the last solve's unknowns
        self._next = None          # (z_start list, its FK lists): the next solve's start, prepared
        self.chord_solves = 0      # solves finished by quasi-Newton steps from the kept Jacobian
        self.refreshes = 0         # fresh Jacobians taken on that path
        self.full_solves = 0       # fallbacks to the robust solver
        self.jumps = 0             # solves the kept Jacobian's first steps did not finish
        self._kernels_module = None
        self._scales = {}          # n_fixtures -> Equilibrium's (row, col) scales

    def reset(self) -> None:
        self.x, self._x_prev, self._Jinv, self._pending, self._next = None, None, None, None, None

    def _accept(self, x: np.ndarray, col_scale: np.ndarray) -> None:
        self._x_prev = self.x if self.x is not None and self.x.shape == x.shape else None
        self.x, self._col_scale, self._next = x, col_scale, None

    def prepare(self) -> None:
        """
        Do the work of the next solve that does not depend on its loads now.

        A live node calls this after publishing an estimate, so the next field waits for less: the
        last step's Broyden update, the start (the previous solution, linearly extrapolated along
        the sequence) and its forward kinematics. :meth:`solve` does it first when it was not done;
        the results are the same either way.
        """
        if self._pending is not None:
            if self.kernels:
                from prb_estimator.core.kernels.equilibrium import broyden_update
                self._Jinv = broyden_update(self._Jinv, *self._pending)
            else:
                self._Jinv = broyden_inverse_update(self._Jinv, *self._pending)
            self._pending = None
        if self._next is None and self.x is not None and self._Jinv is not None:
            x_start = self.x[0]
            if self.extrapolate and self._x_prev is not None:
                x_start = 2.0 * x_start - self._x_prev[0]     # linear predictor along the sequence
            if self.kernels:                  # the kernel computes the start's kinematics itself
                self._next = (x_start / self._col_scale, None)
                return
            z_start = (x_start / self._col_scale).tolist()
            self._next = (
                z_start,
                self.chain.forward_kinematics_floats(z_start[: self.chain.n_dof]),
            )

    def solve_warm_compiled(self, kernel_loads: tuple, n_fixtures: int):
        """
        Return the warm path of :meth:`solve` on the compiled kernels' load arrays, or None.

        For a live estimator whose loads are one magnetic tip case (`kernel_loads`, as
        Equilibrium.kernel_loads gives them, fixture k at load point k and no other load at the
        fixtures' points): the kept inverse Jacobian's quasi-Newton steps in one
        compiled call, with no Loads, Equilibrium or Solution built. None when that path does not
        apply (no kept state, the pure path) or its steps do not converge: the caller then calls
        :meth:`solve` with the same loads, which goes on as it always does (the state is as
        before the call, but for the start prepared). Returns (x, reactions (nf, 3), pts, frames,
        tip force, tip moment, residual, steps) of the solution.
        """
        if not self.kernels or self.x is None or self._Jinv is None:
            return None
        n = self.chain.n_dof
        N = n + 2 * n_fixtures
        if self._Jinv.shape[0] != N or self.x.shape[1] != N:
            return None
        self.prepare()
        kernels = self._kernels_module
        if kernels is None:
            from prb_estimator.core.kernels import equilibrium as kernels
            self._kernels_module = kernels
        scales = self._scales.get(n_fixtures)
        if scales is None:                       # Equilibrium's row and column scales
            from prb_estimator.core.model.equilibrium import chain_cache
            if n_fixtures not in chain_cache(self.chain).scales:
                return None
            scales = self._scales[n_fixtures] = chain_cache(self.chain).scales[n_fixtures][:2]
        row, col = scales
        opt = self.opt
        if out_of_time():
            return None
        out = kernels.quasi_newton(self._next[0], self._Jinv, True, opt.tol, opt.max_step,
                                   opt.line_search, self.min_rate, self.max_chord + 1, True,
                                   *kernels.chain_arrays(self.chain), *kernel_loads, col, row)
        z, _, res, it, jinv, valid, jacobians, pending, p_dz, p_dr, pts, frames, _, _, F, M = out
        if not res <= opt.tol or not valid:     # solve() takes these steps again and goes on
            return None
        self.refreshes += int(jacobians)
        x = z * col
        self.chord_solves += 1
        self._accept(x[None], col)
        self._Jinv, self._pending = jinv, ((p_dz, p_dr) if pending else None)
        # the reactions: the load-point forces of the fixtures (fixture k at load point k, no
        # other load there)
        return x, F[:n_fixtures].copy(), pts, frames, F[-1], M[-1], float(res), int(it)

    def solve(self, loads: Loads) -> Solution:
        t0 = time.perf_counter()
        eq = Equilibrium(self.chain, loads)
        self.prepare()
        warm = self.x if self.x is not None and self.x.shape[1] == eq.n_unknowns else None
        if (
            warm is not None
            and self._Jinv is not None
            and self._Jinv.shape[0] == eq.n_unknowns
            and eq.single_case
        ):
            z_start, fk = self._next
            if self.kernels:
                one = _quasi_newton_compiled(eq, z_start, self.opt, jinv=self._Jinv,
                                             min_rate=self.min_rate,
                                             max_steps=self.max_chord + 1,
                                             defer_last_update=True)
            else:
                one = _quasi_newton(
                    eq,
                    z_start,
                    self.opt,
                    jinv=self._Jinv,
                    min_rate=self.min_rate,
                    max_steps=self.max_chord + 1,
                    start=eq.residual_scalar(z_start, fk),
                    defer_last_update=True,
                )
            self.refreshes += one.jacobians
            if not one.res <= self.opt.tol:    # a jump: go on from there with the full budget
                one = self._qn(eq, one.z, self.opt, jinv=one.jinv, defer_last_update=True)
                self.jumps += 1
            if one.res <= self.opt.tol:
                self.chord_solves += 1
                sol = one.solution(eq, self.opt.tol, 0.0, 'chord')
                self._accept(sol.x, eq.col_scale)
                self._Jinv, self._pending = one.jinv, one.pending
                sol.solve_time = time.perf_counter() - t0
                return sol
        sol, jinv = _solve(self.chain, loads, warm, 1, self.opt, self.kernels)
        self.full_solves += 1
        self._next = None
        if sol.converged[0]:
            self._accept(sol.x, eq.col_scale)
            self._Jinv = jinv if jinv is not None else eq.inverse_jacobian(sol.x[0] / eq.col_scale)
        sol.solve_time = time.perf_counter() - t0
        return sol
