"""The estimator session: the one pure (rclpy-free) object behind estimator_node and `prb bag replay`.

Inputs arrive as numpy values, each with its frame, its header stamp (int ns) and the time it was
received on the caller's clock (s: monotonic in the node, log time in the replay); an estimate,
or a :class:`Rejection` with a reason code and a one-line text, comes out. The session owns

- frame conversion: `world` inputs are turned into `prb_base` with the base pose; the gradient is
  in the frame of the field it is used with (interfaces.md), so it is converted at each field;
- validation and rejection rules: a bad input is rejected with its reason and leaves the state as
  the rules say (a rejected gradient keeps the previous one; rejected constraints clear them);
- staleness: a tracked shape older than `tracked_shape_timeout` (receipt time) is not used;
- the mode, a pluggable :class:`EstimationMode` strategy (:data:`MODES`): `constraints` (fixture
  positions → forces, the paper's Sec. 4.3) and `tracked_shape` (forces fitted to a shape);
- reconfiguration: new settings apply between two estimates, keep the gradient, and re-read the
  constraints under the new model (a rejection if they no longer fit).

Adapters only convert messages (msg_adapters) and publish; the same calls in the same order give
the same estimates live and offline.
"""
from __future__ import annotations

import dataclasses
import enum
import math
import threading
from dataclasses import dataclass, field

import numpy as np

from prb_estimator.core.diagnostics import ERROR, WARN
from prb_estimator.core.estimation.frames import BASE_FRAME, WORLD_FRAME, BasePose, FrameError
from prb_estimator.core.estimation.fused import ContactMeasurement, FusedEstimator, Measurements
from prb_estimator.core.estimation.config import ManipulatorConfig, config_from_values
from prb_estimator.core.estimation.estimate import Estimate
from prb_estimator.core.estimation.fixtures import FixtureForceEstimator
from prb_estimator.core.model.solvers import SolverOptions
from prb_estimator.core.estimation.tracked_shape import TrackedShapeForceEstimator

__all__ = ['BASE_FRAME', 'WORLD_FRAME', 'BasePose', 'EstimationMode', 'EstimatorSession', 'MODES', 'Reason',
           'Rejection', 'SessionEstimate', 'SessionSettings', 'register_mode', 'settings_from_values']


# -- outputs ------------------------------------------------------------------------------------------
class Reason(enum.Enum):
    """Why an input produced no estimate: (code, diagnostic level)."""

    BAD_FIELD = ('bad_field', ERROR)                      # NaN/inf, wrong size, unknown frame
    BAD_GRADIENT = ('bad_gradient', WARN)
    BAD_CONSTRAINTS = ('bad_constraints', ERROR)          # also: unreachable fixture, wrong count
    BAD_TRACKED_SHAPE = ('bad_tracked_shape', WARN)
    CONSTRAINTS_DO_NOT_FIT = ('constraints_do_not_fit_model', ERROR)   # after a reconfiguration
    WAITING = ('waiting_for_input', WARN)                 # the mode lacks an input it needs
    STALE_TRACKED_SHAPE = ('stale_tracked_shape', WARN)
    NOT_CONVERGED = ('not_converged', ERROR)
    SOLVER_ERROR = ('solver_error', ERROR)

    @property
    def code(self) -> str:
        return self.value[0]

    @property
    def level(self) -> int:
        return self.value[1]


_BAD_INPUT = {'field': Reason.BAD_FIELD, 'field_gradient': Reason.BAD_GRADIENT,
              'constraints': Reason.BAD_CONSTRAINTS, 'tracker/shape': Reason.BAD_TRACKED_SHAPE}


@dataclass(frozen=True)
class Rejection:
    """An input that produced no estimate (or was not taken): reason code, one-line text, which
    input, its stamp (ns), and the failed estimate if the solver ran (residual, iterations)."""

    reason: Reason
    text: str
    input: str
    stamp_ns: int | None = None
    estimate: Estimate | None = None

    @property
    def code(self) -> str:
        return self.reason.code

    @property
    def level(self) -> int:
        return self.reason.level

    def __str__(self) -> str:
        return self.text


