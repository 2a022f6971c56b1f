"""Exact 3-D overlap of a robot made of boxes with a scene of boxes and meshes.

The straight moves next to a pallet (fork insertion, lifting and lowering, the reverse-out)
leave the forks 63 mm of play in the pockets, less than the sound margins of a grid C-space;
this test decides them exactly: separating axes on the footprints (boxes exact, meshes by
the convex hull of their footprint, conservative) and open height intervals.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from planners.box_overlap import free_poses, pack_solids
from planners.geometry import Box, FloatArray, Solid
from planners.poses import BoolArray

#: Safety distance (m) by which the robot's boxes are grown on their sides (a penetration
#: of 0.1 mm is a contact in the simulator).
EXACT_CLEARANCE_M = 0.002


class BoxCollisionTest:
    """Exact 3-D overlap test of a robot made of boxes against a scene of solids.

    robot : boxes in the robot frame; solids : boxes (exact) and meshes (the convex hull of
    their footprint over their height, conservative) in the world. A pose is free when no
    robot box, grown by ``clearance_m`` on its sides, overlaps a solid with positive
    volume (separating axes on the footprints, open z-intervals) and, given the floor
    ``bounds`` (xmin, ymin, xmax, ymax), no robot box reaches off the floor.
    ``are_free(poses (k, 3)) -> (k,) bool``.
    """

    def __init__(
        self,
        robot: Sequence[Box],
        solids: Sequence[Solid],
        clearance_m: float = EXACT_CLEARANCE_M,
        bounds: Sequence[float] | None = None,
    ):
        c = float(clearance_m)
        self._bounds = None if bounds is None else tuple(float(v) for v in bounds)
        self._corners = np.vstack([b.footprint() for b in robot])  # (4R, 2), ungrown
        self._local = np.stack(
            [
                Box(
                    b.center_m, (b.size_m[0] + 2 * c, b.size_m[1] + 2 * c, b.size_m[2]), b.yaw_rad
                ).footprint()
                for b in robot
            ]
        )  # (R, 4, 2)
        self._rz = np.array([(b.z_min_m, b.z_max_m) for b in robot])
        self._radius = float(np.hypot(self._local[..., 0], self._local[..., 1]).max())
        self._shapes: list[tuple[FloatArray, float, float, FloatArray, float]] = []
        for s in solids:
            poly = s.footprint() if isinstance(s, Box) else convex_hull(s.vertices_m[:, :2])
            centre = poly.mean(axis=0)
            radius = float(np.hypot(*(poly - centre).T).max())
            self._shapes.append((poly, float(s.z_min_m), float(s.z_max_m), centre, radius))
        self._solids = pack_solids(self._shapes, self._radius)

    def are_free(self, poses: FloatArray) -> BoolArray:
        """(k,) bool: which poses (k, 3) are free (compiled: ``planners.box_overlap``)."""
        q = np.asarray(poses, dtype=float).reshape(-1, 3)
        return free_poses(q, self._corners, self._local, self._rz, self._bounds, self._solids)

    def are_free_reference(self, poses: FloatArray) -> BoolArray:
        """``are_free`` in numpy, solid by solid (the reference the compiled test equals)."""
        q = np.asarray(poses, dtype=float).reshape(-1, 3)
        free = np.ones(q.shape[0], dtype=bool)
        if q.shape[0] == 0:
            return free
        c, s = np.cos(q[:, 2]), np.sin(q[:, 2])
        if self._bounds is not None:
            xmin, ymin, xmax, ymax = self._bounds
            px, py = self._corners[:, 0], self._corners[:, 1]
            wx = c[:, None] * px - s[:, None] * py + q[:, 0, None]
            wy = s[:, None] * px + c[:, None] * py + q[:, 1, None]
            free &= (
                (wx.min(1) >= xmin)
                & (wx.max(1) <= xmax)
                & (wy.min(1) >= ymin)
                & (wy.max(1) <= ymax)
            )
        for poly, z0, z1, centre, radius in self._shapes:
            near = np.flatnonzero(
                free & (np.hypot(q[:, 0] - centre[0], q[:, 1] - centre[1]) < self._radius + radius)
            )
            parts = np.flatnonzero((self._rz[:, 0] < z1 - 1e-9) & (self._rz[:, 1] > z0 + 1e-9))
            if near.size == 0 or parts.size == 0:
                continue
            loc = self._local[parts]  # (r, 4, 2)
            cn, sn = c[near], s[near]
            wx = (
                cn[:, None, None] * loc[None, ..., 0]
                - sn[:, None, None] * loc[None, ..., 1]
                + q[near, 0, None, None]
            )
            wy = (
                sn[:, None, None] * loc[None, ..., 0]
                + cn[:, None, None] * loc[None, ..., 1]
                + q[near, 1, None, None]
            )
            world = np.stack([wx, wy], axis=-1)  # (k, r, 4, 2)
            free[near] &= ~_overlaps(world, poly).any(axis=1)
        return free

    def __call__(self, poses: FloatArray) -> BoolArray:
        return self.are_free(poses)


def _cross(a: FloatArray, b: FloatArray) -> float:
    """z of the cross product of two 2-D vectors."""
    return float(a[0] * b[1] - a[1] * b[0])


def convex_hull(points: FloatArray) -> FloatArray:
    """(h, 2) convex hull of points (h >= 3), counter-clockwise (monotone chain)."""
    p = np.unique(np.asarray(points, dtype=float), axis=0)
    if p.shape[0] < 3:
        return np.vstack([p, p[:1] + 1e-9, p[:1] - 1e-9])[:3]

    def half(pts: FloatArray) -> list[FloatArray]:
        out: list[FloatArray] = []
        for pt in pts:
            while len(out) >= 2 and _cross(out[-1] - out[-2], pt - out[-2]) <= 0:
                out.pop()
            out.append(pt)
        return out

    lower, upper = half(p), half(p[::-1])
    return np.array(lower[:-1] + upper[:-1])


def _overlaps(rects: FloatArray, poly: FloatArray) -> BoolArray:
    """(k, r) bool: rectangles (k, r, 4, 2) overlapping the convex polygon (n, 2) with
    positive area (separating-axis theorem)."""
    edges = np.concatenate(
        [rects[..., 1, :] - rects[..., 0, :], rects[..., 3, :] - rects[..., 0, :]], axis=-1
    )
    axes_r = edges.reshape(*rects.shape[:2], 2, 2)  # (k, r, 2 axes, 2)
    sep = np.zeros(rects.shape[:2], dtype=bool)
    for a in range(2):
        ax = axes_r[..., a, :]
        pr = np.einsum("krmi,kri->krm", rects, ax)
        pp = np.einsum("ni,kri->krn", poly, ax)
        sep |= (pr.max(-1) <= pp.min(-1)) | (pp.max(-1) <= pr.min(-1))
    e = np.roll(poly, -1, axis=0) - poly
    for n in np.stack([-e[:, 1], e[:, 0]], axis=1):
        if not np.any(n):
            continue
        pr = np.einsum("krmi,i->krm", rects, n)
        pp = poly @ n
        sep |= (pr.max(-1) <= pp.min()) | (pp.max() <= pr.min(-1))
    return ~sep
