"""Every box of every obstacle is collision geometry in the simulator.

pybullet keeps only the first 16 children of a compound shape and the first 127 links of a
body, silently; these tests compare what the ``World`` holds with the scene's boxes, and
compare the truck's contacts with those of an independent pybullet world that holds every
box as a body of its own.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from typing import Any

import numpy as np
import pybullet
import pytest

from forklift_env.asset_paths import asset_path
from forklift_env.scene import MAX_OBSTACLE_BOXES, MeshObstacle, Rack, Scene, load_scene
from forklift_env.world import (
    COMPOUND_SHAPE_LIMIT,
    CONTACT_DISTANCE_M,
    MAX_BODY_BOXES,
    OBSTACLE_PREFIX,
    URDF_FLAGS,
    World,
)
from planners.geometry import Box

MESH_FILE = asset_path("pallet/epal.obj")


def _scene(
    obstacles: list[dict[str, Any]], bounds: list[float] | None = None, resolution: float = 0.1
) -> Scene:
    return load_scene(
        {
            "name": "shapes",
            "bounds": bounds or [-12.0, -8.0, 12.0, 8.0],
            "resolution": resolution,
            "forklift": {"pose": [0.0, -4.0, math.pi / 2]},
            "pallets": [{"id": "P", "pose": [8.0, -5.5, 0.0]}],
            "obstacles": obstacles,
            "task": {"pallet": "P", "goal": [-8.0, -5.5, 0.0]},
        }
    )


#: A 17 m rack: 7 bays, so its 16 uprights fill one compound and its beams and decks are
#: beyond it.
LONG_RACK = {"kind": "rack", "center": [0.0, 3.0], "size": [17.0, 1.1, 4.5], "levels": 3}

KIND_SCENES: dict[str, list[dict[str, Any]]] = {
    "wall": [{"kind": "wall", "start": [-10.0, 6.0], "end": [10.0, 7.0]}],
    "column": [{"kind": "column", "center": [5.0, 5.0], "size": [0.6, 0.4], "height": 4.0}],
    "box": [{"kind": "box", "center": [-5.0, 5.0], "size": [1.0, 2.0, 0.5], "yaw": 0.3}],
    "rack": [{"kind": "rack", "center": [0.0, 3.0], "size": [5.0, 1.1, 4.0], "yaw": 0.1}],
    "long_rack": [LONG_RACK],
    "tall_rack": [{"kind": "rack", "center": [0.0, 3.0], "size": [22.0, 1.2, 12.0], "levels": 20}],
    "two_racks": [
        {"kind": "rack", "center": [0.0, 2.0], "size": [20.0, 1.0, 6.0], "levels": 6},
        {"kind": "rack", "center": [1.0, 5.5], "size": [18.0, 1.0, 5.0], "yaw": math.pi},
    ],
    "mesh": [{"kind": "mesh", "file": str(MESH_FILE), "pose": [-6.0, 4.0, 0.2]}],
}


def _box_key(center: Any, size: Any, yaw: float) -> tuple[float, ...]:
    """A box's centre, sides and footprint corners (sorted), rounded to 1e-5 m: equal for
    boxes that occupy the same space whatever their yaw's half-turn."""
    corners = Box(tuple(center), tuple(size), yaw).footprint()
    ordered = sorted(tuple(np.round(c, 5)) for c in corners)
    return (*np.round(center, 5), *np.round(size, 5), *(v for c in ordered for v in c))


def _shape_yaw(orientation: tuple[float, float, float, float]) -> float:
    x, y, z, w = orientation
    assert abs(x) < 1e-6 and abs(y) < 1e-6, "obstacle boxes only turn about z"
    return 2.0 * math.atan2(z, w)


def _world_boxes(world: World, name: str) -> list[tuple[float, ...]]:
    shapes = world.collision_shapes(name)
    assert {s.geometry for s in shapes} == {"box"}
    return sorted(_box_key(s.center_m, s.size_m, _shape_yaw(s.orientation)) for s in shapes)


