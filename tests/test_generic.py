"""The method for any robot (``planners.generic``): the worked example of docs/any_robot.md
runs as written, grasp zones take several weight levels, the object's symmetry and the
goal's kind are the caller's, and the thesis's literal algorithm stops at the first grasp."""

from __future__ import annotations

import contextlib
import io
import math
import re
from pathlib import Path

import numpy as np
import pytest

from planners import dubins
from planners.cspace import compute_cspace, correlate_direct
from planners.generic import (
    GraspZone,
    ObjectModel,
    PickPlaceTask,
    RobotModel,
    plan_pick_and_place,
    robot_goals,
    synthesise,
)
from planners.geometry import Box
from planners.raster import Grid, Prism, SceneSolid, orientations, rasterise_scene, robot_kernels

ROOT = Path(__file__).resolve().parent.parent
DOC = (ROOT / "docs" / "any_robot.md").read_text(encoding="utf-8")


def test_the_worked_example_runs_as_written_and_prints_what_the_doc_shows() -> None:
    code = re.findall(r"```python\n(.*?)```", DOC, re.S)
    shown = re.findall(r"```text\n(.*?)```", DOC, re.S)
    assert len(code) == 1 and len(shown) == 1
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        exec(compile(code[0], "docs/any_robot.md", "exec"), {})
    assert out.getvalue() == shown[0]


def _tipped_gripper(tip_weight: float) -> list[Box]:
    return [
        Box((-1.0, 0.0, 0.5), (1.0, 5.0, 1.0), grasp_faces=("+x",)),
        Box((2.0, 2.0, 0.5), (5.0, 1.0, 1.0), grasp_faces=("-y",)),
        Box((2.0, -2.0, 0.5), (5.0, 1.0, 1.0), grasp_faces=("+y",)),
        Box((5.0, 2.0, 0.5), (1.0, 1.0, 1.0), grasp_faces=("-y",), grasp_weight=tip_weight),
        Box((5.0, -2.0, 0.5), (1.0, 1.0, 1.0), grasp_faces=("+y",), grasp_weight=tip_weight),
    ]


def test_grasp_zone_levels_weigh_their_cells_and_the_fft_stays_exact() -> None:
    kern = robot_kernels(_tipped_gripper(3.0), 1.0, orientations(8))
    w = kern.weights(0, 4)  # θ = 0
    assert {kern.v_grasp, math.ceil(3.0 * kern.v_grasp)} <= set(np.unique(w).tolist())
    assert kern.l1_bound() >= float(w.sum())
    bar = SceneSolid(Box((12.0, 12.0, 0.5), (6.0, 3.0, 1.0)), "movable")
    scene = rasterise_scene([bar], Grid((0.0, 0.0), 1.0, (24, 24)), border=False)
    cs = compute_cspace(scene, kern, mode="pad", keep_stacks=True)
    assert cs.ace is not None
    for m in (0, 4):
        direct = correlate_direct(scene.ae[0], kern.weights(0, m)[0], mode="pad")
        assert np.array_equal(cs.ace[0, m], direct)


def test_preferred_zone_levels_weigh_their_cells() -> None:
    part = Box((10.0, 10.0, 0.5), (6.0, 2.0, 1.0))
    low = np.array([[7.0, 9.0], [9.0, 9.0]])
    high = np.array([[11.0, 9.0], [13.0, 9.0]])
    grid = Grid((0.0, 0.0), 1.0, (20, 20))
    scene = rasterise_scene(
        [
            SceneSolid(part, "movable", (low,)),
            SceneSolid(part, "movable", (high,), grasp_weight=2.5),
        ],
        grid,
    )
    v = scene.v_grasp
    assert scene.ae[0, 7, 8] == v and scene.ae[0, 11, 8] == math.ceil(2.5 * v)


