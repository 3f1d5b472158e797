"""
The validation set: single lab-like frames from the reference rod, and estimators measured on it.

Each frame is drawn from its seed with a truth of its own (:class:`SetSpec`, defaults):

- the catheter of :mod:`~prb_estimator.core.model.catheter` (82 mm) with E within ±8 %, |μ|
  ±5 %, the dipole tilted up to 3° (uniform over that disc of directions), the magnet's mass
  ±5 % (each uniform);
- one, two or three fixtures (the set interleaves the counts), their arc lengths uniform over
  the layouts with every fixture between 15 and 70 mm from the clamp and neighbours at least
  20 mm apart (close fixtures are the hard case); each set where the tube rests at zero field
  and measured with N(0, 0.2 mm) in y and z;
- an axial friction reaction at every fixture: F_x = φ_k ‖F_yz,k‖, φ_k uniform in ±15 %;
- the coils' field and gradient 2 % stronger than commanded; the commanded field along a random
  direction mostly across the tube (axial part up to 0.3 of the lateral), the gradient a random
  symmetric traceless matrix (Maxwell) of up to 10 /m times |B|, and |B| chosen (at most 20 mT)
  so that the largest lateral fixture force is a drawn 8–40 mN: lab-sized forces;
- a tracked shape of 25 points with N(0, 0.1 mm) noise and a camera offset of 0.3 mm common to
  the set (one direction from the set's seed).

The estimator gets the nominal model (Table 1 PRB, E, |μ|, mass, no tilt) and the priors of the
scenario keys (:class:`~prb_estimator.core.evaluation.rod_frames.Priors`: position_sigma 0.2 mm,
tracked shape sigma 0.1 mm with offset_sigma 0.5 mm, field_sigma 0.05, stiffness_sigma 0.08);
the truth shares no perturbed parameter with it. A calibration sweep (:meth:`ValidationSet.sweep`:
frames of its own, drawn from the same family at the lab's fixtures at 30 and 60 mm, with force
sensors) gives the calibrated model.

:func:`evaluate` runs a named list of estimator variants (:data:`VARIANTS`;
:func:`register_variant` adds one) over the frames; :func:`summarise` reports them by fixture
count (mean lateral force error, shape error by Eq. 29, the fraction of lateral force errors
inside the published ±2σ, frames refused) and :func:`markdown_table` prints that.
"""
from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from prb_estimator.core.estimation.calibration import (NAMES, CalibrationResult, calibrate,
                                                       configured)
from prb_estimator.core.estimation.config import ManipulatorConfig
from prb_estimator.core.estimation.estimate import Estimate
from prb_estimator.core.estimation.fixtures import FixtureForceEstimator
from prb_estimator.core.estimation.fused import FusedEstimator, Measurements
from prb_estimator.core.evaluation.coverage import Coverage
from prb_estimator.core.evaluation.rod_frames import (LabFrame, Priors, RodTruth,
                                                      calibration_measurements, frame_errors,
                                                      fused_measurements, lab_frame,
                                                      nominal_config, rest_positions, solve_rod)
from prb_estimator.core.evaluation.stats import error_stats
from prb_estimator.core.model import catheter
from prb_estimator.core.parameters.estimator_node import FUSED_SETTINGS
from prb_estimator.core.parameters.estimator_node import SCHEMA as ESTIMATOR_SCHEMA
from prb_estimator.core.rod.obstacles import draw_field_direction

# the frame streams of a seed: the set's frames, the calibration sweep's, the set's camera
_SET, _SWEEP, _CAMERA = 0, 1, 2
TRIAL_FIELD = 2e-3          # T: the field whose forces scale the frame's field to its target
FIELD_ATTEMPTS = 8          # fields drawn for a frame before it is given up


