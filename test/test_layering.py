"""
The import layering, read from the source with ast (nothing is imported).

The folders are the layers (docs/architecture.md):

- ``prb_estimator.core``: plain Python, numpy and scipy; never rclpy, a message package,
  rosbags, ``msg_adapters``, nor the ros, lab or cli layers;
- ``msg_adapters``: core and the message packages; no ros, lab or cli;
- ``prb_estimator.ros``: core, msg_adapters and rclpy; no lab or cli;
- ``prb_estimator.lab``: core, msg_adapters and ros; no cli;
- ``prb_estimator.cli``: anything.

Nothing outside ``prb_estimator.ros.nodes`` imports a node module: nodes are started as
processes.
"""
import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
# top-level modules only the ROS side may import
ROS = {'rclpy', 'rosidl_runtime_py', 'rosbags', 'builtin_interfaces', 'rcl_interfaces',
       'lifecycle_msgs', 'std_msgs', 'std_srvs', 'geometry_msgs', 'sensor_msgs', 'nav_msgs',
       'visualization_msgs', 'diagnostic_msgs', 'msg_adapters'}
# each layer and the layers it may import from, lowest first
LAYERS = {
    'core': {'core'},
    'msg_adapters': {'core', 'msg_adapters'},
    'ros': {'core', 'msg_adapters', 'ros'},
    'lab': {'core', 'msg_adapters', 'ros', 'lab'},
    'cli': {'core', 'msg_adapters', 'ros', 'lab', 'cli'},
    'top': {'core', 'msg_adapters', 'ros', 'lab', 'cli', 'top'},
}
NODES = 'prb_estimator.ros.nodes'


def module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix('').parts)
    return '.'.join(parts[:-1] if parts[-1] == '__init__' else parts)


def imports(source: str, module: str, is_package: bool = False) -> list[list[str]]:
    """
    List the modules ``source`` imports, at any depth (function-level imports too).

    One entry per import: the absolute module name, and for ``from pkg import a`` also
    ``pkg.a`` (``a`` may be a module).
    """
    out = []
    for n in ast.walk(ast.parse(source)):
        if isinstance(n, ast.Import):
            out += [[a.name] for a in n.names]
        elif isinstance(n, ast.ImportFrom):
            if n.level:
                keep = len(module.split('.')) - n.level + (1 if is_package else 0)
                base = '.'.join(module.split('.')[:keep] + ([n.module] if n.module else []))
            else:
                base = n.module
            out += [[base, f'{base}.{a.name}'] for a in n.names]
    return out


def layer(module: str) -> str | None:
    """Return the layer a module of ours belongs to, from its folder; None for a foreign one."""
    parts = module.split('.')
    if parts[0] == 'msg_adapters':
        return 'msg_adapters'
    if parts[0] != 'prb_estimator':
        return None
    if len(parts) == 1:
        return 'top'
    return parts[1] if parts[1] in LAYERS else 'top'


def violations(module: str, imported: list[list[str]]) -> list[str]:
    """Return the imports of ``module`` that break the layering (one reason per import)."""
    own, bad = layer(module), []
    for names in imported:
        for name in names:
            why, theirs = None, layer(name)
            if own == 'core' and name.split('.')[0] in ROS:
                why = f'{module} (core) imports {name}: the core is plain Python + numpy'
            elif own == 'msg_adapters' and name.split('.')[0] == 'rclpy' \
                    and not name.startswith('rclpy.serialization'):
                why = f'{module} (msg_adapters) imports {name}: only rclpy.serialization'
            elif name.startswith(NODES) and not module.startswith(NODES):
                why = f'{module} imports {name}: nothing outside ros/nodes imports a node module'
            elif theirs is not None and theirs not in LAYERS[own]:
                why = f'{module} ({own}) imports {name} ({theirs})'
            if why:
                bad.append(why)
                break
    return sorted(set(bad))


