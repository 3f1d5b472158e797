"""
The estimator session: the one pure (rclpy-free) object behind estimator_node and `prb bag replay`.

Inputs arrive as numpy values, each with its frame, its header stamp (int ns) and the time it was
received on the caller's clock (s: monotonic in the node, log time in the replay); an estimate,
or a :class:`Rejection` with a reason code and a one-line text, comes out. The session owns

- frame conversion: `world` inputs are turned into `prb_base` with the base pose; the gradient is
  in the frame of the field it is used with (docs/interfaces.md), so it is converted at each field;
- validation and rejection rules: a bad input is rejected with its reason and leaves the state as
  the rules say (a rejected gradient keeps the previous one; rejected constraints clear them);
- plausibility (:mod:`prb_estimator.core.estimation.plausibility`): a finite input beyond what
  the rig can deliver (field, gradient, a tracked shape's extent, order, point count and distance
  from the current estimate, a field's or shape's stamp against the caller's clock `now_ns`) is
  rejected like a bad one, never estimated from;
- bounded work: each estimate runs within `time_budget` (solvers.TimeBudget); one that runs out
  is given up with its reason and the next field is taken;
- staleness: a tracked shape older than `tracked_shape_timeout` (receipt time) is not used;
- the mode, a pluggable :class:`EstimationMode` strategy (:data:`MODES`): `constraints` (fixture
  positions → forces, the paper's Sec. 4.3), `tracked_shape` (forces fitted to a shape) and
  `fused` (both in one weighted least-squares problem);
- reconfiguration: new settings apply between two estimates, keep the gradient, and re-read the
  constraints under the new model (a rejection if they no longer fit).

Adapters only convert messages (msg_adapters) and publish; the same calls in the same order give
the same estimates live and offline.
"""
from __future__ import annotations

import math
import threading
from dataclasses import dataclass, field

import numpy as np

from prb_estimator.core.estimation.estimate import Estimate
from prb_estimator.core.estimation.fixtures import unreachable
from prb_estimator.core.estimation.frames import FrameError
from prb_estimator.core.estimation.modes import MODES, EstimationMode, Inputs
from prb_estimator.core.estimation.rejections import (BAD_INPUT, IMPLAUSIBLE_INPUT, Reason,
                                                      Rejection)
from prb_estimator.core.estimation.settings import SessionSettings
from prb_estimator.core.model.solvers import TimeBudget


@dataclass(frozen=True)
class SessionEstimate:
    """
    A converged estimate (prb_base) of the field stamped `stamp_ns`.

    `contact_points` are the load points where the contact forces act (for the force arrows).
    """

    estimate: Estimate
    stamp_ns: int
    contact_points: np.ndarray
    mode: str


def age(now: float, t: float | None) -> float:
    """Return now − t (≥ 0), or inf for an input never received."""
    return math.inf if t is None else max(0.0, now - t)


@dataclass
class Counters:
    fields: int = 0
    estimates: int = 0
    not_converged: int = 0
    rejected_inputs: int = 0          # every Rejection except NOT_CONVERGED
    by_reason: dict = field(default_factory=dict)
    # input name → messages taken (gradient, constraints, shape)
    accepted: dict = field(default_factory=dict)


