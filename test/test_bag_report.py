"""Report numbers on a synthetic bag whose errors are known by construction."""
import csv
import math

import numpy as np
import pytest
import yaml
from rclpy.serialization import serialize_message
from std_msgs.msg import Header, String

from msg_adapters import geometry as geo, magnetic as mag, time as tm
from prb_estimator.ros.bag.report import report
from prb_estimator.ros.bag.writer import BagWriter

NS = '/demo'
T0 = 1_700_000_000_000_000_000
SEC = 1_000_000_000
MS = 1_000_000
N = 8
D_EST, D_TRACK = 0.5e-3, 0.2e-3          # shape offsets: estimate +y, tracker +z (m)
# sensor 1 frame in prb_base: 90° about x
R1 = np.array([[1.0, 0, 0], [0, 0, -1.0], [0, 1.0, 0]])


def truth_forces(k):
    return (np.array([0.0, 0.10 + 0.01 * k, -0.05]), np.array([0.0, -0.06, 0.04 + 0.005 * k]))


def est_errors(k):
    """Estimate − truth, N: F1 y alternates ±0.5 mN, F1 z +0.3 mN; F2 y +1 / −3 mN."""
    return (
        np.array([0.0, 0.5e-3 * (-1) ** k, 0.3e-3]),
        np.array([0.0, 1e-3 if k % 2 == 0 else -3e-3, 0.0]),
    )


# sensor 2 reads the manipulator force + 0.2 mN in y
SENSOR2_BIAS = np.array([0.0, 0.2e-3, 0.0])


def arc(n=30, L=0.082, radius=0.2):
    th = np.linspace(0.0, L / radius, n)
    return np.stack([radius * np.sin(th), radius * (1 - np.cos(th)), np.zeros(n)], axis=1)


