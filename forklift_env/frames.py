"""The truck's bounding rectangle (truck frame, m) and world boxes of rectangles.

The pose algebra (``Pose``, ``compose``, ``relative``) is ``planners.poses``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from functools import lru_cache

from forklift_env.models import ForkliftSpec
from planners.poses import Pose


@lru_cache(maxsize=16)
def truck_rectangle(truck: ForkliftSpec) -> tuple[float, float, float, float]:
    """(xmin, xmax, ymin, ymax) in the truck frame (m) covering every part of ``truck`` at
    any lift and spread, wheels included."""
    xs: list[float] = []
    ys: list[float] = []
    for spread in (truck.spread_min_m, truck.spread_max_m):
        for box in truck.boxes(truck.lift_min_m, spread):
            corners = box.footprint()
            xs.extend(corners[:, 0].tolist())
            ys.extend(corners[:, 1].tolist())
    for _, x, y, radius, width in truck.wheels():
        xs += [x - radius, x + radius]
        ys += [y - 0.5 * width, y + 0.5 * width]
    return (min(xs), max(xs), min(ys), max(ys))


def rectangle_union(
    a: tuple[float, float, float, float], points: Sequence[tuple[float, float]]
) -> tuple[float, float, float, float]:
    xs = [a[0], a[1]] + [p[0] for p in points]
    ys = [a[2], a[3]] + [p[1] for p in points]
    return (min(xs), max(xs), min(ys), max(ys))


def world_aabb(
    pose: Pose, rect: tuple[float, float, float, float]
) -> tuple[float, float, float, float]:
    """World (xmin, ymin, xmax, ymax) of a rectangle given in the frame of ``pose``."""
    x, y, yaw = pose
    c, s = math.cos(yaw), math.sin(yaw)
    cx, cy = 0.5 * (rect[0] + rect[1]), 0.5 * (rect[2] + rect[3])
    hx, hy = 0.5 * (rect[1] - rect[0]), 0.5 * (rect[3] - rect[2])
    wx, wy = x + c * cx - s * cy, y + s * cx + c * cy
    ex, ey = abs(c) * hx + abs(s) * hy, abs(s) * hx + abs(c) * hy
    return (wx - ex, wy - ey, wx + ex, wy + ey)
