"""Evaluation report of a bag: the demo's comparison table, CSV and plots (the paper's Figs. 7, 8).

Compared, at each sample (each `experiment/frame` message when the bag has them, else each
estimate):
- reaction forces, per axis: the estimate `prb/contact_<i>/wrench` (force the fixture exerts on
  the manipulator, prb_base) against the force sensor `fixture_<i>/wrench` (mean of the last
  `sensor_window` samples) and against the truth `sim/contact_<i>/wrench`, each at a frame the
  newest stamped at or before the frame's stamp (a recorder that logged a stream late does not put
  the previous step's values there): mean absolute error
  and RMS, mN. A K3D40 measures the force on the sensor, i.e. minus the force the fixture exerts
  on the manipulator, in its own frame: F_equiv = sensor_sign · R_i · f_sensor, with
  sensor_sign = −1 and R_i = I (the demo's sensor frames are parallel to prb_base) by default;
  the truth is taken as F_truth = truth_sign · f (truth_sign = +1: same convention as the estimate);
- shape error, Eq. (29) (`prb_estimator.core.model.shape.shape_error`: 25 points by arc length; per
  sample the sum of the point distances and their mean) of `prb/shape` against `tracker/shape`
  and against `sim/shape`, and of the tracker against the truth;
- tip error: `prb/tip_pose` against `tracker/tip_pose` (or the tracker shape's last point) and
  against `sim/tip_pose` (or the truth shape's last point);
- estimator latency: log time of the last contact wrench minus log time of the latest field
  with the same stamp received before it (all estimates, not only the samples).
Samples take the latest value (log time ≤ sample time) of each topic, if not older than
`max_age`. Vectors in `world` are taken into prb_base with `base_pose`; other unknown frames are
left out (and said so). Whatever is missing is named in the report, which is partial then.
"""
from __future__ import annotations

import csv
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from msg_adapters import geometry as geo, time as tm
from prb_estimator.core.bagfile.errors import BagError
from prb_estimator.ros.bag.reader import BagReader
from prb_estimator.core.bagfile.topics import (HEADER, MAGNETIC_FIELD, PATH, POSE_STAMPED, STRING, WRENCH_STAMPED,
                                      detect_namespace, indexed, resolve)
from prb_estimator.core.model.shape import shape_error

AXES = 'xyz'
TABLE_AXES = 'yz'            # the paper's Fig. 7 compares y and z (x is the free direction)


@dataclass
class ReportOptions:
    namespace: str | None = None          # None: detected from the topics
    sensor_sign: float = -1.0             # F_equiv = sensor_sign · R_i · f_sensor
    sensor_rotations: dict = field(default_factory=dict)   # {i: R (3, 3) sensor frame → prb_base}
    truth_sign: float = 1.0
    sensor_window: int = 5                # sensor samples averaged per sample
    max_age: float = 1.0                  # s; older values count as missing
    base_pose: tuple = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0)   # prb_base in world [x,y,z,qx,qy,qz,qw]
    shape_points: int = 25                # Eq. 29 resampling
    plots: bool = True


@dataclass
class Series:
    """One topic as arrays: log times (n,), stamps (n,), values (n, ...) or a list (shapes)."""
    topic: str
    log: np.ndarray
    stamp: np.ndarray
    values: object

    def __len__(self):
        return len(self.log)


@dataclass
class ErrorStats:
    mae: float
    rms: float
    bias: float
    max: float
    n: int


_NONE = ErrorStats(math.nan, math.nan, math.nan, math.nan, 0)


def error_stats(diff) -> ErrorStats:
    """Statistics of the finite entries of an error vector."""
    d = np.asarray(diff, dtype=float)
    d = d[np.isfinite(d)]
    if d.size == 0:
        return ErrorStats(math.nan, math.nan, math.nan, math.nan, 0)
    return ErrorStats(float(np.mean(np.abs(d))), float(np.sqrt(np.mean(d ** 2))), float(np.mean(d)),
                      float(np.max(np.abs(d))), int(d.size))