def package_modules():
    for path in sorted([*ROOT.glob('prb_estimator/**/*.py'), *ROOT.glob('msg_adapters/**/*.py')]):
        yield module_name(path), path


def test_the_package_keeps_its_layers():
    found = [v for mod, path in package_modules()
             for v in violations(mod, imports(path.read_text(), mod, path.name == '__init__.py'))]
    assert not found, '\n'.join(found)


def test_every_module_sits_in_a_layer_folder():
    """Check that the package root holds no module but its version: each layer is a folder."""
    loose = [m for m, _ in package_modules() if layer(m) == 'top' and m != 'prb_estimator']
    assert not loose, loose
    core = {m for m, _ in package_modules() if layer(m) == 'core'}
    assert {'prb_estimator.core.estimation.session', 'prb_estimator.core.model.sensitivity',
            'prb_estimator.core.screw'} <= core


def test_the_checker_catches_what_breaks_the_layering():
    """Planted imports: each breaking one is reported, the allowed ones are not."""
    session = 'prb_estimator.core.estimation.session'
    cases = {
        (session, 'import rclpy'): 1,
        ('prb_estimator.core.model.chain', 'from geometry_msgs.msg import Pose'): 1,
        (
            'prb_estimator.core.estimation.fused',
            'def f():\n    from msg_adapters import geometry',
        ): 1,
        (session, 'from prb_estimator.ros.bag import replay'): 1,
        (session, 'from prb_estimator.lab import graph'): 1,
        ('prb_estimator.core.sim.rig', 'def f():\n    from prb_estimator.lab.demo import x'): 1,
        ('prb_estimator.core.parameters.files', 'from prb_estimator.cli import main'): 1,
        (
            'prb_estimator.ros.bag.replay',
            'from prb_estimator.ros.nodes.estimator_node import P',
        ): 1,
        ('prb_estimator.ros.bag.replay', 'from prb_estimator.lab import graph'): 1,
        ('prb_estimator.lab.demo', 'from prb_estimator.cli.main import build_parser'): 1,
        ('msg_adapters.estimate', 'from prb_estimator.ros.nodes import common'): 1,
        ('msg_adapters.estimate', 'from prb_estimator.ros import bringup'): 1,
        (
            'prb_estimator.ros.nodes.estimator_node',
            'from prb_estimator.ros.nodes.common import Param\nimport rclpy',
        ): 0,
        (
            'prb_estimator.ros.bag.replay',
            'from msg_adapters.estimate import FEED\nfrom ...core.estimation import session',
        ): 0,
        (
            'msg_adapters.geometry',
            'from geometry_msgs.msg import Pose\nfrom prb_estimator.core.screw import skew',
        ): 0,
        ('prb_estimator.lab.demo', 'from prb_estimator.ros.bringup import Bringup'): 0,
        ('prb_estimator.cli.verbs.demo', 'from prb_estimator.lab import demo'): 0,
    }
    for (mod, src), n in cases.items():
        got = violations(mod, imports(src, mod))
        assert len(got) == n, (mod, src, got)
    assert imports(
        'from . import x\nfrom ..model import chain', 'prb_estimator.core.fitting.fit'
    ) == [
        ['prb_estimator.core.fitting', 'prb_estimator.core.fitting.x'],
        ['prb_estimator.core.model', 'prb_estimator.core.model.chain'],
    ]


def test_no_test_skips_over_its_own_package():
    """Check that an import error of our own modules fails a test, never turn it into a skip."""
    found = []
    for path in sorted((ROOT / 'test').glob('*.py')):
        for n in ast.walk(ast.parse(path.read_text())):
            if isinstance(n, ast.Call) and getattr(n.func, 'attr', '') == 'importorskip' \
                    and n.args and isinstance(n.args[0], ast.Constant) \
                    and str(n.args[0].value).split('.')[0] in \
                    ('prb_estimator', 'msg_adapters', 'rclpy'):
                found.append(f'{path.name}:{n.lineno} importorskip({n.args[0].value!r})')
    assert not found, found
