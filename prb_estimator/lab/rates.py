"""
The demo's rate table: per topic, what its publishers sent, what the bag holds, and the rate.

The publishers' counts are those the node processes write at exit
(prb_estimator.ros.publish_counts); the bag's are its own message counts; the rate is the bag's
messages per second of log time over the experiment's steps, against the nominal rate of the
publishing node's parameters (the coils' publish_rate, the rig's sensor_rate and camera_rate).
"""
from __future__ import annotations

import numpy as np

from prb_estimator.ros import publish_counts
from prb_estimator.ros.bag.reader import BagReader

# a rate within this fraction of nominal keeps it
RATE_TOLERANCE = 0.10


def nominal_rates(graph, n_contacts: int) -> dict[str, float]:
    """
    Return {topic: nominal Hz} of the drivers' and the simulated rig's streams in `graph`.

    The coil node's three streams at its publish_rate; each force sensor at the rig's
    sensor_rate (k3d40_node publishes every device frame); the cameras (their camera_info, beside
    each image) and the tracker's shape at camera_rate. An estimator that searches for contacts
    of unknown location (`max_contacts` > 0) searches every tracked shape: its found-contact
    slots (`prb/found_1/state`, one per searched shape) at camera_rate too. The rig's truth
    (sim/...) has no nominal rate: it is published once per solve of the newest currents, as fast
    as the rod solves.
    """
    values = {spec.key: spec.values() for spec in graph}
    coil = values['coil_field_node']['publish_rate']
    sim = values['sim_rig_node']
    out = {t: coil for t in ('/field', '/field_gradient', '/coil_currents')}
    for k in range(1, n_contacts + 1):
        if f'fixture_{k}/k3d40_node' in values:
            out[f'/fixture_{k}/wrench'] = sim['sensor_rate']
    for t in ('/camera_top/camera_info', '/camera_side/camera_info', '/tracker/shape'):
        out[t] = sim['camera_rate']
    est = values.get('estimator_node')
    if est is not None and int(est.get('max_contacts', 0)) > 0:
        out['/prb/found_1/state'] = sim['camera_rate']
    return out


def published(counts_dir) -> dict[str, int]:
    """Return {topic: messages published} summed over the processes' counts in `counts_dir`."""
    total: dict[str, int] = {}
    for counts in publish_counts.read_all(counts_dir).values():
        for topic, n in counts.items():
            total[topic] = total.get(topic, 0) + n
    return total


def rate_table(bag, counts_dir, window_ns: tuple[int, int] | None, nominal: dict,
               topics=None) -> dict:
    """
    Return {topic: row} for `topics` (default: every topic of the bag).

    Row: published (None when no process counted it), in_bag, lost (published − in_bag),
    rate_hz over `window_ns` (log time), nominal_hz and whether the rate is within
    RATE_TOLERANCE of it (None without a nominal rate).
    """
    sent = published(counts_dir)
    rows = {}
    with BagReader(bag, allow_truncated=True) as r:
        names = sorted(r.topics) if topics is None else [t for t in topics if t in r.topics]
        timed = [t for t in names if t in nominal]
        logs = {t: [] for t in timed}
        if window_ns is not None and timed:
            for topic, _, log_ns, _ in r.raw(timed):
                logs[topic].append(log_ns)
        for t in names:
            n = r.topics[t].count
            row = {'published': sent.get(t), 'in_bag': n,
                   'lost': None if t not in sent else sent[t] - n,
                   'nominal_hz': nominal.get(t), 'rate_hz': None, 'nominal_kept': None}
            if t in logs and window_ns is not None:
                lo, hi = window_ns
                x = np.asarray(logs[t], dtype=np.int64)
                span = (hi - lo) / 1e9
                if span > 0:
                    row['rate_hz'] = float(np.count_nonzero((x >= lo) & (x <= hi)) / span)
                    row['nominal_kept'] = bool(abs(row['rate_hz'] - nominal[t])
                                               <= RATE_TOLERANCE * nominal[t])
            rows[t] = row
    return rows


def format_table(rows: dict, window_s: float | None) -> str:
    """Return the rate table as text."""
    def f(v, fmt):
        return '—' if v is None else format(v, fmt)
    head = ('Per topic: messages published (counted at the publishers), in the bag, and the rate'
            + (f' over the {window_s:.0f} s of the steps' if window_s else '')
            + ' against nominal')
    lines = [head, f'{"topic":<40} {"published":>9} {"in bag":>8} {"lost":>5} {"Hz":>7} '
                   f'{"nominal":>7}']
    for t, r in rows.items():
        mark = '  (off nominal)' if r['nominal_kept'] is False else ''
        lines.append(f'{t:<40} {f(r["published"], "d"):>9} {r["in_bag"]:>8d} '
                     f'{f(r["lost"], "d"):>5} {f(r["rate_hz"], ".1f"):>7} '
                     f'{f(r["nominal_hz"], ".0f"):>7}{mark}')
    return '\n'.join(lines)
