"""Exact 3-D overlap of a robot made of boxes with a scene of boxes and meshes.

The straight moves next to a pallet (fork insertion, lifting and lowering, the reverse-out)
leave the forks 63 mm of play in the pockets, less than the sound margins of a grid C-space;
this test decides them exactly: separating axes on the footprints (boxes exact, meshes by
the convex hull of their footprint, conservative) and open height intervals.
"""

from __future__ import annotations

import sys
import threading
from collections import OrderedDict
from collections.abc import Hashable, Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray

from planners.geometry import Box, FloatArray, Solid
from planners.poses import BoolArray

#: Safety distance (m) by which the robot's boxes are grown on their sides (a penetration
#: of 0.1 mm is a contact in the simulator).
EXACT_CLEARANCE_M = 0.002
#: Poses a process answers with the numpy test before the compiled one takes over. Loading
#: numba and the compiled code costs about 0.6 s of CPU once per process; the numpy test
#: costs about 50 us a pose, the compiled one about 1 us: a plan asks a few hundred poses.
NUMPY_POSES = 10_000
#: Batches of more poses than this go to the numpy test solid by solid
#: (``are_free_reference``), smaller ones triple by triple (``are_free_numpy``).
_TRIPLES_MAX_POSES = 512
_numpy_poses = 0
#: Height intervals must overlap by more than this (m) to count.
_Z_EPS = 1e-9
#: A robot box and a solid whose bounding circles are this far apart (m) or more are
#: separated (the circles bound them with a margin far above the round-off).
_BROAD_MARGIN_M = 1e-9
#: Answers a test remembers (then it forgets them all and starts again).
REMEMBER_POSES = 20_000
#: Tests ``kept_box_test`` keeps (least recently used dropped).
KEEP_TESTS = 64
_kept: OrderedDict[Hashable, BoxCollisionTest] = OrderedDict()
_kept_lock = threading.Lock()


