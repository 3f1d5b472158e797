# estimator_node parameters (ROS 2 params-file form). SI units. The catheter of the paper's
# Sec. 4.3: 82 mm PEBAX tube (OD 2 mm, ID 1.2 mm), two fixtures, four ring magnets at the tip.
estimator_node:
  ros__parameters:
    prb_set: table3                 # 'table1', 'table3', or '' to use prb.* below (e.g. from `prb fit`)
    prb:
      gamma1: 0.1184
      k_eta2: 1.8895
      k_eta3: 5.6053
      k_theta2: 2.0106
      k_theta3: 5.0667
    length: 0.082                   # m
    youngs_modulus: 300.0e+6        # Pa (typical PEBAX 63D; not given in the paper)
    second_moment: 6.836e-13        # m^4
    contact_arc_lengths: [0.030, 0.060]   # m from the base, one per fixture
    dipole_moment: 0.176            # A m^2
    magnet_mass: 1.52e-3            # kg (4 x 0.38 g)
    dipole_tilt: [0.0, 0.0]         # rad, dipole axis from the tip x axis (about y, then z; `prb calibrate`)
    constraint_sigma: 2.0e-4        # m, fused mode: sigma of each measured fixture position
    shape_sigma: 1.0e-4             # m, fused mode: sigma of each tracked shape point
    gravity: [0.0, 0.0, -9.81]      # m/s^2 in world
    base_pose: [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0]   # prb_base in world
    field_timeout: 0.5              # s
    shape_points: 25
    solver_tolerance: 1.0e-9
    solver_max_iterations: 30
    marker_force_scale: 0.1         # m per N
    diagnostics_period: 1.0         # s
