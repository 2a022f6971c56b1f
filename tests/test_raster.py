"""Rasterisation: conservative cells, batch = per-polygon, boundaries, bands, meshes, pockets."""

from __future__ import annotations

import math
import re

import numpy as np
import pytest
import trimesh

from planners.geometry import Box, Mesh
from planners.raster import (
    ALL_HEIGHTS,
    NO_MARGINS,
    Band,
    Grid,
    Prism,
    RobotKernels,
    RobotMargins,
    SceneSolid,
    bands_from_breaks,
    contour_length,
    convex_batch_columns,
    exterior_boundary,
    orientations,
    outside_polygon,
    rasterise_convex_batch,
    rasterise_polygons,
    rasterise_scene,
    rasterise_shape,
    robot_kernels,
)

GRID = Grid((-1.03, -0.97), 0.1, (21, 23))


def random_polygons(seed: int, count: int) -> list[np.ndarray]:
    rng = np.random.default_rng(seed)
    out = []
    for t in range(count):
        c = rng.uniform(-0.8, 0.8, 2)
        kind = t % 3
        if kind == 0:
            hx, hy = rng.uniform(0.01, 0.5, 2)
            th = 0.0 if t % 5 == 0 else rng.uniform(-3, 3)
            rot = np.array([[math.cos(th), -math.sin(th)], [math.sin(th), math.cos(th)]])
            out.append(np.array([[-hx, -hy], [hx, -hy], [hx, hy], [-hx, hy]]) @ rot.T + c)
        elif kind == 1:
            p = c + rng.uniform(-0.5, 0.5, (3, 2))
            d1, d2 = p[1] - p[0], p[2] - p[0]
            out.append(p if d1[0] * d2[1] - d1[1] * d2[0] > 0 else p[::-1].copy())
        else:
            p = c + rng.uniform(-0.5, 0.5, (2, 2))
            if t % 7 == 2:
                p[1, 0] = p[0, 0]  # vertical segment
            out.append(p)
    return out


def test_rasterisation_is_conservative_and_only_marks_overlapped_cells() -> None:
    rng = np.random.default_rng(7)
    for poly in random_polygons(1, 60):
        if len(poly) < 3:
            continue
        mask = rasterise_polygons([poly], GRID)
        # every point inside the polygon lies in a marked cell
        w = rng.random((400, len(poly)))
        w /= w.sum(axis=1, keepdims=True)
        pts = w @ poly
        ij = GRID.cell_of(pts)
        ok = (ij[:, 0] >= 0) & (ij[:, 0] < 21) & (ij[:, 1] >= 0) & (ij[:, 1] < 23)
        assert mask[ij[ok, 0], ij[ok, 1]].all()
        # a marked cell never lies entirely outside the polygon's bounding box
        ii, jj = np.nonzero(mask)
        x, y = GRID.centres_x()[ii], GRID.centres_y()[jj]
        lo, hi = poly.min(axis=0), poly.max(axis=0)
        assert np.all(x + 0.05 > lo[0]) and np.all(x - 0.05 < hi[0])
        assert np.all(y + 0.05 > lo[1]) and np.all(y - 0.05 < hi[1])


@pytest.mark.parametrize("dilate", [0.0, 0.03])
def test_batch_scanline_equals_separating_axis_rasteriser(dilate: float) -> None:
    # also vertical edges lying on the strips' sides (a strip's left and right sides are
    # column boundaries less and plus the dilation), and a vertical segment on one
    r, x0 = GRID.resolution_m, GRID.origin_m[0]
    left, right = x0 + 4 * r - dilate, x0 + 9 * r + dilate
    on_sides = [
        np.array([[left, -0.31], [right, -0.31], [right, 0.22], [left, 0.22]]),
        np.array([[left, -0.2], [x0 + 11 * r - dilate, 0.1], [left, 0.4]]),
        np.array([[right, -0.5], [right, 0.35]]),
    ]
    for poly in random_polygons(2, 150) + on_sides:
        a = rasterise_polygons([poly], GRID, dilate_m=dilate)
        b = rasterise_convex_batch(poly[None], GRID, dilate_m=dilate)[0]
        np.testing.assert_array_equal(a, b)


@pytest.mark.parametrize("dilate", [0.0, 0.03, 0.05])
def test_column_intervals_equal_the_batch_mask(dilate: float) -> None:
    rng = np.random.default_rng(11)
    by_k: dict[int, list[np.ndarray]] = {}
    for poly in random_polygons(5, 240):
        by_k.setdefault(poly.shape[0], []).append(poly)
    # edges on cell boundaries too (the tolerance decides), and edges exactly at a row's
    # bound plus or minus the tolerance (ties: not marked)
    by_k[4].append(np.array([[-0.33, -0.27], [0.27, -0.27], [0.27, 0.43], [-0.33, 0.43]]))
    r, y0, tol = GRID.resolution_m, GRID.origin_m[1], 1e-9 * GRID.resolution_m
    lo = (y0 + 5 * r - dilate) + (r + 2 * dilate) - tol  # the top of row 5, less tol
    hi = (y0 + 12 * r - dilate) + tol  # the bottom of row 12, plus tol
    by_k[4].append(np.array([[-0.5, lo], [0.5, lo], [0.5, hi], [-0.5, hi]]))
    for polys in by_k.values():
        batch = np.stack(polys)
        w, h = 9, 13
        first = np.stack(
            [
                rng.integers(0, GRID.shape[0] - w + 1, len(polys)),
                rng.integers(0, GRID.shape[1] - h + 1, len(polys)),
            ],
            axis=1,
        )
        first[-1] = (2, 0)  # the last polygon's window holds rows 5 and 12
        mask = rasterise_convex_batch(batch, GRID, dilate_m=dilate, windows=(first, (w, h)))
        start, stop = convex_batch_columns(batch, GRID, dilate_m=dilate, windows=(first, (w, h)))
        rows = np.arange(GRID.shape[1])
        for b in range(len(polys)):
            for i in range(w):
                want = np.zeros(GRID.shape[1], dtype=bool)
                want[first[b, 1] : first[b, 1] + h] = mask[b, i]
                got = (rows >= start[b, i]) & (rows < stop[b, i])
                np.testing.assert_array_equal(got, want)
        assert mask.any() and not mask.all()


