"""
Who may talk to whom in the lab graph: an SROS2 access-control policy, no ROS imports.

The policy is made from the graph description (prb_estimator.lab.graph). Every node of a graph
gets one enclave whose profile allows exactly the topics it publishes and subscribes and the
services it serves and calls (NODE_INTERFACES, names relative to the node's namespace,
remappings of the graph applied), plus what every rclpy node needs (/rosout,
/parameter_events, its own parameter services). The operator console (the demo's conductor, or
whoever runs the experiment) is one more enclave. With DDS security enforced
(ROS_SECURITY_STRATEGY=Enforce) anything not allowed is denied, so only the enclaves `drivers`
lists may publish `field_command` / `force_command` / `heartbeat` or call `enable` (or change
the coil node's lifecycle state): no other process on the domain can drive the coils.

    prb access-policy --graph sim_lab --out security/sim_lab.policy.xml
    ros2 security generate_artifacts -k keystore -p security/sim_lab.policy.xml

The wheel-based install has no DDS security plugins; this is for full ROS 2 installs
(docs/safety.md).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from xml.sax.saxutils import escape

from prb_estimator.core.model import catheter
from prb_estimator.lab import graph as lab_graph


@dataclass(frozen=True)
class Interfaces:
    """Relative names (``{i}`` = one per contact, ``~`` = the node's own) a node uses."""

    publish: tuple = ()
    subscribe: tuple = ()
    reply: tuple = ()           # services it serves
    request: tuple = ()         # services it calls


# what drives the coils, with `enable`
COMMANDS = ('field_command', 'force_command', 'heartbeat')

# What each node creates (its create_publisher / create_subscription / create_service calls);
# test_access_policy checks the coil node's against the running node.
NODE_INTERFACES = {
    'coil_field_node': Interfaces(
        publish=('coil_currents', 'field', 'field_gradient', 'coil_state', '/diagnostics',
                 '~parameters'),
        subscribe=('field_command', 'force_command', 'tip_pose', 'heartbeat'),
        reply=('enable',)),
    'estimator_node': Interfaces(
        publish=('prb/tip_wrench', 'prb/tip_pose', 'prb/shape', 'prb/markers',
                 'prb/contact_{i}/wrench', 'prb/contact_{i}/force_covariance',
                 'prb/estimate_inputs', '/diagnostics', '~parameters'),
        subscribe=('field', 'field_gradient', 'constraints', 'tracker/shape'),
        reply=('~reset_session_scales',)),
    'k3d40_node': Interfaces(publish=('wrench', '/diagnostics', '~parameters'), reply=('tare',)),
    'stereo_tracker_node': Interfaces(
        publish=('tracker/shape', 'tracker/tip_pose', 'tracker/markers', 'tracker/debug_image',
                 '/diagnostics', '~parameters'),
        subscribe=('camera_top/image_raw', 'camera_top/camera_info', 'camera_side/image_raw',
                   'camera_side/camera_info')),
    'sim_rig_node': Interfaces(
        publish=('camera_top/image_raw', 'camera_top/camera_info', 'camera_side/image_raw',
                 'camera_side/camera_info', 'constraints', 'sim/shape', 'sim/tip_pose',
                 'sim/field', 'sim/contact_{i}/wrench', '/diagnostics', '~parameters'),
        subscribe=('coil_currents',)),
    'tip_controller_node': Interfaces(
        publish=('field_command', 'force_command', '/diagnostics', '~parameters'),
        subscribe=('target_tip', 'tracker/tip_pose', 'prb/tip_pose', 'constraints')),
}

# A managed driver's lifecycle interface (rclpy.lifecycle): the operator alone may change its state
LIFECYCLE_NODE = Interfaces(
    publish=('~transition_event',),
    reply=tuple(f'~{s}' for s in ('change_state', 'get_state', 'get_available_states',
                                  'get_available_transitions', 'get_transition_graph')))
# as the operator names them
MANAGED = ('coil_field_node', 'fixture_{i}/k3d40_node', 'stereo_tracker_node')

# The operator console: commands the coils (and the pedal), enables them, tares the sensors,
# marks frames, watches everything (the demo's conductor is this enclave).
OPERATOR = 'prb_operator'
OPERATOR_INTERFACES = Interfaces(
    publish=('field_command', 'force_command', 'heartbeat', 'experiment/frame',
             'experiment/dropped', 'calibration/frame', 'target_tip'),
    subscribe=('*',),
    request=('enable', 'fixture_{i}/tare')
    + tuple(f'{n}/{srv}' for n in MANAGED for srv in ('change_state', 'get_state')))

# The recorder (`prb bag record`, a process of its own): takes every topic, publishes nothing of
# the experiment
RECORDER = 'prb_bag_recorder'
RECORDER_INTERFACES = Interfaces(subscribe=('*',))

RCLPY_NODE = Interfaces(
    publish=('/rosout', '/parameter_events'), subscribe=('/parameter_events',),
    reply=tuple(f'~{s}' for s in ('describe_parameters', 'get_parameter_types', 'get_parameters',
                                  'list_parameters', 'set_parameters',
                                  'set_parameters_atomically', 'get_type_description')))

KINDS = ('publish', 'subscribe', 'reply', 'request')


@dataclass
class Profile:
    """One enclave's profile: the node and the names it may use, by kind."""

    enclave: str
    namespace: str
    node: str
    allow: dict = field(default_factory=dict)      # kind (KINDS) → [names]


def _names(names, n_contacts: int, remaps: dict) -> list[str]:
    out = []
    for name in names:
        name = remaps.get(name, name)
        if '{i}' in name:
            out += [name.replace('{i}', str(k + 1)) for k in range(n_contacts)]
        else:
            out += [name]
    return out


def profiles(graph: list, n_contacts: int, operator: bool = True) -> list[Profile]:
    """Return one profile per node of `graph` (lab_graph.NodeSpec), the operator and recorder."""
    out = []
    for spec in graph:
        ifc = NODE_INTERFACES[spec.executable]
        remaps = dict(spec.remaps)
        if spec.executable == 'tip_controller_node':   # it subscribes its measurement_topic only
            values = spec.values()
            topic = values.get('measurement_topic', 'tracker/tip_pose')
            # the clamp registration also reads the tracked shape
            clamp = values.get('registration') == 'clamp'
            shape = (values['registration_topic'],) if clamp else ()
            subscribe = tuple(t for t in ifc.subscribe if not t.endswith('tip_pose'))
            ifc = Interfaces(ifc.publish, subscribe + (topic,) + shape)
        ns = '/' + spec.namespace if spec.namespace else '/'
        base = [RCLPY_NODE] + ([LIFECYCLE_NODE] if spec.managed else [])
        allow = {kind: _names(sum((getattr(b, kind) for b in base), ()) + getattr(ifc, kind),
                              n_contacts, remaps)
                 for kind in KINDS}
        out.append(Profile(f'/prb/{spec.key}', ns, spec.name, allow))
    if operator:
        allow = {kind: _names(getattr(RCLPY_NODE, kind) + getattr(OPERATOR_INTERFACES, kind),
                              n_contacts, {})
                 for kind in KINDS}
        out.append(Profile(f'/prb/{OPERATOR}', '/', OPERATOR, allow))
        allow = {kind: _names(getattr(RCLPY_NODE, kind) + getattr(RECORDER_INTERFACES, kind),
                              n_contacts, {})
                 for kind in KINDS}
        out.append(Profile(f'/prb/{RECORDER}', '/', RECORDER, allow))
    return out


def drivers(profs: list[Profile]) -> dict[str, list[str]]:
    """
    Return who may drive the coils: {command: the enclaves allowed to publish or call it}.

    The commands are COMMANDS (topics), 'enable' and the coil node's change_state.
    """
    out = {c: [p.enclave for p in profs if c in p.allow['publish']] for c in COMMANDS}
    out['enable'] = [p.enclave for p in profs if 'enable' in p.allow['request']]
    out['coil_field_node/change_state'] = [p.enclave for p in profs
                                           if 'coil_field_node/change_state' in p.allow['request']]
    return out


def policy_xml(profs: list[Profile], title: str) -> str:
    """Return the SROS2 policy (version 0.2.0): one enclave per profile, everything else denied."""
    L = ['<?xml version="1.0" encoding="UTF-8"?>',
         f'<!-- {escape(title)}: generated by `prb access-policy` from prb_estimator.lab.graph;',
         '     do not edit. Only these enclaves may publish field_command, force_command, '
         'heartbeat',
         '     and call enable (the coils); with ROS_SECURITY_STRATEGY=Enforce everything else is '
         'denied. -->',
         '<policy version="0.2.0">', '  <enclaves>']
    for p in profs:
        L += [f'    <enclave path="{escape(p.enclave)}">', '      <profiles>',
              f'        <profile ns="{escape(p.namespace)}" node="{escape(p.node)}">']
        for kind in ('publish', 'subscribe'):
            if p.allow[kind]:
                L.append(f'          <topics {kind}="ALLOW">')
                L += [f'            <topic>{escape(t)}</topic>' for t in p.allow[kind]]
                L.append('          </topics>')
        for kind in ('reply', 'request'):
            if p.allow[kind]:
                L.append(f'          <services {kind}="ALLOW">')
                L += [f'            <service>{escape(s)}</service>' for s in p.allow[kind]]
                L.append('          </services>')
        L += ['        </profile>', '      </profiles>', '    </enclave>']
    L += ['  </enclaves>', '</policy>']
    return '\n'.join(L) + '\n'


# the lab graphs a policy is made for: name → (the graph, its number of contacts)
GRAPHS = {'sim_lab': lambda: (lab_graph.sim_lab(), len(catheter.CONTACT_ARC_LENGTHS)),
          'closed_loop': lambda: (lab_graph.closed_loop(lab_graph.PTY_DIR, 'table1', 'tracker',
                                                        {}), 0)}


def graph_policy(name: str) -> tuple[str, dict[str, list[str]]]:
    """Return the policy XML of the lab graph GRAPHS[name] and who may drive its coils."""
    graph, n = GRAPHS[name]()
    profs = profiles(graph, n)
    return policy_xml(profs, f'SROS2 access policy of the {name} graph'), drivers(profs)
