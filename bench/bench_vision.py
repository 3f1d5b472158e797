"""
Stereo tracker speed: time per image pair at 640×480 and 1280×1024 on one core.

The tracker (vectorised crossing matcher, reduced-resolution geodesic ordering) is compared with
a naive baseline measured in the same run on the same images: the same pipeline with the
full-resolution geodesic ordering and the row-by-row dynamic-programming epipolar matcher.
Also reported: the renderer (a pair of images) and the accuracy of both on the same frames.

    .venv/bin/python bench/bench_vision.py [--quick]
"""
from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import cv2
import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from prb_estimator.core.vision import curves  # noqa: E402
from prb_estimator.core.vision.camera import PinholeCamera, load_stereo_cameras  # noqa: E402
from prb_estimator.core.vision.centerline import CenterlineConfig  # noqa: E402
from prb_estimator.core.vision.renderer import Effects, Renderer, SceneStyle  # noqa: E402
from prb_estimator.core.vision.tracker import StereoTracker, TrackerConfig  # noqa: E402


def cameras(res: str):
    top, side = load_stereo_cameras(ROOT / 'config/stereo_tracker.yaml')
    if res == '640x480':
        return top, side
    # 1280×1024, the same horizontal field of view (f doubled)
    f = 2.0 * top.fx
    return (PinholeCamera.from_intrinsics(f, f, 639.5, 511.5, 1280, 1024, R=top.R, t=top.t),
            PinholeCamera.from_intrinsics(f, f, 639.5, 511.5, 1280, 1024, R=side.R, t=side.t))


def frames(top, side, n: int):
    shapes = [
        curves.straight(0.08),
        curves.planar_arc(0.052, 0.4, 0.3),
        curves.cantilever_like(0.082, 0.015, -0.01),
        curves.planar_arc(0.07, 1.4, np.pi / 2),
        curves.planar_arc(0.08, 1.0, 0.8),
        curves.helix_like(0.09, 1.5, 0.5),
    ]
    r = Renderer([top, side], scene=SceneStyle(clutter=12, gradient=0.2, seed=1))
    out = []
    for k in range(n):
        C = shapes[k % len(shapes)]
        out.append((C, r.render(C, Effects(noise_sigma=4.0, blur_sigma=1.0, seed=k))))
    return out, r


def timed(tracker, data, repeats: int):
    ts, errs = [], []
    for _ in range(repeats):
        for C, imgs in data:
            t0 = time.perf_counter()
            res = tracker.process(*imgs)
            ts.append(time.perf_counter() - t0)
            if res.ok:
                ref = curves.resample_polyline(C, len(res.points))
                errs.append(np.linalg.norm(res.points - ref, axis=1).mean())
            else:
                errs.append(np.nan)
    return np.array(ts), np.array(errs)


def stats(ts):
    return np.median(ts) * 1e3, np.percentile(ts, 99) * 1e3


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--quick', action='store_true', help='fewer repetitions')
    a = ap.parse_args(argv)
    cv2.setNumThreads(1)                                      # one core
    os.environ.setdefault('OMP_NUM_THREADS', '1')
    print(f'OpenCV {cv2.__version__}, numpy {np.__version__}, 1 OpenCV thread, load average '
          f'{os.getloadavg()[0]:.2f} (the machine is shared: medians are the robust figure)')
    rows = []
    for res in ('640x480', '1280x1024'):
        top, side = cameras(res)
        data, renderer = frames(top, side, 12)
        fast = StereoTracker(top, side)
        naive = StereoTracker(
            top, side, TrackerConfig(matcher='dp', centerline=CenterlineConfig(coarse_factor=1))
        )
        for t in (fast, naive):                               # warm up (caches, imports)
            t.process(*data[0][1])
        reps = (3 if a.quick else 15) if res == '640x480' else (1 if a.quick else 5)
        tf, ef = timed(fast, data, reps)
        tn, en = timed(naive, data, max(1, reps // 3))
        t_r = []
        for C, _ in data * (2 if a.quick else 5):
            t0 = time.perf_counter()
            renderer.render(C, Effects(noise_sigma=4.0, blur_sigma=1.0))
            t_r.append(time.perf_counter() - t0)
        rows.append(
            (
                res,
                stats(tf),
                stats(tn),
                np.nanmean(ef),
                np.nanmean(en),
                np.isnan(ef).sum(),
                stats(np.array(t_r)),
            )
        )
    print()
    print(
        f'{"resolution":>10} | {"tracker median/p99 ms":>22} | {"pairs/s":>7} | '
        f'{"baseline median/p99 ms":>23} | '
        f'{"speed-up":>8} | {"mean error mm (trk/base)":>24} | {"render pair ms":>14}'
    )
    for res, (fm, fp), (nm, npp), ef, en, nf, (rm, rp) in rows:
        print(
            f'{res:>10} | {fm:10.2f} / {fp:9.2f} | {1e3 / fm:7.1f} | {nm:11.2f} / {npp:9.2f} | '
            f'{nm / fm:7.2f}x | '
            f'{ef * 1e3:11.4f} / {en * 1e3:10.4f} | {rm:6.2f} / {rp:5.2f}'
            + (f'  ({nf} failed)' if nf else '')
        )
    print(
        '\nbaseline: full-resolution geodesic ordering + row-by-row DP epipolar matcher (same '
        'images, same run)'
    )
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
