"""
The coil, tip controller and tracker nodes, each in its own process, against implausible inputs.

Over real DDS, among good inputs: a field or force command beyond what the coils make, stamps far
behind or ahead of the node's clock, a tip beyond the tube's reach, a pose with a non-unit
quaternion, a registration shape or fixtures beyond the tube, images (or a camera_info) larger
than max_image_pixels or of another size than their camera, images stamped out of the window or
whose bytes are not an Image. Each is rejected with its reason on
/diagnostics, nothing is published from it (the currents and the field command stay those of the
good input, never beyond max_current; no shape for the image), and the outputs follow the next
good input.
"""
import time
from pathlib import Path

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PointStamped, PoseArray, PoseStamped, Vector3Stamped
from nav_msgs.msg import Path as PathMsg
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import serialize_message
from sensor_msgs.msg import CameraInfo, Image, MagneticField
from std_msgs.msg import Float64MultiArray

from graph import diag_value, publish_until, spin_until, wait_for_subscribers
from msg_adapters import geometry as geo, image as imgad, magnetic as mag, time as tm
from prb_estimator.core.model import catheter
from prb_estimator.core.vision import curves
from prb_estimator.core.vision.camera import load_stereo_cameras
from prb_estimator.core.vision.renderer import Effects, Renderer
from prb_estimator.ros.bringup import Bringup
from prb_estimator.ros.nodes.stereo_tracker_node import IMAGE_RELIABLE

pytestmark = pytest.mark.graph

ROOT = Path(__file__).resolve().parent.parent
DEADLINE = 60.0                 # s for an event: generous on a loaded machine
PAST, FUTURE = -10**17, 5 * 10**9           # ns from now: 1e8 s behind, 5 s ahead
MAX_CURRENT = 20.0              # A, the coil config's rating (max_current's default)


def now_ns() -> int:
    return time.time_ns()                   # the nodes' clock: system time on this host


def statuses(diag, name, ns):
    return [s for a in diag for s in a.status if name in s.name and ns in s.name]


def count(diag, name, ns, key) -> int:
    return int(diag_value(statuses(diag, name, ns), key, 0))


def messages(diag, name, ns) -> str:
    return ' | '.join(s.message for s in statuses(diag, name, ns))


# -- coil_field_node ------------------------------------------------------------------------------
COIL_NS = 'implausible_coil'


@pytest.fixture(scope='module')
def coil(ros_domain_id, tmp_path_factory):
    params = {'start_enabled': True, 'publish_rate': 50.0, 'command_timeout': 1.0,
              'max_current_rate': 0.0, 'diagnostics_period': 0.2}
    with Bringup(ros_domain_id, tmp_path_factory.mktemp('implausible_coil')) as b:
        b.start('coil_field_node', 'prb_estimator.ros.nodes.coil_field_node', namespace=COIL_NS,
                params=params)
        yield b


