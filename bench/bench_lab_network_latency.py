"""
End-to-end latency of estimator_node across two machines of a lab network, against the echo node.

The loopback bench (bench/bench_estimator_latency.py) on a lab network of two hosts
(prb_estimator.lab.network: network namespaces, each with its own /dev/shm, on veth cables to a
switch): the node PC runs estimator_node and the echo node (bench/echo_node.py) for the whole
run; the client (bench_estimator_latency.run_client: the same client, the same echo comparison,
the same block alternation and the same summaries) runs on the client PC, so that every field
and every output crosses the two cables, and on the node PC itself, beside the nodes (one
machine: Fast DDS's shared memory, as on the loopback bench), against the same node processes:
cross-host and one-host figures like for like. Per rate the client runs --rounds times in each
placement, in the order cross, one host, one host, cross, … (--seconds split between the runs,
a client process each), and each placement's fields are pooled over its runs. Every host sets
ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET and the bench's ROS_DOMAIN_ID (docs/lab-network.md).

That the traffic crossed the cables is shown, not assumed: the byte counters of the client PC's
and the node PC's interfaces (`ip -s link`) before and after each placement, against the bytes
the client published (fields × one serialized field) and received (the serialized outputs);
across hosts each counter grows by at least those bytes, on one host by a small fraction of
them (discovery only).

Reports, per client run, the loopback bench's rows (answered fraction, latency median / p99 /
max, the node's CPU per field, load, each estimator node against the echo), the machine
reference (benchlib.reference_ms) and the load average before it, and its cables' counters;
per rate and node, pooled per placement, the answered fraction, median and p99, cross-host
minus one host, and the estimator-minus-echo differences in both placements; the runs in which
the client sent under 95 % of its slots (not scheduled in time: other load) by name, pooled with
the others all the same. Needs root and
`ip` (exits 2 with the reason otherwise); the network and every process on it are removed at
the end, also after a failure or SIGTERM.

    .venv/bin/python bench/bench_lab_network_latency.py [--rates 100,1000] [--seconds 20]
        [--block 5] [--executor single|events|multi] [--kernels compiled|pure|both]
        [--mode constraints|fused] [--shape-rate 30] [--placements cross_host,loopback]
        [--rounds 2] [--domain 82] [--json PATH]
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / 'bench'))

import bench_estimator_latency as latency  # noqa: E402
import benchlib  # noqa: E402
from prb_estimator.lab import network  # noqa: E402
from prb_estimator.ros.bringup import Bringup  # noqa: E402

HOSTS = {'node_pc': 'lab', 'client_pc': 'lab'}
# where the client runs in each placement
PLACEMENTS = {'cross_host': 'client_pc', 'loopback': 'node_pc'}
CLIENT_TIMEOUT_S = 900.0
# a client run that sent fewer of its slots than this was not scheduled in time (other load)
KEPT_UP = 0.95


def interface_bytes(net, host: str, dev: str = 'eth0') -> dict:
    """Return the received and sent byte counters of a host's interface (`ip -s link`)."""
    r = subprocess.run(['ip', '-n', net[host].netns, '-j', '-s', 'link', 'show', dev],
                       capture_output=True, text=True, check=True)
    stats = json.loads(r.stdout)[0]['stats64']
    return {'rx_bytes': stats['rx']['bytes'], 'tx_bytes': stats['tx']['bytes']}


def counters(net) -> dict:
    """Return every host's eth0 byte counters."""
    return {h: interface_bytes(net, h) for h in HOSTS}


def veth_growth(before: dict, after: dict, traffic: dict, client_host: str) -> dict:
    """
    Return how much each host's cable carried during one client run, against the messages.

    `payload_sent_bytes` (fields published × one serialized field) and
    `payload_received_bytes` (the serialized outputs the client received); `crossed`: the
    client PC's eth0 sent at least the fields' bytes and received at least the outputs', and
    the node PC's eth0 the reverse; `cable_share`: the largest growth of a counter as a share
    of the payload (at least 1 when the messages crossed, near 0 when they stayed on one host).
    """
    grown = {h: {k: after[h][k] - before[h][k] for k in after[h]} for h in after}
    sent = traffic['fields_published'] * traffic['field_bytes']
    received = traffic['received_bytes']
    client, server = grown['client_pc'], grown['node_pc']
    return {
        'client_host': client_host,
        'eth0_growth_bytes': grown,
        'payload_sent_bytes': sent,
        'payload_received_bytes': received,
        'crossed': (client['tx_bytes'] >= sent and client['rx_bytes'] >= received
                    and server['rx_bytes'] >= sent and server['tx_bytes'] >= received),
        'cable_share': round(max(v for g in grown.values() for v in g.values())
                             / max(1, sent + received), 4),
    }


