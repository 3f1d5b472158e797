"""
Tube segmentation (prb_estimator.core.vision.segmentation).

Masks and the coverage-linear weight.
"""
from pathlib import Path

import cv2
import numpy as np
import pytest

from prb_estimator.core.vision import curves
from prb_estimator.core.vision.camera import load_stereo_cameras
from prb_estimator.core.vision.renderer import Renderer, SceneStyle, TubeStyle
from prb_estimator.core.vision.segmentation import (
    SegmentationConfig,
    SegmentationError,
    Segmenter,
    image_problem,
)

CONFIG = Path(__file__).resolve().parent.parent / 'config/stereo_tracker.yaml'
TOP, _ = load_stereo_cameras(CONFIG)
C = curves.planar_arc(0.08, 0.9)
FLAT = TubeStyle(ambient=1.0, diffuse=0.0)


def true_coverage(tube, scene):
    """Coverage from an unshaded render on a plain background (pixel = a·tube + (1 − a)·bg)."""
    img = Renderer([TOP], tube=tube, scene=scene).render(C)[0].astype(float)
    bg, col = np.asarray(scene.background_bgr, float), np.asarray(tube.color_bgr, float)
    return ((img - bg) @ (col - bg)) / ((col - bg) @ (col - bg))


def test_hsv_mask_covers_the_tube_and_not_the_clutter():
    scene = SceneStyle(clutter=30, seed=4, clamp=False)
    img = Renderer([TOP], scene=scene).render(C)[0]
    cov = true_coverage(FLAT, SceneStyle(clutter=0, clamp=False))
    m = Segmenter().mask(img) > 0
    inside, outside = cov > 0.7, cov < 0.05
    assert m[inside].mean() > 0.97
    assert m[outside].mean() < 1e-3


def test_weight_is_linear_in_coverage():
    scene = SceneStyle(background_bgr=(200, 200, 200), clamp=False)
    img = Renderer([TOP], tube=FLAT, scene=scene).render(C)[0]
    cov = true_coverage(FLAT, scene)
    w = Segmenter(SegmentationConfig(tube_color_bgr=FLAT.color_bgr)).weight_image(img)
    band = (cov > 0.02) | (w > 0.02)
    # the chroma weight of a neutral background is 0; the tube's is 1 (background removed)
    k = (w[band] @ cov[band]) / (cov[band] @ cov[band])
    assert np.abs(w[band] - k * cov[band]).max() < 0.03 * k


def test_hue_range_wrapping_round_red():
    red = TubeStyle(color_bgr=(30, 30, 200))
    img = Renderer([TOP], tube=red, scene=SceneStyle(clamp=False)).render(C)[0]
    cfg = SegmentationConfig(
        hsv_lower=(170, 80, 40), hsv_upper=(10, 255, 255), tube_color_bgr=red.color_bgr
    )
    assert np.count_nonzero(Segmenter(cfg).mask(img)) > 3000
    assert np.count_nonzero(Segmenter().mask(img)) == 0          # the blue range finds nothing


def test_background_difference_and_grey_methods():
    scene = SceneStyle(clutter=20, seed=5, gradient=0.3)
    r = Renderer([TOP], scene=scene)
    img = r.render(C)[0]
    seg = Segmenter(SegmentationConfig(method='background'))
    seg.set_background(r.background(0))
    m = seg.mask(img) > 0
    cov = true_coverage(FLAT, SceneStyle(clutter=0, clamp=False))
    assert m[cov > 0.7].mean() > 0.97
    # (the clamp also differs from the background)
    assert m[cov < 0.05].mean() < 0.01
    gray = cv2.cvtColor(
        Renderer([TOP], scene=SceneStyle(clamp=False)).render(C)[0], cv2.COLOR_BGR2GRAY
    )
    mg = Segmenter(SegmentationConfig(method='gray', gray_lower=0, gray_upper=120)).mask(gray) > 0
    assert mg[cov > 0.7].mean() > 0.97 and mg[cov < 0.05].mean() < 1e-3


def test_bad_inputs():
    with pytest.raises(SegmentationError, match='unknown'):
        Segmenter(SegmentationConfig(method='magic'))
    with pytest.raises(SegmentationError, match='colour image'):
        Segmenter().mask(np.zeros((10, 10), np.uint8))
    with pytest.raises(SegmentationError, match='background image'):
        Segmenter(SegmentationConfig(method='background')).mask(np.zeros((10, 10, 3), np.uint8))
    with pytest.raises(SegmentationError, match='uint8'):
        Segmenter().mask(np.zeros((10, 10, 3), np.float32))
    with pytest.raises(SegmentationError):
        SegmentationConfig(hsv_lower=(200, 0, 0)).validate()
    assert 'black' in image_problem(np.zeros((48, 64, 3), np.uint8))
    assert 'uniform' in image_problem(np.full((48, 64, 3), 128, np.uint8))
    assert 'empty' in image_problem(np.zeros((0, 0), np.uint8))
    assert image_problem(Renderer([TOP]).render(C)[0]) is None
