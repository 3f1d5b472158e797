"""
What every benchmark shares.

Timing statistics, the machine's state, and the JSON file each bench writes
(bench/results/<bench>.json by default) from which the figures of docs/ are generated
(bench/docs_figures.py).
"""
from __future__ import annotations

import datetime
import json
import os
import platform
import subprocess
import sys
from pathlib import Path

import numpy as np

RESULTS = Path(__file__).resolve().parent / 'results'


def stats_ms(seconds) -> dict:
    """Median, p99, max and count of durations given in seconds, in ms."""
    a = np.asarray(list(seconds), dtype=float) * 1e3
    if a.size == 0:
        return {'n': 0, 'median_ms': None, 'p99_ms': None, 'max_ms': None}
    return {
        'n': int(a.size),
        'median_ms': float(np.median(a)),
        'p99_ms': float(np.percentile(a, 99)),
        'max_ms': float(a.max()),
    }


def ratio(baseline: dict, ours: dict) -> float:
    """Speed-up of `ours` over `baseline` (ratio of the medians)."""
    return float(baseline['median_ms'] / ours['median_ms'])


def reference_ms(repeats: int = 5) -> float:
    """
    Measure this machine's speed now.

    The median time (ms) of a fixed pure-Python loop (one million float additions and
    multiplications), so that figures from runs on differently fast moments of a shared machine can
    be told apart (the benches' own ratios are within one run).
    """
    import time
    times = []
    for _ in range(repeats):
        t, s = time.perf_counter(), 0.0
        for i in range(1_000_000):
            s += i * 0.5
        times.append(time.perf_counter() - t)
    return round(1e3 * float(np.median(times)), 1)


def cpu_times() -> list:
    """
    Return the machine's CPU time counters from /proc/stat.

    The machine's CPU time counters (/proc/stat, all CPUs: user nice system idle iowait irq
    softirq steal ...), in clock ticks; [] where there is no /proc/stat.
    """
    try:
        with open('/proc/stat') as f:
            return [int(v) for v in f.readline().split()[1:]]
    except (OSError, ValueError):
        return []


def steal_percent(start: list, end: list) -> float | None:
    """
    Return the share (%) of CPU time the hypervisor gave to other guests.

    Share (%) of the CPU time between two cpu_times() readings that the hypervisor gave to
    other guests (steal): a virtual machine's figures from a run with much steal are slower than
    the code (the cores were not ours for that share of the time).
    """
    if len(start) < 8 or len(end) < 8:
        return None
    d = [b - a for a, b in zip(start, end)]
    total = sum(d[:8])
    return round(100.0 * d[7] / total, 1) if total > 0 else None


def loadavg() -> list:
    """Return the 1, 5 and 15 minute load averages (os.getloadavg), rounded."""
    return [round(v, 2) for v in os.getloadavg()]


def git_commit(root=None) -> str | None:
    """
    Return the commit a checkout is at, with a mark for changed files.

    The commit a checkout is at (short hash), '+changes' when its files (other than bench
    results) differ from it; None outside a git checkout.
    """
    root = str(root or Path(__file__).resolve().parent.parent)
    try:
        head = subprocess.run(
            ['git', '-C', root, 'rev-parse', '--short', 'HEAD'],
            capture_output=True,
            text=True,
            timeout=10,
            check=True,
        ).stdout.strip()
        changed = subprocess.run(
            [
                'git',
                '-C',
                root,
                'status',
                '--porcelain',
                '--untracked-files=no',
                '--',
                '.',
                ':!bench/results',
            ],
            capture_output=True,
            text=True,
            timeout=10,
            check=True,
        ).stdout
    except (OSError, subprocess.SubprocessError):
        return None
    return head + ('+changes' if changed.strip() else '')


class Run:
    """
    One benchmark run: the machine's state at its start, and its results written as JSON.

    run = Run('bench_prb', argv)
    ...
    run.write({'case': {...}}, path)  # adds load averages at the end, prints the path
    """

    def __init__(self, name: str, argv=None, script: str | None = None):
        """`script`: the bench's file (its __file__) when it is not bench/<name>.py."""
        self.name = name
        script = f'bench/{name}.py' if script is None else f'bench/{Path(script).name}'
        self.meta = {
            'bench': name,
            'command': ' '.join(['.venv/bin/python', script] + list(argv or [])),
            'date_utc': datetime.datetime.now(datetime.timezone.utc).strftime('%Y-%m-%d %H:%M'),
            'cpus': os.cpu_count(),
            'python': platform.python_version(),
            'numpy': np.__version__,
            'loadavg_start': loadavg(),
            'reference_ms': reference_ms(),
            'commit': git_commit(),
        }
        self._cpu_start = cpu_times()
        print(
            f'[{name}] load average at start (1, 5, 15 min): {self.meta["loadavg_start"]}; '
            'machine reference '
            f'(benchlib.reference_ms, lower is faster): {self.meta["reference_ms"]} ms',
            flush=True,
        )

    def write(self, results: dict, path=None) -> Path:
        self.meta['loadavg_end'] = loadavg()
        steal = steal_percent(self._cpu_start, cpu_times())
        if steal is not None:
            self.meta['cpu_steal_percent'] = steal
        path = Path(path) if path else RESULTS / f'{self.name}.json'
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(
            json.dumps({'meta': self.meta, 'results': results}, indent=1, sort_keys=True) + '\n'
        )
        print(
            f'[{self.name}] load average at end: {self.meta["loadavg_end"]}; CPU time the host '
            'took (steal) '
            f'during the run: {self.meta.get("cpu_steal_percent", "unknown")} %; results: {path}',
            flush=True,
        )
        return path


