"""
Check launch/rig.launch.py against a stand-in `launch` / `launch_ros`.

The wheel install has no `launch`: the launch file runs against stand-in modules (those of
test_lab_graph.py, with launch arguments and substitutions), which record what it would start:
executables, namespaces, params files, parameters, remappings, and the lifecycle transitions
of each managed node. Launch substitutions are resolved with the arguments' defaults or the
values given, then every node's parameters are read by the one loader (prb_estimator.core.
parameters), so a wrong name or value fails here.
"""
import runpy
import sys
import types
from pathlib import Path

import pytest
from launch_standin import lifecycle_transitions
from lifecycle_msgs.msg import Transition

from prb_estimator.core.parameters import SCHEMAS, load
from prb_estimator.core.parameters.files import config_path

ROOT = Path(__file__).resolve().parent.parent
RIG = ROOT / 'launch' / 'rig.launch.py'


class Config:
    """Stand-in LaunchConfiguration: the name of a launch argument."""

    def __init__(self, variable_name):
        self.name = variable_name

    def __eq__(self, other):
        return isinstance(other, Config) and other.name == self.name

    def __repr__(self):
        return f'LaunchConfiguration({self.name!r})'


def stand_in(monkeypatch) -> None:
    """Install the stand-in modules; each action becomes a tuple or dict that says what it is."""
    def node(managed):
        return lambda **kw: dict(kw, managed=managed)

    launch = types.ModuleType('launch')
    launch.LaunchDescription = lambda actions: list(actions)
    actions = types.ModuleType('launch.actions')
    actions.EmitEvent = lambda event: ('emit', event)
    actions.RegisterEventHandler = lambda handler: ('handler', handler)
    actions.DeclareLaunchArgument = lambda name, default_value=None, description='': (
        'argument', name, default_value, description)
    events = types.ModuleType('launch.events')
    events.matches_action = lambda action: action
    substitutions = types.ModuleType('launch.substitutions')
    substitutions.LaunchConfiguration = Config
    ros_actions = types.ModuleType('launch_ros.actions')
    ros_actions.Node, ros_actions.LifecycleNode = node(False), node(True)
    handlers = types.ModuleType('launch_ros.event_handlers')
    handlers.OnStateTransition = lambda target_lifecycle_node, goal_state, entities: (
        target_lifecycle_node, goal_state, entities)
    lifecycle = types.ModuleType('launch_ros.events.lifecycle')
    lifecycle.ChangeState = lambda lifecycle_node_matcher, transition_id: (
        lifecycle_node_matcher, transition_id)
    for name, mod in [('launch', launch), ('launch.actions', actions), ('launch.events', events),
                      ('launch.substitutions', substitutions),
                      ('launch_ros', types.ModuleType('launch_ros')),
                      ('launch_ros.actions', ros_actions), ('launch_ros.event_handlers', handlers),
                      ('launch_ros.events', types.ModuleType('launch_ros.events')),
                      ('launch_ros.events.lifecycle', lifecycle)]:
        monkeypatch.setitem(sys.modules, name, mod)


def rig(monkeypatch, **given):
    """
    Run the rig launch file; return (nodes, arguments, transitions).

    nodes: {(name, namespace): the node's keyword arguments, substitutions resolved with
    `given` over the defaults}; arguments: {name: (default, description)}; transitions:
    {(name, namespace): transition ids in the order they take effect}.
    """
    stand_in(monkeypatch)
    ld = runpy.run_path(str(RIG))['generate_launch_description']()
    arguments = {a[1]: (a[2], a[3]) for a in ld if isinstance(a, tuple) and a[0] == 'argument'}
    assert not set(given) - set(arguments), 'not a launch argument'
    values = {n: given.get(n, d) for n, (d, _) in arguments.items()}

    def resolve(v):
        if isinstance(v, Config):
            assert v.name in values, f'{v.name} is not declared'
            return values[v.name]
        if isinstance(v, dict):
            return {k: resolve(x) for k, x in v.items()}
        if isinstance(v, (list, tuple)):
            return type(v)(resolve(x) for x in v)
        return v

    def key(kw):
        return kw['name'], kw.get('namespace', '')

    made = [a for a in ld if isinstance(a, dict)]
    nodes = {key(kw): resolve(kw) for kw in made}
    assert len(nodes) == len(made), 'two nodes of one name in one namespace'
    transitions = {}
    transitions.update(lifecycle_transitions(ld, key))
    return nodes, arguments, transitions


def files_and_params(kw):
    """Split a node's parameters into (params files, one dict of values) (files come first)."""
    files = [p for p in kw['parameters'] if isinstance(p, str)]
    params = [p for p in kw['parameters'] if isinstance(p, dict)]
    assert len(params) <= 1 and kw['parameters'] == files + params
    return files, params[0] if params else {}


