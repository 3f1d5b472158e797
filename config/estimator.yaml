# estimator_node parameters. The catheter of the paper's Sec. 4.3: 82 mm PEBAX tube (OD 2 mm,
# ID 1.2 mm), two fixtures, four ring magnets at the tip.
# GENERATED from prb_estimator/core/parameters/estimator_node.py by `prb params --write`: edit the schema, not this file.
# SI units. Applies in any namespace (`/**/estimator_node`). A commented
# `# name: value   # example` line is not loaded: the default applies.
/**/estimator_node:
  ros__parameters:
    prb_set: table3   # named PRB parameter set, or '' to use prb.*
    prb:
      gamma1: 0.1184   # γ1 = γ4, link fraction (Eq. 16)
      k_eta2: 1.8895   # k_η2 = k_η4 (Eq. 17)
      k_eta3: 5.6053   # k_η3 (Eq. 17)
      k_theta2: 2.0106   # k_θ2 = k_θ4 (Eq. 18)
      k_theta3: 5.0667   # k_θ3 (Eq. 18)
      # gamma: [0.1184, 0.3816, 0.3816, 0.1184]   # example, not loaded (default []); general or n-link model (from `prb fit`): link fractions γ_i; empty = use the five symmetric parameters above
      # k_eta: [1.8895, 5.6053, 1.8895]   # example, not loaded (default []); general or n-link model: k_η of every joint
      # k_theta: [2.0106, 5.0667, 2.0106]   # example, not loaded (default []); general or n-link model: k_θ of every joint
    length: 0.082   # m; manipulator length L
    youngs_modulus: 300000000.0   # Pa; Young's modulus E
    second_moment: 6.836e-13   # m^4; second moment of area I
    contact_arc_lengths: [0.03, 0.06]   # m; arc length of each fixture from the base (base to tip)
    dipole_moment: 0.176   # A m^2; |μ| of the tip magnet (along the tip x axis)
    magnet_mass: 0.00152   # kg; tip magnet mass (four 0.38 g rings)
    magnet_length: 0.0   # m; beyond the paper: the magnet a rigid body of this length over the end of the tube (the PRB models the flexible L − magnet_length; the magnet's force and weight at its centre; field and gradient taken as measured at the tube end); 0 = the paper's point magnet (the catheter: 0.008 m)
    tube_linear_density: 0.0   # kg/m; beyond the paper: the tube's own weight per length, as link weights; 0 = none, as in the paper (the catheter: 0.00203 kg/m)
    gravity: [0.0, 0.0, -9.81]   # m/s^2; gravity in world
    base_pose: [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0]   # m, quaternion; prb_base in world [x,y,z,qx,qy,qz,qw]
    field_timeout: 0.5   # s; a field older than this is stale in diagnostics
    shape_points: 25   # poses in prb/shape (at least 25)
    solver_tolerance: 1.0e-07   # scaled equilibrium residual (rad; fraction of L); 1e-7 keeps contact forces within 0.1 µN and the shape within 0.01 µm of an exact solve (bench_estimate_path), far below any sensor, at two residual evaluations a warm solve (1e-9: four)
    solver_max_iterations: 30   # Newton iterations per solve
    solver_time_budget: 0.5   # s; wall time one estimate may take (a cold solve takes milliseconds); then it is given up (solver_budget_exceeded on /diagnostics, nothing published) and the next field is taken; 0 = no limit
    marker_force_scale: 0.1   # m/N; force arrow length in markers
    marker_rate: 30.0   # Hz; prb/markers at most this often, by field stamp (a display needs no more; every other output has the field rate); 0 = with every estimate
    diagnostics_period: 1.0   # s; diagnostics publish period [read-only]
    mode: constraints   # 'constraints': fixture positions from `constraints`; 'tracked_shape': contact forces fitted to tracker/shape (fixture positions unknown); 'fused': one weighted least-squares (MAP) problem over joints, contact forces and fixture positions with constraints (constraint_sigma), tracker/shape (shape_sigma), field and gradient; publishes force covariances [read-only]
    max_contacts: 0   # contacts of unknown location: with mode tracked_shape, find up to this many contacts anywhere along the tube in each tracked shape (beside the known ones at contact_arc_lengths), tracked over time, on prb/found_<i>/* (i = 1..this); 0 = off [read-only]
    contact_search:
      false_alarm: 0.0001   # max_contacts: false-alarm probability of each contact added: it must lower the shape χ² by more than χ²₃⁻¹(1 − this) (21.1 at 1e-4); also the level of each search's goodness-of-fit test (diagnostics contact_search_chi2_limit)
      segments: 4   # max_contacts: PRB segments of the chain, equal, independent of where the contacts are [read-only]
      force_prior_sigma: 0.2   # N; max_contacts: weak prior 1-sigma of each found contact's lateral force components
      unresolved_force_sigma: 0.01   # N; max_contacts: prior 1-sigma of the lateral force of one more contact the count may not have resolved, anywhere at least min_separation from those found: their stated covariances include the load it would shift onto them (of the order of the contact forces expected); 0 = not included
      min_separation: 0.008   # m; max_contacts: least arc length between two contacts
      arc_shift_sigma: 0.001   # m; max_contacts: prior sigma of a common shift of the tracked points' arc lengths (where the tracked curve starts); 0 = none
      arc_length_rate: 0.002   # m/sqrt(s); max_contacts: process model: how fast a contact may slide (random walk)
      force_rate: 0.002   # N/sqrt(s); max_contacts: process model: how fast a contact force may change (random walk)
      load_following: 1.0   # max_contacts: process model: a contact force follows the magnetic load: when the field and gradient change by a relative r between two tracked shapes, its process noise grows by (load_following r |F|)^2 per axis; 0 = the random walk alone
      gate: 3.0   # max_contacts: a detection belongs to a track within this many sigmas of its predicted arc length
      confirm_frames: 2   # max_contacts: consecutive tracked shapes a contact must be found in before its onset is reported
      release_frames: 2   # max_contacts: consecutive tracked shapes without it after which a contact is released
    constraint_sigma: 0.0002   # m; fused mode: sigma of each measured fixture position (held directions); 0 = exact
    shape_sigma: 0.0001   # m; fused mode and max_contacts: sigma of each tracked shape point
    shape_point_spacing: 0.006   # m; fused mode and max_contacts: arc length over which the tracked shape's point errors are independent (the stereo tracker's knot_spacing: its curve is a spline with knots that far apart); points closer than that share one point's information, each weighted by sqrt(min(1, their spacing / shape_point_spacing)); 0 = every point independent
    shape_offset_sigma: 0.0005   # m; fused mode and max_contacts: prior sigma of an unknown rigid offset of the tracked shape (camera calibration error); 0 = none
    shape_rotation_sigma: 0.0   # rad; fused mode and max_contacts: prior sigma of an unknown small rotation of the tracked shape about the base; 0 = none (against the rod it trades with the PRB error near the clamp)
    tracked_shape_offset: [0.0, 0.0, 0.0]   # m; fused mode and max_contacts: offset added to every tracked point (camera registration, from `prb calibrate`)
    # constraint_offsets: [0.0, 0.0, 0.0, 0.0, 0.0, 0.0]   # example, not loaded (default []); m; fused mode: correction (m, prb_base, 3 values per fixture) added to each measured fixture position (where the fixtures are, from `prb calibrate`); [] = none
    field_sigma: 0.02   # fused mode: relative 1-sigma error of the field and gradient (coil model, |μ|): the prior of the field gain with session_scales, else in the force covariance only
    stiffness_sigma: 0.03   # fused mode: relative 1-sigma error of EI (after calibration): the prior of the stiffness error with session_scales, else in the force covariance only
    session_scales: true   # fused mode: estimate the stiffness error ε (EI → (1 + ε) EI) and the field gain γ (field and gradient → (1 + γ) times) as unknowns with the priors stiffness_sigma and field_sigma, carried from tracked shape to tracked shape (on /diagnostics; ~/reset_session_scales starts them again); off with a calibration_covariance (the calibration holds both); false = in the covariance only
    session_scale_drift: 0.01   # 1/sqrt(s); fused mode: how fast the carried scales may change: their prior widens by this (relative) per square root of a second between tracked shapes
    fixture_friction: 0.2   # fused mode: friction coefficient μ_f of the fixtures: an axial reaction F_x along each fixture's free axis, |F_x| ≤ μ_f |F_lateral| (a prior, 2σ at the cone's edge); 0 = the fixtures slide freely along x
    contact_force_sigma: 0.025   # N; fused mode: prior 1-sigma of each contact force component, about the contact forces expected (it bounds the opposing swings of close fixtures); 1 N = practically none
    # calibration_covariance: [0.0009, 0.0, 0.0, 0.0, 0.0, 0.0, 1.2e-05, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0001, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0001, 0.0, 0.0, 0.0, 0.0, 0.0, 5.8e-09]   # example, not loaded (default []); fused mode: covariance (5×5 row-major, 25 values) of the calibrated (relative EI, |μ| A m², tilt_y rad, tilt_z rad, magnet mass kg) from `prb calibrate`, in the force covariance (replaces stiffness_sigma); [] = not used
    dipole_tilt: [0.0, 0.0]   # rad; tilt of the dipole from the tip x axis: rotation about the tip y, then z (from `prb calibrate`)
    tracked_shape_timeout: 0.5   # s; tracked_shape mode: a measured shape older than this is not used
    max_field: 0.1   # T; plausibility: largest |field| taken (the coils make at most about 35 mT at the magnet); 0 = not checked
    max_gradient: 5.0   # T/m; plausibility: largest field_gradient (its largest singular value) taken (the coils make at most about 1.5 T/m); 0 = not checked
    max_extent: 1.2   # plausibility: no tracked point, and no polyline through them, farther from the clamp than this times length; no fixture farther than this times its arc length (across its free axis the arc length itself is the limit); 0 = not checked
    max_shape_deviation: 50.0   # plausibility: largest RMS distance of a tracked shape from the current estimate, in units of sqrt(shape_sigma² + shape_offset_sigma²); 0 = not checked
    max_shape_points: 2000   # plausibility: most points a tracked shape may have (counted before they are read); 0 = not checked
    max_stamp_age: 10.0   # s; plausibility: a field or tracked shape stamped more than this behind the node's clock (sim time with use_sim_time; a bag's log time in `prb bag replay`) is rejected; 0 = not checked
    max_stamp_lead: 1.0   # s; plausibility: a field or tracked shape stamped more than this ahead of the node's clock (sim time with use_sim_time; a bag's log time in `prb bag replay`) is rejected; 0 = not checked
