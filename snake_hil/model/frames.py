"""Coordinate frames between the robot's world (Z up) and a motion-capture stream (Y or Z up).

The robot's world is right-handed with z up; a pose is a position and a quaternion
(qx, qy, qz, qw). Motive streams Y-up by default: (X, Y, Z) = (x, z, -y), i.e. a rotation of
-90 degrees about x; with "Up Axis = Z" it streams the world unchanged. The rigid body's pivot
sits at ``offset`` (in the head link's frame: x forward, y left, z up) from the head tip. The
body's own axes are those of the stream when it was created, so an orientation changes frame by
conjugation: a yaw theta about world z streams Y-up as (0, sin(theta/2), 0, cos(theta/2)).
"""

from __future__ import annotations

import math

import numpy as np

from snake_hil.model.geometry import FloatArray

UP_AXES = ("y", "z")
_SQRT_HALF = math.sqrt(0.5)
#: world (z up) -> Motive (y up): rotation of -90 degrees about x
_TO_Y_UP = np.array([-_SQRT_HALF, 0.0, 0.0, _SQRT_HALF])


def quat_multiply(a: FloatArray, b: FloatArray) -> FloatArray:
    """Hamilton product of (x, y, z, w) quaternions."""
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return np.array([
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
        aw * bw - ax * bx - ay * by - az * bz,
    ])


def quat_conjugate(q: FloatArray) -> FloatArray:
    return np.array([-q[0], -q[1], -q[2], q[3]])


def quat_rotate(q: FloatArray, v: FloatArray) -> FloatArray:
    """Rotate vector ``v`` by unit quaternion ``q``."""
    p = np.array([v[0], v[1], v[2], 0.0])
    out: FloatArray = quat_multiply(quat_multiply(q, p), quat_conjugate(q))[:3]
    return out


def yaw_quaternion(theta: float) -> FloatArray:
    return np.array([0.0, 0.0, math.sin(theta / 2), math.cos(theta / 2)])


def yaw_of(q: FloatArray) -> float:
    """Heading of a body's x axis projected on the floor (world z up)."""
    x, y, z, w = q
    return math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))


def to_stream(position: FloatArray, quaternion: FloatArray, up: str) -> tuple[FloatArray, FloatArray]:
    """World pose -> the stream's axes."""
    if up == "z":
        return np.asarray(position, dtype=float), np.asarray(quaternion, dtype=float)
    if up != "y":
        raise ValueError(f"up axis must be 'y' or 'z', got {up!r}")
    p = np.asarray(position, dtype=float)
    q = quat_multiply(quat_multiply(_TO_Y_UP, np.asarray(quaternion, dtype=float)), quat_conjugate(_TO_Y_UP))
    return np.array([p[0], p[2], -p[1]]), q


def from_stream(position: FloatArray, quaternion: FloatArray, up: str) -> tuple[FloatArray, FloatArray]:
    """The stream's axes -> world pose (inverse of :func:`to_stream`)."""
    if up == "z":
        return np.asarray(position, dtype=float), np.asarray(quaternion, dtype=float)
    if up != "y":
        raise ValueError(f"up axis must be 'y' or 'z', got {up!r}")
    p = np.asarray(position, dtype=float)
    q = quat_multiply(quat_multiply(quat_conjugate(_TO_Y_UP), np.asarray(quaternion, dtype=float)), _TO_Y_UP)
    return np.array([p[0], -p[2], p[1]]), q


def pivot_from_tip(tip: FloatArray, quaternion: FloatArray, offset: FloatArray) -> FloatArray:
    out: FloatArray = np.asarray(tip, dtype=float) + quat_rotate(quaternion, np.asarray(offset, dtype=float))
    return out


def tip_from_pivot(pivot: FloatArray, quaternion: FloatArray, offset: FloatArray) -> FloatArray:
    out: FloatArray = np.asarray(pivot, dtype=float) - quat_rotate(quaternion, np.asarray(offset, dtype=float))
    return out


def planar_head_pose(position: FloatArray, quaternion: FloatArray, up: str, offset: FloatArray) -> FloatArray:
    """w = (x_h, y_h, theta_h) from a streamed rigid-body pose."""
    world_p, world_q = from_stream(position, quaternion, up)
    tip = tip_from_pivot(world_p, world_q, offset)
    return np.array([tip[0], tip[1], yaw_of(world_q)])