def test_coil_node_rejects_implausible_commands_and_poses(coil, rclpy_node):
    node, ns = rclpy_node, COIL_NS
    currents, fields, diag = [], [], []
    node.create_subscription(Float64MultiArray, f'/{ns}/coil_currents',
                             lambda m: currents.append(mag.array_to_np(m)), 100)
    node.create_subscription(MagneticField, f'/{ns}/field', fields.append, 100)
    node.create_subscription(DiagnosticArray, '/diagnostics', diag.append, 100)
    pub_field = node.create_publisher(MagneticField, f'/{ns}/field_command', 10)
    pub_force = node.create_publisher(Vector3Stamped, f'/{ns}/force_command', 10)
    pub_pose = node.create_publisher(PoseStamped, f'/{ns}/tip_pose', 10)
    for pub in (pub_field, pub_force, pub_pose):
        assert wait_for_subscribers(node, pub, timeout=DEADLINE)

    def log() -> str:
        return coil.log_text(f'{ns}/coil_field_node')

    B_good = np.array([0.0, 0.01, 0.0])
    pose_good = geo.pose_stamped([0.02, 0.0, 0.0], np.eye(3), tm.ns_to_stamp(now_ns()),
                                 'prb_base')
    bad_stamps = set()

    def command(B=B_good, offset_ns=0):
        stamp = now_ns() + offset_ns
        if offset_ns:
            bad_stamps.add(stamp)
        pub_field.publish(mag.np_to_field(B, tm.ns_to_stamp(stamp), 'world'))

    def settled(k=5):
        return (len(currents) >= k and np.any(currents[-1] != 0)
                and all(np.array_equal(currents[-1], c) for c in currents[-k:]))
    assert publish_until(node, lambda: (pub_pose.publish(pose_good), command()), settled,
                         DEADLINE, 0.05), log()
    I_good = currents[-1].copy()

    def pose(p, q, offset_ns=0):
        m = geo.pose_stamped(p, np.eye(3), tm.ns_to_stamp(now_ns() + offset_ns), 'prb_base')
        m.pose.orientation.x, m.pose.orientation.y, m.pose.orientation.z, \
            m.pose.orientation.w = q
        return m

    def force(F, offset_ns=0):
        return geo.vector3_stamped(F, tm.ns_to_stamp(now_ns() + offset_ns), 'world')

    unit = (0.0, 0.0, 0.0, 1.0)
    far = [1.5 * catheter.LENGTH, 0.0, 0.0]        # beyond the tube's reach and the coil model
    bad_inputs = [
        ('field_command.implausible', 'max_field_command',
         lambda: command(np.array([0.0, 0.3, 0.4]))),                                # 0.5 T
        ('field_command.non_finite', 'non-finite', lambda: command(np.array([np.nan, 0, 0]))),
        ('field_command.stamp_out_of_window', 'max_stamp_age', lambda: command(B_good, PAST)),
        ('field_command.stamp_out_of_window', 'max_stamp_lead',
         lambda: command(B_good, FUTURE)),
        ('force_command.implausible', 'max_force_command',
         lambda: pub_force.publish(force([0.0, 0.0, 2.0]))),                         # 2 N
        ('force_command.stamp_out_of_window', 'max_stamp_age',
         lambda: pub_force.publish(force([0.0, 0.0, 0.003], PAST))),
        ('tip_pose.implausible', 'max_extent', lambda: pub_pose.publish(pose(far, unit))),
        ('tip_pose.bad_pose', 'not a rotation',
         lambda: pub_pose.publish(pose([0.02, 0.0, 0.0], (0.0, 0.0, 0.0, 0.0)))),
        ('tip_pose.bad_pose', 'not a rotation',
         lambda: pub_pose.publish(pose([0.02, 0.0, 0.0], (0.0, 0.0, 0.0, 2.0)))),
        ('tip_pose.stamp_out_of_window', 'max_stamp_lead',
         lambda: pub_pose.publish(pose([0.03, 0.0, 0.0], unit, FUTURE))),
    ]
    for key, words, send in bad_inputs:
        n0 = count(diag, 'coil currents', ns, f'rejected.{key}')
        currents.clear()

        def rejected():
            return (count(diag, 'coil currents', ns, f'rejected.{key}') > n0
                    and words in messages(diag, 'coil currents', ns))
        # the good command stream goes on, the bad input among it
        assert publish_until(node, lambda: (command(), send()), rejected, DEADLINE, 0.05), \
            (key, messages(diag, 'coil currents', ns)[-500:], log())
        # a few more ticks with the bad input among the good ones
        assert publish_until(node, lambda: (command(), send()), lambda: len(currents) >= 10,
                             DEADLINE, 0.05)
        assert all(np.array_equal(c, I_good) for c in currents), (key, currents[-1])

    # only stale commands: none counts, the watchdog zeroes the currents as for no command
    assert publish_until(node, lambda: command(B_good, PAST),
                         lambda: len(currents) > 2 and np.all(currents[-1] == 0), DEADLINE, 0.05)
    # good commands again: the currents are back
    currents.clear()
    assert publish_until(node, command, settled, DEADLINE, 0.05), log()
    assert np.array_equal(currents[-1], I_good)
    assert not {tm.stamp_to_ns(f.header.stamp) for f in fields} & bad_stamps
    assert all(np.all(np.abs(c) <= MAX_CURRENT) for c in currents)
    assert not coil.dead()


# -- tip_controller_node --------------------------------------------------------------------------
CTL_NS = 'implausible_ctl'
CTL_PARAMS = {'prb_set': 'table1', 'contact_arc_lengths': [], 'gravity': [0.0, 0.0, -9.81],
              'stale_timeout': 5.0, 'max_field_rate': 0.0, 'rate': 50.0,
              'diagnostics_period': 0.2, 'feedback': 'none'}    # the command: the feed-forward


