"""
geometry_msgs / nav_msgs ↔ numpy.

Rotations are 3×3 matrices inside; quaternions (x, y, z, w) only in messages.
"""
from __future__ import annotations

import numpy as np
from geometry_msgs.msg import (Point, PointStamped, Pose, PoseArray, PoseStamped, Quaternion,
                               Vector3, Vector3Stamped, Wrench, WrenchStamped)
from nav_msgs.msg import Path
from std_msgs.msg import Header

# the parameter form [x,y,z,qx,qy,qz,qw]
from prb_estimator.core.estimation.frames import pose7 as pose7_to_np  # noqa: F401
from prb_estimator.core.screw import quaternion_to_rotation, rotation_to_quaternion


def header(stamp, frame_id: str) -> Header:
    return Header(stamp=stamp, frame_id=frame_id)


def vector3_to_np(v) -> np.ndarray:
    """Vector3 or Point → (3,) float array."""
    return np.array([v.x, v.y, v.z], dtype=float)


def np_to_vector3(a) -> Vector3:
    a = np.asarray(a, dtype=float)
    return Vector3(x=float(a[0]), y=float(a[1]), z=float(a[2]))


def np_to_point(a) -> Point:
    a = np.asarray(a, dtype=float)
    return Point(x=float(a[0]), y=float(a[1]), z=float(a[2]))


def quaternion_to_np(q: Quaternion) -> np.ndarray:
    return np.array([q.x, q.y, q.z, q.w], dtype=float)


def np_to_quaternion(q) -> Quaternion:
    return Quaternion(x=float(q[0]), y=float(q[1]), z=float(q[2]), w=float(q[3]))


def pose_to_np(pose: Pose) -> tuple[np.ndarray, np.ndarray]:
    """Pose → (position (3,), rotation (3, 3)). Raises ValueError on a zero quaternion."""
    return vector3_to_np(pose.position), quaternion_to_rotation(quaternion_to_np(pose.orientation))


def np_to_pose(p, R) -> Pose:
    return Pose(position=np_to_point(p), orientation=np_to_quaternion(rotation_to_quaternion(R)))


def pose_stamped(p, R, stamp, frame_id: str) -> PoseStamped:
    return PoseStamped(header=header(stamp, frame_id), pose=np_to_pose(p, R))


def pose_array_to_np(msg: PoseArray) -> tuple[np.ndarray, np.ndarray]:
    """Convert a PoseArray to positions (n, 3) and rotations (n, 3, 3)."""
    n = len(msg.poses)
    P, R = np.zeros((n, 3)), np.zeros((n, 3, 3))
    for k, pose in enumerate(msg.poses):
        P[k], R[k] = pose_to_np(pose)
    return P, R


def np_to_pose_array(P, R, stamp, frame_id: str) -> PoseArray:
    return PoseArray(header=header(stamp, frame_id), poses=_poses(P, R))


def wrench_to_np(msg) -> tuple[np.ndarray, np.ndarray]:
    """Wrench or WrenchStamped → (force (3,), torque (3,))."""
    w = msg.wrench if isinstance(msg, WrenchStamped) else msg
    return vector3_to_np(w.force), vector3_to_np(w.torque)


def wrench_stamped(force, torque, stamp, frame_id: str) -> WrenchStamped:
    return WrenchStamped(header=header(stamp, frame_id),
                         wrench=Wrench(force=np_to_vector3(force), torque=np_to_vector3(torque)))


def vector3_stamped(v, stamp, frame_id: str) -> Vector3Stamped:
    return Vector3Stamped(header=header(stamp, frame_id), vector=np_to_vector3(v))


def point_stamped(p, stamp, frame_id: str) -> PointStamped:
    return PointStamped(header=header(stamp, frame_id), point=np_to_point(p))


def path_to_np(msg: Path) -> tuple[np.ndarray, np.ndarray]:
    """Path → positions (n, 3), rotations (n, 3, 3); ValueError for a zero quaternion."""
    poses = [ps.pose for ps in msg.poses]
    P = np.array([(p.position.x, p.position.y, p.position.z) for p in poses],
                 dtype=float).reshape(-1, 3)
    Q = np.array([(p.orientation.x, p.orientation.y, p.orientation.z, p.orientation.w)
                  for p in poses], dtype=float).reshape(-1, 4)
    return P, quaternion_to_rotation(Q)


def _fill_pose(pose: Pose, p, q) -> Pose:
    """Set a Pose's fields in place (no nested message constructors, the costly part)."""
    pos, ori = pose.position, pose.orientation
    pos.x, pos.y, pos.z = p
    ori.x, ori.y, ori.z, ori.w = q
    return pose


def _poses(P, R) -> list:
    """Pose messages for positions (n, 3) and rotations (n, 3, 3), quaternions computed at once."""
    Q = rotation_to_quaternion(np.asarray(R, dtype=float)).tolist()
    return [_fill_pose(Pose(), p, q) for p, q in zip(np.asarray(P, dtype=float).tolist(), Q)]


def np_to_path(P, R, stamp, frame_id: str, reuse: Path | None = None) -> Path:
    """
    Return the Path of poses (n, 3) and rotations (n, 3, 3).

    `reuse`: a Path from an earlier call whose message objects are refilled in place (a publisher
    serialises on publish(), so a live node can reuse its message; building 25 PoseStamped each
    time is the costly part).
    """
    h = header(stamp, frame_id)
    Q = rotation_to_quaternion(np.asarray(R, dtype=float)).tolist()
    Pl = np.asarray(P, dtype=float).tolist()
    if reuse is not None and len(reuse.poses) == len(Pl):
        msg = reuse
        msg.header = h
    else:
        msg = Path(header=h, poses=[PoseStamped() for _ in Pl])
    for ps, p, q in zip(msg.poses, Pl, Q):
        ps.header = h
        _fill_pose(ps.pose, p, q)
    return msg
