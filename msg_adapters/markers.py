"""
visualization_msgs/MarkerArray for shapes, joints and force arrows (RViz).

:func:`shape_markers` builds the message; :class:`ShapeMarkersTemplate` is the same message kept
serialized (msg_adapters.serialized.CdrTemplate) and refilled in bulk, for the estimator's markers,
which are built while estimates arrive at up to 1 kHz (refilling the bytes costs a small fraction
of building the message objects). Both lay the markers out with :func:`_marker_array`.
"""
from __future__ import annotations

import numpy as np
from builtin_interfaces.msg import Duration
from std_msgs.msg import ColorRGBA
from visualization_msgs.msg import Marker, MarkerArray

from msg_adapters.geometry import header, np_to_point
from msg_adapters.serialized import CdrTemplate, sentinel_stamp, sentinels
from prb_estimator.core.screw import rotation_to_quaternion

SHAPE_COLOR, JOINT_COLOR, FORCE_COLOR, ELLIPSOID_COLOR = (0.9, 0.1, 0.1, 1.0), (1.0, 0.85, 0.1,
                                                                                1.0), \
    (0.1, 0.4, 1.0, 1.0), (0.1, 0.4, 1.0, 0.35)
ARROW_SCALE = (0.0008, 0.0016, 0.002)       # shaft diameter, head diameter, head length (m)
# shape_markers' defaults (m, s)
NS, LINE_WIDTH, JOINT_DIAMETER, LIFETIME_S = 'prb', 0.002, 0.003, 0.5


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


def _marker_array(stamp, frame_id: str, shape, joints, arrows, ellipsoids, ns: str,
                  line_width: float,
                  joint_diameter: float, color, lifetime_s: float) -> MarkerArray:
    """
    Return the markers from their numbers.

    A line strip along `shape` (n, 3) (none below 2 points), spheres at `joints` (m, 3) (none if
    empty), one arrow per (tail, head) of `arrows` (k, 2, 3) and, unless `ellipsoids` is None,
    after each arrow a sphere of (centre (3,), quaternion (4,) x y z w, diameters (3,)) from the
    three arrays of `ellipsoids`.
    """
    arr = MarkerArray()
    if shape is not None and len(shape) >= 2:
        m = _marker(f'{ns}/shape', 0, Marker.LINE_STRIP, stamp, frame_id, color,
                    (line_width, 0, 0), lifetime_s)
        m.points = [np_to_point(p) for p in np.asarray(shape)]
        arr.markers.append(m)
    if joints is not None and len(joints):
        m = _marker(f'{ns}/joints', 0, Marker.SPHERE_LIST, stamp, frame_id, JOINT_COLOR,
                    (joint_diameter,) * 3, lifetime_s)
        m.points = [np_to_point(p) for p in np.asarray(joints)]
        arr.markers.append(m)
    for k, (tail, head) in enumerate(arrows):
        m = _marker(f'{ns}/forces', k, Marker.ARROW, stamp, frame_id, FORCE_COLOR, ARROW_SCALE,
                    lifetime_s)
        m.points = [np_to_point(tail), np_to_point(head)]
        arr.markers.append(m)
        if ellipsoids is not None:
            centre, q, d = (a[k] for a in ellipsoids)
            m = _marker(f'{ns}/force_2sigma', k, Marker.SPHERE, stamp, frame_id, ELLIPSOID_COLOR,
                        d, lifetime_s)
            m.pose.position = np_to_point(centre)
            o = m.pose.orientation
            o.x, o.y, o.z, o.w = (float(v) for v in q)
            arr.markers.append(m)
    return arr


def _arrows(forces, force_scale: float) -> np.ndarray:
    """(k, 2, 3) tails and heads of the arrows of (point, force) pairs: force_scale m per N."""
    out = np.empty((len(forces), 2, 3))
    for k, (p, f) in enumerate(forces):
        out[k, 0] = p
        out[k, 1] = out[k, 0] + force_scale * np.asarray(f, dtype=float)
    return out


def _ellipsoids(centres, covariances, scale: float):
    """
    Return (centres (k, 3), quaternions (k, 4), diameters (k, 3)), a sphere per covariance.

    A sphere per covariance with axes along its eigenvectors, diameters 2 · scale · σ (a held
    direction with zero variance gives a thin disc).
    """
    C = np.asarray(covariances, dtype=float).reshape(-1, 3, 3)
    w, V = np.linalg.eigh(0.5 * (C + C.transpose(0, 2, 1)))
    V[np.linalg.det(V) < 0, :, 0] *= -1.0
    d = 2.0 * scale * np.sqrt(np.clip(w, 0.0, None)) + 1e-5
    return np.asarray(centres, dtype=float).reshape(-1, 3), rotation_to_quaternion(V), d


def shape_markers(stamp, frame_id: str, shape=None, joints=None, forces=(), ns: str = NS,
                  line_width: float = LINE_WIDTH, joint_diameter: float = JOINT_DIAMETER,
                  force_scale: float = 0.1, color=SHAPE_COLOR, lifetime_s: float = LIFETIME_S,
                  force_covariances=None) -> MarkerArray:
    """
    Return the RViz markers of a shape, its joints and its forces.

    A line strip along `shape` (n, 3), spheres at `joints` (m, 3) and one arrow per
    (point, force) pair; arrows are `force_scale` m per N long. With `force_covariances` (one 3×3
    per force, N²) a translucent ellipsoid at each arrow head shows its 2σ region, at the same
    scale (a held direction with zero variance gets a thin disc).
    """
    arrows = _arrows(forces, force_scale)
    ell = None if force_covariances is None else _ellipsoids(arrows[:, 1], force_covariances,
                                                             2.0 * force_scale)
    return _marker_array(stamp, frame_id, shape, joints, arrows, ell, ns, line_width,
                         joint_diameter, color, lifetime_s)


