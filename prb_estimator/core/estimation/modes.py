"""
The estimation modes: which inputs each needs and how it turns them into an estimate.

`constraints` (fixture positions → forces, the paper's Sec. 4.3), `tracked_shape` (forces fitted
to a tracked shape, Sec. 4.4), `fused` (one weighted least-squares problem over both) and
`contact_search` (contacts of unknown location found in each tracked shape and tracked over
time: `mode: tracked_shape` with `max_contacts` > 0); a new mode is registered with
:func:`register_mode` and selected by its name.
"""
from __future__ import annotations

import bisect
import dataclasses
import math
from collections import deque
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from prb_estimator.core.estimation.estimate import Estimate
from prb_estimator.core.estimation.fixtures import FixtureForceEstimator
from prb_estimator.core.estimation.fused import ContactMeasurement, FusedEstimator, Measurements
from prb_estimator.core.estimation.tracked_shape import TrackedShapeForceEstimator

if TYPE_CHECKING:
    from prb_estimator.core.estimation.settings import SessionSettings


@dataclass
class Inputs:
    """
    One snapshot of the inputs an estimate uses, in prb_base.

    The gradient is still in its sender's frame: it is converted with the field's.
    """

    gradient: np.ndarray
    constraints: tuple | None         # ((position (3,), held (3, 2)), …) or None before any
    tracked: np.ndarray | None        # (n, 3) measured centreline
    tracked_rx: float | None          # receipt time of the tracked shape, s
    tracked_stamp_ns: int | None = None   # its header stamp
    field_stamp_ns: int | None = None     # the header stamp of the field being estimated


class EstimationMode:
    """
    Strategy of one `mode`: which inputs it needs and how it turns them into an estimate.

    Register a new one with :func:`register_mode`; the session does the rest (frames, staleness,
    rejection, reconfiguration). A mode reads its own parameters from `settings.values`; a bad
    value raises ValueError (the node refuses it).
    """

    name = ''
    uses_tracked_shape = False     # the session then keeps tracker/shape and its age
    # a stale shape: True → no estimate (rejection), False → estimate without it
    needs_fresh_shape = True

    def __init__(self, settings: 'SessionSettings'):
        self.settings, self.config, self.options = settings, settings.config, settings.options

    @classmethod
    def check(cls, settings: 'SessionSettings') -> None:
        """
        Refuse (ValueError) parameter values this mode cannot run with.

        Called when the settings are made, so the node refuses them before they reach the session.
        """

    def waiting_for(self, inputs: Inputs) -> str | None:
        """Text of what is still missing, or None when an estimate can be made."""
        return None

    def estimate(self, inputs: Inputs, field: np.ndarray, gradient: np.ndarray) -> Estimate:
        raise NotImplementedError

    def registered_shape(self, tracked: np.ndarray) -> np.ndarray:
        """Return a tracked shape (prb_base) as this mode fits it (its registration applied)."""
        return tracked

    def prepare_next(self) -> None:
        """
        Do the work of the next estimate that needs no new input now.

        Called after an estimate has been published; the next estimate does it itself when this was
        not called.
        """

    def contact_points(self, est: Estimate) -> np.ndarray:
        """Where the contact forces act (the load points of the fixtures)."""
        n = len(est.contact_forces)           # contact k acts at the end of segment k (Fig. 2a)
        return est.joint_positions[self.config.params.n_links:(n + 1) * self.config.params.n_links:
                                   self.config.params.n_links].copy()


class ConstraintsMode(EstimationMode):
    """
    Fixture positions are exact (the paper): forces are the fixtures' reactions.

    An empty constraints array means no fixture in place: one segment of the whole length.
    """

    name = 'constraints'

    def __init__(self, settings):
        super().__init__(settings)
        self.estimator = FixtureForceEstimator(self.config, self.options)
        self._free = None

    def waiting_for(self, inputs):
        if self.config.contact_arc_lengths and inputs.constraints is None:
            return 'waiting for constraints'
        return None

    def estimate(self, inputs, field, gradient):
        if inputs.constraints:
            return self.estimator.estimate(inputs.constraints, field=field, gradient=gradient)
        return self.free_estimator().estimate([], field=field, gradient=gradient)

    def prepare_next(self) -> None:
        self.estimator.solver.prepare()

    def free_estimator(self) -> FixtureForceEstimator:
        """Return the manipulator without fixtures (an empty constraints array)."""
        if not self.config.contact_arc_lengths:
            return self.estimator
        if self._free is None:
            self._free = FixtureForceEstimator(
                dataclasses.replace(self.config, contact_arc_lengths=()), self.options
            )
        return self._free


