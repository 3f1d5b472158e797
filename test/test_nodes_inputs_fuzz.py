"""
Fuzz campaign over the inputs of coil_field_node, tip_controller_node and stereo_tracker_node.

Each node runs in its own process; hypothesis draws messages of each input topic within and
beyond the plausibility limits (ordinary, huge, tiny and non-finite values, wrong frames, stamps
far behind, ahead and zero, non-unit quaternions, wrong sizes and truncated bytes of images) and
the test publishes them over DDS, each followed by a good input with a stamp of its own.
Properties:

- nothing non-finite or beyond the limits is ever published: every coil current within
  max_current, every field command within b_max, every tracked shape finite and within the
  tube's reach of the clamp;
- the node keeps answering: the good input after each drawn one is answered (the coil node's
  `field` with the good command's stamp, a new field command of the controller, the tracker's
  shape of the good image pair), and the process is alive at the end.

The profile ``ci`` draws a fixed few hundred inputs per node (tens of images); ``HYPOTHESIS_PROFILE
=explore`` draws fresh ones, a few thousand per topic. ``PRB_FUZZ_REPORT=FILE`` writes the counts
(inputs tried, outputs published, rejections the node counted, worst output).
"""
import json
import os
import time
from pathlib import Path

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PointStamped, PoseStamped, Vector3Stamped
from hypothesis import HealthCheck, given, settings, strategies as st
from nav_msgs.msg import Path as PathMsg
from rclpy.executors import SingleThreadedExecutor
from rclpy.serialization import serialize_message
from sensor_msgs.msg import CameraInfo, Image, MagneticField
from std_msgs.msg import Float64MultiArray

from msg_adapters import geometry as geo, image as imgad, magnetic as mag, time as tm
from prb_estimator.core import input_limits as limits
from prb_estimator.core.model import catheter
from prb_estimator.core.vision import curves
from prb_estimator.core.vision.camera import load_stereo_cameras
from prb_estimator.core.vision.renderer import Effects, Renderer
from prb_estimator.ros.bringup import Bringup
from prb_estimator.ros.nodes.stereo_tracker_node import IMAGE_RELIABLE

pytestmark = pytest.mark.graph

ROOT = Path(__file__).resolve().parent.parent
EXPLORE = os.environ.get('HYPOTHESIS_PROFILE') == 'explore'
DEADLINE = 30.0                 # s for one answer: generous on a loaded machine
MAX_CURRENT = 20.0              # A, the coil config's rating (max_current's default)
B_MAX = 0.02                    # T, tip_controller_node's b_max default
LENGTH = catheter.LENGTH
COUNTS: dict = {}
CHECKS = settings(deadline=None, database=None,
                  suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large,
                                         HealthCheck.function_scoped_fixture])

# floats from ordinary through huge to non-finite
ANY_FLOAT = st.one_of(st.floats(-0.05, 0.05), st.floats(allow_nan=True, allow_infinity=True),
                      st.sampled_from([0.0, -0.0, 1e300, -1e300, 5e-324, float('nan'),
                                       float('inf'), 1e9, 0.2, 100.0]))
VECTOR = st.tuples(ANY_FLOAT, ANY_FLOAT, ANY_FLOAT)
QUATERNION = st.one_of(st.just((0.0, 0.0, 0.0, 1.0)), st.tuples(*[ANY_FLOAT] * 4))
# ns from now: in the window, 1e8 s behind, 20 s behind, 5 s ahead, 1e6 s ahead; None: zero stamp
OFFSETS = st.sampled_from([0, 0, -10**17, -20 * 10**9, 5 * 10**9, 10**15, None])
FRAMES = st.sampled_from(['world', 'prb_base', 'world', '', 'camera', 'wörld', 'x' * 300])


@pytest.fixture(scope='module', autouse=True)
def report():
    """Write the campaign's counts where PRB_FUZZ_REPORT says, once every node has finished."""
    yield
    out = os.environ.get('PRB_FUZZ_REPORT')
    if out:
        Path(out).write_text(json.dumps(COUNTS, indent=2, sort_keys=True))


def stamp(offset):
    return tm.ns_to_stamp(0 if offset is None else time.time_ns() + offset)


def drawn_message(topic: str, value, frame: str, offset):
    """Build a drawn input: a vector (field, force, target) or a pose ((position, quaternion))."""
    kind = {'field_command': MagneticField, 'force_command': Vector3Stamped,
            'target_tip': PointStamped}.get(topic, PoseStamped)
    msg = kind()
    msg.header.stamp, msg.header.frame_id = stamp(offset), frame
    if kind is PoseStamped:
        p, q = msg.pose.position, msg.pose.orientation
        (p.x, p.y, p.z), (q.x, q.y, q.z, q.w) = value
    else:
        v = {MagneticField: lambda: msg.magnetic_field, Vector3Stamped: lambda: msg.vector,
             PointStamped: lambda: msg.point}[kind]()
        v.x, v.y, v.z = value
    return msg