def test_edges_on_cell_boundaries_mark_no_extra_cells() -> None:
    g = Grid((0.0, 0.0), 1.0, (10, 10))
    box = Box((3.0, 4.5, 0.5), (2.0, 3.0, 1.0))  # x 2..4, y 3..6
    m = rasterise_shape(box, g, ALL_HEIGHTS[0])
    assert np.count_nonzero(m) == 6 and m[2:4, 3:6].all()


def test_exterior_boundary_and_contour_length() -> None:
    m = np.zeros((9, 9), dtype=bool)
    m[4, 4] = True
    ring = exterior_boundary(m)
    assert np.count_nonzero(ring) == 8 and not ring[4, 4]
    r = np.zeros((10, 10), dtype=bool)
    r[2:5, 3:7] = True  # 3 x 4
    assert contour_length(r) == 10
    assert np.count_nonzero(exterior_boundary(r)) == 5 * 6 - 12
    assert contour_length(np.zeros((3, 3), bool)) == 0


def test_boundary_and_contour_equal_scipy_morphology() -> None:
    from scipy import ndimage

    rng = np.random.default_rng(0)
    for _ in range(200):
        m = rng.random(rng.integers(1, 25, 2)) < rng.uniform(0.05, 0.9)
        dilated = ndimage.binary_dilation(m, structure=np.ones((3, 3), bool))
        np.testing.assert_array_equal(exterior_boundary(m), dilated & ~m)
        inner = ndimage.binary_erosion(m, structure=ndimage.generate_binary_structure(2, 1))
        assert contour_length(m) == int(np.count_nonzero(m & ~inner))


def test_bands_partition_heights_and_select_solids() -> None:
    bands = bands_from_breaks([0.03, 0.07], ("floor", "fork", "body"))
    assert bands[0].z_min_m == -math.inf and bands[-1].z_max_m == math.inf
    blade = Box((0, 0, 0.05), (1, 0.1, 0.04))
    assert [b.overlaps(blade.z_min_m, blade.z_max_m) for b in bands] == [False, True, False]
    with pytest.raises(ValueError, match="increasing"):
        bands_from_breaks([0.1, 0.05])
    with pytest.raises(ValueError):
        Band(1.0, 1.0)


def test_mesh_is_rasterised_with_its_section_filled() -> None:
    tm = trimesh.creation.box(extents=(0.8, 0.5, 1.0))
    tm.apply_translation((0.1, -0.2, 0.5))
    mesh = Mesh(np.asarray(tm.vertices), np.asarray(tm.faces))
    box = Box((0.1, -0.2, 0.5), (0.8, 0.5, 1.0))
    band = Band(0.2, 0.4)
    np.testing.assert_array_equal(
        rasterise_shape(mesh, GRID, band), rasterise_shape(box, GRID, band)
    )
    assert not rasterise_shape(mesh, GRID, Band(1.5, 2.0)).any()


def test_scene_without_augmentation_keeps_the_obstacles() -> None:
    # a collision test's scene (augmented=False): the same E* (obstacles, movable objects,
    # floor outline and border) in every band, AE* = E*, no grasp zones
    g = Grid((0.0, 0.0), 0.5, (24, 22))
    seg = np.array([[5.0, 5.0], [5.0, 8.0]])
    solids = [
        SceneSolid(
            Box((6.5, 6.5, 0.5), (3.0, 3.0, 1.0), 0.3, grasp_faces=("-x",)), "movable", (seg,)
        ),
        SceneSolid(Prism(np.array([[2.0, 7.0], [5.0, 8.0], [3.0, 10.0]]), 0.0, 0.3)),
        SceneSolid(Box((3.0, 3.0, 1.5), (1.0, 2.0, 1.0), -0.7)),
    ]
    bands = (Band(0.0, 0.25, "low"), Band(0.25, 1.2, "mid"), Band(1.2, 3.0, "high"))
    floor = np.array([[0.2, 0.1], [11.8, 0.3], [11.5, 10.8], [0.4, 10.6]])
    full = rasterise_scene(solids, g, bands, floor_polygon_m=floor)
    bare = rasterise_scene(solids, g, bands, floor_polygon_m=floor, augmented=False)
    np.testing.assert_array_equal(bare.e, full.e)
    np.testing.assert_array_equal(bare.movable, full.movable)
    np.testing.assert_array_equal(bare.ae, full.e.astype(np.int64))
    assert not bare.fm.any() and full.fm.any() and bare.v_grasp == 1
    assert bare.e[1].any() and not np.array_equal(bare.e[0], bare.e[2])


