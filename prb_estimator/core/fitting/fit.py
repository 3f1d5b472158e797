"""
Fitting the PRB parameters to tip-load data (the paper's Sec. 3, Eqs. 19–24).

Problem (Eq. 19–20): minimise the mean tip error (1/N) Σ_k ||Y_k − Y_k^PRB(p)|| over the free
parameters p of a model (`models.py`), within bounds (Eq. 24 for γ1).

Method: every evaluation solves all N cases at once (batched Newton), warm-started from the
previous evaluation's solution moved along the first-order prediction x + (dx/dp) Δp; the
gradient of every tip position is analytic (implicit function theorem, `model/sensitivity.py`).
Stage 1 minimises the smooth surrogate Σ ||e_k||² with scipy's bounded trust-region least squares
(Gauss–Newton quality steps, exact recovery of parameters from model-generated data); stage 2
polishes the paper's mean-error objective with L-BFGS-B. Both work on log p (every free parameter
is positive; stiffnesses and link weights then have comparable scales). Large data sets are
fitted on a coarse random subset first, then polished on all cases.
"""
from __future__ import annotations

import sys
import time
from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import least_squares, minimize

from prb_estimator.core.model.chain import Chain
from prb_estimator.core.model.loads import Loads
from prb_estimator.core.model.solvers import SolverOptions, solve
from prb_estimator.core.model.sensitivity import EquilibriumSensitivity
from prb_estimator.core.model.params import PRBParams, RodSpec

from .models import Model, make_model


def error_stats(err: np.ndarray) -> dict:
    """Mean, median, max, p90, p99 and std of tip errors (same units as `err`)."""
    e = np.asarray(err, dtype=float)
    e = e[np.isfinite(e)]
    if e.size == 0:
        return {k: float('nan') for k in ('mean', 'median', 'max', 'p90', 'p99', 'std')} | {'n': 0}
    return {
        'mean': float(e.mean()),
        'median': float(np.median(e)),
        'max': float(e.max()),
        'p90': float(np.percentile(e, 90)),
        'p99': float(np.percentile(e, 99)),
        'std': float(e.std()),
        'n': int(e.size),
    }


def format_stats(stats: dict, unit: float = 1e3, label: str = 'mm') -> str:
    return (
        f"mean {stats['mean'] * unit:.4f} {label}, median {stats['median'] * unit:.4f}, "
        f"p90 {stats['p90'] * unit:.4f}, p99 {stats['p99'] * unit:.4f}, "
        f"max {stats['max'] * unit:.4f} "
        f"(N = {stats['n']})"
    )


def _check_data(loads, tips):
    loads, tips = np.asarray(loads, dtype=float), np.asarray(tips, dtype=float)
    if (
        loads.ndim != 2
        or loads.shape[1] != 6
        or tips.shape != (loads.shape[0], 3)
        or loads.shape[0] == 0
    ):
        raise ValueError(
            f'need loads (N, 6) and tips (N, 3) with N > 0, got {loads.shape} and {tips.shape}'
        )
    if not (np.all(np.isfinite(loads)) and np.all(np.isfinite(tips))):
        raise ValueError('loads and tips must be finite')
    return loads, tips


def tip_errors(params: PRBParams, rod: RodSpec, loads, tips, options: SolverOptions | None = None):
    """Tip errors ||Y_k − Y_k^PRB|| (N,) of `params` on a data set, and the converged mask."""
    loads, tips = _check_data(loads, tips)
    chain = Chain(params, [rod.length], rod.EI)
    sol = solve(
        chain, Loads(forces=loads[:, None, :3], moments=loads[:, None, 3:]), options=options
    )
    err = np.linalg.norm(sol.kin.tip - tips, axis=1)
    return np.where(sol.converged, err, np.nan), sol.converged


def solve_timing(params: PRBParams, rod: RodSpec, loads, n_single: int = 50) -> dict:
    """
    Solve times of one clamped segment (s).

    Cold single-case solves (median, p99 over up to `n_single` cases) and a cold batched solve of
    all cases per case — the accuracy/speed trade-off of more links (the paper's Sec. 4.4).
    """
    loads = np.asarray(loads, dtype=float)
    chain = Chain(params, [rod.length], rod.EI)
    idx = np.linspace(0, len(loads) - 1, min(n_single, len(loads))).astype(int)
    ts = []
    for i in idx:
        t0 = time.perf_counter()
        solve(chain, Loads(forces=loads[i, None, :3], moments=loads[i, None, 3:]))
        ts.append(time.perf_counter() - t0)
    t0 = time.perf_counter()
    solve(chain, Loads(forces=loads[:, None, :3], moments=loads[:, None, 3:]))
    batched = (time.perf_counter() - t0) / len(loads)
    return {'single_median': float(np.median(ts)), 'single_p99': float(np.percentile(ts, 99)),
            'batched_per_case': batched}


