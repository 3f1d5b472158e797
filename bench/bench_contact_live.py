"""
Contacts of unknown location, live: the estimator's searched shapes against the camera rate.

Runs `prb demo --scenario contact` (the whole lab graph as separate processes: sim_rig_node with
its rings, coil_field_node, stereo_tracker_node, estimator_node with `max_contacts: 2`, the
recorder) for `--steps` steps and reads, over the steps' window: the estimator's searched shapes
per second (`prb/found_1/state`, one per searched shape) against the tracker's shapes per second,
the search time (the estimator's /diagnostics `contact_search_ms_mean`/`_max`) and the
distribution of a search's result after the field it came with (bag stamps and log times), and
the CPU of each process of the graph, the demo's own included (its /proc utime + stime, sampled
every second, over the steps: seconds of CPU per second, 1.0 = one core), and the simulated
cameras' own rate: their frames' header stamps in the bag (`camera_top/camera_info`, one per
rendered pair) over the tracker's window, with the intervals longer than STALL (the camera
itself late, before any tracker or estimator), and the coil currents over the marked frames'
window: their total variation per second (Σ over messages and coils of |ΔI|) and largest |I|
(a coil node whose aim at the tracked magnet swings moves them by amperes at the camera rate).

The seconds at the cameras' rate (`full_rate`): the steps' window cut into seconds, the frames
counted by their stamps (the moments they show); in those where the cameras delivered at least
FULL of their nominal frames (the rig at rest: its cameras hold their frames while it solves new
currents, camera_stamp 'state'), the cameras', the tracker's and the estimator's searched shapes
per second. `--hold` (the demo's: least seconds per step) gives each step that much time at rest
once it settled.

    .venv/bin/python bench/bench_contact_live.py [--steps 24] [--hold 3] [--realism ideal]
        [--seed 1] [--domain-id 82] [--out /tmp/bench_contact_live]

Writes bench/results/contact_live.json (benchlib: meta with the machine reference).
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / 'bench'))
import benchlib  # noqa: E402
from prb_estimator.lab.demo import DemoOptions, estimator_nice  # noqa: E402

# the processes whose CPU is sampled: (name, what its command line holds)
NODES = (('estimator_node', 'prb_estimator.ros.nodes.estimator_node'),
         ('sim_rig_node', 'prb_estimator.ros.nodes.sim_rig_node'),
         ('sim_rig_physics', 'multiprocessing.spawn'),     # the rig's physics process
         ('stereo_tracker_node', 'prb_estimator.ros.nodes.stereo_tracker_node'),
         ('coil_field_node', 'prb_estimator.ros.nodes.coil_field_node'),
         ('recorder', ' bag record '))
TICK = os.sysconf('SC_CLK_TCK')
STALL = 0.1                 # s: a camera interval this long is a stall (1.5 frames at 15 Hz)
FULL = 14                   # frames in a second: the cameras at their rate (15 Hz nominal)


def _children(pid: int) -> list[int]:
    """Return every descendant process of `pid` (Linux /proc)."""
    parents = {}
    for d in Path('/proc').iterdir():
        if d.name.isdigit():
            try:
                parents[int(d.name)] = int((d / 'stat').read_text().rsplit(')', 1)[1].split()[1])
            except (OSError, ValueError, IndexError):
                pass
    out, todo = [], [pid]
    while todo:
        p = todo.pop()
        kids = [c for c, pp in parents.items() if pp == p]
        out += kids
        todo += kids
    return out


def _cpu_s(pid: int) -> float | None:
    """Return a process's CPU seconds (user + system), or None once it is gone."""
    try:
        f = Path(f'/proc/{pid}/stat').read_text().rsplit(')', 1)[1].split()
        return (int(f[11]) + int(f[12])) / TICK
    except (OSError, ValueError, IndexError):
        return None


def _node_pids(root: int) -> dict[str, int]:
    """Return {name: pid} of the demo's processes (NODES; 'demo': the demo itself)."""
    out = {'demo': root}
    for p in _children(root):
        try:
            cmd = Path(f'/proc/{p}/cmdline').read_bytes().replace(b'\0', b' ').decode()
        except OSError:
            continue
        for name, pattern in NODES:
            if pattern in cmd + ' ':
                out[name] = p
    return out