def build_bag(path, frames=True, lapse=None, dropped=('9',), sim_parameters=None,
              next_truth_first=False):
    """
    Write a synthetic bag whose errors are known by construction.

    `lapse`: the step during which the coil watchdog zeroed the currents (coil_state says so
    and the estimate drops to zero) and the steps the demo dropped (experiment/dropped, the
    frame ids `dropped`). `sim_parameters`: sim_rig_node's parameters, latched on
    /sim_rig_node/parameters as the params-file YAML. `next_truth_first`: the recorder logs each
    frame mark 50 ms late, after the true shape of the next step (2 mm off, stamped after the
    mark) and before that step's estimate.
    """
    w = BagWriter(path)
    if sim_parameters is not None:
        w.add_topic('/sim_rig_node/parameters', 'std_msgs/msg/String')
        text = yaml.safe_dump({'/sim_rig_node': {'ros__parameters': sim_parameters}})
        w.write('/sim_rig_node/parameters', serialize_message(String(data=text)), T0 - SEC)
    topics = {f'{NS}/prb/contact_{i}/wrench': 'geometry_msgs/msg/WrenchStamped' for i in (1, 2)}
    topics.update(
        {f'{NS}/sim/contact_{i}/wrench': 'geometry_msgs/msg/WrenchStamped' for i in (1, 2)}
    )
    topics.update({f'{NS}/fixture_{i}/wrench': 'geometry_msgs/msg/WrenchStamped' for i in (1, 2)})
    topics.update(
        {
            f'{NS}/prb/shape': 'nav_msgs/msg/Path',
            f'{NS}/tracker/shape': 'nav_msgs/msg/Path',
            f'{NS}/sim/shape': 'nav_msgs/msg/Path',
            f'{NS}/prb/tip_pose': 'geometry_msgs/msg/PoseStamped',
            f'{NS}/field': 'sensor_msgs/msg/MagneticField',
            f'{NS}/experiment/frame': 'std_msgs/msg/Header',
        }
    )
    if lapse is not None:
        topics.update(
            {
                f'{NS}/coil_state': 'std_msgs/msg/String',
                f'{NS}/experiment/dropped': 'std_msgs/msg/Header',
            }
        )
    for t, ty in topics.items():
        w.add_topic(t, ty)

    def put(topic, msg, log):
        w.write(topic, serialize_message(msg), log)

    P = arc()
    Rs = np.stack([np.eye(3)] * len(P))
    if lapse is not None:
        put(f'{NS}/coil_state', String(data='commanding (field + force)'), T0)
    for k in range(N):
        t = T0 + (k + 1) * SEC
        if k == lapse:
            put(
                f'{NS}/coil_state',
                String(data='timeout: no field_command for > 0.5 s'),
                t - 100 * MS,
            )
            put(f'{NS}/coil_state', String(data='commanding (field + force)'), t + 10 * MS)
        # the field's stamp (≠ its log time)
        stamp = tm.ns_to_stamp(t - 30 * MS)
        put(f'{NS}/field', mag.np_to_field([0, 0.01, 0], stamp, 'world'), t - 25 * MS)
        F, E = truth_forces(k), est_errors(k)
        # the estimate follows the zeroed field; the truth lags
        if k == lapse:
            E = (-F[0], -F[1])
        for i in (1, 2):
            put(
                f'{NS}/prb/contact_{i}/wrench',
                geo.wrench_stamped(
                    F[i - 1] + E[i - 1],
                    np.zeros(3),
                    stamp,
                    # latency 5 ms
                    'prb_base',
                ),
                t - 20 * MS,
            )
            put(
                f'{NS}/sim/contact_{i}/wrench',
                geo.wrench_stamped(F[i - 1], np.zeros(3), stamp, 'prb_base'),
                t - 40 * MS,
            )  # the truth of the state, before the estimate
            on_manip = F[i - 1] + (SENSOR2_BIAS if i == 2 else 0.0)
            # force on the sensor, own frame
            f_sensor = -(R1.T @ on_manip) if i == 1 else -on_manip
            # ±0.1 mN noise, mean 0 over 4
            for j in range(6):
                noise = np.array([0.0, 1e-4, -1e-4]) * (-1) ** j
                put(
                    f'{NS}/fixture_{i}/wrench',
                    geo.wrench_stamped(
                        f_sensor + noise,
                        np.zeros(3),
                        tm.ns_to_stamp(t - (60 - j) * MS),
                        f'fixture_{i}',
                    ),
                    t - (60 - j) * MS,
                )
        put(f'{NS}/sim/shape', geo.np_to_path(P, Rs, stamp, 'prb_base'), t - 40 * MS)
        put(
            f'{NS}/prb/shape',
            geo.np_to_path(P + [0, D_EST, 0], Rs, stamp, 'prb_base'),
            t - 20 * MS,
        )
        put(
            f'{NS}/prb/tip_pose',
            geo.pose_stamped(P[-1] + [0, D_EST, 0], np.eye(3), stamp, 'prb_base'),
            t - 20 * MS,
        )
        put(
            f'{NS}/tracker/shape',
            geo.np_to_path(P + [0, 0, D_TRACK], Rs, stamp, 'prb_base'),
            t - 35 * MS,
        )
        if frames:
            log = t
            if next_truth_first:
                put(f'{NS}/sim/shape',
                    geo.np_to_path(P + [0, 0, 2e-3], Rs, tm.ns_to_stamp(t + 10 * MS), 'prb_base'),
                    t + 20 * MS)
                log = t + 50 * MS
            put(f'{NS}/experiment/frame', Header(stamp=tm.ns_to_stamp(t), frame_id=str(k)), log)
    if lapse is not None:
        for j, fid in enumerate(dropped):
            put(
                f'{NS}/experiment/dropped',
                Header(stamp=tm.ns_to_stamp(T0 + N * SEC + j * MS), frame_id=fid),
                T0 + N * SEC + (j + 1) * MS,
            )
    if frames:   # a late frame with nothing fresh: every value is older than max_age, so left out
        t = T0 + (N + 6) * SEC
        put(f'{NS}/experiment/frame', Header(stamp=tm.ns_to_stamp(t), frame_id='late'), t)
    w.close()
    return path


@pytest.fixture(scope='module')
def rep(tmp_path_factory):
    d = tmp_path_factory.mktemp('rep')
    return (
        report(build_bag(d / 'synthetic'), d / 'out', sensor_rotations={1: R1}, sensor_window=4),
        d,
    )


def test_force_errors_known_by_construction(rep):
    r, _ = rep
    assert r.sampling == 'at each experiment/frame' and r.n_samples == N + 1
    f = r.forces
    assert f[(1, 'y', 'truth')].n == N                       # the late frame is left out
    assert f[(1, 'y', 'truth')].mae == pytest.approx(0.5, abs=1e-9)
    assert f[(1, 'y', 'truth')].rms == pytest.approx(0.5, abs=1e-9)
    assert f[(1, 'y', 'truth')].bias == pytest.approx(0.0, abs=1e-9)
    assert f[(1, 'z', 'truth')].mae == pytest.approx(0.3, abs=1e-9)
    assert f[(2, 'y', 'truth')].mae == pytest.approx(2.0, abs=1e-9)
    assert f[(2, 'y', 'truth')].rms == pytest.approx(math.sqrt(5.0), abs=1e-9)
    assert f[(2, 'y', 'truth')].bias == pytest.approx(-1.0, abs=1e-9)
    # sensor 1 is rotated and measures −force: mapped back, it agrees with the truth exactly
    for a in 'xyz':
        assert f[(1, a, 'sensor')].mae == pytest.approx(f[(1, a, 'truth')].mae, abs=1e-9)
        assert r.sensor_vs_truth[(1, a)].mae == pytest.approx(0.0, abs=1e-9)
    # sensor 2 has a +0.2 mN bias in y: est − sensor = (+1 − 0.2, −3 − 0.2) mN
    assert f[(2, 'y', 'sensor')].mae == pytest.approx(2.0, abs=1e-9)
    assert f[(2, 'y', 'sensor')].rms == pytest.approx(math.sqrt((0.8**2 + 3.2**2) / 2), abs=1e-9)
    assert r.sensor_vs_truth[(2, 'y')].mae == pytest.approx(0.2, abs=1e-9)


