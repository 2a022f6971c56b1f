"""The pose-by-pose C-space gives the bit sets' free stack, bit for bit: random kernels in
both outside modes, every cell of a real scene's orientations, and after it computes the
whole stack; a plan is the same JSON either way."""

from __future__ import annotations

import pickle
import sys
from typing import Any

import numpy as np
import pytest

from forklift_env import load_scene
from forklift_env.scene_planning import (
    CSPACE_CLEARANCE_M,
    N_THETA,
    SceneSpaces,
    plan_scene,
    plan_to_dict,
)
from planners import cache, collision, cspace_points
from planners.bitset_cspace import free_bits_by_sets
from planners.bitset_cspace import kernel_runs as compiled_runs
from planners.collision import build_cspace
from planners.cspace import check_fits, compute_cspace
from planners.cspace_points import (
    PointwiseFreeBits,
    RunStack,
    area_counts,
    clear_of_obstacles,
    kernel_runs,
    occupied_at,
    row_prefix_counts,
    run_boxes,
    stack_runs,
)
from planners.pallet_grasps import forklift_bands
from planners.raster import (
    NO_MARGINS,
    Grid,
    RobotKernels,
    SceneBitmaps,
    bands_from_breaks,
    orientations,
)
from planners.robot_kernels import CollisionKernels


@pytest.mark.parametrize("outside", [0, 1])
@pytest.mark.parametrize(
    "seed, n, P, M, nb, k", [(0, (30, 41), 1, 5, 1, 3), (2, (37, 70), 2, 3, 3, 6)]
)
def test_every_cell_equals_the_bit_sets(seed, n, P, M, nb, k, outside) -> None:
    rng = np.random.default_rng(seed)
    e = rng.random((nb, *n)) < 0.1
    occ = np.cumsum(rng.random((P, M, nb, 2 * k + 1, 2 * k + 1)) < 0.3, axis=-1) % 2 == 1
    dense = free_bits_by_sets(e, occ, k, outside=outside)
    runs, starts = kernel_runs(occ.reshape(P * M, nb, 2 * k + 1, 2 * k + 1))
    prefix = row_prefix_counts(e, k, outside)
    s, i, j = (a.ravel() for a in np.meshgrid(np.arange(P * M), *map(np.arange, n), indexing="ij"))
    free = ~occupied_at(prefix, runs, starts, s, i, j)
    packed = np.packbits(free.reshape(P, M, *n), axis=-1)
    np.testing.assert_array_equal(packed, dense)


@pytest.mark.parametrize("block_cells", [1, 300, 1 << 17])
def test_runs_are_the_compiled_runs(block_cells, monkeypatch) -> None:
    monkeypatch.setattr(cspace_points, "_RUN_BLOCK_CELLS", block_cells)  # blocks of kernels
    occ = np.random.default_rng(5).random((7, 2, 9, 9)) < 0.5
    occ[3] = False  # a kernel without runs
    occ[4, :, :, 0] = occ[4, :, :, -1] = True  # runs at both ends of the rows
    mine, starts = kernel_runs(occ)
    # the runs in (kernel, band, row, column) order: each run's first cell, by its flat index
    first = occ.copy()
    first[..., 1:] &= ~occ[..., :-1]
    s_, b_, x_, y_ = np.nonzero(first)
    np.testing.assert_array_equal(mine[:, :3], np.stack([b_, x_, y_], axis=1))
    np.testing.assert_array_equal(starts, np.r_[0, np.cumsum(np.bincount(s_, minlength=7))])
    theirs, starts2 = compiled_runs(occ)
    np.testing.assert_array_equal(starts, starts2)
    for s in range(7):
        a = {tuple(r) for r in mine[starts[s] : starts[s + 1]]}
        assert a == {tuple(r) for r in theirs[starts[s] : starts[s + 1]]}


