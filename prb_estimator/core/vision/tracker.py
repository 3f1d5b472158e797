"""
The stereo shape-tracking pipeline.

Two images → 3D centreline in prb_base, tip pose and quality figures, or a failure reason (never a
guessed shape).

Per view: segmentation → ordered sub-pixel centreline and tip (:mod:`centerline`). Then epipolar
matching and triangulation (:mod:`stereo`), the tip corrected for the tube's end face (or a tip
magnet) and triangulated with per-view weights, a P-spline through the weighted points, resampled
by arc length. A frame is refused, with the reason, when a view fails (black, empty, out of view,
partly hidden), the views disagree (median or tip reprojection error), the spline would have to
bridge a long stretch without well-conditioned matches, the fitted shape does not project onto
the tube in both images, the tip points at a camera while its end curves out of that view
(unresolvable), or the length differs from the expected one.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field

import cv2
import numpy as np

from prb_estimator.core.screw import rotation_to_quaternion

from .camera import PinholeCamera
from .centerline import Centerline2D, CenterlineConfig, CenterlineExtractor
from .segmentation import SegmentationConfig, SegmentationError, Segmenter, image_problem
from .stereo import (fit_curve, match_along_epipolar, match_along_epipolar_dp, reconstruct,
                     triangulate_weighted)


@dataclass
class TrackerConfig:
    segmentation: SegmentationConfig = field(default_factory=SegmentationConfig)
    centerline: CenterlineConfig = field(default_factory=CenterlineConfig)
    tube_radius: float = 0.001            # m
    num_points: int = 50                  # output points (≥ 25), equally spaced in arc length
    expected_length: float = 0.0          # m; 0 = unknown (no length check)
    length_tolerance: float = 0.08        # relative
    max_reprojection_px: float = 2.0      # median reprojection error allowed
    # the two views' tips must agree (consistent views: < 0.3 px)
    max_tip_reprojection_px: float = 1.5
    max_unused_fraction: float = 0.5      # tube-coloured area off the tube / tube area
    triangulation: str = 'dlt'            # 'dlt' or 'midpoint'
    knot_spacing: float = 0.006           # m
    smoothing: float = 1e-3
    pin_base: bool = True                 # the tube leaves the clamp at the prb_base origin
    tip_end_correction: bool = True       # correct each view's tip for the projected end face
    # m; > 0: a magnet of this radius sits beyond the tube tip
    magnet_radius: float = 0.0
    matcher: str = 'crossings'            # 'crossings' (vectorised) or 'dp' (reference, slower)
    # m; longest stretch the spline may bridge without stereo data
    max_data_gap: float = 0.008
    # |sin| of the epipolar crossing angle of a well-conditioned match
    min_condition: float = 0.25
    # the fitted shape must project onto the tube in both images
    max_shape_offset_px: float = 3.0
    # sin(tip tangent, view ray) below which a view sees the end end-on
    end_on_side_on: float = 0.4
    end_on_straight_px: float = 60.0      # ... then its image within this distance of the tip ...
    # ... must be straight (the end in a plane through that camera)
    end_on_max_deviation_px: float = 0.5

    def validate(self) -> None:
        if self.num_points < 25:
            raise ValueError('num_points must be at least 25')
        if self.matcher not in ('crossings', 'dp'):
            raise ValueError("matcher must be 'crossings' or 'dp'")
        if self.triangulation not in ('dlt', 'midpoint'):
            raise ValueError("triangulation must be 'dlt' or 'midpoint'")
        if self.tube_radius <= 0:
            raise ValueError('tube_radius must be positive')
        self.segmentation.validate()


@dataclass
class TrackResult:
    ok: bool
    reason: str = ''
    points: np.ndarray | None = None      # (N, 3) prb_base, base to tip
    frames: np.ndarray | None = None      # (N, 3, 3), x along the tangent
    tip_position: np.ndarray | None = None
    tip_rotation: np.ndarray | None = None
    quality: dict = field(default_factory=dict)
    views: list = field(default_factory=list)   # Centerline2D per camera (for debugging)
    reprojected: list = field(default_factory=list)  # (N, 2) per camera, if ok
    time_s: float = 0.0

    @property
    def tip_quaternion(self):
        return None if self.tip_rotation is None else rotation_to_quaternion(self.tip_rotation)


class StereoTracker:
    """Stereo tracker: images (top, side) → TrackResult; cameras may be replaced at any time."""

    def __init__(self, cam_top: PinholeCamera, cam_side: PinholeCamera,
                 cfg: TrackerConfig | None = None):
        self.cfg = cfg or TrackerConfig()
        self.cfg.validate()
        self.cams = [cam_top, cam_side]
        self.segmenters = [Segmenter(self.cfg.segmentation), Segmenter(self.cfg.segmentation)]
        self.extractor = CenterlineExtractor(self.cfg.centerline)
        self._dilate = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (5, 5))

    def set_camera(self, i: int, cam: PinholeCamera) -> None:
        self.cams[i] = cam

    def set_backgrounds(self, top, side) -> None:
        self.segmenters[0].set_background(top)
        self.segmenters[1].set_background(side)

    # -- one view ---------------------------------------------------------------------------------
    def _view(self, i: int, image) -> Centerline2D:
        cam = self.cams[i]
        img = np.asarray(image)
        if img.ndim < 2 or img.shape[0] != cam.height or img.shape[1] != cam.width:
            return Centerline2D(ok=False,
                                reason=f'image {img.shape[:2]} does not match the camera '
                                       f'({cam.height}, {cam.width})')
        problem = image_problem(img)
        if problem:
            return Centerline2D(ok=False, reason=problem)
        seg = self.segmenters[i]
        try:
            mask = seg.mask(img)
        except SegmentationError as exc:
            return Centerline2D(ok=False, reason=str(exc))
        x, y, w, h = cv2.boundingRect(mask)
        if w == 0 or h == 0:
            return Centerline2D(ok=False, reason='no tube pixels in the image')
        pad = 12
        roi = (max(x - pad, 0), max(y - pad, 0), min(x + w + pad, cam.width),
               min(y + h + pad, cam.height))
        weight = seg.weight_image(img, roi)
        near = cv2.dilate(mask[roi[1]:roi[3], roi[0]:roi[2]], self._dilate)
        weight = np.where(near > 0, weight, 0.0).astype(np.float32)
        base_uv, zb = cam.project(np.zeros((1, 3)), return_depth=True)
        if not zb[0] > 0:
            return Centerline2D(ok=False, reason='the base is behind the camera')
        width_px = 2.0 * self.cfg.tube_radius * max(cam.fx, cam.fy) / zb[0]
        return self.extractor.extract(mask, weight, roi[:2], base_uv[0], width_px,
                                      self.cfg.segmentation.min_area_px)

    def _corrected_tip(self, st, views):
        """
        Return the tip from the two views' half-maximum tips, corrected for the end geometry.

        Free tube end: the half-maximum lies beyond the projected axis end by ≈ 0.866·b, with
        b = r·|a·d| the along-axis semi-axis of the projected end face (a: 3D tip tangent, d: view
        ray; perspective makes |a·d| > 0 even for a tube parallel to the image). With a magnet of
        radius Rm beyond the tip pointing towards a camera, its silhouette hides the tube's last
        ≈ Rm·|a·d| in that view instead. The tip direction a is triangulated from the two image
        tangents at the tip (each back-projects to a plane through its camera; a is their
        intersection), or, where those planes are nearly parallel, taken from the 3D points of the
        last 4 mm. Returns (tip (3,), reprojection error px, a (3,), image-based a or None, the
        corrected image tips, per view sin of the angle between the tip tangent and the view ray).
        """
        good = st.weights > 0
        Xg = st.X[good]
        near = np.linalg.norm(Xg - st.tip, axis=1) < 4e-3
        Xt = np.vstack([Xg[near] if np.count_nonzero(near) >= 3 else Xg[-5:], st.tip])
        if len(Xt) < 3:
            raise ValueError('too few matches near the tip')
        a = np.linalg.svd(Xt - Xt.mean(axis=0), full_matrices=False)[2][0]
        if a @ (Xt[-1] - Xt[0]) < 0:
            a = -a
        tips = [v.tip for v in views]
        tip, a_img, side_on = st.tip, None, [1.0, 1.0]
        for _ in range(2):
            a_img = self._image_tangent(views, tips, a, side_on)
            use = a if a_img is None else a_img
            tips, along = [], []
            for k, (cam, v) in enumerate(zip(self.cams, views)):
                dvec = tip - cam.t
                dvec /= np.linalg.norm(dvec)
                z = cam.to_camera(tip[None])[0, 2]
                ad = float(use @ dvec)
                # 1: tube across the view, 0: end-on
                side_on[k] = float(np.sqrt(max(1.0 - ad * ad, 0.0)))
                px = max(cam.fx, cam.fy) / z
                p2 = cam.project(np.vstack([tip, tip + 1e-3 * use]))
                t2 = p2[1] - p2[0]
                t2 = t2 / np.linalg.norm(t2) if np.linalg.norm(t2) > 1e-9 else v.tip_tangent
                along.append(t2)
                Rm, r = self.cfg.magnet_radius, self.cfg.tube_radius
                if Rm > r and ad < 0:
                    # hidden behind the magnet: its outline crosses the tube Rm·|a·d| before the
                    # end (a little less at the tube's edges)
                    tips.append(v.tip
                                + 0.5 * (1 + np.sqrt(1 - (r / Rm) ** 2)) * Rm * abs(ad) * px * t2)
                else:
                    tips.append(v.tip - 0.866 * r * abs(ad) * px * t2)
            # a view that sees the end nearly end-on cannot place the tip along the tube
            tip, err = triangulate_weighted(self.cams, tips, along,
                                            [max(s_ * s_, 1e-3) for s_ in side_on])
        a_img = self._image_tangent(views, tips, a, side_on)
        return tip, err, a, a_img, tips, side_on

    def _image_tangent(self, views, tips, a_ref, side_on):
        """
        Return the 3D tip direction from the two image tangents at the tips.

        None if ill-conditioned (planes nearly parallel, or a view sees the end nearly end-on).
        """
        if min(side_on) < 0.5:
            return None
        normals = []
        for cam, v, tp in zip(self.cams, views, tips):
            if v.tip_tangent is None:
                return None
            _, d = cam.rays(np.vstack([tp, tp + 5.0 * v.tip_tangent]))
            nrm = np.cross(d[0], d[1])
            normals.append(nrm / np.linalg.norm(nrm))
        a3 = np.cross(normals[0], normals[1])
        if np.linalg.norm(a3) < 0.3:
            return None
        a3 /= np.linalg.norm(a3)
        return a3 if a3 @ a_ref > 0 else -a3

    # -- pipeline ---------------------------------------------------------------------------------
    def process(self, img_top, img_side) -> TrackResult:
        """
        Track one image pair.

        Never raises on bad images: a failure comes back as a result with ok = False and the
        reason.
        """
        t0 = time.perf_counter()
        try:
            return self._process(img_top, img_side, t0)
        except Exception as exc:  # a defect must not become a crash or a wrong shape
            return TrackResult(ok=False, reason=f'internal error: {type(exc).__name__}: {exc}',
                               time_s=time.perf_counter() - t0)

    def _process(self, img_top, img_side, t0) -> TrackResult:
        cfg = self.cfg
        views = [self._view(0, img_top), self._view(1, img_side)]
        q = {'gaps_px': [list(v.gaps_px) for v in views],
             'length_px': [v.length_px for v in views],
             'width_px': [v.width_px for v in views],
             'unused_area_px': [v.unused_area_px for v in views]}
        names = ('top', 'side')

        def fail(reason):
            return TrackResult(ok=False, reason=reason, quality=q, views=views,
                               time_s=time.perf_counter() - t0)

        for name, v in zip(names, views):
            if not v.ok:
                return fail(f'{name} camera: {v.reason}')
            tube_area = v.length_px * max(v.width_px, 1.0)
            if v.unused_area_px > cfg.max_unused_fraction * tube_area:
                return fail(f'{name} camera: tube-coloured area off the tracked tube '
                            f'({v.unused_area_px} px): tube partly hidden or clutter')
        A, B = views
        try:
            st = reconstruct(self.cams[0], self.cams[1], A.points, A.valid, B.points, B.valid,
                             A.tip, B.tip, method=cfg.triangulation,
                             matcher=match_along_epipolar_dp
                             if cfg.matcher == 'dp' else match_along_epipolar)
        except (ValueError, np.linalg.LinAlgError) as exc:
            return fail(f'stereo reconstruction failed: {exc}')
        med = float(np.median(st.reproj_px))
        q.update(reprojection_median_px=med, well_conditioned=st.well_conditioned,
                 n_matches=int(st.X.shape[0]))
        if med > cfg.max_reprojection_px:
            return fail(f'the views disagree (median reprojection error {med:.2f} px)')
        w = np.where(st.reproj_px <= max(3 * med, cfg.max_reprojection_px), st.weights, 0.0)
        if np.count_nonzero(w) < 6:
            return fail('too few well-conditioned stereo matches')
        X, tip, tip_err, end_dir, tips2d = st.X, st.tip, st.tip_reproj_px, None, [A.tip, B.tip]
        if cfg.tip_end_correction:
            try:
                tip, tip_err, a, end_dir, tips2d, side_on = self._corrected_tip(st, views)
                q.update(tip_side_on=[round(x, 3) for x in side_on])
                for name, v, t2d, so in zip(names, views, tips2d, side_on):
                    if so < cfg.end_on_side_on:
                        # this view sees the end nearly end-on, so the end is resolved only if it
                        # lies in a plane through this camera: then its image is a straight line
                        near = np.linalg.norm(v.points - t2d, axis=1) < cfg.end_on_straight_px
                        P2 = v.points[near & v.valid]
                        dev = _line_deviation(P2) if len(P2) >= 3 else 0.0
                        q.update(end_on_line_deviation_px=dev)
                        if dev > cfg.end_on_max_deviation_px:
                            return fail(f'the tip points (nearly) at the {name} camera and its '
                                        f'end curves out of that view (by {dev:.1f} px): the end '
                                        'cannot be resolved')
            except (ValueError, np.linalg.LinAlgError) as exc:
                return fail(f'stereo reconstruction failed at the tip: {exc}')
            keep = (X - tip) @ a < 0                                  # nothing beyond the tip
            X, w = X[keep], w[keep]
        q.update(tip_reprojection_px=tip_err)
        if tip_err > cfg.max_tip_reprojection_px:
            return fail(f'the views disagree at the tip ({tip_err:.1f} px): '
                        'tip hidden in one view?')
        use = w > 1e-3 * w.max()  # unusable matches would still distort the spline parameter
        X = np.vstack([X[use], tip])
        w = np.concatenate([w[use], [5.0 * max(float(w.max()), 1e-9)]])
        # the spline may bridge short stretches without usable stereo data, not long ones
        supported = np.vstack(([np.zeros(3)] if cfg.pin_base else [])
                              + [X[w >= cfg.min_condition ** 2]])
        jumps = np.linalg.norm(np.diff(supported, axis=0), axis=1)
        q.update(largest_data_gap_m=float(jumps.max()) if jumps.size else 0.0)
        if jumps.size and jumps.max() > cfg.max_data_gap:
            return fail(f'no usable stereo matches over {jumps.max() * 1e3:.1f} mm of the tube '
                        '(hidden, or running along the epipolar direction in both views)')
        try:
            fit = fit_curve(X, w, cfg.num_points, cfg.knot_spacing, cfg.smoothing, cfg.pin_base,
                            end_tangent=end_dir)
        except (ValueError, np.linalg.LinAlgError) as exc:
            return fail(f'curve fit failed: {exc}')
        q.update(length_m=fit.length, fit_residual_m=fit.residual_rms)
        # the fitted shape must lie on the tube in both images
        offs = []
        for name, cam, v, t2d in zip(names, self.cams, views, tips2d):
            poly = np.vstack([v.points[v.valid], t2d])
            offs.append(float(_distance_to_polyline(cam.project(fit.points), poly).max()))
        q.update(shape_offset_px=offs)
        worst = int(np.argmax(offs))
        if offs[worst] > cfg.max_shape_offset_px:
            return fail(f'the fitted shape leaves the tube in the {names[worst]} image by '
                        f'{offs[worst]:.1f} px')
        if cfg.expected_length > 0 and \
                abs(fit.length - cfg.expected_length) > cfg.length_tolerance * cfg.expected_length:
            return fail(f'tracked length {fit.length * 1e3:.1f} mm differs from the expected '
                        f'{cfg.expected_length * 1e3:.1f} mm (occluded or cut off?)')
        reproj = [cam.project(fit.points) for cam in self.cams]
        return TrackResult(ok=True, points=fit.points, frames=fit.frames,
                           tip_position=fit.points[-1].copy(),
                           tip_rotation=fit.frames[-1].copy(), quality=q, views=views,
                           reprojected=reproj, time_s=time.perf_counter() - t0)


def _line_deviation(P) -> float:
    """Return the largest distance of 2D points from their total-least-squares line."""
    c = P - P.mean(axis=0)
    n = np.linalg.svd(c, full_matrices=False)[2][1]
    return float(np.abs(c @ n).max())


def _distance_to_polyline(P, Q) -> np.ndarray:
    """Return the distance of each 2D point P (n, 2) to the polyline Q (m, 2)."""
    if len(Q) < 2:
        return np.linalg.norm(P - Q[:1], axis=1)
    a, b = Q[:-1], Q[1:]
    ab = b - a
    t = np.clip(np.einsum('nmk,mk->nm', P[:, None, :] - a[None], ab)
                / np.maximum((ab * ab).sum(1), 1e-12), 0, 1)
    d = P[:, None, :] - (a[None] + t[..., None] * ab[None])
    return np.sqrt((d * d).sum(-1)).min(axis=1)


def draw_debug(images, result: TrackResult) -> np.ndarray:
    """
    Draw a side-by-side BGR debug image.

    2D centrelines (green: valid, orange: bridged), tips (red), the reprojected 3D curve (magenta)
    and the status line.
    """
    outs = []
    for i, img in enumerate(images):
        im = np.asarray(img)
        im = cv2.cvtColor(im, cv2.COLOR_GRAY2BGR) if im.ndim == 2 else im.copy()
        if i < len(result.views) and result.views[i].points.size:
            v = result.views[i]
            pts = np.round(v.points).astype(np.int32)
            for k in range(len(pts) - 1):
                col = (0, 200, 0) if v.valid[k] and v.valid[k + 1] else (0, 140, 255)
                cv2.line(im, tuple(pts[k]), tuple(pts[k + 1]), col, 1, cv2.LINE_AA)
            if v.tip is not None:
                cv2.circle(im, tuple(np.round(v.tip).astype(int)), 4, (0, 0, 255), 1, cv2.LINE_AA)
        if result.ok and i < len(result.reprojected):
            for p in np.round(result.reprojected[i]).astype(int):
                cv2.circle(im, tuple(p), 2, (255, 0, 255), -1)
        outs.append(im)
    h = max(o.shape[0] for o in outs)
    outs = [cv2.copyMakeBorder(o, 0, h - o.shape[0], 0, 0, cv2.BORDER_CONSTANT) for o in outs]
    out = np.hstack(outs)
    text = 'OK' if result.ok else f'FAIL: {result.reason}'
    cv2.putText(out, text[:110], (8, 20), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (0, 0, 0), 3, cv2.LINE_AA)
    cv2.putText(out, text[:110], (8, 20), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (255, 255, 255), 1,
                cv2.LINE_AA)
    return out