class ShapeMarkersTemplate:
    """
    :func:`shape_markers` (default style) kept serialized for one layout.

    `n_shape` shape points (≥ 2), `n_joints` joints (≥ 1), `n_forces` arrows, ellipsoids or not.
    :meth:`fill` takes what shape_markers takes and returns the bytes of the same message.
    """

    def __init__(self, frame_id: str, n_shape: int, n_joints: int, n_forces: int,
                 ellipsoids: bool):
        if n_shape < 2 or n_joints < 1:
            raise ValueError('a markers template needs at least 2 shape points and 1 joint')
        self.layout = (n_shape, n_joints, n_forces, bool(ellipsoids))
        sizes = [3 * n_shape, 3 * n_joints, 6 * n_forces]
        sizes += [3 * n_forces, 4 * n_forces, 3 * n_forces] if ellipsoids else []
        s = np.split(sentinels(sum(sizes)), np.cumsum(sizes)[:-1])
        ell = (s[3].reshape(-1, 3), s[4].reshape(-1, 4),
               s[5].reshape(-1, 3)) if ellipsoids else None
        msg = _marker_array(sentinel_stamp(), frame_id, s[0].reshape(-1, 3), s[1].reshape(-1, 3),
                            s[2].reshape(-1, 2, 3), ell, NS, LINE_WIDTH, JOINT_DIAMETER,
                            SHAPE_COLOR, LIFETIME_S)
        self.template = CdrTemplate(msg, np.concatenate(s))
        self._values = np.empty(sum(sizes))

    def fill(self, stamp, shape, joints, forces, force_scale: float,
             force_covariances=None) -> bytes:
        n, m, k, with_ell = self.layout
        v = self._values
        v[:3 * n] = np.ravel(shape)
        v[3 * n:3 * (n + m)] = np.ravel(joints)
        i = 3 * (n + m)
        arrows = _arrows(forces, force_scale)
        v[i:i + 6 * k] = arrows.ravel()
        if with_ell:
            centres, q, d = _ellipsoids(arrows[:, 1], force_covariances, 2.0 * force_scale)
            i += 6 * k
            v[i:i + 3 * k] = centres.ravel()
            v[i + 3 * k:i + 7 * k] = q.ravel()
            v[i + 7 * k:] = d.ravel()
        return self.template.fill(stamp, v)


FOUND_COLOR, FOUND_BAND_COLOR = (0.0, 0.75, 0.3, 1.0), (0.0, 0.75, 0.3, 0.35)
FOUND_NS = ('found/arc_2sigma', 'found/point', 'found/force', 'found/force_2sigma')


def found_contact_markers(stamp, frame_id: str, slots, force_scale: float = 0.1,
                          ns: str = NS, lifetime_s: float = LIFETIME_S,
                          band_width: float = 0.004) -> MarkerArray:
    """
    Return the markers of the found contacts' slots (id = slot index).

    Per occupied slot: a translucent band along the tube over the 2σ of its arc length (the
    slot's `band` points), a sphere at its point, its force arrow (`force_scale` m per N) and
    the 2σ ellipsoid of its force at the arrow head; an empty slot deletes its markers.
    """
    arr = MarkerArray()
    for s in slots:
        if s.empty:
            for name in FOUND_NS:
                m = _marker(f'{ns}/{name}', s.index, Marker.ARROW, stamp, frame_id,
                            FOUND_COLOR, (1, 1, 1), lifetime_s)
                m.action = Marker.DELETE
                arr.markers.append(m)
            continue
        band = np.asarray(s.band, dtype=float).reshape(-1, 3)
        m = _marker(f'{ns}/{FOUND_NS[0]}', s.index, Marker.LINE_STRIP, stamp, frame_id,
                    FOUND_BAND_COLOR, (band_width, 0, 0), lifetime_s)
        m.points = [np_to_point(p) for p in (band if len(band) >= 2 else [s.point, s.point])]
        arr.markers.append(m)
        m = _marker(f'{ns}/{FOUND_NS[1]}', s.index, Marker.SPHERE, stamp, frame_id, FOUND_COLOR,
                    (JOINT_DIAMETER * 1.5,) * 3, lifetime_s)
        m.pose.position = np_to_point(s.point)
        arr.markers.append(m)
        (tail, head), = _arrows([(s.point, s.force)], force_scale)
        m = _marker(f'{ns}/{FOUND_NS[2]}', s.index, Marker.ARROW, stamp, frame_id, FOUND_COLOR,
                    ARROW_SCALE, lifetime_s)
        m.points = [np_to_point(tail), np_to_point(head)]
        arr.markers.append(m)
        centre, q, d = (a[0] for a in _ellipsoids(head[None], s.force_covariance[None],
                                                  2.0 * force_scale))
        m = _marker(f'{ns}/{FOUND_NS[3]}', s.index, Marker.SPHERE, stamp, frame_id,
                    FOUND_BAND_COLOR, d, lifetime_s)
        m.pose.position = np_to_point(centre)
        o = m.pose.orientation
        o.x, o.y, o.z, o.w = (float(v) for v in q)
        arr.markers.append(m)
    return arr