def test_scene_values_and_grasp_zone_on_the_exterior_boundary() -> None:
    g = Grid((0.0, 0.0), 1.0, (20, 20))
    seg = np.array([[5.0, 5.0], [5.0, 8.0]])  # the movable's -x face
    solids = [
        SceneSolid(Box((6.5, 6.5, 0.5), (3.0, 3.0, 1.0)), "movable", (seg,)),
        SceneSolid(Prism(np.array([[12.0, 12.0], [15.0, 12.0], [15.0, 14.0]]))),
    ]
    sc = rasterise_scene(solids, g)
    e, ae, fm = sc.e[0], sc.ae[0], sc.fm[0]
    assert e[5:8, 5:8].all() and e[0].all() and e[:, -1].all()  # object and border
    assert (ae[5:8, 5:8] == 2).all() and ae[4, 6] == sc.v_grasp  # FM left of the face
    assert fm[4, 4:9].all() and fm.sum() <= 9  # across the face (and round its ends)
    ii, jj = np.nonzero(fm)
    assert np.all(ii <= 6) and np.all((jj >= 4) & (jj <= 8))
    assert (fm <= exterior_boundary(sc.movable[0])).all()
    assert ae[13, 12] == 1 and ae[11, 12] == 1  # obstacle and its exterior boundary


def test_pallet_pockets_are_resolved_at_two_centimetres() -> None:
    from forklift_env.models import EPAL

    g = Grid((-0.71, -0.51), 0.02, (71, 51))
    fork = Band(0.03, 0.07)
    m = np.zeros(g.shape, dtype=bool)
    for b in EPAL.boxes():
        m |= rasterise_shape(b, g, fork)
    assert not any(b.name.startswith("bottom") and b.z_max_m > 0.03 for b in EPAL.boxes())
    # from the 800 mm side, along x: free rows between the block rows
    free_rows = ~m.any(axis=0)
    y = g.centres_y()
    for c in EPAL.pocket_centres_m("short"):
        in_pocket = np.abs(y - c) < 0.5 * EPAL.pocket_width_m("short")
        assert np.count_nonzero(free_rows & in_pocket) >= 10  # 227.5 mm -> >= 10 free cells


def test_thin_forks_are_drawn_anew_at_every_orientation() -> None:
    blade = Box((1.0, 0.2, 0.05), (1.15, 0.1, 0.04), name="blade", grasp_faces=("-y",))
    k = robot_kernels([blade], 0.04, orientations(64))
    counts = k.occupancy[0, :, 0].sum(axis=(1, 2))
    area_cells = 1.15 * 0.1 / 0.04**2
    assert counts.min() >= area_cells and counts.max() <= 3.5 * area_cells
    assert k.fa[0].any(axis=(2, 3)).all()  # the inner face is there at every angle
    # θ and θ + π are point reflections of each other about the origin cell: the half drawn
    # by reflection equals the same orientations drawn from the polygons
    np.testing.assert_array_equal(k.occupancy[0, 32:], k.occupancy[0, :32, :, ::-1, ::-1])
    anew = robot_kernels([blade], 0.04, orientations(64)[32:])  # not a symmetric set
    np.testing.assert_array_equal(anew.occupancy[0], k.occupancy[0, 32:])
    np.testing.assert_array_equal(anew.fa[0], k.fa[0, 32:])


def test_parts_drawn_before_give_the_same_kernels(monkeypatch) -> None:
    import planners.robot_kernels as rk

    truck = [
        Box((0.0, 0.0, 0.5), (0.9, 0.5, 1.0), name="body"),
        Box((0.6, 0.15, 0.05), (0.4, 0.08, 0.04), name="blade_l", grasp_faces=("-y",)),
        Box((0.6, -0.15, 0.05), (0.4, 0.08, 0.04), name="blade_r", grasp_faces=("+y",)),
    ]
    # the truck's parts higher up (other bands), with a load inside its radius
    lifted = [
        Box((*b.center_m[:2], b.center_m[2] + 0.2), b.size_m, b.yaw_rad, b.name, b.grasp_faces)
        for b in truck
    ] + [Box((0.5, 0.0, 0.2), (0.4, 0.3, 0.1), 0.3, name="deck")]
    bands = bands_from_breaks([0.1, 0.3])
    th = orientations(16)

    # then the truck with other orientations, bands, resolution, margins: drawn anew
    other = orientations(12)
    runs = [
        (truck, 0.05, th, bands, NO_MARGINS),
        (lifted, 0.05, th, bands, NO_MARGINS),
        (truck, 0.05, other, bands, NO_MARGINS),
        (truck, 0.05, th, ALL_HEIGHTS, NO_MARGINS),
        (truck, 0.04, th, bands, NO_MARGINS),
        (truck, 0.05, th, bands, RobotMargins(translation_m=0.002)),  # the same kernel grid
    ]

    def all_runs(n: int) -> list:
        rk._DRAWN.clear()
        rk._PART_JOBS.clear()
        return [robot_kernels(r, res, t, bands=b, margins=g) for r, res, t, b, g in runs[:n]]

    shared = all_runs(2)
    assert len(rk._DRAWN) == 3 + 2 + 1  # the truck's polygons and grasp faces once, the deck
    shared = all_runs(len(runs))
    assert shared[-1].size == shared[0].size  # only the dilation differs
    # the boxes' polygons kept by box, bands, margins and cell side (not by orientations)
    assert len(rk._PART_JOBS) == 3 + 4 + 0 + 3 + 3 + 3
    for kern, (robot, res, t, b, g) in zip(shared, runs, strict=True):
        rk._DRAWN.clear()
        rk._PART_JOBS.clear()
        alone = robot_kernels(robot, res, t, bands=b, margins=g)
        np.testing.assert_array_equal(kern.occupancy, alone.occupancy)
        np.testing.assert_array_equal(kern.fa, alone.fa)
    assert shared[0].occupancy[0, :, 0].any() and not shared[1].occupancy[0, :, 0].any()
    # a bound on the cells kept: the oldest drawings go
    monkeypatch.setattr(rk, "_DRAWN_BYTES", 1)
    all_runs(2)
    assert len(rk._DRAWN) == 1


