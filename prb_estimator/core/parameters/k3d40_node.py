"""Declare k3d40_node's parameters."""
from __future__ import annotations

from prb_estimator.core.gsv8 import protocol as gsv8
from prb_estimator.core.gsv8.force import check_calibration, check_channels
from prb_estimator.core.parameters.schema import START_ACTIVE, NodeSchema, Param

# uncalibrated: the nominal sensitivity of a 10 N K3D40 on the diagonal, no cross-talk; a rig
# sets the matrix of the sensor's test report
DEFAULT_C = [16.5, 0.0, 0.0, 0.0, 16.5, 0.0, 0.0, 0.0, 16.5]

PARAMS = [
    Param('port', '/dev/ttyACM0', 'serial port of the GSV-8 (USB CDC, or a stable '
          '/dev/serial/by-id/ link)', read_only=True),
    Param('baudrate', 115200, 'baud rate (ignored on USB; 115200 on the UART variant)',
          (1200, 4000000), read_only=True),
    Param('calibration_matrix', DEFAULT_C, 'C, N per mV/V, nine values row-major: F = C u',
          (-1e5, 1e5), size=9, unit='N/(mV/V)'),
    Param('channels', [1, 2, 3], 'amplifier channels (1..8) of the x, y, z bridges, in the order '
          'of u', (1, 8), read_only=True, size=3),
    Param('frame_id', 'k3d40', 'frame of the published force (the sensor frame)'),
    Param('tare_seconds', 1.0, 'the tare service averages the forces of this many seconds',
          (0.01, 600.0), unit='s'),
    Param('filter_cutoff_hz', 0.0, 'first-order low-pass cutoff (0 = off)', (0.0, 1e5), unit='Hz'),
    Param('publish_rate', 0.0, 'publish rate (0 = every device frame; else block means)',
          (0.0, 1e5), unit='Hz'),
    Param('drop_saturated', True, 'do not publish frames flagged as input saturation'),
    Param('input_range_mvv', gsv8.DEFAULT_INPUT_RANGE, 'amplifier input range: decodes integer '
          'frames; values beyond 1.05 x range (+5 %) are corrupted frames', (1e-3, 100.0),
          read_only=True, unit='mV/V'),
    Param('corruption_error_fraction', 0.01, 'diagnostics ERROR when more than this fraction of '
          'the frames of a period is corrupted (resyncs, CRC errors, implausible values)',
          (0.0, 1.0)),
    Param('confirm_tolerance_n', 0.0, "publish a frame only when the next frame's force is within "
          'this of it (one frame of delay; for links without checksum: a lone corrupted frame '
          'further off is dropped; 0 = off)', (0.0, 1e4), unit='N'),
    Param('rate_tolerance', 0.1, 'diagnostics WARN when the measured frame rate differs from the '
          'configured (or device-reported) rate by more than this fraction', (0.001, 10.0)),
    Param('data_rate', 0.0, 'device data rate to set (0 = leave as is)', (0.0, 48000.0),
          read_only=True, unit='frames/s'),
    Param('data_type', '', "device data type to set ('' = leave)", read_only=True,
          choices=('', 'int16', 'int24', 'float32')),
    Param('tx_channels', 0, 'number of channels the device sends, 2..8 (0 = leave)', (0, 8),
          read_only=True),
    Param('request_checksum', False, 'send requests with CRC-8 (firmware >= 1.56)',
          read_only=True),
    Param('reconnect_interval', 0.2, 'time between attempts to reopen the port', (0.01, 60.0),
          read_only=True, unit='s'),
    Param('data_timeout', 1.0, 'reconnect after this long without data', (0.05, 600.0),
          read_only=True, unit='s'),
    Param('command_timeout', 0.3, 'time to wait for an answer to a command', (0.01, 10.0),
          read_only=True, unit='s'),
    Param('diagnostics_period', 1.0, 'time between /diagnostics messages', (0.05, 60.0),
          read_only=True, unit='s'),
    START_ACTIVE,
]


def check_device(v: dict) -> None:
    """Check the port, frame, calibration matrix, channels and transmitted channels together."""
    if not v['port'].strip():
        raise ValueError('port must name the serial device (e.g. /dev/ttyACM0)')
    if not v['frame_id'].strip():
        raise ValueError('frame_id must not be empty')
    check_calibration(v['calibration_matrix'])
    check_channels(v['channels'])
    tx = int(v['tx_channels'])
    if tx == 1:
        raise ValueError('tx_channels must be 0 (leave) or 2..8')
    if tx and tx < max(v['channels']):
        raise ValueError(f'tx_channels={tx} would not send channel {max(v["channels"])} named '
                         'in channels')


SCHEMA = NodeSchema('k3d40_node', PARAMS, checks=[check_device], config='k3d40.yaml',
                    logged=('port', 'calibration_matrix', 'channels', 'frame_id',
                            'input_range_mvv'), header="""\
k3d40_node: K3D40 three-axis force sensor on a GSV-8 amplifier. Run one node per sensor in its
own namespace, e.g.
  ros2 run prb_estimator k3d40_node --ros-args -r __ns:=/fixture_1 \\
    --params-file config/k3d40.yaml --params-file sensor_1.yaml
where sensor_1.yaml sets the port and the calibration_matrix of the sensor's test report: the
default matrix is uncalibrated (nominal sensitivity, no cross-talk; diagnostics say so). Device
settings (data_rate, data_type, tx_channels) are applied on connect only when set and different
from what the device reports (0 / '' = leave the device as it is).""")