def _compiled_wanted(k: int) -> bool:
    """True when the compiled test should answer the next ``k`` poses: numba is already
    loaded in this process, or the numpy test has answered ``NUMPY_POSES`` poses."""
    global _numpy_poses
    if "numba" in sys.modules:
        return True
    _numpy_poses += k
    return _numpy_poses > NUMPY_POSES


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
        self._bounds = None if bounds is None else tuple(float(v) for v in bounds)
        (
            self._corners,
            self._corner_radius,
            self._local,
            self._rz,
            self._radius,
            self._box_centres,
            self._box_radii,
        ) = _robot_tables(robot, float(clearance_m))
        self._shapes, packed, self._padded = _solid_tables(solids)
        verts, starts, z, centres, radii = packed
        self._solids = (verts, starts, z, centres, self._radius + radii)
        self._solid_radii = radii
        # (R * S,) each robot box's radius plus each solid's, box by box
        self._radii_sums = (self._box_radii[:, None] + radii[None, :]).reshape(-1)
        self._pairs = (self._rz[:, None, 0] < z[None, :, 1] - _Z_EPS) & (
            self._rz[:, None, 1] > z[None, :, 0] + _Z_EPS
        )  # (R, S): robot box r and solid j share heights
        self._answers: dict[bytes, bool] = {}

    def are_free(self, poses: FloatArray) -> BoolArray:
        """(k,) bool: which poses (k, 3) are free, remembered per pose (``REMEMBER_POSES``
        answers at most: a plan asks the same poses again). The numpy tests (``are_free_numpy``,
        ``are_free_reference``) answer the first ``NUMPY_POSES`` poses of a process, the
        compiled one (``are_free_compiled``) the rest; all give the same answers."""
        q = np.ascontiguousarray(poses, dtype=float).reshape(-1, 3)
        keys = [row.tobytes() for row in q]
        out = np.empty(q.shape[0], dtype=bool)
        ask = []
        for n, key in enumerate(keys):
            known = self._answers.get(key)
            if known is None:
                ask.append(n)
            else:
                out[n] = known
        if ask:
            fresh = self._decide(q[ask])
            out[ask] = fresh
            if len(self._answers) + len(ask) > REMEMBER_POSES:
                self._answers.clear()
            self._answers.update(zip((keys[n] for n in ask), fresh.tolist(), strict=True))
        return out

    def _decide(self, q: FloatArray) -> BoolArray:
        if _compiled_wanted(q.shape[0]):
            return self.are_free_compiled(q)
        if q.shape[0] > _TRIPLES_MAX_POSES:
            return self.are_free_reference(q)
        return self.are_free_numpy(q)

    def are_free_numpy(self, poses: FloatArray) -> BoolArray:
        """``are_free`` in numpy, every (pose, solid, robot box) triple at once: the compiled
        test's arithmetic, term by term, without its early exits."""
        q = np.asarray(poses, dtype=float).reshape(-1, 3)
        k = q.shape[0]
        x, y = q[:, 0], q[:, 1]
        c, s = np.cos(q[:, 2]), np.sin(q[:, 2])
        free = np.ones(k, dtype=bool)
        if self._bounds is not None:
            b = self._bounds
            # a pose whose corners' circle (and a margin far above the round-off) lies on
            # the floor has every corner on it: the others' corners are placed
            rim = self._corner_radius + _BROAD_MARGIN_M
            edge = np.flatnonzero(
                (x - rim < b[0]) | (x + rim > b[2]) | (y - rim < b[1]) | (y + rim > b[3])
            )
            if edge.size:
                px, py = self._corners[:, 0], self._corners[:, 1]
                ce, se, xe, ye = c[edge, None], s[edge, None], x[edge, None], y[edge, None]
                wx = ce * px - se * py + xe
                wy = se * px + ce * py + ye
                free[edge] = ~((wx < b[0]) | (wx > b[2]) | (wy < b[1]) | (wy > b[3])).any(axis=1)
        _, _, _, centres, reach = self._solids
        near = np.hypot(x[:, None] - centres[None, :, 0], y[:, None] - centres[None, :, 1]) < reach
        near &= free[:, None]
        n_s, n_r = centres.shape[0], self._pairs.shape[0]
        triple = np.flatnonzero(near[:, :, None] & self._pairs.T[None, :, :])  # (i, j, r)
        if triple.size == 0:
            return free
        pose_solid, r = np.divmod(triple, n_r)
        i, j = np.divmod(pose_solid, n_s)
        # a robot box farther from a solid than their two radii (and a margin far above the
        # round-off) cannot overlap it: the triple is separated without its axes (the
        # boxes' centres placed once per pose, the same terms in the same order)
        bcx, bcy = self._box_centres[:, 0], self._box_centres[:, 1]
        at = i * n_r + r
        wx = (c[:, None] * bcx - s[:, None] * bcy + x[:, None]).reshape(-1)[at]
        wy = (s[:, None] * bcx + c[:, None] * bcy + y[:, None]).reshape(-1)[at]
        gap = np.hypot(wx - centres[j, 0], wy - centres[j, 1]) - self._radii_sums[r * n_s + j]
        close = gap < _BROAD_MARGIN_M
        i, j, r = i[close], j[close], r[close]
        if i.size == 0:
            return free
        loc = self._local[r]  # (T, 4, 2)
        ci, si, xi, yi = c[i, None], s[i, None], x[i, None], y[i, None]
        rx = ci * loc[..., 0] - si * loc[..., 1] + xi  # (T, 4)
        ry = si * loc[..., 0] + ci * loc[..., 1] + yi
        px, py, pn, ph = self._padded
        vx, vy, normals, has_normal = px[j], py[j], pn[j], ph[j]  # (T, V), (T, V, 2), (T, V)
        sep = _separated(rx, ry, vx, vy, rx[:, 1] - rx[:, 0], ry[:, 1] - ry[:, 0])
        sep |= _separated(rx, ry, vx, vy, rx[:, 3] - rx[:, 0], ry[:, 3] - ry[:, 0])
        t = np.flatnonzero(~sep)  # then the solids' edge normals, all at once
        if t.size:
            sep[t] = _separated_on_normals(rx[t], ry[t], vx[t], vy[t], normals[t], has_normal[t])
        hit = np.zeros(k, dtype=bool)
        hit[i[~sep]] = True
        return free & ~hit

    def are_free_compiled(self, poses: FloatArray) -> BoolArray:
        """``are_free`` compiled (``planners.box_overlap``, numba; imported on first use)."""
        from planners.box_overlap import free_poses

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