@dataclass(frozen=True)
class SetSpec:
    """How the set's frames are drawn (SI; relative ranges are ± half-widths of uniforms)."""

    fixture_counts: tuple = (1, 2, 3)
    frames_per_count: int = 8
    first_fixture: float = 0.015        # m, the nearest a fixture is to the clamp
    last_fixture: float = 0.070         # m, the farthest (a free tip of at least 12 mm)
    min_spacing: float = 0.020          # m between neighbouring fixtures
    stiffness: float = 0.08             # E
    dipole: float = 0.05                # |μ|
    tilt: float = math.radians(3.0)     # rad, the dipole's largest tilt from the tip axis
    mass: float = 0.05                  # magnet mass
    field_gain: float = 1.02            # field and gradient over the commanded ones
    friction: float = 0.15              # |F_x| / ‖F_yz‖ at each fixture, at most
    camera_offset: float = 0.3e-3       # m, the tracked shape's common offset
    position_noise: float = 0.2e-3      # m, each measured fixture coordinate (y, z)
    shape_noise: float = 0.1e-3         # m, each tracked coordinate
    force_noise: float = 2e-3           # N, each force sensor axis (calibration sweep)
    force_range: tuple = (8e-3, 40e-3)  # N, the largest lateral fixture force of a frame
    field_max: float = 0.020            # T
    field_axial: float = 0.3            # the field's axial part over its lateral part, at most
    gradient_max: float = 10.0          # 1/m, ‖G‖_F / |B| at most
    shape_points: int = 25
    calibration_arcs: tuple = catheter.CONTACT_ARC_LENGTHS
    calibration_frames: int = 10
    priors: Priors = Priors()

    @property
    def n_frames(self) -> int:
        return len(self.fixture_counts) * self.frames_per_count


def _uniform(rng, half_width: float) -> float:
    return 1.0 + rng.uniform(-half_width, half_width)


def _unit(rng) -> np.ndarray:
    v = rng.normal(size=3)
    return v / np.linalg.norm(v)


def set_camera_offset(spec: SetSpec, seed: int) -> np.ndarray:
    """Return the camera offset (3,) m common to the set of `seed` and its calibration sweep."""
    return spec.camera_offset * _unit(np.random.default_rng([seed, _CAMERA]))


def draw_arc_lengths(spec: SetSpec, n: int, rng) -> tuple:
    """
    Return n fixture arc lengths (m), uniform over the allowed layouts.

    Every fixture within [first_fixture, last_fixture], neighbours min_spacing apart at least:
    sorted uniforms over the slack, each shifted by its share of the spacing.
    """
    slack = spec.last_fixture - spec.first_fixture - (n - 1) * spec.min_spacing
    if n < 1 or slack < 0:
        raise ValueError(f'{n} fixtures do not fit {spec.min_spacing} m apart within '
                         f'[{spec.first_fixture}, {spec.last_fixture}] m')
    u = np.sort(rng.uniform(0.0, slack, n))
    return tuple(float(s) for s in spec.first_fixture + u + spec.min_spacing * np.arange(n))


def draw_truth(spec: SetSpec, rng, n_fixtures: int, camera_offset) -> RodTruth:
    """Return one frame's truth: E, |μ|, tilt, mass, friction drawn; gain and camera fixed."""
    stiffness = _uniform(rng, spec.stiffness)
    mu = catheter.DIPOLE_MOMENT * _uniform(rng, spec.dipole)
    tilt, azimuth = spec.tilt * math.sqrt(rng.uniform()), rng.uniform(0.0, 2 * math.pi)
    mass = catheter.MAGNET_MASS * _uniform(rng, spec.mass)
    friction = rng.uniform(-spec.friction, spec.friction, n_fixtures)
    return RodTruth(stiffness, mu, (tilt * math.cos(azimuth), tilt * math.sin(azimuth)), mass,
                    spec.field_gain, tuple(float(v) for v in camera_offset), (0.0, 0.0, 0.0),
                    tuple(float(v) for v in friction))


def draw_field(spec: SetSpec, rng) -> tuple[np.ndarray, np.ndarray, float]:
    """
    Return a field direction u (3,), a gradient per tesla of field (3, 3) 1/m and a target force.

    The commanded field is b u and its gradient b Ĝ for the b that gives the target.
    """
    u, G = draw_field_direction(rng, spec.field_axial, spec.gradient_max)
    return u, G, float(rng.uniform(*spec.force_range))