def _check_world_holds_every_box(scene: Scene) -> int:
    """Assert each obstacle body holds exactly its scene obstacle's boxes; the most boxes
    of one obstacle."""
    count = 0
    with World(scene) as world:
        for i, obstacle in enumerate(scene.obstacles):
            name = f"{OBSTACLE_PREFIX}{i}:{obstacle.kind}"
            if isinstance(obstacle, MeshObstacle):
                assert [s.geometry for s in world.collision_shapes(name)] == ["mesh"]
                continue
            expected = sorted(_box_key(b.center_m, b.size_m, b.yaw_rad) for b in obstacle.boxes())
            assert _world_boxes(world, name) == expected, name
            count = max(count, len(expected))
    return count


@pytest.mark.parametrize("kind", sorted(KIND_SCENES))
def test_every_obstacle_box_is_collision_geometry(kind: str) -> None:
    scene = _scene(KIND_SCENES[kind])
    most = _check_world_holds_every_box(scene)
    if kind in ("long_rack", "tall_rack", "two_racks"):
        assert most > COMPOUND_SHAPE_LIMIT  # more than one compound


@pytest.mark.parametrize("name", ["thesis", "aisles", "loading", "random:101", "random:7"])
def test_shipped_and_random_scenes_hold_every_box(name: str) -> None:
    _check_world_holds_every_box(load_scene(name))


def test_largest_obstacle_fits_one_body() -> None:
    """A rack of (nearly) ``MAX_OBSTACLE_BOXES`` parts keeps all of them: beyond pybullet's
    127 links it would lose boxes again."""
    assert MAX_OBSTACLE_BOXES <= MAX_BODY_BOXES
    levels = 20
    bays = (MAX_OBSTACLE_BOXES - 3 * levels + 1) // 2 - 1  # 2 (bays + 1) + 3 levels - 1
    length = 0.1 + 2.8 * bays
    rack = {"kind": "rack", "center": [0.0, 3.0], "size": [length, 1.1, 12.0], "levels": levels}
    half = 0.5 * length + 1.0
    scene = _scene([rack], bounds=[-half, -6.0, half, 6.0], resolution=0.25)
    assert _check_world_holds_every_box(scene) == 2 * (bays + 1) + 3 * levels - 1


# --------------------------------------------------------------------------- contacts


class _BoxWorld:
    """An independent pybullet world: the truck's URDF and every scene box as a body of its
    own (no compound shapes), posed like the truck of a ``World``."""

    def __init__(self, scene: Scene) -> None:
        self.client = pybullet.connect(pybullet.DIRECT)
        c = self.client
        self.truck = pybullet.loadURDF(
            str(asset_path("forklift/forklift.urdf")), flags=URDF_FLAGS, physicsClientId=c
        )
        self.inertial = pybullet.getDynamicsInfo(self.truck, -1, physicsClientId=c)[3:5]
        self.joints = {
            pybullet.getJointInfo(self.truck, j, physicsClientId=c)[1].decode(): j
            for j in range(pybullet.getNumJoints(self.truck, physicsClientId=c))
        }
        self.links = {-1: "chassis"} | {
            j: pybullet.getJointInfo(self.truck, j, physicsClientId=c)[12].decode()
            for j in self.joints.values()
        }
        self.boxes: list[int] = []
        for obstacle in scene.obstacles:
            for b in obstacle.boxes():
                shape = pybullet.createCollisionShape(
                    pybullet.GEOM_BOX, halfExtents=[0.5 * s for s in b.size_m], physicsClientId=c
                )
                orn = pybullet.getQuaternionFromEuler((0.0, 0.0, b.yaw_rad))
                body = pybullet.createMultiBody(0.0, shape, -1, b.center_m, orn, physicsClientId=c)
                self.boxes.append(body)

    def pose_like(self, world: World) -> None:
        c = self.client
        x, y, yaw = world.forklift_pose()
        frame = ((x, y, 0.0), (0.0, 0.0, math.sin(0.5 * yaw), math.cos(0.5 * yaw)))
        pos, orn = pybullet.multiplyTransforms(*frame, *self.inertial, physicsClientId=c)
        pybullet.resetBasePositionAndOrientation(self.truck, pos, orn, physicsClientId=c)
        for name, value in world.forklift_joint_positions().items():
            pybullet.resetJointState(self.truck, self.joints[name], value, physicsClientId=c)

    def truck_links_hit(self) -> dict[str, float]:
        """Truck link -> deepest signed distance (m) to any obstacle box, for every link
        closer than the contact distance."""
        hits: dict[str, float] = {}
        for body in self.boxes:
            for p in pybullet.getClosestPoints(
                self.truck, body, CONTACT_DISTANCE_M, physicsClientId=self.client
            ):
                if p[8] < CONTACT_DISTANCE_M:
                    link = self.links[p[3]]
                    hits[link] = min(hits.get(link, 0.0), p[8])
        return hits

    def close(self) -> None:
        pybullet.disconnect(self.client)