def test_reflected_half_equals_the_orientations_drawn_alone() -> None:
    # a symmetric set of orientations draws its first half and reflects it onto the
    # second: the same occupancy, FA and FA levels as each half drawn directly (a set that
    # is not symmetric), for a robot of boxes with weighted grasp faces, a prism and a mesh,
    # at two spreads, with growth
    import planners.robot_kernels as rk

    body = Box((0.0, 0.0, 0.5), (0.9, 0.5, 1.0), 0.1, name="body")
    deck = Prism(np.array([[0.2, -0.3], [0.7, -0.2], [0.5, 0.3]]), 0.0, 0.3, name="deck")
    tri = trimesh.creation.box(extents=(0.3, 0.2, 0.4))
    tri.apply_translation((-0.5, 0.1, 0.2))
    mesh = Mesh(np.asarray(tri.vertices), np.asarray(tri.faces), "mesh")

    def robot(spread: float) -> list:
        return [
            body,
            deck,
            mesh,
            Box((0.6, 0.5 * spread, 0.05), (0.4, 0.08, 0.04), name="blade_l", grasp_faces=("-y",)),
            Box(
                (0.6, -0.5 * spread, 0.05),
                (0.4, 0.08, 0.04),
                name="blade_r",
                grasp_faces=("+y", "+x"),
                grasp_weight=1.5,
            ),
        ]

    bands = bands_from_breaks([0.1, 0.3])
    margins = RobotMargins(translation_m=0.02, rotation_rad=0.05, clearance_m=0.01)
    th = orientations(24)
    rk._DRAWN.clear()
    both = robot_kernels(robot, 0.05, th, (0.3, 0.5), bands, margins=margins, v_grasp=7)
    assert both.fa.any() and len(both.fa_levels) == 1
    for part in (slice(0, 12), slice(12, 24)):
        rk._DRAWN.clear()
        alone = robot_kernels(robot, 0.05, th[part], (0.3, 0.5), bands, margins=margins, v_grasp=7)
        np.testing.assert_array_equal(alone.occupancy, both.occupancy[:, part])
        np.testing.assert_array_equal(alone.fa, both.fa[:, part])
        for (v, mask), (w, full) in zip(alone.fa_levels, both.fa_levels, strict=True):
            assert v == w
            np.testing.assert_array_equal(mask, full[:, part])


def test_kernels_without_grasp_zones_have_the_same_occupancy() -> None:
    # the collision-only kernels of the navigation C-spaces: the same robot cells, FA empty
    # (FA cells are robot cells, so the occupancy alone is the robot of a collision test)
    import planners.robot_kernels as rk
    from forklift_env.models import FORKLIFT

    parts = FORKLIFT.parts(FORKLIFT.insert_lift_m, FORKLIFT.spread_min_m)
    bands = bands_from_breaks([0.1, 0.3, 1.2])
    margins = RobotMargins(translation_m=0.05, rotation_rad=0.02, clearance_m=0.01)
    th = orientations(32)
    rk._DRAWN.clear()
    full = robot_kernels(parts, 0.1, th, bands=bands, margins=margins, v_grasp=1)
    rk._DRAWN.clear()
    bare = robot_kernels(parts, 0.1, th, bands=bands, margins=margins, v_grasp=1, grasp_zones=False)
    assert full.fa.any() and not bare.fa.any() and bare.fa_levels == ()
    assert full.grasp_zones and not bare.grasp_zones
    assert not (full.fa & ~full.occupancy).any()
    np.testing.assert_array_equal(bare.occupancy, full.occupancy)
    np.testing.assert_array_equal(bare.occupancy, full.occupancy | full.fa)
    assert (bare.centre, bare.v_grasp, bare.radius_m) == (full.centre, full.v_grasp, full.radius_m)