def draw_frame(spec: SetSpec, rng, arc_lengths, truth: RodTruth, index: int = 0,
               sensors: bool = False) -> LabFrame:
    """
    Return a frame of the truth with fixtures at `arc_lengths`.

    The fixtures are set where the tube rests at zero field and measured with the position
    noise; the field is scaled from the forces of TRIAL_FIELD (the forces are close to linear in
    it) to the drawn target, at most field_max.
    """
    n = len(arc_lengths)
    targets = rest_positions(truth, arc_lengths)
    measured = targets.copy()
    measured[:, 1:] += rng.normal(0.0, spec.position_noise, (n, 2))
    frictionless = dataclasses.replace(truth, friction=())
    for attempt in range(1, FIELD_ATTEMPTS + 1):
        u, G, target = draw_field(spec, rng)
        trial = solve_rod(frictionless, arc_lengths, targets, TRIAL_FIELD * u, TRIAL_FIELD * G)
        if trial is None:
            continue
        largest = float(np.max(np.linalg.norm(trial.fixture_forces[:, 1:], axis=1)))
        b = min(spec.field_max, TRIAL_FIELD * target / max(largest, 1e-9))
        frame = lab_frame(truth, arc_lengths, targets, measured, b * u, b * G, rng,
                          spec.shape_noise, spec.force_noise if sensors else None,
                          spec.shape_points, index=index)
        if frame is not None:
            frame.info.update(target_force=target, field_attempts=attempt)
            return frame
    raise RuntimeError(f'frame {index}: the rod did not converge under {FIELD_ATTEMPTS} fields')


def draw_set_frame(spec: SetSpec, seed: int, k: int) -> LabFrame:
    """Return frame k of the set of `seed` (its own stream: the same whatever the set's size)."""
    rng = np.random.default_rng([seed, _SET, k])
    n = spec.fixture_counts[k % len(spec.fixture_counts)]
    truth = draw_truth(spec, rng, n, set_camera_offset(spec, seed))
    return draw_frame(spec, rng, draw_arc_lengths(spec, n, rng), truth, k)


def draw_sweep_frame(spec: SetSpec, seed: int, k: int) -> LabFrame:
    """Return frame k of the calibration sweep of `seed`: the lab's fixtures, force sensors."""
    rng = np.random.default_rng([seed, _SWEEP, k])
    arcs = tuple(spec.calibration_arcs)
    truth = draw_truth(spec, rng, len(arcs), set_camera_offset(spec, seed))
    return draw_frame(spec, rng, arcs, truth, k, sensors=True)


@dataclass
class ValidationSet:
    """The frames of one seed, and (made on first use) its calibration sweep and calibration."""

    spec: SetSpec
    seed: int
    frames: list
    seconds: float = 0.0                   # drawing the frames
    # where the sweep and the calibration report their progress when not told (evaluate sets it)
    progress: Callable[[str], None] | None = field(default=None, repr=False)
    _sweep: list | None = field(default=None, repr=False)
    _calibration: CalibrationResult | None = field(default=None, repr=False)

    def sweep(self, progress: Callable[[str], None] | None = None) -> list:
        """Return the calibration sweep's frames (drawn on first use)."""
        progress = progress or self.progress
        if self._sweep is None:
            out = []
            for k in range(self.spec.calibration_frames):
                out.append(draw_sweep_frame(self.spec, self.seed, k))
                if progress:
                    progress(f'calibration sweep frame {k + 1}/{self.spec.calibration_frames}')
            self._sweep = out
        return self._sweep

    def calibration(self, progress: Callable[[str], None] | None = None) -> CalibrationResult:
        """
        Return the calibration from the sweep (made on first use).

        `prb calibrate`'s problem with the force sensors and the tracked shape's registration:
        the stiffness scale, |μ|, the tilt, the magnet mass and the camera offset.
        """
        progress = progress or self.progress
        if self._calibration is None:
            frames = [calibration_measurements(f, self.spec.priors)
                      for f in self.sweep(progress)]
            if progress:
                progress(f'calibrating from {len(frames)} sweep frames')
            self._calibration = calibrate(nominal_config(self.spec.calibration_arcs), frames,
                                          registration=True)
        return self._calibration

    @property
    def calibrated(self) -> CalibrationResult | None:
        """Return the calibration if one was made (None: no variant needed it)."""
        return self._calibration


def draw_set(spec: SetSpec = SetSpec(), seed: int = 0, frames: int | None = None,
             progress: Callable[[str], None] | None = None) -> ValidationSet:
    """Return the set of `seed`: its first `frames` frames (default spec.n_frames)."""
    n = spec.n_frames if frames is None else int(frames)
    t0 = time.perf_counter()
    out = []
    for k in range(n):
        out.append(draw_set_frame(spec, seed, k))
        if progress:
            f = out[-1]
            progress(f'drew frame {k + 1}/{n}: {f.n_fixtures} fixture(s) at '
                     f'{", ".join(f"{1e3 * s:.0f}" for s in f.arc_lengths)} mm, '
                     f'|B| {1e3 * np.linalg.norm(f.field):.1f} mT, largest force '
                     f'{1e3 * np.max(np.linalg.norm(f.fixture_forces[:, 1:], axis=1)):.0f} mN')
    return ValidationSet(spec, seed, out, time.perf_counter() - t0)


