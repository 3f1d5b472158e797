"""
stereo_tracker_node: two camera streams → the manipulator's 3D shape (docs/interfaces.md).

Thin glue around :class:`prb_estimator.core.vision.tracker.StereoTracker`. Images are paired by
stamp (:class:`prb_estimator.core.vision.sync.ApproxTimeSync`, within ``sync_slop``); pairs go to a
worker thread through a two-slot mailbox. A pair is tracked in a fraction of the camera interval,
but a loaded machine delivers the images in bursts: with one slot, two pairs arriving within one
tracking would lose the first of them. Pairs beyond the two waiting are coalesced (the oldest
dropped) and counted. A frame that cannot be tracked publishes nothing and is reported on
/diagnostics with the reason. Images arrive as bytes (raw subscriptions): one of more than
``max_image_pixels`` pixels (or of more bytes than 4 × that), of another size than its camera's
(camera_info, or the camera_* parameters until it comes), or stamped outside ``max_stamp_age``
behind / ``max_stamp_lead`` ahead of the node's clock is refused from its size and stamp fields,
before it is deserialized or paired, with the reason on /diagnostics; so is a camera_info of more
than max_image_pixels. Only the pair the worker tracks is deserialized. The debug image
(``tracker/debug_image``) is only drawn while someone subscribes to it.

A managed (lifecycle) node (prb_estimator.ros.managed_driver): configure builds the cameras and the
tracker from the parameters (a bad camera pose or tracker setting fails the transition with the
reason), activate starts tracking image pairs, deactivate stops it (no shape is published while
inactive, also for a pair already being processed), cleanup drops the tracker and the cameras.
``start_active`` (default true) configures and activates at start.
"""
from __future__ import annotations

import threading
import time

import numpy as np
from geometry_msgs.msg import PoseStamped
from nav_msgs.msg import Path
from rcl_interfaces.msg import SetParametersResult
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
from rclpy.serialization import deserialize_message
from sensor_msgs.msg import CameraInfo, Image
from visualization_msgs.msg import MarkerArray

from msg_adapters import geometry as geo, image as imgad, markers, serialized
from prb_estimator.core import input_limits as limits
from prb_estimator.core.diagnostics import ERROR, OK, STALE, WARN, RateMeter, RejectionLog, Stats
from prb_estimator.ros.diagnostics import DiagnosticsPublisher
from prb_estimator.ros.latest_worker import LatestWorker
from prb_estimator.ros.managed_driver import ConfigureError, ManagedDriver
from prb_estimator.ros.node_runner import run_node
from prb_estimator.ros.parameters import merge_parameter_changes
from prb_estimator.core.parameters.stereo_tracker_node import SCHEMA
from prb_estimator.core.vision.camera import (CameraModelError, PinholeCamera, camera_from_params,
                                              pose7_rotation)
from prb_estimator.core.vision.centerline import CenterlineConfig
from prb_estimator.core.vision.segmentation import SegmentationConfig
from prb_estimator.core.vision.sync import ApproxTimeSync
from prb_estimator.core.vision.tracker import StereoTracker, TrackerConfig, draw_debug

RELIABLE = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE,
                      history=HistoryPolicy.KEEP_LAST)
IMAGE_RELIABLE = QoSProfile(depth=2, reliability=ReliabilityPolicy.RELIABLE,
                            history=HistoryPolicy.KEEP_LAST)
CAMS = ('camera_top', 'camera_side')

PARAMS = SCHEMA.params
TRACKER_KEYS = {'tube_radius', 'magnet_radius', 'tube_length', 'length_tolerance', 'num_points',
                'segmentation_method', 'hsv_lower',
                'hsv_upper', 'tube_color_bgr', 'gray_range', 'open_kernel', 'close_kernel',
                'max_gap_px',
                'max_reprojection_px', 'max_tip_reprojection_px', 'triangulation', 'knot_spacing',
                'smoothing', 'pin_base'}


def tracker_config(v: dict) -> TrackerConfig:
    """Parameter values → TrackerConfig (raises ValueError with the reason)."""
    seg = SegmentationConfig(method=str(v['segmentation_method']),
                             hsv_lower=tuple(int(x) for x in v['hsv_lower']),
                             hsv_upper=tuple(int(x) for x in v['hsv_upper']),
                             tube_color_bgr=tuple(int(x) for x in v['tube_color_bgr']),
                             gray_lower=int(v['gray_range'][0]),
                             gray_upper=int(v['gray_range'][1]), open_kernel=int(v['open_kernel']),
                             close_kernel=int(v['close_kernel']))
    cl = CenterlineConfig(max_gap_px=float(v['max_gap_px']))
    cfg = TrackerConfig(segmentation=seg, centerline=cl, tube_radius=float(v['tube_radius']),
                        num_points=int(v['num_points']), expected_length=float(v['tube_length']),
                        length_tolerance=float(v['length_tolerance']),
                        max_reprojection_px=float(v['max_reprojection_px']),
                        max_tip_reprojection_px=float(v['max_tip_reprojection_px']),
                        triangulation=str(v['triangulation']),
                        knot_spacing=float(v['knot_spacing']),
                        smoothing=float(v['smoothing']), pin_base=bool(v['pin_base']),
                        magnet_radius=float(v['magnet_radius']))
    cfg.validate()
    return cfg


