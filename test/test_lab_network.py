"""
The lab graph on a lab network of its own, as docs/lab-network.md tells a lab to run it.

Six hosts, each a network namespace with its own /dev/shm (prb_estimator.lab.network): on the
lab's subnet the coil PC (sim_rig_node, the rig the coils stand for, and coil_field_node), one PC
per force sensor (its k3d40_node on the emulated GSV-8's pseudo-terminal, a file the rig serves)
and the camera PC (stereo_tracker_node); on a second subnet behind the switch's router the
estimator PC (estimator_node, `prb bag record` and the operator, which brings the drivers up,
arms the coils and streams field_command as the controller does) and a visitor that nobody
names. Every host sets the rig's ROS_DOMAIN_ID and ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET; the
lab's hosts name the estimator PC in ROS_STATIC_PEERS and the estimator PC names them. A probe
on the coil PC, the estimator PC and the visitor logs what arrives there, and the operator, a
process of its own on the estimator PC, commands (prb_estimator.lab.network_probe).

The graph starts once, then the faults follow in sequence (the module's fixture), each test
judging one part of the timeline: the camera PC's cable out for a few seconds and back; the
estimator PC's cable out while the coils are commanded (the coil node's watchdog, the
estimator's stale field, both resuming); sensor PC 2 gone for good (its publisher dropped after
the DDS lease, the report's gap to the end), plugged in again after the recording to time the
rediscovery. Skipped, with the reason, where network namespaces cannot be made.
"""
from __future__ import annotations

import dataclasses
import json
import math
import time
from pathlib import Path

import pytest

from prb_estimator.core.bagfile.gaps import MIN_MESSAGES
from prb_estimator.lab import graph as lab_graph, network
from prb_estimator.lab.demo import RECORDING, DemoOptions, recorded_topics

pytestmark = pytest.mark.graph

DOMAIN = 81
NAME = f'prbnet{DOMAIN}'
HOSTS = {'coil_pc': 'lab', 'sensor_pc_1': 'lab', 'sensor_pc_2': 'lab', 'camera_pc': 'lab',
         'estimator_pc': 'office', 'visitor': 'office'}
LAB = [h for h, s in HOSTS.items() if s == 'lab']
CUT_S = 3.0                 # s a cable stays out in the faults that end
FIELD = [0.0, 0.008, 0.0]   # T, world: what the operator commands
OPERATOR_RATE = 50.0        # Hz, as tip_controller_node commands
ESTIMATOR_STATUS = 'estimator_node: estimator'
# Fast DDS's defaults (the wheels' 2.14): a participant unheard of for the lease is dropped; the
# participant announcements repeat every announcement period
LEASE_S, ANNOUNCEMENT_S = 20.0, 3.0


def static_peers(net, host: str) -> list:
    """Return whom `host` names in ROS_STATIC_PEERS: the lab's hosts ↔ the estimator PC."""
    if host == 'estimator_pc':
        return [net[h] for h in LAB]
    return [net['estimator_pc']] if host in LAB else []


class Events:
    """The JSON lines a probe writes, read as they come."""

    def __init__(self, path: Path):
        self.path, self.items, self._pos = path, [], 0

    def poll(self) -> list:
        if self.path.exists():
            with open(self.path) as f:
                f.seek(self._pos)
                chunk = f.read()
            done = chunk.rfind('\n') + 1
            self._pos += len(chunk[:done].encode())
            self.items += [json.loads(line) for line in chunk[:done].splitlines() if line]
        return self.items

    def of(self, ev: str, after: float = -math.inf, before: float = math.inf, **match) -> list:
        return [e for e in self.poll() if e['ev'] == ev and after <= e['t'] < before
                and all(e.get(k) == v for k, v in match.items())]

    def wait(self, what: str, ev: str, cond=lambda e: True, after: float = -math.inf,
             timeout: float = 30.0, dead=None, **match) -> dict:
        """Return the first event `ev` after `after` for which cond holds; fail after timeout."""
        deadline = time.monotonic() + timeout
        while True:
            hit = next((e for e in self.of(ev, after, **match) if cond(e)), None)
            if hit is not None:
                return hit
            if time.monotonic() > deadline:
                pytest.fail(f'{what}: not within {timeout:g} s'
                            + (f' (processes exited: {dead()})' if dead and dead() else ''))
            time.sleep(0.02)


@pytest.fixture(scope='module')
def lab_network():
    why = network.unavailable()
    if why:
        pytest.skip(f'no lab network on this machine: {why}')
    net = network.LabNetwork(NAME, HOSTS)
    with net:
        yield net