# -- sampling (pure numpy) ----------------------------------------------------------------------------
def latest_index(log: np.ndarray, t: np.ndarray, max_age_ns: int | None) -> np.ndarray:
    """Index of the latest entry with log ≤ t for each t (-1 when none or older than max_age)."""
    if len(log) == 0:
        return np.full(len(t), -1)
    i = np.searchsorted(log, t, side='right') - 1
    if max_age_ns is not None:
        ok = i >= 0
        i[ok & (t - log[np.maximum(i, 0)] > max_age_ns)] = -1
    return i


def sample_latest(s: Series | None, t: np.ndarray, max_age_ns) -> np.ndarray:
    """(len(t), 3) latest vectors of a vector series at times t (NaN where none)."""
    out = np.full((len(t), 3), np.nan)
    if s is None:
        return out
    i = latest_index(s.log, t, max_age_ns)
    out[i >= 0] = s.values[i[i >= 0]]
    return out


def sample_mean(s: Series | None, t: np.ndarray, window: int, max_age_ns) -> np.ndarray:
    """(len(t), 3) mean of the last `window` samples with log ≤ t (those within max_age)."""
    out = np.full((len(t), 3), np.nan)
    if s is None or len(s) == 0:
        return out
    csum = np.vstack([np.zeros(3), np.cumsum(s.values, axis=0)])
    hi = np.searchsorted(s.log, t, side='right')
    for k, (h, tk) in enumerate(zip(hi, t)):
        lo = max(0, h - window)
        if max_age_ns is not None:
            lo = max(lo, int(np.searchsorted(s.log, tk - max_age_ns, side='left')))
        if h > lo:
            out[k] = (csum[h] - csum[lo]) / (h - lo)
    return out


def by_stamp(s: Series | None) -> Series | None:
    """The series ordered and indexed by its header stamps instead of its log times."""
    if s is None or len(s) == 0:
        return s
    k = np.argsort(s.stamp, kind='stable')
    return Series(s.topic, s.stamp[k], s.stamp[k], np.asarray(s.values)[k])


def sample_shapes(s: Series | None, t: np.ndarray, max_age_ns) -> list:
    if s is None:
        return [None] * len(t)
    i = latest_index(s.log, t, max_age_ns)
    return [s.values[j] if j >= 0 else None for j in i]


def latencies(out: Series | None, fields: Series | None) -> np.ndarray:
    """Per estimate: its log time minus the log time of the latest field with the same stamp
    received before it (NaN when none), s."""
    if out is None or fields is None or len(out) == 0:
        return np.zeros(0)
    by_stamp = {}
    for st, lg in zip(fields.stamp.tolist(), fields.log.tolist()):
        by_stamp.setdefault(st, []).append(lg)
    lat = np.full(len(out), np.nan)
    for k, (st, lg) in enumerate(zip(out.stamp.tolist(), out.log.tolist())):
        logs = by_stamp.get(st)
        if logs:
            j = np.searchsorted(logs, lg, side='right') - 1
            if j >= 0:
                lat[k] = (lg - logs[j]) * 1e-9
    return lat


