"""
Declare tip_controller_node's parameters.

The manipulator model (estimator_node's model parameters, read-only here), the controller gains
(live) and the node's own settings.
"""
from __future__ import annotations

from prb_estimator.core import input_limits as lim
from prb_estimator.core.parameters import estimator_node as est
from prb_estimator.core.parameters.schema import NodeSchema, Param, stamp_window_params

# the manipulator model: the estimator's parameters (same names, ranges, meaning), fixed at start
MODEL = est.SCHEMA.subset([n for n in est.SCHEMA.names if n not in est.NOT_MODEL | est.ESTIMATION],
                          read_only=True)

# controller settings: change at run time (ros2 param set)
GAINS = [
    Param('b_max', 0.02, 'largest |B| commanded', (1e-6, 1.0), unit='T'),
    Param('max_field_rate', 0.02, 'largest |dB/dt| of the command (0 = unlimited)', (0.0, 100.0),
          unit='T/s'),
    Param('feedback', 'predictor', "'predictor' (a Smith predictor: the integral acts on the tip "
          "predicted from the measurement and the model's response to the commands since the one "
          "actuation_delay earlier), 'integral' (integral of target − measured) or 'none'",
          choices=('predictor', 'integral', 'none')),
    Param('ki', 0.5, 'integral gain (inverse time constant; 0.5: 2 s, keeps 60° phase margin '
          'against ~1 s of latency the predictor does not know; see docs/control.md)',
          (0.0, 100.0), unit='1/s'),
    Param('actuation_delay', 0.0, "latency from field_command to the tip's motion ('predictor'; "
          '~0.7 s in the sim)', (0.0, 10.0), unit='s'),
    Param('delay_spread', 0.0, "± uncertainty of actuation_delay ('predictor': the command in "
          'that window that explains the measurement best is taken)', (0.0, 10.0), unit='s'),
    Param('kp', 0.0, 'proportional gain on the tip error (fraction corrected at once)',
          (0.0, 10.0)),
    Param('stale_timeout', 0.5, 'a measurement older than this is stale: the field is held',
          (1e-3, 3600.0), unit='s'),
    Param('hold_on_stale', True, 'a stale measurement holds the last field (true), or the '
          'feed-forward keeps following the target with the feedback frozen (false: for a '
          'tracker that delivers sparsely)'),
    Param('max_hold', 0.0, 'stop commanding after holding this long (0 = hold indefinitely)',
          (0.0, 1e6), unit='s'),
    Param('tolerance', 2e-4, 'a target the model tip misses by more, or that the measured tip '
          'stays farther from while the feedback is blocked (unreachable_after), is reported '
          'unreachable', (1e-7, 1.0), unit='m'),
    Param('damping', 0.05, 'damping of the least-squares inverse of dtip/dB (fraction of its '
          'largest singular value)', (0.0, 10.0)),
    Param('integral_limit', 0.01, 'largest |integral correction| (half of b_max: more is a wrong '
          'model, not a model error)', (0.0, 1.0), unit='T'),
    Param('unreachable_after', 1.0, 'feedback blocked (a limit, or the error normal to the '
          'reachable surface) this long with the error above tolerance: the target is reported '
          'unreachable', (0.0, 3600.0), unit='s'),
    Param('max_dt', 1.0, 'longest integration interval per measurement (ki × max_dt < 2; 1 s: '
          'sparse measurements still integrate at the rate ki, one after a gap corrects at most '
          'half its error)', (1e-3, 10.0), unit='s'),
    Param('feedforward', True, 'use the inverse-statics feed-forward (false: feedback only)'),
    Param('target_lead', 0.0, 'feed-forward lead on the target velocity (the actuation latency: '
          'coils, rig, camera)', (0.0, 10.0), unit='s'),
    Param('adaptive_lead', False, "lead by the predictor's running estimate of the actuation "
          'delay (target_lead until there is one)'),
    Param('velocity_filter', 0.3, 'time constant of the target velocity estimate', (0.0, 100.0),
          unit='s'),
    Param('max_target_speed', 0.02, 'a faster target change is a jump (no lead)', (0.0, 10.0),
          unit='m/s'),
]
NODE = [
    Param('measurement_topic', 'tracker/tip_pose', 'measured tip pose topic (PoseStamped), e.g. '
          'prb/tip_pose', read_only=True),
    Param('rate', 50.0, "command rate (keeps the coils' watchdog fed)", (0.5, 1000.0),
          read_only=True, unit='Hz'),
    Param('publish_force', True, 'also publish force_command (the force parameter below)',
          read_only=True),
    Param('force_command', [0.0, 0.0, 0.0], 'force wanted on the magnet, world (in the model too)',
          (-1.0, 1.0), read_only=True, unit='N', size=3),
    Param('max_latency', 1.0, 'largest latency (receipt − stamp) credited to a measurement; it is '
          'compared with the target of its stamp time', (0.0, 60.0), read_only=True, unit='s'),
    Param('diagnostics_period', 1.0, 'diagnostics period', (0.01, 60.0), read_only=True, unit='s'),
    Param('registration', 'none', "'clamp': register the measured tip against the clamp: the "
          'offset of the tracked shape (registration_topic) from the prb_base origin along x, '
          'fitted near the clamp and averaged, is subtracted from every measured tip (a '
          "tracker's camera calibration error; prb_estimator/core/control/registration.py); "
          "'none': the measurement as it comes", choices=('none', 'clamp'), read_only=True),
    Param('registration_topic', 'tracker/shape', 'the tracked shape (nav_msgs/Path, prb_base) '
          "'clamp' registers from", read_only=True),
    Param('registration_window', [0.010, 0.030], 'arc-length window from the clamp the offset is '
          "fitted over (past the tracker's pinned first knot span, within a cubic's reach)",
          (0.0, 10.0), read_only=True, unit='m', size=2),
    Param('registration_time_constant', 10.0, 'time constant of the running mean of the per-frame '
          'offsets (0: the latest frame)', (0.0, 1e6), read_only=True, unit='s'),
    # plausibility limits (prb_estimator.core.input_limits): an input beyond them is rejected
    # with its reason on /diagnostics, nothing is commanded from it
    Param('max_extent', lim.MAX_TIP_EXTENT, 'plausibility: a target_tip, measured tip or '
          'registration shape point farther from the clamp than this times length, a fixture '
          'farther than this times its arc length, is rejected; 0 = not checked', (0.0, 100.0),
          read_only=True),
    *stamp_window_params('a target_tip or measured tip'),
]

SCHEMA = NodeSchema('tip_controller_node', MODEL + GAINS + NODE, checks=[est.check_prb],
                    config='tip_controller.yaml',
                    logged=('prb_set', 'length', 'contact_arc_lengths', 'base_pose', 'b_max',
                            'max_field_rate', 'measurement_topic'), header="""\
tip_controller_node parameters. SI units; the controller works in prb_base, field_command /
force_command are in world (base_pose maps one to the other). The manipulator model has the
same meaning as estimator_node's parameters.""")
