"""
Sub-pixel 2D centreline of the tube in one image, ordered from the base to the tip.

1. Coarse order: the mask is reduced so that the tube is ~3–4 px wide; the geodesic distance
   from the pixel nearest to the projected base (Dijkstra inside the mask) orders the tube, and the
   weighted centroids of geodesic-distance bins give an ordered coarse polyline. Further
   components ahead of the tip within ``max_gap_px`` are chained (bridged gaps, e.g. a fixture
   in front of the tube) and reported.
2. Refinement: the polyline is resampled every ``step_px``; at each point the tube weight (linear
   in coverage, see :mod:`segmentation`) is sampled along the normal, a local baseline removed, and
   the point moved to the intensity-weighted centroid (iterated). Points whose profile carries too
   little weight (gaps) are marked invalid.
3. Tip: the cross-section-summed weight along the tangent falls to half its value at the tube end.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import dijkstra


@dataclass
class CenterlineConfig:
    step_px: float = 2.0             # spacing of the refined points
    refine_iterations: int = 3
    max_gap_px: float = 40.0         # longest bridged gap in the tube's image
    base_search_px: float = 20.0     # the tube must come this close to the projected base
    border_margin_px: float = 2.0    # a tube touching the border is out of view
    min_length_px: float = 30.0
    profile_step_px: float = 0.5
    min_profile_fraction: float = 0.35   # of the expected cross-section weight for a valid point
    # reduction for the ordering step (0: auto, tube ≈ 3.5 px wide)
    coarse_factor: int = 0


@dataclass
class Centerline2D:
    """Result for one view. points are real (distorted) pixel coordinates, base to tip."""

    ok: bool
    reason: str = ''
    points: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    valid: np.ndarray = field(default_factory=lambda: np.zeros(0, bool))
    tip: np.ndarray | None = None
    tip_tangent: np.ndarray | None = None  # unit 2D tangent at the tip (pixels, towards the tip)
    length_px: float = 0.0
    width_px: float = 0.0                 # measured tube width (median)
    gaps_px: list = field(default_factory=list)   # lengths of bridged gaps
    # tube-coloured area not on the tube (clutter / hidden parts)
    unused_area_px: int = 0
    touches_border: bool = False


def _fail(reason: str, **kw) -> Centerline2D:
    return Centerline2D(ok=False, reason=reason, **kw)


def _geodesic(allowed: np.ndarray, src: tuple) -> np.ndarray:
    """
    Return the geodesic distance from pixel src = (y, x) inside the boolean image `allowed`.

    8-neighbour, √2 diagonals; inf elsewhere.
    """
    h, w = allowed.shape
    idx = -np.ones(h * w, np.int64)
    nz = np.flatnonzero(allowed.ravel())
    idx[nz] = np.arange(nz.size)
    grid = idx.reshape(h, w)
    rows, cols, wts = [], [], []
    for dy, dx, wt in ((0, 1, 1.0), (1, 0, 1.0), (1, 1, 2 ** 0.5), (1, -1, 2 ** 0.5)):
        a = grid[0:h - dy, max(0, -dx):w - max(0, dx)]
        b = grid[dy:h, max(0, dx):w - max(0, -dx)]
        m = (a >= 0) & (b >= 0)
        rows.append(a[m])
        cols.append(b[m])
        wts.append(np.full(int(m.sum()), wt))
    r, c, wv = np.concatenate(rows), np.concatenate(cols), np.concatenate(wts)
    g = coo_matrix((wv, (r, c)), shape=(nz.size, nz.size)).tocsr()
    d = dijkstra(g, directed=False, indices=int(grid[src]))
    out = np.full(h * w, np.inf)
    out[nz] = d
    return out.reshape(h, w)


def _smooth_tangents(P: np.ndarray, half: int = 2) -> np.ndarray:
    n = len(P)
    i0 = np.clip(np.arange(n) - half, 0, n - 1)
    i1 = np.clip(np.arange(n) + half, 0, n - 1)
    t = P[i1] - P[i0]
    nt = np.linalg.norm(t, axis=1, keepdims=True)
    return t / np.where(nt > 1e-9, nt, 1.0)


def _resample(P: np.ndarray, step: float) -> np.ndarray:
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(P, axis=0), axis=1))])
    if s[-1] <= 0:
        return P[:1]
    n = max(int(np.ceil(s[-1] / step)) + 1, 2)
    q = np.linspace(0.0, s[-1], n)
    return np.column_stack([np.interp(q, s, P[:, 0]), np.interp(q, s, P[:, 1])])


class CenterlineExtractor:
    """Extract the ordered sub-pixel centreline from a mask and a tube-weight image."""

    def __init__(self, cfg: CenterlineConfig | None = None):
        self.cfg = cfg or CenterlineConfig()

    def extract(self, mask: np.ndarray, weight: np.ndarray, weight_origin, base_uv,
                tube_width_px: float, min_area_px: int = 20) -> Centerline2D:
        """
        Extract the centreline of one view.

        mask: uint8 (H, W); weight: float32 tube weight over a ROI whose top-left pixel is
        weight_origin (x0, y0); base_uv: projected base point (real pixels); tube_width_px:
        expected tube width near the base.
        """
        cfg = self.cfg
        H, W = mask.shape
        F = cfg.coarse_factor if cfg.coarse_factor > 0 else max(1, int(round(tube_width_px / 3.5)))
        hc, wc = H // F, W // F
        if F > 1:
            cov = cv2.resize(mask[:hc * F, :wc * F], (wc, hc),
                             interpolation=cv2.INTER_AREA).astype(np.float32) / 255
        else:
            cov = mask.astype(np.float32) / 255
        coarse = (cov > 0.2).astype(np.uint8)
        ncomp, labels, stats, _ = cv2.connectedComponentsWithStats(coarse, connectivity=8)
        min_area_c = max(1, int(min_area_px / (F * F)))
        areas = stats[:, cv2.CC_STAT_AREA]
        big = [k for k in range(1, ncomp) if areas[k] >= min_area_c]
        if not big:
            return _fail('no tube pixels in the image')
        base = np.asarray(base_uv, dtype=float)
        if not np.all(np.isfinite(base)):
            return _fail('the base does not project into this camera')

        def to_full(c):
            # coarse pixel centres in full-resolution pixel coordinates
            return (np.asarray(c, dtype=float) + 0.5) * F - 0.5

        ys, xs = np.nonzero(labels > 0)
        lab = labels[ys, xs]
        keep = np.isin(lab, big)
        ys, xs, lab = ys[keep], xs[keep], lab[keep]
        d_base = np.hypot(to_full(xs) - base[0], to_full(ys) - base[1])
        k0 = int(np.argmin(d_base))
        if d_base[k0] > cfg.base_search_px + F:
            return _fail('tube not found near the base '
                         f'(nearest tube pixel {d_base[k0]:.0f} px away)')
        used = set()
        comp = int(lab[k0])
        src = (int(ys[k0]), int(xs[k0]))
        offset = 0.0
        gaps = []
        bins_u, bins_v, bins_w, bins_g = [], [], [], []
        while True:
            used.add(comp)
            bx, by, bw, bh = stats[comp, :4]
            allowed = labels[by:by + bh, bx:bx + bw] == comp
            g = _geodesic(allowed, (src[0] - by, src[1] - bx))
            cy, cx = np.nonzero(np.isfinite(g))
            gv = g[cy, cx]
            cy, cx = cy + by, cx + bx
            wv = cov[cy, cx]
            b = np.floor(gv).astype(np.int64)
            nb = int(b.max()) + 1
            sw = np.bincount(b, wv, nb)
            su = np.bincount(b, wv * to_full(cx), nb)
            sv = np.bincount(b, wv * to_full(cy), nb)
            ok = sw > 1e-6
            bins_u.append(su[ok] / sw[ok])
            bins_v.append(sv[ok] / sw[ok])
            bins_w.append(sw[ok])
            bins_g.append(offset + np.arange(nb)[ok])
            # chain another component that starts ahead of this one's end within max_gap
            U = np.concatenate(bins_u)
            V = np.concatenate(bins_v)
            if len(U) < 3:
                break
            end = np.array([U[-1], V[-1]])
            back = np.array([U[max(len(U) - 4, 0)], V[max(len(V) - 4, 0)]])
            tdir = end - back
            tdir /= max(np.linalg.norm(tdir), 1e-9)
            cand = ~np.isin(lab, list(used))
            if not np.any(cand):
                break
            dv = np.column_stack([to_full(xs[cand]) - end[0], to_full(ys[cand]) - end[1]])
            dist = np.linalg.norm(dv, axis=1)
            ahead = (dv @ tdir) > 0.7 * dist
            dist = np.where(ahead, dist, np.inf)
            j = int(np.argmin(dist))
            if not np.isfinite(dist[j]) or dist[j] > cfg.max_gap_px + 2 * F:
                break
            gaps.append(float(dist[j]))
            ci = np.flatnonzero(cand)[j]
            comp, src = int(lab[ci]), (int(ys[ci]), int(xs[ci]))
            offset = float(bins_g[-1][-1]) + dist[j] / F + 1.0
        U, V = np.concatenate(bins_u), np.concatenate(bins_v)
        unused = int(sum(areas[k] for k in big if k not in used)) * F * F
        coarse_pts = np.column_stack([U, V])
        # the tube starts at the projected base (clamped there): pin the first point to it
        # (bins within a tube width of the base are a half-disc round the source pixel: dropped)
        near = np.linalg.norm(coarse_pts - base, axis=1) <= max(0.5 * tube_width_px, 1.5 * F)
        coarse_pts = np.vstack([base, coarse_pts[~near]])
        # the last bins (end cap, curled wavefront) are unreliable: cut one tube width; the tip is
        # found by extrapolating the refined curve
        sc = np.concatenate([[0.0],
                             np.cumsum(np.linalg.norm(np.diff(coarse_pts, axis=0), axis=1))])
        coarse_pts = coarse_pts[sc <= sc[-1] - max(tube_width_px, 2 * F)]
        if len(coarse_pts) < 3:
            return _fail('tube too short in the image')
        return self._refine(coarse_pts, weight, weight_origin, tube_width_px, gaps, unused, (W, H))

    # -- refinement -------------------------------------------------------------------------------
    def _sample(self, weight, origin, pts):
        """
        Sample the weight image bilinearly at pts (..., 2) (full-image pixel coordinates).

        Outside the ROI → 0.
        """
        shp = pts.shape[:-1]
        mx = (pts[..., 0] - origin[0]).astype(np.float32).reshape(-1, 1)
        my = (pts[..., 1] - origin[1]).astype(np.float32).reshape(-1, 1)
        if mx.shape[0] > 32000:  # remap's map size limit
            parts = [self._sample(weight, origin, p)
                     for p in np.array_split(pts.reshape(-1, 2), 4)]
            return np.concatenate(parts).reshape(shp)
        out = cv2.remap(weight, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT,
                        borderValue=0)
        return out.reshape(shp)

    def _profiles(self, weight, origin, P, N, half_w):
        """Return baseline-corrected weight profiles across the tube at points P along N."""
        st = self.cfg.profile_step_px
        outer = half_w + 4.0
        u = np.arange(-outer, outer + 1e-9, st)
        S = self._sample(weight, origin, P[:, None, :] + u[None, :, None] * N[:, None, :])
        ring = np.abs(u) > half_w + 1.0
        base = np.median(S[:, ring], axis=1)
        inner = np.abs(u) <= half_w + 1.0
        Wt = S[:, inner] - base[:, None]
        return u[inner], Wt

    def _refine(self, coarse, weight, origin, width_px, gaps, unused, size) -> Centerline2D:
        cfg = self.cfg
        W, H = size
        half_w = 0.5 * width_px
        base = coarse[0].copy()
        P = _resample(coarse, cfg.step_px)
        expected = None
        valid = np.ones(len(P), bool)
        for it in range(max(cfg.refine_iterations, 1)):
            if it > 0 and np.all(valid):                      # keep the spacing even (no gaps)
                P = _resample(P, cfg.step_px)
            T = _smooth_tangents(P, 2)
            N = np.column_stack([-T[:, 1], T[:, 0]])
            u, Wt = self._profiles(weight, origin, P, N, half_w)
            mass = Wt.sum(axis=1) * cfg.profile_step_px
            if expected is None:
                expected = float(np.median(mass))
                if expected <= 1e-6:
                    return _fail('tube weight is zero along the centreline')
            valid = mass > cfg.min_profile_fraction * expected
            shift = np.where(valid,
                             (Wt * u).sum(axis=1)
                             / np.where(valid, mass / cfg.profile_step_px, 1.0), 0.0)
            shift = np.clip(shift, -half_w, half_w)
            shift[0] = 0.0                                    # the base stays pinned
            P = P + shift[:, None] * N
        widths = mass / np.maximum(Wt.max(axis=1), 1e-9)
        # tip: half-maximum of the cross-section weight along the quadratic extrapolation of the
        # last valid points
        iv = np.flatnonzero(valid)
        if iv.size < 6:
            return _fail('no valid centreline points')
        last = int(iv[-1])
        P, valid, mass = P[:last + 1], valid[:last + 1], mass[:last + 1]
        s_all = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(P, axis=0), axis=1))])
        inner = valid & (s_all < s_all[-1] - 1.5 * width_px) & (s_all > s_all[-1] - 6 * width_px)
        ref = (float(np.median(mass[inner])) if np.count_nonzero(inner) >= 3
               else float(np.median(mass[valid])))
        k_fit = valid & (s_all > s_all[-1] - 6 * width_px)
        if np.count_nonzero(k_fit) < 4:
            k_fit = valid.copy()
        sf = s_all[k_fit] - s_all[-1]
        cx = np.polyfit(sf, P[k_fit, 0], 2)
        cy = np.polyfit(sf, P[k_fit, 1], 2)
        v = np.arange(-1.0 * width_px, 2.5 * width_px + 1e-9, 0.5)
        A_pts = np.column_stack([np.polyval(cx, v), np.polyval(cy, v)])
        Tq = np.column_stack([np.polyval(np.polyder(cx), v), np.polyval(np.polyder(cy), v)])
        Tq /= np.maximum(np.linalg.norm(Tq, axis=1, keepdims=True), 1e-9)
        u, A = self._profiles(weight, origin, A_pts, np.column_stack([-Tq[:, 1], Tq[:, 0]]),
                              half_w)
        A = A.sum(axis=1) * cfg.profile_step_px
        below = np.flatnonzero((A < 0.5 * ref) & (v > -0.5 * width_px))
        if ref <= 0 or below.size == 0:
            return _fail('tube end not found (tip beyond the image or merged with clutter)')
        k = int(below[0])
        a0, a1 = A[k - 1] - 0.5 * ref, A[k] - 0.5 * ref
        tip_v = v[k - 1] + (v[k] - v[k - 1]) * a0 / (a0 - a1) if a0 > 0 else v[k]
        tip = np.array([np.polyval(cx, tip_v), np.polyval(cy, tip_v)])
        t_end = np.array([np.polyval(np.polyder(cx), tip_v), np.polyval(np.polyder(cy), tip_v)])
        t_end /= max(np.linalg.norm(t_end), 1e-9)
        # extrapolated points between the last refined point and the tip
        if tip_v > cfg.step_px:
            ve = np.arange(cfg.step_px, tip_v - 0.25 * cfg.step_px, cfg.step_px)
            P = np.vstack([P, np.column_stack([np.polyval(cx, ve), np.polyval(cy, ve)])])
            valid = np.concatenate([valid, np.ones(len(ve), bool)])
        # drop points at/after the tip and append the tip
        along = (P - tip) @ t_end
        keep = along < -0.5 * cfg.step_px
        keep[0] = True
        P = np.vstack([P[keep], tip])
        valid = np.concatenate([valid[keep], [True]])
        P[0] = base
        seglen = np.linalg.norm(np.diff(P, axis=0), axis=1)
        length = float(seglen.sum())
        m = cfg.border_margin_px
        border = bool(np.any((P[:, 0] < m - 0.5) | (P[:, 0] > W - 0.5 - m) | (P[:, 1] < m - 0.5)
                             | (P[:, 1] > H - 0.5 - m)))
        res = Centerline2D(ok=True, points=P, valid=valid, tip=tip, tip_tangent=t_end,
                           length_px=length,
                           width_px=float(np.median(widths)) if widths.size else 0.0, gaps_px=gaps,
                           unused_area_px=unused, touches_border=border)
        if border:
            res.ok, res.reason = False, 'tube reaches the image border (out of view)'
        elif length < cfg.min_length_px:
            res.ok, res.reason = False, f'tube too short in the image ({length:.0f} px)'
        return res