class StereoTrackerNode(ManagedDriver):
    def __init__(self):
        super().__init__('stereo_tracker_node', SCHEMA)
        self._lock = threading.Lock()
        self.tracker: StereoTracker | None = None          # built by configure
        self.cams: list[PinholeCamera | None] = [None, None]
        self.info_source = ['none', 'none']
        self.poses = None
        self.sync = ApproxTimeSync(float(self.values['sync_slop']),
                                   int(self.values['sync_queue_size']))
        self.rx = [None, None]
        self.last_pair_rx = None
        self.n_images = [0, 0]
        self.n_pairs = self.n_ok = self.n_failed = self.n_bad_input = self.n_inactive = 0
        self.last_reason = ''
        # every reason in diagnostics, logged apart
        self.problems = RejectionLog(hold=2.0, log_period=2.0)
        self.last_quality = {}
        self.rate = RateMeter(5.0)
        self.proc_ms = Stats()
        self.pub_shape = self.create_publisher(Path, 'tracker/shape', RELIABLE)
        self.pub_tip = self.create_publisher(PoseStamped, 'tracker/tip_pose', RELIABLE)
        self.pub_markers = self.create_publisher(MarkerArray, 'tracker/markers', RELIABLE)
        qos = (qos_profile_sensor_data if self.values['image_qos'] == 'sensor_data'
               else IMAGE_RELIABLE)
        # the debug image follows image_qos: 'reliable' serves a default RViz display (reliable),
        # 'sensor_data' (best effort) only best-effort subscribers
        self.pub_debug = self.create_publisher(Image, 'tracker/debug_image', qos)
        for i, c in enumerate(CAMS):
            self.create_subscription(Image, f'{c}/image_raw', lambda m, i=i: self.on_image(i, m),
                                     qos, raw=True)
            self.create_subscription(CameraInfo, f'{c}/camera_info',
                                     lambda m, i=i: self.on_info(i, m), qos)
        self.add_on_set_parameters_callback(self.on_set_parameters)
        self.stamps = limits.stamp_window(self.values['max_stamp_age'],
                                          self.values['max_stamp_lead'])
        self.diag = DiagnosticsPublisher(self, 'stereo_tracker', self.values['diagnostics_period'])
        self.diag.add('stereo tracker', self.diagnose)
        self.worker = LatestWorker(self._process, 'stereo_tracker',
                                   lambda exc: self._problem('tracker error: '
                                                             f'{type(exc).__name__}: {exc}',
                                                             ERROR), depth=2)  # see above
        self.bring_up()

    # -- lifecycle --------------------------------------------------------------------------------
    def configure_device(self) -> None:
        """
        Set up the cameras and the tracker.

        The cameras come from the parameters until CameraInfo arrives, unless require_camera_info.
        """
        v = self.values
        try:
            poses = [self._pose(v[f'{c}_pose'], c) for c in CAMS]
            cfg = tracker_config(v)
            defaults = [camera_from_params(c, v, c) for c in CAMS]
        except (ValueError, CameraModelError) as exc:
            raise ConfigureError(str(exc)) from exc
        with self._lock:
            self.poses, self.tracker_cfg = poses, cfg
            if not v['require_camera_info']:
                self.cams = [d.with_pose(*p) for d, p in zip(defaults, poses)]
                self.info_source = ['parameters', 'parameters']
            self.tracker = StereoTracker(*(c or defaults[i] for i, c in enumerate(self.cams)), cfg)
            self.sync = ApproxTimeSync(float(v['sync_slop']), int(v['sync_queue_size']))
        self.get_logger().info('stereo tracker configured (waiting for camera_info)'
                               if v['require_camera_info']
                               else 'stereo tracker configured (default intrinsics until '
                                    'camera_info arrives)')

    def cleanup_device(self) -> None:
        with self._lock:
            self.tracker, self.poses = None, None
            self.cams, self.info_source = [None, None], ['none', 'none']

    def before_exit(self) -> None:
        super().before_exit()
        self.worker.stop()

    @staticmethod
    def _pose(values, name):
        v = np.asarray(values, dtype=float)
        if v.shape != (7,):
            raise ValueError(f'{name}_pose needs 7 values [x,y,z,qx,qy,qz,qw], got {v.size}')
        return pose7_rotation(v), v[:3]

    # -- parameters -------------------------------------------------------------------------------
    def on_set_parameters(self, params) -> SetParametersResult:
        values, why = merge_parameter_changes(self.values, params, SCHEMA)
        if values is None:
            return SetParametersResult(successful=False, reason=why)
        names = {p.name for p in params}
        try:
            cfg = tracker_config(values) if names & TRACKER_KEYS else None
            poses = [self._pose(values[f'{c}_pose'], c) for c in CAMS]
        except (ValueError, CameraModelError) as exc:
            return SetParametersResult(successful=False, reason=str(exc))
        with self._lock:
            self.values = values
            if self.tracker is None:             # unconfigured: configure reads the new values
                return SetParametersResult(successful=True)
            self.poses = poses
            if cfg is not None:
                self.tracker_cfg = cfg
                self.tracker = StereoTracker(*self.tracker.cams, cfg)
            for i, cam in enumerate(self.cams):
                if cam is not None:
                    self.cams[i] = cam.with_pose(*poses[i])
                    self.tracker.set_camera(i, self.cams[i])
            if names & {'sync_slop', 'sync_queue_size'}:
                self.sync = ApproxTimeSync(float(values['sync_slop']),
                                           int(values['sync_queue_size']))
        return SetParametersResult(successful=True)

    # -- inputs -----------------------------------------------------------------------------------
    def on_info(self, i: int, msg: CameraInfo) -> None:
        if self.tracker is None:                     # unconfigured: nothing to calibrate
            return
        try:
            info = imgad.camera_info_to_dict(msg)
            cam = PinholeCamera.from_camera_info(info, *self.poses[i], name=CAMS[i])
        except (ValueError, KeyError, CameraModelError) as exc:
            self._problem(f'{CAMS[i]}/camera_info rejected: {exc}', ERROR)
            return
        why = limits.image_problem(cam.width, cam.height, 0, int(self.values['max_image_pixels']))
        if why is not None:                          # the images it announces would be refused
            self._problem(f'{CAMS[i]}/camera_info rejected: {why}', ERROR, 'camera_info_size')
            return
        old = self.cams[i]
        if (old is None or old.width != cam.width or old.height != cam.height
                or not np.allclose(old.K, cam.K) or not np.allclose(old.D, cam.D)):
            with self._lock:
                self.cams[i] = cam
                self.tracker.set_camera(i, cam)
            self.info_source[i] = 'camera_info'
            if old is None:
                self.get_logger().info(f'{CAMS[i]}: camera_info received '
                                       f'({cam.width}x{cam.height}, fx {cam.fx:.1f})')

    def on_image(self, i: int, raw: bytes) -> None:
        """Take an image's bytes: refused from its size and stamp fields, else paired."""
        self.rx[i] = time.monotonic()
        self.n_images[i] += 1
        if not self.active:                          # inactive: images are not tracked
            self.n_inactive += 1
            return
        size = serialized.image_size_from_cdr(raw)
        if size is None:
            return self._refuse(i, f'{len(raw)} bytes that are not a sensor_msgs/Image in plain '
                                'CDR', 'image_bytes')
        stamp_ns, width, height, step, n_data = size
        cam = self.cams[i]
        why = limits.image_problem(width, height, step, int(self.values['max_image_pixels']),
                                   None if cam is None else (cam.width, cam.height), n_data)
        if why is not None:                          # refused before it is paired or read
            return self._refuse(i, why, 'image_size')
        why = self.stamps.stamp_problem(stamp_ns or None, self.get_clock().now().nanoseconds)
        if why is not None:
            return self._refuse(i, why, 'image_stamp')
        with self._lock:
            pairs = self.sync.add(i, stamp_ns, raw)
            if pairs:
                self.last_pair_rx = self.rx[i]
                self.worker.put(pairs[-1], skipped=len(pairs) - 1)

    def _refuse(self, i: int, why: str, reason: str) -> None:
        """Count and report an image of camera i refused before it was read."""
        self.n_bad_input += 1
        self._problem(f'{CAMS[i]}/image_raw rejected: {why}', ERROR, reason)

    def _problem(self, why: str, level: int = WARN, reason: str = '') -> None:
        self.last_reason = why
        line = self.problems.record(reason or why.split(':')[0], why, level, time.monotonic())
        if line is not None:
            self.get_logger().warn(line)

    # -- processing -------------------------------------------------------------------------------
    def _process(self, pair) -> None:
        """Track one image pair (on the LatestWorker thread)."""
        with self._lock:
            tracker = self.tracker
            ready = [c is not None for c in self.cams]
        if tracker is None or not self.active:
            return
        self.n_pairs += 1
        t0 = time.perf_counter()
        _, raw0, _, raw1 = pair
        if not all(ready):
            missing = [CAMS[k] for k in range(2) if not ready[k]]
            self._problem(f'no camera_info yet from {", ".join(missing)}: frame skipped', WARN)
            return
        try:
            m0, m1 = (deserialize_message(bytes(r), Image) for r in (raw0, raw1))
        except Exception as exc:        # noqa: BLE001 (rclpy raises its own types for bad bytes)
            self.n_bad_input += 1
            self._problem(f'image rejected: not a sensor_msgs/Image: {exc}', ERROR)
            return
        try:
            imgs = [imgad.image_to_bgr_or_mono(m) for m in (m0, m1)]
        except imgad.ImageConversionError as exc:
            self.n_bad_input += 1
            self._problem(f'image rejected: {exc}', ERROR)
            return
        try:
            res = tracker.process(*imgs)
        except Exception as exc:  # never let one frame kill the node
            self.n_failed += 1
            self._problem(f'tracker error: {type(exc).__name__}: {exc}', ERROR)
            return
        self.proc_ms.add((time.perf_counter() - t0) * 1e3)
        self.last_quality = res.quality
        stamp = m0.header.stamp                     # outputs carry the (top) image stamp
        if not self.active:                         # deactivated while this pair was tracked
            return
        if res.ok:
            self.n_ok += 1
            self.rate.tick(time.monotonic())
            self._publish(stamp, res)
        else:
            self.n_failed += 1
            self._problem(f'no shape: {res.reason}', WARN)
        if self.pub_debug.get_subscription_count() > 0:
            dbg = draw_debug(imgs, res)
            self.pub_debug.publish(imgad.numpy_to_image(dbg, 'bgr8', stamp,
                                                        self.values['frame_id']))

    def _publish(self, stamp, res) -> None:
        f = self.values['frame_id']
        self.pub_shape.publish(geo.np_to_path(res.points, res.frames, stamp, f))
        self.pub_tip.publish(geo.pose_stamped(res.tip_position, res.tip_rotation, stamp, f))
        if self.pub_markers.get_subscription_count() > 0:
            self.pub_markers.publish(markers.shape_markers(stamp, f, shape=res.points,
                                                           joints=res.points[-1:], ns='tracker',
                                                           color=(0.1, 0.5, 1.0, 1.0)))

    # -- diagnostics ------------------------------------------------------------------------------
    def diagnose(self, st) -> None:
        now = time.monotonic()
        for i, c in enumerate(CAMS):
            age = None if self.rx[i] is None else now - self.rx[i]
            st.add(f'{c}_images', self.n_images[i])
            st.add(f'{c}_age_s', 'never' if age is None else f'{age:.3f}')
            st.add(f'{c}_intrinsics', self.info_source[i])
            st.add(f'{c}_unpaired', self.sync.stats.dropped[i])
        st.add('pairs', self.n_pairs)
        st.add('tracked', self.n_ok)
        st.add('failed', self.n_failed)
        st.add('bad_input', self.n_bad_input)
        st.add('last_failure', self.last_reason or 'none')
        st.add('coalesced_pairs', self.worker.coalesced)
        st.add('rate_hz', self.rate.rate(now))
        st.add('processing_ms_last', self.proc_ms.last)
        st.add('processing_ms_mean', self.proc_ms.mean())
        st.add('processing_ms_max', self.proc_ms.max())
        st.add('images_while_inactive', self.n_inactive)
        for k, v in self.last_quality.items():
            st.add(f'quality_{k}', v if not isinstance(v, list) else str(v))
        if not self.lifecycle_summary(st):
            return
        st.summary(OK, 'tracking')
        if any(c is None for c in self.cams):
            st.merge_summary(WARN, 'waiting for camera_info')
        if any(r is None for r in self.rx):
            st.merge_summary(STALE, 'no images from '
                             + ', '.join(c for c, r in zip(CAMS, self.rx) if r is None))
        elif any(now - r > self.values['image_timeout'] for r in self.rx):
            st.merge_summary(STALE, 'stale images from ' + ', '.join(
                f'{c} ({now - r:.1f} s)' for c, r in zip(CAMS, self.rx)
                if now - r > self.values['image_timeout']))
        elif (self.last_pair_rx is None and min(self.n_images) >= 3) or (
                self.last_pair_rx is not None
                and now - self.last_pair_rx > self.values['image_timeout']):
            st.merge_summary(ERROR, 'the two image streams do not pair (stamps differ by more '
                                    f'than sync_slop = {self.values["sync_slop"]} s)')
        self.problems.report(st, now)


def main(args=None) -> int:
    return run_node(StereoTrackerNode, args)


if __name__ == '__main__':
    raise SystemExit(main())
