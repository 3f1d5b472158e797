"""
Lab-like frames from the reference rod, and what an estimator is given of them.

The truth is the Cosserat rod (:mod:`prb_estimator.core.rod`), a different model from the PRB
(model-form error), with physical parameters the estimator does not know (:class:`RodTruth`):
the stiffness, the dipole's moment, tilt and the magnet's mass, a gain of the coils' field and
gradient over the commanded ones, the tracker's camera registration, and an axial friction
reaction at every fixture. A frame (:class:`LabFrame`) is one commanded field and gradient with
the rod's solution under it: the forces every fixture exerts on the tube, the true centreline,
and what the lab measures: the fixture positions (measured with their own error), the tracked
shape (camera registration and noise) and, for a calibration run, the force sensors.

The estimator's side: :class:`Priors` (the sigmas it is told), the :class:`Measurements` of the
fused problem for a frame, and :func:`frame_errors` (contact-force errors in the held directions,
their published sigmas, the shape error of Eq. 29).

A fixture in the rod and in the PRB are the same constraint (docs/model.md, Sec. 4.3): the
material point at the fixture's arc length is held in y and z of prb_base at the fixture's
position and slides along x. The friction a real fixture adds is a force along x of the
fraction φ_k of the lateral reaction's magnitude, |F_x| = |φ_k| ‖F_yz‖; the rod carries it as a
point load at the fixture, solved to a fixed point with the reaction it depends on.
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

import numpy as np

from prb_estimator.core.estimation.config import ManipulatorConfig, dipole_direction
from prb_estimator.core.estimation.fused import ContactMeasurement, Measurements
from prb_estimator.core.model import catheter
from prb_estimator.core.model.params import TABLE1, PRBParams, RodSpec
from prb_estimator.core.model.shape import shape_error
from prb_estimator.core.rod import cosserat as rm
from prb_estimator.core.screw import rot_x, rot_y, rot_z

GRAVITY = np.array(catheter.GRAVITY)          # m/s², prb_base (the base level in the lab)
ROD_STEPS = 32                                # RK4 steps of the reference rod over its length
# the friction's fixed point: the axial loads used agree with φ ‖F_yz‖ of the solution to this
FRICTION_TOL = 1e-8                           # N
FRICTION_ITERATIONS = 20


def nominal_config(arc_lengths=catheter.CONTACT_ARC_LENGTHS,
                   params: PRBParams = TABLE1) -> ManipulatorConfig:
    """
    Return the estimator's nominal model of the catheter with fixtures at `arc_lengths` (m).

    The catheter of :mod:`prb_estimator.core.model.catheter`, a point magnet at the tip, no tube
    weight (the model `prb estimate` builds from a scenario with these values).
    """
    return ManipulatorConfig(
        RodSpec(catheter.LENGTH, catheter.YOUNGS_MODULUS, catheter.SECOND_MOMENT), params,
        tuple(float(s) for s in arc_lengths), catheter.DIPOLE_MOMENT, catheter.MAGNET_MASS,
        tuple(GRAVITY))


@dataclass(frozen=True)
class RodTruth:
    """
    The physical catheter, its coils and its tracker, unknown to the estimator (SI).

    `dipole_tilt` (t_y, t_z): the dipole axis in the tip frame, d = R_y(t_y) R_z(t_z) e1.
    `field_gain`: the field and gradient at the magnet over the commanded ones. The tracker sees
    the centreline p as R p + t with R = R_x(w_x) R_y(w_y) R_z(w_z), w = `camera_rotation`,
    t = `camera_offset`. `friction`: per fixture φ_k, its axial reaction F_x = φ_k ‖F_yz‖.
    """

    stiffness_scale: float = 1.0
    dipole_moment: float = catheter.DIPOLE_MOMENT
    dipole_tilt: tuple = (0.0, 0.0)
    magnet_mass: float = catheter.MAGNET_MASS
    field_gain: float = 1.0
    camera_offset: tuple = (0.0, 0.0, 0.0)
    camera_rotation: tuple = (0.0, 0.0, 0.0)
    friction: tuple = ()

    def rod(self) -> rm.Rod:
        return rm.Rod(catheter.LENGTH, catheter.YOUNGS_MODULUS * self.stiffness_scale,
                      catheter.SECOND_MOMENT, poisson=catheter.POISSON)

    def magnet(self, field, gradient) -> rm.TipMagnet:
        """Return the tip magnet under the commanded field (3,) and gradient (3, 3)."""
        return rm.TipMagnet(self.dipole_moment,
                            field=self.field_gain * np.asarray(field, dtype=float),
                            gradient=self.field_gain * np.asarray(gradient, dtype=float),
                            direction=dipole_direction(*self.dipole_tilt))

    def camera(self) -> tuple[np.ndarray, np.ndarray]:
        """Return the tracker's (R, t): a centreline point p is seen at R p + t."""
        w = self.camera_rotation
        return rot_x(w[0]) @ rot_y(w[1]) @ rot_z(w[2]), np.asarray(self.camera_offset, float)

    def friction_of(self, n_fixtures: int) -> np.ndarray:
        """Return φ (n_fixtures,): the given fractions, zeros when none are given."""
        if not self.friction:
            return np.zeros(n_fixtures)
        phi = np.asarray(self.friction, dtype=float)
        if phi.shape != (n_fixtures,):
            raise ValueError(f'{phi.size} friction fractions for {n_fixtures} fixtures')
        return phi

    def summary(self) -> dict:
        """Return the truth as JSON values (SI; tilt also in degrees)."""
        out = {k: (list(v) if isinstance(v, tuple) else v)
               for k, v in dataclasses.asdict(self).items()}
        out['dipole_tilt_deg'] = math.degrees(math.hypot(*self.dipole_tilt))
        return out


