"""
Check every node started with its shipped config file in two namespaces.

Every node started in two namespaces with its shipped config file, as README documents
(`--ros-args -r __ns:=/NS --params-file config/<node>.yaml`), holds every value of the file
(read back over the parameter services); estimator_node and `prb solve --params` read the same
PRB model from a file for every PRB set; README's QoS table says what the running nodes offer
and request (reliability and durability, from the graph: DDS does not tell the depth).
"""
import re
from pathlib import Path

import pytest

from prb_estimator.ros.bringup import Bringup, call_service
from prb_estimator.core.model.params import NAMED, prb_from_values
from prb_estimator.core.parameters.estimator_node import load_params_file
from prb_estimator.core.parameters import NODES, SCHEMAS, load
from prb_estimator.core.parameters.files import config_path, params_yaml

from graph import spin_until

pytestmark = pytest.mark.graph

NAMESPACES = ('lab_a', 'lab/b')
FIT_LISTS = {'prb_set': '', 'prb.gamma': [0.15, 0.35, 0.35, 0.15], 'prb.k_eta': [2.0, 4.0, 2.5],
             'prb.k_theta': [2.2, 4.4, 2.1]}
PRB_CASES = {f'set_{n}': {'prb_set': n} for n in sorted(NAMED)}
PRB_CASES['set_five'] = {'prb_set': '', 'prb.gamma1': 0.2, 'prb.k_eta2': 2.0, 'prb.k_eta3': 5.0,
                         'prb.k_theta2': 2.5, 'prb.k_theta3': 4.5}
PRB_CASES['set_lists'] = FIT_LISTS
# endpoints only some settings make (fused / tracked_shape modes, the heartbeat gate)
OPTIONAL_TOPICS = {'tracker/shape', 'prb/contact_1/force_covariance', 'heartbeat'}


def get_parameters(node, fqn: str, names: list, timeout: float = 30.0) -> dict:
    """
    Return {name: value} from the node's get_parameters service.

    {name: value} from the node's get_parameters service, once it has declared them all (the
    service answers from the node's constructor on, before the declarations).
    """
    import time
    from rcl_interfaces.srv import GetParameters
    from rclpy.parameter import parameter_value_to_python
    cli = node.create_client(GetParameters, f'{fqn}/get_parameters')
    deadline = time.monotonic() + timeout
    try:
        assert spin_until(
            node, cli.service_is_ready, timeout
        ), f'{fqn}/get_parameters never came up'

        # sent again should Fast DDS drop the answer (bringup.call_service)
        def get(request):
            return call_service(
                cli, request, timeout, wait=lambda f, s: spin_until(node, f.done, s)
            )
        while True:
            res = get(GetParameters.Request(names=[names[-1]]))
            if res.values and res.values[0].type:       # the last one is declared
                break
            assert time.monotonic() < deadline, f'{fqn} never declared {names[-1]}'
            spin_until(node, lambda: False, 0.2)
        values = [
            parameter_value_to_python(v) for v in get(GetParameters.Request(names=names)).values
        ]
        assert len(values) == len(names), (fqn, len(values))
        return {n: (list(v) if not isinstance(v, (str, bool, int, float)) and v is not None else v)
                for n, v in zip(names, values)}
    finally:
        node.destroy_client(cli)


def documented_qos() -> dict:
    """
    Read the QoS table of docs/nodes.md.

    Return {(node, 'publishes'|'subscribes', relative topic): (reliability, durability)}.
    """
    text = (Path(__file__).resolve().parent.parent / 'docs' / 'nodes.md').read_text()
    start = text.index('| node | publishes | subscribes |')
    table = text[start:].split('\n\n')[0].splitlines()[2:]
    out = {}
    for row in table:
        node, *cells = [c.strip() for c in row.strip('|').split('|')]
        for kind, cell in zip(('publishes', 'subscribes'), cells):
            for part in cell.split(';'):
                names, _, spec = part.partition(':')
                m = re.search(r'\b(R|BE), (TL|V), \d+', spec)
                if not m:
                    continue
                for name in re.findall(r'`([^`]+)`', names):
                    topics = ([name.replace('{top,side}', c) for c in ('top', 'side')]
                              if '{' in name else [name])
                    for topic in topics:
                        topic = topic.replace('<i>', '1').replace('measurement_topic',
                                                                  'tracker/tip_pose')
                        out[(node, kind, topic)] = m.groups()
    return out


