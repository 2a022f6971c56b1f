"""Benchmark of the main command: ``forklift-env run --scene S --gif``, today's code against a
baseline commit, side by side.

    python scripts/bench_run.py [--baseline REF] [--scene thesis] [--repeat 3] [--no-gif]

The baseline (default ``BASELINE_REF``, the commit before the tiled pictures) is exported with
``git archive`` into a temporary folder and run with the same interpreter; the two commands run
alternately, ``--repeat`` times each, as fresh processes (imports, planning, the episode and
the GIF included). Printed: median wall and CPU seconds (user + system of the child) of
each, and the ratio, with the load average at the start. Each version runs once untimed
first (compiled caches written).
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
#: The commit whose ``run --gif`` the README's first figure was measured against.
BASELINE_REF = "9371781"


def export(repo: Path, ref: str, folder: Path) -> Path:
    """The tree of ``ref`` of the git repository ``repo`` in ``folder`` (``git archive``)."""
    archive = subprocess.run(
        ["git", "-C", str(repo), "archive", ref], check=True, capture_output=True
    ).stdout
    subprocess.run(["tar", "x", "-C", str(folder)], input=archive, check=True)
    return folder


def run_driver(tree: Path, driver: str, args: list[str], cache_dir: Path | None = None) -> Any:
    """The JSON on the last line that ``python -c driver args`` prints, run on the code in
    ``tree`` from an empty folder (so that the current directory does not shadow it), with
    the plan cache in ``cache_dir`` (None: no disk cache)."""
    env = {**os.environ, "PYTHONPATH": str(tree)}
    env.pop("FORKLIFT_ENV_CACHE_DIR", None)
    if cache_dir is not None:
        env["FORKLIFT_ENV_CACHE_DIR"] = str(cache_dir)
    with tempfile.TemporaryDirectory() as empty:
        out = subprocess.run(
            [sys.executable, "-c", driver, *args],
            env=env,
            cwd=empty,
            check=True,
            capture_output=True,
            text=True,
        )
    return json.loads(out.stdout.strip().splitlines()[-1])


def run_once(tree: Path, scene: str, gif: bool, out: Path) -> tuple[float, float]:
    """(wall s, CPU s) of one ``run`` in a fresh process on the code in ``tree``."""
    cmd = [sys.executable, "-m", "forklift_env.cli", "run", "--scene", scene]
    cmd += ["--json", str(out / "run.json")]
    if gif:
        cmd += ["--gif", str(out / "run.gif")]
    env = {**os.environ, "PYTHONPATH": str(tree)}
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    subprocess.run(cmd, env=env, cwd=out, check=True, capture_output=True)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return wall, cpu


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--baseline", default=BASELINE_REF, help="git ref of the baseline")
    ap.add_argument("--repo", type=Path, default=ROOT, help="git repository of the baseline")
    ap.add_argument("--scene", default="thesis")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--no-gif", action="store_true", help="time run without --gif")
    args = ap.parse_args()
    gif = not args.no_gif
    print(
        f"# {os.cpu_count()} cores, load average at start {os.getloadavg()[0]:.2f}; "
        f"forklift-env run --scene {args.scene}{' --gif' if gif else ''}; "
        f"median of {args.repeat} fresh processes each, alternating"
    )
    with tempfile.TemporaryDirectory() as tmp:
        base_dir = Path(tmp) / "baseline"
        base_dir.mkdir()
        base = export(args.repo, args.baseline, base_dir)
        out = Path(tmp) / "out"
        out.mkdir()
        trees = {f"baseline {args.baseline}": base, "this tree": ROOT}
        for tree in trees.values():
            run_once(tree, args.scene, gif, out)  # compiled caches, first imports
        times: dict[str, list[tuple[float, float]]] = {name: [] for name in trees}
        for _ in range(args.repeat):
            for name, tree in trees.items():
                times[name].append(run_once(tree, args.scene, gif, out))
    print("| code | wall (s) | CPU (s) |")
    print("|---|---|---|")
    med = {}
    for name, runs in times.items():
        med[name] = (statistics.median(w for w, _ in runs), statistics.median(c for _, c in runs))
        print(f"| {name} | {med[name][0]:.2f} | {med[name][1]:.2f} |")
    (bw, bc), (tw, tc) = med[f"baseline {args.baseline}"], med["this tree"]
    print(f"| ratio (this / baseline) | {tw / bw:.2f}x | {tc / bc:.2f}x |")


if __name__ == "__main__":
    main()
