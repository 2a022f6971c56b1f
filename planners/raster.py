"""Rasterisation of solids into the bitmaps of the thesis's grasp method (thesis ch. 3-4).

A floor region is a ``Grid``: ``shape = (nx, ny)`` square cells of side ``resolution_m``;
array index ``[i, j]`` is the cell ``[x0 + i r, x0 + (i + 1) r] x [y0 + j r, y0 + (j + 1) r]``
(index i along x, j along y, ``origin_m = (x0, y0)`` the lower-left corner of cell (0, 0)).
A configuration "at cell (i, j)" puts the body's origin at that cell's centre.

The scene is cut into height ``Band`` s (z intervals); a solid takes part in every band its
z-range overlaps (open intervals: solids whose z-ranges only touch are not in contact). For
each band the scene gives

* ``E``  (uint8): 1 on obstacle and movable cells (E* of the thesis);
* ``AE`` (int64): 1 on obstacles and their exterior boundary, ``V_M`` on movable objects and
  their exterior boundary, ``V_FM`` on the preferred grasp cells FM (AE*).

The exterior boundary of a set X is the boundary of its complement: the cells outside X that
touch X in the 8-neighbourhood (so corner contacts count). The contour length ``len(∂X*)``
is the number of cells of X with a 4-neighbour outside X.

Rasterisation is conservative for every role: a cell is marked as soon as the solid
overlaps it with positive area (touching an edge does not count). For the robot, the cell
squares can additionally be grown by ``dilate_m`` and the boxes inflated by ``inflate_m``:
that is how the collision test accounts for the discretisation (``planners.collision``).
Robot bitmaps are always drawn from the transformed polygons, never by rotating a bitmap.
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable, Iterable, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray
from scipy import ndimage

from planners.geometry import Box, FloatArray, Mesh, rotation_2d

BoolArray = NDArray[np.bool_]
IntArray = NDArray[np.int64]

#: Fraction of a cell by which two shapes must overlap to count (positive area, not touching).
_OVERLAP_TOL = 1e-9
#: 8-neighbourhood structuring element.
EIGHT = np.ones((3, 3), dtype=bool)
#: 4-neighbourhood structuring element.
FOUR = ndimage.generate_binary_structure(2, 1)

ROLES = ("obstacle", "movable")


@dataclass(frozen=True)
class Grid:
    """A regular grid on the floor.

    origin_m : (x0, y0) in metres, the lower-left corner of cell (0, 0).
    resolution_m : cell side in metres (> 0).
    shape : (nx, ny) cells; arrays on the grid are indexed ``[i, j]``, i along x, j along y.
    """

    origin_m: tuple[float, float]
    resolution_m: float
    shape: tuple[int, int]

    def __post_init__(self) -> None:
        r = float(self.resolution_m)
        if not math.isfinite(r) or r <= 0.0:
            raise ValueError(f"resolution_m must be a positive finite number, got {r!r}")
        if len(self.shape) != 2 or min(int(s) for s in self.shape) < 1:
            raise ValueError(f"shape must be two positive integers, got {self.shape!r}")
        if not all(math.isfinite(float(v)) for v in self.origin_m):
            raise ValueError(f"origin_m must be finite, got {self.origin_m!r}")
        object.__setattr__(self, "origin_m", (float(self.origin_m[0]), float(self.origin_m[1])))
        object.__setattr__(self, "resolution_m", r)
        object.__setattr__(self, "shape", (int(self.shape[0]), int(self.shape[1])))

    @classmethod
    def covering(
        cls, bounds_m: Sequence[float], resolution_m: float, *, square: bool = False
    ) -> Grid:
        """The grid whose cells cover ``bounds_m = (xmin, ymin, xmax, ymax)`` from its corner.

        With ``square`` the grid has ``N x N`` cells, N covering the longer side.
        """
        xmin, ymin, xmax, ymax = (float(v) for v in bounds_m)
        if not all(math.isfinite(v) for v in (xmin, ymin, xmax, ymax)):
            raise ValueError(f"bounds_m must be finite, got {bounds_m!r}")
        if xmax <= xmin or ymax <= ymin:
            raise ValueError(f"bounds_m must have xmax > xmin and ymax > ymin, got {bounds_m!r}")
        r = float(resolution_m)
        if not math.isfinite(r) or r <= 0.0:
            raise ValueError(f"resolution_m must be a positive finite number, got {r!r}")
        nx = max(1, math.ceil((xmax - xmin) / r - 1e-9))
        ny = max(1, math.ceil((ymax - ymin) / r - 1e-9))
        if square:
            nx = ny = max(nx, ny)
        return cls((xmin, ymin), r, (nx, ny))

    @property
    def bounds_m(self) -> tuple[float, float, float, float]:
        """(xmin, ymin, xmax, ymax) of the grid in metres."""
        x0, y0 = self.origin_m
        r = self.resolution_m
        return (x0, y0, x0 + self.shape[0] * r, y0 + self.shape[1] * r)

    def centres_x(self) -> FloatArray:
        """(nx,) x of the cell centres (m)."""
        return np.asarray(
            self.origin_m[0] + (np.arange(self.shape[0]) + 0.5) * self.resolution_m, dtype=float
        )

    def centres_y(self) -> FloatArray:
        """(ny,) y of the cell centres (m)."""
        return np.asarray(
            self.origin_m[1] + (np.arange(self.shape[1]) + 0.5) * self.resolution_m, dtype=float
        )

    def cell_centre(self, i: float, j: float) -> tuple[float, float]:
        """World (x, y) in metres of the centre of cell (i, j)."""
        r = self.resolution_m
        return (self.origin_m[0] + (i + 0.5) * r, self.origin_m[1] + (j + 0.5) * r)

    def cell_of(self, xy: ArrayLike2) -> IntArray:
        """(k, 2) int indices (i, j) of the cells containing the points ``xy`` (k, 2) in metres.

        The cell containing a point is the one whose centre is nearest (L-inf). Points outside
        the grid get indices outside ``[0, nx) x [0, ny)``.
        """
        p = np.atleast_2d(np.asarray(xy, dtype=float))
        ij = np.floor((p - np.asarray(self.origin_m)) / self.resolution_m)
        return ij.astype(np.int64)


ArrayLike2 = FloatArray | Sequence[Sequence[float]] | Sequence[float]


@dataclass(frozen=True)
class Band:
    """A height band [z_min_m, z_max_m) in metres (infinite ends allowed)."""

    z_min_m: float
    z_max_m: float
    name: str = ""

    def __post_init__(self) -> None:
        if not self.z_max_m > self.z_min_m:
            raise ValueError(f"band needs z_max_m > z_min_m, got {self.z_min_m}, {self.z_max_m}")

    def overlaps(self, z_min_m: float, z_max_m: float) -> bool:
        """True when the open z-range (z_min_m, z_max_m) overlaps this band."""
        return z_min_m < self.z_max_m and z_max_m > self.z_min_m


ALL_HEIGHTS = (Band(-math.inf, math.inf, "all"),)


def bands_from_breaks(breaks_m: Sequence[float], names: Sequence[str] = ()) -> tuple[Band, ...]:
    """Bands that partition the z axis at the increasing heights ``breaks_m`` (m).

    ``k`` breaks give ``k + 1`` bands, from -inf to +inf. A partition is what makes the band
    test sound: two solids whose z-ranges overlap share at least one band.
    """
    b = [float(v) for v in breaks_m]
    if any(not math.isfinite(v) for v in b) or any(
        b2 <= b1 for b1, b2 in zip(b, b[1:], strict=False)
    ):
        raise ValueError(f"breaks_m must be finite and strictly increasing, got {breaks_m!r}")
    edges = [-math.inf, *b, math.inf]
    labels = list(names) if names else [f"band{k}" for k in range(len(edges) - 1)]
    if len(labels) != len(edges) - 1:
        raise ValueError(f"names needs {len(edges) - 1} entries, got {len(labels)}")
    return tuple(Band(lo, hi, n) for lo, hi, n in zip(edges[:-1], edges[1:], labels, strict=False))


@dataclass(frozen=True, eq=False)
class Prism:
    """A vertical prism: a convex polygon ``vertices_m`` (k, 2) extruded over a z-range.

    ``grasp_edges`` lists edge indices e (from vertex e to e + 1) that belong to a grasp zone.
    """

    vertices_m: FloatArray
    z_min_m: float = 0.0
    z_max_m: float = 1.0
    name: str = ""
    grasp_edges: tuple[int, ...] = field(default=())

    def __post_init__(self) -> None:
        v = np.asarray(self.vertices_m, dtype=float)
        if v.ndim != 2 or v.shape[1] != 2 or v.shape[0] < 3 or not np.all(np.isfinite(v)):
            raise ValueError(f"vertices_m must be a finite (k >= 3, 2) array, got {v.shape}")
        object.__setattr__(self, "vertices_m", v)


Shape = Box | Mesh | Prism


def _check_role(role: str) -> str:
    if role not in ROLES:
        raise ValueError(f"role must be one of {ROLES}, got {role!r}")
    return role


@dataclass(frozen=True, eq=False)
class SceneSolid:
    """One solid of the scene with its role: ``"obstacle"`` (B) or ``"movable"`` (M).

    ``grasp_segments_m`` are (2, 2) segments in world metres marking preferred grasp zones FM
    (the exterior-boundary cells of the movable object next to them get ``V_FM``); for a
    ``Box`` its ``grasp_faces`` add to them. ``grasp_bands`` restricts FM to the bands with
    those names (empty: every band the solid is in).
    """

    shape: Shape
    role: str = "obstacle"
    grasp_segments_m: tuple[FloatArray, ...] = ()
    grasp_bands: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        _check_role(self.role)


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
    r = grid.resolution_m
    h = 0.5 * r + float(dilate_m)
    tol = _OVERLAP_TOL * r
    x0, y0 = grid.origin_m
    nx, ny = grid.shape
    for poly in polygons:
        p = np.asarray(poly, dtype=float)
        lo, hi = p.min(axis=0), p.max(axis=0)
        # cells whose grown square overlaps the bounding box by more than tol
        i0 = max(0, math.floor((lo[0] - h - x0) / r - 0.5) + 1)
        i1 = min(nx - 1, math.ceil((hi[0] + h - x0) / r - 0.5) - 1)
        j0 = max(0, math.floor((lo[1] - h - y0) / r - 0.5) + 1)
        j1 = min(ny - 1, math.ceil((hi[1] + h - y0) / r - 0.5) - 1)
        if i1 < i0 or j1 < j0:
            continue
        cx = x0 + (np.arange(i0, i1 + 1) + 0.5) * r
        cy = y0 + (np.arange(j0, j1 + 1) + 0.5) * r
        sel = ((cx[:, None] + h - lo[0]) > tol) & ((hi[0] - (cx[:, None] - h)) > tol)
        sel = sel & ((cy[None, :] + h - lo[1]) > tol) & ((hi[1] - (cy[None, :] - h)) > tol)
        edges = np.roll(p, -1, axis=0) - p
        if len(p) == 2:
            edges = edges[:1]
        for e in edges:
            n = np.array([-e[1], e[0]])
            norm = math.hypot(n[0], n[1])
            if norm <= 1e-15:
                continue
            n = n / norm
            proj = p @ n
            pmin, pmax = proj.min(), proj.max()
            c = cx[:, None] * n[0] + cy[None, :] * n[1]
            ext = h * (abs(n[0]) + abs(n[1]))
            sel &= ((c + ext - pmin) > tol) & ((pmax - (c - ext)) > tol)
        mask[i0 : i1 + 1, j0 : j1 + 1] |= sel
    return mask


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
    # (B, nx) strip left and right sides, (B, ny) row bottoms and tops
    xa: FloatArray = np.asarray(x0 + (first[:, :1] + np.arange(nx)) * r - d, dtype=float)
    xb: FloatArray = xa + (r + 2 * d)
    ya: FloatArray = np.asarray(y0 + (first[:, 1:] + np.arange(ny)) * r - d, dtype=float)
    yb: FloatArray = ya + (r + 2 * d)
    px, py = poly[..., 0], poly[..., 1]  # (B, k)
    qx, qy = np.roll(px, -1, axis=1), np.roll(py, -1, axis=1)
    if k == 2:
        qx, qy = qx.copy(), qy.copy()
        qx[:, 1], qy[:, 1] = px[:, 1], py[:, 1]  # one edge, the second degenerate
    ax, ay, bx, by = (v[..., None] for v in (px, py, qx, qy))  # (B, k, 1)
    dxe = bx - ax
    vertical = dxe == 0.0
    with np.errstate(divide="ignore"):
        inv = np.where(vertical, 0.0, 1.0 / np.where(vertical, 1.0, dxe))
    slope = (by - ay) * inv

    def crossing(lines: FloatArray) -> tuple[FloatArray, FloatArray]:
        X = lines[:, None, :]  # (B, 1, L)
        t = (X - ax) * inv
        yi = ay + (X - ax) * slope
        ok = (t >= 0.0) & (t <= 1.0) & ~vertical
        lo = np.where(ok, yi, np.inf).min(axis=1)
        hi = np.where(ok, yi, -np.inf).max(axis=1)
        vert = vertical & (np.abs(X - ax) <= 1e-12)
        lo = np.minimum(lo, np.where(vert, np.minimum(ay, by), np.inf).min(axis=1))
        hi = np.maximum(hi, np.where(vert, np.maximum(ay, by), -np.inf).max(axis=1))
        return lo, hi  # (B, L)

    lo_a, hi_a = crossing(xa)
    lo_b, hi_b = crossing(xb)
    inside = (px[:, :, None] >= xa[:, None, :]) & (px[:, :, None] <= xb[:, None, :])
    lo_v = np.where(inside, py[:, :, None], np.inf).min(axis=1)
    hi_v = np.where(inside, py[:, :, None], -np.inf).max(axis=1)
    lo = np.minimum(np.minimum(lo_a, lo_b), lo_v)  # (B, nx)
    hi = np.maximum(np.maximum(hi_a, hi_b), hi_v)
    reach = (px.max(axis=1)[:, None] > xa + tol) & (px.min(axis=1)[:, None] < xb - tol)
    return (
        reach[:, :, None]
        & (hi[:, :, None] > ya[:, None, :] + tol)
        & (lo[:, :, None] < yb[:, None, :] - tol)
    )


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
    xs = grid.origin_m[0] + np.arange(grid.shape[0] + 1) * r
    ys = grid.origin_m[1] + np.arange(grid.shape[1] + 1) * r
    X, Y = np.meshgrid(xs, ys, indexing="ij")
    area = 0.5 * float(np.sum(p[:, 0] * np.roll(p[:, 1], -1) - np.roll(p[:, 0], -1) * p[:, 1]))
    sign = 1.0 if area >= 0 else -1.0
    inside = np.ones(X.shape, dtype=bool)
    for a, b in zip(p, np.roll(p, -1, axis=0), strict=False):
        cross = (b[0] - a[0]) * (Y - a[1]) - (b[1] - a[1]) * (X - a[0])
        inside &= sign * cross >= -1e-12
    corners = inside[:-1, :-1] & inside[1:, :-1] & inside[:-1, 1:] & inside[1:, 1:]
    return ~corners


# ---------------------------------------------------------------------------------------------
# Boundaries and contour lengths


def exterior_boundary(mask: BoolArray) -> BoolArray:
    """Exterior boundary ∂ᵉX of a bitmap: cells outside X with an 8-neighbour in X.

    mask : (nx, ny) bool. Returns (nx, ny) bool (one cell thick).
    """
    m = np.asarray(mask, dtype=bool)
    return ndimage.binary_dilation(m, structure=EIGHT) & ~m


def contour_length(mask: BoolArray) -> int:
    """``len(∂X*)``: the number of cells of X with a 4-neighbour outside X (or off the array)."""
    m = np.asarray(mask, dtype=bool)
    if not m.any():
        return 0
    inner = ndimage.binary_erosion(m, structure=FOUR, border_value=0)
    return int(np.count_nonzero(m & ~inner))


# ---------------------------------------------------------------------------------------------
# Scene bitmaps


@dataclass(frozen=True)
class SceneWeights:
    """Weights of the augmented environment AE (thesis eq. 3.18).

    v_movable : V_M, on movable objects and their exterior boundary (thesis: 2).
    v_grasp : V_FM on the preferred grasp cells FM; None = ``ceil(k * length)`` with ``k``
        below and the length given by ``grasp_length``.
    grasp_length : ``"movable"`` (default): the exterior boundary ∂ᵉM* of the movable objects
        (thesis eq. 3.18 and §3.3: ``V_FM = k2 · length(∂ᵉM)``), which keeps the values (and
        so the FFT round-off) small; ``"augmented"``: the contour of the whole augmented
        environment AE* (algorithms 4.2-4.4, line 8: ``V_FM = length(∂AE*) · k``).
    k : the grasp factor (> 1).
    Lengths are numbers of cells, summed over the bands.
    """

    v_movable: int = 2
    v_grasp: int | None = None
    k: float = 2.0
    grasp_length: str = "movable"

    def __post_init__(self) -> None:
        if self.v_movable < 1:
            raise ValueError(f"v_movable must be >= 1, got {self.v_movable}")
        if self.v_grasp is not None and self.v_grasp < 1:
            raise ValueError(f"v_grasp must be >= 1, got {self.v_grasp}")
        if not self.k > 1.0:
            raise ValueError(f"k must be > 1, got {self.k}")
        if self.grasp_length not in ("movable", "augmented"):
            raise ValueError(
                f"grasp_length must be 'movable' or 'augmented', got {self.grasp_length!r}"
            )


#: The thesis's default weights (immutable, shared).
DEFAULT_WEIGHTS = SceneWeights()


@dataclass(frozen=True, eq=False)
class SceneBitmaps:
    """The scene on a grid, per height band.

    grid : the grid.
    bands : the height bands, length nb.
    e : (nb, nx, ny) uint8, E* (1 on obstacles, movable objects and, with ``border``, the
        grid's one-cell border).
    ae : (nb, nx, ny) int64, AE*.
    movable : (nb, nx, ny) bool, the cells of movable objects.
    fm : (nb, nx, ny) bool, the preferred grasp cells FM.
    v_grasp : the V_FM used.
    """

    grid: Grid
    bands: tuple[Band, ...]
    e: NDArray[np.uint8]
    ae: IntArray
    movable: BoolArray
    fm: BoolArray
    v_grasp: int


def rasterise_scene(
    solids: Sequence[SceneSolid],
    grid: Grid,
    bands: Sequence[Band] = ALL_HEIGHTS,
    *,
    weights: SceneWeights = DEFAULT_WEIGHTS,
    border: bool = True,
    floor_polygon_m: FloatArray | None = None,
    max_bytes: float = 2e9,
) -> SceneBitmaps:
    """E*, AE*, movable and FM bitmaps of ``solids`` on ``grid`` for each band.

    border : mark the grid's outer ring of cells as obstacle, so that the robot may not leave
        the grid (thesis §4.7: a '1' on every border element of E*; it also makes circular
        FFT correlation equal to the zero-padded one for connected robots).
    floor_polygon_m : optional convex (k, 2) polygon of the floor in grid coordinates; cells
        not entirely on the floor are obstacles.
    An empty scene is allowed (only the border, if any). A grid whose bitmaps would exceed
    ``max_bytes`` is refused before allocating.
    """
    if not bands:
        raise ValueError("bands is empty")
    nb = len(bands)
    need = 14.0 * nb * grid.shape[0] * grid.shape[1]
    if need > max_bytes:
        raise ValueError(
            f"grid {grid.shape[0]} x {grid.shape[1]} x {nb} bands needs {need / 1e9:.2f} GB of "
            f"bitmaps (> max_bytes={max_bytes / 1e9:.2f} GB); use a coarser resolution"
        )
    shape = (nb, *grid.shape)
    obst = np.zeros(shape, dtype=bool)
    mov = np.zeros(shape, dtype=bool)
    fm_near = np.zeros(shape, dtype=bool)
    for s in solids:
        if not isinstance(s, SceneSolid):
            raise ValueError(f"solids must be SceneSolid, got {type(s).__name__}")
        segs = [np.asarray(g, dtype=float) for g in s.grasp_segments_m]
        segs += grasp_segments(s.shape)
        near = None
        for b, band in enumerate(bands):
            m = rasterise_shape(s.shape, grid, band)
            present = bool(m.any())
            if present:
                (mov if s.role == "movable" else obst)[b] |= m
            wanted = band.name in s.grasp_bands if s.grasp_bands else present
            if segs and wanted:
                if near is None:
                    near = ndimage.binary_dilation(
                        rasterise_polygons(segs, grid, dilate_m=0.5 * grid.resolution_m),
                        structure=EIGHT,
                    )
                fm_near[b] |= near
    if floor_polygon_m is not None:
        obst |= outside_polygon(floor_polygon_m, grid)[None]
    if border:
        obst[:, 0, :] = obst[:, -1, :] = True
        obst[:, :, 0] = obst[:, :, -1] = True
    e = (obst | mov).astype(np.uint8)
    ae = np.zeros(shape, dtype=np.int64)
    ring_m = np.zeros(shape, dtype=bool)
    for b in range(nb):
        ring_b = exterior_boundary(obst[b])
        ring_m[b] = exterior_boundary(mov[b])
        ae[b][obst[b] | ring_b] = 1
        ae[b][mov[b] | ring_m[b]] = np.maximum(ae[b][mov[b] | ring_m[b]], weights.v_movable)
    fm = fm_near & ring_m & ~obst
    if weights.v_grasp is not None:
        v_fm = int(weights.v_grasp)
    elif weights.grasp_length == "augmented":
        length = sum(contour_length(ae[b] > 0) for b in range(nb))
        v_fm = max(1, math.ceil(weights.k * length))
    else:
        v_fm = max(1, math.ceil(weights.k * int(np.count_nonzero(ring_m))))
    ae[fm] = v_fm
    return SceneBitmaps(grid, tuple(bands), e, ae, mov, fm, v_fm)


# ---------------------------------------------------------------------------------------------
# Robot bitmaps


RobotParts = Sequence[Shape]


def orientations(n_theta: int) -> FloatArray:
    """(M,) the thesis's orientations θ_m = -π + m·2π/M, m = 0..M-1 (rad)."""
    if isinstance(n_theta, bool) or not isinstance(n_theta, (int, np.integer)):
        raise ValueError(f"n_theta must be an integer, got {n_theta!r}")
    if not 1 <= int(n_theta) <= 4096:
        raise ValueError(f"n_theta must be in [1, 4096], got {n_theta}")
    return np.asarray(
        -math.pi + np.arange(int(n_theta)) * (2.0 * math.pi / int(n_theta)), dtype=float
    )


def _rotated(shape: Shape, theta: float) -> Shape:
    if isinstance(shape, Box):
        return shape.placed((0.0, 0.0, theta))
    rot = rotation_2d(theta)
    if isinstance(shape, Prism):
        return Prism(
            shape.vertices_m @ rot.T, shape.z_min_m, shape.z_max_m, shape.name, shape.grasp_edges
        )
    v = shape.vertices_m.copy()
    v[:, :2] = v[:, :2] @ rot.T
    return Mesh(v, shape.faces, shape.name)


def _footprint_points(shape: Shape) -> FloatArray:
    if isinstance(shape, Box):
        return shape.footprint()
    if isinstance(shape, Prism):
        return shape.vertices_m
    return shape.vertices_m[:, :2]


def shape_radius(shape: Shape) -> float:
    """Largest distance (m) from the body origin of a point of the solid's footprint."""
    pts = _footprint_points(shape)
    return float(np.max(np.hypot(pts[:, 0], pts[:, 1])))


@dataclass(frozen=True)
class RobotMargins:
    """How the robot's bitmaps are grown for soundness (metres, radians).

    translation_m : cell squares grown by this (axis-aligned, per side): covers a pose up to
        this far from the cell centre in x and in y (half a cell for the nearest cell).
    rotation_rad : every part inflated by the sweep of its farthest point over this angle,
        ``2 ρ sin(rotation_rad / 2)`` (half an orientation step for the nearest orientation).
    clearance_m : extra inflation of every part (a safety distance).
    """

    translation_m: float = 0.0
    rotation_rad: float = 0.0
    clearance_m: float = 0.0

    def __post_init__(self) -> None:
        for name in ("translation_m", "rotation_rad", "clearance_m"):
            v = float(getattr(self, name))
            if not math.isfinite(v) or v < 0.0:
                raise ValueError(f"{name} must be finite and >= 0, got {v!r}")

    def inflation_m(self, radius_m: float) -> float:
        """Inflation (m) of a part whose farthest point is ``radius_m`` from the origin."""
        return 2.0 * radius_m * math.sin(0.5 * self.rotation_rad) + self.clearance_m

    def box_inflation_m(self, box: Box) -> tuple[float, float]:
        """Inflation (m) of a box along its own x and y axes covering its rotation by up to
        ``rotation_rad`` about the robot's origin, plus the clearance.

        A point q (in the box's axes, from the robot's origin) rotated by φ moves by
        ((cos φ - 1) qx - sin φ qy, sin φ qx + (cos φ - 1) qy) in those axes (rotations
        commute), so |Δx| <= (1 - cos Φ) max|qx| + sin Φ max|qy| and likewise for y, Φ the
        largest angle: tighter than the isotropic ``inflation_m`` for long parts.
        """
        phi = self.rotation_rad
        c1 = 1.0 - math.cos(min(phi, math.pi))
        s1 = math.sin(min(phi, 0.5 * math.pi))
        q = box.footprint() @ rotation_2d(box.yaw_rad)  # corners in the box's axes
        qx, qy = float(np.abs(q[:, 0]).max()), float(np.abs(q[:, 1]).max())
        return (
            c1 * qx + s1 * qy + self.clearance_m,
            s1 * qx + c1 * qy + self.clearance_m,
        )


#: No growth: bitmaps exact for poses on the grid (immutable, shared).
NO_MARGINS = RobotMargins()


@dataclass(frozen=True, eq=False)
class RobotKernels:
    """Robot bitmaps A* for every spread, orientation and band, drawn anew from polygons.

    resolution_m : cell side (m).
    thetas_rad : (M,) orientations; spreads_m : (P,) gripper openings (fork spreads).
    bands : the height bands (nb).
    occupancy : (P, M, nb, K, K) bool, robot cells; fa : same shape, grasp-zone cells FA.
    centre : c, the kernel cell (c, c) holds the robot origin; K = 2c + 1.
    v_grasp : V_A, the weight of FA cells (A* = 1 on the robot, V_A on FA).
    margins : the growth applied; radius_m : the robot's largest radius (m).
    """

    resolution_m: float
    thetas_rad: FloatArray
    spreads_m: FloatArray
    bands: tuple[Band, ...]
    occupancy: BoolArray
    fa: BoolArray
    centre: int
    v_grasp: int
    margins: RobotMargins
    radius_m: float

    @property
    def size(self) -> int:
        return 2 * self.centre + 1

    def weights(self, p: int, m: int) -> IntArray:
        """(nb, K, K) int64 A* for spread index p and orientation index m."""
        a = self.occupancy[p, m].astype(np.int64)
        a[self.fa[p, m]] = self.v_grasp
        return a

    def union_connected(self) -> bool:
        """True when, for every spread and orientation, the union over bands is 8-connected."""
        for p in range(self.occupancy.shape[0]):
            for m in range(self.occupancy.shape[1]):
                u = self.occupancy[p, m].any(axis=0)
                if u.any() and ndimage.label(u, structure=EIGHT)[1] != 1:
                    return False
        return True


def _draw_part(
    shape: Shape, theta: float, kgrid: Grid, bands: Sequence[Band], margins: RobotMargins
) -> tuple[BoolArray, BoolArray | None, list[int]]:
    """Cells (and FA cells) of one robot part rotated by theta; per band only for meshes."""
    d = margins.inflation_m(shape_radius(shape))
    rs = _rotated(shape, theta)
    is_box = isinstance(rs, Box)
    dil = margins.translation_m + (0.0 if is_box else d)
    segs = grasp_segments(rs, d if is_box else 0.0)
    in_bands = [b for b, band in enumerate(bands) if band.overlaps(*z_range(rs))]
    if not in_bands:
        return np.zeros(kgrid.shape, dtype=bool), None, []
    seg_cells = (
        rasterise_polygons(segs, kgrid, dilate_m=dil + 0.25 * kgrid.resolution_m) if segs else None
    )
    if isinstance(rs, Mesh):
        stack = np.zeros((len(bands), *kgrid.shape), dtype=bool)
        for b in in_bands:
            stack[b] = rasterise_shape(rs, kgrid, bands[b], dilate_m=dil)
        return stack, None, in_bands
    cells = rasterise_shape(
        rs, kgrid, bands[in_bands[0]], dilate_m=dil, inflate_m=d if is_box else 0.0
    )
    return cells, (cells & seg_cells) if seg_cells is not None else None, in_bands


def robot_kernels(
    parts: RobotParts | Callable[[float], RobotParts],
    resolution_m: float,
    thetas_rad: Sequence[float] | FloatArray,
    spreads_m: Sequence[float] = (0.0,),
    bands: Sequence[Band] = ALL_HEIGHTS,
    *,
    margins: RobotMargins = NO_MARGINS,
    v_grasp: int | None = None,
    k: float = 2.0,
    max_bytes: float = 2e9,
) -> RobotKernels:
    """Draw A* for every (spread, orientation, band).

    parts : the robot's solids in its own frame (``Box``, ``Prism`` or ``Mesh``); or a
        callable ``spread_m -> solids`` for a gripper with a variable opening (thesis 4.4).
        Grasp zones FA: the ``grasp_faces`` of boxes and ``grasp_edges`` of prisms.
    resolution_m : cell side (m); thetas_rad : orientations (rad); spreads_m : openings (m).
    v_grasp : V_A; None = ``ceil(k * len(∂A*))`` with ∂A* the contour of the robot's union
        over bands at the first spread and orientation (thesis algorithm 4.2, line 3).
    A robot smaller than one cell in every band is refused: the resolution does not resolve it.
    """
    r = float(resolution_m)
    if not math.isfinite(r) or r <= 0.0:
        raise ValueError(f"resolution_m must be a positive finite number, got {resolution_m!r}")
    th = np.asarray(thetas_rad, dtype=float).reshape(-1)
    if th.size == 0 or not np.all(np.isfinite(th)):
        raise ValueError("thetas_rad must be a non-empty finite sequence")
    sp = np.asarray(spreads_m, dtype=float).reshape(-1)
    if sp.size == 0 or not np.all(np.isfinite(sp)):
        raise ValueError("spreads_m must be a non-empty finite sequence")
    if not bands:
        raise ValueError("bands is empty")
    fixed = parts
    at_spread: Callable[[float], Sequence[Shape]] = (
        parts if callable(parts) else (lambda _s: fixed)  # type: ignore[assignment,return-value]
    )
    part_lists = [list(at_spread(float(s))) for s in sp]
    if any(not pl for pl in part_lists):
        raise ValueError("parts is empty: the robot has no solid")
    for pl in part_lists:
        for s in pl:
            if not isinstance(s, (Box, Prism, Mesh)):
                raise ValueError(f"parts must be Box, Prism or Mesh, got {type(s).__name__}")
    radius = max(shape_radius(s) for pl in part_lists for s in pl)
    grow = margins.inflation_m(radius) + margins.translation_m + r
    c = int(math.ceil((radius + grow) / r + 0.5)) + 1
    size = 2 * c + 1
    nbytes = 2.0 * sp.size * th.size * len(bands) * size * size
    if nbytes > max_bytes:
        raise ValueError(
            f"resolution_m={r}: robot bitmaps need {nbytes / 1e9:.2f} GB "
            f"(> max_bytes={max_bytes / 1e9:.2f} GB); use a coarser resolution or fewer angles"
        )
    kgrid = Grid((-(c + 0.5) * r, -(c + 0.5) * r), r, (size, size))
    occ = np.zeros((sp.size, th.size, len(bands), size, size), dtype=bool)
    fa = np.zeros_like(occ)
    # Distinct parts (boxes compare by value: a part common to every spread is drawn once).
    uniq: list[Shape] = []
    users: list[list[int]] = []
    for p, pl in enumerate(part_lists):
        for s in pl:
            for u, known in enumerate(uniq):
                if known is s or (isinstance(s, Box) and s == known):
                    if p not in users[u]:
                        users[u].append(p)
                    break
            else:
                uniq.append(s)
                users.append([p])
    # θ + π is the point reflection of θ about the origin (the growth is symmetric too):
    # with the thesis's orientations only the first half is drawn, the rest reflected.
    half = th.size // 2
    mirror = th.size % 2 == 0 and bool(
        np.allclose(np.angle(np.exp(1j * (th[half:] - th[:half] - math.pi))), 0.0, atol=1e-12)
    )
    th_draw = th[:half] if mirror else th
    rots = np.stack([rotation_2d(float(t)) for t in th_draw])  # (M', 2, 2)
    # Polygons of every part at every orientation, drawn in batches of equal vertex count
    # and growth; segments of the grasp faces likewise.
    jobs: dict[tuple[int, float], list[tuple[int, int, FloatArray]]] = {}
    for u, s in enumerate(uniq):
        in_bands = [b for b, band in enumerate(bands) if band.overlaps(*z_range(s))]
        if not in_bands:
            continue
        d = margins.inflation_m(shape_radius(s))
        if isinstance(s, Mesh):
            for m, theta in enumerate(th):
                cells3, _, _ = _draw_part(s, float(theta), kgrid, bands, margins)
                for p in users[u]:
                    occ[p, m] |= cells3
            continue
        if isinstance(s, Box):
            dx, dy = margins.box_inflation_m(s)
            big = Box(
                s.center_m,
                (s.size_m[0] + 2 * dx, s.size_m[1] + 2 * dy, s.size_m[2]),
                s.yaw_rad,
                grasp_faces=s.grasp_faces,
            )
            local = big.footprint()
            dil = margins.translation_m
            segs = [big.face_segment(f) for f in big.grasp_faces]
        else:
            local = s.vertices_m
            dil = margins.translation_m + d
            segs = grasp_segments(s)
        jobs.setdefault((local.shape[0], dil), []).append((u, -1, local))
        # grasp faces often lie on cell edges: a quarter cell more catches the cells on
        # both sides, and the part's own cells among them are its FA cells
        for n_s, seg in enumerate(segs):
            jobs.setdefault((2, dil + 0.25 * r), []).append((u, n_s, seg))
    drawn: dict[tuple[int, int], BoolArray] = {}
    threads = max(1, len(os.sched_getaffinity(0)))
    items = [(u, n_s, loc, dil) for (_k, dil), group in jobs.items() for u, n_s, loc in group]
    mdraw = th_draw.size

    def draw(loc: FloatArray, dil: float) -> BoolArray:
        """(M, K, K) cells of one polygon at every orientation, each drawn in its window."""
        polys = np.einsum("kd,med->mke", loc, rots)  # (M', k, 2)
        lo = np.floor((polys.min(axis=1) - dil - kgrid.origin_m[0]) / r).astype(np.int64) - 1
        hi = np.ceil((polys.max(axis=1) + dil - kgrid.origin_m[0]) / r).astype(np.int64) + 1
        w = int(min(size, (hi - lo).max() + 1))
        first = np.clip(lo, 0, size - w)
        win = rasterise_convex_batch(polys, kgrid, dilate_m=dil, windows=(first, (w, w)))
        full = np.zeros((mdraw, size, size), dtype=bool)
        rows = first[:, :1] + np.arange(w)  # (M', w)
        cols = first[:, 1:] + np.arange(w)
        full[np.arange(mdraw)[:, None, None], rows[:, :, None], cols[:, None, :]] = win
        return full

    with ThreadPoolExecutor(max_workers=threads) as pool:  # numpy releases the GIL
        futures = [pool.submit(draw, loc, dil) for _, _, loc, dil in items]
        for (u, n_s, _, _), f in zip(items, futures, strict=True):
            cells = f.result()
            if mirror:
                cells = np.concatenate([cells, cells[:, ::-1, ::-1]], axis=0)
            drawn[(u, n_s)] = cells
    for u, s in enumerate(uniq):
        if (u, -1) not in drawn:
            continue
        cells = drawn[(u, -1)]
        hits = [drawn[key] for key in drawn if key[0] == u and key[1] >= 0]
        fa_cells = cells & np.logical_or.reduce(hits) if hits else None
        in_bands = [b for b, band in enumerate(bands) if band.overlaps(*z_range(s))]
        for p in users[u]:
            for b in in_bands:
                occ[p, :, b] |= cells
                if fa_cells is not None:
                    fa[p, :, b] |= fa_cells
    if not occ.any(axis=(2, 3, 4)).all():
        raise ValueError("parts: the robot has no cell in any band at some orientation")
    pts = np.vstack([_footprint_points(s) for s in part_lists[0]])
    span = float(min(np.ptp(pts[:, 0]), np.ptp(pts[:, 1])))
    if r > 0.5 * span:
        raise ValueError(
            f"resolution_m={r} does not resolve the robot: its footprint is {span:.3g} m "
            "across, at least two cells are needed"
        )
    if v_grasp is None:
        v_a = max(1, math.ceil(k * contour_length(occ[0, 0].any(axis=0))))
    else:
        v_a = int(v_grasp)
        if v_a < 1:
            raise ValueError(f"v_grasp must be >= 1, got {v_grasp}")
    return RobotKernels(r, th, sp, tuple(bands), occ, fa, c, v_a, margins, radius)
