"""The kept C-space as an O(1) collision test (thesis §4.6): "is pose (x, y, θ) free?".

``CSpace`` stores, bit-packed, the free configurations ``CE = 0`` of a robot for every
orientation θ_m = -π + m 2π/M (and spread) on a grid, and answers for single poses and for
arrays of poses by looking up the pose's cell and nearest orientation.

**Soundness.** ``build_cspace`` draws the robot grown for the discretisation, so that a pose
it calls free has no contact in the 3-D world (the solids given):

* translation: the pose lies in the cell whose centre it is looked up at, at most r/2 away
  in x and in y; every robot bitmap is drawn with its cells grown by r/2 (the Minkowski sum of
  the robot with the square [-r/2, r/2]², ``translation_margin_m``);
* rotation: the pose's θ is at most Φ = π/M from the orientation looked up
  (``margin_rad``); a point q of a box, in the box's axes from the robot's origin, moves by
  at most (1 - cos Φ)|qx| + sin Φ |qy| along the box's x and sin Φ |qx| + (1 - cos Φ)|qy|
  along its y, so every box is inflated by those bounds over its corners
  (``RobotMargins.box_inflation_m``; other solids by 2ρ sin(Φ/2), ρ their farthest point);
* touching: every part is inflated by ``clearance_m`` (> 0) as well, so contacts of zero
  area (faces touching) are caught; obstacle cells are marked on any overlap, robot cells too;
* heights: the bands partition z, so two solids whose z-ranges overlap share a band, in
  which both are drawn;
* leaving the floor: the grid's border ring is an obstacle and a pose outside the grid is
  not free.

So the robot at the true pose is contained in the grown robot at the looked-up grid pose; if
it overlapped an obstacle, that overlap would mark a common cell and CE there would be > 0.
``margin_m`` is the largest distance by which the robot was grown (its farthest point).
"""

from __future__ import annotations

import math
import weakref
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from planners.cache import cached, cached_robot_kernels, content_key, robot_parts_key
from planners.cspace import (
    MAX_BYTES,
    CSpaceResult,
    check_fits,
    compute_cspace,
    resolve_mode,
)
from planners.cspace_points import (
    POINTWISE_STACKS,
    DenseFreeBits,
    PointwiseFreeBits,
    RunStack,
    area_counts,
    row_prefix_counts,
)
from planners.geometry import FloatArray
from planners.raster import (
    ALL_HEIGHTS,
    Band,
    BoolArray,
    Grid,
    RobotKernels,
    RobotMargins,
    SceneBitmaps,
    SceneSolid,
    Shape,
    orientations,
    rasterise_scene,
)
from planners.robot_kernels import CollisionKernels, collision_kernels
from planners.swept import CellLattice

#: Relative slack added to the margins so that poses exactly on a cell or angle limit are
#: covered despite rounding.
_SLACK = 1e-6


