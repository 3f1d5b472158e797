"""
Per-frame CPU of the simulated lab's nodes, measured in-process on the nodes' own core code.

What each node does per frame in the demo (`prb demo`, realism `lab`, seed 1):

- stereo_tracker_node: track one rendered stereo pair (StereoTracker.process, the calibrated
  cameras of CameraInfo), at the camera rate (15 Hz);
- sim_rig_node: render both cameras (Renderer.render with the node's noise and blur), at the
  camera rate; and the physics thread: SimRig.step for the currents coil_field_node publishes at
  100 Hz, replayed on a virtual clock the way the node's LatestWorker takes them (the newest
  currents once the last solve is done, none when they equal the applied ones);
- coil_field_node: one 100 Hz tick (the cached inverse's solve and the produced field and
  gradient at the magnet, with the Hall-probe field map) while the tracked tip pose moves at
  15 Hz, and the three messages it publishes.

Each figure is CPU time (time.process_time, one BLAS and one OpenCV thread); the share of a core
is that times the node's rate. `--compare DIR` runs this bench alternately on this tree and on
the tree in DIR (e.g. a git worktree of an older commit: `git worktree add /tmp/wt_cpu HEAD`),
`--rounds` times each, and prints the medians side by side.

    .venv/bin/python bench/bench_lab_nodes.py [--quick] [--compare /tmp/wt_cpu --rounds 3]
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

for _var in ('OMP_NUM_THREADS', 'OPENBLAS_NUM_THREADS', 'MKL_NUM_THREADS'):
    os.environ.setdefault(_var, '1')

import numpy as np  # noqa: E402

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
CAMERA_RATE, COIL_RATE = 15.0, 100.0
MAX_CURRENT_RATE = 200.0          # A/s, coil_field_node's default
FIELD_MAP = Path('/tmp/prb_bench_lab_nodes_field_map_seed1.npz')


def _cpu(fn, *args):
    t0 = time.process_time()
    out = fn(*args)
    return time.process_time() - t0, out


def _stats(seconds) -> dict:
    a = np.asarray(seconds, float) * 1e3
    return {'n': int(a.size), 'median_ms': float(np.median(a)), 'mean_ms': float(a.mean()),
            'p90_ms': float(np.percentile(a, 90))}


def _lab(seed: int = 1):
    """Return the demo's lab draw and the nodes' configurations (as sim_rig_node builds them)."""
    from prb_estimator.core.coils.model import load_coil_config
    from prb_estimator.core.model import catheter
    from prb_estimator.core.parameters import load
    from prb_estimator.core.parameters.files import config_path
    from prb_estimator.core.parameters.sim_rig_node import SCHEMA as SIM
    from prb_estimator.core.sim.realism import LabProfile, Nominal, draw_truth
    from prb_estimator.core.sim.rig import RigConfig, SimRig
    from prb_estimator.core.vision.camera import load_stereo_cameras
    v = SIM.defaults()
    cfg = load_coil_config()
    nominal = Nominal(v['youngs_modulus'], v['dipole_moment'], v['magnet_mass'])
    arcs = tuple(catheter.CONTACT_ARC_LENGTHS)
    lab = draw_truth(LabProfile(), seed, nominal, len(cfg.names), len(arcs))
    coils = lab.coil_model(cfg)
    base = np.array([-0.08, 0.0, 0.0])
    rig = SimRig(RigConfig(length=v['length'], youngs_modulus=lab.youngs_modulus,
                           second_moment=v['second_moment'], poisson=v['poisson'],
                           contact_arc_lengths=arcs, fixture_offsets=((0, 0, 0), (0, 0, 0)),
                           dipole_moment=lab.dipole_moment, magnet_mass=lab.magnet_mass,
                           gravity_world=tuple(v['gravity']), base_position=tuple(base),
                           base_rotation=np.eye(3), steps=v['rod_steps'],
                           magnet_length=lab.magnet_length,
                           dipole_direction=tuple(lab.dipole_direction),
                           linear_density=lab.linear_density,
                           fixture_compliance=lab.fixture_compliance), coils)
    nominal_cams = load_stereo_cameras(config_path('stereo_tracker.yaml'))
    from prb_estimator.core.parameters.stereo_tracker_node import SCHEMA as TRK
    tracker_values = load(TRK, [config_path('stereo_tracker.yaml')]).values
    tracker_values['tube_length'] = catheter.LENGTH
    return {'v': v, 'cfg': cfg, 'lab': lab, 'rig': rig, 'base': base,
            'nominal_cams': nominal_cams, 'tracker_values': tracker_values, 'seed': seed}


def _field_map(env):
    from prb_estimator.core.coils.model import FieldMapCoilModel
    from prb_estimator.core.sim.realism import hall_probe_field_map
    if not FIELD_MAP.is_file():
        tmp = FIELD_MAP.with_name(FIELD_MAP.name + f'.{os.getpid()}.npz')
        hall_probe_field_map(env['lab'], env['cfg'], env['seed']).save_npz(tmp)
        os.replace(tmp, FIELD_MAP)
    return FieldMapCoilModel.load_npz(FIELD_MAP)


def _commands(n_steps: int):
    from prb_estimator.core.sim.experiment import paper_sequence
    return paper_sequence()[:n_steps]


def _coil_timeline(env, model, steps, hold: float, rng):
    """
    Return the currents coil_field_node publishes at 100 Hz over the steps (list of (t, I)).

    Each step's command held `hold` s; the magnet position is the solved tip, moved by the
    tracker's jitter (20 µm) at 15 Hz; currents ramp at max_current_rate.
    """
    from prb_estimator.core.coils.inverse import CurrentSolver
    from prb_estimator.core.model import catheter
    solver = CurrentSolver(model, 20.0)
    mu = catheter.DIPOLE_MOMENT
    tip = env['base'] + np.array([catheter.LENGTH, 0.0, 0.0])
    applied = np.zeros(model.n_coils)
    out, t = [], 0.0
    pos = tip
    for st in steps:
        for k in range(int(round(hold * COIL_RATE))):
            if k % 7 == 0:
                pos = tip + rng.normal(0.0, 2e-5, 3)
            target = solver.solve(st.field, pos, force=st.force, moment=mu * np.array([1, 0, 0.])
                                  ).currents
            step = target - applied
            big = float(np.max(np.abs(step)))
            allowed = MAX_CURRENT_RATE / COIL_RATE
            if big > allowed:
                step = step * (allowed / big)
            applied = applied + step
            out.append((t, applied.copy()))
            t += 1.0 / COIL_RATE
    return out


def bench_physics(env, model, n_steps: int, hold: float) -> dict:
    """Run the physics thread over a timeline of published currents, on a virtual clock."""
    rig = env['rig']
    timeline = _coil_timeline(env, model, _commands(n_steps), hold, np.random.default_rng(5))
    rig.step(np.zeros(rig.coils.n_coils))
    applied, now, i, cpu, solves, per = np.zeros(rig.coils.n_coils), 0.0, 0, 0.0, 0, []
    end = timeline[-1][0]
    while i < len(timeline):
        # the newest currents published by now (the LatestWorker's newest item)
        while i + 1 < len(timeline) and timeline[i + 1][0] <= now:
            i += 1
        cur = timeline[i][1]
        if np.array_equal(cur, applied):
            i += 1
            if i < len(timeline):
                now = max(now, timeline[i][0])
            continue
        w0 = time.perf_counter()
        dt, truth = _cpu(rig.step, cur)
        now += time.perf_counter() - w0
        applied = cur
        cpu += dt
        per.append(dt)
        solves += 1
    # the same currents again (a solve the node would skip, or the rig answers from its state)
    same = [_cpu(rig.step, applied)[0] for _ in range(5)]
    return {'solve': _stats(per), 'solves': solves, 'timeline_s': end,
            'core_share': cpu / max(end, now), 'same_currents': _stats(same),
            'converged': bool(truth.converged)}


def _truths(env, n: int):
    """N truths of the rig along the experiment (for rendering and tracking)."""
    from prb_estimator.core.coils.inverse import CurrentSolver
    from prb_estimator.core.model import catheter
    rig = env['rig']
    solver = CurrentSolver(env['cfg'].dipole_model(), 20.0)
    tip = env['base'] + np.array([catheter.LENGTH, 0.0, 0.0])
    out = []
    for st in _commands(169)[::max(1, 169 // n)][:n]:
        cur = solver.solve(st.field, tip, force=st.force,
                           moment=catheter.DIPOLE_MOMENT * np.array([1, 0, 0.])).currents
        t = rig.step(cur)
        if t.converged:
            out.append(t)
    return out


def bench_render(env, truths, reps: int) -> tuple[dict, list]:
    from prb_estimator.core.vision.renderer import Effects, Renderer
    v = env['v']
    renderer = Renderer(env['lab'].render_cameras(env['nominal_cams']))
    rng = np.random.default_rng(3)
    renderer.render(truths[0].shape, Effects(noise_sigma=v['image_noise'],
                                             blur_sigma=v['image_blur'], seed=0))
    times, pairs = [], []
    for r in range(reps):
        for t in truths:
            fx = Effects(noise_sigma=v['image_noise'], blur_sigma=v['image_blur'],
                         seed=int(rng.integers(1 << 30)))
            dt, imgs = _cpu(renderer.render, t.shape, fx)
            times.append(dt)
            if r == 0:
                pairs.append(imgs)
    # the same truth frame after frame (the rig at rest between commands)
    same = []
    for _ in range(reps * 3):
        fx = Effects(noise_sigma=v['image_noise'], blur_sigma=v['image_blur'],
                     seed=int(rng.integers(1 << 30)))
        same.append(_cpu(renderer.render, truths[-1].shape, fx)[0])
    # in the demo the truth moves every frame (the tracked tip pose feeds the coil currents)
    return {'pair': _stats(times), 'same_truth': _stats(same),
            'core_share': float(np.mean(times)) * CAMERA_RATE}, pairs


def _tracker(env):
    """Return the tracker as stereo_tracker_node configures it, with the cameras of CameraInfo."""
    from prb_estimator.core.vision.camera import PinholeCamera
    from prb_estimator.core.vision.tracker import StereoTracker
    from prb_estimator.ros.nodes.stereo_tracker_node import tracker_config
    cfg = tracker_config(env['tracker_values'])
    cams = []
    for nominal, cal in zip(env['nominal_cams'],
                            env['lab'].calibrated_cameras(env['nominal_cams'])):
        cams.append(PinholeCamera.from_camera_info(cal.camera_info_fields(), nominal.R, nominal.t,
                                                   name=nominal.name))
    return StereoTracker(cams[0], cams[1], cfg)


def bench_track(env, truths, pairs, reps: int) -> dict:
    tracker = _tracker(env)
    tracker.process(*pairs[0])
    times, errs, fails = [], [], 0
    for _ in range(reps):
        for t, imgs in zip(truths, pairs):
            dt, res = _cpu(tracker.process, *imgs)
            times.append(dt)
            if res.ok:
                from prb_estimator.core.vision.curves import resample_polyline
                ref = resample_polyline(t.shape, len(res.points))
                errs.append(float(np.linalg.norm(res.points - ref, axis=1).mean()))
            else:
                fails += 1
    return {'pair': _stats(times), 'core_share': float(np.mean(times)) * CAMERA_RATE,
            'mean_error_mm': float(np.mean(errs)) * 1e3 if errs else None, 'failed': fails}


def bench_coil(env, model, ticks: int) -> dict:
    """coil_field_node's 100 Hz tick: solve, produced field, the three messages."""
    from prb_estimator.core.coils.inverse import CurrentSolver
    from prb_estimator.core.model import catheter
    solver = CurrentSolver(model, 20.0)
    try:
        from msg_adapters.magnetic import np_to_array, np_to_field, np_to_gradient
        from builtin_interfaces.msg import Time
        stamp = Time()
    except ImportError:            # without the message packages: the core part only
        np_to_array = None
    rng = np.random.default_rng(7)
    st = _commands(20)[10]
    tip = env['base'] + np.array([catheter.LENGTH, 0.0, 0.0])
    direction = np.array([1.0, 0.0, 0.0])
    mu = catheter.DIPOLE_MOMENT
    order = np.arange(model.n_coils)
    core, msgs = [], []
    pos = tip
    for k in range(ticks):
        if k % 7 == 0:                      # a new tracked tip pose (15 Hz against 100 Hz)
            pos = tip + rng.normal(0.0, 2e-5, 3)
        t0 = time.process_time()
        sol = solver.solve(st.field, pos, force=st.force, moment=mu * direction)
        B, G = solver.at(pos, mu * direction).produced(sol.currents)
        t1 = time.process_time()
        if np_to_array is not None:
            np_to_array(sol.currents[order], label='coils')
            np_to_field(B, stamp, 'world')
            np_to_gradient(G)
        t2 = time.process_time()
        core.append(t1 - t0)
        msgs.append(t2 - t1)
    return {'tick_core': _stats(core), 'tick_messages': _stats(msgs),
            'core_share': float(np.mean(core) + np.mean(msgs)) * COIL_RATE}


