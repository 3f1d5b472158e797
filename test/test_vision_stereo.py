"""
Check the stereo geometry: triangulation, matching, spline fit, frames.

Stereo geometry: triangulation, epipolar matching of two projected curves, the spline fit and
the frames along it (prb_estimator.core.vision.stereo).
"""
from pathlib import Path

import numpy as np
import pytest

from prb_estimator.core.vision import curves
from prb_estimator.core.vision.camera import fundamental_matrix, load_stereo_cameras
from prb_estimator.core.vision.stereo import (
    fit_curve,
    match_along_epipolar,
    match_along_epipolar_dp,
    reconstruct,
    triangulate_dlt,
    triangulate_midpoint,
)

CONFIG = Path(__file__).resolve().parent.parent / 'config/stereo_tracker.yaml'
TOP, SIDE = load_stereo_cameras(CONFIG)
RNG = np.random.default_rng(11)


@pytest.mark.parametrize('tri', [triangulate_dlt, triangulate_midpoint])
def test_triangulation_is_exact_for_exact_projections(tri):
    X = RNG.uniform([-0.01, -0.04, -0.04], [0.11, 0.04, 0.04], (200, 3))
    Y = tri(TOP, SIDE, TOP.project(X), SIDE.project(X))
    assert np.abs(Y - X).max() < 1e-10


def test_triangulation_error_scales_with_pixel_noise():
    X = RNG.uniform([0.0, -0.03, -0.03], [0.1, 0.03, 0.03], (2000, 3))
    noise = 0.1                                                  # px
    Y = triangulate_dlt(TOP, SIDE, TOP.project(X) + RNG.normal(0, noise, (2000, 2)),
                        SIDE.project(X) + RNG.normal(0, noise, (2000, 2)))
    rms = np.sqrt(np.mean(np.sum((Y - X) ** 2, axis=1)))
    # metres per pixel at the working distance
    px = 0.25 / TOP.fx
    assert 0.5 * noise * px < rms < 2.5 * noise * px


@pytest.mark.parametrize('matcher', [match_along_epipolar, match_along_epipolar_dp])
def test_epipolar_matching_of_two_projected_curves_recovers_the_3d_curve(matcher):
    C = curves.helix_like(0.085, 1.3, 0.5, n=3001)
    # the views sample the curve at different, unrelated points (as two centreline extractions do)
    uA = TOP.project(curves.resample_polyline(C, 311))
    uB = SIDE.project(curves.resample_polyline(C, 277)[::-1][::-1])
    F = fundamental_matrix(TOP, SIDE)
    ia, uvB, sB, cond, epi = matcher(uA, np.ones(len(uA), bool), uB, np.ones(len(uB), bool), F)
    good = cond > 0.2
    assert good.mean() > 0.9 and np.abs(epi[good]).max() < 1e-6
    X = triangulate_dlt(TOP, SIDE, uA[ia[good]], uvB[good])
    dense = curves.resample_polyline(C, 20000)
    d = np.min(np.linalg.norm(X[:, None, :] - dense[None, ::4, :], axis=2), axis=1)
    # polyline chords of 0.3 mm: µm sagitta
    assert d.max() < 20e-6
    assert np.all(np.diff(sB[good]) > -1e-9)                     # order kept along both curves


def test_reconstruct_weights_ill_conditioned_crossings_down():
    # a curve whose end runs along the epipolar direction (yz-plane) in both views
    P, _ = curves.curve_from_curvature(
        0.08,
        lambda s: np.column_stack(
            [0 * s, np.where(s > 0.05, -40.0, 0.0), np.where(s > 0.05, 40.0, 0.0)]
        ),
        801,
    )
    res = reconstruct(
        TOP,
        SIDE,
        TOP.project(P[::4]),
        np.ones(201, bool),
        SIDE.project(P[::3]),
        np.ones(267, bool),
        TOP.project(P[-1:])[0],
        SIDE.project(P[-1:])[0],
    )
    assert np.linalg.norm(res.tip - P[-1]) < 1e-9
    assert 0 < res.well_conditioned < 1


def test_fit_curve_resamples_an_arc_by_arc_length():
    L, angle = 0.07, 1.2
    C = curves.planar_arc(L, angle, plane_angle=0.4, n=4001)
    data = curves.resample_polyline(C, 300)[1:]
    fit = fit_curve(data, np.ones(len(data)), n_out=25, knot_spacing=0.006, smoothing=1e-4)
    ref = curves.resample_polyline(C, 25)
    assert np.abs(fit.length - L) < 1e-5
    assert np.linalg.norm(fit.points - ref, axis=1).max() < 10e-6
    steps = np.linalg.norm(np.diff(fit.points, axis=0), axis=1)
    assert np.ptp(steps) < 1e-3 * steps.mean()
    # tangents: the arc turns uniformly by `angle`
    turn = np.degrees(np.arccos(np.clip(fit.tangents[0] @ fit.tangents[-1], -1, 1)))
    assert abs(turn - np.degrees(angle)) < 0.2


def test_fit_bridges_a_gap_in_the_data():
    C = curves.planar_arc(0.08, 0.8, n=4001)
    data = curves.resample_polyline(C, 400)[1:]
    s = curves.arc_length(curves.resample_polyline(C, 400))[1:]
    keep = (s < 0.03) | (s > 0.04)                              # 10 mm hidden
    fit = fit_curve(data[keep], np.ones(keep.sum()), n_out=81)
    ref = curves.resample_polyline(C, 81)
    assert np.linalg.norm(fit.points - ref, axis=1).max() < 0.05e-3
