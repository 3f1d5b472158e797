"""
Calibrate the estimator's model from a calibration bag into a params file.

Stiffness scale, |μ|, dipole tilt and magnet mass (and the tracked shape's offset, where the
fixtures are) with their uncertainties, from the frames of a calibration run
(prb_estimator.ros.bag.calibration_frames) around the nominal estimator parameters; the result
is a params file estimator_node loads after its own, and optionally a JSON report. `prb
calibrate` and the demo's lab comparison run it.
"""
from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np
import yaml

from prb_estimator.core.input_files import check_output_path, write_text

# the least value of each sigma (constraint_sigma 0: the fixture positions are held exactly)
SIGMA_FLOORS = {'constraint_sigma': 0.0, 'shape_sigma': 1e-12, 'sensor_sigma': 1e-12}


@dataclass(frozen=True)
class CalibrationSettings:
    """What a calibration starts from, what it estimates and how it weighs the measurements."""

    # the nominal estimator params file ('default': config/estimator.yaml; None: the node's
    # defaults) and 'NAME:=VALUE' overrides over it
    params: str | None = 'default'
    overrides: tuple = ()
    namespace: str | None = None            # of the topics (None: detected)
    constraint_sigma: float | None = None   # m, of the measured fixture positions (None: params)
    shape_sigma: float | None = None        # m, of each tracked point (None: the params')
    sensor_sigma: float | None = 2e-3       # N per axis (None: the force sensors are not used)
    # 1-sigma tolerances: relative stiffness, relative |μ|, tilt (deg), relative mass
    prior: tuple = (0.10, 0.05, 3.0, 0.05)
    registration: bool = True               # estimate the tracked shape's offset too
    # estimate where the fixtures are (needs the force sensors and a constraint sigma > 0)
    fixtures: bool = True
    frame_topic: str = 'experiment/frame'   # the settled-step marks the frames are taken at


@dataclass
class BagCalibration:
    """A calibration's outcome: the fit, the estimator parameters written, the inputs' counts."""

    result: object          # prb_estimator.core.estimation.calibration.CalibrationResult
    node: dict              # the estimator_node parameters of the params file
    frames: int
    notes: list


def check_sigma(name: str, value: float, label: str | None = None) -> None:
    """Raise ValueError (naming label, else name) if a sigma is not finite or below its floor."""
    lo = SIGMA_FLOORS[name]
    if not (math.isfinite(value) and value >= lo):
        raise ValueError(f'{label or name} must be finite and {"> 0" if lo else "≥ 0"}, '
                         f'got {value}')


