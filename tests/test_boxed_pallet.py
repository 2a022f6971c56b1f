"""A pallet boxed in on every side has no grasp: the reason is ``no_grasp``, not a fake
grasp against the neighbours' corners."""

from __future__ import annotations

from typing import Any

from forklift_env import load_scene
from forklift_env.grasping import grasps_to_dict, timed_grasp_synthesis
from forklift_env.scene_planning import plan_scene

BOXED: dict[str, Any] = {
    "bounds": [-10, -10, 10, 10],
    "forklift": {"pose": [-7, -7, 0]},
    "pallets": [{"id": "P1", "pose": [0, 0, 0]}],
    "obstacles": [  # 5 cm gaps round the pallet
        {"kind": "box", "center": [0, 0.75], "size": [2.0, 0.5, 2.0]},
        {"kind": "box", "center": [0, -0.75], "size": [2.0, 0.5, 2.0]},
        {"kind": "box", "center": [-0.85, 0], "size": [0.3, 1.0, 2.0]},
        {"kind": "box", "center": [0.85, 0], "size": [0.3, 1.0, 2.0]},
    ],
    "task": {"pallet": "P1", "goal": [5, 5, 0]},
}


def test_boxed_in_pallet_has_no_grasp() -> None:
    scene = load_scene(BOXED)
    result = grasps_to_dict(timed_grasp_synthesis(scene))
    assert result["grasps"] == [] and result["reason"] == "no_grasp"
    plan = plan_scene(scene)
    assert plan.reason == "no_grasp" and not plan.found and not plan.segments


def test_opening_one_side_gives_grasps_from_that_side_only() -> None:
    open_left = {**BOXED, "obstacles": BOXED["obstacles"][:2] + BOXED["obstacles"][3:]}
    grasps = grasps_to_dict(timed_grasp_synthesis(load_scene(open_left)))["grasps"]
    assert grasps
    for g in grasps:
        x, y, yaw = g["pose"]
        assert x < -0.6 and abs(y) < 0.05 and abs(yaw) < 0.05  # from the left, forks along +x