def _start(b, net, tmp: Path):
    """Start the graph, the recorder and the probes on their hosts; return (graph, probes)."""
    pty = tmp / 'pty'
    graph = lab_graph.sim_lab(str(pty), sim={'camera_rate': 10.0})
    env = {h: network.ros_env(net[h], DOMAIN, static_peers(net, h)) for h in HOSTS}

    def on(host, start, *args, **kw):
        return start(*args, env=env[host], prefix=net[host].prefix, **kw)
    topics = recorded_topics(DemoOptions(out=tmp, realism='ideal'))
    on('estimator_pc', b.start_tool, 'recorder', 'prb_estimator.cli.main',
       ['bag', 'record', '--out', tmp / 'bag', '--node-name', 'recorder', '--topics', *topics])
    (tmp / 'graph.json').write_text(json.dumps([dataclasses.asdict(s) for s in graph]))
    probes = {'coil_pc': ['--currents', '--arrivals',
                          'field_command=sensor_msgs/msg/MagneticField'],
              'operator': ['--operator', tmp / 'graph.json', '--rate', OPERATOR_RATE,
                           '--field', ','.join(map(str, FIELD))],
              'estimator_pc': ['--estimates',
                               '--diagnostics', ESTIMATOR_STATUS, '--arrivals',
                               'tracker/tip_pose=geometry_msgs/msg/PoseStamped',
                               'fixture_1/wrench=geometry_msgs/msg/WrenchStamped',
                               'fixture_2/wrench=geometry_msgs/msg/WrenchStamped',
                               '--publishers', '/fixture_1/wrench', '/fixture_2/wrench'],
              'visitor': ['--nodes']}
    deadline = time.monotonic() + 60
    while RECORDING not in b.log_text('recorder'):
        assert time.monotonic() < deadline and not b.dead(), b.log_text('recorder')[-2000:]
        time.sleep(0.05)
    waiting = list(graph)
    while waiting:
        for spec in list(waiting):
            if spec.executable == 'k3d40_node' and not Path(spec.params['port']).exists():
                continue
            on(lab_graph.host_of(spec), b.start_node, spec)
            waiting.remove(spec)
        assert time.monotonic() < deadline and not b.dead(), \
            f'{b.dead()}: ' + b.log_text('sim_rig_node')[-2000:]
        time.sleep(0.05)
    for key, args in probes.items():
        host = 'estimator_pc' if key == 'operator' else key
        on(host, b.start_tool, f'probe_{key}', 'prb_estimator.lab.network_probe',
           ['--log', tmp / f'{key}.jsonl', '--name', f'probe_{key}', *args])
    return graph, {h: Events(tmp / f'{h}.jsonl') for h in probes}