def run(quick: bool) -> dict:
    import cv2
    cv2.setNumThreads(1)
    env = _lab()
    model = _field_map(env)
    import prb_estimator
    out = {'root': str(Path(prb_estimator.__file__).parent.parent), 'load': os.getloadavg()[0]}
    truths = _truths(env, 4 if quick else 8)
    out['render'], pairs = bench_render(env, truths, 2 if quick else 4)
    out['tracker'] = bench_track(env, truths, pairs, 2 if quick else 4)
    out['physics'] = bench_physics(env, model, 2 if quick else 4, 1.0)
    out['coil'] = bench_coil(env, model, 300 if quick else 1500)
    return out


ROWS = [('tracker', 'pair', 'stereo_tracker_node: track a pair'),
        ('render', 'pair', 'sim_rig_node: render both cameras (new truth)'),
        ('render', 'same_truth', 'sim_rig_node: render both cameras (same truth)'),
        ('physics', 'solve', 'sim_rig_node: one physics solve'),
        ('physics', 'same_currents', 'sim_rig_node: step with unchanged currents'),
        ('coil', 'tick_core', 'coil_field_node: tick (solve + produced)'),
        ('coil', 'tick_messages', 'coil_field_node: tick messages')]
SHARES = [('tracker', 'stereo_tracker_node tracking @15 Hz'),
          ('render', 'sim_rig_node rendering @15 Hz'),
          ('physics', 'sim_rig_node physics thread'),
          ('coil', 'coil_field_node tick @100 Hz')]


