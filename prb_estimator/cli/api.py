"""Pure helpers shared by the `prb` verbs (file formats of docs/interfaces.md); no argparse."""
from __future__ import annotations

import math
import sys
import time
from pathlib import Path

import numpy as np

from prb_estimator.core.model import catheter
from prb_estimator.core.estimation.config import ManipulatorConfig
from prb_estimator.core.estimation.fixtures import FixtureForceEstimator
from prb_estimator.core.estimation.fused import ContactMeasurement, FusedEstimator, Measurements
from prb_estimator.core.input_files import (InputFileError, atomic_output, check_keys, integer,
                                            iter_csv_columns, mapping_list, number, numbers,
                                            read_json)
from prb_estimator.core.model.params import NAMED, PRBParams, RodSpec, prb_from_mapping
from prb_estimator.core.parameters.estimator_node import FUSED_SETTINGS
from prb_estimator.core.parameters.estimator_node import SCHEMA as ESTIMATOR_SCHEMA
from prb_estimator.core.parameters.estimator_node import load_params_file

LOAD_COLUMNS = ('fx', 'fy', 'fz', 'mx', 'my', 'mz')


CHUNK_ROWS = 4096          # rows parsed, solved and written together (bounds the solver state)


def read_loads_csv(path) -> np.ndarray:
    """
    Read LOADS.csv into an (n, 6) array.

    Its header names fx,fy,fz,mx,my,mz (any order, extra columns ignored).
    """
    chunks = [c for _, c in iter_csv_columns(path, LOAD_COLUMNS)]
    return np.concatenate(chunks) if chunks else np.zeros((0, 6))


class StreamProgress:
    """
    Progress of a streamed file on stderr: 'label: N rows, P % of FILE, R rows/s, ETA'.

    At most twice a second and only once a run has taken a second (small files stay quiet);
    :meth:`close` ends the line.
    """

    def __init__(self, label: str, path, enabled: bool = True, stream=None):
        self.label, self.name, self.enabled = label, Path(path).name, enabled
        self.stream = stream or sys.stderr
        try:
            self.size = max(Path(path).stat().st_size, 1)
        except OSError:
            self.size = 1
        self.t0 = time.perf_counter()
        self._last, self._shown, self.rows = 0.0, False, 0

    def __call__(self, rows: int, bytes_read: int) -> None:
        self.rows = rows
        now = time.perf_counter() - self.t0
        if not self.enabled or now < 1.0 or now - self._last < 0.5:
            return
        self._last, self._shown = now, True
        frac = min(bytes_read / self.size, 1.0)
        eta = now * (1 - frac) / frac if frac > 0 else float('nan')
        self.stream.write(f'\r{self.label}: {rows} rows, {100 * frac:.0f} % of {self.name}, '
                          f'{rows / now:.0f} rows/s, ETA {eta:.0f} s   ')
        self.stream.flush()

    def close(self) -> None:
        if self._shown:
            took = time.perf_counter() - self.t0
            self.stream.write(f'\r{self.label}: {self.rows} rows in {took:.1f} s'
                              + ' ' * 30 + '\n')
            self.stream.flush()
            self._shown = False


def format_row(values) -> str:
    return ','.join(repr(v) for v in values)


def write_csv(path, header, rows) -> None:
    with atomic_output(path, newline='') as fh:
        fh.write(','.join(header) + '\n')
        for r in np.asarray(rows, dtype=float).reshape(-1, len(header)).tolist():
            fh.write(format_row(r) + '\n')


def resolve_model(params_path=None, length=None, youngs_modulus=None, second_moment=None,
                  prb=None):
    """Return the PRB parameters and rod from a params file, with command-line overrides."""
    params, rod = (None, None) if params_path is None else load_params_file(params_path)
    if prb is not None:
        params = PRBParams.from_string(prb) if isinstance(prb, str) else prb
    if params is None:
        raise ValueError('no PRB parameters: give --params FILE or --prb '
                         'GAMMA1,K_ETA2,K_ETA3,K_THETA2,K_THETA3')
    vals = dict(length=length, youngs_modulus=youngs_modulus, second_moment=second_moment)
    base = {} if rod is None else dict(length=rod.length, youngs_modulus=rod.youngs_modulus,
                                       second_moment=rod.second_moment)
    merged = {k: (v if v is not None else base.get(k)) for k, v in vals.items()}
    missing = [k for k, v in merged.items() if v is None]
    if missing:
        raise ValueError(f'rod geometry missing: {", ".join(missing)} (in the params file or as '
                         'options)')
    return params, RodSpec(**{k: float(v) for k, v in merged.items()})


