"""The expert on the task family: ``PlannerAgent.for_env`` on unseen random scenes.

For each id, ``--scenes`` random scenes (``random:<first>`` ... ``random:<first + n - 1>``),
one episode each (reset seed = the scene seed): success rate, collisions, the expert's
steps (median, 95th percentile, max) against the id's horizon, and the planning time per
episode. A scene whose own task has no plan counts as a failure of every id (``no plan``).

    python scripts/bench_tasks.py --scenes 40 --first 1000
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import gymnasium as gym  # noqa: E402

import forklift_env  # noqa: E402
from forklift_env.agents import PlannerAgent  # noqa: E402


def run_one(env_id: str, seed: int) -> dict[str, object]:
    """One expert episode on ``random:<seed>``: success, collision, steps, plan seconds."""
    env = gym.make(env_id, scene=f"random:{seed}")
    try:
        try:
            obs, _ = env.reset(seed=seed)
            t0 = time.perf_counter()
            agent = PlannerAgent.for_env(env)
            plan_s = time.perf_counter() - t0
        except ValueError as exc:
            return {
                "success": False,
                "collision": False,
                "steps": 0,
                "plan_s": 0.0,
                "note": str(exc),
            }
        steps = 0
        while True:
            obs, _, terminated, truncated, info = env.step(agent.act(obs))
            steps += 1
            if terminated or truncated:
                break
        return {
            "success": bool(info["is_success"]),
            "collision": info["collision"] is not None,
            "steps": steps,
            "plan_s": plan_s,
            "note": "",
        }
    finally:
        env.close()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenes", type=int, default=40)
    parser.add_argument("--first", type=int, default=1000)
    parser.add_argument("--ids", nargs="*", default=[i for i, _, _ in forklift_env.ENV_IDS])
    args = parser.parse_args()
    horizons = {i: s for i, _, s in forklift_env.ENV_IDS}
    print(f"random:{args.first}..random:{args.first + args.scenes - 1}, one episode per scene")
    print(
        f"{'id':22s} {'success':>9s} {'collisions':>10s} {'steps med':>9s} {'p95':>5s} "
        f"{'max':>5s} {'horizon':>7s} {'max/horizon':>11s} {'plan s':>7s}"
    )
    results: dict[str, list[dict[str, object]]] = {i: [] for i in args.ids}
    for k in range(args.scenes):  # scenes outside: one reference plan per scene
        for env_id in args.ids:
            results[env_id].append(run_one(env_id, args.first + k))
    for env_id in args.ids:
        rows = results[env_id]
        ok = [r for r in rows if r["success"]]
        steps = np.array([r["steps"] for r in ok], dtype=float)
        plan = np.array([r["plan_s"] for r in rows if r["steps"]], dtype=float)
        collisions = sum(bool(r["collision"]) for r in rows)
        med = np.median(steps) if steps.size else float("nan")
        p95 = np.percentile(steps, 95) if steps.size else float("nan")
        top = steps.max() if steps.size else float("nan")
        print(
            f"{env_id:22s} {len(ok):4d}/{len(rows):<4d} {collisions:10d} {med:9.0f} {p95:5.0f} "
            f"{top:5.0f} {horizons[env_id]:7d} {top / horizons[env_id]:11.2f} "
            f"{np.median(plan) if plan.size else float('nan'):7.3f}"
        )
        for k, r in enumerate(rows):
            if not r["success"]:
                print(f"  failed: random:{args.first + k} {r['note'] or r}")


if __name__ == "__main__":
    main()
