"""
Discovery through a Fast DDS discovery server on a lab network (docs/lab-network.md).

Three hosts (prb_estimator.lab.network, each with its own /dev/shm): the server PC runs the
wheels' discovery server (`fast-discovery-server -i 0`) on its address; a talker on the lab's
subnet publishes a topic of the package (tracker/tip_pose), one of no type the recorder knows
(lab/chatter) and fixture_1/wrench; on the second subnet, behind the router that multicast does
not cross and with no ROS_STATIC_PEERS, a probe subscribes and two `prb bag record` processes
record them (fixture_1/wrench as the default recording's pattern fixture_{i}/wrench), one a
plain client of the server and one with ROS_SUPER_CLIENT=TRUE. Every ROS process sets
ROS_DISCOVERY_SERVER to the server, but for a control probe beside the listener (multicast on its
subnet only). The message crosses, and not to the control; the plain recorder records the topic
it subscribes to ahead (a type it knows), but the topics it can only find in the graph (a name of
no type it knows, a topic of a pattern) need the super client. Skipped, with the reason, where
network namespaces cannot be made or the server does not run.
"""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import sysconfig
import time
from pathlib import Path

import pytest

from prb_estimator.lab import network
from test_lab_network import Events

pytestmark = pytest.mark.graph

DOMAIN = 83
NAME = f'prbnet{DOMAIN}'
HOSTS = {'server_pc': 'lab', 'talker_pc': 'lab', 'listener_pc': 'office'}
PORT = 11811
SERVER = Path(sys.prefix) / 'bin' / 'fast-discovery-server'
# the wheels' server finds its libraries only on this loader path
LIBRARY_PATH = os.pathsep.join([str(Path(sys.prefix) / 'lib'),
                                str(Path(sysconfig.get_paths()['purelib']) / 'ros_fastrtps.libs')])
KNOWN, GRAPH_ONLY = '/tracker/tip_pose', '/lab/chatter'
# a topic of the default recording's patterns (docs/interfaces.md): found in the graph only
PATTERN, PATTERNED = 'fixture_{i}/wrench', '/fixture_1/wrench'
STAMPED = 'geometry_msgs/msg/PoseStamped'
WRENCH = 'geometry_msgs/msg/WrenchStamped'
PUBLISHER_SEEN = 'publisher known:'         # prb_estimator.ros.bag.record.PUBLISHER_SEEN


def server_unavailable() -> str | None:
    """Return why the wheels' discovery server cannot run here, None when it can."""
    if not SERVER.is_file():
        return f'no {SERVER} (the wheels ship it)'
    try:
        r = subprocess.run([str(SERVER), '-h'], capture_output=True, text=True, timeout=10,
                           env={**os.environ, 'LD_LIBRARY_PATH': LIBRARY_PATH})
    except (OSError, subprocess.SubprocessError) as exc:
        return f'{SERVER} does not start: {exc}'
    if 'discovery' not in r.stdout + r.stderr:
        return f'{SERVER} -h: {(r.stdout + r.stderr).strip()[:200]}'
    return None


@pytest.fixture(scope='module')
def server_network():
    why = network.unavailable() or server_unavailable()
    if why:
        pytest.skip(f'no discovery server on a lab network here: {why}')
    with network.LabNetwork(NAME, HOSTS) as net:
        yield net


def _wait_log(path: Path, text: str, what: str, timeout: float, dead) -> None:
    deadline = time.monotonic() + timeout
    while not (path.exists() and text in path.read_text(errors='replace')):
        if time.monotonic() > deadline:
            pytest.fail(f'{what}: not within {timeout:g} s'
                        + (f' (processes exited: {dead()})' if dead() else ''))
        time.sleep(0.02)