# -- the estimator variants ----------------------------------------------------------------------

class Variant:
    """
    One estimator configuration, run on every frame of a set.

    :meth:`estimate` returns the frame's estimate; a ValueError (or LinAlgError) it raises, or an
    estimate that did not converge, counts as the frame refused.
    """

    name = ''

    def estimate(self, frame: LabFrame) -> Estimate:
        raise NotImplementedError


class PositionsOnly(Variant):
    """The `constraints` mode: the measured fixture positions exact, the nominal model."""

    name = 'positions-only'

    def config(self, frame: LabFrame) -> ManipulatorConfig:
        return nominal_config(frame.arc_lengths)

    def estimate(self, frame):
        est = FixtureForceEstimator(self.config(frame))
        return est.estimate(tuple(frame.measured), field=frame.field, gradient=frame.gradient)


class Fused(Variant):
    """
    The fused MAP estimate (`prb estimate` with the fused keys), the nominal model.

    The frame's fixtures with position_sigma, its tracked shape with the offset prior, the
    field_sigma and stiffness_sigma of the priors. A variant with more unknowns overrides
    :meth:`config`, :meth:`measurements` or :meth:`estimator`.
    """

    name = 'fused'

    def __init__(self, priors: Priors = Priors()):
        self.priors = priors

    def config(self, frame: LabFrame) -> ManipulatorConfig:
        return nominal_config(frame.arc_lengths)

    def measurements(self, frame: LabFrame) -> Measurements:
        return fused_measurements(frame, self.priors)

    def estimator(self, config: ManipulatorConfig) -> FusedEstimator:
        return FusedEstimator(config)

    def estimate(self, frame):
        return self.estimator(self.config(frame)).estimate(self.measurements(frame))


class FusedCalibrated(Fused):
    """
    The fused estimate with the calibrated model, as estimator_node runs it after `prb calibrate`.

    The calibrated E, |μ|, tilt and mass, the tracked shape registered by the calibrated offset
    with its sigma as the offset prior, the calibration's covariance of (EI, |μ|, tilt, mass) in
    place of stiffness_sigma; field_sigma as the priors say.
    """

    name = 'fused-calibrated'

    def __init__(self, calibration: CalibrationResult, priors: Priors = Priors()):
        super().__init__(priors)
        self.calibration = calibration
        self.parameters = np.array([calibration.values[n] for n in NAMES])

    def config(self, frame):
        return configured(nominal_config(frame.arc_lengths), self.parameters)

    def measurements(self, frame):
        cal = self.calibration
        nv = cal.node_values(catheter.YOUNGS_MODULUS)
        return fused_measurements(frame, self.priors, cal.registration,
                                  shape_offset_sigma=nv['shape_offset_sigma'],
                                  shape_rotation_sigma=nv['shape_rotation_sigma'],
                                  parameter_covariance=cal.model_covariance())


def node_fused_settings() -> dict:
    """Return estimator_node's default fused settings (FUSED_SETTINGS: `prb estimate`'s too)."""
    defaults = ESTIMATOR_SCHEMA.defaults()
    return {k: defaults[k] for k in FUSED_SETTINGS}


class SessionSettings:
    """
    A fused variant with the node's fused settings (mixed in before Fused).

    The session scales (stiffness error, field gain) as unknowns with the priors' sigmas (none
    with a calibration covariance), the fixture friction and the contact-force prior, as
    estimator_node and `prb estimate` run by default.
    """

    settings: dict

    def measurements(self, frame):
        meas = super().measurements(frame)
        return dataclasses.replace(
            meas, scale_unknowns=bool(self.settings['session_scales'])
            and meas.parameter_covariance is None,
            friction_coefficient=float(self.settings['fixture_friction']))

    def estimator(self, config):
        return FusedEstimator(config,
                              force_prior_sigma=float(self.settings['contact_force_sigma']))


class FusedSession(SessionSettings, Fused):
    """The fused estimate with the node's fused settings, the nominal model."""

    name = 'fused-session'

    def __init__(self, priors: Priors = Priors(), settings: dict | None = None):
        super().__init__(priors)
        self.settings = settings or node_fused_settings()