@pytest.fixture(scope='module')
def lab_run(lab_network, tmp_path_factory):
    """
    Run the lab graph over the network through the faults; return its timeline and files.

    Timeline times are time.monotonic() (one clock for every host), each fault's cut and
    restore as the switch made them.
    """
    from prb_estimator.ros.bringup import Bringup
    net, tmp = lab_network, tmp_path_factory.mktemp('lab_network')
    t_start = time.monotonic()
    T = {}
    with Bringup(DOMAIN, tmp / 'logs') as b:
        graph, ev = _start(b, net, tmp)
        coil, est = ev['coil_pc'], ev['estimator_pc']
        up = ev['operator'].wait('the operator brings the drivers up and arms the coils',
                                 'operator', lambda e: e['phase'] in ('enabled', 'failed'),
                                 timeout=120, dead=b.dead)
        assert up['phase'] == 'enabled', up
        est.wait('estimates at the estimator PC', 'estimate', timeout=60, dead=b.dead)
        coil.wait('currents commanded', 'currents', lambda e: e['max_abs'] > 0.01, timeout=30)
        for topic in ('tracker/tip_pose', 'fixture_1/wrench', 'fixture_2/wrench'):
            est.wait(f'{topic} at the estimator PC', 'arrival', timeout=30, topic=topic)
        # the recorder (beside the estimator) records each stream long enough before the faults
        # for the report to see it as one (gaps.MIN_MESSAGES)
        deadline = time.monotonic() + 30
        while 'publisher known: /fixture_2/wrench' not in b.log_text('recorder'):
            assert time.monotonic() < deadline, b.log_text('recorder')[-2000:]
            time.sleep(0.05)
        known = time.monotonic()
        for topic in ('tracker/tip_pose', 'fixture_1/wrench', 'fixture_2/wrench'):
            est.wait(f'{2 * MIN_MESSAGES} messages of {topic} recorded', 'arrival',
                     lambda e, t=topic: len(est.of('arrival', after=known, topic=t))
                     >= 2 * MIN_MESSAGES, after=known, timeout=30, topic=topic)
        T['running'] = time.monotonic()
        T['startup_s'] = T['running'] - t_start

        # sensor PC 2 gone for good
        net.cut('sensor_pc_2')
        T['sensor_cut'] = time.monotonic()

        # the camera PC's cable out for a few seconds
        net.cut('camera_pc')
        T['camera_cut'] = time.monotonic()
        time.sleep(CUT_S)                                  # the fault's length
        net.restore('camera_pc')
        T['camera_restored'] = time.monotonic()
        T['tracker_back'] = est.wait('tracker/tip_pose after the camera PC is back', 'arrival',
                                     after=T['camera_restored'], timeout=30,
                                     topic='tracker/tip_pose')['t']

        # the commanding host's cable out while the coils are commanded
        coil.wait('currents commanded', 'currents', lambda e: e['max_abs'] > 0.01,
                  after=T['tracker_back'])
        net.cut('estimator_pc')
        T['estimator_cut'] = time.monotonic()
        T['currents_zero'] = coil.wait('currents zero after the estimator PC is cut', 'currents',
                                       lambda e: e['max_abs'] == 0.0,
                                       after=T['estimator_cut'], timeout=10)['t']
        T['stale'] = est.wait('the estimator reports a stale field', 'diag',
                              lambda e: 'field is stale' in e['message'],
                              after=T['estimator_cut'], timeout=10)['t']
        while time.monotonic() < T['estimator_cut'] + CUT_S:       # the fault's length
            time.sleep(0.02)
        net.restore('estimator_pc')
        T['estimator_restored'] = time.monotonic()
        T['estimates_back'] = est.wait('estimates after the estimator PC is back', 'estimate',
                                       after=T['estimator_restored'], timeout=30)['t']
        T['commands_back'] = coil.wait('field_command at the coil PC again', 'arrival',
                                       after=T['estimator_restored'], timeout=30)['t']
        T['currents_back'] = coil.wait('currents commanded again', 'currents',
                                       lambda e: e['max_abs'] > 0.01,
                                       after=T['estimator_restored'], timeout=30)['t']
        T['diag_ok'] = est.wait('the estimator estimating again', 'diag',
                                lambda e: e['level'] == 0, after=T['estimates_back'],
                                timeout=30)['t']

        # sensor PC 2: dropped once its lease runs out; the recording ends without it
        T['sensor_dropped'] = est.wait('sensor PC 2 dropped from the graph', 'publishers',
                                       lambda e: e['count'] == 0, after=T['sensor_cut'],
                                       timeout=3 * LEASE_S, topic='/fixture_2/wrench')['t']
        b.stop(keys=['recorder'])
        T['recording_stopped'] = time.monotonic()
        # plugged in again: rediscovered from scratch
        net.restore('sensor_pc_2')
        T['sensor_restored'] = time.monotonic()
        T['sensor_rediscovered'] = est.wait('sensor PC 2 rediscovered', 'publishers',
                                            lambda e: e['count'] == 1,
                                            after=T['sensor_restored'], timeout=30,
                                            topic='/fixture_2/wrench')['t']
        T['sensor_back'] = est.wait('fixture_2/wrench again', 'arrival',
                                    after=T['sensor_restored'], timeout=30,
                                    topic='fixture_2/wrench')['t']
        ev['visitor'].poll()
        dead = b.dead()
        codes = b.stop()
    for e in ev.values():
        e.poll()
    T['wall_s'] = time.monotonic() - t_start
    timeline = {k: (v - T['running'] if k not in ('startup_s', 'wall_s') else v)
                for k, v in T.items()}
    (tmp / 'timeline.json').write_text(json.dumps(timeline, indent=1))
    print('lab network timeline (s after running):', json.dumps(timeline, indent=1))
    return {'T': T, 'events': ev, 'bag': tmp / 'bag', 'tmp': tmp, 'dead': dead, 'codes': codes,
            'net': net, 'graph': graph}


def test_every_process_ran_through_the_faults(lab_run):
    assert not lab_run['dead'], lab_run['dead']
    bad = {k: c for k, c in lab_run['codes'].items() if c not in (0, -2)}
    assert not bad, bad


