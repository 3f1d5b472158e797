"""
Fused maximum-a-posteriori estimation of shape, contact forces and fixture positions.

One weighted least-squares problem over the PRB joints Θ, the lateral contact forces λ_k
(F_k = H_k λ_k, Sec. 4.3) and the fixture positions, constrained by the PRB equilibrium:

    minimise  ½ Σ ||e_i||²   subject to   g(Θ, λ) = K Θ − Jᵀ W(Θ, λ) = 0      (Eqs. 14–15, 25–28)

with the whitened measurement residuals e (each divided by its sigma):
- fixture k (measured position c_k, sigma σ_c):  H_kᵀ (P_k(Θ) − c_k) / σ_c;  the estimated fixture
  position is the manipulator's point P_k(Θ) there (the fixture holds it, the tube slides);
  σ_c = 0 makes the fixture exact (a hard constraint, the `constraints` mode of the paper);
- tracked shape (points m_p, sigma σ_s): (r(s_p; Θ) − m_p) / σ_s at every tracked point, with s_p
  the point's own arc length along the tracked curve (its cumulative chord length) and r(s; Θ)
  the chain's point at that arc length (on its link, or on the rigid magnet beyond the tip),
  σ_s shared over `shape_point_spacing` ℓ when the points' errors are correlated (a fitted
  curve): each point h apart weighs √min(1, h/ℓ) / σ_s (:meth:`FusedEstimator.shape_weight`);
- measured contact forces (force sensors, sigma σ_f, optional): (H_k λ_k − f_k) / σ_f;
- a prior on λ (σ_prior, 1 N unless given: the scale of the contact forces expected) that keeps
  unobservable forces finite and, with close fixtures, their opposing swings bounded;
- optionally the session's scales as unknowns with priors, the stiffness's relative error ε and
  the field's gain γ (K → (1 + ε) K, (B, G) → (1 + γ) (B, G)), and an axial friction reaction
  λ_x,k along each fixture's free direction with the prior 2σ = μ_f (|F_lat|² + f0²)^½ (the
  friction cone |F_x| ≤ μ_f |F_lat| as a smooth prior).
The field and gradient enter as the (configuration-dependent) magnetic load.

Solved by constrained Gauss–Newton (SQP with the Gauss–Newton Hessian): each iteration solves
the KKT system [EᵀE Gᵀ; G 0] with the analytic equilibrium Jacobian G of
:class:`~prb_estimator.core.model.equilibrium.Equilibrium` and the analytic point Jacobians
∂r_p/∂Θ_i = a_i × (r_p − r_i); warm-started from the previous estimate. The covariance of the
unknowns is the Gauss–Newton inverse restricted to the equilibrium manifold (null space Z of G):
Σ = Z (Zᵀ EᵀE Z)⁻¹ Zᵀ, and that of contact force k is H_k Σ_λk H_kᵀ.
"""
from __future__ import annotations

import dataclasses
import functools
import math
import time
from dataclasses import dataclass, field

import numpy as np
from scipy.linalg import null_space

from prb_estimator.core import compiled
from prb_estimator.core.estimation.config import ManipulatorConfig
from prb_estimator.core.estimation.estimate import Estimate
from prb_estimator.core.estimation.fixtures import EstimateShape
from prb_estimator.core.model.chain import Chain
from prb_estimator.core.model.equilibrium import Equilibrium
from prb_estimator.core.model.loads import HELD_YZ, Fixture, Loads
from prb_estimator.core.model.solvers import SolverOptions, out_of_time, solve
from prb_estimator.core.model.sensitivity import EquilibriumSensitivity
from prb_estimator.core.screw import cross, skew
from prb_estimator.core.vision.curves import measured_arc_length


@dataclass
class ContactMeasurement:
    """
    What is known about fixture k.

    Its measured position (3,) in prb_base (None: unknown), the position's sigma (m; 0 = exact),
    the held directions (3, 2), and optionally a measured force on the manipulator (3,) with its
    sigma (N).
    """

    position: np.ndarray | None = None
    sigma: float = 0.0
    held: np.ndarray = field(default_factory=lambda: HELD_YZ.copy())
    force: np.ndarray | None = None
    force_sigma: float = 0.0


@dataclass
class Measurements:
    """One frame of inputs, in prb_base (SI)."""

    field: np.ndarray
    gradient: np.ndarray = field(default_factory=lambda: np.zeros((3, 3)))
    # ContactMeasurement per fixture, base to tip
    contacts: list = field(default_factory=list)
    tracked_shape: np.ndarray | None = None               # (n, 3) base to tip
    shape_sigma: float = 0.0                               # m per tracked point
    # known tip load besides the magnet (N, N·m)
    tip_force: np.ndarray | None = None
    tip_moment: np.ndarray | None = None
    # False: no magnetic or weight load (known tip loads only)
    magnet: bool = True
    # arc length over which the tracked points' errors are independent (0: every point is)
    shape_point_spacing: float = 0.0                       # m
    # registration of the tracked shape (camera calibration error): an unknown rigid offset t and
    # small rotation ω about the base, m' = m + ω × m + t, with these prior sigmas (0: none)
    shape_offset_sigma: float = 0.0                        # m
    shape_rotation_sigma: float = 0.0                      # rad
    # load uncertainty for the covariance only (relative, 1σ): the field and gradient (coil model,
    # |μ|) and the joint stiffnesses (EI)
    field_sigma: float = 0.0
    stiffness_sigma: float = 0.0
    # the calibration's covariance (5, 5) of (relative EI, |μ|, tilt_y, tilt_z, magnet mass), in
    # the covariance only; replaces stiffness_sigma when given
    parameter_covariance: np.ndarray | None = None
    # the session's scales as unknowns (without a calibration covariance): the stiffness's
    # relative error ε (K → (1 + ε) K) and the field's gain γ ((B, G) → (1 + γ) (B, G)), each
    # with a prior (mean, sigma): by default (0, stiffness_sigma) and (0, field_sigma); a live
    # estimator carries its posterior from frame to frame
    scale_unknowns: bool = False
    stiffness_prior: tuple | None = None
    gain_prior: tuple | None = None
    # fixture friction μ_f: an axial reaction F_x along each fixture's free direction with
    # |F_x| ≤ μ_f |F_lateral| (a prior, 2σ at the cone's edge); 0 = the fixture slides freely
    friction_coefficient: float = 0.0


#: the friction prior's force floor f0 (N): 2σ of an axial friction is μ_f (|F_lat|² + f0²)^½
FRICTION_FLOOR = 1e-3
#: most tracked points one estimate fuses (more are averaged in runs; 0.8 mm apart on 82 mm, far
#: below the PRB links' length and the tracker's knot spacing)
MAX_FUSED_POINTS = 100


