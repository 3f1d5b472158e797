"""Declare stereo_tracker_node's parameters (the simulated lab renders with the same cameras)."""
from __future__ import annotations

from prb_estimator.core import input_limits as lim
from prb_estimator.core.model import catheter
from prb_estimator.core.parameters.schema import (START_ACTIVE, NodeSchema, Param,
                                                  stamp_window_params)

PARAMS = [
    Param('frame_id', 'prb_base', 'frame of the published shape and tip pose'),
    Param('camera_top_pose', [0.05, 0.0, 0.25, 1.0, 0.0, 0.0, 0.0], 'top camera optical frame (z '
          "forward, x right, y down) in prb_base [x,y,z,qx,qy,qz,qw]: 0.25 m above the tube's "
          'middle, image x = +x, image up = +y', size=7),
    Param('camera_side_pose',
          [0.05, -0.25, 0.0, -0.7071067811865476, 0.0, 0.0, 0.7071067811865476],
          'side camera optical frame in prb_base: 0.25 m on the -y side looking along +y, image '
          'up = +z', size=7),
    Param('require_camera_info', True, 'wait for CameraInfo (else use the camera_* intrinsics '
          'below until it comes)'),
    Param('camera_width', 640, 'default image width', (1, 100000), unit='px'),
    Param('camera_height', 480, 'default image height', (1, 100000), unit='px'),
    Param('camera_top_intrinsics', [1350.0, 1350.0, 319.5, 239.5], 'default top camera [fx, fy, '
          'cx, cy] (f = 1350 px: 0.119 m x 0.089 m at 0.25 m)', (-1e6, 1e6), unit='px', size=4),
    Param('camera_top_distortion', [0.0, 0.0, 0.0, 0.0, 0.0], 'default top camera plumb_bob '
          '[k1,k2,p1,p2,k3]', (-1e3, 1e3)),
    Param('camera_side_intrinsics', [1350.0, 1350.0, 319.5, 239.5], 'default side camera [fx, fy, '
          'cx, cy]', (-1e6, 1e6), unit='px', size=4),
    Param('camera_side_distortion', [0.0, 0.0, 0.0, 0.0, 0.0], 'default side camera plumb_bob '
          '[k1,k2,p1,p2,k3]', (-1e3, 1e3)),
    Param('image_qos', 'sensor_data', 'QoS of the image, camera_info and debug image topics: '
          "'sensor_data' (best effort, matches any publisher) or 'reliable' (no loss of ~1 MB "
          'images on a loaded machine, needs reliable publishers)', read_only=True,
          choices=('sensor_data', 'reliable')),
    Param('sync_slop', 0.01, 'largest stamp difference of a top/side image pair', (0.0, 10.0),
          unit='s'),
    Param('sync_queue_size', 5, 'images kept per stream while waiting for a partner', (1, 100)),
    Param('tube_radius', catheter.TUBE_RADIUS, 'outer radius of the tube', (1e-5, 0.1), unit='m'),
    Param('magnet_radius', 0.0, 'radius of the tip magnet beyond the tube tip (0: none; 0.003 for '
          '6 mm rings); hides the tube end', (0.0, 0.1), unit='m'),
    Param('tube_length', 0.0, 'expected tube length (0: unknown, no length check)', (0.0, 10.0),
          unit='m'),
    Param('length_tolerance', 0.08, 'allowed relative difference of tracked and expected length',
          (0.0, 1.0)),
    Param('num_points', 50, 'poses in tracker/shape (at least 25)', (25, 10000)),
    Param('segmentation_method', 'hsv', 'tube segmentation',
          choices=('hsv', 'background', 'hsv+background', 'gray')),
    Param('hsv_lower', [95, 80, 40], 'lower HSV bound of the tube colour (OpenCV H 0..179)',
          (0, 255), size=3),
    Param('hsv_upper', [130, 255, 255], 'upper HSV bound (lower H > upper H wraps round red)',
          (0, 255), size=3),
    Param('tube_color_bgr', [190, 95, 25], 'nominal lit tube colour, BGR', (0, 255), size=3),
    Param('gray_range', [0, 90], "tube grey levels for segmentation_method 'gray'", (0, 255),
          size=2),
    Param('open_kernel', 3, 'morphological opening kernel (0: off)', (0, 51), unit='px'),
    Param('close_kernel', 3, 'morphological closing kernel (0: off)', (0, 51), unit='px'),
    Param('max_gap_px', 40.0, 'longest hidden stretch of the tube bridged in an image',
          (0.0, 10000.0), unit='px'),
    Param('max_reprojection_px', 2.0, 'largest median reprojection error of a good frame',
          (0.01, 1000.0), unit='px'),
    Param('max_tip_reprojection_px', 1.5, 'largest disagreement of the two views at the tip',
          (0.01, 1000.0), unit='px'),
    Param('triangulation', 'dlt', 'triangulation method', choices=('dlt', 'midpoint')),
    Param('knot_spacing', 0.006, 'spline knot spacing along the tube', (1e-4, 1.0), unit='m'),
    Param('smoothing', 1e-3, 'spline curvature penalty (relative)', (0.0, 1e3)),
    Param('pin_base', True, 'the shape starts at the prb_base origin (clamp)'),
    Param('image_timeout', 1.0, 'no image pair for this long is stale in diagnostics',
          (0.0, 3600.0), unit='s'),
    Param('diagnostics_period', 1.0, 'diagnostics publish period', (0.01, 60.0), read_only=True,
          unit='s'),
    Param('max_image_pixels', lim.MAX_IMAGE_PIXELS, 'plausibility: an image of more pixels '
          '(width × height), or of more bytes (step × height) than 4 × this, is refused before '
          'it is read (so is one whose size differs from its camera_info); 0 = not checked',
          (0, 1_000_000_000), read_only=True, unit='px'),
    *stamp_window_params('an image', 'refused before it is paired'),
    START_ACTIVE,
]

SCHEMA = NodeSchema('stereo_tracker_node', PARAMS, config='stereo_tracker.yaml',
                    logged=('camera_top_pose', 'camera_side_pose', 'image_qos', 'tube_length',
                            'require_camera_info'),
                    header="""\
stereo_tracker_node: two cameras viewing the manipulator in the xy-plane (top, looking down -z)
and in the xz-plane (side, looking along +y), as in the paper's Fig. 5. The simulated lab renders
with these cameras (prb_estimator.core.vision.camera.load_stereo_cameras reads this file).
Intrinsics come from CameraInfo; the camera_* defaults are what the simulated lab publishes.""")
