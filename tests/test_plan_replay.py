"""Plans of the scenes, replayed pose by pose in the pybullet world: zero contacts.

Every sample of every segment is set in ``World`` (the truck at the segment's lift and
spread; the pallet on the forks while it is carried, at its goal after it is put down)
and the truck's contacts (and the carried pallet's) must be empty — the only contact
allowed is the carried pallet resting on its own forks.
"""

from __future__ import annotations

import json
import math
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from forklift_env import World, load_scene
from forklift_env.cli import main as cli_main
from forklift_env.models import EPAL, FORKLIFT
from forklift_env.scene import Scene, SceneError, Task
from forklift_env.scene_planning import (
    draw_plan,
    pallet_underside_z_m,
    plan_scene,
    plan_to_dict,
)
from forklift_env.world import FORKLIFT_NAME, PALLET_PREFIX
from planners.geometry import compose, relative, wrap_angle
from planners.plan_records import SEGMENT_KINDS, Plan

RANDOM_SEEDS = tuple(range(10))
LIFT_STEPS = 7
#: The world's bounding boxes include Bullet's 1 mm collision margin (and a wheel's box
#: its cylinder's); a truck this much past the floor's edge still counts as on it.
AABB_SLACK_M = 0.005


def replay_contacts(scene: Scene, plan: Plan) -> list[tuple[str, Any]]:
    """Every forbidden contact met while replaying ``plan`` in the world of ``scene``."""
    pallet_id = scene.task.pallet
    pallet_name = PALLET_PREFIX + pallet_id
    pit = plan.carried_pallet_pose_in_truck
    assert pit is not None and plan.carried_pallet_z_m is not None
    bad: list[tuple[str, Any]] = []
    xmin, ymin, xmax, ymax = scene.bounds
    with World(scene) as world:
        forks = {"fork_left", "fork_right"}

        def check(kind: str, carried: bool) -> None:
            bodies = ["forklift"] + ([pallet_name] if carried else [])
            for body in bodies:
                lo, hi = world.aabb(body)
                if lo[0] < xmin - AABB_SLACK_M or lo[1] < ymin - AABB_SLACK_M:
                    bad.append((kind, f"{body} off the floor"))
                elif hi[0] > xmax + AABB_SLACK_M or hi[1] > ymax + AABB_SLACK_M:
                    bad.append((kind, f"{body} off the floor"))
            for c in world.forklift_contacts():
                if carried and c.body_b == pallet_name and c.link_a in forks:
                    continue  # the carried pallet on its own forks
                bad.append((kind, c))
            if carried:
                bad.extend(
                    (kind, c) for c in world.contacts([pallet_name]) if c.body_b != FORKLIFT_NAME
                )

        for seg in plan.segments:
            if seg.kind in ("transit", "insert"):
                for q in seg.poses:
                    world.set_forklift(q, FORKLIFT.insert_lift_m, seg.spread_m)
                    check(seg.kind, False)
            elif seg.kind in ("lift", "lower"):
                q = seg.poses[0]
                lifts = np.linspace(FORKLIFT.insert_lift_m, FORKLIFT.carry_lift_m, LIFT_STEPS)
                for lift in lifts if seg.kind == "lift" else lifts[::-1]:
                    world.set_forklift(q, float(lift), seg.spread_m)
                    world.set_pallet(
                        pallet_id, compose(q, pit), pallet_underside_z_m(FORKLIFT, EPAL, pit, lift)
                    )
                    check(seg.kind, True)
            elif seg.kind == "transfer":
                for q in seg.poses:
                    world.set_forklift(q, FORKLIFT.carry_lift_m, seg.spread_m)
                    world.set_pallet(pallet_id, compose(q, pit), plan.carried_pallet_z_m)
                    check(seg.kind, True)
            else:  # retreat: the pallet stands on the floor at its goal
                world.set_pallet(pallet_id, compose(seg.poses[0], pit), 0.0)
                for q in seg.poses:
                    world.set_forklift(q, FORKLIFT.insert_lift_m, seg.spread_m)
                    check(seg.kind, False)
    return bad


def check_delivery(scene: Scene, plan: Plan) -> None:
    assert plan.found, plan.reason
    assert tuple(s.kind for s in plan.segments) == SEGMENT_KINDS
    pit = plan.carried_pallet_pose_in_truck
    assert pit is not None
    placed = compose(plan.segments[3].end, pit)
    goal = scene.task.goal
    # on the goal, or shifted along the truck's heading within the position tolerance
    error = math.hypot(placed[0] - goal[0], placed[1] - goal[1])
    assert error <= 0.8 * scene.task.tolerance_position_m + 1e-9
    dyaw = abs(float(wrap_angle(placed[2] - goal[2])))
    assert min(dyaw, math.pi - dyaw) < 1e-6
    assert np.allclose(plan.segments[0].poses[0], scene.forklift.pose)


@pytest.fixture(scope="module")
def builtin_plans() -> dict[str, tuple[Scene, Plan]]:
    out = {}
    for name in ("thesis", "aisles", "loading"):
        scene = load_scene(name)
        out[name] = (scene, plan_scene(scene))
    return out


@pytest.mark.parametrize("name", ["thesis", "aisles", "loading"])
def test_builtin_scene_plans_replay_without_contacts(
    builtin_plans: dict[str, tuple[Scene, Plan]], name: str
) -> None:
    scene, plan = builtin_plans[name]
    check_delivery(scene, plan)
    assert replay_contacts(scene, plan) == []