@dataclass(frozen=True, eq=False)
class CSpace:
    """Free configurations of a robot, bit-packed, with the grid they live on.

    grid : cells of positions (origin_m, resolution_m, shape (nx, ny)).
    thetas_rad : (M,) orientations θ_m = -π + m 2π/M.
    spreads_m : (P,) spreads (gripper openings) the stack was computed for.
    bits : the free bits: a computed stack (``DenseFreeBits``) or the exact pose-by-pose
        rule (``PointwiseFreeBits``, which computes the stack once asked enough poses);
        ``free_bits`` is the packed stack, (P, M, nx, ceil(ny / 8)) uint8, ``np.packbits``
        along y of "free".
    translation_margin_m : growth of the robot in x and y for the position error (m).
    margin_rad : largest orientation error covered (rad), π/M.
    margin_m : largest growth of the robot (m): translation (half a cell diagonal), rotation
        sweep of the farthest point and clearance.
    clearance_m : the safety distance included in the growth (m).
    """

    grid: Grid
    thetas_rad: NDArray[np.float64]
    spreads_m: NDArray[np.float64]
    bits: DenseFreeBits | PointwiseFreeBits
    translation_margin_m: float
    margin_rad: float
    margin_m: float
    clearance_m: float

    @property
    def origin_m(self) -> tuple[float, float]:
        return self.grid.origin_m

    @property
    def resolution_m(self) -> float:
        return self.grid.resolution_m

    @property
    def n_theta(self) -> int:
        return int(self.thetas_rad.size)

    @property
    def free_bits(self) -> NDArray[np.uint8]:
        """(P, M, nx, ceil(ny / 8)) uint8 packed free stack (computed when first read)."""
        return self.bits.packed

    @property
    def cells(self) -> CellLattice:
        """The lattice of the stack's cells (for checks between a path's samples)."""
        o = self.grid.origin_m
        return CellLattice((float(o[0]), float(o[1])), float(self.resolution_m), self.n_theta)

    @property
    def nbytes(self) -> int:
        """Bytes of the packed free stack."""
        nx, ny = self.grid.shape
        return int(self.spreads_m.size * self.thetas_rad.size * nx * math.ceil(ny / 8))

    def free_mask(self, m: int, p: int = 0) -> BoolArray:
        """(nx, ny) bool free cells at orientation index m and spread index p."""
        ny = self.grid.shape[1]
        return np.unpackbits(self.free_bits[p, m], axis=-1, count=ny).astype(bool)

    def theta_index(self, theta_rad: ArrayLike) -> NDArray[np.int64]:
        """Index of the nearest orientation θ_m for angles (rad), any range."""
        t = np.asarray(theta_rad, dtype=float)
        M = self.n_theta
        return np.mod(np.rint((t + math.pi) * (M / (2 * math.pi))), M).astype(np.int64)

    def are_free(self, poses: ArrayLike, spread_index: int = 0) -> BoolArray:
        """(k,) bool: which of the poses (k, 3) = (x_m, y_m, theta_rad) are free.

        A pose off the grid is not free. Non-finite poses raise ValueError.
        """
        q = np.asarray(poses, dtype=float)
        if q.ndim == 1:
            q = q[None, :]
        if q.ndim != 2 or q.shape[1] != 3:
            raise ValueError(f"poses must have shape (k, 3), got {np.shape(poses)}")
        if not np.all(np.isfinite(q)):
            raise ValueError("poses must be finite (got NaN or inf)")
        P = self.spreads_m.size
        if not 0 <= int(spread_index) < P:
            raise ValueError(f"spread_index must be in [0, {P}), got {spread_index}")
        ij = self.grid.cell_of(q[:, :2])
        nx, ny = self.grid.shape
        inside = (ij[:, 0] >= 0) & (ij[:, 0] < nx) & (ij[:, 1] >= 0) & (ij[:, 1] < ny)
        out = np.zeros(q.shape[0], dtype=bool)
        if inside.any():
            i, j = ij[inside, 0], ij[inside, 1]
            m = self.theta_index(q[inside, 2])
            out[inside] = self.bits.lookup(int(spread_index), m, i, j)
        return out

    def is_free(self, pose: Sequence[float], spread_index: int = 0) -> bool:
        """True when the single pose (x_m, y_m, theta_rad) is free."""
        q = np.asarray(pose, dtype=float).reshape(-1)
        if q.size != 3:
            raise ValueError(f"pose must be (x, y, theta), got {pose!r}")
        return bool(self.are_free(q[None, :], spread_index)[0])

    def __call__(self, poses: ArrayLike) -> BoolArray:
        """``are_free`` at spread 0: usable as a planner's ``collision_fn``."""
        return self.are_free(poses)


def soundness_margins(resolution_m: float, n_theta: int, clearance_m: float) -> RobotMargins:
    """The growth that makes the nearest-cell, nearest-angle look-up sound (see module)."""
    return RobotMargins(
        translation_m=0.5 * resolution_m * (1 + _SLACK),
        rotation_rad=math.pi / n_theta * (1 + _SLACK),
        clearance_m=clearance_m,
    )


