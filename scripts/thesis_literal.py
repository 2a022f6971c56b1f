"""The thesis's algorithm 5.2 to the letter on the ``thesis`` scene, beside the project's planner.

Literal mode (``planners.generic.plan_pick_and_place``): the four CSC Dubins words the
thesis builds (LSL, RSR, LSR, RSL), no backtracking to the next grasp once a grasp has a
free transit, q_G = (6.0, 2.5, π/2) read as the truck's pose (the thesis's reading), and the
thesis's kind of C-space: CE = 0 exactly at the grid's cells and orientations, looked up
at the nearest ones (no growth for the discretisation). The grasps are the project's (the
same synthesis as ``forklift-env grasps``). The project's planner (``plan_scene``) is run on
the same scene for comparison. Prints tables 5.2 (transit) and 5.3 (transfer) for both:
per grasp and curve, its length and feasible / the first colliding pose.

    python scripts/thesis_literal.py [--resolution 0.05]
"""

from __future__ import annotations

import argparse
import math
import os
import sys
from collections.abc import Sequence
from typing import Any

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

from forklift_env import load_scene  # noqa: E402
from forklift_env.grasping import grasp_obstacles, scene_grasp_synthesis  # noqa: E402
from forklift_env.scene_planning import carried_parts, plan_scene  # noqa: E402
from planners import dubins  # noqa: E402
from planners.generic import (  # noqa: E402
    GraspZone,
    ObjectModel,
    PickPlacePlan,
    PickPlaceTask,
    RobotModel,
    plan_pick_and_place,
)
from planners.pallet_grasps import forklift_bands, pallet_grasp_zones  # noqa: E402
from planners.raster import Grid  # noqa: E402

#: The thesis's goal q_G, read as the truck's pose.
THESIS_GOAL = (6.0, 2.5, math.pi / 2)
N_THETA = 256


def literal_plan(resolution_m: float) -> tuple[PickPlacePlan, int]:
    """Algorithm 5.2 as the thesis states it on the ``thesis`` scene; also the number of
    grasps."""
    scene = load_scene("thesis")
    truck, pallet = scene.forklift.model, scene.task_pallet.model
    grasps = scene_grasp_synthesis(scene).grasps
    parts = truck.parts(truck.insert_lift_m, truck.spread_min_m)
    robot = RobotModel(lambda s: truck.parts(truck.insert_lift_m, s), bands=forklift_bands(parts))
    local = pallet.boxes()
    zones = tuple(
        GraspZone((float(a[0]), float(a[1])), (float(b[0]), float(b[1])))
        for a, b in pallet_grasp_zones(local)
    )
    obj = ObjectModel(tuple(local), zones, symmetry=2 if pallet.half_turn_symmetric else 1)
    task = PickPlaceTask(
        scene.forklift.pose,
        scene.task_pallet.pose,
        THESIS_GOAL,
        scene.forklift.min_turn_radius_m,
        goal_is="robot",
    )
    plan = plan_pick_and_place(
        robot,
        obj,
        grasp_obstacles(scene),
        grasps,
        task,
        Grid.covering(scene.bounds, resolution_m),
        N_THETA,
        words=dubins.CSC_WORDS,
        backtrack=False,
        sound=False,
        carrying=lambda held, s: carried_parts(truck, pallet, held, s),
    )
    return plan, len(grasps)


def _pose(q: Sequence[float] | None) -> str:
    return "free" if q is None else f"({q[0]:6.2f}, {q[1]:6.2f}, {q[2]:5.2f})"


def print_tables(title: str, tried: Sequence[Any], reason: str | None) -> None:
    """Tables 5.2 (transit) and 5.3 (transfer) of the curves ``tried`` (each with
    ``phase``, ``grasp_index``, ``word``, ``length_m`` and ``first_collision``)."""
    for phase, table in (("transit", "5.2"), ("transfer", "5.3")):
        print(f"\n{title}, table {table} ({phase}):")
        print("| grasp | word | length (m) | feasible / first collision |")
        print("|---|---|---|---|")
        for t in tried:
            if t.phase == phase:
                print(
                    f"| {t.grasp_index} | {t.word} | {t.length_m:.2f} | {_pose(t.first_collision)} |"
                )
    print(f"\n{title}: {reason or 'plan found'}")


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--resolution", type=float, default=0.05, help="grid cell (m)")
    args = parser.parse_args(argv)
    plan, n = literal_plan(args.resolution)
    print(f"thesis scene, {n} grasps, literal mode at {args.resolution:g} m, M = {N_THETA}")
    print_tables("Literal algorithm 5.2", plan.tried, plan.reason)
    project = plan_scene(load_scene("thesis"))
    print_tables("The project's planner", project.tried, project.reason)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
