"""The bit-set C-space gives the FFT's free stack, bit for bit: random kernels, every
border mode, and the navigation C-spaces of real scenes."""

from __future__ import annotations

import numpy as np
import pytest

from forklift_env import load_scene
from forklift_env.scene_planning import CSPACE_CLEARANCE_M, SceneSpaces, carried_parts
from planners.bitset_cspace import free_bits_by_sets, kernel_runs
from planners.collision import soundness_margins
from planners.cspace import compute_cspace, correlate_direct
from planners.pallet_grasps import forklift_bands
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


def test_method_sets_refuses_ace() -> None:
    scene, kern = blobs(0, (20, 20), 1, 2, 1, 2)
    with pytest.raises(ValueError, match="free stack only"):
        compute_cspace(scene, kern, method="sets")
    with pytest.raises(ValueError, match="method"):
        compute_cspace(scene, kern, method="bits")
