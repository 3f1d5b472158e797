"""The simulated lab and the whole pipeline on a full ROS 2 install: the nodes, namespaces,
config files, parameters and remappings of `prb demo` (prb_estimator.lab_graph.sim_lab, the one
description of the graph), without its scripted experiment, recorder and report:

    ros2 launch prb_estimator sim_lab.launch.py

Then command fields on `field_command` (or run a tip_controller_node), call `/enable`, and
watch prb/*, tracker/* and sim/* in RViz. In the wheel-based install (no `ros2 launch`) use
`prb demo`, whose pure-Python bringup starts the same graph.
"""
from launch import LaunchDescription
from launch_ros.actions import Node

from prb_estimator import lab_graph


def node_action(spec: lab_graph.NodeSpec) -> Node:
    """One launch_ros Node from a graph entry: its config file, then its own parameters."""
    parameters = ([str(spec.config)] if spec.config else []) + ([dict(spec.params)] if spec.params else [])
    kw = dict(package='prb_estimator', executable=spec.executable, name=spec.name, parameters=parameters,
              remappings=list(spec.remaps.items()))
    if spec.namespace:
        kw['namespace'] = spec.namespace
    return Node(**kw)


def generate_launch_description():
    return LaunchDescription([node_action(spec) for spec in lab_graph.sim_lab(lab_graph.PTY_DIR, realism='lab')])
