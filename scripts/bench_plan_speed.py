"""Benchmark of the whole plan, cold and warm, against a baseline commit in the same run.

    python scripts/bench_plan_speed.py [--baseline REF] [--scene thesis] [--repeat 5] [--random 100]

For the baseline (``git archive`` of REF into a temporary folder) and this tree, each run is a
fresh process that imports the package, loads the scene and calls ``plan_scene`` twice:

* ``cold``: the first plan of the process (nothing in memory, no disk cache; numba's
  compiled code, where a tree uses it, loaded from its on-disk cache, which the untimed
  first run of each tree writes);
* ``warm``: the same scene planned again in the process (the caches of ``planners.cache``);
* ``cold, kernels on disk`` (this tree): a fresh process whose ``FORKLIFT_ENV_CACHE_DIR``
  holds only the robot kernels (kind ``kernels``: the truck's bitmaps, empty and carrying
  the pallet, and those of the grasp synthesis; nothing of the scene's obstacles);
* ``cold, full disk cache`` (this tree): the folder also holds the scene's C-spaces and
  grasp synthesis;
* ``import``: seconds to import the package and its planner.

Each row says what its process starts with; each column is a median of ``--repeat`` fresh
processes (wall seconds, and CPU seconds of the plan: ``time.process_time``, every thread;
on a busy machine the wall time of a process is its CPU time stretched by the other work),
with the ratio to the baseline; runs alternate between the set-ups. ``--random N`` then plans ``random:0`` … ``random:N-1``
once each in one process per tree (the first plan of each scene; kernels are reused across
scenes in memory) and prints the median and 95th percentile.
"""

from __future__ import annotations

import argparse
import os
import shutil
import statistics
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_run import BASELINE_REF, ROOT, export, run_driver  # noqa: E402

DRIVER = r"""
import json, sys, time
t0 = time.perf_counter()
try:
    from forklift_env.scene_planning import plan_scene
except ImportError:  # older trees
    from forklift_env.planning import plan_scene
from forklift_env import load_scene
t1 = time.perf_counter()
names = sys.argv[1:]
out = {"import": t1 - t0, "plans": []}
for name in names:
    scene = load_scene(name)
    t, c = time.perf_counter(), time.process_time()
    plan = plan_scene(scene)
    cold, cold_cpu = time.perf_counter() - t, time.process_time() - c
    t, c = time.perf_counter(), time.process_time()
    plan_scene(scene) if len(names) == 1 else None
    warm, warm_cpu = time.perf_counter() - t, time.process_time() - c
    out["plans"].append(
        {"scene": name, "cold": cold, "cold_cpu": cold_cpu, "warm": warm, "warm_cpu": warm_cpu,
         "found": plan.found}
    )
print(json.dumps(out))
"""


def run(tree: Path, names: list[str], cache_dir: Path | None = None) -> dict:
    """The driver's JSON, run on the code in ``tree`` (from an empty folder, so that the
    current directory does not shadow it)."""
    result: dict = run_driver(tree, DRIVER, names, cache_dir)
    return result


def pct(values: list[float], q: float) -> float:
    s = sorted(values)
    return s[min(len(s) - 1, max(0, round(q * (len(s) - 1))))]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--baseline", default=BASELINE_REF)
    ap.add_argument("--repo", type=Path, default=ROOT)
    ap.add_argument("--scene", default="thesis")
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--random", type=int, default=0, help="also plan random:0 .. random:N-1")
    args = ap.parse_args()
    print(
        f"# {os.cpu_count()} cores, load average at start {os.getloadavg()[0]:.2f}; "
        f"scene {args.scene}; medians of {args.repeat} fresh processes per tree, alternating"
    )
    with tempfile.TemporaryDirectory() as tmp:
        base_dir = Path(tmp) / "baseline"
        base_dir.mkdir()
        trees = {f"baseline {args.baseline}": export(args.repo, args.baseline, base_dir)}
        trees["this tree"] = ROOT
        full = Path(tmp) / "cache"
        kernels = Path(tmp) / "kernels"
        for tree in trees.values():
            run(tree, [args.scene])  # numba's on-disk machine code, first imports
        run(ROOT, [args.scene], full)  # the disk cache of the scene
        fresh = "fresh process, no cache"
        setups: dict[str, tuple[Path, Path | None]] = {
            f"{n} ({fresh})": (t, None) for n, t in trees.items()
        }
        setups["this tree (fresh process, robot kernels on disk)"] = (ROOT, kernels)
        setups["this tree (fresh process, full disk cache)"] = (ROOT, full)
        rows: dict[str, list[dict]] = {name: [] for name in setups}
        for _ in range(args.repeat):
            for name, (tree, folder) in setups.items():
                if folder == kernels:  # the robot kernels alone, anew (a run adds the rest)
                    shutil.rmtree(kernels, ignore_errors=True)
                    shutil.copytree(full / "kernels", kernels / "kernels")
                rows[name].append(run(tree, [args.scene], folder))
        print(f"# load average after the runs {os.getloadavg()[0]:.2f}")
        print(
            "| code | import wall (s) | cold plan wall (s) | cold plan CPU (s) "
            "| warm plan wall (s) | warm plan CPU (s) |"
        )
        print("|---|---|---|---|---|---|")
        med: dict[str, tuple[float, ...]] = {}
        keys = ("cold", "cold_cpu", "warm", "warm_cpu")
        for name, runs in rows.items():
            med[name] = (statistics.median(r["import"] for r in runs),) + tuple(
                statistics.median(r["plans"][0].get(k, float("nan")) for r in runs) for k in keys
            )
            print(f"| {name} | " + " | ".join(f"{v:.3f}" for v in med[name]) + " |")
        base = med[f"baseline {args.baseline} ({fresh})"]
        for name in list(setups)[1:]:
            ratios = " | ".join(f"{m / b:.2f}x" for m, b in zip(med[name], base, strict=True))
            print(f"| ratio {name} / baseline | {ratios} |")
        if args.random:
            names = [f"random:{k}" for k in range(args.random)]
            print(f"\nrandom:0 … random:{args.random - 1}, first plan of each scene, one process")
            print("| code | median (s) | p95 (s) | median CPU (s) | p95 CPU (s) | found |")
            print("|---|---|---|---|---|---|")
            for name, tree in trees.items():
                plans = run(tree, names)["plans"]
                cold = [p["cold"] for p in plans]
                cpu = [p.get("cold_cpu", float("nan")) for p in plans]
                found = sum(p["found"] for p in plans)
                print(
                    f"| {name} | {statistics.median(cold):.3f} | {pct(cold, 0.95):.3f} "
                    f"| {statistics.median(cpu):.3f} | {pct(cpu, 0.95):.3f} "
                    f"| {found}/{len(plans)} |",
                    flush=True,
                )
            print(f"# load average at the end {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    main()
