"""
Set up the whole test suite.

Every rclpy process stays on loopback in its own DDS domain; the property tests draw the same
examples in every run (profile `ci`) unless HYPOTHESIS_PROFILE=explore. A test that starts a
process or a DDS participant (an rclpy context, a Bringup, a subprocess) carries the `graph`
marker: `make check` runs the others (`-m "not graph"`), and a test without the marker that
starts one fails here.
"""
import os
import subprocess
import sys
from pathlib import Path

import pytest
from hypothesis import settings

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
os.environ.setdefault('ROS_DOMAIN_ID', '71')

# `ci` (the default): every run of the suite draws the same examples, so a commit's verdict is the
# same on every machine and the next run; `explore`: fresh random examples each run (run it again
# and again to look for new failing cases; a case found becomes a deterministic test)
settings.register_profile('ci', derandomize=True, database=None)
settings.register_profile('explore', derandomize=False)
settings.load_profile(os.environ.get('HYPOTHESIS_PROFILE', 'ci'))

# The unit test running now (None while a `graph` test runs), and what it started unmarked.
_unit_test = {'item': None, 'started': []}


def _refuse_in_unit_tests(what):
    """Fail the running unit test: it starts `what` without the `graph` marker."""
    item = _unit_test['item']
    if item is None:
        return
    _unit_test['started'].append(what)
    pytest.fail(f'{item.nodeid} starts {what}: mark it @pytest.mark.graph '
                '(or `pytestmark = pytest.mark.graph` in its module)', pytrace=False)


def _guard(cls, name, describe):
    original = getattr(cls, name)

    def guarded(self, *args, **kwargs):
        _refuse_in_unit_tests(describe(args, kwargs))
        return original(self, *args, **kwargs)

    setattr(cls, name, guarded)


def pytest_configure(config):
    """Make every unit test fail that starts a process or an rclpy context."""
    from rclpy.context import Context
    _guard(Context, 'init', lambda args, kwargs: 'an rclpy context')
    _guard(subprocess.Popen, '__init__',
           lambda args, kwargs: f'a process {args[0] if args else kwargs.get("args")!r}')


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_protocol(item, nextitem):
    _unit_test['item'] = None if item.get_closest_marker('graph') else item
    _unit_test['started'] = []
    try:
        yield
    finally:
        _unit_test['item'] = None


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item, call):
    # a process started from another thread raised there; the test fails all the same
    outcome = yield
    report = outcome.get_result()
    if report.passed and _unit_test['item'] is item and _unit_test['started']:
        report.outcome = 'failed'
        report.longrepr = (f'{item.nodeid} starts {_unit_test["started"][0]} without the graph '
                           'marker')


@pytest.fixture(scope='session')
def ros_domain_id() -> int:
    return int(os.environ['ROS_DOMAIN_ID'])


@pytest.fixture
def rclpy_node(request):
    """Yield an rclpy node in the test process (its own context), destroyed after the test."""
    import rclpy
    from rclpy.context import Context
    ctx = Context()
    rclpy.init(context=ctx)
    name = f'test_client_{os.getpid()}_{abs(hash(request.node.name)) % 10**6}'
    node = rclpy.create_node(name, context=ctx)
    yield node
    node.destroy_node()
    rclpy.shutdown(context=ctx)