class EstimatorSession:
    """
    Latest gradient, constraints and tracked shape; one estimate (or rejection) per field.

    Thread-safe for one field caller and any number of input callers (the callbacks of a
    multi-threaded executor): inputs are swapped under a lock, the solve runs on a snapshot.
    """

    def __init__(self, settings: SessionSettings):
        self._lock = threading.Lock()
        self._pending: SessionSettings | None = None
        self._apply(settings)
        self.gradient = np.zeros((3, 3))
        self._gradient_kept = None        # (gradient, frame, base, gradient in prb_base)
        self.constraints = None           # ((position, held (3, 2)), …) in prb_base, or None
        self.tracked = None               # (n, 3) in prb_base
        self.tracked_stamp_ns = None      # its header stamp
        self._constraints_raw = None      # (P, R, frame) as received, re-read on reconfiguration
        self.received: dict[str, float | None] = dict.fromkeys(
            ('field', 'field_gradient', 'constraints', 'tracker/shape')
        )
        self.counters = Counters()
        # the last rejection until an estimate or good constraints
        self.problem: Rejection | None = None
        # per input: its rejection until a good one of it arrives
        self.standing: dict[str, Rejection] = {}
        self.last: SessionEstimate | None = None
        self._last_rx: float | None = None    # receipt time of the field of `last`

    # -- configuration ----------------------------------------------------------------------------
    def _apply(self, settings: SessionSettings) -> None:
        self.settings = settings
        self.config, self.base = settings.config, settings.base
        self.limits = settings.limits
        self.mode: EstimationMode = MODES[settings.mode](settings)

    def reconfigure(self, settings: SessionSettings) -> None:
        """Take new settings, applied before the next estimate (the warm start restarts)."""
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
                    rej = self._record(
                        Rejection(
                            Reason.CONSTRAINTS_DO_NOT_FIT,
                            f'constraints do not fit the new parameters: {exc}',
                            'constraints',
                            stamp,
                        )
                    )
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

    # -- rejections -------------------------------------------------------------------------------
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
        """
        Reject an input that cannot be used (also one the adapter could not decode).

        For example a zero quaternion. Rejected constraints clear the previous ones (no estimate
        from stale fixtures).
        """
        if name == 'constraints':
            self.constraints = self._constraints_raw = None
        return self._reject(BAD_INPUT[name], name, text, stamp_ns)

    def _reject(self, reason: Reason, name: str, text: str, stamp_ns: int | None) -> Rejection:
        """Reject input `name` for `reason` (it stands until a good one of it arrives)."""
        rej = self._record(Rejection(reason, f'{name} rejected: {text}', name, stamp_ns))
        self.standing[name] = rej
        return rej

    def _implausible(self, name: str, text: str, stamp_ns: int | None) -> Rejection:
        return self._reject(IMPLAUSIBLE_INPUT[name], name, text, stamp_ns)

    def _check_stamp(self, name: str, stamp_ns, now_ns) -> Rejection | None:
        why = self.limits.stamp_problem(stamp_ns, now_ns)
        return None if why is None else self._reject(Reason.STAMP_OUT_OF_WINDOW, name, why,
                                                     stamp_ns)

    def solver_failed(self, text: str, stamp_ns: int | None = None) -> Rejection:
        """Record that the estimate raised what the mode did not expect (the adapter caught it)."""
        return self._record(Rejection(Reason.SOLVER_ERROR, text, 'field', stamp_ns))

    # -- inputs -----------------------------------------------------------------------------------
    def on_gradient(
        self, G, stamp_ns: int | None = None, received: float | None = None
    ) -> Rejection | None:
        """
        Take a gradient: nine values (or 3×3), row-major ∂B_i/∂x_j, T/m.

        It is in the frame of the fields it goes with. One beyond max_gradient is rejected (the
        previous one is kept).
        """
        G = np.asarray(G, dtype=float)
        if G.size != 9 or not np.all(np.isfinite(G)):
            return self.reject_input(
                'field_gradient', 'needs nine finite values (row-major dB_i/dx_j)', stamp_ns
            )
        G = G.reshape(3, 3)
        why = self.limits.gradient_problem(G)
        if why is not None:
            return self._implausible('field_gradient', why, stamp_ns)
        with self._lock:
            self.gradient = G.copy()
            self.received['field_gradient'] = received
            self.counters.accepted['field_gradient'] = (
                self.counters.accepted.get('field_gradient', 0) + 1
            )
            self.standing.pop('field_gradient', None)
        return None

    def _constraints_to_base(self, P, R, frame) -> tuple:
        P = np.asarray(P, dtype=float).reshape(-1, 3)
        R = np.asarray(R, dtype=float).reshape(-1, 3, 3)
        if not (np.all(np.isfinite(P)) and np.all(np.isfinite(R))):
            raise ValueError('constraints contain NaN or infinite values')
        arcs = self.config.contact_arc_lengths
        if len(P) and len(P) != len(arcs):
            raise ValueError(
                f'constraints hold {len(P)} fixture(s) but contact_arc_lengths has {len(arcs)}'
            )
        out = []
        for k, (p, r) in enumerate(zip(P, R)):
            pb, rb = self.base.point_to_base(p, frame), self.base.rotation_to_base(r, frame)
            held = rb[:, 1:3].copy()               # the pose's y and z axes; the tube slides on x
            why = unreachable(pb, held, arcs[k], k) or self.limits.fixture_problem(pb, arcs[k], k)
            if why:
                raise ValueError(why)
            out.append((pb, held))
        return tuple(out)

    def on_constraints(self, positions, rotations, frame: str, stamp_ns: int | None = None,
                       received: float | None = None) -> Rejection | None:
        """
        One pose per fixture, base to tip.

        Position = the held point; the pose's y and z axes are the held directions (x slides).
        Empty: no fixture. Rejected constraints clear them.
        """
        with self._lock:
            try:
                out = self._constraints_to_base(positions, rotations, frame)
            except (ValueError, FrameError) as exc:
                return self.reject_input('constraints', str(exc), stamp_ns)
            self.constraints = out
            self._constraints_raw = (
                np.array(positions, dtype=float),
                np.array(rotations, dtype=float),
                frame,
                stamp_ns,
            )
            self.received['constraints'] = received
            self.counters.accepted['constraints'] = (
                self.counters.accepted.get('constraints', 0) + 1
            )
            if self.problem is not None and self.problem.input == 'constraints':
                self.problem = None
            self.standing.pop('constraints', None)
        return None

    def on_tracked_shape(self, points, frame: str, stamp_ns: int | None = None,
                         received: float | None = None,
                         now_ns: int | None = None) -> Rejection | None:
        """
        Take the measured centreline (base to tip), used by modes that fit a shape.

        Rejected (the previous shape stays until it is stale) when it is not plausible: more than
        max_shape_points points, a stamp outside the window around `now_ns` (the caller's clock,
        on the stamps' time base), beyond the tube's reach, out of order, or far from the current
        estimate (one made within tracked_shape_timeout before `received`).
        """
        name = 'tracker/shape'
        P = np.asarray(points, dtype=float)
        rej = self.check_tracked_shape_size(P.size // 3, stamp_ns)
        if rej is not None:
            return rej
        P = P.reshape(-1, 3)
        if len(P) < 5 or not np.all(np.isfinite(P)):
            return self.reject_input(name, 'needs at least 5 finite points', stamp_ns)
        rej = self._check_stamp(name, stamp_ns, now_ns)
        if rej is not None:
            return rej
        try:
            Pb = self.base.point_to_base(P, frame)
        except FrameError as exc:
            return self.reject_input(name, str(exc), stamp_ns)
        why = self.limits.shape_problem(Pb, self.config.rod.length)
        if why is None:
            ref = self._reference_shape(received)
            if ref is not None:
                why = self.limits.deviation_problem(self.mode.registered_shape(Pb), ref)
        if why is not None:
            return self._implausible(name, why, stamp_ns)
        with self._lock:
            self.tracked, self.tracked_stamp_ns = Pb, stamp_ns
            self.received['tracker/shape'] = received
            self.counters.accepted['tracker/shape'] = (
                self.counters.accepted.get('tracker/shape', 0) + 1
            )
            self.standing.pop('tracker/shape', None)
        return None

    def check_tracked_shape_size(self, n: int, stamp_ns: int | None = None) -> Rejection | None:
        """
        Reject a tracked shape of `n` points beyond max_shape_points (None: within).

        An adapter calls it with the count of a message before converting its points.
        """
        why = self.limits.count_problem(n)
        return None if why is None else self._implausible('tracker/shape', why, stamp_ns)

    def _reference_shape(self, received: float | None) -> np.ndarray | None:
        """
        Return the current estimate's shape to compare a tracked shape with, or None.

        Only an estimate made within tracked_shape_timeout before `received` is current: when
        estimates have stopped (the shape went stale), the next shape is taken without it.
        """
        last = self.last
        if last is None or (received is not None and self._last_rx is not None
                            and received - self._last_rx > self.settings.tracked_shape_timeout):
            return None
        return last.estimate.shape_points

    # -- the estimate -----------------------------------------------------------------------------
    def ready(self) -> tuple[bool, str]:
        why = self.mode.waiting_for(self._snapshot())
        return (why is None), (why or '')

    def _snapshot(self, field_stamp_ns: int | None = None) -> Inputs:
        return Inputs(
            self.gradient, self.constraints, self.tracked, self.received['tracker/shape'],
            self.tracked_stamp_ns, field_stamp_ns
        )

    def on_field(
        self, B, frame: str, stamp_ns: int, received: float | None = None,
        now_ns: int | None = None
    ) -> SessionEstimate | Rejection:
        """
        One estimate for one field (T), or the rejection saying why there is none.

        `now_ns`: the caller's clock on the stamps' time base (the node's clock, a bag's log
        time), for the stamp window; None: the stamp is not checked.
        """
        self._apply_pending()
        self.counters.fields += 1
        self.received['field'] = received
        B = np.asarray(B, dtype=float)
        if B.shape != (3,) or not np.isfinite(B).all():
            return self.reject_input('field', 'field is NaN or infinite', stamp_ns)
        why = self.limits.field_problem(B)
        if why is not None:
            return self._implausible('field', why, stamp_ns)
        rej = self._check_stamp('field', stamp_ns, now_ns)
        if rej is not None:
            return rej
        self.standing.pop('field', None)
        with self._lock:
            inputs, mode, base = self._snapshot(stamp_ns), self.mode, self.base
        try:
            Bb, Gb = base.vector_to_base(B, frame), self._gradient_in_base(
                inputs.gradient, frame, base
            )
        except FrameError as exc:
            return self.reject_input('field', str(exc), stamp_ns)
        if mode.uses_tracked_shape and inputs.tracked is not None and received is not None and \
                age(received, inputs.tracked_rx) > self.settings.tracked_shape_timeout:
            if mode.needs_fresh_shape:
                return self._record(
                    Rejection(
                        Reason.STALE_TRACKED_SHAPE,
                        'tracker/shape is stale: no estimate for this field',
                        'field',
                        stamp_ns,
                    )
                )
            with self._lock:                  # stale: estimate without it until a new one arrives
                if self.tracked is inputs.tracked:
                    self.tracked = None
            inputs.tracked = None
        why = mode.waiting_for(inputs)
        if why is not None:
            causes = '; '.join(r.text for r in list(self.standing.values()) if r.input != 'field')
            return self._record(
                Rejection(
                    Reason.WAITING,
                    f'field not used: {why}' + (f' ({causes})' if causes else ''),
                    'field',
                    stamp_ns,
                )
            )
        try:
            with TimeBudget(self.settings.time_budget) as budget:
                est = mode.estimate(inputs, Bb, Gb)
        except (ValueError, np.linalg.LinAlgError) as exc:
            return self._record(
                Rejection(Reason.SOLVER_ERROR, f'field not used: {exc}', 'field', stamp_ns)
            )
        if not est.converged and budget.expired:
            return self._record(
                Rejection(
                    Reason.SOLVER_BUDGET,
                    f'estimate given up after solver_time_budget {self.settings.time_budget:g} s '
                    f'(residual {est.residual:.2e}): nothing published for this field',
                    'field',
                    stamp_ns,
                    est,
                )
            )
        if not est.converged:
            return self._record(
                Rejection(
                    Reason.NOT_CONVERGED,
                    f'solver did not converge (residual '
                    f'{est.residual:.2e}): nothing published for this field',
                    'field',
                    stamp_ns,
                    est,
                )
            )
        self.counters.estimates += 1
        self.problem = None
        self.last = SessionEstimate(est, stamp_ns, mode.contact_points(est), mode.name)
        self._last_rx = received
        return self.last

    def _gradient_in_base(self, G, frame: str, base):
        """
        Return G in prb_base.

        Kept while the same gradient array comes with the same frame and base (one gradient message
        serves many fields).
        """
        kept = self._gradient_kept
        if kept is not None and kept[0] is G and kept[1] == frame and kept[2] is base:
            return kept[3]
        Gb = base.gradient_to_base(G, frame)
        self._gradient_kept = (G, frame, base, Gb)
        return Gb

    def prepare_next(self) -> None:
        """
        Prepare the next estimate between fields, as far as it needs no input.

        That is the solver's start (EstimationMode.prepare_next). A node calls it once an estimate
        is published.
        """
        self.mode.prepare_next()

    def ages(self, now: float) -> dict:
        """Age (s) of every input on the receipt clock (inf: never received)."""
        keys = ['field', 'field_gradient', 'constraints'] + (
            ['tracker/shape'] if self.mode.uses_tracked_shape else []
        )
        return {k: age(now, self.received[k]) for k in keys}
