"""
Screw.py, the one set of rotation helpers.

The exponential map (Rodrigues) against scipy, quaternion round trips, the rotation-minimising
frame (no twist), pose parameters (hypothesis properties where they are cheap).
"""
import numpy as np
from hypothesis import given, settings, strategies as st
from hypothesis.extra.numpy import arrays
from scipy.spatial.transform import Rotation

from prb_estimator.core.estimation.frames import pose7
from prb_estimator.core.screw import (
    exp_so3,
    frame_from_tangent,
    quaternion_to_rotation,
    rot_x,
    rot_y,
    rot_z,
    rotation_to_quaternion,
    skew,
)
from prb_estimator.core.vision import curves

VEC = arrays(np.float64, 3, elements=st.floats(-4.0, 4.0, allow_nan=False))
QUAT = arrays(np.float64, 4, elements=st.floats(-1.0, 1.0, allow_nan=False)).filter(
    lambda q: np.linalg.norm(q) > 1e-3
)


@settings(max_examples=200, deadline=None)
@given(VEC)
def test_exp_map_is_rodrigues(phi):
    R = exp_so3(phi)
    np.testing.assert_allclose(R, Rotation.from_rotvec(phi).as_matrix(), atol=1e-12)
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
    np.testing.assert_allclose(R @ phi, phi, atol=1e-12)             # the axis stays


def test_exp_map_near_zero_batched_and_the_axes():
    for a in (1e-9, 1e-7, 1e-6 * (1 - 1e-9), 1e-6, 1e-5):      # both sides of the series switch
        phi = a * np.array([0.3, -0.5, 0.81])
        np.testing.assert_allclose(exp_so3(phi), Rotation.from_rotvec(phi).as_matrix(), atol=1e-15)
    phis = np.random.default_rng(0).normal(size=(4, 5, 3))
    np.testing.assert_allclose(
        exp_so3(phis),
        Rotation.from_rotvec(phis.reshape(-1, 3)).as_matrix().reshape(4, 5, 3, 3),
        atol=1e-12,
    )
    for e, rot in zip(np.eye(3), (rot_x, rot_y, rot_z)):
        np.testing.assert_allclose(exp_so3(0.7 * e), rot(0.7), atol=1e-15)
    np.testing.assert_allclose(skew([1.0, 2, 3]) @ [4.0, 5, 6], np.cross([1.0, 2, 3], [4.0, 5, 6]))


@settings(max_examples=200, deadline=None)
@given(QUAT)
def test_quaternion_round_trip(q):
    R = quaternion_to_rotation(q)
    # scipy: (x, y, z, w)
    np.testing.assert_allclose(R, Rotation.from_quat(q).as_matrix(), atol=1e-12)
    q2 = rotation_to_quaternion(R)
    assert q2[3] >= 0 and abs(np.linalg.norm(q2) - 1) < 1e-12
    # ±q: one rotation
    np.testing.assert_allclose(abs(q2 @ (q / np.linalg.norm(q))), 1.0, atol=1e-12)
    np.testing.assert_allclose(quaternion_to_rotation(q2), R, atol=1e-12)


def test_half_turns_and_pose_parameters():
    for axis in np.eye(3):
        R = exp_so3(np.pi * axis)
        np.testing.assert_allclose(
            quaternion_to_rotation(rotation_to_quaternion(R)), R, atol=1e-12
        )
    p, R = pose7([1.0, 2, 3, 0, 0, np.sin(0.25), np.cos(0.25)])
    np.testing.assert_allclose(p, [1, 2, 3])
    np.testing.assert_allclose(R, rot_z(0.5), atol=1e-15)
    for bad in ([0.0] * 6, [0.0] * 7):
        try:
            pose7(bad)
        except ValueError:
            continue
        raise AssertionError(f'pose7 accepted {bad}')


def test_rotation_minimizing_frames_have_no_twist():
    P = curves.planar_arc(0.08, 1.5, n=200)
    T = np.gradient(P, axis=0)
    R = frame_from_tangent(T, None, P)
    assert np.allclose(np.einsum('nij,nik->njk', R, R), np.eye(3), atol=1e-12)
    assert np.allclose(np.linalg.det(R), 1.0)
    assert np.allclose(R[:, :, 0], T / np.linalg.norm(T, axis=1, keepdims=True))
    assert np.allclose(R[:, :, 2], [0, 0, 1], atol=1e-9)         # planar in xy: z never turns
    # a helix: consecutive frames rotate about an axis perpendicular to the tangent (no twist)
    Ph = curves.helix_like(0.08, 1.5, 0.7, n=400)
    Rh = frame_from_tangent(np.gradient(Ph, axis=0), None, Ph)
    rel = np.einsum('nji,njk->nik', Rh[:-1], Rh[1:])            # R_k^T R_{k+1}
    # body x-component of the step rotation
    twist = 0.5 * (rel[:, 2, 1] - rel[:, 1, 2])
    assert np.abs(twist).max() < 1e-5
    # repeated points (a zero chord) carry the frame unchanged
    Rd = frame_from_tangent(np.repeat(T[:3], 2, axis=0), None, np.repeat(P[:3], 2, axis=0))
    np.testing.assert_allclose(Rd[1], Rd[0], atol=1e-12)


def test_curve_from_curvature_is_exact_for_constant_rate():
    """Check that a constant body rate integrates to a circle of radius 1/κ (chord steps)."""
    k = 1.5 / 0.08
    P, R = curves.curve_from_curvature(0.08, [0.0, 0.0, k], n=41)
    np.testing.assert_allclose(np.linalg.norm(P - [0, 1 / k, 0], axis=1), 1 / k, rtol=1e-12)
    np.testing.assert_allclose(R[-1], rot_z(1.5), atol=1e-12)
