# k3d40_node: K3D40 three-axis force sensor on a GSV-8 amplifier. Run one node per sensor in its
# own namespace, e.g.
#   ros2 run prb_estimator k3d40_node --ros-args -r __ns:=/fixture_1 \
#     --params-file config/k3d40.yaml --params-file sensor_1.yaml
# where sensor_1.yaml sets the port and the calibration_matrix of the sensor's test report: the
# default matrix is uncalibrated (nominal sensitivity, no cross-talk; diagnostics say so). Device
# settings (data_rate, data_type, tx_channels) are applied on connect only when set and different
# from what the device reports (0 / '' = leave the device as it is).
# GENERATED from prb_estimator/core/parameters/k3d40_node.py by `prb params --write`: edit the schema, not this file.
# SI units. Applies in any namespace (`/**/k3d40_node`). A commented
# `# name: value   # example` line is not loaded: the default applies.
/**/k3d40_node:
  ros__parameters:
    port: /dev/ttyACM0   # serial port of the GSV-8 (USB CDC, or a stable /dev/serial/by-id/ link) [read-only]
    baudrate: 115200   # baud rate (ignored on USB; 115200 on the UART variant) [read-only]
    calibration_matrix: [16.5, 0.0, 0.0, 0.0, 16.5, 0.0, 0.0, 0.0, 16.5]   # N/(mV/V); C, N per mV/V, nine values row-major: F = C u
    channels: [1, 2, 3]   # amplifier channels (1..8) of the x, y, z bridges, in the order of u [read-only]
    frame_id: k3d40   # frame of the published force (the sensor frame)
    tare_seconds: 1.0   # s; the tare service averages the forces of this many seconds
    filter_cutoff_hz: 0.0   # Hz; first-order low-pass cutoff (0 = off)
    publish_rate: 0.0   # Hz; publish rate (0 = every device frame; else block means)
    drop_saturated: true   # do not publish frames flagged as input saturation
    input_range_mvv: 3.5   # mV/V; amplifier input range: decodes integer frames; values beyond 1.05 x range (+5 %) are corrupted frames [read-only]
    corruption_error_fraction: 0.01   # diagnostics ERROR when more than this fraction of the frames of a period is corrupted (resyncs, CRC errors, implausible values)
    confirm_tolerance_n: 0.0   # N; publish a frame only when the next frame's force is within this of it (one frame of delay; for links without checksum: a lone corrupted frame further off is dropped; 0 = off)
    rate_tolerance: 0.1   # diagnostics WARN when the measured frame rate differs from the configured (or device-reported) rate by more than this fraction
    data_rate: 0.0   # frames/s; device data rate to set (0 = leave as is) [read-only]
    data_type: ''   # device data type to set ('' = leave) [read-only]
    tx_channels: 0   # number of channels the device sends, 2..8 (0 = leave) [read-only]
    request_checksum: false   # send requests with CRC-8 (firmware >= 1.56) [read-only]
    reconnect_interval: 0.2   # s; time between attempts to reopen the port [read-only]
    data_timeout: 1.0   # s; reconnect after this long without data [read-only]
    command_timeout: 0.3   # s; time to wait for an answer to a command [read-only]
    diagnostics_period: 1.0   # s; time between /diagnostics messages [read-only]
    start_active: true   # configure and activate at start (standalone and demo convenience); false: stay unconfigured until a lifecycle manager or `ros2 lifecycle set` brings the node up (recommended on a real rig) [read-only]
