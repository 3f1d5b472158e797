"""
Evaluation report of a bag: the demo's comparison table, CSV and plots (the paper's Figs. 7, 8).

The bag's topics are read here as series in prb_base (:mod:`prb_estimator.ros.bag.extract`:
read once, decoded only where the report samples them);
what is compared and how is :mod:`prb_estimator.core.evaluation.report`, the files written
:mod:`prb_estimator.core.evaluation.output`.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import yaml

from prb_estimator.core.bagfile.errors import BagError
from prb_estimator.core.bagfile.gaps import Gap, find_gaps
from prb_estimator.core.bagfile.topics import (HEADER, MAGNETIC_FIELD, PATH, POSE_STAMPED, STRING,
                                               resolve)
from prb_estimator.core.evaluation.output import write_outputs
from prb_estimator.core.evaluation.report import Report, ReportOptions, ReportSeries, evaluate
from prb_estimator.core.evaluation.sampling import Series
from prb_estimator.ros.bag.extract import BULKY_TYPES, BagIndex, BagTopics, bag_index

__all__ = ['Gap', 'Report', 'ReportOptions', 'gaps', 'report']

# the topics besides the contact wrenches: relative name → type
SINGLE_TOPICS = (('prb/shape', PATH), ('prb/tip_pose', POSE_STAMPED), ('tracker/shape', PATH),
                 ('tracker/tip_pose', POSE_STAMPED), ('sim/shape', PATH),
                 ('sim/tip_pose', POSE_STAMPED), ('field', MAGNETIC_FIELD),
                 ('experiment/frame', HEADER), ('experiment/dropped', HEADER))
# the simulated rig's latched parameter snapshot (what its truth was: realism ideal or lab)
SIM_PARAMETERS = 'sim_rig_node/parameters'


def report(bag_path, out_dir=None, options: ReportOptions | None = None,
           index: BagIndex | None = None, **overrides) -> Report:
    """
    Report on `bag_path`; with `out_dir`, write report.csv, report.txt and the plots there.

    Keyword overrides set ReportOptions fields. `index`: the bag's
    :class:`~prb_estimator.ros.bag.extract.BagIndex` (default: :func:`bag_index`'s, kept for
    the next report or coverage of the same bag). Raises BagError when the bag cannot be read at
    all or holds nothing that can be compared.
    """
    opts = options or ReportOptions()
    for k, v in overrides.items():
        if not hasattr(opts, k):
            raise ValueError(f'unknown report option {k!r}')
        setattr(opts, k, v)
    if opts.sensor_window < 1:
        raise ValueError('sensor_window must be at least 1')
    idx = index if index is not None else bag_index(bag_path)
    ex = BagTopics(idx, opts)
    rep = evaluate(_read_series(ex, opts, str(bag_path)), opts, str(bag_path), ex.ns)
    rep.truncated = idx.truncated
    rep.notes = idx.problems_of(ex.used) + ex.notes + rep.notes + gap_notes(idx)
    if out_dir is not None:
        write_outputs(rep, Path(out_dir), opts.plots)
    return rep


def gaps(index: BagIndex) -> tuple[list[Gap], int, int]:
    """
    Return the gaps of a bag (core/bagfile/gaps.py) with its first and last log time (ns).

    Over every topic of a known type but images and point clouds.
    """
    logs = {t: index.log(t) for t, info in index.topics.items()
            if t not in index.unknown_types and info.type not in BULKY_TYPES}
    logs = {t: v for t, v in logs.items() if len(v)}
    if not logs:
        return [], 0, 0
    start = min(int(v.min()) for v in logs.values())
    end = max(int(v.max()) for v in logs.values())
    return find_gaps(logs, end), start, end


def gap_notes(index: BagIndex) -> list[str]:
    """Return one note per gap of the bag: its start, end and the topics missing."""
    found, start, end = gaps(index)
    return [g.describe(start, end) for g in found]


def _read_series(ex: BagTopics, opts: ReportOptions, bag: str) -> ReportSeries:
    """Return the topics a report compares as series in prb_base (decoded where sampled)."""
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
                       f'{", ".join(sorted(ex.index.topics)) or "no topics"}')
    est = {i: ex.vectors(t, 'force') for i, t in est_t.items()}
    sen = {i: ex.vectors(t, 'force', opts.sensor_sign,
                         np.asarray(opts.sensor_rotations.get(i, np.eye(3))))
           for i, t in sen_t.items()}
    tru = {i: ex.vectors(t, 'force', opts.truth_sign) for i, t in tru_t.items()}
    S = {k: (ex.shapes(t) if k.endswith('shape') else
             ex.vectors(t, 'pose') if k.endswith('tip_pose') else
             ex.stamps(t))
         for k, t in single.items() if t}
    state = None
    if coil_state:
        ex.used.add(coil_state)
        msgs = ex.index.messages(coil_state)
        ok = [k for k in range(len(msgs)) if msgs.get(k) is not None]
        logs = ex.index.log(coil_state)[ok]
        state = Series(coil_state, logs, logs, [msgs.get(k).data for k in ok])
    return ReportSeries(est, sen, tru, S, state, _sim_parameters(ex))


def _sim_parameters(ex: BagTopics) -> dict | None:
    """
    Return sim_rig_node's parameters from its latched snapshot, None when the bag has none.

    The topic `sim_rig_node/parameters` (std_msgs/String, a params file
    ``{'/sim_rig_node': {'ros__parameters': {...}}}``) in the report's namespace, at the root, or
    in any namespace; its last message that parses.
    """
    names = [resolve(SIM_PARAMETERS, ex.ns), '/' + SIM_PARAMETERS]
    names += sorted(t for t in ex.index.topics if t.endswith('/' + SIM_PARAMETERS))
    topic = next((t for t in names if ex.index.type_of(t) == STRING), None)
    if topic is None:
        return None
    ex.used.add(topic)
    msgs = ex.index.messages(topic)
    for k in range(len(msgs) - 1, -1, -1):
        m = msgs.get(k)
        try:
            doc = yaml.safe_load(m.data) if m is not None else None
        except yaml.YAMLError:
            doc = None
        if isinstance(doc, dict):
            for section in doc.values():
                params = section.get('ros__parameters') if isinstance(section, dict) else None
                if isinstance(params, dict):
                    return params
    ex.notes.append(f'{topic}: no message holds a params file; the realism is not known')
    return None
