"""The exact box test's inner loops, compiled: robot rectangles against convex polygons.

``free_poses`` is ``BoxCollisionTest.are_free`` without numpy temporaries: per pose, the
floor check of the robot's corners, then for every scene solid near enough (bounding
circles) and every robot box sharing its height interval, the separating-axis test of the
box's rectangle (grown) against the solid's footprint polygon, stopping at the first
overlap. The arithmetic is the reference's (``are_free_reference``), term by term. The
solids are packed by ``planners.box_collision.pack_solids``.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numba
import numpy as np

from planners.geometry import FloatArray
from planners.poses import BoolArray

#: Height intervals must overlap by more than this (m) to count.
_Z_EPS = 1e-9


def free_poses(
    q: FloatArray,
    corners: FloatArray,
    local: FloatArray,
    rz: FloatArray,
    bounds: Sequence[float] | None,
    solids: tuple[Any, ...],
) -> BoolArray:
    """(k,) bool free poses q (k, 3): see the module; ``solids`` from
    ``planners.box_collision.pack_solids``."""
    verts, starts, z, centres, reach = solids
    has_bounds = bounds is not None
    b = np.asarray(bounds if bounds is not None else (0.0, 0.0, 0.0, 0.0), dtype=float)
    out: BoolArray = _free_poses(
        np.ascontiguousarray(q, dtype=float),
        np.ascontiguousarray(corners, dtype=float),
        np.ascontiguousarray(local, dtype=float),
        np.ascontiguousarray(rz, dtype=float),
        has_bounds,
        b,
        verts,
        starts,
        z,
        centres,
        reach,
    )
    return out


@numba.njit(cache=True, nogil=True)
def _separated(rx: Any, ry: Any, verts: Any, v0: int, v1: int, ax: float, ay: float) -> bool:
    """True when the projections of the rectangle (rx, ry: 4 corners) and of the polygon
    ``verts[v0:v1]`` on axis (ax, ay) do not overlap (touching counts as separated)."""
    rmin = rmax = rx[0] * ax + ry[0] * ay
    for m in range(1, 4):
        p = rx[m] * ax + ry[m] * ay
        rmin = min(rmin, p)
        rmax = max(rmax, p)
    pmin = pmax = verts[v0, 0] * ax + verts[v0, 1] * ay
    for m in range(v0 + 1, v1):
        p = verts[m, 0] * ax + verts[m, 1] * ay
        pmin = min(pmin, p)
        pmax = max(pmax, p)
    return rmax <= pmin or pmax <= rmin


@numba.njit(cache=True, nogil=True)
def _free_poses(
    q: Any,
    corners: Any,
    local: Any,
    rz: Any,
    has_bounds: bool,
    bounds: Any,
    verts: Any,
    starts: Any,
    z: Any,
    centres: Any,
    reach: Any,
) -> Any:
    k = q.shape[0]
    free = np.ones(k, dtype=np.bool_)
    rx = np.empty(4)
    ry = np.empty(4)
    for i in range(k):
        x, y = q[i, 0], q[i, 1]
        c, s = np.cos(q[i, 2]), np.sin(q[i, 2])
        if has_bounds:
            for m in range(corners.shape[0]):
                wx = c * corners[m, 0] - s * corners[m, 1] + x
                wy = s * corners[m, 0] + c * corners[m, 1] + y
                if wx < bounds[0] or wx > bounds[2] or wy < bounds[1] or wy > bounds[3]:
                    free[i] = False
                    break
            if not free[i]:
                continue
        for j in range(starts.size - 1):
            if not np.hypot(x - centres[j, 0], y - centres[j, 1]) < reach[j]:
                continue
            v0, v1 = starts[j], starts[j + 1]
            for r in range(local.shape[0]):
                if not (rz[r, 0] < z[j, 1] - 1e-9 and rz[r, 1] > z[j, 0] + 1e-9):
                    continue
                for m in range(4):
                    rx[m] = c * local[r, m, 0] - s * local[r, m, 1] + x
                    ry[m] = s * local[r, m, 0] + c * local[r, m, 1] + y
                sep = _separated(rx, ry, verts, v0, v1, rx[1] - rx[0], ry[1] - ry[0])
                if not sep:
                    sep = _separated(rx, ry, verts, v0, v1, rx[3] - rx[0], ry[3] - ry[0])
                n = v1 - v0
                e = 0
                while not sep and e < n:
                    a = v0 + e
                    bnext = v0 + (e + 1) % n
                    nx = -(verts[bnext, 1] - verts[a, 1])
                    ny = verts[bnext, 0] - verts[a, 0]
                    if nx != 0.0 or ny != 0.0:
                        sep = _separated(rx, ry, verts, v0, v1, nx, ny)
                    e += 1
                if not sep:
                    free[i] = False
                    break
            if not free[i]:
                break
    return free
