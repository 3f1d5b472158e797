"""
Check rviz/prb_estimator.rviz against what the nodes publish.

Every display names a topic some node publishes (read from the nodes' create_publisher calls,
as they run in the root namespace, as both launch files start them) with the message type
that display shows; the estimate, the tracked and the true shapes and the contact wrenches are
all there; the fixed frame is prb_base, the frame of those messages.
"""
import ast
import importlib
import re
from pathlib import Path

import yaml

from prb_estimator.core.estimation.frames import BASE_FRAME

ROOT = Path(__file__).resolve().parent.parent
RVIZ = ROOT / 'rviz' / 'prb_estimator.rviz'
NODES = ROOT / 'prb_estimator' / 'ros' / 'nodes'
# the message type each RViz display with a topic subscribes to
DISPLAY_TYPES = {
    'rviz_default_plugins/MarkerArray': 'visualization_msgs/msg/MarkerArray',
    'rviz_default_plugins/Marker': 'visualization_msgs/msg/Marker',
    'rviz_default_plugins/Path': 'nav_msgs/msg/Path',
    'rviz_default_plugins/Pose': 'geometry_msgs/msg/PoseStamped',
    'rviz_default_plugins/PoseArray': 'geometry_msgs/msg/PoseArray',
    'rviz_default_plugins/Wrench': 'geometry_msgs/msg/WrenchStamped',
}
WANTED = ['prb/markers', 'prb/shape', 'prb/tip_pose', 'prb/contact_1/wrench',
          'prb/contact_2/wrench', 'tracker/shape', 'tracker/markers', 'sim/shape',
          'sim/contact_1/wrench', 'sim/contact_2/wrench']


def displays(items):
    """Yield every display, those inside groups too."""
    for d in items or []:
        yield d
        yield from displays(d.get('Displays'))


def published() -> dict[str, set]:
    """Return {topic pattern (regex): message types} of every node's create_publisher call."""
    out = {}
    for path in sorted(NODES.glob('*_node.py')):
        tree = ast.parse(path.read_text())
        names = {}                            # local name -> (module, attribute)
        for n in ast.walk(tree):
            if isinstance(n, ast.ImportFrom) and n.module and not n.level:
                for a in n.names:
                    names[a.asname or a.name] = (n.module, a.name)
        for n in ast.walk(tree):
            if not (isinstance(n, ast.Call) and isinstance(n.func, ast.Attribute)
                    and n.func.attr == 'create_publisher' and len(n.args) >= 2):
                continue
            kind, topic = n.args[0], n.args[1]
            module, attr = names[kind.id]
            assert module.endswith('.msg'), (path.name, kind.id)
            out.setdefault(pattern(topic, names), set()).add(f'{module.split(".")[0]}/msg/{attr}')
    return out


def pattern(node, names) -> str:
    """Return a regex of the topic expression `node` (an f-string's fields match one token)."""
    if isinstance(node, ast.Constant):
        return re.escape(node.value)
    if isinstance(node, ast.JoinedStr):
        return ''.join(re.escape(v.value) if isinstance(v, ast.Constant) else '[^/]+'
                       for v in node.values)
    if isinstance(node, ast.Call) and isinstance(node.func, ast.Name):   # e.g. contact_topic(i)
        module, attr = names[node.func.id]
        text = getattr(importlib.import_module(module), attr)('\0')
        return '[^/]+'.join(re.escape(part) for part in text.split('\0'))
    if isinstance(node, ast.Name):
        module, attr = names[node.id]
        return re.escape(getattr(importlib.import_module(module), attr))
    if isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name):   # record.TOPIC
        module, attr = names[node.value.id]
        owner = importlib.import_module(f'{module}.{attr}')
        return re.escape(getattr(owner, node.attr))
    raise AssertionError(f'cannot read the topic of {ast.dump(node)}')


def test_rviz_config_names_only_published_topics_and_their_types():
    doc = yaml.safe_load(RVIZ.read_text())
    manager = doc['Visualization Manager']
    pubs = published()
    assert {'prb/shape', 'tracker/markers', 'sim/shape'} <= set(pubs)          # the scan works
    shown = {}
    for d in displays(manager['Displays']):
        if 'Topic' not in d:
            continue
        topic = d['Topic']['Value']
        assert topic.startswith('/'), topic
        assert d['Class'] in DISPLAY_TYPES, d['Class']
        want = DISPLAY_TYPES[d['Class']]
        types = set().union(*[t for p, t in pubs.items() if re.fullmatch(p, topic[1:])])
        assert types, f'{d["Name"]}: no node publishes {topic}'
        assert types == {want}, f'{d["Name"]}: {topic} is {types}, the display shows {want}'
        assert d['Topic']['Reliability Policy'] in ('Reliable', 'Best Effort')
        shown[topic[1:]] = want
    assert set(WANTED) <= set(shown), sorted(set(WANTED) - set(shown))
    assert manager['Global Options']['Fixed Frame'] == BASE_FRAME


def test_setup_installs_the_rviz_config():
    from glob import glob
    assert "('share/' + PACKAGE + '/rviz', glob('rviz/*.rviz'))" in (ROOT / 'setup.py').read_text()
    assert 'rviz/prb_estimator.rviz' in glob('rviz/*.rviz', root_dir=ROOT)
