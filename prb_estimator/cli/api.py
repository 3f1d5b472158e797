"""Pure helpers shared by the `prb` verbs (file formats of interfaces.md), no argparse here."""
from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np

from prb_estimator.estimator import ManipulatorConfig, ShapeEstimator
from prb_estimator.fused import ContactMeasurement, FusedEstimator, Measurements
from prb_estimator.model.params import PRBParams, RodSpec, load_params_file

LOAD_COLUMNS = ('fx', 'fy', 'fz', 'mx', 'my', 'mz')


def read_loads_csv(path) -> np.ndarray:
    """LOADS.csv with a header naming fx,fy,fz,mx,my,mz (any order, extra columns ignored) → (n, 6)."""
    with open(path, newline='') as fh:
        reader = csv.DictReader(fh)
        missing = [c for c in LOAD_COLUMNS if c not in (reader.fieldnames or [])]
        if missing:
            raise ValueError(f'{path}: missing column(s) {", ".join(missing)} (need {",".join(LOAD_COLUMNS)})')
        rows = []
        for i, row in enumerate(reader, start=2):
            try:
                rows.append([float(row[c]) for c in LOAD_COLUMNS])
            except (TypeError, ValueError) as exc:
                raise ValueError(f'{path}:{i}: not a number ({exc})') from exc
    data = np.array(rows, dtype=float).reshape(-1, 6)
    if not np.all(np.isfinite(data)):
        bad = int(np.flatnonzero(~np.all(np.isfinite(data), axis=1))[0]) + 2
        raise ValueError(f'{path}:{bad}: loads must be finite')
    return data


def write_csv(path, header, rows) -> None:
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    with open(path, 'w', newline='') as fh:
        w = csv.writer(fh)
        w.writerow(header)
        for r in rows:
            w.writerow([repr(float(v)) for v in r])


def resolve_model(params_path=None, length=None, youngs_modulus=None, second_moment=None, prb=None):
    """PRB parameters and rod from a params file, with command-line overrides."""
    params, rod = (None, None) if params_path is None else load_params_file(params_path)
    if prb is not None:
        params = PRBParams.from_string(prb) if isinstance(prb, str) else prb
    if params is None:
        raise ValueError('no PRB parameters: give --params FILE or --prb GAMMA1,K_ETA2,K_ETA3,K_THETA2,K_THETA3')
    vals = dict(length=length, youngs_modulus=youngs_modulus, second_moment=second_moment)
    base = {} if rod is None else dict(length=rod.length, youngs_modulus=rod.youngs_modulus,
                                       second_moment=rod.second_moment)
    merged = {k: (v if v is not None else base.get(k)) for k, v in vals.items()}
    missing = [k for k, v in merged.items() if v is None]
    if missing:
        raise ValueError(f'rod geometry missing: {", ".join(missing)} (in the params file or as options)')
    return params, RodSpec(**{k: float(v) for k, v in merged.items()})


def load_scenario(path) -> dict:
    """S.json of interfaces.md → keyword arguments for :func:`run_scenario`, validated."""
    try:
        s = json.loads(Path(path).read_text())
    except json.JSONDecodeError as exc:
        raise ValueError(f'{path}: not valid JSON ({exc})') from exc
    if not isinstance(s, dict):
        raise ValueError(f'{path}: a scenario is a JSON object')
    for key in ('length', 'youngs_modulus', 'second_moment', 'prb'):
        if key not in s:
            raise ValueError(f'{path}: missing "{key}"')
    unknown = sorted(set(s) - SCENARIO_KEYS)
    if unknown:
        raise ValueError(f'{path}: unknown key(s) {", ".join(unknown)} (known: {", ".join(sorted(SCENARIO_KEYS))})')
    for k, c in enumerate(s.get('contacts', [])):
        if not isinstance(c, dict) or 'arc_length' not in c:
            raise ValueError(f'{path}: contact {k + 1} needs an "arc_length"')
        bad = sorted(set(c) - CONTACT_KEYS)
        if bad:
            raise ValueError(f'{path}: contact {k + 1}: unknown key(s) {", ".join(bad)} '
                             f'(known: {", ".join(sorted(CONTACT_KEYS))})')
        if 'position' not in c and 'position_sigma' not in c and 'tracked_shape' not in s:
            raise ValueError(f'{path}: contact {k + 1} has no "position": give one, or a "position_sigma" '
                             'and a "tracked_shape" to estimate it')
    ts = s.get('tracked_shape')
    if ts is not None:
        if not isinstance(ts, dict) or set(ts) != {'points', 'sigma'}:
            raise ValueError(f'{path}: "tracked_shape" is {{"points": [[x,y,z], ...], "sigma": m}}')
    return s


SCENARIO_KEYS = {'length', 'youngs_modulus', 'second_moment', 'prb', 'contacts', 'tip_force', 'tip_moment',
                 'field', 'field_gradient', 'dipole_moment', 'magnet_mass', 'gravity', 'shape_points',
                 'tracked_shape', 'dipole_direction'}
CONTACT_KEYS = {'arc_length', 'position', 'position_sigma'}


def scenario_is_fused(s: dict) -> bool:
    """A scenario with uncertain or unknown fixture positions or a tracked shape (fused MAP)."""
    return 'tracked_shape' in s or any('position_sigma' in c or 'position' not in c for c in s.get('contacts', []))


