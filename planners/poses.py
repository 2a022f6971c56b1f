"""Shared types and the pose algebra of the floor: one definition each, used everywhere.

A pose on the floor is ``(x, y, yaw)`` in metres and radians, yaw counter-clockwise from +x.
``compose(a, b)`` is pose ``b`` given in the frame of ``a``, expressed in ``a``'s parent
frame; ``relative(a, b)`` is its inverse (pose ``b`` of the parent frame seen from ``a``).
Angles are wrapped to ``(-pi, pi]`` by ``wrap_angle`` (one float) and ``wrap_angles`` (an
array); an angle already in that interval is returned unchanged, bit for bit.

Plain Python floats throughout the scalar functions: they run in the env's inner loop
(a few µs per step).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

#: A pose on the floor: (x m, y m, yaw rad).
Pose = tuple[float, float, float]
#: Arrays of floats, booleans and integers (shapes in each function's docstring).
FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]
IntArray = NDArray[np.int64]

PI = math.pi
TWO_PI = 2.0 * math.pi


def wrap_angle(angle_rad: float) -> float:
    """``angle_rad`` wrapped to ``(-pi, pi]`` (a float; unchanged if already inside)."""
    a = float(angle_rad)
    if -PI < a <= PI:
        return a
    w = PI - math.fmod(PI - a, TWO_PI)
    if w > PI:
        w -= TWO_PI
    elif w <= -PI:
        w += TWO_PI
    return w


def wrap_angles(angles_rad: ArrayLike) -> FloatArray:
    """Angles (rad, any shape) wrapped to ``(-pi, pi]``; values inside are unchanged."""
    a = np.asarray(angles_rad, dtype=np.float64)
    w = PI - np.mod(PI - a, TWO_PI)
    w = np.where(w <= -PI, w + TWO_PI, w)
    return np.where((a > -PI) & (a <= PI), a, w)


def compose(pose_a: Sequence[float], pose_b: Sequence[float]) -> Pose:
    """Pose ``b`` given in the frame of ``a``, expressed in the parent frame of ``a``."""
    xa, ya, ta = float(pose_a[0]), float(pose_a[1]), float(pose_a[2])
    xb, yb, tb = float(pose_b[0]), float(pose_b[1]), float(pose_b[2])
    c, s = math.cos(ta), math.sin(ta)
    return (xa + c * xb - s * yb, ya + s * xb + c * yb, wrap_angle(ta + tb))


def relative(pose_a: Sequence[float], pose_b: Sequence[float]) -> Pose:
    """Pose ``b`` (parent frame) expressed in the frame of pose ``a``."""
    xa, ya, ta = float(pose_a[0]), float(pose_a[1]), float(pose_a[2])
    c, s = math.cos(ta), math.sin(ta)
    dx, dy = float(pose_b[0]) - xa, float(pose_b[1]) - ya
    return (c * dx + s * dy, -s * dx + c * dy, wrap_angle(float(pose_b[2]) - ta))
