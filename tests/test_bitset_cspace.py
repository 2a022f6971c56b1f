"""The bit-set C-space gives the FFT's free stack, bit for bit: random kernels, every
border mode, and the navigation C-spaces of real scenes."""

from __future__ import annotations

import numpy as np
import pytest
from test_cspace import blocky_scene

from forklift_env import load_scene
from forklift_env.grasping import grasp_obstacles
from forklift_env.scene_planning import CSPACE_CLEARANCE_M, SceneSpaces, carried_parts
from planners.bitset_cspace import free_bits_by_sets, kernel_runs, row_taps
from planners.collision import soundness_margins
from planners.cspace import compute_cspace, correlate_direct
from planners.pallet_grasps import forklift_bands, synthesise_pallet_grasps
from planners.raster import (
    Band,
    Grid,
    RobotKernels,
    RobotMargins,
    SceneBitmaps,
    SceneSolid,
    SceneWeights,
    orientations,
    rasterise_scene,
    robot_kernels,
)


def blobs(
    seed: int, n: tuple[int, int], P: int, M: int, nb: int, k: int
) -> tuple[SceneBitmaps, RobotKernels]:
    """Random 0/1 scene bands and robot kernels (one cell in five an obstacle; kernels of
    side 2k + 1 with cells in runs, FA on a third of them)."""
    rng = np.random.default_rng(seed)
    e = (rng.random((nb, *n)) < 0.2).astype(np.uint8)
    zero = np.zeros(e.shape, bool)
    bands = tuple(Band(float(b), float(b + 1)) for b in range(nb))
    scene = SceneBitmaps(Grid((0.0, 0.0), 1.0, n), bands, e, e.astype(np.int64), zero, zero, 1)
    size = 2 * k + 1
    occ = np.cumsum(rng.random((P, M, nb, size, size)) < 0.3, axis=-1) % 2 == 1
    fa = occ & (rng.random(occ.shape) < 0.3)
    kern = RobotKernels(
        1.0, orientations(M), np.arange(P, dtype=float), bands, occ, fa, k, 3, RobotMargins(), k
    )
    return scene, kern


@pytest.mark.parametrize("mode", ["pad", "valid"])  # "border": the real scenes below
@pytest.mark.parametrize(
    "seed, n, P, M, nb, k",
    [(0, (40, 40), 1, 4, 1, 3), (1, (37, 70), 2, 6, 2, 4), (3, (50, 131), 1, 8, 3, 9)],
)
def test_sets_equal_fft_on_random_kernels(seed, n, P, M, nb, k, mode) -> None:
    scene, kern = blobs(seed, n, P, M, nb, k)
    fft = compute_cspace(scene, kern, mode=mode, with_ace=False, method="fft")
    sets = compute_cspace(scene, kern, mode=mode, with_ace=False, method="sets")
    assert sets.dtypes == ("sets", "none") and fft.dtypes[0] != "sets"
    np.testing.assert_array_equal(sets.free_bits, fft.free_bits)
    if mode == "pad":  # and both are CE == 0 of the direct correlation
        for p in range(P):
            for m in range(M):
                w = kern.weights(p, m)
                ce = sum(correlate_direct(scene.e[b], w[b], mode) for b in range(nb))
                np.testing.assert_array_equal(sets.free(p, m), ce == 0)


def test_runs_cover_the_kernels_exactly() -> None:
    rng = np.random.default_rng(5)
    occ = rng.random((7, 2, 9, 9)) < 0.5
    runs, starts = kernel_runs(occ)
    rebuilt = np.zeros_like(occ)
    for s in range(7):
        lengths = runs[starts[s] : starts[s + 1], 3]
        assert np.all(np.diff(lengths) <= 0)  # longest first
        for b, x, y, n in runs[starts[s] : starts[s + 1]]:
            assert not rebuilt[s, b, x, y : y + n].any()
            rebuilt[s, b, x, y : y + n] = True
    np.testing.assert_array_equal(rebuilt, occ)


def test_outside_of_the_grid_is_an_obstacle_or_free() -> None:
    e = np.zeros((1, 6, 6), dtype=bool)
    occ = np.zeros((1, 1, 1, 3, 3), dtype=bool)
    occ[0, 0, 0, 1, 2] = True  # one cell one step along +y of the origin
    free_in = np.unpackbits(free_bits_by_sets(e, occ, 1, outside=0)[0, 0], axis=-1, count=6)
    free_out = np.unpackbits(free_bits_by_sets(e, occ, 1, outside=1)[0, 0], axis=-1, count=6)
    assert free_in.all()
    assert not free_out[:, 5].any() and free_out[:, :5].all()
    with pytest.raises(ValueError, match="outside"):
        free_bits_by_sets(e, occ, 1, outside=2)
    with pytest.raises(ValueError, match="bands"):
        free_bits_by_sets(np.zeros((2, 6, 6), bool), occ, 1)