def build_cspace(
    robot: Sequence[Shape] | Callable[[float], Sequence[Shape]],
    solids: Sequence[SceneSolid | Shape],
    grid: Grid,
    n_theta: int,
    spreads_m: Sequence[float] = (0.0,),
    bands: Sequence[Band] = ALL_HEIGHTS,
    *,
    clearance_m: float = 0.01,
    floor_polygon_m: FloatArray | None = None,
    max_bytes: float = MAX_BYTES,
    pointwise: bool = True,
) -> CSpace:
    """A sound ``CSpace`` of ``robot`` among ``solids`` on ``grid`` for M = n_theta angles.

    robot : parts in the robot frame (or ``spread_m -> parts``); solids : the scene (plain
    solids are obstacles); bands : height bands partitioning z; clearance_m : safety distance
    (> 0 also catches faces that only touch); floor_polygon_m : optional convex floor outline
    (cells off it are obstacles). The grid's border ring is an obstacle: the robot may not
    leave the grid. pointwise : answer the poses asked one by one (exactly: the same bits,
    ``planners.cspace_points``) until enough are asked to compute the whole stack; False
    computes the stack at once. Raises ValueError for bad input or a stack beyond
    ``max_bytes``.
    """
    th = orientations(n_theta)
    if not (math.isfinite(clearance_m) and clearance_m >= 0):
        raise ValueError(f"clearance_m must be finite and >= 0, got {clearance_m!r}")
    scene_solids = [s if isinstance(s, SceneSolid) else SceneSolid(s, "obstacle") for s in solids]
    # keyed as given: a plain solid stands for SceneSolid(solid, "obstacle"), and plain
    # boxes (compared by value) have their digests remembered, the wrappers not
    keyed_solids = list(solids)
    nx, ny = grid.shape
    P = len(tuple(spreads_m))
    packed = P * len(th) * nx * math.ceil(ny / 8) * (POINTWISE_STACKS if pointwise else 1)
    if packed > max_bytes:
        raise ValueError(
            f"grid {nx} x {ny} with {len(th)} orientations needs {packed / 1e9:.2f} GB "
            f"(> max_bytes={max_bytes / 1e9:.2f} GB)"
        )
    margins = soundness_margins(grid.resolution_m, len(th), clearance_m)

    def build() -> CSpace:
        kernels = (
            _cached_collision_kernels(robot, grid.resolution_m, th, spreads_m, bands, margins)
            if pointwise
            else cached_robot_kernels(
                robot,
                grid.resolution_m,
                th,
                spreads_m,
                bands,
                margins=margins,
                v_grasp=1,
                grasp_zones=False,  # a collision test: the occupancy alone
            )
        )
        # the same solids on the same grid and bands (the transfer robots of several
        # grasps): rasterised once (kept in memory)
        scene = cached(
            "scene_bitmaps",
            content_key("navigation_scene", keyed_solids, grid, list(bands), floor_polygon_m),
            lambda: rasterise_scene(
                scene_solids,
                grid,
                bands,
                border=True,
                floor_polygon_m=floor_polygon_m,
                max_bytes=max_bytes,
                augmented=False,  # a collision test reads E* alone
            ),
            disk=False,
        )
        if isinstance(kernels, CollisionKernels):
            return pointwise_cspace(scene, kernels, margins, max_bytes)
        result = compute_cspace(scene, kernels, with_ace=False, max_bytes=max_bytes)
        return from_result(result, margins, kernels.radius_m)

    # the same robot among the same solids on the same grid: the kept C-space (planners.cache)
    key = content_key(
        "build_cspace",
        robot_parts_key(robot, spreads_m),
        keyed_solids,
        grid,
        int(n_theta),
        [float(s) for s in spreads_m],
        list(bands),
        float(clearance_m),
        floor_polygon_m,
    )
    return cached("cspace", key, build)


