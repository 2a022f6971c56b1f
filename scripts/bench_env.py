"""Benchmark of the env's step: this tree against a baseline commit and a raw pybullet loop.

Rows (CPU time of the loop, ``time.process_time``; resets after an episode end are inside
the loop, about one in a few thousand steps; one step and a reset before the clock starts,
as the first step loads the machine code of the compiled free step):

- ``env.step`` under uniform random actions through ``gymnasium.make`` (with its wrappers),
  on ``thesis`` and ``aisles``, without lidar and with 32 lidar rays; and on ``thesis``
  without lidar, the env's own ``step`` (``env.unwrapped.step``: what the wrappers cost);
- ``env.step`` along a planner-agent delivery (``thesis``, ``loading``): the agent's actions
  recorded once, then replayed (close to pallets and walls, so the contact check queries
  pybullet on most steps; the agent's own time is not counted);
- ``reset`` of a fixed scene (the world kept) and of a new random scene per reset;
- the first ``env.step`` of the process (wall time: imports done by the step, the compiled
  free step loaded from its cache or compiled);
- a whole planner episode on ``thesis`` (``run_episode``: planning and execution, no
  pictures; after the planner row of the same scene, so planning reuses the kept kernels,
  C-spaces and grasps).

The anchor of each step row, timed in the same process right after it: a raw pybullet loop
on the same world, the truck moved by ``resetBasePositionAndOrientation`` to each pose the
row's steps visited, then ``performCollisionDetection`` — what a step costs with no
kinematics, contact logic, observation or reward. "vs anchor" is the row's rate over it.
For comparison, not an anchor: the same raw loop over poses drawn uniformly on the whole
floor of ``thesis`` (where the truck touches shelves and pallets; random actions keep it
near its start).

Each measurement process holds one tree: this one, or a ``git archive`` of ``--baseline``
(default the commit before the step's fast paths); the two alternate, ``--repeats`` times,
each process pinned to one core; every figure is the best of its repeats.

    python scripts/bench_env.py [--steps 10000] [--repeats 3] [--baseline beb79b3]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tarfile
import tempfile
import time
from io import BytesIO
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent
#: The commit before the env's step fast paths.
BASELINE = "beb79b3"


# --------------------------------------------------------------------------- measurements
# (run in a worker process whose sys.path starts with the tree measured)


def raw_pybullet_steps(env: Any, poses: list[tuple[float, float, float]]) -> float:
    """Steps per second (CPU) of a bare pybullet loop on the env's world over ``poses``."""
    import math

    from forklift_env.world import FORKLIFT_NAME

    world = env.unwrapped.world
    client = world._bc  # the world's own pybullet client: the anchor bypasses the world
    truck = world.body_id(FORKLIFT_NAME)
    frames = [
        ((x, y, 0.0), (0.0, 0.0, math.sin(0.5 * yaw), math.cos(0.5 * yaw))) for x, y, yaw in poses
    ]
    reset, detect = client.resetBasePositionAndOrientation, client.performCollisionDetection
    t0 = time.process_time()
    for position, orientation in frames:
        reset(truck, position, orientation)
        detect()
    return len(frames) / (time.process_time() - t0)


def floor_steps(steps: int, seed: int = 0) -> float:
    """Steps per second (CPU) of the raw loop on ``thesis`` over poses drawn uniformly on
    the whole floor (yaw too): not what random actions visit (they stay near the start,
    in free space), so no row's anchor; shown for comparison."""
    import math

    import gymnasium as gym
    import numpy as np

    env = gym.make("ForkliftPallet-v0", scene="thesis")
    env.reset(seed=seed)
    x0, y0, x1, y1 = env.unwrapped.world.scene.bounds  # type: ignore[attr-defined]
    rng = np.random.default_rng(seed)
    xy = rng.uniform((x0, y0), (x1, y1), (steps, 2)).tolist()
    yaw = rng.uniform(-math.pi, math.pi, steps).tolist()
    rate = raw_pybullet_steps(env, [(x, y, t) for (x, y), t in zip(xy, yaw, strict=True)])
    env.close()
    return rate


def visited(observations: list[Any]) -> list[tuple[float, float, float]]:
    import math

    return [
        (float(o[0]), float(o[1]), math.atan2(float(o[3]), float(o[2])))
        for o in (obs["observation"] for obs in observations)
    ]