@pytest.mark.parametrize("name", ["thesis", "aisles", "loading", "random:3"])
def test_navigation_cspaces_identical_to_fft(name: str) -> None:
    scene = load_scene(name)
    spaces = SceneSpaces(scene)
    truck = spaces.truck
    spread = truck.spread_min_m
    pit = (1.2, 0.0, 0.0)
    for robot, solids in (
        (truck.parts(truck.insert_lift_m, spread), spaces.others + spaces.pallet_boxes),
        (carried_parts(truck, spaces.pallet, pit, spread), spaces.others),
    ):
        bands = forklift_bands(robot)
        n = 64  # a quarter of the planner's orientations keeps the FFT reference quick
        margins = soundness_margins(spaces.grid.resolution_m, n, CSPACE_CLEARANCE_M)
        kern = robot_kernels(
            robot, spaces.grid.resolution_m, orientations(n), (spread,), bands, margins=margins
        )
        sc = rasterise_scene(
            [SceneSolid(s, "obstacle") for s in solids],
            spaces.grid,
            bands,
            weights=SceneWeights(v_grasp=1),
            border=True,
        )
        fft = compute_cspace(sc, kern, with_ace=False, method="fft")
        sets = compute_cspace(sc, kern, with_ace=False)
        assert sets.dtypes[0] == "sets"
        np.testing.assert_array_equal(sets.free_bits, fft.free_bits)
        assert 0 < np.unpackbits(sets.free_bits).sum() < sets.free_bits.size * 8


def test_method_sets_keeps_no_stacks() -> None:
    scene, kern = blobs(0, (20, 20), 1, 2, 1, 2)
    with pytest.raises(ValueError, match="keep_stacks"):
        compute_cspace(scene, kern, method="sets", keep_stacks=True)
    with pytest.raises(ValueError, match="method"):
        compute_cspace(scene, kern, method="bits")


def weighted_case(seed: int, n: tuple[int, int], P: int, M: int, nb: int, k: int, levels: bool):
    """Random E, AE (0 .. 3000, so that the FFT needs double precision) and kernels with FA
    (and a further FA level)."""
    rng = np.random.default_rng(seed)
    e = rng.random((nb, *n)) < 0.01
    ae = (rng.integers(1, 3001, size=e.shape) * (e | (rng.random(e.shape) < 0.2))).astype(np.int64)
    bands = tuple(Band(float(b), float(b + 1)) for b in range(nb))
    zero = np.zeros(e.shape, bool)
    scene = SceneBitmaps(Grid((0.0, 0.0), 1.0, n), bands, e.astype(np.uint8), ae, zero, zero, 9)
    size = 2 * k + 1
    occ = np.cumsum(rng.random((P, M, nb, size, size)) < 0.3, axis=-1) % 2 == 1
    fa = occ & (rng.random(occ.shape) < 0.3)
    extra = ((57, fa & (rng.random(occ.shape) < 0.5)),) if levels else ()
    kern = RobotKernels(
        1.0,
        orientations(M),
        np.arange(P, dtype=float),
        bands,
        occ,
        fa,
        k,
        23,
        RobotMargins(),
        k,
        extra,
    )
    return scene, kern


@pytest.mark.parametrize("mode", ["pad", "valid"])  # "border": the drawn robot below
@pytest.mark.parametrize(
    "seed, n, P, M, nb, k, levels",
    [
        (0, (30, 30), 1, 4, 1, 3, False),
        (1, (37, 70), 2, 6, 2, 4, True),
        (2, (45, 131), 1, 3, 3, 7, False),
    ],
)
def test_sets_boundary_equals_fft_and_direct(seed, n, P, M, nb, k, levels, mode) -> None:
    scene, kern = weighted_case(seed, n, P, M, nb, k, levels)
    fft = compute_cspace(scene, kern, mode=mode, method="fft")
    sets = compute_cspace(scene, kern, mode=mode, method="sets")
    assert sets.dtypes == ("sets", "int64")
    np.testing.assert_array_equal(sets.free_bits, fft.free_bits)
    for name in ("p", "m", "i", "j", "ace"):  # the same cells in the same order
        np.testing.assert_array_equal(getattr(sets.boundary, name), getattr(fft.boundary, name))
    assert len(sets.boundary) > 0
    if mode == "pad":  # and the direct correlation's
        for p in range(P):
            for m in range(M):
                w = kern.weights(p, m)
                ce = sum(correlate_direct(scene.e[b], w[b], mode) for b in range(nb))
                ace = sum(correlate_direct(scene.ae[b], w[b], mode) for b in range(nb))
                bnd = np.where((ce == 0) & (ace > 0), ace, 0)
                np.testing.assert_array_equal(sets.boundary.slice_values(p, m, n), bnd)


