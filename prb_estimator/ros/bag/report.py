"""
Evaluation report of a bag: the demo's comparison table, CSV and plots (the paper's Figs. 7, 8).

The bag's topics are read here as series in prb_base (:mod:`prb_estimator.ros.bag.extract`);
what is compared and how is :mod:`prb_estimator.core.evaluation.report`, the files written
:mod:`prb_estimator.core.evaluation.output`.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from prb_estimator.core.bagfile.errors import BagError
from prb_estimator.core.bagfile.topics import HEADER, MAGNETIC_FIELD, PATH, POSE_STAMPED, STRING
from prb_estimator.core.evaluation.output import write_outputs
from prb_estimator.core.evaluation.report import Report, ReportOptions, ReportSeries, evaluate
from prb_estimator.core.evaluation.sampling import Series
from prb_estimator.ros.bag.extract import BagTopics
from prb_estimator.ros.bag.reader import BagReader

__all__ = ['Report', 'ReportOptions', 'report']

# the topics besides the contact wrenches: relative name → type
SINGLE_TOPICS = (('prb/shape', PATH), ('prb/tip_pose', POSE_STAMPED), ('tracker/shape', PATH),
                 ('tracker/tip_pose', POSE_STAMPED), ('sim/shape', PATH),
                 ('sim/tip_pose', POSE_STAMPED), ('field', MAGNETIC_FIELD),
                 ('experiment/frame', HEADER), ('experiment/dropped', HEADER))


def report(bag_path, out_dir=None, options: ReportOptions | None = None, **overrides) -> Report:
    """
    Report on `bag_path`; with `out_dir`, write report.csv, report.txt and the plots there.

    Keyword overrides set ReportOptions fields. Raises BagError when the bag cannot be read at
    all or holds nothing that can be compared.
    """
    opts = options or ReportOptions()
    for k, v in overrides.items():
        if not hasattr(opts, k):
            raise ValueError(f'unknown report option {k!r}')
        setattr(opts, k, v)
    if opts.sensor_window < 1:
        raise ValueError('sensor_window must be at least 1')
    with BagReader(bag_path, allow_truncated=True) as reader:
        ex = BagTopics(reader, opts)
        rep = evaluate(_read_series(ex, opts, str(bag_path)), opts, str(bag_path), ex.ns)
        rep.truncated = reader.truncated
        rep.notes = list(reader.problems) + ex.notes + rep.notes
    if out_dir is not None:
        write_outputs(rep, Path(out_dir), opts.plots)
    return rep


def _read_series(ex: BagTopics, opts: ReportOptions, bag: str) -> ReportSeries:
    """Read the topics a report compares as series in prb_base."""
    est_t = ex.indexed('prb/contact_{i}/wrench')
    sen_t = ex.indexed('fixture_{i}/wrench')
    tru_t = ex.indexed('sim/contact_{i}/wrench')
    single = {k: ex.topic(k, ty) for k, ty in SINGLE_TOPICS}
    coil_state = ex.topic('coil_state', STRING)
    wanted = (list(est_t.values()) + list(sen_t.values()) + list(tru_t.values())
              + [t for t in single.values() if t])
    marks = (single['field'], single['experiment/frame'], single['experiment/dropped'])
    if not [t for t in wanted if t not in marks]:
        raise BagError(f'{bag} holds none of the topics a report compares '
                       '(prb/contact_<i>/wrench, fixture_<i>/wrench, sim/contact_<i>/wrench, '
                       'prb/shape, tracker/shape, sim/shape, prb/tip_pose, tracker/tip_pose) in '
                       f'namespace {ex.ns or "/"}; it has: '
                       f'{", ".join(sorted(ex.reader.topics)) or "no topics"}')
    raw = ex.read(wanted + ([coil_state] if coil_state else []))
    est = {i: ex.vectors(t, raw[t], 'force') for i, t in est_t.items()}
    sen = {i: ex.vectors(t, raw[t], 'force', opts.sensor_sign,
                         np.asarray(opts.sensor_rotations.get(i, np.eye(3))))
           for i, t in sen_t.items()}
    tru = {i: ex.vectors(t, raw[t], 'force', opts.truth_sign) for i, t in tru_t.items()}
    S = {k: (ex.shapes(t, raw[t]) if k.endswith('shape') else
             ex.vectors(t, raw[t], 'pose') if k.endswith('tip_pose') else
             ex.stamps(t, raw[t], header_is_msg=k.startswith('experiment/')))
         for k, t in single.items() if t}
    state = None
    if coil_state:
        logs = np.asarray([lg for lg, _ in raw[coil_state]], dtype=np.int64)
        state = Series(coil_state, logs, logs, [m.data for _, m in raw[coil_state]])
    return ReportSeries(est, sen, tru, S, state)
