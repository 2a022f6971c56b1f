"""The pybullet World: construction from scenes, names, kinematic state, contacts, rays, pictures."""

from __future__ import annotations

import gc
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from forklift_env.asset_paths import asset_path
from forklift_env.models import EPAL, FORKLIFT
from forklift_env.scene import builtin_scene_names, load_scene
from forklift_env.world import CONTACT_DISTANCE_M, FORKLIFT_JOINTS, Contact, World

RANDOM_SEEDS = range(50)


@pytest.fixture(scope="module")
def thesis() -> Any:
    return load_scene("thesis")


@pytest.fixture()
def world(thesis: Any) -> Any:
    with World(thesis) as w:
        yield w


def _lateral(pose: tuple[float, float, float], forward: float, left: float) -> np.ndarray:
    """World (x, y) of a point ``forward``/``left`` (m) of a floor pose."""
    x, y, yaw = pose
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([x + c * forward - s * left, y + s * forward + c * left])


# --------------------------------------------------------------------------- construction


@pytest.mark.parametrize("name", builtin_scene_names())
def test_builtin_scene_builds_without_contacts(name: str) -> None:
    scene = load_scene(name)
    world = World(scene)
    try:
        assert world.contacts() == []
        # nothing sinks into the floor either: wheels and pallets only touch it
        assert world.contacts(include_floor=True) == []
    finally:
        world.close()


@pytest.mark.parametrize("seed", RANDOM_SEEDS)
def test_random_scene_builds_without_contacts(seed: int) -> None:
    scene = load_scene(f"random:{seed}")
    with World(scene) as world:
        assert world.contacts(include_floor=True) == []


def test_bodies_are_named(world: World, thesis: Any) -> None:
    names = world.body_names
    expected = {"floor", "forklift"}
    expected |= {f"pallet:{p.id}" for p in thesis.pallets}
    expected |= {f"obstacle:{i}:{o.kind}" for i, o in enumerate(thesis.obstacles)}
    assert set(names) == expected
    assert len(set(names.values())) == len(names)
    for name, body in names.items():
        assert world.name_of(body) == name
        assert world.body_id(name) == body
    with pytest.raises(KeyError, match="12345"):
        world.name_of(12345)
    with pytest.raises(KeyError, match="pallet:nope"):
        world.body_id("pallet:nope")


def test_joint_and_link_maps(world: World) -> None:
    assert set(world.joint_index) == set(FORKLIFT_JOINTS)
    assert world.link_index["chassis"] == -1
    assert world.fork_link_ids == (world.link_index["fork_left"], world.link_index["fork_right"])
    assert world.fork_link_ids == (world.joint_index["fork_left"], world.joint_index["fork_right"])


def test_initial_state_is_the_scene(world: World, thesis: Any) -> None:
    assert world.forklift_pose() == pytest.approx(thesis.forklift.pose, abs=1e-9)
    assert world.forklift_lift_m() == pytest.approx(FORKLIFT.insert_lift_m)
    assert world.forklift_spread_m() == pytest.approx(FORKLIFT.spread_min_m)
    for p in thesis.pallets:
        assert world.pallet_pose(p.id) == pytest.approx((*p.pose, 0.0), abs=1e-9)


# --------------------------------------------------------------------------- kinematics


