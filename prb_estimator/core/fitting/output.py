"""
The params YAML that `prb fit` writes.

The ROS 2 params-file form of config/prb_table1.yaml, read by `load_params_file` (`prb solve
--params`), usable as the `prb` object of a `prb estimate` scenario, and loadable by the nodes
(five-parameter models).
"""
from __future__ import annotations

import datetime as _dt

from prb_estimator.core.model.params import PRBParams, RodSpec, SYMMETRIC_NAMES


def _f(v: float) -> str:
    """
    Return the shortest round-trip text of a double that YAML 1.1 also reads as a double.

    YAML 1.1 is what PyYAML and the rcl parser read: the mantissa always has a dot (1e-05 would be
    a string).
    """
    t = repr(float(v))
    if 'e' in t and '.' not in t.split('e')[0]:
        m, e = t.split('e')
        t = f'{m}.0e{e}'
    elif '.' not in t and 'e' not in t:
        t += '.0'
    return t


def _is_symmetric4(params: PRBParams) -> bool:
    return params.n_links == 4 and params == PRBParams.symmetric(*params.symmetric_vector())


def prb_object(params: PRBParams, symmetric_names: bool | None = None) -> dict:
    """
    Return the `prb` mapping.

    The five names for the paper's symmetric model, else the lists gamma, k_eta, k_theta (any
    number of links).
    """
    sym = _is_symmetric4(params) if symmetric_names is None else symmetric_names
    if sym:
        return dict(zip(SYMMETRIC_NAMES, (float(v) for v in params.symmetric_vector())))
    return {
        'gamma': list(params.gamma),
        'k_eta': list(params.k_eta),
        'k_theta': list(params.k_theta),
    }


def fit_params_yaml(
    params: PRBParams, rod: RodSpec, comments=(), symmetric_names: bool | None = None
) -> str:
    """
    Return the ROS params-file text.

    `/**: ros__parameters: prb: {...}` with length, youngs_modulus, second_moment (SI). It also
    sets `prb_set: ''` so that estimator_node uses these `prb.*` values (the five names, or the
    lists of a general / n-link model) instead of a named table. `comments` go on top.
    """
    prb = prb_object(params, symmetric_names)
    lines = [f'# {c}' for c in comments]
    lines.append(
        f'# written by `prb fit` on {_dt.datetime.now().isoformat(timespec="seconds")}; SI units'
    )
    lines += ['/**:', '  ros__parameters:']
    lines.append("    prb_set: ''                # use the prb.* values below (estimator_node)")
    lines.append('    prb:')
    for k, v in prb.items():
        if isinstance(v, list):
            lines.append(f'      {k}: [{", ".join(_f(x) for x in v)}]')
        else:
            lines.append(f'      {k}: {_f(v)}')
    lines += [
        f'    length: {_f(rod.length)}   # m',
        f'    youngs_modulus: {_f(rod.youngs_modulus)}   # Pa',
        f'    second_moment: {_f(rod.second_moment)}   # m^4',
    ]
    return '\n'.join(lines) + '\n'