def test_row_taps_rebuild_the_weights() -> None:
    _, kern = weighted_case(4, (20, 20), 2, 3, 2, 3, True)
    occ = kern.occupancy.reshape(6, 2, 7, 7)
    fa = kern.fa.reshape(occ.shape)
    levels = tuple((v, m.reshape(occ.shape)) for v, m in kern.fa_levels)
    taps, starts = row_taps(occ, fa, kern.v_grasp, levels)
    for s in range(6):
        rebuilt = np.zeros((2, 7, 8), dtype=np.int64)  # w[y - 1] - w[y] summed back
        for b, x, y, coef in taps[starts[s] : starts[s + 1]]:
            rebuilt[b, x, y] = coef
        w = -np.cumsum(rebuilt, axis=-1)[..., :7]
        np.testing.assert_array_equal(w, kern.weights(*divmod(s, 3)))


def test_border_mode_boundary_equals_fft() -> None:
    scene, kern = blocky_scene(border=True)
    fft = compute_cspace(scene, kern, method="fft")
    sets = compute_cspace(scene, kern, method="sets")
    assert fft.mode == sets.mode == "border"
    np.testing.assert_array_equal(sets.free_bits, fft.free_bits)
    for name in ("p", "m", "i", "j", "ace"):  # the same cells in the same order
        np.testing.assert_array_equal(getattr(sets.boundary, name), getattr(fft.boundary, name))
    assert len(sets.boundary) > 0


def test_grasp_window_identical_to_fft() -> None:
    scene = load_scene("thesis")
    truck = scene.forklift.model
    res = synthesise_pallet_grasps(
        lambda s: truck.parts(truck.insert_lift_m, s),
        scene.task_pallet.boxes(),
        scene.task_pallet.pose,
        grasp_obstacles(scene),
        floor_bounds_m=scene.bounds,
        spread_limits_m=(truck.spread_min_m, truck.spread_max_m),
        n_theta=8,
    )
    fft = compute_cspace(res.scene, res.kernels, mode="valid", method="fft")
    sets = compute_cspace(res.scene, res.kernels, mode="valid", method="sets")
    assert fft.dtypes[1] == "float64"  # the thesis weights: ACE beyond single precision
    np.testing.assert_array_equal(sets.free_bits, fft.free_bits)
    for name in ("p", "m", "i", "j", "ace"):  # the same cells in the same order
        np.testing.assert_array_equal(getattr(sets.boundary, name), getattr(fft.boundary, name))
    assert len(sets.boundary) > 0


def _heavy_scene() -> tuple[SceneBitmaps, RobotKernels]:
    """AE* weights of 10^7 on a 300-cell-wide grid: a row sum of AE* exceeds 2^31."""
    nx, ny = 40, 300
    e = np.zeros((1, nx, ny), np.uint8)
    e[0, 20, 100:110] = 1
    ae = np.zeros(e.shape, np.int64)
    ae[0, 19:22, 99:111] = 10_000_000
    ae[0][e[0] == 1] = 1
    zero = np.zeros(e.shape, bool)
    bands = (Band(0.0, 1.0),)
    scene = SceneBitmaps(Grid((0.0, 0.0), 1.0, (nx, ny)), bands, e, ae, zero, zero, 10_000_000)
    occ = np.zeros((1, 2, 1, 5, 5), bool)
    occ[..., 1:4, 1:4] = True
    kern = RobotKernels(
        1.0, orientations(2), np.zeros(1), bands, occ, occ & False, 2, 3, RobotMargins(), 2.0
    )
    return scene, kern


def test_sets_boundary_with_row_sums_beyond_32_bits_equals_fft() -> None:
    scene, kern = _heavy_scene()
    assert int(scene.ae.max()) * (scene.grid.shape[1] + 4) >= 2**31
    fft = compute_cspace(scene, kern, mode="pad", method="fft")
    sets = compute_cspace(scene, kern, mode="pad", method="sets")
    assert len(fft.boundary) > 0 and int(fft.boundary.ace.max()) > 2**24
    np.testing.assert_array_equal(sets.free_bits, fft.free_bits)
    for name in ("p", "m", "i", "j", "ace"):
        np.testing.assert_array_equal(getattr(sets.boundary, name), getattr(fft.boundary, name))


def test_border_mode_is_refused_without_the_obstacle_ring() -> None:
    # circular correlation (FFT) and free-outside bit sets differ there: neither is asked
    scene, kern = _heavy_scene()  # an 8-connected robot, a grid without the ring
    assert kern.union_connected()
    for method in ("fft", "sets"):
        with pytest.raises(ValueError, match="one-cell obstacle border"):
            compute_cspace(scene, kern, mode="border", method=method)
