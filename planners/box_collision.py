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
#: A robot box and a solid whose centres are farther apart than their radii and this (m)
#: are separated by the squared distances alone (far above their round-off).
_FAR_MARGIN_M = 1e-6
#: Answers a test remembers (then it forgets them all and starts again).
REMEMBER_POSES = 20_000
#: A pose (x, y, yaw float64) as one opaque item: its bytes key the remembered answers.
_POSE_BYTES = np.dtype((np.void, 24))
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
        self._init_triple_tables(centres)
        self._answers: dict[bytes, bool] = {}

    def _init_triple_tables(self, centres: FloatArray) -> None:
        """The tables of ``_placed``, ``_close_triples`` and ``_separated_triples``: the
        grown boxes' corners 0-3 and centres, x and y (5 R,), corner by corner; the robot
        boxes sharing each solid's heights listed solid by solid (entries from
        ``_pair_starts`` (S,), ``_pair_counts`` (S,) long): their rows in a pose's block of
        ``_placed`` (the centres'), their solids, the solids' centres (E, 2), the radii
        sums (E,) and those grown by ``_FAR_MARGIN_M`` and squared (E,);
        the rows back from a centre to corners 0-3 (4, 1); the solids' polygons (S, 4, V)
        (vertex x, vertex y, edge normal x, edge normal y) with ``_has_normal`` (S, V)."""
        n_r, n_s = self._pairs.shape
        points = np.concatenate([self._local, self._box_centres[:, None, :]], axis=1)
        self._placed_x = np.ascontiguousarray(points[..., 0].T).reshape(-1)  # (5 R,)
        self._placed_y = np.ascontiguousarray(points[..., 1].T).reshape(-1)
        self._pair_solids, boxes = np.nonzero(self._pairs.T)
        self._pair_counts = np.bincount(self._pair_solids, minlength=n_s)
        self._pair_starts = np.cumsum(self._pair_counts) - self._pair_counts
        self._pair_rows = 4 * n_r + boxes
        self._pair_centres = np.ascontiguousarray(centres[self._pair_solids])
        self._pair_radii = self._radii_sums[boxes * n_s + self._pair_solids]
        self._pair_far2 = (self._pair_radii + _FAR_MARGIN_M) ** 2
        self._corner_rows = (4 - np.arange(4))[:, None] * n_r
        px, py, pn, self._has_normal = self._padded
        self._polygons = np.stack([px, py, pn[..., 0], pn[..., 1]], axis=1)  # (S, 4, V)

    def are_free(self, poses: FloatArray) -> BoolArray:
        """(k,) bool: which poses (k, 3) are free, remembered per pose (``REMEMBER_POSES``
        answers at most: a plan asks the same poses again). The numpy tests (``are_free_numpy``,
        ``are_free_reference``) answer the first ``NUMPY_POSES`` poses of a process, the
        compiled one (``are_free_compiled``) the rest; all give the same answers."""
        q = np.ascontiguousarray(poses, dtype=float).reshape(-1, 3)
        keys: list[Any] = q.view(_POSE_BYTES).reshape(-1).tolist()  # each row's bytes
        answers = [self._answers.get(key) for key in keys]
        ask = [n for n, known in enumerate(answers) if known is None]
        if ask:
            fresh = self._decide(q if len(ask) == len(keys) else q[ask]).tolist()
            if len(self._answers) + len(ask) > REMEMBER_POSES:
                self._answers.clear()
            for n, free in zip(ask, fresh, strict=True):
                answers[n] = free
                self._answers[keys[n]] = free
        return np.array(answers, dtype=bool).reshape(-1)

    def _decide(self, q: FloatArray) -> BoolArray:
        if _compiled_wanted(q.shape[0]):
            return self.are_free_compiled(q)
        if q.shape[0] > _TRIPLES_MAX_POSES:
            return self.are_free_reference(q)
        return self.are_free_numpy(q)

    def are_free_numpy(self, poses: FloatArray) -> BoolArray:
        """``are_free`` in numpy, every (pose, solid, robot box) triple at once: the compiled
        test's arithmetic, term by term, without its early exits. The triples are those of
        a pose and a solid whose bounding circles meet (pose on the floor), a robot box
        sharing the solid's heights, and the box's circle meeting the solid's; each is then
        decided on every axis at once (the box's two edges, the solid's edge normals)."""
        q = np.asarray(poses, dtype=float).reshape(-1, 3)
        x, y = q[:, 0], q[:, 1]
        c, s = np.cos(q[:, 2]), np.sin(q[:, 2])
        free = self._on_floor(x, y, c, s)
        placed = self._placed(x, y, c, s)
        at, j = self._close_triples(x, y, free, placed)
        if j.size == 0:
            return free
        overlap = ~self._separated_triples(placed, at, j)
        free[at[overlap] // (5 * self._local.shape[0])] = False
        return free

    def _placed(self, x: FloatArray, y: FloatArray, c: FloatArray, s: FloatArray) -> FloatArray:
        """(k * 5 * R, 2): x and y (m) of the grown robot boxes' corners 0-3 and centres at
        the poses (x, y (k,) m; cos, sin of the yaw (k,)): row ``(i * 5 + m) * R + r`` is
        corner m (the centre for m = 4) of box r at pose i, ``c * px - s * py + x`` and
        ``s * px + c * py + y``."""
        px, py = self._placed_x, self._placed_y  # (5 R,)
        cc, ss = c[:, None], s[:, None]
        out = np.empty((x.shape[0], px.shape[0], 2))
        np.add(cc * px - ss * py, x[:, None], out=out[..., 0])
        np.add(ss * px + cc * py, y[:, None], out=out[..., 1])
        return out.reshape(-1, 2)

    def _on_floor(self, x: FloatArray, y: FloatArray, c: FloatArray, s: FloatArray) -> BoolArray:
        """(k,) bool: the poses (x, y (k,) m; cos, sin of the yaw (k,)) whose robot corners
        (ungrown) all lie on the floor ``bounds`` (every pose when there are none)."""
        free = np.ones(x.shape[0], dtype=bool)
        if self._bounds is None:
            return free
        b = self._bounds
        # a pose whose corners' circle (and a margin far above the round-off) lies on the
        # floor has every corner on it: the others' corners are placed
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
        return free

    def _close_triples(
        self, x: FloatArray, y: FloatArray, free: BoolArray, placed: FloatArray
    ) -> tuple[NDArray[np.intp], NDArray[np.intp]]:
        """The triples (pose i, solid j, robot box r) that may overlap, in (i, j, r) order,
        as the rows of their box centres in ``placed`` (``_placed``; (T,)) and the solids
        j (T,): pose i ``free`` (on the floor) and its bounding circle meeting solid j's,
        box r sharing the solid's heights, and the box's circle meeting the solid's (their
        gap under ``_BROAD_MARGIN_M``). The squared centre distances discard the triples
        far apart first (with a margin of 1 um on the radii, far above their round-off);
        the gaps of the others are the exact test's."""
        _, _, _, centres, reach = self._solids
        near = np.hypot(x[:, None] - centres[None, :, 0], y[:, None] - centres[None, :, 1]) < reach
        near &= free[:, None]
        i, j = np.nonzero(near)
        # each (pose, solid) pair with the boxes sharing the solid's heights (listed solid by
        # solid, entries ``_pair_starts[j]`` on), in (i, j, r) order
        counts = self._pair_counts[j]
        ends = np.cumsum(counts)
        n = int(ends[-1]) if ends.size else 0
        if n == 0:
            return np.zeros(0, dtype=np.intp), np.zeros(0, dtype=np.intp)
        entry = np.repeat(self._pair_starts[j] + counts - ends, counts)
        entry += np.arange(n)
        at = np.repeat(i * self._placed_x.shape[0], counts)
        at += np.take(self._pair_rows, entry)
        d = np.take(placed, at, axis=0)
        d -= np.take(self._pair_centres, entry, axis=0)  # (n, 2): the centres' dx, dy
        sq = d * d
        keep = np.flatnonzero(sq[:, 0] + sq[:, 1] < np.take(self._pair_far2, entry))
        d = np.take(d, keep, axis=0)
        gap = np.hypot(d[:, 0], d[:, 1]) - np.take(self._pair_radii, np.take(entry, keep))
        close = keep[gap < _BROAD_MARGIN_M]
        return at[close], np.take(self._pair_solids, entry[close])

    def _separated_triples(
        self, placed: FloatArray, at: NDArray[np.intp], j: NDArray[np.intp]
    ) -> BoolArray:
        """(T,) bool: robot box r (grown, its centre at row ``at`` (T,) of ``placed``, its
        corners 4 R, 3 R, 2 R and R rows before) separated from solid j's footprint (T,) on
        one of the axes of the separating-axis test (the box's edges 0-1 and 0-3, the
        solid's nonzero edge normals); touching counts as separated. Every projection is
        ``x * ax + y * ay``; the triples run along the last axis of every array (the
        extremes taken across whole rows)."""
        rows = at - self._corner_rows  # (4, T)
        rc = np.take(placed, rows, axis=0).transpose(2, 0, 1)  # (2, 4, T)
        poly = np.take(self._polygons, j, axis=0).transpose(1, 2, 0)  # (4, V, T)
        # (2, A, T) axes: the box's two edges, then the solid's edge normals (x, y, normal
        # x, normal y of the polygon's vertices)
        axes = np.concatenate([rc[:, 1::2] - rc[:, :1], poly[2:]], axis=1)
        points = np.concatenate([rc, poly[:2]], axis=1)  # (2, 4 + V, T)
        proj = points[0, :, None] * axes[0]
        proj += points[1, :, None] * axes[1]  # (4 + V, A, T)
        pr, pp = proj[:4], proj[4:]
        apart = pr.max(axis=0) <= pp.min(axis=0)
        apart |= pp.max(axis=0) <= pr.min(axis=0)
        apart[2:] &= np.take(self._has_normal, j, axis=0).T
        out: BoolArray = apart.any(axis=0)
        return out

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
