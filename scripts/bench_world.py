"""Benchmark of the pybullet world: construction per scene and one contact query.

Prints a table: scene | bodies | build (ms) | contacts() (µs per call) | forklift_contacts()
(µs per call). Run: ``python scripts/bench_world.py [--repeat 5] [--random 10]``.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from forklift_env.scene import builtin_scene_names, load_scene
from forklift_env.world import World


def _per_call_us(fn: object, n: int) -> float:
    assert callable(fn)
    start = time.perf_counter()
    for _ in range(n):
        fn()
    return (time.perf_counter() - start) / n * 1e6


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=5, help="builds per scene (median)")
    parser.add_argument("--random", type=int, default=10, help="random scenes random:0..N-1")
    parser.add_argument("--calls", type=int, default=500, help="contact queries per scene")
    args = parser.parse_args(argv)
    names = builtin_scene_names() + [f"random:{s}" for s in range(args.random)]
    print("| scene | bodies | build (ms) | contacts() (µs) | forklift_contacts() (µs) |")
    print("|---|---:|---:|---:|---:|")
    for name in names:
        scene = load_scene(name)
        builds = []
        for _ in range(args.repeat):
            t0 = time.perf_counter()
            world = World(scene)
            builds.append(time.perf_counter() - t0)
            world.close()
        with World(scene) as world:
            every = _per_call_us(world.contacts, args.calls)
            truck = _per_call_us(world.forklift_contacts, args.calls)
            bodies = len(world.body_names)
        print(
            f"| {name} | {bodies} | {statistics.median(builds) * 1e3:.1f} | {every:.0f} | {truck:.0f} |"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
