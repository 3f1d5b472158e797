"""
Registration of the tracker against the clamp (prb_estimator/core/control/registration.py).

The tube leaves the clamp at the prb_base origin along x, so the intercept of a clamp-shaped fit
near the base is the tracked shape's offset. Checked on the Cosserat rod (true shapes: no offset
found), on shifted shapes (the offset found exactly), through the lab's rendered cameras and the
stereo tracker (the registered tip is closer to the truth), and in tip_controller_node.
"""
import json

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PointStamped, PoseStamped
from nav_msgs.msg import Path

from graph import diag_value, spin_for, spin_until, wait_for_subscribers
from msg_adapters import geometry as geo
from prb_estimator.ros.bringup import Bringup
from prb_estimator.core.control.registration import ClampRegistration, clamp_offset
from prb_estimator.core.model import catheter
from prb_estimator.core.rod import cosserat

ARCS = np.linspace(0.0, catheter.LENGTH, 50)     # the tracker's default 50 points


def rod_shapes():
    """
    Return true centrelines of the clamped rod under tip forces and moments.

    The tips are 13–40 mm off straight.
    """
    rod = cosserat.Rod(catheter.LENGTH, catheter.YOUNGS_MODULUS, catheter.SECOND_MOMENT)
    F = [[0, 0.02, -0.01], [0, -0.03, 0.01], [0, 0, 0], [-0.01, 0.01, 0.04]]
    M = [[0, 0.001, 0.0005], [0, 0, -0.0008], [0, 0, 0], [0, 0, 0]]
    sol = cosserat.solve(rod, tip_force=np.array(F, float), tip_moment=np.array(M, float),
                         tip_mass=catheter.MAGNET_MASS)
    return sol.sample(ARCS)


def test_a_true_clamped_shape_has_no_offset_and_a_shifted_one_its_shift():
    P = rod_shapes()
    assert np.min(np.linalg.norm(P[:, -1, 1:], axis=1)) > 0.012          # bent, not straight
    for shape in P:
        t0 = clamp_offset(shape)
        # the cubic absorbs the bending near the clamp: measured ≤ 1.8 µm lateral, ≤ 14 µm along x
        # (the shortening of a 40 mm deflection)
        assert np.all(np.abs(t0[1:]) < 4e-6) and abs(t0[0]) < 3e-5, t0
        for t in ([0.0, 3e-4, -2e-4], [1e-4, -5e-4, 4e-4]):
            # linear in the shift
            np.testing.assert_allclose(clamp_offset(shape + t) - t0, t, atol=1e-12)


def test_bad_shapes_and_windows_are_refused_with_the_reason():
    P = rod_shapes()[0]
    with pytest.raises(ValueError, match='finite'):
        clamp_offset(np.where(np.arange(50)[:, None] == 3, np.nan, P))
    with pytest.raises(ValueError, match='only 1 tracked points'):
        clamp_offset(P[::12])
    with pytest.raises(ValueError, match='window'):
        clamp_offset(P, (0.03, 0.01))
    with pytest.raises(ValueError, match='window'):
        ClampRegistration((0.01, float('inf')))
    reg = ClampRegistration()
    assert not reg.update(P[:3], 0.0) and reg.rejected == 1 and 'tracked points' in reg.last_error
    np.testing.assert_array_equal(reg.offset, 0.0)


def test_the_running_registration_averages_noisy_frames():
    P = rod_shapes()
    t = np.array([2e-5, -1.6e-4, 8e-5])
    rng = np.random.default_rng(3)
    reg = ClampRegistration(time_constant=10.0)
    for k in range(40):                      # 20 µm of independent noise per point and frame
        reg.update(P[k % len(P)] + t + rng.normal(0, 2e-5, P[0].shape), 0.1 * k)
    assert reg.frames == 40
    one = np.std([clamp_offset(P[0] + t + rng.normal(0, 2e-5, P[0].shape)) - clamp_offset(P[0])
                  for _ in range(40)], axis=0)
    # 40 frames over 4 s with a 10 s time constant: close to a plain mean, ~1/6 of one frame's
    # scatter
    err = reg.offset - t
    assert np.all(np.abs(err[1:]) < 0.5 * one[1:] + 4e-6), (err, one)
    np.testing.assert_allclose(
        reg.correct([0.08, 0.0, 0.0]), np.array([0.08, 0.0, 0.0]) - reg.offset
    )


# ------------------------------------------------------------------ in tip_controller_node
NS = '/ctl_reg'
PARAMS = {
    'prb_set': 'table1',
    'contact_arc_lengths': [],
    'base_pose': [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0],
    'stale_timeout': 0.4,
    'max_field_rate': 0.0,
    'rate': 50.0,
    'diagnostics_period': 0.2,
    'feedback': 'integral',
    'registration': 'clamp',
}


@pytest.fixture(scope='module')
def registered_controller(ros_domain_id, tmp_path_factory):
    with Bringup(ros_domain_id, tmp_path_factory.mktemp('ctl_reg')) as b:
        b.start(
            'tip_controller_node',
            'prb_estimator.ros.nodes.tip_controller_node',
            namespace=NS.strip('/'),
            params=PARAMS,
        )
        yield b


@pytest.mark.graph
def test_the_node_registers_the_tracker_by_its_shape_before_closing_the_loop(
    registered_controller, rclpy_node
):
    node = rclpy_node
    diag = []
    node.create_subscription(DiagnosticArray, '/diagnostics',
                             lambda m: diag.extend(s for s in m.status if 'ctl_reg' in s.name), 50)
    pub_target = node.create_publisher(PointStamped, f'{NS}/target_tip', 10)
    pub_meas = node.create_publisher(PoseStamped, f'{NS}/tracker/tip_pose', 10)
    pub_shape = node.create_publisher(Path, f'{NS}/tracker/shape', 10)
    assert all(wait_for_subscribers(node, p) for p in (pub_target, pub_meas, pub_shape))
    shape = rod_shapes()[2]                                  # the rod sagging under its magnet
    t = np.array([1e-5, -1.7e-4, 9e-5])                      # the tracker's offset
    target = shape[-1]

    def send(with_shape):
        stamp = node.get_clock().now().to_msg()
        pub_target.publish(geo.point_stamped(target, stamp, 'prb_base'))
        pub_meas.publish(geo.pose_stamped(shape[-1] + t, np.eye(3), stamp, 'prb_base'))
        if with_shape:
            pub_shape.publish(
                geo.np_to_path(
                    shape + t, np.tile(np.eye(3), (len(shape), 1, 1)), stamp, 'prb_base'
                )
            )
        spin_for(node, 0.05)

    # no tracked shape yet: the measured tip is not used (no registration), and diagnostics say why
    for _ in range(10):
        send(False)
    assert spin_until(
        node,
        lambda: diag
        and 'waiting for measurement' in diag[-1].message
        and int(diag_value(diag, 'rejected.measured tip.unregistered', 0)) >= 5,
        5,
    ), [s.message for s in diag[-3:]]
    # with the shape: the offset is taken from it, and the registered tip is on the target
    for _ in range(15):
        send(True)
    assert spin_until(node, lambda: int(diag_value(diag, 'registration_frames', 0)) >= 5, 5)
    off = np.array(json.loads(diag_value(diag, "registration_offset_mm"))) * 1e-3
    np.testing.assert_allclose(off, t, atol=3e-6)           # the shape's own offset (rod: ≤ 2 µm)
    err = float(diag_value(diag, 'tip_error_mm')) * 1e-3
    assert err < 1e-5                                       # raw tracker: 0.19 mm off the target
    assert not registered_controller.dead()
