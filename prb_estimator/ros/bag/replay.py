"""
Run the estimator offline over a recorded bag, through the same object as estimator_node.

Faster than real time: an :class:`EstimatorSession` fed message by message through
msg_adapters.estimate.FEED, its estimates turned into serialized messages by `EstimateMessages`
(markers throttled to `marker_rate` by stamp, as live); a new bag gets the estimates beside the
inputs.

Parameters: unless the caller gives values, those estimator_node recorded on its
``<ns>/estimator_node/parameters`` snapshots (prb_estimator.ros.parameters), each from its time
on, with any overrides on top; without a snapshot in the bag, config/estimator.yaml of the
package (the summary says so).

Order:

- 'record' (what 'auto', `prb bag replay`'s default, picks when the bag has it): the live
  estimator's `prb/estimate_inputs` record (msg_adapters.estimate_inputs). The node estimates only
  the newest field and warm-starts each solve from the previous solution, so the replay estimates
  exactly the fields the node solved, in its order, each with the gradient it used, the constraints
  and tracked shape of the stamps it used (looked up in the bag) and the parameters in effect,
  rebuilding the model where the node did. The checks that depend on the node's clock, its history
  or the machine's speed (stamp window, distance of a tracked shape from the last estimate, solver
  time budget) are not applied again: the record says what the node took. With the node's own
  parameters the estimates are the node's, bit for bit.
- 'stamp' ('auto' without a record) or 'log': every field in header-stamp or log order; before
  each one, the gradient, constraints, tracked shape and parameter snapshots received by that
  field's log time are in effect (the session's rules: a rejected gradient keeps the previous
  one, rejected constraints clear them; receipt time and the stamp window's clock = log time).
  Unlike the node, this never coalesces: every field is estimated.

In the output bag the estimator's own topics of the input (a bag recorded from a live graph)
are kept under ``<ns>/<live_prefix>/prb/...`` (or dropped with live_prefix=None), and the
replayed estimates take their names. Log time of an estimate = that of the node's record of its
field (record order), else the field's log time plus the measured solve time.

The compiled kernels (prb_estimator.core.compiled) are warmed before anything is timed, as the
node warms them before its first estimate: no figure of the summary includes their compilation.
"""
from __future__ import annotations

import bisect
import heapq
import re
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import yaml
from rclpy.serialization import deserialize_message

from msg_adapters import estimate_inputs as record
from msg_adapters.estimate import FEED, EstimateMessages
from msg_adapters.serialized import header_stamp_from_cdr
from prb_estimator.core import compiled
from prb_estimator.core.bagfile.errors import BagError
from prb_estimator.ros.bag.reader import BagReader, header_stamp_ns, msg_class
from prb_estimator.core.bagfile.topics import (ESTIMATE_INPUTS, FLOAT64_ARRAY, FOUND_TOPICS,
                                               INPUT_TOPICS, MARKER_ARRAY, PATH, POSE_STAMPED,
                                               STRING, WRENCH_STAMPED, detect_namespace, match,
                                               parameters_topic, resolve)
from prb_estimator.ros.bag.record import package_provenance
from prb_estimator.ros.bag.writer import BagWriter, default_qos, typestore
from prb_estimator.ros.parameters import load_snapshot, snapshot_digest
from prb_estimator.core.parameters import ParameterError, config_path, load, parse_overrides
from prb_estimator.core.parameters.files import IGNORED
from prb_estimator.core.parameters.estimator_node import NOT_MODEL, SCHEMA
from prb_estimator.core.estimation.plausibility import PlausibilityLimits
from prb_estimator.core.estimation.rejections import Rejection
from prb_estimator.core.estimation.session import EstimatorSession
from prb_estimator.core.estimation.settings import SessionSettings, settings_from_values
from prb_estimator.core.model import shape as shape_module

ESTIMATE_TYPES = {'prb/tip_wrench': WRENCH_STAMPED, 'prb/tip_pose': POSE_STAMPED,
                  'prb/shape': PATH, 'prb/markers': MARKER_ARRAY}
ESTIMATOR = 'estimator_node'
ORDERS = ('auto', 'record', 'stamp', 'log')
# the values whose change makes estimator_node rebuild its model (its on_set_parameters): the
# model's, and those of the settings it compares (tracked-shape timeout, limits, time budget)
REBUILDS = (set(SCHEMA.names) - NOT_MODEL) | {'tracked_shape_timeout', 'solver_time_budget',
                                              'shape_sigma', 'shape_offset_sigma',
                                              *PlausibilityLimits.NAMES}
# what a replay that follows the node's record does not check again (it depends on the node's
# clock, its history and the machine's speed): the record says what the node took
RECORD_UNCHECKED = {'max_stamp_age': 0.0, 'max_stamp_lead': 0.0, 'max_shape_deviation': 0.0,
                    'solver_time_budget': 0.0}