def rest_positions(truth: RodTruth, arc_lengths) -> np.ndarray:
    """Return the rod's points (n, 3) at `arc_lengths` at zero field: where fixtures are set."""
    rest = rm.solve(truth.rod(), tip_mass=truth.magnet_mass, gravity=GRAVITY, steps=ROD_STEPS)
    return rest.sample(np.asarray(arc_lengths, dtype=float))[0]


@dataclass
class RodFrameSolution:
    """The rod under one field: its solution and the total force of each fixture on the tube."""

    solution: rm.RodSolution
    fixture_forces: np.ndarray       # (n, 3) N, prb_base: lateral reaction + axial friction
    friction_iterations: int


def solve_rod(truth: RodTruth, arc_lengths, targets, field, gradient,
              steps: int = ROD_STEPS) -> RodFrameSolution | None:
    """
    Solve the truth's rod held by fixtures at `targets` (n, 3) under the commanded field.

    Each fixture holds the rod's point at its arc length in y and z at its target and, with
    friction, pushes it along x by φ_k ‖F_yz,k‖: a point load there, iterated (warm-started) until
    the loads used agree with the solution's reactions within FRICTION_TOL. None when the rod
    does not converge.
    """
    arcs = [float(s) for s in arc_lengths]
    targets = np.asarray(targets, dtype=float).reshape(len(arcs), 3)
    phi = truth.friction_of(len(arcs))
    rod, magnet = truth.rod(), truth.magnet(field, gradient)
    fixtures = [rm.Fixture(s, t) for s, t in zip(arcs, targets)]
    axial = np.zeros(len(arcs))
    sol = None
    for it in range(1, FRICTION_ITERATIONS + 1):
        loads = [rm.PointLoad(s, (a, 0.0, 0.0)) for s, a in zip(arcs, axial)]
        sol = rm.solve(rod, fixtures=fixtures, point_loads=loads, magnet=magnet,
                       tip_mass=truth.magnet_mass, gravity=GRAVITY, steps=steps,
                       initial_guess=sol)
        if not sol.converged[0]:
            return None
        wanted = phi * np.linalg.norm(sol.fixture_forces[0], axis=1)
        if not np.any(phi) or np.max(np.abs(wanted - axial)) <= FRICTION_TOL:
            forces = sol.fixture_forces[0].copy()
            forces[:, 0] += axial
            return RodFrameSolution(sol, forces, it)
        axial = wanted
    return None


