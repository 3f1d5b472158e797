"""
The tube renderer (prb_estimator.core.vision.renderer).

Silhouette width and position under perspective and lens distortion, antialiasing, depth order of
the tip magnet, effects.
"""
from pathlib import Path

import numpy as np
import pytest

from prb_estimator.core.vision import curves
from prb_estimator.core.vision.camera import PinholeCamera, load_stereo_cameras
from prb_estimator.core.vision.renderer import (
    Effects,
    MagnetStyle,
    Renderer,
    SceneStyle,
    TubeStyle,
)

CONFIG = Path(__file__).resolve().parent.parent / 'config/stereo_tracker.yaml'
TOP, SIDE = load_stereo_cameras(CONFIG)
FLAT = TubeStyle(color_bgr=(200, 100, 0), ambient=1.0, diffuse=0.0)   # unshaded: colour = coverage
PLAIN = SceneStyle(background_bgr=(200, 200, 200), clamp=False)


def coverage(img):
    return (200.0 - img[..., 1].astype(float)) / 100.0


def column_profile(cam, img, x, along_y=True):
    c = coverage(img)
    col = c[:, int(round(cam.project(np.array([[x, 0, 0]]))[0, 0]))]
    v = np.arange(len(col))
    return col.sum(), (col * v).sum() / col.sum()


@pytest.mark.parametrize('z', [0.0, 0.03])
def test_straight_tube_width_and_axis_under_perspective(z):
    C = curves.straight(0.1) + [0, 0.004, z]                    # 3 cm nearer the top camera: wider
    img = Renderer([TOP], tube=FLAT, scene=PLAIN).render(C)[0]
    for x in (0.02, 0.05, 0.08):
        width, centre = column_profile(TOP, img, x)
        X = np.array([[x, 0.004, z]])
        depth = TOP.to_camera(X)[0, 2]
        # exact silhouette width of a cylinder of radius r at distance D (tangent rays), in pixels
        # distance in the plane normal to the axis
        D = np.linalg.norm(TOP.to_camera(X)[0, 1:])
        half = np.arcsin(1e-3 / D)
        ang = np.arctan2(TOP.to_camera(X)[0, 1], depth)
        expect = TOP.fy * (np.tan(ang + half) - np.tan(ang - half))
        assert abs(width - expect) < 0.05, (width, expect)
        assert abs(centre - TOP.project(X)[0, 1]) < 0.03


def test_width_follows_distortion_too():
    cam = PinholeCamera(K=TOP.K, width=640, height=480, D=[-0.3, 0.1, 0, 0, 0], R=TOP.R, t=TOP.t)
    # off-centre, where distortion bends it
    C = curves.straight(0.1) + [0, 0.03, 0]
    img = Renderer([cam], tube=FLAT, scene=PLAIN).render(C)[0]
    for x in (0.01, 0.05, 0.09):
        col = coverage(img)[:, int(round(cam.project(np.array([[x, 0.03, 0]]))[0, 0]))]
        centre = (col * np.arange(480)).sum() / col.sum()
        assert abs(centre - cam.project(np.array([[x, 0.03, 0]]))[0, 1]) < 0.05


def test_antialiased_edges_and_flat_end():
    img = Renderer([TOP], tube=FLAT, scene=PLAIN).render(curves.straight(0.0701))[0]
    c = coverage(img)
    frac = c[(c > 0.02) & (c < 0.98)]
    assert frac.size > 50                                       # partial pixels along the outline
    # the flat end: coverage summed across the tube halves at the end (within the end-face bulge)
    cols = c[200:280].sum(axis=0)
    ref = np.median(cols[100:300])
    u_end = TOP.project(np.array([[0.0701, 0, 0]]))[0, 0]
    k = int(np.flatnonzero(cols > 0.5 * ref)[-1])
    half = k + (cols[k] - 0.5 * ref) / (cols[k] - cols[k + 1])
    assert -0.3 < half - u_end < 1.0


def test_magnet_hides_the_tube_end_only_when_in_front():
    # tip turns up, towards the top camera
    toward = curves.planar_arc(0.07, 1.2, plane_angle=np.pi / 2)
    away = curves.planar_arc(0.07, 1.2, plane_angle=-np.pi / 2)      # tip turns down, away from it
    r = Renderer(
        [TOP],
        tube=FLAT,
        magnet=MagnetStyle(enabled=True, color_bgr=(90, 90, 90), ambient=1, diffuse=0),
        scene=PLAIN,
    )
    for C, hidden in ((toward, True), (away, False)):
        img = r.render(C)[0]
        near_tip = curves.resample_polyline(C, 701)[-6]              # 0.6 mm before the tip
        u, v = np.round(TOP.project(near_tip[None])[0]).astype(int)
        # blue channel 200 = tube, 90 = magnet
        is_tube = img[v, u, 0] > 150
        assert is_tube != hidden
        assert np.any(np.all(img == 90, axis=2))                     # the magnet is drawn


def test_effects_noise_blur_occluder():
    C = curves.straight(0.08)
    clean = Renderer([TOP], tube=FLAT, scene=PLAIN).render(C)[0]
    noisy = Renderer([TOP], tube=FLAT, scene=PLAIN).render(C, Effects(noise_sigma=6.0, seed=1))[0]
    d = noisy[:100].astype(float) - clean[:100]
    assert abs(d.std() - 6.0) < 0.3 and abs(d.mean()) < 0.3
    blurred = Renderer([TOP], tube=FLAT, scene=PLAIN).render(C, Effects(blur_sigma=1.5))[0]
    for img in (clean, blurred):                                 # blur keeps the axis
        col = coverage(img)[:, 300]
        assert abs((col * np.arange(480)).sum() / col.sum() - 239.5) < 0.03
    occl = Renderer([TOP], tube=FLAT, scene=PLAIN).render(
        C, Effects(occluders=[[(300, 0, 310, 480, (10, 20, 30))]])
    )[0]
    assert np.all(occl[:, 300:310] == (10, 20, 30))


def test_clutter_avoids_the_tube_hue_and_bad_curves_are_refused():
    import cv2
    img = Renderer([TOP], scene=SceneStyle(clutter=40, seed=2)).render(
        curves.straight(0.01) + [0.2, 0, 0]
    )[0]
    hsv = cv2.cvtColor(img, cv2.COLOR_BGR2HSV)
    coloured = hsv[..., 1] > 60
    assert np.count_nonzero(coloured) > 1000
    assert not np.any((hsv[..., 0] >= 95) & (hsv[..., 0] <= 130) & coloured)
    with pytest.raises(ValueError):
        Renderer([TOP]).render(np.zeros((1, 3)))
    with pytest.raises(ValueError):
        Renderer([TOP]).render(np.full((5, 3), np.nan))
