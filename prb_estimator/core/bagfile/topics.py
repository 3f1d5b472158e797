"""
The topics of docs/interfaces.md that a bag of an experiment holds, with their types.

Names are relative (resolved in a namespace by :func:`resolve`), except those starting with '/'.
A name containing ``{i}`` stands for every positive index (``prb/contact_{i}/wrench`` matches
``prb/contact_1/wrench``, ``prb/contact_7/wrench`` …): the recorder subscribes to whatever
index the graph offers. A ``**`` token stands for one or more name tokens (``/**/parameters``
matches ``/estimator_node/parameters`` and ``/fixture_1/k3d40_node/parameters``): every node's
parameter snapshot, wherever in the graph it is. No rclpy import here.
"""
from __future__ import annotations

import re
from collections import Counter
from dataclasses import dataclass

MAGNETIC_FIELD = 'sensor_msgs/msg/MagneticField'
FLOAT64_ARRAY = 'std_msgs/msg/Float64MultiArray'
POSE_ARRAY = 'geometry_msgs/msg/PoseArray'
POSE_STAMPED = 'geometry_msgs/msg/PoseStamped'
POINT_STAMPED = 'geometry_msgs/msg/PointStamped'
VECTOR3_STAMPED = 'geometry_msgs/msg/Vector3Stamped'
WRENCH_STAMPED = 'geometry_msgs/msg/WrenchStamped'
PATH = 'nav_msgs/msg/Path'
HEADER = 'std_msgs/msg/Header'
STRING = 'std_msgs/msg/String'
DIAGNOSTICS = 'diagnostic_msgs/msg/DiagnosticArray'
MARKER_ARRAY = 'visualization_msgs/msg/MarkerArray'
IMAGE = 'sensor_msgs/msg/Image'
CAMERA_INFO = 'sensor_msgs/msg/CameraInfo'

# estimator_node's found contacts (max_contacts > 0): one set per slot i = 1..max_contacts
FOUND_TOPICS = {'prb/found_{i}/wrench': WRENCH_STAMPED, 'prb/found_{i}/point': POINT_STAMPED,
                'prb/found_{i}/arc_length': VECTOR3_STAMPED,
                'prb/found_{i}/state': VECTOR3_STAMPED,
                'prb/found_{i}/force_covariance': FLOAT64_ARRAY}

# estimator_node's record of each estimate's inputs (msg_adapters.estimate_inputs)
ESTIMATE_INPUTS = 'prb/estimate_inputs'
# every node's parameter snapshot (prb_estimator.ros.parameters.ParameterSnapshot)
PARAMETERS = '/**/parameters'


def parameters_topic(node: str, namespace: str | None = '') -> str:
    """Return the parameter snapshot topic of `node` in `namespace` ('/ns/node/parameters')."""
    return resolve(f'{node}/parameters', namespace)


@dataclass(frozen=True)
class TopicSpec:
    """
    A topic to record.

    Relative name (may hold ``{i}``), ROS 2 type, group ('core', 'images' or 'markers'; only
    'core' is recorded unless asked), and whether its publishers latch it (transient local).
    """

    name: str
    type: str
    group: str = 'core'
    latched: bool = False

    @property
    def is_pattern(self) -> bool:
        return '{i}' in self.name or '**' in self.name


# docs/interfaces.md: estimator, coil driver, sensors, tracker, simulated lab, controller, demo
# steps
DEFAULT_TOPICS: tuple[TopicSpec, ...] = (
    TopicSpec('field', MAGNETIC_FIELD),
    TopicSpec('field_gradient', FLOAT64_ARRAY),
    TopicSpec('constraints', POSE_ARRAY, latched=True),
    TopicSpec('coil_currents', FLOAT64_ARRAY),
    TopicSpec('field_command', MAGNETIC_FIELD),
    TopicSpec('force_command', VECTOR3_STAMPED),
    TopicSpec('prb/contact_{i}/wrench', WRENCH_STAMPED),
    TopicSpec('prb/contact_{i}/force_covariance', FLOAT64_ARRAY),
    TopicSpec('prb/tip_wrench', WRENCH_STAMPED),
    TopicSpec('prb/tip_pose', POSE_STAMPED),
    TopicSpec('prb/shape', PATH),
    *(TopicSpec(name, kind) for name, kind in FOUND_TOPICS.items()),
    TopicSpec('tracker/shape', PATH),
    TopicSpec('tracker/tip_pose', POSE_STAMPED),
    TopicSpec('sim/shape', PATH),
    TopicSpec('sim/tip_pose', POSE_STAMPED),
    TopicSpec('sim/field', MAGNETIC_FIELD),
    TopicSpec('sim/contact_{i}/wrench', WRENCH_STAMPED),
    # the sim's obstacles: each truth contact's force, point and arc length (x; z: 1 = in use)
    TopicSpec('sim/obstacle_contact_{i}/wrench', WRENCH_STAMPED),
    TopicSpec('sim/obstacle_contact_{i}/point', POINT_STAMPED),
    TopicSpec('sim/obstacle_contact_{i}/arc_length', VECTOR3_STAMPED),
    TopicSpec('fixture_{i}/wrench', WRENCH_STAMPED),      # one K3D40 driver per fixture namespace
    TopicSpec('target_tip', POINT_STAMPED),
    # one per settled demo step; frame_id = step
    TopicSpec('experiment/frame', HEADER),
    # one per settled step of the calibration run
    TopicSpec('calibration/frame', HEADER),
    # a demo step it could not mark; frame_id = step
    TopicSpec('experiment/dropped', HEADER),
    # coil_field_node's state, on every change
    TopicSpec('coil_state', STRING, latched=True),
    TopicSpec('/diagnostics', DIAGNOSTICS),
    # estimator_node: the inputs it used for each field it took (bag replay follows them)
    TopicSpec(ESTIMATE_INPUTS, FLOAT64_ARRAY),
    # every node's parameters (`~/parameters`, latched), in any namespace
    TopicSpec(PARAMETERS, STRING, latched=True),
    TopicSpec('prb/markers', MARKER_ARRAY, 'markers'),
    TopicSpec('tracker/markers', MARKER_ARRAY, 'markers'),
    TopicSpec('camera_top/image_raw', IMAGE, 'images'),
    TopicSpec('camera_top/camera_info', CAMERA_INFO, 'images'),
    TopicSpec('camera_side/image_raw', IMAGE, 'images'),
    TopicSpec('camera_side/camera_info', CAMERA_INFO, 'images'),
)

