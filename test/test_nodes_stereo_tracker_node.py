"""
`stereo_tracker_node` in its own process.

This process publishes rendered image pairs and camera_info over real DDS and checks tracker/shape
against the curve it rendered.
"""
import time
from pathlib import Path

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseStamped
from nav_msgs.msg import Path as PathMsg
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import CameraInfo, Image

from graph import spin_until, wait_for_subscribers
from msg_adapters import geometry as geo, image as imgad, time as tm
from prb_estimator.ros.bringup import Bringup
from prb_estimator.core.vision import curves
from prb_estimator.core.vision.camera import load_stereo_cameras
from prb_estimator.core.vision.renderer import Effects, Renderer

pytestmark = pytest.mark.graph

ROOT = Path(__file__).resolve().parent.parent
CONFIG = ROOT / 'config/stereo_tracker.yaml'
NS = 'trk_test'
LENGTH = 0.075

RELIABLE = QoSProfile(depth=5, reliability=ReliabilityPolicy.RELIABLE)


@pytest.fixture(scope='module')
def tracker(ros_domain_id, tmp_path_factory):
    # the images carry fixed stamps, resent until their shape comes, as a recording replayed
    # with its own stamps would: no age window (test_nodes_implausible_inputs tests it)
    with Bringup(ros_domain_id, tmp_path_factory.mktemp('trk')) as b:
        b.start('stereo_tracker_node', 'prb_estimator.ros.nodes.stereo_tracker_node', namespace=NS,
                params_file=CONFIG, params={'tube_length': LENGTH, 'diagnostics_period': 0.2,
                                            'image_qos': 'reliable', 'max_stamp_age': 0.0})
        yield b


class Client:
    def __init__(self, node):
        self.node = node
        self.cams = load_stereo_cameras(CONFIG)
        self.shapes, self.tips, self.diag, self.debug = [], [], [], []
        node.create_subscription(PathMsg, f'/{NS}/tracker/shape', self.shapes.append, 10)
        node.create_subscription(PoseStamped, f'/{NS}/tracker/tip_pose', self.tips.append, 10)
        node.create_subscription(DiagnosticArray, '/diagnostics', self.diag.append, 50)
        # reliable (the node's image_qos 'reliable'): best effort loses ~1 MB images for minutes
        # on a loaded machine, and what is tested here is the tracking, not the transport
        self.pub_img = [
            node.create_publisher(Image, f'/{NS}/{c}/image_raw', RELIABLE)
            for c in ('camera_top', 'camera_side')
        ]
        self.pub_info = [
            node.create_publisher(CameraInfo, f'/{NS}/{c}/camera_info', RELIABLE)
            for c in ('camera_top', 'camera_side')
        ]

    def send(self, images, stamp_ns, encoding='bgr8', step=None):
        stamp = tm.ns_to_stamp(stamp_ns)
        for k in range(2):
            self.pub_info[k].publish(
                imgad.dict_to_camera_info(self.cams[k].camera_info_fields(), stamp, 'cam')
            )
            self.pub_img[k].publish(
                imgad.numpy_to_image(images[k], encoding, stamp, 'cam', step=step)
            )

    def tracker_status(self):
        return [
            s for a in self.diag for s in a.status if 'stereo tracker' in s.name and NS in s.name
        ]

    def pairs_finished(self):
        """Return how many pairs the tracker reported finished (tracked, failed or refused)."""
        for s in reversed(self.tracker_status()):
            v = {kv.key: kv.value for kv in s.values}
            if 'tracked' in v:
                return int(v['tracked']) + int(v['failed']) + int(v['bad_input'])
        return 0

    def send_until(self, send, done, timeout=120.0):
        """
        Call send() until done() holds or the deadline passes; return done().

        Waits on events, not a fixed period: after each send, for done() or for the tracker's
        diagnostics to report one more pair finished (then it sends again), at most 5 s (an
        image lost, best effort, or a pair still being tracked: sent again, which only replaces
        the pair waiting). A loaded machine's tracker takes seconds for one pair; the deadline
        covers the node's start and its first pairs there.
        """
        deadline = time.monotonic() + timeout
        while not done() and time.monotonic() < deadline:
            finished = self.pairs_finished()
            send()
            spin_until(self.node, lambda: done() or self.pairs_finished() > finished,
                       min(5.0, max(0.0, deadline - time.monotonic())))
        return done()

    def wait_shape(self, stamp_ns, images, timeout=120.0, **kw):
        """
        Send the pair until the tracker publishes its shape.

        Return it (None by the deadline).
        """
        def got():
            return any(tm.stamp_to_ns(p.header.stamp) == stamp_ns for p in self.shapes)

        self.send_until(lambda: self.send(images, stamp_ns, **kw), got, timeout)
        return next((p for p in self.shapes if tm.stamp_to_ns(p.header.stamp) == stamp_ns), None)