def test_the_objects_symmetry_and_the_goals_kind_give_the_robots_goals() -> None:
    square = Prism(np.array([[-0.2, -0.2], [0.2, -0.2], [0.2, 0.2], [-0.2, 0.2]]), 0.0, 1.0)
    grasp = (1.0, 0.0, math.pi)  # the robot 1 m to the right of the object, facing it
    for symmetry, count in ((1, 1), (2, 2), (4, 4)):
        obj = ObjectModel((square,), symmetry=symmetry)
        task = PickPlaceTask((0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (5.0, 5.0, 0.0), 1.0)
        goals = robot_goals(task, obj, grasp)
        assert len(goals) == count
        for k, g in enumerate(goals):  # the robot stands 1 m from the goal, facing it
            yaw = math.pi + 2 * math.pi * k / symmetry
            assert g[0] == pytest.approx(5.0 + math.cos(yaw - math.pi), abs=1e-9)
            assert g[1] == pytest.approx(5.0 + math.sin(yaw - math.pi), abs=1e-9)
    as_robot = PickPlaceTask((0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (5.0, 5.0, 0.3), 1.0, "robot")
    assert robot_goals(as_robot, ObjectModel((square,), symmetry=4), grasp) == [(5.0, 5.0, 0.3)]
    with pytest.raises(ValueError, match="goal_is"):
        PickPlaceTask((0, 0, 0), (0, 0, 0), (1, 1, 0), 1.0, "pallet")


def _disc_robot_scene() -> tuple[RobotModel, ObjectModel, list[Box], Grid]:
    jaws = [
        Box((-0.3, 0.0, 0.5), (0.6, 0.5, 1.0)),
        Box((0.15, 0.175, 0.5), (0.3, 0.05, 1.0), grasp_faces=("-y",)),
        Box((0.15, -0.175, 0.5), (0.3, 0.05, 1.0), grasp_faces=("+y",)),
    ]
    block = Prism(np.array([[-0.15, -0.1], [0.15, -0.1], [0.15, 0.1], [-0.15, 0.1]]), 0.0, 1.0)
    obj = ObjectModel((block,), (GraspZone((-0.15, -0.1), (0.15, -0.1)),), symmetry=2)
    walls = [Box((3.0, 5.6, 0.5), (6.0, 0.2, 1.0)), Box((3.0, 0.4, 0.5), (6.0, 0.2, 1.0))]
    return RobotModel(jaws), obj, walls, Grid((0.0, 0.0), 0.05, (120, 120))


def test_without_backtracking_the_thesiss_algorithm_stops_at_the_first_grasp() -> None:
    robot, obj, walls, grid = _disc_robot_scene()
    synthesis = synthesise(robot, obj, (3.0, 3.0, 0.0), walls, grid, 16, relative_threshold=0.3)
    assert len(synthesis.grasps) >= 2
    # a goal beyond the walls: no transfer reaches it
    task = PickPlaceTask((1.0, 2.0, 0.0), (3.0, 3.0, 0.0), (3.0, 5.9, 0.0), 1.0)
    literal = plan_pick_and_place(
        robot, obj, walls, synthesis.grasps, task, grid, 32, words=dubins.CSC_WORDS,
        backtrack=False, sound=False,
    )  # fmt: skip
    assert literal.reason == "no_transfer"
    assert {t.grasp_index for t in literal.tried if t.phase == "transfer"} == {
        literal.tried[-1].grasp_index
    }
    assert {t.word for t in literal.tried} <= set(dubins.CSC_WORDS)
    first = literal.tried[-1].grasp_index  # the first grasp with a free transit
    assert first + 1 < len(synthesis.grasps)
    again = plan_pick_and_place(robot, obj, walls, synthesis.grasps, task, grid, 32, sound=False)
    assert again.reason == "no_transfer"
    assert max(t.grasp_index for t in again.tried) == len(synthesis.grasps) - 1  # all tried


def test_quality_curves_hold_the_best_value_per_orientation() -> None:
    from planners.grasps import quality_curves

    robot, obj, walls, grid = _disc_robot_scene()
    synthesis = synthesise(robot, obj, (3.0, 3.0, 0.0), walls, grid, 16, relative_threshold=0.3)
    curves = quality_curves(synthesis.cspace)
    b = synthesis.cspace.boundary
    assert curves.shape == (1, 16)
    assert curves.max() == b.ace.max()
    for m in range(16):
        on = b.ace[b.m == m]
        assert curves[0, m] == (on.max() if on.size else 0)
    # every grasp is the best of its orientation or below it
    for g in synthesis.grasps:
        assert g.quality <= curves[0, g.cell[2]]


def test_a_plateau_across_theta_minus_pi_is_one_grasp() -> None:
    from planners.cspace import CSpaceResult, GraspBoundary
    from planners.grasps import select_grasps

    M, grid = 8, Grid((0.0, 0.0), 1.0, (5, 5))
    th = orientations(M)
    # one plateau of value 7 at cell (2, 2) for θ_0 and θ_7 (neighbours round the circle),
    # and a lower neighbour at θ_1
    m = np.array([0, 7, 1], dtype=np.int32)
    cells = np.array([2, 2, 2], dtype=np.int32)
    b = GraspBoundary(np.zeros(3, np.int32), m, cells, cells, np.array([7, 7, 3], np.int64))
    free = np.zeros((1, M, 5, 1), np.uint8)
    cs = CSpaceResult(grid, th, np.array([0.0]), "valid", free, b, None, None, ("f", "f"))
    (g,) = select_grasps(cs, 1)
    assert g.quality == 7 and g.cell[2] in (0, 7)
