"""
`prb demo --scenario contact`: contacts of unknown location in the simulated lab.

The lab graph of the paper demo without fixtures or force sensors: sim_rig_node with rings placed
from the seed that the estimator is not told about (prb_estimator.core.sim.obstacle_layout), the
coil node, the tracker and estimator_node searching every tracked shape for up to
`MAX_CONTACTS` contacts anywhere along the tube (`mode: tracked_shape`, `max_contacts`). The
conductor (prb_estimator.lab.demo) runs the contact field sequence
(:func:`~prb_estimator.core.sim.obstacle_layout.contact_sequence`) and marks each step once the
truth has settled and the estimator has searched that many tracked shapes of the settled state.

The report (:func:`report`) reads the bag. Per marked step, the `contact_search.confirm_frames`-th
shape searched of an image taken after the step settled (the first search of the settled state
that can report a contact of it): the truth's contacts (`sim/obstacle_contact_<j>/*` of the state
the image shows), the estimator's found slots of that search (`prb/found_<i>/*`), matched by arc
length; the same frame estimated offline with the truth's contact locations given; the live
figures (searched shapes per second against tracked shapes per second, the search time).
"""
from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np

# the estimator's search (estimator_node parameters over its shipped config file)
MAX_CONTACTS = 2
ESTIMATOR_PARAMS = {'mode': 'tracked_shape', 'max_contacts': MAX_CONTACTS,
                    'contact_arc_lengths': []}


def _confirm_frames() -> int:
    from prb_estimator.core.parameters.estimator_node import SCHEMA
    return int({**SCHEMA.defaults(), **ESTIMATOR_PARAMS}['contact_search.confirm_frames'])


# the searched shapes after which the node reports a contact (its onset): a step is marked, and
# evaluated, at the first search of the settled state that can report one
CONFIRM_FRAMES = _confirm_frames()
# the truth's obstacle contacts published (sim_rig_node `obstacle_slots`); the recorder subscribes
# ahead to this many slots of every indexed topic
SLOTS = 4
# T: the contact sequence's field magnitude, the one the rig's layout is sized for
# (`obstacle_field`). Below the layout's default 8 mT: without fixtures the free tube swings its
# tip some 20 mm off the coils' centre, where 8 mT across it needs the coils' full 20 A
FIELD = 0.006
# s: a step's deadline (--max-wait): the rig's solve with obstacles can take tenths of a second on
# two cores beside the lab graph, and each re-aim of the coil node at the moved tip asks for
# another
MAX_WAIT = 20.0
# share of the steps over which the field rises at the start (and falls at the end), as in the
# sequence the rig's layout is placed for (12 of 120)
RAMP_SHARE = 0.1
# m: a found contact within this arc length of a truth contact is that contact
MATCH_TOL = 0.010
# the coverage: an error inside this many stated sigmas (per component, or of the arc length)
COVERAGE_SIGMAS = 2.0
# the default steps: a few minutes on two cores (each step waits for the rig's obstacle solve)
DEFAULT_STEPS = 48


# the coil node's aim follows the tracked tip 0.3 of the way per pose: under the sequence's zero
# force command the free tube makes aiming at each pose an unstable fixed-point iteration
# (prb_estimator.core.coils.aim), which swings the currents by amperes at the camera rate; and
# stays once within 0.3 mm and 0.02 rad of it: every change of the currents has the rig solve
# again, and a frame taken meanwhile waits for that solve (`camera_stamp: state`): a tighter
# deadband keeps the rig solving, and its frames late, through more of a step
COIL_PARAMS = {'tip_pose_gain': 0.3, 'tip_pose_deadband': 3e-4, 'tip_direction_deadband': 0.02}


def sim_params(opts) -> dict:
    """
    Return sim_rig_node's parameters of the scenario: rings placed from the seed.

    Its frames stamped when taken and showing the state of that moment (`camera_stamp: state`):
    the rig solves the tube against the rings after each change of the currents, and a frame of
    the state before the newest currents, stamped when rendered, would pair a shape with the
    field of another state.
    """
    return {'obstacles': 'rings', 'obstacle_seed': int(opts.seed), 'obstacle_field': FIELD,
            'obstacle_slots': SLOTS, 'camera_stamp': 'state'}


def min_steps() -> int:
    """Return the fewest steps of the contact sequence (two ramp steps and two at full field)."""
    return 6


