"""Declare coil_field_node's parameters."""
from __future__ import annotations

from prb_estimator.core import input_limits as lim
from prb_estimator.core.model import catheter
from prb_estimator.core.parameters.schema import (START_ACTIVE, NodeSchema, Param,
                                                  stamp_window_params)

PARAMS = [
    Param('coil_config', '', "coil layout YAML (see config/coils.yaml); '' = the packaged default",
          read_only=True),
    Param('field_map', '', 'calibrated per-ampere field map (.npz, see '
          "FieldMapCoilModel.load_npz); '' = point-dipole model of coil_config", read_only=True),
    Param('field_map_method', 'cubic', 'interpolation of the field map (cubic: C1 Catmull-Rom)',
          read_only=True, choices=('cubic', 'linear')),
    Param('coil_names', [], "order of the coils in coil_currents (a permutation of the model's "
          "coil names; [] = the model's order)", read_only=True, type='string[]',
          example=[f'coil_{k}' for k in range(1, 7)]),
    Param('max_current', 20.0, 'largest |current| per coil: one value, or one per coil in '
          "coil_names order; never above the coil config's rating", (1e-9, 1e6), read_only=True,
          unit='A', type='number'),
    Param('max_current_rate', 200.0, 'largest change of any coil current (0 = unlimited)',
          (0.0, 1e6), read_only=True, unit='A/s'),
    Param('publish_rate', 100.0, 'rate of coil_currents / field / field_gradient and of the '
          'watchdog', (1.0, 2000.0), read_only=True, unit='Hz'),
    Param('command_timeout', 0.5, 'currents go to zero when no field_command arrived for this '
          'long', (0.001, 3600.0), read_only=True, unit='s'),
    Param('magnet_position', [0.0, 0.0, 0.0], 'magnet position in world until a tip_pose arrives',
          (-10.0, 10.0), read_only=True, unit='m', size=3),
    Param('dipole_direction', [1.0, 0.0, 0.0], 'dipole direction in world until a tip_pose '
          'arrives', (-1e3, 1e3), read_only=True, size=3),
    Param('tip_pose_deadband', 0.0, 'a tip_pose moves the magnet the currents aim at only once it '
          'is this far from the one in use (or turned by tip_direction_deadband): tracker noise '
          'does not make the currents chatter (0 = every pose)', (0.0, 0.01), unit='m'),
    Param('tip_direction_deadband', 0.0, 'the same for the dipole direction (0 = every pose)',
          (0.0, 0.5), unit='rad'),
    Param('tip_pose_gain', 1.0, 'fraction of the way the magnet pose the currents aim at moves '
          'towards each tip_pose beyond the deadbands (1 = all the way); below 1 damps the aim '
          'loop, which a zero-force command on a freely swinging tube makes unstable '
          '(prb_estimator.core.coils.aim)', (0.01, 1.0)),
    Param('dipole_moment', catheter.DIPOLE_MOMENT, '|μ| of the tip magnet (paper Sec. 4.1)',
          (1e-9, 1e3), read_only=True, unit='A m^2'),
    Param('base_pose', [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0], 'pose of prb_base in world [x, y, z, '
          'qx, qy, qz, qw] (for tip_pose in prb_base)', (-10.0, 10.0), read_only=True, size=7),
    Param('field_scale', 0.01, 'field row scale of the stacked inverse', (1e-9, 10.0),
          read_only=True, unit='T'),
    Param('force_scale', 0.01, 'force row scale of the stacked inverse', (1e-9, 100.0),
          read_only=True, unit='N'),
    Param('max_condition', 1000.0, 'Tikhonov damping above this condition number', (1.0, 1e12),
          read_only=True),
    Param('start_enabled', False, 'enable at start (default: wait for the enable service)',
          read_only=True),
    Param('require_heartbeat', False, 'currents only while `heartbeat` (std_msgs/Header, newer '
          'stamp each) arrives within heartbeat_timeout, like a foot pedal', read_only=True),
    Param('heartbeat_timeout', 0.25, 'with require_heartbeat: currents go to zero when no '
          'heartbeat arrived for this long', (0.001, 60.0), read_only=True, unit='s'),
    Param('heartbeat_window', 2.0, 'with require_heartbeat: a heartbeat counts only when its '
          'stamp lies within this long of the node clock (either way), so one stamped far in the '
          'future or past cannot lock out the later ones; it also bounds the clock offset allowed '
          'between the sender and the node', (0.01, 3600.0), read_only=True, unit='s'),
    Param('diagnostics_period', 1.0, 'time between /diagnostics messages', (0.05, 60.0),
          read_only=True, unit='s'),
    # plausibility limits (prb_estimator.core.input_limits): an input beyond them is rejected
    # with its reason on /diagnostics, no current comes from it
    Param('max_field_command', lim.MAX_FIELD_COMMAND, 'plausibility: largest |field_command| '
          'taken (the coils make at most about 35 mT at the magnet); 0 = not checked',
          (0.0, 100.0), read_only=True, unit='T'),
    Param('max_force_command', lim.MAX_FORCE_COMMAND, 'plausibility: largest |force_command| '
          'taken (the coils make at most about 0.26 N on the magnet); 0 = not checked',
          (0.0, 1000.0), read_only=True, unit='N'),
    Param('tube_length', catheter.LENGTH, 'length of the tube from the clamp (prb_base origin) to '
          'the magnet, for max_extent', (1e-4, 10.0), read_only=True, unit='m'),
    Param('max_extent', lim.MAX_TIP_EXTENT, 'plausibility: a tip_pose farther from the clamp '
          'than this times tube_length is rejected; 0 = not checked', (0.0, 100.0),
          read_only=True),
    *stamp_window_params('a field_command, force_command or tip_pose'),
    START_ACTIVE,
]


def check_direction(v: dict) -> None:
    """Check that the dipole direction is non-zero and no coil is named twice."""
    if sum(x * x for x in v['dipole_direction']) < 1e-18:
        raise ValueError('parameter dipole_direction must be non-zero')
    names = list(v['coil_names'])
    if len(set(names)) != len(names):
        raise ValueError(f'parameter coil_names {names} names a coil twice')


SCHEMA = NodeSchema('coil_field_node', PARAMS, checks=[check_direction], config='coil_field.yaml',
                    logged=('coil_config', 'field_map', 'coil_names', 'max_current',
                            'max_current_rate', 'command_timeout', 'base_pose', 'start_enabled',
                            'require_heartbeat', 'heartbeat_timeout', 'heartbeat_window'),
                    header="""\
coil_field_node parameters. SI units; frames: world.""")