def _robot_tables(robot: Sequence[Box], clearance_m: float) -> tuple[Any, ...]:
    """A robot's tables for ``BoxCollisionTest``, kept per robot (its boxes, by value) and
    clearance (the tests of a plan share a few robots): the ungrown
    corners (4R, 2) and their largest radius, the grown footprints (R, 4, 2), the height
    intervals (R, 2), the grown corners' largest radius, each grown box's centre (R, 2)
    and the radius of its corners about it (R,); the tests only read them."""
    key = (tuple(robot), clearance_m)
    with _kept_lock:
        known = _robots.get(key)
    if known is not None:
        return known
    corners = np.vstack([b.footprint() for b in robot])  # (4R, 2), ungrown
    corner_radius = float(np.hypot(corners[:, 0], corners[:, 1]).max())
    local = np.stack([_grown_footprint(b, clearance_m) for b in robot])  # (R, 4, 2)
    rz = np.array([(b.z_min_m, b.z_max_m) for b in robot])
    radius = float(np.hypot(local[..., 0], local[..., 1]).max())
    # each grown box's centre (robot frame) and the radius of its corners about it
    box_centres = local.mean(axis=1)  # (R, 2)
    box_radii = np.hypot(*(local - box_centres[:, None, :]).transpose(2, 0, 1)).max(axis=1)
    tables = (corners, corner_radius, local, rz, radius, box_centres, box_radii)
    with _kept_lock:
        _robots[key] = tables
        while len(_robots) > KEEP_TESTS:
            _robots.popitem(last=False)
    return tables


#: ``_robot_tables`` by robot and clearance (least recently added dropped beyond
#: ``KEEP_TESTS``).
_robots: OrderedDict[Hashable, tuple[Any, ...]] = OrderedDict()


#: Grown footprints by (centre, size, yaw, clearance): a plan builds tests of the same
#: truck's boxes many times (``_grown_footprint``).
_GROWN: dict[tuple[object, ...], FloatArray] = {}
_GROWN_MAX = 10_000


def _grown_footprint(box: Box, clearance_m: float) -> FloatArray:
    """(4, 2) footprint of ``box`` grown by ``clearance_m`` on its sides (read-only)."""
    key = (box.center_m, box.size_m, box.yaw_rad, clearance_m)
    corners = _GROWN.get(key)
    if corners is None:
        c = clearance_m
        size = (box.size_m[0] + 2 * c, box.size_m[1] + 2 * c, box.size_m[2])
        corners = Box(box.center_m, size, box.yaw_rad).footprint()
        corners.flags.writeable = False
        if len(_GROWN) >= _GROWN_MAX:
            _GROWN.clear()
        _GROWN[key] = corners
    return corners


def kept_box_test(
    robot: Sequence[Box],
    solids: Sequence[Solid],
    clearance_m: float = EXACT_CLEARANCE_M,
    bounds: Sequence[float] | None = None,
) -> BoxCollisionTest:
    """``BoxCollisionTest(robot, solids, clearance_m, bounds)``, the same test (and its
    remembered answers) for the same robot among the same solids: a second plan of a scene
    asks the same poses (kept in memory, ``KEEP_TESTS`` at most). Keyed by the solids
    themselves (boxes compare by value, meshes by identity; the key holds them), or by
    their content hash when one does not hash."""
    key = _value_key(
        "box_test",
        tuple(robot),
        tuple(solids),
        float(clearance_m),
        None if bounds is None else tuple(float(v) for v in bounds),
    )
    with _kept_lock:
        test = _kept.get(key)
        if test is not None:
            _kept.move_to_end(key)
            return test
    test = BoxCollisionTest(robot, solids, clearance_m, bounds)
    with _kept_lock:
        _kept[key] = test
        while len(_kept) > KEEP_TESTS:
            _kept.popitem(last=False)
    return test