def default_config() -> Path | None:
    """config/estimator.yaml of the source tree, else of the installed share/prb_estimator."""
    p = config_path('estimator.yaml')
    return p if p.exists() else None


def load_values(params_file='default', overrides=None, namespace: str = '/') -> dict:
    """
    Return estimator_node parameter values by the one loader (prb_estimator.core.parameters).

    The schema's defaults, then `params_file` ('default': config/estimator.yaml if found; None:
    none) as the node in `namespace` reads it, then `overrides` ({name: value} or ['name:=value',
    ...], values in YAML). Unknown names, wrong types, out-of-range values and inconsistent PRB
    settings raise ParameterError, as the node refuses them.
    """
    if isinstance(params_file, str) and params_file == 'default':
        params_file = default_config()
    return load(SCHEMA, [params_file] if params_file else [], overrides,
                namespace=namespace).values


def settings_of(values: dict) -> SessionSettings:
    """Return the session settings of estimator_node values; ParameterError for no valid model."""
    try:
        return settings_from_values(values)
    except ValueError as exc:
        raise ParameterError(str(exc)) from exc


def as_in_a_fresh_process() -> None:
    """
    Forget the spline operators the shape module keeps across calls, as a fresh process has none.

    prb_estimator.core.model.shape keeps resampling operators for the knots it saw and uses them
    for knots within 1e-12 of those (`_KEPT`, `_KEPT_CHAIN`): a tracked shape's resampling and a
    fused estimate's shape can differ in their last bits with what the process computed before.
    estimator_node starts with none kept; so does each replay, which then computes what the node
    computed.
    """
    shape_module._KEPT.clear()
    shape_module._KEPT_CHAIN.clear()


def session_from_values(values: dict) -> EstimatorSession:
    """
    Return the session estimator_node would run with these parameter values.

    ParameterError if they make no valid model.
    """
    return EstimatorSession(settings_of(values))


# -- parameters ----------------------------------------------------------------------------------
def check_overrides(overrides) -> dict:
    """
    Check each override's name and value by the schema; return {name: value}.

    ParameterError for an unknown name or a value of the wrong type or range. The cross-parameter
    checks need the values the overrides go onto (a recorded snapshot, a file): they run there.
    """
    out = {}
    for name, value in parse_overrides(overrides).items():
        if name in IGNORED or name.startswith('qos_overrides.'):
            continue
        if name not in SCHEMA:
            raise ParameterError(f'unknown {SCHEMA.node} parameter {name!r} (override); known: '
                                 f'{", ".join(SCHEMA.names)}')
        out[name] = SCHEMA[name].check(value)
    return out


def describe_overrides(overrides) -> str:
    """Return overrides (['name:=value', ...] or {name: value}) as one line ('' for none)."""
    if not overrides:
        return ''
    if isinstance(overrides, dict):
        return ', '.join(f'{k}:={v}' for k, v in overrides.items())
    return ', '.join(str(o) for o in overrides)


@dataclass
class ReplayParameters:
    """
    The estimator parameters of a replay, and where they came from (`label`).

    `snapshots`: {CRC-32 of a snapshot's text: its values, the overrides on top} of the recorded
    snapshots; `timeline`: [(log_ns, CRC-32)] of the snapshot messages in log order; both empty
    when the values come from a file or the caller. `initial`: the values to start with.
    """

    label: str
    initial: dict
    snapshots: dict = field(default_factory=dict)
    timeline: list = field(default_factory=list)

    @property
    def recorded(self) -> bool:
        return bool(self.snapshots)


def recorded_parameters(reader: BagReader, ns: str, overrides=None) -> ReplayParameters | None:
    """
    Return the parameters estimator_node of namespace `ns` recorded in the bag, or None.

    Each distinct snapshot is read by the one loader (prb_estimator.ros.parameters.load_snapshot)
    with `overrides` on top; one it refuses (say, a parameter this version does not have) is a
    ParameterError naming the topic.
    """
    topic = parameters_topic(ESTIMATOR, ns)
    if reader.type_of(topic) != STRING:
        return None
    snapshots, timeline = {}, []
    for _, msg, log_ns in reader.messages([topic]):
        digest = snapshot_digest(msg.data)
        if digest not in snapshots:
            try:
                snapshots[digest] = load_snapshot(SCHEMA, msg.data, overrides).values
            except ParameterError as exc:
                raise ParameterError(f'the parameters recorded on {topic} cannot be used: {exc} '
                                     '(give --params FILE)') from None
        timeline.append((log_ns, digest))
    if not timeline:
        return None
    over = describe_overrides(overrides)
    label = (f'recorded by {topic.rpartition("/")[0]} (the {len(timeline)} snapshot(s) on '
             f'{topic}, {len(snapshots)} distinct, each from its time on)'
             + (f' + overrides {over}' if over else ''))
    return ReplayParameters(label, snapshots[timeline[0][1]], snapshots, timeline)


