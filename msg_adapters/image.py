"""
sensor_msgs/Image and CameraInfo ↔ numpy (no cv_bridge).

Images: encodings mono8, mono16, rgb8, bgr8, rgba8, bgra8; row padding (step > width·pixel size)
and byte order (is_bigendian, for 16-bit data) are honoured. A wrong size, a too short buffer or an
unknown encoding raises :class:`ImageConversionError` with the reason.
CameraInfo: to/from a plain dict with the fields of
:meth:`prb_estimator.core.vision.camera.PinholeCamera.from_camera_info` (K, D, R, P as flat lists).
"""
from __future__ import annotations

import sys

import numpy as np
from sensor_msgs.msg import CameraInfo, Image, RegionOfInterest
from std_msgs.msg import Header

# encoding → (channels, dtype)
ENCODINGS = {
    'mono8': (1, np.uint8), '8UC1': (1, np.uint8),
    'mono16': (1, np.uint16), '16UC1': (1, np.uint16),
    'bgr8': (3, np.uint8), 'rgb8': (3, np.uint8), '8UC3': (3, np.uint8),
    'bgra8': (4, np.uint8), 'rgba8': (4, np.uint8), '8UC4': (4, np.uint8),
}
_NATIVE_BIG = sys.byteorder == 'big'


class ImageConversionError(ValueError):
    """The Image message cannot be converted (encoding, size or buffer)."""


def image_to_numpy(msg: Image) -> np.ndarray:
    """
    Convert an Image to an array (H, W) or (H, W, C) in the message's own channel order.

    A copy-free view when possible; read-only.
    """
    enc = msg.encoding
    if enc not in ENCODINGS:
        raise ImageConversionError(f'unsupported image encoding {enc!r} (supported: '
                                   f'{sorted(ENCODINGS)})')
    ch, dt = ENCODINGS[enc]
    h, w, step = int(msg.height), int(msg.width), int(msg.step)
    if h <= 0 or w <= 0:
        raise ImageConversionError(f'image has no pixels ({w}x{h})')
    item = np.dtype(dt).itemsize
    row = w * ch * item
    if step < row:
        raise ImageConversionError(f'step {step} is smaller than width·pixel size {row} ({enc}, '
                                   f'width {w})')
    buf = np.frombuffer(msg.data, dtype=np.uint8)
    if buf.size < step * (h - 1) + row:
        raise ImageConversionError(f'image data has {buf.size} bytes, {enc} {w}x{h} with step '
                                   f'{step} needs {step * (h - 1) + row}')
    if step * h <= buf.size:
        rows = buf[:step * h].reshape(h, step)[:, :row]
    else:  # last row without its padding
        rows = np.lib.stride_tricks.as_strided(buf, shape=(h, row), strides=(step, 1))
    if item > 1:
        order = '>' if msg.is_bigendian else '<'
        arr = np.ascontiguousarray(rows).view(np.dtype(dt).newbyteorder(order))
        arr = arr.astype(dt, copy=False)
    else:
        arr = rows
    arr = arr.reshape(h, w, ch) if ch > 1 else arr.reshape(h, w)
    return arr


def image_to_bgr_or_mono(msg: Image) -> np.ndarray:
    """
    Convert an Image to contiguous uint8 BGR (H, W, 3), or (H, W) for mono.

    BGR for colour encodings, (H, W) for mono8; mono16 is scaled to 8 bits (>> 8).
    """
    arr = image_to_numpy(msg)
    enc = msg.encoding
    if enc in ('bgr8', '8UC3'):
        return np.ascontiguousarray(arr)
    if enc == 'rgb8':
        return np.ascontiguousarray(arr[..., ::-1])
    if enc in ('bgra8', '8UC4'):
        return np.ascontiguousarray(arr[..., :3])
    if enc == 'rgba8':
        return np.ascontiguousarray(arr[..., 2::-1])
    if enc in ('mono16', '16UC1'):
        return (arr >> 8).astype(np.uint8)
    return np.ascontiguousarray(arr)


