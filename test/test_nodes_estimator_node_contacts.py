"""
estimator_node with max_contacts: contacts of unknown location found live, over DDS.

The node runs in its own process, started with the command line docs/nodes.md gives for it
(the shipped config file, mode tracked_shape, max_contacts 2, no known contact) in a namespace,
with the PRB set of the reference rod the docs name beside it (table1, as the simulated lab). The
test publishes, from a frame of the Cosserat reference rod with one contact (the contact
search bench's frame 1: 27 mN at 65.7 mm), the tracked shape with fresh 0.1 mm noise at the
camera's rate and fields at 100 Hz between. The node reports the contact in slot 1 (its onset
flagged new once), slot 2 stays empty, the point, arc length and force agree with the truth, the
shape keeps coming at the field's rate between two searched shapes, the markers show the found
contact and /diagnostics counts the searches.
"""
import shlex
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import PointStamped, Vector3Stamped, WrenchStamped
from nav_msgs.msg import Path as PathMsg
from rclpy.executors import SingleThreadedExecutor
from sensor_msgs.msg import MagneticField
from std_msgs.msg import Float64MultiArray
from visualization_msgs.msg import MarkerArray

from graph import diag_value, wait_for_kernels_warm
from msg_adapters import geometry as geo, magnetic as mag, time as tm
from prb_estimator.ros.bringup import Bringup

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / 'bench'))

pytestmark = pytest.mark.graph

NS = 'contacts_test'
DEADLINE = 60.0                 # s for an event: generous on a loaded machine
SIGMA = 1e-4                    # m, the tracked shape's noise
SHAPE_PERIOD, FIELD_PERIOD = 1 / 15, 0.01


@pytest.fixture(scope='module')
def frame():
    import bench_contact_search as bench
    fr = bench.draw_frame(0, 1, 41)
    assert len(fr['arcs']) == 1
    return fr


def documented_command() -> list:
    """Return the words of the command docs/nodes.md gives for contacts of unknown location."""
    text = (ROOT / 'docs' / 'nodes.md').read_text()
    section = text[text.index('### Contacts of unknown location'):]
    block = section[section.index('```\n') + 4:]
    return shlex.split(block[:block.index('```')].replace('\\\n', ' '))


@pytest.fixture
def estimator(ros_domain_id, tmp_path):
    words = documented_command()
    python, dash_m, module, ros_args = words[0], words[1], words[2], words[3:]
    assert (python, dash_m, ros_args[0]) == ('.venv/bin/python', '-m', '--ros-args'), words
    assert 'max_contacts:=2' in ros_args and 'config/estimator.yaml' in ros_args
    with Bringup(ros_domain_id, tmp_path) as b:
        # as written, from the checkout's root (the config path is relative), in a namespace
        b.start('estimator_node', module, namespace=NS,
                extra_args=[*ros_args, '-p', 'prb_set:=table1', '--'], source_root=ROOT)
        yield b


class Feed:
    """The test node: the tracked shape at 15 Hz and fields at 100 Hz, and what comes back."""

    def __init__(self, node, frame):
        self.node, self.frame = node, frame
        self.rng = np.random.default_rng(3)
        self.executor = SingleThreadedExecutor(context=node.context)
        self.executor.add_node(node)
        self.got = {k: [] for k in ('state1', 'state2', 'arc1', 'wrench1', 'point1', 'cov1',
                                    'shape', 'markers', 'diag')}
        for key, topic, typ in (('state1', 'found_1/state', Vector3Stamped),
                                ('state2', 'found_2/state', Vector3Stamped),
                                ('arc1', 'found_1/arc_length', Vector3Stamped),
                                ('wrench1', 'found_1/wrench', WrenchStamped),
                                ('point1', 'found_1/point', PointStamped),
                                ('cov1', 'found_1/force_covariance', Float64MultiArray),
                                ('shape', 'shape', PathMsg), ('markers', 'markers', MarkerArray)):
            node.create_subscription(typ, f'/{NS}/prb/{topic}',
                                     lambda m, k=key: self.got[k].append(m), 100)
        node.create_subscription(DiagnosticArray, '/diagnostics',
                                 lambda m: self.got['diag'].append(m), 10)
        self.pub_field = node.create_publisher(MagneticField, f'/{NS}/field', 10)
        self.pub_grad = node.create_publisher(Float64MultiArray, f'/{NS}/field_gradient', 10)
        self.pub_shape = node.create_publisher(PathMsg, f'/{NS}/tracker/shape', 10)
        self.shapes = 0
        self._shape_at = self._field_at = 0.0

    def inputs(self) -> None:
        now = time.monotonic()
        fr = self.frame
        if now - self._shape_at >= SHAPE_PERIOD:
            self._shape_at = now
            P = fr['tracked'] + self.rng.normal(0.0, SIGMA, fr['tracked'].shape)
            stamp = tm.ns_to_stamp(time.time_ns())
            self.pub_grad.publish(mag.np_to_gradient(fr['gradient']))
            self.pub_shape.publish(geo.np_to_path(P, np.broadcast_to(np.eye(3), (len(P), 3, 3)),
                                                  stamp, 'prb_base'))
            self.shapes += 1
        if now - self._field_at >= FIELD_PERIOD:
            self._field_at = now
            self.pub_field.publish(mag.np_to_field(fr['field'], tm.ns_to_stamp(time.time_ns()),
                                                   'prb_base'))

    def until(self, condition, timeout: float = DEADLINE) -> bool:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            if condition():
                return True
            self.inputs()
            self.executor.spin_once(timeout_sec=0.002)
        return bool(condition())


