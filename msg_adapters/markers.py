"""visualization_msgs/MarkerArray for shapes, joints and force arrows (RViz)."""
from __future__ import annotations

import numpy as np
from builtin_interfaces.msg import Duration
from std_msgs.msg import ColorRGBA
from visualization_msgs.msg import Marker, MarkerArray

from msg_adapters.geometry import header, np_to_point, np_to_pose


def _color(rgba) -> ColorRGBA:
    r, g, b, a = (float(v) for v in rgba)
    return ColorRGBA(r=r, g=g, b=b, a=a)


def _marker(ns, mid, mtype, stamp, frame_id, rgba, scale, lifetime_s: float) -> Marker:
    m = Marker(header=header(stamp, frame_id), ns=ns, id=int(mid), type=mtype, action=Marker.ADD)
    m.pose.orientation.w = 1.0
    m.scale.x, m.scale.y, m.scale.z = (float(v) for v in scale)
    m.color = _color(rgba)
    m.lifetime = Duration(sec=int(lifetime_s), nanosec=int((lifetime_s % 1) * 1e9))
    return m


def shape_markers(stamp, frame_id: str, shape=None, joints=None, forces=(), ns: str = 'prb',
                  line_width: float = 0.002, joint_diameter: float = 0.003, force_scale: float = 0.1,
                  color=(0.9, 0.1, 0.1, 1.0), lifetime_s: float = 0.5, force_covariances=None) -> MarkerArray:
    """A line strip along `shape` (n, 3), spheres at `joints` (m, 3) and one arrow per
    (point, force) pair; arrows are `force_scale` m per N long. With `force_covariances` (one 3×3
    per force, N²) a translucent ellipsoid at each arrow head shows its 2σ region, at the same
    scale (a held direction with zero variance gets a thin disc)."""
    arr = MarkerArray()
    if shape is not None and len(shape) >= 2:
        m = _marker(f'{ns}/shape', 0, Marker.LINE_STRIP, stamp, frame_id, color, (line_width, 0, 0), lifetime_s)
        m.points = [np_to_point(p) for p in np.asarray(shape)]
        arr.markers.append(m)
    if joints is not None and len(joints):
        m = _marker(f'{ns}/joints', 0, Marker.SPHERE_LIST, stamp, frame_id, (1.0, 0.85, 0.1, 1.0),
                    (joint_diameter,) * 3, lifetime_s)
        m.points = [np_to_point(p) for p in np.asarray(joints)]
        arr.markers.append(m)
    for k, (p, f) in enumerate(forces):
        m = _marker(f'{ns}/forces', k, Marker.ARROW, stamp, frame_id, (0.1, 0.4, 1.0, 1.0),
                    (0.0008, 0.0016, 0.002), lifetime_s)
        p, f = np.asarray(p, dtype=float), np.asarray(f, dtype=float)
        m.points = [np_to_point(p), np_to_point(p + force_scale * f)]
        arr.markers.append(m)
        if force_covariances is not None:
            arr.markers.append(_ellipsoid(f'{ns}/force_2sigma', k, stamp, frame_id, p + force_scale * f,
                                          force_covariances[k], 2.0 * force_scale, lifetime_s))
    return arr


def _ellipsoid(ns, mid, stamp, frame_id, centre, cov, scale, lifetime_s) -> Marker:
    """SPHERE marker with axes along the covariance's eigenvectors, diameters 2 · scale · σ."""
    w, V = np.linalg.eigh(0.5 * (np.asarray(cov, dtype=float) + np.asarray(cov, dtype=float).T))
    if np.linalg.det(V) < 0:
        V[:, 0] = -V[:, 0]
    d = 2.0 * scale * np.sqrt(np.clip(w, 0.0, None)) + 1e-5
    m = _marker(ns, mid, Marker.SPHERE, stamp, frame_id, (0.1, 0.4, 1.0, 0.35), d, lifetime_s)
    m.pose = np_to_pose(np.asarray(centre, dtype=float), V)
    return m