@dataclass
class LabFrame:
    """
    One frame: the commanded field, the truth under it, and what the lab measured (SI, prb_base).

    `shape` is the true centreline at `len(shape)` equal steps of arc length; `tracked` the
    tracker's view of it; `sensed` the force sensors' readings (None: no sensors).
    """

    field: np.ndarray                  # (3,) T, commanded
    gradient: np.ndarray               # (3, 3) T/m, commanded
    arc_lengths: tuple                 # m, one per fixture, base to tip
    targets: np.ndarray                # (n, 3) m, where the fixtures hold the tube
    measured: np.ndarray               # (n, 3) m, the fixture positions as measured
    fixture_forces: np.ndarray         # (n, 3) N, on the tube (x: friction)
    shape: np.ndarray                  # (m, 3) m, true centreline
    tracked: np.ndarray                # (m, 3) m, as tracked
    truth: RodTruth
    sensed: np.ndarray | None = None   # (n, 3) N
    index: int = 0
    info: dict = field(default_factory=dict)

    @property
    def n_fixtures(self) -> int:
        return len(self.arc_lengths)

    @property
    def min_spacing(self) -> float | None:
        """Return the smallest distance (m) of arc length between two fixtures (None: one)."""
        return float(np.min(np.diff(self.arc_lengths))) if self.n_fixtures > 1 else None


def lab_frame(truth: RodTruth, arc_lengths, targets, measured, field, gradient,
              rng: np.random.Generator, shape_sigma: float, force_sigma: float | None = None,
              shape_points: int = 25, steps: int = ROD_STEPS, index: int = 0) -> LabFrame | None:
    """
    Return the frame of the commanded field and gradient, or None when the rod does not converge.

    The tracked shape is the true centreline at `shape_points` equal steps of arc length as the
    camera sees it, with N(0, shape_sigma) per coordinate; the sensors (with `force_sigma`) read
    the fixtures' forces with N(0, force_sigma) per axis (drawn after the shape's noise).
    """
    solved = solve_rod(truth, arc_lengths, targets, field, gradient, steps)
    if solved is None:
        return None
    shape = solved.solution.sample(np.linspace(0.0, catheter.LENGTH, shape_points))[0]
    R, t = truth.camera()
    tracked = shape @ R.T + t + rng.normal(0.0, shape_sigma, shape.shape)
    forces = solved.fixture_forces
    sensed = None if force_sigma is None else forces + rng.normal(0.0, force_sigma, forces.shape)
    return LabFrame(np.asarray(field, dtype=float), np.asarray(gradient, dtype=float),
                    tuple(float(s) for s in arc_lengths), np.asarray(targets, dtype=float),
                    np.asarray(measured, dtype=float), forces, shape, tracked, truth, sensed,
                    index, {'friction_iterations': solved.friction_iterations})


@dataclass(frozen=True)
class Priors:
    """What the estimator is told about the frame's uncertainties (1σ; m, relative, N)."""

    position_sigma: float = 0.2e-3       # each measured fixture position, held directions
    shape_sigma: float = 0.1e-3          # each tracked point
    shape_offset_sigma: float = 0.5e-3   # the tracked shape's rigid offset
    shape_rotation_sigma: float = 0.0    # its small rotation about the base
    field_sigma: float = 0.05            # field and gradient (covariance only)
    stiffness_sigma: float = 0.08        # EI (covariance only)
    force_sigma: float = 2e-3            # a force sensor's reading (calibration runs)


def positions_only_measurements(frame: LabFrame) -> Measurements:
    """Return the positions-only problem: the measured fixtures exact, no tracked shape."""
    return Measurements(frame.field, frame.gradient,
                        [ContactMeasurement(p, 0.0) for p in frame.measured])


def fused_measurements(frame: LabFrame, priors: Priors, registration=None,
                       **sigmas) -> Measurements:
    """
    Return the fused problem of a frame with the priors' sigmas.

    `registration`: a calibrated offset (3,) added to the tracked shape. Keyword arguments replace
    the Measurements' sigmas of the priors (shape_offset_sigma, shape_rotation_sigma, field_sigma,
    stiffness_sigma) and may add a parameter_covariance.
    """
    tracked = frame.tracked if registration is None else frame.tracked + np.asarray(
        registration, dtype=float).reshape(3)
    kw = dict(shape_offset_sigma=priors.shape_offset_sigma,
              shape_rotation_sigma=priors.shape_rotation_sigma,
              field_sigma=priors.field_sigma, stiffness_sigma=priors.stiffness_sigma)
    kw.update(sigmas)
    return Measurements(frame.field, frame.gradient,
                        [ContactMeasurement(p, priors.position_sigma) for p in frame.measured],
                        tracked, priors.shape_sigma, **kw)


#: `prb estimate`'s fused settings (estimator_node's parameters of the names) for the problem of
#: :func:`fused_measurements` with FusedEstimator's defaults: no session scales, no friction, the
#: weak 1 N contact-force prior
PLAIN_FUSED = {'session_scales': False, 'fixture_friction': 0.0, 'contact_force_sigma': 1.0}