@pytest.mark.parametrize("pose", [(1.0, 2.0, 0.0), (-3.5, 4.25, 2.0), (0.0, -6.0, -3.0)])
def test_forklift_base_frame_is_the_front_axle_centre(
    world: World, pose: tuple[float, float, float]
) -> None:
    lift, spread = 0.7, 0.5
    world.set_forklift(pose, lift, spread)
    assert world.forklift_pose() == pytest.approx(pose, abs=1e-9)
    assert world.link_position("forklift", "chassis") == pytest.approx((*pose[:2], 0.0), abs=1e-9)
    f = FORKLIFT
    wheels = {
        "front_left_wheel": (0.0, 0.5 * f.front_track_m, f.front_wheel_radius_m),
        "front_right_wheel": (0.0, -0.5 * f.front_track_m, f.front_wheel_radius_m),
        "rear_left_wheel": (-f.wheelbase_m, 0.5 * f.rear_track_m, f.rear_wheel_radius_m),
        "rear_right_wheel": (-f.wheelbase_m, -0.5 * f.rear_track_m, f.rear_wheel_radius_m),
    }
    for link, (forward, left, z) in wheels.items():
        got = world.link_position("forklift", link)
        assert got[:2] == pytest.approx(_lateral(pose, forward, left), abs=1e-6), link
        assert got[2] == pytest.approx(z, abs=1e-6), link
    assert world.link_position("forklift", "carriage") == pytest.approx((*pose[:2], lift), abs=1e-6)
    fork = world.link_position("forklift", "fork_left")
    assert fork[:2] == pytest.approx(_lateral(pose, 0.0, 0.5 * spread), abs=1e-6)
    assert fork[2] == pytest.approx(lift, abs=1e-6)
    assert world.forklift_lift_m() == pytest.approx(lift)
    assert world.forklift_spread_m() == pytest.approx(spread)


def test_forklift_blades_rest_where_the_lift_says(world: World) -> None:
    """At lift 0 the blade undersides touch the floor, at lift 1 mm they clear it."""
    pose = (0.0, -3.0, 0.0)
    world.set_forklift(pose, 0.0, 0.4)
    touching = world.forklift_contacts(include_floor=True, distance_m=1e-6)
    assert {"fork_left", "fork_right"} <= {c.link_a for c in touching if c.body_b == "floor"}
    world.set_forklift(pose, 0.001, 0.4)
    near = world.forklift_contacts(include_floor=True, distance_m=1e-6)
    assert not {"fork_left", "fork_right"} & {c.link_a for c in near}


def test_steering_and_wheel_joints(world: World) -> None:
    steer = 0.5
    world.set_forklift((0.0, 0.0, 0.0), 0.1, 0.4, steer_rad=steer, wheel_angle_rad=1.0)
    joints = world.forklift_joint_positions()
    left, right = joints["rear_left_steer"], joints["rear_right_steer"]
    assert 0.0 < left < steer < right <= FORKLIFT.max_steer_rad + 1e-12  # Ackermann, right inner
    # both rear axles point at the same turning centre on the front axle line
    f = FORKLIFT
    centre_left = 0.5 * f.rear_track_m - f.wheelbase_m / math.tan(left)
    if right < FORKLIFT.max_steer_rad:
        assert centre_left == pytest.approx(-0.5 * f.rear_track_m - f.wheelbase_m / math.tan(right))
    assert joints["front_left_wheel"] == pytest.approx(1.0)
    ratio = f.front_wheel_radius_m / f.rear_wheel_radius_m
    assert joints["rear_left_wheel"] == pytest.approx(ratio)
    world.set_forklift((0.0, 0.0, 0.0), 0.1, 0.4)
    assert world.forklift_joint_positions()["rear_left_steer"] == 0.0


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"lift_m": FORKLIFT.lift_max_m + 0.01}, "lift_m"),
        ({"lift_m": -0.01}, "lift_m"),
        ({"spread_m": FORKLIFT.spread_min_m - 0.01}, "spread_m"),
        ({"spread_m": float("nan")}, "spread_m"),
        ({"steer_rad": 1.2}, "steer_rad"),
        ({"pose": (0.0, 0.0)}, "pose"),
        ({"pose": (0.0, float("inf"), 0.0)}, r"pose\[1\]"),
    ],
)
def test_set_forklift_rejects_bad_values(world: World, kwargs: dict[str, Any], field: str) -> None:
    args: dict[str, Any] = {"pose": (0.0, 0.0, 0.0), "lift_m": 0.1, "spread_m": 0.4}
    args.update(kwargs)
    with pytest.raises(ValueError, match=field):
        world.set_forklift(**args)