@pytest.fixture(scope='module')
def controller(ros_domain_id, tmp_path_factory):
    with Bringup(ros_domain_id, tmp_path_factory.mktemp('implausible_ctl')) as b:
        b.start('tip_controller_node', 'prb_estimator.ros.nodes.tip_controller_node',
                namespace=CTL_NS, params=CTL_PARAMS)
        yield b


def test_tip_controller_rejects_implausible_targets_and_measurements(controller, rclpy_node):
    node, ns = rclpy_node, CTL_NS
    fields, diag = [], []
    node.create_subscription(MagneticField, f'/{ns}/field_command',
                             lambda m: fields.append(mag.field_to_np(m)), 100)
    node.create_subscription(DiagnosticArray, '/diagnostics', diag.append, 100)
    pub_target = node.create_publisher(PointStamped, f'/{ns}/target_tip', 10)
    pub_meas = node.create_publisher(PoseStamped, f'/{ns}/tracker/tip_pose', 10)
    for pub in (pub_target, pub_meas):
        assert wait_for_subscribers(node, pub, timeout=DEADLINE)

    def log() -> str:
        return controller.log_text(f'{ns}/tip_controller_node')

    def target(p, offset_ns=0):
        pub_target.publish(geo.point_stamped(p, tm.ns_to_stamp(now_ns() + offset_ns),
                                             'prb_base'))

    def measure(p, q=(0.0, 0.0, 0.0, 1.0), offset_ns=0):
        m = geo.pose_stamped(p, np.eye(3), tm.ns_to_stamp(now_ns() + offset_ns), 'prb_base')
        m.pose.orientation.x, m.pose.orientation.y, m.pose.orientation.z, \
            m.pose.orientation.w = q
        pub_meas.publish(m)

    good, good2 = np.array([0.078, 0.012, -0.01]), np.array([0.078, -0.012, -0.005])

    def feed(p=good):
        target(p)
        measure(p)

    def settled(k=5):
        return len(fields) >= k and all(np.allclose(fields[-1], f, rtol=0, atol=1e-12)
                                        for f in fields[-k:])
    assert publish_until(node, feed, settled, DEADLINE, 0.05), log()
    B_good = fields[-1].copy()
    assert 1e-4 < np.linalg.norm(B_good) <= 0.02

    far = [0.0, 0.0, 1.5 * 0.082]                  # table1's tube: 82 mm
    bad_inputs = [
        ('target_tip.implausible', 'max_extent', lambda: target(far)),
        ('target_tip.non_finite', 'NaN', lambda: target([np.inf, 0.0, 0.0])),
        ('target_tip.stamp_out_of_window', 'max_stamp_age', lambda: target(good2, PAST)),
        ('target_tip.stamp_out_of_window', 'max_stamp_lead', lambda: target(good2, FUTURE)),
        ('measured tip.implausible', 'max_extent', lambda: measure(far)),
        ('measured tip.bad_pose', 'not a rotation',
         lambda: measure(good, (0.0, 0.0, 0.0, 0.0))),
        ('measured tip.stamp_out_of_window', 'max_stamp_age',
         lambda: measure(good, offset_ns=PAST)),
    ]
    for key, words, send in bad_inputs:
        n0 = count(diag, 'tip controller', ns, f'rejected.{key}')
        fields.clear()

        def rejected():
            return (count(diag, 'tip controller', ns, f'rejected.{key}') > n0
                    and words in messages(diag, 'tip controller', ns))
        assert publish_until(node, lambda: (feed(), send()), rejected, DEADLINE, 0.05), \
            (key, messages(diag, 'tip controller', ns)[-500:], log())
        assert publish_until(node, lambda: (feed(), send()), lambda: len(fields) >= 10,
                             DEADLINE, 0.05)
        assert all(np.allclose(f, B_good, rtol=0, atol=1e-12) for f in fields), key

    # a good new target: a new command
    fields.clear()
    assert publish_until(node, lambda: feed(good2),
                         lambda: settled() and not np.allclose(fields[-1], B_good, atol=1e-6),
                         DEADLINE, 0.05), log()
    assert all(np.all(np.isfinite(f)) and np.linalg.norm(f) <= 0.02 * (1 + 1e-9) for f in fields)
    assert not controller.dead()