@pytest.mark.parametrize("seed", RANDOM_SEEDS)
def test_random_scene_plans_replay_without_contacts(seed: int) -> None:
    scene = load_scene(f"random:{seed}")
    plan = plan_scene(scene)
    check_delivery(scene, plan)
    assert replay_contacts(scene, plan) == []


def test_thesis_grasps_three_sides_and_the_tables(
    builtin_plans: dict[str, tuple[Scene, Plan]],
) -> None:
    scene, plan = builtin_plans["thesis"]
    pallet = scene.task_pallet.pose
    sides = set()
    for g in plan.grasps:
        rel = relative(pallet, g.pose)  # the truck in the pallet frame
        sides.add(int(round(rel[2] / (0.5 * math.pi))) % 4)
    # by the two 1200 mm sides and the lower 800 mm side; the upper one faces pallet B3
    assert len(sides) == 3
    # none stands on B3's side of the pallet (B3 is 1.35 m along the pallet's +x axis)
    b3 = relative(pallet, scene.pallet("B3").pose)
    assert b3[0] > 1.3 and abs(b3[1]) < 1e-4
    for g in plan.grasps:
        assert relative(pallet, g.pose)[0] < 0.6
    data = plan_to_dict(plan)
    assert data["transit"]["word"] and data["transfer"]["word"]
    # the table lists the curves of each grasp in the order evaluated: shortest first
    for phase in ("transit", "transfer"):
        for gi in {t["grasp"] for t in data["tried"] if t["phase"] == phase}:
            lengths = [
                t["length"] for t in data["tried"] if t["phase"] == phase and t["grasp"] == gi
            ]
            assert lengths == sorted(lengths)
    for t in data["tried"]:
        assert t["feasible"] == (t["collision"] is None) or t["phase"].endswith("search")


def test_plan_json_picture_and_command_line(
    builtin_plans: dict[str, tuple[Scene, Plan]], tmp_path: Path
) -> None:
    scene, plan = builtin_plans["thesis"]
    data = plan_to_dict(plan)
    assert {"grasps", "transit", "transfer", "tried", "timings_s", "reason"} <= set(data)
    assert set(data["timings_s"]) == {"cspace", "grasps", "transit", "transfer", "total"}
    assert data["reason"] is None and data["found"] is True
    assert all({"pose", "spread", "quality"} <= set(g) for g in data["grasps"])
    json.dumps(data, allow_nan=False)
    png = draw_plan(scene, plan, tmp_path / "plan.png")
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    out_json, out_png = tmp_path / "cli.json", tmp_path / "cli.png"
    code = cli_main(["plan", "--scene", "thesis", "--json", str(out_json), "--png", str(out_png)])
    assert code == 0
    assert json.loads(out_json.read_text())["transit"]["word"] == data["transit"]["word"]
    assert out_png.stat().st_size > 0


def test_bad_input_is_a_clear_error() -> None:
    scene = load_scene("thesis")
    off_floor = replace(scene, task=replace(scene.task, goal=(11.8, 0.0, 0.0)))
    with pytest.raises(SceneError, match=r"^task\.goal: .*outside the floor"):
        plan_scene(off_floor)
    in_wall = replace(scene, forklift=replace(scene.forklift, pose=(9.0, 0.0, 0.0)))
    with pytest.raises(SceneError, match=r"^forklift\.pose: .*in collision"):
        plan_scene(in_wall)
    fixed = replace(scene, task=Task("B3", scene.task.goal))
    with pytest.raises(SceneError, match=r"^task\.pallet: .*not movable"):
        plan_scene(fixed)
    missing = replace(scene, task=Task("Z9", scene.task.goal))
    with pytest.raises(SceneError, match=r"^task\.pallet: no pallet"):
        plan_scene(missing)


def _thesis_with(walls: list[tuple[tuple[float, float], tuple[float, float]]]) -> Scene:
    from importlib import resources

    import yaml

    raw = yaml.safe_load((resources.files("forklift_env") / "scenes" / "thesis.yaml").read_text())
    for start, end in walls:
        raw["obstacles"].append(
            {
                "kind": "wall",
                "start": list(start),
                "end": list(end),
                "thickness": 0.2,
                "height": 3.0,
            }
        )
    return load_scene(raw)


def _room(
    x0: float, y0: float, x1: float, y1: float
) -> list[tuple[tuple[float, float], tuple[float, float]]]:
    return [((x0, y0), (x1, y0)), ((x1, y0), (x1, y1)), ((x1, y1), (x0, y1)), ((x0, y1), (x0, y0))]


def test_a_boxed_in_pallet_has_no_transit() -> None:
    # a closed room round the pallet (and B3): the grasps exist, nobody can get in
    scene = _thesis_with(_room(-7.5, -4.5, 1.5, 4.0))
    plan = plan_scene(scene)
    assert plan.reason == "no_transit"
    assert plan.grasps and not plan.segments
    assert not any(t.feasible for t in plan.trials("transit"))
    assert plan.trials("transit_search") and not any(
        t.feasible for t in plan.trials("transit_search")
    )
    assert json.loads(json.dumps(plan_to_dict(plan), allow_nan=False))["reason"] == "no_transit"


def test_a_goal_nobody_can_reach_has_no_transfer() -> None:
    # a closed room round the goal: the pallet can be taken, but not delivered
    scene = _thesis_with(_room(1.0, -2.0, 8.5, 7.0))
    plan = plan_scene(scene)
    assert plan.reason == "no_transfer"
    assert any(t.feasible for t in plan.trials("transit"))
    assert not any(t.feasible for t in plan.trials("transfer"))
    assert plan.trials("transfer_search")