def test_steering_limit_follows_the_scene_turning_radius() -> None:
    raw = {
        "bounds": [-10, -10, 10, 10],
        "forklift": {"pose": [-6.0, -6.0, 0.0], "min_turn_radius": 1.2},
        "pallets": [{"id": "P", "pose": [0.0, 0.0, 0.0]}],
        "task": {"pallet": "P", "goal": [5.0, 5.0, 0.0]},
    }
    with World(load_scene(raw)) as world:
        assert world.max_steer_rad == pytest.approx(math.atan(FORKLIFT.wheelbase_m / 1.2))
        world.set_forklift((0.0, -5.0, 0.0), 0.1, 0.4, steer_rad=-world.max_steer_rad)
        with pytest.raises(ValueError, match="steer_rad"):
            world.set_forklift((0.0, -5.0, 0.0), 0.1, 0.4, steer_rad=world.max_steer_rad + 0.01)


def test_pallet_pose_round_trip_and_errors(world: World, thesis: Any) -> None:
    movable = thesis.task.pallet
    world.set_pallet(movable, (1.5, -2.5, 2.5), z_m=0.3)
    assert world.pallet_pose(movable) == pytest.approx((1.5, -2.5, 2.5, 0.3), abs=1e-9)
    lo, hi = world.aabb(f"pallet:{movable}")
    assert lo[2] == pytest.approx(0.3, abs=2e-3)
    assert hi[2] == pytest.approx(0.3 + EPAL.height_m, abs=2e-3)
    with pytest.raises(KeyError, match="'nope'"):
        world.set_pallet("nope", (0.0, 0.0, 0.0))
    with pytest.raises(KeyError, match="'nope'"):
        world.pallet_pose("nope")
    fixed = next(p.id for p in thesis.pallets if not p.movable)
    with pytest.raises(ValueError, match=f"'{fixed}' is fixed"):
        world.set_pallet(fixed, (0.0, 0.0, 0.0))
    with pytest.raises(ValueError, match="z_m"):
        world.set_pallet(movable, (0.0, 0.0, 0.0), z_m=float("nan"))


# --------------------------------------------------------------------------- contacts


def test_forklift_into_the_wall_is_a_contact(world: World) -> None:
    # thesis wall: x = 9.0 +- 0.1 from y = -9 to 9; the fork tips reach 1.71 m ahead
    world.set_forklift((8.0, 0.0, 0.0), 0.1, 0.4)
    hits = world.forklift_contacts()
    assert hits, "forks through the wall must be a contact"
    assert all(isinstance(c, Contact) for c in hits)
    assert {(c.body_a, c.body_b) for c in hits} == {("forklift", "obstacle:0:wall")}
    assert {c.link_a for c in hits} == {"fork_left", "fork_right"}
    assert all(c.link_b == "wall" and c.distance_m < CONTACT_DISTANCE_M for c in hits)
    # the same from the general query, and the chassis across the wall
    world.set_forklift((9.0, 0.0, math.pi / 2), 0.1, 0.4)
    hits = world.contacts()
    assert "chassis" in {c.link_a for c in hits if c.body_b == "obstacle:0:wall"}
    assert world.contacts(ignore_pairs=[("obstacle:0:wall", "forklift")]) == []
    # just clear of the wall's face: no contact
    world.set_forklift((8.9 - FORKLIFT.fork_tip_x_m - 0.001, 0.0, 0.0), 0.1, 0.4)
    assert world.forklift_contacts() == []


def test_forklift_into_a_pallet_names_both(world: World, thesis: Any) -> None:
    pallet = thesis.pallet("B4")  # fixed, at (3.0, 7.5), yaw 0
    deck_z = EPAL.height_m - EPAL.board_thickness_m  # blades 40 mm thick cut the top deck
    world.set_forklift((pallet.pose[0] - 1.5, pallet.pose[1], 0.0), deck_z, 0.4)
    hits = world.forklift_contacts()
    assert {c.body_b for c in hits} == {"pallet:B4"}
    assert {c.link_b for c in hits} == {"pallet"}