def schedule(placements: list, rounds: int) -> list:
    """Return the order of one rate's client runs: the placements, reversed every other round."""
    out = []
    for k in range(rounds):
        out += placements if k % 2 == 0 else placements[::-1]
    return out


def pool(runs: list, rate: str) -> dict:
    """
    Return one placement's figures at one rate from its client runs, pooled.

    Per node: fields sent, answered fraction and latency statistics over every run's fields, the
    node's CPU per field (weighted by fields sent) and the load's range; each estimator node
    against the echo (bench_estimator_latency.against_echo).
    """
    out = {}
    for name in runs[0]['raw'][rate]:
        lat = [x for r in runs for x in r['raw'][rate][name]['latency_s']]
        sent = sum(r['raw'][rate][name]['sent'] for r in runs)
        rows = [r['rates'][rate][name] for r in runs]
        slots = sum(w['slots'] for w in rows)
        out[name] = {
            'sent': sent,
            'client_sent_fraction': sent / max(1, slots),
            'answered_fraction': len(lat) / max(1, sent),
            'latency': benchlib.stats_ms(lat),
            'cpu_ms_per_field': sum(w['cpu_ms_per_field'] * w['sent'] for w in rows)
            / max(1, sent),
            'loadavg_1min': [min(w['loadavg_1min'][0] for w in rows),
                             max(w['loadavg_1min'][1] for w in rows)],
            'runs': len(runs),
        }
    out['versus_echo'] = {n: latency.against_echo(out[n], out['echo'])
                          for n in list(out) if n != 'echo'}
    return out


def compare(cross: dict, loop: dict) -> dict:
    """
    Return per node cross-host against one host at one rate (pooled figures of both).

    Each node's answered fraction and latency median / p99 in both placements, cross-host minus
    one host, and each estimator node's difference from the echo in both placements.
    """
    per = {}
    for name, c in cross.items():
        if name == 'versus_echo' or name not in loop:
            continue
        lo = loop[name]
        both = c['latency']['n'] and lo['latency']['n']
        row = {
            'answered_fraction': {'cross_host': c['answered_fraction'],
                                  'loopback': lo['answered_fraction']},
            'median_ms': {'cross_host': c['latency']['median_ms'],
                          'loopback': lo['latency']['median_ms']},
            'p99_ms': {'cross_host': c['latency']['p99_ms'], 'loopback': lo['latency']['p99_ms']},
            'median_cross_minus_loopback_ms':
                c['latency']['median_ms'] - lo['latency']['median_ms'] if both else None,
            'p99_cross_minus_loopback_ms':
                c['latency']['p99_ms'] - lo['latency']['p99_ms'] if both else None,
        }
        if name != 'echo':
            row['versus_echo'] = {'cross_host': cross['versus_echo'][name],
                                  'loopback': loop['versus_echo'][name]}
        per[name] = row
    return per


def print_comparison(rate: str, per: dict) -> None:
    ms = latency._ms
    for name, r in per.items():
        line = (f'  {float(rate):6.0f} Hz {name:9s}: answered '
                f'{100 * r["answered_fraction"]["cross_host"]:.2f} % across hosts / '
                f'{100 * r["answered_fraction"]["loopback"]:.2f} % on one host; median '
                f'{ms(r["median_ms"]["cross_host"])} / {ms(r["median_ms"]["loopback"])} ms '
                f'(cross − one host {ms(r["median_cross_minus_loopback_ms"])}), p99 '
                f'{ms(r["p99_ms"]["cross_host"])} / {ms(r["p99_ms"]["loopback"])} ms '
                f'({ms(r["p99_cross_minus_loopback_ms"])})')
        if 'versus_echo' in r:
            v = r['versus_echo']
            line += (f'; minus the echo: median {ms(v["cross_host"]["median_difference_ms"])}'
                     f' across hosts / {ms(v["loopback"]["median_difference_ms"])} on one '
                     f'host, p99 {ms(v["cross_host"]["p99_difference_ms"])} / '
                     f'{ms(v["loopback"]["p99_difference_ms"])}')
        print(line, flush=True)


