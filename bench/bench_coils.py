"""
Benchmark of the coil inverse and of coil_field_node.

    .venv/bin/python bench/bench_coils.py [--n 20000] [--node-seconds 5] [--no-node] [--domain 57]

1. Inverse solve time (median, p99, µs) for the default six-coil dipole model, against a naive
   baseline measured in the same run: np.linalg.lstsq on the full stacked [A_B; A_F] system
   with the same outputs (limited currents, B, G, F) but no condition number or damping.
   - cached: the same magnet pose, a new command every call (the node's steady case);
   - new point: model evaluation + SVD + solve for a new magnet pose every call.
2. coil_field_node (own process, loopback DDS): field_command sent at full speed; reports the
   rate sent, the rate the node counted (its diagnostics), the coil_currents rate seen by the
   client and the command → coil_currents latency.
"""
from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from prb_estimator.core.coils import CurrentSolver, force_matrix, load_coil_config   # noqa: E402

MU = 0.176


def _stats(t_ns):
    t = np.asarray(t_ns, dtype=float) * 1e-3
    return float(np.median(t)), float(np.percentile(t, 99))


def _time_calls(fn, args_list):
    out = np.empty(len(args_list))
    pc = time.perf_counter_ns
    for k, a in enumerate(args_list):
        t0 = pc()
        fn(*a)
        out[k] = pc() - t0
    return out