# S.json of docs/interfaces.md: every key, what it is, and which tip-load form it belongs to.
SCENARIO_REQUIRED = ('length', 'youngs_modulus', 'second_moment', 'prb')
TIP_LOAD_KEYS = ('tip_force', 'tip_moment')
FIELD_LOAD_KEYS = ('field', 'field_gradient', 'dipole_moment', 'dipole_direction', 'magnet_mass',
                   'gravity')
# relative 1σ of the load and of EI (the session scales' priors, or in the fused covariance)
UNCERTAINTY_KEYS = ('field_sigma', 'stiffness_sigma')
# the fused problem's other settings, named and defaulted as estimator_node's parameters
FUSED_KEYS = FUSED_SETTINGS
SCENARIO_KEYS = SCENARIO_REQUIRED + ('contacts',) + TIP_LOAD_KEYS + FIELD_LOAD_KEYS \
    + ('shape_points', 'tracked_shape', 'max_contacts') + UNCERTAINTY_KEYS + FUSED_KEYS
# contacts of unknown location: at most this many searched (each a 3-unknown fit of its own)
MAX_SEARCHED_CONTACTS = 4
CONTACT_KEYS = ('arc_length', 'arc_length_prior', 'position', 'position_sigma')
# Bounds on the work a scenario asks for, from the hardware: fixtures are clamps some millimetres
# long on a catheter of 82 mm, so a handful fit, and the solve grows steeply with their number; a
# tracked point every 0.02 mm of 82 mm is finer than any camera resolves; the drawn shape needs
# no more points than that either.
MAX_CONTACTS = 16
MAX_TRACKED_POINTS = 4096
MAX_SHAPE_POINTS = 2000
# point_spacing: the arc length over which the points' errors are independent; the last two:
# registration priors
TRACKED_SHAPE_KEYS = ('points', 'sigma', 'point_spacing', 'offset_sigma', 'rotation_sigma')


def load_scenario(path) -> dict:
    """Read S.json of docs/interfaces.md, validated (:func:`validate_scenario`)."""
    return validate_scenario(read_json(path), str(path))


