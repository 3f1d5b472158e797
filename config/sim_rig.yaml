# sim_rig_node: the simulated lab (reference rod, coils, cameras, emulated GSV-8 sensors).
# GENERATED from prb_estimator/parameters/sim_rig_node.py by `python -m prb_estimator.parameters --write`: edit the schema, not this file.
# SI units. Applies in any namespace (`/**/sim_rig_node`).
/**/sim_rig_node:
  ros__parameters:
    length: 0.082   # m; manipulator length [read-only]
    youngs_modulus: 300000000.0   # Pa; Young's modulus [read-only]
    second_moment: 6.836e-13   # m^4; second moment of area [read-only]
    poisson: 0.4   # Poisson's ratio (torsion stiffness) [read-only]
    contact_arc_lengths: [0.03, 0.06]   # m; fixture arc lengths [read-only]
    fixture_offsets: [0.0, 0.0, 0.0, 0.0, 0.0, 0.0]   # m; lateral shift of each fixture from where the rod rests at zero field (3 per fixture) [read-only]
    dipole_moment: 0.176   # A m^2; |μ| of the tip magnet [read-only]
    magnet_mass: 0.00152   # kg; tip magnet mass [read-only]
    gravity: [0.0, 0.0, -9.81]   # m/s^2; gravity in world [read-only]
    base_pose: [-0.08, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0]   # prb_base in world [x,y,z,qx,qy,qz,qw] [read-only]
    rod_steps: 16   # RK4 steps of the reference rod [read-only]
    coil_config: ''   # coil layout YAML; '' = config/coils.yaml [read-only]
    camera_config: ''   # camera params file; '' = config/stereo_tracker.yaml [read-only]
    camera_rate: 15.0   # Hz; rendered camera frames per second [read-only]
    image_noise: 2.0   # camera noise, grey levels
    image_blur: 0.6   # px; camera blur
    sensor_rate: 100.0   # Hz; GSV-8 frames per second per sensor [read-only]
    sensor_noise: 0.002   # N; force-sensor noise (standard deviation per axis) [read-only]
    sensor_offset: 0.02   # N; force-sensor zero offset scale (tare removes it) [read-only]
    sensor_crosstalk: 0.005   # force-sensor crosstalk, fraction of the other axes [read-only]
    pty_dir: /tmp/prb_sim   # folder for the emulated GSV-8 links fixture_<i> (symlinks to the ptys) [read-only]
    seed: 1   # random seed of the sensor and image noise [read-only]
    diagnostics_period: 1.0   # s; diagnostics period [read-only]
