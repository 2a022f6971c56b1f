"""Benchmark the manipulation planner: the whole plan per scene, the fallback search, the
random warehouses, and the thesis's tables 5.2 / 5.3.

    python scripts/bench_plan.py [--repeats 5] [--random 50] [--png plan.png] [--tables]

1. Per built-in scene: ``plan_scene`` timed ``--repeats`` times in one process (each run
   builds everything again: grasp synthesis, both C-spaces, curves); the median of the
   total and of each part (``cspace``, ``grasps``, ``transit``, ``transfer``).
2. The fallback search (hybrid A*) alone on each built-in scene, on the same C-spaces as
   the plan: from the start to the chosen pre-grasp pose (transit) and from the grasp to
   the placement poses (transfer) — what it costs where no single curve is free.
3. ``--random N``: plans found for ``random:0`` … ``random:N-1``, their times, and in how
   many of them the fallback search ran (no single curve was free) and the detour search
   ran (a chosen free curve was a long way round; ``PlannerConfig.detour_ratio``).
4. ``--tables``: the thesis comparison — Dubins words only, every curve of every grasp
   checked (``tabulate_all``), per grasp the words in the order evaluated, feasible or the
   first colliding pose.
"""

from __future__ import annotations

import argparse
import math
import os
import platform
import statistics
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from forklift_env import load_scene  # noqa: E402
from forklift_env.scene import Scene  # noqa: E402
from forklift_env.scene_planning import (  # noqa: E402
    SceneSpaces,
    draw_plan,
    manipulation_task,
    plan_scene,
)
from planners import cache  # noqa: E402
from planners.manipulation import (  # noqa: E402
    PlannerConfig,
    placement_poses,
    standoff_m,
)
from planners.plan_records import SEARCH_KINDS, Plan  # noqa: E402
from planners.poses import compose, relative  # noqa: E402
from planners.search import SearchConfig, hybrid_astar  # noqa: E402

BUILTIN = ("thesis", "aisles", "loading")
PARTS = ("cspace", "grasps", "transit", "transfer", "total")


def bench_scene(name: str, repeats: int) -> tuple[dict[str, float], Plan]:
    scene = load_scene(name)
    runs: list[dict[str, float]] = []
    plan: Plan | None = None
    for _ in range(repeats):
        cache.clear_memory()  # each run builds everything again (no kept kernels or spaces)
        t0 = time.perf_counter()
        plan = plan_scene(scene)
        wall = time.perf_counter() - t0
        runs.append({**plan.timings_s, "wall": wall})
    assert plan is not None
    med = {k: statistics.median(r[k] for r in runs) for k in (*PARTS, "wall")}
    med["max_total"] = max(r["total"] for r in runs)
    return med, plan


def bench_search(scene: Scene, plan: Plan) -> list[tuple[str, str, float, int, float]]:
    """(phase, outcome, seconds, expansions, length) of the search on the plan's spaces."""
    if not plan.found or plan.grasp_index is None:
        return []
    spaces = SceneSpaces(scene)
    task = manipulation_task(scene)
    g = plan.grasps[plan.grasp_index]
    cfg = SearchConfig()
    rows = []
    d = standoff_m(g.pose, task.pallet_pose, task.pallet_size_m, task.fork_tip_x_m, 0.3)
    pre = compose(g.pose, (-d, 0.0, 0.0))
    fn = spaces.transit(g.spread_m)
    r = hybrid_astar(task.start, [pre], task.turn_radius_m, task.bounds, fn, cfg)
    rows.append(("transit", r.reason, r.time_s, r.nodes_expanded, r.length_m))
    pit = relative(g.pose, task.pallet_pose)
    places = placement_poses(task.goal_pallet_pose, pit)
    fn_t = spaces.transfer(pit, g.spread_m)
    r = hybrid_astar(g.pose, places, task.turn_radius_m, task.bounds, fn_t, cfg)
    rows.append(("transfer", r.reason, r.time_s, r.nodes_expanded, r.length_m))
    return rows


def thesis_tables(scene: Scene) -> Plan:
    cfg = PlannerConfig(families=("dubins",), tabulate_all=True)
    return plan_scene(scene, cfg)


def _pose(q: tuple[float, float, float] | None) -> str:
    if q is None:
        return "feasible"
    return f"({q[0]:.2f}, {q[1]:.2f}, {q[2]:.2f})"


