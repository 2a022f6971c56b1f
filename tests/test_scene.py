"""Scene loading and validation: every bad input is refused with a message naming the field."""

from __future__ import annotations

import copy
import json
import math
import subprocess
import sys
from dataclasses import replace
from pathlib import Path
from typing import Any

import pytest
import yaml

from forklift_env import SceneError, builtin_scene_names, load_scene
from forklift_env.random_scene import random_scene
from forklift_env.scene import MeshObstacle, Rack, Wall

GOOD: dict[str, Any] = {
    "name": "example",
    "bounds": [-10, -10, 10, 10],
    "resolution": 0.1,
    "forklift": {"pose": [-8.0, -8.0, 1.5708], "min_turn_radius": 1.71},
    "pallets": [
        {"id": "P1", "pose": [-2.95, 0.0, 0.0], "movable": True},
        {"id": "B1", "pose": [4.0, -6.0, 0.0], "movable": False},
    ],
    "obstacles": [
        {"kind": "wall", "start": [8.0, -5.0], "end": [8.0, 5.0], "thickness": 0.2, "height": 3.0},
        {"kind": "column", "center": [0.0, 5.0], "size": [0.5, 0.5], "height": 4.0},
        {"kind": "box", "center": [-6.0, 6.0], "size": [1.0, 1.0, 1.0], "yaw": 0.3},
        {"kind": "rack", "center": [0.0, -8.5], "size": [6.0, 1.1, 3.0], "yaw": 0.0, "levels": 3},
    ],
    "task": {
        "pallet": "P1",
        "goal": [6.0, 2.5, 1.5708],
        "tolerance": {"position": 0.1, "yaw": 0.0873},
    },
}


def scene_with(**changes: Any) -> dict[str, Any]:
    raw = copy.deepcopy(GOOD)
    for dotted, value in changes.items():
        keys = dotted.split("__")
        node: Any = raw
        for k in keys[:-1]:
            node = node[int(k)] if k.isdigit() else node[k]
        last = keys[-1]
        if value is DELETE:
            del node[last]
        elif last.isdigit():
            node[int(last)] = value
        else:
            node[last] = value
    return raw


DELETE = object()


def test_good_scene_loads_with_units() -> None:
    scene = load_scene(GOOD)
    assert scene.name == "example"
    assert scene.task_pallet.id == "P1"
    assert scene.pallet("B1").movable is False
    assert isinstance(scene.obstacles[0], Wall)
    assert isinstance(scene.obstacles[3], Rack)
    assert scene.task.tolerance_yaw_rad == pytest.approx(0.0873)
    # the fixed pallet's 20 parts count as obstacles
    assert len(scene.obstacle_solids()) == 1 + 1 + 1 + len(scene.obstacles[3].boxes()) + 20


def test_scene_file_round_trip(tmp_path: Path) -> None:
    path = tmp_path / "s.yaml"
    path.write_text(yaml.safe_dump(GOOD))
    from_file = load_scene(path)
    from_mapping = load_scene(GOOD)
    assert from_file.source == str(path)
    assert replace(from_file, source="") == replace(from_mapping, source="")


