"""Delivery regression: the planner agent delivers on every built-in scene and 20 random
warehouses with zero collisions; the path tracker alone; the episode runner's outputs."""

from __future__ import annotations

import json
import math
import os
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from PIL import Image

from forklift_env.agents import PathTracker, PlannerAgent, TrackingGains, _pieces
from forklift_env.batch import LocalPool, episode_specs, run_batch, summary_line
from forklift_env.env import DT_S
from forklift_env.episode import REASONS, _result, run_episode
from forklift_env.kinematics import Truck, TruckLimits, wrap_angle
from forklift_env.models import FORKLIFT
from forklift_env.scene import builtin_scene_names, load_scene
from planners import dubins, reeds_shepp
from planners.plan_records import Segment

LIMITS = TruckLimits.from_spec(FORKLIFT)
SOURCES = builtin_scene_names() + [f"random:{seed}" for seed in range(20)]
RESULT_KEYS = {
    "delivered",
    "collisions",
    "steps",
    "sim_time_s",
    "plan_time_s",
    "pallet_final_pose",
    "goal",
    "position_error_m",
    "yaw_error_rad",
    "reason",
}


@pytest.fixture(scope="module")
def results() -> dict[str, dict[str, Any]]:
    workers = max(1, min(2, os.cpu_count() or 1))
    report = run_batch(episode_specs(SOURCES), LocalPool(workers), progress=False)
    assert report.complete and not report.retried
    return dict(zip(SOURCES, report.results, strict=True))


@pytest.mark.parametrize("source", SOURCES)
def test_planner_agent_delivers_without_collisions(
    results: dict[str, dict[str, Any]], source: str
) -> None:
    r = results[source]
    assert r["reason"] is None, f"{source}: {r['reason']} {r['collision_bodies']}"
    assert r["delivered"] and r["collisions"] == 0
    scene = load_scene(source)
    assert r["position_error_m"] <= scene.task.tolerance_position_m
    assert r["yaw_error_rad"] <= scene.task.tolerance_yaw_rad


def test_batch_summary(results: dict[str, dict[str, Any]]) -> None:
    line = summary_line(list(results.values()))
    assert line.startswith(f"delivered {len(SOURCES)}/{len(SOURCES)} (100.0 %), collisions 0")


# --------------------------------------------------------------------------- the tracker


def drive_segment(segment: Segment, truck: Truck, gains: TrackingGains) -> int:
    """Drive ``truck`` along a path segment with ``PathTracker``; returns the steps."""
    steps = 0
    for poses, direction in _pieces(segment, LIMITS, gains.max_rolling_steer_rad):
        tracker = PathTracker(poses, direction, gains.cruise_speed_mps, LIMITS, gains)
        target = tracker.first_steer_rad()
        while abs(truck.steer_rad - target) > 1e-9:
            truck.step(0.0, target, 0.0, 0.0, DT_S)
            steps += 1
        while True:
            speed, steer = tracker.command(
                truck.x_m, truck.y_m, truck.yaw_rad, truck.speed_mps, DT_S
            )
            if tracker.finished:
                break
            truck.step(speed, steer, 0.0, 0.0, DT_S)
            steps += 1
            assert steps < 5000
    return steps


@pytest.mark.parametrize("family", [dubins, reeds_shepp])
def test_tracker_reaches_the_end_of_curves_exactly(family: Any) -> None:
    rng = np.random.default_rng(7)
    gains = TrackingGains()
    for _ in range(12):
        q0 = (rng.uniform(-3, 3), rng.uniform(-3, 3), rng.uniform(-math.pi, math.pi))
        q1 = (rng.uniform(-9, 9), rng.uniform(-9, 9), rng.uniform(-math.pi, math.pi))
        path = family.candidates(q0, q1, LIMITS.min_turn_radius_m)[0]
        poses, dirs = path.sample_with_direction(0.05)
        segment = Segment("transit", poses, dirs.astype(np.int8), 0.03, 0.4, path.length, path.word)
        truck = Truck(LIMITS, q0)
        steps = drive_segment(segment, truck, gains)
        assert math.hypot(truck.x_m - q1[0], truck.y_m - q1[1]) < 1e-3, path.word
        assert abs(wrap_angle(truck.yaw_rad - q1[2])) < math.radians(0.05), path.word
        # no slower than the whole path at a third of the top speed, stops included
        assert steps * DT_S < path.length / (gains.cruise_speed_mps / 3.0) + 5.0


