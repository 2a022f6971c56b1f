"""The scene's bitmaps of the thesis's method (thesis ch. 3-4, eq. 3.18), per height band.

For each band the scene gives

* ``E``  (uint8): 1 on obstacle and movable cells (E* of the thesis);
* ``AE`` (int64): 1 on obstacles and their exterior boundary, ``V_M`` on movable objects and
  their exterior boundary, ``V_FM`` on the preferred grasp cells FM (AE*).
"""

from __future__ import annotations

import math
from collections import OrderedDict
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy import ndimage

from planners.geometry import Box, Mesh
from planners.grid import ALL_HEIGHTS, EIGHT, Band, Grid, contour_length, exterior_boundary
from planners.poses import BoolArray, FloatArray, IntArray
from planners.rasterise import (
    Shape,
    grasp_segments,
    outside_polygon,
    polygon_window,
    rasterise_polygons,
    rasterise_shape,
    z_range,
)

ROLES = ("obstacle", "movable")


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
    those names (empty: every band the solid is in). ``grasp_weight`` scales the FM weight of
    these zones (``ceil(grasp_weight · V_FM)``): several solids (or several ``SceneSolid`` s
    of one object) give several levels of preferred zone (thesis §4.3.2, table 4.2).
    """

    shape: Shape
    role: str = "obstacle"
    grasp_segments_m: tuple[FloatArray, ...] = ()
    grasp_bands: tuple[str, ...] = ()
    grasp_weight: float = 1.0

    def __post_init__(self) -> None:
        _check_role(self.role)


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


#: Footprint cells drawn before, by polygon and grid (the scenes of one plan share most of
#: their solids: the transit and transfer spaces differ by the task pallet); the oldest
#: go beyond ``_FOOTPRINTS_MAX`` entries.
_FOOTPRINTS: OrderedDict[tuple[object, ...], tuple[tuple[int, int], BoolArray]] = OrderedDict()
_FOOTPRINTS_MAX = 4096


def _footprint_cells(shape: Shape, grid: Grid) -> tuple[tuple[int, int], BoolArray]:
    """The cells of a box's or prism's footprint (``rasterise_shape`` in any band it meets)
    as ``((i0, j0), cells)`` in its bounding box (no cells: an empty (0, 0) window);
    ``cells`` is read-only (kept in ``_FOOTPRINTS``)."""
    poly = shape.footprint() if isinstance(shape, Box) else np.asarray(shape.vertices_m)
    origin = tuple(float(v) for v in grid.origin_m)
    key = (poly.tobytes(), poly.shape, origin, float(grid.resolution_m), tuple(grid.shape))
    known = _FOOTPRINTS.get(key)
    if known is not None:
        return known
    window = polygon_window(poly, grid)
    found = window if window is not None else ((0, 0), np.zeros((0, 0), dtype=bool))
    found[1].flags.writeable = False
    _FOOTPRINTS[key] = found
    while len(_FOOTPRINTS) > _FOOTPRINTS_MAX:
        _FOOTPRINTS.popitem(last=False)
    return found


def rasterise_scene(
    solids: Sequence[SceneSolid],
    grid: Grid,
    bands: Sequence[Band] = ALL_HEIGHTS,
    *,
    weights: SceneWeights = DEFAULT_WEIGHTS,
    border: bool = True,
    floor_polygon_m: FloatArray | None = None,
    max_bytes: float = 2e9,
    augmented: bool = True,
) -> SceneBitmaps:
    """E*, AE*, movable and FM bitmaps of ``solids`` on ``grid`` for each band.

    border : mark the grid's outer ring of cells as obstacle, so that the robot may not leave
        the grid (thesis §4.7: a '1' on every border element of E*; it also makes circular
        FFT correlation equal to the zero-padded one for connected robots).
    floor_polygon_m : optional convex (k, 2) polygon of the floor in grid coordinates; cells
        not entirely on the floor are obstacles.
    augmented : False for a collision test alone (a navigation C-space, which reads E*
        only): no exterior boundaries nor grasp zones are drawn, ``ae`` is E* itself (1 on
        obstacles and movable objects), ``fm`` is empty and ``v_grasp`` 1.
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
    fm_levels: dict[float, BoolArray] = {}  # grasp_weight != 1 -> its FM cells
    for s in solids:
        if not isinstance(s, SceneSolid):
            raise ValueError(f"solids must be SceneSolid, got {type(s).__name__}")
        segs = [np.asarray(g, dtype=float) for g in s.grasp_segments_m] if augmented else []
        segs += grasp_segments(s.shape) if augmented else []
        near = None
        target = mov if s.role == "movable" else obst
        # a box or prism has the same cells in every band it meets: drawn once, in its
        # bounding box
        flat = None if isinstance(s.shape, Mesh) else _footprint_cells(s.shape, grid)
        for b, band in enumerate(bands):
            if flat is None:
                m = rasterise_shape(s.shape, grid, band)
                present = bool(m.any())
                if present:
                    target[b] |= m
            else:
                present = bool(flat[1].any()) and band.overlaps(*z_range(s.shape))
                if present:
                    (i0, j0), cells = flat
                    target[b, i0 : i0 + cells.shape[0], j0 : j0 + cells.shape[1]] |= cells
            wanted = band.name in s.grasp_bands if s.grasp_bands else present
            if segs and wanted:
                if near is None:
                    near = ndimage.binary_dilation(
                        rasterise_polygons(segs, grid, dilate_m=0.5 * grid.resolution_m),
                        structure=EIGHT,
                    )
                fm_near[b] |= near
                if s.grasp_weight != 1.0:
                    level = fm_levels.setdefault(s.grasp_weight, np.zeros(shape, dtype=bool))
                    level[b] |= near
    if floor_polygon_m is not None:
        obst |= outside_polygon(floor_polygon_m, grid)[None]
    if border:
        obst[:, 0, :] = obst[:, -1, :] = True
        obst[:, :, 0] = obst[:, :, -1] = True
    e = (obst | mov).astype(np.uint8)
    if not augmented:
        return SceneBitmaps(
            grid, tuple(bands), e, e.astype(np.int64), mov, np.zeros(shape, dtype=bool), 1
        )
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
    for w, near_w in sorted(fm_levels.items()):
        cells = near_w & fm
        ae[cells] = np.maximum(ae[cells], max(1, math.ceil(w * v_fm)))
    return SceneBitmaps(grid, tuple(bands), e, ae, mov, fm, v_fm)
