"""Benchmark of the FFT C-space and the grasp synthesis (planners.cspace, planners.pallet_grasps).

For N = 128 / 256 / 512 cells of 0.1 m and M = 64 / 128 / 256 orientations it times, in one
run and side by side:

* ``fft``: the full C-space of the forklift (CE and ACE, every orientation, drawing the robot
  bitmaps included) as ``compute_cspace`` keeps it (the packed free stack and the grasp
  boundary), on the thesis scene (fig. 5.23) (a wall, two columns, three fixed pallets and
  the movable EPAL at (-2.95, 0, 0) on the 20 m floor [-10, 10]², the grid centred on it);
* ``direct``: ``scipy.ndimage.correlate`` with the same kernels (CE and ACE, every band),
  timed on a few orientations and scaled to M;

with their ratio and the peak memory of the FFT run (tracemalloc), for a one-band footprint
of the truck (every part in one band) and for the three height bands. It then times the
whole grasp synthesis on the thesis scene (``synthesise_pallet_grasps``: rasterisation,
local 2 cm C-space, grasp selection; its window's C-space by FFT, by one 0/1 FFT with
integer taps and by bit sets), CE + ACE by FFT against the bit sets with integer taps
(``method="sets"``) and against one 0/1 FFT correlation with integer taps
(``method="fft-taps"``; both the same free stack and grasp boundary, checked) on the
three-band N = M = 256 row and on the grasp window, and the navigation collision test
(``build_cspace``, N = 256 at 0.1 m, M = 256, three bands). The "FFT" columns are
``method="fft"``, the thesis's weighted correlations: the anchor of the ratios.

``--numba-start`` prints only what starting numba costs a fresh process (the reason a cold
plan keeps the FFT for the grasp window) and the taps per kernel of the bit sets' ACE.

Usage: ``python scripts/bench_cspace.py [--quick] [--repeat R] [--only N,M] [--numba-start]``.
Times are the
best of R runs (wall clock and CPU seconds of the process: on a machine shared with other
work the wall time of the threaded FFT approaches its CPU time).
"""

from __future__ import annotations

import argparse
import functools
import os
import platform
import sys
import time
import tracemalloc
from collections.abc import Callable
from typing import cast

import numpy as np
import scipy

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

from forklift_env.models import pallet_model, truck_model  # noqa: E402
from planners import cache  # noqa: E402
from planners.collision import build_cspace, soundness_margins  # noqa: E402
from planners.cspace import CSpaceResult, compute_cspace, correlate_direct  # noqa: E402
from planners.geometry import Box, boxes_placed  # noqa: E402
from planners.pallet_grasps import (  # noqa: E402
    PalletGrasps,
    forklift_bands,
    synthesise_pallet_grasps,
    wheel_boxes,
)
from planners.raster import (  # noqa: E402
    ALL_HEIGHTS,
    Grid,
    RobotKernels,
    SceneBitmaps,
    SceneSolid,
    SceneWeights,
    orientations,
    rasterise_scene,
    robot_kernels,
)

#: The models of the benchmark: the default truck and pallet.
TRUCK = truck_model()
PALLET = pallet_model()
FLOOR = (-10.0, -10.0, 10.0, 10.0)
MOVABLE_POSE = (-2.95, 0.0, 0.0)
SPREAD = 0.3725


def thesis_obstacles() -> list[Box]:
    """The fixed solids of the thesis scene (fig. 5.23 layout, our coordinates)."""
    obs = [
        Box((-3.0, 5.0, 1.5), (14.0, 0.2, 3.0), name="wall"),
        Box((-6.0, -4.0, 2.0), (0.6, 0.6, 4.0), name="column_0"),
        Box((2.0, -5.0, 2.0), (0.6, 0.6, 4.0), name="column_1"),
    ]
    for pose in ((-2.95, 1.25, 0.0), (0.5, 3.8, 0.0), (6.0, -3.0, 1.5708)):
        obs += boxes_placed(PALLET.boxes(), pose)
    return obs


def truck(spread: float) -> list[Box]:
    return TRUCK.boxes(TRUCK.insert_lift_m, spread) + wheel_boxes(TRUCK.wheels())


def scene_solids() -> list[SceneSolid]:
    pallet = boxes_placed(PALLET.boxes(), MOVABLE_POSE)
    return [SceneSolid(b) for b in thesis_obstacles()] + [SceneSolid(b, "movable") for b in pallet]


def best_of(fn: Callable[[], object], repeat: int) -> float:
    return best_of_both(fn, repeat)[0]


def best_of_both(fn: Callable[[], object], repeat: int) -> tuple[float, float]:
    """(best wall-clock seconds, best CPU seconds of the process) over ``repeat`` runs."""
    wall = cpu = float("inf")
    for _ in range(repeat):
        t, c = time.perf_counter(), time.process_time()
        fn()
        wall = min(wall, time.perf_counter() - t)
        cpu = min(cpu, time.process_time() - c)
    return wall, cpu


