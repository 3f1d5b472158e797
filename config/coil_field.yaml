# coil_field_node parameters. SI units; frames: world.
# GENERATED from prb_estimator/core/parameters/coil_field_node.py by `prb params --write`: edit the schema, not this file.
# SI units. Applies in any namespace (`/**/coil_field_node`). A commented
# `# name: value   # example` line is not loaded: the default applies.
/**/coil_field_node:
  ros__parameters:
    coil_config: ''   # coil layout YAML (see config/coils.yaml); '' = the packaged default [read-only]
    field_map: ''   # calibrated per-ampere field map (.npz, see FieldMapCoilModel.load_npz); '' = point-dipole model of coil_config [read-only]
    field_map_method: cubic   # interpolation of the field map (cubic: C1 Catmull-Rom) [read-only]
    # coil_names: [coil_1, coil_2, coil_3, coil_4, coil_5, coil_6]   # example, not loaded (default []); order of the coils in coil_currents (a permutation of the model's coil names; [] = the model's order) [read-only]
    max_current: 20.0   # A; largest |current| per coil: one value, or one per coil in coil_names order; never above the coil config's rating [read-only]
    max_current_rate: 200.0   # A/s; largest change of any coil current (0 = unlimited) [read-only]
    publish_rate: 100.0   # Hz; rate of coil_currents / field / field_gradient and of the watchdog [read-only]
    command_timeout: 0.5   # s; currents go to zero when no field_command arrived for this long [read-only]
    magnet_position: [0.0, 0.0, 0.0]   # m; magnet position in world until a tip_pose arrives [read-only]
    dipole_direction: [1.0, 0.0, 0.0]   # dipole direction in world until a tip_pose arrives [read-only]
    tip_pose_deadband: 0.0   # m; a tip_pose moves the magnet the currents aim at only once it is this far from the one in use (or turned by tip_direction_deadband): tracker noise does not make the currents chatter (0 = every pose)
    tip_direction_deadband: 0.0   # rad; the same for the dipole direction (0 = every pose)
    tip_pose_gain: 1.0   # fraction of the way the magnet pose the currents aim at moves towards each tip_pose beyond the deadbands (1 = all the way); below 1 damps the aim loop, which a zero-force command on a freely swinging tube makes unstable (prb_estimator.core.coils.aim)
    dipole_moment: 0.176   # A m^2; |μ| of the tip magnet (paper Sec. 4.1) [read-only]
    base_pose: [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0]   # pose of prb_base in world [x, y, z, qx, qy, qz, qw] (for tip_pose in prb_base) [read-only]
    field_scale: 0.01   # T; field row scale of the stacked inverse [read-only]
    force_scale: 0.01   # N; force row scale of the stacked inverse [read-only]
    max_condition: 1000.0   # Tikhonov damping above this condition number [read-only]
    start_enabled: false   # enable at start (default: wait for the enable service) [read-only]
    require_heartbeat: false   # currents only while `heartbeat` (std_msgs/Header, newer stamp each) arrives within heartbeat_timeout, like a foot pedal [read-only]
    heartbeat_timeout: 0.25   # s; with require_heartbeat: currents go to zero when no heartbeat arrived for this long [read-only]
    heartbeat_window: 2.0   # s; with require_heartbeat: a heartbeat counts only when its stamp lies within this long of the node clock (either way), so one stamped far in the future or past cannot lock out the later ones; it also bounds the clock offset allowed between the sender and the node [read-only]
    diagnostics_period: 1.0   # s; time between /diagnostics messages [read-only]
    max_field_command: 0.1   # T; plausibility: largest |field_command| taken (the coils make at most about 35 mT at the magnet); 0 = not checked [read-only]
    max_force_command: 1.0   # N; plausibility: largest |force_command| taken (the coils make at most about 0.26 N on the magnet); 0 = not checked [read-only]
    tube_length: 0.082   # m; length of the tube from the clamp (prb_base origin) to the magnet, for max_extent [read-only]
    max_extent: 1.2   # plausibility: a tip_pose farther from the clamp than this times tube_length is rejected; 0 = not checked [read-only]
    max_stamp_age: 10.0   # s; plausibility: a field_command, force_command or tip_pose stamped more than this behind the node's clock is rejected (a zero stamp is not stamped); 0 = not checked [read-only]
    max_stamp_lead: 1.0   # s; plausibility: a field_command, force_command or tip_pose stamped more than this ahead of the node's clock is rejected; 0 = not checked [read-only]
    start_active: true   # configure and activate at start (standalone and demo convenience); false: stay unconfigured until a lifecycle manager or `ros2 lifecycle set` brings the node up (recommended on a real rig) [read-only]