class FusedSessionCalibrated(SessionSettings, FusedCalibrated):
    """The calibrated fused estimate with the node's fused settings (no session scales)."""

    name = 'fused-session-calibrated'

    def __init__(self, calibration: CalibrationResult, priors: Priors = Priors(),
                 settings: dict | None = None):
        super().__init__(calibration, priors)
        self.settings = settings or node_fused_settings()


#: the variants by name: a factory of each from the set it runs on (its priors, its calibration)
VARIANTS: dict[str, Callable[[ValidationSet], Variant]] = {}
DEFAULT_VARIANTS = ('positions-only', 'fused', 'fused-calibrated', 'fused-session',
                    'fused-session-calibrated')


def register_variant(name: str, factory: Callable[[ValidationSet], Variant]) -> None:
    """Make the variant `factory(set)` selectable by `name` in :func:`variants`."""
    VARIANTS[name] = factory


register_variant('positions-only', lambda vset: PositionsOnly())
register_variant('fused', lambda vset: Fused(vset.spec.priors))
register_variant('fused-calibrated',
                 lambda vset: FusedCalibrated(vset.calibration(), vset.spec.priors))
register_variant('fused-session', lambda vset: FusedSession(vset.spec.priors))
register_variant('fused-session-calibrated',
                 lambda vset: FusedSessionCalibrated(vset.calibration(), vset.spec.priors))


def variants(vset: ValidationSet, names=DEFAULT_VARIANTS) -> list:
    """Return the named variants for a set (each factory called once)."""
    unknown = [n for n in names if n not in VARIANTS]
    if unknown:
        raise ValueError(f'unknown variant(s) {unknown}; known: {sorted(VARIANTS)}')
    out = []
    for n in names:
        v = VARIANTS[n](vset)
        v.name = n
        out.append(v)
    return out


# -- the evaluation ------------------------------------------------------------------------------

@dataclass
class Conditioning:
    """
    How strongly the frame's fixture positions drive its forces (estimator-independent).

    From the positions-only estimate (nominal model) at the measured positions: J = ∂F_yz/∂c_yz
    (2n × 2n) by central differences; `position_gain` its largest singular value (N/m) and
    `position_noise_force` the RMS lateral force change per component that the position noise
    causes, σ_c ‖J‖_F / √(2n) (N).
    """

    position_gain: float
    position_noise_force: float
    singular_values: tuple