def bench_row(n: int, m: int, banded: bool, repeat: int, direct_angles: int) -> dict[str, float]:
    r = 0.1
    grid = Grid((-0.5 * n * r, -0.5 * n * r), r, (n, n))
    parts = truck(SPREAD)
    bands = forklift_bands(parts) if banded else ALL_HEIGHTS
    floor = np.array(
        [[FLOOR[0], FLOOR[1]], [FLOOR[2], FLOOR[1]], [FLOOR[2], FLOOR[3]], [FLOOR[0], FLOOR[3]]]
    )
    scene = rasterise_scene(scene_solids(), grid, bands, floor_polygon_m=floor)
    th = orientations(m)

    def fft_run() -> None:
        k = robot_kernels(parts, r, th, (SPREAD,), bands)
        compute_cspace(scene, k, method="fft")

    fft_run()  # warm-up (FFT plans, caches)
    t_fft, cpu_fft = best_of_both(fft_run, repeat)
    tracemalloc.start()
    fft_run()
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()

    kern = robot_kernels(parts, r, th, (SPREAD,), bands)
    picks = np.linspace(0, m - 1, direct_angles).astype(int)

    def direct_run() -> None:
        for mm in picks:
            w = kern.weights(0, int(mm))
            for b in range(len(bands)):
                correlate_direct(scene.e[b], w[b])
                correlate_direct(scene.ae[b], w[b])

    t_direct = best_of(direct_run, 1) * m / direct_angles
    return {
        "n": n,
        "m": m,
        "bands": len(bands),
        "k": kern.size,
        "fft": t_fft,
        "cpu": cpu_fft,
        "direct": t_direct,
        "ratio": t_direct / t_fft,
        "peak_mb": peak / 1e6,
    }


def thesis_grasps(method: str) -> PalletGrasps:
    """The grasp synthesis of the thesis scene's movable pallet, its window's C-space by
    ``method``."""
    return synthesise_pallet_grasps(
        truck,
        boxes_placed(PALLET.boxes(), MOVABLE_POSE),
        MOVABLE_POSE,
        thesis_obstacles(),
        floor_bounds_m=FLOOR,
        spread_limits_m=(TRUCK.spread_min_m, TRUCK.spread_max_m),
        cspace_method=method,
    )


def bench_grasps(repeat: int, method: str) -> tuple[float, float, int, dict[str, float]]:
    """(cold s, warm s, grasps, stages): cold with the kernel cache emptied before each run,
    warm with the truck's kernels kept (``planners.cache``); the window's C-space by
    ``method`` ("fft", "fft-taps" or "sets")."""

    def run() -> PalletGrasps:
        return thesis_grasps(method)

    def cold() -> PalletGrasps:
        cache.clear_memory()
        return run()

    cold()  # first use: compiled code loaded (or compiled)
    t_cold = best_of(cold, repeat)
    res = cold()  # the stages of a cold run
    run()
    t_warm = best_of(run, repeat)
    return t_cold, t_warm, len(res.grasps), res.timings_s


def same_cspace(a: CSpaceResult, b: CSpaceResult) -> bool:
    """The same free stack and grasp boundary (cells, order and ACE)."""
    return (
        bool(np.array_equal(a.free_bits, b.free_bits))
        and all(np.array_equal(getattr(a.boundary, k), getattr(b.boundary, k)) for k in "pmij")
        and bool(np.array_equal(a.boundary.ace, b.boundary.ace))
    )


def _ce_ace(
    scene: SceneBitmaps,
    kernels: Callable[[], RobotKernels],
    mode: str | None,
    workers: int | None,
    method: str,
) -> CSpaceResult:
    return compute_cspace(scene, kernels(), mode=mode, method=method, workers=workers)


