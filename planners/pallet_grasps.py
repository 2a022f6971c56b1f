"""Grasp synthesis for a forklift on a block pallet (thesis §5.3), from lists of boxes.

The caller passes the truck's parts (``FORKLIFT.boxes(lift, spread)`` plus the wheels), the
pallet's boxes placed at its pose, the other solids of the scene and the floor. Nothing here
knows the simulator; the names of the parts are the only convention used:

* truck: parts named ``*blade*`` are the fork blades (their inner faces are grasp faces, FA);
  the shanks' ``"+x"`` faces are the fork heel (FA). Wheels are boxes bounding the tyres.
* pallet: parts named ``block*`` (a block pallet's blocks) or ``stringer*`` (a stringer
  pallet's stringers) are the supports the blades pass between; the other parts are boards.
  A face with fewer than three supports along it (a stringer's side) is not an entry: it
  has no preferred grasp zone, and no grasp has the blades inside the pallet from it.

**Bands.** Three height bands split at the blades' underside and top (``forklift_bands``):
the *floor* band under the blades (wheels; the pallet's bottom boards and blocks), the *fork*
band of the blades (blades, shanks, wheels; of the pallet only the blocks) and the *body*
band above (everything else of the truck; the pallet's blocks, cross and deck boards, i.e.
its whole footprint). A pose is free iff it is free in every band.

**Grasp zones.** FA: blade inner faces and the heel. FM: the pallet's exterior-boundary cells
along the central part of each face, from one outer block to the other (the central block and
the two pocket mouths beside it, where the heel meets the face), in the body band. With the
thesis's weights (V_A = k·len(∂A*), V_FM = k·len(∂ᵉM*)) a configuration whose two heels touch
FM outranks any other: the forks are in the pockets and fully inserted.

**Centring.** At a resolution that resolves the pockets the blades have lateral play, so the
top configurations of one approach form a row of cells across the play, one cell deep (the
heel against the face). The set of boundary cells with ACE >= u (u = ``relative`` x the best)
is split into 8-connected components per (spread, orientation); a component stands for one
grasp and is represented by its cell nearest to its centroid — the forks centred in the
pockets. Components of neighbouring orientations at the same place are one group; the group
keeps the component with the most cells (the largest play: the best aligned orientation and
the spread that centres the forks), then the highest ACE.

**Resolution.** The default 0.02 m cells resolve the 227.5 mm pockets of the 800 mm sides for
100 mm forks: a conservatively rasterised blade (with its 5 mm clearance) covers at most 7
cells, a pocket leaves at least 10 free, so at least 3 cells of play remain; the heel then
stands 0.005-0.045 m from the face (clearance plus under two cells). Coarser cells lose the
play (at 0.03 m a blade covers up to 5 cells of the 6 free) and the heel tolerance; finer ones
cost N² log N more for the same window. The grid is a local window in the pallet's frame (the
pallet's faces on the grid axes, θ_m = -π + m 2π/M relative to the pallet) just large enough
for every pose whose heel can touch the pallet, evaluated in the ``"valid"`` mode.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from planners.cache import cached_robot_kernels
from planners.cspace import CSpaceResult, compute_cspace
from planners.geometry import Box, Mesh
from planners.grasps import Grasp
from planners.poses import FloatArray, compose, relative
from planners.raster import (
    EIGHT,
    Band,
    Grid,
    Prism,
    RobotKernels,
    RobotMargins,
    SceneBitmaps,
    SceneSolid,
    SceneWeights,
    Shape,
    bands_from_breaks,
    grasp_segments,
    orientations,
    rasterise_scene,
)

RobotAtSpread = Callable[[float], Sequence[Shape]]


def wheel_boxes(wheels: Sequence[tuple[str, float, float, float, float]]) -> list[Box]:
    """Boxes bounding wheel cylinders given as (name, x, y, radius, width), truck frame, m."""
    out = []
    for name, x, y, radius, width in wheels:
        if not all(math.isfinite(v) for v in (x, y, radius, width)) or radius <= 0 or width <= 0:
            raise ValueError(f"wheels: bad wheel {name!r}")
        out.append(Box((x, y, radius), (2 * radius, width, 2 * radius), name=f"wheel_{name}"))
    return out


def forklift_bands(robot: Sequence[Shape]) -> tuple[Band, ...]:
    """The floor / fork / body bands, split at the blades' underside and top (m)."""
    blades = [s for s in robot if "blade" in getattr(s, "name", "")]
    if not blades:
        raise ValueError("robot: no part named '*blade*' (the fork blades)")
    lo = min(b.z_min_m for b in blades)
    hi = max(b.z_max_m for b in blades)
    return bands_from_breaks([lo, hi], names=("floor", "fork", "body"))