def fused_scenario(frame: LabFrame, priors: Priors, params: PRBParams = TABLE1,
                   settings: dict = PLAIN_FUSED) -> dict:
    """
    Return the frame as a `prb estimate` scenario (S.json of docs/interfaces.md) with fused keys.

    The nominal model (as :func:`nominal_config`), the measured fixtures with position_sigma, the
    tracked shape with its sigma and offset_sigma, field_sigma and stiffness_sigma, and the fused
    `settings`: with :data:`PLAIN_FUSED` the problem of :func:`fused_measurements` without a
    registration.
    """
    def listed(a):
        return np.asarray(a, dtype=float).tolist()
    p = params.to_dict()
    return {
        'length': catheter.LENGTH, 'youngs_modulus': catheter.YOUNGS_MODULUS,
        'second_moment': catheter.SECOND_MOMENT,
        'prb': {k: p[k] for k in ('gamma1', 'k_eta2', 'k_eta3', 'k_theta2', 'k_theta3')},
        'contacts': [{'arc_length': s, 'position': listed(c),
                      'position_sigma': priors.position_sigma}
                     for s, c in zip(frame.arc_lengths, frame.measured)],
        'field': listed(frame.field), 'field_gradient': listed(frame.gradient),
        'dipole_moment': catheter.DIPOLE_MOMENT, 'magnet_mass': catheter.MAGNET_MASS,
        'gravity': listed(GRAVITY),
        'tracked_shape': {'points': listed(frame.tracked), 'sigma': priors.shape_sigma,
                          'point_spacing': 0.0,            # each point's noise drawn on its own
                          'offset_sigma': priors.shape_offset_sigma,
                          'rotation_sigma': priors.shape_rotation_sigma},
        'field_sigma': priors.field_sigma, 'stiffness_sigma': priors.stiffness_sigma,
        **settings,
    }


def calibration_measurements(frame: LabFrame, priors: Priors) -> Measurements:
    """
    Return a calibration frame: fixtures, tracked shape with its offset prior, the force sensors.

    No load sigmas: the calibration estimates the parameters they stand for.
    """
    if frame.sensed is None:
        raise ValueError('a calibration frame needs the force sensors')
    contacts = [ContactMeasurement(p, priors.position_sigma, force=s,
                                   force_sigma=priors.force_sigma)
                for p, s in zip(frame.measured, frame.sensed)]
    return Measurements(frame.field, frame.gradient, contacts, frame.tracked, priors.shape_sigma,
                        shape_offset_sigma=priors.shape_offset_sigma,
                        shape_rotation_sigma=priors.shape_rotation_sigma)


@dataclass
class FrameErrors:
    """An estimate against its frame's truth (SI)."""

    force_errors: np.ndarray             # (n, 2) N, estimate − truth, y and z
    sigmas: np.ndarray | None            # (n, 2) N, published 1σ (None: no covariance)
    shape_error: float                   # m, Eq. 29 per point (mean of 25)

    @property
    def force_error(self) -> float:
        """Return the mean absolute lateral force error of the frame (N)."""
        return float(np.abs(self.force_errors).mean())

    @property
    def inside_2sigma(self) -> np.ndarray | None:
        """Return whether each lateral error is within its published ±2σ (None: no sigmas)."""
        return None if self.sigmas is None else np.abs(self.force_errors) <= 2 * self.sigmas


def frame_errors(est, frame: LabFrame) -> FrameErrors:
    """
    Return the errors of an estimate of `frame`.

    The forces in the held directions y, z (the fixture holds the tube there; x is what it
    lets slide, and the truth's friction there is not estimated); the sigmas from the estimate's
    `force_covariance` when it has a non-zero one; the shape by Eq. 29 (25 points by arc length,
    per-point mean) against the true centreline.
    """
    e = (np.asarray(est.contact_forces, dtype=float) - frame.fixture_forces)[:, 1:]
    cov = getattr(est, 'force_covariance', None)
    sigmas = None
    if cov is not None and np.any(cov):
        sigmas = np.sqrt(np.clip(np.diagonal(cov, axis1=1, axis2=2), 0.0, None))[:, 1:]
    return FrameErrors(e, sigmas, shape_error(frame.shape, est.shape_points)[1])
