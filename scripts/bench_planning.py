"""Benchmark the project's leg planner against OMPL on the same C-space and queries.

    nice -n 10 python scripts/bench_planning.py [--scenes thesis aisles ...] [--random 10]
        [--first 0] [--ompl-time 1.0] [--rrtstar-time 10.0] [--budget-s 900]
        [--ompl-planners RRTConnect+simplify RRT* BIT*] [--workers 1]

The queries are the legs of the project's own plans: for each scene, the transit (the
start to the chosen pre-grasp pose, the empty truck's C-space) and the transfer (the grasp
to the placement, the loaded truck's C-space, refined by the exact box test where the
C-space is unsure). Each planner answers each query on that same collision test:

- ``project``: the project's leg planner — the free Reeds–Shepp / Dubins curve of least
  cost (also searched where it is a long detour: ``improve_by_search``), else the
  multi-resolution hybrid A* and its shortcut pass (``planners.search``,
  ``planners.manipulation.shortcut``), the configuration the planner ships with;
- ``RRTConnect+simplify`` (``--ompl-time`` s, then OMPL's path simplifier), ``RRT*``
  (``--rrtstar-time`` s) and ``BIT*`` (``--ompl-time`` s), OMPL's Reeds–Shepp state
  space at the same turning radius, states checked at the same 5 cm spacing. Their time
  limits are CPU seconds of this process (``time.process_time``), so a busy machine gives
  them the same effort as a quiet one.

Every path found is re-checked here by sampling it every 2 cm against the collision test;
a path that fails the re-check counts as a failure. Printed per planner: queries solved,
median time per query, and the median and total driven length relative to the best path
any planner found for the query (``1.000`` = the best). Also the project's total driven
length over the scenes against the sum of the per-query best. OMPL is the ``bench``
extra (``pip install ".[bench]"``); without it only the project's planner runs.
``--budget-s`` bounds the whole run (queries not reached are reported as not run).
"""

from __future__ import annotations

import argparse
import faulthandler
import math
import multiprocessing
import os
import statistics
import sys
import time
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor, ThreadPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from forklift_env import load_scene  # noqa: E402
from forklift_env.scene_planning import SceneSpaces, manipulation_task, plan_scene  # noqa: E402
from planners.manipulation import (  # noqa: E402
    Leg,
    PlannerConfig,
    curve_candidates,
    first_collision,
    improve_by_search,
    shortcut,
)
from planners.search import hybrid_astar  # noqa: E402

FloatArray = NDArray[np.float64]
CollisionFn = Callable[[FloatArray], NDArray[np.bool_]]
RECHECK_STEP_M = 0.02
OMPL_PLANNERS = ("RRTConnect+simplify", "RRT*", "BIT*")


@dataclass(frozen=True)
class Query:
    scene: str
    leg: str
    start: tuple[float, float, float]
    goal: tuple[float, float, float]
    fn: CollisionFn
    radius_m: float
    bounds: tuple[float, float, float, float]


@dataclass(frozen=True)
class Answer:
    solved: bool
    time_s: float
    length_m: float
    poses: FloatArray


def queries_of(name: str) -> list[Query]:
    """The transit and transfer legs of the project's plan of scene ``name``."""
    scene = load_scene(name)
    plan = plan_scene(scene)
    if not plan.found or plan.grasp_index is None:
        return []
    task = manipulation_task(scene)
    spaces = SceneSpaces(scene)
    g = plan.grasps[plan.grasp_index]
    out = []
    xmin, ymin, xmax, ymax = (float(b) for b in task.bounds)
    bounds = (xmin, ymin, xmax, ymax)
    transit = plan.segment("transit")
    transfer = plan.segment("transfer")
    pit = plan.carried_pallet_pose_in_truck
    assert transit is not None and transfer is not None and pit is not None
    for leg, seg, fn in (
        ("transit", transit, spaces.transit(g.spread_m)),
        ("transfer", transfer, spaces.transfer(pit, g.spread_m)),
    ):
        out.append(Query(name, leg, seg.start, seg.end, fn, task.turn_radius_m, bounds))
    return out


def recheck(q: Query, poses: FloatArray) -> bool:
    """Whether the path through ``poses`` (k, 3) stays free, sampled every 2 cm (straight
    interpolation between the given poses, which are at most 5 cm apart)."""
    if poses.shape[0] == 0:
        return False
    pieces = [poses[:1]]
    for a, b in zip(poses[:-1], poses[1:], strict=True):
        n = max(1, int(math.ceil(math.hypot(*(b[:2] - a[:2])) / RECHECK_STEP_M)))
        t = np.linspace(0.0, 1.0, n + 1)[1:, None]
        dyaw = math.atan2(math.sin(b[2] - a[2]), math.cos(b[2] - a[2]))
        step = np.hstack([a[:2] + t * (b[:2] - a[:2]), a[2] + t * dyaw])
        pieces.append(step)
    dense = np.vstack(pieces)
    xmin, ymin, xmax, ymax = q.bounds
    inside = (
        (dense[:, 0] >= xmin)
        & (dense[:, 0] <= xmax)
        & (dense[:, 1] >= ymin)
        & (dense[:, 1] <= ymax)
    )
    return bool(inside.all() and np.asarray(q.fn(dense), dtype=bool).all())


