"""
visualization_msgs/MarkerArray of the simulated lab's rigid obstacles (RViz).

A ring (prb_estimator.core.rod.obstacles.Ring) is a closed line strip round the centre circle of
its rim wire, as wide as the wire; a wall (Wall) a thin square plate in its plane, on the solid's
side of it. The markers never expire (the obstacles are fixed: the topic is latched).
"""
from __future__ import annotations

import numpy as np
from std_msgs.msg import ColorRGBA
from visualization_msgs.msg import Marker, MarkerArray

from msg_adapters.geometry import header, np_to_point
from prb_estimator.core.rod.obstacles import Ring, Wall
from prb_estimator.core.screw import rotation_to_quaternion
from prb_estimator.core.sim.obstacle_layout import ring_outline

RING_COLOR, WALL_COLOR = (0.55, 0.55, 0.6, 1.0), (0.55, 0.55, 0.6, 0.4)
NS = 'sim/obstacles'
WALL_SIZE, WALL_THICKNESS = 0.06, 0.5e-3      # m: the plate's side and thickness


def _color(rgba) -> ColorRGBA:
    r, g, b, a = (float(v) for v in rgba)
    return ColorRGBA(r=r, g=g, b=b, a=a)


def _frame_with_z(n) -> np.ndarray:
    """Return a rotation whose z axis is the unit vector n."""
    z = np.asarray(n, dtype=float) / np.linalg.norm(n)
    x = np.cross([0.0, 1.0, 0.0] if abs(z[1]) < 0.9 else [1.0, 0.0, 0.0], z)
    x /= np.linalg.norm(x)
    return np.column_stack([x, np.cross(z, x), z])


def obstacle_markers(obstacles, stamp, frame_id: str, ns: str = NS,
                     wall_size: float = WALL_SIZE) -> MarkerArray:
    """Return one marker per obstacle (rings and walls, in `frame_id`, m), ids in their order."""
    arr = MarkerArray()
    for k, o in enumerate(obstacles):
        m = Marker(header=header(stamp, frame_id), ns=ns, id=k, action=Marker.ADD)
        m.pose.orientation.w = 1.0
        if isinstance(o, Ring):
            m.type = Marker.LINE_STRIP
            m.scale.x = 2.0 * o.rim_radius
            m.color = _color(RING_COLOR)
            m.points = [np_to_point(p) for p in ring_outline(o)]
        elif isinstance(o, Wall):
            m.type = Marker.CUBE
            m.scale.x = m.scale.y = float(wall_size)
            m.scale.z = WALL_THICKNESS
            m.color = _color(WALL_COLOR)
            # the plate's centre half its thickness behind the plane (inside the solid)
            m.pose.position = np_to_point(o.point - 0.5 * WALL_THICKNESS * o.normal)
            q = rotation_to_quaternion(_frame_with_z(o.normal))
            o_ = m.pose.orientation
            o_.x, o_.y, o_.z, o_.w = (float(v) for v in q)
        else:
            raise TypeError(f'no marker for obstacle {type(o).__name__}')
        arr.markers.append(m)
    return arr
