"""
Calibration of the catheter's uncertain physical parameters from a calibration run.

Estimated, with their uncertainties: the stiffness scale s (EI = s · E_nominal · I), the dipole
moment |μ|, the dipole's tilt from the tip axis (t_y, t_z: rotations about the tip's y then z,
so d = R_y(t_y) R_z(t_z) e1) and the magnet mass m.

The run is a set of frames, each a field and gradient with what the sensors measured: tracked
shapes, the fixture positions (measured, with their sigma) and, when fitted, the fixtures' force
sensors. For parameters p, every frame is estimated by the fused MAP problem
(:mod:`prb_estimator.core.estimation.fused`, the one the estimator runs) with the model p; the
calibration is the MAP over p of all frames together, with a Gaussian prior around the nominal
values (the datasheet's tolerances):

    minimise  Σ_frames ||e_f(p)||² + ||(p − p0) / σ0||²

where e_f(p) are the frame's whitened residuals at its own optimum (the frame's unknowns are
profiled out). Gauss–Newton with Levenberg damping over the normalised q = (p − p0)/σ0, with the
profiled Jacobian from each frame's solution (:meth:`Calibration._jacobian`: the frame's KKT
system with the analytic partials of its residuals and equilibrium in p), so an iteration costs
one warm-started fused solve per frame. The covariance is the Gauss–Newton inverse, inflated by
the reduced χ² when the residuals are larger than their sigmas say (model-form error): an
honest, not an optimistic, uncertainty.

Only ratios are seen by shapes alone (|μ|/EI, m/EI); an absolute scale needs forces (sensors)
or fixtures that load the tube; the prior keeps what the data cannot tell at its tolerance.
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass, field

import numpy as np

from prb_estimator.core.estimation.config import ManipulatorConfig, dipole_direction
from prb_estimator.core.estimation.fused import FusedEstimator, Measurements
from prb_estimator.core.model import catheter
from prb_estimator.core.model.equilibrium import Equilibrium
from prb_estimator.core.model.params import RodSpec
from prb_estimator.core.model.sensitivity import EquilibriumSensitivity

NAMES = ('stiffness_scale', 'dipole_moment', 'dipole_tilt_y', 'dipole_tilt_z', 'magnet_mass')
UNITS = ('', 'A·m²', 'rad', 'rad', 'kg')
# the tracked shape's registration (camera calibration error), one offset for the whole run:
# m' = m + t (prb_base), estimated with the physical parameters when asked. A rotation is not
# estimated: it trades with the PRB's own shape error near the clamp, so it would absorb model
# error instead of camera error.
REGISTRATION_NAMES = ('shape_offset_x', 'shape_offset_y', 'shape_offset_z')
REGISTRATION_UNITS = ('m', 'm', 'm')
# where the fixtures really are: a correction δ_k of each measured fixture position in
# its two held directions, one for the whole run (the measurement error is the same in every
# frame), estimated with the parameters when asked; per frame the fixture then keeps only
# FIXTURE_FRAME_SIGMA (its compliance under the reactions)
FIXTURE_FRAME_SIGMA = 0.05e-3     # m


def fixture_names(n_contacts: int) -> tuple:
    return tuple(f'fixture_{k + 1}_{a}' for k in range(n_contacts) for a in ('h1', 'h2'))


@dataclass
class Prior:
    """Nominal values and their 1σ tolerances (the lab's datasheet)."""

    stiffness_scale: tuple = (1.0, 0.10)          # E ± 10 %
    dipole_moment: tuple = (catheter.DIPOLE_MOMENT, catheter.DIPOLE_MOMENT * 0.05)  # |μ| ± 5 %
    dipole_tilt_y: tuple = (0.0, math.radians(3.0))
    dipole_tilt_z: tuple = (0.0, math.radians(3.0))
    magnet_mass: tuple = (catheter.MAGNET_MASS, catheter.MAGNET_MASS * 0.05)
    shape_offset: tuple = (0.0, 0.5e-3)           # per axis, m

    @classmethod
    def around(
        cls, config: ManipulatorConfig, stiffness=0.10, dipole=0.05, tilt_deg=3.0, mass=0.05
    ) -> 'Prior':
        """Priors centred on a nominal configuration with relative tolerances."""
        return cls((1.0, stiffness), (config.dipole_moment, config.dipole_moment * dipole),
                   (0.0, math.radians(tilt_deg)), (0.0, math.radians(tilt_deg)),
                   (config.magnet_mass, max(config.magnet_mass * mass, 1e-9)))

    def arrays(self, registration: bool = False):
        v = np.array([getattr(self, n) for n in NAMES]
                     + ([self.shape_offset] * 3 if registration else []), dtype=float)
        if not (np.all(np.isfinite(v)) and np.all(v[:, 1] > 0)):
            raise ValueError('calibration priors need finite values and positive sigmas')
        return v[:, 0], v[:, 1]


@dataclass
class CalibrationResult:
    values: dict                 # name → estimate (SI)
    sigmas: dict                 # name → 1σ
    covariance: np.ndarray       # (5, 5) in SI units, NAMES order (+ REGISTRATION_NAMES: (8, 8))
    config: ManipulatorConfig    # the nominal configuration with the calibrated values
    chi2_per_dof: float          # of the frames' residuals at the optimum
    frames_used: int
    iterations: int
    converged: bool
    solve_time: float
    history: list = field(default_factory=list)   # cost per iteration

    @property
    def names(self) -> tuple:
        return tuple(self.values)

    @property
    def fixture_corrections(self) -> np.ndarray | None:
        """Return δ (n_contacts, 2) in each fixture's held directions (m); None: not calibrated."""
        names = [n for n in self.values if n.startswith('fixture_')]
        if not names:
            return None
        return np.array([self.values[n] for n in names]).reshape(-1, 2)

    @property
    def registration(self) -> np.ndarray | None:
        """Return the tracked shape's offset t (m), or None when not calibrated."""
        if 'shape_offset_x' not in self.values:
            return None
        return np.array([self.values[n] for n in REGISTRATION_NAMES])

    def model_covariance(self) -> np.ndarray:
        """
        Return the covariance (5, 5) of (relative EI, |μ|, t_y, t_z, m).

        The estimator's `calibration_covariance` (its stiffness relative to the calibrated value).
        """
        D = np.diag([1.0 / self.values['stiffness_scale'], 1.0, 1.0, 1.0, 1.0])
        C = D @ np.asarray(self.covariance)[:5, :5] @ D
        return 0.5 * (C + C.T)

    def node_values(self, nominal_youngs: float) -> dict:
        """
        Return the estimator_node parameters holding the calibration.

        The model, EI's relative sigma for the covariance, and the shape offset with its (largest)
        sigma as the per-frame prior.
        """
        v, sg = self.values, self.sigmas
        out = {'youngs_modulus': float(nominal_youngs * v['stiffness_scale']),
               'dipole_moment': float(v['dipole_moment']),
               'dipole_tilt': [float(v['dipole_tilt_y']), float(v['dipole_tilt_z'])],
               'magnet_mass': float(v['magnet_mass']),
               'stiffness_sigma': float(sg['stiffness_scale'] / v['stiffness_scale']),
               'calibration_covariance': [float(c) for c in self.model_covariance().ravel()]}
        if self.registration is not None:
            out['tracked_shape_offset'] = [float(x) for x in self.registration]
            out['shape_offset_sigma'] = float(max(sg[n] for n in REGISTRATION_NAMES))
            out['shape_rotation_sigma'] = 0.0
        d = self.fixture_corrections
        if d is not None:            # held directions y, z of prb_base (the lab's fixtures)
            out['constraint_offsets'] = [float(v) for dk in d for v in (0.0, dk[0], dk[1])]
            worst = max(sg[n] for n in self.values if n.startswith('fixture_'))
            out['constraint_sigma'] = float(math.hypot(worst, FIXTURE_FRAME_SIGMA))
        return out


@dataclass
class _Solved:
    """The frames solved at parameters p: per frame (measurements, unknowns z, sampled shape)."""

    p: np.ndarray
    fe: FusedEstimator
    frames: list                 # per frame that converged the triple, else None
    sizes: list                  # the number of residuals of each frame


def _magnet_jacobian_terms(chain, eq: Equilibrium, z: np.ndarray) -> np.ndarray:
    """
    Return ∂J/∂p (4, n_dof, N) of the scaled joint rows' Jacobian J for p = (|μ|, t_y, t_z, m).

    The magnet's part of J is linear in the dipole μ = |μ| R_tip d and the weight m g, so each
    derivative is J with the magnet's derivative in place of the magnet, less J without it.
    """
    mag = eq.loads.magnet
    d = np.asarray(mag.direction, dtype=float)
    tz = float(np.arcsin(np.clip(d[1], -1.0, 1.0)))
    ty = float(np.arctan2(-d[2], d[0]))
    cy, sy, cz, sz = math.cos(ty), math.sin(ty), math.cos(tz), math.sin(tz)
    mu = float(mag.dipole_moment)
    parts = [(1.0, d, 0.0), (mu, (-sy * cz, 0.0, -cy * cz), 0.0),
             (mu, (-cy * sz, cz, sy * sz), 0.0), (0.0, d, 1.0)]
    n = chain.n_dof

    def jac(moment, direction, mass):
        m = dataclasses.replace(mag, dipole_moment=moment, direction=tuple(direction), mass=mass)
        loads = dataclasses.replace(eq.loads, magnet=m)
        return Equilibrium(chain, loads).evaluate(z[None])[1][0, :n]
    J0 = jac(0.0, d, 0.0)
    return np.stack([jac(*part) - J0 for part in parts])


def configured(nominal: ManipulatorConfig, p: np.ndarray) -> ManipulatorConfig:
    """Return the nominal configuration with parameters p (NAMES order)."""
    s, mu, ty, tz, m = (float(v) for v in p)
    rod = nominal.rod
    return dataclasses.replace(
        nominal,
        rod=RodSpec(rod.length, rod.youngs_modulus * s, rod.second_moment),
        dipole_moment=mu,
        magnet_mass=m,
        dipole_direction=dipole_direction(ty, tz),
    )


def register_shape(points: np.ndarray, offset) -> np.ndarray:
    """Return the tracked points in prb_base after the registration: m + t."""
    return np.asarray(points, dtype=float) + np.asarray(offset, dtype=float).reshape(3)


class Calibration:
    """
    The profiled calibration problem over a set of frames.

    With `registration`, the tracked shape's offset is a global unknown of the run (the frames' own
    registration priors are then not used).
    """

    def __init__(self, nominal: ManipulatorConfig, frames: list, prior: Prior | None = None,
                 registration: bool = False, fixtures: bool = False):
        if not frames:
            raise ValueError('calibration needs at least one frame')
        for k, f in enumerate(frames):
            if not isinstance(f, Measurements):
                raise TypeError(f'frame {k}: expected Measurements')
        self.nominal, self.frames = nominal, list(frames)
        self.registration = bool(registration)
        if self.registration:
            if any(f.tracked_shape is None for f in self.frames):
                raise ValueError(
                    'a calibration of the shape registration needs a tracked shape in every frame'
                )
            self.frames = [
                dataclasses.replace(f, shape_offset_sigma=0.0, shape_rotation_sigma=0.0)
                for f in self.frames
            ]
        self.fixtures = bool(fixtures)
        nc = len(nominal.contact_arc_lengths)
        if self.fixtures:
            if nc == 0 or any(
                c.position is None or c.sigma <= 0 for f in self.frames for c in f.contacts
            ):
                raise ValueError(
                    'a calibration of the fixture positions needs every fixture measured, '
                    'with a sigma'
                )
            # the measurement's sigma: the prior
            sig_c = max(c.sigma for f in self.frames for c in f.contacts)
            self.frames = [
                dataclasses.replace(
                    f,
                    contacts=[
                        dataclasses.replace(c, sigma=min(c.sigma, FIXTURE_FRAME_SIGMA))
                        for c in f.contacts
                    ],
                )
                for f in self.frames
            ]
        self.names = NAMES + (REGISTRATION_NAMES if self.registration else ()) + \
            (fixture_names(nc) if self.fixtures else ())
        self.prior = prior or Prior.around(nominal)
        self.p0, self.s0 = self.prior.arrays(self.registration)
        if self.fixtures:
            self.p0 = np.concatenate([self.p0, np.zeros(2 * nc)])
            self.s0 = np.concatenate([self.s0, np.full(2 * nc, sig_c)])
        self._n_reg = 3 if self.registration else 0
        if self.p0[0] <= 0 or self.p0[1] < 0 or self.p0[4] < 0:
            raise ValueError('nominal stiffness scale must be positive, |μ| and magnet mass ≥ 0')
        self._warm = [None] * len(self.frames)

    def _measurement(self, k: int, p: np.ndarray) -> Measurements:
        """Return frame k with parameters p: the tracked shape registered, the fixtures moved."""
        meas = self.frames[k]
        if self.registration:
            meas = dataclasses.replace(
                meas,
                tracked_shape=register_shape(meas.tracked_shape, p[len(NAMES):len(NAMES) + 3]),
            )
        if self.fixtures:
            d = p[len(NAMES) + self._n_reg:].reshape(-1, 2)
            meas = dataclasses.replace(
                meas,
                contacts=[
                    dataclasses.replace(
                        c,
                        position=np.asarray(c.position, float) + np.asarray(c.held, float) @ dk,
                    )
                    for c, dk in zip(meas.contacts, d)
                ],
            )
        return meas

    def _evaluate(self, q: np.ndarray):
        """
        Solve every frame for normalised parameters q from the kept warm starts.

        Return (whitened residuals, frames converged, the solved state for :meth:`_jacobian` and
        :meth:`_keep`), or (None, 0, None) for parameters outside their domain. A frame that
        fails contributes zeros.
        """
        p = self.p0 + self.s0 * q
        if p[0] <= 0 or p[1] < 0 or p[4] < 0:
            return None, 0, None
        fe = FusedEstimator(configured(self.nominal, p[:len(NAMES)]))
        out, solved, ok = [], [], 0
        for k in range(len(self.frames)):
            meas = self._measurement(k, p)
            fe.z = None if self._warm[k] is None else self._warm[k].copy()
            est = fe.estimate(meas, warm=True, covariance=False)
            e = fe.last_residuals
            if est.converged:
                ok += 1
                # the frame's sampled tracked shape, kept for its Jacobian (sampled once)
                solved.append((meas, fe.z.copy(), fe._targets(meas)))
            else:
                e = np.zeros_like(e)
                solved.append(None)
            out.append(e)
        return np.concatenate(out), ok, _Solved(p, fe, solved, [len(e) for e in out])

    def _keep(self, state) -> None:
        """Warm-start the next solves from the converged frames of `state`."""
        for k, f in enumerate(state.frames):
            if f is not None:
                self._warm[k] = f[1].copy()

    def frame_residuals(self, q: np.ndarray, keep_warm: bool = False) -> tuple[np.ndarray, int]:
        """
        Return the whitened residuals of every frame at its optimum for normalised parameters q.

        Also the number of frames whose estimate converged (a frame that fails contributes zeros).
        """
        e, ok, state = self._evaluate(q)
        if keep_warm and state is not None:
            self._keep(state)
        return e, ok

    def jacobian(self, q: np.ndarray) -> np.ndarray:
        """
        Return the profiled residuals' Jacobian ∂e/∂q at normalised parameters q (analytic).

        The frames are solved from the kept warm starts, which are left as they are.
        """
        e, _, state = self._evaluate(q)
        if state is None:
            raise ValueError('the parameters are outside their domain (stiffness, |μ|, mass)')
        return self._jacobian(state)

    def _jacobian(self, state) -> np.ndarray:
        """
        ∂e/∂q of the profiled residuals from the frames' solutions in `state`.

        Each frame is min ½|e(z, p)|² subject to g(z, p) = 0 with its unknowns z profiled out.
        Differentiating its optimality conditions Eᵀe + Gᵀν = 0, g = 0, z moves with p by the KKT
        system [EᵀE Gᵀ; G 0] [dz; dν] = −[Eᵀ ∂e/∂p + (∂G/∂p)ᵀ ν; ∂g/∂p], so de/dp = E dz + ∂e/∂p.
        The frame's second derivatives in z are left out (its Gauss–Newton Hessian EᵀE, as its
        own solve): the columns agree with differences of re-solved frames to about 1e-3; the
        mixed terms (∂G/∂p)ᵀν are kept (without them the stiffness column is some 10 % off).
        The gradient eᵀ de/dp = eᵀ ∂e/∂p + νᵀ ∂g/∂p is the profiled cost's exact one. The
        partials at fixed unscaled unknowns: the scaled joint rows Θ − τ/K gain Θ/s with the
        stiffness scale s (K = s K_nominal), their Jacobian I/s in Θ, and move with the magnet
        (|μ|, tilt, mass) by the equilibrium's sensitivity, their Jacobian by the magnet's linear
        part (:func:`_magnet_jacobian_terms`); the tracked points' residuals (r − m − t)/σ_s by
        −1/σ_s per axis with the offset t; a soft fixture's rows Hᵀ(P − c − H δ)/σ_c by
        −HᵀH/σ_c with its correction δ. A frame that failed contributes zero rows.
        """
        P = len(self.names)
        fe, p = state.fe, state.p
        n = fe.chain.n_dof
        blocks = []
        for (meas_k, size) in zip(state.frames, state.sizes):
            if meas_k is None:
                blocks.append(np.zeros((size, P)))
                continue
            meas, z, targets = meas_k
            eq = fe._equilibrium(meas)
            g, G, e, E, _ = fe.residuals(eq, meas, z, targets)
            Ne, N = eq.n_unknowns, len(z)
            x = z[:Ne] * eq.col_scale
            mh = G.shape[0]
            # the multipliers of the hard rows: Eᵀe + Gᵀν = 0 at the optimum
            nu = np.linalg.lstsq(G.T, -(E.T @ e), rcond=None)[0]
            gp = np.zeros((mh, P))
            gp[:n, 0] = x[:n] / p[0]
            mixed = np.zeros((N, P))             # (∂G/∂p)ᵀ ν
            mixed[:n, 0] = nu[:n] / p[0]
            if eq.loads.magnet is not None:
                sens = EquilibriumSensitivity(fe.chain, eq.loads, x)
                gp[:n, 1:5] = sens.d_magnet()[0][:n] * eq.row_scale[:n, None]
                dJ = _magnet_jacobian_terms(fe.chain, eq, z[:Ne])
                mixed[:Ne, 1:5] = np.einsum('pij,i->jp', dJ, nu[:n])
            ep = np.zeros((len(e), P))
            # the rows of FusedEstimator.residuals: soft fixtures, then per contact its sensor
            # (when read) and its force prior, then the tracked points
            soft = [k for k, c in enumerate(meas.contacts)
                    if c.position is not None and c.sigma > 0]
            if self.fixtures:
                c0 = len(NAMES) + self._n_reg
                for row, k in enumerate(soft):
                    c = meas.contacts[k]
                    H = np.asarray(c.held, dtype=float)
                    ep[2 * row:2 * row + 2, c0 + 2 * k:c0 + 2 * k + 2] = -(H.T @ H) / c.sigma
            if self.registration:
                first = 2 * len(soft) + sum(2 + 2 * (c.force is not None) for c in meas.contacts)
                npt = len(targets[0])               # the tracked points (FusedEstimator._targets)
                rows = ep[first:first + 3 * npt].reshape(npt, 3, P)
                w = FusedEstimator.shape_weight(meas)
                rows[:, :, len(NAMES):len(NAMES) + 3] = -np.eye(3) * w
            K = np.zeros((N + mh, N + mh))
            K[:N, :N] = E.T @ E
            K[:N, N:] = G.T
            K[N:, :N] = G
            rhs = -np.concatenate([E.T @ ep + mixed, gp])
            try:
                dz = np.linalg.solve(K, rhs)[:N]
            except np.linalg.LinAlgError:
                dz = np.linalg.lstsq(K, rhs, rcond=None)[0][:N]
            blocks.append(E @ dz + ep)
        return np.concatenate(blocks) * self.s0[None, :]

    def solve(
        self, max_iter: int = 15, tol: float = 1e-6, progress=None
    ) -> CalibrationResult:
        t0 = time.perf_counter()
        q = np.zeros(len(self.names))
        e, ok, state = self._evaluate(q)
        if e is None or ok < len(self.frames):
            raise ValueError(
                f'only {ok} of {len(self.frames)} calibration frames converge at the nominal '
                'parameters'
            )
        self._keep(state)
        cost = float(e @ e + q @ q)
        history, lam, converged, it = [cost], 1e-3, False, 0
        J = None
        for it in range(1, max_iter + 1):
            J = self._jacobian(state)
            A = J.T @ J + np.eye(len(q))             # + prior (identity in normalised units)
            g = J.T @ e + q
            while True:
                dq = -np.linalg.solve(A + lam * np.diag(np.diag(A)), g)
                e1, ok1, state1 = self._evaluate(q + dq)
                c1 = (
                    math.inf
                    if e1 is None or ok1 < len(self.frames)
                    else float(e1 @ e1 + (q + dq) @ (q + dq))
                )
                if c1 <= cost:
                    lam = max(lam / 10, 1e-9)
                    break
                lam *= 10
                if lam > 1e8:
                    break
            if c1 > cost:
                converged = True                     # no descent left: at the minimum
                break
            # the accepted step's solves are those at the new q (from the same warm starts)
            q = q + dq
            e, state = e1, state1
            self._keep(state)
            decrease = cost - c1
            cost = c1
            history.append(cost)
            if progress is not None:
                progress(it, cost, self.p0 + self.s0 * q)
            if decrease <= tol * cost or np.max(np.abs(dq)) < 1e-4:
                converged = True
                break
        A = J.T @ J + np.eye(len(q)) if J is not None else np.eye(len(q))
        dof = max(e.size - len(q), 1)
        chi2 = float(e @ e) / dof
        Sq = np.linalg.inv(A) * max(1.0, chi2)
        p = self.p0 + self.s0 * q
        S = Sq * np.outer(self.s0, self.s0)
        values = dict(zip(self.names, (float(v) for v in p)))
        sigmas = dict(zip(self.names, (float(v) for v in np.sqrt(np.diag(S)))))
        return CalibrationResult(
            values,
            sigmas,
            S,
            configured(self.nominal, p[: len(NAMES)]),
            chi2,
            len(self.frames),
            it,
            converged,
            time.perf_counter() - t0,
            history,
        )


def calibrate(
    nominal: ManipulatorConfig,
    frames: list,
    prior: Prior | None = None,
    registration: bool = False,
    fixtures: bool = False,
    **kw,
) -> CalibrationResult:
    """
    Calibrate from frames (fused-problem Measurements with sensor forces where there are any).

    `fixtures`: also where the fixtures are (a correction of their measured positions).
    """
    return Calibration(nominal, frames, prior, registration, fixtures).solve(**kw)