def _parameters(reader, ns: str, values, overrides, label, stats) -> ReplayParameters:
    """Choose the parameters: the values given, else the bag's snapshots, else the config."""
    if values is not None:
        params = ReplayParameters(label or 'the values given', values)
    else:
        params = recorded_parameters(reader, ns, overrides)
        if params is None:
            cfg = default_config()
            over = describe_overrides(overrides)
            topic = parameters_topic(ESTIMATOR, ns)
            params = ReplayParameters(
                f'{cfg or "the declared defaults"} (the bag holds no {topic})'
                + (f' + overrides {over}' if over else ''),
                load_values('default', overrides, namespace=ns or '/'))
            stats.problems.append(f'no parameter snapshot {topic} in the bag: replayed with '
                                  f'{cfg or "the declared defaults"}, not necessarily what the '
                                  'live node ran with')
    stats.parameters = params.label
    return params


def _rebuilds(old: dict, new: dict) -> bool:
    """Tell whether estimator_node rebuilds its model going from `old` to `new` values."""
    return any(old.get(k) != new.get(k) for k in REBUILDS)


def _unchecked(values: dict) -> dict:
    return {**values, **RECORD_UNCHECKED}


# -- replay ---------------------------------------------------------------------------------------
@dataclass
class ReplayStats:
    in_bag: str
    out_bag: str
    namespace: str
    order: str
    fields: int = 0
    estimates: int = 0
    not_converged: int = 0
    rejected: int = 0
    # wall time of the estimation (decode inputs, solve, build messages)
    estimation_s: float = 0.0
    solve_s: float = 0.0          # of which in the solver
    total_s: float = 0.0          # wall time including reading and writing the bags
    bag_span_s: float = 0.0       # log-time span of the fields in the input
    problems: list = field(default_factory=list)
    # s per field: solve + messages + serialization
    frame_times: list = field(default_factory=list)
    parameters: str = ''          # which parameters: the recorded snapshots, a file; overrides
    inputs: str = ''              # which fields, in which order, with which inputs
    parameter_changes: int = 0    # parameter values taken during the replay (snapshots)
    live_skipped: int = 0         # record order: fields the node took but did not solve
    # record order: fields whose outcome (published / not converged) is not the node's
    diverged: int = 0
    recorded_by: str = ''         # the bag's prb_estimator version and commit (custom_data)

    @property
    def frames_per_s(self) -> float:
        return self.fields / self.estimation_s if self.estimation_s > 0 else float('nan')

    @property
    def realtime_factor(self) -> float:
        return self.bag_span_s / self.estimation_s if self.estimation_s > 0 else float('nan')

    def summary(self) -> str:
        lines = [f'replayed {self.in_bag} → {self.out_bag} (namespace {self.namespace or "/"}, '
                 f'{self.order} order)']
        if self.recorded_by:
            lines.append(f'  bag recorded with {self.recorded_by}')
        lines += [f'  parameters: {self.parameters}',
                  f'  inputs: {self.inputs}',
                  f'  fields {self.fields}, estimates {self.estimates}, not converged '
                  f'{self.not_converged}, rejected inputs {self.rejected}'
                  + (f', parameter changes {self.parameter_changes}'
                     if self.parameter_changes else ''),
                  f'  estimation {self.estimation_s:.3f} s ({self.frames_per_s:.1f} frames/s, '
                  f'solver {self.solve_s:.3f} s), total {self.total_s:.3f} s; bag span '
                  f'{self.bag_span_s:.2f} s → {self.realtime_factor:.1f}× real time']
        if self.order == 'record':
            lines.append(f'  live: {self.live_skipped} field(s) taken but not solved (not '
                         'replayed); ' + (f'{self.diverged} replayed field(s) ended otherwise '
                                          'than live' if self.diverged else
                                          'every replayed field ended as it did live'))
        lines += [f'  note: {p}' for p in self.problems]
        return '\n'.join(lines)


def _plan(events, order: str):
    """
    Field events in processing order, each with the state events received before it.

    events: [(log_ns, idx, kind, msg)] in log order. Yields ('state', ev) and ('field', ev);
    ('reset', None) when a field arrived before the state already applied (out of order).
    """
    fields = [e for e in events if e[2] == 'field']
    states = [e for e in events if e[2] != 'field']
    if order == 'stamp':
        fields.sort(key=lambda e: (header_stamp_ns(e[3]), e[0], e[1]))
    j = 0
    for f in fields:
        key = (f[0], f[1])
        if j and (states[j - 1][0], states[j - 1][1]) > key:
            yield 'reset', None
            j = 0
        while j < len(states) and (states[j][0], states[j][1]) < key:
            yield 'state', states[j]
            j += 1
        yield 'field', f