def validate_scenario(s, where: str = 'scenario') -> dict:
    """
    Return the scenario `s` with its values checked and normalised (floats, lists of floats).

    Raises InputFileError naming the key and the problem for anything malformed, unknown or
    contradictory (both a tip load and a field).
    """
    check_keys(s, SCENARIO_KEYS, where, required=SCENARIO_REQUIRED)
    out = {k: number(s[k], where, k, positive=True)
           for k in ('length', 'youngs_modulus', 'second_moment')}
    out['prb'] = _scenario_prb(s['prb'], f'{where}: prb')
    contacts = mapping_list(s.get('contacts', []), where, 'contacts')
    if len(contacts) > MAX_CONTACTS:
        raise InputFileError(f'{where}: {len(contacts)} contacts; at most {MAX_CONTACTS} fixtures '
                             'fit along a catheter')
    out['contacts'] = []
    searched = 'max_contacts' in s or any(isinstance(c, dict) and 'arc_length_prior' in c
                                          for c in contacts)
    for i, c in enumerate(contacts):
        cw = f'{where}: contacts[{i}]'
        check_keys(c, CONTACT_KEYS, cw)
        if ('arc_length' in c) == ('arc_length_prior' in c):
            raise InputFileError(f'{cw}: give either "arc_length" or "arc_length_prior" '
                                 '[mean, sigma] (m)')
        if 'arc_length_prior' in c:
            arc, sigma = numbers(c['arc_length_prior'], cw, 'arc_length_prior', size=2)
            if not (arc > 0 and sigma > 0):
                raise InputFileError(f'{cw}: "arc_length_prior" [mean, sigma] must both be '
                                     f'positive (m), got {[arc, sigma]}')
        else:
            arc = number(c['arc_length'], cw, 'arc_length', positive=True)
        if arc >= out['length'] or (out['contacts'] and arc <= contact_arc(out['contacts'][-1])):
            raise InputFileError(f'{cw}: arc length {arc:g} m: contacts go from base to tip '
                                 'with arc lengths (or prior means) increasing strictly within '
                                 f'(0, length = {out["length"]:g} m)')
        if searched and ('position' in c or 'position_sigma' in c):
            raise InputFileError(f'{cw}: a measured "position" beside "max_contacts" or an '
                                 '"arc_length_prior" is not supported yet: the contact search '
                                 'takes the tracked shape and the field')
        if (not searched and 'position' not in c and 'position_sigma' not in c
                and 'tracked_shape' not in s):
            raise InputFileError(f'{cw}: no "position": give one, or a "position_sigma" and a '
                                 '"tracked_shape" to estimate it')
        contact = {'arc_length_prior': [arc, sigma]} if 'arc_length_prior' in c else {
            'arc_length': arc}
        if 'position' in c:
            contact['position'] = numbers(c['position'], cw, 'position', size=3)
        if 'position_sigma' in c:
            contact['position_sigma'] = number(c['position_sigma'], cw, 'position_sigma',
                                               minimum=0.0)
        out['contacts'].append(contact)
    if 'tracked_shape' in s:
        tw = f'{where}: tracked_shape'
        ts = check_keys(s['tracked_shape'], TRACKED_SHAPE_KEYS, tw, required=('points', 'sigma'))
        if not isinstance(ts['points'], list) or len(ts['points']) < 2:
            raise InputFileError(f'{tw}: "points" must be a list of at least two [x, y, z], got '
                                 f'{ts["points"]!r:.60}')
        if len(ts['points']) > MAX_TRACKED_POINTS:
            raise InputFileError(f'{tw}: {len(ts["points"])} points; at most '
                                 f'{MAX_TRACKED_POINTS} (finer than any tracker resolves)')
        out['tracked_shape'] = {'points': [numbers(q, tw, f'points[{i}]', size=3)
                                           for i, q in enumerate(ts['points'])],
                                'sigma': number(ts['sigma'], tw, 'sigma', positive=True)}
        for k in ('point_spacing', 'offset_sigma', 'rotation_sigma'):
            if k in ts:
                out['tracked_shape'][k] = number(ts[k], tw, k, minimum=0.0)
    for k in UNCERTAINTY_KEYS + ('fixture_friction',):
        if k in s:
            out[k] = number(s[k], where, k, minimum=0.0)
    if 'contact_force_sigma' in s:
        out['contact_force_sigma'] = number(s['contact_force_sigma'], where,
                                            'contact_force_sigma', positive=True)
    if 'session_scales' in s:
        if not isinstance(s['session_scales'], bool):
            raise InputFileError(f'{where}: "session_scales" must be true or false, got '
                                 f'{s["session_scales"]!r}')
        out['session_scales'] = s['session_scales']
    tip = [k for k in TIP_LOAD_KEYS if k in s]
    fld = [k for k in FIELD_LOAD_KEYS if k in s]
    if tip and fld:
        raise InputFileError(f'{where}: the tip load is either {" and ".join(TIP_LOAD_KEYS)} or '
                             f'a field ({", ".join(FIELD_LOAD_KEYS)}), not both: has '
                             f'{", ".join(tip + fld)}')
    if fld and 'field' not in s:
        raise InputFileError(f'{where}: {", ".join(fld)} given without "field"')
    for k in tip:
        out[k] = numbers(s[k], where, k, size=3)
    if fld:
        out['field'] = numbers(s['field'], where, 'field', size=3)
        if 'field_gradient' in s:
            g = s['field_gradient']
            if isinstance(g, list) and len(g) == 3 and all(isinstance(r, list) for r in g):
                g = [v for r in g for v in r]
            out['field_gradient'] = numbers(g, where, 'field_gradient', size=9)
        for k in ('dipole_moment', 'magnet_mass'):
            if k in s:
                out[k] = number(s[k], where, k, minimum=0.0)
        if 'dipole_direction' in s:
            out['dipole_direction'] = numbers(s['dipole_direction'], where, 'dipole_direction',
                                              size=3)
            if not any(out['dipole_direction']):
                raise InputFileError(f'{where}: "dipole_direction" must not be zero')
        if 'gravity' in s:
            g = s['gravity']
            out['gravity'] = number(g, where, 'gravity') if not isinstance(g, list) else \
                numbers(g, where, 'gravity', size=3)
    if 'max_contacts' in s:
        k = out['max_contacts'] = integer(s['max_contacts'], where, 'max_contacts', minimum=1)
        if k > MAX_SEARCHED_CONTACTS:
            raise InputFileError(f'{where}: "max_contacts" must be at most '
                                 f'{MAX_SEARCHED_CONTACTS}, got {k}')
    if searched:
        missing = [n for n in ('tracked_shape', 'field') if n not in out]
        if missing:
            raise InputFileError(f'{where}: "max_contacts" and "arc_length_prior" search '
                                 'contacts of unknown location from a "tracked_shape" and a '
                                 f'"field": no {" or ".join(missing)}')
    if 'shape_points' in s:
        out['shape_points'] = integer(s['shape_points'], where, 'shape_points', minimum=25)
        if out['shape_points'] > MAX_SHAPE_POINTS:
            raise InputFileError(f'{where}: "shape_points" must be at most {MAX_SHAPE_POINTS}, '
                                 f'got {out["shape_points"]}')
    return out