def _cached_collision_kernels(
    robot: Sequence[Shape] | Callable[[float], Sequence[Shape]],
    resolution_m: float,
    thetas_rad: FloatArray,
    spreads_m: Sequence[float],
    bands: Sequence[Band],
    margins: RobotMargins,
) -> CollisionKernels:
    """``collision_kernels`` of the robot, kept per robot (its solids at every spread),
    resolution, orientations, spreads, bands and margins (kind ``"kernels"``, as the robot
    kernels, under keys of their own; on disk too when a cache folder is set)."""
    key = content_key(
        "collision_kernels",
        robot_parts_key(robot, spreads_m),
        float(resolution_m),
        np.asarray(thetas_rad),
        [float(s) for s in spreads_m],
        list(bands),
        margins,
    )
    return cached(
        "kernels",
        key,
        lambda: collision_kernels(
            robot, resolution_m, thetas_rad, spreads_m, bands, margins=margins
        ),
    )


def pointwise_cspace(
    scene: SceneBitmaps,
    kernels: RobotKernels | CollisionKernels,
    margins: RobotMargins,
    max_bytes: float,
) -> CSpace:
    """The ``CSpace`` of ``kernels`` on ``scene`` (collision only) answered pose by pose
    (``PointwiseFreeBits``); the checks and errors of ``compute_cspace``.

    When the grid's border ring is an obstacle in every band and every kernel's union over
    bands holds its origin cell, the border handling needs no connectivity test: a pose on
    the grid then has a robot cell on the grid, and a path of 8-connected robot cells from
    it to one beyond the grid passes a ring cell, so a connected robot is occupied under
    "border" (outside free) exactly where it is under "pad" (outside an obstacle), and
    "pad" is ``resolve_mode``'s answer for any other robot: the poses are answered as
    "pad". ``check_fits`` asks the room of "border" first (it fits under "pad" whenever it
    fits so) and the mode itself only when that fails. Kernels held as runs
    (``CollisionKernels``) answer those checks from their runs, and are drawn densely only
    when one fails (then the checks of dense kernels decide, with their errors).
    """
    mode = _pointwise_mode(scene, kernels)
    P, M = kernels.occupancy.shape[:2]
    nx, ny = scene.grid.shape
    need = POINTWISE_STACKS * float(P * M * nx * math.ceil(ny / 8))  # packed stacks' bytes
    if need > max_bytes:
        raise ValueError(
            f"the C-space needs {need / 1e9:.2f} GB (> max_bytes={max_bytes / 1e9:.2f} GB); "
            "use a coarser grid or fewer orientations"
        )
    robot: BoolArray | RunStack
    if isinstance(kernels, CollisionKernels):
        robot = kernels.occupancy
    else:  # FA cells are robot cells: kernels drawn without grasp zones are their occupancy
        robot = kernels.occupancy | kernels.fa if kernels.grasp_zones else kernels.occupancy
    outside = 1 if mode == "pad" else 0
    e, prefix, areas = _scene_rows(scene, kernels.centre, outside)
    bits = PointwiseFreeBits(
        e,
        robot,
        kernels.centre,
        outside,
        kernels.half_turn,
        prefix_counts=prefix,
        prefix_areas=areas,
    )
    return _wrap(scene.grid, kernels.thetas_rad, kernels.spreads_m, bits, margins, kernels.radius_m)


def _pointwise_mode(scene: SceneBitmaps, kernels: RobotKernels | CollisionKernels) -> str:
    """The border handling of ``pointwise_cspace`` ("pad" or "border"); ``ValueError`` when
    the robot fits nowhere on the grid (``check_fits``)."""
    if isinstance(kernels, CollisionKernels):
        nx, ny = scene.grid.shape
        if (
            _ring_in_every_band(scene.e)
            and _runs_cover_origin(kernels.occupancy, kernels.centre)
            and _runs_fit(kernels.occupancy, nx - 2, ny - 2)  # the room of "border"
        ):
            return "pad"
        kernels = kernels.robot_kernels()
    if _ring_in_every_band(scene.e) and _covers_origin(kernels):
        try:
            check_fits(scene, kernels, "border")
        except ValueError:
            check_fits(scene, kernels, resolve_mode(scene, kernels, None))
        return "pad"
    mode = resolve_mode(scene, kernels, None)
    check_fits(scene, kernels, mode)
    return mode


