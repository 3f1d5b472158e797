# tip_controller_node parameters (ROS 2 params-file form). SI units; the controller works in
# prb_base, field_command / force_command are in world (base_pose maps one to the other).
tip_controller_node:
  ros__parameters:
    # the measured tip: the tracker (default) or the estimator (prb/tip_pose)
    measurement_topic: tracker/tip_pose
    rate: 50.0                      # Hz, field_command rate (keeps the coils' watchdog fed)
    # feed-forward + feedback
    feedforward: true               # inverse statics of the PRB model
    feedback: predictor             # predictor (Smith predictor + integral: no steady-state error), integral, or none
    ki: 0.5                         # 1/s, integral gain (time constant 2 s; phase margin 60 deg at ~1 s unmodelled latency)
    actuation_delay: 0.0            # s, field_command -> tip motion latency (predictor); ~0.7 in the sim
    delay_spread: 0.0               # s, +- uncertainty of that latency (predictor); ~0.4 in the sim
    kp: 0.0                         # proportional gain on target - measured
    damping: 0.05                   # J+ damping, fraction of the largest singular value
    integral_limit: 0.01            # T, largest integral correction (half of b_max)
    unreachable_after: 1.0          # s, feedback blocked this long with the error above tolerance: "unreachable"
    max_dt: 0.2                     # s, longest integration interval per measurement
    tolerance: 2.0e-4               # m, model miss above which a target is reported unreachable
    target_lead: 0.0                # s, feed-forward lead on the target velocity (~ the actuation latency)
    adaptive_lead: false            # true: lead by the predictor's running estimate of that latency
    velocity_filter: 0.3            # s, target velocity estimate time constant
    max_target_speed: 0.02          # m/s, a faster target change is a jump (no lead)
    max_latency: 1.0                # s, largest measurement latency credited (error vs the target of its stamp)
    # limits and safety
    b_max: 0.02                     # T, |B| limit
    max_field_rate: 0.02            # T/s
    stale_timeout: 0.5              # s: older measurement -> hold the last field
    max_hold: 0.0                   # s: stop commanding after holding this long (0 = hold)
    publish_force: true             # force_command below (zero: the coils cancel the gradient force)
    force_command: [0.0, 0.0, 0.0]  # N, world
    diagnostics_period: 1.0         # s
    # the manipulator model (same meaning as estimator_node's parameters)
    prb_set: table1                 # Table 1 (FEA fit) matches a Kirchhoff rod (and the simulated lab) to ~0.2 mm
    length: 0.082                   # m
    youngs_modulus: 300.0e+6        # Pa
    second_moment: 6.836e-13        # m^4
    contact_arc_lengths: [0.030, 0.060]   # m; [] for a free manipulator (no fixtures)
    dipole_moment: 0.176            # A m^2
    magnet_mass: 1.52e-3            # kg
    gravity: [0.0, 0.0, -9.81]      # m/s^2, world
    base_pose: [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0]   # prb_base in world [x,y,z,qx,qy,qz,qw]
    solver_tolerance: 1.0e-9
    solver_max_iterations: 30