def test_shape_tip_and_latency(rep):
    r, _ = rep
    s_sum, s_mean = r.shape['truth']                          # Eq. 29: every point off by D_EST
    assert s_mean.n == N
    assert s_mean.mae == pytest.approx(D_EST * 1e3, rel=1e-6)
    assert s_sum.mae == pytest.approx(25 * D_EST * 1e3, rel=1e-6)
    assert r.shape['tracker'][1].mae == pytest.approx(math.hypot(D_EST, D_TRACK) * 1e3, rel=1e-6)
    assert r.shape['tracker_vs_truth'][1].mae == pytest.approx(D_TRACK * 1e3, rel=1e-6)
    assert r.tip['truth'].mae == pytest.approx(D_EST * 1e3, rel=1e-6)
    assert r.tip['tracker'].mae == pytest.approx(math.hypot(D_EST, D_TRACK) * 1e3, rel=1e-6)
    assert r.latency_ms.n == N and r.latency_median_ms == pytest.approx(5.0, abs=1e-6)
    assert not any('prb/contact' in m or 'fixture' in m or 'sim/' in m for m in r.missing)


def test_a_mark_logged_after_the_next_truth_samples_its_own_step(tmp_path):
    # by the messages' stamps, not by when the recorder logged them: the same errors as above
    r = report(build_bag(tmp_path / 'late', next_truth_first=True), tmp_path / 'out',
               sensor_rotations={1: R1}, sensor_window=4)
    assert r.shape['truth'][1].n == N
    assert r.shape['truth'][1].mae == pytest.approx(D_EST * 1e3, rel=1e-6)
    assert r.shape['tracker_vs_truth'][1].mae == pytest.approx(D_TRACK * 1e3, rel=1e-6)
    assert r.tip['truth'].mae == pytest.approx(D_EST * 1e3, rel=1e-6)


def test_csv_plots_and_table(rep):
    r, d = rep
    with open(d / 'out' / 'report.csv') as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == N + 1 and [x['step'] for x in rows] == [str(k) for k in range(N)] + [
        'late'
    ]
    F, E = truth_forces(3), est_errors(3)
    assert float(rows[3]['F1y_est_mN']) == pytest.approx((F[0][1] + E[0][1]) * 1e3, abs=1e-9)
    assert float(rows[3]['F2y_sensor_mN']) == pytest.approx(
        (F[1][1] + SENSOR2_BIAS[1]) * 1e3, abs=1e-9
    )
    assert rows[-1]['F1y_est_mN'] == ''                       # stale at the late frame
    for k in ('forces_plot', 'shape_plot'):
        assert (d / 'out').joinpath(r.files[k].split('/')[-1]).stat().st_size > 10_000
    text = r.table()
    assert 'F2 y' in text and 'estimate vs truth' in text and 'latency' in text


def test_sign_and_sampling_options(tmp_path):
    bag = build_bag(tmp_path / 'noframes', frames=False)
    r = report(bag, None, sensor_rotations={1: R1}, sensor_window=4)
    # one sample per estimate
    assert r.n_samples == N and 'every' in r.sampling
    assert any('experiment/frame' in m for m in r.missing)
    assert r.forces[(1, 'y', 'truth')].mae == pytest.approx(0.5, abs=1e-9)
    # without the sign flip the sensor would read the opposite force: the error is 2|F| instead
    r2 = report(bag, None, sensor_rotations={1: R1}, sensor_window=4, sensor_sign=1.0)
    F = np.array([truth_forces(k)[0][1] for k in range(N)])
    E = np.array([est_errors(k)[0][1] for k in range(N)])
    assert r2.forces[(1, 'y', 'sensor')].mae == pytest.approx(
        np.mean(np.abs(2 * F + E)) * 1e3, rel=1e-9
    )


