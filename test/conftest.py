"""Test-wide setup: every rclpy process stays on loopback in its own DDS domain; the property
tests draw the same examples in every run (profile `ci`) unless HYPOTHESIS_PROFILE=explore."""
import os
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


@pytest.fixture(scope='session')
def ros_domain_id() -> int:
    return int(os.environ['ROS_DOMAIN_ID'])


@pytest.fixture
def rclpy_node(request):
    """An rclpy node in the test process (its own context), destroyed after the test."""
    import rclpy
    from rclpy.context import Context
    ctx = Context()
    rclpy.init(context=ctx)
    node = rclpy.create_node(f'test_client_{os.getpid()}_{abs(hash(request.node.name)) % 10**6}', context=ctx)
    yield node
    node.destroy_node()
    rclpy.shutdown(context=ctx)
