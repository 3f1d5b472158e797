# stereo_tracker_node: two cameras viewing the manipulator in the xy-plane (top, looking down -z)
# and in the xz-plane (side, looking along +y), as in the paper's Fig. 5. The simulated lab renders
# with these cameras (prb_estimator.core.vision.camera.load_stereo_cameras reads this file).
# Intrinsics come from CameraInfo; the camera_* defaults are what the simulated lab publishes.
# GENERATED from prb_estimator/core/parameters/stereo_tracker_node.py by `prb params --write`: edit the schema, not this file.
# SI units. Applies in any namespace (`/**/stereo_tracker_node`). A commented
# `# name: value   # example` line is not loaded: the default applies.
/**/stereo_tracker_node:
  ros__parameters:
    frame_id: prb_base   # frame of the published shape and tip pose
    camera_top_pose: [0.05, 0.0, 0.25, 1.0, 0.0, 0.0, 0.0]   # top camera optical frame (z forward, x right, y down) in prb_base [x,y,z,qx,qy,qz,qw]: 0.25 m above the tube's middle, image x = +x, image up = +y
    camera_side_pose: [0.05, -0.25, 0.0, -0.7071067811865476, 0.0, 0.0, 0.7071067811865476]   # side camera optical frame in prb_base: 0.25 m on the -y side looking along +y, image up = +z
    require_camera_info: true   # wait for CameraInfo (else use the camera_* intrinsics below until it comes)
    camera_width: 640   # px; default image width
    camera_height: 480   # px; default image height
    camera_top_intrinsics: [1350.0, 1350.0, 319.5, 239.5]   # px; default top camera [fx, fy, cx, cy] (f = 1350 px: 0.119 m x 0.089 m at 0.25 m)
    camera_top_distortion: [0.0, 0.0, 0.0, 0.0, 0.0]   # default top camera plumb_bob [k1,k2,p1,p2,k3]
    camera_side_intrinsics: [1350.0, 1350.0, 319.5, 239.5]   # px; default side camera [fx, fy, cx, cy]
    camera_side_distortion: [0.0, 0.0, 0.0, 0.0, 0.0]   # default side camera plumb_bob [k1,k2,p1,p2,k3]
    image_qos: sensor_data   # QoS of the image, camera_info and debug image topics: 'sensor_data' (best effort, matches any publisher) or 'reliable' (no loss of ~1 MB images on a loaded machine, needs reliable publishers) [read-only]
    sync_slop: 0.01   # s; largest stamp difference of a top/side image pair
    sync_queue_size: 5   # images kept per stream while waiting for a partner
    tube_radius: 0.001   # m; outer radius of the tube
    magnet_radius: 0.0   # m; radius of the tip magnet beyond the tube tip (0: none; 0.003 for 6 mm rings); hides the tube end
    tube_length: 0.0   # m; expected tube length (0: unknown, no length check)
    length_tolerance: 0.08   # allowed relative difference of tracked and expected length
    num_points: 50   # poses in tracker/shape (at least 25)
    segmentation_method: hsv   # tube segmentation
    hsv_lower: [95, 80, 40]   # lower HSV bound of the tube colour (OpenCV H 0..179)
    hsv_upper: [130, 255, 255]   # upper HSV bound (lower H > upper H wraps round red)
    tube_color_bgr: [190, 95, 25]   # nominal lit tube colour, BGR
    gray_range: [0, 90]   # tube grey levels for segmentation_method 'gray'
    open_kernel: 3   # px; morphological opening kernel (0: off)
    close_kernel: 3   # px; morphological closing kernel (0: off)
    max_gap_px: 40.0   # px; longest hidden stretch of the tube bridged in an image
    max_reprojection_px: 2.0   # px; largest median reprojection error of a good frame
    max_tip_reprojection_px: 1.5   # px; largest disagreement of the two views at the tip
    triangulation: dlt   # triangulation method
    knot_spacing: 0.006   # m; spline knot spacing along the tube
    smoothing: 0.001   # spline curvature penalty (relative)
    pin_base: true   # the shape starts at the prb_base origin (clamp)
    image_timeout: 1.0   # s; no image pair for this long is stale in diagnostics
    diagnostics_period: 1.0   # s; diagnostics publish period [read-only]
    max_image_pixels: 16777216   # px; plausibility: an image of more pixels (width × height), or of more bytes (step × height) than 4 × this, is refused before it is read (so is one whose size differs from its camera_info); 0 = not checked [read-only]
    max_stamp_age: 10.0   # s; plausibility: an image stamped more than this behind the node's clock is refused before it is paired (a zero stamp is not stamped); 0 = not checked [read-only]
    max_stamp_lead: 1.0   # s; plausibility: an image stamped more than this ahead of the node's clock is refused before it is paired; 0 = not checked [read-only]
    start_active: true   # configure and activate at start (standalone and demo convenience); false: stay unconfigured until a lifecycle manager or `ros2 lifecycle set` brings the node up (recommended on a real rig) [read-only]
