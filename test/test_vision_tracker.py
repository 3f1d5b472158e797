"""
Check the stereo tracking pipeline on rendered images of known curves.

The stereo tracking pipeline on rendered images of known curves
(prb_estimator.core.vision.tracker): 3D centreline error against the curve that was rendered, tip
pose, and the failure cases.
"""

from pathlib import Path

import cv2
import numpy as np
import pytest

from prb_estimator.core.vision import curves
from prb_estimator.core.vision.camera import PinholeCamera, load_stereo_cameras
from prb_estimator.core.vision.centerline import CenterlineConfig
from prb_estimator.core.vision.renderer import Effects, MagnetStyle, Renderer, SceneStyle
from prb_estimator.core.vision.segmentation import SegmentationConfig
from prb_estimator.core.vision.tracker import StereoTracker, TrackerConfig, draw_debug

CONFIG = Path(__file__).resolve().parent.parent / 'config/stereo_tracker.yaml'
TOP, SIDE = load_stereo_cameras(CONFIG)
NOISY = Effects(noise_sigma=5.0, blur_sigma=1.0, gain=0.9, seed=1)
SCENE = SceneStyle(clutter=12, gradient=0.25, seed=3)

CASES = {
    'straight': curves.straight(0.08),
    'small bend': curves.planar_arc(0.052, 0.15, plane_angle=0.3),
    'cantilever': curves.cantilever_like(0.082, 0.012, -0.006),
    'large bend in xy': curves.planar_arc(0.06, 1.6),
    'large bend towards top camera': curves.planar_arc(0.07, 1.5, plane_angle=np.pi / 2),
    'oblique plane': curves.planar_arc(0.08, 1.0, plane_angle=0.8),
    '3D helix-like': curves.helix_like(0.09, 1.5, turns=0.5),
}


def errors(res, C):
    """Point-by-point distance at equal arc-length stations (as Eq. 29 compares shapes), m."""
    ref = curves.resample_polyline(C, len(res.points))
    return np.linalg.norm(res.points - ref, axis=1)


def tip_tangent(C):
    # second-order one-sided difference
    t = 3 * C[-1] - 4 * C[-2] + C[-3]
    return t / np.linalg.norm(t)


@pytest.mark.parametrize('name', list(CASES))
@pytest.mark.parametrize('effects', [Effects(), NOISY], ids=['clean', 'noise+blur'])
def test_centerline_and_tip_match_the_rendered_curve(name, effects):
    C = CASES[name]
    imgs = Renderer([TOP, SIDE], scene=SCENE).render(C, effects)
    res = StereoTracker(
        TOP, SIDE, TrackerConfig(expected_length=curves.arc_length(C)[-1])
    ).process(*imgs)
    assert res.ok, res.reason
    assert res.points.shape == (50, 3) and np.allclose(res.points[0], 0, atol=2e-6)
    e = errors(res, C)
    assert e.mean() < 0.2e-3 and e.max() < 0.5e-3, (e.mean(), e.max())
    assert np.linalg.norm(res.tip_position - C[-1]) < 0.3e-3
    ang = np.degrees(np.arccos(np.clip(res.tip_rotation[:, 0] @ tip_tangent(C), -1, 1)))
    assert ang < 3.0
    R = res.frames
    assert np.allclose(np.einsum('nji,njk->nik', R, R), np.eye(3), atol=1e-9)
    assert (
        abs(res.quality['length_m'] - curves.arc_length(C)[-1]) < 0.005 * curves.arc_length(C)[-1]
    )


def test_lens_distortion_is_modelled():
    D1, D2 = [-0.25, 0.12, 0.001, -0.001, 0.0], [0.18, -0.06, 0.0, 0.002, 0.0]
    top = PinholeCamera(K=TOP.K, width=640, height=480, D=D1, R=TOP.R, t=TOP.t)
    side = PinholeCamera(K=SIDE.K, width=640, height=480, D=D2, R=SIDE.R, t=SIDE.t)
    C = CASES['oblique plane']
    imgs = Renderer([top, side]).render(C, NOISY)
    res = StereoTracker(top, side).process(*imgs)
    assert res.ok, res.reason
    assert errors(res, C).mean() < 0.2e-3


def test_high_resolution_and_midpoint_triangulation():
    top = PinholeCamera.from_intrinsics(2700, 2700, 639.5, 511.5, 1280, 1024, R=TOP.R, t=TOP.t)
    side = PinholeCamera.from_intrinsics(2700, 2700, 639.5, 511.5, 1280, 1024, R=SIDE.R, t=SIDE.t)
    C = CASES['3D helix-like']
    imgs = Renderer([top, side]).render(C, Effects(noise_sigma=5.0, blur_sigma=1.5, seed=2))
    for tri in ('dlt', 'midpoint'):
        res = StereoTracker(top, side, TrackerConfig(triangulation=tri)).process(*imgs)
        assert res.ok, res.reason
        assert errors(res, C).mean() < 0.1e-3


def test_tip_magnet_is_accounted_for():
    # the magnet points towards both cameras
    C = CASES['oblique plane']
    imgs = Renderer([TOP, SIDE], magnet=MagnetStyle(enabled=True)).render(C, NOISY)
    res = StereoTracker(TOP, SIDE, TrackerConfig(magnet_radius=0.003)).process(*imgs)
    assert res.ok, res.reason
    assert errors(res, C).mean() < 0.2e-3 and np.linalg.norm(res.tip_position - C[-1]) < 0.4e-3
    # without the magnet in the model the views disagree at the tip: refused, not a wrong shape
    bad = StereoTracker(TOP, SIDE).process(*imgs)
    assert not bad.ok and 'tip' in bad.reason and bad.points is None


