"""The import layering of README's ARCHITECTURE section, read from the source (ast, nothing is
imported): the core never imports rclpy, message packages, rosbags or msg_adapters; msg_adapters
never imports an adapter; nothing outside nodes/ imports nodes/."""
import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
# what only the ROS side may import
ROS = {'rclpy', 'rosidl_runtime_py', 'rosbags', 'builtin_interfaces', 'rcl_interfaces', 'std_msgs', 'std_srvs',
       'geometry_msgs', 'sensor_msgs', 'nav_msgs', 'visualization_msgs', 'diagnostic_msgs', 'msg_adapters'}
# the adapters: nodes, bag tools, command line, the demo (with its lab comparison) and its process
# bringup and executors, the closed-loop experiment
ADAPTERS = ('prb_estimator.nodes', 'prb_estimator.bag', 'prb_estimator.cli', 'prb_estimator.demo',
            'prb_estimator.lab_comparison', 'prb_estimator.bringup', 'prb_estimator.executors',
            'prb_estimator.sim.closed_loop')


def module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix('').parts)
    return '.'.join(parts[:-1] if parts[-1] == '__init__' else parts)


def imports(source: str, module: str, is_package: bool = False) -> list[list[str]]:
    """One entry per imported module of `source`, at any depth (function-level imports too):
    [absolute module name, and for `from pkg import a` also pkg.a (a may be a module)]."""
    out = []
    for n in ast.walk(ast.parse(source)):
        if isinstance(n, ast.Import):
            out += [[a.name] for a in n.names]
        elif isinstance(n, ast.ImportFrom):
            if n.level:
                pkg = module.split('.')[:len(module.split('.')) - n.level + (1 if is_package else 0)]
                base = '.'.join(pkg + ([n.module] if n.module else []))
            else:
                base = n.module
            out += [[base, f'{base}.{a.name}'] for a in n.names]
    return out


def layer(module: str) -> str:
    if module.startswith('msg_adapters'):
        return 'msg_adapters'
    if any(module == a or module.startswith(a + '.') for a in ADAPTERS):
        return 'adapter'
    return 'core'


def violations(module: str, imported: list[list[str]]) -> list[str]:
    """The imports of `module` that break the layering (one reason per imported name)."""
    own, bad = layer(module), []
    for names in imported:
        for name in names:
            why = None
            if own == 'core' and name.split('.')[0] in ROS:
                why = f'{module} (core) imports {name}: the core is plain Python + numpy'
            elif name.startswith('prb_estimator.nodes') and not module.startswith('prb_estimator.nodes'):
                why = f'{module} imports {name}: nothing outside nodes/ imports a node module'
            elif own != 'adapter' and name.startswith('prb_estimator.') and layer(name) == 'adapter':
                why = f'{module} ({own}) imports the adapter {name}'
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
    core = [m for m, _ in package_modules() if layer(m) == 'core']
    assert {'prb_estimator.session', 'prb_estimator.model.sensitivity', 'prb_estimator.screw'} <= set(core)


def test_the_checker_catches_what_breaks_the_layering():
    """Planted imports: each breaking one is reported, the allowed ones are not."""
    cases = {('prb_estimator.session', 'import rclpy'): 1,
             ('prb_estimator.model.chain', 'from geometry_msgs.msg import Pose'): 1,
             ('prb_estimator.fused', 'def f():\n    from msg_adapters import geometry'): 1,
             ('prb_estimator.session', 'from prb_estimator.bag import replay'): 1,
             ('prb_estimator.bag.replay', 'from prb_estimator.nodes.estimator_node import PARAMS'): 1,
             ('msg_adapters.estimate', 'from prb_estimator.nodes import common'): 1,
             ('prb_estimator.nodes.estimator_node', 'from prb_estimator.nodes.common import Param\nimport rclpy'): 0,
             ('prb_estimator.bag.replay', 'from msg_adapters.estimate import FEED\nfrom ..session import x'): 0,
             ('msg_adapters.geometry', 'from geometry_msgs.msg import Pose\nfrom prb_estimator.screw import skew'): 0}
    for (mod, src), n in cases.items():
        got = violations(mod, imports(src, mod))
        assert len(got) == n, (mod, src, got)
    assert imports('from . import x\nfrom ..model import chain', 'prb_estimator.fitting.fit') == \
        [['prb_estimator.fitting', 'prb_estimator.fitting.x'], ['prb_estimator.model', 'prb_estimator.model.chain']]


def test_no_test_skips_over_its_own_package():
    """An import error of our own modules must fail a test, never turn it into a skip."""
    found = []
    for path in sorted((ROOT / 'test').glob('*.py')):
        for n in ast.walk(ast.parse(path.read_text())):
            if isinstance(n, ast.Call) and getattr(n.func, 'attr', '') == 'importorskip' and n.args \
                    and isinstance(n.args[0], ast.Constant) and str(n.args[0].value).split('.')[0] in \
                    ('prb_estimator', 'msg_adapters', 'rclpy'):
                found.append(f'{path.name}:{n.lineno} importorskip({n.args[0].value!r})')
    assert not found, found