def to_frame(shape: Shape, frame: Sequence[float]) -> Shape:
    """A world solid expressed in the floor frame ``frame`` = (x, y, yaw)."""
    if isinstance(shape, Box):
        x, y, yaw = relative(frame, (shape.center_m[0], shape.center_m[1], shape.yaw_rad))
        return Box((x, y, shape.center_m[2]), shape.size_m, yaw, shape.name, shape.grasp_faces)
    c, s = math.cos(frame[2]), math.sin(frame[2])
    rot = np.array([[c, s], [-s, c]])
    if isinstance(shape, Prism):
        v = (shape.vertices_m - np.asarray(frame[:2])) @ rot.T
        return Prism(v, shape.z_min_m, shape.z_max_m, shape.name, shape.grasp_edges)
    if isinstance(shape, Mesh):
        v = shape.vertices_m.copy()
        v[:, :2] = (v[:, :2] - np.asarray(frame[:2])) @ rot.T
        return Mesh(v, shape.faces, shape.name)
    raise ValueError(f"solids must be Box, Prism or Mesh, got {type(shape).__name__}")


def _blocks(pallet_local: Sequence[Box]) -> list[Box]:
    """The supports the blades pass between: blocks or stringers."""
    blocks = [b for b in pallet_local if b.name.startswith(("block", "stringer"))]
    if not blocks:
        raise ValueError("pallet: no part named 'block*' or 'stringer*'")
    return blocks


def _faces(pallet_local: Sequence[Box]) -> list[tuple[int, float, list[tuple[float, float]]]]:
    """Per face (axis, signed position, [(lo, hi) extents of its blocks along the face])."""
    pts = np.vstack([b.footprint() for b in pallet_local])
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    out = []
    for axis, value in ((0, hi[0]), (0, lo[0]), (1, hi[1]), (1, lo[1])):
        along = 1 - axis
        spans = []
        for b in _blocks(pallet_local):
            f = b.footprint()
            if abs((f[:, axis].max() if value > 0 else f[:, axis].min()) - value) < 1e-6:
                spans.append((float(f[:, along].min()), float(f[:, along].max())))
        out.append((axis, float(value), sorted(spans)))
    return out


def pallet_grasp_zones(pallet_local: Sequence[Box]) -> list[FloatArray]:
    """FM segments (2, 2) in the pallet frame: the central part of each face, m.

    The part of the face between the inner edges of the blocks beside the central block
    (for an EPAL: |y| <= 0.30 on the 800 mm faces, |x| <= 0.455 on the 1200 mm faces).
    """
    segs = []
    for axis, value, spans in _faces(pallet_local):
        if len(spans) < 3:
            continue
        centre = min(range(len(spans)), key=lambda k: abs(0.5 * (spans[k][0] + spans[k][1])))
        left = spans[centre - 1][1] if centre > 0 else spans[centre][0]
        right = spans[centre + 1][0] if centre + 1 < len(spans) else spans[centre][1]
        a = np.zeros(2)
        b = np.zeros(2)
        a[axis] = b[axis] = value
        a[1 - axis], b[1 - axis] = left, right
        segs.append(np.stack([a, b]))
    return segs


def pocket_spreads(pallet_local: Sequence[Box]) -> tuple[float, ...]:
    """Distances (m) between the centres of the two pockets beside the central block, per
    distinct face (EPAL: 0.3725 from the 800 mm sides, 0.5275 from the 1200 mm sides)."""
    out: list[float] = []
    for _axis, _value, spans in _faces(pallet_local):
        if len(spans) < 3:
            continue
        centre = min(range(len(spans)), key=lambda k: abs(0.5 * (spans[k][0] + spans[k][1])))
        if centre == 0 or centre + 1 >= len(spans):
            continue
        left = 0.5 * (spans[centre - 1][1] + spans[centre][0])
        right = 0.5 * (spans[centre][1] + spans[centre + 1][0])
        s = round(right - left, 6)
        if all(abs(s - o) > 1e-6 for o in out):
            out.append(s)
    return tuple(sorted(out))