def _scenario_prb(prb, where: str):
    """Return `prb` (five names, lists, a named set or 'G1,KE2,KE3,KT2,KT3') as a mapping."""
    if isinstance(prb, str):
        if prb.strip().lower() in NAMED:
            return NAMED[prb.strip().lower()].to_dict()
        try:
            return PRBParams.from_string(prb).to_dict()
        except ValueError:
            raise InputFileError(f'{where}: {prb!r} is neither a named set '
                                 f'({", ".join(sorted(NAMED))}) nor five comma-separated numbers '
                                 'GAMMA1,K_ETA2,K_ETA3,K_THETA2,K_THETA3') from None
    return prb_from_mapping(prb, where).to_dict()


def scenario_is_fused(s: dict) -> bool:
    """Return whether the scenario has uncertain or unknown fixtures or a tracked shape (fused)."""
    return 'tracked_shape' in s or any(k in s for k in UNCERTAINTY_KEYS + FUSED_KEYS) or \
        any('position_sigma' in c or 'position' not in c for c in s.get('contacts', []))


def scenario_fused(s: dict) -> tuple[FusedEstimator, Measurements]:
    """Return the fused estimator and measurements of a scenario (docs/interfaces.md's fields)."""
    s = validate_scenario(s)
    cfg, kwargs = _scenario_config(s)
    defaults = ESTIMATOR_SCHEMA.defaults()
    fused = {k: s.get(k, defaults[k]) for k in FUSED_KEYS}
    contacts = []
    for k, c in enumerate(s.get('contacts', [])):
        sigma = float(c.get('position_sigma', 0.0))
        if not (np.isfinite(sigma) and sigma >= 0):
            raise ValueError(f'contact {k + 1}: position_sigma must be finite and ≥ 0 (m), '
                             f'got {sigma}')
        position = None if 'position' not in c else np.asarray(c['position'], dtype=float)
        contacts.append(ContactMeasurement(position, sigma))
    ts = s.get('tracked_shape')
    if ts is None:
        track, sigma = None, 0.0
    else:
        track, sigma = np.asarray(ts['points'], dtype=float), float(ts['sigma'])
    magnet = 'field' in kwargs
    meas = Measurements(kwargs['field'] if magnet else np.zeros(3),
                        kwargs.get('gradient', np.zeros((3, 3))),
                        contacts, track, sigma, kwargs.get('tip_force'), kwargs.get('tip_moment'),
                        magnet,
                        shape_point_spacing=float((ts or {}).get(
                            'point_spacing', defaults['shape_point_spacing'])),
                        shape_offset_sigma=float((ts or {}).get('offset_sigma', 0.0)),
                        shape_rotation_sigma=float((ts or {}).get('rotation_sigma', 0.0)),
                        field_sigma=float(s.get('field_sigma', 0.0)),
                        stiffness_sigma=float(s.get('stiffness_sigma', 0.0)),
                        scale_unknowns=bool(fused['session_scales']),
                        friction_coefficient=float(fused['fixture_friction']))
    return FusedEstimator(cfg, force_prior_sigma=float(fused['contact_force_sigma'])), meas


def contact_arc(c: dict) -> float:
    """Return a scenario contact's arc length (m): its own, or its prior's mean."""
    return c['arc_length'] if 'arc_length' in c else c['arc_length_prior'][0]


def scenario_is_search(s: dict) -> bool:
    """Tell whether a validated scenario asks for the contact search (max_contacts, priors)."""
    return 'max_contacts' in s or any('arc_length_prior' in c for c in s['contacts'])