def same(a, b) -> bool:
    """Equal values; floats to 1e-12 relative (they pass through YAML and DDS as doubles)."""
    if isinstance(b, list):
        return isinstance(a, list) and len(a) == len(b) and all(same(x, y) for x, y in zip(a, b))
    if isinstance(b, float):
        return isinstance(a, float) and a == pytest.approx(b, rel=1e-12, abs=0.0)
    return type(a) is type(b) and a == b


def test_shipped_configs_in_two_namespaces_and_prb_sets(ros_domain_id, rclpy_node, tmp_path):
    started = {}
    # a sensor's own calibration matrix (its test report) in a file of its own
    report = tmp_path / 'k3d40_report.yaml'
    report_c = [16.52, 0.21, -0.34, -0.18, 16.47, 0.27, 0.41, -0.15, 16.58]
    report.write_text(params_yaml(SCHEMAS['k3d40_node'], {'calibration_matrix': report_c}))
    with Bringup(ros_domain_id, tmp_path / 'logs') as b:
        for node in NODES:
            for ns in NAMESPACES:
                extra = (
                    {'pty_dir': str(tmp_path / ns.replace('/', '_'))}
                    if node == 'sim_rig_node'
                    else None
                )
                cfg = (report if (node, ns) == ('k3d40_node', 'lab/b')
                       else config_path(SCHEMAS[node].config))
                b.start(node, f'prb_estimator.ros.nodes.{node}', namespace=ns, params_file=cfg,
                        params=extra)
                started[f'/{ns}/{node}'] = (node, ns, extra or {}, cfg)
        prb_files = {}
        for case, values in PRB_CASES.items():
            f = tmp_path / f'{case}.yaml'
            f.write_text(params_yaml(SCHEMAS['estimator_node'], values))
            prb_files[case] = f
            b.start(
                'estimator_node',
                'prb_estimator.ros.nodes.estimator_node',
                namespace=case,
                params_file=f,
            )

        for fqn, (node, ns, extra, cfg) in started.items():
            s = SCHEMAS[node]
            want = load(s, [cfg], namespace=ns).values
            got = get_parameters(rclpy_node, fqn, s.names)
            assert not b.dead(), b.dead()
            for name, value in want.items():
                if name not in extra:
                    assert same(got[name], value), (fqn, name, got[name], value)

        # start-up provenance: the calibration matrix differs from the default and says where it
        # came from
        log = b.log_text('lab/b/k3d40_node')
        want = f'calibration_matrix = {report_c} (from {report} [/**/k3d40_node])'
        assert want in log, log[-2000:]
        assert 'tare_seconds =' not in log          # a value at its default is not reported

        from rclpy.qos import DurabilityPolicy, ReliabilityPolicy
        rel = {ReliabilityPolicy.RELIABLE: 'R', ReliabilityPolicy.BEST_EFFORT: 'BE'}
        dur = {DurabilityPolicy.TRANSIENT_LOCAL: 'TL', DurabilityPolicy.VOLATILE: 'V'}
        table, checked = documented_qos(), 0
        assert len(table) > 25
        for (node, kind, topic), want in table.items():
            fqn = f'/lab_a/{topic}'
            infos = (rclpy_node.get_publishers_info_by_topic if kind == 'publishes'
                     else rclpy_node.get_subscriptions_info_by_topic)(fqn)
            infos = [i for i in infos if i.node_name == node and i.node_namespace == '/lab_a']
            if not infos and topic in OPTIONAL_TOPICS:
                continue
            assert infos, f'README: {node} {kind} {topic}, but the graph has no such endpoint'
            got = (
                rel.get(infos[0].qos_profile.reliability),
                dur.get(infos[0].qos_profile.durability),
            )
            assert got == want, (node, kind, topic, got, want)
            checked += 1
        assert checked > 25, checked

        est = SCHEMAS['estimator_node']
        for case, f in prb_files.items():
            node_values = get_parameters(rclpy_node, f'/{case}/estimator_node', est.names)
            params, rod = load_params_file(f, namespace=f'/{case}')
            assert prb_from_values(node_values) == params, case
            assert (rod.length, rod.youngs_modulus, rod.second_moment) == (
                node_values['length'],
                node_values['youngs_modulus'],
                node_values['second_moment'],
            )
        assert not b.dead(), {k: b.log_text(k)[-1500:] for k in b.dead()}