def calibrate_bag(bag, out, settings: CalibrationSettings = CalibrationSettings(),
                  report=None, log: Callable[[str], None] | None = None,
                  progress: Callable[[str], None] | None = None) -> BagCalibration:
    """
    Calibrate from the bag, write the params file `out` (and the JSON `report`), return it.

    `log` gets the notes on the frames, the parameter table and the files written; `progress`
    a line per iteration. Raises ValueError on bad settings or parameters, BagError on a bag
    that holds no calibration run, OSError on a path that cannot be written (checked first).
    """
    from msg_adapters import geometry as geo
    from prb_estimator.core.estimation.calibration import (NAMES, REGISTRATION_NAMES,
                                                           REGISTRATION_UNITS, UNITS, Prior,
                                                           calibrate, fixture_names)
    from prb_estimator.core.estimation.config import config_from_values
    from prb_estimator.core.estimation.frames import BasePose
    from prb_estimator.ros.bag.calibration_frames import calibration_frames
    from prb_estimator.ros.bag.replay import load_values

    def say(text):
        if log is not None:
            log(text)
    check_output_path(out)                      # before a minute of calibration, not after it
    if report:
        check_output_path(report)
    s = settings
    values = load_values(s.params, list(s.overrides))
    p, R = geo.pose7_to_np(values['base_pose'])
    base = BasePose(p, R)
    nominal = config_from_values(values, base)
    sig_c = values['constraint_sigma'] if s.constraint_sigma is None else s.constraint_sigma
    sig_s = values['shape_sigma'] if s.shape_sigma is None else s.shape_sigma
    check_sigma('constraint_sigma', sig_c)
    check_sigma('shape_sigma', sig_s)
    if s.sensor_sigma is not None:
        check_sigma('sensor_sigma', s.sensor_sigma)
    n_contacts = len(nominal.contact_arc_lengths)
    frames, notes = calibration_frames(
        bag, n_contacts, base, sig_c, sig_s, s.sensor_sigma, s.namespace,
        registration=(values['shape_offset_sigma'], values['shape_rotation_sigma']),
        shape_point_spacing=values['shape_point_spacing'], frame_topic=s.frame_topic)
    for n in notes:
        say(f'note: {n}')
    say(f'calibrating from {len(frames)} frame(s) of {bag}')
    prior = Prior.around(nominal, *s.prior)

    registration = s.registration
    fixtures = s.fixtures and s.sensor_sigma is not None and sig_c > 0
    res_names = NAMES + (REGISTRATION_NAMES if registration else ())
    if fixtures:
        res_names = res_names + fixture_names(n_contacts)

    def on_iteration(it, cost, pv):
        if progress is not None:
            progress(f'  iteration {it}: cost {cost:.4g}  '
                     + '  '.join(f'{n}={v:.5g}' for n, v in zip(res_names, pv)))
    res = calibrate(nominal, frames, prior, registration=registration, fixtures=fixtures,
                    progress=on_iteration)
    names = res.names
    p0, s0 = prior.arrays(registration)
    if fixtures:
        p0 = np.concatenate([p0, np.zeros(len(names) - len(p0))])
        s0 = np.concatenate([s0, np.full(len(names) - len(s0), sig_c)])
    units = UNITS + (REGISTRATION_UNITS if registration else ()) \
        + ('m',) * (len(names) - len(UNITS) - 3 * registration)
    say(f'{"parameter":<16} {"nominal":>12} {"calibrated":>12} {"1 sigma":>10}')
    for n, u, a in zip(names, units, p0):
        say(f'{n:<16} {a:>12.5g} {res.values[n]:>12.5g} {res.sigmas[n]:>10.2g} {u}')
    say(f'chi2/dof {res.chi2_per_dof:.3f}, {res.iterations} iteration(s), '
        f'{"converged" if res.converged else "NOT converged"}, {res.solve_time:.1f} s')
    node = res.node_values(values['youngs_modulus'])
    sig = res.sigmas
    header = ('# estimator_node calibration by `prb calibrate` (load after the nominal params '
              'file)\n'
              f'# from {bag}: {len(frames)} frames, chi2/dof {res.chi2_per_dof:.3f}\n'
              f'# 1 sigma: youngs_modulus {values["youngs_modulus"] * sig["stiffness_scale"]:.4g}'
              f' Pa, dipole_moment {sig["dipole_moment"]:.3g} A m^2, dipole_tilt '
              f'[{sig["dipole_tilt_y"]:.3g}, {sig["dipole_tilt_z"]:.3g}] rad, magnet_mass '
              f'{sig["magnet_mass"]:.3g} kg\n')
    write_text(Path(out), header + yaml.safe_dump(
        {'/**/estimator_node': {'ros__parameters': node}}, sort_keys=False))
    say(f'wrote {Path(out)}')
    if report:
        rep = {'bag': str(bag), 'frames': len(frames), 'values': res.values,
               'sigmas': res.sigmas, 'nominal': dict(zip(names, map(float, p0))),
               'prior_sigmas': dict(zip(names, map(float, s0))),
               'covariance': np.asarray(res.covariance).tolist(), 'names': list(names),
               'chi2_per_dof': res.chi2_per_dof, 'iterations': res.iterations,
               'converged': res.converged, 'node_parameters': node, 'notes': notes}
        write_text(report, json.dumps(rep, indent=2))
    return BagCalibration(res, node, len(frames), notes)
