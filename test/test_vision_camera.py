"""
Check the pinhole camera model against OpenCV.

Pinhole camera model, distortion, CameraInfo fields and epipolar geometry
(prb_estimator.core.vision.camera), checked against OpenCV's independent implementations.
"""
from pathlib import Path

import cv2
import numpy as np
import pytest

from prb_estimator.core.vision.camera import (
    CameraModelError,
    PinholeCamera,
    epipolar_lines,
    fundamental_matrix,
    load_stereo_cameras,
    optical_rotation,
)

CONFIG = Path(__file__).resolve().parent.parent / 'config/stereo_tracker.yaml'
RNG = np.random.default_rng(3)


def posed(D=(0, 0, 0, 0, 0), model='plumb_bob'):
    R = optical_rotation(forward=[0.1, 0.2, -1.0], down=[0.0, -1.0, 0.0])
    return PinholeCamera(
        K=[[1200, 0.0, 330], [0, 1210, 242], [0, 0, 1]],
        width=640,
        height=480,
        D=D,
        R=R,
        t=[0.04, 0.02, 0.22],
        distortion_model=model,
    )


def points_in_view(cam, n=200):
    uv = np.column_stack([RNG.uniform(0, cam.width - 1, n), RNG.uniform(0, cam.height - 1, n)])
    o, d = cam.rays(uv)
    depth = RNG.uniform(0.1, 0.4, n)
    return uv, o + depth[:, None] * d


@pytest.mark.parametrize(
    'D,model',
    [
        ((0, 0, 0, 0, 0), 'plumb_bob'),
        ((-0.25, 0.12, 0.001, -0.0015, -0.02), 'plumb_bob'),
        ((0.1, -0.05, 0.0005, 0.001, 0.01, 0.02, -0.01, 0.005), 'rational_polynomial'),
    ],
)
def test_projection_matches_opencv_and_rays_invert_it(D, model):
    cam = posed(D, model)
    uv, X = points_in_view(cam)
    assert np.allclose(cam.project(X), uv, atol=1e-6)        # back-projection then projection
    rvec, _ = cv2.Rodrigues(cam.R.T)
    tvec = -cam.R.T @ cam.t
    ref, _ = cv2.projectPoints(X, rvec, tvec, cam.K, np.asarray(D, float))
    assert np.allclose(cam.project(X), ref[:, 0], atol=1e-6)
    ideal = cv2.undistortPoints(
        uv[:, None],
        cam.K,
        np.asarray(D, float),
        P=cam.K,
        criteria=(cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-12),
    )[:, 0]
    assert np.allclose(cam.undistort_pixels(uv), ideal, atol=1e-3)


def test_skewed_intrinsics_round_trip():
    cam = posed((-0.2, 0.05, 0.001, 0.0, 0.0))
    cam.K[0, 1] = 0.7
    uv, X = points_in_view(cam)
    assert np.allclose(cam.project(X), uv, atol=1e-6)


def test_points_behind_the_camera_do_not_project():
    cam = posed()
    behind = cam.t - 0.1 * cam.R[:, 2]
    assert np.all(np.isnan(cam.project(behind[None])))


def test_fundamental_matrix_is_the_epipolar_constraint_of_the_pair():
    top, side = load_stereo_cameras(CONFIG)
    X = RNG.uniform([-0.01, -0.04, -0.04], [0.11, 0.04, 0.04], (100, 3))
    u1, u2 = top.project(X), side.project(X)
    F = fundamental_matrix(top, side)
    h1, h2 = np.column_stack([u1, np.ones(100)]), np.column_stack([u2, np.ones(100)])
    assert np.abs(np.einsum('ij,jk,ik->i', h2, F, h1)).max() < 1e-9
    lines = epipolar_lines(F, u1)                                # distances in pixels
    assert np.abs(np.einsum('ij,ij->i', lines, h2)).max() < 1e-9
    # OpenCV's estimate from the points
    Fcv, _ = cv2.findFundamentalMat(u1, u2, cv2.FM_8POINT)
    Fcv = Fcv / np.linalg.norm(Fcv)
    assert min(np.abs(Fcv - F).max(), np.abs(Fcv + F).max()) < 1e-5


def test_default_cameras_view_the_workspace_in_the_xy_and_xz_planes():
    top, side = load_stereo_cameras(CONFIG)
    # look down, along +y
    assert np.allclose(top.R[:, 2], [0, 0, -1]) and np.allclose(side.R[:, 2], [0, 1, 0])
    for cam in (top, side):
        assert (cam.width, cam.height) == (640, 480)
        assert 0.2 <= np.linalg.norm(cam.t - [0.05, 0, 0]) <= 0.3
        # 10 cm along x and ±3 cm across (nearer the camera, larger) fit into the image
        X = np.array([[x, y, z] for x in (0.0, 0.1) for y in (-0.03, 0.03) for z in (-0.03, 0.03)])
        assert np.all(cam.in_image(cam.project(X)))
    # image x grows with base x in both; image up is +y (top) and +z (side)
    assert (
        top.project(np.array([[0.06, 0, 0]]))[0, 0] > top.project(np.array([[0.05, 0, 0]]))[0, 0]
    )
    assert (
        top.project(np.array([[0.05, 0.01, 0]]))[0, 1]
        < top.project(np.array([[0.05, 0, 0]]))[0, 1]
    )
    assert (
        side.project(np.array([[0.05, 0, 0.01]]))[0, 1]
        < side.project(np.array([[0.05, 0, 0]]))[0, 1]
    )


def test_camera_info_roi_and_binning_describe_the_sub_image():
    full = posed()
    info = dict(full.camera_info_fields())
    X = points_in_view(full, 50)[1]
    uv = full.project(X)
    info.update(
        binning_x=2, binning_y=2, roi={'x_offset': 40, 'y_offset': 20, 'width': 400, 'height': 300}
    )
    sub = PinholeCamera.from_camera_info(info, full.R, full.t)
    assert (sub.width, sub.height) == (200, 150)
    expect = (uv - [40, 20] + 0.5) / 2 - 0.5                   # pixel centres of 2×2 bins
    assert np.allclose(sub.project(X), expect, atol=1e-9)
    scaled = full.scaled(2.0)
    assert np.allclose(scaled.project(X), (uv + 0.5) * 2 - 0.5, atol=1e-9)


def test_bad_camera_descriptions_are_refused():
    K = [[1000, 0, 320], [0, 1000, 240], [0, 0, 1]]
    with pytest.raises(CameraModelError, match='rotation'):
        PinholeCamera(K=K, width=640, height=480, R=np.diag([1, 1, -1]))
    with pytest.raises(CameraModelError, match='fx'):
        PinholeCamera(K=[[0, 0, 320], [0, 1000, 240], [0, 0, 1]], width=640, height=480)
    with pytest.raises(CameraModelError, match='equidistant'):
        PinholeCamera(K=K, width=640, height=480, distortion_model='equidistant')
    with pytest.raises(CameraModelError, match='size'):
        PinholeCamera(K=K, width=0, height=480)
    with pytest.raises(CameraModelError, match='7 values'):
        from prb_estimator.core.vision.camera import pose7_rotation
        pose7_rotation([0, 0, 0, 1])
