"""The hard cases, delivered by ``forklift-env run``: narrow corridors, a three-point turn
with the load, a dead-end aisle and a crowded dock (the scene files in ``tests/scenes``).

Each scene is run through the command line; the plan it executed is kept (by wrapping
``plan_scene``) to check that the case is the hard one it is meant to be: the leg named
needs the search (no single curve is free there) and, for the turns, reverses.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

import forklift_env.scene_planning as planning
from forklift_env.cli import main
from planners.plan_records import Plan

SCENES = Path(__file__).parent / "scenes"

#: scene -> (the leg that needs the search, whether that leg must reverse at least once)
HARD = {
    "corridor_5m": ("transit", True),
    "corridor_4_3m": ("transfer", True),
    "three_point_turn_load": ("transfer", True),
    "dead_end_aisle": ("transit", False),
    "crowded_dock": ("transfer", False),
}


@pytest.mark.parametrize("name", sorted(HARD))
def test_hard_scene_is_delivered(
    name: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    plans: list[Plan] = []
    original = planning.plan_scene

    def keep(*args: object, **kwargs: object) -> Plan:
        plan = original(*args, **kwargs)  # type: ignore[arg-type]
        plans.append(plan)
        return plan

    monkeypatch.setattr(planning, "plan_scene", keep)
    out = tmp_path / "run.json"
    assert main(["run", "--scene", str(SCENES / f"{name}.yaml"), "--json", str(out)]) == 0
    result = json.loads(out.read_text())
    assert result["delivered"] and result["collisions"] == 0 and result["reason"] is None

    (plan,) = plans
    leg, reverses = HARD[name]
    segment = plan.segment(leg)
    assert segment is not None and segment.word == "search", segment
    assert not any(t.feasible for t in plan.trials(leg)), f"a single {leg} curve is free"
    if reverses:
        assert (segment.directions < 0).any() and (segment.directions > 0).any()


def test_a_goal_in_a_closed_room_is_reported_at_once(tmp_path: Path) -> None:
    """Infeasible, and known to be at once: the transfer search ends ``exhausted`` before
    its first expansion (nothing connects the grasp to the room in 2-D), where a search
    without that check would spend its whole budget."""
    from forklift_env import load_scene

    plan = planning.plan_scene(load_scene(str(SCENES / "closed_room.yaml")))
    assert not plan.found and plan.reason == "no_transfer"
    searches = plan.trials("transfer_search")
    assert searches and all(t.note.startswith("exhausted: 0 expansions") for t in searches)
    assert any(t.feasible for t in plan.trials("transit"))
    # the room is not too small for the task: with a 1.9 m door in its east wall it plans
    text = (SCENES / "closed_room.yaml").read_text()
    wall = "start: [-1.0, -2.0], end: [-1.0, 5.8]"
    assert wall in text
    door = tmp_path / "door.yaml"
    door.write_text(text.replace(wall, "start: [-1.0, -2.0], end: [-1.0, 3.9]"))
    assert planning.plan_scene(load_scene(str(door))).found