def test_tracked_shape_matches_rendered_curve_and_bad_frames_give_diagnostics(tracker, rclpy_node):
    c = Client(rclpy_node)
    assert wait_for_subscribers(rclpy_node, c.pub_img[0]) and wait_for_subscribers(
        rclpy_node, c.pub_img[1]
    )
    truth = curves.planar_arc(LENGTH, 0.9, plane_angle=0.6)
    images = Renderer(list(c.cams)).render(truth, Effects(noise_sigma=3.0, blur_sigma=0.7, seed=3))
    stamp = 1_700_000_000_123_456_789
    path = c.wait_shape(stamp, images, step=640 * 3 + 16)        # padded rows on the wire
    assert path is not None, tracker.log_text(f'{NS}/stereo_tracker_node')
    assert path.header.frame_id == 'prb_base'
    P, R = geo.path_to_np(path)
    assert len(P) >= 25
    # equal arc-length points, base to tip
    ref = curves.resample_polyline(truth, len(P))
    err = np.linalg.norm(P - ref, axis=1)
    assert err.mean() < 0.2e-3 and err.max() < 0.5e-3, err
    # orientation: x along the tangent of the true curve
    t_ref = np.gradient(ref, axis=0)
    t_ref /= np.linalg.norm(t_ref, axis=1, keepdims=True)
    assert np.all(np.einsum('ij,ij->i', R[:, :, 0], t_ref) > np.cos(np.radians(3)))
    assert spin_until(
        rclpy_node, lambda: any(tm.stamp_to_ns(t.header.stamp) == stamp for t in c.tips), 5
    )
    tip = next(t for t in c.tips if tm.stamp_to_ns(t.header.stamp) == stamp)
    p_tip, _ = geo.pose_to_np(tip.pose)
    assert np.linalg.norm(p_tip - truth[-1]) < 0.3e-3

    # a black frame: a diagnostic with the reason and no shape for that stamp
    black = [np.zeros((cam.height, cam.width, 3), np.uint8) for cam in c.cams]
    stamp_b = stamp + 1_000_000_000

    def black_reported():  # in the summary, or in last_failure while a worse (stale) state shows
        return any(
            'black' in s.message
            or any('black' in kv.value for kv in s.values if kv.key == 'last_failure')
            for s in c.tracker_status()
        )
    c.send_until(lambda: c.send(black, stamp_b), black_reported)   # best effort: resent if lost
    assert black_reported(), (
        [(s.message, {kv.key: kv.value for kv in s.values}) for s in c.tracker_status()][-2:],
        tracker.log_text(f'{NS}/stereo_tracker_node')[-3000:],
    )
    # reported as failed: decided
    assert not any(tm.stamp_to_ns(p.header.stamp) == stamp_b for p in c.shapes)

    # an unknown encoding is refused with the reason (and no shape)
    stamp_u = stamp + 2_000_000_000
    yuv = [imgad.numpy_to_image(im, 'bgr8', tm.ns_to_stamp(stamp_u), 'cam') for im in images]
    for m in yuv:
        m.encoding = 'yuv422'

    def unknown_reported():
        return any('unsupported image encoding' in s.message
                   or any('unsupported' in kv.value for kv in s.values if kv.key == 'last_failure')
                   for s in c.tracker_status())
    c.send_until(lambda: [c.pub_img[k].publish(yuv[k]) for k in range(2)], unknown_reported)
    assert unknown_reported()
    assert not any(tm.stamp_to_ns(p.header.stamp) == stamp_u for p in c.shapes)

    # streams whose stamps never pair: an error diagnostic, no shape
    n_before = len(c.shapes)

    def unpaired_reported():
        return any('do not pair' in s.message for s in c.tracker_status())
    t = stamp + 3_000_000_000
    deadline = time.monotonic() + 60.0     # the node judges by image_timeout, on its own clock
    while time.monotonic() < deadline:
        t += 40_000_000
        for cam in range(2):
            c.pub_info[cam].publish(
                imgad.dict_to_camera_info(c.cams[cam].camera_info_fields(), tm.ns_to_stamp(t), 'c')
            )
            c.pub_img[cam].publish(
                imgad.numpy_to_image(images[cam], 'bgr8', tm.ns_to_stamp(t + cam * 20_000_000))
            )
        if spin_until(rclpy_node, unpaired_reported, 0.1):
            break
    assert unpaired_reported()
    assert len(c.shapes) == n_before
    assert not tracker.dead(), tracker.log_text(f'{NS}/stereo_tracker_node')