def _solid_tables(solids: Sequence[Solid]) -> tuple[Any, ...]:
    """The solids' footprints (polygon, z0, z1, centre, radius), packed (``pack_solids``
    with a robot radius of 0) and padded (``_padded_polygons``), kept for the same solids
    (the tests of one scene share them)."""

    def compute() -> tuple[Any, ...]:
        shapes = [_solid_shape(s) for s in solids]
        packed = pack_solids(shapes, 0.0)
        return shapes, packed, _padded_polygons(packed[0], packed[1])

    key = _value_key("box_solids", tuple(solids))
    with _kept_lock:
        tables = _tables.get(key)
        if tables is not None:
            _tables.move_to_end(key)
            return tables
    tables = compute()
    with _kept_lock:
        _tables[key] = tables
        while len(_tables) > KEEP_TESTS:
            _tables.popitem(last=False)
    return tables


def _solid_shape(s: Solid) -> tuple[FloatArray, float, float, FloatArray, float]:
    """A solid's footprint (polygon (n, 2), z0, z1, centre (2,), radius), m; a box's kept
    in ``_SHAPES`` (read-only arrays: the scenes of a plan share most of their boxes)."""
    known = _SHAPES.get(s) if isinstance(s, Box) else None
    if known is not None:
        return known
    poly = s.footprint() if isinstance(s, Box) else convex_hull(s.vertices_m[:, :2])
    centre = poly.mean(axis=0)
    radius = float(np.hypot(*(poly - centre).T).max())
    shape = (poly, float(s.z_min_m), float(s.z_max_m), centre, radius)
    if isinstance(s, Box):
        poly.flags.writeable = False
        centre.flags.writeable = False
        if len(_SHAPES) >= _GROWN_MAX:
            _SHAPES.clear()
        _SHAPES[s] = shape
    return shape


#: ``_solid_shape`` of boxes, by the box (its value).
_SHAPES: dict[Box, tuple[FloatArray, float, float, FloatArray, float]] = {}


#: The solids' tables of ``_solid_tables`` (least recently used dropped beyond
#: ``KEEP_TESTS``): the tests of one scene share them.
_tables: OrderedDict[Hashable, tuple[Any, ...]] = OrderedDict()


def _value_key(*parts: Any) -> Hashable:
    """``parts`` as a dictionary key when they hash (a tuple of numbers, strings and
    frozen solids), else their ``planners.cache.content_key``."""
    try:
        hash(parts)
    except TypeError:
        from planners.cache import content_key

        return content_key(*(list(p) if isinstance(p, tuple) else p for p in parts))
    return parts


def pack_solids(
    shapes: Sequence[tuple[FloatArray, float, float, FloatArray, float]], robot_radius: float
) -> tuple[Any, ...]:
    """The solids (polygon (n, 2), z0, z1, centre (2,), radius) as flat arrays for the
    compiled test: vertices (N, 2), starts (S + 1,), z (S, 2), centres (S, 2), reach (S,)
    (robot radius + solid radius)."""
    n = len(shapes)
    starts = np.zeros(n + 1, dtype=np.int64)
    for k, (poly, *_rest) in enumerate(shapes):
        starts[k + 1] = starts[k] + poly.shape[0]
    verts = np.zeros((int(starts[-1]), 2))
    z = np.zeros((n, 2))
    centres = np.zeros((n, 2))
    reach = np.zeros(n)
    for k, (poly, z0, z1, centre, radius) in enumerate(shapes):
        verts[starts[k] : starts[k + 1]] = poly
        z[k] = (z0, z1)
        centres[k] = centre
        reach[k] = robot_radius + radius
    return verts, starts, z, centres, reach