def scenario_fused(s: dict) -> tuple[FusedEstimator, Measurements]:
    """The fused estimator and the measurements of a scenario (interfaces.md's optional fields)."""
    cfg, kwargs = _scenario_config(s)
    contacts = []
    for k, c in enumerate(s.get('contacts', [])):
        sigma = float(c.get('position_sigma', 0.0))
        if not (np.isfinite(sigma) and sigma >= 0):
            raise ValueError(f'contact {k + 1}: position_sigma must be finite and ≥ 0 (m), got {sigma}')
        contacts.append(ContactMeasurement(None if 'position' not in c else np.asarray(c['position'], dtype=float),
                                           sigma))
    ts = s.get('tracked_shape')
    track, sigma = (None, 0.0) if ts is None else (np.asarray(ts['points'], dtype=float), float(ts['sigma']))
    magnet = 'field' in kwargs
    meas = Measurements(kwargs['field'] if magnet else np.zeros(3), kwargs.get('gradient', np.zeros((3, 3))),
                        contacts, track, sigma, kwargs.get('tip_force'), kwargs.get('tip_moment'), magnet)
    return FusedEstimator(cfg), meas


def scenario_estimator(s: dict) -> tuple[ShapeEstimator, dict]:
    """Build the estimator and the estimate() keyword arguments from a scenario dict."""
    cfg, kwargs = _scenario_config(s)
    return ShapeEstimator(cfg), kwargs


def _scenario_config(s: dict) -> tuple[ManipulatorConfig, dict]:
    """The manipulator and the estimate() keyword arguments (exact contacts) of a scenario."""
    prb = s['prb']
    params = PRBParams.from_dict(prb) if isinstance(prb, dict) else PRBParams.from_string(str(prb))
    rod = RodSpec(float(s['length']), float(s['youngs_modulus']), float(s['second_moment']))
    contacts = s.get('contacts', [])
    arcs = [float(c['arc_length']) for c in contacts]
    positions = [np.asarray(c['position'], dtype=float) for c in contacts if 'position' in c]
    kwargs: dict = {'contacts': positions}
    gravity = np.zeros(3)
    mass, dipole = 0.0, 0.0
    if 'field' in s:
        kwargs['field'] = np.asarray(s['field'], dtype=float)
        kwargs['gradient'] = np.asarray(s.get('field_gradient', np.zeros(9)), dtype=float).reshape(3, 3)
        dipole = float(s.get('dipole_moment', 0.176))
        mass = float(s.get('magnet_mass', 0.0))
        g = s.get('gravity', [0.0, 0.0, -9.81])
        gravity = np.array([0.0, 0.0, -float(g)]) if np.isscalar(g) else np.asarray(g, dtype=float)
    else:
        kwargs['tip_force'] = np.asarray(s.get('tip_force', [0, 0, 0]), dtype=float)
        kwargs['tip_moment'] = np.asarray(s.get('tip_moment', [0, 0, 0]), dtype=float)
    cfg = ManipulatorConfig(rod=rod, params=params, contact_arc_lengths=tuple(arcs), dipole_moment=dipole,
                            magnet_mass=mass, gravity=tuple(gravity), shape_points=int(s.get('shape_points', 25)),
                            dipole_direction=tuple(float(v) for v in s.get('dipole_direction', (1.0, 0.0, 0.0))))
    return cfg, kwargs


def estimate_to_json(est, contact_points=None) -> dict:
    """OUT.json of interfaces.md. A fused estimate carries its force covariance and estimated
    contact positions; a positions-only one (exact fixtures) has zero covariance and the
    manipulator's points at the contacts (`contact_points`)."""
    def arr(a):
        return np.asarray(a, dtype=float).tolist()
    nc = len(est.contact_forces)
    cov = getattr(est, 'force_covariance', None)
    pos = getattr(est, 'contact_positions', None)
    return {
        'contact_force_covariance': arr(np.zeros((nc, 3, 3)) if cov is None else cov),
        'contact_positions': arr(np.zeros((0, 3)) if nc == 0 else (contact_points if pos is None else pos)),
        'contact_forces': arr(est.contact_forces), 'tip_position': arr(est.tip_position),
        'joint_positions': arr(est.joint_positions), 'shape': arr(est.shape_points),
        'converged': bool(est.converged), 'residual': float(est.residual), 'solve_time_s': float(est.solve_time),
        'iterations': int(est.iterations), 'tip_force': arr(est.tip_force), 'tip_moment': arr(est.tip_moment),
    }


def scenario_node_values(s: dict) -> dict:
    """estimator_node parameters that describe the same manipulator as scenario `s` (its
    contacts, magnet and PRB set): what tests, benchmarks and replays give the node."""
    prb = s['prb']
    if not isinstance(prb, dict):
        prb = PRBParams.from_string(str(prb)).to_dict()
    values = {'prb_set': '', 'length': s['length'], 'youngs_modulus': s['youngs_modulus'],
              'second_moment': s['second_moment'],
              'contact_arc_lengths': [float(c['arc_length']) for c in s.get('contacts', [])]}
    if all(k in prb for k in ('gamma1', 'k_eta2', 'k_eta3', 'k_theta2', 'k_theta3')):
        values.update({f'prb.{k}': float(prb[k]) for k in ('gamma1', 'k_eta2', 'k_eta3', 'k_theta2', 'k_theta3')})
    else:
        values.update({f'prb.{k}': [float(v) for v in prb[k]] for k in ('gamma', 'k_eta', 'k_theta')})
    for key in ('dipole_moment', 'magnet_mass', 'gravity'):
        if key in s:
            values[key] = s[key]
    return values
