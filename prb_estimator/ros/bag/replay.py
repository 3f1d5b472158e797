"""
Run the estimator offline over a recorded bag, through the same object as estimator_node.

Faster than real time: an :class:`EstimatorSession` fed message by message through
msg_adapters.estimate.FEED (receipt time = log time), its estimates turned into serialized
messages by `EstimateMessages` (markers throttled to `marker_rate` by stamp, as live); a new bag
gets the estimates beside the inputs.

Order: fields are processed in header-stamp order ('stamp', the default) or in log order
('log'); before each field, the gradient, constraints and tracked shape that had been received
by that field's log time are in effect (the session's rules: a rejected gradient keeps the
previous one, rejected constraints clear them). Fields that arrive in stamp order (the usual
case) thus see what the live node saw. Unlike the node, the replay never coalesces: every field
is estimated.

In the output bag the estimator's own topics of the input (a bag recorded from a live graph)
are kept under ``<ns>/<live_prefix>/prb/...`` (or dropped with live_prefix=None), and the
replayed estimates take their names. Log time of an estimate = the field's log time plus the
measured solve time.
"""
from __future__ import annotations

import heapq
import time
from dataclasses import dataclass, field
from pathlib import Path


from msg_adapters.estimate import FEED, EstimateMessages
from prb_estimator.core.bagfile.errors import BagError
from prb_estimator.ros.bag.reader import BagReader, header_stamp_ns
from prb_estimator.core.bagfile.topics import (FLOAT64_ARRAY, INPUT_TOPICS, MARKER_ARRAY, PATH,
                                               POSE_STAMPED, WRENCH_STAMPED, detect_namespace,
                                               match, resolve)
from prb_estimator.ros.bag.writer import BagWriter, default_qos, typestore
from prb_estimator.core.parameters import ParameterError, config_path, load
from prb_estimator.core.parameters.estimator_node import SCHEMA
from prb_estimator.core.estimation.rejections import Rejection
from prb_estimator.core.estimation.session import EstimatorSession
from prb_estimator.core.estimation.settings import settings_from_values

ESTIMATE_TYPES = {'prb/tip_wrench': WRENCH_STAMPED, 'prb/tip_pose': POSE_STAMPED,
                  'prb/shape': PATH, 'prb/markers': MARKER_ARRAY}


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


def session_from_values(values: dict) -> EstimatorSession:
    """
    Return the session estimator_node would run with these parameter values.

    ParameterError if they make no valid model.
    """
    try:
        return EstimatorSession(settings_from_values(values))
    except ValueError as exc:
        raise ParameterError(str(exc)) from exc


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

    @property
    def frames_per_s(self) -> float:
        return self.fields / self.estimation_s if self.estimation_s > 0 else float('nan')

    @property
    def realtime_factor(self) -> float:
        return self.bag_span_s / self.estimation_s if self.estimation_s > 0 else float('nan')

    def summary(self) -> str:
        lines = [f'replayed {self.in_bag} → {self.out_bag} (namespace {self.namespace or "/"}, '
                 f'{self.order} order)',
                 f'  fields {self.fields}, estimates {self.estimates}, not converged '
                 f'{self.not_converged}, rejected inputs {self.rejected}',
                 f'  estimation {self.estimation_s:.3f} s ({self.frames_per_s:.1f} frames/s, '
                 f'solver {self.solve_s:.3f} s), total {self.total_s:.3f} s; bag span '
                 f'{self.bag_span_s:.2f} s → {self.realtime_factor:.1f}× real time']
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