def test_tracker_corrects_an_initial_offset() -> None:
    poses = np.column_stack([np.linspace(0.0, 6.0, 121), np.zeros(121), np.zeros(121)])
    segment = Segment("transit", poses, np.ones(121, dtype=np.int8), 0.03, 0.4, 6.0)
    truck = Truck(LIMITS, (0.0, 0.05, math.radians(2.0)))
    drive_segment(segment, truck, TrackingGains())
    assert abs(truck.y_m) < 2e-3 and abs(truck.yaw_rad) < math.radians(0.2)
    assert truck.x_m == pytest.approx(6.0, abs=1e-3)


def test_agent_actions_are_in_the_action_space() -> None:
    scene = load_scene("thesis")
    agent = PlannerAgent.for_scene(scene)
    assert agent.plan is not None and agent.plan.found and agent.phase == "transit"
    from forklift_env.env import ForkliftPalletEnv

    env = ForkliftPalletEnv(scene=scene)
    obs, _ = env.reset(seed=0)
    phases: list[str] = []
    while not agent.done:
        action = agent.act(obs)
        assert action.shape == (4,) and action.dtype == np.float32
        assert action in env.action_space
        obs, _, terminated, truncated, info = env.step(action)
        if not phases or phases[-1] != agent.phase:
            phases.append(agent.phase)
        if terminated or truncated:
            break
    assert info["is_success"]
    assert phases[0] == "transit" and "lift" in phases and "transfer" in phases
    env.close()


# --------------------------------------------------------------------------- the runner


def test_run_episode_writes_json_png_and_gif(tmp_path: Path) -> None:
    paths = {k: tmp_path / f"out.{k}" for k in ("json", "png", "gif")}
    result = run_episode("thesis", 3, paths["json"], paths["png"], paths["gif"])
    assert RESULT_KEYS <= result.keys()
    assert result["delivered"] and result["reason"] is None and result["collisions"] == 0
    assert result["steps"] > 0 and result["sim_time_s"] == pytest.approx(result["steps"] * DT_S)
    assert result["goal"] == [6.0, 2.5, 1.5708]
    assert json.loads(paths["json"].read_text()) == result
    with Image.open(paths["png"]) as png:
        assert png.size == (960, 720)
    with Image.open(paths["gif"]) as gif:
        assert gif.n_frames > 10 and gif.size == (800, 300)
    # the same episode again: the same result apart from the timings
    again = run_episode("thesis", 3)
    for key in RESULT_KEYS - {"plan_time_s"}:
        assert again[key] == result[key], key


def test_run_episode_reports_a_timeout() -> None:
    result = run_episode("thesis", 0, max_episode_steps=40)
    assert not result["delivered"] and result["reason"] == "timeout"
    assert result["steps"] == 40 and result["collisions"] == 0


def test_result_reasons() -> None:
    scene = load_scene("thesis")
    info = {
        "pallet_pose": (*scene.task_pallet.pose, 0.0),
        "collision": None,
        "is_success": False,
        "position_error_m": 9.0,
        "yaw_error_rad": 0.0,
    }
    assert _result(scene, 0, "no_transit", 1.0, 0, info)["reason"] == "no_transit"
    hit = {**info, "collision": ("forklift", "obstacle:0:wall")}
    r = _result(scene, 0, None, 1.0, 12, hit)
    assert r["reason"] == "collision" and r["collisions"] == 1
    assert r["collision_bodies"] == ["forklift", "obstacle:0:wall"]
    assert set(REASONS) == {"no_grasp", "no_transit", "no_transfer", "collision", "timeout"}