def tally(node: str, topic: str, **add) -> None:
    c = COUNTS.setdefault(node, {}).setdefault(topic, {'tried': 0})
    for k, v in add.items():
        c[k] = max(c.get(k, v), v) if k.startswith('worst') else c.get(k, 0) + v


class Client:
    """A test node in its own context, spun by the test (one per node under test)."""

    def __init__(self, name: str):
        import rclpy
        from rclpy.context import Context
        self.ctx = Context()
        rclpy.init(context=self.ctx)
        self.node = rclpy.create_node(name, context=self.ctx)
        self.executor = SingleThreadedExecutor(context=self.ctx)
        self.executor.add_node(self.node)
        self.diag = []
        self.node.create_subscription(DiagnosticArray, '/diagnostics', self.diag.append, 100)

    def spin_until(self, condition, timeout: float = DEADLINE) -> bool:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            if condition():
                return True
            self.executor.spin_once(timeout_sec=0.005)
        return bool(condition())

    def wait_matched(self, *pubs) -> None:
        assert self.spin_until(lambda: all(p.get_subscription_count() for p in pubs))

    def rejected(self, status: str, ns: str) -> int:
        """Sum of the node's rejected.* counters in its newest status."""
        mine = [s for a in self.diag for s in a.status if status in s.name and ns in s.name]
        if not mine:
            return 0
        return sum(int(kv.value) for kv in mine[-1].values if kv.key.startswith('rejected.'))

    def close(self) -> None:
        import rclpy
        self.executor.shutdown()
        self.node.destroy_node()
        rclpy.shutdown(context=self.ctx)


def finish(client: Client, b: Bringup, key: str, name: str, status: str, ns: str) -> None:
    """Wait for diagnostics newer than the campaign, tally the node's rejections, check alive."""
    n = len(client.diag)
    assert client.spin_until(lambda: len(client.diag) > n + 5)
    COUNTS.setdefault(name, {})['rejected_by_node'] = client.rejected(status, ns)
    assert not b.dead(), b.log_text(key)[-3000:]


# -- coil_field_node ------------------------------------------------------------------------------
COIL_NS = 'fuzz_coil'


@pytest.fixture(scope='module')
def coil(ros_domain_id, tmp_path_factory):
    params = {'start_enabled': True, 'publish_rate': 100.0, 'command_timeout': 1.0,
              'max_current_rate': 0.0, 'diagnostics_period': 0.2}
    with Bringup(ros_domain_id, tmp_path_factory.mktemp('fuzz_coil')) as b:
        b.start('coil_field_node', 'prb_estimator.ros.nodes.coil_field_node', namespace=COIL_NS,
                params=params)
        c = Client('fuzz_coil_client')
        c.currents, c.fields = [], []
        c.node.create_subscription(Float64MultiArray, f'/{COIL_NS}/coil_currents',
                                   lambda m: c.currents.append(mag.array_to_np(m)), 100)
        c.node.create_subscription(MagneticField, f'/{COIL_NS}/field',
                                   lambda m: c.fields.append(tm.stamp_to_ns(m.header.stamp)), 100)
        c.pubs = {'field_command': c.node.create_publisher(MagneticField,
                                                           f'/{COIL_NS}/field_command', 10),
                  'force_command': c.node.create_publisher(Vector3Stamped,
                                                           f'/{COIL_NS}/force_command', 10),
                  'tip_pose': c.node.create_publisher(PoseStamped, f'/{COIL_NS}/tip_pose', 10)}
        c.wait_matched(*c.pubs.values())
        yield b, c
        finish(c, b, f'{COIL_NS}/coil_field_node', 'coil_field_node', 'coil currents', COIL_NS)
        c.close()


COIL_INPUTS = st.one_of(
    st.tuples(st.just('field_command'), VECTOR, FRAMES, OFFSETS),
    st.tuples(st.just('force_command'), VECTOR, FRAMES, OFFSETS),
    st.tuples(st.just('tip_pose'), st.tuples(VECTOR, QUATERNION), FRAMES, OFFSETS))


