"""The simulated lab and the whole pipeline on a full ROS 2 install (the same nodes and
parameters as `prb demo`, without its scripted experiment, recorder and report):

    ros2 launch prb_estimator sim_lab.launch.py

Then command fields on `field_command` (or run a tip_controller_node), call `/enable`, and
watch prb/*, tracker/* and sim/* in RViz. In the wheel-based install (no `ros2 launch`) use
`prb demo`, whose pure-Python bringup starts the same processes.
"""
import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch_ros.actions import Node

BASE_POSE = [-0.08, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0]
CONTACTS = [0.030, 0.060]
PTY_DIR = '/tmp/prb_sim'     # the emulated GSV-8 links fixture_<i>


def generate_launch_description():
    config = os.path.join(get_package_share_directory('prb_estimator'), 'config')
    nodes = [
        Node(package='prb_estimator', executable='sim_rig_node', name='sim_rig_node',
             parameters=[{'base_pose': BASE_POSE, 'pty_dir': PTY_DIR, 'contact_arc_lengths': CONTACTS}]),
        Node(package='prb_estimator', executable='coil_field_node', name='coil_field_node',
             parameters=[os.path.join(config, 'coil_field.yaml'), {'base_pose': BASE_POSE}],
             remappings=[('tip_pose', 'tracker/tip_pose')]),
        Node(package='prb_estimator', executable='stereo_tracker_node', name='stereo_tracker_node',
             parameters=[os.path.join(config, 'stereo_tracker.yaml'), {'tube_length': 0.082, 'image_qos': 'reliable'}]),
        Node(package='prb_estimator', executable='estimator_node', name='estimator_node',
             parameters=[os.path.join(config, 'estimator.yaml'),
                         {'base_pose': BASE_POSE, 'prb_set': 'table1', 'contact_arc_lengths': CONTACTS}]),
    ]
    for k in range(len(CONTACTS)):
        nodes.append(Node(package='prb_estimator', executable='k3d40_node', name='k3d40_node',
                          namespace=f'fixture_{k + 1}',
                          parameters=[os.path.join(config, 'k3d40.yaml'),
                                      {'port': f'{PTY_DIR}/fixture_{k + 1}', 'frame_id': f'fixture_{k + 1}'}]))
    return LaunchDescription(nodes)
