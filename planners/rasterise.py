"""Conservative rasterisation of solids (boxes, prisms, meshes) on a ``Grid``, per band.

Rasterisation is conservative for every role: a cell is marked as soon as the solid
overlaps it with positive area (touching an edge does not count). For the robot, the cell
squares can additionally be grown by ``dilate_m`` and the boxes inflated by ``inflate_m``:
that is how the collision test accounts for the discretisation (``planners.collision``).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray
from scipy import ndimage

from planners.geometry import Box, Mesh, rotation_2d
from planners.grid import Band, Grid
from planners.poses import BoolArray, FloatArray

#: Fraction of a cell by which two shapes must overlap to count (positive area, not touching).
_OVERLAP_TOL = 1e-9


@dataclass(frozen=True, eq=False)
class Prism:
    """A vertical prism: a convex polygon ``vertices_m`` (k, 2) extruded over a z-range.

    ``grasp_edges`` lists edge indices e (from vertex e to e + 1) that belong to a grasp zone;
    ``grasp_weight`` scales its weight as for a ``Box``.
    """

    vertices_m: FloatArray
    z_min_m: float = 0.0
    z_max_m: float = 1.0
    name: str = ""
    grasp_edges: tuple[int, ...] = field(default=())
    grasp_weight: float = 1.0

    def __post_init__(self) -> None:
        v = np.asarray(self.vertices_m, dtype=float)
        if v.ndim != 2 or v.shape[1] != 2 or v.shape[0] < 3 or not np.all(np.isfinite(v)):
            raise ValueError(f"vertices_m must be a finite (k >= 3, 2) array, got {v.shape}")
        object.__setattr__(self, "vertices_m", v)

    def placed(self, pose: Sequence[float]) -> Prism:
        """This prism (given in a body frame) moved to the floor pose ``pose`` = (x, y, yaw)."""
        rot = rotation_2d(float(pose[2]))
        offset = np.array([float(pose[0]), float(pose[1])])
        return Prism(
            self.vertices_m @ rot.T + offset,
            self.z_min_m,
            self.z_max_m,
            self.name,
            self.grasp_edges,
            self.grasp_weight,
        )


Shape = Box | Mesh | Prism


# ---------------------------------------------------------------------------------------------
# Polygons of a solid


def z_range(shape: Shape) -> tuple[float, float]:
    """(z_min, z_max) of a solid in metres."""
    return (float(shape.z_min_m), float(shape.z_max_m))


def shape_polygons(shape: Shape, band: Band, inflate_m: float = 0.0) -> list[FloatArray]:
    """Convex polygons (each (k, 2) m) covering the part of ``shape`` inside ``band``.

    A ``Box`` or ``Prism`` gives its footprint when its z-range overlaps the band (a box is
    first inflated by ``inflate_m`` on every side of its footprint). A ``Mesh`` gives its
    triangles that overlap the band, projected on the floor (vertical faces become
    segments); ``rasterise_shape`` fills the enclosed cells, so a closed mesh gives its full
    section (conservatively: holes enclosed in the projection are filled too).
    """
    if not band.overlaps(*z_range(shape)):
        return []
    if isinstance(shape, Box):
        if inflate_m > 0.0:
            hx = 0.5 * shape.size_m[0] + inflate_m
            hy = 0.5 * shape.size_m[1] + inflate_m
            local = np.array([[-hx, -hy], [hx, -hy], [hx, hy], [-hx, hy]])
            return [local @ rotation_2d(shape.yaw_rad).T + np.asarray(shape.center_m[:2])]
        return [shape.footprint()]
    if isinstance(shape, Prism):
        return [shape.vertices_m]
    tri = shape.vertices_m[shape.faces]  # (t, 3, 3)
    zlo, zhi = tri[:, :, 2].min(axis=1), tri[:, :, 2].max(axis=1)
    keep = (zlo < band.z_max_m) & (zhi > band.z_min_m)
    # Triangles lying exactly in a band limit (flat caps) still bound the section.
    keep |= (zlo == zhi) & (zlo >= band.z_min_m) & (zlo <= band.z_max_m)
    return [t[:, :2] for t in tri[keep]]


def grasp_segments(shape: Shape, inflate_m: float = 0.0) -> list[FloatArray]:
    """(2, 2) segments (m) of the grasp faces of a ``Box`` or the grasp edges of a ``Prism``.

    With ``inflate_m`` the segments of a box are those of the inflated box.
    """
    if isinstance(shape, Box):
        if not shape.grasp_faces:
            return []
        big = Box(
            shape.center_m,
            (shape.size_m[0] + 2 * inflate_m, shape.size_m[1] + 2 * inflate_m, shape.size_m[2]),
            shape.yaw_rad,
        )
        return [big.face_segment(f) for f in shape.grasp_faces]
    if isinstance(shape, Prism):
        v = shape.vertices_m
        return [np.stack([v[e % len(v)], v[(e + 1) % len(v)]]) for e in shape.grasp_edges]
    return []


# ---------------------------------------------------------------------------------------------
# Conservative polygon rasterisation


def rasterise_polygons(
    polygons: Iterable[FloatArray],
    grid: Grid,
    *,
    dilate_m: float = 0.0,
    out: BoolArray | None = None,
) -> BoolArray:
    """Conservative rasterisation of convex polygons (or segments) on ``grid``.

    polygons : convex polygons, each (k, 2) metres, k >= 2 (k = 2 is a segment).
    dilate_m : each cell square is grown by this much on every side before the test, which
        rasterises ``polygon ⊕ square(dilate_m)`` (the Minkowski sum with an axis-aligned
        square of half-side dilate_m).
    Returns (nx, ny) bool: True where a polygon overlaps the (grown) cell with positive area
    (for segments: where the segment crosses the open grown cell). Separating-axis test on
    the cell's axes and every edge normal, vectorised over the cells of each bounding box.
    """
    mask = np.zeros(grid.shape, dtype=bool) if out is None else out
    for poly in polygons:
        window = polygon_window(poly, grid, dilate_m=dilate_m)
        if window is not None:
            (i0, j0), sel = window
            mask[i0 : i0 + sel.shape[0], j0 : j0 + sel.shape[1]] |= sel
    return mask


def polygon_window(
    poly: FloatArray, grid: Grid, *, dilate_m: float = 0.0
) -> tuple[tuple[int, int], BoolArray] | None:
    """``rasterise_polygons`` of one convex polygon (k, 2) m within its bounding box:
    ``((i0, j0), cells)`` with ``cells`` (w, h) bool the marked cells from cell (i0, j0) on,
    or None when the bounding box holds no cell of the grid."""
    r = grid.resolution_m
    h = 0.5 * r + float(dilate_m)
    tol = _OVERLAP_TOL * r
    x0, y0 = grid.origin_m
    nx, ny = grid.shape
    p = np.asarray(poly, dtype=float)
    # a few vertices: plain floats (the same values as numpy's, without its per-call cost)
    xs, ys = p[:, 0].tolist(), p[:, 1].tolist()
    lo_x, hi_x, lo_y, hi_y = min(xs), max(xs), min(ys), max(ys)
    # cells whose grown square overlaps the bounding box by more than tol
    i0 = max(0, math.floor((lo_x - h - x0) / r - 0.5) + 1)
    i1 = min(nx - 1, math.ceil((hi_x + h - x0) / r - 0.5) - 1)
    j0 = max(0, math.floor((lo_y - h - y0) / r - 0.5) + 1)
    j1 = min(ny - 1, math.ceil((hi_y + h - y0) / r - 0.5) - 1)
    if i1 < i0 or j1 < j0:
        return None
    cx = x0 + (np.arange(i0, i1 + 1) + 0.5) * r
    cy = y0 + (np.arange(j0, j1 + 1) + 0.5) * r
    # the bounding box's test, a row and a column at a time
    in_x = ((cx + h - lo_x) > tol) & ((hi_x - (cx - h)) > tol)
    in_y = ((cy + h - lo_y) > tol) & ((hi_y - (cy - h)) > tol)
    sel = in_x[:, None] & in_y[None, :]
    k = len(xs)
    for v in range(1 if k == 2 else k):
        ex, ey = xs[(v + 1) % k] - xs[v], ys[(v + 1) % k] - ys[v]
        if ex == 0.0 or ey == 0.0:
            # an axis-aligned edge's normal is exactly (0, ±1) or (±1, 0): its test is the
            # bounding box's on that axis, term for term (the same values and comparisons)
            continue
        n = np.array([-ey, ex])
        norm = math.hypot(n[0], n[1])
        if norm <= 1e-15:
            continue
        n = n / norm
        proj = p @ n
        pmin, pmax = proj.min(), proj.max()
        c = cx[:, None] * n[0] + cy[None, :] * n[1]
        ext = h * (abs(n[0]) + abs(n[1]))
        sel &= ((c + ext - pmin) > tol) & ((pmax - (c - ext)) > tol)
    return (i0, j0), sel


def rasterise_convex_batch(
    polygons: NDArray[np.floating],
    grid: Grid,
    *,
    dilate_m: float = 0.0,
    windows: tuple[NDArray[np.int64], tuple[int, int]] | None = None,
) -> BoolArray:
    """Conservative rasterisation of many convex polygons at once (column scanlines).

    polygons : (B, k, 2) metres, convex, vertices in order (repeat a vertex to pad; k = 2
        gives segments). dilate_m : cells grown by this on every side (as in
        ``rasterise_polygons``, whose result this equals).
    windows : optional ((B, 2) int first cell (i0, j0) of each polygon's window, (w, h)):
        only the cells [i0, i0 + w) x [j0, j0 + h) of the grid are evaluated per polygon.
    Returns (B, nx, ny) bool, or (B, w, h) with ``windows``. For each column strip of cells
    the y-range of the polygon clipped to the strip is the range of its vertices inside the
    strip and of its edges' crossings of the strip's two sides (exact for convex polygons); a
    cell is marked when that range overlaps the cell's rows by more than the tolerance and
    the polygon reaches into the strip. Vectorised over polygons and columns.
    """
    reach, lo, hi, ya, yb, tol = _strip_extents(polygons, grid, dilate_m, windows)
    return (
        reach[:, :, None]
        & (hi[:, :, None] > ya[:, None, :] + tol)
        & (lo[:, :, None] < yb[:, None, :] - tol)
    )


def convex_batch_columns(
    polygons: NDArray[np.floating],
    grid: Grid,
    *,
    dilate_m: float = 0.0,
    windows: tuple[NDArray[np.int64], tuple[int, int]],
) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """``rasterise_convex_batch`` as row intervals: the cells of a convex polygon in a column
    are consecutive. Returns ``(start, stop)``, each (B, w) int64: the marked cells of
    polygon b in window column i (grid column ``i0 + i``) are the grid cells
    ``(i0 + i, n)`` with ``start <= n < stop`` (none when ``stop <= start``), the same cells
    as the mask, found by a search over the rows' bounds (the same floating values).
    """
    reach, lo, hi, _, _, tol = _strip_extents(polygons, grid, dilate_m, windows)
    first = np.asarray(windows[0], dtype=np.int64).reshape(-1, 2)
    h = int(windows[1][1])
    r = grid.resolution_m
    d = float(dilate_m)
    y0 = grid.origin_m[1]
    n0 = int(first[:, 1].min(initial=0))
    rows = np.arange(n0, int(first[:, 1].max(initial=0)) + h)
    ya = np.asarray(y0 + rows * r - d, dtype=float)  # as _strip_extents: non-decreasing
    yb = ya + (r + 2 * d)
    # hi > ya[n] + tol for n < stop; lo < yb[n] - tol for n >= start (both monotone in n)
    stop = np.searchsorted(ya + tol, hi, side="left") + n0
    start = np.searchsorted(yb - tol, lo, side="right") + n0
    start = np.maximum(start, first[:, 1:])
    stop = np.minimum(stop, first[:, 1:] + h)
    stop = np.where(reach, stop, start)
    return start.astype(np.int64), stop.astype(np.int64)


def _strip_extents(
    polygons: NDArray[np.floating],
    grid: Grid,
    dilate_m: float,
    windows: tuple[NDArray[np.int64], tuple[int, int]] | None,
) -> tuple[BoolArray, FloatArray, FloatArray, FloatArray, FloatArray, float]:
    """Per polygon and column strip of ``rasterise_convex_batch``: whether the polygon
    reaches into the strip, the y-range (lo, hi) of the polygon clipped to it (B, w), the
    rows' grown bottoms and tops (B, h) and the tolerance (m)."""
    poly = np.asarray(polygons, dtype=float)
    B, k = poly.shape[:2]
    r = grid.resolution_m
    d = float(dilate_m)
    tol = _OVERLAP_TOL * r
    x0, y0 = grid.origin_m
    if windows is None:
        first = np.zeros((B, 2), dtype=np.int64)
        nx, ny = grid.shape
    else:
        first = np.asarray(windows[0], dtype=np.int64).reshape(B, 2)
        nx, ny = windows[1]
    # (B, ny) row bottoms and tops; the strips' sides column by column, (2 nx, B): the
    # left sides, then the right ones. Every per-polygon value below is a row broadcast
    # along the (long, contiguous) polygon axis
    ya: FloatArray = np.asarray(y0 + (first[:, 1:] + np.arange(ny)) * r - d, dtype=float)
    yb: FloatArray = ya + (r + 2 * d)
    sides = np.empty((2 * nx, B))
    xa_t, xb_t = sides[:nx], sides[nx:]
    xa_t[...] = x0 + (first[:, 0] + np.arange(nx)[:, None]) * r - d
    np.add(xa_t, r + 2 * d, out=xb_t)
    px, py = np.ascontiguousarray(poly[..., 0].T), np.ascontiguousarray(poly[..., 1].T)  # (k, B)
    qx, qy = np.roll(px, -1, axis=0), np.roll(py, -1, axis=0)
    if k == 2:
        qx[1], qy[1] = px[1], py[1]  # one edge, the second degenerate
    dxe = qx - px
    vertical = dxe == 0.0
    # a vertical edge's inverse and slope are NaN: its t compares false, so it never counts
    # as crossing a line (its own test below takes it where it lies on the line)
    inv = np.where(vertical, np.nan, 1.0 / np.where(vertical, 1.0, dxe))
    slope = (qy - py) * inv

    # the extremes over the edges' crossings of both sides of each strip and the vertices
    # inside it, taken as they come (min / max are exact): per side (2 nx, B), then per
    # strip the smaller and the larger of its two sides'
    lo2 = np.full(sides.shape, np.inf)
    hi2 = np.full(sides.shape, -np.inf)
    dd, t, at = (np.empty(sides.shape) for _ in range(3))
    on, on2 = np.empty(sides.shape, dtype=bool), np.empty(sides.shape, dtype=bool)
    for e in range(k):
        np.subtract(sides, px[e], out=dd)
        np.multiply(dd, inv[e], out=t)
        np.greater_equal(t, 0.0, out=on)
        np.less_equal(t, 1.0, out=on2)
        on &= on2  # the crossings
        np.multiply(dd, slope[e], out=at)
        at += py[e]
        np.fmin(lo2, at, out=lo2, where=on)
        np.fmax(hi2, at, out=hi2, where=on)
        rows = np.flatnonzero(vertical[e])  # the polygons whose edge e is vertical
        if rows.size:
            vert = np.abs(dd[:, rows]) <= 1e-12
            if vert.any():
                a_e, b_e = py[e, rows], qy[e, rows]
                low = np.where(vert, np.minimum(a_e, b_e), np.inf)
                high = np.where(vert, np.maximum(a_e, b_e), -np.inf)
                lo2[:, rows] = np.minimum(lo2[:, rows], low)
                hi2[:, rows] = np.maximum(hi2[:, rows], high)
    lo, hi = np.minimum(lo2[:nx], lo2[nx:]), np.maximum(hi2[:nx], hi2[nx:])
    ins, ins2 = on[:nx], on2[:nx]
    for e in range(k):  # the vertices inside each strip
        np.greater_equal(px[e], xa_t, out=ins)
        np.less_equal(px[e], xb_t, out=ins2)
        ins &= ins2
        np.fmin(lo, py[e], out=lo, where=ins)
        np.fmax(hi, py[e], out=hi, where=ins)
    reach_t = (px.max(axis=0) > xa_t + tol) & (px.min(axis=0) < xb_t - tol)
    reach, lo, hi = (np.ascontiguousarray(v.T) for v in (reach_t, lo, hi))
    return reach, lo, hi, ya, yb, tol


def rasterise_shape(
    shape: Shape, grid: Grid, band: Band, *, dilate_m: float = 0.0, inflate_m: float = 0.0
) -> BoolArray:
    """(nx, ny) bool cells of ``shape`` inside ``band`` (conservative; meshes hole-filled)."""
    polys = shape_polygons(shape, band, inflate_m)
    mask = rasterise_polygons(polys, grid, dilate_m=dilate_m)
    if isinstance(shape, Mesh) and mask.any():
        mask = ndimage.binary_fill_holes(mask)
    return mask


def outside_polygon(polygon: FloatArray, grid: Grid) -> BoolArray:
    """(nx, ny) bool: cells not entirely inside the convex ``polygon`` (k, 2) m, CCW or CW."""
    p = np.asarray(polygon, dtype=float)
    r = grid.resolution_m
    xs = grid.origin_m[0] + np.arange(grid.shape[0] + 1) * r  # the cells' corners
    ys = grid.origin_m[1] + np.arange(grid.shape[1] + 1) * r
    area = 0.5 * float(np.sum(p[:, 0] * np.roll(p[:, 1], -1) - np.roll(p[:, 0], -1) * p[:, 1]))
    inside = np.ones((xs.size, ys.size), dtype=bool)
    for a, b in zip(p, np.roll(p, -1, axis=0), strict=False):
        # the edge's cross product at corner (X, Y), (b - a) x ((X, Y) - a), as an outer
        # difference of its two terms; on the inner side (or within 1e-12) of a CCW edge
        cross = ((b[0] - a[0]) * (ys - a[1]))[None, :] - ((b[1] - a[1]) * (xs - a[0]))[:, None]
        inside &= cross >= -1e-12 if area >= 0 else cross <= 1e-12
    corners = inside[:-1, :-1] & inside[1:, :-1] & inside[:-1, 1:] & inside[1:, 1:]
    return ~corners