def conditioning(frame: LabFrame, position_noise: float,
                 step: float = 2e-5) -> Conditioning | None:
    """Return the frame's :class:`Conditioning` (None where a positions-only solve fails)."""
    est = FixtureForceEstimator(nominal_config(frame.arc_lengths))
    n = frame.n_fixtures

    def forces(c):
        try:
            e = est.estimate(tuple(c), field=frame.field, gradient=frame.gradient)
        except ValueError:
            return None
        return e.contact_forces[:, 1:].ravel() if e.converged else None
    J = np.zeros((2 * n, 2 * n))
    for j in range(2 * n):
        cols = []
        for sign in (1.0, -1.0):
            c = frame.measured.copy()
            c[j // 2, 1 + j % 2] += sign * step
            f = forces(c)
            if f is None:
                return None
            cols.append(f)
        J[:, j] = (cols[0] - cols[1]) / (2 * step)
    sv = np.linalg.svd(J, compute_uv=False)
    return Conditioning(float(sv[0]), float(position_noise * np.linalg.norm(J) / math.sqrt(2 * n)),
                        tuple(float(v) for v in sv))


@dataclass
class FrameResult:
    """One variant on one frame (SI)."""

    variant: str
    frame: int
    n_fixtures: int
    min_spacing: float | None            # m
    refused: str | None                  # why the frame was refused (None: estimated)
    force_error: float = math.nan        # N, mean |error| of the lateral components
    force_errors: np.ndarray | None = None   # (n, 2) N
    sigmas: np.ndarray | None = None     # (n, 2) N, published 1σ
    shape_error: float = math.nan        # m, Eq. 29 per point
    solve_time: float = math.nan         # s
    conditioning: object = None          # the estimate's own, when it reports one

    @property
    def inside_2sigma(self) -> np.ndarray | None:
        if self.sigmas is None or self.force_errors is None:
            return None
        return np.abs(self.force_errors) <= 2 * self.sigmas


def run_variant(variant: Variant, frame: LabFrame) -> FrameResult:
    """Return the variant's result on a frame (refused: the reason)."""
    base = dict(variant=variant.name, frame=frame.index, n_fixtures=frame.n_fixtures,
                min_spacing=frame.min_spacing)
    t0 = time.perf_counter()
    try:
        est = variant.estimate(frame)
    except (ValueError, np.linalg.LinAlgError) as exc:
        return FrameResult(refused=str(exc) or type(exc).__name__, **base)
    dt = time.perf_counter() - t0
    if not est.converged:
        return FrameResult(refused=f'did not converge (residual {est.residual:.3g})',
                           solve_time=dt, **base)
    err = frame_errors(est, frame)
    return FrameResult(refused=None, force_error=err.force_error, force_errors=err.force_errors,
                       sigmas=err.sigmas, shape_error=err.shape_error, solve_time=dt,
                       conditioning=getattr(est, 'conditioning', None), **base)


@dataclass
class Evaluation:
    """Every variant on every frame of a set."""

    vset: ValidationSet
    names: list                           # the variants, in order
    results: list                         # FrameResult per (frame, variant)
    conditioning: dict                    # frame index → Conditioning or None
    seconds: dict                         # variant → s of estimating (the calibration included)

    def of(self, variant: str) -> list:
        return [r for r in self.results if r.variant == variant]


def evaluate(vset: ValidationSet, chosen=DEFAULT_VARIANTS,
             progress: Callable[[str], None] | None = None) -> Evaluation:
    """
    Run the variants (names, or Variant objects) on every frame of the set.

    `progress(text)` gets a line per frame with every variant's force error.
    """
    if progress is not None:
        vset.progress = progress
    named = [c for c in chosen if isinstance(c, str)]
    built = dict(zip(named, variants(vset, named)))
    runs = [built[c] if isinstance(c, str) else c for c in chosen]
    seconds = {}
    for v in runs:                        # a variant's own set-up (the calibration) is its cost
        if isinstance(v, FusedCalibrated):
            seconds[v.name] = v.calibration.solve_time
    results, cond = [], {}
    for i, f in enumerate(vset.frames):
        cond[f.index] = conditioning(f, vset.spec.priors.position_sigma)
        line = []
        for v in runs:
            t0 = time.perf_counter()
            r = run_variant(v, f)
            seconds[v.name] = seconds.get(v.name, 0.0) + time.perf_counter() - t0
            results.append(r)
            line.append(f'{v.name} refused' if r.refused else
                        f'{v.name} {1e3 * r.force_error:.1f} mN')
        if progress:
            sp = '' if f.min_spacing is None else f', spacing {1e3 * f.min_spacing:.0f} mm'
            c = cond[f.index]
            gain = '' if c is None else f', position gain {c.position_gain:.0f} mN/mm'
            progress(f'[{i + 1}/{len(vset.frames)}] frame {f.index} ({f.n_fixtures} fixture(s)'
                     f'{sp}{gain}): ' + '; '.join(line))
    return Evaluation(vset, [v.name for v in runs], results, cond, seconds)


def group_label(n_fixtures: int | None) -> str:
    return 'all' if n_fixtures is None else f'{n_fixtures} fixture{"s" if n_fixtures > 1 else ""}'


def summarise(ev: Evaluation) -> dict:
    """
    Return, per variant and per fixture count (and 'all'), the set's figures (mN, mm).

    `force_mN`: the mean over the estimated frames of each frame's mean |error| of the lateral
    force components (each frame weighs the same); `force_worst_mN` the largest of those;
    `force_rms_mN`, `force_max_mN` over all lateral components; `shape_mm` the mean Eq. 29
    per-point error; `inside_2sigma` the fraction of the lateral components within the published
    ±2σ and `mean_sigma_mN` their mean 1σ (None: no covariance); `refused` the frames refused.
    """
    counts = sorted({f.n_fixtures for f in ev.vset.frames})
    out = {}
    for name in ev.names:
        rows = ev.of(name)
        out[name] = {}
        for n in counts + [None]:
            sel = [r for r in rows if n is None or r.n_fixtures == n]
            done = [r for r in sel if r.refused is None]
            out[name][group_label(n)] = _group_figures(sel, done)
    return out


def _group_figures(sel: list, done: list) -> dict:
    """Return :func:`summarise`'s figures of the frames `sel`, `done` those estimated."""
    def mn(v):
        return None if v is None or not math.isfinite(v) else 1e3 * float(v)
    errors = [r.force_errors.reshape(-1, 2) for r in done]
    st = error_stats(np.concatenate(errors).ravel() if errors else [])
    with_sigma = [r for r in done if r.sigmas is not None]
    cov = None
    if with_sigma:
        E = np.concatenate([r.force_errors.reshape(-1, 2) for r in with_sigma])
        S = np.concatenate([r.sigmas.reshape(-1, 2) for r in with_sigma])
        inside = np.abs(E) <= 2 * S
        cov = Coverage(float(inside.mean()), int(inside.size), E, S)
    return dict(
        frames=len(sel), refused=len(sel) - len(done),
        force_mN=mn(np.mean([r.force_error for r in done])) if done else None,
        force_worst_mN=mn(np.max([r.force_error for r in done])) if done else None,
        force_rms_mN=mn(st.rms), force_max_mN=mn(st.max),
        shape_mm=mn(np.mean([r.shape_error for r in done])) if done else None,
        inside_2sigma=None if cov is None else cov.inside_2sigma,
        mean_sigma_mN=None if cov is None else cov.mean_sigma_mN,
        errors_counted=0 if cov is None else cov.n)


def markdown_table(summary: dict) -> str:
    """Return the summary as a markdown table: a row per variant and fixture count."""
    def num(v, fmt):
        return '—' if v is None else format(v, fmt)
    lines = ['| variant | fixtures | frames | refused | force error, mN (mean / worst frame) '
             '| shape error, mm (Eq. 29) | inside 2σ (mean σ) |',
             '|---|---|---:|---:|---:|---:|---:|']
    for name, groups in summary.items():
        for g, s in groups.items():
            cov = '—' if s['inside_2sigma'] is None else \
                f'{100 * s["inside_2sigma"]:.0f} % ({s["mean_sigma_mN"]:.1f} mN)'
            lines.append(f'| {name} | {g} | {s["frames"]} | {s["refused"]} | '
                         f'{num(s["force_mN"], ".1f")} / {num(s["force_worst_mN"], ".1f")} | '
                         f'{num(s["shape_mm"], ".3f")} | {cov} |')
    return '\n'.join(lines)


def frame_record(f: LabFrame, cond: Conditioning | None) -> dict:
    """Return a frame's truth and draw as JSON values (SI, with mN and mm where named)."""
    lateral = np.linalg.norm(f.fixture_forces[:, 1:], axis=1)
    return dict(
        index=f.index, n_fixtures=f.n_fixtures, arc_lengths=list(f.arc_lengths),
        min_spacing=f.min_spacing, field=f.field.tolist(), gradient=f.gradient.tolist(),
        field_mT=1e3 * float(np.linalg.norm(f.field)),
        fixture_forces_mN=(1e3 * f.fixture_forces).tolist(),
        largest_lateral_force_mN=1e3 * float(lateral.max()),
        friction_fraction=[float(a / b) if b > 0 else 0.0
                           for a, b in zip(f.fixture_forces[:, 0], lateral)],
        position_error_mm=(1e3 * (f.measured - f.targets)[:, 1:]).tolist(),
        truth=f.truth.summary(), info=dict(f.info),
        conditioning=None if cond is None else dataclasses.asdict(cond))


def result_record(r: FrameResult) -> dict:
    """Return a FrameResult as JSON values (mN, mm, ms)."""
    def mn(a):
        return None if a is None else (1e3 * np.asarray(a)).tolist()
    cond = r.conditioning
    if cond is not None and not isinstance(cond, (int, float, dict, list)):
        cond = dataclasses.asdict(cond) if dataclasses.is_dataclass(cond) else repr(cond)
    ins = r.inside_2sigma
    return dict(variant=r.variant, frame=r.frame, n_fixtures=r.n_fixtures, refused=r.refused,
                force_error_mN=None if r.refused else 1e3 * r.force_error,
                force_errors_mN=mn(r.force_errors), sigmas_mN=mn(r.sigmas),
                inside_2sigma=None if ins is None else ins.tolist(),
                shape_error_mm=None if r.refused else 1e3 * r.shape_error,
                solve_ms=None if not math.isfinite(r.solve_time) else 1e3 * r.solve_time,
                conditioning=cond)
