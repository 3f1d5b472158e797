"""
The simulated lab's realism profile.

How far the simulated truth is from the nominal model the estimator side is configured with, and
what the lab's sensors and calibrations give.

Two profiles:

* ``ideal``: the truth IS the nominal model (the reference rod with the nominal E, |μ|, magnet
  mass, a point magnet, the coils' point-dipole model, exact fixture positions, the tracker's
  camera calibration). Estimates against it measure the PRB's model-form error only; every report
  of an ``ideal`` run says "model-form error only" (:data:`IDEAL_LABEL`).
* ``lab``: the truth is drawn from a seed within the stated uncertainties of :data:`LAB_VALUES`
  (one entry per value: name, default, unit, what it is; every one is a sim_rig_node parameter
  ``lab.<name>`` declared in its schema, and docs/demo.md's table is this list). The estimator
  side never sees the draw.

The API (pure numpy; sim_rig_node is its only ROS user, and nothing on the estimator side imports
this module):

``LabProfile``                 the stated uncertainties (a frozen dataclass of LAB_VALUES)
``draw_truth(profile, seed, nominal, n_coils, n_fixtures, cameras)``  -> ``LabTruth``
                               one lab, reproducible from the seed; ``ideal_truth(...)`` the same
                               structure with every perturbation off
``LabTruth.coil_model(cfg)``   the coils as the truth: Biot–Savart loop packs with gain errors
``hall_probe_field_map(truth, cfg, seed)``  -> ``FieldMapCoilModel``
                               what the lab's coil calibration gives: the per-ampere field of the
                               truth's loops measured on a coarse grid with a noisy Hall probe,
                               fitted with a source-free field (currents read by a reference
                               meter, so the gains are NOT in it)
``LabTruth.measured_fixtures(true_positions)``  the published `constraints` (true + noise)
``LabTruth.render_cameras(nominal)`` / ``LabTruth.calibrated_cameras(nominal)``
                               the cameras the renderer uses (extrinsics off by up to
                               camera_position_error, lens distortion) and the calibration the lab
                               publishes in CameraInfo (nominal extrinsics stay in the tracker's
                               own parameters; the distortion as calibrated, within
                               lens_calibration_error of the true one)

Draws: relative errors uniform in ±bound (E, |μ|, magnet mass, coil gains, lens calibration), the
dipole tilt uniform in [0, max] in a uniform azimuth, fixture position noise Gaussian (σ per
axis), the camera position error uniform in magnitude in [0, max] in a uniform direction and the
camera rotation error likewise about a uniform axis.
"""
from __future__ import annotations

from dataclasses import dataclass, field, fields, make_dataclass
from typing import Optional

import numpy as np

from prb_estimator.core.coils.field_fit import HarmonicField
from prb_estimator.core.coils.loops import LoopCoilModel
from prb_estimator.core.coils.model import CoilSystemConfig, FieldMapCoilModel
from prb_estimator.core.parameters.sim_rig_node import SCHEMA as SIM_SCHEMA
from prb_estimator.core.screw import exp_so3

REALISMS = ('ideal', 'lab')
IDEAL_LABEL = 'model-form error only'
LAB_LABEL = 'lab realism (truth drawn from seed {seed}, unknown to the estimator)'

#: (name, default, unit, description, (lo, hi)) of every lab profile value: the `lab.*` parameters
#: of sim_rig_node's schema (prb_estimator/core/parameters/sim_rig_node.py, the one place they
#: are declared)
LAB_VALUES = [(p.name[4:], p.default, p.unit, p.description, p.range) for p in SIM_SCHEMA.params
              if p.name.startswith('lab.')]


class _LabProfileChecks:
    def __post_init__(self):
        for name, _, _, _, (lo, hi) in LAB_VALUES:
            v = float(getattr(self, name))
            if not (np.isfinite(v) and lo <= v <= hi):
                raise ValueError(f'lab.{name} = {v} is outside [{lo}, {hi}]')

    @classmethod
    def from_values(cls, values: dict):
        """Build the profile from {name or 'lab.name': value}; unknown names are an error."""
        types = {f.name: f.type for f in fields(cls)}
        kw = {}
        for k, v in values.items():
            name = k[4:] if k.startswith('lab.') else k
            if name not in types:
                raise ValueError(f'unknown lab profile value {k!r}')
            kw[name] = types[name](v)
        return cls(**kw)


#: The stated uncertainties of the `lab` profile: a frozen dataclass with one field per
#: LAB_VALUES entry (same name and default), range-checked on construction.
LabProfile = make_dataclass('LabProfile', [(name, type(default), field(default=default))
                                           for name, default, *_ in LAB_VALUES],
                            bases=(_LabProfileChecks,), frozen=True)


