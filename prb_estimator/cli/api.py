"""Pure helpers shared by the `prb` verbs (file formats of interfaces.md), no argparse here."""
from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np

from prb_estimator.estimator import ManipulatorConfig, ShapeEstimator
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
    for key in ('length', 'youngs_modulus', 'second_moment', 'prb'):
        if key not in s:
            raise ValueError(f'{path}: missing "{key}"')
    return s


def scenario_estimator(s: dict) -> tuple[ShapeEstimator, dict]:
    """Build the estimator and the estimate() keyword arguments from a scenario dict."""
    prb = s['prb']
    params = PRBParams.from_dict(prb) if isinstance(prb, dict) else PRBParams.from_string(str(prb))
    rod = RodSpec(float(s['length']), float(s['youngs_modulus']), float(s['second_moment']))
    contacts = s.get('contacts', [])
    arcs = [float(c['arc_length']) for c in contacts]
    positions = [np.asarray(c['position'], dtype=float) for c in contacts]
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
                            magnet_mass=mass, gravity=tuple(gravity), shape_points=int(s.get('shape_points', 25)))
    return ShapeEstimator(cfg), kwargs


def estimate_to_json(est) -> dict:
    def arr(a):
        return np.asarray(a, dtype=float).tolist()
    return {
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