@dataclass(frozen=True)
class SessionEstimate:
    """A converged estimate (prb_base) of the field stamped `stamp_ns`; `contact_points` are the
    load points where the contact forces act (for the force arrows)."""

    estimate: Estimate
    stamp_ns: int
    contact_points: np.ndarray
    mode: str


# -- settings -----------------------------------------------------------------------------------------
@dataclass(frozen=True)
class SessionSettings:
    """Everything the session needs from the node's parameters."""

    config: ManipulatorConfig
    base: BasePose = field(default_factory=BasePose)
    options: SolverOptions | None = None
    mode: str = 'constraints'
    tracked_shape_timeout: float = 0.5       # s (receipt time)
    values: dict = field(default_factory=dict, compare=False)   # the parameter values they came from

    def __post_init__(self):
        if self.mode not in MODES:
            raise ValueError(f'mode must be one of {tuple(MODES)}, got {self.mode!r}')
        MODES[self.mode].check(self)


def settings_from_values(values: dict) -> SessionSettings:
    """SessionSettings from estimator_node parameter values; ValueError with the reason if they
    make no valid model."""
    base = BasePose.from_pose7(values['base_pose'])
    opts = SolverOptions(tol=float(values['solver_tolerance']), max_iter=int(values['solver_max_iterations']))
    return SessionSettings(config_from_values(values, base), base, opts, str(values['mode']),
                           float(values.get('tracked_shape_timeout', 0.5)), dict(values))


# -- modes --------------------------------------------------------------------------------------------
@dataclass
class Inputs:
    """One snapshot of the inputs an estimate uses, in prb_base (gradient still in its sender's
    frame: it is converted with the field's)."""

    gradient: np.ndarray
    constraints: tuple | None         # ((position (3,), held (3, 2)), …) or None before any
    tracked: np.ndarray | None        # (n, 3) measured centreline
    tracked_rx: float | None          # receipt time of the tracked shape, s


class EstimationMode:
    """Strategy of one `mode`: which inputs it needs and how it turns them into an estimate.
    Register a new one with :func:`register_mode`; the session does the rest (frames, staleness,
    rejection, reconfiguration). A mode reads its own parameters from `settings.values`; a bad
    value raises ValueError (the node refuses it)."""

    name = ''
    uses_tracked_shape = False     # the session then keeps tracker/shape and its age
    needs_fresh_shape = True       # a stale shape: True → no estimate (rejection), False → estimate without it

    def __init__(self, settings: 'SessionSettings'):
        self.settings, self.config, self.options = settings, settings.config, settings.options

    @classmethod
    def check(cls, settings: 'SessionSettings') -> None:
        """Refuse (ValueError) parameter values this mode cannot run with; called when the
        settings are made, so the node refuses them before they reach the session."""

    def waiting_for(self, inputs: Inputs) -> str | None:
        """Text of what is still missing, or None when an estimate can be made."""
        return None

    def estimate(self, inputs: Inputs, field: np.ndarray, gradient: np.ndarray) -> Estimate:
        raise NotImplementedError

    def prepare_next(self) -> None:
        """Work of the next estimate that needs no new input, done now (after an estimate has been
        published); the next estimate does it itself when this was not called."""

    def contact_points(self, est: Estimate) -> np.ndarray:
        """Where the contact forces act (the load points of the fixtures)."""
        n = len(est.contact_forces)           # contact k acts at the end of segment k (Fig. 2a)
        return est.joint_positions[self.config.params.n_links:(n + 1) * self.config.params.n_links:
                                   self.config.params.n_links].copy()