def bag_series(bag: Path) -> dict:
    """Return, in one read of the bag, what camera_rate, coil_swing and full_rate take from it."""
    from msg_adapters import estimate_inputs
    from prb_estimator.ros.bag.reader import BagReader, header_stamp_ns
    out = {'/camera_top/camera_info': [], '/tracker/shape': [], '/coil_currents': [],
           '/experiment/frame': []}
    found, searched = set(), []
    topics = list(out) + ['/prb/found_1/state', '/prb/estimate_inputs']
    with BagReader(bag, allow_truncated=True) as r:
        for topic, msg, log_ns in r.messages([t for t in topics if t in r.topics]):
            if topic == '/coil_currents':
                out[topic].append((log_ns, np.asarray(msg.data, dtype=float)))
            elif topic == '/experiment/frame':
                out[topic].append(log_ns)
            elif topic == '/prb/found_1/state':
                found.add(header_stamp_ns(msg))        # the field stamp of a search
            elif topic == '/prb/estimate_inputs':
                rec = estimate_inputs.from_msg(msg)
                if rec is not None and rec.tracked_shape_stamp_ns is not None:
                    searched.append((rec.field_stamp_ns, rec.tracked_shape_stamp_ns))
            else:
                out[topic].append(header_stamp_ns(msg))
    # the tracked shapes a search took: the estimates whose field stamp its found slots carry
    out['searched'] = {shape for field, shape in searched if field in found}
    return out


def full_rate(series: dict) -> dict | None:
    """
    Return the cameras', tracker's and searched frames per second over the seconds at full rate.

    Seconds of the marked frames' window by the camera frames' stamps (the moments they show);
    those with at least FULL frames. A frame is tracked when a tracker shape carries its stamp,
    searched when a search took that shape (bag_series).
    """
    frames = series['/experiment/frame']
    if len(frames) < 2:
        return None
    edges = np.arange(frames[0], frames[-1], 1_000_000_000, dtype=np.int64)
    if len(edges) < 2:
        return None
    stamps = np.asarray(series['/camera_top/camera_info'], np.int64)
    full = np.histogram(stamps, edges)[0] >= FULL
    n = int(full.sum())
    k = np.digitize(stamps, edges) - 1
    mine = stamps[(k >= 0) & (k < len(full)) & full[np.clip(k, 0, len(full) - 1)]]
    tracked = set(series['/tracker/shape'])
    counts = {'cameras_hz': len(mine), 'tracked_hz': sum(int(s) in tracked for s in mine),
              'searched_hz': sum(int(s) in series['searched'] for s in mine)}
    return {'seconds': n, 'of_seconds': int(len(full)), 'least_frames': FULL,
            **{key: (v / n if n else None) for key, v in counts.items()}}


def camera_rate(series: dict) -> dict | None:
    """Return the cameras' frames per second and stalls over the tracker's window (bag_series)."""
    track = sorted(s for s in series['/tracker/shape'] if s)
    if len(track) < 2:
        return None
    cam = np.array(sorted(s for s in series['/camera_top/camera_info']
                          if s and track[0] <= s <= track[-1]), dtype=float) * 1e-9
    if len(cam) < 2:
        return None
    gaps = np.diff(cam)
    long = gaps[gaps > STALL]
    return {'frames': int(len(cam)), 'window_s': float(cam[-1] - cam[0]),
            'rate_hz': float((len(cam) - 1) / (cam[-1] - cam[0])),
            'stalls': int(len(long)), 'stall_s': float(long.sum()),
            'interval_max_s': float(gaps.max()), 'stall_threshold_s': STALL}