def test_carried_pallet_does_not_touch_the_floor(world: World, thesis: Any) -> None:
    pid = thesis.task.pallet
    lift = FORKLIFT.carry_lift_m
    spread = 2 * EPAL.pocket_centres_m("short")[1]  # forks in the pockets of the short side
    truck = (0.0, -6.0, 0.3)
    world.set_forklift(truck, lift, spread)
    x, y = _lateral(truck, FORKLIFT.heel_x_m + 0.5 * EPAL.length_m + 0.01, 0.0)
    under_cross_boards = EPAL.pocket_height_m("short")[1]  # blades lift the cross boards
    z = lift + FORKLIFT.fork_thickness_m - under_cross_boards
    world.set_pallet(pid, (x, y, truck[2]), z_m=z)
    assert world.pallet_pose(pid) == pytest.approx((x, y, truck[2], z), abs=1e-9)
    assert world.contacts([f"pallet:{pid}"], include_floor=True) == []
    assert world.contacts(include_floor=True) == []  # the blades only touch the cross boards
    resting = world.contacts([f"pallet:{pid}"], distance_m=1e-6)
    assert {(c.body_b, c.link_b) for c in resting} == {
        ("forklift", "fork_left"),
        ("forklift", "fork_right"),
    }
    # the check itself works: a pallet sunk into the floor is reported
    world.set_pallet(pid, (x, y, truck[2]), z_m=-0.01)
    sunk = world.contacts([f"pallet:{pid}"], include_floor=True)
    assert ("floor", "floor") in {(c.body_b, c.link_b) for c in sunk}
    assert world.contacts([f"pallet:{pid}"], include_floor=False) == []


def test_contact_arguments_are_checked(world: World) -> None:
    with pytest.raises(KeyError, match="nobody"):
        world.contacts(["nobody"])
    with pytest.raises(KeyError, match="ghost"):
        world.contacts(ignore_pairs=[("forklift", "ghost")])
    with pytest.raises(ValueError, match="pairs"):
        world.contacts(ignore_pairs=["forklift"])  # type: ignore[list-item]


def test_mesh_obstacle_is_concave(tmp_path: Path) -> None:
    """A rack mesh collides as a triangle mesh: a pallet fits on its first deck."""
    raw = {
        "name": "mesh",
        "bounds": [-10, -10, 10, 10],
        "forklift": {"pose": [-6.0, -6.0, 0.0]},
        "pallets": [{"id": "P", "pose": [-3.0, 5.0, 0.0]}],
        "obstacles": [
            {"kind": "mesh", "file": str(asset_path("warehouse/rack.obj")), "pose": [3, 3, 0.3]}
        ],
        "task": {"pallet": "P", "goal": [5.0, -5.0, 0.0]},
    }
    with World(load_scene(raw)) as world:
        assert "obstacle:0:mesh" in world.body_names
        assert world.contacts(include_floor=True) == []
        deck_top = 4.5 / 3 + 0.03  # first beam level of the 4.5 m, 3 level rack + deck
        world.set_pallet("P", (3.0, 3.0, 0.3), z_m=deck_top + 0.001)
        assert world.contacts() == []  # inside the bay, which a convex hull would fill
        world.set_pallet("P", (3.0, 3.0, 0.3), z_m=deck_top - 0.01)
        hits = world.contacts()
        assert [(c.body_a, c.body_b) for c in hits] == [("pallet:P", "obstacle:0:mesh")]
        assert hits[0].distance_m == pytest.approx(-0.01, abs=1e-4)


# --------------------------------------------------------------------------- rays, pictures


def test_ray_test_batch(world: World) -> None:
    origins = np.array([[0.0, -2.0, 1.0], [0.0, -2.0, 1.0], [0.0, -2.0, 5.0]])
    ends = np.array([[20.0, -2.0, 1.0], [0.0, -2.0, -1.0], [0.0, -2.0, 6.0]])
    fractions = world.ray_test_batch(origins, ends)
    assert fractions.shape == (3,)
    assert fractions == pytest.approx([8.9 / 20.0, 0.5, 1.0], abs=1e-6)  # wall, floor, sky


def test_ray_test_batch_many_rays(world: World) -> None:
    n = 20000  # more than one pybullet batch
    xy = np.column_stack([np.linspace(-5.0, 5.0, n), np.full(n, -3.0)])
    origins = np.column_stack([xy, np.full(n, 2.0)])
    ends = np.column_stack([xy, np.full(n, -2.0)])
    assert world.ray_test_batch(origins, ends) == pytest.approx(np.full(n, 0.5), abs=1e-6)