@pytest.mark.parametrize("n_theta, turn", [(16, 0.0), (12, 0.1), (7, 0.0)])
def test_collision_kernels_are_the_runs_of_the_drawn_occupancy(n_theta, turn) -> None:
    # the runs found from the parts' column intervals are the runs of the dense occupancy
    # (``stack_runs``, order included) of the same robot drawn as ``robot_kernels``: boxes
    # overlapping and touching, one inside another, a prism, parts in some bands only, a
    # part used at one spread only; symmetric orientations (half drawn, half reflected),
    # others, an odd count; and a robot with a mesh (drawn densely)
    import planners.robot_kernels as rk
    from planners.cspace_points import RunStack, stack_runs
    from planners.robot_kernels import collision_kernels

    body = Box((0.0, 0.0, 0.5), (0.9, 0.5, 1.0), 0.1, name="body")
    beside = Box((0.55, 0.0, 0.5), (0.2, 0.3, 1.0), name="beside")  # touches the body
    inner = Box((0.0, 0.0, 0.5), (0.3, 0.2, 0.6), name="inner")
    deck = Prism(np.array([[0.2, -0.3], [0.7, -0.2], [0.5, 0.3]]), 0.0, 0.3, name="deck")

    def robot(spread: float) -> list:
        blade = Box((0.8, 0.5 * spread, 0.05), (0.5, 0.06, 0.04), 0.02, name="blade")
        extra = [Box((-0.6, 0.0, 1.5), (0.2, 0.2, 0.2), name="top")] if spread > 0.4 else []
        return [body, beside, inner, deck, blade, *extra]

    tri = trimesh.creation.box(extents=(0.3, 0.2, 0.4))
    tri.apply_translation((-0.5, 0.1, 0.2))
    mesh = Mesh(np.asarray(tri.vertices), np.asarray(tri.faces), "mesh")
    bands = bands_from_breaks([0.1, 0.3, 1.2])
    margins = RobotMargins(translation_m=0.025, rotation_rad=0.1, clearance_m=0.01)
    th = orientations(n_theta) + turn
    for parts in (robot, lambda s: [*robot(s), mesh]):
        rk._DRAWN.clear()
        dense = robot_kernels(
            parts, 0.05, th, (0.3, 0.5), bands, margins=margins, v_grasp=1, grasp_zones=False
        )
        rk._DRAWN.clear()
        runs = collision_kernels(parts, 0.05, th, (0.3, 0.5), bands, margins=margins)
        assert isinstance(runs.occupancy, RunStack)
        want_runs, want_starts = stack_runs(dense.occupancy, dense.half_turn)
        assert runs.occupancy.runs.dtype == np.int32 and runs.occupancy.runs.shape[0] > 0
        np.testing.assert_array_equal(runs.occupancy.runs, want_runs)
        np.testing.assert_array_equal(runs.occupancy.starts, want_starts)
        np.testing.assert_array_equal(runs.occupancy.dense(), dense.occupancy)
        again = runs.robot_kernels()
        np.testing.assert_array_equal(again.occupancy, dense.occupancy)
        assert not again.fa.any() and not dense.fa.any()
        assert (again.v_grasp, again.grasp_zones, again.half_turn, again.fa_levels) == (
            dense.v_grasp,
            dense.grasp_zones,
            dense.half_turn,
            dense.fa_levels,
        )
        assert (runs.centre, runs.radius_m, runs.size, runs.half_turn) == (
            dense.centre,
            dense.radius_m,
            dense.size,
            dense.half_turn,
        )
    # the same errors as the dense kernels
    thin = [Box((0.0, 0.0, 0.5), (0.02, 0.9, 1.0))]  # less than two cells across
    for bad, limit in (([body], 1e3), (thin, 2e9)):
        with pytest.raises(ValueError) as want:
            robot_kernels(bad, 0.05, th, bands=bands, v_grasp=1, grasp_zones=False, max_bytes=limit)
        with pytest.raises(ValueError, match=re.escape(str(want.value))):
            collision_kernels(bad, 0.05, th, bands=bands, max_bytes=limit)


def test_union_connected_equals_one_labelling_of_the_stack() -> None:
    # the stacked tiles' count against one labelling of the whole (P, M, K, K) stack,
    # 8-connected within a slice only: connected, split and empty slices, cells on the
    # slices' edges (next to the neighbouring tile's), diagonal contacts
    from scipy import ndimage

    from planners.grid import EIGHT
    from planners.robot_kernels import _unions_connected

    def reference(occ: np.ndarray) -> bool:
        union = np.asarray(occ.any(axis=2), dtype=bool)
        structure = np.zeros((3, 3, 3, 3), dtype=bool)
        structure[1, 1] = EIGHT
        count = ndimage.label(union, structure=structure)[1]
        return int(count) == int(union.any(axis=(2, 3)).sum())

    rng = np.random.default_rng(11)
    seen = set()
    for trial in range(60):
        P, M, nb, K = int(rng.integers(1, 3)), int(rng.integers(1, 90)), int(rng.integers(1, 4)), 7
        occ = np.zeros((P, M, nb, K, K), dtype=bool)
        occ[..., 2:5, 2:5] = True  # one blob per slice
        if trial % 3:  # a few cells elsewhere: some touch the blob, some do not
            occ |= rng.random(occ.shape) < (0.004 if trial % 2 else 0.02)
        if trial % 5 == 0:
            occ[0, 0] = False  # an empty slice
        if trial % 7 == 0:
            occ[..., 0, :] = occ[..., K - 1, :] = True  # the tiles' first and last rows
            occ[..., 1:-1, 0] = True
        if trial % 11 == 0:
            occ[..., 2:5, 2:5] = False
            occ[..., 1, 1] = occ[..., 0, 0] = True  # a diagonal contact only
        want = reference(occ)
        seen.add(want)
        assert _unions_connected(occ) == want
    assert seen == {True, False}


