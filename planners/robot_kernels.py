"""Robot bitmaps A* (thesis ch. 3-4): the robot drawn anew at every orientation and opening.

Robot bitmaps are always drawn from the transformed polygons, never by rotating a bitmap;
the grasp zone FA (the ``grasp_faces`` of boxes, ``grasp_edges`` of prisms) gets ``V_A``.
``RobotMargins`` grow the drawing for the soundness of the collision test.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy import ndimage

from planners.cspace_points import RunStack, reflected_runs, stack_runs
from planners.geometry import Box, Mesh, rotation_2d
from planners.grid import ALL_HEIGHTS, EIGHT, Band, Grid, contour_length
from planners.poses import BoolArray, FloatArray, IntArray
from planners.rasterise import (
    Prism,
    Shape,
    convex_batch_columns,
    grasp_segments,
    rasterise_polygons,
    rasterise_shape,
    z_range,
)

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
    if isinstance(shape, Prism):
        return shape.placed((0.0, 0.0, theta))
    rot = rotation_2d(theta)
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
    fa_levels : further grasp-zone levels, ``(V, mask)`` with ``mask`` shaped like ``fa``:
        the FA cells of parts whose ``grasp_weight`` w != 1 weigh ``V = ceil(w · V_A)``
        (where levels overlap, the largest weight).
    grasp_zones : False when FA was not drawn (``robot_kernels(grasp_zones=False)``: ``fa``
        all False, no levels), so a collision test takes the occupancy as it is.
    half_turn : True when orientation m + M/2 is θ_m + π and every stack (occupancy, FA,
        the levels' masks) holds there the point reflection of orientation m about the
        centre cell (``robot_kernels`` draws them so at the thesis's orientations); False
        when not known (users test the stacks themselves).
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
    fa_levels: tuple[tuple[int, BoolArray], ...] = ()
    grasp_zones: bool = True
    half_turn: bool = False

    @property
    def size(self) -> int:
        return 2 * self.centre + 1

    def band_weights(self, p: int, m: int, b: int, dtype: Any = np.int64) -> NDArray[Any]:
        """(K, K) A* of band b for spread index p and orientation index m, as ``dtype``."""
        a = self.occupancy[p, m, b].astype(dtype)
        a[self.fa[p, m, b]] = self.v_grasp
        for v, mask in self.fa_levels:
            cells = mask[p, m, b]
            a[cells] = np.maximum(a[cells], v)
        return a

    def weights(self, p: int, m: int) -> IntArray:
        """(nb, K, K) int64 A* for spread index p and orientation index m."""
        return np.stack([self.band_weights(p, m, b) for b in range(len(self.bands))])

    def l1_bound(self) -> float:
        """The largest sum of A* over the bands at one spread and orientation (>= any
        |CE| or |ACE| / max|AE|)."""
        occ_n = self.occupancy.sum(axis=(3, 4), dtype=np.float64)  # (P, M, nb)
        fa_n = self.fa.sum(axis=(3, 4), dtype=np.float64)
        top = max([self.v_grasp] + [v for v, _ in self.fa_levels])
        return float((occ_n + (float(top) - 1.0) * fa_n).sum(axis=2).max())

    def union_connected(self) -> bool:
        """True when, for every spread and orientation, the union over bands is 8-connected.

        The slices' unions stacked in one (n (K + 1), K) image, a cleared row between two
        slices, so that 8-connected components never join slices; labelled a block of
        slices at a time: the components are as many as the non-empty slices iff each of
        those has one. When the second half of the orientations is the point reflection of
        the first (every drawn robot's at the thesis's orientations), the first half alone
        is labelled: a half turn keeps 8-connectivity."""
        occ = self.occupancy
        half = occ.shape[1] // 2
        if self.half_turn or (
            occ.shape[1] % 2 == 0 and np.array_equal(occ[:, half:], occ[:, :half, :, ::-1, ::-1])
        ):
            return _unions_connected(occ[:, :half])
        return _unions_connected(occ)


#: Slices of a kernel stack labelled at once by ``_unions_connected``.
_LABEL_SLICES = 64


def _unions_connected(occupancy: BoolArray) -> bool:
    """``RobotKernels.union_connected`` of an (..., nb, K, K) bool stack: the union over
    bands of every slice is 8-connected (empty slices count as connected)."""
    nb, K, W = occupancy.shape[-3:]
    flat = np.asarray(occupancy, dtype=bool).reshape(-1, nb, K, W)
    tiles = np.zeros((min(_LABEL_SLICES, flat.shape[0]), K + 1, W), dtype=bool)
    components = slices = 0
    for a in range(0, flat.shape[0], _LABEL_SLICES):
        part = flat[a : a + _LABEL_SLICES]
        t = tiles[: part.shape[0]]
        np.any(part, axis=1, out=t[:, :K])  # the row K of every tile stays cleared
        components += int(ndimage.label(t.reshape(-1, W), structure=EIGHT)[1])
        slices += int(t.any(axis=(1, 2)).sum())
    return components == slices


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
    grasp_zones: bool = True,
) -> RobotKernels:
    """Draw A* for every (spread, orientation, band).

    parts : the robot's solids in its own frame (``Box``, ``Prism`` or ``Mesh``); or a
        callable ``spread_m -> solids`` for a gripper with a variable opening (thesis 4.4).
        Grasp zones FA: the ``grasp_faces`` of boxes and ``grasp_edges`` of prisms.
    resolution_m : cell side (m); thetas_rad : orientations (rad); spreads_m : openings (m).
    v_grasp : V_A; None = ``ceil(k * len(∂A*))`` with ∂A* the contour of the robot's union
        over bands at the first spread and orientation (thesis algorithm 4.2, line 3).
    grasp_zones : False leaves FA empty (``fa`` all False, no ``fa_levels``): a collision
        test needs only the occupancy (FA cells are robot cells, so ``occupancy | fa`` is
        the occupancy either way) and skips drawing the grasp segments.
    A robot smaller than one cell in every band is refused: the resolution does not resolve it.

    The steps: check the inputs; list the parts at every spread; size the kernel window;
    find the distinct parts (a part common to every spread is drawn once); draw every
    part's polygon and grasp segments at every orientation (half of them when the
    orientations are symmetric under a half turn); OR them into the occupancy and FA
    stacks; check the resolution resolves the robot; weigh FA.
    """
    r, th, sp = _checked_inputs(resolution_m, thetas_rad, spreads_m, bands)
    part_lists = _parts_at_spreads(parts, sp)
    radius = max(shape_radius(s) for pl in part_lists for s in pl)
    kgrid, c = _kernel_grid(radius, margins, r, sp.size * th.size * len(bands), max_bytes)
    size = kgrid.shape[0]
    occ = np.zeros((sp.size, th.size, len(bands), size, size), dtype=bool)
    fa = np.zeros(occ.shape, dtype=bool)  # untouched pages stay unmapped (no FA: all of them)
    uniq, users = _distinct_parts(part_lists)
    mirror = _half_turn_symmetric(th)
    th_draw = th[: th.size // 2] if mirror else th
    items, meshes = _polygon_jobs(uniq, users, kgrid, bands, margins, grasp_zones)
    drawn = _draw_polygons(items, th_draw, kgrid, mirror, len(bands))
    # with the mirror, orientation m + M/2 of the polygons: the point reflection of m (the
    # few FA cells reflected one by one, the occupancy as a whole)
    half = th.size // 2 if mirror else 0
    levels = _accumulate(uniq, users, drawn, bands, occ, fa, half)
    if mirror:
        occ[:, half:] = occ[:, :half, :, ::-1, ::-1]
    for u in meshes:  # drawn at every orientation and band
        for m, theta in enumerate(th):
            cells3, _, _ = _draw_part(uniq[u], float(theta), kgrid, bands, margins)
            for p in users[u]:
                occ[p, m] |= cells3
    # a half turn keeps a slice empty or not: the drawn half tells
    drawn_half = occ[:, : th.size // 2] if mirror and not meshes else occ
    if not drawn_half.any(axis=(2, 3, 4)).all():
        raise ValueError("parts: the robot has no cell in any band at some orientation")
    _check_resolved(part_lists[0], r)
    if v_grasp is None:
        v_a = max(1, math.ceil(k * contour_length(occ[0, 0].any(axis=0))))
    else:
        v_a = int(v_grasp)
        if v_a < 1:
            raise ValueError(f"v_grasp must be >= 1, got {v_grasp}")
    fa_levels = tuple(
        (max(1, math.ceil(w * v_a)), mask) for w, mask in sorted(levels.items()) if w != 1.0
    )
    return RobotKernels(
        r,
        th,
        sp,
        tuple(bands),
        occ,
        fa,
        c,
        v_a,
        margins,
        radius,
        fa_levels,
        grasp_zones,
        half_turn=mirror and not meshes,
    )


@dataclass(frozen=True, eq=False)
class CollisionKernels:
    """A collision test's robot kernels with the occupancy held as runs: the kernels of
    ``robot_kernels(..., v_grasp=1, grasp_zones=False)`` (no grasp zones: a collision test
    needs the robot cells alone), their (P, M, nb, K, K) occupancy a ``RunStack``.

    resolution_m : cell side (m); thetas_rad : (M,) orientations (rad); spreads_m : (P,)
    openings (m); bands : the height bands (nb); occupancy : the robot cells as runs along
    the last axis; centre : c, the kernel cell (c, c) holds the robot origin, K = 2c + 1;
    margins : the growth applied; radius_m : the robot's largest radius (m); half_turn : as
    ``RobotKernels.half_turn``.
    """

    resolution_m: float
    thetas_rad: FloatArray
    spreads_m: FloatArray
    bands: tuple[Band, ...]
    occupancy: RunStack
    centre: int
    margins: RobotMargins
    radius_m: float
    half_turn: bool = False

    @property
    def size(self) -> int:
        return 2 * self.centre + 1

    def robot_kernels(self) -> RobotKernels:
        """The same kernels with their occupancy drawn (FA empty, V_A = 1): those of
        ``robot_kernels(..., v_grasp=1, grasp_zones=False)``."""
        occ = self.occupancy.dense()
        return RobotKernels(
            self.resolution_m,
            self.thetas_rad,
            self.spreads_m,
            self.bands,
            occ,
            np.zeros(occ.shape, dtype=bool),
            self.centre,
            1,
            self.margins,
            self.radius_m,
            (),
            False,
            half_turn=self.half_turn,
        )


def collision_kernels(
    parts: RobotParts | Callable[[float], RobotParts],
    resolution_m: float,
    thetas_rad: Sequence[float] | FloatArray,
    spreads_m: Sequence[float] = (0.0,),
    bands: Sequence[Band] = ALL_HEIGHTS,
    *,
    margins: RobotMargins = NO_MARGINS,
    max_bytes: float = 2e9,
) -> CollisionKernels:
    """The kernels of ``robot_kernels(parts, ..., v_grasp=1, grasp_zones=False)`` (the same
    arguments, checks and errors) with the occupancy as runs, found from the drawn parts'
    column intervals without drawing the dense stack: per spread, every interval of every
    part in each of its bands, sorted by (orientation, band, row, first column), merged
    where they overlap or touch; with the half-turn symmetry, the runs of the first half
    of the orientations reflected onto the second (``reflected_runs``). Robots with mesh
    parts are drawn densely, then their runs found (``stack_runs``)."""
    r, th, sp = _checked_inputs(resolution_m, thetas_rad, spreads_m, bands)
    part_lists = _parts_at_spreads(parts, sp)
    radius = max(shape_radius(s) for pl in part_lists for s in pl)
    kgrid, c = _kernel_grid(radius, margins, r, sp.size * th.size * len(bands), max_bytes)
    uniq, users = _distinct_parts(part_lists)
    mirror = _half_turn_symmetric(th)
    items, meshes = _polygon_jobs(uniq, users, kgrid, bands, margins, False)
    shape = (sp.size, th.size, len(bands), kgrid.shape[0], kgrid.shape[0])
    if meshes:
        dense = robot_kernels(
            parts,
            r,
            th,
            spreads_m,
            bands,
            margins=margins,
            v_grasp=1,
            max_bytes=max_bytes,
            grasp_zones=False,
        )
        runs, starts = stack_runs(dense.occupancy, dense.half_turn)
    else:
        th_draw = th[: th.size // 2] if mirror else th
        drawn = _draw_polygons(items, th_draw, kgrid, mirror, len(bands))
        runs, starts = _merged_runs(uniq, users, drawn, bands, shape, th_draw.size)
        # a half turn keeps a kernel empty or not: the drawn half tells
        n = np.diff(starts).reshape(sp.size, th.size)[:, : th_draw.size]
        if not (n > 0).all():
            raise ValueError("parts: the robot has no cell in any band at some orientation")
        _check_resolved(part_lists[0], r)
    for a in (runs, starts):
        a.flags.writeable = False
    return CollisionKernels(
        r,
        th,
        sp,
        tuple(bands),
        RunStack(shape, runs, starts),
        c,
        margins,
        radius,
        half_turn=mirror and not meshes,
    )


def _merged_runs(
    uniq: list[Shape],
    users: list[list[int]],
    drawn: dict[tuple[int, int], _Columns],
    bands: Sequence[Band],
    shape: tuple[int, int, int, int, int],
    m_drawn: int,
) -> tuple[NDArray[np.int32], IntArray]:
    """The ``stack_runs`` of the (P, M, nb, K, K) occupancy the drawn parts make, from their
    column intervals (``_draw_polygons`` at the first ``m_drawn`` orientations: all M, or
    the first half, then reflected).

    Every interval [j0, j0 + count) of a part, at orientation m, row i, in band b, is
    coded as one integer, its fields packed from the highest bits: m, b (Bb bits), i, j0,
    count (S bits each, ``_index_bits(K)``): sorted, they come by (orientation, band, row)
    and first cell; an interval starts a new run when it begins beyond the running largest
    end (the ends of a row never reach the next row's starts, as K < 2**S)."""
    P, M, nb, K, _ = shape
    bits = _index_bits(K)
    band_bits = max(1, (nb - 1).bit_length())
    low = (1 << (2 * bits)) - 1  # a key's row and first cell
    codes: dict[int, tuple[IntArray, list[int]]] = {}  # per part, band 0, and its bands
    for u, s in enumerate(uniq):
        cols = drawn.get((u, -1))
        if cols is None:
            continue
        key, count = cols
        code = ((((key >> (2 * bits)) << (band_bits + 2 * bits)) | (key & low)) << bits) | count
        in_bands = [b for b, band in enumerate(bands) if band.overlaps(*z_range(s))]
        codes[u] = (code, in_bands)
    parts, counts = [], []
    for p in range(P):
        every = [
            code | (b << (3 * bits))
            for u, (code, in_bands) in codes.items()
            if p in users[u]
            for b in in_bands
        ]
        v = np.sort(np.concatenate(every)) if every else np.zeros(0, np.int64)
        runs, n = _runs_of_codes(v, bits, band_bits, m_drawn)
        parts.append(runs)
        counts.append(n)
        if m_drawn < M:
            starts = np.zeros(m_drawn + 1, dtype=np.int64)
            np.cumsum(n, out=starts[1:])
            parts.append(reflected_runs(runs, starts, K, nb))
            counts.append(n)
    starts = np.zeros(P * M + 1, dtype=np.int64)
    np.cumsum(np.concatenate(counts), out=starts[1:])
    return np.concatenate(parts), starts


def _runs_of_codes(
    v: IntArray, bits: int, band_bits: int, m_drawn: int
) -> tuple[NDArray[np.int32], IntArray]:
    """The merged runs (R, 4) int32 (band, row, first cell, length) of sorted interval
    codes ``v`` (``_merged_runs``) and the (m_drawn,) runs per orientation."""
    if v.size == 0:
        return np.zeros((0, 4), np.int32), np.zeros(m_drawn, np.int64)
    mask = (1 << bits) - 1
    start = v >> bits  # (((m << Bb | b) << S | i) << S) | j0
    end = (v & mask) + start
    np.maximum.accumulate(end, out=end)
    new = np.flatnonzero(start[1:] > end[:-1]) + 1
    first = np.concatenate(([0], new))
    last = np.concatenate((new, [v.size])) - 1
    head = start[first]
    runs = np.empty((head.size, 4), dtype=np.int32)
    runs[:, 0] = (head >> (2 * bits)) & ((1 << band_bits) - 1)
    runs[:, 1] = (head >> bits) & mask
    runs[:, 2] = head & mask
    runs[:, 3] = end[last] - head
    return runs, np.bincount(head >> (band_bits + 2 * bits), minlength=m_drawn)


def _checked_inputs(
    resolution_m: float,
    thetas_rad: Sequence[float] | FloatArray,
    spreads_m: Sequence[float],
    bands: Sequence[Band],
) -> tuple[float, FloatArray, FloatArray]:
    """(resolution, (M,) orientations, (P,) spreads) as floats; ``ValueError`` if unusable."""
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
    return r, th, sp


def _parts_at_spreads(
    parts: RobotParts | Callable[[float], RobotParts], spreads: FloatArray
) -> list[list[Shape]]:
    """The robot's solids at every spread (a fixed robot: the same list for each)."""
    fixed = parts
    at_spread: Callable[[float], Sequence[Shape]] = (
        parts if callable(parts) else (lambda _s: fixed)  # type: ignore[assignment,return-value]
    )
    part_lists = [list(at_spread(float(s))) for s in spreads]
    if any(not pl for pl in part_lists):
        raise ValueError("parts is empty: the robot has no solid")
    for pl in part_lists:
        for s in pl:
            if not isinstance(s, (Box, Prism, Mesh)):
                raise ValueError(f"parts must be Box, Prism or Mesh, got {type(s).__name__}")
    return part_lists


def _kernel_grid(
    radius_m: float, margins: RobotMargins, r: float, n_kernels: int, max_bytes: float
) -> tuple[Grid, int]:
    """The (K, K) kernel grid centred on the robot origin, and its centre cell c (K = 2c + 1);
    ``ValueError`` when the ``n_kernels`` bitmaps (occupancy and FA) exceed ``max_bytes``."""
    grow = margins.inflation_m(radius_m) + margins.translation_m + r
    c = int(math.ceil((radius_m + grow) / r + 0.5)) + 1
    size = 2 * c + 1
    nbytes = 2.0 * n_kernels * size * size
    if nbytes > max_bytes:
        raise ValueError(
            f"resolution_m={r}: robot bitmaps need {nbytes / 1e9:.2f} GB "
            f"(> max_bytes={max_bytes / 1e9:.2f} GB); use a coarser resolution or fewer angles"
        )
    return Grid((-(c + 0.5) * r, -(c + 0.5) * r), r, (size, size)), c


def _distinct_parts(part_lists: list[list[Shape]]) -> tuple[list[Shape], list[list[int]]]:
    """The distinct parts over all spreads (boxes compare by value) and, per part, the
    spread indices that use it."""
    uniq: list[Shape] = []
    users: list[list[int]] = []
    index: dict[object, int] = {}  # a box by its value, any other part by its identity
    for p, pl in enumerate(part_lists):
        for s in pl:
            key: object = s if isinstance(s, Box) else ("part", id(s))
            u = index.get(key)
            if u is None:
                index[key] = len(uniq)
                uniq.append(s)
                users.append([p])
            elif p not in users[u]:
                users[u].append(p)
    return uniq, users


def _half_turn_symmetric(th: FloatArray) -> bool:
    """True when the second half of the orientations is the first half plus π: θ + π is the
    point reflection of θ about the origin (the growth is symmetric too), so only the first
    half needs drawing (the thesis's orientations are)."""
    half = th.size // 2
    return th.size % 2 == 0 and bool(
        np.allclose(np.angle(np.exp(1j * (th[half:] - th[:half] - math.pi))), 0.0, atol=1e-12)
    )


#: Cells (orientations x window cells) rasterised per call when jobs are batched.
_BATCH_CELLS = 2_000_000

#: A job's cells as column intervals ``(key, count)`` (``_draw_polygons``).
_Columns = tuple[IntArray, IntArray]

#: Polygons drawn before, by everything their cells depend on (the polygon's vertices and
#: dilation, the kernel grid, the orientations drawn, the mirror and the band count): robots
#: that share parts (the truck alone and carrying a pallet, at any lift) draw each once.
#: Insertion-ordered; the oldest entries go when the arrays held exceed ``_DRAWN_BYTES``.
_DRAWN: dict[tuple[object, ...], _Columns] = {}
_DRAWN_BYTES = 64_000_000
_drawn_bytes = 0

#: A polygon to draw: (part index, grasp-segment index or -1 for the part itself, (k, 2)
#: polygon in the robot frame, dilation m).
_Job = tuple[int, int, FloatArray, float]


def _polygon_jobs(
    uniq: list[Shape],
    users: list[list[int]],
    kgrid: Grid,
    bands: Sequence[Band],
    margins: RobotMargins,
    grasp_zones: bool = True,
) -> tuple[list[_Job], list[int]]:
    """The polygons of every box and prism part (grown by the margins) and of their grasp
    segments (none without ``grasp_zones``), grouped by vertex count and dilation; and the
    indices of the mesh parts (drawn at every orientation and band by ``_draw_part``)."""
    r = kgrid.resolution_m
    jobs: dict[tuple[int, float], list[tuple[int, int, FloatArray]]] = {}
    meshes: list[int] = []
    polygons: dict[int, tuple[tuple[int, FloatArray, float], ...]] = {}
    for u, s in enumerate(uniq):
        if isinstance(s, Mesh):
            if any(band.overlaps(*z_range(s)) for band in bands):
                meshes.append(u)
            continue
        key = (s, tuple(bands), margins, r, grasp_zones) if isinstance(s, Box) else None
        polys = _PART_JOBS.get(key) if key is not None else None
        if polys is None:
            polys = _part_polygons(s, bands, margins, r, grasp_zones)
            if key is not None:
                if len(_PART_JOBS) >= _PART_JOBS_MAX:
                    _PART_JOBS.clear()
                _PART_JOBS[key] = polys
        polygons[u] = polys
    covered = _covered_parts(uniq, users, polygons, bands)
    for u, polys in polygons.items():
        if u in covered:
            continue
        for n_s, local, dil in polys:
            jobs.setdefault((local.shape[0], dil), []).append((u, n_s, local))
    items = [(u, n_s, loc, dil) for (_k, dil), group in jobs.items() for u, n_s, loc in group]
    return items, meshes


#: How far (m) inside another part's grown polygon a part's must lie for ``_covered_parts``:
#: far above the round-off of the polygons' rotated corners and of the rasteriser.
_COVER_MARGIN_M = 1e-9


def _covered_parts(
    uniq: list[Shape],
    users: list[list[int]],
    polygons: dict[int, tuple[tuple[int, FloatArray, float], ...]],
    bands: Sequence[Band],
) -> set[int]:
    """The box and prism parts whose cells another part's cells hold at every orientation,
    so that they need no drawing: a part without grasp polygons whose grown polygon lies
    ``_COVER_MARGIN_M`` inside the grown polygon of another, drawn with the same dilation,
    in every band and for every spread it is drawn in.

    The rasteriser marks a cell from the polygon's extent clipped to the cell's column
    strip (and whether it reaches into the strip); a polygon A inside B shrunk by δ has,
    in every strip, an extent inside B's shrunk by δ (the point of A at its top, moved up
    by δ, is a point of B in the same strip), and both turn by the same rotation: with δ
    far above the round-off, every cell of A at any orientation is a cell of B. The cells
    of a covered part are then OR-ed into the stacks by its cover (or by the cover's own
    cover) anyway. A part with grasp polygons (FA) is always drawn."""
    plain = {u: polys[0] for u, polys in polygons.items() if len(polys) == 1 and polys[0][0] == -1}
    if len(plain) < 2:
        return set()
    in_bands = {
        u: {b for b, band in enumerate(bands) if band.overlaps(*z_range(uniq[u]))} for u in plain
    }
    keys = list(plain)
    lo = np.array([plain[u][1].min(axis=0) for u in keys])  # (n, 2) bounding boxes
    hi = np.array([plain[u][1].max(axis=0) for u in keys])
    # pairs (a inside b) whose bounding boxes nest: a polygon inside another is inside its box
    nest = np.all(lo[None, :] < lo[:, None], axis=2) & np.all(hi[:, None] < hi[None, :], axis=2)
    covered: set[int] = set()
    for a, b in zip(*np.nonzero(nest), strict=True):
        u, v = keys[int(a)], keys[int(b)]
        if u in covered:
            continue
        (_, poly, dil), (_, outer, dil_v) = plain[u], plain[v]
        if (
            dil_v == dil
            and in_bands[u] <= in_bands[v]
            and set(users[u]) <= set(users[v])
            and _inside(poly, outer, _COVER_MARGIN_M)
        ):
            covered.add(u)
    return covered


def _inside(poly: FloatArray, outer: FloatArray, margin_m: float) -> bool:
    """Whether every vertex of ``poly`` (k, 2) lies more than ``margin_m`` inside the
    convex polygon ``outer`` (n, 2), its vertices in either order, m (a few vertices:
    plain floats)."""
    q = np.asarray(outer, dtype=float).tolist()
    pts = np.asarray(poly, dtype=float).tolist()
    n = len(q)
    area = sum(q[e][0] * q[(e + 1) % n][1] - q[(e + 1) % n][0] * q[e][1] for e in range(n))
    if area == 0.0:
        return False
    side = 1.0 if area > 0.0 else -1.0
    for e in range(n):
        (ax, ay), (bx, by) = q[e], q[(e + 1) % n]
        ex, ey = bx - ax, by - ay
        length = math.hypot(ex, ey)
        if length == 0.0:
            return False
        # distance of each vertex to the edge's line, positive on the inner side
        for px, py in pts:
            if side * (ex * (py - ay) - ey * (px - ax)) / length <= margin_m:
                return False
    return True


#: ``_part_polygons`` of boxes, by the box (its value), the bands, margins, cell side and
#: whether grasp zones are drawn: the robots of a plan share most of their parts.
_PART_JOBS: dict[tuple[object, ...], tuple[tuple[int, FloatArray, float], ...]] = {}
_PART_JOBS_MAX = 4096


def _part_polygons(
    s: Box | Prism,
    bands: Sequence[Band],
    margins: RobotMargins,
    r: float,
    grasp_zones: bool,
) -> tuple[tuple[int, FloatArray, float], ...]:
    """The polygons ``_polygon_jobs`` draws for one box or prism part: ``(n_s, (k, 2)
    polygon in the robot frame (read-only), dilation m)``, n_s = -1 for the part grown by
    the margins, n_s >= 0 for its grasp segments (none without ``grasp_zones``); nothing
    when the part meets no band. A box's polygons are new arrays, read-only."""
    if not any(band.overlaps(*z_range(s)) for band in bands):
        return ()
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
    else:
        local = np.asarray(s.vertices_m)
        dil = margins.translation_m + margins.inflation_m(shape_radius(s))
    out = [(-1, local, dil)]
    if grasp_zones:
        segs = (
            [big.face_segment(f) for f in big.grasp_faces]
            if isinstance(s, Box)
            else grasp_segments(s)
        )
        # grasp faces often lie on cell edges: a quarter cell more catches the cells on
        # both sides, and the part's own cells among them are its FA cells
        out += [(n_s, seg, dil + 0.25 * r) for n_s, seg in enumerate(segs)]
    if isinstance(s, Box):  # new arrays, kept in ``_PART_JOBS``
        for _, poly, _ in out:
            poly.flags.writeable = False
    return tuple(out)


def _draw_polygons(
    items: list[_Job], th_draw: FloatArray, kgrid: Grid, mirror: bool, nb: int
) -> dict[tuple[int, int], _Columns]:
    """The cells of every job's polygon at the orientations ``th_draw``, each drawn in its
    window (with ``mirror``, the first half of the robot's orientations: the caller
    reflects them onto the second half), as column intervals.

    Returns per job ``(key, count)``, (n,) int64 each, one entry per column (i) holding
    cells at an orientation m, in orientation, column order: the column's cells are (i, j)
    for j in [j0, j0 + count), with ``key = (((m << S) | i) << S) | j0``, S =
    ``_index_bits(K)`` bits (``_cells_of`` gives the cells' flat indices into the stacks).
    Read-only arrays: a polygon drawn before, by this or another robot, is taken from
    ``_DRAWN``.
    """
    context = (kgrid.origin_m, kgrid.resolution_m, kgrid.shape, th_draw.tobytes(), mirror, nb)
    drawn: dict[tuple[int, int], _Columns] = {}
    todo = []
    for u, n_s, loc, dil in items:
        known = _DRAWN.get((np.asarray(loc, dtype=float).tobytes(), loc.shape, dil, context))
        if known is None:
            todo.append((u, n_s, loc, dil))
        else:
            drawn[(u, n_s)] = known
    for (u, n_s, loc, dil), cols in zip(todo, _draw_new(todo, th_draw, kgrid, nb), strict=True):
        for a in cols:
            a.flags.writeable = False
        drawn[(u, n_s)] = cols
        _remember((np.asarray(loc, dtype=float).tobytes(), loc.shape, dil, context), cols)
    return drawn


def _remember(key: tuple[object, ...], cols: _Columns) -> None:
    """Keep ``cols`` in ``_DRAWN``, dropping the oldest entries beyond ``_DRAWN_BYTES``."""
    global _drawn_bytes
    old = _DRAWN.pop(key, None)
    _drawn_bytes -= 0 if old is None else old[0].nbytes + old[1].nbytes
    _DRAWN[key] = cols
    _drawn_bytes += cols[0].nbytes + cols[1].nbytes
    while _drawn_bytes > _DRAWN_BYTES and len(_DRAWN) > 1:
        key_cols, count = _DRAWN.pop(next(iter(_DRAWN)))
        _drawn_bytes -= key_cols.nbytes + count.nbytes


def _index_bits(size: int) -> int:
    """Bits S of a row, column or cell count of a (K, K) kernel in the keys of
    ``_draw_polygons``: K < 2**S."""
    return int(size).bit_length()


def _cells_of(columns: list[_Columns], size: int, nb: int) -> list[IntArray]:
    """Per ``(key, count)`` of ``_draw_polygons``, the flat indices ``(m * nb * K + i) * K +
    j`` of its cells (i, j) at orientation m (with a spread p and band b added, ``(p * M * nb
    + b) * K * K``, they index the (P, M, nb, K, K) stacks), column by column, rows upwards
    within each; all expanded at once."""
    if not columns:
        return []
    bits = _index_bits(size)
    mask = (1 << bits) - 1
    key = np.concatenate([c[0] for c in columns])
    runs = np.concatenate([c[1] for c in columns])
    head = ((key >> (2 * bits)) * (nb * size) + ((key >> bits) & mask)) * size + (key & mask)
    ends = np.cumsum(runs)
    along = np.arange(int(ends[-1]) if ends.size else 0) - np.repeat(ends - runs, runs)
    cells = np.repeat(head, runs) + along
    # the cells before each job's first column: where to split
    bounds = np.concatenate(([0], ends))[
        np.cumsum([c[1].size for c in columns[:-1]], dtype=np.int64)
    ]
    return np.split(cells, bounds)


def _draw_new(items: list[_Job], th_draw: FloatArray, kgrid: Grid, nb: int) -> list[_Columns]:
    """``_draw_polygons`` of polygons not drawn before: per job its column intervals."""
    if not items:
        return []
    r = kgrid.resolution_m
    size = kgrid.shape[0]
    rots = np.stack([rotation_2d(float(t)) for t in th_draw])  # (M', 2, 2)
    mdraw = th_draw.size
    bits = _index_bits(size)

    # every job's polygon at every orientation and its window (first cell, side), the
    # jobs of a vertex count at once (each value as computed job by job)
    prepared = []
    by_count: dict[int, list[int]] = {}
    for n, (_, _, loc, _) in enumerate(items):
        by_count.setdefault(loc.shape[0], []).append(n)
    for ns in by_count.values():
        polys = _rotated_polygons(np.stack([items[n][2] for n in ns]), rots)  # (J, M', k, 2)
        dil = np.array([items[n][3] for n in ns], dtype=float)[:, None, None]
        low, high = _vertex_extremes(polys)  # (J, M', 2)
        lo = np.floor((low - dil - kgrid.origin_m[0]) / r).astype(np.int64) - 1
        hi = np.ceil((high + dil - kgrid.origin_m[0]) / r).astype(np.int64) + 1
        w = np.minimum(size, (hi - lo).max(axis=(1, 2)) + 1)
        for a, n in enumerate(ns):
            prepared.append((polys.shape[2], items[n][3], int(w[a]), n, polys[a], lo[a]))
    # batches of jobs with the same vertex count and dilation, similar windows: one
    # rasterisation each (a window larger than a polygon's marks the same cells)
    prepared.sort(key=lambda q: (q[0], q[1], q[2]))
    batches: list[list[tuple[int, float, int, int, FloatArray, IntArray]]] = []
    for q in prepared:
        last = batches[-1] if batches else None
        if (
            last is not None
            and last[0][:2] == q[:2]
            and q[2] <= 1.15 * last[0][2]
            and (len(last) + 1) * mdraw * q[2] ** 2 <= _BATCH_CELLS
        ):
            last.append(q)
        else:
            batches.append([q])

    def draw(batch: list[tuple[int, float, int, int, FloatArray, IntArray]]) -> list[_Columns]:
        w = max(q[2] for q in batch)
        polys = np.concatenate([q[4] for q in batch])  # (n M', k, 2)
        first = np.clip(np.concatenate([q[5] for q in batch]), 0, size - w)
        start, stop = convex_batch_columns(
            polys, kgrid, dilate_m=batch[0][1], windows=(first, (w, w))
        )
        count = np.maximum(stop - start, 0)  # (n M', w) cells per column
        # every job's columns at once, in job, orientation, column order (np.nonzero of a
        # 2-D array, by its flat indices); then split job by job
        at = np.flatnonzero(count)
        row, col = np.divmod(at, count.shape[1])
        runs = count.reshape(-1)[at]
        m = row % mdraw
        key = (((m << bits) | (first[row, 0] + col)) << bits) | start.reshape(-1)[at]
        per_job = np.cumsum(np.bincount(row // mdraw, minlength=len(batch))[:-1])
        return list(zip(np.split(key, per_job), np.split(runs, per_job), strict=True))

    out: list[_Columns] = [(np.zeros(0, np.int64), np.zeros(0, np.int64))] * len(items)
    for batch in batches:  # in this thread: numpy calls this small gain nothing from threads
        for q, cols in zip(batch, draw(batch), strict=True):
            out[q[3]] = cols
    return out


def _rotated_polygons(local: FloatArray, rots: FloatArray) -> FloatArray:
    """(..., M, k, 2) the polygons ``local`` (..., k, 2) turned by each of the rotations
    ``rots`` (M, 2, 2), m: for one polygon the values of ``np.einsum("kd,med->mke", local,
    rots)`` (the two products summed, then 0.0 added: einsum's sums start from +0.0, so a
    sum of -0.0 is +0.0), without einsum's set-up, which costs more than so small a
    product."""
    out: FloatArray = (
        local[..., None, :, None, 0] * rots[:, None, :, 0]
        + local[..., None, :, None, 1] * rots[:, None, :, 1]
    )
    out += 0.0
    return out


def _vertex_extremes(polys: FloatArray) -> tuple[FloatArray, FloatArray]:
    """(..., 2) smallest and largest x and y over the vertices of (..., k, 2) polygons,
    vertex by vertex (the values of ``min`` / ``max`` along axis -2, which numpy reduces
    slowly over so short an axis)."""
    low = polys[..., 0, :].copy()
    high = low.copy()
    for v in range(1, polys.shape[-2]):
        np.minimum(low, polys[..., v, :], out=low)
        np.maximum(high, polys[..., v, :], out=high)
    return low, high


def _accumulate(
    uniq: list[Shape],
    users: list[list[int]],
    drawn: dict[tuple[int, int], _Columns],
    bands: Sequence[Band],
    occ: BoolArray,
    fa: BoolArray,
    half: int = 0,
) -> dict[float, BoolArray]:
    """OR every drawn part into the occupancy of its bands and spreads; its cells under its
    grasp segments into FA. Returns, per ``grasp_weight`` other than 1, the FA cells of the
    parts of that weight (shaped like ``fa``). With ``half`` > 0 the parts were drawn at
    the first ``half`` orientations: each FA cell (m, i, j) is also set at orientation m +
    half, point-reflected to (K - 1 - i, K - 1 - j) (its flat index within the K x K
    kernel, c, becomes K² - 1 - c); the caller reflects the occupancy."""
    P, M, nb, K, _ = occ.shape
    kk = K * K

    def with_mirror(cells: IntArray) -> IntArray:
        if not half:
            return cells
        within = cells % kk
        return np.concatenate([cells, cells + (half * nb * kk + kk - 1) - 2 * within])

    keys = list(drawn)
    flat_cells = dict(zip(keys, _cells_of([drawn[key] for key in keys], K, nb), strict=True))
    occ_flat = occ.reshape(-1)  # views: the stacks are contiguous
    fa_flat = fa.reshape(-1)
    marks = np.zeros(M * nb * kk, dtype=bool)  # one spread's stack, for intersections
    levels: dict[float, BoolArray] = {}
    for u, s in enumerate(uniq):
        if (u, -1) not in flat_cells:
            continue
        cells = flat_cells[(u, -1)]
        hits = [flat_cells[key] for key in flat_cells if key[0] == u and key[1] >= 0]
        fa_cells = None
        if hits:
            for h in hits:
                marks[h] = True
            fa_cells = cells[marks[cells]]
            for h in hits:
                marks[h] = False
        in_bands = [b for b, band in enumerate(bands) if band.overlaps(*z_range(s))]
        weight = float(getattr(s, "grasp_weight", 1.0))
        if fa_cells is not None and weight != 1.0 and weight not in levels:
            levels[weight] = np.zeros_like(fa)
        fa_both = with_mirror(fa_cells) if fa_cells is not None else None
        for p in users[u]:
            for b in in_bands:
                shift = (p * M * nb + b) * kk
                occ_flat[cells + shift] = True
                if fa_both is not None:
                    fa_flat[fa_both + shift] = True
                    if weight != 1.0:
                        levels[weight].reshape(-1)[fa_both + shift] = True
    return levels


def _check_resolved(parts: Sequence[Shape], r: float) -> None:
    """``ValueError`` unless the robot's footprint is at least two cells across."""
    pts = np.vstack([_footprint_points(s) for s in parts])
    span = float(min(np.ptp(pts[:, 0]), np.ptp(pts[:, 1])))
    if r > 0.5 * span:
        raise ValueError(
            f"resolution_m={r} does not resolve the robot: its footprint is {span:.3g} m "
            "across, at least two cells are needed"
        )