def replay(in_bag, out_bag, values: dict | None = None, *, namespace: str | None = None,
           order: str = 'stamp',
           live_prefix: str | None = 'live', markers: bool = False, storage: str = 'mcap',
           allow_truncated: bool = False) -> ReplayStats:
    """
    Estimate every `field` of `in_bag` offline and write `out_bag` (inputs + estimates).

    `values`: estimator_node parameter values (see :func:`load_values`; None =
    config/estimator.yaml). `namespace`: where the docs/interfaces.md topics are (None: detected).
    Raises BagError when the bag cannot be used (truncated without allow_truncated, no field topic,
    wrong types, no constraints while the model has fixtures).
    """
    if order not in ('stamp', 'log'):
        raise ValueError(f"order must be 'stamp' or 'log', got {order!r}")
    t_start = time.perf_counter()
    values = load_values() if values is None else values
    session = session_from_values(values)      # refuses bad parameters before touching the bag
    rate = float(values.get('marker_rate', 0.0))
    messages = EstimateMessages(1.0 / rate if rate > 0 else 0.0)
    with BagReader(in_bag, allow_truncated=allow_truncated) as reader:
        ns = detect_namespace(reader.topics) if namespace is None else namespace
        names = {k: resolve(k, ns) for k in INPUT_TOPICS}
        for k, ty in INPUT_TOPICS.items():
            have = reader.type_of(names[k])
            if have is not None and have != ty:
                raise BagError(f'{names[k]} has type {have}, expected {ty}')
        if reader.type_of(names['field']) is None:
            raise BagError(f'{in_bag} has no {names["field"]} ({INPUT_TOPICS["field"]}): nothing '
                           f'to estimate (topics: {", ".join(sorted(reader.topics)) or "none"})')
        stats = ReplayStats(str(in_bag), str(out_bag), ns, order, problems=list(reader.problems))
        mode = values['mode']
        if mode == 'constraints' and values['contact_arc_lengths'] \
                and reader.type_of(names['constraints']) is None:
            raise BagError(f'{in_bag} has no {names["constraints"]}, and contact_arc_lengths = '
                           f'{list(values["contact_arc_lengths"])} needs them: nothing can be '
                           'estimated (override contact_arc_lengths:=[] for a free manipulator)')
        if reader.type_of(names['field_gradient']) is None:
            stats.problems.append(f'no {names["field_gradient"]}: the gradient stays zero, as in '
                                  'the node')
        if session.mode.uses_tracked_shape and reader.type_of(names['tracker/shape']) is None:
            raise BagError(f'mode {mode} needs {names["tracker/shape"]}, which {in_bag} does not '
                           'hold')
        kinds = {names['field']: 'field', names['field_gradient']: 'field_gradient',
                 names['constraints']: 'constraints'}
        if session.mode.uses_tracked_shape:
            kinds[names['tracker/shape']] = 'tracker/shape'

        # pass 1: estimation
        t0 = time.perf_counter()
        events = [(log_ns, k, kinds[t], m) for k, (t, m, log_ns) in
                  enumerate(reader.messages(topics=list(kinds), order='log'))]
        outputs = []                    # (log_ns, seq, topic, msgtype, bytes)
        field_logs, rejected = [], []
        for what, ev in _plan(events, order):
            if what == 'reset':
                session.reset_inputs()
                continue
            log_ns, _, kind, msg = ev
            if kind != 'field':
                rej = FEED[kind](session, msg, log_ns * 1e-9, log_ns)
            else:
                field_logs.append(log_ns)
                tf = time.perf_counter()
                rej = res = FEED['field'](session, msg, log_ns * 1e-9, log_ns)
                if not isinstance(res, Rejection):
                    rej = None
                    stats.solve_s += res.estimate.solve_time
                    out_ns = log_ns + int(round(res.estimate.solve_time * 1e9))
                    for rel, data in messages.serialized(res, values['marker_force_scale'],
                                                         markers_too=markers):
                        outputs.append((out_ns, len(outputs), resolve(rel, ns), rel, data))
                elif res.estimate is not None:
                    stats.solve_s += res.estimate.solve_time
                stats.frame_times.append(time.perf_counter() - tf)
            if rej is not None and rej.code != 'not_converged':
                rejected.append(rej.text)
        stats.estimation_s = time.perf_counter() - t0
        c = session.counters
        stats.fields, stats.estimates, stats.not_converged = c.fields, c.estimates, c.not_converged
        stats.rejected = len(rejected)
        stats.bag_span_s = (max(field_logs) - min(field_logs)) * 1e-9 if field_logs else 0.0
        if rejected:
            first = dict.fromkeys(rejected)
            stats.problems.append(f'{len(rejected)} input(s) rejected as the node would: '
                                  + '; '.join(list(first)[:3]))
        outputs.sort(key=lambda o: (o[0], o[1]))

        # pass 2: copy the inputs and merge the estimates in log order
        _write(reader, out_bag, outputs, ns, live_prefix, storage, stats)
    stats.total_s = time.perf_counter() - t_start
    return stats


def _is_estimate(topic: str, ns: str) -> str | None:
    """Return the relative estimator topic name of `topic` in `ns`, or None."""
    for rel in ('prb/contact_{i}/wrench', 'prb/contact_{i}/force_covariance', *ESTIMATE_TYPES):
        k = match(rel, topic, ns)
        if k is not None:
            return rel.replace('{i}', str(k)) if k else rel
    return None


def _write(reader: BagReader, out_bag, outputs, ns, live_prefix, storage, stats) -> None:
    writer = BagWriter(out_bag, storage=storage, custom_data={'prb_replay_of': str(reader.path)})
    try:
        rename = {}
        for t, info in reader.topics.items():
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
            kind = (FLOAT64_ARRAY if rel.endswith('/force_covariance')
                    else ESTIMATE_TYPES.get(rel, WRENCH_STAMPED))
            writer.add_topic(topic, kind, [default_qos(reliable=True)])
        src = ((log_ns, 0, rename[t], data) for t, _ty, log_ns, data in reader.raw(list(rename)))
        est = ((o[0], 1, o[2], o[4]) for o in outputs)
        for log_ns, _, topic, data in heapq.merge(src, est, key=lambda x: (x[0], x[1])):
            writer.write(topic, data, log_ns)
    finally:
        writer.close()