def project_planner(q: Query, cfg: PlannerConfig) -> Answer:
    t0 = time.perf_counter()
    best: Leg | None = None
    best_cost = math.inf
    for _family, path in curve_candidates(q.start, q.goal, q.radius_m, cfg.families):
        if path.length >= best_cost:
            break
        poses, dirs = path.sample_with_direction(cfg.curve_step_m)
        cost = path.length + cfg.cusp_cost_m * path.n_cusps
        if first_collision(q.fn, poses) is None and cost < best_cost:
            best = Leg(poses, dirs.astype(np.int8), path.length, path.word, 0)
            best_cost = cost
    if best is None and cfg.search is not None:
        r = hybrid_astar(q.start, [q.goal], q.radius_m, q.bounds, q.fn, cfg.search)
        if r.found:
            leg = Leg(r.poses, r.directions, r.length_m, "search", 0)
            best = shortcut(leg, q.fn, q.radius_m, cfg.families, cfg)
    elif best is not None:
        best, _ = improve_by_search(
            best, q.fn, q.radius_m, q.bounds, cfg, cfg.search_budget_expansions
        )
    dt = time.perf_counter() - t0
    if best is None:
        return Answer(False, dt, math.inf, np.empty((0, 3)))
    return Answer(True, dt, best.length_m, best.poses)


def ompl_planner(kind: str, seconds: float) -> Callable[[Query], Answer]:
    from ompl import base as ob
    from ompl import geometric as og
    from ompl import util as ou

    ou.setLogLevel(ou.LOG_ERROR)

    def solve(q: Query) -> Answer:
        space = ob.ReedsSheppStateSpace(q.radius_m)
        b = ob.RealVectorBounds(2)
        b.setLow(0, q.bounds[0])
        b.setHigh(0, q.bounds[2])
        b.setLow(1, q.bounds[1])
        b.setHigh(1, q.bounds[3])
        space.setBounds(b)
        ss = og.SimpleSetup(space)
        buf = np.empty((1, 3))

        def valid(s: object) -> bool:
            buf[0, 0], buf[0, 1], buf[0, 2] = s.getX(), s.getY(), s.getYaw()  # type: ignore[attr-defined]
            return bool(q.fn(buf)[0])

        ss.setStateValidityChecker(valid)
        si = ss.getSpaceInformation()
        si.setStateValidityCheckingResolution(0.05 / space.getMaximumExtent())
        start, goal = space.allocState(), space.allocState()
        for st, p in ((start, q.start), (goal, q.goal)):
            st.setX(p[0])
            st.setY(p[1])
            st.setYaw(p[2])
        ss.setStartAndGoalStates(start, goal, 1e-3)
        planner = {"RRTConnect+simplify": og.RRTConnect, "RRT*": og.RRTstar, "BIT*": og.BITstar}[
            kind
        ](si)
        ss.setPlanner(planner)
        t0 = time.perf_counter()
        c0 = time.process_time()
        # CPU seconds, not wall seconds: the same search effort on a busy machine
        ss.solve(ob.PlannerTerminationCondition(lambda: time.process_time() - c0 >= seconds))
        if not ss.haveExactSolutionPath():
            return Answer(False, time.perf_counter() - t0, math.inf, np.empty((0, 3)))
        if kind == "RRTConnect+simplify":
            ss.simplifySolution()
        dt = time.perf_counter() - t0
        path = ss.getSolutionPath()
        length = float(path.length())
        path.interpolate(max(2, int(math.ceil(length / 0.05)) + 1))
        poses = np.array(
            [
                [s.getX(), s.getY(), s.getYaw()]
                for s in (path.getState(i) for i in range(path.getStateCount()))
            ]
        )
        return Answer(True, dt, length, poses)

    return solve


