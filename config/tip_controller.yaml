# tip_controller_node parameters. SI units; the controller works in prb_base, field_command /
# force_command are in world (base_pose maps one to the other). The manipulator model has the
# same meaning as estimator_node's parameters.
# GENERATED from prb_estimator/core/parameters/tip_controller_node.py by `prb params --write`: edit the schema, not this file.
# SI units. Applies in any namespace (`/**/tip_controller_node`). A commented
# `# name: value   # example` line is not loaded: the default applies.
/**/tip_controller_node:
  ros__parameters:
    prb_set: table3   # named PRB parameter set, or '' to use prb.* [read-only]
    prb:
      gamma1: 0.1184   # γ1 = γ4, link fraction (Eq. 16) [read-only]
      k_eta2: 1.8895   # k_η2 = k_η4 (Eq. 17) [read-only]
      k_eta3: 5.6053   # k_η3 (Eq. 17) [read-only]
      k_theta2: 2.0106   # k_θ2 = k_θ4 (Eq. 18) [read-only]
      k_theta3: 5.0667   # k_θ3 (Eq. 18) [read-only]
      # gamma: [0.1184, 0.3816, 0.3816, 0.1184]   # example, not loaded (default []); general or n-link model (from `prb fit`): link fractions γ_i; empty = use the five symmetric parameters above [read-only]
      # k_eta: [1.8895, 5.6053, 1.8895]   # example, not loaded (default []); general or n-link model: k_η of every joint [read-only]
      # k_theta: [2.0106, 5.0667, 2.0106]   # example, not loaded (default []); general or n-link model: k_θ of every joint [read-only]
    length: 0.082   # m; manipulator length L [read-only]
    youngs_modulus: 300000000.0   # Pa; Young's modulus E [read-only]
    second_moment: 6.836e-13   # m^4; second moment of area I [read-only]
    contact_arc_lengths: [0.03, 0.06]   # m; arc length of each fixture from the base (base to tip) [read-only]
    dipole_moment: 0.176   # A m^2; |μ| of the tip magnet (along the tip x axis) [read-only]
    magnet_mass: 0.00152   # kg; tip magnet mass (four 0.38 g rings) [read-only]
    gravity: [0.0, 0.0, -9.81]   # m/s^2; gravity in world [read-only]
    base_pose: [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0]   # m, quaternion; prb_base in world [x,y,z,qx,qy,qz,qw] [read-only]
    shape_points: 25   # poses in prb/shape (at least 25) [read-only]
    solver_tolerance: 1.0e-07   # scaled equilibrium residual (rad; fraction of L); 1e-7 keeps contact forces within 0.1 µN and the shape within 0.01 µm of an exact solve (bench_estimate_path), far below any sensor, at two residual evaluations a warm solve (1e-9: four) [read-only]
    solver_max_iterations: 30   # Newton iterations per solve [read-only]
    dipole_tilt: [0.0, 0.0]   # rad; tilt of the dipole from the tip x axis: rotation about the tip y, then z (from `prb calibrate`) [read-only]
    b_max: 0.02   # T; largest |B| commanded
    max_field_rate: 0.02   # T/s; largest |dB/dt| of the command (0 = unlimited)
    feedback: predictor   # 'predictor' (a Smith predictor: the integral acts on the tip predicted from the measurement and the model's response to the commands since the one actuation_delay earlier), 'integral' (integral of target − measured) or 'none'
    ki: 0.5   # 1/s; integral gain (inverse time constant; 0.5: 2 s, keeps 60° phase margin against ~1 s of latency the predictor does not know; see docs/control.md)
    actuation_delay: 0.0   # s; latency from field_command to the tip's motion ('predictor'; ~0.7 s in the sim)
    delay_spread: 0.0   # s; ± uncertainty of actuation_delay ('predictor': the command in that window that explains the measurement best is taken)
    kp: 0.0   # proportional gain on the tip error (fraction corrected at once)
    stale_timeout: 0.5   # s; a measurement older than this is stale: the field is held
    hold_on_stale: true   # a stale measurement holds the last field (true), or the feed-forward keeps following the target with the feedback frozen (false: for a tracker that delivers sparsely)
    max_hold: 0.0   # s; stop commanding after holding this long (0 = hold indefinitely)
    tolerance: 0.0002   # m; a target the model tip misses by more, or that the measured tip stays farther from while the feedback is blocked (unreachable_after), is reported unreachable
    damping: 0.05   # damping of the least-squares inverse of dtip/dB (fraction of its largest singular value)
    integral_limit: 0.01   # T; largest |integral correction| (half of b_max: more is a wrong model, not a model error)
    unreachable_after: 1.0   # s; feedback blocked (a limit, or the error normal to the reachable surface) this long with the error above tolerance: the target is reported unreachable
    max_dt: 1.0   # s; longest integration interval per measurement (ki × max_dt < 2; 1 s: sparse measurements still integrate at the rate ki, one after a gap corrects at most half its error)
    feedforward: true   # use the inverse-statics feed-forward (false: feedback only)
    target_lead: 0.0   # s; feed-forward lead on the target velocity (the actuation latency: coils, rig, camera)
    adaptive_lead: false   # lead by the predictor's running estimate of the actuation delay (target_lead until there is one)
    velocity_filter: 0.3   # s; time constant of the target velocity estimate
    max_target_speed: 0.02   # m/s; a faster target change is a jump (no lead)
    measurement_topic: tracker/tip_pose   # measured tip pose topic (PoseStamped), e.g. prb/tip_pose [read-only]
    rate: 50.0   # Hz; command rate (keeps the coils' watchdog fed) [read-only]
    publish_force: true   # also publish force_command (the force parameter below) [read-only]
    force_command: [0.0, 0.0, 0.0]   # N; force wanted on the magnet, world (in the model too) [read-only]
    max_latency: 1.0   # s; largest latency (receipt − stamp) credited to a measurement; it is compared with the target of its stamp time [read-only]
    diagnostics_period: 1.0   # s; diagnostics period [read-only]
    registration: none   # 'clamp': register the measured tip against the clamp: the offset of the tracked shape (registration_topic) from the prb_base origin along x, fitted near the clamp and averaged, is subtracted from every measured tip (a tracker's camera calibration error; prb_estimator/core/control/registration.py); 'none': the measurement as it comes [read-only]
    registration_topic: tracker/shape   # the tracked shape (nav_msgs/Path, prb_base) 'clamp' registers from [read-only]
    registration_window: [0.01, 0.03]   # m; arc-length window from the clamp the offset is fitted over (past the tracker's pinned first knot span, within a cubic's reach) [read-only]
    registration_time_constant: 10.0   # s; time constant of the running mean of the per-frame offsets (0: the latest frame) [read-only]
    max_extent: 1.2   # plausibility: a target_tip, measured tip or registration shape point farther from the clamp than this times length, a fixture farther than this times its arc length, is rejected; 0 = not checked [read-only]
    max_stamp_age: 10.0   # s; plausibility: a target_tip or measured tip stamped more than this behind the node's clock is rejected (a zero stamp is not stamped); 0 = not checked [read-only]
    max_stamp_lead: 1.0   # s; plausibility: a target_tip or measured tip stamped more than this ahead of the node's clock is rejected; 0 = not checked [read-only]
