# stereo_tracker_node: two cameras viewing the manipulator in the xy-plane (top, looking down −z)
# and in the xz-plane (side, looking along +y), as in the paper's Fig. 5. The simulated lab renders
# with these cameras (prb_estimator.vision.camera.load_stereo_cameras reads this file).
stereo_tracker_node:
  ros__parameters:
    frame_id: prb_base
    # Camera optical frames (z forward, x right, y down) in prb_base: [x, y, z, qx, qy, qz, qw].
    # Top: 0.25 m above the tube's middle, image x = +x, image up = +y.
    camera_top_pose: [0.05, 0.0, 0.25, 1.0, 0.0, 0.0, 0.0]
    # Side: 0.25 m on the −y side, looking along +y; image x = +x, image up = +z.
    camera_side_pose: [0.05, -0.25, 0.0, -0.7071067811865476, 0.0, 0.0, 0.7071067811865476]
    # Intrinsics come from CameraInfo; these defaults are what the simulated lab publishes and what
    # the tracker uses when require_camera_info is false. 640×480, f = 1350 px: a 0.119 m × 0.089 m
    # field of view at 0.25 m (0.185 mm per pixel), x from −9 mm to 109 mm.
    require_camera_info: true
    camera_width: 640
    camera_height: 480
    camera_top_intrinsics: [1350.0, 1350.0, 319.5, 239.5]
    camera_top_distortion: [0.0, 0.0, 0.0, 0.0, 0.0]
    camera_side_intrinsics: [1350.0, 1350.0, 319.5, 239.5]
    camera_side_distortion: [0.0, 0.0, 0.0, 0.0, 0.0]
    # sensor_data (best effort) matches any publisher; 'reliable' avoids the heavy loss of
    # ~1 MB best-effort images over DDS on a loaded machine, but needs reliable publishers.
    image_qos: sensor_data
    sync_slop: 0.01
    sync_queue_size: 5
    # The tube: 2 mm PEBAX, blue.
    tube_radius: 0.001
    magnet_radius: 0.0           # tip magnet radius (m) if magnets sit beyond the tip (0.003 for 6 mm rings)
    tube_length: 0.0             # expected length (m) for the length check; 0 = unknown
    length_tolerance: 0.08
    num_points: 50
    segmentation_method: hsv
    hsv_lower: [95, 80, 40]
    hsv_upper: [130, 255, 255]
    tube_color_bgr: [190, 95, 25]
    gray_range: [0, 90]
    open_kernel: 3
    close_kernel: 3
    max_gap_px: 40.0
    max_reprojection_px: 2.0
    max_tip_reprojection_px: 1.5
    triangulation: dlt
    knot_spacing: 0.006
    smoothing: 0.001
    pin_base: true
    image_timeout: 1.0
    diagnostics_period: 1.0
