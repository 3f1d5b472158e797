"""
Synthetic camera images of the manipulator.

A shaded tube of given radius and colour along a known 3D centreline, seen by calibrated
perspective cameras (with their lens distortion).

Each pixel's ray is tested against the tube exactly: the tube is a chain of cylinders (capsules at
the inner joints, flat ends at the base and tip); coverage is antialiased from the signed
ray–surface distance in pixels, shading is Lambertian with a headlight. Only pixels in the
projected bounding boxes of the segments are evaluated (vectorised), so the cost follows the tube's
image area rather than the image size. Options: tip magnet, clamp block, background gradient and
clutter, lighting gain, Gaussian noise, blur and occluding rectangles.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from .camera import PinholeCamera
from .curves import arc_length, resample_polyline


@dataclass
class TubeStyle:
    radius: float = 0.001                       # m (2 mm tube)
    color_bgr: tuple = (190, 95, 25)            # blue PEBAX tube
    ambient: float = 0.55
    diffuse: float = 0.45
    segment_length: float = 0.001               # m, resampling of the centreline for rendering


@dataclass
class MagnetStyle:
    enabled: bool = False
    radius: float = 0.003                       # 6 mm ring magnets
    length: float = 0.008                       # m, beyond the tube tip along the tip tangent
    color_bgr: tuple = (95, 95, 100)            # nickel-plated: neutral grey
    ambient: float = 0.5
    diffuse: float = 0.5


@dataclass
class SceneStyle:
    background_bgr: tuple = (205, 205, 200)
    gradient: float = 0.0                       # relative brightness change across the image
    clutter: int = 0                            # number of random background shapes
    # OpenCV hue range kept free of clutter (the tube's)
    clutter_hue_exclude: tuple = (90, 135)
    clamp: bool = True                          # grey clamp block behind the base (x < 0)
    clamp_radius: float = 0.004
    clamp_length: float = 0.012
    clamp_bgr: tuple = (235, 235, 235)
    seed: int = 0


@dataclass
class Effects:
    gain: float = 1.0                           # global lighting gain
    noise_sigma: float = 0.0                    # grey levels (Gaussian, per channel)
    blur_sigma: float = 0.0                     # px (Gaussian)
    occluders: list = field(default_factory=list)  # per view: list of (x0, y0, x1, y1, (b, g, r))
    seed: int | None = None


def _cylinder_pairs(cam: PinholeCamera, P0, P1, radius: float, flat0, flat1, roi):
    """
    Evaluate the pixels near each segment (P0→P1) against its cylinder.

    For each segment, the pixels of its projected box that lie near the projected segment (2D
    pre-filter), then the exact ray–cylinder distance in 3D. Returns flat pixel indices into the
    ROI, signed edge distance in px (negative inside) and the radial fraction ρ = distance/radius
    (for shading). float32 throughout (sub-µm in 3D).
    """
    f32 = np.float32
    x0r, y0r, x1r, y1r = roi
    uv0, z0 = cam.project(P0, return_depth=True)
    uv1, z1 = cam.project(P1, return_depth=True)
    ok = (z0 > 1e-6) & (z1 > 1e-6) & np.all(np.isfinite(uv0), axis=1) & np.all(np.isfinite(uv1),
                                                                               axis=1)
    uv0, uv1 = np.nan_to_num(uv0), np.nan_to_num(uv1)
    f = max(cam.fx, cam.fy)
    zmin = np.where(ok, np.minimum(z0, z1), 1.0)
    # slack for lens distortion bending the projected segment (bounded by a fraction of the chord)
    chord = np.linalg.norm(uv1 - uv0, axis=1)
    rpx = radius * f / zmin + 2.0 + (0.05 * chord if cam.has_distortion else 0.0)
    lo = np.floor(np.minimum(uv0, uv1) - rpx[:, None]).astype(np.int64)
    hi = np.ceil(np.maximum(uv0, uv1) + rpx[:, None]).astype(np.int64) + 1
    lo[:, 0] = np.clip(lo[:, 0], x0r, x1r)
    hi[:, 0] = np.clip(hi[:, 0], x0r, x1r)
    lo[:, 1] = np.clip(lo[:, 1], y0r, y1r)
    hi[:, 1] = np.clip(hi[:, 1], y0r, y1r)
    w = np.where(ok, hi[:, 0] - lo[:, 0], 0).clip(0)
    h = np.where(ok, hi[:, 1] - lo[:, 1], 0).clip(0)
    sizes = w * h
    total = int(sizes.sum())
    if total == 0:
        return None

    def rep(a):  # per-segment value → per candidate pixel
        return np.repeat(np.asarray(a, dtype=f32), sizes)

    start = np.concatenate([[0], np.cumsum(sizes)[:-1]])
    kf = np.arange(total, dtype=f32) - rep(start)
    wsf = rep(w)
    row = np.floor((kf + f32(0.5)) / wsf)
    col = kf - row * wsf
    # 2D pre-filter: distance from the pixel to the projected segment
    qx = col + rep(lo[:, 0] - uv0[:, 0])
    qy = row + rep(lo[:, 1] - uv0[:, 1])
    ab = uv1 - uv0
    abx, aby = rep(ab[:, 0]), rep(ab[:, 1])
    tt = np.clip((qx * abx + qy * aby) * rep(1.0 / np.maximum((ab ** 2).sum(1), 1e-12)), f32(0),
                 f32(1))
    ex, ey = qx - tt * abx, qy - tt * aby
    keep = np.flatnonzero(ex * ex + ey * ey <= rep(rpx ** 2))
    if keep.size == 0:
        return None
    seg = np.repeat(np.arange(len(P0), dtype=np.int32), sizes)[keep]
    px = (col[keep] + rep(lo[:, 0])[keep]).astype(np.int32)
    py = (row[keep] + rep(lo[:, 1])[keep]).astype(np.int32)
    G = cam.ray_grid_planes()
    dx, dy, dz = G[0, py, px], G[1, py, px], G[2, py, px]       # unit rays
    w0 = (cam.t - P0).astype(f32)                               # per segment: O − S0
    V = (P1 - P0).astype(f32)
    w0x, w0y, w0z = w0[seg, 0], w0[seg, 1], w0[seg, 2]
    vx, vy, vz = V[seg, 0], V[seg, 1], V[seg, 2]
    b = dx * vx + dy * vy + dz * vz
    c = vx * vx + vy * vy + vz * vz
    dd = dx * w0x + dy * w0y + dz * w0z
    e = vx * w0x + vy * w0y + vz * w0z
    den = np.maximum(c - b * b, f32(1e-7) * c)
    tc_free = (e - b * dd) / den                                # closest approach of the two lines
    tc = np.clip(tc_free, f32(0), f32(1))
    sc = b * tc - dd                                            # range along the ray
    ex = w0x + sc * dx - tc * vx
    ey = w0y + sc * dy - tc * vy
    ez = w0z + sc * dz - tc * vz
    dist = np.sqrt(ex * ex + ey * ey + ez * ez)
    zc = cam.R[:, 2].astype(f32)
    dz_cam = dx * zc[0] + dy * zc[1] + dz * zc[2]  # cos of the ray to the optical axis
    fr = f32(f)
    edge = (dist - f32(radius)) * fr / np.maximum(sc * dz_cam, f32(1e-6))
    rho = dist * f32(1.0 / radius)
    # segments with a flat end: finite cylinder = side surface within the slab ∪ end disks, each
    # with an antialiasing distance (radial, axial across the end edge, radial in the disk plane)
    fl = np.flatnonzero((flat0 | flat1)[seg])
    if fl.size:
        sg = seg[fl]
        t_f = tc_free[fl]
        s_f = b[fl] * t_f - dd[fl]
        lx = w0x[fl] + s_f * dx[fl] - t_f * vx[fl]
        ly = w0y[fl] + s_f * dy[fl] - t_f * vy[fl]
        lz = w0z[fl] + s_f * dz[fl] - t_f * vz[fl]
        dline = np.sqrt(lx * lx + ly * ly + lz * lz)
        scale = fr / np.maximum(s_f * dz_cam[fl], f32(1e-6))
        side = (dline - f32(radius)) * scale
        vlen = np.sqrt(c[fl])
        beyond1 = np.where(flat1[sg], (t_f - 1) * vlen * scale, -np.inf)
        beyond0 = np.where(flat0[sg], -t_f * vlen * scale, -np.inf)
        e_flat = np.maximum(side, np.maximum(beyond0, beyond1))
        r_flat = dline * f32(1.0 / radius)
        e_side_only = e_flat.copy()
        dvec = np.column_stack([dx[fl], dy[fl], dz[fl]]).astype(np.float64)
        axis = (P1 - P0)[sg]
        an = axis / np.linalg.norm(axis, axis=1, keepdims=True)
        cosd = np.abs(np.einsum('ij,ij->i', dvec, an))
        for flat, t_end in ((flat0, 0.0), (flat1, 1.0)):
            sel = flat[sg]
            if not np.any(sel):
                continue
            pe = P0[sg] + t_end * axis
            den2 = np.einsum('ij,ij->i', dvec, axis)
            lam = np.einsum('ij,ij->i', pe - cam.t, axis) / np.where(np.abs(den2) > 1e-15, den2,
                                                                     1e-15)
            hit = cam.t + lam[:, None] * dvec
            ok_d = sel & (lam > 0)
            e_disk = np.where(ok_d, (np.linalg.norm(hit - pe, axis=1) - radius) * f
                              / np.maximum(lam * dz_cam[fl], 1e-6), np.inf).astype(f32)
            use = e_disk < e_flat
            # shade as the end face only where the side surface does not cover the pixel
            facing = (den2 > 0) if t_end == 0.0 else (den2 < 0)
            face = use & (e_side_only > 0) & facing
            e_flat = np.where(use, e_disk, e_flat)
            r_flat = np.where(face, np.sqrt(np.clip(1 - cosd ** 2, 0, 1)), r_flat).astype(f32)
        edge[fl] = e_flat
        rho[fl] = r_flat
    depth = sc * dz_cam
    idx = (py - y0r) * (x1r - x0r) + (px - x0r)
    return idx, edge, rho, depth


class Renderer:
    """Render the tube (and optional magnet / clamp) into the images of a list of cameras."""

    def __init__(self, cameras, tube: TubeStyle | None = None, magnet: MagnetStyle | None = None,
                 scene: SceneStyle | None = None):
        self.cameras = list(cameras)
        self.tube = tube or TubeStyle()
        self.magnet = magnet or MagnetStyle()
        self.scene = scene or SceneStyle()
        self._backgrounds = [None] * len(self.cameras)
        self._noise_banks = {}
        self._rasters = {}              # slot → (what was rasterised, its pixels): see _draw

    # -- backgrounds ------------------------------------------------------------------------------
    def background(self, i: int) -> np.ndarray:
        if self._backgrounds[i] is None:
            self._backgrounds[i] = make_background(self.cameras[i].width, self.cameras[i].height,
                                                   self.scene, seed=self.scene.seed * 7919 + i)
        return self._backgrounds[i]

    def _noise(self, i: int, sigma: float, rng) -> np.ndarray:
        """
        Return Gaussian noise (int16) for one image.

        A random window of a cached noise bank (drawing fresh normal deviates for every pixel would
        cost more than the rendering).
        """
        cam = self.cameras[i]
        key = (i, float(sigma))
        bank = self._noise_banks.get(key)
        if bank is None:
            g = np.random.default_rng(1000 + i).normal(0.0, sigma,
                                                       (cam.height + 61, cam.width + 67, 3))
            bank = self._noise_banks[key] = np.round(g).astype(np.int16)
        oy, ox = int(rng.integers(0, 62)), int(rng.integers(0, 68))
        return np.ascontiguousarray(bank[oy:oy + cam.height, ox:ox + cam.width])

    # -- rendering --------------------------------------------------------------------------------
    def render(self, curve, effects: Effects | None = None) -> list[np.ndarray]:
        """
        Render the images (uint8 BGR, one per camera) of the tube along `curve` (n, 3).

        The curve is in prb_base, base to tip (resampled to TubeStyle.segment_length internally).
        """
        fx = effects or Effects()
        curve = np.asarray(curve, dtype=float)
        if curve.ndim != 2 or curve.shape[1] != 3 or len(curve) < 2 \
                or not np.all(np.isfinite(curve)):
            raise ValueError('curve must be a finite (n >= 2, 3) array')
        L = arc_length(curve)[-1]
        n = max(int(np.ceil(L / self.tube.segment_length)) + 1, 3)
        P = resample_polyline(curve, n)
        rng = np.random.default_rng(fx.seed)
        out = []
        for i, cam in enumerate(self.cameras):
            img = self.background(i).copy()
            zbuf = np.full(img.shape[:2], np.inf, np.float32)
            self._draw(img, cam, P[:-1], P[1:], self.tube.radius, self.tube.color_bgr,
                       self.tube.ambient, self.tube.diffuse, zbuf=zbuf, slot=(i, 'tube'))
            if self.magnet.enabled:
                tdir = P[-1] - P[-2]
                tdir /= np.linalg.norm(tdir)
                self._draw(img, cam, P[-1:], P[-1:] + self.magnet.length * tdir,
                           self.magnet.radius,
                           self.magnet.color_bgr, self.magnet.ambient, self.magnet.diffuse,
                           zbuf=zbuf, slot=(i, 'magnet'))
            if self.scene.clamp:
                a = np.array([[-self.scene.clamp_length, 0.0, 0.0]])
                self._draw(img, cam, a, np.zeros((1, 3)), self.scene.clamp_radius,
                           self.scene.clamp_bgr, 0.75, 0.25, zbuf=zbuf, slot=(i, 'clamp'))
            if fx.gain != 1.0:
                img = cv2.convertScaleAbs(img, alpha=float(fx.gain))
            occl = fx.occluders[i] if i < len(fx.occluders) else []
            for (x0, y0, x1, y1, col) in occl:
                img[max(int(y0), 0):max(int(y1), 0), max(int(x0), 0):max(int(x1), 0)] = col
            if fx.blur_sigma > 0:
                img = cv2.GaussianBlur(img, (0, 0), fx.blur_sigma)
            if fx.noise_sigma > 0:
                img = cv2.add(img, self._noise(i, fx.noise_sigma, rng), dtype=cv2.CV_8U)
            out.append(img)
        return out

    def _draw(self, img, cam, P0, P1, radius, color, ambient, diffuse, flat_start=True,
              flat_end=True, zbuf=None, slot=None):
        """
        Composite a chain of cylinders (flat outer ends, round inner joints) into img.

        With `slot` (a hashable name) the chain's rasterisation (which pixels it covers, their
        edge distance, shading radius and depth: everything but the compositing) is kept and
        reused while the same chain is drawn again by the same camera (the clamp every frame, the
        tube while the rig is at rest).
        """
        H, W = img.shape[:2]
        P0, P1 = np.asarray(P0, dtype=float), np.asarray(P1, dtype=float)
        key = None
        if slot is not None:
            key = (P0.tobytes(), P1.tobytes(), float(radius), bool(flat_start), bool(flat_end),
                   (H, W), cam.K.tobytes(), cam.D.tobytes(), cam.R.tobytes(), cam.t.tobytes())
            hit = self._rasters.get(slot)
            if hit is not None and hit[0] == key:
                raster = hit[1]
            else:
                raster = _rasterize(cam, P0, P1, radius, flat_start, flat_end, H, W)
                self._rasters[slot] = (key, raster)
        else:
            raster = _rasterize(cam, P0, P1, radius, flat_start, flat_end, H, W)
        if raster is None:
            return
        flat, E, r, D = raster
        if zbuf is not None:  # depth test against what is drawn already (hidden parts skipped)
            front = D < zbuf.ravel()[flat]
            flat, E, r, D = flat[front], E[front], r[front], D[front]
            cov_all = np.clip(np.float32(0.5) - E, 0.0, 1.0)
            solid = cov_all >= 0.5
            zbuf.ravel()[flat[solid]] = D[solid]
        cov = np.clip(np.float32(0.5) - E, 0.0, 1.0)
        shade = np.float32(ambient) + np.float32(diffuse) * np.sqrt(np.clip(1.0 - r * r, 0.0, 1.0))
        pix = img.reshape(-1, 3)
        src = pix[flat].astype(np.float32)
        src += cov[:, None] * (shade[:, None] * np.asarray(color, np.float32) - src)
        pix[flat] = np.clip(src + 0.5, 0, 255).astype(np.uint8)


def _rasterize(cam, P0, P1, radius, flat_start, flat_end, H, W):
    """
    Return the pixels a chain of cylinders covers in an H × W image of cam, or None.

    (flat pixel indices, edge distance px (< 0.5), radial fraction for shading, depth), each per
    covered pixel: the minimum over the chain's segments.
    """
    uv, z = cam.project(np.vstack([P0, P1]), return_depth=True)
    good = np.all(np.isfinite(uv), axis=1)
    if not np.any(good):
        return None
    pad = radius * max(cam.fx, cam.fy) / max(z[good].min(), 1e-6) + 3
    x0 = int(np.clip(np.floor(uv[good, 0].min() - pad), 0, W))
    x1 = int(np.clip(np.ceil(uv[good, 0].max() + pad) + 1, 0, W))
    y0 = int(np.clip(np.floor(uv[good, 1].min() - pad), 0, H))
    y1 = int(np.clip(np.ceil(uv[good, 1].max() + pad) + 1, 0, H))
    if x1 <= x0 or y1 <= y0:
        return None
    flat0 = np.zeros(len(P0), bool)
    flat1 = np.zeros(len(P0), bool)
    flat0[0], flat1[-1] = flat_start, flat_end
    res = _cylinder_pairs(cam, P0, P1, radius, flat0, flat1, (x0, y0, x1, y1))
    if res is None:
        return None
    idx, edge, rho, depth = res
    wr = x1 - x0
    E = np.full((y1 - y0) * wr, np.inf, np.float32)
    np.minimum.at(E, idx, edge)
    Rh = np.full_like(E, np.inf)
    np.minimum.at(Rh, idx, rho)
    Dp = np.full_like(E, np.inf)
    inside = edge < 0.5
    np.minimum.at(Dp, idx[inside], depth[inside])
    nz = np.flatnonzero(E < 0.5)
    if nz.size == 0:
        return None
    flat = (y0 + nz // wr) * W + (x0 + nz % wr)
    return flat, E[nz], Rh[nz], Dp[nz]


def make_background(width: int, height: int, scene: SceneStyle, seed: int = 0) -> np.ndarray:
    """
    Return a uniform background (uint8 BGR), optionally with a gradient and clutter.

    The brightness gradient and the random clutter shapes are optional; the clutter's hue avoids
    the tube's hue range.
    """
    rng = np.random.default_rng(seed)
    img = np.empty((height, width, 3), np.float32)
    img[:] = np.asarray(scene.background_bgr, np.float32)
    if scene.gradient:
        g = 1.0 + scene.gradient * (
            np.linspace(-0.5, 0.5, width, dtype=np.float32)[None, :]
            + 0.5 * np.linspace(-0.5, 0.5, height, dtype=np.float32)[:, None])
        img *= g[..., None]
    img = np.clip(img, 0, 255).astype(np.uint8)
    lo, hi = scene.clutter_hue_exclude
    for _ in range(int(scene.clutter)):
        while True:
            hue = int(rng.integers(0, 180))
            if not lo - 10 <= hue <= hi + 10:
                break
        hsv = np.uint8([[[hue, int(rng.integers(0, 200)), int(rng.integers(60, 255))]]])
        col = tuple(int(c) for c in cv2.cvtColor(hsv, cv2.COLOR_HSV2BGR)[0, 0])
        kind = rng.integers(0, 3)
        cx, cy = int(rng.integers(0, width)), int(rng.integers(0, height))
        size = int(rng.integers(5, max(width, height) // 6))
        if kind == 0:
            cv2.circle(img, (cx, cy), size, col, -1, cv2.LINE_AA)
        elif kind == 1:
            cv2.rectangle(img, (cx, cy), (cx + size, cy + size // 2), col, -1, cv2.LINE_AA)
        else:
            cv2.line(img, (cx, cy), (int(rng.integers(0, width)), int(rng.integers(0, height))),
                     col, int(rng.integers(1, 6)), cv2.LINE_AA)
    return img