def test_a_contact_of_unknown_location_is_found_live(estimator, rclpy_node, frame):
    node = rclpy_node
    wait_for_kernels_warm(node, NS)
    f = Feed(node, frame)
    log = lambda: estimator.log_text(f'{NS}/estimator_node')[-3000:]    # noqa: E731
    assert f.until(lambda: any(m.vector.x > 0 for m in f.got['state1'])), log()
    onset = next(i for i, m in enumerate(f.got['state1']) if m.vector.x > 0)
    track = f.got['state1'][onset].vector
    assert track.y == 1.0                                   # new in the frame of its onset
    # ten more searched shapes
    assert f.until(lambda: len(f.got['state1']) >= onset + 11), log()
    later = f.got['state1'][onset + 1:onset + 11]
    assert all(m.vector.x == track.x and m.vector.y == 0.0 for m in later)   # one identity
    assert all(m.vector.x == 0.0 for m in f.got['state2'])                   # no second one
    n = len(f.got['state1'])
    arcs = np.array([m.vector.x for m in f.got['arc1'][n - 10:n]])
    sig = np.array([m.vector.y for m in f.got['arc1'][n - 10:n]])
    forces = np.array([geo.vector3_to_np(m.wrench.force) for m in f.got['wrench1'][n - 10:n]])
    points = np.array([[m.point.x, m.point.y, m.point.z] for m in f.got['point1'][n - 10:n]])
    s_true, F_true = frame['arcs'][0], frame['forces'][0]
    # the single-frame estimates of this frame's shape (fresh noise each) average 67.2 mm
    # (1.5 mm beyond the truth: the PRB against the rod); tracked: 1.8–3.1 mm off, the force
    # 1.5–2.4 mN, the point 1.7–2.9 mm
    assert np.all(np.abs(arcs - s_true) < 6e-3), (arcs, s_true)
    assert np.all(sig > 0) and np.all(sig < 5e-3)
    assert np.all(np.linalg.norm(forces - F_true, axis=1) < 5e-3), (forces, F_true)
    assert np.all(np.linalg.norm(points - frame['points'][0], axis=1) < 6e-3)
    cov = np.array(f.got['cov1'][-1].data).reshape(3, 3)
    assert np.allclose(cov, cov.T) and np.linalg.eigvalsh(cov).min() > -1e-15
    # the field-rate outputs between two searched shapes
    assert len(f.got['shape']) >= 2 * n, (len(f.got['shape']), n)
    found_ns = {mk.ns for m in f.got['markers'] for mk in m.markers
                if mk.ns.startswith('prb/found')}
    assert {'prb/found/arc_2sigma', 'prb/found/point', 'prb/found/force',
            'prb/found/force_2sigma'} <= found_ns

    def searched():
        v = diag_value([s for m in f.got['diag'] for s in m.status], 'contact_searches')
        return v is not None and int(v) >= n
    assert f.until(searched), log()
    # every search's fit passed its goodness-of-fit test (the shape's noise is about its sigma)
    statuses = [s for m in f.got['diag'] for s in m.status]
    keys = ('contact_search_chi2', 'contact_search_chi2_limit')
    chi2, limit = (float(diag_value(statuses, k)) for k in keys)
    assert 0 < chi2 < limit and int(diag_value(statuses, 'contact_search_misfits')) == 0
    assert diag_value(statuses, 'contact_search_distal_load_mN') == 'none'
    print(f'last search: χ² {chi2:.1f} against its limit {limit:.1f}')


def test_a_load_held_at_the_distal_bound_is_said_in_the_status(estimator, rclpy_node):
    """
    A shape that a load at the tip end explains best: the misfit's WARN names the held load.

    The contact search bench's held-out frame (seed 1, frame 5: 36 mN at 31.2 mm and 20 mN at
    68.6 mm), each shape with fresh noise: a search either finds two contacts from the tracks or,
    every fit holding one at the distal bound, none; then the status is WARN and says the load
    held there, which is not reported as a contact (offline, with the same noise draws, two of
    the first four searches: 12.8 and 13.7 mN).
    """
    import bench_contact_search as bench
    node = rclpy_node
    wait_for_kernels_warm(node, NS)
    f = Feed(node, bench.draw_frame(1, 5, 41))
    log = lambda: estimator.log_text(f'{NS}/estimator_node')[-3000:]    # noqa: E731

    def said():
        return next((s for m in reversed(f.got['diag']) for s in m.status
                     if 'held at the distal bound' in s.message), None)
    assert f.until(lambda: said() is not None), log()
    status = said()
    assert status.level == DiagnosticStatus.WARN and 'not reported' in status.message
    load = float(diag_value([status], 'contact_search_distal_load_mN'))
    assert 5.0 < load < 40.0, status.message