# what the estimator publishes (replay replaces these) and what it reads
ESTIMATE_TOPICS = ('prb/contact_{i}/wrench', 'prb/contact_{i}/force_covariance', 'prb/tip_wrench',
                   'prb/tip_pose', 'prb/shape', 'prb/markers')
INPUT_TOPICS = {'field': MAGNETIC_FIELD, 'field_gradient': FLOAT64_ARRAY,
                'constraints': POSE_ARRAY, 'tracker/shape': PATH}


def default_topics(images: bool = False, markers: bool = False) -> list[TopicSpec]:
    groups = {'core'} | ({'images'} if images else set()) | ({'markers'} if markers else set())
    return [t for t in DEFAULT_TOPICS if t.group in groups]


def normalize_namespace(namespace: str | None) -> str:
    """Return the namespace as '' or '/a/b' (no trailing slash)."""
    ns = (namespace or '').strip().strip('/')
    return f'/{ns}' if ns else ''


def resolve(name: str, namespace: str | None = '') -> str:
    """Return the fully qualified topic name: relative names go into the namespace."""
    if name.startswith('/'):
        return name
    return f'{normalize_namespace(namespace)}/{name.strip("/")}'


def pattern(name: str, namespace: str | None = '') -> re.Pattern:
    """
    Return a regular expression for a resolved name; group 'i': the index of ``{i}``.

    ``{i}`` is a positive index, a ``**`` token one or more name tokens.
    """
    full = resolve(name, namespace)
    parts = full.split('{i}')
    if len(parts) > 2:
        raise ValueError(f'topic name {name!r} may hold {{i}} once at most')
    rx = '(?P<i>[1-9][0-9]*)'.join(
        '[^/]+(?:/[^/]+)*'.join(re.escape(q) for q in p.split('**')) for p in parts)
    return re.compile(f'^{rx}$')


def match(spec_name: str, topic: str, namespace: str | None = '') -> int | None:
    """Return 0 for an exact match of a plain name, the index for a pattern, None for none."""
    m = pattern(spec_name, namespace).match(topic)
    if m is None:
        return None
    return int(m.group('i')) if 'i' in m.groupdict() else 0


def indexed(spec_name: str, topics, namespace: str | None = '') -> dict[int, str]:
    """Return {index: topic} of the topics that match an ``{i}`` name, sorted by index."""
    out = {}
    for t in topics:
        k = match(spec_name, t, namespace)
        if k:
            out[k] = t
    return dict(sorted(out.items()))


_SUFFIXES = ('field', 'field_gradient', 'constraints', 'prb/tip_pose', 'prb/shape',
             'prb/contact_1/wrench',
             'tracker/shape', 'sim/shape', 'experiment/frame', 'fixture_1/wrench')
_SUB_NAMESPACES = re.compile(r'(^|/)(sim|tracker|prb|experiment|live|fixture_[0-9]+|camera_\w+)$')


def detect_namespace(topics) -> str:
    """
    Return the namespace the docs/interfaces.md topics of a bag live in ('' for the root).

    Raises ValueError when several namespaces hold them (then it must be given).
    """
    votes = Counter()
    for t in topics:
        for s in _SUFFIXES:
            if t == f'/{s}':
                votes[''] += 1
            elif t.endswith(f'/{s}') and not _SUB_NAMESPACES.search(t[: -len(s) - 1]):
                votes[t[: -len(s) - 1]] += 1     # (not /ns/sim for /ns/sim/field)
    if not votes:
        return ''
    best = votes.most_common()
    if len(best) > 1 and best[1][1] == best[0][1]:
        raise ValueError(f'the bag holds the topics in several namespaces {sorted(votes)}; '
                         'give --namespace')
    return best[0][0]
