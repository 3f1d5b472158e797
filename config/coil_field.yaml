# coil_field_node parameters (ROS 2 params-file format). SI units; frames: world.
coil_field_node:
  ros__parameters:
    coil_config: ''              # coil layout YAML; '' = the packaged config/coils.yaml
    field_map: ''                # calibrated per-ampere field map (.npz); '' = point-dipole model
    field_map_method: cubic      # cubic (C1 Catmull-Rom) or linear
    coil_names: [coil_1, coil_2, coil_3, coil_4, coil_5, coil_6]   # order of coil_currents
    max_current: 20.0            # A, one value or one per coil (coil_names order); <= coil rating
    max_current_rate: 200.0      # A/s on the coil that moves most (0 = unlimited)
    publish_rate: 100.0          # Hz: coil_currents, field, field_gradient and the watchdog
    command_timeout: 0.5         # s without a valid field_command -> currents zero
    magnet_position: [0.0, 0.0, 0.0]     # m, world: used until a tip_pose arrives
    dipole_direction: [1.0, 0.0, 0.0]    # world: used until a tip_pose arrives
    dipole_moment: 0.176         # A m^2, |mu| of the tip magnet (paper Sec. 4.1)
    base_pose: [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0]   # prb_base in world [x,y,z,qx,qy,qz,qw]
    field_scale: 0.01            # T, row scale of the stacked inverse
    force_scale: 0.01            # N, row scale of the stacked inverse
    max_condition: 1000.0        # Tikhonov damping above this condition number
    start_enabled: false         # true: no need to call the enable service
    diagnostics_period: 1.0      # s