def print_tables(plan: Plan) -> None:
    for phase, title in (("transit", "Table 5.2 (transit)"), ("transfer", "Table 5.3 (transfer)")):
        print(f"\n{title}: Dubins words in the order evaluated; feasible or first collision\n")
        print("| grasp (truck pose) | 1 | 2 | 3 | 4 | 5 | 6 |")
        print("|---|---|---|---|---|---|---|")
        for gi, g in enumerate(plan.grasps):
            trials = [t for t in plan.tried if t.phase == phase and t.grasp_index == gi]
            if not trials:
                ins = [
                    t for t in plan.tried if t.grasp_index == gi and t.phase in ("insert", "lift")
                ]
                why = next(
                    (
                        f"{t.phase} collides at {_pose(t.first_collision)}"
                        for t in ins
                        if not t.feasible
                    ),
                    "",
                )
                if phase == "transit" and why:
                    print(
                        f"| ({g.pose[0]:.2f}, {g.pose[1]:.2f}, {g.pose[2]:.2f}) | {why} | | | | | |"
                    )
                continue
            cells = [f"{t.word} {t.length_m:.1f} m: {_pose(t.first_collision)}" for t in trials]
            cells += [""] * (6 - len(cells))
            print(
                f"| ({g.pose[0]:.2f}, {g.pose[1]:.2f}, {g.pose[2]:.2f}) | "
                + " | ".join(cells[:6])
                + " |"
            )


def main() -> None:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--random", type=int, default=0, help="plan random:0..N-1 as well")
    ap.add_argument("--png", help="write the picture of the thesis plan here")
    ap.add_argument("--tables", action="store_true", help="print the thesis tables 5.2/5.3")
    args = ap.parse_args()

    print(
        f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores, Python "
        f"{platform.python_version()}, numpy {np.__version__}, load average at start "
        f"{os.getloadavg()[0]:.2f}"
    )
    print(f"\nWhole plan, median of {args.repeats} runs (s):\n")
    print(
        "| scene | cspace | grasps | transit | transfer | total | max total | transit word | transfer word |"
    )
    print("|---|---:|---:|---:|---:|---:|---:|---|---|")
    plans = {}
    for name in BUILTIN:
        med, plan = bench_scene(name, args.repeats)
        plans[name] = plan
        words = [s.word for s in plan.segments if s.kind in ("transit", "transfer")] or ["-", "-"]
        print(
            f"| {name} | {med['cspace']:.3f} | {med['grasps']:.3f} | {med['transit']:.3f} | "
            f"{med['transfer']:.3f} | {med['total']:.3f} | {med['max_total']:.3f} | "
            f"{words[0]} | {words[1]} |"
        )

    print("\nFallback search alone (hybrid A*, same C-spaces), per built-in scene:\n")
    print("| scene | phase | outcome | time (s) | expansions | length (m) |")
    print("|---|---|---|---:|---:|---:|")
    for name in BUILTIN:
        for phase, outcome, secs, nodes, length in bench_search(load_scene(name), plans[name]):
            length_s = f"{length:.1f}" if math.isfinite(length) else "-"
            print(f"| {name} | {phase} | {outcome} | {secs:.2f} | {nodes} | {length_s} |")

    if args.random:
        found, totals, failed = 0, [], []
        searches = dict.fromkeys(SEARCH_KINDS, 0)
        for seed in range(args.random):
            plan = plan_scene(load_scene(f"random:{seed}"))
            found += plan.found
            totals.append(plan.timings_s["total"])
            for kind in SEARCH_KINDS:
                searches[kind] += any(t.search_kind == kind for t in plan.tried)
            if not plan.found:
                failed.append((seed, plan.reason))
        slowest = max(range(args.random), key=lambda i: totals[i])
        print(
            f"\nrandom:0..{args.random - 1}: {found}/{args.random} plans found "
            f"({100.0 * found / args.random:.0f} %), total median {statistics.median(totals):.3f} s, "
            f"max {max(totals):.3f} s (random:{slowest}), fallback search used in "
            f"{searches['fallback']}, detour search in {searches['detour']}; "
            f"failures: {failed or 'none'}"
        )

    if args.tables:
        print_tables(thesis_tables(load_scene("thesis")))

    if args.png:
        draw_plan(load_scene("thesis"), plans["thesis"], args.png)
        print(f"\nwrote {args.png}")
    print(f"\nload average at the end {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    main()