def _runs_cover_origin(stack: RunStack, centre: int) -> bool:
    """``_covers_origin`` of kernels held as runs: every kernel has a run (in some band)
    over its cell (centre, centre)."""
    r = stack.runs
    over = (r[:, 1] == centre) & (r[:, 2] <= centre) & (centre < r[:, 2] + r[:, 3])
    kernel = np.searchsorted(stack.starts, np.flatnonzero(over), side="right") - 1
    return bool(np.bincount(kernel, minlength=stack.starts.size - 1).all())


def _runs_fit(stack: RunStack, room_x: int, room_y: int) -> bool:
    """Whether some kernel held as runs spans at most ``room_x`` rows and ``room_y``
    columns (from its first used row or column to its last, over the bands): where
    ``check_fits`` finds that the robot fits. An empty kernel fits."""
    n = np.diff(stack.starts)
    if not n.all():
        return True
    r = stack.runs
    first = stack.starts[:-1]
    span_x = np.maximum.reduceat(r[:, 1], first) - np.minimum.reduceat(r[:, 1], first) + 1
    span_y = np.maximum.reduceat(r[:, 2] + r[:, 3], first) - np.minimum.reduceat(r[:, 2], first)
    return bool(np.any((span_x <= room_x) & (span_y <= room_y)))


#: Per scene, its obstacles, their ``row_prefix_counts`` by (centre, outside) and the
#: ``area_counts`` of those, read-only: the navigation spaces of a plan share two scenes
#: (the transit spaces of its spreads, the transfer spaces of its grasps).
_SCENE_ROWS: weakref.WeakKeyDictionary[
    SceneBitmaps,
    dict[tuple[int, int], tuple[BoolArray, NDArray[np.int32], NDArray[np.int32]]],
] = weakref.WeakKeyDictionary()


def _scene_rows(
    scene: SceneBitmaps, centre: int, outside: int
) -> tuple[BoolArray, NDArray[np.int32], NDArray[np.int32]]:
    """``scene.e != 0``, its ``row_prefix_counts(·, centre, outside)`` and their
    ``area_counts``, kept per scene."""
    kept = _SCENE_ROWS.setdefault(scene, {})
    key = (int(centre), int(outside))
    if key not in kept:
        e = scene.e != 0
        prefix = row_prefix_counts(e, centre, outside)
        areas = area_counts(prefix)
        for a in (e, prefix, areas):
            a.flags.writeable = False
        kept[key] = (e, prefix, areas)
    return kept[key]


def _ring_in_every_band(e: NDArray[np.integer]) -> bool:
    """Whether the outer ring of cells of the (nb, nx, ny) bitmaps is set in every band."""
    return bool(e[:, 0, :].all() and e[:, -1, :].all() and e[:, :, 0].all() and e[:, :, -1].all())


def _covers_origin(kernels: RobotKernels) -> bool:
    """Whether every kernel's union over bands (occupancy and FA) holds its origin cell."""
    c = kernels.centre
    cells = kernels.occupancy[:, :, :, c, c] | kernels.fa[:, :, :, c, c]  # (P, M, nb)
    return bool(cells.any(axis=2).all())


def from_result(result: CSpaceResult, margins: RobotMargins, radius_m: float) -> CSpace:
    """Wrap a computed C-space whose robot was grown by ``margins`` as a ``CSpace``."""
    bits = DenseFreeBits(result.free_bits)
    return _wrap(result.grid, result.thetas_rad, result.spreads_m, bits, margins, radius_m)


def _wrap(
    grid: Grid,
    thetas_rad: NDArray[np.float64],
    spreads_m: NDArray[np.float64],
    bits: DenseFreeBits | PointwiseFreeBits,
    margins: RobotMargins,
    radius_m: float,
) -> CSpace:
    margin_m = (
        math.hypot(margins.translation_m, margins.translation_m)
        + 2 * radius_m * math.sin(0.5 * margins.rotation_rad)
        + margins.clearance_m
    )
    return CSpace(
        grid,
        thetas_rad,
        spreads_m,
        bits,
        margins.translation_m,
        margins.rotation_rad,
        margin_m,
        margins.clearance_m,
    )
