"""Message helpers shared by the nodes: stamps, points and planar poses."""
from __future__ import annotations

import math

import numpy as np
from builtin_interfaces.msg import Time
from geometry_msgs.msg import Point, Pose, Quaternion


def stamp_from_seconds(seconds: float) -> Time:
    """builtin_interfaces/Time from float seconds (e.g. a CAN frame's timestamp)."""
    sec = math.floor(seconds)
    return Time(sec=int(sec), nanosec=min(int(round((seconds - sec) * 1e9)), 999_999_999))


def stamp_seconds(stamp: Time) -> float:
    """float seconds of a builtin_interfaces/Time (the inverse of stamp_from_seconds)."""
    return stamp.sec + stamp.nanosec * 1e-9


def point(xy: np.ndarray) -> Point:
    return Point(x=float(xy[0]), y=float(xy[1]), z=0.0)


def planar_pose(xy: np.ndarray, angle: float) -> Pose:
    """Pose in the x-y plane, rotated by angle about +z."""
    return Pose(position=point(xy),
                orientation=Quaternion(z=math.sin(0.5 * angle), w=math.cos(0.5 * angle)))