@settings(CHECKS, max_examples=3000 if EXPLORE else 200)
@given(drawn=COIL_INPUTS)
def test_coil_node_publishes_only_bounded_currents_and_answers_the_next_command(coil, drawn):
    b, c = coil
    topic = drawn[0]
    c.currents.clear()
    c.pubs[topic].publish(drawn_message(*drawn))
    good = time.time_ns()
    # a plausible drawn pose may put the magnet outside the coil model: the good one restores it
    c.pubs['tip_pose'].publish(geo.pose_stamped([0.02, 0.0, 0.0], np.eye(3),
                                                tm.ns_to_stamp(good), 'prb_base'))
    c.pubs['field_command'].publish(mag.np_to_field([0.0, 0.01, 0.0], tm.ns_to_stamp(good),
                                                    'world'))
    answered = c.spin_until(lambda: good in c.fields)
    currents = np.array(c.currents).reshape(-1, 6)
    tally('coil_field_node', topic, tried=1, currents_published=len(currents),
          worst_abs_current_A=float(np.abs(currents).max(initial=0.0)))
    assert answered, (drawn, b.log_text(f'{COIL_NS}/coil_field_node')[-2000:])
    assert np.all(np.isfinite(currents)) and np.all(np.abs(currents) <= MAX_CURRENT), drawn


# -- tip_controller_node --------------------------------------------------------------------------
CTL_NS = 'fuzz_ctl'
CTL_PARAMS = {'prb_set': 'table1', 'contact_arc_lengths': [], 'gravity': [0.0, 0.0, -9.81],
              'stale_timeout': 5.0, 'max_field_rate': 0.0, 'rate': 100.0,
              'diagnostics_period': 0.2, 'feedback': 'none'}


@pytest.fixture(scope='module')
def controller(ros_domain_id, tmp_path_factory):
    with Bringup(ros_domain_id, tmp_path_factory.mktemp('fuzz_ctl')) as b:
        b.start('tip_controller_node', 'prb_estimator.ros.nodes.tip_controller_node',
                namespace=CTL_NS, params=CTL_PARAMS)
        c = Client('fuzz_ctl_client')
        c.commands = []
        c.node.create_subscription(
            MagneticField, f'/{CTL_NS}/field_command',
            lambda m: c.commands.append((time.monotonic(), mag.field_to_np(m))), 100)
        c.pubs = {'target_tip': c.node.create_publisher(PointStamped, f'/{CTL_NS}/target_tip',
                                                        10),
                  'tracker/tip_pose': c.node.create_publisher(
                      PoseStamped, f'/{CTL_NS}/tracker/tip_pose', 10)}
        c.wait_matched(*c.pubs.values())
        yield b, c
        finish(c, b, f'{CTL_NS}/tip_controller_node', 'tip_controller_node', 'tip controller',
               CTL_NS)
        c.close()


def good_controller_inputs(c: Client) -> None:
    now = tm.ns_to_stamp(time.time_ns())
    c.pubs['target_tip'].publish(geo.point_stamped([0.075, 0.02, 0.0], now, 'prb_base'))
    c.pubs['tracker/tip_pose'].publish(geo.pose_stamped([0.08, 0.0, 0.0], np.eye(3), now,
                                                        'prb_base'))


CTL_INPUTS = st.one_of(
    st.tuples(st.just('target_tip'), VECTOR, FRAMES, OFFSETS),
    st.tuples(st.just('tracker/tip_pose'), st.tuples(VECTOR, QUATERNION), FRAMES, OFFSETS))


@settings(CHECKS, max_examples=3000 if EXPLORE else 200)
@given(drawn=CTL_INPUTS)
def test_tip_controller_commands_only_bounded_fields(controller, drawn):
    b, c = controller
    topic = drawn[0]
    c.commands.clear()
    c.pubs[topic].publish(drawn_message(*drawn))
    sent = time.monotonic()
    good_controller_inputs(c)
    # answered: two commands after the good input (the controller's own period)
    answered = c.spin_until(lambda: sum(t > sent for t, _ in c.commands) >= 2)
    B = np.array([v for _, v in c.commands]).reshape(-1, 3)
    tally('tip_controller_node', topic, tried=1, commands_published=len(B),
          worst_abs_field_T=float(np.linalg.norm(B, axis=1).max(initial=0.0)))
    assert answered, (drawn, b.log_text(f'{CTL_NS}/tip_controller_node')[-2000:])
    assert np.all(np.isfinite(B)) and np.all(np.linalg.norm(B, axis=1) <= B_MAX * (1 + 1e-9))


# -- stereo_tracker_node --------------------------------------------------------------------------
TRK_NS = 'fuzz_trk'
TRK_CONFIG = ROOT / 'config/stereo_tracker.yaml'
TRK_LENGTH = 0.075
CAMS = ('camera_top', 'camera_side')


