"""A scene with a mesh obstacle: rasterised, planned around and delivered end to end."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import trimesh
import yaml

from forklift_env import load_scene
from forklift_env.episode import run_episode
from forklift_env.scene import MeshObstacle
from forklift_env.world import World

THESIS = Path(__file__).resolve().parent.parent / "forklift_env" / "scenes" / "thesis.yaml"


def _scene_with_tank(tmp_path: Path, centre: tuple[float, float]) -> Path:
    tank = trimesh.creation.cylinder(radius=0.6, height=2.0, sections=24)
    tank.apply_translation((0.0, 0.0, 1.0))
    tank.export(tmp_path / "tank.obj")
    raw = yaml.safe_load(THESIS.read_text())
    raw["name"] = "thesis-with-tank"
    raw["obstacles"].append({"kind": "mesh", "file": "tank.obj", "pose": [*centre, 0.0]})
    path = tmp_path / "scene.yaml"
    path.write_text(yaml.safe_dump(raw))
    return path


def test_mesh_obstacle_is_in_the_world_and_the_delivery_avoids_it(tmp_path: Path) -> None:
    path = _scene_with_tank(tmp_path, (3.0, -1.5))
    scene = load_scene(path)
    mesh_obstacle = scene.obstacles[-1]
    assert isinstance(mesh_obstacle, MeshObstacle)
    with World(scene) as world:
        # the truck parked across the tank touches it
        world.set_forklift((3.0, -1.5, 0.0), 0.03, 0.4)
        names = {c.body_b for c in world.forklift_contacts()} | {
            c.body_a for c in world.forklift_contacts()
        }
        assert any(n.endswith(":mesh") for n in names), names
    result = run_episode(path, seed=0)
    assert result["delivered"] is True
    assert result["collisions"] == 0


def test_mesh_obstacle_blocks_the_navigation_cspace(tmp_path: Path) -> None:
    from forklift_env.scene_planning import SceneSpaces

    with_tank = SceneSpaces(load_scene(_scene_with_tank(tmp_path, (3.0, -1.5))), n_theta=32)
    without = SceneSpaces(load_scene(THESIS), n_theta=32)
    poses = np.array([[3.0, -1.5, yaw] for yaw in np.linspace(-3.0, 3.0, 7)])
    assert not with_tank.transit(0.4)(poses).any()
    assert without.transit(0.4)(poses).all()