def test_ray_test_batch_rejects_bad_shapes(world: World) -> None:
    with pytest.raises(ValueError, match=r"\(n, 3\)"):
        world.ray_test_batch(np.zeros((4, 2)), np.zeros((4, 2)))
    with pytest.raises(ValueError, match=r"\(n, 3\)"):
        world.ray_test_batch(np.zeros((4, 3)), np.zeros((5, 3)))


def test_render_top_and_chase(world: World, thesis: Any) -> None:
    top = world.render("top", width=160, height=120)
    assert top.shape == (120, 160, 3) and top.dtype == np.uint8
    # the top view is orthographic over the floor: find a column where it should be
    xmin, ymin, xmax, ymax = thesis.bounds
    half_w = max(0.5 * (xmax - xmin), 0.5 * (ymax - ymin) * 160 / 120)
    half_h = half_w * 120 / 160

    def pixel(x: float, y: float) -> np.ndarray:
        col = int((x - 0.5 * (xmin + xmax) + half_w) / (2 * half_w) * 160)
        row = int((0.5 * (ymin + ymax) + half_h - y) / (2 * half_h) * 120)
        return top[row, col].astype(int)

    floor, column = pixel(-4.0, -4.0), pixel(2.5, -5.0)
    assert np.abs(floor - column).sum() > 60
    chase = world.render("chase", width=64, height=48)
    assert chase.shape == (48, 64, 3) and chase.dtype == np.uint8
    assert chase.std() > 5.0
    with pytest.raises(ValueError, match="camera"):
        world.render("side")
    with pytest.raises(ValueError, match="width"):
        world.render("top", width=0)


# --------------------------------------------------------------------------- lifetime


def test_two_worlds_do_not_interfere(thesis: Any) -> None:
    a, b = World(thesis), World(load_scene("aisles"))
    try:
        a.set_forklift((1.0, 2.0, 0.5), 0.3, 0.4)
        b.set_forklift((-2.0, 3.0, -1.0), 0.6, 0.6)
        assert a.forklift_pose() == pytest.approx((1.0, 2.0, 0.5), abs=1e-9)
        assert b.forklift_pose() == pytest.approx((-2.0, 3.0, -1.0), abs=1e-9)
        assert a.forklift_lift_m() == pytest.approx(0.3)
        assert b.forklift_spread_m() == pytest.approx(0.6)
        a.set_forklift((8.0, 0.0, 0.0), 0.1, 0.4)  # into a's wall; b has no wall there
        b.set_forklift((8.0, 0.0, 0.0), 0.1, 0.4)
        assert a.forklift_contacts() and not b.forklift_contacts()
        a.close()
        assert b.forklift_pose() == pytest.approx((8.0, 0.0, 0.0), abs=1e-9)
        assert b.render("top", 32, 24).shape == (24, 32, 3)
        b.set_pallet("P1", (-3.0, -1.5, 0.0))
        assert b.pallet_pose("P1") == pytest.approx((-3.0, -1.5, 0.0, 0.0), abs=1e-9)
    finally:
        a.close()
        b.close()


def test_close_is_idempotent_and_final(thesis: Any) -> None:
    world = World(thesis)
    assert not world.closed
    world.close()
    world.close()
    assert world.closed
    with pytest.raises(RuntimeError, match="closed"):
        world.forklift_pose()
    with pytest.raises(RuntimeError, match="closed"):
        world.contacts()
    with World(thesis) as inner:
        inner.forklift_pose()
    assert inner.closed


def test_dropping_an_open_world_is_safe(thesis: Any) -> None:
    world = World(thesis)
    del world
    gc.collect()
    with World(thesis) as again:
        assert again.contacts() == []


def test_world_takes_a_scene_name_and_refuses_other_types() -> None:
    with World("thesis") as w:
        assert "pallet:M1" in w.body_names
        with pytest.raises(ValueError, match="at most 8192 pixels"):
            w.render(width=100_000, height=100_000)
    with pytest.raises(TypeError, match="scene must be a Scene"):
        World(3)  # type: ignore[arg-type]