def run_placement(b: Bringup, net, placement: str, config: dict, key: str) -> dict:
    """Run the client (process `key`) on the placement's host until done; return its figures."""
    host = PLACEMENTS[placement]
    out = b.log_dir / f'{key}.json'
    (b.log_dir / f'{key}_config.json').write_text(json.dumps(config))
    load0, reference = benchlib.loadavg(), benchlib.reference_ms()
    print(f'{key}: the client on {host}, the nodes on node_pc; load average {load0}, machine '
          f'reference {reference} ms', flush=True)
    before, t0 = counters(net), time.monotonic()
    proc = b.start_tool(key, 'bench.bench_lab_network_latency',
                        ['--client', b.log_dir / f'{key}_config.json', '--client-out', out],
                        env=network.ros_env(net[host], config['domain']),
                        prefix=net[host].prefix)
    try:
        code = proc.wait(timeout=CLIENT_TIMEOUT_S)
    except subprocess.TimeoutExpired:
        code = None
    after, wall = counters(net), time.monotonic() - t0
    text = b.log_text(key)
    print(''.join(f'  {ln}\n' for ln in text.splitlines() if ln.startswith('  ')), end='',
          flush=True)
    if code != 0 or not out.is_file():
        raise SystemExit(f'[error] the client {key} ended with {code}; its log:\n{text}')
    res = json.loads(out.read_text())
    sent = [w['sent'] / max(1, w['slots']) for r in res['rates'].values()
            for w in r.values() if isinstance(w, dict) and 'slots' in w]
    res['client_sent_fraction'] = min(sent, default=0.0)
    res.update({'key': key, 'placement': placement, 'client_host': host, 'loadavg_before': load0,
                'loadavg_after': benchlib.loadavg(), 'reference_ms': reference,
                'wall_s': round(wall, 1),
                'veth': veth_growth(before, after, res['traffic'], host)})
    v = res['veth']
    grown = ', '.join(f'{h} eth0 sent {g["tx_bytes"]} B, received {g["rx_bytes"]} B'
                      for h, g in v['eth0_growth_bytes'].items())
    print(f'  {key} ({wall:.1f} s): {grown}; the client published '
          f'{v["payload_sent_bytes"]} B of fields and received {v["payload_received_bytes"]} B '
          f'of outputs (serialized); every byte crossed the cables: {v["crossed"]} (largest '
          f'counter {v["cable_share"]:g} × the payload)', flush=True)
    if res['client_sent_fraction'] < KEPT_UP:
        print(f'  {key}: the client sent only {100 * res["client_sent_fraction"]:.1f} % of its '
              'slots (the machine was busy): a disturbed run', flush=True)
    return res