@dataclass
class FusedEstimate(Estimate):
    force_covariance: np.ndarray = None       # (n_contacts, 3, 3) N², prb_base
    contact_positions: np.ndarray = None      # (n_contacts, 3) m, as estimated
    position_covariance: np.ndarray = None    # (n_contacts, 3, 3) m²
    cost: float = math.nan                    # ½ Σ e² at the optimum (whitened)
    n_measurements: int = 0
    # the session's scales when estimated (Measurements.scale_unknowns): (value, sigma) of the
    # stiffness's relative error and of the field's gain; None when not estimated
    stiffness_error: tuple | None = None
    field_gain_error: tuple | None = None
    # condition number of the reduced normal matrix (the problem on the equilibrium manifold);
    # inf when its elimination failed (the fallbacks used), nan when not computed
    conditioning: float = math.nan


def free_direction(held) -> np.ndarray:
    """Return a fixture's free direction x_k = h_1 × h_2 (unit): the axis its tube slides along."""
    H = np.asarray(held, dtype=float)
    x = np.cross(H[:, 0], H[:, 1])
    return x / np.linalg.norm(x)


def validate_measurements(meas: Measurements, n_contacts: int) -> None:
    """Raise ValueError with a one-line reason for anything that must not be estimated from."""
    validate_field(meas)
    validate_parts(meas, n_contacts)


def validate_field(meas: Measurements) -> None:
    """:func:`validate_measurements` of the field, gradient and the scalar sigmas."""
    B, G = np.asarray(meas.field, dtype=float), np.asarray(meas.gradient, dtype=float)
    if (
        B.shape != (3,)
        or G.shape != (3, 3)
        or not (np.all(np.isfinite(B)) and np.all(np.isfinite(G)))
    ):
        raise ValueError('field must be 3 finite values and gradient 3×3 finite values')
    for name in ('shape_offset_sigma', 'shape_rotation_sigma', 'field_sigma', 'stiffness_sigma',
                 'friction_coefficient'):
        v = getattr(meas, name)
        if not (math.isfinite(v) and v >= 0):
            raise ValueError(f'{name} must be finite and ≥ 0, got {v}')
    for name in ('stiffness_prior', 'gain_prior'):
        v = getattr(meas, name)
        if v is not None and not (len(v) == 2 and math.isfinite(v[0]) and math.isfinite(v[1])
                                  and v[1] >= 0):
            raise ValueError(f'{name} must be (finite mean, finite sigma ≥ 0), got {v}')


def validate_parts(meas: Measurements, n_contacts: int) -> None:
    """:func:`validate_measurements` of the contacts, the calibration covariance and the shape."""
    if len(meas.contacts) != n_contacts:
        raise ValueError(
            f'{len(meas.contacts)} contact measurement(s) for {n_contacts} contact(s)'
        )
    for k, c in enumerate(meas.contacts):
        if not (math.isfinite(c.sigma) and c.sigma >= 0):
            raise ValueError(
                f'contact {k + 1}: position sigma must be finite and ≥ 0, got {c.sigma}'
            )
        if c.position is not None:
            p = np.asarray(c.position, dtype=float)
            if p.shape != (3,) or not np.all(np.isfinite(p)):
                raise ValueError(f'contact {k + 1}: position must be 3 finite values')
        elif c.sigma == 0:
            pass                     # unknown position: estimated (needs the tracked shape)
        if c.force is not None:
            f = np.asarray(c.force, dtype=float)
            if (
                f.shape != (3,)
                or not np.all(np.isfinite(f))
                or not (math.isfinite(c.force_sigma) and c.force_sigma > 0)
            ):
                raise ValueError(
                    f'contact {k + 1}: force must be 3 finite values with a positive sigma'
                )
    if meas.parameter_covariance is not None:
        C = np.asarray(meas.parameter_covariance, dtype=float)
        if (
            C.shape != (5, 5)
            or not np.all(np.isfinite(C))
            or not np.allclose(C, C.T, rtol=1e-9, atol=1e-30)
            or np.linalg.eigvalsh(C).min() < -1e-12 * max(np.abs(C).max(), 1e-300)
        ):
            raise ValueError(
                'parameter covariance must be a finite, symmetric, positive semi-definite '
                '5×5 matrix'
            )
    if meas.tracked_shape is not None:
        P = np.asarray(meas.tracked_shape, dtype=float)
        if P.ndim != 2 or P.shape[1] != 3 or len(P) < 5 or not np.all(np.isfinite(P)):
            raise ValueError('tracked shape needs at least 5 finite 3D points')
        if not (math.isfinite(meas.shape_sigma) and meas.shape_sigma > 0):
            raise ValueError(f'tracked shape sigma must be positive, got {meas.shape_sigma}')