@pytest.mark.parametrize(
    ("changes", "field", "reason"),
    [
        ({"bounds": DELETE}, "scene.bounds", "missing"),
        ({"colour": "red"}, "scene.colour", "unknown key"),
        ({"forklift__speed": 3}, "forklift.speed", "unknown key"),
        ({"bounds": "big"}, "bounds", "list of 4 numbers"),
        ({"bounds": [10, -10, -10, 10]}, "bounds", "xmin < xmax"),
        ({"resolution": -0.1}, "resolution", "> 0"),
        ({"resolution": "fine"}, "resolution", "number"),
        ({"forklift__pose": [1.0, 2.0]}, "forklift.pose", "[x, y, yaw]"),
        ({"forklift__pose": [float("nan"), 0.0, 0.0]}, "forklift.pose[0]", "finite"),
        ({"forklift__pose": [0.0, float("inf"), 0.0]}, "forklift.pose[1]", "finite"),
        ({"forklift__min_turn_radius": 0}, "forklift.min_turn_radius", "> 0"),
        ({"forklift__min_turn_radius": 0.01}, "forklift.min_turn_radius", "0.5 to 20 m"),
        ({"forklift__min_turn_radius": 1e6}, "forklift.min_turn_radius", "0.5 to 20 m"),
        ({"resolution": 1.0}, "resolution", "does not resolve the forklift"),
        ({"pallets": []}, "pallets", "non-empty"),
        ({"pallets__0__pose": [0, 0, "north"]}, "pallets[0].pose[2]", "number"),
        ({"pallets__0__movable": "yes"}, "pallets[0].movable", "true or false"),
        ({"pallets__1__id": "P1"}, "pallets[1].id", "duplicate"),
        ({"pallets__0__pose": [9.8, 0.0, 0.0]}, "pallets[0].pose", "outside the floor"),
        ({"pallets__0__pose": [0.0, 5.0, 0.0]}, "pallets[0].pose", "overlaps obstacles[1]"),
        ({"pallets__1__pose": [-2.8, 0.3, 0.3]}, "pallets[1].pose", "overlaps pallet 'P1'"),
        ({"forklift__pose": [-9.0, -8.0, 0.0]}, "forklift.pose", "outside the floor"),
        ({"forklift__pose": [6.5, 0.0, 0.0]}, "forklift.pose", "overlaps obstacles[0]"),
        ({"obstacles__0__kind": "tree"}, "obstacles[0].kind", "expected one of"),
        ({"obstacles__1__size": [0.5, -0.5]}, "obstacles[1].size[1]", "> 0"),
        ({"obstacles__2__size": [1.0, 1.0]}, "obstacles[2].size", "expected 3 numbers"),
        ({"obstacles__3__levels": 0}, "obstacles[3].levels", "integer from 1 to 20"),
        ({"obstacles__0__end": [8.0, -5.0]}, "obstacles[0].end", "start != end"),
        ({"obstacles__0__height": float("nan")}, "obstacles[0].height", "finite"),
        ({"task__pallet": "P9"}, "task.pallet", "no pallet with id 'P9'"),
        ({"task__pallet": "B1"}, "task.pallet", "not movable"),
        ({"task__goal": [7.8, 0.0, 1.5708]}, "task.goal", "overlap obstacles[0]"),
        ({"task__goal": [40.0, 0.0, 0.0]}, "task.goal", "outside the floor"),
        ({"task__tolerance__position": -1}, "task.tolerance.position", "> 0"),
        ({"task__tolerance__angle": 1}, "task.tolerance.angle", "unknown key"),
    ],
)
def test_bad_field_is_named(changes: dict[str, Any], field: str, reason: str) -> None:
    with pytest.raises(SceneError) as info:
        load_scene(scene_with(**changes))
    message = str(info.value)
    assert message.startswith(field + ":"), message
    assert reason in message, message


def test_scene_error_is_value_error() -> None:
    assert issubclass(SceneError, ValueError)


def test_floor_too_large_is_refused_before_allocating() -> None:
    raw = scene_with(bounds=[-1e6, -1e6, 1e6, 1e6])
    with pytest.raises(SceneError, match=r"^bounds: .*raster cells"):
        load_scene(raw)


def test_missing_mesh_file(tmp_path: Path) -> None:
    raw = scene_with()
    raw["obstacles"].append({"kind": "mesh", "file": "nothing_here.obj", "pose": [0, 0, 0]})
    path = tmp_path / "s.yaml"
    path.write_text(yaml.safe_dump(raw))
    with pytest.raises(
        SceneError, match=r"^obstacles\[4\]\.file: mesh file .*nothing_here.obj.* does not exist"
    ):
        load_scene(path)


