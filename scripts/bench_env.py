"""Benchmark of ForkliftPallet-v0: step throughput, reset time, a full planner episode.

Rows:

- ``env.step`` headless (no rendering) under uniform random actions, through
  ``gymnasium.make`` (so with its wrappers), without lidar and with 32 lidar rays; the
  time of ``step`` calls only (resets on termination are not counted);
- ``env.step`` while the planner agent delivers the pallet (close to pallets and walls, so
  the contact check queries pybullet on most steps; the agent's own time excluded);
- ``reset`` of a fixed scene (the world is kept) and of a new random scene per reset (the
  world is rebuilt);
- the wall time of a whole planner episode on the ``thesis`` scene, planning included.

- the anchor: a raw pybullet loop on the same world (the truck moved by
  ``resetBasePositionAndOrientation`` along the same random poses, then
  ``performCollisionDetection``), and each step row's ratio to it.

The process is pinned to one CPU core.

    python scripts/bench_env.py [--steps 20000] [--repeats 3]
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import gymnasium as gym  # noqa: E402

import forklift_env  # noqa: E402,F401  (registers the env)
from forklift_env.agents import PlannerAgent  # noqa: E402
from forklift_env.env import ForkliftPalletEnv  # noqa: E402
from forklift_env.episode import run_episode  # noqa: E402
from forklift_env.scene import load_scene  # noqa: E402


def raw_pybullet_steps(scene: str, steps: int, seed: int = 0) -> float:
    """Steps per second of a bare pybullet loop on the scene's world: move the truck,
    run the collision detection (the anchor of the step rows)."""
    from forklift_env.world import FORKLIFT_NAME, World

    world = World(scene)
    client = world._bc  # the world's own pybullet client
    truck = world.body_id(FORKLIFT_NAME)
    x0, y0, x1, y1 = world.scene.bounds
    rng = np.random.default_rng(seed)
    xy = rng.uniform((x0, y0), (x1, y1), (steps, 2))
    yaw = rng.uniform(-np.pi, np.pi, steps)
    poses = [
        ((x, y, 0.0), (0.0, 0.0, np.sin(0.5 * t), np.cos(0.5 * t)))
        for (x, y), t in zip(xy, yaw, strict=True)
    ]
    t0 = time.perf_counter()
    for position, orientation in poses:
        client.resetBasePositionAndOrientation(truck, position, orientation)
        client.performCollisionDetection()
    elapsed = time.perf_counter() - t0
    world.close()
    return steps / elapsed


def random_steps(scene: str, lidar_rays: int, steps: int, seed: int = 0) -> float:
    """Steps per second of ``env.step`` under random actions."""
    env = gym.make("ForkliftPallet-v0", scene=scene, lidar_rays=lidar_rays)
    rng = np.random.default_rng(seed)
    actions = rng.uniform(-1.0, 1.0, (steps, 4)).astype(np.float32)
    env.reset(seed=seed)
    stepping = 0.0
    step = env.step
    for a in actions:
        t = time.perf_counter()
        _, _, terminated, truncated, _ = step(a)
        stepping += time.perf_counter() - t
        if terminated or truncated:
            env.reset()
    env.close()
    return steps / stepping


def planner_steps(scene_name: str) -> tuple[float, int]:
    """(steps per second of ``env.step`` alone, steps) during a planner delivery."""
    scene = load_scene(scene_name)
    agent = PlannerAgent.for_scene(scene)
    env = ForkliftPalletEnv(scene=scene, max_episode_steps=4000)
    obs, _ = env.reset(seed=0)
    stepping, n = 0.0, 0
    while not agent.done:
        action = agent.act(obs)
        t = time.perf_counter()
        obs, _, terminated, truncated, _ = env.step(action)
        stepping += time.perf_counter() - t
        n += 1
        if terminated or truncated:
            break
    env.close()
    return n / stepping, n


def reset_ms(scene: str | None, resets: int) -> float:
    env = ForkliftPalletEnv(scene=scene)
    env.reset(seed=0)
    t = time.perf_counter()
    for i in range(resets):
        env.reset(seed=i + 1)
    elapsed = time.perf_counter() - t
    env.close()
    return 1e3 * elapsed / resets


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=20000, help="random steps per row")
    parser.add_argument("--repeats", type=int, default=3, help="best of this many runs")
    args = parser.parse_args()
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})

    best = lambda f: max(f() for _ in range(args.repeats))  # noqa: E731
    rows: list[tuple[str, str, str]] = []
    anchor = best(lambda: raw_pybullet_steps("thesis", args.steps))
    rows.append(("raw pybullet loop, thesis (anchor)", f"{anchor:,.0f} steps/s", "1.00x"))
    for scene in ("thesis", "aisles"):
        for rays in (0, 32):
            rate = best(lambda s=scene, r=rays: random_steps(s, r, args.steps))
            rows.append(
                (
                    f"env.step, random actions, {scene}, lidar {rays}",
                    f"{rate:,.0f} steps/s",
                    f"{rate / anchor:.2f}x",
                )
            )
    for scene in ("thesis", "loading"):
        rate, n = planner_steps(scene)
        rows.append(
            (
                f"env.step, planner agent, {scene} ({n} steps)",
                f"{rate:,.0f} steps/s",
                f"{rate / anchor:.2f}x",
            )
        )
    rows.append(
        (
            "reset, fixed scene (thesis)",
            f"{min(reset_ms('thesis', 200) for _ in range(args.repeats)):.2f} ms",
            "-",
        )
    )
    rows.append(("reset, new random scene", f"{reset_ms(None, 10):.1f} ms", "-"))
    timings = []
    for _ in range(args.repeats):
        t = time.perf_counter()
        result = run_episode("thesis", 0)
        timings.append((time.perf_counter() - t, result))
    wall, result = min(timings, key=lambda x: x[0])
    rows.append(
        (
            f"planner episode, thesis (plan {result['plan_time_s']:.2f} s, {result['steps']} steps, "
            f"delivered {result['delivered']})",
            f"{wall:.2f} s",
            "-",
        )
    )

    width = max(len(r[0]) for r in rows)
    print(f"# load average at start {os.getloadavg()[0]:.2f}; best of {args.repeats}")
    print(f"| {'measurement'.ljust(width)} | {'measured':>16} | {'vs anchor':>9} |")
    print(f"|{'-' * (width + 2)}|{'-' * 17}:|{'-' * 10}:|")
    for name, value, target in rows:
        print(f"| {name.ljust(width)} | {value:>16} | {target:>9} |")


if __name__ == "__main__":
    main()