def _print(results: dict) -> None:
    """Print medians over rounds per tree: results {label: [run dict, ...]}."""
    labels = list(results)

    def med(label, sec, key, field):
        vals = [r[sec][key][field] for r in results[label]]
        return float(np.median(vals))

    print(f'{"CPU per frame (median over rounds of the per-frame median, ms)":62}'
          + ''.join(f' | {lb[-18:]:>18}' for lb in labels))
    for sec, key, name in ROWS:
        print(f'{name:62}' + ''.join(f' | {med(lb, sec, key, "median_ms"):18.3f}'
                                     for lb in labels))
    print(f'\n{"share of one core (mean CPU per frame × rate)":62}'
          + ''.join(f' | {lb[-18:]:>18}' for lb in labels))
    for sec, name in SHARES:
        print(f'{name:62}' + ''.join(
            f' | {100 * float(np.median([r[sec]["core_share"] for r in results[lb]])):17.1f}%'
            for lb in labels))
    for lb in labels:
        r = results[lb][-1]
        print(f'\n{lb}: tracker mean error {r["tracker"]["mean_error_mm"]:.4f} mm, '
              f'{r["tracker"]["failed"]} failed; physics {r["physics"]["solves"]} solves over '
              f'{r["physics"]["timeline_s"]:.1f} s, converged {r["physics"]["converged"]}; '
              f'load {r["load"]:.2f}')


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    ap.add_argument('--quick', action='store_true', help='fewer frames')
    ap.add_argument('--json', action='store_true', help='print one JSON result (for --compare)')
    ap.add_argument('--compare', metavar='DIR', help='another tree to run alternately with this')
    ap.add_argument('--rounds', type=int, default=3, help='rounds per tree with --compare')
    a = ap.parse_args(argv)
    if a.json:
        print(json.dumps(run(a.quick)))
        return 0
    trees = [ROOT] + ([Path(a.compare).resolve()] if a.compare else [])
    results = {str(t): [] for t in trees}
    for _ in range(a.rounds if a.compare else 1):
        for tree in trees:
            env = dict(os.environ, PYTHONPATH=str(tree))
            cmd = [sys.executable, str(Path(__file__).resolve()), '--json'] \
                + (['--quick'] if a.quick else [])
            p = subprocess.run(cmd, env=env, cwd=str(tree), capture_output=True, text=True,
                               check=False)
            if p.returncode:
                sys.stderr.write(p.stderr)
                return p.returncode
            results[str(tree)].append(json.loads(p.stdout.strip().splitlines()[-1]))
    _print(results)
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