def _check_pockets_resolved(
    pallet_local: Sequence[Box], robot: Sequence[Shape], r: float, clearance_m: float
) -> None:
    """ValueError when a blade cannot fit the narrowest pocket at cells of ``r`` metres.

    A conservatively rasterised blade of width w covers at most ceil(w / r) + 1 cells; a
    pocket of width g leaves at least floor(g / r) - 1 cells free; one cell of play at least
    is asked for (EPAL and 100 mm forks: cells up to 0.03 m).
    """
    blades = [b for b in robot if isinstance(b, Box) and "blade" in b.name]
    width = max(b.size_m[1] for b in blades) + 2 * clearance_m if blades else 0.0
    gaps = [
        spans[k + 1][0] - spans[k][1]
        for _axis, _value, spans in _faces(pallet_local)
        for k in range(len(spans) - 1)
    ]
    gaps = [g for g in gaps if g > width]
    if not gaps:
        return
    narrowest = min(gaps)
    if math.floor(narrowest / r) - 1 < math.ceil(width / r) + 2:  # at least a cell of play
        raise ValueError(
            f"resolution_m={r} does not resolve the pallet's pockets: a {narrowest:.4f} m "
            f"pocket leaves no cell of play to a {width:.3f} m blade; use finer cells"
        )


@dataclass(frozen=True, eq=False)
class PalletGrasps:
    """Result of ``synthesise_pallet_grasps``.

    grasps : one grasp per group (approach), best first, world poses of the truck's origin.
    candidates : every component's representative, best first.
    frame : (x, y, yaw) of the local grid's frame (the pallet's pose).
    scene, kernels, cspace : the bitmaps and the C-space on the local grid.
    threshold : u, the ACE value a configuration needs to be a grasp.
    timings_s : seconds per stage ("raster", "cspace", "grasps").
    """

    grasps: list[Grasp]
    candidates: list[Grasp]
    frame: tuple[float, float, float]
    scene: SceneBitmaps
    kernels: RobotKernels
    cspace: CSpaceResult
    threshold: int
    timings_s: dict[str, float]

    def boundary_points(self, p: int, m: int) -> tuple[FloatArray, np.ndarray]:
        """World (x, y) (n, 2) m of the grasp-boundary cells of slice (p, m), and their ACE."""
        b = self.cspace.boundary
        sel = (b.p == p) & (b.m == m)
        g = self.cspace.grid
        xy = np.column_stack(
            [
                g.origin_m[0] + (b.i[sel] + 0.5) * g.resolution_m,
                g.origin_m[1] + (b.j[sel] + 0.5) * g.resolution_m,
            ]
        )
        c, s = math.cos(self.frame[2]), math.sin(self.frame[2])
        world = xy @ np.array([[c, s], [-s, c]]) + np.asarray(self.frame[:2])
        return world, b.ace[sel]