#: Wall time (s) of each env's first step in this process.
FIRST_STEP_S: list[float] = []


def random_steps(
    scene: str, lidar_rays: int, steps: int, seed: int = 0, wrapped: bool = True
) -> tuple[float, float]:
    """(steps per second of ``env.step`` under random actions, the anchor's); the step of
    ``gym.make``'s env (with its wrappers) or of the env itself (``wrapped=False``)."""
    import gymnasium as gym
    import numpy as np

    env = gym.make("ForkliftPallet-v0", scene=scene, lidar_rays=lidar_rays)
    actions = np.random.default_rng(seed).uniform(-1.0, 1.0, (steps, 4)).astype(np.float32)
    env.reset(seed=seed)
    t0 = time.perf_counter()
    env.step(actions[0])  # before the clock: the first step loads the compiled step
    FIRST_STEP_S.append(time.perf_counter() - t0)
    env.reset(seed=seed)
    seen: list[Any] = []
    step, keep = (env.step if wrapped else env.unwrapped.step), seen.append
    # without the wrappers the episodes end at the same time limit (counted here)
    limit = steps + 1 if wrapped or env.spec is None else env.spec.max_episode_steps
    assert limit is not None
    count = 0
    t0 = time.process_time()
    for a in actions:
        obs, _, terminated, truncated, _ = step(a)
        keep(obs)
        count += 1
        if terminated or truncated or count >= limit:
            env.reset()
            count = 0
    rate = steps / (time.process_time() - t0)
    anchor = raw_pybullet_steps(env, visited(seen))
    env.close()
    return rate, anchor


def planner_steps(scene_name: str, repeats: int = 3) -> tuple[float, float, int]:
    """(steps per second of ``env.step`` replaying a planner delivery, the anchor's, steps)."""
    from forklift_env.agents import PlannerAgent
    from forklift_env.env import ForkliftPalletEnv
    from forklift_env.scene import load_scene

    scene = load_scene(scene_name)
    agent = PlannerAgent.for_scene(scene)
    env = ForkliftPalletEnv(scene=scene, max_episode_steps=4000)
    obs, _ = env.reset(seed=0)
    actions: list[Any] = []
    seen: list[Any] = []
    while not agent.done:
        actions.append(agent.act(obs))
        obs, _, terminated, truncated, _ = env.step(actions[-1])
        seen.append(obs)
        if terminated or truncated:
            break
    best = 0.0
    for _ in range(repeats):
        env.reset(seed=0)
        step = env.step
        t0 = time.process_time()
        for a in actions:
            step(a)
        best = max(best, len(actions) / (time.process_time() - t0))
    anchor = raw_pybullet_steps(env, visited(seen))
    env.close()
    return best, anchor, len(actions)


def reset_ms(scene: str | None, resets: int) -> float:
    from forklift_env.env import ForkliftPalletEnv

    env = ForkliftPalletEnv(scene=scene)
    env.reset(seed=0)
    t0 = time.process_time()
    for i in range(resets):
        env.reset(seed=i + 1)
    elapsed = time.process_time() - t0
    env.close()
    return 1e3 * elapsed / resets


def measure(steps: int) -> dict[str, list[float]]:
    """Every row of one tree: name -> [value, anchor] (steps/s) or [value] (ms)."""
    import forklift_env  # noqa: F401  (registers the ids)

    rows: dict[str, list[float]] = {}
    for scene in ("thesis", "aisles"):
        for rays in (0, 32):
            rows[f"env.step, random actions, {scene}, lidar {rays}"] = list(
                random_steps(scene, rays, steps)
            )
    rows["env.step, random actions, thesis, lidar 0, no wrappers"] = list(
        random_steps("thesis", 0, steps, wrapped=False)
    )
    rows["raw pybullet loop, thesis, uniform poses over the floor, steps/s"] = [floor_steps(steps)]
    rows["first env.step of a process (wall), ms"] = [1e3 * FIRST_STEP_S[0]]
    for scene in ("thesis", "loading"):
        rate, anchor, n = planner_steps(scene)
        rows[f"env.step, planner agent, {scene}"] = [rate, anchor]
        rows[f"steps of the planner agent's delivery, {scene}"] = [float(n)]
    rows["reset, fixed scene (thesis), ms"] = [reset_ms("thesis", 200)]
    rows["reset, new random scene, ms"] = [reset_ms(None, 5)]
    from forklift_env.episode import run_episode

    t0 = time.process_time()
    result = run_episode("thesis", 0)
    rows["planner episode, thesis, s"] = [time.process_time() - t0]
    delivered = float(result["steps"]) if result["delivered"] else 0.0
    rows["steps of the planner episode, thesis (0: not delivered)"] = [delivered]
    return rows