def replay(in_bag, out_bag, values: dict | None = None, *, overrides=None,
           params_label: str | None = None, namespace: str | None = None, order: str = 'stamp',
           live_prefix: str | None = 'live', markers: bool = False, storage: str = 'mcap',
           allow_truncated: bool = False, near_marks: tuple | None = None,
           keep_topics=None, inputs_namespace: str | None = None) -> ReplayStats:
    """
    Estimate the fields of `in_bag` offline and write `out_bag` (inputs + estimates).

    `near_marks` = (mark topic, seconds), stamp or log order only: estimate just the fields
    stamped within that many seconds before a message of the mark topic (the demo's
    experiment/frame: what a report samples), not every field. `keep_topics(topic)` → whether
    to copy an input topic into `out_bag` (default: every one).

    `values`: estimator_node parameter values (see :func:`load_values`), `params_label` saying
    where they came from; None: those recorded in the bag (:func:`recorded_parameters`), else
    config/estimator.yaml, each with `overrides` (['name:=value', ...] or {name: value}) on top.
    `namespace`: where the docs/interfaces.md topics are (None: detected);
    `inputs_namespace`: where the estimator's inputs and the marks are when they are not in
    `namespace` (an estimator_node whose inputs were remapped, as the demo's `fused` one reads the
    lab's root topics; None: `namespace`). `order`: 'stamp' or
    'log', 'record', or 'auto' (what `prb bag replay` uses by default: the node's record when the
    bag has one, else 'stamp'); see the module docstring. Raises BagError when the bag cannot be
    used (truncated without allow_truncated, no field topic, wrong types, no constraints while the
    model has fixtures, no record with order='record') and ParameterError for parameters the node
    would refuse.
    """
    if order not in ORDERS:
        raise ValueError(f'order must be one of {", ".join(ORDERS)}, got {order!r}')
    compiled.warm_up_checked()
    t_start = time.perf_counter()
    if values is not None:
        session_from_values(values)          # refuses bad parameters before touching the bag
    with BagReader(in_bag, allow_truncated=allow_truncated) as reader:
        ns = detect_namespace(reader.topics) if namespace is None else namespace
        in_ns = ns if inputs_namespace is None else inputs_namespace
        names = {k: resolve(k, in_ns) for k in INPUT_TOPICS}
        for k, ty in INPUT_TOPICS.items():
            have = reader.type_of(names[k])
            if have is not None and have != ty:
                raise BagError(f'{names[k]} has type {have}, expected {ty}')
        rec_topic = resolve(ESTIMATE_INPUTS, ns)
        entries = _record_entries(reader, rec_topic)
        if order == 'record' and not entries:
            raise BagError(f'{in_bag} holds no {rec_topic} (the record estimator_node publishes '
                           'of each estimate): use order stamp or log')
        if order == 'auto':
            order = 'record' if entries else 'stamp'
        if order != 'record' and reader.type_of(names['field']) is None:
            raise BagError(f'{in_bag} has no {names["field"]} ({INPUT_TOPICS["field"]}): nothing '
                           f'to estimate (topics: {", ".join(sorted(reader.topics)) or "none"})')
        stats = ReplayStats(str(in_bag), str(out_bag), ns, order, problems=list(reader.problems),
                            recorded_by=_recorded_by(in_bag))
        params = _parameters(reader, ns, values, overrides, params_label, stats)
        start = params.initial
        if order == 'record':
            start = params.snapshots.get(_first_digest(entries), start)
        session = session_from_values(_unchecked(start) if order == 'record' else start)
        mode = start['mode']
        if mode == 'constraints' and start['contact_arc_lengths'] \
                and reader.type_of(names['constraints']) is None:
            raise BagError(f'{in_bag} has no {names["constraints"]}, and contact_arc_lengths = '
                           f'{list(start["contact_arc_lengths"])} needs them: nothing can be '
                           'estimated (override contact_arc_lengths:=[] for a free manipulator)')
        if order != 'record' and reader.type_of(names['field_gradient']) is None:
            stats.problems.append(f'no {names["field_gradient"]}: the gradient stays zero, as in '
                                  'the node')
        shapes_needed = session.mode.uses_tracked_shape and (
            order != 'record' or any(e.tracked_shape_stamp_ns is not None for _, e in entries))
        if shapes_needed and reader.type_of(names['tracker/shape']) is None:
            raise BagError(f'mode {mode} needs {names["tracker/shape"]}, which {in_bag} does not '
                           'hold')
        t0 = time.perf_counter()
        as_in_a_fresh_process()
        if order == 'record':
            run = _RecordReplay(reader, names, params, start, session, stats, markers, entries)
            stats.inputs = (f"the live estimator's record {rec_topic}: the {len(entries)} "
                            'field(s) estimator_node took, in its order, with the inputs it used '
                            '(stamp window, shape-deviation check and time budget not applied '
                            'again)')
        else:
            windows = None
            if near_marks is not None:
                mark_topic, seconds = near_marks
                windows = _mark_windows(reader, resolve(mark_topic, in_ns), seconds)
            run = _LogReplay(reader, names, params, start, session, stats, markers, order,
                             windows)
            which = ('every field' if windows is None else
                     f'the fields within {near_marks[1]:g} s before each of the '
                     f'{len(windows)} {resolve(near_marks[0], in_ns)}')
            stats.inputs = (f'{which} of {names["field"]} in {order} order, with the inputs '
                            'received by its log time'
                            + (f' ({rec_topic}, the live estimator\'s record, not followed)'
                               if entries else ''))
        outputs = run.run()
        stats.estimation_s = time.perf_counter() - t0
        c = run.session.counters
        stats.fields, stats.estimates = run.fields + c.fields, run.estimates + c.estimates
        stats.not_converged = run.not_converged + c.not_converged
        if run.rejected:
            stats.rejected = len(run.rejected)
            first = dict.fromkeys(run.rejected)
            stats.problems.append(f'{len(run.rejected)} input(s) rejected as the node would: '
                                  + '; '.join(list(first)[:3]))
        logs = run.field_logs
        stats.bag_span_s = (max(logs) - min(logs)) * 1e-9 if logs else 0.0
        outputs.sort(key=lambda o: (o[0], o[1]))

        # pass 2: copy the inputs and merge the estimates in log order
        custom = {'prb_replay_of': str(reader.path), 'prb_replay_order': order,
                  'prb_replay_parameters': stats.parameters, **package_provenance()}
        _write(reader, out_bag, outputs, ns, live_prefix, storage, stats, custom, keep_topics)
    stats.total_s = time.perf_counter() - t_start
    return stats