REG_NS = 'implausible_ctl_reg'
LATCHED = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)


@pytest.fixture(scope='module')
def registered_controller(ros_domain_id, tmp_path_factory):
    params = {**CTL_PARAMS, 'contact_arc_lengths': [0.03, 0.06], 'registration': 'clamp'}
    with Bringup(ros_domain_id, tmp_path_factory.mktemp('implausible_ctl_reg')) as b:
        b.start('tip_controller_node', 'prb_estimator.ros.nodes.tip_controller_node',
                namespace=REG_NS, params=params)
        yield b


def test_tip_controller_rejects_a_shape_and_fixtures_beyond_the_tube(registered_controller,
                                                                     rclpy_node):
    node, ns = rclpy_node, REG_NS
    diag = []
    node.create_subscription(DiagnosticArray, '/diagnostics', diag.append, 100)
    pub_con = node.create_publisher(PoseArray, f'/{ns}/constraints', LATCHED)
    pub_shape = node.create_publisher(PathMsg, f'/{ns}/tracker/shape', 10)
    assert wait_for_subscribers(node, pub_shape, timeout=DEADLINE)

    def log() -> str:
        return registered_controller.log_text(f'{ns}/tip_controller_node')

    def value(key, default='0'):
        return diag_value(statuses(diag, 'tip controller', ns), key, default)

    def rejected(key, words):
        return lambda: (int(value(f'rejected.{key}')) >= 1
                        and words in messages(diag, 'tip controller', ns))

    def constraints(P):
        return geo.np_to_pose_array(np.array(P), np.stack([np.eye(3)] * 2),
                                    tm.ns_to_stamp(now_ns()), 'prb_base')
    # the second fixture 0.1 m off the tube's axis, 60 mm along it
    pub_con.publish(constraints([[0.03, 0.0, 0.0], [0.06, 0.0, 0.1]]))
    assert spin_until(node, rejected('constraints.implausible', 'max_extent'), DEADLINE), log()
    assert value('fixtures', '') == 'waiting for constraints'
    pub_con.publish(constraints([[0.03, 0.0, 0.0], [0.06, 0.0, 0.0]]))
    assert spin_until(node, lambda: value('fixtures', '') == '2', DEADLINE), log()

    def shape(scale):
        P = np.linspace([0.0, 0.0, 0.0], [scale * 0.082, 0.0, 0.0], 50)
        return geo.np_to_path(P, np.stack([np.eye(3)] * 50), tm.ns_to_stamp(now_ns()),
                              'prb_base')
    assert publish_until(node, lambda: pub_shape.publish(shape(1.5)),
                         rejected('registration.implausible', 'max_extent'), DEADLINE), log()
    assert int(value('registration_frames')) == 0
    assert publish_until(node, lambda: pub_shape.publish(shape(1.0)),
                         lambda: int(value('registration_frames')) >= 1, DEADLINE), log()
    assert not registered_controller.dead()


# -- stereo_tracker_node --------------------------------------------------------------------------
TRK_NS = 'implausible_trk'
TRK_CONFIG = ROOT / 'config/stereo_tracker.yaml'
LENGTH = 0.075


@pytest.fixture(scope='module')
def tracker(ros_domain_id, tmp_path_factory):
    with Bringup(ros_domain_id, tmp_path_factory.mktemp('implausible_trk')) as b:
        # images sent reliably (best effort loses ~1 MB images on a loaded machine; this is a test
        # of the checks, not of the transport)
        b.start('stereo_tracker_node', 'prb_estimator.ros.nodes.stereo_tracker_node',
                namespace=TRK_NS, params_file=TRK_CONFIG,
                params={'tube_length': LENGTH, 'diagnostics_period': 0.2,
                        'image_qos': 'reliable'})
        yield b