def bench_ce_ace(repeat: int) -> list[dict[str, object]]:
    """CE + ACE (free stack and grasp boundary) by FFT and by bit sets with integer taps,
    side by side on the same bitmaps and kernels, one thread and every core: the thesis
    scene at 0.1 m (N = M = 256, three bands, as the table's 3-band row; with and without
    drawing the kernels) and the grasp synthesis's window of the thesis scene (2 cm)."""
    r, n, m = 0.1, 256, 256
    grid = Grid((-0.5 * n * r, -0.5 * n * r), r, (n, n))
    parts = truck(SPREAD)
    bands = forklift_bands(parts)
    floor = np.array(
        [[FLOOR[0], FLOOR[1]], [FLOOR[2], FLOOR[1]], [FLOOR[2], FLOOR[3]], [FLOOR[0], FLOOR[3]]]
    )
    scene = rasterise_scene(scene_solids(), grid, bands, floor_polygon_m=floor)
    th = orientations(m)
    kern = robot_kernels(parts, r, th, (SPREAD,), bands)
    window = thesis_grasps("auto")
    cases: list[tuple[str, SceneBitmaps, Callable[[], RobotKernels], str | None]] = [
        ("N = M = 256, 3 bands", scene, lambda: kern, None),
        (
            "N = M = 256, 3 bands, kernels drawn",
            scene,
            lambda: robot_kernels(parts, r, th, (SPREAD,), bands),
            None,
        ),
        (
            f"grasp window {window.scene.grid.shape[0]}² at 2 cm, "
            f"{window.kernels.occupancy.shape[0]} x {window.kernels.occupancy.shape[1]}",
            window.scene,
            lambda: window.kernels,
            "valid",
        ),
    ]
    rows: list[dict[str, object]] = []
    for name, sc, kernels, mode in cases:
        for workers in (1, None):
            run = functools.partial(_ce_ace, sc, kernels, mode, workers)
            if not same_cspace(run("fft"), run("sets")):
                raise AssertionError(f"{name}: the bit sets differ from the FFT")
            if not same_cspace(run("fft"), run("fft-taps")):
                raise AssertionError(f"{name}: the FFT with integer taps differs from the FFT")
            rows.append(
                {
                    "case": name,
                    "threads": 1 if workers == 1 else os.cpu_count(),
                    "fft": best_of_both(lambda: run("fft"), repeat),  # noqa: B023
                    "sets": best_of_both(lambda: run("sets"), repeat),  # noqa: B023
                    "taps": best_of_both(lambda: run("fft-taps"), repeat),  # noqa: B023
                    "dtypes": "/".join(run("fft").dtypes),
                    "boundary": len(run("sets").boundary),
                }
            )
    return rows


def bench_navigation(repeat: int) -> dict[str, float]:
    """Seconds of the navigation C-space (N = M = 256, 3 bands, CE only): the free stack by
    FFT and by bit sets on the same bitmaps, and ``build_cspace`` whole (kernels drawn,
    scene rasterised, the whole stack computed: ``pointwise=False``; caches emptied before
    each run)."""
    parts = truck(SPREAD)
    grid = Grid.covering(FLOOR, 20.0 / 256)
    solids = thesis_obstacles() + boxes_placed(PALLET.boxes(), MOVABLE_POSE)
    bands = forklift_bands(parts)
    margins = soundness_margins(grid.resolution_m, 256, 0.01)
    kern = robot_kernels(
        parts, grid.resolution_m, orientations(256), (SPREAD,), bands, margins=margins, v_grasp=1
    )
    scene = rasterise_scene(
        [SceneSolid(b) for b in solids], grid, bands, weights=SceneWeights(v_grasp=1), border=True
    )
    fft = compute_cspace(scene, kern, with_ace=False, method="fft")
    sets = compute_cspace(scene, kern, with_ace=False, method="sets")
    assert np.array_equal(fft.free_bits, sets.free_bits), "bit sets differ from the FFT"

    def build() -> None:
        cache.clear_memory()
        build_cspace(parts, solids, grid, 256, bands=bands, pointwise=False)

    build()
    return {
        "fft": best_of(lambda: compute_cspace(scene, kern, with_ace=False, method="fft"), repeat),
        "sets": best_of(lambda: compute_cspace(scene, kern, with_ace=False, method="sets"), repeat),
        "build": best_of(build, repeat),
    }