@pytest.fixture(scope='module')
def tracker(ros_domain_id, tmp_path_factory):
    with Bringup(ros_domain_id, tmp_path_factory.mktemp('fuzz_trk')) as b:
        b.start('stereo_tracker_node', 'prb_estimator.ros.nodes.stereo_tracker_node',
                namespace=TRK_NS, params_file=TRK_CONFIG,
                params={'tube_length': TRK_LENGTH, 'diagnostics_period': 0.2,
                        'image_qos': 'reliable'})
        c = Client('fuzz_trk_client')
        c.cams = load_stereo_cameras(TRK_CONFIG)
        c.shapes = []
        c.node.create_subscription(PathMsg, f'/{TRK_NS}/tracker/shape', c.shapes.append, 100)
        c.pub_img = [c.node.create_publisher(Image, f'/{TRK_NS}/{n}/image_raw', IMAGE_RELIABLE)
                     for n in CAMS]
        c.pub_info = [c.node.create_publisher(CameraInfo, f'/{TRK_NS}/{n}/camera_info',
                                              IMAGE_RELIABLE) for n in CAMS]
        c.wait_matched(*c.pub_img, *c.pub_info)
        truth = curves.planar_arc(TRK_LENGTH, 0.9, plane_angle=0.6)
        c.good = Renderer(list(c.cams)).render(truth, Effects(noise_sigma=3.0, blur_sigma=0.7,
                                                              seed=3))
        assert track_good_pair(c), b.log_text(f'{TRK_NS}/stereo_tracker_node')[-2000:]
        yield b, c
        finish(c, b, f'{TRK_NS}/stereo_tracker_node', 'stereo_tracker_node', 'stereo tracker',
               TRK_NS)
        c.close()


def track_good_pair(c: Client) -> bool:
    """Send a good image pair, again every 2 s with a new stamp, until one is tracked."""
    sent = []

    def tracked():
        return any(tm.stamp_to_ns(p.header.stamp) in sent for p in c.shapes)
    end = time.monotonic() + DEADLINE
    while time.monotonic() < end:
        # 50 ms after the drawn image: farther than sync_slop (10 ms), so a drawn image that is
        # plausible (a black frame of the right size) is not paired with the good one
        s = time.time_ns() + 50_000_000
        sent.append(s)
        for k in range(2):
            c.pub_info[k].publish(imgad.dict_to_camera_info(c.cams[k].camera_info_fields(),
                                                            tm.ns_to_stamp(s), 'cam'))
            c.pub_img[k].publish(imgad.numpy_to_image(c.good[k], 'bgr8', tm.ns_to_stamp(s),
                                                      'cam'))
        if c.spin_until(tracked, min(2.0, max(0.0, end - time.monotonic()))):
            return True
    return False


SIZES = st.sampled_from([(640, 480), (640, 480), (320, 240), (1, 1), (0, 0), (5000, 5000),
                         (2**31 - 1, 2), (480, 640)])
IMAGE_INPUTS = st.tuples(
    st.sampled_from(CAMS), SIZES,
    st.sampled_from(['bgr8', 'bgr8', 'rgb8', 'mono8', 'mono16', 'bgra8', 'yuv422', '32FC1', '']),
    st.sampled_from([None, 0, 1, 2**31, -1]),           # step: None = width × pixel bytes
    st.sampled_from(['fill', 'short', 'empty', 'long']),  # the data's length against step × h
    OFFSETS, st.booleans())                              # truncated bytes


@settings(CHECKS, max_examples=1000 if EXPLORE else 30)
@given(drawn=IMAGE_INPUTS)
def test_tracker_publishes_only_plausible_shapes_and_tracks_the_next_pair(tracker, drawn):
    b, c = tracker
    cam, (w, h), enc, step, data, offset, truncated = drawn
    k = CAMS.index(cam)
    px = {'mono8': 1, 'mono16': 2, 'bgra8': 4, '32FC1': 4}.get(enc, 3)
    msg = Image(header=geo.header(stamp(offset), 'cam'), encoding=enc)
    msg.width, msg.height = w, h
    msg.step = (w * px if step is None else step) % 2**32
    n = min(msg.step * h, 2 * 640 * 480 * 4)             # the test sends at most ~2.5 MB
    msg.data = bytes({'fill': n, 'short': n // 2, 'empty': 0, 'long': n + 17}[data])
    raw = bytes(serialize_message(msg))
    c.pub_img[k].publish(raw[:len(raw) // 2] if truncated else raw)
    answered = track_good_pair(c)
    tally('stereo_tracker_node', f'{cam}/image_raw', tried=1)
    assert answered, (drawn, b.log_text(f'{TRK_NS}/stereo_tracker_node')[-2000:])
    for p in c.shapes:
        P, _ = geo.path_to_np(p)
        assert np.all(np.isfinite(P))
        assert limits.reach_problem(P[-1], np.zeros(3), TRK_LENGTH, limits.MAX_TIP_EXTENT,
                                    'tip') is None
    COUNTS['stereo_tracker_node']['shapes_published'] = len(c.shapes)