def _world_truck_links_hit(world: World) -> dict[str, float]:
    hits: dict[str, float] = {}
    for c in world.forklift_contacts():
        if c.body_b.startswith(OBSTACLE_PREFIX):
            hits[c.link_a] = min(hits.get(c.link_a, 0.0), c.distance_m)
    return hits


@pytest.fixture()
def long_rack() -> Iterator[tuple[World, _BoxWorld]]:
    scene = _scene([LONG_RACK])
    world, boxes = World(scene), _BoxWorld(scene)
    yield world, boxes
    world.close()
    boxes.close()


def _assert_same_hits(world: World, boxes: _BoxWorld) -> dict[str, float]:
    boxes.pose_like(world)
    ours, theirs = _world_truck_links_hit(world), boxes.truck_links_hit()
    assert sorted(ours) == sorted(theirs), world.forklift_pose()
    for link, depth in theirs.items():
        # pybullet's multiplyTransforms (float32) places the independent truck
        assert ours[link] == pytest.approx(depth, abs=1e-4), link
    return ours


def test_truck_driven_into_a_long_rack_collides_where_every_box_says(
    long_rack: tuple[World, _BoxWorld],
) -> None:
    world, boxes = long_rack
    lift, spread = world.forklift_lift_m(), world.forklift_spread_m()
    first_hit = None
    deepest = 0.0
    for k in range(161):  # from y = -4 to y = +4, 5 cm a step, straight into bay 3
        y = -4.0 + 0.05 * k
        world.set_forklift((0.0, y, math.pi / 2), lift, spread)
        hits = _assert_same_hits(world, boxes)
        if hits and first_hit is None:
            first_hit = y
        deepest = min([deepest, *hits.values()])
    assert first_hit is not None, "the truck drove through the rack's beams"
    # the mast, 0.45 m ahead of the front axle and 2.2 m high, meets the front beam of the
    # first level (1.38 to 1.5 m high, its face at y = 3 - 0.55)
    assert first_hit == pytest.approx(2.45 - 0.45 + 0.05, abs=1e-9)
    assert deepest < -0.3


def test_poses_near_racks_of_a_random_scene_collide_where_every_box_says() -> None:
    scene = load_scene("random:101")
    world, boxes = World(scene), _BoxWorld(scene)
    try:
        lift, spread = world.forklift_lift_m(), world.forklift_spread_m()
        racks = [o for o in scene.obstacles if isinstance(o, Rack)]
        assert racks
        rng = np.random.default_rng(101)
        hit = 0
        for _ in range(300):
            rack = racks[rng.integers(len(racks))]
            x = rack.center[0] + rng.uniform(-0.6, 0.6) * rack.size[0]
            y = rack.center[1] + rng.uniform(-0.6, 0.6) * max(rack.size[0], 4.0)
            world.set_forklift((x, y, rng.uniform(-math.pi, math.pi)), lift, spread)
            hit += bool(_assert_same_hits(world, boxes))
        assert hit > 10  # the sample does reach into the racks
    finally:
        world.close()
        boxes.close()
