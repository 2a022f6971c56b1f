"""The grasp boundary from one 0/1 FFT correlation and integer taps (``method="fft-taps"``)
equals the weighted FFT's and the direct correlation's, cell for cell and value for value."""

from __future__ import annotations

import copy
import math
import sys
from dataclasses import replace

import numpy as np
import pytest
from test_bitset_cspace import weighted_case
from test_cspace import blocky_scene

import planners.fft_boundary as fb
from forklift_env import load_scene
from forklift_env.grasping import grasp_obstacles
from planners.cspace import CSpaceResult, compute_cspace, correlate_direct
from planners.geometry import Box
from planners.pallet_grasps import PalletGrasps, synthesise_pallet_grasps
from planners.raster import Grid, RobotKernels, SceneBitmaps, SceneSolid, rasterise_scene


def assert_same(a: CSpaceResult, b: CSpaceResult) -> None:
    np.testing.assert_array_equal(a.free_bits, b.free_bits)
    for name in ("p", "m", "i", "j", "ace"):  # the same cells in the same order
        np.testing.assert_array_equal(getattr(a.boundary, name), getattr(b.boundary, name))


def drawn_case(seed: int) -> tuple[SceneBitmaps, RobotKernels]:
    """A rasterised scene (AE* on the obstacles' exterior rings, FM weights) with the drawn
    blocky robot's kernels: the neighbours' touch test applies."""
    _, kern = blocky_scene(border=False)
    rng = np.random.default_rng(seed)
    grid = Grid((0.0, 0.0), 0.1, (41, 47))
    solids = [
        SceneSolid(
            Box(
                (*rng.uniform(1.0, 3.6, 2), 0.5),
                (*rng.uniform(0.2, 0.9, 2), 1.0),
                rng.uniform(-3, 3),
                grasp_faces=("+x",) if n == 0 else (),
            ),
            "movable" if n == 0 else "obstacle",
        )
        for n in range(4)
    ]
    return rasterise_scene(solids, grid, kern.bands, border=False), kern


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_drawn_scene_equals_fft_and_direct(seed) -> None:
    scene, kern = drawn_case(seed)
    assert fb.touch_within_dilation(scene.e != 0, scene.ae, 0)
    taps = compute_cspace(scene, kern, mode="valid", method="fft-taps")
    fft = compute_cspace(scene, kern, mode="valid", method="fft")
    assert taps.dtypes[1] == "int64" and fft.dtypes[1] != "int64"
    assert_same(taps, fft)
    assert len(taps.boundary) > 0
    nx, ny = scene.grid.shape
    c = kern.centre
    for m in range(kern.thetas_rad.size):  # the direct correlation inside the window
        w = kern.weights(0, m)
        ce = sum(correlate_direct(scene.e[b], w[b]) for b in range(len(kern.bands)))
        ace = sum(correlate_direct(scene.ae[b], w[b]) for b in range(len(kern.bands)))
        bnd = np.where((ce == 0) & (ace > 0), ace, 0)[c : nx - c, c : ny - c]
        got = taps.boundary.slice_values(0, m, (nx, ny))
        np.testing.assert_array_equal(got[c : nx - c, c : ny - c], bnd)
        assert not got[:c].any() and not got[nx - c :].any()