def _record_entries(reader: BagReader, topic: str) -> list:
    """Return [(log_ns, EstimateInputs)] of the live estimator's record in the bag, log order."""
    if reader.type_of(topic) != FLOAT64_ARRAY:
        return []
    out = []
    for _, msg, log_ns in reader.messages([topic]):
        e = record.from_msg(msg)
        if e is not None:
            out.append((log_ns, e))
    return out


def _first_digest(entries) -> int | None:
    """Return the parameters' CRC-32 in effect at the first field the node solved."""
    for _, e in entries:
        if e.solved:
            return e.parameters_crc32
    return entries[0][1].parameters_crc32 if entries else None


def _recorded_by(in_bag) -> str:
    """Return the bag's prb_estimator version and commit from its metadata ('' if it has none)."""
    meta = Path(in_bag) / 'metadata.yaml'
    try:
        info = yaml.safe_load(meta.read_text())['rosbag2_bagfile_information']
        custom = info.get('custom_data') or {}
    except (OSError, yaml.YAMLError, KeyError, TypeError, AttributeError):
        return ''
    version = custom.get('prb_estimator_version')
    if not version:
        return ''
    return f'prb_estimator {version} (commit {custom.get("prb_estimator_git_commit", "unknown")})'


class _Replay:
    """What both ways of replaying share: the session, the messages, what came out."""

    def __init__(self, reader, names, params, values, session, stats, markers):
        self.reader, self.names, self.params = reader, names, params
        self.values, self.session, self.stats, self.markers = values, session, stats, markers
        self.messages = EstimateMessages(self._marker_period(values))
        self.outputs = []               # (log_ns, seq, topic, relative topic, bytes)
        self.field_logs, self.rejected = [], []
        self.ns = stats.namespace
        # counters of sessions replaced by a fresh one (the node restarted)
        self.fields = self.estimates = self.not_converged = 0

    @staticmethod
    def _marker_period(values) -> float:
        rate = float(values.get('marker_rate', 0.0))
        return 1.0 / rate if rate > 0 else 0.0

    def take_values(self, values: dict, rebuild: bool, unchecked: bool = False) -> None:
        """Apply new parameter values; the model is rebuilt (as the node does) when `rebuild`."""
        if rebuild:
            self.session.reconfigure(settings_of(_unchecked(values) if unchecked else values))
        if values is not self.values:
            self.stats.parameter_changes += 1
        self.values = values
        self.messages.marker_period_ns = int(round(self._marker_period(values) * 1e9))

    def estimate(self, log_ns: int, out_ns: int | None, feed, *args):
        """Feed one field (`feed(*args)` → the session's result), keep its messages; return it."""
        self.field_logs.append(log_ns)
        tf = time.perf_counter()
        res = feed(*args)
        st = self.stats
        if not isinstance(res, Rejection):
            st.solve_s += res.estimate.solve_time
            at = log_ns + int(round(res.estimate.solve_time * 1e9)) if out_ns is None else out_ns
            for rel, data in self.messages.serialized(res, self.values['marker_force_scale'],
                                                      markers_too=self.markers):
                self.outputs.append((at, len(self.outputs), resolve(rel, self.ns), rel, data))
        else:
            if res.estimate is not None:
                st.solve_s += res.estimate.solve_time
            self.note_rejection(res)
        st.frame_times.append(time.perf_counter() - tf)
        return res

    def note_rejection(self, rej) -> None:
        if rej is not None and rej.code != 'not_converged':
            self.rejected.append(rej.text)


