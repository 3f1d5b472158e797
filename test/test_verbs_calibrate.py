"""
`prb calibrate BAG`.

A calibration run of the perturbed Cosserat rod written as a bag (the topics the lab records:
field, field_gradient, constraints, tracker/shape, fixture_<i>/wrench, experiment/frame) gives the
same calibration as the pure core on the same frames, a params file the estimator's loader accepts,
and a JSON report; bad input is a one-line error.
"""
import json

import numpy as np
import pytest
import yaml
from rclpy.serialization import serialize_message
from std_msgs.msg import Header

from msg_adapters import geometry as geo, magnetic as mag, time as tm
from prb_estimator.core.parameters.estimator_node import SCHEMA
from prb_estimator.core.parameters.files import load
from prb_estimator.ros.bag.writer import BagWriter
from prb_estimator.core.estimation.calibration import Prior, calibrate
from prb_estimator.cli.main import main as prb
from test_estimation_calibration import ARCS, NOMINAL, PERTURBED, SIG_C, SIG_F, SIG_S, run

NS = '/cal'
T0, SEC, MS = 1_700_000_000_000_000_000, 1_000_000_000, 1_000_000
NODE = {
    'prb_set': 'table1',
    'contact_arc_lengths': list(ARCS),
    'gravity': [0.0, 0.0, -9.81],
    'constraint_sigma': SIG_C,
    'shape_sigma': SIG_S,
    'shape_point_spacing': 0.0,         # the frames' tracked points have independent noise
    'shape_offset_sigma': 0.0,
    'shape_rotation_sigma': 0.0,
}


def write_bag(path, frames):
    w = BagWriter(path)
    types = {
        'field': 'sensor_msgs/msg/MagneticField',
        'field_gradient': 'std_msgs/msg/Float64MultiArray',
        'constraints': 'geometry_msgs/msg/PoseArray',
        'tracker/shape': 'nav_msgs/msg/Path',
        'experiment/frame': 'std_msgs/msg/Header',
        'fixture_1/wrench': 'geometry_msgs/msg/WrenchStamped',
        'fixture_2/wrench': 'geometry_msgs/msg/WrenchStamped',
    }
    for t, ty in types.items():
        w.add_topic(f'{NS}/{t}', ty)

    def put(t, msg, log):
        w.write(f'{NS}/{t}', serialize_message(msg), log)
    for k, m in enumerate(frames):
        t = T0 + (k + 1) * SEC
        st = tm.ns_to_stamp(t - 50 * MS)
        P = np.array([c.position for c in m.contacts])
        put(
            'constraints',
            geo.np_to_pose_array(P, np.stack([np.eye(3)] * 2), st, 'prb_base'),
            t - 60 * MS,
        )
        put('field_gradient', mag.np_to_gradient(m.gradient), t - 55 * MS)
        put('field', mag.np_to_field(m.field, st, 'world'), t - 50 * MS)
        put(
            'tracker/shape',
            geo.np_to_path(
                m.tracked_shape, np.stack([np.eye(3)] * len(m.tracked_shape)), st, 'prb_base'
            ),
            t - 40 * MS,
        )
        for i, c in enumerate(m.contacts, start=1):     # a K3D40 reads the force on itself
            put(
                f'fixture_{i}/wrench',
                geo.wrench_stamped(-c.force, np.zeros(3), st, f'fixture_{i}'),
                t - 30 * MS,
            )
        put('experiment/frame', Header(stamp=tm.ns_to_stamp(t), frame_id=str(k)), t)
    w.close()


@pytest.fixture(scope='module')
def calibration_bag(tmp_path_factory):
    frames, _ = run(PERTURBED, 6, 21)
    path = tmp_path_factory.mktemp('cal') / 'cal_bag'
    write_bag(path, frames)
    return path, frames


