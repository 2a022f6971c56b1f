"""Episodes per second of a batch on the local pool and on Ray, 1 and 2 workers, and the
cost of one task.

    python scripts/bench_scale.py [--episodes 8] [--first 20]

Runs the same planner-agent episodes (``random:FIRST`` ..) with each engine of
``forklift_env.batch`` and prints episodes/s with the ratio against one in-process worker
timed in the same run (the baseline), then the overhead of one task measured with a task
that does nothing (one at a time: the round trip; 200 at once: the throughput), the
bytes shipped per episode (the pickled ``EpisodeSpec``) and returned (the result), and the
time to start a local Ray instance. One episode on another scene runs first, in this
process, so that every engine finds the compiled kernels on disk. Every engine must return the same results (timings
aside); the script checks that and exits 1 otherwise.
"""

from __future__ import annotations

import argparse
import multiprocessing
import os
import pickle
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from forklift_env.batch import (  # noqa: E402
    EpisodeSpec,
    LocalPool,
    episode_specs,
    run_batch,
    run_spec,
    without_timings,
)
from forklift_env.distributed import RayEngine, connect  # noqa: E402

NOOP_TASKS = 200


def noop(x: int) -> int:
    return x


def timed_batch(specs: list[EpisodeSpec], engine: Any) -> tuple[float, list[dict[str, Any]]]:
    t0 = time.perf_counter()
    report = run_batch(specs, engine, progress=False)
    wall = time.perf_counter() - t0
    if not report.complete or report.failed:
        raise SystemExit(f"{engine.name}: the batch did not complete")
    return wall, [without_timings(r) for r in report.results]


def pool_overhead(workers: int) -> tuple[float, float]:
    """(round trip s, throughput s per task) of a no-op task in a warm spawned pool."""
    context = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(max_workers=workers, mp_context=context) as pool:
        list(pool.map(noop, range(4 * workers)))  # start and warm every worker
        t0 = time.perf_counter()
        for i in range(50):
            pool.submit(noop, i).result()
        trip = (time.perf_counter() - t0) / 50
        t0 = time.perf_counter()
        list(pool.map(noop, range(NOOP_TASKS)))
        each = (time.perf_counter() - t0) / NOOP_TASKS
    return trip, each


def ray_overhead() -> tuple[float, float]:
    """(round trip s, throughput s per task) of a no-op Ray task on warm workers."""
    import ray

    task = ray.remote(num_cpus=1)(noop)
    ray.get([task.remote(i) for i in range(8)])
    t0 = time.perf_counter()
    for i in range(50):
        ray.get(task.remote(i))
    trip = (time.perf_counter() - t0) / 50
    t0 = time.perf_counter()
    ray.get([task.remote(i) for i in range(NOOP_TASKS)])
    each = (time.perf_counter() - t0) / NOOP_TASKS
    return trip, each


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--episodes", type=int, default=8, help="episodes per engine")
    parser.add_argument("--first", type=int, default=20, help="first random scene")
    args = parser.parse_args(argv)
    import ray

    specs = episode_specs([f"random:{args.first + i}" for i in range(args.episodes)])
    print(
        f"{args.episodes} episodes (random:{args.first} .. random:{args.first + args.episodes - 1}), "
        f"{os.cpu_count()} CPUs, load average {os.getloadavg()[0]:.1f} at the start"
    )
    t0 = time.perf_counter()
    run_spec(episode_specs([f"random:{args.first + args.episodes}"])[0])  # compiles, fills caches
    print(f"warm-up episode (numba compilation kept on disk): {time.perf_counter() - t0:.1f} s")
    rows: list[tuple[str, int, float]] = []
    reference: list[dict[str, Any]] | None = None
    same = True
    starts: dict[int, float] = {}
    trips: dict[str, tuple[float, float]] = {}
    for name, workers in (("local", 1), ("local", 2), ("ray", 1), ("ray", 2)):
        if name == "local":
            engine: Any = LocalPool(workers)
        else:
            t0 = time.perf_counter()
            connect(None, num_cpus=workers)
            starts[workers] = time.perf_counter() - t0
            engine = RayEngine(workers=workers)
        wall, results = timed_batch(specs, engine)
        if name == "ray" and workers == 2:
            trips["ray"] = ray_overhead()
        if name == "ray":
            ray.shutdown()
        if reference is None:
            reference = results
        same &= results == reference
        rows.append((name, workers, wall))
        print(f"  {name} x{workers}: {wall:.1f} s", flush=True)
    trips["local pool"] = pool_overhead(2)

    base = args.episodes / rows[0][2]
    print()
    print("| engine | workers | wall (s) | episodes/s | vs. 1 in-process worker |")
    print("| --- | ---: | ---: | ---: | ---: |")
    for name, workers, wall in rows:
        label = "local pool" if name == "local" else "Ray (local instance)"
        if name == "local" and workers == 1:
            label = "in-process"
        rate = args.episodes / wall
        print(f"| {label} | {workers} | {wall:.1f} | {rate:.3f} | {rate / base:.2f}x |")
    print()
    print("| per task (no-op, warm workers) | round trip (ms) | throughput (ms/task) |")
    print("| --- | ---: | ---: |")
    for label, (trip, each) in trips.items():
        print(f"| {label} | {1e3 * trip:.2f} | {1e3 * each:.2f} |")
    print()
    spec_bytes = max(len(pickle.dumps(s)) for s in specs)
    result_bytes = max(len(pickle.dumps(r)) for r in reference or [])
    print(f"shipped per episode: {spec_bytes} B (EpisodeSpec), returned: {result_bytes} B")
    print(
        "local Ray instance start: "
        + ", ".join(f"{t:.1f} s ({n} CPU)" for n, t in sorted(starts.items()))
    )
    print(f"load average at the end: {os.getloadavg()[0]:.1f}")
    print(f"results identical across engines (timings aside): {same}")
    return 0 if same else 1


if __name__ == "__main__":
    raise SystemExit(main())
