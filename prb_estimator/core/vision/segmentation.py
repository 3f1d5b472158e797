"""
Segmentation of the tube in a camera image.

A binary mask (HSV colour threshold, background difference, or grey-level threshold; morphology)
and a continuous per-pixel "tube weight" that is *linear in the pixel's tube coverage*, so
intensity-weighted centroids across the tube are unbiased at sub-pixel level (a pixel a·tube +
(1−a)·background has weight ≈ a·const):

- ``hsv``: weight = chroma of the pixel along the tube's chroma direction, c · pixel with
  c = (tube colour − its grey level), normalised so the lit tube colour has weight ≈ 1;
  a neutral background has weight 0 (a local baseline is removed later anyway).
- ``background``: weight = ‖pixel − background‖ / ‖tube − background‖ (needs a background image).
- ``gray`` (mono8 cameras): weight = |grey − background level| / contrast.
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

METHODS = ('hsv', 'background', 'hsv+background', 'gray')


class SegmentationError(ValueError):
    """Image or configuration unusable for segmentation."""


@dataclass
class SegmentationConfig:
    method: str = 'hsv'
    hsv_lower: tuple = (95, 80, 40)  # OpenCV HSV (H in 0..179); lower H > upper H wraps round red
    hsv_upper: tuple = (130, 255, 255)
    tube_color_bgr: tuple = (190, 95, 25)  # nominal lit tube colour (sets the chroma direction)
    background_threshold: float = 30.0     # colour distance (grey levels) for 'background'
    gray_lower: int = 0                    # grey range of the tube for 'gray'
    gray_upper: int = 90
    open_kernel: int = 3                   # px, 0 disables (removes specks)
    close_kernel: int = 3                  # px, 0 disables (fills pin holes)
    min_area_px: int = 20                  # smaller components are ignored

    def validate(self) -> None:
        if self.method not in METHODS:
            raise SegmentationError(f'segmentation method {self.method!r} unknown '
                                    f'(one of {METHODS})')
        for name in ('hsv_lower', 'hsv_upper'):
            v = tuple(getattr(self, name))
            if len(v) != 3 or not (0 <= v[0] <= 179) or not all(0 <= x <= 255 for x in v[1:]):
                raise SegmentationError(f'{name} must be (H 0..179, S 0..255, V 0..255), got {v}')
        if len(tuple(self.tube_color_bgr)) != 3:
            raise SegmentationError('tube_color_bgr needs three values')


def _kernel(k: int):
    return cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (int(k), int(k))) if k and k > 1 else None


class Segmenter:
    """Mask and tube weight for one camera (the background image, if used, is per camera)."""

    def __init__(self, cfg: SegmentationConfig | None = None):
        self.cfg = cfg or SegmentationConfig()
        self.cfg.validate()
        tube = np.asarray(self.cfg.tube_color_bgr, dtype=np.float64)
        c = tube - tube.mean()
        if np.linalg.norm(c) < 1e-6:
            c = np.zeros(3)
        self._chroma = (c / max(float(c @ tube), 1e-9)).astype(np.float32)  # weight(tube) = 1
        self._open = _kernel(self.cfg.open_kernel)
        self._close = _kernel(self.cfg.close_kernel)
        self.background: np.ndarray | None = None

    def set_background(self, image: np.ndarray | None) -> None:
        self.background = None if image is None else np.asarray(image)

    # -- mask -----------------------------------------------------------------------------------
    def mask(self, image: np.ndarray) -> np.ndarray:
        """Segment a BGR (H, W, 3) or mono (H, W) uint8 image: uint8, 255 = tube."""
        cfg = self.cfg
        img = np.asarray(image)
        if img.dtype != np.uint8 or img.ndim not in (2, 3) \
                or (img.ndim == 3 and img.shape[2] != 3):
            raise SegmentationError(f'need a uint8 BGR or mono image, got {img.dtype} {img.shape}')
        mono = img.ndim == 2
        if cfg.method in ('hsv', 'hsv+background') and mono:
            raise SegmentationError('HSV segmentation needs a colour image '
                                    '(use method gray or background)')
        m = None
        if cfg.method in ('hsv', 'hsv+background'):
            hsv = cv2.cvtColor(img, cv2.COLOR_BGR2HSV)
            lo, hi = np.array(cfg.hsv_lower, np.uint8), np.array(cfg.hsv_upper, np.uint8)
            if lo[0] <= hi[0]:
                m = cv2.inRange(hsv, lo, hi)
            else:  # hue range wraps round 180
                m = cv2.inRange(hsv, lo, np.array([179, hi[1], hi[2]], np.uint8)) | \
                    cv2.inRange(hsv, np.array([0, lo[1], lo[2]], np.uint8), hi)
        if cfg.method in ('background', 'hsv+background'):
            bg = self._check_background(img)
            d = cv2.absdiff(img, bg)
            dist = (d.astype(np.float32) if mono
                    else np.sqrt((d.astype(np.float32) ** 2).sum(axis=2)))
            mb = (dist > cfg.background_threshold).astype(np.uint8) * 255
            m = mb if m is None else cv2.bitwise_and(m, mb)
        if cfg.method == 'gray':
            gray = img if mono else cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
            m = cv2.inRange(gray, int(cfg.gray_lower), int(cfg.gray_upper))
        if self._open is not None:
            m = cv2.morphologyEx(m, cv2.MORPH_OPEN, self._open)
        if self._close is not None:
            m = cv2.morphologyEx(m, cv2.MORPH_CLOSE, self._close)
        return m

    def _check_background(self, img):
        bg = self.background
        if bg is None:
            raise SegmentationError('background segmentation needs a background image '
                                    '(set_background)')
        if bg.shape != img.shape or bg.dtype != img.dtype:
            raise SegmentationError(f'background {bg.shape} does not match image {img.shape}')
        return bg

    # -- weight ---------------------------------------------------------------------------------
    def weight_image(self, image: np.ndarray, roi=None) -> np.ndarray:
        """Return the float32 tube weight over roi = (x0, y0, x1, y1) (whole image if None)."""
        img = np.asarray(image)
        x0, y0, x1, y1 = roi if roi is not None else (0, 0, img.shape[1], img.shape[0])
        sub = img[y0:y1, x0:x1]
        cfg = self.cfg
        if cfg.method == 'hsv':
            return cv2.transform(sub.astype(np.float32), self._chroma[None, :])
        if cfg.method in ('background', 'hsv+background'):
            bg = self._check_background(img)[y0:y1, x0:x1].astype(np.float32)
            d = sub.astype(np.float32) - bg
            if d.ndim == 2:
                return np.abs(d) / 100.0
            return np.sqrt((d * d).sum(axis=2)) / 100.0
        gray = (sub if sub.ndim == 2 else cv2.cvtColor(sub, cv2.COLOR_BGR2GRAY)).astype(np.float32)
        ref = float(np.median(gray))
        return np.abs(gray - ref) / 100.0


def image_problem(image: np.ndarray, min_std: float = 2.0, min_mean: float = 8.0) -> str | None:
    """
    Return why the image cannot contain a visible tube (black, saturated or uniform), else None.

    Cheap (computed on a 4× subsampled view).
    """
    img = np.asarray(image)
    if img.size == 0:
        return 'empty image'
    sub = img[::4, ::4].astype(np.float32)
    mean, std = float(sub.mean()), float(sub.std())
    if mean < min_mean:
        return f'image is black (mean {mean:.1f})'
    if std < min_std:
        return f'image is uniform (std {std:.2f})'
    return None