def test_rig_starts_the_drivers_and_the_estimator_with_the_shipped_files(monkeypatch):
    nodes, _, transitions = rig(monkeypatch)
    assert sorted(nodes) == [('coil_field_node', ''), ('estimator_node', ''),
                             ('k3d40_node', 'fixture_1'), ('k3d40_node', 'fixture_2'),
                             ('stereo_tracker_node', '')]
    managed = {k for k, kw in nodes.items() if kw['managed']}
    assert managed == set(nodes) - {('estimator_node', '')}
    assert transitions == {k: [Transition.TRANSITION_CONFIGURE, Transition.TRANSITION_ACTIVATE]
                           for k in managed}
    for (name, ns), kw in nodes.items():
        assert kw['package'] == 'prb_estimator' and kw['executable'] == name
        files, params = files_and_params(kw)
        assert files[0] == str(config_path(SCHEMAS[name].config))      # the shipped file first
        assert params.get('start_active', False) is False      # the transitions bring it up
        load(SCHEMAS[name], files, params, namespace='/' + ns)         # names and values valid
    assert 'sim_rig_node' not in {name for name, _ in nodes}


def test_rig_sensors_ports_and_calibration_files_are_launch_arguments(monkeypatch, tmp_path):
    sensor = tmp_path / 'sensor_b.yaml'
    report = [16.31, 0.42, -0.27, -0.35, 16.74, 0.18, 0.22, -0.51, 16.05]
    sensor.write_text('/**/k3d40_node:\n  ros__parameters:\n'
                      f'    calibration_matrix: {report}\n')
    nodes, arguments, _ = rig(monkeypatch, fixture_2_port='/dev/serial/by-id/gsv8-b',
                              fixture_2_config=str(sensor))
    assert arguments['fixture_1_port'][0] == '/dev/ttyACM0'
    assert arguments['fixture_1_config'][0] == str(config_path('k3d40.yaml'))
    one, two = nodes[('k3d40_node', 'fixture_1')], nodes[('k3d40_node', 'fixture_2')]
    files, params = files_and_params(two)
    assert params == {'port': '/dev/serial/by-id/gsv8-b', 'frame_id': 'fixture_2',
                      'start_active': False}
    got = load(SCHEMAS['k3d40_node'], files, params, namespace='/fixture_2').values
    assert got['calibration_matrix'] == report and got['port'] == '/dev/serial/by-id/gsv8-b'
    default = load(SCHEMAS['k3d40_node'], *files_and_params(one), namespace='/fixture_1').values
    assert default['calibration_matrix'] == SCHEMAS['k3d40_node']['calibration_matrix'].default
    assert default['port'] == '/dev/ttyACM0' and default['frame_id'] == 'fixture_1'


def test_rig_cameras_are_remapped_onto_the_labs_drivers(monkeypatch, tmp_path):
    cameras = tmp_path / 'cameras.yaml'
    pose = [0.05, 0.0, 0.3, 1.0, 0.0, 0.0, 0.0]
    cameras.write_text('/**/stereo_tracker_node:\n  ros__parameters:\n'
                       f'    camera_top_pose: {pose}\n')
    given = {'camera_top_image': '/top/image_rect', 'camera_top_info': '/top/camera_info',
             'camera_side_image': '/side/image_rect', 'camera_side_info': '/side/camera_info'}
    nodes, _, _ = rig(monkeypatch, camera_calibration=str(cameras), **given)
    tracker = nodes[('stereo_tracker_node', '')]
    assert dict(tracker['remappings']) == {
        'camera_top/image_raw': '/top/image_rect', 'camera_top/camera_info': '/top/camera_info',
        'camera_side/image_raw': '/side/image_rect',
        'camera_side/camera_info': '/side/camera_info'}
    files, params = files_and_params(tracker)
    assert files == [str(config_path('stereo_tracker.yaml')), str(cameras)]
    assert load(SCHEMAS['stereo_tracker_node'], files, params).values['camera_top_pose'] == pose
    default, _, _ = rig(monkeypatch)
    assert dict(default[('stereo_tracker_node', '')]['remappings']) == {
        f'{c}/{t}': f'{c}/{t}' for c in ('camera_top', 'camera_side')
        for t in ('image_raw', 'camera_info')}
    # the coils take the magnet's pose from the tracker, as in the simulated lab
    assert dict(nodes[('coil_field_node', '')]['remappings']) == {'tip_pose': 'tracker/tip_pose'}


@pytest.mark.parametrize('name', ['rig.launch.py', 'sim_lab.launch.py'])
def test_setup_installs_the_launch_file(name):
    from glob import glob
    setup = (ROOT / 'setup.py').read_text()
    assert "('share/' + PACKAGE + '/launch', glob('launch/*.launch.py'))" in setup
    assert str(Path('launch') / name) in glob('launch/*.launch.py', root_dir=ROOT)