def numpy_to_image(arr: np.ndarray, encoding: str, stamp=None, frame_id: str = '',
                   step: int | None = None, is_bigendian: bool = False) -> Image:
    """
    Convert an array to an Image.

    `step` (bytes per row) may add row padding; 16-bit data are written in the requested byte
    order.
    """
    if encoding not in ENCODINGS:
        raise ImageConversionError(f'unsupported image encoding {encoding!r} (supported: '
                                   f'{sorted(ENCODINGS)})')
    ch, dt = ENCODINGS[encoding]
    a = np.asarray(arr)
    if a.dtype != dt:
        raise ImageConversionError(f'{encoding} needs dtype {np.dtype(dt).name}, got {a.dtype}')
    if (ch == 1 and a.ndim != 2) or (ch > 1 and (a.ndim != 3 or a.shape[2] != ch)):
        raise ImageConversionError(f'{encoding} needs shape (H, W{"" if ch == 1 else f", {ch}"}), '
                                   f'got {a.shape}')
    h, w = a.shape[:2]
    item = np.dtype(dt).itemsize
    row = w * ch * item
    step = row if step is None else int(step)
    if step < row:
        raise ImageConversionError(f'step {step} < row size {row}')
    if item > 1:
        a = a.astype(np.dtype(dt).newbyteorder('>' if is_bigendian else '<'), copy=False)
    raw = np.ascontiguousarray(a).view(np.uint8).reshape(h, row)
    if step > row:
        padded = np.zeros((h, step), np.uint8)
        padded[:, :row] = raw
        raw = padded
    msg = Image(height=h, width=w, encoding=encoding, is_bigendian=bool(is_bigendian and item > 1),
                step=step)
    msg.header = Header(frame_id=frame_id)
    if stamp is not None:
        msg.header.stamp = stamp
    msg.data = raw.tobytes()
    return msg


def camera_info_to_dict(msg: CameraInfo) -> dict:
    """
    Convert a CameraInfo to a dict.

    Keys: width, height, distortion_model, D, K, R, P, binning_x, binning_y, roi.
    """
    K = np.asarray(msg.k, dtype=float)
    if K.size != 9 or not np.any(K):
        raise ImageConversionError('camera_info has no intrinsics (K is empty or zero): '
                                   'uncalibrated camera')
    return {
        'width': int(msg.width), 'height': int(msg.height),
        'distortion_model': str(msg.distortion_model),
        'D': [float(x) for x in msg.d], 'K': K.tolist(), 'R': [float(x) for x in msg.r],
        'P': [float(x) for x in msg.p], 'binning_x': int(msg.binning_x),
        'binning_y': int(msg.binning_y),
        'roi': {'x_offset': int(msg.roi.x_offset), 'y_offset': int(msg.roi.y_offset),
                'width': int(msg.roi.width), 'height': int(msg.roi.height),
                'do_rectify': bool(msg.roi.do_rectify)},
    }


def dict_to_camera_info(d: dict, stamp=None, frame_id: str = '') -> CameraInfo:
    """Invert :func:`camera_info_to_dict` (missing R, P: identity and K|0)."""
    K = np.asarray(d['K'], dtype=float).reshape(9)
    R = np.asarray(d.get('R', np.eye(3).ravel()), dtype=float).reshape(9)
    P = np.asarray(d.get('P', np.hstack([K.reshape(3, 3), np.zeros((3, 1))]).ravel()),
                   dtype=float).reshape(12)
    msg = CameraInfo(width=int(d['width']), height=int(d['height']),
                     distortion_model=str(d.get('distortion_model', 'plumb_bob')))
    msg.header = Header(frame_id=frame_id)
    if stamp is not None:
        msg.header.stamp = stamp
    msg.d = [float(x) for x in d.get('D', [])]
    msg.k, msg.r, msg.p = K, R, P
    msg.binning_x, msg.binning_y = int(d.get('binning_x', 0)), int(d.get('binning_y', 0))
    roi = d.get('roi') or {}
    msg.roi = RegionOfInterest(x_offset=int(roi.get('x_offset', 0)),
                               y_offset=int(roi.get('y_offset', 0)),
                               width=int(roi.get('width', 0)), height=int(roi.get('height', 0)),
                               do_rectify=bool(roi.get('do_rectify', False)))
    return msg