class TipFitProblem:
    """
    The PRB tip positions of N load cases as a function of a model's free vector p.

    Warm-started batched solves and the analytic Jacobian de/dp (e = Y^PRB − Y, (N, 3)).
    """

    def __init__(
        self, model: Model, rod: RodSpec, loads, tips, options: SolverOptions | None = None
    ):
        self.model, self.rod = model, rod
        self.loads_arr, self.tips = _check_data(loads, tips)
        self.N = self.loads_arr.shape[0]
        self.loads = Loads(forces=self.loads_arr[:, None, :3], moments=self.loads_arr[:, None, 3:])
        self.options = options or SolverOptions(tol=1e-10)
        self.n_solves = 0
        self.solve_time = 0.0
        self._key = None
        self._cache = None
        self._p_last = self._x_last = self._dxdp_last = None

    def _predict(self, p):
        if self._x_last is None:
            return None
        x0 = self._x_last
        if self._dxdp_last is not None:
            x0 = x0 + self._dxdp_last @ (p - self._p_last)
        return x0

    def evaluate(self, p):
        """
        (e (N, 3), de/dp (N, 3, n_free), converged (N,)) at p (cached for repeated calls).

        Cases the warm start does not bring to convergence get `solve`'s load continuation from the
        straight shape; any still unconverged are flagged in `converged`.
        """
        p = np.asarray(p, dtype=float)
        key = p.tobytes()
        if key == self._key:
            return self._cache
        params = self.model.params(p)
        chain = Chain(params, [self.rod.length], self.rod.EI)
        t0 = time.perf_counter()
        sol = solve(chain, self.loads, x0=self._predict(p), options=self.options)
        sens = EquilibriumSensitivity(chain, self.loads, sol.x).wrt_parameters()
        self.solve_time += time.perf_counter() - t0
        self.n_solves += 1
        q, dq_dp = self.model.q_and_jacobian(p)
        de = sens.dtip_dq @ dq_dp
        e = sol.kin.tip - self.tips
        self._p_last, self._x_last, self._dxdp_last = p.copy(), sol.x, sens.dx_dq @ dq_dp
        self._key, self._cache = key, (e, de, sol.converged)
        return self._cache


@dataclass
class FitResult:
    model: str
    params: PRBParams
    p: np.ndarray
    names: list
    stats: dict                   # tip-error statistics on all cases (m)
    start_stats: dict             # the start parameters' statistics (m)
    errors: np.ndarray            # (N,) final tip errors (m)
    wall_time: float
    n_evaluations: int
    converged_cases: int
    history: list = field(default_factory=list)   # (stage, evaluation, objective m, elapsed s)
    message: str = ''
    at_bounds: list = field(default_factory=list)  # names of free parameters that ended on a bound
    start_errors: np.ndarray | None = None         # (N,) tip errors of the start parameters (m)

    def failure(self) -> str:
        """
        Why this fit must not be used ('' if it may).

        Cases the fitted parameters cannot solve, or a mean tip error worse than that of the start
        parameters.
        """
        n = len(self.errors)
        why = []
        if self.converged_cases < n:
            why.append(
                f'{n - self.converged_cases} of {n} case(s) do not converge with the fitted '
                'parameters'
            )
        if not np.isfinite(self.errors).any():
            why.append('no case converges with the fitted parameters')
        elif self.start_errors is not None:
            both = np.isfinite(self.errors) & np.isfinite(self.start_errors)     # like for like
            mean, start = self.errors[both].mean(), self.start_errors[both].mean()
            if both.any() and mean > start * (1 + 1e-9):
                why.append(f'the mean tip error {mean * 1e3:.4f} mm is worse than the start\'s '
                           f'{start * 1e3:.4f} mm (over the {int(both.sum())} cases both solve)')
        return '; '.join(why)


class _Monitor:
    """Progress on stderr: stage, evaluation, objective (mean tip error, mm), elapsed."""

    def __init__(self, stream=None, enabled=True):
        self.stream = stream or sys.stderr
        self.enabled = enabled
        self.t0 = time.perf_counter()
        self.history = []
        self.count = 0
        self._last_print = -1.0

    def __call__(self, stage, mean_err, force=False):
        self.count += 1
        el = time.perf_counter() - self.t0
        self.history.append((stage, self.count, float(mean_err), el))
        if self.enabled and (force or el - self._last_print > 0.5):
            self._last_print = el
            self.stream.write(f'prb fit [{stage}] evaluation {self.count}: mean tip error '
                              f'{mean_err * 1e3:.5f} mm, elapsed {el:.1f} s\n')
            self.stream.flush()


def _subset(N, size, seed=0):
    if N <= size:
        return np.arange(N)
    return np.sort(np.random.default_rng(seed).choice(N, size, replace=False))


