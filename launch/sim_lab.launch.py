"""
Launch the simulated lab and the whole pipeline on a full ROS 2 install.

The nodes, namespaces, config files, parameters and remappings of `prb demo`
(prb_estimator.lab.graph.sim_lab, the one description of the graph), without its scripted
experiment, recorder and report:

    ros2 launch prb_estimator sim_lab.launch.py

The managed drivers (coil_field_node, the k3d40_nodes, stereo_tracker_node; start_active false)
are brought up as the demo brings them up: configure at start, activate once inactive (the
launch_ros lifecycle events; `ros2 lifecycle set /coil_field_node deactivate` stops one). Then
command fields on `field_command` (or run a tip_controller_node), call `/enable`, and watch
prb/*, tracker/* and sim/* in RViz (`rviz2 -d` share/prb_estimator/rviz/prb_estimator.rviz). In
the wheel-based install (no `ros2 launch`) use `prb demo`, whose pure-Python bringup starts the
same graph. A real rig has its own launch file, rig.launch.py.
"""
from launch import LaunchDescription
from launch.actions import EmitEvent, RegisterEventHandler
from launch.events import matches_action
from launch_ros.actions import LifecycleNode, Node
from launch_ros.event_handlers import OnStateTransition
from launch_ros.events.lifecycle import ChangeState
from lifecycle_msgs.msg import Transition

from prb_estimator.lab import graph as lab_graph


def node_action(spec: lab_graph.NodeSpec):
    """
    Return one launch_ros Node (LifecycleNode for a managed driver) from a graph entry.

    Its parameters: its config file, then its own values.
    """
    parameters = (([str(spec.config)] if spec.config else [])
                  + ([dict(spec.params)] if spec.params else []))
    kw = dict(package='prb_estimator', executable=spec.executable, name=spec.name,
              parameters=parameters, remappings=list(spec.remaps.items()))
    if spec.managed:
        # LifecycleNode needs a namespace ('' = root)
        return LifecycleNode(namespace=spec.namespace, **kw)
    if spec.namespace:
        kw['namespace'] = spec.namespace
    return Node(**kw)


def bring_up(node) -> list:
    """Configure now, activate when it reaches inactive (bringup.bring_up_managed's order)."""
    def transition(tid):
        return EmitEvent(event=ChangeState(lifecycle_node_matcher=matches_action(node),
                                           transition_id=tid))
    activate = OnStateTransition(target_lifecycle_node=node, goal_state='inactive',
                                 entities=[transition(Transition.TRANSITION_ACTIVATE)])
    return [RegisterEventHandler(activate), transition(Transition.TRANSITION_CONFIGURE)]


def generate_launch_description():
    """Return the simulated lab's launch description."""
    actions = []
    for spec in lab_graph.sim_lab(lab_graph.PTY_DIR, realism='lab'):
        node = node_action(spec)
        actions += [node] + (bring_up(node) if spec.managed else [])
    return LaunchDescription(actions)