# --------------------------------------------------------------------------- driver


def export(commit: str, into: Path) -> Path:
    """A ``git archive`` of ``commit`` unpacked under ``into``."""
    data = subprocess.run(
        ["git", "archive", "--format=tar", commit], cwd=ROOT, check=True, capture_output=True
    ).stdout
    with tarfile.open(fileobj=BytesIO(data)) as tar:
        tar.extractall(into, filter="data")
    return into


def run_worker(tree: Path, steps: int) -> dict[str, list[float]]:
    out = subprocess.run(
        [sys.executable, __file__, "--worker", str(tree), "--steps", str(steps)],
        check=True,
        capture_output=True,
        text=True,
        env={**os.environ, "PYTHONPATH": str(tree)},
    ).stdout
    result: dict[str, list[float]] = json.loads(out.strip().splitlines()[-1])
    return result


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=10000, help="random steps per row")
    parser.add_argument("--repeats", type=int, default=3, help="best of this many processes")
    parser.add_argument("--baseline", default=BASELINE, help="commit measured side by side")
    parser.add_argument("--worker", type=Path, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.worker is not None:
        sys.path.insert(0, str(args.worker))
        if hasattr(os, "sched_setaffinity"):
            os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})
        print(json.dumps(measure(args.steps)))
        return

    start_load = os.getloadavg()[0]
    best: dict[str, dict[str, list[float]]] = {"baseline": {}, "tree": {}}
    with tempfile.TemporaryDirectory() as tmp:
        trees = {"baseline": export(args.baseline, Path(tmp)), "tree": ROOT}
        for _ in range(args.repeats):
            for which, tree in trees.items():
                for name, values in run_worker(tree, args.steps).items():
                    kept = best[which].get(name)
                    # steps/s (with its anchor or alone): the most; ms and s: the least
                    rate = len(values) == 2 or name.endswith("steps/s")
                    if kept is None or (values[0] > kept[0] if rate else values[0] < kept[0]):
                        best[which][name] = values
    head = subprocess.run(
        ["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True, text=True
    ).stdout.strip()
    print(
        f"# 2-core load average {start_load:.2f} at start, {os.getloadavg()[0]:.2f} at end; "
        f"CPU time, best of {args.repeats} processes per tree, {args.steps} random steps per row"
    )
    width = max(len(n) for n in best["tree"])
    print(
        f"| {'measurement'.ljust(width)} | baseline {args.baseline} | this tree {head} "
        "| this / baseline | baseline vs anchor | this vs anchor |"
    )
    print(f"|{'-' * (width + 2)}|---:|---:|---:|---:|---:|")
    for name, values in best["tree"].items():
        base = best["baseline"].get(name)
        if len(values) == 2 and base is not None:
            print(
                f"| {name.ljust(width)} | {base[0]:,.0f} /s | {values[0]:,.0f} /s "
                f"| {values[0] / base[0]:.2f}x | {base[0] / base[1]:.2f}x "
                f"| {values[0] / values[1]:.2f}x |"
            )
        elif base is not None and name.startswith("steps of"):
            print(f"| {name.ljust(width)} | {base[0]:.0f} | {values[0]:.0f} | - | - | - |")
        elif base is not None and name.endswith("steps/s"):
            print(
                f"| {name.ljust(width)} | {base[0]:,.0f} /s | {values[0]:,.0f} /s "
                f"| {values[0] / base[0]:.2f}x | - | - |"
            )
        elif base is not None:
            print(
                f"| {name.ljust(width)} | {base[0]:.2f} | {values[0]:.2f} "
                f"| {values[0] / base[0]:.2f}x | - | - |"
            )


if __name__ == "__main__":
    main()
