"""
Launch the estimation pipeline on a real rig: the drivers and the estimator.

    ros2 launch prb_estimator rig.launch.py fixture_1_port:=/dev/serial/by-id/... \
        fixture_1_config:=sensor_a.yaml camera_calibration:=cameras.yaml \
        camera_top_image:=/top/image_raw camera_top_info:=/top/camera_info ...

Starts coil_field_node, one k3d40_node per fixture (namespace fixture_<i>, frame fixture_<i>),
stereo_tracker_node and estimator_node, each with its shipped config file
(share/prb_estimator/config/<node>.yaml, the schemas' defaults). The managed drivers
(coil_field_node, the k3d40_nodes, stereo_tracker_node) start unconfigured (start_active false)
and are brought up by their lifecycle transitions: configure at start, activate once inactive
(a failed configure leaves one unconfigured, with the reason on /diagnostics).

Launch arguments: each sensor's serial port and a params file over the shipped k3d40.yaml with
its calibration matrix (from the sensor's test report: the shipped default is uncalibrated), the
cameras' image and camera_info topics (remapped onto the lab's own camera drivers, which this
file does not start; they publish CameraInfo from their intrinsic calibration), and a params
file over the shipped stereo_tracker.yaml with the cameras' poses in prb_base. RViz shows the
estimate and the tracked shape with `rviz2 -d` share/prb_estimator/rviz/prb_estimator.rviz. The
simulated lab has its own launch file, sim_lab.launch.py.
"""
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, EmitEvent, RegisterEventHandler
from launch.events import matches_action
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import LifecycleNode, Node
from launch_ros.event_handlers import OnStateTransition
from launch_ros.events.lifecycle import ChangeState
from lifecycle_msgs.msg import Transition

from prb_estimator.core.model import catheter
from prb_estimator.core.parameters.files import config_path

PACKAGE = 'prb_estimator'
FIXTURES = len(catheter.CONTACT_ARC_LENGTHS)         # one force sensor per fixture
CAMERAS = ('camera_top', 'camera_side')
MANAGED = {'start_active': False}                    # the transitions below bring them up


def arguments() -> list:
    """Declare the launch arguments: ports, sensor and camera files, camera topics."""
    out = []
    for i in range(1, FIXTURES + 1):
        out += [DeclareLaunchArgument(f'fixture_{i}_port', default_value=f'/dev/ttyACM{i - 1}',
                                      description=f"serial port of fixture {i}'s GSV-8 (best a "
                                                  'stable /dev/serial/by-id/ link)'),
                DeclareLaunchArgument(f'fixture_{i}_config',
                                      default_value=str(config_path('k3d40.yaml')),
                                      description=f"params file over k3d40.yaml for fixture {i}'s "
                                                  'sensor: its calibration_matrix (test report)')]
    for cam in CAMERAS:
        out += [DeclareLaunchArgument(f'{cam}_image', default_value=f'{cam}/image_raw',
                                      description=f'image topic of the {cam} driver'),
                DeclareLaunchArgument(f'{cam}_info', default_value=f'{cam}/camera_info',
                                      description=f'camera_info topic of the {cam} driver')]
    out.append(DeclareLaunchArgument('camera_calibration',
                                     default_value=str(config_path('stereo_tracker.yaml')),
                                     description='params file over stereo_tracker.yaml: the '
                                                 "cameras' poses in prb_base "
                                                 '(camera_top_pose, camera_side_pose)'))
    return out


def managed_node(executable: str, namespace: str = '', files=(), params=None,
                 remappings=()) -> list:
    """Return a LifecycleNode (params files, then values) and its bring-up transitions."""
    node = LifecycleNode(package=PACKAGE, executable=executable, name=executable,
                         namespace=namespace, parameters=[*files, {**(params or {}), **MANAGED}],
                         remappings=list(remappings))

    def transition(tid):
        return EmitEvent(event=ChangeState(lifecycle_node_matcher=matches_action(node),
                                           transition_id=tid))
    activate = OnStateTransition(target_lifecycle_node=node, goal_state='inactive',
                                 entities=[transition(Transition.TRANSITION_ACTIVATE)])
    return [node, RegisterEventHandler(activate), transition(Transition.TRANSITION_CONFIGURE)]


def generate_launch_description():
    """Return the rig's launch description."""
    actions = arguments()
    actions += managed_node('coil_field_node', files=[str(config_path('coil_field.yaml'))],
                            remappings=[('tip_pose', 'tracker/tip_pose')])
    for i in range(1, FIXTURES + 1):
        sensor = {'port': LaunchConfiguration(f'fixture_{i}_port'), 'frame_id': f'fixture_{i}'}
        actions += managed_node('k3d40_node', namespace=f'fixture_{i}',
                                files=[str(config_path('k3d40.yaml')),
                                       LaunchConfiguration(f'fixture_{i}_config')],
                                params=sensor)
    actions += managed_node('stereo_tracker_node',
                            files=[str(config_path('stereo_tracker.yaml')),
                                   LaunchConfiguration('camera_calibration')],
                            remappings=[(f'{cam}/{topic}', LaunchConfiguration(f'{cam}_{arg}'))
                                        for cam in CAMERAS
                                        for topic, arg in (('image_raw', 'image'),
                                                           ('camera_info', 'info'))])
    actions.append(Node(package=PACKAGE, executable='estimator_node', name='estimator_node',
                        parameters=[str(config_path('estimator.yaml'))]))
    return LaunchDescription(actions)