def add_json_argument(ap, name: str) -> None:
    ap.add_argument('--json', default=None,
                    help=f'where to write the results (default bench/results/{name}.json)')


def load(name: str, directory=None) -> dict:
    """Return the results a bench wrote (bench/results/<name>.json)."""
    return json.loads((Path(directory or RESULTS) / f'{name}.json').read_text())


# the estimate kernels (prb_estimator.core.compiled): the values of a bench's --kernels
KERNELS = ('compiled', 'pure')


def add_kernels_argument(ap) -> None:
    ap.add_argument('--kernels', default='compiled',
                    help="estimate kernels: compiled, pure, or both (the two compared in one run)")


def kernels_list(value: str) -> list | None:
    """Return the kernels a --kernels value names (both: compiled then pure), None if unknown."""
    if value == 'both':
        return list(KERNELS)
    return [value] if value in KERNELS else None


class WallStamps:
    """
    Header stamps (ns) `period_ns` apart, kept near the wall clock.

    A node checks each stamp against its clock (max_stamp_age, max_stamp_lead); stamps that run
    ahead of (or behind) the wall clock by more than `slack_ns` start again from it, so that fields
    given faster (or slower) than their period stay inside that window.
    """

    def __init__(self, period_ns: int, slack_ns: int = 500_000_000):
        self.period_ns, self.slack_ns = int(period_ns), int(slack_ns)
        self._next = None

    def __call__(self) -> int:
        import time
        now, s = time.time_ns(), self._next
        if s is None or abs(s - now) > self.slack_ns:
            s = now
        self._next = s + self.period_ns
        return s


def scenario_shape(scenario: dict) -> np.ndarray:
    """
    Return the shape (n, 3) in prb_base the positions-only session estimates for a scenario.

    Its fixtures (as constraints), field and gradient, through EstimatorSession in `constraints`
    mode with the scenario's node parameters: a plausible tracked shape.
    """
    from prb_estimator.cli import api
    from prb_estimator.core import compiled
    from prb_estimator.core.estimation.session import EstimatorSession, SessionEstimate
    from prb_estimator.core.estimation.settings import settings_from_values
    from prb_estimator.ros.bag.replay import load_values
    compiled.warm_up_checked()      # (its solve runs within the solver's time budget)
    ses = EstimatorSession(settings_from_values(
        load_values(None, {**api.scenario_node_values(scenario), 'mode': 'constraints'})))
    P = np.array([c['position'] for c in scenario['contacts']])
    ses.on_constraints(P, np.stack([np.eye(3)] * len(P)), 'prb_base')
    ses.on_gradient(np.reshape(scenario['field_gradient'], (3, 3)))
    res = ses.on_field(np.asarray(scenario['field'], dtype=float), 'prb_base', 0)
    if not isinstance(res, SessionEstimate):
        raise RuntimeError(f'no estimate for the scenario: {res.text}')
    return np.array(res.estimate.shape_points, dtype=float)


class NoisyShapes:
    """
    A tracked shape as a camera sends it: serialized nav_msgs/Path messages in prb_base.

    The same points each time with Gaussian noise of `sigma` (m) per coordinate, redrawn per
    message from a fixed seed; identity orientations.
    """

    def __init__(self, points, sigma: float = 1e-4, seed: int = 0):
        from msg_adapters import serialized
        self.points = np.asarray(points, dtype=float)
        self.sigma = float(sigma)
        self.rng = np.random.default_rng(seed)
        self._tpl = serialized.path_template('prb_base', len(self.points))
        self._values = np.zeros((len(self.points), 7))
        self._values[:, 6] = 1.0

    def message(self, stamp_ns: int) -> bytes:
        """Return the next message's bytes, stamped `stamp_ns`."""
        from msg_adapters import time as tm
        self._values[:, :3] = self.points + self.rng.normal(0.0, self.sigma, self.points.shape)
        return self._tpl.fill(tm.ns_to_stamp(stamp_ns), self._values.ravel())


if __name__ == '__main__':
    sys.exit('benchlib is imported by the benches in bench/')