def synthesise_pallet_grasps(
    robot_at_spread: RobotAtSpread,
    pallet: Sequence[Box],
    pallet_pose: Sequence[float],
    obstacles: Sequence[Shape] = (),
    *,
    floor_bounds_m: Sequence[float] | None = None,
    spreads_m: Sequence[float] | None = None,
    spread_limits_m: tuple[float, float] = (0.0, math.inf),
    resolution_m: float = 0.02,
    n_theta: int = 32,
    clearance_m: float = 0.005,
    relative_threshold: float = 0.6,
    k: float = 2.0,
    cspace_method: str = "auto",
) -> PalletGrasps:
    """Grasps of a forklift on one pallet among obstacles (thesis algorithm 4.4, §5.3.3).

    robot_at_spread : ``spread_m -> truck parts`` in the truck frame at the insertion lift
        (e.g. ``lambda s: FORKLIFT.boxes(FORKLIFT.insert_lift_m, s) + wheels``).
    pallet : the pallet's boxes in the world (placed at ``pallet_pose``); pallet_pose :
        (x, y, yaw) of the pallet.
    obstacles : every other solid of the scene in the world (other pallets included).
    floor_bounds_m : (xmin, ymin, xmax, ymax) of the floor: the truck may not leave it.
    spreads_m : fork spreads to try (default: ``pocket_spreads`` clipped to the limits).
    spread_limits_m : (min, max) spread of the fork positioner.
    resolution_m : cell side of the local grid; n_theta : orientations relative to the pallet.
    clearance_m : the truck's parts are inflated by this (m), a safety distance.
    relative_threshold : u as a fraction of the best ACE.
    cspace_method : ``compute_cspace``'s method ("fft", "sets" or "auto"; the same result).
    Returns the grasps, best first (empty when no face can be reached).
    """
    import time

    t0 = time.perf_counter()
    frame = tuple(float(v) for v in pallet_pose)
    if len(frame) != 3 or not all(math.isfinite(v) for v in frame):
        raise ValueError(f"pallet_pose must be three finite numbers, got {pallet_pose!r}")
    if not pallet:
        raise ValueError("pallet is empty")
    local_pallet = [to_frame(b, frame) for b in pallet]
    assert all(isinstance(b, Box) for b in local_pallet)
    pallet_boxes = [b for b in local_pallet if isinstance(b, Box)]
    if spreads_m is None:
        lo, hi = spread_limits_m
        spreads_m = sorted({min(max(s, lo), hi) for s in pocket_spreads(pallet_boxes)})
    sp = [float(s) for s in spreads_m]
    if not sp or not all(math.isfinite(s) for s in sp):
        raise ValueError(f"spreads_m must be a non-empty list of finite numbers, got {spreads_m!r}")
    probe = list(robot_at_spread(sp[-1]))
    bands = forklift_bands(probe)
    fm_bands = ("body",)

    r = float(resolution_m)
    if not (math.isfinite(r) and r > 0):
        raise ValueError(f"resolution_m must be a positive finite number, got {resolution_m!r}")
    _check_pockets_resolved(pallet_boxes, probe, r, clearance_m)
    th = orientations(n_theta)
    margins = RobotMargins(clearance_m=clearance_m)
    kernels = cached_robot_kernels(robot_at_spread, r, th, sp, bands, margins=margins, k=k)
    # Window: every pose whose FA in the FM bands can reach the pallet's faces.
    body = bands[2]
    fa_radius = 0.0
    for s in sp:
        for part in robot_at_spread(s):
            if body.overlaps(part.z_min_m, part.z_max_m):
                for seg in grasp_segments(part, clearance_m):
                    fa_radius = max(fa_radius, float(np.hypot(seg[:, 0], seg[:, 1]).max()))
    obj_radius = max(float(np.hypot(*b.footprint().T).max()) for b in pallet_boxes)
    half = math.ceil((obj_radius + fa_radius) / r) + 2 + kernels.centre
    n = 2 * half + 1
    grid = Grid((-(half + 0.5) * r, -(half + 0.5) * r), r, (n, n))

    solids = [
        SceneSolid(b, "movable", tuple(pallet_grasp_zones(pallet_boxes)), fm_bands)
        if i == 0
        else SceneSolid(b, "movable")
        for i, b in enumerate(pallet_boxes)
    ]
    for o in obstacles:
        lo_ = to_frame(o, frame)
        solids.append(SceneSolid(lo_, "obstacle"))
    floor_poly = None
    if floor_bounds_m is not None:
        fx0, fy0, fx1, fy1 = (float(v) for v in floor_bounds_m)
        corners = [(fx0, fy0), (fx1, fy0), (fx1, fy1), (fx0, fy1)]
        floor_poly = np.array([relative(frame, (x, y, 0.0))[:2] for x, y in corners])
    scene = rasterise_scene(
        solids, grid, bands, weights=SceneWeights(k=k), border=False, floor_polygon_m=floor_poly
    )
    t1 = time.perf_counter()
    cs = compute_cspace(scene, kernels, mode="valid", method=cspace_method)
    t2 = time.perf_counter()
    candidates, grasps, u = _group_grasps(cs, frame, relative_threshold)
    # a maximum of the grasp boundary is a grasp only if the forks are in the pallet: in a
    # boxed-in pallet's window the best contacts are with the neighbours, not with FM
    engaged = _forks_engage(robot_at_spread, pallet_boxes, frame)
    candidates = [g for g in candidates if engaged(g)]
    grasps = [g for g in grasps if engaged(g)]
    t3 = time.perf_counter()
    return PalletGrasps(
        grasps,
        candidates,
        (frame[0], frame[1], frame[2]),
        scene,
        kernels,
        cs,
        u,
        {"raster": t1 - t0, "cspace": t2 - t1, "grasps": t3 - t2},
    )