def test_a_message_crosses_subnets_through_the_discovery_server(server_network, tmp_path):
    from prb_estimator.ros.bag.extract import bag_index
    from prb_estimator.ros.bringup import Bringup
    net = server_network
    server = net['server_pc']
    env = {h: {**network.ros_env(net[h], DOMAIN),
               'ROS_DISCOVERY_SERVER': f'{server.address}:{PORT}'} for h in HOSTS}
    log = tmp_path / 'server.log'
    with open(log, 'wb') as f:
        srv = subprocess.Popen(server.command([SERVER, '-i', '0', '-l', server.address,
                                               '-p', PORT]),
                               env={**os.environ, 'LD_LIBRARY_PATH': LIBRARY_PATH}, stdout=f,
                               stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                               start_new_session=True)
    try:
        with Bringup(DOMAIN, tmp_path / 'logs') as b:
            def dead():
                return {**b.dead(), **({'server': srv.returncode}
                                       if srv.poll() is not None else {})}
            _wait_log(log, 'Server is running', 'the discovery server', 10, dead)

            def on(host, key, module, args, **extra):
                b.start_tool(key, module, args, env={**env[host], **extra},
                             prefix=net[host].prefix)
            on('talker_pc', 'talker', 'prb_estimator.lab.network_probe',
               ['--log', tmp_path / 'talker.jsonl', '--name', 'talker', '--rate', 20,
                '--talk', f'{KNOWN}={STAMPED}', f'{GRAPH_ONLY}={STAMPED}',
                f'{PATTERNED}={WRENCH}'])
            on('listener_pc', 'listener', 'prb_estimator.lab.network_probe',
               ['--log', tmp_path / 'listener.jsonl', '--name', 'listener',
                '--arrivals', f'{KNOWN}={STAMPED}'])
            # the control: beside it, the same probe without the server (multicast only)
            b.start_tool('alone', 'prb_estimator.lab.network_probe',
                         ['--log', tmp_path / 'alone.jsonl', '--name', 'alone',
                          '--arrivals', f'{KNOWN}={STAMPED}'],
                         env=network.ros_env(net['listener_pc'], DOMAIN),
                         prefix=net['listener_pc'].prefix)
            for key, extra in (('plain', {}), ('super', {'ROS_SUPER_CLIENT': 'TRUE'})):
                on('listener_pc', key, 'prb_estimator.cli.main',
                   ['bag', 'record', '--out', tmp_path / key, '--node-name', f'recorder_{key}',
                    '--topics', KNOWN, GRAPH_ONLY, PATTERN], **extra)
            listener = Events(tmp_path / 'listener.jsonl')
            arrived = listener.wait('the talker\'s message at the listener, a subnet away',
                                    'arrival', timeout=20, dead=dead, topic=KNOWN)
            logs = b.log_dir
            _wait_log(logs / 'super.log', f'{PUBLISHER_SEEN} {GRAPH_ONLY}',
                      'the super client finds the graph-only topic', 10, dead)
            _wait_log(logs / 'super.log', f'{PUBLISHER_SEEN} {PATTERNED}',
                      'the super client finds the pattern\'s topic', 10, dead)
            _wait_log(logs / 'super.log', f'{PUBLISHER_SEEN} {KNOWN}',
                      'the super client finds the known topic', 10, dead)
            _wait_log(logs / 'plain.log', f'{PUBLISHER_SEEN} {KNOWN}',
                      'the plain client finds the topic it subscribed to ahead', 10, dead)
            # the plain recorder goes on discovering (every 0.25 s) for 20 more messages
            t_plain = time.monotonic()
            listener.wait('20 more messages at the listener', 'arrival',
                          lambda e: len(listener.of('arrival', after=t_plain, topic=KNOWN)) >= 20,
                          after=t_plain, timeout=10, dead=dead, topic=KNOWN)
            assert not dead(), dead()
            codes = b.stop()
    finally:
        if srv.poll() is None:
            os.killpg(srv.pid, signal.SIGINT)
            try:
                srv.wait(timeout=5)
            except subprocess.TimeoutExpired:
                os.killpg(srv.pid, signal.SIGKILL)
                srv.wait()
    assert all(c in (0, -2) for c in codes.values()), codes
    assert arrived['stamp'] > 0
    plain, sup = bag_index(tmp_path / 'plain'), bag_index(tmp_path / 'super')
    assert all(len(sup.messages(t)) > 0 for t in (KNOWN, GRAPH_ONLY, PATTERNED))
    assert len(plain.messages(KNOWN)) > 0
    for t in (GRAPH_ONLY, PATTERNED):
        assert t not in plain.topics, f'a plain client found {t}, never subscribed to'
        assert f'{PUBLISHER_SEEN} {t}' not in b.log_text('plain')
    alone = Events(tmp_path / 'alone.jsonl')
    assert not alone.of('arrival'), 'a message crossed the router without the server'