def test_summary_is_json(rep):
    import json
    r, _ = rep
    s = json.loads(json.dumps(r.summary()))
    assert s['samples'] == N + 1 and not s['partial']
    assert s['forces']['F2y']['est_vs_truth_mN']['mae'] == pytest.approx(2.0, abs=1e-9)
    assert s['shape_error_mm']['truth']['per_point_mean']['mae'] == pytest.approx(
        D_EST * 1e3, rel=1e-6
    )
    assert s['latency_ms']['median'] == pytest.approx(5.0, abs=1e-6)


def test_frames_without_commanding_coils_are_left_out_and_counted(tmp_path):
    """
    Check that frames without commanding coils are left out and counted.

    A frame marked while the coil watchdog had zeroed the currents (coil_state) is
    excluded, a step the demo dropped is counted; the errors are those of the clean frames.
    """
    r = report(
        build_bag(tmp_path / 'lapse', lapse=3),
        tmp_path / 'out',
        sensor_rotations={1: R1},
        sensor_window=4,
    )
    assert r.frames_excluded == ['3'] and r.frames_dropped == ['9']
    assert r.n_samples == N and '2 left out' in r.sampling
    f = r.forces[(1, 'z', 'truth')]
    # no 50 mN outlier from step 3
    assert f.n == N - 1 and f.mae == pytest.approx(0.3, abs=1e-9)
    assert 'dropped by the demo' in r.table()
    s = r.summary()
    assert s['frames_excluded'] == ['3'] and s['frames_dropped'] == ['9']


def test_left_out_steps_name_their_reasons(tmp_path):
    """
    Check that every step left out is named with its own reason, counted per reason.

    The demo's experiment/dropped frame ids are '<index>:<reason>' (a plain '<index>' from an
    older bag: reason not recorded); a step marked while coil_state was not commanding is the
    report's own reason.
    """
    from prb_estimator.core.evaluation.report import EXCLUDED_REASON, NO_REASON
    dropped = ('9:wait exceeded', '10:coils not commanding', '11:truth not settled',
               '12:coils not commanding', '13')
    r = report(build_bag(tmp_path / 'reasons', lapse=3, dropped=dropped), None,
               sensor_rotations={1: R1}, sensor_window=4)
    assert r.frames_dropped == ['9', '10', '11', '12', '13'] and r.frames_excluded == ['3']
    assert r.left_out == {'wait exceeded': ['9'], 'coils not commanding': ['10', '12'],
                          'truth not settled': ['11'], NO_REASON: ['13'],
                          EXCLUDED_REASON: ['3']}
    assert r.sampling == ('at each experiment/frame (6 left out: 1 wait exceeded, 2 coils not '
                          f'commanding, 1 truth not settled, 1 {NO_REASON}, 1 {EXCLUDED_REASON})')
    table = r.table()
    assert '  coils not commanding: 2 (steps 10, 12)' in table
    assert '  wait exceeded: 1 (step 9)' in table and '  truth not settled: 1 (step 11)' in table
    assert f'  {EXCLUDED_REASON}: 1 (step 3)' in table
    assert r.summary()['frames_left_out']['coils not commanding'] == ['10', '12']
    assert r.n_samples == N


def test_the_simulated_lab_says_what_its_truth_was(tmp_path):
    """
    Check that a bag of the simulated lab says its realism, from sim_rig_node's parameters.

    'ideal' is the estimator's own model: "model-form error only"; 'lab' names the seed of the
    draw; a bag without the snapshot (a real rig) says nothing of it.
    """
    from prb_estimator.core.sim.realism import IDEAL_LABEL, LAB_LABEL
    common = {'seed': 1, 'lab': {'youngs_modulus_rel': 0.1}}
    ideal = report(build_bag(tmp_path / 'ideal', sim_parameters={**common, 'realism': 'ideal'}))
    assert ideal.realism == 'ideal' and ideal.realism_label == IDEAL_LABEL
    assert IDEAL_LABEL == 'model-form error only'
    assert 'simulated lab: model-form error only' in ideal.table()
    s = ideal.summary()
    assert s['realism'] == 'ideal' and s['realism_label'] == IDEAL_LABEL
    lab = report(build_bag(tmp_path / 'lab', sim_parameters={**common, 'realism': 'lab',
                                                             'realism_seed': 3}))
    assert lab.realism_label == LAB_LABEL.format(seed=3) and 'seed 3' in lab.table()
    rig = report(build_bag(tmp_path / 'rig'))
    assert rig.realism == rig.realism_label == '' and 'simulated lab' not in rig.table()