# -- reading the bag ----------------------------------------------------------------------------------
class _Extract:
    """Topics of a bag as Series in prb_base; notes what was left out."""

    def __init__(self, reader: BagReader, opts: ReportOptions):
        self.reader, self.opts = reader, opts
        self.notes: list[str] = []
        self._seen: set[str] = set()
        self.ns = detect_namespace(reader.topics) if opts.namespace is None else opts.namespace
        p, R = geo.pose7_to_np(opts.base_pose)
        self.base_p, self.base_R = p, R

    def topic(self, rel: str, msgtype: str) -> str | None:
        """The bag topic for a relative name: in the namespace, else at the root."""
        for ns in (self.ns, ''):
            t = resolve(rel, ns)
            ty = self.reader.type_of(t)
            if ty is not None:
                if ty != msgtype:
                    self.notes.append(f'{t} has type {ty}, expected {msgtype}: not used')
                    return None
                return t
        return None

    def indexed(self, rel: str) -> dict[int, str]:
        found = indexed(rel, self.reader.topics, self.ns) or indexed(rel, self.reader.topics, '')
        out = {}
        for i, t in found.items():
            if self.reader.type_of(t) != WRENCH_STAMPED:
                self.notes.append(f'{t} has type {self.reader.type_of(t)}, expected {WRENCH_STAMPED}: not used')
            else:
                out[i] = t
        return out

    def read(self, topics: list[str]) -> dict[str, list]:
        got = {t: [] for t in topics}
        for t, m, log_ns in self.reader.messages(topics, order='log'):
            got[t].append((log_ns, m))
        return got

    def _frame_ok(self, topic: str, frame: str) -> bool:
        if frame in ('prb_base', '', 'world'):
            return True
        key = f'frame:{topic}:{frame}'
        if key not in self._seen:
            self._seen.add(key)
            self.notes.append(f'{topic}: frame {frame!r} is neither prb_base nor world: those messages are left out')
        return False

    def vectors(self, topic: str, msgs, kind: str, sign: float = 1.0, R=None) -> Series:
        """WrenchStamped (force) or PoseStamped (position) → prb_base vectors."""
        rows, logs, stamps = [], [], []
        for log_ns, m in msgs:
            frame = m.header.frame_id
            if kind == 'force':
                v, _ = geo.wrench_to_np(m)
                if R is not None:                      # a sensor: its own frame
                    v = sign * (R @ v)
                elif not self._frame_ok(topic, frame):
                    continue
                else:
                    v = sign * (self.base_R.T @ v if frame == 'world' else v)
            else:
                if not self._frame_ok(topic, frame):
                    continue
                v, _ = geo.pose_to_np(m.pose)
                if frame == 'world':
                    v = self.base_R.T @ (v - self.base_p)
            rows.append(v)
            logs.append(log_ns)
            stamps.append(tm.stamp_to_ns(m.header.stamp))
        return Series(topic, np.asarray(logs, dtype=np.int64), np.asarray(stamps, dtype=np.int64),
                      np.asarray(rows, dtype=float).reshape(-1, 3))

    def shapes(self, topic: str, msgs) -> Series:
        vals, logs, stamps = [], [], []
        for log_ns, m in msgs:
            frame = m.header.frame_id
            if not self._frame_ok(topic, frame):
                continue
            P, _ = geo.path_to_np(m)
            if len(P) < 2 or not np.all(np.isfinite(P)):
                continue
            if frame == 'world':
                P = (P - self.base_p) @ self.base_R
            vals.append(P)
            logs.append(log_ns)
            stamps.append(tm.stamp_to_ns(m.header.stamp))
        return Series(topic, np.asarray(logs, dtype=np.int64), np.asarray(stamps, dtype=np.int64), vals)

    @staticmethod
    def stamps(topic: str, msgs, header_is_msg: bool = False) -> Series:
        logs = np.asarray([lg for lg, _ in msgs], dtype=np.int64)
        hs = [m if header_is_msg else m.header for _, m in msgs]
        st = np.asarray([tm.stamp_to_ns(h.stamp) for h in hs], dtype=np.int64)
        return Series(topic, logs, st, [h.frame_id for h in hs])


BagTopics = _Extract     # public name for other readers of the same topics (calibration)