def test_scenes_sharing_solids_rasterise_as_each_alone() -> None:
    # footprints drawn for one scene are kept for the next on the same grid: every bitmap
    # is the one of the scene rasterised with nothing kept (another grid draws anew)
    from planners import scene_bitmaps

    rng = np.random.default_rng(21)
    boxes = [
        Box(
            (*rng.uniform(-0.8, 0.8, 2), 0.3),
            (*rng.uniform(0.05, 0.5, 2), 0.6),
            float(rng.uniform(-3, 3)),
            f"b{k}",
            grasp_faces=("+x",) if k % 4 == 0 else (),
        )
        for k in range(16)
    ]
    deck = Prism(np.array([[0.1, 0.1], [0.6, 0.2], [0.3, 0.7]]), 0.0, 0.4)
    bands = [Band(0.0, 0.25, "low"), Band(0.25, 2.0, "high")]
    other = Grid((-1.01, -0.99), 0.05, (41, 41))
    scenes = [
        [SceneSolid(b, "movable" if k < 3 else "obstacle") for k, b in enumerate(boxes[:10])],
        [SceneSolid(b) for b in boxes[4:]] + [SceneSolid(deck, "movable")],
        [SceneSolid(b) for b in boxes],
    ]
    for grid in (GRID, other, GRID):
        for solids in scenes:
            kept = rasterise_scene(solids, grid, bands)
            scene_bitmaps._FOOTPRINTS.clear()
            alone = rasterise_scene(solids, grid, bands)
            for name in ("e", "ae", "movable", "fm"):
                np.testing.assert_array_equal(getattr(kept, name), getattr(alone, name))
    assert 0 < len(scene_bitmaps._FOOTPRINTS) <= 17
    (_, cells) = next(iter(scene_bitmaps._FOOTPRINTS.values()))
    assert not cells.flags.writeable


def _window_every_edge(poly: np.ndarray, grid: Grid, dilate_m: float):
    """``polygon_window`` testing every edge normal (none skipped), the reference."""
    r = grid.resolution_m
    h = 0.5 * r + float(dilate_m)
    tol = 1e-9 * r
    x0, y0 = grid.origin_m
    nx, ny = grid.shape
    lo, hi = poly.min(axis=0), poly.max(axis=0)
    i0 = max(0, math.floor((lo[0] - h - x0) / r - 0.5) + 1)
    i1 = min(nx - 1, math.ceil((hi[0] + h - x0) / r - 0.5) - 1)
    j0 = max(0, math.floor((lo[1] - h - y0) / r - 0.5) + 1)
    j1 = min(ny - 1, math.ceil((hi[1] + h - y0) / r - 0.5) - 1)
    if i1 < i0 or j1 < j0:
        return None
    cx = x0 + (np.arange(i0, i1 + 1) + 0.5) * r
    cy = y0 + (np.arange(j0, j1 + 1) + 0.5) * r
    sel = ((cx[:, None] + h - lo[0]) > tol) & ((hi[0] - (cx[:, None] - h)) > tol)
    sel = sel & ((cy[None, :] + h - lo[1]) > tol) & ((hi[1] - (cy[None, :] - h)) > tol)
    edges = np.roll(poly, -1, axis=0) - poly
    for e in edges[:1] if len(poly) == 2 else edges:
        n = np.array([-e[1], e[0]])
        norm = math.hypot(n[0], n[1])
        if norm <= 1e-15:
            continue
        n = n / norm
        proj = poly @ n
        c = cx[:, None] * n[0] + cy[None, :] * n[1]
        ext = h * (abs(n[0]) + abs(n[1]))
        sel &= ((c + ext - proj.min()) > tol) & ((proj.max() - (c - ext)) > tol)
    return (i0, j0), sel


def test_axis_aligned_edges_need_no_test_of_their_own() -> None:
    # polygon_window skips the normals of axis-aligned edges (their test is the bounding
    # box's): the same cells as testing every edge, for boxes on cell boundaries and half
    # cells, boxes anywhere, rotated boxes and segments (some axis-aligned), grown or not
    from planners.rasterise import _OVERLAP_TOL, polygon_window

    assert _OVERLAP_TOL == 1e-9
    rng = np.random.default_rng(3)
    grids = [GRID, Grid((0.0, 0.0), 0.1, (60, 60)), Grid((-1.55, -1.55), 0.02, (155, 155))]
    for t in range(400):
        g = grids[t % 3]
        r, o = g.resolution_m, np.array(g.origin_m)
        kind = t % 4
        if kind < 2:
            if kind == 0:
                x, y = o + rng.integers(0, 16, 2) * 0.5 * r
                w, h = rng.integers(1, 12, 2) * 0.5 * r
            else:
                x, y = o + rng.uniform(0.0, 1.5, 2)
                w, h = rng.uniform(0.01, 0.8, 2)
            poly = np.array([[x, y], [x + w, y], [x + w, y + h], [x, y + h]])
        elif kind == 2:
            c, (hx, hy), th = o + rng.uniform(0.3, 1.5, 2), rng.uniform(0.02, 0.5, 2), t * 0.37
            rot = np.array([[math.cos(th), -math.sin(th)], [math.sin(th), math.cos(th)]])
            poly = np.array([[-hx, -hy], [hx, -hy], [hx, hy], [-hx, hy]]) @ rot.T + c
        else:
            start, d = o + rng.uniform(0.2, 1.5, 2), rng.uniform(-0.5, 0.5, 2)
            d[t % 2] = 0.0 if t % 8 == 3 else d[t % 2]
            poly = np.array([start, start + d])
        for dilate in (0.0, 0.05 * r, 0.25 * r):
            got, want = (
                polygon_window(poly, g, dilate_m=dilate),
                _window_every_edge(poly, g, dilate),
            )
            assert (got is None) == (want is None)
            if got is not None and want is not None:
                assert got[0] == want[0]
                np.testing.assert_array_equal(got[1], want[1])


