# k3d40_node: K3D40 three-axis force sensor on a GSV-8 amplifier.
# Run one node per sensor in its own namespace, e.g.
#   ros2 run prb_estimator k3d40_node --ros-args -r __ns:=/fixture_1 --params-file config/k3d40.yaml
# Write every number of a float parameter with a decimal point (ROS types a bare 16 as integer).
k3d40_node:
  ros__parameters:
    port: /dev/ttyACM0            # USB CDC port (better: a /dev/serial/by-id/... path)
    baudrate: 115200              # ignored on USB
    # C from the sensor's test report, N per mV/V, row-major: F = C u (example: 10 N K3D40)
    calibration_matrix: [16.52,  0.21, -0.34,
                         -0.18, 16.47,  0.27,
                          0.41, -0.15, 16.58]
    channels: [1, 2, 3]           # amplifier channels of the x, y, z bridges
    frame_id: k3d40
    tare_seconds: 1.0             # tare service: mean force over this many seconds, subtracted after
    filter_cutoff_hz: 0.0         # first-order low-pass, 0 = off
    publish_rate: 0.0             # 0 = publish every device frame; else means over 1/rate s
    drop_saturated: true          # frames flagged as input saturation are not published
    input_range_mvv: 3.5          # amplifier input range, mV/V (5 V bridge): decodes int16/int24 frames;
                                  # values beyond 1.05 x range (+5 %) are corrupted frames, never forces
    corruption_error_fraction: 0.01   # diagnostics ERROR above this fraction of corrupted frames
    rate_tolerance: 0.1           # diagnostics WARN when the frame rate is off the configured one by more
    # Device settings, applied on connect only when set and different from what the device
    # reports (0 / '' = leave the device as it is):
    data_rate: 0.0                # frames/s (device default 10; float32 up to 12000)
    data_type: ''                 # 'int16' | 'int24' | 'float32'
    tx_channels: 0                # channels sent, 2..8 (must include those in `channels`)
    request_checksum: false       # CRC-8 on requests (firmware >= 1.56)
    reconnect_interval: 0.2       # s between attempts to reopen the port
    data_timeout: 1.0             # s without data before reconnecting
    command_timeout: 0.3          # s to wait for a command's answer
    diagnostics_period: 1.0       # s