def test_mesh_obstacle_relative_to_scene_file(tmp_path: Path) -> None:
    import trimesh

    trimesh.creation.box(extents=(1.0, 2.0, 1.5)).apply_translation((0, 0, 0.75)).export(
        tmp_path / "crate.obj"
    )
    raw = scene_with()
    raw["obstacles"].append({"kind": "mesh", "file": "crate.obj", "pose": [-6.0, 2.0, 0.0]})
    path = tmp_path / "s.yaml"
    path.write_text(yaml.safe_dump(raw))
    scene = load_scene(path)
    mesh_obstacle = scene.obstacles[4]
    assert isinstance(mesh_obstacle, MeshObstacle)
    mesh = mesh_obstacle.mesh()
    assert mesh.vertices_m[:, 0].min() == pytest.approx(-6.5)
    assert mesh.vertices_m[:, 1].max() == pytest.approx(3.0)
    # a pallet on the crate is refused
    raw["pallets"][0]["pose"] = [-6.0, 2.0, 0.0]
    path.write_text(yaml.safe_dump(raw))
    with pytest.raises(
        SceneError, match=r"^pallets\[0\]\.pose: .*overlaps obstacles\[4\] \(mesh\)"
    ):
        load_scene(path)


def test_unreadable_mesh(tmp_path: Path) -> None:
    (tmp_path / "bad.obj").write_text("this is not a mesh\n")
    raw = scene_with()
    raw["obstacles"].append({"kind": "mesh", "file": str(tmp_path / "bad.obj")})
    with pytest.raises(SceneError, match=r"^obstacles\[4\]\.file: "):
        load_scene(raw)


def test_malformed_yaml(tmp_path: Path) -> None:
    path = tmp_path / "broken.yaml"
    path.write_text("bounds: [0, 0, 1\nforklift: {pose: [0, 0, 0]}\n")
    with pytest.raises(SceneError, match=r"^scene: malformed YAML .*line \d+"):
        load_scene(path)


def test_yaml_that_is_not_a_mapping(tmp_path: Path) -> None:
    path = tmp_path / "list.yaml"
    path.write_text("- 1\n- 2\n")
    with pytest.raises(SceneError, match=r"^scene: .* must hold a mapping"):
        load_scene(path)


def test_unknown_names() -> None:
    with pytest.raises(SceneError, match=r"^scene: 'warehouse9' is neither a file nor a built-in"):
        load_scene("warehouse9")
    with pytest.raises(SceneError, match=r"^scene: file 'missing.yaml' does not exist"):
        load_scene("missing.yaml")
    with pytest.raises(SceneError, match=r"^scene: random seed must be an integer"):
        load_scene("random:abc")
    with pytest.raises(SceneError, match=r"^scene: random seed must be >= 0"):
        load_scene("random:-3")


def test_builtin_scenes_load() -> None:
    names = builtin_scene_names()
    assert {"thesis", "aisles", "loading"} <= set(names)
    for name in names:
        scene = load_scene(name)
        assert scene.name == name
        assert scene.task_pallet.movable


def test_thesis_scene_matches_the_thesis_set_up() -> None:
    scene = load_scene("thesis")
    assert scene.forklift.pose == pytest.approx((-8.0, -8.0, math.pi / 2), abs=1e-4)
    assert scene.task.goal == pytest.approx((6.0, 2.5, math.pi / 2), abs=1e-4)
    assert scene.resolution_m == 0.1
    assert scene.forklift.min_turn_radius_m == 1.71
    kinds = sorted(o.kind for o in scene.obstacles)
    assert kinds == ["column", "column", "wall"]
    assert sum(not p.movable for p in scene.pallets) == 3
    assert sum(p.movable for p in scene.pallets) == 1


def test_random_scenes_are_valid_and_deterministic() -> None:
    for seed in range(50):
        first = random_scene(seed)
        assert random_scene(seed) == first
        scene = load_scene(f"random:{seed}")
        assert scene.task_pallet.movable
    assert random_scene(1) != random_scene(2)