def _mark_windows(reader: BagReader, topic: str, seconds: float) -> list:
    """Return the sorted [(lo, hi)] stamp windows (ns) of `seconds` before each mark of `topic`."""
    if reader.type_of(topic) is None:
        raise BagError(f'{reader.path} has no {topic}: no marks to replay near')
    width = int(seconds * 1e9)
    out = []
    for _, msg, log_ns in reader.messages([topic]):
        stamp = header_stamp_ns(msg)
        hi = log_ns if stamp is None else stamp
        out.append((hi - width, hi))
    return sorted(out)


def _inside(windows, t: int, slack: int = 0) -> bool:
    """Tell whether t lies in one of the sorted `windows` widened by `slack` ns before them."""
    k = bisect.bisect_right(windows, (t + slack, float('inf'))) - 1
    return k >= 0 and windows[k][1] >= t


class _LogReplay(_Replay):
    """
    Every field in stamp or log order, with the inputs received by its log time.

    With `windows` ([(lo, hi)] stamp windows, ns) only the fields stamped inside one, and the
    gradients received within GRADIENT_LEAD before one; the rest is not even decoded.
    """

    GRADIENT_LEAD = 500_000_000             # ns: a window's first field has its gradient

    def __init__(self, reader, names, params, values, session, stats, markers, order,
                 windows=None):
        super().__init__(reader, names, params, values, session, stats, markers)
        self.order = order
        self.windows = windows

    def _inputs(self, kinds: dict):
        """Yield (topic, message, log_ns) of the inputs in log order (windowed: the kept ones)."""
        if self.windows is None:
            yield from self.reader.messages(topics=list(kinds), order='log')
            return
        win = self.windows
        for t, ty, log_ns, data in self.reader.raw(list(kinds)):
            kind = kinds[t]
            if kind == 'field':
                stamp = header_stamp_from_cdr(data)
                if stamp is None or not _inside(win, stamp):
                    continue
            elif kind == 'field_gradient' and not _inside(win, log_ns, self.GRADIENT_LEAD):
                continue
            cls = msg_class(ty)
            try:
                yield t, deserialize_message(bytes(data), cls), log_ns
            except Exception:    # noqa: BLE001 - rclpy raises several types for bad CDR
                self.stats.problems.append(f'{t}: a message could not be decoded as {ty}')

    def run(self) -> list:
        names, session = self.names, self.session
        kinds = {names['field']: 'field', names['field_gradient']: 'field_gradient',
                 names['constraints']: 'constraints'}
        if session.mode.uses_tracked_shape:
            kinds[names['tracker/shape']] = 'tracker/shape'
        events = [(log_ns, k, kinds[t], m) for k, (t, m, log_ns) in
                  enumerate(self._inputs(kinds))]
        # the parameter snapshots after the first (the start), as state events in log order
        n = len(events)
        events += [(log_ns, n + k, 'parameters', digest)
                   for k, (log_ns, digest) in enumerate(self.params.timeline[1:])]
        events.sort(key=lambda e: (e[0], e[1]))
        for what, ev in _plan(events, self.order):
            if what == 'reset':
                session.reset_inputs()
                if self.values is not self.params.initial:
                    self.take_values(self.params.initial,
                                     _rebuilds(self.values, self.params.initial))
                continue
            log_ns, _, kind, msg = ev
            if kind == 'parameters':
                new = self.params.snapshots[msg]
                if new is not self.values:
                    self.take_values(new, _rebuilds(self.values, new))
            elif kind != 'field':
                self.note_rejection(FEED[kind](session, msg, log_ns * 1e-9, log_ns))
            else:
                self.estimate(log_ns, None, FEED['field'], session, msg, log_ns * 1e-9, log_ns)
        return self.outputs


