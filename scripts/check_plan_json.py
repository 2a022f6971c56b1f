"""Check that this tree plans exactly as a baseline commit: plan JSON byte for byte.

    python scripts/check_plan_json.py [--baseline REF] [--scenes thesis,aisles,loading] [--random 5]

The baseline (default ``main``) is exported with ``git archive`` into a temporary folder.
For each tree a fresh process plans every scene (``plan_scene``, then ``plan_to_dict``) and
prints the JSON with the timings left out (they are the only part of a plan allowed to
differ); the grasp synthesis JSON of the ``grasps`` command (``grasps_to_dict``, timings
left out) is compared too. Prints one line per scene and exits 1 if any differs.
``--sets``: this tree's process loads numba first, so that the grasp windows' C-spaces are
computed by bit sets (``compute_cspace`` method "auto") instead of FFT.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_run import ROOT, export, run_driver  # noqa: E402

DRIVER = r"""
import json, sys
from forklift_env import load_scene
from forklift_env.grasping import grasps_to_dict, timed_grasp_synthesis
from forklift_env.scene_planning import plan_scene, plan_to_dict
out = {}
for name in sys.argv[1:]:
    scene = load_scene(name)
    plan = plan_to_dict(plan_scene(scene))
    plan.pop("timings_s", None)
    grasps = grasps_to_dict(timed_grasp_synthesis(scene))
    grasps.pop("timings_s", None)
    out[name] = {"plan": json.dumps(plan, sort_keys=True), "grasps": json.dumps(grasps, sort_keys=True)}
print(json.dumps(out))
"""


def plans(tree: Path, names: list[str], sets: bool = False) -> dict[str, dict[str, str]]:
    """Per scene, the plan and grasp JSON (timings left out) of the code in ``tree``
    (``sets``: with numba loaded first)."""
    driver = "import numba\n" + DRIVER if sets else DRIVER
    result: dict[str, dict[str, str]] = run_driver(tree, driver, names)
    return result


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--baseline", default="main", help="git ref to compare with")
    ap.add_argument("--repo", type=Path, default=ROOT)
    ap.add_argument("--scenes", default="thesis,aisles,loading")
    ap.add_argument("--random", type=int, default=5, help="also random:0 .. random:N-1")
    ap.add_argument("--sets", action="store_true", help="this tree with numba loaded first")
    args = ap.parse_args()
    names = [s for s in args.scenes.split(",") if s]
    names += [f"random:{k}" for k in range(args.random)]
    with tempfile.TemporaryDirectory() as tmp:
        base = export(args.repo, args.baseline, Path(tmp))
        before = plans(base, names)
        after = plans(ROOT, names, args.sets)
    bad = 0
    for name in names:
        same = {k: before[name][k] == after[name][k] for k in ("plan", "grasps")}
        bad += not all(same.values())
        words = ", ".join(f"{k} {'identical' if v else 'DIFFERENT'}" for k, v in same.items())
        print(f"{name}: {words} ({len(after[name]['plan'])} bytes of plan JSON)")
    how = " (this tree with numba loaded: grasp windows by bit sets)" if args.sets else ""
    print(f"{len(names) - bad} of {len(names)} scenes identical to {args.baseline}{how}")
    sys.exit(1 if bad else 0)


if __name__ == "__main__":
    main()