def scenario_contact_search(s: dict):
    """
    Return the contact search, its measurements and known contacts of a search scenario.

    (ContactSearchEstimator, Measurements, [ContactPrior]): the tracked shape (its sigma, point
    spacing and registration priors), the field and gradient; the scenario's `contacts` are the
    known ones (a fixed arc length, or an arc-length prior), `max_contacts` (0 if not given)
    more are searched for.
    """
    from prb_estimator.core.estimation.contact_search import (ContactPrior,
                                                              ContactSearchEstimator)
    s = validate_scenario(s)
    if not scenario_is_search(s):
        raise ValueError('the scenario has no max_contacts and no arc_length_prior')
    known = [ContactPrior(*c['arc_length_prior']) if 'arc_length_prior' in c
             else ContactPrior(c['arc_length']) for c in s['contacts']]
    s = {**s, 'contacts': []}
    cfg, kwargs = _scenario_config(s)
    ts = s['tracked_shape']
    defaults = ESTIMATOR_SCHEMA.defaults()
    meas = Measurements(kwargs['field'], kwargs.get('gradient', np.zeros((3, 3))), [],
                        np.asarray(ts['points'], dtype=float), float(ts['sigma']),
                        shape_point_spacing=float(ts.get('point_spacing',
                                                         defaults['shape_point_spacing'])),
                        shape_offset_sigma=float(ts.get('offset_sigma', 0.0)),
                        shape_rotation_sigma=float(ts.get('rotation_sigma', 0.0)))
    return ContactSearchEstimator(cfg, max_contacts=s.get('max_contacts', 0)), meas, known


def search_to_json(res, search) -> dict:
    """
    Return OUT.json of a contact search (docs/interfaces.md): `contacts_found` and more.

    The keys of every estimate too: `contact_forces` (with their covariances, positions and
    arc lengths with sigmas) are the known contacts', base to tip; the shape is the spline
    through the chain's joints.
    """
    from prb_estimator.core.model.shape import shape_poses

    def arr(a):
        return np.asarray(a, dtype=float).tolist()
    lim = res.detection_limit
    shape = shape_poses(res.joint_positions, search.config.shape_points,
                        search.chain.base_rotation)[0]
    known = res.known
    return {
        'contact_forces': [arr(c.force) for c in known],
        'contact_force_covariance': [arr(c.force_covariance) for c in known],
        'contact_positions': [arr(c.point) for c in known],
        'contact_arc_lengths': [c.arc_length for c in known],
        'contact_arc_length_sigmas': [c.arc_length_sigma for c in known],
        'tip_position': arr(res.joint_positions[-1]), 'shape': arr(shape),
        'residual': float(res.chi2),
        'contacts_found': [
            {'arc_length': c.arc_length, 'arc_length_sigma': c.arc_length_sigma,
             'point': arr(c.point), 'force': arr(c.force),
             'force_covariance': arr(c.force_covariance), 'evidence': float(c.evidence),
             'detection_limit': float(c.direction_limit)}
            for c in res.contacts],
        'detection_limit': {'arc_lengths': arr(lim.arc_lengths),
                            'forces': [f if math.isfinite(f) else None for f in
                                       np.asarray(lim.forces, dtype=float).tolist()]},
        'threshold': float(res.threshold),
        'counts_tried': [{k: c[k] for k in ('count', 'chi2', 'delta_chi2', 'accepted')}
                         for c in res.criterion],
        'joint_positions': arr(res.joint_positions), 'chi2': float(res.chi2),
        'chi2_limit': res.chi2_limit, 'shape_fits': res.fits, 'distal_load': res.distal_load,
        'converged': bool(res.converged), 'solve_time_s': float(res.solve_time),
    }


def scenario_estimator(s: dict) -> tuple[FixtureForceEstimator, dict]:
    """Build the estimator and the estimate() keyword arguments from a scenario dict."""
    cfg, kwargs = _scenario_config(validate_scenario(s))
    return FixtureForceEstimator(cfg), kwargs