class ConstraintsMode(EstimationMode):
    """Fixture positions are exact (the paper): forces are the fixtures' reactions. An empty
    constraints array means no fixture in place: one segment of the whole length."""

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
        """The manipulator without fixtures (an empty constraints array)."""
        if not self.config.contact_arc_lengths:
            return self.estimator
        if self._free is None:
            self._free = FixtureForceEstimator(dataclasses.replace(self.config, contact_arc_lengths=()), self.options)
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
    """One weighted least-squares (MAP) problem (prb_estimator.core.estimation.fused): fixtures with
    `constraint_sigma` (positions estimated when no constraints arrived), the tracked shape with
    `shape_sigma` when a fresh one is there, field and gradient; force covariances out."""

    name = 'fused'
    uses_tracked_shape = True
    needs_fresh_shape = False

    def __init__(self, settings):
        super().__init__(settings)
        self.constraint_sigma, self.shape_sigma = self.sigmas(settings)
        self.uncertainty = self.uncertainties(settings)
        self.shape_offset = self.offset(settings)
        self.parameter_covariance = self.calibration_covariance(settings)
        self.constraint_offsets = self.fixture_offsets(settings, len(self.config.contact_arc_lengths))
        self.fused = FusedEstimator(self.config, self.options)

    # the tracked shape's registration priors (m, rad) and the relative load / EI sigmas of the
    # covariance: Measurements fields and node parameters of the same names (0 when not given)
    UNCERTAINTY = ('shape_offset_sigma', 'shape_rotation_sigma', 'field_sigma', 'stiffness_sigma')

    @staticmethod
    def sigmas(settings) -> tuple[float, float]:
        v = settings.values
        sig = float(v.get('constraint_sigma', 0.2e-3)), float(v.get('shape_sigma', 0.1e-3))
        for name, x in zip(('constraint_sigma', 'shape_sigma'), sig):
            if not (math.isfinite(x) and x >= 0) or (name == 'shape_sigma' and x == 0):
                raise ValueError(f'{name} must be finite and {"positive" if name == "shape_sigma" else "≥ 0"} (m), '
                                 f'got {x}')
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
            raise ValueError(f'tracked_shape_offset must be three finite values (m), got {t.tolist()}')
        return t

    @staticmethod
    def calibration_covariance(settings):
        c = list(settings.values.get('calibration_covariance', []) or [])
        if not c:
            return None
        C = np.asarray(c, dtype=float)
        if C.size != 25 or not np.all(np.isfinite(C)):
            raise ValueError(f'calibration_covariance must be 25 finite values (5×5), got {C.size}')
        C = C.reshape(5, 5)
        if not np.allclose(C, C.T, rtol=1e-6, atol=1e-30) or np.linalg.eigvalsh(0.5 * (C + C.T)).min() < \
                -1e-9 * np.abs(C).max():
            raise ValueError('calibration_covariance must be symmetric positive semi-definite')
        return C

    @staticmethod
    def fixture_offsets(settings, n: int):
        d = list(settings.values.get('constraint_offsets', []) or [])
        if not d:
            return None
        D = np.asarray(d, dtype=float)
        if D.size != 3 * n or not np.all(np.isfinite(D)):
            raise ValueError(f'constraint_offsets must be 3 finite values per fixture ({3 * n}), got {D.size}')
        return D.reshape(n, 3)

    @classmethod
    def check(cls, settings) -> None:
        cls.sigmas(settings)
        cls.uncertainties(settings)
        cls.offset(settings)
        cls.calibration_covariance(settings)
        cls.fixture_offsets(settings, len(settings.values.get('contact_arc_lengths', [])))

    def waiting_for(self, inputs):
        if self.config.contact_arc_lengths and inputs.constraints is None and inputs.tracked is None:
            return 'waiting for constraints or tracker/shape'
        return None

    def estimate(self, inputs, field, gradient):
        if inputs.constraints is not None and len(inputs.constraints) == 0:   # no fixture in place
            return self.free_estimator().estimate([], field=field, gradient=gradient)
        return self.fused.estimate(self.measurements(field, gradient, inputs.constraints, inputs.tracked))

    def measurements(self, B, G, constraints, tracked) -> Measurements:
        """The fused problem's inputs (prb_base): fixtures with `constraint_sigma` (positions
        unknown when no constraints arrived), the tracked shape with `shape_sigma` if any."""
        nc = len(self.config.contact_arc_lengths)
        if constraints:
            contacts = [ContactMeasurement(p, self.constraint_sigma, h) for p, h in constraints]
            if self.constraint_offsets is not None and len(contacts) == len(self.constraint_offsets):
                for c, d in zip(contacts, self.constraint_offsets):     # where the fixtures are (calibrated)
                    c.position = np.asarray(c.position, dtype=float) + d
        else:
            contacts = [ContactMeasurement(None, 0.0) for _ in range(nc)]
        if tracked is not None:
            tracked = tracked + self.shape_offset          # the calibrated registration
        return Measurements(B, G, contacts, tracked, self.shape_sigma if tracked is not None else 0.0,
                            parameter_covariance=self.parameter_covariance, **self.uncertainty)