def sequence(opts) -> list:
    """Return the contact field sequence of `opts.steps` steps (the layout's, resampled)."""
    from prb_estimator.core.sim.obstacle_layout import contact_sequence
    n = int(opts.steps)
    ramp = max(1, min(round(RAMP_SHARE * n), (n - 2) // 2))
    return contact_sequence(n, b=FIELD, ramp=ramp)


# -- reading the bag --------------------------------------------------------------------------
def _stamp_ns(header) -> int:
    return int(header.stamp.sec) * 1_000_000_000 + int(header.stamp.nanosec)


@dataclasses.dataclass
class _Bag:
    """What the report reads of the bag, by stamp."""

    records: list          # estimate_inputs records, PUBLISHED, in the node's order
    shapes: dict           # tracked shape stamp → (points (n, 3), frame)
    found: dict            # field stamp → [slot dicts] (one search)
    found_log: dict        # field stamp → log ns of its slot 1 state
    truth: dict            # truth stamp → [contact dicts]
    truth_stamps: np.ndarray
    diagnostics: list      # (log ns, {key: value}) of the estimator's status
    marks: dict            # step → mark stamp ns


def _read(bag, max_contacts: int) -> _Bag:
    from msg_adapters import estimate_inputs, geometry as geo
    from prb_estimator.ros.bag.reader import BagReader
    found_t = [f'/prb/found_{i}/{k}' for i in range(1, max_contacts + 1)
               for k in ('state', 'arc_length', 'wrench', 'point', 'force_covariance')]
    truth_t = [f'/sim/obstacle_contact_{j}/{k}' for j in range(1, SLOTS + 1)
               for k in ('arc_length', 'wrench', 'point')]
    topics = ['/prb/estimate_inputs', '/tracker/shape', '/diagnostics', '/experiment/frame',
              *found_t, *truth_t]
    records, shapes, marks, diags = [], {}, {}, []
    found, found_log, truth = {}, {}, {}
    cov_queue = {i: [] for i in range(1, max_contacts + 1)}
    wrench_order = {i: [] for i in range(1, max_contacts + 1)}
    with BagReader(bag, allow_truncated=True) as r:
        for topic, msg, log_ns in r.messages([t for t in topics if t in r.topics]):
            if topic == '/prb/estimate_inputs':
                rec = estimate_inputs.from_msg(msg)
                if rec is not None and rec.outcome == estimate_inputs.PUBLISHED:
                    records.append(rec)
            elif topic == '/tracker/shape':
                shapes[_stamp_ns(msg.header)] = (geo.path_to_np(msg)[0],
                                                 msg.header.frame_id)
            elif topic == '/experiment/frame':
                marks[int(msg.frame_id)] = _stamp_ns(msg)
            elif topic == '/diagnostics':
                for st in msg.status:
                    kv = {v.key: v.value for v in st.values}
                    if 'contact_search_ms_mean' in kv:
                        diags.append((log_ns, kv))
            elif topic.startswith('/prb/found_'):
                i, kind = int(topic.split('/')[2].split('_')[1]), topic.split('/')[3]
                if kind == 'force_covariance':       # (no header: the k-th of its wrenches)
                    cov_queue[i].append(np.asarray(msg.data, float).reshape(3, 3))
                    continue
                st = _stamp_ns(msg.header)
                slots = found.setdefault(st, {})
                d = slots.setdefault(i, {'slot': i})
                if kind == 'state':
                    d['track'], d['new'], d['frames'] = int(msg.vector.x), int(msg.vector.y), \
                        int(msg.vector.z)
                    if i == 1:
                        found_log[st] = log_ns
                elif kind == 'arc_length':
                    d['s'], d['s_sigma'], d['evidence'] = (msg.vector.x, msg.vector.y,
                                                           msg.vector.z)
                elif kind == 'wrench':
                    d['force'] = geo.wrench_to_np(msg)[0]
                    wrench_order[i].append(st)
                elif kind == 'point':
                    d['point'] = geo.vector3_to_np(msg.point)
            else:
                j, kind = int(topic.split('/')[2].rsplit('_', 1)[1]), topic.split('/')[3]
                d = truth.setdefault(_stamp_ns(msg.header), {}).setdefault(j, {})
                if kind == 'arc_length':
                    d['s'], d['held'] = msg.vector.x, msg.vector.z > 0.5
                elif kind == 'wrench':
                    d['force'] = geo.wrench_to_np(msg)[0]
                else:
                    d['point'] = geo.vector3_to_np(msg.point)
    for i, stamps in wrench_order.items():
        for st, cov in zip(stamps, cov_queue[i]):
            found[st][i]['cov'] = cov
    found = {st: [d for _, d in sorted(v.items())] for st, v in found.items()}
    truth = {st: [d for _, d in sorted(v.items()) if d.get('held')] for st, v in truth.items()
             if all('s' in d and 'force' in d for d in v.values())}
    return _Bag(records, shapes, found, found_log, truth, np.array(sorted(truth), np.int64),
                diags, marks)


# -- the offline estimator (the node's own settings) ------------------------------------------
class _Offline:
    """The estimator's search objects, made from the graph's estimator_node parameters."""

    def __init__(self, graph):
        from prb_estimator.core.estimation.contact_search import ContactSearchEstimator
        from prb_estimator.core.estimation.modes import ContactSearchMode
        from prb_estimator.core.estimation.settings import settings_from_values
        spec = next(s for s in graph if s.executable == 'estimator_node')
        self.settings = settings_from_values(spec.values())
        # the mode the node runs: its sigmas, registration and search settings
        self.mode = ContactSearchMode(self.settings)
        self.search = self.mode.finder.search
        config = dataclasses.replace(self.settings.config, contact_arc_lengths=())
        # the same search with the contacts' locations given: no contact counted or searched
        self.given = ContactSearchEstimator(config, max_contacts=0, options=self.settings.options,
                                            **ContactSearchMode.search_settings(self.settings))

    def measurements(self, rec, points, frame):
        base = self.settings.base
        B = base.vector_to_base(rec.field, rec.frame or 'world')
        G = base.gradient_to_base(rec.gradient, rec.frame or 'world')
        return self.mode.measurements(B, G, base.point_to_base(points, frame or 'world'))

    def known(self, arcs) -> list:
        """Return truth arc lengths as the given estimator takes them (inside its bounds)."""
        lo, hi = self.given.bounds
        out = []
        for s in sorted(arcs):
            s = float(np.clip(s, lo, hi))
            if out and s - out[-1] < self.given.min_separation:
                s = out[-1] + self.given.min_separation
            out.append(s)
        return out


# -- the evaluation ---------------------------------------------------------------------------
def _match(truth: list, found: list, tol: float) -> list:
    """Return [(truth index, found index)] paired by nearest arc length within `tol` (greedy)."""
    pairs = sorted((abs(t['s'] - f['s']), a, b) for a, t in enumerate(truth)
                   for b, f in enumerate(found) if abs(t['s'] - f['s']) <= tol)
    used_t, used_f, out = set(), set(), []
    for _, a, b in pairs:
        if a not in used_t and b not in used_f:
            used_t.add(a)
            used_f.add(b)
            out.append((a, b))
    return sorted(out)


def _inside(err, cov) -> list:
    """Return per component whether |err_i| ≤ 2σ_i (σ_i² the covariance's diagonal)."""
    sig = np.sqrt(np.clip(np.diag(np.asarray(cov, float)), 0.0, None))
    return [bool(abs(e) <= COVERAGE_SIGMAS * s) for e, s in zip(err, sig)]


def _frame(idx: int, settled: int, bag: _Bag, off: _Offline) -> dict | None:
    """Return the evaluation of one marked step, or None when no search of it is in the bag."""
    searched = [r for r in bag.records if r.tracked_shape_stamp_ns is not None
                and r.tracked_shape_stamp_ns >= settled and r.field_stamp_ns in bag.found
                and r.tracked_shape_stamp_ns in bag.shapes]
    if len(searched) < CONFIRM_FRAMES:
        return None
    rec = searched[CONFIRM_FRAMES - 1]
    shape_ns = rec.tracked_shape_stamp_ns
    k = int(np.searchsorted(bag.truth_stamps, shape_ns, side='right')) - 1
    if k < 0:
        return None
    truth = [dict(d) for d in bag.truth[int(bag.truth_stamps[k])]]
    found = [d for d in bag.found[rec.field_stamp_ns] if d.get('track', 0) > 0]
    points, frame = bag.shapes[shape_ns]
    meas = off.measurements(rec, points, frame)
    limit = off.search.detection_limit(meas)
    for t in truth:
        t['limit'] = float(limit(t['s']))
        t['detectable'] = bool(np.linalg.norm(t['force']) >= t['limit'])
    pairs = _match(truth, found, MATCH_TOL)
    matched_t, matched_f = {a for a, _ in pairs}, {b for _, b in pairs}
    missed = [a for a, t in enumerate(truth) if a not in matched_t and t['detectable']]
    false = [b for b in range(len(found)) if b not in matched_f]
    errors = []
    for a, b in pairs:
        t, f = truth[a], found[b]
        dF = np.asarray(f['force']) - np.asarray(t['force'])
        cov = f.get('cov', np.full((3, 3), np.nan))
        errors.append({'truth': a, 'slot': f['slot'], 'arc_error': f['s'] - t['s'],
                       'arc_sigma': f['s_sigma'],
                       'arc_inside': bool(abs(f['s'] - t['s']) <= COVERAGE_SIGMAS * f['s_sigma']),
                       'force_error': dF.tolist(), 'force_inside': _inside(dF, cov)})
    given = []
    if truth:
        res = off.given.estimate(meas, known=off.known([t['s'] for t in truth]))
        by_s = sorted(range(len(truth)), key=lambda a: truth[a]['s'])
        for a, kc in zip(by_s, res.known):
            dF = np.asarray(kc.force) - np.asarray(truth[a]['force'])
            given.append({'truth': a, 'force': kc.force.tolist(), 'force_error': dF.tolist(),
                          'force_sigma': np.sqrt(np.diag(kc.force_covariance)).tolist(),
                          'force_inside': _inside(dF, kc.force_covariance)})
    return {'index': idx, 'settled_ns': int(settled), 'shape_stamp_ns': int(shape_ns),
            'field_stamp_ns': int(rec.field_stamp_ns),
            'truth': [{'arc_length': t['s'], 'point': np.asarray(t['point']).tolist(),
                       'force': np.asarray(t['force']).tolist(), 'detection_limit': t['limit'],
                       'detectable': t['detectable']} for t in truth],
            'found': [{'slot': f['slot'], 'track': f['track'], 'arc_length': f['s'],
                       'arc_length_sigma': f['s_sigma'], 'evidence': f['evidence'],
                       'force': np.asarray(f['force']).tolist(),
                       'force_sigma': np.sqrt(np.clip(np.diag(f.get(
                           'cov', np.full((3, 3), np.nan))), 0, None)).tolist(),
                       'point': np.asarray(f.get('point', np.zeros(3))).tolist()}
                      for f in found],
            'matches': errors, 'missed': missed, 'false_alarms': false,
            'right_count': not missed and not false, 'given': given}


def _mean(x):
    return float(np.mean(x)) if len(x) else None


def _summary(frames: list, live: dict, n_marked: int) -> dict:
    m = [e for f in frames for e in f['matches']]
    g = [e for f in frames for e in f['given']]
    truth = [t for f in frames for t in f['truth']]
    return {
        'marked': n_marked, 'frames': len(frames),
        'frames_with_contact': sum(1 for f in frames if f['truth']),
        'frames_free': sum(1 for f in frames if not f['truth']),
        'truth_contacts': len(truth),
        'detectable_contacts': sum(t['detectable'] for t in truth),
        'below_limit_contacts': sum(not t['detectable'] for t in truth),
        'right_count_fraction': _mean([f['right_count'] for f in frames]),
        'matched': len(m), 'missed': sum(len(f['missed']) for f in frames),
        'false_alarms': sum(len(f['false_alarms']) for f in frames),
        'arc_error_mm': _mean([abs(e['arc_error']) * 1e3 for e in m]),
        'arc_bias_mm': _mean([e['arc_error'] * 1e3 for e in m]),
        'arc_inside_2sigma': _mean([e['arc_inside'] for e in m]),
        'force_error_mN': _mean([np.linalg.norm(e['force_error']) * 1e3 for e in m]),
        'force_inside_2sigma': _mean([x for e in m for x in e['force_inside']]),
        'given': {'contacts': len(g),
                  'force_error_mN': _mean([np.linalg.norm(e['force_error']) * 1e3 for e in g]),
                  'force_inside_2sigma': _mean([x for e in g for x in e['force_inside']]),
                  'force_error_matched_mN': _mean([
                      np.linalg.norm(e['force_error']) * 1e3 for f in frames for e in f['given']
                      if e['truth'] in {x['truth'] for x in f['matches']}])},
        'live': live, 'match_tol_mm': MATCH_TOL * 1e3,
        'coverage': 'per component: |error| <= 2 sigma (the diagonal of the stated covariance)',
    }


def _live(bag_path, bag: _Bag, window_ns) -> dict:
    """Return searched and tracked shapes per second over the steps, and the search times."""
    from prb_estimator.ros.bag.reader import BagReader
    out = {'window_s': None, 'searched_hz': None, 'tracked_hz': None,
           'search_ms_mean': None, 'search_ms_max': None, 'result_after_field_ms': None}
    if window_ns is None:
        return out
    lo, hi = window_ns
    span = (hi - lo) / 1e9
    logs = {'/prb/found_1/state': [], '/tracker/shape': []}
    with BagReader(bag_path, allow_truncated=True) as r:
        for topic, _, log_ns, _ in r.raw([t for t in logs if t in r.topics]):
            logs[topic].append(log_ns)
    count = {t: int(np.count_nonzero((np.asarray(v, np.int64) >= lo)
                                     & (np.asarray(v, np.int64) <= hi))) for t, v in logs.items()}
    out.update(window_s=span, searched_hz=count['/prb/found_1/state'] / span if span > 0 else None,
               tracked_hz=count['/tracker/shape'] / span if span > 0 else None)
    inside = [kv for t, kv in bag.diagnostics if lo <= t <= hi]
    if inside:
        kv = inside[-1]         # the node's running mean and max (its last 1000 searches)
        out['search_ms_mean'] = float(kv['contact_search_ms_mean'])
        out['search_ms_max'] = float(kv['contact_search_ms_max'])
    # from the bag's stamps: a search's result (logged) after the field it came with (stamp)
    lat = [(log - st) / 1e6 for st, log in bag.found_log.items() if lo <= st <= hi]
    if lat:
        out['result_after_field_ms'] = {'median': float(np.median(lat)),
                                        'p95': float(np.percentile(lat, 95)),
                                        'max': float(np.max(lat)), 'n': len(lat)}
    return out


class ContactReport:
    """The contact scenario's report: summary() for summary.json, table() for report.txt."""

    def __init__(self, frames: list, summary: dict):
        self.frames, self._summary = frames, summary

    def summary(self) -> dict:
        return {'contact': self._summary}

    def table(self) -> str:
        s, g, live = self._summary, self._summary['given'], self._summary['live']

        def f(v, fmt='.1f'):
            return '—' if v is None else format(v, fmt)

        def pct(v):
            return '—' if v is None else f'{100 * v:.0f} %'
        lines = [
            'Contacts of unknown location: the estimator\'s found contacts against the truth\'s',
            f'frames: {s["frames"]} of {s["marked"]} marked steps (at searched shape no. '
            f'{CONFIRM_FRAMES} of images after each step settled); truth: '
            f'{s["frames_with_contact"]} with contact, {s["frames_free"]} free; '
            f'{s["truth_contacts"]} contacts, '
            f'{s["below_limit_contacts"]} of them below the detection limit at their arc length',
            '(the limit: ContactSearchEstimator.detection_limit of that frame\'s tracked shape '
            'and field, the definition the estimator uses: the force found with 95 % power)',
            '',
            f'{"":34} {"found (searched)":>18} {"locations given":>16}',
            f'{"right count per frame":34} {pct(s["right_count_fraction"]):>18} {"—":>16}',
            f'{"  matched / missed / false alarms":34} '
            f'{s["matched"]:>6d} /{s["missed"]:>3d} /{s["false_alarms"]:>3d}    {"—":>16}',
            f'{"arc-length error, mean |·| (mm)":34} {f(s["arc_error_mm"], ".2f"):>18} '
            f'{"(given)":>16}',
            f'{"  mean signed (mm)":34} {f(s["arc_bias_mm"], ".2f"):>18} {"":>16}',
            f'{"  inside 2σ":34} {pct(s["arc_inside_2sigma"]):>18} {"":>16}',
            f'{"force error, mean |ΔF| (mN)":34} {f(s["force_error_mN"]):>18} '
            f'{f(g["force_error_mN"]):>16}',
            f'{"  of the matched contacts (mN)":34} {f(s["force_error_mN"]):>18} '
            f'{f(g["force_error_matched_mN"]):>16}',
            f'{"  inside 2σ (per component)":34} {pct(s["force_inside_2sigma"]):>18} '
            f'{pct(g["force_inside_2sigma"]):>16}',
            f'(matched: within {s["match_tol_mm"]:.0f} mm of arc length; a truth contact below '
            'the limit and not found counts as a right count; locations given: every truth '
            'contact, its arc length held, offline on the same tracked shape and field input)',
            '',
            f'live over the {f(live["window_s"], ".0f")} s of the steps: searched shapes '
            f'{f(live["searched_hz"])}/s, tracked shapes {f(live["tracked_hz"])}/s; search time '
            f'(estimator diagnostics, its last ≤ 1000 searches) mean '
            f'{f(live["search_ms_mean"])} ms, max {f(live["search_ms_max"])} ms',
        ]
        lat = live.get('result_after_field_ms')
        if lat:
            lines.append(f'found contacts logged after the field they came with: median '
                         f'{lat["median"]:.0f} ms, p95 {lat["p95"]:.0f} ms, max '
                         f'{lat["max"]:.0f} ms (n {lat["n"]})')
        return '\n'.join(lines)


def report(bag_path, out: Path, opts, graph, settled: dict, window_ns) -> ContactReport:
    """Evaluate the marked steps of the bag; write frames.json and contacts.png in `out`."""
    bag = _read(bag_path, MAX_CONTACTS)
    off = _Offline(graph)
    frames = []
    for idx in sorted(settled):
        fr = _frame(idx, settled[idx], bag, off)
        if fr is not None:
            frames.append(fr)
    summary = _summary(frames, _live(bag_path, bag, window_ns), len(settled))
    (out / 'contact_frames.json').write_text(json.dumps(frames, indent=1, default=float))
    try:
        plot(frames, out / 'contacts.png')
    except Exception as exc:          # noqa: BLE001 - a plot is not worth the report
        summary['plot_error'] = str(exc)
    return ContactReport(frames, summary)


def plot(frames: list, path: Path) -> None:
    """Per frame: truth and found arc lengths (found ± 2σ), and the force magnitudes."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(9, 6.5), sharex=True)
    for fr in frames:
        i = fr['index']
        for t in fr['truth']:
            ax1.plot(i, t['arc_length'] * 1e3, 'ks', mfc='none' if not t['detectable'] else 'k',
                     ms=5)
            ax2.plot(i, np.linalg.norm(t['force']) * 1e3, 'ks',
                     mfc='none' if not t['detectable'] else 'k', ms=5)
            ax2.plot(i, t['detection_limit'] * 1e3, '_', color='0.6', ms=8)
        for f in fr['found']:
            ax1.errorbar(i + 0.2, f['arc_length'] * 1e3, yerr=2e3 * f['arc_length_sigma'],
                         fmt='o', color='C0', ms=4, capsize=2)
            sig = np.linalg.norm(f['force_sigma'])
            ax2.errorbar(i + 0.2, np.linalg.norm(f['force']) * 1e3, yerr=2e3 * sig, fmt='o',
                         color='C0', ms=4, capsize=2)
        for gv in fr['given']:
            ax2.errorbar(i - 0.2, np.linalg.norm(gv['force']) * 1e3,
                         yerr=2e3 * np.linalg.norm(gv['force_sigma']), fmt='^', color='C1',
                         ms=4, capsize=2)
    ax1.set_ylabel('arc length (mm)')
    ax1.set_title('truth (squares; open: below the detection limit), found (dots, ±2σ)')
    ax2.set_ylabel('|force| (mN)')
    ax2.set_xlabel('step')
    ax2.set_title('force: truth, found (±2σ), locations given (triangles, ±2σ); '
                  'detection limit (grey)', fontsize=9)
    for ax in (ax1, ax2):
        ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


__all__ = ['COIL_PARAMS', 'ESTIMATOR_PARAMS', 'MAX_CONTACTS', 'SLOTS', 'ContactReport', 'report',
           'sequence', 'sim_params']
