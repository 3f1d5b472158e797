"""
One description of the lab graph.

Launch/sim_lab.launch.py starts exactly the nodes, namespaces, config files, parameters and
remappings that `prb demo` starts (the launch file is run here against a stand-in `launch` /
`launch_ros`, which the wheel install does not have).
"""
import runpy
import sys
import types
from pathlib import Path

import pytest
from launch_standin import lifecycle_transitions

from prb_estimator.lab import demo
from prb_estimator.lab import graph as lab_graph
from prb_estimator.core.parameters import ParameterError

ROOT = Path(__file__).resolve().parent.parent


def launch_nodes(monkeypatch) -> tuple[list[dict], dict]:
    """
    Return the nodes the launch file creates and the transitions it asks.

    The keyword arguments of every launch_ros Node / LifecycleNode the launch file creates,
    and the lifecycle transitions it asks of each managed one ({node name+ns: [transition ids
    in the order they take effect]}).
    """
    made, transitions = [], {}

    def node(managed):
        def make(**kw):
            kw = dict(kw, managed=managed)
            made.append(kw)
            return kw
        return make

    def key(kw):
        return (kw['name'], kw.get('namespace', ''))

    launch = types.ModuleType('launch')
    launch.LaunchDescription = lambda actions: list(actions)
    launch_actions = types.ModuleType('launch.actions')
    launch_actions.EmitEvent = lambda event: ('emit', event)
    launch_actions.RegisterEventHandler = lambda handler: ('handler', handler)
    launch_events = types.ModuleType('launch.events')
    launch_events.matches_action = lambda action: action
    actions = types.ModuleType('launch_ros.actions')
    actions.Node, actions.LifecycleNode = node(False), node(True)
    handlers = types.ModuleType('launch_ros.event_handlers')
    handlers.OnStateTransition = lambda target_lifecycle_node, goal_state, entities: (
        target_lifecycle_node, goal_state, entities)
    lifecycle = types.ModuleType('launch_ros.events.lifecycle')
    lifecycle.ChangeState = lambda lifecycle_node_matcher, transition_id: (
        lifecycle_node_matcher,
        transition_id,
    )
    for name, mod in [
        ('launch', launch),
        ('launch.actions', launch_actions),
        ('launch.events', launch_events),
        ('launch_ros', types.ModuleType('launch_ros')),
        ('launch_ros.actions', actions),
        ('launch_ros.event_handlers', handlers),
        ('launch_ros.events', types.ModuleType('launch_ros.events')),
        ('launch_ros.events.lifecycle', lifecycle),
    ]:
        monkeypatch.setitem(sys.modules, name, mod)
    ld = runpy.run_path(str(ROOT / 'launch' / 'sim_lab.launch.py'))[
        'generate_launch_description'
    ]()
    assert [a for a in ld if isinstance(a, dict)] == made
    transitions.update(lifecycle_transitions(ld, key))
    return made, transitions


class RecordingBringup:
    """Bringup's interface, recording what would be started."""

    def __init__(self):
        self.started = []

    def start(
        self,
        name,
        module,
        *,
        namespace=None,
        params=None,
        params_file=None,
        remaps=None,
        extra_args=None,
        nice=0,
    ):
        self.started.append(
            dict(
                name=name,
                module=module,
                namespace=namespace or '',
                params=dict(params or {}),
                params_file=params_file,
                remaps=dict(remaps or {}),
            )
        )

    def start_node(self, spec, nice=0):
        from prb_estimator.ros.bringup import Bringup
        Bringup.start_node(self, spec, nice)

    def dead(self):
        return {}

    def log_text(self, key):
        return ''


def _normal(value, pty: str):
    if isinstance(value, str):
        return value.replace(pty, '<pty>')
    if isinstance(value, dict):
        return {k: _normal(v, pty) for k, v in value.items()}
    return value


def test_launch_file_starts_the_demo_graph(monkeypatch, tmp_path):
    (tmp_path / 'pty').mkdir()
    for k in range(len(demo.CONTACTS)):
        (tmp_path / 'pty' / f'fixture_{k + 1}').touch()
    # the demo's default realism, lab, writes one
    (tmp_path / 'pty' / 'field_map.npz').touch()
    b = RecordingBringup()
    # (without the calibration run: the positions-only estimator_node runs live, as the launch
    # file starts it)
    graph = demo.start_nodes(b, tmp_path, demo.DemoOptions(out=tmp_path, calibration_steps=0))
    assert [spec.key for spec in graph] == [
        'sim_rig_node',
        'coil_field_node',
        'fixture_1/k3d40_node',
        'fixture_2/k3d40_node',
        'stereo_tracker_node',
        'estimator_node',
    ]
    ours = sorted(
        (
            s['name'],
            s['namespace'],
            str(s['params_file']),
            _normal(s['params'], str(tmp_path / 'pty')),
            s['remaps'],
        )
        for s in b.started
    )
    theirs = []
    made, transitions = launch_nodes(monkeypatch)
    from lifecycle_msgs.msg import Transition
    managed = {(spec.name, spec.namespace) for spec in graph if spec.managed}
    assert managed == {
        ('coil_field_node', ''),
        ('k3d40_node', 'fixture_1'),
        ('k3d40_node', 'fixture_2'),
        ('stereo_tracker_node', ''),
    }
    assert {(kw['name'], kw.get('namespace', '')) for kw in made if kw.pop('managed')} == managed
    assert transitions == {
        k: [Transition.TRANSITION_CONFIGURE, Transition.TRANSITION_ACTIVATE] for k in managed
    }
    for kw in made:
        assert kw['package'] == 'prb_estimator' and kw['executable'] == kw['name']
        files = [p for p in kw['parameters'] if isinstance(p, str)]
        params = [p for p in kw['parameters'] if isinstance(p, dict)]
        # file first
        assert len(files) <= 1 and len(params) <= 1 and kw['parameters'] == files + params
        theirs.append(
            (
                kw['name'],
                kw.get('namespace', ''),
                files[0] if files else 'None',
                _normal(params[0] if params else {}, lab_graph.PTY_DIR),
                dict(kw['remappings']),
            )
        )
    assert sorted(theirs) == ours
    by_key = {(n, ns): p for n, ns, _, p, _ in ours}
    # the demo's K3D40 nodes get the emulated sensors' calibration matrix, their ports from the rig
    k3d40 = by_key[('k3d40_node', 'fixture_1')]
    assert k3d40['calibration_matrix'] == lab_graph.SENSOR_CALIBRATION
    assert by_key[('k3d40_node', 'fixture_2')]['port'] == '<pty>/fixture_2'
    assert by_key[('coil_field_node', '')]['magnet_position'] == lab_graph.MAGNET_START


def test_k3d40_nodes_of_the_demo_use_the_emulated_sensors_calibration_matrix(tmp_path):
    from prb_estimator.core.gsv8.emulator import default_calibration
    REPORT_C = default_calibration().ravel().tolist()        # the emulated sensors' matrix
    specs = [s for s in lab_graph.sim_lab(str(tmp_path)) if s.executable == 'k3d40_node']
    assert [s.namespace for s in specs] == ['fixture_1', 'fixture_2']
    assert all(s.values()['calibration_matrix'] == REPORT_C for s in specs)


def test_a_wrong_graph_parameter_fails_when_the_graph_is_made():
    with pytest.raises(ParameterError, match='prb_set'):
        lab_graph.sim_lab(prb_set='table2')
    with pytest.raises(ParameterError, match='image_qos'):
        lab_graph.sim_lab(image_qos='fast')