MODES: dict[str, type[EstimationMode]] = {}


def register_mode(cls: type[EstimationMode]) -> type[EstimationMode]:
    """Make `cls` selectable as mode `cls.name` (usable as a class decorator)."""
    MODES[cls.name] = cls
    return cls


register_mode(ConstraintsMode)
register_mode(TrackedShapeMode)
register_mode(FusedMode)


# -- the session --------------------------------------------------------------------------------------
def age(now: float, t: float | None) -> float:
    """now − t (≥ 0), or inf for an input never received."""
    return math.inf if t is None else max(0.0, now - t)


@dataclass
class Counters:
    fields: int = 0
    estimates: int = 0
    not_converged: int = 0
    rejected_inputs: int = 0          # every Rejection except NOT_CONVERGED
    by_reason: dict = field(default_factory=dict)
    accepted: dict = field(default_factory=dict)   # input name → messages taken (gradient, constraints, shape)


class EstimatorSession:
    """Latest gradient, constraints and tracked shape; one estimate (or rejection) per field.

    Thread-safe for one field caller and any number of input callers (the callbacks of a
    multi-threaded executor): inputs are swapped under a lock, the solve runs on a snapshot."""

    def __init__(self, settings: SessionSettings):
        self._lock = threading.Lock()
        self._pending: SessionSettings | None = None
        self._apply(settings)
        self.gradient = np.zeros((3, 3))
        self._gradient_kept = None        # (gradient, frame, base, gradient in prb_base)
        self.constraints = None           # ((position, held (3, 2)), …) in prb_base, or None
        self.tracked = None               # (n, 3) in prb_base
        self._constraints_raw = None      # (P, R, frame) as received, re-read on reconfiguration
        self.received: dict[str, float | None] = dict.fromkeys(('field', 'field_gradient', 'constraints',
                                                                'tracker/shape'))
        self.counters = Counters()
        self.problem: Rejection | None = None     # the last rejection until an estimate or good constraints
        self.standing: dict[str, Rejection] = {}  # per input: its rejection until a good one of it arrives
        self.last: SessionEstimate | None = None

    # -- configuration --------------------------------------------------------------------------------
    def _apply(self, settings: SessionSettings) -> None:
        self.settings = settings
        self.config, self.base = settings.config, settings.base
        self.mode: EstimationMode = MODES[settings.mode](settings)

    def reconfigure(self, settings: SessionSettings) -> None:
        """New settings, applied before the next estimate (the warm start restarts)."""
        with self._lock:
            self._pending = settings

    def _apply_pending(self) -> list[Rejection]:
        out = []
        with self._lock:
            new, self._pending = self._pending, None
            if new is None:
                return out
            self._apply(new)
            if self._constraints_raw is not None:        # re-read them under the new model
                P, R, frame, stamp = self._constraints_raw
                try:
                    self.constraints = self._constraints_to_base(P, R, frame)
                except (ValueError, FrameError) as exc:
                    self.constraints = None
                    rej = self._record(Rejection(Reason.CONSTRAINTS_DO_NOT_FIT,
                                                 f'constraints do not fit the new parameters: {exc}',
                                                 'constraints', stamp))
                    self.standing['constraints'] = rej
                    out.append(rej)
        return out

    def reset_inputs(self) -> None:
        """Forget every input (as after a restart; the replay uses it for out-of-order fields)."""
        with self._lock:
            self.gradient = np.zeros((3, 3))
            self.constraints = self.tracked = self._constraints_raw = None
            self.standing.clear()
            for k in self.received:
                self.received[k] = None

    # -- rejections -----------------------------------------------------------------------------------
    def _record(self, rej: Rejection) -> Rejection:
        c = self.counters
        if rej.reason is Reason.NOT_CONVERGED:
            c.not_converged += 1
        else:
            c.rejected_inputs += 1
        c.by_reason[rej.code] = c.by_reason.get(rej.code, 0) + 1
        self.problem = rej
        return rej

    def reject_input(self, name: str, text: str, stamp_ns: int | None = None) -> Rejection:
        """An input that cannot be used (also one the adapter could not decode, e.g. a zero
        quaternion). Rejected constraints clear the previous ones (no estimate from stale fixtures)."""
        if name == 'constraints':
            self.constraints = self._constraints_raw = None
        rej = self._record(Rejection(_BAD_INPUT[name], f'{name} rejected: {text}', name, stamp_ns))
        self.standing[name] = rej
        return rej

    def solver_failed(self, text: str, stamp_ns: int | None = None) -> Rejection:
        """The estimate raised something the mode did not expect (the adapter caught it)."""
        return self._record(Rejection(Reason.SOLVER_ERROR, text, 'field', stamp_ns))

    # -- inputs ---------------------------------------------------------------------------------------
    def on_gradient(self, G, stamp_ns: int | None = None, received: float | None = None) -> Rejection | None:
        """Nine values (or 3×3), row-major ∂B_i/∂x_j, T/m, in the frame of the fields it goes with."""
        G = np.asarray(G, dtype=float)
        if G.size != 9 or not np.all(np.isfinite(G)):
            return self.reject_input('field_gradient', 'needs nine finite values (row-major dB_i/dx_j)', stamp_ns)
        with self._lock:
            self.gradient = G.reshape(3, 3).copy()
            self.received['field_gradient'] = received
            self.counters.accepted['field_gradient'] = self.counters.accepted.get('field_gradient', 0) + 1
            self.standing.pop('field_gradient', None)
        return None

    def _constraints_to_base(self, P, R, frame) -> tuple:
        P = np.asarray(P, dtype=float).reshape(-1, 3)
        R = np.asarray(R, dtype=float).reshape(-1, 3, 3)
        if not (np.all(np.isfinite(P)) and np.all(np.isfinite(R))):
            raise ValueError('constraints contain NaN or infinite values')
        arcs = self.config.contact_arc_lengths
        if len(P) and len(P) != len(arcs):
            raise ValueError(f'constraints hold {len(P)} fixture(s) but contact_arc_lengths has {len(arcs)}')
        out = []
        for k, (p, r) in enumerate(zip(P, R)):
            pb, rb = self.base.point_to_base(p, frame), self.base.rotation_to_base(r, frame)
            if np.linalg.norm(pb) > arcs[k]:
                raise ValueError(f'fixture {k + 1} at {np.round(pb, 5).tolist()} m is farther from the base than '
                                 f'its arc length {arcs[k]} m: unreachable')
            out.append((pb, rb[:, 1:3].copy()))
        return tuple(out)

    def on_constraints(self, positions, rotations, frame: str, stamp_ns: int | None = None,
                       received: float | None = None) -> Rejection | None:
        """One pose per fixture, base to tip: position = the held point; the pose's y and z axes
        are the held directions (x slides). Empty: no fixture. Rejected constraints clear them."""
        with self._lock:
            try:
                out = self._constraints_to_base(positions, rotations, frame)
            except (ValueError, FrameError) as exc:
                return self.reject_input('constraints', str(exc), stamp_ns)
            self.constraints = out
            self._constraints_raw = (np.array(positions, dtype=float), np.array(rotations, dtype=float), frame,
                                     stamp_ns)
            self.received['constraints'] = received
            self.counters.accepted['constraints'] = self.counters.accepted.get('constraints', 0) + 1
            if self.problem is not None and self.problem.input == 'constraints':
                self.problem = None
            self.standing.pop('constraints', None)
        return None

    def on_tracked_shape(self, points, frame: str, stamp_ns: int | None = None,
                         received: float | None = None) -> Rejection | None:
        """The measured centreline (base to tip), used by modes that fit a shape."""
        P = np.asarray(points, dtype=float).reshape(-1, 3)
        if len(P) < 5 or not np.all(np.isfinite(P)):
            return self.reject_input('tracker/shape', 'needs at least 5 finite points', stamp_ns)
        try:
            Pb = self.base.point_to_base(P, frame)
        except FrameError as exc:
            return self.reject_input('tracker/shape', str(exc), stamp_ns)
        with self._lock:
            self.tracked = Pb
            self.received['tracker/shape'] = received
            self.counters.accepted['tracker/shape'] = self.counters.accepted.get('tracker/shape', 0) + 1
            self.standing.pop('tracker/shape', None)
        return None

    # -- the estimate ---------------------------------------------------------------------------------
    def ready(self) -> tuple[bool, str]:
        why = self.mode.waiting_for(self._snapshot())
        return (why is None), (why or '')

    def _snapshot(self) -> Inputs:
        return Inputs(self.gradient, self.constraints, self.tracked, self.received['tracker/shape'])

    def on_field(self, B, frame: str, stamp_ns: int, received: float | None = None) -> SessionEstimate | Rejection:
        """One estimate for one field (T), or the rejection saying why there is none."""
        self._apply_pending()
        self.counters.fields += 1
        self.received['field'] = received
        B = np.asarray(B, dtype=float)
        if B.shape != (3,) or not np.isfinite(B).all():
            return self.reject_input('field', 'field is NaN or infinite', stamp_ns)
        self.standing.pop('field', None)
        with self._lock:
            inputs, mode, base = self._snapshot(), self.mode, self.base
        try:
            Bb, Gb = base.vector_to_base(B, frame), self._gradient_in_base(inputs.gradient, frame, base)
        except FrameError as exc:
            return self.reject_input('field', str(exc), stamp_ns)
        if mode.uses_tracked_shape and inputs.tracked is not None and received is not None and \
                age(received, inputs.tracked_rx) > self.settings.tracked_shape_timeout:
            if mode.needs_fresh_shape:
                return self._record(Rejection(Reason.STALE_TRACKED_SHAPE,
                                              'tracker/shape is stale: no estimate for this field', 'field', stamp_ns))
            with self._lock:                  # stale: estimate without it until a new one arrives
                if self.tracked is inputs.tracked:
                    self.tracked = None
            inputs.tracked = None
        why = mode.waiting_for(inputs)
        if why is not None:
            causes = '; '.join(r.text for r in list(self.standing.values()) if r.input != 'field')
            return self._record(Rejection(Reason.WAITING, f'field not used: {why}' + (f' ({causes})' if causes else ''),
                                          'field', stamp_ns))
        try:
            est = mode.estimate(inputs, Bb, Gb)
        except (ValueError, np.linalg.LinAlgError) as exc:
            return self._record(Rejection(Reason.SOLVER_ERROR, f'field not used: {exc}', 'field', stamp_ns))
        if not est.converged:
            return self._record(Rejection(Reason.NOT_CONVERGED, f'solver did not converge (residual '
                                          f'{est.residual:.2e}): nothing published for this field', 'field',
                                          stamp_ns, est))
        self.counters.estimates += 1
        self.problem = None
        self.last = SessionEstimate(est, stamp_ns, mode.contact_points(est), mode.name)
        return self.last

    def _gradient_in_base(self, G, frame: str, base):
        """G in prb_base, kept while the same gradient array comes with the same frame and base
        (one gradient message serves many fields)."""
        kept = self._gradient_kept
        if kept is not None and kept[0] is G and kept[1] == frame and kept[2] is base:
            return kept[3]
        Gb = base.gradient_to_base(G, frame)
        self._gradient_kept = (G, frame, base, Gb)
        return Gb

    def prepare_next(self) -> None:
        """Between fields: the next estimate's preparation that needs no input (the solver's start;
        EstimationMode.prepare_next). A node calls it once an estimate is published."""
        self.mode.prepare_next()

    def ages(self, now: float) -> dict:
        """Age (s) of every input on the receipt clock (inf: never received)."""
        keys = ['field', 'field_gradient', 'constraints'] + (['tracker/shape'] if self.mode.uses_tracked_shape else [])
        return {k: age(now, self.received[k]) for k in keys}