def test_reflected_runs_are_the_runs_of_the_reflected_kernels() -> None:
    # a stack whose orientation m + M/2 is the point reflection of m: the first half's runs
    # reflected are the second half's, in kernel_runs' order
    rng = np.random.default_rng(8)
    first = rng.random((2, 3, 2, 9, 9)) < 0.5
    first[0, 1] = False  # a kernel without runs
    first[1, 0, 0] = False  # a band without runs
    first[1, 2, :, :, 0] = first[1, 2, :, :, -1] = True  # runs at both ends of the rows
    occ = np.concatenate([first, first[:, :, :, ::-1, ::-1]], axis=1)
    want = kernel_runs(occ.reshape(12, 2, 9, 9))
    for a, b in zip(stack_runs(occ, half_turn=True), want, strict=True):
        np.testing.assert_array_equal(a, b)
    for a, b in zip(stack_runs(occ), want, strict=True):
        np.testing.assert_array_equal(a, b)


@pytest.mark.parametrize("limit_stacks", [3, 1.02])
def test_answers_asked_again_are_the_same(limit_stacks, monkeypatch) -> None:
    # poses asked again (and repeated within a call) come from the memo: the same bits as
    # the whole stack, also when the memo is too small for them all and forgets
    rng = np.random.default_rng(7)
    P, M, nb, k, n = 2, 6, 2, 3, (23, 31)
    e = rng.random((nb, *n)) < 0.15
    occ = np.cumsum(rng.random((P, M, nb, 2 * k + 1, 2 * k + 1)) < 0.3, axis=-1) % 2 == 1
    dense = free_bits_by_sets(e, occ, k, outside=0)
    monkeypatch.setattr(cspace_points, "POINTWISE_STACKS", limit_stacks)
    bits = PointwiseFreeBits(e, occ, k, 0)
    limit = (limit_stacks - 1) * P * M * n[0] * ((n[1] + 7) // 8) / 9
    for _ in range(6):
        p = int(rng.integers(P))
        m, i, j = (rng.integers(0, top, 400) for top in (M, *n))
        m[200:], i[200:], j[200:] = m[:200], i[:200], j[:200]  # asked twice in the call
        want = np.unpackbits(dense[p, m, i], axis=-1)[np.arange(400), j] == 1
        np.testing.assert_array_equal(bits.lookup(p, m, i, j), want)
        np.testing.assert_array_equal(bits.lookup(p, m[::-1], i[::-1], j[::-1]), want[::-1])
        assert 0 < bits.known.size <= limit and bits.known.size == bits.found_free.size
        assert np.all(np.diff(bits.known) > 0)
    assert bits.dense is None


def test_navigation_cspace_pose_by_pose_then_whole(monkeypatch) -> None:
    scene = load_scene("thesis")
    spaces = SceneSpaces(scene)
    truck = spaces.truck
    parts = truck.parts(truck.insert_lift_m, truck.spread_min_m)
    solids = spaces.others + spaces.pallet_boxes
    spread, bands = (truck.spread_min_m,), forklift_bands(parts)

    def build(pointwise: bool) -> collision.CSpace:
        cache.clear_memory()
        return build_cspace(
            parts,
            solids,
            spaces.grid,
            N_THETA,
            spread,
            bands,
            clearance_m=CSPACE_CLEARANCE_M,
            pointwise=pointwise,
        )

    dense, lazy = build(False), build(True)
    assert isinstance(lazy.bits, PointwiseFreeBits)
    assert isinstance(lazy.bits.occupancy, RunStack)  # the kernels held as runs
    # every cell of a few orientations, and random poses anywhere (some off the grid)
    nx, ny = spaces.grid.shape
    m, i, j = (
        a.ravel() for a in np.meshgrid([0, 37, 128, 255], range(nx), range(ny), indexing="ij")
    )
    monkeypatch.setattr(cspace_points, "MATERIALISE_POSES", 10**9)
    np.testing.assert_array_equal(lazy.bits.lookup(0, m, i, j), dense.bits.lookup(0, m, i, j))
    rng = np.random.default_rng(0)
    x0, y0, x1, y1 = scene.bounds
    q = np.column_stack(
        [
            rng.uniform(x0 - 1, x1 + 1, 3000),
            rng.uniform(y0 - 1, y1 + 1, 3000),
            rng.uniform(-7, 7, 3000),
        ]
    )
    np.testing.assert_array_equal(lazy.are_free(q), dense.are_free(q))
    assert lazy.bits.dense is None
    copy = pickle.loads(pickle.dumps(lazy))  # the disk cache's round trip
    np.testing.assert_array_equal(copy.are_free(q), dense.are_free(q))
    # past the threshold the whole stack is computed, and it is the same stack
    monkeypatch.setattr(cspace_points, "MATERIALISE_POSES", 5000)
    np.testing.assert_array_equal(lazy.are_free(q), dense.are_free(q))
    assert lazy.bits.dense is not None
    np.testing.assert_array_equal(lazy.free_bits, dense.free_bits)
    assert lazy.nbytes == dense.nbytes == dense.free_bits.nbytes
    # the memory the pose-by-pose C-space may hold: its memo of answers and the stack
    held = lazy.bits.known.nbytes + lazy.bits.found_free.nbytes + lazy.free_bits.nbytes
    assert 0 < held <= cspace_points.POINTWISE_STACKS * dense.nbytes
    args = (parts, solids, spaces.grid, N_THETA, spread, bands)
    need = cspace_points.POINTWISE_STACKS * dense.nbytes
    cache.clear_memory()
    build_cspace(*args, clearance_m=CSPACE_CLEARANCE_M, max_bytes=need)
    with pytest.raises(ValueError, match="max_bytes"):
        cache.clear_memory()
        build_cspace(*args, clearance_m=CSPACE_CLEARANCE_M, max_bytes=need - 1)


@pytest.mark.parametrize("name", ["thesis"])
def test_plan_json_is_the_same_with_whole_stacks(name: str, monkeypatch) -> None:
    scene = load_scene(name)

    def plan_json() -> str:
        cache.clear_memory()
        d = plan_to_dict(plan_scene(scene))
        d.pop("timings_s")
        return repr(d)

    lazy = plan_json()
    original = collision.build_cspace

    def whole(*a: Any, **kw: Any) -> collision.CSpace:
        return original(*a, **kw, pointwise=False)

    monkeypatch.setattr("forklift_env.scene_planning.build_cspace", whole)
    assert plan_json() == lazy


def test_a_plan_loads_no_compiled_code() -> None:
    import subprocess

    code = (
        "import sys\n"
        "from forklift_env import load_scene\n"
        "from forklift_env.scene_planning import plan_scene\n"
        "assert plan_scene(load_scene('thesis')).found\n"
        "print('numba' in sys.modules, 'matplotlib' in sys.modules)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.split() == ["False", "False"]


def _bordered(nb: int, n: tuple[int, int], full_ring: bool) -> SceneBitmaps:
    """A random scene whose outer ring is an obstacle in every band (or in all but band 0)."""
    e = np.random.default_rng(3).random((nb, *n)) < 0.03
    for b in range(nb) if full_ring else range(1, nb):
        e[b, [0, -1], :] = True
        e[b, :, [0, -1]] = True
    none = np.zeros(e.shape, dtype=bool)
    bands = bands_from_breaks([0.5 * (b + 1) for b in range(nb - 1)])
    grid = Grid((0.0, 0.0), 0.1, n)
    return SceneBitmaps(grid, bands, e.astype(np.uint8), e.astype(np.int64), none, none, 1)


@pytest.mark.parametrize(
    "robot, full_ring",
    [("connected", True), ("apart", True), ("off_origin", True), ("connected", False)],
)
def test_border_handling_needs_no_connectivity_test_on_the_origin(robot, full_ring) -> None:
    # a bordered scene and robots holding their origin cell: "border" and "pad" answer
    # alike for a connected robot, a robot in two pieces is answered as "pad"; a robot off
    # its origin, or a ring missing in a band, takes the connectivity test. Every time the
    # pose-by-pose space is the stack computed with resolve_mode's border handling
    k, M, nb = 4, 6, 2
    scene = _bordered(nb, (23, 29), full_ring)
    rng = np.random.default_rng(4)
    occ = np.zeros((1, M, nb, 2 * k + 1, 2 * k + 1), dtype=bool)
    for m in range(M):
        x0, y0 = rng.integers(0, k + 1, 2)
        x1, y1 = rng.integers(k + 1, 2 * k + 2, 2)
        if robot == "off_origin":  # beside the origin, up to the kernel's edge
            x0, x1 = k + 1, 2 * k + 1
        occ[0, m, m % nb, x0:x1, y0:y1] = True
        if robot == "apart":
            occ[0, m, (m + 1) % nb, 0, 2 * k] = True
    th = orientations(M)
    kernels = RobotKernels(
        0.1, th, np.zeros(1), scene.bands, occ, occ & False, k, 1, NO_MARGINS, 1.0
    )
    assert collision._covers_origin(kernels) == (robot != "off_origin")
    assert kernels.union_connected() == (robot != "apart")
    e = scene.e != 0
    if robot == "connected" and full_ring:
        np.testing.assert_array_equal(
            free_bits_by_sets(e, occ, k, outside=0), free_bits_by_sets(e, occ, k, outside=1)
        )
    lazy = collision.pointwise_cspace(scene, kernels, NO_MARGINS, 1e9)
    whole = compute_cspace(scene, kernels, with_ace=False, method="sets")
    np.testing.assert_array_equal(lazy.free_bits, whole.free_bits)
    # the same kernels held as runs: the same checks from the runs, the same space
    as_runs = CollisionKernels(
        0.1, th, np.zeros(1), scene.bands, RunStack(occ.shape, *stack_runs(occ)), k, NO_MARGINS, 1.0
    )
    assert collision._runs_cover_origin(as_runs.occupancy, k) == (robot != "off_origin")
    from_runs = collision.pointwise_cspace(scene, as_runs, NO_MARGINS, 1e9)
    assert isinstance(from_runs.bits, PointwiseFreeBits) and isinstance(
        lazy.bits, PointwiseFreeBits
    )
    assert from_runs.bits.outside == lazy.bits.outside
    np.testing.assert_array_equal(from_runs.free_bits, whole.free_bits)
    if robot == "off_origin":  # where the robot lies wholly beyond the grid, "border" is free
        padded = compute_cspace(scene, kernels, with_ace=False, method="sets", mode="pad")
        assert not np.array_equal(padded.free_bits, whole.free_bits)


def test_a_stack_as_runs_is_its_dense_stack() -> None:
    # ``RunStack``: drawn back into the dense stack (and by ``np.asarray``); the pose-by-pose
    # space of a stack held as runs answers as that of the dense stack, before and after it
    # computes the whole stack
    rng = np.random.default_rng(21)
    P, M, nb, k, n = 2, 6, 2, 3, (23, 31)
    e = rng.random((nb, *n)) < 0.15
    occ = np.cumsum(rng.random((P, M, nb, 2 * k + 1, 2 * k + 1)) < 0.3, axis=-1) % 2 == 1
    occ[1, 2] = False  # a kernel without runs
    stack = RunStack(occ.shape, *stack_runs(occ))
    np.testing.assert_array_equal(stack.dense(), occ)
    np.testing.assert_array_equal(np.asarray(stack), occ)
    assert np.asarray(stack, dtype=np.uint8).dtype == np.uint8
    dense, runs = PointwiseFreeBits(e, occ, k, 1), PointwiseFreeBits(e, stack, k, 1)
    assert runs.shape == dense.shape == (P, M, *n)
    for _ in range(3):
        p = int(rng.integers(P))
        m, i, j = (rng.integers(0, top, 300) for top in (M, *n))
        np.testing.assert_array_equal(runs.lookup(p, m, i, j), dense.lookup(p, m, i, j))
    np.testing.assert_array_equal(runs.packed, free_bits_by_sets(e, occ, k, outside=1))
    copy = pickle.loads(pickle.dumps(PointwiseFreeBits(e, stack, k, 1)))
    np.testing.assert_array_equal(copy.packed, runs.packed)


def test_checks_from_runs_are_the_dense_kernels_checks() -> None:
    # ``_runs_fit`` at the room of "border" says the robot fits exactly where ``check_fits``
    # raises nothing, ``_runs_cover_origin`` is ``_covers_origin``: kernels of random spans
    # (some ending just before or at the origin cell) on grids around their sizes, an
    # empty kernel
    rng = np.random.default_rng(22)
    k, nb = 4, 2
    K = 2 * k + 1
    bands = bands_from_breaks([0.5])
    for trial in range(40):
        M = int(rng.integers(1, 5))
        occ = np.zeros((1, M, nb, K, K), dtype=bool)
        for m in range(M):
            for b in range(nb):
                x0, y0 = rng.integers(0, K, 2)
                x1, y1 = x0 + rng.integers(1, K - x0 + 1), y0 + rng.integers(1, K - y0 + 1)
                occ[0, m, b, x0:x1, y0:y1] = rng.random() < 0.8
        if trial == 0:
            occ[0, 0] = False
        if trial % 3 == 1:  # the origin's row: a run up to the origin cell, or one before it
            occ[0, :, :, k] = False
            occ[0, :, 0, k, : k + trial % 2] = True
        kernels = RobotKernels(
            0.1, orientations(M), np.zeros(1), bands, occ, occ & False, k, 1, NO_MARGINS, 1.0
        )
        stack = RunStack(occ.shape, *stack_runs(occ))
        assert collision._runs_cover_origin(stack, k) == collision._covers_origin(kernels)
        for nx, ny in ((K, K), (K - 2, K), (5, 8), (4, 3), (2, 11), (11, 2)):
            none = np.zeros((nb, nx, ny), dtype=bool)
            scene = SceneBitmaps(Grid((0.0, 0.0), 0.1, (nx, ny)), bands, none, none, none, none, 1)
            try:
                check_fits(scene, kernels, "border")
                fits = True
            except ValueError:
                fits = False
            assert collision._runs_fit(stack, nx - 2, ny - 2) == fits


@pytest.mark.parametrize("outside", [0, 1])
def test_poses_with_no_obstacle_in_their_runs_boxes_are_free(outside) -> None:
    # each kernel's and band's box of runs, and the poses with no obstacle cell in any of
    # their boxes (four reads a band), by brute force; those poses are free
    rng = np.random.default_rng(9)
    S, nb, k, n = 5, 3, 4, (25, 33)
    K = 2 * k + 1
    e = rng.random((nb, *n)) < 0.02
    occ = np.cumsum(rng.random((S, nb, K, K)) < 0.15, axis=-1) % 2 == 1
    occ[1, 2] = False  # a band without runs
    runs, starts = kernel_runs(occ)
    boxes = run_boxes(runs, starts, nb)
    padded = np.full((nb, n[0] + 2 * k, n[1] + 2 * k), bool(outside))
    padded[:, k:-k, k:-k] = e
    s, i, j = (a.ravel() for a in np.meshgrid(np.arange(S), *map(np.arange, n), indexing="ij"))
    want = np.ones(s.size, dtype=bool)
    for kern in range(S):
        for b in range(nb):
            rows, cols = np.nonzero(occ[kern, b])
            if rows.size == 0:
                assert boxes[kern, b].tolist() == [0, 0, 0, 0]
                continue
            x0, x1, y0, y1 = rows.min(), rows.max() + 1, cols.min(), cols.max() + 1
            assert boxes[kern, b].tolist() == [x0, x1, y0, y1]
            at = np.flatnonzero(s == kern)
            for q in at:
                if padded[b, i[q] + x0 : i[q] + x1, j[q] + y0 : j[q] + y1].any():
                    want[q] = False
    prefix = row_prefix_counts(e, k, outside)
    clear = clear_of_obstacles(area_counts(prefix), boxes, s, i, j)
    np.testing.assert_array_equal(clear, want)
    occupied = occupied_at(prefix, runs, starts, s, i, j)
    assert not (clear & occupied).any()
    assert 0 < clear.sum() < (~occupied).sum()