def test_ae_on_part_of_the_ring_equals_fft() -> None:
    # AE* inside the obstacles' dilation but not on all of it: the neighbours' test finds
    # poses with ACE = 0, which are not on the boundary
    scene, kern = drawn_case(3)
    ae = scene.ae.copy()
    ny = ae.shape[2]
    ae[:, :, : ny // 2] *= scene.e[:, :, : ny // 2] != 0
    thin = replace(scene, ae=ae)
    assert fb.touch_within_dilation(thin.e != 0, thin.ae, 0)
    taps = compute_cspace(thin, kern, mode="valid", method="fft-taps")
    assert_same(taps, compute_cspace(thin, kern, mode="valid", method="fft"))
    assert len(taps.boundary) > 0


@pytest.mark.parametrize(
    "seed, n, P, M, nb, k, levels",
    [(0, (30, 30), 1, 4, 1, 3, False), (1, (37, 70), 2, 6, 2, 4, True)],
)
def test_random_weights_equal_fft(seed, n, P, M, nb, k, levels) -> None:
    # AE* anywhere (not only next to E*): the second 0/1 correlation decides the touch
    scene, kern = weighted_case(seed, n, P, M, nb, k, levels)
    assert not fb.touch_within_dilation(scene.e != 0, scene.ae, 0)
    taps = compute_cspace(scene, kern, mode="valid", method="fft-taps")
    assert_same(taps, compute_cspace(scene, kern, mode="valid", method="fft"))
    assert len(taps.boundary) > 0


def test_border_mode_equals_fft() -> None:
    scene, kern = blocky_scene(border=True)
    taps = compute_cspace(scene, kern, method="fft-taps")
    assert taps.mode == "border"
    assert_same(taps, compute_cspace(scene, kern, method="fft"))
    assert len(taps.boundary) > 0


def thesis_window_synthesis() -> PalletGrasps:
    """The grasp synthesis of the thesis scene's pallet, 8 orientations, its window's
    C-space by ``fft-taps``."""
    scene = load_scene("thesis")
    truck = scene.forklift.model
    return synthesise_pallet_grasps(
        lambda s: truck.parts(truck.insert_lift_m, s),
        scene.task_pallet.boxes(),
        scene.task_pallet.pose,
        grasp_obstacles(scene),
        floor_bounds_m=scene.bounds,
        spread_limits_m=(truck.spread_min_m, truck.spread_max_m),
        n_theta=8,
        cspace_method="fft-taps",
    )


def test_grasp_window_identical_to_fft() -> None:
    res = thesis_window_synthesis()
    fft = compute_cspace(res.scene, res.kernels, mode="valid", method="fft")
    assert fft.dtypes[1] == "float64" and res.cspace.dtypes == ("float32", "int64")
    assert_same(res.cspace, fft)
    assert len(res.grasps) > 0


def circular(scene: np.ndarray, kernel: np.ndarray, c: int, L: int, poses: range) -> list[int]:
    """Σ_s scene[s] · k[(s + c - q) mod L] per pose q: k the kernel at its cells 0 .. K - 1
    (its cells from L on are empty)."""
    k = np.zeros(L, dtype=np.int64)
    width = min(L, kernel.size)
    assert not kernel[width:].any()
    k[:width] = kernel[:width]
    s = np.arange(scene.size)
    return [int(scene @ k[(s + c - q) % L]) for q in poses]


def linear(scene: np.ndarray, kernel: np.ndarray, c: int, poses: range) -> list[int]:
    """Σ_s scene[s] · kernel[s + c - q] (0 outside the kernel) per pose q."""
    s = np.arange(scene.size)
    out = []
    for q in poses:
        d = s + c - q
        inside = (d >= 0) & (d < kernel.size)
        out.append(int(scene[inside] @ kernel[d[inside]]))
    return out


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_circular_length_gives_the_linear_values_and_one_less_does_not(seed) -> None:
    rng = np.random.default_rng(seed)
    shorter = 0
    for _ in range(300):
        c = int(rng.integers(1, 7))
        K, n = 2 * c + 1, int(rng.integers(1, 25))
        k0 = int(rng.integers(0, K))
        k1 = int(rng.integers(k0, K))
        s0 = int(rng.integers(0, n))
        s1 = int(rng.integers(s0, n))
        q0 = int(rng.integers(-c - 1, n + 1))
        q1 = int(rng.integers(q0, n + c + 2))
        L = fb.circular_length((s0, s1), (k0, k1), (q0, q1), c)
        scene = np.zeros(n, dtype=np.int64)  # every cell of the extents set: the worst case
        scene[s0 : s1 + 1] = 1
        kernel = np.zeros(K, dtype=np.int64)
        kernel[k0 : k1 + 1] = 1
        poses = range(q0, q1 + 1)
        want = linear(scene, kernel, c, poses)
        for length in (L, L + 1, L + 5):
            assert circular(scene, kernel, c, length, poses) == want
        if L - 1 >= max(k1 + 1, s1 - s0 + 1):  # the kernel and the scene fit: it wraps
            assert circular(scene, kernel, c, L - 1, poses) != want
            shorter += 1
    assert shorter > 30
    assert fb.circular_length(None, (2, 5), (0, 9), 3) == 6  # an empty scene: the kernel
    assert fb.circular_length((0, 4), None, (0, 9), 3) == 1  # an empty robot


@pytest.mark.parametrize("centre", [(2.2, 2.4), (1.9, 2.9), (2.6, 2.1)])
def test_a_small_scene_takes_shorter_transforms_and_gives_the_same_boundary(centre) -> None:
    # one box in the middle of a grid larger than the robot (a pallet in its grasp window):
    # transforms shorter than the grid, and the free stack and boundary those of the
    # weighted FFT and of direct sums
    _, kern = blocky_scene(border=False)
    grid = Grid((0.0, 0.0), 0.1, (45, 49))
    box = Box((*centre, 0.5), (0.5, 0.3, 1.0), 0.3, grasp_faces=("+x",))
    scene = rasterise_scene([SceneSolid(box, "movable")], grid, kern.bands, border=False)
    nx, ny = grid.shape
    c = kern.centre
    rows, cols = np.arange(c - 1, nx - c + 1), np.arange(c - 1, ny - c + 1)
    robot = kern.occupancy | kern.fa
    L1, L2 = fb.transform_shape([scene.e != 0], robot, c, rows, cols)
    assert L1 < nx and L2 < ny
    taps = compute_cspace(scene, kern, mode="valid", method="fft-taps")
    assert_same(taps, compute_cspace(scene, kern, mode="valid", method="fft"))
    assert len(taps.boundary) > 0
    for m in range(kern.thetas_rad.size):
        w = kern.weights(0, m)
        ce = np.sum([correlate_direct(scene.e[b], w[b]) for b in range(len(kern.bands))], axis=0)
        free = taps.free(0, m)[c : nx - c, c : ny - c]
        np.testing.assert_array_equal(free, (ce == 0)[c : nx - c, c : ny - c])


def test_kernels_with_empty_edges_take_transforms_shorter_than_the_kernels() -> None:
    # the robot's cells within 3 cells of the origin of 21-cell kernels, a 9 x 9 window:
    # the transforms (13 cells along y) hold the robot, not the kernels
    rng = np.random.default_rng(5)
    P, M, nb, c = 2, 4, 2, 10
    K = 2 * c + 1
    occ = np.zeros((P, M, nb, K, K), dtype=bool)
    occ[..., c - 3 : c + 4, c - 2 : c + 3] = rng.random((P, M, nb, 7, 5)) < 0.6
    fa = occ & (rng.random(occ.shape) < 0.3)
    e = np.zeros((nb, 40, 40), dtype=bool)
    e[:, 18:23, 19:21] = rng.random((nb, 5, 2)) < 0.8
    ae = fb.dilated(e, 0).astype(np.int64)
    window = (16, 25, 16, 25)
    rows, cols = np.arange(15, 26), np.arange(15, 26)
    assert fb.transform_shape([e], occ | fa, c, rows, cols)[1] < K
    thetas = np.linspace(-np.pi, np.pi, M, endpoint=False)
    out = fb.boundary_by_fft(e, ae, occ, fa, 5, c, thetas, window=window)
    assert out is not None
    free_bits, (p, m, i, j), ace, _ = out
    assert isinstance(ace, np.ndarray) and p.size > 0
    for pp in range(P):
        for mm in range(M):
            w = fb.kernel_weights(occ[pp, mm], fa[pp, mm], 5)
            ce = np.sum([correlate_direct(e[b], w[b]) for b in range(nb)], axis=0)
            want = np.sum([correlate_direct(ae[b], w[b]) for b in range(nb)], axis=0)
            free = np.unpackbits(free_bits[pp, mm], axis=-1, count=40).astype(bool)
            np.testing.assert_array_equal(free[16:25, 16:25], (ce == 0)[16:25, 16:25])
            sel = (p == pp) & (m == mm)
            bnd = (ce == 0) & (want > 0)
            bnd[:16] = bnd[25:] = False
            bnd[:, :16] = bnd[:, 25:] = False
            np.testing.assert_array_equal(np.stack([i[sel], j[sel]]), np.nonzero(bnd))
            np.testing.assert_array_equal(ace[sel], want[bnd])


def test_auto_takes_the_taps_without_numba(monkeypatch) -> None:
    scene, kern = drawn_case(0)
    monkeypatch.delitem(sys.modules, "numba", raising=False)
    assert compute_cspace(scene, kern, mode="valid").dtypes[1] == "int64"
    assert compute_cspace(scene, kern, mode="pad").dtypes[0] != "sets"  # the FFT
    with pytest.raises(ValueError, match="fft-taps"):
        compute_cspace(scene, kern, mode="pad", method="fft-taps")
    with pytest.raises(ValueError, match="fft-taps"):
        compute_cspace(scene, kern, mode="valid", method="fft-taps", keep_stacks=True)


def test_auto_takes_the_weighted_fft_for_a_large_boundary(monkeypatch) -> None:
    import planners.cspace as cspace_module

    scene, kern = drawn_case(2)
    monkeypatch.delitem(sys.modules, "numba", raising=False)
    fft = compute_cspace(scene, kern, mode="valid", method="fft")
    assert compute_cspace(scene, kern, mode="valid").dtypes[1] == "int64"
    monkeypatch.setattr(cspace_module, "TAPS_PAIRS_PER_CELL", 1e-9)  # every boundary large
    auto = compute_cspace(scene, kern, mode="valid")
    assert auto.dtypes == fft.dtypes
    assert_same(auto, fft)
    taps = compute_cspace(scene, kern, mode="valid", method="fft-taps")  # no bound
    assert taps.dtypes[1] == "int64"
    assert_same(taps, fft)


def test_a_failed_rounding_check_reruns_in_double_precision(monkeypatch) -> None:
    scene, kern = drawn_case(1)
    single = compute_cspace(scene, kern, mode="valid", method="fft-taps")
    counts = fb._counts
    calls: list[int] = []

    def fail_once(values):
        calls.append(values.dtype.itemsize)
        if len(calls) == 1:
            raise fb._Inexact
        return counts(values)

    monkeypatch.setattr(fb, "_counts", fail_once)
    double = compute_cspace(scene, kern, mode="valid", method="fft-taps")
    assert calls == [4, 8] and double.dtypes == ("float64", "int64")
    assert_same(double, single)


def test_rounding_check_sees_a_residual() -> None:
    assert fb._counts(np.array([0.2, 0.9, 2.1])).tolist() == [False, True, True]
    with pytest.raises(fb._Inexact):
        fb._counts(np.array([0.0, 1.3]))


@pytest.mark.parametrize("exact_double", [2.0**53, 0.0])  # double-precision sums or int64
def test_values_at_equal_direct_correlation(exact_double, monkeypatch) -> None:
    monkeypatch.setattr(fb, "_EXACT_DOUBLE", exact_double)
    rng = np.random.default_rng(7)
    nb, nx, ny, k = 2, 23, 31, 4
    K = 2 * k + 1
    ae = rng.integers(0, 50, size=(nb, nx, ny)) * (rng.random((nb, nx, ny)) < 0.3)
    occ = rng.random((3, nb, K, K)) < 0.5
    fa = occ & (rng.random(occ.shape) < 0.3)
    levels = ((40, fa & (rng.random(occ.shape) < 0.5)),)
    taps, starts = fb.row_taps(occ, fa, 9, levels)
    kernel = np.repeat(np.arange(3), 20)
    i, j = rng.integers(0, nx, 60), rng.integers(0, ny, 60)
    for outside in (0, 1):
        got = fb.values_at(ae, taps, starts, kernel, i, j, k, outside)
        for s in range(3):
            w = fb.kernel_weights(occ[s], fa[s], 9, ((40, levels[0][1][s]),))
            mode = "pad" if outside else "border"
            ref = np.sum([correlate_direct(ae[b], w[b], mode) for b in range(nb)], axis=0)
            sel = kernel == s
            np.testing.assert_array_equal(got[sel], ref[i[sel], j[sel]])


@pytest.mark.parametrize("window", [(0, 3, 0, 3), (20, 23, 27, 31), (9, 14, 2, 29), (5, 6, 30, 31)])
def test_values_at_poses_in_a_window(window) -> None:
    # the prefix sums cover only the rows and columns the taps read at the poses asked:
    # poses in a corner, along an edge or in one cell read the padding on some sides only
    rng = np.random.default_rng(11)
    nb, nx, ny, k = 2, 23, 31, 4
    K = 2 * k + 1
    ae = rng.integers(0, 50, size=(nb, nx, ny)) * (rng.random((nb, nx, ny)) < 0.3)
    occ = rng.random((2, nb, K, K)) < 0.5
    occ[1, :, :2] = False  # a kernel whose first rows and columns are empty
    occ[1, :, :, :3] = False
    fa = occ & (rng.random(occ.shape) < 0.3)
    taps, starts = fb.row_taps(occ, fa, 9)
    r0, r1, c0, c1 = window
    i, j = rng.integers(r0, r1, 30), rng.integers(c0, c1, 30)
    kernel = np.repeat(np.arange(2), 15)
    for outside in (0, 1):
        got = fb.values_at(ae, taps, starts, kernel, i, j, k, outside)
        for s in range(2):
            w = fb.kernel_weights(occ[s], fa[s], 9)
            ref = np.sum(
                [correlate_direct(ae[b], w[b], "pad" if outside else "border") for b in range(nb)],
                axis=0,
            )
            sel = kernel == s
            np.testing.assert_array_equal(got[sel], ref[i[sel], j[sel]])
    assert fb.values_at(ae, taps, starts, kernel[:0], i[:0], j[:0], k).shape == (0,)


@pytest.mark.parametrize("block", [1, 3, 8])
def test_row_taps_are_the_changes_of_the_weights(block, monkeypatch) -> None:
    # the taps of the weights' changes along each row (zero outside), in (kernel, band,
    # row, column) order: FA off the robot, overlapping levels (a mask that changes where
    # the weight does not), rows touching both ends
    monkeypatch.setattr(fb, "_TAP_BLOCK", block)
    rng = np.random.default_rng(12)
    occ = rng.random((7, 2, 9, 9)) < 0.5
    occ[2] = False
    occ[3, :, :, 0] = occ[3, :, :, -1] = True
    fa = (occ & (rng.random(occ.shape) < 0.4)) | (rng.random(occ.shape) < 0.05)
    low = fa & (rng.random(occ.shape) < 0.5)
    levels = ((5, low), (40, low & (rng.random(occ.shape) < 0.5)), (3, occ))
    for lv in ((), levels):
        taps, starts = fb.row_taps(occ, fa, 9, lv)
        w = np.zeros((7, 2, 9, 11), dtype=np.int64)
        w[..., 1:-1] = fb.kernel_weights(occ, fa, 9, lv)
        s_, b_, x_, y_ = np.nonzero(w[..., :-1] != w[..., 1:])
        coef = w[s_, b_, x_, y_] - w[s_, b_, x_, y_ + 1]
        np.testing.assert_array_equal(taps, np.stack([b_, x_, y_, coef], axis=1))
        np.testing.assert_array_equal(starts, np.r_[0, np.cumsum(np.bincount(s_, minlength=7))])


def test_reflected_taps_are_the_taps_of_the_reflected_kernels() -> None:
    # stacks whose orientation m + M/2 is the point reflection of m (occupancy, FA and a
    # level): the first half's taps reflected are the second half's, in the same order
    rng = np.random.default_rng(5)
    P, M, nb, K = 2, 6, 2, 9
    first = rng.random((P, M // 2, nb, K, K)) < 0.5
    first[1, 0, :, :, -1] = True  # rows touching the last column
    occ = np.concatenate([first, first[:, :, :, ::-1, ::-1]], axis=1)
    fa = occ & (rng.random(occ.shape) < 0.3)
    fa[:, M // 2 :] = fa[:, : M // 2, :, ::-1, ::-1]
    low = fa & (rng.random(occ.shape) < 0.5)
    low[:, M // 2 :] = low[:, : M // 2, :, ::-1, ::-1]
    for levels in ((), ((40, low),)):
        want = fb._kernel_taps(occ, fa, 9, levels, False)
        got = fb._kernel_taps(occ, fa, 9, levels, True)
        for a, b in zip(got, want, strict=True):
            np.testing.assert_array_equal(a, b)


def test_row_taps_equal_the_compiled_ones() -> None:
    from planners.bitset_cspace import row_taps

    _, kern = weighted_case(4, (20, 20), 2, 3, 2, 3, True)
    occ = kern.occupancy.reshape(6, 2, 7, 7)
    fa = kern.fa.reshape(occ.shape)
    levels = tuple((v, m.reshape(occ.shape)) for v, m in kern.fa_levels)
    for got, want in zip(
        fb.row_taps(occ, fa, kern.v_grasp, levels),
        row_taps(occ, fa, kern.v_grasp, levels),
        strict=True,
    ):
        np.testing.assert_array_equal(got, want)


def test_bad_input_is_refused() -> None:
    scene, kern = drawn_case(0)
    e, ae = scene.e != 0, scene.ae
    args = (kern.occupancy, kern.fa, kern.v_grasp, kern.centre, kern.thetas_rad)
    with pytest.raises(ValueError, match="window"):
        fb.boundary_by_fft(e, ae, *args, window=(0, 99, 0, 5))
    with pytest.raises(ValueError, match="bands"):
        fb.boundary_by_fft(np.concatenate([e, e]), np.concatenate([ae, ae]), *args)
    with pytest.raises(ValueError, match="centre"):
        fb.boundary_by_fft(e, ae, *args[:3], kern.centre + 1, kern.thetas_rad)


def ringed_case(seed: int) -> tuple[SceneBitmaps, RobotKernels]:
    """Random kernels (two spreads, two bands, FA and a further level) on a scene whose AE*
    is positive exactly on the obstacles and their 8 neighbours (random weights there), as
    ``rasterise_scene`` makes it: the boundary's values can be left to ``TapsAce``."""
    scene, kern = weighted_case(seed, (40, 52), 2, 6, 2, 4, True)
    rng = np.random.default_rng(seed)
    e = scene.e != 0
    ae = fb.dilated(e, 0) * rng.integers(1, 3001, size=e.shape)
    return replace(scene, ae=ae.astype(np.int64)), kern


def test_row_taps_less_robot_are_the_changes_of_the_weight_above_the_robot() -> None:
    rng = np.random.default_rng(13)
    occ = rng.random((5, 2, 9, 9)) < 0.5
    fa = occ & (rng.random(occ.shape) < 0.4)
    low = fa & (rng.random(occ.shape) < 0.5)
    for v, lv in ((9, ()), (9, ((5, low), (40, low & (rng.random(occ.shape) < 0.5)))), (1, ())):
        taps, starts = fb.row_taps(occ, fa, v, lv, less_robot=True)
        robot = occ | fa
        for _, m in lv:
            robot = robot | m
        w = np.zeros((5, 2, 9, 11), dtype=np.int64)
        w[..., 1:-1] = fb.kernel_weights(occ, fa, v, lv) - robot
        s_, b_, x_, y_ = np.nonzero(w[..., :-1] != w[..., 1:])
        coef = w[s_, b_, x_, y_] - w[s_, b_, x_, y_ + 1]
        np.testing.assert_array_equal(taps, np.stack([b_, x_, y_, coef], axis=1).reshape(-1, 4))
        np.testing.assert_array_equal(starts, np.r_[0, np.cumsum(np.bincount(s_, minlength=5))])


def test_edge_cell_counts_are_the_cells_the_erosion_drops() -> None:
    from scipy import ndimage

    rng = np.random.default_rng(14)
    masks = rng.random((6, 8, 11)) < 0.7
    masks[0] = True  # every cell on the mask's edge counts
    masks[1] = False
    want = [
        int((m & ~ndimage.binary_erosion(m, np.ones((3, 3)), border_value=0)).sum()) for m in masks
    ]
    np.testing.assert_array_equal(fb.edge_cell_counts(masks), want)


@pytest.mark.parametrize("case", [ringed_case, drawn_case])  # drawn: a half-turn robot
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_lazy_values_are_the_values_and_top_keeps_every_cell_above_a_threshold(case, seed) -> None:
    scene, kern = case(seed)
    lazy = compute_cspace(scene, kern, mode="valid", method="fft-taps")
    values = lazy.boundary.values
    assert isinstance(values, fb.TapsAce)
    fft = compute_cspace(scene, kern, mode="valid", method="fft")
    ace = fft.boundary.ace
    assert len(lazy.boundary) == ace.size > 0
    for name in ("p", "m", "i", "j"):
        np.testing.assert_array_equal(getattr(lazy.boundary, name), getattr(fft.boundary, name))
    # the bounds: the extra part below, plus the kernel's robot bound above
    low = values.extra()
    assert (low <= ace).all() and (low < ace).any()
    for bound in (values.robot_bounds(), values.robot_bounds(np.zeros(0, np.intp))):
        assert (ace <= low + bound[values.kernel]).all()
    for relative in (0.0, 0.3, 0.6, 0.9, 1.0, 1.5):
        at, got = values.top(relative)
        assert np.all(np.diff(at) > 0)
        np.testing.assert_array_equal(got, ace[at])  # exact where evaluated
        u = max(1, math.ceil(relative * int(ace.max())))
        assert set(np.flatnonzero(ace >= u)) <= set(at.tolist())
        assert int(got.max()) == int(ace.max())
    assert values.top(0.6)[0].size < ace.size  # fewer cells than all of them
    np.testing.assert_array_equal(lazy.boundary.ace, ace)  # all of them, when asked
    np.testing.assert_array_equal(lazy.boundary.top(0.6)[1], ace)


def thesis_window_values() -> fb.TapsAce:
    """The lazy ACE of the thesis scene's grasp window (8 orientations)."""
    res = thesis_window_synthesis()
    values = res.cspace.boundary.values
    assert isinstance(values, fb.TapsAce)
    return copy.copy(values)


@pytest.mark.parametrize("case", [ringed_case, drawn_case])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_the_extra_part_away_from_the_largest_ae_is_below_its_bound(case, seed) -> None:
    scene, kern = case(seed)
    values = compute_cspace(scene, kern, mode="valid", method="fft-taps").boundary.values
    assert isinstance(values, fb.TapsAce)
    hit, cap = values.hot_hits()
    low = values.extra()
    away = ~hit
    assert away.any() and (low[away] > 0).any()
    assert (low[away] <= cap[values.kernel[away]]).all()
    P, M = kern.fa.shape[:2]
    masks = [kern.fa] + [np.asarray(m, dtype=bool) for _, m in kern.fa_levels]
    want = sum(m.reshape(P * M, -1).sum(axis=1) for m in masks)
    np.testing.assert_array_equal(values.w_cells(), want)
    pairs = values.pairs()  # the gate of the boundary's size: the bound first
    for limit in (0.0, pairs - 1, pairs, 2 * pairs, float(2 * want @ np.bincount(values.kernel))):
        assert copy.copy(values).pairs_exceed(limit) == (pairs > limit)


def test_top_leaves_out_the_extra_part_that_cannot_reach_the_threshold_and_keeps_its_cells() -> (
    None
):
    # the thesis window (FM weights on the pallet's faces) and drawn scenes (FM on a face):
    # the pruned top gives the cells and values of the top from every cell's extra part
    cases = [thesis_window_values()]
    for seed in (0, 1, 2):
        scene, kern = drawn_case(seed)
        lazy = compute_cspace(scene, kern, mode="valid", method="fft-taps").boundary.values
        assert isinstance(lazy, fb.TapsAce)
        cases.append(copy.copy(lazy))
    pruned_somewhere = False
    for values in cases:
        ace = copy.copy(values).all()
        for relative in (0.3, 0.6, 0.9, 1.2):
            pruned, full = copy.copy(values), copy.copy(values)
            full.extra()  # every cell's extra part known: top reads them all
            at, got = pruned.top(relative)
            want_at, want = full.top(relative)
            np.testing.assert_array_equal(at, want_at)
            np.testing.assert_array_equal(got, want)
            np.testing.assert_array_equal(got, ace[at])
            pruned_somewhere |= pruned._extra is None
        assert copy.copy(values).top(0.6)[0].size < ace.size
    assert cases[0].top(0.6) is not None and cases[0]._extra is None  # the thesis: pruned
    assert pruned_somewhere


def test_values_are_computed_when_ae_is_not_the_dilation() -> None:
    # AE* on part of the ring: ACE > 0 is not known from the touch test, the values decide
    scene, kern = ringed_case(0)
    ae = scene.ae.copy()
    ae[:, :, : ae.shape[2] // 2] *= scene.e[:, :, : ae.shape[2] // 2] != 0
    thin = replace(scene, ae=ae)
    taps = compute_cspace(thin, kern, mode="valid", method="fft-taps")
    assert isinstance(taps.boundary.values, np.ndarray)
    assert_same(taps, compute_cspace(thin, kern, mode="valid", method="fft"))


def test_lazy_values_pickle() -> None:
    import pickle

    scene, kern = ringed_case(1)
    lazy = compute_cspace(scene, kern, mode="valid", method="fft-taps")
    back = pickle.loads(pickle.dumps(lazy))
    np.testing.assert_array_equal(back.boundary.ace, lazy.boundary.ace)