@dataclass(frozen=True)
class Nominal:
    """The nominal values both sides are configured with (sim_rig_node's own parameters)."""

    youngs_modulus: float
    dipole_moment: float
    magnet_mass: float


@dataclass
class LabTruth:
    """One drawn lab (SI). `ideal_truth` gives the same structure with nothing perturbed."""

    realism: str
    seed: int
    profile: LabProfile
    youngs_modulus: float
    dipole_moment: float
    dipole_direction: np.ndarray            # unit, in the tube end's body frame (d1, d2, d3)
    magnet_mass: float
    magnet_length: float
    linear_density: float
    coil_gains: np.ndarray                  # (n,) actual / commanded current
    fixture_noise: np.ndarray               # (k, 3) m, measured − true
    fixture_compliance: float
    # per camera (dR (3, 3), dt (3,)) in prb_base
    camera_offsets: list = field(default_factory=list)
    lens_true: np.ndarray = field(default_factory=lambda: np.zeros(5))
    # per camera (5,) as published in CameraInfo
    lens_calibrated: list = field(default_factory=list)

    @property
    def label(self) -> str:
        return IDEAL_LABEL if self.realism == 'ideal' else LAB_LABEL.format(seed=self.seed)

    def coil_model(self, cfg: CoilSystemConfig):
        """
        Return the coils as the truth.

        The nominal point dipoles (ideal) or Biot–Savart loop packs with the drawn gain errors
        (lab).
        """
        if self.realism == 'ideal':
            return cfg.dipole_model()
        p = self.profile
        return LoopCoilModel.from_config(cfg, p.coil_loop_radius, radial_width=p.coil_radial_width,
                                         length=p.coil_length, gains=self.coil_gains)

    def measured_fixtures(self, true_positions) -> np.ndarray:
        """
        Return what the lab measured of the fixture positions (published on `constraints`).

        The held coordinates (y, z of prb_base) with their measurement error; x, along which the
        fixture lets the tube slide, is not a constraint and is passed on as it is.
        """
        T = np.asarray(true_positions, dtype=float).reshape(-1, 3)
        return T + self.fixture_noise[:len(T)]

    def render_cameras(self, nominal) -> list:
        """Return the cameras as they are: extrinsics off the calibration, true distortion."""
        if self.realism == 'ideal':
            return list(nominal)
        out = []
        for cam, (dR, dt) in zip(nominal, self.camera_offsets):
            c = cam.with_pose(dR @ cam.R, cam.t + dt)
            c.D[:5] = self.lens_true
            out.append(c)
        return out

    def calibrated_cameras(self, nominal) -> list:
        """
        Return what the lab's calibration says (the CameraInfo published).

        The nominal cameras with the calibrated distortion (the tracker's extrinsics are its own
        nominal parameters).
        """
        if self.realism == 'ideal':
            return list(nominal)
        out = []
        for cam, D in zip(nominal, self.lens_calibrated):
            c = cam.with_pose(cam.R, cam.t)
            c.D[:5] = D
            out.append(c)
        return out

    def summary(self, nominal: Optional[Nominal] = None) -> dict:
        """Return the drawn values (for the sim's own log; never sent to the estimator side)."""
        d = {'realism': self.realism, 'seed': self.seed, 'youngs_modulus': self.youngs_modulus,
             'dipole_moment': self.dipole_moment, 'dipole_tilt_deg': float(np.degrees(np.arccos(
                 np.clip(self.dipole_direction[0], -1, 1)))), 'magnet_mass': self.magnet_mass,
             'magnet_length': self.magnet_length, 'linear_density': self.linear_density,
             'coil_gains': self.coil_gains.tolist(),
             'fixture_noise_mm': (self.fixture_noise * 1e3).tolist(),
             'fixture_compliance': self.fixture_compliance,
             'camera_position_error_mm': [float(np.linalg.norm(dt) * 1e3)
                                          for _, dt in self.camera_offsets]}
        if nominal is not None:
            d['youngs_modulus_rel'] = self.youngs_modulus / nominal.youngs_modulus - 1
            d['dipole_moment_rel'] = self.dipole_moment / nominal.dipole_moment - 1
            d['magnet_mass_rel'] = (self.magnet_mass / nominal.magnet_mass - 1
                                    if nominal.magnet_mass else 0.0)
        return d


def _unit(rng) -> np.ndarray:
    v = rng.normal(size=3)
    return v / np.linalg.norm(v)


def ideal_truth(nominal: Nominal, n_coils: int, n_fixtures: int, n_cameras: int = 2) -> LabTruth:
    """Return the truth of the `ideal` profile: the nominal model, nothing perturbed."""
    return LabTruth(realism='ideal', seed=0, profile=LabProfile(),
                    youngs_modulus=nominal.youngs_modulus,
                    dipole_moment=nominal.dipole_moment,
                    dipole_direction=np.array([1.0, 0.0, 0.0]),
                    magnet_mass=nominal.magnet_mass, magnet_length=0.0, linear_density=0.0,
                    coil_gains=np.ones(n_coils), fixture_noise=np.zeros((n_fixtures, 3)),
                    fixture_compliance=0.0, camera_offsets=[(np.eye(3), np.zeros(3))] * n_cameras,
                    lens_calibrated=[np.zeros(5)] * n_cameras)


