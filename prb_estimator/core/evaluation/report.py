"""
The evaluation report: estimates compared with the force sensors, the tracker and the truth.

Compared, at each sample (each `experiment/frame` message when the bag has them, else each
estimate):

- reaction forces, per axis: the estimate `prb/contact_<i>/wrench` (force the fixture exerts on
  the manipulator, prb_base) against the force sensor `fixture_<i>/wrench` (mean of the last
  `sensor_window` samples) and against the truth `sim/contact_<i>/wrench`, each at a frame the
  newest stamped at or before the frame's stamp (a recorder that logged a stream late does not
  put the previous step's values there): mean absolute error and RMS, mN. A K3D40 measures the
  force on the sensor, i.e. minus the force the fixture exerts on the manipulator, in its own
  frame: F_equiv = sensor_sign · R_i · f_sensor, with sensor_sign = −1 and R_i = I (the demo's
  sensor frames are parallel to prb_base) by default; the truth is taken as
  F_truth = truth_sign · f (truth_sign = +1: same convention as the estimate);
- shape error, Eq. (29) (`prb_estimator.core.model.shape.shape_error`: 25 points by arc length;
  per sample the sum of the point distances and their mean) of `prb/shape` against
  `tracker/shape` and against `sim/shape`, and of the tracker against the truth;
- tip error: `prb/tip_pose` against `tracker/tip_pose` (or the tracker shape's last point) and
  against `sim/tip_pose` (or the truth shape's last point);
- estimator latency: log time of the last contact wrench minus log time of the latest field
  with the same stamp received before it (all estimates, not only the samples).

Samples take the latest value (log time ≤ sample time) of each topic, if not older than
`max_age`. Whatever is missing is named in the report, which is partial then.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from prb_estimator.core.bagfile.errors import BagError
from prb_estimator.core.evaluation import output
from prb_estimator.core.evaluation.sampling import (Series, any_usable, by_stamp, latencies,
                                                    latest_index, sample_latest, sample_mean,
                                                    sample_shapes, usable)
from prb_estimator.core.evaluation.stats import ErrorStats, error_stats
from prb_estimator.core.model.shape import shape_error

AXES = 'xyz'
# why the demo left a step out (`experiment/dropped`, frame_id '<index>:<reason>'), and the
# reason of a plain '<index>' (a bag from before the reason was recorded)
DROP_REASONS = ('wait exceeded', 'coils not commanding', 'truth not settled')
NO_REASON = 'without a recorded reason'
# a marked step while coil_state said the coils were not commanding
EXCLUDED_REASON = 'marked while coil_state was not commanding'


@dataclass
class ReportOptions:
    namespace: str | None = None          # None: detected from the topics
    sensor_sign: float = -1.0             # F_equiv = sensor_sign · R_i · f_sensor
    sensor_rotations: dict = field(default_factory=dict)   # {i: R (3, 3) sensor frame → prb_base}
    truth_sign: float = 1.0
    sensor_window: int = 5                # sensor samples averaged per sample
    max_age: float = 1.0                  # s; older values count as missing
    # prb_base in world [x,y,z,qx,qy,qz,qw]
    base_pose: tuple = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0)
    shape_points: int = 25                # Eq. 29 resampling
    plots: bool = True


@dataclass
class ReportSeries:
    """The recorded series a report compares, in prb_base (forces N, positions m)."""

    estimates: dict       # {i: Series} prb/contact_<i>/wrench
    sensors: dict         # {i: Series} fixture_<i>/wrench, as F_equiv
    truths: dict          # {i: Series} sim/contact_<i>/wrench
    # by relative topic: prb|tracker|sim/shape and tip_pose, field, experiment/frame|dropped
    # (their values: the frame ids, the step names)
    topics: dict
    coil_state: Series | None = None      # values: the state strings
    # the simulated rig's parameters (sim_rig_node's `ros__parameters`), None: not a simulated lab
    sim_parameters: dict | None = None


@dataclass
class Report:
    bag: str
    namespace: str
    sampling: str
    n_samples: int
    contacts: list = field(default_factory=list)    # contact indices present
    rows: list = field(default_factory=list)        # one dict per sample (the CSV)
    # (contact i, axis, 'sensor'|'truth') → ErrorStats, mN
    forces: dict = field(default_factory=dict)
    sensor_vs_truth: dict = field(default_factory=dict)
    # 'tracker'|'truth'|'tracker_vs_truth' → (sum, mean) ErrorStats, mm
    shape: dict = field(default_factory=dict)
    tip: dict = field(default_factory=dict)         # 'tracker'|'truth' → ErrorStats, mm
    latency_ms: ErrorStats | None = None
    latency_p95_ms: float = math.nan
    latency_median_ms: float = math.nan
    missing: list = field(default_factory=list)
    notes: list = field(default_factory=list)
    files: dict = field(default_factory=dict)
    truncated: bool = False
    # steps the demo could not mark (experiment/dropped): their indices
    frames_dropped: list = field(default_factory=list)
    # marked steps while the coils were not commanding
    frames_excluded: list = field(default_factory=list)
    # reason → the steps left out for it (dropped by the demo, then excluded here), in order
    left_out: dict = field(default_factory=dict)
    # the simulated lab's realism ('ideal', 'lab'; '': not a simulated lab) and what it means
    # (prb_estimator.core.sim.realism IDEAL_LABEL, LAB_LABEL)
    realism: str = ''
    realism_label: str = ''

    @property
    def partial(self) -> bool:
        return bool(self.missing) or self.truncated

    def summary(self) -> dict:
        """Return the numbers as a JSON-friendly dict (NaN → None): forces mN, shapes, tips mm."""
        return output.summary(self)

    def table(self) -> str:
        """Return the report as the text table the demo prints."""
        return output.table(self)


def evaluate(data: ReportSeries, opts: ReportOptions, bag: str, namespace: str) -> Report:
    """
    Compare the estimates of `data` with the sensors, the tracker and the truth.

    Raises BagError when no series holds a usable message.
    """
    est, sen, tru, S = data.estimates, data.sensors, data.truths, data.topics
    missing = []
    rep = Report(bag, namespace, '', 0)
    contacts = sorted(set(est) | set(sen) | set(tru))
    rep.contacts = contacts
    for i in contacts:
        for name, d in (('prb/contact_%d/wrench', est), ('fixture_%d/wrench', sen),
                        ('sim/contact_%d/wrench', tru)):
            if not any_usable(d.get(i)):
                missing.append(f'{name % i}: F{i} comparisons with it are not computed')
    for k, why in (('prb/shape', 'shape errors of the estimate'),
                   ('tracker/shape', 'shape error vs tracker'),
                   ('sim/shape', 'comparisons with the true shape'),
                   ('prb/tip_pose', 'tip errors'), ('field', 'latency')):
        if not any_usable(S.get(k)):
            missing.append(f'{k}: {why} not computed')
    rep.realism = str((data.sim_parameters or {}).get('realism', ''))
    rep.realism_label = realism_label(data.sim_parameters)

    # sample times
    frames = S.get('experiment/frame')
    dropped = S.get('experiment/dropped')
    rep.frames_dropped, rep.left_out = dropped_steps([] if dropped is None else dropped.values)
    if frames is not None and len(frames):
        t, t_stamp = frames.log, frames.stamp
        steps = list(frames.values)
        coil_state = data.coil_state
        if coil_state is not None and len(coil_state):
            # a frame counts only while the coils were commanding
            states = coil_state.values
            k_state = np.searchsorted(coil_state.log, t, side='right') - 1
            keep = np.array([k >= 0 and states[k].startswith('commanding') for k in k_state],
                            dtype=bool)
            rep.frames_excluded = [steps[k] for k in np.flatnonzero(~keep)]
            t, t_stamp, steps = t[keep], t_stamp[keep], [s for s, ok in zip(steps, keep) if ok]
        if rep.frames_excluded:
            rep.left_out[EXCLUDED_REASON] = list(rep.frames_excluded)
        n_out = len(rep.frames_dropped) + len(rep.frames_excluded)
        rep.sampling = 'at each experiment/frame' + (
            f' ({n_out} left out: '
            + ', '.join(f'{len(v)} {k}' for k, v in rep.left_out.items()) + ')' if n_out else '')
    else:
        candidates = ([est[i] for i in sorted(est)]
                      + [S.get('prb/shape'), S.get('prb/tip_pose'), S.get('tracker/shape'),
                         S.get('sim/shape')]
                      + [sen[i] for i in sorted(sen)])
        base = next((usable(s) for s in candidates if any_usable(s)), None)
        if base is None:
            raise BagError(f'{bag}: the report topics are there but hold no usable message')
        t, t_stamp = base.log, None
        steps = [''] * len(t)
        rep.sampling = f'at every {base.topic} (no experiment/frame)'
        missing.append('experiment/frame: sampled at every estimate instead of at the settled '
                       'steps')
    n = len(t)
    rep.n_samples = n
    age = None if opts.max_age is None else int(opts.max_age * 1e9)
    rows = [{'sample': k, 'step': steps[k], 'log_time_s': t[k] * 1e-9} for k in range(n)]

    def at_samples(sample, s, truth: bool = False):
        """
        Return `sample`(series, times, max age) at the samples.

        At frames by the messages' own stamps (a recorder may log a mark late, after the next
        step's messages), where a truth holds until the next solve; else by log time.
        """
        if t_stamp is None:
            return sample(s, t, age)
        return sample(by_stamp(s), t_stamp, None if truth else age)

    def sensor_mean(s, times, max_age):
        return sample_mean(s, times, opts.sensor_window, max_age)

    # forces
    for i in contacts:
        fe = at_samples(sample_latest, est.get(i))
        ft = at_samples(sample_latest, tru.get(i), truth=True)
        fs = at_samples(sensor_mean, sen.get(i))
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
    sh = {k: at_samples(sample_shapes, S.get(k), truth=k.startswith('sim/'))
          for k in ('prb/shape', 'tracker/shape', 'sim/shape')}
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
    tip_e = at_samples(sample_latest, S.get('prb/tip_pose'))
    if S.get('tracker/tip_pose') is not None:
        tip_tr = at_samples(sample_latest, S['tracker/tip_pose'])
    else:
        tip_tr = _last_points(sh['tracker/shape'], n)
    if S.get('sim/tip_pose') is not None:
        tip_tru = at_samples(sample_latest, S['sim/tip_pose'], truth=True)
    else:
        tip_tru = _last_points(sh['sim/shape'], n)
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
            rep.notes.append(f'latency: {int(np.sum(~ok))} estimate(s) without a field of the '
                             'same stamp before them')
        i_s = latest_index(last.log, t, age)
        for k in range(n):
            rows[k]['latency_ms'] = lat[i_s[k]] * 1e3 if i_s[k] >= 0 else math.nan
    rep.rows = rows
    rep.missing = missing
    return rep


def dropped_steps(frame_ids) -> tuple[list, dict]:
    """
    Return (step indices, {reason: step indices}) of the `experiment/dropped` frame ids.

    A frame id is '<index>:<reason>', or a plain '<index>' (reason not recorded). The reasons come
    in the order of DROP_REASONS, then any other reason as first seen, then NO_REASON.
    """
    steps, by = [], {}
    for fid in frame_ids:
        index, sep, reason = str(fid).partition(':')
        index, reason = index.strip(), reason.strip()
        steps.append(index)
        by.setdefault(reason if sep and reason else NO_REASON, []).append(index)
    others = [r for r in by if r not in DROP_REASONS and r != NO_REASON]
    order = [r for r in DROP_REASONS if r in by] + others + [r for r in (NO_REASON,) if r in by]
    return steps, {r: by[r] for r in order}


def realism_label(params: dict | None) -> str:
    """
    Return what the simulated truth was from sim_rig_node's parameters ('' without them).

    `realism` 'ideal': the estimator's own model (model-form error only); 'lab': drawn from
    `realism_seed` within the lab's uncertainties.
    """
    from prb_estimator.core.sim.realism import IDEAL_LABEL, LAB_LABEL
    if not params:
        return ''
    realism = params.get('realism')
    if realism == 'ideal':
        return IDEAL_LABEL
    if realism == 'lab':
        return LAB_LABEL.format(seed=params.get('realism_seed', '?'))
    return f'realism {realism!r}' if realism is not None else ''


def _last_points(shapes: list, n: int) -> np.ndarray:
    """Return the (n, 3) last point of each sampled shape (NaN where none)."""
    return np.array([s[-1] if s is not None else [np.nan] * 3 for s in shapes]).reshape(n, 3)