def _forks_engage(
    robot_at_spread: RobotAtSpread, pallet_local: Sequence[Box], frame: Sequence[float]
) -> Callable[[Grasp], bool]:
    """``grasp -> bool``: the centre of every fork blade (parts named ``*blade*``) at the
    grasp lies inside the pallet's footprint (pallet frame, its bounding rectangle)."""
    corners = np.vstack([b.footprint() for b in pallet_local])
    (x0, y0), (x1, y1) = corners.min(axis=0), corners.max(axis=0)

    def engaged(g: Grasp) -> bool:
        local = relative(frame, g.pose)
        blades = [
            b for b in robot_at_spread(g.spread_m) if isinstance(b, Box) and "blade" in b.name
        ]
        if not blades:
            return True  # a robot without forks: nothing to check
        for b in blades:
            x, y, _ = compose(local, (b.center_m[0], b.center_m[1], 0.0))
            if not (x0 < x < x1 and y0 < y < y1):
                return False
        return True

    return engaged


def _group_grasps(
    cs: CSpaceResult, frame: tuple[float, ...], relative_threshold: float
) -> tuple[list[Grasp], list[Grasp], int]:
    b = cs.boundary
    if len(b) == 0:
        return [], [], 0
    at, values = b.top(relative_threshold)  # the cells that can reach u, with their ACE
    vmax = int(values.max())
    u = max(1, int(math.ceil(relative_threshold * vmax)))
    top = at[values >= u]
    ace, tp, tm, ti, tj = values[values >= u], b.p[top], b.m[top], b.i[top], b.j[top]
    grid = cs.grid
    M = cs.thetas_rad.size
    comps: list[tuple[Grasp, int]] = []
    for p, m in np.unique(np.stack([tp, tm], axis=1), axis=0):
        sel = (tp == p) & (tm == m)
        # the slice's cells within their bounding box (its components, numbered in the same
        # raster order as on the whole grid), cell indices of the grid
        i0, j0 = int(ti[sel].min()), int(tj[sel].min())
        shape = (int(ti[sel].max()) - i0 + 1, int(tj[sel].max()) - j0 + 1)
        mask = np.zeros(shape, dtype=bool)
        val = np.zeros(shape, dtype=np.int64)
        mask[ti[sel] - i0, tj[sel] - j0] = True
        val[ti[sel] - i0, tj[sel] - j0] = ace[sel]
        labels, count = ndimage.label(mask, structure=EIGHT)
        for lab in range(1, count + 1):
            ii, jj = np.nonzero(labels == lab)
            ii, jj = ii + i0, jj + j0
            ci, cj = ii.mean(), jj.mean()
            k = int(np.argmin((ii - ci) ** 2 + (jj - cj) ** 2))
            i, j = int(ii[k]), int(jj[k])
            x, y = grid.cell_centre(i, j)
            px, py, pt = compose(frame, (x, y, float(cs.thetas_rad[m])))
            pose = (float(px), float(py), float(pt))
            quality = int(val[i - i0, j - j0])
            g = Grasp(pose, float(cs.spreads_m[p]), quality, (i, j, int(m), int(p)))
            comps.append((g, int(ii.size)))
    # Group components of neighbouring orientations at nearby places (one approach).
    parent = list(range(len(comps)))

    def find(a: int) -> int:
        while parent[a] != a:
            parent[a] = parent[parent[a]]
            a = parent[a]
        return a

    near_m = 0.5
    for a in range(len(comps)):
        for c in range(a + 1, len(comps)):
            ga, gc = comps[a][0], comps[c][0]
            dm = abs(ga.cell[2] - gc.cell[2]) % M
            dm = min(dm, M - dm)
            if dm <= 1 and math.hypot(ga.pose[0] - gc.pose[0], ga.pose[1] - gc.pose[1]) < near_m:
                parent[find(a)] = find(c)
    groups: dict[int, list[tuple[Grasp, int]]] = {}
    for a, item in enumerate(comps):
        groups.setdefault(find(a), []).append(item)
    best = [
        max(items, key=lambda t: (t[1], t[0].quality, -t[0].cell[3], -t[0].cell[2]))[0]
        for items in groups.values()
    ]

    def order(g: Grasp) -> tuple[int, int, int, int, int]:
        return (-g.quality, g.cell[3], g.cell[2], g.cell[0], g.cell[1])

    return sorted((c[0] for c in comps), key=order), sorted(best, key=order), u