def test_prb_calibrate_writes_a_params_file_the_estimator_loads(calibration_bag, tmp_path, capsys):
    path, frames = calibration_bag
    pfile = tmp_path / 'nominal.yaml'
    pfile.write_text(yaml.safe_dump({'/**/estimator_node': {'ros__parameters': NODE}}))
    out, rep = tmp_path / 'calibrated.yaml', tmp_path / 'calibration.json'
    code = prb(
        [
            'calibrate',
            str(path),
            '--out',
            str(out),
            '--params',
            str(pfile),
            '--report',
            str(rep),
            '--sensor-sigma',
            str(SIG_F),
            '--quiet',
        ]
    )
    text = capsys.readouterr().out
    assert code == 0, text
    assert 'calibrating from 6 frame(s)' in text and 'stiffness_scale' in text
    d = json.loads(rep.read_text())
    # the frames, not the bag
    ref = calibrate(NOMINAL, frames, Prior.around(NOMINAL), registration=True, fixtures=True)
    for n in ref.names:
        assert d['values'][n] == pytest.approx(ref.values[n], rel=1e-6, abs=1e-9)
        assert d['sigmas'][n] == pytest.approx(ref.sigmas[n], rel=1e-4)
    got = yaml.safe_load(out.read_text())['/**/estimator_node']['ros__parameters']
    assert set(got) == {
        'youngs_modulus',
        'dipole_moment',
        'dipole_tilt',
        'magnet_mass',
        'stiffness_sigma',
        'tracked_shape_offset',
        'shape_offset_sigma',
        'shape_rotation_sigma',
        'calibration_covariance',
        'constraint_offsets',
        'constraint_sigma',
    }
    np.testing.assert_allclose(
        np.reshape(got['constraint_offsets'], (2, 3))[:, 1:], ref.fixture_corrections, atol=1e-12
    )
    # the model's covariance for the estimator: relative EI, |μ|, tilt, mass (the report's first
    # 5×5)
    C = np.reshape(got['calibration_covariance'], (5, 5))
    S = np.asarray(d['covariance'])[:5, :5]
    s = ref.values['stiffness_scale']
    np.testing.assert_allclose(C[1:, 1:], S[1:, 1:], rtol=1e-6, atol=0)
    np.testing.assert_allclose(C[0, 0], S[0, 0] / s ** 2, rtol=1e-6)
    np.testing.assert_allclose(C[0, 1:], S[0, 1:] / s, rtol=1e-6, atol=1e-30)
    np.testing.assert_allclose(got['tracked_shape_offset'], ref.registration, atol=1e-12)
    # far tighter than the 0.5 mm prior
    assert 0 < got['shape_offset_sigma'] < 0.1e-3
    assert got['stiffness_sigma'] == pytest.approx(
        ref.sigmas['stiffness_scale'] / ref.values['stiffness_scale']
    )
    # the node's loader, nominal file first
    merged = load(SCHEMA, [pfile, out], namespace='/demo').values
    assert merged['youngs_modulus'] == pytest.approx(
        300e6 * ref.values['stiffness_scale'], rel=1e-6
    )
    assert merged['dipole_tilt'] == pytest.approx(
        [ref.values['dipole_tilt_y'], ref.values['dipole_tilt_z']]
    )
    assert (
        merged['magnet_mass'] == pytest.approx(ref.values['magnet_mass'])
        and merged['prb_set'] == 'table1'
    )
    assert np.shape(d['covariance']) == (12, 12)


@pytest.mark.parametrize('extra, word', [
    (['--prior', '0.1,0.05'], '--prior'),
    (['--shape-sigma', '0'], '--shape-sigma'),
    (['--param', 'contact_arc_lengths:=[0.03]'], 'fixture_<i>/wrench'),
])
def test_bad_calibrate_input(calibration_bag, tmp_path, capsys, extra, word):
    path, _ = calibration_bag
    pfile = tmp_path / 'nominal.yaml'
    pfile.write_text(yaml.safe_dump({'/**/estimator_node': {'ros__parameters': NODE}}))
    code = prb(
        [
            'calibrate',
            str(path),
            '--out',
            str(tmp_path / 'o.yaml'),
            '--params',
            str(pfile),
            '--quiet',
        ]
        + extra
    )
    err = capsys.readouterr().err
    assert code == 2 and word in err and err.count('\n') == 1 and 'Traceback' not in err


def test_calibrate_missing_bag(tmp_path, capsys):
    assert (
        prb(
            [
                'calibrate',
                str(tmp_path / 'nope'),
                '--out',
                str(tmp_path / 'o.yaml'),
                '--params',
                'none',
            ]
        )
        == 2
    )
    assert 'nope' in capsys.readouterr().err
