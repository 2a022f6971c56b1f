"""Benchmark the curve kernels: batch Dubins and Reeds–Shepp lengths, and path sampling.

Each batch figure is printed beside a plain per-query Python loop over the same solvers
(``shortest_length`` one query at a time, run on a subset), as a speed-up ratio.

    python scripts/bench_curves.py [--n 100000] [--loop-n 2000] [--radius 1.71] [--seed 0]
"""

from __future__ import annotations

import argparse
import math
import platform
import sys
import time
from collections.abc import Callable
from pathlib import Path as FsPath
from typing import Any

import numpy as np

sys.path.insert(0, str(FsPath(__file__).resolve().parents[1]))

from planners import dubins, reeds_shepp  # noqa: E402

BOX_M = 20.0


def _best_time(fn: Callable[[], object], repeat: int) -> float:
    """Best wall time (s) of ``repeat`` calls."""
    best = math.inf
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def _random_poses(rng: np.random.Generator, n: int) -> np.ndarray:
    return np.column_stack(
        [rng.uniform(0, BOX_M, n), rng.uniform(0, BOX_M, n), rng.uniform(-math.pi, math.pi, n)]
    )


def _ompl_rows(
    lq0: list[list[float]], lq1: list[list[float]], r: float, repeat: int
) -> list[tuple[str, float, float, str]]:
    """Per-query distance through OMPL's Python bindings, when installed (reference only;
    states are allocated outside the timed loop)."""
    try:
        from ompl import base as ob
    except ImportError:
        return []
    rows = []
    for name, space in (
        ("OMPL Dubins", ob.DubinsStateSpace(r)),
        ("OMPL Reeds-Shepp", ob.ReedsSheppStateSpace(r)),
    ):
        states = []
        for q in lq0 + lq1:
            s = space.allocState()
            s.setX(q[0])
            s.setY(q[1])
            s.setYaw(q[2])
            states.append(s)
        a, b = states[: len(lq0)], states[len(lq0) :]

        def distances(sp: Any = space, a: list[Any] = a, b: list[Any] = b) -> list[float]:
            return [sp.distance(u, v) for u, v in zip(a, b, strict=True)]

        t = _best_time(distances, repeat)
        per = t / len(lq0)
        rows.append((f"{name} per-query loop (C++), {len(lq0)} queries", 1 / per, per * 1e6, "-"))
    return rows


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=100_000, help="batch queries")
    parser.add_argument("--loop-n", type=int, default=2_000, help="per-query loop queries")
    parser.add_argument("--radius", type=float, default=1.71, help="turning radius (m)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--repeat", type=int, default=5)
    args = parser.parse_args(argv)

    rng = np.random.default_rng(args.seed)
    q0s, q1s = _random_poses(rng, args.n), _random_poses(rng, args.n)
    lq0, lq1 = q0s[: args.loop_n].tolist(), q1s[: args.loop_n].tolist()
    r = args.radius

    rows: list[tuple[str, float, float, str]] = []
    for name, module in (("Dubins", dubins), ("Reeds-Shepp", reeds_shepp)):

        def batch_run(m: Any = module) -> Any:
            return m.batch_shortest_length(q0s, q1s, r)

        def loop_run(m: Any = module) -> list[float]:
            return [m.shortest_length(a, b, r) for a, b in zip(lq0, lq1, strict=True)]

        batch = _best_time(batch_run, args.repeat)
        loop = _best_time(loop_run, max(1, args.repeat // 2))
        per_batch = batch / args.n
        per_loop = loop / args.loop_n
        rows.append(
            (
                f"{name} batch, {args.n} queries",
                1 / per_batch,
                per_batch * 1e6,
                f"{per_loop / per_batch:.0f}x",
            )
        )
        rows.append(
            (f"{name} per-query loop, {args.loop_n} queries", 1 / per_loop, per_loop * 1e6, "1x")
        )
        check = module.batch_shortest_length(q0s[: args.loop_n], q1s[: args.loop_n], r)
        loop_values = [module.shortest_length(a, b, r) for a, b in zip(lq0, lq1, strict=True)]
        assert np.allclose(check, loop_values, atol=1e-9), f"{name}: batch != loop"

    # sampling a ~30 m path at 5 cm
    path = dubins.shortest_path((0.0, 0.0, 0.0), (29.0, 5.0, 1.5), r)
    samples = path.sample(0.05)
    n_calls = 200
    sample_s = (
        _best_time(lambda: [path.sample(0.05) for _ in range(n_calls)], args.repeat) / n_calls
    )
    rs_path = reeds_shepp.shortest_path((0.0, 0.0, 0.0), (-24.0, 12.0, 2.0), r)
    rs_s = _best_time(lambda: [rs_path.sample(0.05) for _ in range(n_calls)], args.repeat) / n_calls
    rows.append(
        (
            f"sample {path.word} {path.length:.1f} m at 5 cm, {samples.shape[0]} poses (per call)",
            1 / sample_s,
            sample_s * 1e6,
            "-",
        )
    )
    rs_n = rs_path.sample(0.05).shape[0]
    rows.append(
        (
            f"sample {rs_path.word} {rs_path.length:.1f} m at 5 cm, {rs_n} poses (per call)",
            1 / rs_s,
            rs_s * 1e6,
            "-",
        )
    )
    rows += _ompl_rows(lq0, lq1, r, max(1, args.repeat // 2))

    # why the CCC words matter
    words = dubins.batch_word_lengths(q0s, q1s, r)
    best = words.min(axis=1)
    csc = words[:, :4].min(axis=1)
    ccc_share = float(np.mean(words[:, 4:].min(axis=1) < csc))
    worst_csc = float((csc / np.where(best > 0, best, 1.0)).max())

    print(f"# python {platform.python_version()}, numpy {np.__version__}, {platform.machine()}")
    print(f"# radius {r} m, poses uniform in a {BOX_M:.0f} m x {BOX_M:.0f} m box, seed {args.seed}")
    print()
    width = max(len(row[0]) for row in rows)
    print(f"| {'method':<{width}} | {'queries/s':>11} | {'us/query':>9} | ratio vs loop |")
    print(f"|{'-' * (width + 2)}|{'-' * 12}:|{'-' * 10}:|{'-' * 14}:|")
    for label, rate, micro, note in rows:
        print(f"| {label:<{width}} | {rate:>11,.0f} | {micro:>9.2f} | {note:>13} |")
    print()
    print(
        f"CCC word shortest in {100 * ccc_share:.1f} % of queries; "
        f"best CSC up to {worst_csc:.2f} x the optimum there."
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