def bench_inverse(n: int) -> list[tuple]:
    cfg = load_coil_config()
    model = cfg.dipole_model()
    lim = cfg.max_current
    rng = np.random.default_rng(0)
    solver = CurrentSolver(model, lim)
    p0 = np.array([0.01, -0.02, 0.015])
    m0 = MU * np.array([0.0, 0.6, 0.8])
    Bs = rng.normal(size=(n, 3)) * 0.01
    Fs = rng.normal(size=(n, 3)) * 0.01
    P = rng.uniform(-0.03, 0.03, (n, 3))
    dirs = rng.normal(size=(n, 3))
    Ms = MU * dirs / np.linalg.norm(dirs, axis=1, keepdims=True)

    def naive(b, f, p, m):
        """Compute our outputs (limited currents, B, G, F) without condition or damping."""
        A_B, A_G = model.matrices(p)
        A_F = force_matrix(A_G, m)
        A = np.vstack([A_B, A_F]) if f is not None else A_B
        y = np.concatenate([b, f]) if f is not None else b
        amps = np.linalg.lstsq(A, y, rcond=None)[0]
        amps = amps * min(1.0, float(np.min(lim / np.maximum(np.abs(amps), 1e-300))))
        return amps, A_B @ amps, A_G @ amps, A_F @ amps

    inv = solver.at(p0, m0)
    A_B0, A_G0 = inv.A_B, inv.A_G
    A0 = np.vstack([A_B0, force_matrix(A_G0, m0)])

    A_F0 = A0[3:]

    def naive_cached(b, f):
        A = A0 if f is not None else A_B0
        y = np.concatenate([b, f]) if f is not None else b
        amps = np.linalg.lstsq(A, y, rcond=None)[0]
        amps = amps * min(1.0, float(np.min(lim / np.maximum(np.abs(amps), 1e-300))))
        return amps, A_B0 @ amps, A_G0 @ amps, A_F0 @ amps

    rows = []
    # warm-up
    for k in range(200):
        inv.solve(Bs[k], Fs[k])
        naive_cached(Bs[k], Fs[k])
    cases = [
        (
            'cached pose, field only',
            lambda b, f, p, m: inv.solve(b),
            lambda b, f, p, m: naive_cached(b, None),
        ),
        (
            'cached pose, field + force',
            lambda b, f, p, m: inv.solve(b, f),
            lambda b, f, p, m: naive_cached(b, f),
        ),
        (
            'new pose, field only',
            lambda b, f, p, m: solver.solve(b, p),
            lambda b, f, p, m: naive(b, None, p, m),
        ),
        (
            'new pose, field + force',
            lambda b, f, p, m: solver.solve(b, p, force=f, moment=m),
            lambda b, f, p, m: naive(b, f, p, m),
        ),
    ]
    args = list(zip(Bs, Fs, P, Ms))
    for name, ours, base in cases:
        # interleave halves to share machine noise
        t_o = np.concatenate([_time_calls(ours, args[: n // 2]), _time_calls(ours, args[n // 2:])])
        t_b = np.concatenate([_time_calls(base, args[: n // 2]), _time_calls(base, args[n // 2:])])
        rows.append((name,) + _stats(t_o) + _stats(t_b))
    # check the two agree (where the naive one is not limited either)
    sol = solver.solve(Bs[0], P[0], force=Fs[0], moment=Ms[0])
    ref = naive(Bs[0], Fs[0], P[0], Ms[0])[0]
    assert np.allclose(sol.currents, ref, rtol=1e-6, atol=1e-9), (sol.currents, ref)
    return rows


def capability(n_dirs: int = 300) -> dict:
    """Return what the default layout reaches at max current (as config/coils.yaml quotes)."""
    cfg = load_coil_config()
    model = cfg.dipole_model()
    lim = cfg.max_current
    rng = np.random.default_rng(3)
    d = rng.normal(size=(n_dirs, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    u = rng.normal(size=(400, 3))
    # workspace surface
    ws = u / np.linalg.norm(u, axis=1, keepdims=True) * cfg.workspace_radius
    ws = np.vstack([np.zeros(3), ws, ws * 0.5])
    res = {}

    def bmax(p):
        P = np.linalg.pinv(model.field_matrix(p))
        # T, worst direction
        return np.min(1.0 / np.max(np.abs(P @ d.T) / lim[:, None], axis=0))

    res['|B| reachable in every direction at the centre, mT'] = 1e3 * bmax(np.zeros(3))
    res['|B| reachable in every direction, worst point within the workspace, mT'] = 1e3 * min(
        bmax(p) for p in ws
    )
    A_B, A_G = model.matrices(ws)
    # one coil at its limit
    g1 = np.linalg.norm(A_G * lim, axis=(1, 2))
    res['|G| of one coil at max current at the centre, T/m'] = float(g1[0].max())
    res['|G| of one coil at max current, max over the workspace, T/m'] = float(g1.max())
    import itertools
    V = np.array(list(itertools.product([-1.0, 1.0], repeat=model.n_coils))) * lim   # box vertices
    Gc = np.einsum('ijk,vk->vij', A_G[0], V)
    res['largest |G| (Frobenius) at the centre over all currents within limits, T/m'] = float(
        np.linalg.norm(Gc, axis=(1, 2)).max())
    res['largest |dBz/dz| at the centre over all currents within limits, T/m'] = float(
        np.abs(Gc[:, 2, 2]).max()
    )
    solver = CurrentSolver(model, lim)
    fworst, conds = [], []
    for m in d[:100]:
        inv = solver.at(np.zeros(3), MU * m)
        # zero field, force only
        P = inv._field_force()[0][:, 3:]
        fworst.append(np.min(1.0 / np.max(np.abs(P @ d.T) / lim[:, None], axis=0)))
    # per dipole direction: force reachable in every direction
    fworst = 1e3 * np.array(fworst)
    res[
        'zero-field force on |mu|=0.176 reachable in every direction at the centre, mN: median '
        'over '
        'dipole directions'
    ] = float(np.median(fworst))
    res['  same, 10th percentile over dipole directions, mN'] = float(np.percentile(fworst, 10))
    res['  same, worst dipole direction, mN'] = float(fworst.min())
    res['condition of scaled field+force system at the centre, median over dipole directions'] = (
        float(np.median([solver.at(np.zeros(3), MU * m).condition_force for m in d[:100]]))
    )
    for p, m in zip(ws[1:200], d[:199]):
        conds.append(solver.at(p, MU * m).condition_force)
    res['condition over the workspace and dipole directions, median'] = float(np.median(conds))
    res['condition over the workspace and dipole directions, p90'] = float(
        np.percentile(conds, 90)
    )
    return res


def bench_node(seconds: float, domain: int) -> dict:
    import rclpy
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor
    from builtin_interfaces.msg import Time
    from diagnostic_msgs.msg import DiagnosticArray
    from sensor_msgs.msg import MagneticField
    from std_msgs.msg import Float64MultiArray
    from std_srvs.srv import SetBool

    from msg_adapters.magnetic import array_to_np, np_to_field
    from prb_estimator.ros.bringup import Bringup, ros_env

    os.environ.update(ros_env(domain))
    rate = 200.0
    res = {}
    with Bringup(domain) as b:
        b.start('coil_field_node', 'prb_estimator.ros.nodes.coil_field_node',
                params={'publish_rate': rate, 'max_current_rate': 0.0, 'command_timeout': 1.0,
                        'start_enabled': True, 'diagnostics_period': 0.5})
        ctx = Context()
        rclpy.init(context=ctx)
        node = rclpy.create_node('bench_coils_client', context=ctx)
        ex = SingleThreadedExecutor(context=ctx)
        ex.add_node(node)
        cur, diag = [], []
        node.create_subscription(Float64MultiArray, 'coil_currents',
                                 lambda m: cur.append((time.monotonic(), array_to_np(m))), 100)
        node.create_subscription(DiagnosticArray, '/diagnostics', lambda m: diag.append(m), 10)
        pub = node.create_publisher(MagneticField, 'field_command', 100)
        cli = node.create_client(SetBool, 'enable')
        t_end = time.monotonic() + 20
        while time.monotonic() < t_end and (len(cur) < 5 or pub.get_subscription_count() == 0):
            ex.spin_once(timeout_sec=0.02)
        assert cur, b.log_text('coil_field_node')
        # 1. throughput: commands at full speed
        sent = 0
        cur.clear()
        t0 = time.monotonic()
        while time.monotonic() - t0 < seconds:
            pub.publish(np_to_field([0.0, 0.01 + 1e-6 * (sent % 100), 0.0], Time(), 'world'))
            sent += 1
            if sent % 20 == 0:
                ex.spin_once(timeout_sec=0.0)
        dt = time.monotonic() - t0
        res['commands sent /s'] = sent / dt
        diag.clear()
        t1 = time.monotonic()
        while time.monotonic() - t1 < 1.2:
            pub.publish(np_to_field([0.0, 0.01, 0.0], Time(), 'world'))
            ex.spin_once(timeout_sec=0.002)
        rates = [float(kv.value) for arr in diag for s in arr.status if 'coil currents' in s.name
                 for kv in s.values if kv.key == 'commands_per_s']
        res['node counted commands /s (its diagnostics, last 2 s window)'] = (
            max(rates) if rates else float('nan')
        )
        ts = [t for t, _ in cur if t0 <= t <= t0 + dt]
        res[f'coil_currents /s seen by client (publish_rate {rate:g})'] = (
            (len(ts) - 1) / (ts[-1] - ts[0]) if len(ts) > 1 else float('nan')
        )
        # 2. latency: a step in the command (×3 or ×1/3) → first coil_currents message that shows
        # it
        lat = []
        level = 0.005
        for _ in range(20):                               # settle on the first level
            pub.publish(np_to_field([0.0, 0.0, level], Time(), 'world'))
            ex.spin_once(timeout_sec=0.005)
        for k in range(60):
            ref = np.linalg.norm(cur[-1][1]) if cur else 0.0
            level = 0.015 if level == 0.005 else 0.005
            cur.clear()
            pub.publish(np_to_field([0.0, 0.0, level], Time(), 'world'))
            t_send = time.monotonic()
            got = None
            while got is None and time.monotonic() - t_send < 0.5:
                ex.spin_once(timeout_sec=0.001)
                for t, amps in cur:
                    if ref > 0 and abs(np.linalg.norm(amps) / ref - 1.0) > 0.5:
                        got = t
                        break
            if got is not None:
                lat.append((got - t_send) * 1e9)
            t_w = time.monotonic()
            while time.monotonic() - t_w < 0.03:          # hold the level (watchdog) and settle
                pub.publish(np_to_field([0.0, 0.0, level], Time(), 'world'))
                ex.spin_once(timeout_sec=0.005)
        if lat:
            med, p99 = _stats(lat)
            res['command -> coil_currents latency median ms'] = med * 1e-3
            res['command -> coil_currents latency p99 ms'] = p99 * 1e-3
            res['latency samples'] = len(lat)
        ex.shutdown()
        node.destroy_node()
        rclpy.shutdown(context=ctx)
        del cli
    return res


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument('--n', type=int, default=20000, help='solves per case')
    ap.add_argument('--node-seconds', type=float, default=5.0)
    ap.add_argument('--no-node', action='store_true')
    ap.add_argument('--domain', type=int, default=int(os.environ.get('ROS_DOMAIN_ID', '57')))
    a = ap.parse_args(argv)
    print(f'inverse, {a.n} solves per case, default six-coil dipole model (µs per call)')
    print(
        f'{"case":30s} {"ours med":>9s} {"ours p99":>9s} {"lstsq med":>10s} {"lstsq p99":>10s} '
        f'{"speed-up":>9s}'
    )
    for name, om, op, bm, bp in bench_inverse(a.n):
        print(f'{name:30s} {om:9.1f} {op:9.1f} {bm:10.1f} {bp:10.1f} {bm / om:8.2f}x')
    print('\ndefault layout (config/coils.yaml), point-dipole model, at max current')
    for k, v in capability().items():
        print(f'  {k}: {v:.3g}')
    if not a.no_node:
        print(
            f'\ncoil_field_node, {a.node_seconds:g} s of field_command at full speed '
            f'(ROS_DOMAIN_ID {a.domain})'
        )
        for k, v in bench_node(a.node_seconds, a.domain).items():
            print(f'  {k}: {v:.3f}' if isinstance(v, float) else f'  {k}: {v}')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