class _RecordReplay(_Replay):
    """
    The fields of the live estimator's record, in its order, with the inputs it used.

    Receipt times are a clock of the replay's own (`clock`, s): it stands still while the node
    kept using one tracked shape and jumps past `tracked_shape_timeout` where the node had dropped
    it as stale, so the session uses a tracked shape exactly where the node did.
    """

    def __init__(self, reader, names, params, values, session, stats, markers, entries):
        super().__init__(reader, names, params, values, session, stats, markers)
        self.entries = entries
        self.constraints = self._stamped(names['constraints'])
        self.shapes = (self._stamped(names['tracker/shape'])
                       if session.mode.uses_tracked_shape else {})
        self.clock = 0.0
        self._decoded = {}

    def _stamped(self, topic: str) -> dict:
        """Return {stamp ns: [(log_ns, topic, CDR bytes)]} of a stamped topic, in log order."""
        out = {}
        if self.reader.type_of(topic) is None:
            return out
        for t, _ty, log_ns, data in self.reader.raw([topic]):
            out.setdefault(header_stamp_from_cdr(data), []).append((log_ns, t, data))
        return out

    def _lookup(self, table: dict, stamp: int, log_ns: int):
        """
        Return (key, message) of the one stamped `stamp`, or None when the bag has none.

        Of several with that stamp, the last logged by `log_ns` (the record's log time), else the
        first (a latched one the recorder got after the record began).
        """
        found = table.get(stamp)
        if not found:
            return None
        before = [k for k, (lg, _, _) in enumerate(found) if lg <= log_ns]
        key = (stamp, before[-1] if before else 0)
        if key not in self._decoded:
            _, topic, data = found[key[1]]
            self._decoded[key] = deserialize_message(bytes(data),
                                                     msg_class(self.reader.type_of(topic)))
        return key, self._decoded[key]

    def _restart(self, e) -> None:
        """Start again from a fresh session, as the node did (its record began anew)."""
        c = self.session.counters
        self.fields += c.fields
        self.estimates += c.estimates
        self.not_converged += c.not_converged
        values = self.params.snapshots.get(e.parameters_crc32, self.values)
        as_in_a_fresh_process()
        self.session = session_from_values(_unchecked(values))
        self.take_values(values, False)

    def run(self) -> list:
        st = self.stats
        fed_constraints = fed_shape = generation = last_index = None
        missing = 0
        for log_ns, e in self.entries:
            if last_index is not None and e.index <= last_index:
                st.problems.append(f'the live estimator started again (record index {e.index} '
                                   f'after {last_index}): replayed from a fresh session')
                self._restart(e)
                fed_constraints = fed_shape = generation = last_index = None
            if last_index is None and e.index > 0:
                st.problems.append(f"the record begins at the live estimator's field {e.index}: "
                                   'the estimates before it (its warm start) are not in the bag, '
                                   'so the first estimates may differ in their last digits')
            elif last_index is not None and e.index > last_index + 1:
                missing += e.index - last_index - 1
            last_index = e.index
            if not e.solved:
                st.live_skipped += 1
                continue
            values = self.params.snapshots.get(e.parameters_crc32)
            if values is None:
                values = self.values
                if self.params.recorded:
                    note = ('a parameter snapshot the live estimator ran with is not in the bag: '
                            'the one before it is used')
                    if note not in st.problems:
                        st.problems.append(note)
            rebuild = generation is not None and e.reconfigurations != generation
            if rebuild or values is not self.values:
                self.take_values(values, rebuild, unchecked=True)
            generation = e.reconfigurations
            fed_constraints = self._constraints(e, log_ns, fed_constraints)
            session = self.session
            if not np.array_equal(session.gradient, e.gradient):
                self.note_rejection(session.on_gradient(e.gradient, None, self.clock))
            fed_shape = self._tracked_shape(e, log_ns, fed_shape)
            if e.frame is None:
                self._diverged(e, 'its frame is neither world nor prb_base')
                continue
            res = self.estimate(log_ns, log_ns, session.on_field, e.field, e.frame,
                                e.field_stamp_ns, self.clock, None)
            ended = record.NOT_CONVERGED if isinstance(res, Rejection) else record.PUBLISHED
            if ended != e.outcome:
                self._diverged(e, f'{record.OUTCOMES[ended]} (live: {record.OUTCOMES[e.outcome]})'
                               + (f': {res.text}' if isinstance(res, Rejection) else ''))
        if missing:
            st.problems.append(f'{missing} record(s) of the live estimator are missing from the '
                               'bag: the estimates after a gap may differ in their last digits')
        self._unrecorded()
        return self.outputs

    def _unrecorded(self) -> None:
        """Note live estimates the bag holds without their record (the recording stopped first)."""
        topic = resolve('prb/shape', self.ns)
        if self.reader.type_of(topic) is None:
            return
        recorded = {e.field_stamp_ns for _, e in self.entries if e.outcome == record.PUBLISHED}
        live = {header_stamp_from_cdr(data) for _, _, _, data in self.reader.raw([topic])}
        n = len(live - recorded)
        if n:
            self.stats.problems.append(
                f'{n} live estimate(s) on {topic} have no record on '
                f'{resolve(ESTIMATE_INPUTS, self.ns)} (the recording ended before it came?): '
                'their fields are not replayed')

    def _constraints(self, e, log_ns: int, fed):
        """Put the constraints the node used into the session; return which are in it."""
        session = self.session
        if e.constraints_stamp_ns is None:
            if session.constraints is not None:
                session.reject_input('constraints', 'the live estimator had none in use here')
            return None
        return self._feed_used(e, 'constraints', self.constraints, e.constraints_stamp_ns,
                               log_ns, fed, session.constraints is None)

    def _tracked_shape(self, e, log_ns: int, fed):
        """Put the tracked shape the node used into the session, or let the one in it go stale."""
        session = self.session
        if not session.mode.uses_tracked_shape:
            return None
        if e.tracked_shape_stamp_ns is None:
            if session.tracked is not None:     # the node did not use it: stale at this field
                self.clock += max(session.settings.tracked_shape_timeout,
                                  float(self.values['tracked_shape_timeout'])) + 1.0
            return None
        return self._feed_used(e, 'tracker/shape', self.shapes, e.tracked_shape_stamp_ns,
                               log_ns, fed, session.tracked is None)

    def _feed_used(self, e, kind: str, stamped: dict, stamp_ns: int, log_ns: int, fed,
                   missing: bool):
        """
        Feed the `kind` input of `stamp_ns` the node used, unless it is the one fed already.

        `stamped`: the bag's messages of that input by stamp; `missing`: the session holds none.
        Returns the key of the input in the session (`fed` when the bag lacks it: diverged).
        """
        found = self._lookup(stamped, stamp_ns, log_ns)
        if found is None:
            self._diverged(e, f'the {kind} stamped {stamp_ns} ns that it used is not in the bag')
            return fed
        key, msg = found
        if key != fed or missing:
            self.note_rejection(FEED[kind](self.session, msg, self.clock, None))
        return key

    def _diverged(self, e, why: str) -> None:
        st = self.stats
        st.diverged += 1
        if st.diverged <= 3:
            st.problems.append(f'field stamped {e.field_stamp_ns} ns (record index {e.index}): '
                               f'{why}')


