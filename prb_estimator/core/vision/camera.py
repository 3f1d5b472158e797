"""
Pinhole camera with plumb-bob (or rational-polynomial) lens distortion and its pose in prb_base.

Projection, back-projection rays and the epipolar geometry of a camera pair.

Conventions: the camera optical frame has z forward, x right, y down (REP 103 ``*_optical``).
The pose (R, t) is the camera frame *in prb_base*: a point X in prb_base has camera coordinates
``R.T @ (X - t)``; the columns of R are the camera axes expressed in prb_base.
Pixel coordinates (u, v) have their origin at the centre of the top-left pixel (OpenCV / ROS
CameraInfo convention). "Ideal" pixels are distortion-free pixels, K · (x/z, y/z, 1).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from prb_estimator.core.screw import quaternion_to_rotation, rotation_to_quaternion, skew

SUPPORTED_DISTORTION = ('plumb_bob', 'rational_polynomial', 'none', '')


class CameraModelError(ValueError):
    """A camera description that cannot be used (bad K, unknown distortion model, …)."""


def optical_rotation(forward, down) -> np.ndarray:
    """
    Return the rotation of an optical frame (columns x right, y down, z forward) in the parent.

    From the viewing direction and a hint for the image-down direction (made orthogonal to it).
    """
    z = np.asarray(forward, dtype=float)
    z = z / np.linalg.norm(z)
    y = np.asarray(down, dtype=float)
    y = y - z * (z @ y)
    ny = np.linalg.norm(y)
    if ny < 1e-9:
        raise CameraModelError('image-down hint is parallel to the viewing direction')
    y = y / ny
    return np.column_stack([np.cross(y, z), y, z])


@dataclass
class PinholeCamera:
    """A calibrated camera: intrinsics K (3×3), distortion D, image size, and pose in prb_base."""

    K: np.ndarray
    width: int
    height: int
    D: np.ndarray = field(default_factory=lambda: np.zeros(5))
    R: np.ndarray = field(default_factory=lambda: np.eye(3))
    t: np.ndarray = field(default_factory=lambda: np.zeros(3))
    distortion_model: str = 'plumb_bob'
    name: str = ''

    def __post_init__(self):
        self.K = np.asarray(self.K, dtype=float).reshape(3, 3)
        self.D = np.asarray(self.D, dtype=float).ravel()
        self.R = np.asarray(self.R, dtype=float).reshape(3, 3)
        self.t = np.asarray(self.t, dtype=float).reshape(3)
        self.width, self.height = int(self.width), int(self.height)
        if self.width <= 0 or self.height <= 0:
            raise CameraModelError(f'camera {self.name!r}: image size {self.width}x{self.height} '
                                   'is not positive')
        if not np.all(np.isfinite(self.K)) or self.K[0, 0] <= 0 or self.K[1, 1] <= 0 \
                or self.K[2, 2] != 1.0:
            raise CameraModelError(f'camera {self.name!r}: K must have fx, fy > 0 and K[2,2] = 1, '
                                   f'got {self.K.ravel()}')
        if abs(np.linalg.det(self.R) - 1.0) > 1e-6 \
                or np.abs(self.R.T @ self.R - np.eye(3)).max() > 1e-6:
            raise CameraModelError(f'camera {self.name!r}: R is not a rotation')
        model = (self.distortion_model or '').lower()
        if model not in SUPPORTED_DISTORTION:
            raise CameraModelError(f'camera {self.name!r}: distortion model '
                                   f'{self.distortion_model!r} not supported '
                                   f'(use plumb_bob or rational_polynomial)')
        n = 8 if model == 'rational_polynomial' else 5
        if self.D.size > n or not np.all(np.isfinite(self.D)):
            raise CameraModelError(f'camera {self.name!r}: {model} takes at most {n} finite '
                                   f'coefficients, got {self.D}')
        self.D = np.concatenate([self.D, np.zeros(8 - self.D.size)])  # k1 k2 p1 p2 k3 k4 k5 k6
        self.distortion_model = model or 'plumb_bob'
        self._ray_grid = None

    # -- construction ---------------------------------------------------------------------------
    @classmethod
    def from_intrinsics(cls, fx, fy, cx, cy, width, height, R=None, t=None, D=None, name=''):
        K = np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])
        return cls(K=K, width=width, height=height, D=np.zeros(5) if D is None else D,
                   R=np.eye(3) if R is None else R, t=np.zeros(3) if t is None else t, name=name)

    @classmethod
    def from_camera_info(cls, info: dict, R=None, t=None, name=''):
        """
        Build a camera from CameraInfo-like fields (``msg_adapters.image.camera_info_to_dict``).

        width, height, K (9), D, distortion_model, and optionally binning_x/y and roi (x_offset,
        y_offset, width, height, do_rectify). The raw image is described by K and D; R and P
        (rectification) are not needed for raw images and are ignored here.
        """
        K = np.asarray(info['K'], dtype=float).reshape(3, 3).copy()
        width, height = int(info['width']), int(info['height'])
        bx, by = max(int(info.get('binning_x', 0) or 1),
                     1), max(int(info.get('binning_y', 0) or 1), 1)
        roi = info.get('roi')
        if roi is not None and int(roi.get('width', 0)) > 0 and int(roi.get('height', 0)) > 0:
            K[0, 2] -= float(roi['x_offset'])
            K[1, 2] -= float(roi['y_offset'])
            width, height = int(roi['width']), int(roi['height'])
        if bx > 1 or by > 1:  # binned image: pixel centres move as (u + 0.5) / b - 0.5
            K[0, :] /= bx
            K[1, :] /= by
            K[0, 2] += 0.5 / bx - 0.5
            K[1, 2] += 0.5 / by - 0.5
            width, height = width // bx, height // by
        return cls(K=K, width=width, height=height, D=info.get('D', ()),
                   distortion_model=info.get('distortion_model', 'plumb_bob'),
                   R=np.eye(3) if R is None else R, t=np.zeros(3) if t is None else t,
                   name=name)

    def with_pose(self, R, t) -> 'PinholeCamera':
        return PinholeCamera(K=self.K, width=self.width, height=self.height,
                             D=self.D[:self._ncoef()], R=R, t=t,
                             distortion_model=self.distortion_model, name=self.name)

    def scaled(self, factor: float) -> 'PinholeCamera':
        """Return the same camera at another resolution (size × factor, same field of view)."""
        K = self.K.copy()
        K[:2, :] *= factor
        K[0, 2] = (self.K[0, 2] + 0.5) * factor - 0.5
        K[1, 2] = (self.K[1, 2] + 0.5) * factor - 0.5
        return PinholeCamera(K=K, width=round(self.width * factor),
                             height=round(self.height * factor),
                             D=self.D[:self._ncoef()], R=self.R, t=self.t,
                             distortion_model=self.distortion_model, name=self.name)

    def camera_info_fields(self) -> dict:
        """Return the CameraInfo fields of this camera (for publishing): raw, no rectification."""
        P = np.hstack([self.K, np.zeros((3, 1))])
        return {'width': self.width, 'height': self.height,
                'distortion_model': self.distortion_model,
                'D': self.D[:self._ncoef()].tolist(), 'K': self.K.ravel().tolist(),
                'R': np.eye(3).ravel().tolist(), 'P': P.ravel().tolist()}

    def pose7(self) -> list:
        """Return the pose in the parameter form [x, y, z, qx, qy, qz, qw]."""
        return list(self.t) + list(rotation_to_quaternion(self.R))

    def _ncoef(self) -> int:
        return 8 if self.distortion_model == 'rational_polynomial' else 5

    # -- properties ------------------------------------------------------------------------------
    @property
    def fx(self) -> float:
        return float(self.K[0, 0])

    @property
    def fy(self) -> float:
        return float(self.K[1, 1])

    @property
    def center(self) -> np.ndarray:
        """Optical centre in prb_base."""
        return self.t

    @property
    def has_distortion(self) -> bool:
        return bool(np.any(self.D != 0.0))

    def projection_matrix(self) -> np.ndarray:
        """3×4 P = K [Rᵀ | −Rᵀ t] mapping prb_base points to ideal pixels."""
        return self.K @ np.hstack([self.R.T, (-self.R.T @ self.t)[:, None]])

    # -- geometry --------------------------------------------------------------------------------
    def to_camera(self, X) -> np.ndarray:
        """Map prb_base points (..., 3) to camera coordinates (..., 3)."""
        return (np.asarray(X, dtype=float) - self.t) @ self.R

    def distort(self, xn) -> np.ndarray:
        """Distort normalised ideal coordinates (..., 2) to normalised distorted coordinates."""
        xn = np.asarray(xn, dtype=float)
        if not self.has_distortion:
            return xn
        k1, k2, p1, p2, k3, k4, k5, k6 = self.D
        x, y = xn[..., 0], xn[..., 1]
        r2 = x * x + y * y
        radial = (1 + r2 * (k1 + r2 * (k2 + r2 * k3))) / (1 + r2 * (k4 + r2 * (k5 + r2 * k6)))
        xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
        yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
        return np.stack([xd, yd], axis=-1)

    def undistort_normalized(self, xd, tol: float = 1e-13, max_iter: int = 12) -> np.ndarray:
        """
        Invert :meth:`distort` by Newton's method on the 2D distortion map (vectorised).

        Starts at the distorted point and stops once every point's Newton step is below `tol`
        (normalised units: about 1e-10 px; the step before it converged quadratically, so the
        result is at rounding level). A point that has not converged after `max_iter` steps (a
        singular or diverging Jacobian far outside the lens's calibrated field) is taken by the
        fixed-point iteration instead (:meth:`undistort_normalized_fixed_point`). A few points
        are iterated one by one on Python floats (numpy calls on arrays of one or two elements
        cost ten times as much).
        """
        xd = np.asarray(xd, dtype=float)
        if not self.has_distortion:
            return xd
        shape = xd.shape
        coef = self.D.tolist()      # read per call: D may be set after construction
        if xd.size <= 2 * _FEW_POINTS:
            out = [_undistort_point(coef, u, v, tol, max_iter)
                   for u, v in xd.reshape(-1, 2).tolist()]
            if None not in out:
                return np.array(out, dtype=float).reshape(shape)
        xd = xd.reshape(-1, 2)
        ux, uy = xd[:, 0], xd[:, 1]
        x, y = ux.copy(), uy.copy()
        step = np.full(len(xd), np.inf)
        with np.errstate(divide='ignore', invalid='ignore', over='ignore'):
            for _ in range(max_iter):
                sx, sy = _newton_step(coef, x, y, ux, uy)
                x = x + sx
                y = y + sy
                step = np.maximum(np.abs(sx), np.abs(sy))
                if step.max() <= tol:           # NaN compares False: such a point keeps going
                    break
            out = np.stack([x, y], axis=-1)
            bad = ~(step <= tol)
            if bad.any():
                out[bad] = self.undistort_normalized_fixed_point(xd[bad])
        return out.reshape(shape)

    def undistort_normalized_fixed_point(self, xd, iterations: int = 40) -> np.ndarray:
        """Invert :meth:`distort` by `iterations` fixed-point steps (vectorised)."""
        xd = np.asarray(xd, dtype=float)
        if not self.has_distortion:
            return xd
        k1, k2, p1, p2, k3, k4, k5, k6 = self.D
        x, y = xd[..., 0].copy(), xd[..., 1].copy()
        for _ in range(iterations):
            r2 = x * x + y * y
            radial = (1 + r2 * (k1 + r2 * (k2 + r2 * k3))) / (1 + r2 * (k4 + r2 * (k5 + r2 * k6)))
            dx = 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
            dy = p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
            x = (xd[..., 0] - dx) / radial
            y = (xd[..., 1] - dy) / radial
        return np.stack([x, y], axis=-1)

    def pixels_to_normalized(self, uv) -> np.ndarray:
        """Map pixels (..., 2) to normalised distorted coordinates (K⁻¹ only)."""
        uv = np.asarray(uv, dtype=float)
        K = self.K
        y = (uv[..., 1] - K[1, 2]) / K[1, 1]
        x = (uv[..., 0] - K[0, 2] - K[0, 1] * y) / K[0, 0]
        return np.stack([x, y], axis=-1)

    def normalized_to_pixels(self, xn) -> np.ndarray:
        xn = np.asarray(xn, dtype=float)
        K = self.K
        return np.stack([K[0, 0] * xn[..., 0] + K[0, 1] * xn[..., 1] + K[0, 2],
                         K[1, 1] * xn[..., 1] + K[1, 2]],
                        axis=-1)

    def project(self, X, return_depth: bool = False):
        """
        Project prb_base points (..., 3) to (distorted, i.e. real) pixels (..., 2).

        Points at or behind the camera plane give NaN. With return_depth also the camera-z of each
        point.
        """
        pc = self.to_camera(X)
        z = pc[..., 2]
        with np.errstate(divide='ignore', invalid='ignore'):
            xn = pc[..., :2] / np.where(z > 1e-12, z, np.nan)[..., None]
        uv = self.normalized_to_pixels(self.distort(xn))
        return (uv, z) if return_depth else uv

    def undistort_pixels(self, uv) -> np.ndarray:
        """Map real pixels to ideal (distortion-free) pixels."""
        if not self.has_distortion:
            return np.asarray(uv, dtype=float)
        return self.normalized_to_pixels(self.undistort_normalized(self.pixels_to_normalized(uv)))

    def rays(self, uv, ideal: bool = False) -> tuple[np.ndarray, np.ndarray]:
        """
        Back-project pixels (..., 2) → (origin (3,), unit directions (..., 3)) in prb_base.

        ``ideal=True`` if uv are already undistorted.
        """
        xn = self.pixels_to_normalized(uv)
        if not ideal:
            xn = self.undistort_normalized(xn)
        d = np.concatenate([xn, np.ones(xn.shape[:-1] + (1,))], axis=-1) @ self.R.T
        return self.t.copy(), d / np.linalg.norm(d, axis=-1, keepdims=True)

    def ray_grid(self) -> np.ndarray:
        """Return unit ray directions in prb_base for every pixel centre, (H, W, 3) float32."""
        if self._ray_grid is None:
            self._ray_grid = self._compute_ray_grid()
        return self._ray_grid

    def _compute_ray_grid(self) -> np.ndarray:
        u, v = np.meshgrid(np.arange(self.width, dtype=float), np.arange(self.height, dtype=float))
        _, d = self.rays(np.stack([u, v], axis=-1))
        return d.astype(np.float32)

    def ray_grid_planes(self) -> np.ndarray:
        """Return the ray grid as three contiguous planes (3, H, W) float32 (cached)."""
        if getattr(self, '_ray_planes', None) is None:
            grid = self._ray_grid if self._ray_grid is not None else self._compute_ray_grid()
            self._ray_planes = np.ascontiguousarray(np.moveaxis(grid, -1, 0))
        return self._ray_planes

    def in_image(self, uv, margin: float = 0.0) -> np.ndarray:
        uv = np.asarray(uv, dtype=float)
        return ((uv[..., 0] >= -0.5 + margin) & (uv[..., 0] <= self.width - 0.5 - margin)
                & (uv[..., 1] >= -0.5 + margin) & (uv[..., 1] <= self.height - 0.5 - margin))


_FEW_POINTS = 4        # undistort_normalized iterates up to this many points on Python floats


def _undistort_point(coef, ux, uy, tol, max_iter):
    """Return one undistorted point [x, y] by Newton's method on floats, or None."""
    x, y = ux, uy
    try:
        for _ in range(max_iter):
            sx, sy = _newton_step(coef, x, y, ux, uy)
            x, y = x + sx, y + sy
            if max(abs(sx), abs(sy)) <= tol:
                return [x, y]
    except (ZeroDivisionError, OverflowError):
        pass
    return None                 # not converged (or NaN): the vectorised path decides


def _newton_step(coef, x, y, ux, uy):
    """
    Return the Newton step (sx, sy) of undistortion towards distort(x, y) = (ux, uy).

    `coef`: the 8 coefficients k1 k2 p1 p2 k3 k4 k5 k6 as floats. Plain arithmetic, so it runs on
    Python floats and on arrays alike.
    """
    k1, k2, p1, p2, k3, k4, k5, k6 = coef
    xx, yy, xy = x * x, y * y, x * y
    r2 = xx + yy
    radial = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
    drad = k1 + r2 * (2 * k2 + 3 * k3 * r2)                 # d radial / d r2
    if k4 or k5 or k6:
        den = 1 + r2 * (k4 + r2 * (k5 + r2 * k6))
        radial = radial / den
        drad = (drad - radial * (k4 + r2 * (2 * k5 + 3 * k6 * r2))) / den
    # residual of distort(x) = xd, and the Jacobian of distort (its off-diagonals are equal)
    ex = ux - (x * radial + 2 * p1 * xy + p2 * (r2 + 2 * xx))
    ey = uy - (y * radial + p1 * (r2 + 2 * yy) + 2 * p2 * xy)
    j12 = 2 * (xy * drad + p1 * x + p2 * y)
    j11 = radial + 2 * xx * drad + 2 * p1 * y + 6 * p2 * x
    j22 = radial + 2 * yy * drad + 6 * p1 * y + 2 * p2 * x
    det = j11 * j22 - j12 * j12
    return (j22 * ex - j12 * ey) / det, (j11 * ey - j12 * ex) / det


# -- epipolar geometry ---------------------------------------------------------------------------
def relative_pose(cam1: PinholeCamera, cam2: PinholeCamera) -> tuple[np.ndarray, np.ndarray]:
    """Return (R21, t21) with X_cam2 = R21 X_cam1 + t21."""
    R21 = cam2.R.T @ cam1.R
    t21 = cam2.R.T @ (cam1.t - cam2.t)
    return R21, t21


def essential_matrix(cam1: PinholeCamera, cam2: PinholeCamera) -> np.ndarray:
    """Return E with x2ᵀ E x1 = 0 for normalised ideal coordinates x = (x/z, y/z, 1)."""
    R21, t21 = relative_pose(cam1, cam2)
    return skew(t21) @ R21


def fundamental_matrix(cam1: PinholeCamera, cam2: PinholeCamera) -> np.ndarray:
    """Return F with u2ᵀ F u1 = 0 for ideal (undistorted) pixels u = (u, v, 1); ‖F‖ = 1."""
    F = np.linalg.inv(cam2.K).T @ essential_matrix(cam1, cam2) @ np.linalg.inv(cam1.K)
    return F / np.linalg.norm(F)


def epipolar_lines(F: np.ndarray, uv1) -> np.ndarray:
    """
    Return the lines l = F u1 in image 2 for ideal pixels uv1 (N, 2) → (N, 3).

    Normalised to a² + b² = 1, so l · (u, v, 1) is the signed distance in pixels.
    """
    uv1 = np.asarray(uv1, dtype=float).reshape(-1, 2)
    lines = np.column_stack([uv1, np.ones(len(uv1))]) @ F.T
    return lines / np.linalg.norm(lines[:, :2], axis=1, keepdims=True)


def epipole(cam_from: PinholeCamera, cam_in: PinholeCamera) -> np.ndarray:
    """Return the image (3,) of cam_from's optical centre in cam_in (ideal, homogeneous)."""
    pc = cam_in.R.T @ (cam_from.t - cam_in.t)
    return cam_in.K @ pc


# -- configuration -------------------------------------------------------------------------------
def camera_from_params(prefix: str, params: dict, name: str | None = None) -> PinholeCamera:
    """
    Build one camera from the stereo_tracker parameter layout.

    ``camera_width``, ``camera_height``, ``<prefix>_intrinsics`` [fx, fy, cx, cy],
    ``<prefix>_distortion`` (plumb_bob, up to 5) and ``<prefix>_pose`` [x, y, z, qx, qy, qz, qw]
    (optical frame in prb_base).
    """
    try:
        fx, fy, cx, cy = (float(v) for v in params[f'{prefix}_intrinsics'])
        pose = np.asarray(params[f'{prefix}_pose'], dtype=float)
        D = np.asarray(params.get(f'{prefix}_distortion', [0.0] * 5), dtype=float)
        w, h = int(params['camera_width']), int(params['camera_height'])
    except (KeyError, TypeError, ValueError) as exc:
        raise CameraModelError(f'camera {prefix!r}: incomplete parameters ({exc})') from exc
    return PinholeCamera(K=[[fx, 0, cx], [0, fy, cy], [0, 0, 1]], width=w, height=h, D=D,
                         R=pose7_rotation(pose), t=pose[:3], name=name or prefix)


def pose7_rotation(pose) -> np.ndarray:
    pose = np.asarray(pose, dtype=float)
    if pose.shape != (7,):
        raise CameraModelError(f'a camera pose has 7 values [x,y,z,qx,qy,qz,qw], got {pose.size}')
    try:
        return quaternion_to_rotation(pose[3:])
    except ValueError as exc:
        raise CameraModelError(f'camera pose quaternion {pose[3:]} is invalid: {exc}') from exc


def load_stereo_cameras(path, namespace: str = '/') -> tuple[PinholeCamera, PinholeCamera]:
    """
    Load the (top, side) default cameras from a params file such as config/stereo_tracker.yaml.

    Read by the one loader as stereo_tracker_node in `namespace` reads it (the simulated lab
    renders with these; the tracker node takes intrinsics from CameraInfo).
    """
    from prb_estimator.core.parameters import ParameterError, load
    from prb_estimator.core.parameters.stereo_tracker_node import SCHEMA
    try:
        params = load(SCHEMA, [path], namespace=namespace).values
    except ParameterError as exc:
        raise CameraModelError(str(exc)) from exc
    return camera_from_params('camera_top', params, 'top'), camera_from_params('camera_side',
                                                                               params, 'side')