def _scenario_config(s: dict) -> tuple[ManipulatorConfig, dict]:
    """
    Return the manipulator and the estimate() keyword arguments (exact contacts) of a scenario.

    The scenario is a validated one (:func:`validate_scenario`).
    """
    params = PRBParams.from_dict(s['prb'])
    rod = RodSpec(s['length'], s['youngs_modulus'], s['second_moment'])
    contacts = s['contacts']
    arcs = [contact_arc(c) for c in contacts]
    positions = [np.asarray(c['position'], dtype=float) for c in contacts if 'position' in c]
    kwargs: dict = {'contacts': positions}
    gravity = np.zeros(3)
    mass, dipole = 0.0, 0.0
    if 'field' in s:
        kwargs['field'] = np.asarray(s['field'], dtype=float)
        gradient = s.get('field_gradient', np.zeros(9))
        kwargs['gradient'] = np.asarray(gradient, dtype=float).reshape(3, 3)
        dipole = float(s.get('dipole_moment', catheter.DIPOLE_MOMENT))
        mass = float(s.get('magnet_mass', 0.0))
        g = s.get('gravity', [0.0, 0.0, -9.81])
        gravity = np.array([0.0, 0.0, -float(g)]) if np.isscalar(g) else np.asarray(g, dtype=float)
    else:
        kwargs['tip_force'] = np.asarray(s.get('tip_force', [0, 0, 0]), dtype=float)
        kwargs['tip_moment'] = np.asarray(s.get('tip_moment', [0, 0, 0]), dtype=float)
    direction = tuple(float(v) for v in s.get('dipole_direction', (1.0, 0.0, 0.0)))
    cfg = ManipulatorConfig(rod=rod, params=params, contact_arc_lengths=tuple(arcs),
                            dipole_moment=dipole, magnet_mass=mass, gravity=tuple(gravity),
                            shape_points=int(s.get('shape_points', 25)),
                            dipole_direction=direction)
    return cfg, kwargs


def estimate_to_json(est, contact_points=None) -> dict:
    """
    Return OUT.json of docs/interfaces.md for an estimate.

    A fused estimate carries its force covariance and estimated contact positions; a
    positions-only one (exact fixtures) has zero covariance and the manipulator's points at the
    contacts (`contact_points`).
    """
    def arr(a):
        return np.asarray(a, dtype=float).tolist()
    nc = len(est.contact_forces)
    cov = getattr(est, 'force_covariance', None)
    pos = getattr(est, 'contact_positions', None)
    fused = {}
    if hasattr(est, 'conditioning'):
        cond = float(est.conditioning)
        fused = {'stiffness_error': None if est.stiffness_error is None else
                 list(est.stiffness_error),
                 'field_gain_error': None if est.field_gain_error is None else
                 list(est.field_gain_error),
                 'force_conditioning': cond if math.isfinite(cond) else None}
    return {
        **fused,
        'contact_force_covariance': arr(np.zeros((nc, 3, 3)) if cov is None else cov),
        'contact_positions': arr(np.zeros((0, 3)) if nc == 0 else
                                 (contact_points if pos is None else pos)),
        'contact_forces': arr(est.contact_forces), 'tip_position': arr(est.tip_position),
        'joint_positions': arr(est.joint_positions), 'shape': arr(est.shape_points),
        'converged': bool(est.converged), 'residual': float(est.residual),
        'solve_time_s': float(est.solve_time), 'iterations': int(est.iterations),
        'tip_force': arr(est.tip_force), 'tip_moment': arr(est.tip_moment),
    }


def scenario_node_values(s: dict) -> dict:
    """
    Return estimator_node parameters that describe the same manipulator as scenario `s`.

    Its contacts, magnet and PRB set: what tests, benchmarks and replays give the node.
    """
    prb = s['prb']
    if not isinstance(prb, dict):
        prb = PRBParams.from_string(str(prb)).to_dict()
    values = {'prb_set': '', 'length': s['length'], 'youngs_modulus': s['youngs_modulus'],
              'second_moment': s['second_moment'],
              'contact_arc_lengths': [float(contact_arc(c)) for c in s.get('contacts', [])]}
    scalars = ('gamma1', 'k_eta2', 'k_eta3', 'k_theta2', 'k_theta3')
    if all(k in prb for k in scalars):
        values.update({f'prb.{k}': float(prb[k]) for k in scalars})
    else:
        values.update({f'prb.{k}': [float(v) for v in prb[k]]
                       for k in ('gamma', 'k_eta', 'k_theta')})
    for key in ('dipole_moment', 'magnet_mass', 'gravity'):
        if key in s:
            values[key] = s[key]
    return values