def _is_estimate(topic: str, ns: str) -> str | None:
    """Return the relative estimator topic name of `topic` in `ns`, or None."""
    for rel in ('prb/contact_{i}/wrench', 'prb/contact_{i}/force_covariance', *FOUND_TOPICS,
                *ESTIMATE_TYPES):
        k = match(rel, topic, ns)
        if k is not None:
            return rel.replace('{i}', str(k)) if k else rel
    return None


def _write(reader: BagReader, out_bag, outputs, ns, live_prefix, storage, stats,
           custom: dict, keep_topics=None) -> None:
    writer = BagWriter(out_bag, storage=storage, custom_data=custom)
    try:
        rename = {}
        for t, info in reader.topics.items():
            if keep_topics is not None and not keep_topics(t):
                continue
            if t in reader.unknown_types and not info.msgdef:
                stats.problems.append(f'{t} not copied: type {info.type} has no definition here')
                continue
            rel = _is_estimate(t, ns)
            if rel is not None:
                if live_prefix is None:
                    continue
                new = resolve(f'{live_prefix.strip("/")}/{rel}', ns)
            else:
                new = t
            has_def = bool(info.msgdef and info.digest)
            if not has_def and info.type not in typestore().fielddefs:
                stats.problems.append(f'{t} not copied: no message definition for {info.type}')
                continue
            writer.add_topic(new, info.type, info.qos or [],
                             msgdef=info.msgdef if has_def else None,
                             digest=info.digest if has_def else None)
            rename[t] = new
        for topic in dict.fromkeys(o[2] for o in outputs):
            rel = _is_estimate(topic, ns)
            found = re.sub(r'^prb/found_\d+/', 'prb/found_{i}/', rel)
            kind = (FOUND_TOPICS[found] if found in FOUND_TOPICS
                    else FLOAT64_ARRAY if rel.endswith('/force_covariance')
                    else ESTIMATE_TYPES.get(rel, WRENCH_STAMPED))
            writer.add_topic(topic, kind, [default_qos(reliable=True)])
        src = ((log_ns, 0, rename[t], data) for t, _ty, log_ns, data in reader.raw(list(rename)))
        est = ((o[0], 1, o[2], o[4]) for o in outputs)
        for log_ns, _, topic, data in heapq.merge(src, est, key=lambda x: (x[0], x[1])):
            writer.write(topic, data, log_ns)
    finally:
        writer.close()