def test_discovery_on_the_subnet_and_through_static_peers_only(lab_run):
    """
    The lab's hosts find each other by multicast, the estimator PC only through static peers.

    The tracker's shape (cameras on the coil PC → camera PC: multicast on the subnet) and the
    coil node's fields reached the estimator PC, behind the router; the visitor on that
    subnet, named by nobody, discovered the estimator PC's nodes by multicast but never one
    of the lab's.
    """
    seen = set()
    for e in lab_run['events']['visitor'].of('nodes'):
        seen |= set(e['names'])
    assert {'/estimator_node', '/recorder', '/probe_estimator_pc'} & seen, seen
    lab_nodes = {f'/{s.key}' for s in lab_run['graph'] if lab_graph.host_of(s) != 'estimator_pc'}
    assert not seen & lab_nodes, sorted(seen & lab_nodes)
    assert lab_run['events']['estimator_pc'].of('arrival', topic='tracker/tip_pose')


def test_a_host_cut_for_seconds_really_is_cut_and_resumes(lab_run):
    T, est = lab_run['T'], lab_run['events']['estimator_pc']
    during = est.of('arrival', after=T['camera_cut'] + 0.3, before=T['camera_restored'],
                    topic='tracker/tip_pose')
    assert not during, f'{len(during)} tracked tips crossed a cut cable'
    assert T['tracker_back'] - T['camera_restored'] < 5.0
    # the other hosts went on meanwhile
    assert est.of('arrival', after=T['camera_cut'] + 0.3, before=T['camera_restored'],
                  topic='fixture_1/wrench')


def test_coils_zero_and_estimator_stale_while_the_commanding_host_is_cut(lab_run):
    """
    The coil node's watchdog zeroes the currents within command_timeout + one period.

    Measured from the last field_command that reached the coil PC (what the watchdog sees), and
    bounded from the cut; the estimator says its field is stale within field_timeout + one
    diagnostics period and estimates nothing from inputs of before the cut; both resume on
    their own once the cable is back.
    """
    T, coil, est = lab_run['T'], lab_run['events']['coil_pc'], lab_run['events']['estimator_pc']
    values = {s.key: s.values() for s in lab_run['graph']}
    timeout = values['coil_field_node']['command_timeout']
    period = 1.0 / values['coil_field_node']['publish_rate']
    last_cmd = max(e['t'] for e in coil.of('arrival', before=T['estimator_cut'] + 1.0))
    assert last_cmd < T['estimator_cut'] + 0.05
    # the probe's receipt of the zero adds its delivery on the coil PC (shared memory)
    assert T['currents_zero'] - last_cmd <= timeout + period + 0.1, \
        (T['currents_zero'] - last_cmd, timeout + period)
    assert T['currents_zero'] - T['estimator_cut'] <= timeout + period + 0.1
    nonzero = coil.of('currents', after=T['currents_zero'], before=T['estimator_restored'])
    assert nonzero and all(e['max_abs'] == 0.0 for e in nonzero)
    field_timeout = values['estimator_node']['field_timeout']
    diag_period = values['estimator_node']['diagnostics_period']
    assert T['stale'] - T['estimator_cut'] <= field_timeout + diag_period + 0.5
    cut_ns = time.time_ns() - int((time.monotonic() - T['estimator_cut']) * 1e9)
    late = [e for e in est.of('estimate', after=T['estimator_cut'],
                              before=T['estimator_restored']) if e['stamp'] > cut_ns + 50e6]
    assert not late, f'{len(late)} estimates of fields stamped after the cut'
    for key in ('estimates_back', 'commands_back', 'currents_back'):
        assert T[key] - T['estimator_restored'] < 5.0, (key, T[key] - T['estimator_restored'])


def test_a_sensor_pc_gone_for_good_is_dropped_after_its_lease_and_rediscovered(lab_run):
    T, est = lab_run['T'], lab_run['events']['estimator_pc']
    dropped = T['sensor_dropped'] - T['sensor_cut']
    assert LEASE_S - 1.0 <= dropped <= LEASE_S + ANNOUNCEMENT_S + 2.0, dropped
    assert est.of('publishers', topic='/fixture_1/wrench')[-1]['count'] == 1
    assert T['sensor_rediscovered'] - T['sensor_restored'] <= ANNOUNCEMENT_S + 2.0
    assert T['sensor_back'] - T['sensor_restored'] <= ANNOUNCEMENT_S + 2.0