# -- the report -----------------------------------------------------------------------------------------
@dataclass
class Report:
    bag: str
    namespace: str
    sampling: str
    n_samples: int
    contacts: list = field(default_factory=list)    # contact indices present
    rows: list = field(default_factory=list)        # one dict per sample (the CSV)
    forces: dict = field(default_factory=dict)      # (contact i, axis, 'sensor'|'truth') → ErrorStats, mN
    sensor_vs_truth: dict = field(default_factory=dict)
    shape: dict = field(default_factory=dict)       # 'tracker'|'truth'|'tracker_vs_truth' → (sum, mean) ErrorStats, mm
    tip: dict = field(default_factory=dict)         # 'tracker'|'truth' → ErrorStats, mm
    latency_ms: ErrorStats | None = None
    latency_p95_ms: float = math.nan
    latency_median_ms: float = math.nan
    missing: list = field(default_factory=list)
    notes: list = field(default_factory=list)
    files: dict = field(default_factory=dict)
    truncated: bool = False
    frames_dropped: list = field(default_factory=list)    # steps the demo could not mark (experiment/dropped)
    frames_excluded: list = field(default_factory=list)   # marked steps while the coils were not commanding

    @property
    def partial(self) -> bool:
        return bool(self.missing) or self.truncated

    def summary(self) -> dict:
        """The numbers as a JSON-friendly dict (NaN → None): forces in mN, shapes and tips in mm."""
        def st(e: ErrorStats | None):
            if e is None or e.n == 0:
                return None
            c = lambda v: None if not np.isfinite(v) else float(v)     # noqa: E731
            return {'mae': c(e.mae), 'rms': c(e.rms), 'bias': c(e.bias), 'max': c(e.max), 'n': e.n}
        forces = {}
        for (i, a, ref), e in sorted(self.forces.items()):
            forces.setdefault(f'F{i}{a}', {})[f'est_vs_{ref}_mN'] = st(e)
        for (i, a), e in sorted(self.sensor_vs_truth.items()):
            forces.setdefault(f'F{i}{a}', {})['sensor_vs_truth_mN'] = st(e)
        return {
            'bag': self.bag, 'namespace': self.namespace, 'sampling': self.sampling, 'samples': self.n_samples,
            'partial': self.partial, 'truncated': self.truncated, 'forces': forces,
            'shape_error_mm': {k: {'sum': st(v[0]), 'per_point_mean': st(v[1])} for k, v in self.shape.items()},
            'tip_error_mm': {k: st(v) for k, v in self.tip.items()},
            'latency_ms': None if self.latency_ms is None or not self.latency_ms.n else
            {'median': self.latency_median_ms, 'p95': self.latency_p95_ms, 'max': self.latency_ms.max,
             'mean': self.latency_ms.mae, 'n': self.latency_ms.n},
            'frames_dropped': list(self.frames_dropped), 'frames_excluded': list(self.frames_excluded),
            'missing': list(self.missing), 'notes': list(self.notes), 'files': dict(self.files)}

    def table(self) -> str:
        f = lambda v: '   —   ' if not np.isfinite(v) else f'{v:7.2f}'     # noqa: E731
        L = [f'PRB report: {self.bag}  (namespace {self.namespace or "/"}; {self.n_samples} samples, '
             f'{self.sampling})' + ('  [PARTIAL]' if self.partial else '')]
        if self.forces or self.sensor_vs_truth:
            L.append('')
            L.append('Reaction forces, mN          est−sensor MAE   RMS    est−truth MAE   RMS    '
                     'sensor−truth MAE    n')
            keys = sorted({(i, a) for i, a, _ in self.forces} | {(i, a) for i, a in self.sensor_vs_truth})
            for i, a in keys:
                if a not in TABLE_AXES:
                    continue
                s = self.forces.get((i, a, 'sensor'), _NONE)
                t = self.forces.get((i, a, 'truth'), _NONE)
                st = self.sensor_vs_truth.get((i, a), _NONE)
                n = max(s.n, t.n, st.n)
                L.append(f'  F{i} {a}                        {f(s.mae)} {f(s.rms)}       {f(t.mae)} {f(t.rms)}'
                         f'        {f(st.mae)}    {n:5d}')
        if self.shape:
            L.append('')
            L.append('Shape error, Eq. 29, mm     per-point mean: mean    max   | sum of 25: mean    max    n')
            names = {'tracker': 'estimate vs tracker', 'truth': 'estimate vs truth',
                     'tracker_vs_truth': 'tracker vs truth'}
            for k in ('tracker', 'truth', 'tracker_vs_truth'):
                if k in self.shape:
                    sm, mn = self.shape[k]
                    L.append(f'  {names[k]:26s}           {f(mn.mae)} {f(mn.max)}   |          '
                             f'{f(sm.mae)} {f(sm.max)} {mn.n:5d}')
        if self.tip:
            L.append('')
            L.append('Tip position error, mm       mean     RMS     max      n')
            for k, v in self.tip.items():
                L.append(f'  estimate vs {k:14s}  {f(v.mae)} {f(v.rms)} {f(v.max)}  {v.n:5d}')
        if self.latency_ms is not None and self.latency_ms.n:
            lt = self.latency_ms
            L.append('')
            L.append(f'Estimator latency (field → last contact wrench), ms: median {self.latency_median_ms:.2f}, '
                     f'p95 {self.latency_p95_ms:.2f}, max {lt.max:.2f}, mean {lt.mae:.2f} (n = {lt.n})')
        if self.frames_dropped or self.frames_excluded:
            L.append('')
            L.append(f'Frames left out of every figure above: {len(self.frames_dropped)} dropped by the demo (the coils '
                     f'were not commanding, e.g. the watchdog zeroed them, or the truth had not settled), {len(self.frames_excluded)} marked while '
                     f'coil_state was not commanding; steps {", ".join(map(str, (self.frames_dropped + self.frames_excluded)[:20]))}')
        if self.missing:
            L.append('')
            L += [f'missing: {m}' for m in self.missing]
        if self.notes:
            L += [f'note: {n}' for n in self.notes]
        if self.files:
            L.append('')
            L += [f'wrote {k}: {v}' for k, v in self.files.items()]
        return '\n'.join(L)


