"""Forklift grasps on an EPAL pallet (thesis §5.3) and the kept C-space as a collision test.

Every check against the 3-D world uses exact box geometry written here (separating axes on
the footprints, overlap of the z-ranges), independent of the rasteriser.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from forklift_env.models import EPAL, FORKLIFT
from planners.collision import CSpace, build_cspace
from planners.geometry import Box, boxes_placed, relative
from planners.pallet_grasps import (
    PalletGrasps,
    forklift_bands,
    pallet_grasp_zones,
    pocket_spreads,
    synthesise_pallet_grasps,
    wheel_boxes,
)
from planners.raster import Grid

WHEELS = wheel_boxes(FORKLIFT.wheels())
LIFT = FORKLIFT.insert_lift_m
LIMITS = (FORKLIFT.spread_min_m, FORKLIFT.spread_max_m)


def truck(spread: float) -> list[Box]:
    return FORKLIFT.boxes(LIFT, spread) + WHEELS


FLOOR = (-10.0, -10.0, 10.0, 10.0)


def synth(pose, obstacles=(), floor=FLOOR) -> PalletGrasps:
    pallet = boxes_placed(EPAL.boxes(), pose)
    return synthesise_pallet_grasps(
        truck, pallet, pose, list(obstacles), floor_bounds_m=floor, spread_limits_m=LIMITS
    )


# --------------------------------------------------------------------------------------------
# exact geometry


def _axes(c: np.ndarray) -> np.ndarray:
    e = np.roll(c, -1, axis=-2) - c  # (..., 4, 2) edges
    n = np.stack([-e[..., 1], e[..., 0]], axis=-1)
    return n[..., :2, :] / np.linalg.norm(n[..., :2, :], axis=-1, keepdims=True)


def overlaps(a: list[Box], b: list[Box]) -> np.ndarray:
    """(len(a), len(b)) bool: boxes overlapping with positive volume or touching in 2-D
    while their z-ranges overlap."""
    ca = np.stack([x.footprint() for x in a])[:, None]  # (A, 1, 4, 2)
    cb = np.stack([x.footprint() for x in b])[None]  # (1, B, 4, 2)
    axes = np.concatenate(
        [
            np.broadcast_to(_axes(ca), (len(a), len(b), 2, 2)),
            np.broadcast_to(_axes(cb), (len(a), len(b), 2, 2)),
        ],
        axis=2,
    )  # (A, B, 4, 2)
    pa = np.einsum("abkd,ajd->abkj", axes, ca[:, 0])  # (A, B, 4 axes, 4 corners)
    pb = np.einsum("abkd,bjd->abkj", axes, cb[0])
    sep = (pa.max(-1) < pb.min(-1)) | (pb.max(-1) < pa.min(-1))
    za = np.array([[x.z_min_m, x.z_max_m] for x in a])
    zb = np.array([[x.z_min_m, x.z_max_m] for x in b])
    zover = (za[:, None, 0] < zb[None, :, 1]) & (zb[None, :, 0] < za[:, None, 1])
    return ~sep.any(axis=-1) & zover


def truck_world(pose, spread: float) -> list[Box]:
    return boxes_placed(truck(spread), pose)


def pocket_intervals(side: str) -> list[tuple[float, float]]:
    w = EPAL.pocket_width_m(side)
    return [(c - 0.5 * w, c + 0.5 * w) for c in EPAL.pocket_centres_m(side)]


def check_grasp(g, pallet_pose, scene: list[Box], resolution: float = 0.02) -> str:
    """The face the grasp enters by; asserts no contact, forks in pockets, heel at the face."""
    parts = truck_world(g.pose, g.spread_m)
    assert not overlaps(parts, scene).any(), "the truck touches the scene at a grasp"
    return check_forks(g, pallet_pose, resolution)


def check_forks(g, pallet_pose, resolution: float = 0.02) -> str:
    """The face the grasp enters by; asserts forks centred in pockets and heel at the face."""
    x, y, th = relative(pallet_pose, g.pose)
    # truck axis in the pallet frame: along ±x enters a short (800 mm) face, ±y a long face
    c, s = math.cos(th), math.sin(th)
    side = "short" if abs(c) > 0.99 else "long"
    assert abs(c) > 0.99 or abs(s) > 0.99, "not square to a face"
    for sign in (-1.0, 1.0):
        # the fork's centre line, across the face it enters by (pallet frame)
        fork = (
            y + sign * 0.5 * g.spread_m * c if side == "short" else x - sign * 0.5 * g.spread_m * s
        )
        assert min(abs(fork - pc) for pc in EPAL.pocket_centres_m(side)) <= resolution + 1e-9
        half_w = 0.5 * FORKLIFT.fork_width_m
        assert any(lo + half_w <= fork <= hi - half_w for lo, hi in pocket_intervals(side))
    # heel: front face of the shanks, at most 5 cm in front of the face, never inside
    half = 0.5 * (EPAL.length_m if side == "short" else EPAL.width_m)
    depth = abs(x * c + y * s)  # distance of the truck origin from the pallet centre
    gap = depth - FORKLIFT.heel_x_m - half
    assert 0.0 < gap <= 0.05, f"heel {gap:.3f} m from the face"
    return ("-x" if c > 0 else "+x") if side == "short" else ("-y" if s > 0 else "+y")


# --------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def free_floor() -> PalletGrasps:
    return synth((0.0, 0.0, 0.0))


def test_zones_and_spreads_of_an_epal() -> None:
    assert pocket_spreads(EPAL.boxes()) == pytest.approx((0.3725, 0.5275))
    segs = pallet_grasp_zones(EPAL.boxes())
    assert len(segs) == 4
    lengths = sorted(float(np.linalg.norm(s[1] - s[0])) for s in segs)
    assert lengths == pytest.approx([0.60, 0.60, 0.91, 0.91])
    assert [b.name for b in forklift_bands(truck(0.4))] == ["floor", "fork", "body"]


def test_free_pallet_has_one_grasp_per_face_centred_and_fully_inserted(free_floor) -> None:
    g = free_floor.grasps
    scene = boxes_placed(EPAL.boxes(), (0.0, 0.0, 0.0))
    faces = [check_grasp(q, (0.0, 0.0, 0.0), scene) for q in g]
    assert sorted(faces) == ["+x", "+y", "-x", "-y"]
    by_face = dict(zip(faces, g, strict=True))
    assert by_face["-x"].spread_m == pytest.approx(0.3725)
    assert by_face["+y"].spread_m == pytest.approx(0.5275)
    # symmetric pallet, symmetric grid: opposite faces have the same quality
    assert by_face["-x"].quality == by_face["+x"].quality
    assert by_face["-y"].quality == by_face["+y"].quality
    assert "cspace" in free_floor.timings_s
    assert all(c.quality >= free_floor.threshold for c in free_floor.candidates)


def test_rotated_pallet_gives_the_same_grasps_in_its_frame() -> None:
    pose = (1.3, -0.7, 0.5)
    res = synth(pose)
    scene = boxes_placed(EPAL.boxes(), pose)
    faces = sorted(check_grasp(q, pose, scene) for q in res.grasps)
    assert faces == ["+x", "+y", "-x", "-y"]


def test_wall_next_to_a_face_removes_that_side() -> None:
    wall = Box((-1.5, 0.0, 1.5), (0.2, 6.0, 3.0), name="wall")  # 0.8 m beyond the -x face
    res = synth((0.0, 0.0, 0.0), [wall])
    scene = boxes_placed(EPAL.boxes(), (0.0, 0.0, 0.0)) + [wall]
    faces = sorted(check_grasp(q, (0.0, 0.0, 0.0), scene) for q in res.grasps)
    assert faces == ["+x", "+y", "-y"]


def test_another_pallet_and_a_column_near_the_pallet_are_respected() -> None:
    # a fixed pallet 0.3 m beyond the +y face (no room to stand), a column by the -x face
    other = boxes_placed(EPAL.boxes(), (0.0, 1.1, 0.0))
    column = Box((-2.0, 0.9, 2.0), (0.5, 0.5, 4.0), name="column")
    res = synth((0.0, 0.0, 0.0), other + [column])
    scene = boxes_placed(EPAL.boxes(), (0.0, 0.0, 0.0)) + other + [column]
    faces = sorted(check_grasp(q, (0.0, 0.0, 0.0), scene) for q in res.grasps)
    assert "+y" not in faces and {"-y", "+x"} <= set(faces)


def test_pallet_against_the_floor_edge_has_no_grasp_from_outside() -> None:
    res = synth((0.0, 0.0, 0.0), floor=(-0.9, -10.0, 10.0, 10.0))
    scene = boxes_placed(EPAL.boxes(), (0.0, 0.0, 0.0))
    faces = sorted(check_grasp(q, (0.0, 0.0, 0.0), scene) for q in res.grasps)
    assert faces == ["+x", "+y", "-y"]


def test_bad_input() -> None:
    pal = boxes_placed(EPAL.boxes(), (0.0, 0.0, 0.0))
    with pytest.raises(ValueError, match="pallet_pose"):
        synthesise_pallet_grasps(truck, pal, (0.0, float("nan"), 0.0))
    with pytest.raises(ValueError, match="pallet"):
        synthesise_pallet_grasps(truck, [], (0.0, 0.0, 0.0))
    with pytest.raises(ValueError, match="blade"):
        synthesise_pallet_grasps(lambda s: WHEELS, pal, (0.0, 0.0, 0.0))
    with pytest.raises(ValueError, match="spreads_m"):
        synthesise_pallet_grasps(truck, pal, (0.0, 0.0, 0.0), spreads_m=[])
    with pytest.raises(ValueError, match="resolution_m=0.05 does not resolve the pallet"):
        synthesise_pallet_grasps(truck, pal, (0.0, 0.0, 0.0), resolution_m=0.05)
    with pytest.raises(ValueError, match="n_theta"):
        synthesise_pallet_grasps(truck, pal, (0.0, 0.0, 0.0), n_theta=0)


# --------------------------------------------------------------------------------------------
# the collision test


def small_scene() -> list[Box]:
    return (
        boxes_placed(EPAL.boxes(), (0.5, 0.4, 0.3))
        + boxes_placed(EPAL.boxes(), (-2.0, -2.5, 0.0))
        + [
            Box((0.0, 4.0, 1.5), (8.0, 0.2, 3.0), name="wall"),
            Box((-3.0, 1.5, 2.0), (0.4, 0.4, 4.0), name="column"),
            Box((3.0, -3.0, 0.3), (0.8, 0.6, 0.6), 0.7, name="crate"),
        ]
    )


@pytest.fixture(scope="module")
def cspace() -> CSpace:
    grid = Grid.covering((-5.0, -5.0, 5.0, 5.0), 0.1)
    parts = truck(0.4)
    return build_cspace(parts, small_scene(), grid, 64, bands=forklift_bands(parts))


def test_cspace_is_sound_against_exact_geometry_and_tight(cspace) -> None:
    rng = np.random.default_rng(3)
    k = 3000
    poses = np.column_stack(
        [rng.uniform(-5, 5, k), rng.uniform(-5, 5, k), rng.uniform(-math.pi, math.pi, k)]
    )
    free = cspace.are_free(poses)
    scene = small_scene()
    actually_free = np.zeros(k, dtype=bool)
    for n, q in enumerate(poses):
        parts = truck_world(q, 0.4)
        corners = np.vstack([p.footprint() for p in parts])
        inside = corners.min() > -5.0 and corners.max() < 5.0
        actually_free[n] = inside and not overlaps(parts, scene).any()
    assert free.sum() > 300
    assert not (free & ~actually_free).any(), "a pose called free is in contact"
    occupied = ~free
    false_occupied = (occupied & actually_free).sum() / occupied.sum()
    assert false_occupied <= 0.25, false_occupied


def test_cspace_single_and_batch_queries_and_metadata(cspace) -> None:
    q = np.array([[-4.0, -4.0, 0.0], [0.0, -4.2, 0.0], [99.0, 0.0, 0.0]])
    batch = cspace.are_free(q)
    assert [cspace.is_free(p) for p in q] == list(batch)
    assert not batch[2]  # off the floor
    assert cspace(q).tolist() == batch.tolist()
    assert cspace.free_bits.dtype == np.uint8 and cspace.nbytes == 64 * 100 * 13
    assert cspace.margin_rad == pytest.approx(math.pi / 64, rel=1e-5)
    assert cspace.translation_margin_m == pytest.approx(0.05, rel=1e-5)
    assert 0.05 < cspace.margin_m < 0.2
    assert cspace.theta_index(math.pi) == cspace.theta_index(-math.pi) == 0
    with pytest.raises(ValueError, match="finite"):
        cspace.are_free([[0.0, float("nan"), 0.0]])
    with pytest.raises(ValueError, match="shape"):
        cspace.are_free(np.zeros((2, 2)))
    with pytest.raises(ValueError, match="spread_index"):
        cspace.are_free(q, spread_index=3)


def test_memory_guard_of_the_collision_test() -> None:
    grid = Grid((0.0, 0.0), 0.001, (100_000, 100_000))
    with pytest.raises(ValueError, match="GB"):
        build_cspace(truck(0.4), [], grid, 256, bands=forklift_bands(truck(0.4)))


# --------------------------------------------------------------------------------------------
# in the pybullet world

BUILT_IN = ("thesis", "aisles", "loading")
RANDOM = tuple(f"random:{seed}" for seed in range(20))


def scene_parts(scene):
    others = list(scene.obstacle_solids())
    for p in scene.pallets:
        if p.movable and p.id != scene.task.pallet:
            others.extend(p.boxes())
    return others, scene.task_pallet


@pytest.mark.parametrize("name", BUILT_IN + RANDOM)
def test_grasps_have_no_contact_in_pybullet(name: str) -> None:
    from forklift_env import World, load_scene

    scene = load_scene(name)
    others, pallet = scene_parts(scene)
    res = synthesise_pallet_grasps(
        truck,
        pallet.boxes(),
        pallet.pose,
        others,
        floor_bounds_m=scene.bounds,
        spread_limits_m=LIMITS,
        n_theta=16,
    )
    assert res.grasps, f"{name}: no grasp"
    with World(scene) as world:
        for g in res.grasps:
            world.set_forklift(g.pose, lift_m=LIFT, spread_m=g.spread_m)
            assert world.forklift_contacts() == [], f"{name}: contact at {g}"
            check_forks(g, pallet.pose)


def _inside(pose, bounds) -> bool:
    corners = np.vstack([p.footprint() for p in truck_world(pose, 0.4)])
    return bool(
        corners[:, 0].min() > bounds[0]
        and corners[:, 1].min() > bounds[1]
        and corners[:, 0].max() < bounds[2]
        and corners[:, 1].max() < bounds[3]
    )


def test_navigation_cspace_is_sound_and_tight_in_pybullet() -> None:
    from forklift_env import World, load_scene

    scene = load_scene("thesis")
    others, pallet = scene_parts(scene)
    parts = truck(0.4)
    grid = Grid.covering(scene.bounds, scene.resolution_m)
    cs = build_cspace(parts, others + pallet.boxes(), grid, 256, bands=forklift_bands(parts))
    rng = np.random.default_rng(11)
    x0, y0, x1, y1 = scene.bounds
    poses = np.column_stack(
        [
            rng.uniform(x0, x1, 6000),
            rng.uniform(y0, y1, 6000),
            rng.uniform(-math.pi, math.pi, 6000),
        ]
    )
    free = cs.are_free(poses)
    called_free = poses[free][:1000]
    called_occupied = poses[~free][:1000]
    assert len(called_free) == 1000 and len(called_occupied) == 1000
    with World(scene) as world:

        def contact_free(q) -> bool:
            world.set_forklift(q, lift_m=LIFT, spread_m=0.4)
            return not world.forklift_contacts()

        assert all(contact_free(q) for q in called_free), "a pose called free is in contact"
        actually_free = [q for q in called_occupied if _inside(q, scene.bounds) and contact_free(q)]
    assert len(actually_free) <= 100, f"{len(actually_free)} of 1000 occupied poses are free"


def test_grasp_figure_is_written(free_floor, tmp_path) -> None:
    from planners.grasp_figure import draw_grasp_figure

    best = free_floor.grasps[0]
    xy, ace = free_floor.boundary_points(best.cell[3], best.cell[2])
    assert len(xy) == len(ace) > 0
    out = tmp_path / "grasps.png"
    pallet = boxes_placed(EPAL.boxes(), (0.0, 0.0, 0.0))
    draw_grasp_figure(
        out,
        [Box((0.0, 3.0, 1.0), (4.0, 0.2, 2.0))],
        free_floor.grasps,
        movable=pallet,
        robot_at_spread=truck,
        boundary=(xy, ace),
        title="free pallet",
    )
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    empty = tmp_path / "none.png"
    draw_grasp_figure(empty, [], [])
    assert empty.stat().st_size > 0