def _stage_least_squares(prob: TipFitProblem, p0, mon, label, max_nfev):
    """Bounded Gauss–Newton-type fit of the smooth surrogate Σ||e_k||² (scipy TRF)."""
    lo, hi = prob.model.bounds()
    L = prob.rod.length
    sqN = np.sqrt(prob.N)

    def fun(u):
        e, _, _ = prob.evaluate(np.exp(u))
        mon(label, np.linalg.norm(e, axis=1).mean())
        return e.ravel() / (L * sqN)

    def jac(u):
        p = np.exp(u)
        _, de, _ = prob.evaluate(p)
        return de.reshape(-1, de.shape[-1]) * p[None, :] / (L * sqN)

    u0 = np.log(np.clip(p0, lo, hi))
    r = least_squares(fun, u0, jac=jac, bounds=(np.log(lo), np.log(hi)), method='trf', x_scale=1.0,
                      ftol=1e-10, xtol=1e-10, gtol=1e-10, max_nfev=max_nfev)
    return np.clip(np.exp(r.x), lo, hi)


def _stage_mean_error(prob: TipFitProblem, p0, mon, label, maxiter, ftol=1e-10):
    """L-BFGS-B on the paper's objective (1/N) Σ ||e_k|| (Eq. 19) with its analytic gradient."""
    lo, hi = prob.model.bounds()
    L = prob.rod.length

    def fg(u):
        p = np.exp(u)
        e, de, _ = prob.evaluate(p)
        d = np.linalg.norm(e, axis=1)
        mon(label, d.mean())
        w = np.divide(e, d[:, None], out=np.zeros_like(e), where=d[:, None] > 0)   # ∂||e||/∂e
        g = np.einsum('nk,nkp->p', w, de) / prob.N
        return d.mean() / L, g * p / L

    u0 = np.log(np.clip(p0, lo, hi))
    r = minimize(
        fg,
        u0,
        jac=True,
        method='L-BFGS-B',
        bounds=list(zip(np.log(lo), np.log(hi))),
        options={'maxiter': maxiter, 'maxfun': maxiter, 'ftol': ftol, 'gtol': 1e-9, 'maxls': 30},
    )
    return np.clip(np.exp(r.x), lo, hi), r


def fit(
    loads,
    tips,
    rod: RodSpec,
    model: Model | str = 'symmetric',
    n_links: int = 4,
    start: PRBParams | None = None,
    coarse: int = 1500,
    progress: bool = True,
    max_evaluations: int = 200,
    options: SolverOptions | None = None,
    stream=None,
) -> FitResult:
    """
    Fit a model's parameters to tip-load data; return the parameters and tip-error statistics.

    Loads (N, 6) in N and N·m, tips (N, 3) in m, in `prb_base`; one clamped segment of `rod`.
    `coarse`: size of the subset fitted first when N is larger (0 turns it off).
    """
    t0 = time.perf_counter()
    model = make_model(model, n_links) if isinstance(model, str) else model
    loads, tips = _check_data(loads, tips)
    N = loads.shape[0]
    start = start if start is not None else model.default_start()
    p = model.from_params(start)
    mon = _Monitor(stream, progress)
    full = TipFitProblem(model, rod, loads, tips, options)
    e0, _, conv0 = full.evaluate(p)
    start_err = np.where(conv0, np.linalg.norm(e0, axis=1), np.nan)
    mon('start', np.nanmean(start_err), force=True)
    budget = max(10, int(max_evaluations))
    if coarse and N > 1.5 * coarse:
        sub = _subset(N, int(coarse))
        prob = TipFitProblem(model, rod, loads[sub], tips[sub], options)
        p = _stage_least_squares(prob, p, mon, 'coarse least squares', budget // 4)
        p, _ = _stage_mean_error(prob, p, mon, 'coarse mean error', budget // 4)
        n_eval = prob.n_solves
        p, res = _stage_mean_error(full, p, mon, 'mean error', budget // 2)
    else:
        p = _stage_least_squares(full, p, mon, 'least squares', budget // 3)
        p, res = _stage_mean_error(full, p, mon, 'mean error', budget // 2)
        n_eval = 0
    e, _, conv = full.evaluate(p)
    err = np.where(conv, np.linalg.norm(e, axis=1), np.nan)
    mon('final', np.nanmean(err), force=True)
    params = model.params(p)
    msg = (
        ''
        if conv.all()
        else f'{int((~conv).sum())} case(s) did not converge with the final parameters'
    )
    lo, hi = model.bounds()
    at = [
        nm
        for nm, v, a, b in zip(model.names(), p, lo, hi)
        if v <= a * (1 + 1e-6) or v >= b * (1 - 1e-6)
    ]
    return FitResult(
        model=model.name,
        params=params,
        p=p,
        names=model.names(),
        stats=error_stats(err),
        start_stats=error_stats(start_err),
        errors=err,
        wall_time=time.perf_counter() - t0,
        n_evaluations=n_eval + full.n_solves,
        converged_cases=int(conv.sum()),
        history=mon.history,
        message=msg or str(res.message),
        at_bounds=at,
        start_errors=start_err,
    )
