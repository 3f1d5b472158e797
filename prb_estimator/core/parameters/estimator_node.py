"""
Declare estimator_node's parameters.

They are also the model parameters of `prb solve/estimate/fit`, `prb bag replay` and, read-only,
tip_controller_node.
"""
from __future__ import annotations

from prb_estimator.core.estimation import plausibility as lim
from prb_estimator.core.input_files import InputFileError, check_keys, read_yaml
from prb_estimator.core.model import catheter
from prb_estimator.core.model.params import (
    LIST_NAMES, NAMED, TABLE3, PRBParams, RodSpec, prb_from_mapping, prb_from_values)
from prb_estimator.core.parameters.files import load
from prb_estimator.core.parameters.schema import (NodeSchema, Param, ParameterError,
                                                  stamp_window_params)

POSE7 = dict(size=7, unit='m, quaternion')
# the form of `prb calibrate`'s covariance, diagonal: 1-sigma 3 % of EI, 3.5 mA m² of |μ|,
# 10 mrad tilts, 76 µg of magnet mass
_VARIANCES = (9.0e-4, 1.2e-5, 1.0e-4, 1.0e-4, 5.8e-9)
CALIBRATION_COVARIANCE_EXAMPLE = [_VARIANCES[i // 5] if i % 6 == 0 else 0.0 for i in range(25)]

PARAMS = [
    Param('prb_set', 'table3', "named PRB parameter set, or '' to use prb.*",
          choices=('',) + tuple(NAMED)),
    Param('prb.gamma1', TABLE3.gamma[0], 'γ1 = γ4, link fraction (Eq. 16)', (0.01, 0.49)),
    Param('prb.k_eta2', TABLE3.k_eta[0], 'k_η2 = k_η4 (Eq. 17)', (1e-3, 1e3)),
    Param('prb.k_eta3', TABLE3.k_eta[1], 'k_η3 (Eq. 17)', (1e-3, 1e3)),
    Param('prb.k_theta2', TABLE3.k_theta[0], 'k_θ2 = k_θ4 (Eq. 18)', (1e-3, 1e3)),
    Param('prb.k_theta3', TABLE3.k_theta[1], 'k_θ3 (Eq. 18)', (1e-3, 1e3)),
    Param('prb.gamma', [], 'general or n-link model (from `prb fit`): link fractions γ_i; empty = '
          'use the five symmetric parameters above', (0.0, 1.0), example=list(TABLE3.gamma)),
    Param('prb.k_eta', [], 'general or n-link model: k_η of every joint', (0.0, 1e4),
          example=list(TABLE3.k_eta)),
    Param('prb.k_theta', [], 'general or n-link model: k_θ of every joint', (0.0, 1e4),
          example=list(TABLE3.k_theta)),
    Param('length', catheter.LENGTH, 'manipulator length L', (1e-3, 10.0), unit='m'),
    Param('youngs_modulus', catheter.YOUNGS_MODULUS, "Young's modulus E", (1e3, 1e12), unit='Pa'),
    Param('second_moment', catheter.SECOND_MOMENT, 'second moment of area I', (1e-20, 1e-3),
          unit='m^4'),
    Param('contact_arc_lengths', list(catheter.CONTACT_ARC_LENGTHS), 'arc length of each fixture '
          'from the base (base to tip)', (0.0, 10.0), unit='m'),
    Param('dipole_moment', catheter.DIPOLE_MOMENT, '|μ| of the tip magnet (along the tip x axis)',
          (0.0, 100.0), unit='A m^2'),
    Param('magnet_mass', catheter.MAGNET_MASS, 'tip magnet mass (four 0.38 g rings)', (0.0, 1.0),
          unit='kg'),
    Param('magnet_length', 0.0, 'beyond the paper: the magnet a rigid body of this length over '
          'the end of the tube (the PRB models the flexible L − magnet_length; the magnet\'s '
          'force and weight at its centre; field and gradient taken as measured at the tube '
          f'end); 0 = the paper\'s point magnet (the catheter: {catheter.MAGNET_LENGTH:g} m)',
          (0.0, 1.0), unit='m'),
    Param('tube_linear_density', 0.0, "beyond the paper: the tube's own weight per length, as "
          'link weights; 0 = none, as in the paper (the catheter: '
          f'{catheter.TUBE_LINEAR_DENSITY:g} kg/m)', (0.0, 100.0), unit='kg/m'),
    Param('gravity', list(catheter.GRAVITY), 'gravity in world', (-100.0, 100.0), unit='m/s^2',
          size=3),
    Param('base_pose', [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0], 'prb_base in world '
          '[x,y,z,qx,qy,qz,qw]', **POSE7),
    Param('field_timeout', 0.5, 'a field older than this is stale in diagnostics', (0.0, 3600.0),
          unit='s'),
    Param('shape_points', 25, 'poses in prb/shape (at least 25)', (25, 10000)),
    Param('solver_tolerance', 1e-7, 'scaled equilibrium residual (rad; fraction of L); 1e-7 keeps '
          'contact forces within 0.1 µN and the shape within 0.01 µm of an exact solve '
          '(bench_estimate_path), far below any sensor, at two residual evaluations a warm solve '
          '(1e-9: four)', (1e-14, 1e-3)),
    Param('solver_max_iterations', 30, 'Newton iterations per solve', (1, 1000)),
    Param('solver_time_budget', lim.SOLVER_TIME_BUDGET, 'wall time one estimate may take (a '
          'cold solve takes milliseconds); then it is given up (solver_budget_exceeded on '
          '/diagnostics, nothing published) and the next field is taken; 0 = no limit',
          (0.0, 60.0), unit='s'),
    Param('marker_force_scale', 0.1, 'force arrow length in markers', (0.0, 100.0), unit='m/N'),
    Param('marker_rate', 30.0, 'prb/markers at most this often, by field stamp (a display needs '
          'no more; every other output has the field rate); 0 = with every estimate',
          (0.0, 100000.0), unit='Hz'),
    Param('diagnostics_period', 1.0, 'diagnostics publish period', (0.01, 60.0), read_only=True,
          unit='s'),
    Param('mode', 'constraints', "'constraints': fixture positions from `constraints`; "
          "'tracked_shape': contact forces fitted to tracker/shape (fixture positions unknown); "
          "'fused': one weighted least-squares (MAP) problem over joints, contact forces and "
          'fixture positions with constraints (constraint_sigma), tracker/shape (shape_sigma), '
          'field and gradient; publishes force covariances', read_only=True,
          choices=('constraints', 'tracked_shape', 'fused')),
    Param('max_contacts', 0, 'contacts of unknown location: with mode tracked_shape, find up to '
          'this many contacts anywhere along the tube in each tracked shape (beside the known '
          'ones at contact_arc_lengths), tracked over time, on prb/found_<i>/* (i = 1..this); '
          '0 = off', (0, 4), read_only=True),
    Param('contact_search.false_alarm', 1e-4, 'max_contacts: false-alarm probability of each '
          'contact added: it must lower the shape χ² by more than χ²₃⁻¹(1 − this) (21.1 at '
          '1e-4); also the level of each search\'s goodness-of-fit test (diagnostics '
          'contact_search_chi2_limit)', (1e-12, 0.5)),
    Param('contact_search.segments', 4, 'max_contacts: PRB segments of the chain, equal, '
          'independent of where the contacts are', (1, 12), read_only=True),
    Param('contact_search.force_prior_sigma', 0.2, 'max_contacts: weak prior 1-sigma of each '
          'found contact\'s lateral force components', (1e-4, 100.0), unit='N'),
    Param('contact_search.unresolved_force_sigma', 1e-2, 'max_contacts: prior 1-sigma of the '
          'lateral force of one more contact the count may not have resolved, anywhere at least '
          'min_separation from those found: their stated covariances include the load it would '
          'shift onto them (of the order of the contact forces expected); 0 = not included',
          (0.0, 10.0), unit='N'),
    Param('contact_search.min_separation', 8e-3, 'max_contacts: least arc length between two '
          'contacts', (1e-3, 0.1), unit='m'),
    Param('contact_search.arc_shift_sigma', 1e-3, 'max_contacts: prior sigma of a common shift '
          'of the tracked points\' arc lengths (where the tracked curve starts); 0 = none',
          (0.0, 0.05), unit='m'),
    Param('contact_search.arc_length_rate', 2e-3, 'max_contacts: process model: how fast a '
          'contact may slide (random walk)', (0.0, 10.0), unit='m/sqrt(s)'),
    Param('contact_search.force_rate', 2e-3, 'max_contacts: process model: how fast a contact '
          'force may change (random walk)', (0.0, 100.0), unit='N/sqrt(s)'),
    Param('contact_search.load_following', 1.0, 'max_contacts: process model: a contact force '
          'follows the magnetic load: when the field and gradient change by a relative r '
          'between two tracked shapes, its process noise grows by (load_following r |F|)^2 per '
          'axis; 0 = the random walk alone', (0.0, 10.0)),
    Param('contact_search.gate', 3.0, 'max_contacts: a detection belongs to a track within this '
          'many sigmas of its predicted arc length', (0.5, 100.0)),
    Param('contact_search.confirm_frames', 2, 'max_contacts: consecutive tracked shapes a '
          'contact must be found in before its onset is reported', (1, 100)),
    Param('contact_search.release_frames', 2, 'max_contacts: consecutive tracked shapes without '
          'it after which a contact is released', (1, 100)),
    Param('constraint_sigma', 0.2e-3, 'fused mode: sigma of each measured fixture position (held '
          'directions); 0 = exact', (0.0, 1.0), unit='m'),
    Param('shape_sigma', 0.1e-3, 'fused mode and max_contacts: sigma of each tracked shape point',
          (1e-9, 1.0),
          unit='m'),
    Param('shape_point_spacing', 6e-3, 'fused mode and max_contacts: arc length over which the '
          'tracked shape\'s '
          'point errors are independent (the stereo tracker\'s knot_spacing: its curve is a '
          'spline with knots that far apart); points closer than that share one point\'s '
          'information, each weighted by sqrt(min(1, their spacing / shape_point_spacing)); '
          '0 = every point independent', (0.0, 1.0), unit='m'),
    Param('shape_offset_sigma', 0.5e-3, 'fused mode and max_contacts: prior sigma of an unknown '
          'rigid offset of '
          'the tracked shape (camera calibration error); 0 = none', (0.0, 1.0), unit='m'),
    Param('shape_rotation_sigma', 0.0, 'fused mode and max_contacts: prior sigma of an unknown '
          'small rotation of '
          'the tracked shape about the base; 0 = none (against the rod it trades with the PRB '
          'error near the clamp)', (0.0, 1.0), unit='rad'),
    Param('tracked_shape_offset', [0.0, 0.0, 0.0], 'fused mode and max_contacts: offset added to '
          'every tracked '
          'point (camera registration, from `prb calibrate`)', (-1.0, 1.0), unit='m', size=3),
    Param('constraint_offsets', [], 'fused mode: correction (m, prb_base, 3 values per fixture) '
          'added to each measured fixture position (where the fixtures are, from `prb '
          'calibrate`); [] = none', (-1.0, 1.0), unit='m', example=[0.0] * 6),
    Param('field_sigma', 0.02, 'fused mode: relative 1-sigma error of the field and gradient '
          '(coil model, |μ|): the prior of the field gain with session_scales, else in the force '
          'covariance only', (0.0, 1.0)),
    Param('stiffness_sigma', 0.03, 'fused mode: relative 1-sigma error of EI (after calibration): '
          'the prior of the stiffness error with session_scales, else in the force covariance '
          'only', (0.0, 1.0)),
    Param('session_scales', True, 'fused mode: estimate the stiffness error ε (EI → (1 + ε) EI) '
          'and the field gain γ (field and gradient → (1 + γ) times) as unknowns with the priors '
          'stiffness_sigma and field_sigma, carried from tracked shape to tracked shape (on '
          '/diagnostics; ~/reset_session_scales starts them again); off with a '
          'calibration_covariance (the calibration holds both); false = in the covariance only'),
    Param('session_scale_drift', 0.01, 'fused mode: how fast the carried scales may change: '
          'their prior widens by this (relative) per square root of a second between tracked '
          'shapes', (0.0, 10.0), unit='1/sqrt(s)'),
    Param('fixture_friction', 0.2, 'fused mode: friction coefficient μ_f of the fixtures: an '
          'axial reaction F_x along each fixture\'s free axis, |F_x| ≤ μ_f |F_lateral| (a prior, '
          '2σ at the cone\'s edge); 0 = the fixtures slide freely along x', (0.0, 2.0)),
    Param('contact_force_sigma', 0.025, 'fused mode: prior 1-sigma of each contact force '
          'component, about the contact forces expected (it bounds the opposing swings of close '
          'fixtures); 1 N = practically none', (1e-6, 100.0), unit='N'),
    Param('calibration_covariance', [], 'fused mode: covariance (5×5 row-major, 25 values) of the '
          'calibrated (relative EI, |μ| A m², tilt_y rad, tilt_z rad, magnet mass kg) from `prb '
          'calibrate`, in the force covariance (replaces stiffness_sigma); [] = not used',
          (-1.0, 1.0), example=CALIBRATION_COVARIANCE_EXAMPLE),
    Param('dipole_tilt', [0.0, 0.0], 'tilt of the dipole from the tip x axis: rotation about the '
          'tip y, then z (from `prb calibrate`)', (-0.5, 0.5), unit='rad', size=2),
    Param('tracked_shape_timeout', 0.5, 'tracked_shape mode: a measured shape older than this is '
          'not used', (0.0, 3600.0), unit='s'),
    # plausibility limits (prb_estimator.core.estimation.plausibility): an input beyond them is
    # rejected with its reason on /diagnostics, never estimated from
    Param('max_field', lim.MAX_FIELD, 'plausibility: largest |field| taken (the coils make at '
          'most about 35 mT at the magnet); 0 = not checked', (0.0, 100.0), unit='T'),
    Param('max_gradient', lim.MAX_GRADIENT, 'plausibility: largest field_gradient (its largest '
          'singular value) taken (the coils make at most about 1.5 T/m); 0 = not checked',
          (0.0, 10000.0), unit='T/m'),
    Param('max_extent', lim.MAX_EXTENT, 'plausibility: no tracked point, and no polyline through '
          'them, farther from the clamp than this times length; no fixture farther than this '
          'times its arc length (across its free axis the arc length itself is the limit); '
          '0 = not checked', (0.0, 100.0)),
    Param('max_shape_deviation', lim.MAX_SHAPE_DEVIATION, 'plausibility: largest RMS distance of '
          'a tracked shape from the current estimate, in units of sqrt(shape_sigma² + '
          'shape_offset_sigma²); 0 = not checked', (0.0, 1.0e6)),
    Param('max_shape_points', lim.MAX_SHAPE_POINTS, 'plausibility: most points a tracked shape '
          'may have (counted before they are read); 0 = not checked', (0, 10000000)),
    *stamp_window_params('a field or tracked shape', clock="the node's clock (sim time with "
                         "use_sim_time; a bag's log time in `prb bag replay`)", read_only=False,
                         zero_unchecked=False),
]

# the fused problem's settings beyond the sigmas (also `prb estimate`'s scenario keys)
FUSED_SETTINGS = ('session_scales', 'fixture_friction', 'contact_force_sigma')
# parameters that are not part of the manipulator model (a change does not rebuild it)
NOT_MODEL = {'field_timeout', 'marker_force_scale', 'marker_rate', 'diagnostics_period',
             'tracked_shape_timeout', 'solver_time_budget', *lim.PlausibilityLimits.NAMES}
# the estimator's own estimation settings (not shared with tip_controller_node's model)
# (magnet_length and tube_linear_density: not yet in the tip controller's model)
ESTIMATION = {'magnet_length', 'tube_linear_density', 'mode', 'constraint_sigma', 'shape_sigma',
              'shape_point_spacing',
              'shape_offset_sigma', 'shape_rotation_sigma', 'field_sigma', 'stiffness_sigma',
              'tracked_shape_offset', 'calibration_covariance', 'constraint_offsets',
              'session_scales', 'session_scale_drift', 'fixture_friction', 'contact_force_sigma',
              'max_contacts', *(p.name for p in PARAMS if p.name.startswith('contact_search.'))}


def check_prb(values: dict) -> None:
    """Check that prb_set names a table XOR the prb.* values describe the model (lists too)."""
    name = values.get('prb_set', '')
    lists = [k for k in ('prb.gamma', 'prb.k_eta', 'prb.k_theta') if values.get(k)]
    if name and lists:
        raise ValueError(f"prb_set {name!r} names a table but {', '.join(lists)} are given too: "
                         "set prb_set to '' to use the lists, or empty them")
    prb_from_values(values)


LOGGED = ('prb_set', 'prb.gamma1', 'prb.k_eta2', 'prb.k_eta3', 'prb.k_theta2', 'prb.k_theta3',
          'prb.gamma', 'prb.k_eta', 'prb.k_theta', 'length', 'youngs_modulus', 'second_moment',
          'contact_arc_lengths', 'base_pose', 'mode')

SCHEMA = NodeSchema('estimator_node', PARAMS, checks=[check_prb], config='estimator.yaml',
                    logged=LOGGED, header="""\
estimator_node parameters. The catheter of the paper's Sec. 4.3: 82 mm PEBAX tube (OD 2 mm,
ID 1.2 mm), two fixtures, four ring magnets at the tip.""")

FLAT_KEYS = ('prb', 'length', 'youngs_modulus', 'second_moment')   # the flat params-file form


def load_params_file(path, namespace: str = '/') -> tuple[PRBParams, RodSpec | None]:
    """
    Read the PRB parameters (and the rod, when given) from a params YAML as estimator_node does.

    The rod is returned when the file gives length, youngs_modulus and second_moment. A ROS 2
    params file (config/*.yaml, `prb fit` output) is read by the one loader
    (prb_estimator.core.parameters) as the estimator node in `namespace` reads it, so `prb_set`
    and the prb.* values mean the same everywhere. The flat form {prb: NAME | {...}, length, ...}
    is mapped onto the same names.
    """
    data = read_yaml(path)
    if data is None:
        raise InputFileError(f'{path}: empty file (needs prb_set or prb, and the rod geometry)')
    if not isinstance(data, dict):
        raise InputFileError(f'{path}: not a YAML mapping')
    ros_form = any(isinstance(v, dict) and 'ros__parameters' in v for v in data.values())
    if not ros_form:
        check_keys(data, FLAT_KEYS, str(path))
    try:
        if ros_form:
            loaded = load(SCHEMA, [path], namespace=namespace)
        else:                                                   # the flat form
            prb = data.get('prb')
            flat = {k: data[k] for k in ('length', 'youngs_modulus', 'second_moment')
                    if k in data}
            if isinstance(prb, str):
                flat['prb_set'] = prb.strip().lower()
            elif isinstance(prb, dict):
                flat['prb_set'] = ''
                flat.update({f'prb.{k}': v for k, v in prb.items()})
            loaded = load(SCHEMA, overrides=flat)
    except ParameterError as exc:
        raise ValueError(str(exc) if str(path) in str(exc) else f'{path}: {exc}') from exc
    src = loaded.non_default()
    if not any(k == 'prb_set' or k.startswith('prb.') for k in src):
        raise ValueError(f'{path}: needs prb_set (a named set) or the prb.* parameters')
    v = loaded.values
    rod = None
    given = [k for k in FLAT_KEYS[1:] if k in src]
    if 0 < len(given) < 3:
        raise InputFileError(f'{path}: rod geometry incomplete: has {", ".join(given)} but not '
                             f'{", ".join(k for k in FLAT_KEYS[1:] if k not in src)}')
    if len(given) == 3:
        rod = RodSpec(v['length'], v['youngs_modulus'], v['second_moment'])
    if not str(v.get('prb_set', '')).strip():        # the prb.* values: complete and one model
        # [] = not used
        given_prb = {k[4:]: v[k] for k in src if k.startswith('prb.') and v[k] != []}
        if ros_form and any(k in given_prb for k in LIST_NAMES):
            # as the node: the lists win over the five
            given_prb = {k: x for k, x in given_prb.items() if k in LIST_NAMES}
        prb_from_mapping(given_prb, f'{path}: prb')
    try:
        return prb_from_values(v), rod
    except ValueError as exc:
        raise InputFileError(f'{path}: {exc}') from None