def thesis_check() -> None:
    """The measurements behind the README's thesis comparison."""
    import dataclasses

    from planners import dubins
    from planners.geometry import boxes_placed
    from planners.poses import relative

    scene = load_scene("thesis")
    spaces = SceneSpaces(scene)
    plan = plan_scene(scene, PlannerConfig(families=("dubins",), tabulate_all=True))
    g = plan.grasps[0]
    pit = relative(g.pose, scene.task_pallet.pose)
    fn = spaces.transfer(pit, g.spread_m)
    q_g = (6.0, 2.5, 0.5 * math.pi)  # the thesis reads q_G as the truck's pose
    path = next(
        c
        for c in dubins.candidates(g.pose, q_g, scene.forklift.min_turn_radius_m)
        if c.word == "LSL"
    )
    poses = path.sample(0.05)
    refined: Any = fn  # the planner's test: C-space, exact where it is unsure
    coarse = np.asarray(refined.coarse(poses), dtype=np.bool_)
    exact = np.asarray(refined.exact(poses), dtype=np.bool_)
    dist = np.hypot(poses[:, 0] - g.pose[0], poses[:, 1] - g.pose[1])
    print(
        f"thesis LSL from the left grasp to q_G {q_g[:2]} (the truck's pose): "
        f"{path.length:.2f} m, {len(poses)} samples at 5 cm; the 0.1 m C-space rejects "
        f"{int((~coarse).sum())} ({dist[~coarse].min():.2f}-{dist[~coarse].max():.2f} m "
        f"from the grasp), the exact box test {int((~exact).sum())}; the planner's test: "
        f"{'free' if bool(np.asarray(fn(poses)).all()) else 'colliding'}"
    )
    legs = [(s.kind, s.word, round(s.length_m, 2)) for s in plan.segments if s.word]
    print(f"Dubins words only, pallet goal {scene.task.goal}: {plan.reason or 'plan'} {legs}")
    for half in (12.0, 12.8):
        sc = dataclasses.replace(scene, bounds=(-half, -half, half, half))
        p = plan_scene(sc, PlannerConfig(families=("dubins",), tabulate_all=True, search=None))
        free = [
            f"g{t.grasp_index} {t.word} {t.length_m:.1f}" for t in p.trials("transit") if t.feasible
        ]
        print(f"floor ±{half} m: free Dubins transits {free}")
    first = next(
        t.first_collision
        for t in plan.trials("transit")
        if t.word == "LSR" and t.grasp_index == 0 and t.first_collision
    )
    parts = spaces.truck.parts(spaces.truck.insert_lift_m, g.spread_m)
    xy = np.vstack([b.footprint() for b in boxes_placed(parts, first)])
    print(
        f"left grasp LSR first collision {tuple(round(v, 2) for v in first)}: the truck spans "
        f"x {xy[:, 0].min():.2f}..{xy[:, 0].max():.2f} (floor from x = -12)"
    )


@dataclass(frozen=True)
class LegResult:
    """One query's answers: planner name -> (solved, seconds, driven length m)."""

    scene: str
    leg: str
    answers: dict[str, tuple[bool, float, float]]


def scene_results(
    name: str, ompl_kinds: Sequence[str], ompl_time_s: float, rrtstar_time_s: float, seed: int
) -> list[LegResult]:
    """Every planner on the legs of scene ``name``, each path re-checked (a path that fails
    the re-check is a failure). OMPL is seeded with ``seed`` before its first sampling."""
    cfg = PlannerConfig()
    planners: dict[str, Callable[[Query], Answer]] = {"project": lambda q: project_planner(q, cfg)}
    if ompl_kinds:
        from ompl import util as ou

        ou.RNG.setSeed(seed)  # once per process, before any sampling (OMPL's seed is global)
        for kind in ompl_kinds:
            planners[kind] = ompl_planner(kind, rrtstar_time_s if kind == "RRT*" else ompl_time_s)
    out = []
    for q in queries_of(name):
        answers = {}
        for key, solve in planners.items():
            a = solve(q)
            ok = a.solved and recheck(q, a.poses)
            answers[key] = (ok, a.time_s, a.length_m if ok else math.inf)
        out.append(LegResult(q.scene, q.leg, answers))
    return out


Job = tuple[str, Sequence[str], float, float, int]


def _scene_job(job: Job) -> list[LegResult]:
    faulthandler.enable()  # a crash inside OMPL prints the Python stack before the process dies
    return scene_results(*job)


def _in_fresh_process(job: Job) -> list[LegResult] | None:
    """``scene_results(*job)`` in a fresh spawned process; None when the process dies."""
    with ProcessPoolExecutor(1, mp_context=multiprocessing.get_context("spawn")) as ex:
        try:
            return ex.submit(_scene_job, job).result()
        except BrokenProcessPool:
            return None