class TrackedShapeMode(EstimationMode):
    """Contact forces fitted to the tracked shape; fixture positions unknown (Sec. 4.4)."""

    name = 'tracked_shape'
    uses_tracked_shape = True

    def __init__(self, settings):
        super().__init__(settings)
        self.fit = TrackedShapeForceEstimator(self.config, self.options)

    def waiting_for(self, inputs):
        return None if inputs.tracked is not None else 'waiting for tracker/shape'

    def estimate(self, inputs, field, gradient):
        return self.fit.estimate(inputs.tracked, field, gradient)


class FusedMode(ConstraintsMode):
    """
    One weighted least-squares (MAP) problem (prb_estimator.core.estimation.fused).

    Fixtures with `constraint_sigma` (positions estimated when no constraints arrived), the tracked
    shape with `shape_sigma` when a fresh one is there, field and gradient; force covariances out.
    """

    name = 'fused'
    uses_tracked_shape = True
    needs_fresh_shape = False

    def contact_points(self, est: Estimate) -> np.ndarray:
        """Where the contact forces act: the fused estimate's own contact points."""
        points = getattr(est, 'contact_positions', None)
        return super().contact_points(est) if points is None else points.copy()

    def __init__(self, settings):
        super().__init__(settings)
        self.constraint_sigma, self.shape_sigma = self.sigmas(settings)
        self.shape_point_spacing = float(settings.values.get('shape_point_spacing', 0.0))
        self.uncertainty = self.uncertainties(settings)
        self.shape_offset = self.offset(settings)
        self.parameter_covariance = self.calibration_covariance(settings)
        self.constraint_offsets = self.fixture_offsets(
            settings, len(self.config.contact_arc_lengths)
        )
        v = settings.values
        self.friction = float(v.get('fixture_friction', 0.0))
        self.session_scales = bool(v.get('session_scales', False))
        self.scale_drift = float(v.get('session_scale_drift', 0.0))
        self.fused = FusedEstimator(self.config, self.options,
                                    force_prior_sigma=float(v.get('contact_force_sigma', 1.0)))
        self._registered = None           # (tracked shape, registered_shape of it)
        self._contacts = None             # (constraints tuple, its ContactMeasurements)
        self.reset_scales()

    def reset_scales(self) -> None:
        """
        Start the carried session scales again from their configured priors.

        The scales (the stiffness error ε and the field gain γ, Measurements.scale_unknowns)
        are carried from tracked shape to tracked shape: the posterior of the last shape's
        estimate, widened by session_scale_drift per √s, is the next shape's prior; every field
        between two shapes uses the prior its shape started with (the shape's information
        counted once).
        """
        u = self.uncertainty
        self.scales = {'stiffness': (0.0, u['stiffness_sigma']), 'gain': (0.0, u['field_sigma'])}
        self._scales_shape = None         # the tracked shape the current priors are for
        self._scales_prior = dict(self.scales)
        self._scales_time = None          # its time (s): header stamp, else receipt

    def _scale_priors(self, tracked, at) -> dict:
        """
        Return the priors of this field's estimate: those its tracked shape started with.

        `at`: the shape's time (s), its header stamp where it has one (what a replay of the
        recording sees again), else its receipt time.
        """
        if tracked is None or tracked is self._scales_shape:
            return self._scales_prior
        dt = 0.0 if self._scales_time is None or at is None else max(
            0.0, at - self._scales_time)
        widen = self.scale_drift ** 2 * dt
        self._scales_prior = {k: (m, math.sqrt(sd * sd + widen)) for k, (m, sd)
                              in self.scales.items()}
        self._scales_shape, self._scales_time = tracked, at
        return self._scales_prior

    def _carry_scales(self, est) -> None:
        """Keep the estimate's posterior scales (the next shape's prior, before widening)."""
        for key, value in (('stiffness', est.stiffness_error), ('gain', est.field_gain_error)):
            if value is not None and all(math.isfinite(x) for x in value):
                self.scales[key] = value

    # the tracked shape's registration priors (m, rad) and the relative load / EI sigmas of the
    # covariance: Measurements fields and node parameters of the same names (0 when not given)
    UNCERTAINTY = ('shape_offset_sigma', 'shape_rotation_sigma', 'field_sigma', 'stiffness_sigma')

    @staticmethod
    def sigmas(settings) -> tuple[float, float]:
        v = settings.values
        sig = float(v.get('constraint_sigma', 0.2e-3)), float(v.get('shape_sigma', 0.1e-3))
        for name, x in zip(('constraint_sigma', 'shape_sigma'), sig):
            if not (math.isfinite(x) and x >= 0) or (name == 'shape_sigma' and x == 0):
                raise ValueError(
                    f'{name} must be finite and '
                    f'{"positive" if name == "shape_sigma" else "≥ 0"} (m), got {x}'
                )
        return sig

    @classmethod
    def uncertainties(cls, settings) -> dict:
        out = {k: float(settings.values.get(k, 0.0)) for k in cls.UNCERTAINTY}
        for k, x in out.items():
            if not (math.isfinite(x) and x >= 0):
                raise ValueError(f'{k} must be finite and ≥ 0, got {x}')
        return out

    @staticmethod
    def offset(settings) -> np.ndarray:
        t = np.asarray(settings.values.get('tracked_shape_offset', (0.0, 0.0, 0.0)), dtype=float)
        if t.shape != (3,) or not np.all(np.isfinite(t)):
            raise ValueError(
                f'tracked_shape_offset must be three finite values (m), got {t.tolist()}'
            )
        return t

    @staticmethod
    def calibration_covariance(settings):
        c = list(settings.values.get('calibration_covariance', []) or [])
        if not c:
            return None
        C = np.asarray(c, dtype=float)
        if C.size != 25 or not np.all(np.isfinite(C)):
            raise ValueError(
                f'calibration_covariance must be 25 finite values (5×5), got {C.size}'
            )
        C = C.reshape(5, 5)
        if (
            not np.allclose(C, C.T, rtol=1e-6, atol=1e-30)
            or np.linalg.eigvalsh(0.5 * (C + C.T)).min() < -1e-9 * np.abs(C).max()
        ):
            raise ValueError('calibration_covariance must be symmetric positive semi-definite')
        return C

    @staticmethod
    def fixture_offsets(settings, n: int):
        d = list(settings.values.get('constraint_offsets', []) or [])
        if not d:
            return None
        D = np.asarray(d, dtype=float)
        if D.size != 3 * n or not np.all(np.isfinite(D)):
            raise ValueError(
                f'constraint_offsets must be 3 finite values per fixture ({3 * n}), got {D.size}'
            )
        return D.reshape(n, 3)

    @classmethod
    def check(cls, settings) -> None:
        cls.sigmas(settings)
        cls.uncertainties(settings)
        cls.offset(settings)
        cls.calibration_covariance(settings)
        cls.fixture_offsets(settings, len(settings.values.get('contact_arc_lengths', [])))

    def waiting_for(self, inputs):
        if (
            self.config.contact_arc_lengths
            and inputs.constraints is None
            and inputs.tracked is None
        ):
            return 'waiting for constraints or tracker/shape'
        return None

    def estimate(self, inputs, field, gradient):
        if inputs.constraints is not None and len(inputs.constraints) == 0:   # no fixture in place
            return self.free_estimator().estimate([], field=field, gradient=gradient)
        meas = self.measurements(field, gradient, inputs.constraints, inputs.tracked)
        if meas.scale_unknowns:
            at = (inputs.tracked_rx if inputs.tracked_stamp_ns is None
                  else inputs.tracked_stamp_ns * 1e-9)
            priors = self._scale_priors(inputs.tracked, at)
            meas.stiffness_prior, meas.gain_prior = priors['stiffness'], priors['gain']
        est = self.fused.estimate(meas)
        if est.converged and inputs.tracked is not None:
            self._carry_scales(est)
        return est

    def registered_shape(self, tracked):
        """
        Return the tracked shape with the calibrated registration (its offset) applied.

        Kept while the same shape array comes again: every field between two shapes fuses the
        same one, and the estimator samples a shape once per array it is given.
        """
        kept = self._registered
        if kept is None or kept[0] is not tracked:
            kept = self._registered = (tracked, tracked + self.shape_offset)
        return kept[1]

    def _contact_measurements(self, constraints) -> list:
        nc = len(self.config.contact_arc_lengths)
        if not constraints:
            return [ContactMeasurement(None, 0.0) for _ in range(nc)]
        contacts = [ContactMeasurement(p, self.constraint_sigma, h) for p, h in constraints]
        offsets = self.constraint_offsets
        if offsets is not None and len(contacts) == len(offsets):
            # where the fixtures are (calibrated)
            for c, d in zip(contacts, self.constraint_offsets):
                c.position = np.asarray(c.position, dtype=float) + d
        return contacts

    def measurements(self, B, G, constraints, tracked) -> Measurements:
        """
        Return the fused problem's inputs (prb_base).

        Fixtures with `constraint_sigma` (positions unknown when no constraints arrived), the
        tracked shape with `shape_sigma` if any.
        """
        kept = self._contacts
        if kept is None or kept[0] is not constraints:      # one list per constraints tuple
            kept = self._contacts = (constraints, self._contact_measurements(constraints))
        contacts = kept[1]
        if tracked is not None:
            tracked = self.registered_shape(tracked)
        return Measurements(
            B,
            G,
            contacts,
            tracked,
            self.shape_sigma if tracked is not None else 0.0,
            shape_point_spacing=self.shape_point_spacing,
            parameter_covariance=self.parameter_covariance,
            scale_unknowns=self.session_scales and self.parameter_covariance is None,
            friction_coefficient=self.friction,
            **self.uncertainty,
        )


