"""Agreement of the curve lengths with OMPL: batch Dubins and Reeds–Shepp against OMPL's
``DubinsStateSpace`` and ``ReedsSheppStateSpace`` distances on the same random queries.

    python scripts/bench_ompl_agreement.py [--n 20000] [--radius 1.71] [--seed 0]

Needs OMPL's Python bindings (``pip install ompl``); without them it says so and exits 0.
Prints, per family, the number of queries, the largest and the median absolute length
difference (m) and how many differ by more than 1e-9 m.
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from planners import dubins, reeds_shepp  # noqa: E402

#: Side (m) of the square the random poses are drawn in.
BOX_M = 20.0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=20_000)
    ap.add_argument("--radius", type=float, default=1.71)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    try:
        from ompl import base as ob
        from ompl import util as ou
    except ImportError:
        print("OMPL's Python bindings are not installed (pip install ompl): nothing to compare")
        return 0
    ou.setLogLevel(ou.LOG_WARN)
    rng = np.random.default_rng(args.seed)

    def poses() -> np.ndarray:
        return np.column_stack(
            [
                rng.uniform(0, BOX_M, args.n),
                rng.uniform(0, BOX_M, args.n),
                rng.uniform(-math.pi, math.pi, args.n),
            ]
        )

    q0, q1 = poses(), poses()
    print(f"# {args.n} random queries in a {BOX_M:g} m square, radius {args.radius} m")
    print("| family | queries | max abs difference (m) | median (m) | > 1e-9 m |")
    print("|---|---|---|---|---|")
    for name, module, space in (
        ("Dubins", dubins, ob.DubinsStateSpace(args.radius)),
        ("Reeds-Shepp", reeds_shepp, ob.ReedsSheppStateSpace(args.radius)),
    ):
        ours = np.asarray(module.batch_shortest_length(q0, q1, args.radius), dtype=float)
        a, b = space.allocState(), space.allocState()
        theirs = np.empty(args.n)
        for k in range(args.n):
            a.setX(q0[k, 0])
            a.setY(q0[k, 1])
            a.setYaw(q0[k, 2])
            b.setX(q1[k, 0])
            b.setY(q1[k, 1])
            b.setYaw(q1[k, 2])
            theirs[k] = space.distance(a, b)
        diff = np.abs(ours - theirs)
        print(
            f"| {name} | {args.n} | {diff.max():.2e} | {np.median(diff):.2e} "
            f"| {int((diff > 1e-9).sum())} |"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