def report(bag_path, out_dir=None, options: ReportOptions | None = None, **overrides) -> Report:
    """Report of `bag_path`; with `out_dir`, writes report.csv, report.txt and the plots there.
    Keyword overrides set ReportOptions fields. Raises BagError when the bag cannot be read at
    all or holds nothing that can be compared."""
    opts = options or ReportOptions()
    for k, v in overrides.items():
        if not hasattr(opts, k):
            raise ValueError(f'unknown report option {k!r}')
        setattr(opts, k, v)
    if opts.sensor_window < 1:
        raise ValueError('sensor_window must be at least 1')
    with BagReader(bag_path, allow_truncated=True) as reader:
        ex = _Extract(reader, opts)
        rep = _build(ex, opts, str(bag_path))
        rep.truncated = reader.truncated
        rep.notes = list(reader.problems) + ex.notes + rep.notes
    if out_dir is not None:
        _write_outputs(rep, Path(out_dir), opts)
    return rep


def _build(ex: _Extract, opts: ReportOptions, bag: str) -> Report:
    est_t = ex.indexed('prb/contact_{i}/wrench')
    sen_t = ex.indexed('fixture_{i}/wrench')
    tru_t = ex.indexed('sim/contact_{i}/wrench')
    single = {k: ex.topic(k, ty) for k, ty in (
        ('prb/shape', PATH), ('prb/tip_pose', POSE_STAMPED), ('tracker/shape', PATH),
        ('tracker/tip_pose', POSE_STAMPED), ('sim/shape', PATH), ('sim/tip_pose', POSE_STAMPED),
        ('field', MAGNETIC_FIELD),
        ('experiment/frame', HEADER), ('experiment/dropped', HEADER))}
    coil_state = ex.topic('coil_state', STRING)
    wanted = list(est_t.values()) + list(sen_t.values()) + list(tru_t.values()) + [t for t in single.values() if t]
    if not [t for t in wanted if t not in (single['field'], single['experiment/frame'], single['experiment/dropped'])]:
        raise BagError(f'{bag} holds none of the topics a report compares (prb/contact_<i>/wrench, '
                       'fixture_<i>/wrench, sim/contact_<i>/wrench, prb/shape, tracker/shape, sim/shape, '
                       f'prb/tip_pose, tracker/tip_pose) in namespace {ex.ns or "/"}; it has: '
                       f'{", ".join(sorted(ex.reader.topics)) or "no topics"}')
    raw = ex.read(wanted + ([coil_state] if coil_state else []))
    est = {i: ex.vectors(t, raw[t], 'force') for i, t in est_t.items()}
    sen = {i: ex.vectors(t, raw[t], 'force', opts.sensor_sign, np.asarray(opts.sensor_rotations.get(i, np.eye(3))))
           for i, t in sen_t.items()}
    tru = {i: ex.vectors(t, raw[t], 'force', opts.truth_sign) for i, t in tru_t.items()}
    S = {k: (ex.shapes(t, raw[t]) if k.endswith('shape') else
             ex.vectors(t, raw[t], 'pose') if k.endswith('tip_pose') else
             ex.stamps(t, raw[t], header_is_msg=k.startswith('experiment/')))
         for k, t in single.items() if t}

    missing = []
    rep = Report(bag, ex.ns, '', 0)
    contacts = sorted(set(est) | set(sen) | set(tru))
    rep.contacts = contacts
    for i in contacts:
        for name, d in (('prb/contact_%d/wrench', est), ('fixture_%d/wrench', sen), ('sim/contact_%d/wrench', tru)):
            if i not in d or len(d[i]) == 0:
                missing.append(f'{name % i}: F{i} comparisons with it are not computed')
    for k, why in (('prb/shape', 'shape errors of the estimate'), ('tracker/shape', 'shape error vs tracker'),
                   ('sim/shape', 'comparisons with the true shape'), ('prb/tip_pose', 'tip errors'),
                   ('field', 'latency')):
        if k not in S or len(S[k]) == 0:
            missing.append(f'{k}: {why} not computed')

    # sample times
    frames = S.get('experiment/frame')
    dropped = S.get('experiment/dropped')
    rep.frames_dropped = [] if dropped is None else list(dropped.values)
    if frames is not None and len(frames):
        t, t_stamp = frames.log, frames.stamp
        steps = list(frames.values)
        if coil_state and raw[coil_state]:      # a frame counts only while the coils were commanding
            logs = np.asarray([lg for lg, _ in raw[coil_state]], dtype=np.int64)
            states = [m.data for _, m in raw[coil_state]]
            k_state = np.searchsorted(logs, t, side='right') - 1
            keep = np.array([k >= 0 and states[k].startswith('commanding') for k in k_state], dtype=bool)
            rep.frames_excluded = [steps[k] for k in np.flatnonzero(~keep)]
            t, t_stamp, steps = t[keep], t_stamp[keep], [s for s, ok in zip(steps, keep) if ok]
        rep.sampling = 'at each experiment/frame' + (
            f' ({len(rep.frames_dropped) + len(rep.frames_excluded)} left out: coils not commanding)'
            if rep.frames_dropped or rep.frames_excluded else '')
    else:
        base = next((s for s in ([est[i] for i in sorted(est)] + [S.get('prb/shape'), S.get('prb/tip_pose'),
                                                                   S.get('tracker/shape'), S.get('sim/shape')]
                                 + [sen[i] for i in sorted(sen)]) if s is not None and len(s)), None)
        if base is None:
            raise BagError(f'{bag}: the report topics are there but hold no usable message')
        t, t_stamp = base.log, None
        steps = [''] * len(t)
        rep.sampling = f'at every {base.topic} (no experiment/frame)'
        missing.append('experiment/frame: sampled at every estimate instead of at the settled steps')
    n = len(t)
    rep.n_samples = n
    age = None if opts.max_age is None else int(opts.max_age * 1e9)
    rows = [{'sample': k, 'step': steps[k], 'log_time_s': t[k] * 1e-9} for k in range(n)]

    # forces
    for i in contacts:
        if t_stamp is None:
            fe, ft = sample_latest(est.get(i), t, age), sample_latest(tru.get(i), t, age)
            fs = sample_mean(sen.get(i), t, opts.sensor_window, age)
        else:                # at frames: by the messages' own stamps (a recorder may log them late)
            fe = sample_latest(by_stamp(est.get(i)), t_stamp, age)
            ft = sample_latest(by_stamp(tru.get(i)), t_stamp, None)   # a truth holds until the next solve
            fs = sample_mean(by_stamp(sen.get(i)), t_stamp, opts.sensor_window, age)
        fe, fs, ft = fe * 1e3, fs * 1e3, ft * 1e3
        for a_i, a in enumerate(AXES):
            for k in range(n):
                rows[k][f'F{i}{a}_est_mN'] = fe[k, a_i]
                rows[k][f'F{i}{a}_sensor_mN'] = fs[k, a_i]
                rows[k][f'F{i}{a}_truth_mN'] = ft[k, a_i]
            if i in est and i in sen:
                rep.forces[(i, a, 'sensor')] = error_stats(fe[:, a_i] - fs[:, a_i])
            if i in est and i in tru:
                rep.forces[(i, a, 'truth')] = error_stats(fe[:, a_i] - ft[:, a_i])
            if i in sen and i in tru:
                rep.sensor_vs_truth[(i, a)] = error_stats(fs[:, a_i] - ft[:, a_i])

    # shapes (Eq. 29) and tip
    sh = {k: sample_shapes(S.get(k), t, age) for k in ('prb/shape', 'tracker/shape', 'sim/shape')}
    pairs = {'tracker': ('tracker/shape', 'prb/shape'), 'truth': ('sim/shape', 'prb/shape'),
             'tracker_vs_truth': ('sim/shape', 'tracker/shape')}
    for name, (meas, model) in pairs.items():
        if S.get(meas) is None or S.get(model) is None:
            continue
        sums, means = np.full(n, np.nan), np.full(n, np.nan)
        for k in range(n):
            a, b = sh[meas][k], sh[model][k]
            if a is not None and b is not None:
                try:
                    s_, m_ = shape_error(a, b, opts.shape_points)
                    sums[k], means[k] = s_ * 1e3, m_ * 1e3
                except ValueError as exc:
                    rep.notes.append(f'shape error {name} at sample {k}: {exc}')
        for k in range(n):
            rows[k][f'shape_err_{name}_sum_mm'] = sums[k]
            rows[k][f'shape_err_{name}_mean_mm'] = means[k]
        rep.shape[name] = (error_stats(sums), error_stats(means))
    tip_e = sample_latest(S.get('prb/tip_pose'), t, age)
    if S.get('tracker/tip_pose') is not None:
        tip_tr = sample_latest(S['tracker/tip_pose'], t, age)
    else:
        tip_tr = np.array([s[-1] if s is not None else [np.nan] * 3 for s in sh['tracker/shape']]).reshape(n, 3)
    if S.get('sim/tip_pose') is not None:
        tip_tru = sample_latest(S['sim/tip_pose'], t, age)
    else:
        tip_tru = np.array([s[-1] if s is not None else [np.nan] * 3 for s in sh['sim/shape']]).reshape(n, 3)
    if S.get('prb/tip_pose') is not None:
        for name, ref in (('tracker', tip_tr), ('truth', tip_tru)):
            d = np.linalg.norm(tip_e - ref, axis=1) * 1e3
            if np.any(np.isfinite(d)):
                rep.tip[name] = error_stats(d)
            for k in range(n):
                rows[k][f'tip_err_{name}_mm'] = d[k]

    # latency, over every estimate
    last = est[max(est)] if est else None
    lat = latencies(last, S.get('field'))
    if lat.size:
        ok = np.isfinite(lat)
        if np.any(ok):
            ms = lat[ok] * 1e3
            rep.latency_ms = error_stats(ms)
            rep.latency_median_ms = float(np.median(ms))
            rep.latency_p95_ms = float(np.percentile(ms, 95))
        if np.any(~ok):
            rep.notes.append(f'latency: {int(np.sum(~ok))} estimate(s) without a field of the same stamp before them')
        i_s = latest_index(last.log, t, age)
        for k in range(n):
            rows[k]['latency_ms'] = lat[i_s[k]] * 1e3 if i_s[k] >= 0 else math.nan
    rep.rows = rows
    rep.missing = missing
    return rep