class ContactSearchMode(EstimationMode):
    """
    Contacts of unknown location (prb_estimator.core.estimation.contact_finder).

    Each new tracked shape is searched for up to `max_contacts` contacts (beside the known ones
    at `contact_arc_lengths`, forces estimated), tracked over time; every field gives the held
    equilibrium under it. A stale tracked shape gives no estimate (the contacts are not
    held from an old shape).

    A tracked shape is searched with the field and gradient of its own moment: the newest field
    stamped at or before the shape's stamp, from the last FIELD_HISTORY fields (a camera's
    latency puts newer fields between a frame and its tracked shape, and a shape paired with a
    field of another state does not fit). A shape without a stamp, or stamped before every field
    kept (a camera clock behind the coils' by more than the history), is searched with the
    present field; a field stamped before the last kept one (a replay started again) starts the
    history again.
    """

    name = 'contact_search'
    # fields kept to pair a tracked shape with the field of its stamp (2.5 s at 100 Hz)
    FIELD_HISTORY = 256
    uses_tracked_shape = True

    # contact_search.* parameter → the tracker's or the search's setting
    TRACKER = {'contact_search.arc_length_rate': 'arc_length_rate',
               'contact_search.force_rate': 'force_rate',
               'contact_search.load_following': 'load_following',
               'contact_search.gate': 'gate',
               'contact_search.confirm_frames': 'confirm_hits',
               'contact_search.release_frames': 'release_misses'}
    SEARCH = {'contact_search.false_alarm': 'false_alarm',
              'contact_search.segments': 'n_segments',
              'contact_search.force_prior_sigma': 'force_prior_sigma',
              'contact_search.unresolved_force_sigma': 'unresolved_force_sigma',
              'contact_search.min_separation': 'min_separation',
              'contact_search.arc_shift_sigma': 'arc_shift_sigma'}

    def __init__(self, settings):
        super().__init__(settings)
        from prb_estimator.core.estimation.contact_finder import ContactFinder
        v = settings.values
        self.shape_sigma = FusedMode.sigmas(settings)[1]
        u = FusedMode.uncertainties(settings)
        self.offset_sigma, self.rotation_sigma = u['shape_offset_sigma'], u['shape_rotation_sigma']
        self.shape_offset = FusedMode.offset(settings)
        self.shape_point_spacing = float(v.get('shape_point_spacing', 0.0))
        self.finder = ContactFinder(
            dataclasses.replace(self.config, contact_arc_lengths=()), int(v['max_contacts']),
            known=list(self.config.contact_arc_lengths), options=self.options,
            tracker=self.tracker_settings(settings), **self.search_settings(settings))
        self._shape = None              # the tracked shape last searched
        self._registered = None
        # (stamp ns, field, gradient) in prb_base, by stamp
        self._fields: deque = deque(maxlen=self.FIELD_HISTORY)

    @classmethod
    def tracker_settings(cls, settings):
        from prb_estimator.core.estimation.contact_tracking import TrackerSettings
        v = settings.values
        kw = {k: v[name] for name, k in cls.TRACKER.items() if name in v}
        return TrackerSettings(**kw)

    @classmethod
    def search_settings(cls, settings) -> dict:
        v = settings.values
        out = {k: v[name] for name, k in cls.SEARCH.items() if name in v}
        fa = out.get('false_alarm', 1e-4)
        if not 0 < fa < 1:
            raise ValueError(f'contact_search.false_alarm must be in (0, 1), got {fa}')
        return out

    @classmethod
    def check(cls, settings) -> None:
        v = settings.values
        if v.get('mode', 'tracked_shape') != 'tracked_shape':
            raise ValueError("max_contacts > 0 needs mode 'tracked_shape' (the contacts are "
                             f"found in the tracked shape), got mode {v.get('mode')!r}")
        FusedMode.sigmas(settings)
        FusedMode.uncertainties(settings)
        FusedMode.offset(settings)
        cls.tracker_settings(settings)
        cls.search_settings(settings)

    def waiting_for(self, inputs):
        return None if inputs.tracked is not None else 'waiting for tracker/shape'

    registered_shape = FusedMode.registered_shape     # (its offset, kept per shape array)

    def measurements(self, field, gradient, tracked) -> Measurements:
        """
        Return the search's inputs (prb_base): the registered tracked shape, field, gradient.

        The shape with `shape_sigma`, its errors shared over `shape_point_spacing` (the
        tracker's spline) and its registration priors, as the fused mode weighs it.
        """
        return Measurements(field, gradient, tracked_shape=self.registered_shape(tracked),
                            shape_sigma=self.shape_sigma,
                            shape_point_spacing=self.shape_point_spacing,
                            shape_offset_sigma=self.offset_sigma,
                            shape_rotation_sigma=self.rotation_sigma)

    def field_at(self, stamp_ns: int | None, field, gradient):
        """Return the kept (field, gradient) of the moment `stamp_ns` (class docstring)."""
        if stamp_ns is None or not self._fields:
            return field, gradient
        i = bisect.bisect_right([f[0] for f in self._fields], stamp_ns)
        if i == 0:
            return field, gradient
        _, B, G = self._fields[i - 1]
        return B, G

    def _keep_field(self, stamp_ns: int | None, field, gradient) -> None:
        if stamp_ns is None:
            return
        if self._fields and stamp_ns < self._fields[-1][0]:
            self._fields.clear()
        self._fields.append((stamp_ns, field, gradient))

    def estimate(self, inputs, field, gradient):
        self._keep_field(inputs.field_stamp_ns, field, gradient)
        update = None
        if inputs.tracked is not self._shape:
            t = (inputs.tracked_rx if inputs.tracked_stamp_ns is None
                 else inputs.tracked_stamp_ns * 1e-9)
            B, G = self.field_at(inputs.tracked_stamp_ns, field, gradient)
            meas = self.measurements(B, G, inputs.tracked)
            try:
                update = self.finder.update(meas, 0.0 if t is None else t)
            except RuntimeError as exc:         # the search's equilibrium did not solve
                raise ValueError(f'contact search: {exc}') from exc
            self._shape = inputs.tracked
        return self.finder.hold(field, gradient, update)

    def contact_points(self, est):
        points = getattr(est, 'contact_positions', None)
        return np.zeros((0, 3)) if points is None else points.copy()


MODES: dict[str, type[EstimationMode]] = {}


def register_mode(cls: type[EstimationMode]) -> type[EstimationMode]:
    """Make `cls` selectable as mode `cls.name` (usable as a class decorator)."""
    MODES[cls.name] = cls
    return cls


register_mode(ConstraintsMode)
register_mode(TrackedShapeMode)
register_mode(FusedMode)
register_mode(ContactSearchMode)
