"""
Plausibility checks of the inputs of coil_field_node, tip_controller_node and stereo_tracker_node.

Each check returns the one-line reason of a refusal, or None; a limit of 0 is not checked.
Stamps are checked with the estimator's window
(prb_estimator.core.estimation.plausibility.PlausibilityLimits.stamp_problem, see stamp_window).
"""
from __future__ import annotations

import math

import numpy as np

from prb_estimator.core.estimation.plausibility import MAX_EXTENT, PlausibilityLimits

# The defaults, from the rig (config/coils.yaml): six coils at 20 A make at most about 35 mT at
# the magnet and 1.5 T/m, so at most about 0.26 N on its 0.176 A m² dipole; the limits leave a
# factor of three to four above that (the estimator's max_field and, for the force, its
# max_gradient on the same dipole).
MAX_FIELD_COMMAND = 0.1         # T, |B|
MAX_FORCE_COMMAND = 1.0         # N, |F| on the magnet
# a pose's tip no farther from the clamp than this multiple of the tube length (the tube's tip
# is at most its length from the clamp; the factor leaves room for noise and the tracker's
# registration): the estimator's max_extent
MAX_TIP_EXTENT = MAX_EXTENT
# |‖q‖ − 1| of a pose's quaternion (tf2's tolerance: a quaternion further from unit is not a
# rotation written with rounding, it is a broken message)
QUATERNION_TOLERANCE = 0.01
# width × height of one camera image: twice the side of a 4K sensor either way
MAX_IMAGE_PIXELS = 4096 * 4096
# bytes of one pixel in the widest supported encoding (bgra8, rgba8): with max_image_pixels it
# bounds step × height
MAX_PIXEL_BYTES = 4


def stamp_window(max_age: float, max_lead: float) -> PlausibilityLimits:
    """Return the estimator's limits with only this stamp window (their stamp_problem checks)."""
    return PlausibilityLimits(max_stamp_age=float(max_age), max_stamp_lead=float(max_lead))


def stamp_ns_or_none(sec: int, nanosec: int) -> int | None:
    """Return a stamp in ns, or None for the zero stamp (not stamped: no window to check)."""
    return None if not (sec or nanosec) else int(sec) * 1_000_000_000 + int(nanosec)


def vector_problem(v, limit: float, what: str, name: str, unit: str) -> str | None:
    """Check a vector is finite and its magnitude at most `limit` (of the parameter `name`)."""
    v = np.asarray(v, dtype=float)
    if not np.isfinite(v).all():
        return f'non-finite {what} {v.tolist()}'
    m = math.hypot(*v.ravel().tolist())
    if limit and m > limit:
        return (f'|{what}| {m:.3g} {unit} is beyond {name} {limit:g} {unit}: no coil system of '
                'this size makes it')
    return None


def reach_problem(p, clamp, length: float, extent: float, what: str) -> str | None:
    """Check a point is finite and no farther from the clamp than extent × length (the tube)."""
    p = np.asarray(p, dtype=float)
    if not np.isfinite(p).all():
        return f'non-finite {what} {p.tolist()}'
    if not extent:
        return None
    r, reach = float(np.linalg.norm(p - np.asarray(clamp, dtype=float))), extent * length
    if r > reach:
        return (f'{what} {r:.3g} m from the clamp, beyond max_extent × length = {reach:.3g} m: '
                'the tube cannot reach it')
    return None


def quaternion_problem(q) -> str | None:
    """Check a quaternion (x, y, z, w) is finite and of unit norm within QUATERNION_TOLERANCE."""
    q = np.asarray(q, dtype=float)
    if not np.isfinite(q).all():
        return f'non-finite quaternion {q.tolist()}'
    n = math.sqrt(float(q @ q))
    if abs(n - 1.0) > QUATERNION_TOLERANCE:
        return f'quaternion of norm {n:.4g}, not a rotation (unit within {QUATERNION_TOLERANCE:g})'
    return None


def image_problem(width: int, height: int, step: int, max_pixels: int,
                  expected: tuple[int, int] | None = None, n_bytes: int = 0) -> str | None:
    """
    Check an image's size fields before its data are read.

    width × height at most max_pixels, step × height and the data's length `n_bytes` at most
    MAX_PIXEL_BYTES × max_pixels, and, with `expected` (the camera's (width, height) from its
    camera_info or the parameters), the same size.
    """
    w, h, step = int(width), int(height), int(step)
    if max_pixels and w * h > max_pixels:
        return f'{w}x{h} image, more than max_image_pixels {max_pixels} pixels'
    if max_pixels and step * h > MAX_PIXEL_BYTES * max_pixels:
        return (f'{step * h} bytes (step {step} × height {h}), more than {MAX_PIXEL_BYTES} × '
                f'max_image_pixels {max_pixels}')
    if max_pixels and n_bytes > MAX_PIXEL_BYTES * max_pixels:
        return (f'{n_bytes} bytes of data, more than {MAX_PIXEL_BYTES} × max_image_pixels '
                f'{max_pixels}')
    if expected is not None and (w, h) != tuple(expected):
        return (f'{w}x{h} image from a camera of {expected[0]}x{expected[1]} '
                '(camera_info or camera_width/camera_height)')
    return None