def test_mono_cameras_with_grey_segmentation():
    C = CASES['cantilever']
    imgs = [cv2.cvtColor(im, cv2.COLOR_BGR2GRAY) for im in Renderer([TOP, SIDE]).render(C, NOISY)]
    cfg = TrackerConfig(
        segmentation=SegmentationConfig(method='gray', gray_lower=0, gray_upper=130)
    )
    res = StereoTracker(TOP, SIDE, cfg).process(*imgs)
    assert res.ok, res.reason
    assert errors(res, C).mean() < 0.2e-3
    hsv = StereoTracker(TOP, SIDE).process(*imgs)                 # HSV needs colour
    assert not hsv.ok and 'colour' in hsv.reason


def test_thin_occluder_is_bridged_and_reported():
    C = CASES['oblique plane']
    p, q = TOP.project(C[400:401])[0], SIDE.project(C[400:401])[0]   # a fixture at mid length
    occ = [
        [(p[0] - 5, 0, p[0] + 5, 480, (240, 240, 240))],
        [(q[0] - 5, 0, q[0] + 5, 480, (240, 240, 240))],
    ]
    res = StereoTracker(TOP, SIDE).process(
        *Renderer([TOP, SIDE]).render(C, Effects(occluders=occ))
    )
    assert res.ok, res.reason
    assert len(res.quality['gaps_px'][0]) == 1 and len(res.quality['gaps_px'][1]) == 1
    assert errors(res, C).mean() < 0.2e-3


def render_fail(C, effects=Effects(), cfg=None, images=None):
    imgs = images if images is not None else Renderer([TOP, SIDE], scene=SCENE).render(C, effects)
    res = StereoTracker(TOP, SIDE, cfg or TrackerConfig()).process(*imgs)
    assert not res.ok and res.points is None and res.tip_position is None
    # the debug view copes with failures
    draw_debug(imgs, res)
    return res.reason


def test_failures_give_a_reason_and_no_shape():
    C = CASES['oblique plane']
    black = np.zeros((480, 640, 3), np.uint8)
    assert 'black' in render_fail(C, images=[black, black])
    # no tube in view at all (curve moved away)
    assert 'no tube' in render_fail(C + [0.0, 0.3, 0.3])
    # tube leaves the image (a long tube bent out of the top view)
    assert 'out of view' in render_fail(curves.planar_arc(0.10, 1.6))
    # large part hidden in the top view
    p = TOP.project(C[400:401])[0]
    big = [[(p[0] - 40, 0, p[0] + 40, 480, (240, 240, 240))], []]
    assert 'hidden' in render_fail(C, Effects(occluders=big))
    # the tip hidden in one view: the views disagree at the tip
    t = TOP.project(C[-80:-79])[0]
    tip = [[(t[0] - 3, 0, 640, 480, (240, 240, 240))], []]
    assert 'tip' in render_fail(C, Effects(occluders=tip))
    # both tips hidden consistently: only the expected length can tell
    s = SIDE.project(C[-80:-79])[0]
    both = [[(t[0] - 3, 0, 640, 480, (240, 240, 240))], [(s[0] - 3, 0, 640, 480, (240, 240, 240))]]
    assert 'length' in render_fail(C, Effects(occluders=both), TrackerConfig(expected_length=0.08))
    # wrong image size for the camera
    small = Renderer([TOP.scaled(0.5), SIDE.scaled(0.5)]).render(C)
    assert 'does not match' in render_fail(C, images=small)
    # the two views show different shapes
    other = Renderer([SIDE]).render(curves.planar_arc(0.08, 0.7, plane_angle=-1.0))[0]
    imgs = Renderer([TOP]).render(C) + [other]
    assert 'disagree' in render_fail(C, images=imgs)


def test_config_validation():
    for bad in (
        dict(num_points=10),
        dict(triangulation='svd'),
        dict(tube_radius=0.0),
        dict(matcher='x'),
    ):
        with pytest.raises(ValueError):
            TrackerConfig(**bad).validate()
    assert CenterlineConfig().max_gap_px > 0


def test_random_scenes_give_an_accurate_shape_or_a_refusal():
    """
    Random bends in random planes, lengths, magnets, clutter, noise and occluders.

    Every accepted frame is accurate (the rest is refused with a reason, never a wrong shape).
    """
    rng = np.random.default_rng(2024)
    accepted = 0
    for k in range(24):
        L = rng.uniform(0.035, 0.1)
        bend = rng.uniform(0.0, 2.0)
        C = (curves.helix_like(L, bend, rng.uniform(-0.5, 0.5)) if k % 3 == 0
             else curves.planar_arc(L, bend, rng.uniform(-np.pi, np.pi)))
        magnet = bool(k % 2)
        occ = []
        if k % 4 == 3:
            u = rng.uniform(100, 500)
            occ = [[(u, 0, u + rng.uniform(2, 12), 480, (230, 230, 230))], []]
        imgs = Renderer(
            [TOP, SIDE],
            scene=SceneStyle(clutter=int(rng.integers(0, 25)), gradient=0.3, seed=k),
            magnet=MagnetStyle(enabled=magnet),
        ).render(
            C,
            Effects(
                noise_sigma=rng.uniform(0, 8),
                blur_sigma=rng.uniform(0, 1.5),
                occluders=occ,
                seed=k,
            ),
        )
        cfg = TrackerConfig(
            expected_length=curves.arc_length(C)[-1], magnet_radius=0.003 if magnet else 0.0
        )
        res = StereoTracker(TOP, SIDE, cfg).process(*imgs)
        if not res.ok:
            assert res.reason and res.points is None and 'internal' not in res.reason
            continue
        accepted += 1
        e = errors(res, C)
        assert e.mean() < 0.3e-3 and e.max() < 2e-3, (k, e.mean(), e.max(), res.quality)
    assert accepted >= 10