def test_nothing_non_finite_and_the_report_names_the_gaps(lab_run):
    from prb_estimator.ros.bag.extract import bag_index
    from prb_estimator.ros.bag.report import gaps, report
    T, ev = lab_run['T'], lab_run['events']
    assert all(e['finite'] for e in ev['coil_pc'].of('currents'))
    assert all(e['finite'] for e in ev['estimator_pc'].of('estimate'))
    idx = bag_index(lab_run['bag'])
    found, start, end = gaps(idx)
    wall = time.time_ns() - int(time.monotonic() * 1e9)        # monotonic → wall clock

    def near(g, cut, restored=None, back=None):
        """Tell whether g starts at the cut and ends between the cable back and the data back."""
        if abs(g.start_ns - (wall + cut * 1e9)) >= 1.0e9:
            return False
        if restored is None:
            return g.end_ns is None
        return (g.end_ns is not None
                and wall + restored * 1e9 - 0.5e9 < g.end_ns < wall + back * 1e9 + 1.5e9)

    def listed():
        cuts = ('camera_cut', 'estimator_cut', 'sensor_cut')
        return ('cuts at ' + ', '.join(f'{k} {wall + T[k] * 1e9:.0f}' for k in cuts)
                + ' ns; gaps:\n' + '\n'.join(g.describe(start, end) for g in found))
    # the data is back when the probes saw it arrive again (rediscovery takes its own time, for
    # each participant: the recorder beside the estimator may find the camera PC again after
    # the probe there did, and when the estimator PC's own cable went out before it had, the
    # camera's gap in the bag lasts until that cable is back and the link rediscovered)
    link_back = max(T['estimates_back'], T['commands_back'], T['currents_back'])

    def camera_back(g):
        late = g.end_ns is not None and g.end_ns > wall + T['estimator_cut'] * 1e9
        return link_back if late else T['tracker_back']
    camera = [g for g in found
              if near(g, T['camera_cut'], T['camera_restored'], camera_back(g))]
    assert camera and '/tracker/shape' in camera[0].topics, listed()
    assert '/field' not in camera[0].topics
    link = [g for g in found if near(g, T['estimator_cut'], T['estimator_restored'], link_back)]
    assert link and {'/field', '/coil_currents', '/fixture_1/wrench', '/prb/tip_pose'} <= set(
        link[0].topics), listed()
    gone = [g for g in found if near(g, T['sensor_cut'])]
    assert gone and gone[0].topics == ('/fixture_2/wrench',), listed()
    rep = report(lab_run['bag'], lab_run['tmp'] / 'report', plots=False)
    notes = [n for n in rep.notes if n.startswith('gap from')]
    assert len(notes) >= 3 and any('/fixture_2/wrench' in n and 'the end' in n for n in notes)
    for t in ('/prb/tip_pose', '/prb/contact_1/wrench', '/prb/shape', '/coil_currents'):
        msgs = idx.messages(t)
        for k in range(len(msgs)):
            m = msgs.get(k)
            assert m is not None and all(math.isfinite(v) for v in _numbers(m)), t


def _numbers(msg):
    """Yield every float of a message, depth first."""
    if isinstance(msg, float):
        yield msg
    elif isinstance(msg, (list, tuple)) or type(msg).__name__ == 'array':
        for v in msg:
            yield from _numbers(v)
    elif hasattr(msg, 'get_fields_and_field_types'):
        for name in msg.get_fields_and_field_types():
            yield from _numbers(getattr(msg, name))


def test_estimates_across_hosts_equal_those_of_one_process(lab_run):
    """
    `prb bag replay` of the bag (one process, no network) reproduces every live estimate.

    In the order the node published them: the coil node publishes each command's stamp on
    every field until the next command, so stamps repeat. The recorder stops while the node
    publishes, and its topics arrive each on its own reader: the last estimate's record may be
    in the bag without that estimate's message of one topic, or the other way round, so the two
    may differ by that one estimate at the end.
    """
    from prb_estimator.cli.main import main as prb
    from test_bag_replay_reproduces import _estimates
    out = lab_run['tmp'] / 'replay'
    assert prb(['bag', 'replay', str(lab_run['bag']), '--out', str(out)]) == 0
    live = _estimates(out, '/live')
    again = {t: v for t, v in _estimates(out, '').items() if not t.startswith('/live/')}
    assert set(live) == set(again) and '/prb/tip_pose' in live, (sorted(live), sorted(again))
    for t in live:
        assert abs(len(live[t]) - len(again[t])) <= 1, (t, len(live[t]), len(again[t]))
        differ = sum(a != b for a, b in zip(live[t], again[t]))
        assert not differ, f'{t}: {differ} of {len(live[t])} estimates differ'
    assert len(live['/prb/tip_pose']) > 50