# -- outputs --------------------------------------------------------------------------------------------
def _cell(v) -> str:
    """CSV text: numbers in full precision, missing values empty."""
    if isinstance(v, (float, np.floating)):
        return repr(float(v)) if np.isfinite(v) else ''
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    return str(v)


def _write_outputs(rep: Report, out: Path, opts: ReportOptions) -> None:
    out.mkdir(parents=True, exist_ok=True)
    cols = list(dict.fromkeys(k for r in rep.rows for k in r))
    csv_path = out / 'report.csv'
    with open(csv_path, 'w', newline='') as fh:
        w = csv.writer(fh)
        w.writerow(cols)
        for r in rep.rows:
            w.writerow([_cell(r.get(c, '')) for c in cols])
    rep.files['csv'] = str(csv_path)
    if opts.plots:
        rep.files.update(_plots(rep, out))
    txt = out / 'report.txt'
    rep.files['table'] = str(txt)
    txt.write_text(rep.table() + '\n')


def _plots(rep: Report, out: Path) -> dict:
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    files = {}
    contacts = rep.contacts
    if contacts and rep.rows:
        x = np.arange(len(rep.rows))
        fig, axs = plt.subplots(len(TABLE_AXES), len(contacts), figsize=(5.0 * len(contacts), 6.0),
                                squeeze=False, sharex=True)
        for c, i in enumerate(contacts):
            for r_, a in enumerate(TABLE_AXES):
                ax = axs[r_][c]
                for src, style, label in (('est', '-o', 'estimate'), ('sensor', 's', 'sensor'),
                                          ('truth', '--', 'truth')):
                    y = np.array([row.get(f'F{i}{a}_{src}_mN', np.nan) for row in rep.rows], dtype=float)
                    if np.any(np.isfinite(y)):
                        ax.plot(x, y, style, ms=3, lw=1.2, label=label, mfc='none' if src == 'sensor' else None)
                ax.set_title(f'F{i} {a}')
                ax.set_ylabel('force on manipulator, mN')
                ax.grid(alpha=0.3)
                if r_ == len(TABLE_AXES) - 1:
                    ax.set_xlabel('frame' if rep.sampling.startswith('at each experiment') else 'sample')
                ax.legend(fontsize=8)
        fig.suptitle('Reaction forces (cf. Fig. 7)')
        fig.tight_layout()
        p = out / 'forces.png'
        fig.savefig(p, dpi=110)
        plt.close(fig)
        files['forces_plot'] = str(p)
    series = [(k, lab) for k, lab in (('tracker', 'estimate vs tracker'), ('truth', 'estimate vs truth'),
                                      ('tracker_vs_truth', 'tracker vs truth')) if k in rep.shape]
    if series:
        fig, ax = plt.subplots(figsize=(6.0, 4.0))
        data = [np.array([r.get(f'shape_err_{k}_mean_mm', np.nan) for r in rep.rows], dtype=float) for k, _ in series]
        data = [d[np.isfinite(d)] for d in data]
        hi = max((d.max() for d in data if d.size), default=1.0)
        bins = np.linspace(0.0, hi * 1.05 if hi > 0 else 1.0, 21)
        for d, (_, lab) in zip(data, series):
            if d.size:
                ax.hist(d, bins=bins, alpha=0.55, label=f'{lab} (n = {d.size})')
        ax.set_xlabel('shape error per point (Eq. 29 / 25), mm')
        ax.set_ylabel('samples')
        ax.set_title('Shape error (cf. Fig. 8)')
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
        fig.tight_layout()
        p = out / 'shape_error.png'
        fig.savefig(p, dpi=110)
        plt.close(fig)
        files['shape_plot'] = str(p)
    return files