def draw_truth(profile: LabProfile, seed: int, nominal: Nominal, n_coils: int, n_fixtures: int,
               n_cameras: int = 2) -> LabTruth:
    """Draw one lab from `seed` within `profile` (the same seed gives the same lab)."""
    p = profile
    rng = np.random.default_rng([int(seed), 15])  # own stream: independent of the sensor noise

    def rel(bound):
        return 1.0 + rng.uniform(-bound, bound)

    E = nominal.youngs_modulus * rel(p.youngs_modulus_rel)
    mu = nominal.dipole_moment * rel(p.dipole_moment_rel)
    tilt = np.radians(p.dipole_tilt_max_deg) * rng.uniform()
    az = rng.uniform(0, 2 * np.pi)
    m_hat = np.array([np.cos(tilt), np.sin(tilt) * np.cos(az), np.sin(tilt) * np.sin(az)])
    mass = nominal.magnet_mass * rel(p.magnet_mass_rel)
    gains = 1.0 + rng.uniform(-p.coil_gain_rel, p.coil_gain_rel, n_coils)
    # held axes only
    noise = rng.normal(0.0, p.fixture_position_noise, (n_fixtures, 3)) * [0.0, 1.0, 1.0]
    offsets = []
    for _ in range(n_cameras):
        dt = _unit(rng) * p.camera_position_error * rng.uniform()
        dR = exp_so3(_unit(rng) * np.radians(p.camera_rotation_error_deg) * rng.uniform())
        offsets.append((dR, dt))
    D = np.array([p.lens_k1, p.lens_k2, 0.0, 0.0, 0.0])
    cal = [D * (1.0 + rng.uniform(-p.lens_calibration_error, p.lens_calibration_error, 5))
           for _ in range(n_cameras)]
    return LabTruth(realism='lab', seed=int(seed), profile=p, youngs_modulus=E, dipole_moment=mu,
                    dipole_direction=m_hat, magnet_mass=mass, magnet_length=p.magnet_length,
                    linear_density=p.tube_linear_density, coil_gains=gains, fixture_noise=noise,
                    fixture_compliance=p.fixture_compliance, camera_offsets=offsets, lens_true=D,
                    lens_calibrated=cal)


def hall_probe_field_map(truth: LabTruth, cfg: CoilSystemConfig, seed: int, method: str = 'cubic'
                         ) -> FieldMapCoilModel:
    """
    Return the lab's coil calibration.

    Each coil driven alone at a current read by a reference meter, a Hall probe measuring B on a
    coarse regular grid over the workspace (cube of half width hall_half_width, spacing about
    hall_spacing) with Gaussian noise of hall_noise_rel × |B| per component; the readings per
    ampere fitted with a source-free (harmonic) field of degree hall_fit_degree
    (prb_estimator.core.coils.field_fit) and written as a field map of spacing field_map_spacing.
    The coil gains are not in it (they are errors of the coil drivers in use, not of the
    calibration).
    """
    p = truth.profile
    loops = LoopCoilModel.from_config(cfg, p.coil_loop_radius, radial_width=p.coil_radial_width,
                                      length=p.coil_length)
    X = _cube_grid(cfg.workspace_center, p.hall_half_width, p.hall_spacing)[0]
    A_B = loops.field_matrix(X)                                  # (P, 3, n_coils) per true ampere
    rng = np.random.default_rng([int(seed), 16])
    mag = np.linalg.norm(A_B, axis=1, keepdims=True)
    measured = A_B + rng.normal(size=A_B.shape) * p.hall_noise_rel * mag
    fit = HarmonicField.fit(X, measured, int(p.hall_fit_degree), centre=cfg.workspace_center,
                            scale=p.hall_half_width)
    _, origin, h, n = _cube_grid(cfg.workspace_center, p.hall_half_width, p.field_map_spacing)
    return fit.to_field_map(origin, h, (n, n, n), cfg.names, method)


def _cube_grid(centre, half_width: float, spacing: float):
    """Return points (n³, 3) of a cube centre ± half_width at about `spacing`; origin, h, n."""
    n = max(3, int(round(2 * half_width / spacing)) + 1)
    h = 2 * half_width / (n - 1)
    origin = np.asarray(centre, dtype=float) - half_width
    ax = [origin[i] + h * np.arange(n) for i in range(3)]
    return np.stack(np.meshgrid(*ax, indexing='ij'), -1).reshape(-1, 3), origin, h, n