def numba_start(repeat: int) -> None:
    """CPU and wall seconds of importing the bit sets (numba with them) and the first call
    of a compiled loop (machine code from numba's disk cache) in fresh processes that have
    numpy loaded already, the median of
    ``repeat``; then the taps per kernel of the 256-row truck (0.1 m, 3 bands)."""
    import statistics
    import subprocess

    probe = (
        "import time, numpy as np; c, w = time.process_time(), time.perf_counter(); "
        "from planners.bitset_cspace import kernel_runs; "
        "kernel_runs(np.ones((1, 1, 3, 3), bool)); "
        "print(time.process_time() - c, time.perf_counter() - w)"
    )
    root = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..")
    env = dict(os.environ, PYTHONPATH=root)
    cpu, wall = [], []
    for _ in range(max(1, repeat) + 1):  # the first run fills numba's disk cache
        out = subprocess.run(
            [sys.executable, "-c", probe], env=env, capture_output=True, text=True, check=True
        ).stdout.split()
        cpu.append(float(out[0]))
        wall.append(float(out[1]))
    print(
        f"numba start in a fresh process with numpy loaded (import of the bit sets and a first "
        f"compiled call from the disk cache), median of {len(cpu) - 1}: {statistics.median(cpu[1:]):.3f} s CPU, "
        f"{statistics.median(wall[1:]):.3f} s wall"
    )
    from planners.bitset_cspace import row_taps

    r, n = 0.1, 256
    parts = truck(SPREAD)
    bands = forklift_bands(parts)
    kern = robot_kernels(parts, r, orientations(n), (SPREAD,), bands)
    P, M, nb, K, _ = kern.occupancy.shape
    shape = (P * M, nb, K, K)
    taps, starts = row_taps(
        kern.occupancy.reshape(shape), kern.fa.reshape(shape), kern.v_grasp, kern.fa_levels
    )
    per = np.diff(starts)
    print(
        f"taps per kernel (truck, 0.1 m, {n} orientations, 3 bands): median "
        f"{int(np.median(per))}, range {int(per.min())}-{int(per.max())}"
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="N = 128, 256 and M = 64, 256 only")
    ap.add_argument("--repeat", type=int, default=3, help="best of R runs (default 3)")
    ap.add_argument("--direct-angles", type=int, default=3, help="orientations timed directly")
    ap.add_argument("--only", help="one row, e.g. 256,256 (N,M); both band set-ups")
    ap.add_argument("--numba-start", action="store_true", help="numba's start cost only")
    args = ap.parse_args()
    if args.numba_start:
        numba_start(args.repeat)
        return
    ns: tuple[int, ...] = (128, 256) if args.quick else (128, 256, 512)
    ms: tuple[int, ...] = (64, 256) if args.quick else (64, 128, 256)
    if args.only:
        n_only, m_only = (int(v) for v in args.only.split(","))
        ns, ms = (n_only,), (m_only,)
    print(
        f"# {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
        f"Python {platform.python_version()}, numpy {np.__version__}, scipy {scipy.__version__}, "
        f"load average at start {os.getloadavg()[0]:.2f}"
    )
    print(
        "| bands | N | M | kernel | fft (s) | fft CPU (s) | direct, scaled (s) | ratio "
        "| peak memory (MB) |"
    )
    print("|---|---|---|---|---|---|---|---|---|")
    for banded in (False, True):
        for n in ns:
            for m in ms:
                row = bench_row(n, m, banded, args.repeat, args.direct_angles)
                print(
                    f"| {row['bands']} | {n} | {m} | {row['k']}x{row['k']} | {row['fft']:.3f} "
                    f"| {row['cpu']:.3f} "
                    f"| {row['direct']:.2f} | {row['ratio']:.0f}x | {row['peak_mb']:.0f} |",
                    flush=True,
                )
    for method in ("fft", "fft-taps", "sets"):
        t_cold, t_warm, count, stages = bench_grasps(args.repeat, method)
        parts = ", ".join(f"{k} {v:.3f} s" for k, v in stages.items())
        print(
            f"\ngrasp synthesis, thesis scene, window C-space by {method}: {t_cold:.3f} s cold, "
            f"{t_warm:.3f} s with the truck's kernels kept ({t_warm / t_cold:.2f}x; {count} "
            f"grasps; stages of a cold run: {parts})"
        )
    print(
        "\nCE + ACE (free stack and grasp boundary), FFT against bit sets with integer taps "
        "and against one 0/1 FFT with integer taps (method fft-taps; identical results, "
        "checked):"
    )
    print(
        "| case | threads | FFT (s) | FFT CPU (s) | sets (s) | sets CPU (s) | ratio | ratio CPU "
        "| FFT + taps (s) | FFT + taps CPU (s) | ratio | ratio CPU "
        "| FFT precision | boundary cells |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    for ce_row in bench_ce_ace(args.repeat):
        fw, fc = cast(tuple[float, float], ce_row["fft"])
        sw, scpu = cast(tuple[float, float], ce_row["sets"])
        tw, tc = cast(tuple[float, float], ce_row["taps"])
        print(
            f"| {ce_row['case']} | {ce_row['threads']} | {fw:.3f} | {fc:.3f} | {sw:.3f} "
            f"| {scpu:.3f} | {sw / fw:.2f}x | {scpu / fc:.2f}x | {tw:.3f} | {tc:.3f} "
            f"| {tw / fw:.2f}x | {tc / fc:.2f}x | {ce_row['dtypes']} | {ce_row['boundary']} |",
            flush=True,
        )
    nav = bench_navigation(args.repeat)
    print(
        f"navigation C-space (N = 256, M = 256, 3 bands, CE only): FFT {nav['fft']:.3f} s, "
        f"bit sets {nav['sets']:.3f} s ({nav['fft'] / nav['sets']:.1f}x faster, identical free "
        f"stacks); build_cspace whole {nav['build']:.3f} s"
    )


if __name__ == "__main__":
    main()