def test_union_connected_of_reflected_halves() -> None:
    # kernels whose second half of orientations reflects the first label the first half
    # only: the same answer as labelling every slice, and a second half that is not the
    # reflection (an extra cell far from the robot) is labelled too
    import dataclasses

    from planners.robot_kernels import _unions_connected

    blade = Box((1.3, 0.2, 0.05), (1.15, 0.1, 0.04), name="blade")  # 0.2 m off the body
    body = Box((0.0, 0.0, 0.5), (0.9, 0.5, 1.0), name="body")
    for parts in ([blade, body], [body]):
        k = robot_kernels(parts, 0.05, orientations(16))
        assert k.half_turn and np.array_equal(k.occupancy[:, 8:], k.occupancy[:, :8, :, ::-1, ::-1])
        assert k.union_connected() == _unions_connected(k.occupancy)
        assert not robot_kernels(parts, 0.05, orientations(15)).half_turn
        split = k.occupancy.copy()
        split[0, 12, 0, 0, 0] = True  # orientation 12 only: not a reflection any more
        odd = dataclasses.replace(k, occupancy=split, half_turn=False)
        assert not odd.union_connected() and not _unions_connected(split)
        assert k.union_connected() == (len(parts) == 1)  # the blade lies off the body
    # a stray cell at the last orientation of the first half and its reflection: still a
    # reflected stack, and not connected
    stray = k.occupancy.copy()
    size = stray.shape[-1]
    stray[0, 7, 0, 0, 0] = stray[0, 15, 0, size - 1, size - 1] = True
    assert np.array_equal(stray[:, 8:], stray[:, :8, :, ::-1, ::-1])
    assert not dataclasses.replace(k, occupancy=stray, half_turn=False).union_connected()


def test_grid_rejects_bad_values() -> None:
    with pytest.raises(ValueError, match="resolution_m"):
        Grid((0.0, 0.0), 0.0, (3, 3))
    with pytest.raises(ValueError, match="resolution_m"):
        Grid((0.0, 0.0), float("nan"), (3, 3))
    with pytest.raises(ValueError, match="shape"):
        Grid((0.0, 0.0), 0.1, (0, 3))
    with pytest.raises(ValueError, match="bounds_m"):
        Grid.covering((0, 0, 0, 1), 0.1)
    assert Grid.covering((-10, -10, 10, 10), 0.1).shape == (200, 200)