def test_tracker_refuses_oversized_and_mis_sized_images(tracker, rclpy_node):
    node, ns = rclpy_node, TRK_NS
    cams = load_stereo_cameras(TRK_CONFIG)
    shapes, diag = [], []
    node.create_subscription(PathMsg, f'/{ns}/tracker/shape', shapes.append, 10)
    node.create_subscription(DiagnosticArray, '/diagnostics', diag.append, 100)
    pub_img = [node.create_publisher(Image, f'/{ns}/{c}/image_raw', IMAGE_RELIABLE)
               for c in ('camera_top', 'camera_side')]
    pub_info = [node.create_publisher(CameraInfo, f'/{ns}/{c}/camera_info', IMAGE_RELIABLE)
                for c in ('camera_top', 'camera_side')]
    for pub in pub_img:
        assert wait_for_subscribers(node, pub, timeout=DEADLINE)

    def log() -> str:
        return tracker.log_text(f'{ns}/stereo_tracker_node')

    def send(msgs, stamp_ns):
        stamp = tm.ns_to_stamp(stamp_ns)
        for k in range(2):
            pub_info[k].publish(imgad.dict_to_camera_info(cams[k].camera_info_fields(), stamp,
                                                          'cam'))
            msgs[k].header.stamp = stamp
            pub_img[k].publish(msgs[k])

    def shape_of(stamp_ns) -> bool:
        return any(tm.stamp_to_ns(p.header.stamp) == stamp_ns for p in shapes)

    truth = curves.planar_arc(LENGTH, 0.9, plane_angle=0.6)
    images = Renderer(list(cams)).render(truth, Effects(noise_sigma=3.0, blur_sigma=0.7, seed=3))

    def good():
        return [imgad.numpy_to_image(im, 'bgr8', None, 'cam') for im in images]

    def half():                       # a well-formed image of half the camera's size
        return [imgad.numpy_to_image(np.ascontiguousarray(im[::2, ::2]), 'bgr8', None, 'cam')
                for im in images]

    def huge():                       # a header claiming 5000 × 5000 pixels over a small buffer
        msgs = good()
        for m in msgs:
            m.width = m.height = 5000
            m.step = 3 * 5000
        return msgs

    def huge_step():                  # the camera's size with a 2 GB row step
        msgs = good()
        for m in msgs:
            m.step = 2**31
        return msgs

    def truncated():                  # the bytes of a good image cut short
        return [serialize_message(m)[:1000] for m in good()]

    bad_stamps = []
    for make, offset, key, words in (
            (half, 0, 'image_size', 'from a camera of'),
            (huge, 0, 'image_size', 'max_image_pixels'),
            (huge_step, 0, 'image_size', 'bytes'),
            (good, PAST, 'image_stamp', 'max_stamp_age'),
            (good, FUTURE, 'image_stamp', 'max_stamp_lead'),
            (truncated, 0, 'image_bytes', 'not a sensor_msgs/Image')):
        n0 = count(diag, 'stereo tracker', ns, f'rejected.{key}')
        msgs = make()

        def refused():
            return (count(diag, 'stereo tracker', ns, f'rejected.{key}') > n0
                    and words in messages(diag, 'stereo tracker', ns))

        def sender():                 # stamped anew each time: a resend keeps its offset
            if make is truncated:
                return [pub_img[k].publish(msgs[k]) for k in range(2)]
            bad_stamps.append(now_ns() + offset)
            send(msgs, bad_stamps[-1])
        assert publish_until(node, sender, refused, DEADLINE, 0.3), \
            (words, messages(diag, 'stereo tracker', ns)[-500:], log()[-3000:])
    assert int(diag_value(statuses(diag, 'stereo tracker', ns), 'bad_input', 0)) >= 6

    # a camera_info announcing images beyond max_image_pixels: refused, the camera kept
    info = [dict(cam.camera_info_fields(), width=5000, height=5000) for cam in cams]

    def send_info():
        for k in range(2):
            pub_info[k].publish(imgad.dict_to_camera_info(info[k], tm.ns_to_stamp(now_ns()),
                                                          'cam'))
    assert publish_until(node, send_info,
                         lambda: count(diag, 'stereo tracker', ns,
                                       'rejected.camera_info_size') >= 1
                         and 'max_image_pixels' in messages(diag, 'stereo tracker', ns),
                         DEADLINE, 0.3), log()[-3000:]

    # good images: tracked again
    good_stamps, msgs = [], good()

    def send_good():
        good_stamps.append(now_ns())
        send(msgs, good_stamps[-1])
    assert publish_until(node, send_good, lambda: any(shape_of(s) for s in good_stamps), DEADLINE,
                         0.5), log()[-3000:]
    assert not any(shape_of(s) for s in bad_stamps)
    assert not tracker.dead()