def client_main(config_path: str, out_path: str) -> int:
    """Run the client on a host of the lab network; write what it measured to `out_path`."""
    config = json.loads(Path(config_path).read_text())
    # bench_estimator_latency keeps DDS on loopback; on the lab network the host's range holds
    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = config['discovery_range']
    log_dir = Path(config['log_dir'])

    def log_text(key: str) -> str:
        p = log_dir / f'{key.replace("/", "_")}.log'
        return p.read_text(errors='replace') if p.exists() else ''
    nodes, traffic, raw = {}, {}, {}
    rates = latency.run_client(
        config['executor'], config['rates'], config['seconds'], config['block'],
        [tuple(e) for e in config['estimators']], config['pids'], config['mode'],
        config['shape_rate'], nodes, log_text, traffic=traffic, raw=raw)
    Path(out_path).write_text(json.dumps({'rates': rates, 'nodes': nodes, 'traffic': traffic,
                                          'raw': raw}))
    return 0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    ap.add_argument('--rates', default='100,1000', help='field rates, Hz (comma separated)')
    ap.add_argument('--seconds', type=float, default=20.0, help='per rate and node')
    ap.add_argument('--block', type=float, default=5.0, help='seconds of one turn of a node')
    ap.add_argument('--executor', default=None,
                    help="executor of the nodes and the client (default: estimator_node's)")
    benchlib.add_kernels_argument(ap)
    ap.add_argument('--mode', default='constraints',
                    help="the estimator nodes' mode: constraints (the default) or fused")
    ap.add_argument('--shape-rate', type=float, default=30.0,
                    help='fused mode: Hz of the tracked shape the client publishes')
    ap.add_argument('--placements', default='cross_host,loopback',
                    help='where the client runs, in this order: cross_host (the client PC), '
                         'loopback (the node PC)')
    ap.add_argument('--rounds', type=int, default=2,
                    help='client runs per placement and rate, in the order A B B A …; '
                         '--seconds is split between them')
    ap.add_argument('--domain', type=int, default=82, help='ROS_DOMAIN_ID of the lab network')
    benchlib.add_json_argument(ap, 'bench_lab_network_latency')
    ap.add_argument('--client', default=None, help=argparse.SUPPRESS)
    ap.add_argument('--client-out', default=None, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.client:
        return client_main(args.client, args.client_out)

    from prb_estimator.ros.executors import ESTIMATOR_EXECUTOR, EXECUTORS
    executor = args.executor or ESTIMATOR_EXECUTOR
    kernels = benchlib.kernels_list(args.kernels)
    placements = [p for p in args.placements.split(',') if p]
    errors = []
    if executor not in EXECUTORS:
        errors.append(f'executor {executor!r} is not one of {", ".join(EXECUTORS)}')
    if kernels is None:
        errors.append(f'--kernels {args.kernels!r} is not one of compiled, pure, both')
    if args.mode not in latency.MODES:
        errors.append(f'--mode {args.mode!r} is not one of {", ".join(latency.MODES)}')
    if not placements or any(p not in PLACEMENTS for p in placements):
        errors.append(f'--placements {args.placements!r}: names of {", ".join(PLACEMENTS)}')
    if args.rounds < 1:
        errors.append(f'--rounds {args.rounds}: at least 1')
    if not 0 <= args.domain <= 101:
        errors.append(f'--domain {args.domain}: not in 0..101')
    if errors:
        print(f'[error] {errors[0]}', file=sys.stderr)
        return 2
    why = network.unavailable()
    if why:
        print(f'[error] no lab network on this machine: {why}', file=sys.stderr)
        return 2
    rates = [float(r) for r in args.rates.split(',') if r]
    run = benchlib.Run('bench_lab_network_latency', argv if argv is not None else sys.argv[1:],
                       script=__file__)
    # SIGTERM ends the run as an exception would: the network and its processes are removed
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(143))
    estimators = latency.estimators_under_test(kernels)
    net = network.LabNetwork(f'prbnet{args.domain}', HOSTS, subnets={'lab': '10.80.1'})
    results = {'executor': executor, 'mode': args.mode, 'kernels': args.kernels,
               'hosts': {h: net[h].address for h in HOSTS}, 'nodes_host': 'node_pc',
               'placements': {p: PLACEMENTS[p] for p in placements}, 'rates': {}}
    if args.mode == 'fused':
        results.update({'shape_rate_hz': args.shape_rate, 'shape_noise_m': latency.SHAPE_NOISE})
    t0 = time.monotonic()
    order = schedule(placements, args.rounds)
    results['schedule'] = {'rounds': args.rounds, 'per_rate': order,
                           'seconds_per_run': args.seconds / args.rounds}
    with net, Bringup(args.domain) as b:
        node_env = network.ros_env(net['node_pc'], args.domain)
        pids = latency.start_nodes(b, executor, estimators, args.mode, env=node_env,
                                   prefix=net['node_pc'].prefix)
        config = {'executor': executor, 'seconds': args.seconds / args.rounds,
                  'block': args.block, 'estimators': estimators, 'pids': pids,
                  'mode': args.mode, 'shape_rate': args.shape_rate, 'domain': args.domain,
                  'discovery_range': node_env['ROS_AUTOMATIC_DISCOVERY_RANGE'],
                  'log_dir': str(b.log_dir)}
        for rate in rates:
            key = f'{rate:g}'
            runs = [run_placement(b, net, p, {**config, 'rates': [rate]},
                                  f'client_{key}hz_{k}_{p}') for k, p in enumerate(order)]
            dead = {k: c for k, c in b.dead().items() if not k.startswith('client_')}
            if dead:
                raise SystemExit(f'[error] nodes exited during the run: {dead}')
            entry = {p: pool([r for r in runs if r['placement'] == p], key)
                     for p in placements}
            if {'cross_host', 'loopback'} <= set(entry):
                entry['cross_host_versus_loopback'] = compare(entry['cross_host'],
                                                              entry['loopback'])
                print(f'{key} Hz, pooled over {args.rounds} round(s): cross-host (client PC) '
                      'against one host (node PC), the same nodes:', flush=True)
                print_comparison(key, entry['cross_host_versus_loopback'])
            for r in runs:
                r.pop('raw')
            entry['runs'] = runs
            results['rates'][key] = entry
    results['wall_s'] = round(time.monotonic() - t0, 1)
    every = [r for e in results['rates'].values() for r in e['runs']]
    results['veth'] = {
        'cross_host_crossed': all(r['veth']['crossed'] for r in every
                                  if r['placement'] == 'cross_host'),
        'loopback_largest_cable_share': max((r['veth']['cable_share'] for r in every
                                             if r['placement'] == 'loopback'), default=None),
    }
    results['disturbed_runs'] = [r['key'] for r in every if r['client_sent_fraction'] < KEPT_UP]
    if results['disturbed_runs']:
        print(f'disturbed runs (the client sent under {100 * KEPT_UP:g} % of its slots; pooled '
              f'with the others): {", ".join(results["disturbed_runs"])}', flush=True)
    print(f'veth: every cross-host run\'s fields and outputs crossed both cables: '
          f'{results["veth"]["cross_host_crossed"]}; one-host runs: the cables carried at most '
          f'{results["veth"]["loopback_largest_cable_share"]} × their payload', flush=True)
    run.write(results, args.json)
    return 0


if __name__ == '__main__':
    sys.exit(main())