def test_planners_import_neither_pybullet_nor_forklift_env() -> None:
    import subprocess
    import sys

    code = (
        "import sys\n"
        "import planners.raster, planners.cspace, planners.grasps, planners.collision\n"
        "import planners.pallet_grasps, planners.grasp_figure\n"
        "bad = [m for m in sys.modules if m.split('.')[0] in ('pybullet', 'forklift_env')]\n"
        "assert not bad, bad\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True)


def test_outside_polygon_marks_the_cells_with_a_corner_outside() -> None:
    # every cell corner against every edge (the cross product of the corner and the edge,
    # 1e-12 of slack), CCW and CW, corners on the grid's lines, a polygon past the grid
    rng = np.random.default_rng(21)
    grid = Grid((-1.05, -0.95), 0.1, (23, 19))
    xs = grid.origin_m[0] + np.arange(24) * 0.1
    ys = grid.origin_m[1] + np.arange(20) * 0.1
    X, Y = np.meshgrid(xs, ys, indexing="ij")
    square = np.array([[xs[3], ys[2]], [xs[15], ys[2]], [xs[15], ys[17]], [xs[3], ys[17]]])
    triangle = np.array([[0.0, 0.0], [1.7, 0.0], [1.0, 1.2]])
    turned = [
        triangle @ np.array([[c, s], [-s, c]]) + rng.uniform(-1.5, 1.5, 2)
        for c, s in [(0.6, 0.8), (-0.8, 0.6), (0.28, -0.96)]
    ]
    for p in [square, square[::-1], *turned, turned[0][::-1]]:
        area = 0.5 * np.sum(p[:, 0] * np.roll(p[:, 1], -1) - np.roll(p[:, 0], -1) * p[:, 1])
        inside = np.ones(X.shape, dtype=bool)
        for a, b in zip(p, np.roll(p, -1, axis=0), strict=True):
            cross = (b[0] - a[0]) * (Y - a[1]) - (b[1] - a[1]) * (X - a[0])
            inside &= np.sign(area) * cross >= -1e-12
        want = ~(inside[:-1, :-1] & inside[1:, :-1] & inside[:-1, 1:] & inside[1:, 1:])
        got = outside_polygon(p, grid)
        np.testing.assert_array_equal(got, want)
        assert got.any() and not got.all()


def test_parts_inside_others_are_not_drawn_and_change_no_cell(monkeypatch) -> None:
    # boxes strictly inside another box's grown footprint, in no band or spread beyond it
    # and without grasp faces, are left out: the same stacks as every part drawn, with
    # growth, at orientations with and without the half-turn symmetry, at two spreads
    import planners.robot_kernels as rk

    body = Box((0.0, 0.0, 0.5), (1.2, 0.7, 1.0), 0.05, name="body")
    inner = Box((0.2, 0.1, 0.4), (0.3, 0.2, 0.4), 0.4, name="inner")
    flush = Box((0.45, 0.0, 0.5), (0.3, 0.7, 1.0), 0.05, name="flush")  # shares body's edges
    higher = Box((-0.2, 0.0, 1.5), (0.3, 0.2, 0.4), name="higher")  # above the body
    faced = Box((-0.3, -0.1, 0.5), (0.2, 0.2, 0.2), name="faced", grasp_faces=("+x",))
    seat = Box((-0.3, 0.15, 0.6), (0.2, 0.2, 0.2), name="seat")  # inside body, not higher

    def robot(spread: float) -> list:
        blade = Box((0.8, spread, 0.05), (0.4, 0.08, 0.04), name="blade", grasp_faces=("-y",))
        # the tip inside the blade at one spread only: not inside at every spread it is in
        tip = Box((0.9, 0.0, 0.05), (0.1, 0.04, 0.04), name="tip")
        return [body, inner, flush, higher, faced, seat, blade, tip]

    bands = bands_from_breaks([0.1, 1.2])
    margins = RobotMargins(translation_m=0.025, rotation_rad=math.pi / 16, clearance_m=0.01)
    left_out: list[set[str]] = []
    original = rk._covered_parts

    def spy(uniq, *a):
        found = original(uniq, *a)
        left_out.append({uniq[u].name for u in found})
        return found

    monkeypatch.setattr(rk, "_covered_parts", spy)

    def draw(th: np.ndarray, zones: bool) -> RobotKernels:
        rk._DRAWN.clear()
        rk._PART_JOBS.clear()
        return robot_kernels(robot, 0.05, th, (0.0, 0.2), bands, margins=margins, grasp_zones=zones)

    for th in (orientations(16), orientations(12) + 0.1):
        for zones in (True, False):
            left_out.clear()
            fewer = draw(th, zones)
            assert left_out == [{"inner", "seat"} | (set() if zones else {"faced"})]
            monkeypatch.setattr(rk, "_COVER_MARGIN_M", math.inf)  # nothing left out
            every = draw(th, zones)
            monkeypatch.setattr(rk, "_COVER_MARGIN_M", 1e-9)
            assert left_out[-1] == set()
            np.testing.assert_array_equal(fewer.occupancy, every.occupancy)
            np.testing.assert_array_equal(fewer.fa, every.fa)
            assert fewer.occupancy.any() and (fewer.fa.any() == zones)


def test_vertex_extremes_equal_numpys_reductions() -> None:
    from planners.robot_kernels import _vertex_extremes

    rng = np.random.default_rng(12)
    for k in (1, 2, 4, 7):
        polys = rng.normal(0.0, 3.0, (33, k, 2))
        low, high = _vertex_extremes(polys)
        np.testing.assert_array_equal(low, polys.min(axis=1))
        np.testing.assert_array_equal(high, polys.max(axis=1))
        many = rng.normal(0.0, 3.0, (5, 33, k, 2))  # several jobs' polygons at once
        low, high = _vertex_extremes(many)
        np.testing.assert_array_equal(low, many.min(axis=2))
        np.testing.assert_array_equal(high, many.max(axis=2))


def test_rotated_polygons_are_einsums_values() -> None:
    # the drawn polygons' vertices, bit for bit (signed zeros too: einsum's sums of -0.0
    # are +0.0), at the kernels' orientations and at random ones
    from planners.robot_kernels import _rotated_polygons

    rng = np.random.default_rng(4)
    for n in range(40):
        local = rng.uniform(-2.0, 2.0, (int(rng.integers(2, 7)), 2))
        if n % 3 == 0:
            local[0] = (0.0, -0.0)
            local[-1] = (-0.0, -0.0)
        th = orientations(16) if n % 2 else rng.uniform(-math.pi, math.pi, 9)
        rots = np.stack(
            [np.stack([np.cos(th), -np.sin(th)], -1), np.stack([np.sin(th), np.cos(th)], -1)], -2
        )
        want = np.einsum("kd,med->mke", local, rots)
        got = _rotated_polygons(local, rots)
        np.testing.assert_array_equal(got, want)
        np.testing.assert_array_equal(np.signbit(got), np.signbit(want))
        both = _rotated_polygons(np.stack([local, -local]), rots)  # several polygons at once
        for a, poly in enumerate((local, -local)):
            want = np.einsum("kd,med->mke", poly, rots)
            np.testing.assert_array_equal(both[a], want)
            np.testing.assert_array_equal(np.signbit(both[a]), np.signbit(want))