def coil_swing(series: dict) -> dict | None:
    """Return the coil currents' total variation per second and largest |I| over the frames."""
    frames = series['/experiment/frame']
    if len(frames) < 2:
        return None
    inside = [c for t, c in series['/coil_currents'] if frames[0] <= t <= frames[-1]]
    if len(inside) < 2:
        return None
    window = (frames[-1] - frames[0]) * 1e-9
    amps = np.array(inside)
    return {'window_s': window,
            'total_variation_a_per_s': float(np.abs(np.diff(amps, axis=0)).sum() / window),
            'max_abs_a': float(np.abs(amps).max())}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('--steps', type=int, default=24)
    ap.add_argument('--hold', type=float, default=3.0,
                    help="the demo's least seconds per step: time at rest once a step settled")
    ap.add_argument('--realism', choices=('ideal', 'lab'), default='ideal')
    ap.add_argument('--seed', type=int, default=1)
    ap.add_argument('--domain-id', type=int, default=82)
    ap.add_argument('--out', default='/tmp/bench_contact_live')
    benchlib.add_json_argument(ap, 'contact_live')
    args = ap.parse_args(argv)
    run = benchlib.Run('contact_live', sys.argv[1:] if argv is None else argv,
                       script=__file__)
    env = {**os.environ, 'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST',
           'ROS_DOMAIN_ID': str(args.domain_id)}
    cmd = [sys.executable, '-m', 'prb_estimator.cli.main', 'demo', '--scenario', 'contact',
           '--out', args.out, '--steps', str(args.steps), '--realism', args.realism,
           '--seed', str(args.seed), '--domain-id', str(args.domain_id), '--hold', str(args.hold)]
    t0 = time.monotonic()
    proc = subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True)
    samples, window, stop = [], {}, threading.Event()

    pids = {}                   # name: pid, found by the sampler and at the steps' start

    def sample():               # every process's CPU seconds, once a second
        while not stop.is_set():
            if len(pids) <= len(NODES):
                pids.update(_node_pids(proc.pid))
            now = {name: _cpu_s(pid) for name, pid in list(pids.items())}
            samples.append((time.monotonic(), {k: v for k, v in now.items() if v is not None}))
            stop.wait(1.0)
    th = threading.Thread(target=sample, daemon=True)
    th.start()
    for line in proc.stdout:
        sys.stdout.write(line)
        if line.startswith('running '):
            window['start'] = time.monotonic()
            pids.update(_node_pids(proc.pid))
        elif line.strip().startswith('step ') or 'dropped' in line:
            window['end'] = time.monotonic()
    rc = proc.wait()
    stop.set()
    th.join()
    lo, hi = window.get('start'), window.get('end')
    inside = [s for s in samples if lo is not None and hi is not None and lo <= s[0] <= hi]
    cores = {}
    for name in {k for _, cpu_s in inside for k in cpu_s}:
        mine = [(t, cpu_s[name]) for t, cpu_s in inside if name in cpu_s]
        if len(mine) >= 2:
            (ta, ca), (tb, cb) = mine[0], mine[-1]
            cores[name] = {'cpu_s': cb - ca, 'wall_s': tb - ta, 'cores': (cb - ca) / (tb - ta)}
    cpu = cores.get('estimator_node')
    summary = json.loads((Path(args.out) / 'summary.json').read_text())
    c = summary.get('contact', {})
    rates = summary.get('rates', {})
    series = bag_series(Path(args.out) / 'demo_bag')
    results = {
        'steps': args.steps, 'hold_s': args.hold, 'realism': args.realism, 'seed': args.seed,
        'exit_status': rc,
        'wall_s': time.monotonic() - t0,
        'live': c.get('live'),
        'rate_table': {t: rates.get(t) for t in ('/prb/found_1/state', '/tracker/shape',
                                                 '/field', '/sim/shape')},
        'cameras': camera_rate(series),
        'full_rate': full_rate(series),
        'coil_currents': coil_swing(series),
        'estimator_cpu': cpu,
        'node_cpu_cores': {k: v['cores'] for k, v in cores.items()},
        'estimator_nice': estimator_nice(DemoOptions(out=Path(args.out), scenario='contact')),
        'report': {k: c.get(k) for k in ('frames', 'right_count_fraction', 'arc_error_mm',
                                         'force_error_mN', 'force_inside_2sigma')},
        'phases_s': summary.get('phases_s'),
    }
    run.write(results, args.json)
    live = c.get('live') or {}
    print(f'searched shapes {live.get("searched_hz")}/s against tracked shapes '
          f'{live.get("tracked_hz")}/s; search mean {live.get("search_ms_mean")} ms, max '
          f'{live.get("search_ms_max")} ms; estimator CPU {cpu}')
    print('CPU cores per process over the steps: ' + ', '.join(
        f'{k} {v["cores"]:.2f}' for k, v in cores.items()))
    cams = results['cameras'] or {}
    print(f'cameras {cams.get("rate_hz")} frames/s, {cams.get("stalls")} intervals over '
          f'{STALL} s ({cams.get("stall_s")} s)')
    print(f'coil currents: {results["coil_currents"]}')
    print(f'seconds at the cameras\' rate: {results["full_rate"]}')
    return rc


if __name__ == '__main__':
    raise SystemExit(main())