def _padded_polygons(
    verts: FloatArray, starts: NDArray[np.int64]
) -> tuple[FloatArray, FloatArray, FloatArray, BoolArray]:
    """The packed polygons as (S, V) vertex x and y (padded with each polygon's first
    vertex, which changes no projection's extent), (S, V, 2) edge normals (edge e from
    vertex e to e + 1, not normalised, as the compiled test) and (S, V) bool: a nonzero
    normal of a real edge."""
    counts = np.diff(starts)
    n_s = counts.size
    v_max = int(counts.max()) if n_s else 1
    vx = np.zeros((n_s, v_max))
    vy = np.zeros((n_s, v_max))
    normals = np.zeros((n_s, v_max, 2))
    has = np.zeros((n_s, v_max), dtype=bool)
    for n in np.unique(counts):  # the polygons of n vertices at once
        k = np.flatnonzero(counts == n)
        poly = verts[starts[k][:, None] + np.arange(n)]  # (g, n, 2)
        nxt = np.roll(poly, -1, axis=1)
        vx[k], vy[k] = poly[:, :1, 0], poly[:, :1, 1]
        vx[k, :n], vy[k, :n] = poly[..., 0], poly[..., 1]
        normals[k, :n, 0] = -(nxt[..., 1] - poly[..., 1])
        normals[k, :n, 1] = nxt[..., 0] - poly[..., 0]
        has[k, :n] = (normals[k, :n, 0] != 0.0) | (normals[k, :n, 1] != 0.0)
    return vx, vy, normals, has


def _separated(
    rx: FloatArray, ry: FloatArray, vx: FloatArray, vy: FloatArray, ax: FloatArray, ay: FloatArray
) -> BoolArray:
    """(T,) bool: the projections of rectangles (T, 4 corners) and polygons (T, V) on the
    axes (T,) do not overlap (touching counts as separated)."""
    pr = rx * ax[:, None] + ry * ay[:, None]
    pp = vx * ax[:, None] + vy * ay[:, None]
    r_lo, r_hi = _column_extremes(pr)
    p_lo, p_hi = _column_extremes(pp)
    return (r_hi <= p_lo) | (p_hi <= r_lo)


def _separated_on_normals(
    rx: FloatArray,
    ry: FloatArray,
    vx: FloatArray,
    vy: FloatArray,
    normals: FloatArray,
    has_normal: BoolArray,
) -> BoolArray:
    """(T,) bool: ``_separated`` on some axis among each polygon's edge normals (T, V, 2)
    that ``has_normal`` (T, V) marks: the same projections and comparisons, every edge at
    once."""
    ax, ay = normals[..., 0:1], normals[..., 1:2]  # (T, V, 1)
    pr = rx[:, None, :] * ax + ry[:, None, :] * ay  # (T, V, 4)
    pp = vx[:, None, :] * ax + vy[:, None, :] * ay  # (T, V, V)
    r_lo, r_hi = pr.min(axis=2), pr.max(axis=2)
    p_lo, p_hi = pp.min(axis=2), pp.max(axis=2)
    apart = (r_hi <= p_lo) | (p_hi <= r_lo)
    out: BoolArray = (apart & has_normal).any(axis=1)
    return out


def _column_extremes(a: FloatArray) -> tuple[FloatArray, FloatArray]:
    """(T,) minimum and maximum of the rows of a (T, n) array, column by column (exact:
    the same values as ``min``/``max`` along axis 1, faster for a few columns)."""
    lo = a[:, 0].copy()
    hi = lo.copy()
    for k in range(1, a.shape[1]):
        np.minimum(lo, a[:, k], out=lo)
        np.maximum(hi, a[:, k], out=hi)
    return lo, hi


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