def test_random_scene_is_the_same_in_another_process() -> None:
    code = "import json; from forklift_env.random_scene import random_scene; print(json.dumps(random_scene(7)))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert json.loads(out.stdout) == json.loads(json.dumps(random_scene(7)))


def test_yaws_are_wrapped() -> None:
    raw = scene_with(forklift__pose=[-8.0, -8.0, 1e10], task__goal=[6.0, 2.5, 1.5708 + 4 * math.pi])
    raw["obstacles"][2]["yaw"] = -7.0
    scene = load_scene(raw)
    assert scene.forklift.pose[2] == pytest.approx(math.remainder(1e10, 2 * math.pi))
    assert scene.task.goal[2] == pytest.approx(1.5708)
    assert -math.pi < scene.obstacles[2].yaw <= math.pi  # type: ignore[union-attr]
    assert load_scene(scene_with(forklift__pose=[-8.0, -8.0, -math.pi])).forklift.pose[2] == math.pi


def test_mesh_path_that_is_a_folder_or_garbage(tmp_path: Path) -> None:
    raw = scene_with()
    raw["obstacles"].append({"kind": "mesh", "file": str(tmp_path)})
    with pytest.raises(SceneError, match=r"^obstacles\[4\]\.file: mesh file .* is a folder"):
        load_scene(raw)
    (tmp_path / "garbage.obj").write_text("v 1 2\nf 9 9 9\n")
    raw["obstacles"][-1]["file"] = str(tmp_path / "garbage.obj")
    with pytest.raises(SceneError, match=r"^obstacles\[4\]\.file: .*not a valid \.obj file"):
        load_scene(raw)


def test_empty_scene_name() -> None:
    with pytest.raises(SceneError, match=r"^scene: empty scene name"):
        load_scene("")


def test_solids_overlap_is_any_pair_sharing_volume() -> None:
    # random boxes and a mesh, touching and apart: the pairs' shapely test, pair by pair
    import numpy as np
    from shapely.geometry import MultiPoint, Polygon

    from forklift_env.scene import OVERLAP_TOLERANCE_M2, solids_overlap
    from planners.geometry import Box, Mesh

    rng = np.random.default_rng(8)

    def random_box() -> Box:
        return Box(
            (*rng.uniform(-3, 3, 2), rng.uniform(0.2, 1.0)),
            (*rng.uniform(0.1, 1.5, 2), rng.uniform(0.1, 1.0)),
            float(rng.choice([0.0, rng.uniform(-3, 3)])),
        )

    tetra = Mesh(
        np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.5, 1.0, 0.0], [0.5, 0.3, 1.0]]),
        np.array([[0, 1, 2], [0, 1, 3], [1, 2, 3], [0, 2, 3]]),
    )

    def shape(s):
        if isinstance(s, Box):
            return Polygon(s.footprint())
        return MultiPoint(s.vertices_m[:, :2]).convex_hull

    def want(a, b) -> bool:
        return any(
            min(p.z_max_m, q.z_max_m) - max(p.z_min_m, q.z_min_m) > 1e-9
            and shape(p).intersects(shape(q))
            and shape(p).intersection(shape(q)).area > OVERLAP_TOLERANCE_M2
            for p in a
            for q in b
        )

    found = set()
    for _ in range(60):
        a = [random_box() for _ in range(int(rng.integers(1, 4)))]
        b = [random_box() for _ in range(int(rng.integers(0, 4)))] + [tetra]
        got = solids_overlap(a, b)
        assert got == want(a, b)
        found.add(got)
    assert found == {True, False}
    side = Box((1.0, 0.0, 0.5), (1.0, 1.0, 1.0))  # faces touching: no shared volume
    assert not solids_overlap([Box((0.0, 0.0, 0.5), (1.0, 1.0, 1.0))], [side])
    assert not solids_overlap([], [side]) and not solids_overlap([side], [])