def run_scene(job: Job, attempts: int = 3) -> tuple[list[LegResult], int]:
    """The legs of one scene, each scene in its own process, and the number of processes
    that died on the way. OMPL 2.0.1 ends a process by a segmentation fault on rare
    queries (not repeatably: its time limits are CPU seconds), so a scene whose process
    dies is run again, up to ``attempts`` times; after that each OMPL planner runs in its
    own process, and one that still dies counts as failing the scene's queries."""
    crashes = 0
    for _ in range(attempts):
        rows = _in_fresh_process(job)
        if rows is not None:
            return rows, crashes
        crashes += 1
    name, kinds, ompl_time_s, rrtstar_time_s, seed = job
    base = _in_fresh_process((name, [], ompl_time_s, rrtstar_time_s, seed))
    if base is None:
        raise RuntimeError(f"{name}: the project's planner alone ended its process")
    merged = [dict(r.answers) for r in base]
    for kind in kinds:
        rows = None
        for _ in range(attempts):
            rows = _in_fresh_process((name, [kind], ompl_time_s, rrtstar_time_s, seed))
            if rows is not None:
                break
            crashes += 1
        for i, answers in enumerate(merged):
            answers[kind] = rows[i].answers[kind] if rows else (False, math.nan, math.inf)
    return [LegResult(r.scene, r.leg, a) for r, a in zip(base, merged, strict=True)], crashes


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenes", nargs="*", default=["thesis", "aisles", "loading"])
    ap.add_argument("--random", type=int, default=10, help="random:K scenes added")
    ap.add_argument("--first", type=int, default=0)
    ap.add_argument("--ompl-time", type=float, default=1.0)
    ap.add_argument("--rrtstar-time", type=float, default=10.0)
    ap.add_argument("--budget-s", type=float, default=900.0)
    ap.add_argument("--no-ompl", action="store_true")
    ap.add_argument(
        "--ompl-planners",
        nargs="*",
        default=list(OMPL_PLANNERS),
        choices=list(OMPL_PLANNERS),
        help="the OMPL planners to run (default: all)",
    )
    ap.add_argument(
        "--workers", type=int, default=1, help="scenes run in this many processes at once"
    )
    ap.add_argument("--thesis", action="store_true", help="the thesis comparison only")
    args = ap.parse_args()
    if args.thesis:
        thesis_check()
        sys.stdout.flush()
        os._exit(0)
    if args.workers < 1:
        ap.error(f"--workers must be >= 1, got {args.workers}")
    t_begin = time.perf_counter()
    names = list(args.scenes) + [f"random:{args.first + i}" for i in range(args.random)]
    kinds: list[str] = []
    if not args.no_ompl:
        try:
            import ompl  # noqa: F401
        except ImportError:
            print("ompl not installed (pip install '.[bench]'): the project's planner only")
        else:
            kinds = list(args.ompl_planners)
    keys = ["project", *kinds]
    # one fresh process per scene, OMPL seeded by the scene's place in the list: the
    # answers do not depend on --workers or on which process ran which scene
    jobs = [(n, kinds, args.ompl_time, args.rrtstar_time, 1 + k) for k, n in enumerate(names)]
    legs: list[LegResult] = []
    not_run = 0
    crashes = 0
    pool = ThreadPoolExecutor(args.workers)
    futures = [pool.submit(run_scene, job) for job in jobs]
    for done, fut in enumerate(futures):
        if time.perf_counter() - t_begin > args.budget_s:
            not_run = len(names) - done
            break
        rows, died = fut.result()
        crashes += died
        for r in rows:
            legs.append(r)
            row = "  ".join(
                f"{k} {r.answers[k][2]:7.2f}" if r.answers[k][0] else f"{k}    fail" for k in keys
            )
            print(f"{r.scene:>12} {r.leg:8} {row}", flush=True)
    pool.shutdown(wait=not_run == 0, cancel_futures=True)
    best = [min((r.answers[k][2] for k in keys), default=math.inf) for r in legs]
    solvable = [i for i, b in enumerate(best) if math.isfinite(b)]
    print()
    print(f"{len(legs)} queries on {len(names) - not_run} scenes ({not_run} not run: budget)")
    if crashes:
        print(f"{crashes} scene processes died inside OMPL and were run again")
    print(
        f"{'planner':<22}{'solved':>10}{'median s':>10}{'median len/best':>17}{'total len/best':>16}"
    )
    for key in keys:
        ans = [r.answers[key] for r in legs]
        solved = [i for i in solvable if ans[i][0]]
        times = [a[1] for a in ans]
        ratios = [ans[i][2] / best[i] for i in solved]
        common = sum(best[i] for i in solved)
        total = sum(ans[i][2] for i in solved) / common if common else math.nan
        med_ratio = statistics.median(ratios) if ratios else math.nan
        print(
            f"{key:<22}{len(solved):>5}/{len(solvable):<4}{statistics.median(times) if times else math.nan:>10.3f}"
            f"{med_ratio:>17.3f}{total:>16.3f}"
        )
    proj = [r.answers["project"] for r in legs]
    if solvable and all(proj[i][0] for i in solvable):
        total_p = sum(proj[i][2] for i in solvable)
        total_b = sum(best[i] for i in solvable)
        print(
            f"project total driven length {total_p:.1f} m vs best known {total_b:.1f} m: "
            f"{100.0 * (total_p / total_b - 1.0):+.2f} %"
        )


if __name__ == "__main__":
    main()