class FusedEstimator:
    """Warm-started fused MAP estimates for one manipulator configuration."""

    def __init__(self, config: ManipulatorConfig, options: SolverOptions | None = None,
                 force_prior_sigma: float = 1.0, max_iter: int = 25, step_tol: float = 1e-10):
        self.config = config
        self.options = options or SolverOptions()
        self.chain = Chain(config.params, config.segment_lengths, config.rod.EI)
        self.nc = len(config.contact_arc_lengths)
        self.force_prior_sigma = float(force_prior_sigma)
        self.max_iter, self.step_tol = max_iter, step_tol
        ch = self.chain
        self._weight = config.tube_weight(ch)
        # arc length of every joint point
        self._joint_arc = np.concatenate([[0.0], np.cumsum(ch.link_len)])
        # dof i turns the points of link l when its joint is proximal to the link's far point:
        # row l + 1 (row NL + 1: the magnet beyond the tip, turned by every dof)
        self.moves = (
            np.arange(len(self._joint_arc))[:, None] > np.repeat(ch.point_of_joint, 2)[None, :]
        ).astype(float)
        if config.magnet_length:
            self.moves = np.vstack([self.moves, np.ones(ch.n_dof)])
        # warm start (scaled unknowns), the tracked points it was solved with, and the estimate
        # before it with its tracked points (the start's extrapolation)
        self.z, self._z_targets, self._z_prev, self._z_own = None, None, None, None
        # (tracked shape, its sigma, its points on the chain): a shape is placed once, not
        # once per field it is fused with
        self._sampled = (None, None, None)
        self._weighted = None             # (tracked shape, sigma, point spacing, its weight)
        # the compiled kernels (prb_estimator.core.compiled), chosen once
        self.kernels = compiled.active()
        gravity = np.asarray(config.gravity, dtype=np.float64).ravel()
        self._gravity, self._no_gravity = gravity.copy(), np.zeros(3)
        self._shape = EstimateShape(config, self.chain.base_rotation)
        self._checked = None          # the measurement parts last validated (identities)
        self._fixtures = None         # (contacts list, its Fixtures)
        self._contact_arrays = None   # (contacts list, its arrays for the kernels)
        self._covariance_root = None  # (calibration covariance, V √w of it)
        self._problem = None          # (what it was built for, the kernels' arguments)
        self._no_loads = np.zeros((ch.n_seg, 3))
        self._no_loads.flags.writeable = False

    def reset(self) -> None:
        self.z, self._z_prev, self._z_targets, self._z_own = None, None, None, None

    # -- the problem ------------------------------------------------------------------------------
    def _equilibrium(self, meas: Measurements) -> Equilibrium:
        cfg, m = self.config, self.chain.n_seg
        kept = self._fixtures
        if kept is None or kept[0] is not meas.contacts:     # one list per contacts list
            kept = self._fixtures = (meas.contacts, [
                Fixture(
                    k,
                    np.zeros(3) if c.position is None else np.asarray(c.position, dtype=float),
                    np.asarray(c.held, dtype=float),
                )
                for k, c in enumerate(meas.contacts)
            ])
        fixtures = kept[1]
        mag = cfg.magnet(meas.field, meas.gradient) if meas.magnet else None
        if meas.tip_force is None and meas.tip_moment is None:   # shared, read-only zeros
            return Equilibrium(self.chain, Loads(forces=self._no_loads, moments=self._no_loads,
                                                 magnet=mag, fixtures=fixtures,
                                                 point_forces=self._weight))
        F, M = np.zeros((m, 3)), np.zeros((m, 3))
        if meas.tip_force is not None:
            F[-1] = np.asarray(meas.tip_force, dtype=float)
        if meas.tip_moment is not None:
            M[-1] = np.asarray(meas.tip_moment, dtype=float)
        if not (np.all(np.isfinite(F)) and np.all(np.isfinite(M))):
            raise ValueError('tip force and moment must be finite')
        return Equilibrium(self.chain, Loads(forces=F, moments=M, magnet=mag, fixtures=fixtures,
                                             point_forces=self._weight))

    @staticmethod
    def n_registration(meas: Measurements) -> int:
        """Unknowns of the tracked shape's registration: offset (3) and rotation (3) when asked."""
        if meas.tracked_shape is None:
            return 0
        return 3 * (meas.shape_offset_sigma > 0) + 3 * (meas.shape_rotation_sigma > 0)

    @staticmethod
    def scale_priors(meas: Measurements) -> tuple:
        """
        Return the priors (mean, sigma) of the stiffness's error and the field's gain, or None.

        None for one not estimated: not asked (scale_unknowns), a calibration covariance given
        (it holds both), no magnet (the gain), or a zero prior sigma.
        """
        if not meas.scale_unknowns or meas.parameter_covariance is not None:
            return None, None
        k = meas.stiffness_prior or (0.0, meas.stiffness_sigma)
        g = (meas.gain_prior or (0.0, meas.field_sigma)) if meas.magnet else (0.0, 0.0)
        return (k if k[1] > 0 else None), (g if g[1] > 0 else None)

    def n_session(self, meas: Measurements) -> int:
        """Unknowns after the registration: the axial frictions and the session's scales."""
        k, g = self.scale_priors(meas)
        n_fric = len(meas.contacts) if meas.friction_coefficient > 0 else 0
        return n_fric + (k is not None) + (g is not None)

    def _extra(self, meas: Measurements) -> np.ndarray:
        """Return the kernels' `extra` vector (prb_estimator.core.kernels.fused) of `meas`."""
        from prb_estimator.core.kernels import fused as kf
        v = np.zeros(kf.EXTRA_SIZE)
        v[kf.FRICTION], v[kf.FRICTION_FLOOR] = meas.friction_coefficient, FRICTION_FLOOR
        k, g = self.scale_priors(meas)
        if k is not None:               # the column scale: the configured sigma (one per session)
            v[kf.STIFFNESS_SCALE] = meas.stiffness_sigma or k[1]
            v[kf.STIFFNESS_MEAN], v[kf.STIFFNESS_SIGMA] = k
        if g is not None:
            v[kf.GAIN_SCALE] = meas.field_sigma or g[1]
            v[kf.GAIN_MEAN], v[kf.GAIN_SIGMA] = g
        return v

    def _kernel_problem(self, meas: Measurements, targets) -> tuple:
        """
        Return the compiled kernels' arguments after z (prb_estimator.core.kernels.fused).

        Built without an Equilibrium: all but the magnet vector are kept while the same contacts
        list, tracked points and sigmas come again (every field between two shapes); the magnet
        vector is the configuration's with this field and gradient.
        """
        from prb_estimator.core.kernels import fused as kf
        key = (meas.contacts, targets, meas.shape_sigma, meas.shape_point_spacing,
               meas.shape_offset_sigma,
               meas.shape_rotation_sigma, meas.tip_force, meas.tip_moment, meas.magnet,
               meas.friction_coefficient > 0)
        kept = self._problem
        if kept is None or any(a is not b for a, b in zip(kept[0], key)):
            kept = self._problem = (key, self._kernel_problem_of(meas, targets))
        args = kept[1] + (self._extra(meas),)
        if not meas.magnet:
            return args
        mag = self._magnet_template.copy()
        mag[1:4] = meas.field
        mag[4:13] = np.reshape(meas.gradient, 9)
        return args[:kf.MAGNET_ARGUMENT] + (mag,) + args[kf.MAGNET_ARGUMENT + 1:]

    def _kernel_problem_of(self, meas: Measurements, targets) -> tuple:
        from prb_estimator.core.kernels import equilibrium as ke
        eq = self._equilibrium(meas)
        nc = len(meas.contacts)
        kind = np.zeros(nc, dtype=np.int64)
        sigma, force_sigma = np.zeros(nc), np.zeros(nc)
        has_force = np.zeros(nc, dtype=np.bool_)
        force_held = np.zeros((nc, 2))
        for k, c in enumerate(meas.contacts):
            if c.position is not None:
                kind[k] = 1 if c.sigma == 0 else 2
                sigma[k] = c.sigma
            if c.force is not None:
                has_force[k], force_sigma[k] = True, c.force_sigma
                force_held[k] = np.asarray(c.held, dtype=float).T @ np.asarray(c.force, float)
        if targets is None:
            targets, link, offset = np.zeros((0, 3)), np.zeros(0, np.int64), np.zeros(0)
            w = 0.0
        else:
            (targets, link, offset), w = targets, self._target_weight(meas)
        fric_dir = np.zeros((nc if meas.friction_coefficient > 0 else 0, 3))
        force_axial = np.zeros(nc)
        for k in range(len(fric_dir)):
            fric_dir[k] = free_direction(meas.contacts[k].held)
            if meas.contacts[k].force is not None:
                force_axial[k] = fric_dir[k] @ np.asarray(meas.contacts[k].force, float)
        return (eq.n_unknowns, *ke.chain_arrays(self.chain), *eq.kernel_loads(), eq.col_scale,
                eq.row_scale, kind, sigma, float(self.chain.total_length), has_force, force_held,
                force_sigma, float(self.force_prior_sigma), float(eq.force_scale), targets, w,
                link, offset, self._moves_c,
                float(meas.shape_offset_sigma) if meas.tracked_shape is not None else 0.0,
                float(meas.shape_rotation_sigma) if meas.tracked_shape is not None else 0.0,
                fric_dir, force_axial)

    @functools.cached_property
    def _magnet_template(self) -> np.ndarray:
        """Return the magnet vector of the configuration with a zero field and gradient."""
        from prb_estimator.core.kernels import equilibrium as ke
        return ke.magnet_vector(self.config.magnet(np.zeros(3), np.zeros((3, 3))))

    @functools.cached_property
    def _moves_c(self) -> np.ndarray:
        return np.ascontiguousarray(self.moves, dtype=np.float64)

    def residuals(
        self, eq: Equilibrium, meas: Measurements, z: np.ndarray, targets, jacobian: bool = True
    ):
        """
        (g, G, e, E, kin) at scaled unknowns z = (Θ, λ / force scale, registration / its sigma).

        The hard rows g (equilibrium, exact fixtures) with their Jacobian G, and the whitened
        measurement residuals e with Jacobian E (w.r.t. z). Compiled when this estimator's kernels
        are (E and G are then zeros when `jacobian` is False).
        """
        if self.kernels:
            from prb_estimator.core.kernels import fused as kf
            g, G, e, E, *kin, _, _ = kf.residuals(np.ascontiguousarray(z, dtype=np.float64),
                                                  jacobian, *self._kernel_problem(meas, targets))
            kin = self.chain.kinematics_of_arrays(*kin)
            return (g, G, e, E, kin) if jacobian else (g, None, e, None, kin)
        return self._residuals_pure(eq, meas, z, targets, jacobian)

    def _session_layout(self, meas: Measurements, Ne: int) -> tuple:
        """(first friction column, number of frictions, stiffness column, gain column) or None."""
        from prb_estimator.core.kernels import fused as kf
        extra = self._extra(meas)
        c_fric = Ne + self.n_registration(meas)
        n_fric = len(meas.contacts) if meas.friction_coefficient > 0 else 0
        c = c_fric + n_fric
        c_k = c if extra[kf.STIFFNESS_SCALE] > 0 else None
        c_g = c + (c_k is not None) if extra[kf.GAIN_SCALE] > 0 else None
        return extra, c_fric, n_fric, c_k, c_g

    def _session_equilibrium(self, eq: Equilibrium, meas: Measurements, z, layout):
        """Return the equilibrium with the axial frictions and the field's gain at z applied."""
        from prb_estimator.core.kernels import fused as kf
        extra, c_fric, n_fric, _, c_g = layout
        if not n_fric and c_g is None:
            return eq
        ld, m = eq.loads, self.chain.n_seg
        F = np.array(np.broadcast_to(ld.forces, (m, 3)), dtype=float)
        for k in range(n_fric):                              # fixture k at load point k
            F[k] += free_direction(meas.contacts[k].held) * z[c_fric + k] * eq.force_scale
        mag = ld.magnet
        if c_g is not None:                                  # (B, G) → (1 + γ) (B, G)
            gain = 1.0 + z[c_g] * extra[kf.GAIN_SCALE]
            mag = dataclasses.replace(mag, field=np.asarray(mag.field) * gain,
                                      gradient=np.asarray(mag.gradient) * gain)
        return Equilibrium(self.chain, Loads(F, ld.moments, mag, ld.fixtures, ld.point_forces))

    def _residuals_pure(self, eq, meas, z, targets, jacobian=True):
        from prb_estimator.core.kernels import fused as kf
        n, L = self.chain.n_dof, self.chain.total_length
        Ne = eq.n_unknowns
        N = len(z)
        layout = self._session_layout(meas, Ne)
        extra, c_fric, n_fric, c_k, c_g = layout
        eq_z = self._session_equilibrium(eq, meas, z, layout)
        r, J, kin, _, _ = eq_z.evaluate(z[None, :Ne], jacobian=jacobian)
        r = r[0]
        if jacobian:
            J = np.pad(J[0], ((0, 0), (0, N - Ne)))
        if c_k is not None:                                  # K → (1 + ε) K: + ε Θ_j
            eps = z[c_k] * extra[kf.STIFFNESS_SCALE]
            r = r.copy()
            r[:n] += eps * z[:n]
            if jacobian:
                J[np.arange(n), np.arange(n)] += eps
                J[:n, c_k] = z[:n] * extra[kf.STIFFNESS_SCALE]
        if jacobian and n_fric:                              # −(a_j × (P_k − r_j))·x_k
            A, Q, P = kin.axes[0], kin.origins[0], kin.load_points[0]
            for k in range(n_fric):
                x_k = free_direction(meas.contacts[k].held)
                lever = cross(A, P[k][None, :] - Q) @ x_k * self.chain.distal[:, k]
                J[:n, c_fric + k] = -lever * eq.row_scale[:n] * eq.force_scale
        if jacobian and c_g is not None:                     # the commanded field's columns
            x = z[:Ne] * eq.col_scale
            dA = EquilibriumSensitivity(self.chain, eq_z.loads, x[None]).d_actuation()[0][:n, :12]
            p = np.concatenate([np.asarray(meas.field, float).ravel(),
                                np.asarray(meas.gradient, float).ravel()])
            J[:n, c_g] = (dA @ p) * eq.row_scale[:n] * extra[kf.GAIN_SCALE]
        hard_r, hard_J = [r[:n]], [J[:n] if jacobian else None]
        e, E = [], []
        for k, c in enumerate(meas.contacts):
            rows = slice(n + 2 * k, n + 2 * k + 2)          # H_kᵀ (P_k − c_k) / L
            if c.position is not None and c.sigma == 0:
                hard_r.append(r[rows])
                hard_J.append(J[rows] if jacobian else None)
            elif c.position is not None:
                e.append(r[rows] * (L / c.sigma))
                E.append(J[rows] * (L / c.sigma) if jacobian else None)
        fs = eq.force_scale
        lam = z[n:Ne] * fs
        for k, c in enumerate(meas.contacts):
            cols = slice(n + 2 * k, n + 2 * k + 2)
            if c.force is not None:                         # sensor reading, its held components
                H = np.asarray(c.held, dtype=float)
                e.append(
                    (lam[2 * k:2 * k + 2] - H.T @ np.asarray(c.force, dtype=float))
                    / c.force_sigma
                )
                if jacobian:
                    Ek = np.zeros((2, N))
                    Ek[:, cols] = np.eye(2) * fs / c.force_sigma
                    E.append(Ek)
            e.append(lam[2 * k:2 * k + 2] / self.force_prior_sigma)   # weak prior
            if jacobian:
                Ek = np.zeros((2, N))
                Ek[:, cols] = np.eye(2) * fs / self.force_prior_sigma
                E.append(Ek)
        if targets is not None:
            targets, link, offset = targets
            pts = self.chain_points(kin, link, offset)
            w = self._target_weight(meas)
            m_reg, Ereg = targets, []
            i = Ne
            if meas.shape_offset_sigma > 0:                 # m' = m + t
                st = meas.shape_offset_sigma
                m_reg = m_reg + z[i:i + 3] * st
                Ereg.append((i, -np.eye(3)[None] * st))
                i += 3
            if meas.shape_rotation_sigma > 0:               # m' = m + ω × m: ∂(−ω × m)/∂ω = [m]×
                sr = meas.shape_rotation_sigma
                m_reg = m_reg + cross(np.broadcast_to(z[i:i + 3] * sr, targets.shape), targets)
                Ereg.append((i, skew(targets) * sr))
                i += 3
            e.append(((pts - m_reg) * w).ravel())
            # ∂r_p/∂Θ_i = a_i × (r_p − r_i), for the dofs proximal to the point's link
            if jacobian:
                A, Q = kin.axes[0], kin.origins[0]
                dP = cross(A[None, :, :], pts[:, None, :] - Q[None, :, :]) \
                    * self.moves[link + 1][:, :, None]
                Es = np.zeros((len(pts), 3, N))
                Es[:, :, :n] = np.swapaxes(dP, 1, 2) * (w * eq.col_scale[:n])
                for c0, block in Ereg:
                    Es[:, :, c0:c0 + 3] = block * w
                E.append(Es.reshape(-1, N))
            n_reg = self.n_registration(meas)
            e.append(z[Ne:Ne + n_reg])                      # registration priors (whitened)
            if jacobian:
                E.append(np.eye(N)[Ne:Ne + n_reg])
        for k in range(n_fric):      # axial friction: a prior with 2σ = μ_f (|F_lat|² + f0²)^½
            c = c_fric + k
            fs = eq.force_scale
            ly, lz = z[n + 2 * k] * fs, z[n + 2 * k + 1] * fs
            s2 = ly * ly + lz * lz + FRICTION_FLOOR ** 2
            sd = 0.5 * meas.friction_coefficient * math.sqrt(s2)
            ek = z[c] * fs / sd
            e.append(np.array([ek]))
            if jacobian:
                Ek = np.zeros((1, N))
                Ek[0, c] = fs / sd
                Ek[0, n + 2 * k], Ek[0, n + 2 * k + 1] = -ek * fs * ly / s2, -ek * fs * lz / s2
                E.append(Ek)
            ck = meas.contacts[k]
            if ck.force is not None:                        # a force sensor's axial reading
                x_k = free_direction(ck.held)
                e.append(np.array([(z[c] * fs - x_k @ np.asarray(ck.force, float))
                                   / ck.force_sigma]))
                if jacobian:
                    Ek = np.zeros((1, N))
                    Ek[0, c] = fs / ck.force_sigma
                    E.append(Ek)
        for c, scale, mean, sigma in ((c_k, kf.STIFFNESS_SCALE, kf.STIFFNESS_MEAN,
                                       kf.STIFFNESS_SIGMA),
                                      (c_g, kf.GAIN_SCALE, kf.GAIN_MEAN, kf.GAIN_SIGMA)):
            if c is not None:                               # the session scales' priors
                e.append(np.array([(z[c] * extra[scale] - extra[mean]) / extra[sigma]]))
                if jacobian:
                    Ek = np.zeros((1, N))
                    Ek[0, c] = extra[scale] / extra[sigma]
                    E.append(Ek)
        g = np.concatenate(hard_r)
        e = np.concatenate(e) if e else np.zeros(0)
        if not jacobian:
            return g, None, e, None, kin
        return g, np.concatenate(hard_J), e, (np.concatenate(E) if E else np.zeros((0, N))), kin

    def _targets(self, meas: Measurements):
        """
        Return the tracked points with where each lies on the chain, kept per shape array.

        (points (n, 3), link (n,), offset (n,)): every tracked point is a measurement at its own
        arc length along the tracked curve (its measured arc length from its first point),
        compared with the chain's point at that arc length: on link `link` at `offset` from the
        link's first point (link NL: the rigid magnet beyond the tip; beyond the tube's end the
        last piece extended straight).
        """
        shape = meas.tracked_shape
        if shape is None:
            return None
        if self._sampled[0] is not shape or self._sampled[1] != meas.shape_sigma:
            self._sampled = (shape, meas.shape_sigma,
                             self.points_on_chain(shape, meas.shape_sigma))
        return self._sampled[2]

    def _target_weight(self, meas: Measurements) -> float:
        """Return :meth:`shape_weight` of `meas`, kept per shape array (read by each residual)."""
        key = (meas.tracked_shape, meas.shape_sigma, meas.shape_point_spacing)
        kept = self._weighted
        if kept is None or kept[0] is not key[0] or kept[1:3] != key[1:]:
            kept = self._weighted = (*key, self.shape_weight(meas))
        return kept[3]

    @staticmethod
    def shape_weight(meas: Measurements) -> float:
        """
        Return the whitening weight of each tracked point's residual (1/m).

        1/shape_sigma for independent points; a tracked curve whose errors are correlated over
        shape_point_spacing (a spline fit with knots that far apart) carries, per point spaced h
        apart (its mean chord spacing), the information of min(1, h / shape_point_spacing)
        independent points: the weight is sqrt of that over shape_sigma, so that the estimate
        and its covariance do not depend on how densely the tracker samples its curve. A point
        fused for a run of m averaged ones (:meth:`points_on_chain`) weighs as the m together.
        """
        w = 1.0 / meas.shape_sigma
        P, ell = meas.tracked_shape, meas.shape_point_spacing
        if P is None or len(P) < 2:
            return w
        n = len(P)
        share = n / min(n, MAX_FUSED_POINTS)          # points averaged into each one fused
        if ell > 0:
            h = float(measured_arc_length(P, meas.shape_sigma)[-1]) / (n - 1)
            share *= min(1.0, h / ell)
        return w * math.sqrt(share)

    def points_on_chain(self, shape, sigma: float = 0.0) -> tuple:
        """
        (points, link, offset) of :meth:`_targets` for a tracked shape (n, 3) of noise `sigma`.

        Each point's arc length is its measured arc length along the tracked curve
        (prb_estimator.core.vision.curves.measured_arc_length: unbiased by the noise of dense
        points). A shape of more than MAX_FUSED_POINTS points is fused as MAX_FUSED_POINTS means
        of consecutive runs (at their mean arc lengths; :meth:`shape_weight` weighs each as the
        points it stands for), which keeps the cost of an estimate bounded whatever the tracker
        sends.
        """
        P = np.ascontiguousarray(shape, dtype=np.float64)
        s = measured_arc_length(P, sigma)
        if len(P) > MAX_FUSED_POINTS:           # runs of neighbours averaged: their mean point
            first = np.array([b[0] for b in np.array_split(np.arange(len(P)), MAX_FUSED_POINTS)])
            count = np.diff(np.append(first, len(P)))[:, None]
            P = np.ascontiguousarray(np.add.reduceat(P, first, axis=0) / count)
            s = np.add.reduceat(s, first) / count[:, 0]
        arc = self._joint_arc                  # the joints' arc lengths, base to tip (NL + 1)
        NL = len(arc) - 1
        link = np.clip(np.searchsorted(arc, s, side='right') - 1, 0, NL - 1)
        if self.config.magnet_length:
            link = np.where(s > arc[-1], NL, link)
        offset = s - np.where(link < NL, arc[np.minimum(link, NL - 1)], arc[-1])
        return P, link.astype(np.int64), np.ascontiguousarray(offset)

    def chain_points(self, kin, link, offset) -> np.ndarray:
        """Return the chain's points on links `link` at `offset` (:meth:`_targets`), one case."""
        joints, frames = kin.joints[0], kin.link_frames[0]
        f = np.minimum(link, len(frames) - 1)
        return joints[link] + offset[:, None] * frames[f, :, 0]

    def _cold_start(self, eq: Equilibrium, meas: Measurements) -> np.ndarray:
        """
        Return Θ, λ of the equilibrium with every measured fixture held at its measured position.

        That is the positions-only estimate; under the magnetic load alone when none is measured.
        """
        held = [f for f, c in zip(eq.loads.fixtures, meas.contacts) if c.position is not None]
        ld = eq.loads
        sol = solve(
            self.chain,
            Loads(ld.forces, ld.moments, ld.magnet, held, ld.point_forces),
            options=self.options,
        )
        n = self.chain.n_dof
        z = np.zeros(eq.n_unknowns + self.n_registration(meas) + self.n_session(meas))
        self._start_scales(meas, z)
        if not sol.converged[0]:
            sol = solve(
                self.chain,
                Loads(ld.forces, ld.moments, ld.magnet, [], ld.point_forces),
                options=self.options,
            )
            if sol.converged[0]:
                z[:n] = sol.theta[0]
            return z
        z[:n] = sol.theta[0]
        j = 0
        for k, c in enumerate(meas.contacts):
            if c.position is not None:
                z[n + 2 * k:n + 2 * k + 2] = sol.lambdas[0, 2 * j:2 * j + 2] / eq.force_scale
                j += 1
        return z

    def _start_scales(self, meas: Measurements, z: np.ndarray) -> None:
        """Set the session's scales in a cold start z to their prior means."""
        from prb_estimator.core.kernels import fused as kf
        extra = self._extra(meas)
        i = len(z) - (extra[kf.STIFFNESS_SCALE] > 0) - (extra[kf.GAIN_SCALE] > 0)
        for scale, mean in ((kf.STIFFNESS_SCALE, kf.STIFFNESS_MEAN),
                            (kf.GAIN_SCALE, kf.GAIN_MEAN)):
            if extra[scale] > 0:
                z[i] = extra[mean] / extra[scale]
                i += 1

    def _scale_estimates(self, meas: Measurements, z: np.ndarray, variances) -> tuple:
        """(value, sigma) of the stiffness's error and of the field's gain from z, or None."""
        from prb_estimator.core.kernels import fused as kf
        extra = self._extra(meas)
        out, i = [], len(z) - (extra[kf.STIFFNESS_SCALE] > 0) - (extra[kf.GAIN_SCALE] > 0)
        for scale in (kf.STIFFNESS_SCALE, kf.GAIN_SCALE):
            if extra[scale] > 0:
                out.append((float(z[i] * extra[scale]),
                            float(math.sqrt(max(variances[i], 0.0)) * extra[scale])))
                i += 1
            else:
                out.append(None)
        return tuple(out)

    # -- the solve --------------------------------------------------------------------------------
    def estimate(
        self, meas: Measurements, warm: bool = True, covariance: bool = True
    ) -> FusedEstimate:
        """
        Return the MAP estimate for one frame.

        Covariance=False skips the covariances (zeros), as the calibration's inner solves do.
        """
        t0 = time.perf_counter()
        validate_field(meas)
        # the contacts, calibration covariance and tracked shape are checked once per object
        # (a live node passes the same ones with every field until new ones arrive; they are not
        # changed in place)
        parts = (meas.contacts, meas.tracked_shape, meas.parameter_covariance, meas.shape_sigma)
        kept = self._checked
        if kept is None or any(a is not b for a, b in zip(kept, parts)):
            validate_parts(meas, self.nc)
            self._checked = parts
        # the compiled path builds its arguments without an Equilibrium (kept between fields)
        eq = None if self.kernels else self._equilibrium(meas)
        targets = self._targets(meas)
        n_unknowns = self.chain.n_dof + 2 * len(meas.contacts)
        if (
            warm
            and self.z is not None
            and self.z.shape == (n_unknowns + self.n_registration(meas) + self.n_session(meas),)
        ):
            z = self.z.copy()
            # the estimate follows the field: when the last two estimates fused the same tracked
            # shape, the start is their linear extrapolation (the first step is then the field's
            # change of rate, not its change; a new shape's own jump comes on top)
            prev = self._z_prev
            if prev is not None and prev[1] is self._z_targets and prev[0].shape == z.shape \
                    and self._z_own is self.z:
                z = 2.0 * z - prev[0]
        else:
            eq = eq or self._equilibrium(meas)
            z = self._cold_start(eq, meas)
        solve = self._solve_compiled if self.kernels else self._solve_pure
        z, e, it, ok, result = solve(eq, meas, z, targets, covariance)
        if not ok and warm and not out_of_time():    # a bad warm start: again from the cold start
            it0 = it
            eq = eq or self._equilibrium(meas)
            z, e, it, ok, result = solve(eq, meas, self._cold_start(eq, meas), targets, covariance)
            it += it0
        if ok:
            self._z_prev = None if self.z is None else (self.z, self._z_targets)
            self.z = self._z_own = z              # (a warm start set from outside: no predictor)
            self._z_targets = targets
        self.last_residuals = e                  # whitened, at the returned point (calibration)
        return result(it, time.perf_counter() - t0)

    def _solve_pure(self, eq, meas, z, targets, covariance):
        """(z, e, iterations, converged, result(iterations, dt)) of the SQP on the numpy path."""
        z, g, G, e, E, kin, it, ok = self._sqp(eq, meas, z, targets)
        return z, e, it, ok, lambda its, dt: self._result(eq, meas, z, g, G, e, E, kin, its, ok,
                                                          dt, covariance)

    def _solve_compiled(self, _eq, meas, z, targets, covariance):
        """:meth:`_solve_pure` in one compiled call: the SQP, the forces and the covariances."""
        from prb_estimator.core.kernels import fused as kf
        opt = self.options
        C = meas.parameter_covariance
        kept = self._covariance_root
        if kept is None or kept[0] is not C:          # one eigendecomposition per covariance
            if C is not None:
                w, V = np.linalg.eigh(0.5 * (np.asarray(C, float) + np.asarray(C, float).T))
                root = np.ascontiguousarray(V * np.sqrt(np.clip(w, 0.0, None)))
            else:
                root = np.zeros((5, 0))
            kept = self._covariance_root = (C, root)
        gravity = self._gravity if meas.magnet else self._no_gravity
        k_prior, g_prior = self.scale_priors(meas)
        (z, e, cost, gmax, pts, frames, Ft, Mt, forces, fcov, points, pcov, variances,
         conditioning, it, ok) = kf.estimate(
            np.ascontiguousarray(z, dtype=np.float64), 0 if out_of_time() else self.max_iter,
            opt.tol, opt.max_step, opt.line_search, self.step_tol,
            *self._kernel_problem(meas, targets), bool(covariance), gravity,
            0.0 if g_prior is not None else float(meas.field_sigma), kept[1],
            0.0 if k_prior is not None else float(meas.stiffness_sigma))
        n = self.chain.n_dof
        scales = self._scale_estimates(meas, z, variances)

        def result(its, dt):
            tip_frame = frames[-1]
            Q = None
            if ok:
                Ps, Rs, Q = self._shape.poses(self.config.shape_knots(pts, tip_frame), tip_frame)
            else:
                Ps = np.full((self.config.shape_points, 3), np.nan)
                Rs = np.full((self.config.shape_points, 3, 3), np.nan)
            return self._fused_estimate(forces, fcov, pcov, points, pts, pts[-1], tip_frame, Ps,
                                        Rs, Q, Ft, Mt, z[:n].copy(), gmax, e, cost, its, ok, dt,
                                        scales, conditioning)
        return z, e, int(it), bool(ok), result

    def _sqp(self, eq, meas, z, targets):
        """Run the Gauss–Newton SQP on the numpy path (prb_estimator.core.kernels.fused.sqp)."""
        n = self.chain.n_dof
        tol = self.options.tol
        g, G, e, E, kin = self.residuals(eq, meas, z, targets)
        ok = False
        it = 0
        for it in range(1, self.max_iter + 1):
            if out_of_time():                    # the estimate's TimeBudget: given up
                break
            m_hard, N = G.shape
            K = np.zeros((N + m_hard, N + m_hard))
            K[:N, :N] = E.T @ E
            K[:N, N:] = G.T
            K[N:, :N] = G
            rhs = -np.concatenate([E.T @ e, g])
            try:
                sol = np.linalg.solve(K, rhs)
            except np.linalg.LinAlgError:
                sol = np.linalg.lstsq(K, rhs, rcond=None)[0]
            dz, nu = sol[:N], sol[N:]
            if not np.all(np.isfinite(dz)):
                break
            big = np.max(np.abs(dz[:n])) if n else 0.0
            if big > self.options.max_step:
                dz *= self.options.max_step / big
            # backtracking on the L1 merit ½|e|² + ρ|g|₁ (ρ above the multipliers)
            rho = 2.0 * (np.max(np.abs(nu)) if nu.size else 0.0) + 1.0
            phi0 = 0.5 * e @ e + rho * np.sum(np.abs(g))
            step = 1.0
            for _ in range(self.options.line_search):
                z1 = z + step * dz
                g1, G1, e1, E1, kin1 = self.residuals(eq, meas, z1, targets)
                phi1 = 0.5 * e1 @ e1 + rho * np.sum(np.abs(g1))
                if np.isfinite(phi1) and phi1 <= phi0 + 1e-12 * abs(phi0):
                    break
                step *= 0.5
            else:
                break
            z, g, G, e, E, kin = z1, g1, G1, e1, E1, kin1
            small = step * np.max(np.abs(dz)) <= self.step_tol * (1.0 + np.max(np.abs(z)))
            if np.max(np.abs(g), initial=0.0) <= tol and (
                small or step * np.max(np.abs(dz)) < 1e-7
            ):
                ok = True
                break
        return z, g, G, e, E, kin, it, ok

    def _load_columns(self, eq: Equilibrium, meas: Measurements, x: np.ndarray, n_hard: int,
                      field: bool = True, stiffness: bool = True):
        """
        Extra unknowns for the covariance only.

        The relative errors of the field and gradient (one scale each, 1σ = field_sigma) and of the
        joint stiffnesses (1σ = stiffness_sigma), or the calibration's parameters with their
        covariance (EI, |μ|, tilt, mass), as columns of the hard rows (∂g/∂p from the one
        equilibrium sensitivity) with unit priors.
        """
        cols = []
        n = self.chain.n_dof
        if field and meas.field_sigma > 0 and eq.loads.magnet is not None:
            sens = EquilibriumSensitivity(self.chain, eq.loads, x[None])
            dG = sens.d_actuation()[0][:n, :12]             # ∂g/∂(B, G) of the unscaled joint rows
            p = np.concatenate(
                [np.asarray(meas.field, float).ravel(), np.asarray(meas.gradient, float).ravel()]
            )
            for part in (slice(0, 3), slice(3, 12)):       # d g / d(scale of B), (scale of G)
                c = np.zeros(n_hard)
                c[:n] = (dG[:, part] @ p[part]) * eq.row_scale[:n] * meas.field_sigma
                cols.append(c)
        # the calibration's (ε_EI, |μ|, t_y, t_z, m)
        if meas.parameter_covariance is not None:
            dG = np.zeros((n_hard, 5))
            # K → (1 + ε) K: the scaled row gains ε Θ
            dG[:n, 0] = x[:n]
            if eq.loads.magnet is not None:
                sens = EquilibriumSensitivity(self.chain, eq.loads, x[None])
                dG[:n, 1:] = sens.d_magnet()[0][:n] * eq.row_scale[:n, None]
            C = np.asarray(meas.parameter_covariance, dtype=float)
            w, V = np.linalg.eigh(0.5 * (C + C.T))
            cols += list((dG @ (V * np.sqrt(np.clip(w, 0.0, None)))).T)   # p = V √w u, u ~ N(0, I)
        elif stiffness and meas.stiffness_sigma > 0:
            # K → (1 + ε) K: scaled row Θ − τ/K gains ε τ/K = ε Θ
            c = np.zeros(n_hard)
            c[:n] = x[:n] * meas.stiffness_sigma
            cols.append(c)
        return np.stack(cols, axis=1) if cols else np.zeros((n_hard, 0))

    def _result(
        self, eq, meas, z, g, G, e, E, kin, it, ok, dt, covariance: bool = True
    ) -> FusedEstimate:
        ch, n, nc = self.chain, self.chain.n_dof, self.nc
        Ne, N = eq.n_unknowns, len(z)
        x = z[:Ne] * eq.col_scale
        layout = self._session_layout(meas, Ne)
        _, c_fric, n_fric, c_k, c_g = layout
        # the reaction's directions and unknowns per contact: H_k (λ_k), and x_k (λ_x,k)
        dirs = [np.column_stack([np.asarray(c.held, float)] + (
            [free_direction(c.held)] if n_fric else [])) for c in eq.loads.fixtures]
        cols = [[n + 2 * k, n + 2 * k + 1] + ([c_fric + k] if n_fric else []) for k in range(nc)]
        forces = np.array([D @ (z[c] * eq.force_scale) for D, c in zip(dirs, cols)]
                          ).reshape(nc, 3)
        eq_z = self._session_equilibrium(eq, meas, z, layout)
        # covariance on the equilibrium manifold: Σ_z = Z (Zᵀ EᵀE Z)⁻¹ Zᵀ, with the load
        # uncertainties as extra unknowns p (unit priors) that move the hard rows
        P = (
            self._load_columns(eq, meas, x, G.shape[0], field=c_g is None, stiffness=c_k is None)
            if covariance
            else np.zeros((G.shape[0], 0))
        )
        npar = P.shape[1]
        Ga = np.hstack([G, P])
        Ea = np.block(
            [[E, np.zeros((E.shape[0], npar))], [np.zeros((npar, E.shape[1])), np.eye(npar)]]
        )
        Na = len(z) + npar
        Z = (null_space(Ga) if Ga.shape[0] else np.eye(Na)) if covariance else np.zeros((Na, 0))
        if Z.shape[1]:
            H = Z.T @ (Ea.T @ Ea) @ Z
            Sz = (Z @ np.linalg.pinv(H, hermitian=True) @ Z.T)[:N, :N]
        else:
            Sz = np.zeros((N, N))
        Sx = Sz[:n, :n]                                            # (Θ unscaled)
        fcov = np.zeros((nc, 3, 3))
        pcov = np.zeros((nc, 3, 3))
        A, Q = kin.axes[0], kin.origins[0]
        P = kin.load_points[0]
        for k in range(nc):
            fcov[k] = dirs[k] @ Sz[np.ix_(cols[k], cols[k])] @ dirs[k].T * eq.force_scale ** 2
            Dk = ch.distal[:, k][:, None]                          # dofs that move P_k
            dPk = cross(A, P[k][None, :] - Q) * Dk                  # (n, 3): ∂P_k/∂Θ_i
            pcov[k] = dPk.T @ Sx[:n, :n] @ dPk
        joints = kin.joints[0]
        if ok:
            Ps, Rs = self._shape(self.config.shape_knots(joints, kin.tip_frame[0]))
        else:
            Ps = np.full((self.config.shape_points, 3), np.nan)
            Rs = np.full((self.config.shape_points, 3, 3), np.nan)
        Fm, Mm = eq.loads.forces[-1:].copy(), eq.loads.moments[-1:].copy()
        if eq_z.loads.magnet is not None:
            _, Fmag, Mmag = eq_z.loads.magnet.wrench(kin.tip_frame)
            Fm, Mm = Fm + Fmag, Mm + Mmag
        lateral = Sz[n:n + 2 * nc, n:n + 2 * nc]
        w = np.linalg.eigvalsh(0.5 * (lateral + lateral.T)) if nc else np.ones(1)
        conditioning = (w[-1] / w[0] if w[0] > 0 else math.inf) if covariance else math.nan
        return self._fused_estimate(forces, fcov, pcov, P[:nc].copy(), joints, kin.tip[0],
                                    kin.tip_frame[0], Ps, Rs, None, Fm[0], Mm[0], x[:n],
                                    np.max(np.abs(g), initial=0.0), e, 0.5 * float(e @ e), it, ok,
                                    dt, self._scale_estimates(meas, z, np.diag(Sz)), conditioning)

    def _fused_estimate(self, forces, fcov, pcov, contact_positions, joints, tip, tip_frame,
                        Ps, Rs, Q, tip_force, tip_moment, theta, residual, e, cost, it, ok, dt,
                        scales=(None, None), conditioning=math.nan) -> FusedEstimate:
        """Return the FusedEstimate of both paths: `residual` the largest hard row, cost ½|e|²."""
        return FusedEstimate(
            contact_forces=forces,
            tip_position=self.config.tube_end(tip, tip_frame),
            tip_rotation=tip_frame,
            joint_positions=joints,
            shape_points=Ps,
            shape_frames=Rs,
            tip_force=tip_force,
            tip_moment=tip_moment,
            converged=ok,
            residual=float(residual),
            iterations=it,
            solve_time=dt,
            message=f'fused MAP, cost {cost:.3g} over {e.size} residuals',
            theta=theta,
            force_covariance=fcov,
            contact_positions=contact_positions,
            position_covariance=pcov,
            cost=float(cost),
            n_measurements=int(e.size),
            stiffness_error=scales[0],
            field_gain_error=scales[1],
            conditioning=float(conditioning),
            shape_quaternions=Q,
        )
