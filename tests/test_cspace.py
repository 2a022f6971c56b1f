"""FFT C-space: exact against direct correlation, borders, precision, bad input, memory."""

from __future__ import annotations

import math

import numpy as np
import pytest

from planners.cspace import compute_cspace, correlate_direct
from planners.geometry import Box
from planners.raster import (
    Band,
    Grid,
    RobotKernels,
    RobotMargins,
    SceneBitmaps,
    SceneSolid,
    bands_from_breaks,
    orientations,
    rasterise_scene,
    robot_kernels,
)


def random_case(
    seed: int, n: tuple[int, int], P: int, M: int, nb: int, k: int, vmax: int, symmetric: bool
) -> tuple[SceneBitmaps, RobotKernels]:
    """Random integer scenes (E in {0,1}, AE in 0..vmax) and kernels (values 0, 1, V_A)."""
    rng = np.random.default_rng(seed)
    grid = Grid((0.0, 0.0), 1.0, n)
    e = (rng.random((nb, *n)) < 0.2).astype(np.uint8)
    ae = rng.integers(0, vmax + 1, size=(nb, *n)).astype(np.int64) * (rng.random((nb, *n)) < 0.3)
    bands = bands_from_breaks(list(range(1, nb))) if nb > 1 else (Band(-math.inf, math.inf),)
    scene = SceneBitmaps(grid, bands, e, ae, np.zeros(e.shape, bool), np.zeros(e.shape, bool), 1)
    size = 2 * k + 1
    occ = rng.random((P, M, nb, size, size)) < 0.4
    if symmetric and M % 2 == 0:  # θ + π is the point reflection of θ, as drawn bitmaps are
        occ[:, M // 2 :] = occ[:, : M // 2, :, ::-1, ::-1]
    fa = occ & (rng.random(occ.shape) < 0.3)
    if symmetric and M % 2 == 0:
        fa[:, M // 2 :] = fa[:, : M // 2, :, ::-1, ::-1]
    kern = RobotKernels(
        1.0,
        orientations(M),
        np.arange(P, dtype=float),
        bands,
        occ,
        fa,
        k,
        int(rng.integers(2, 40)),
        RobotMargins(),
        float(k),
    )
    return scene, kern


def direct(scene: SceneBitmaps, kern: RobotKernels, p: int, m: int, mode: str):
    w = kern.weights(p, m)
    ce = sum(correlate_direct(scene.e[b], w[b], mode) for b in range(len(scene.bands)))
    ace = sum(correlate_direct(scene.ae[b], w[b], mode) for b in range(len(scene.bands)))
    return ce, ace


@pytest.mark.parametrize(
    "seed, n, P, M, nb, k, vmax, symmetric",
    [
        (0, (40, 40), 1, 4, 1, 3, 5, False),
        (1, (37, 45), 2, 6, 2, 4, 50, True),
        (2, (32, 32), 2, 5, 3, 2, 3000, False),  # large values: double precision
        (3, (50, 41), 1, 8, 2, 5, 9, True),
    ],
)
def test_fft_equals_direct_correlation_exactly(seed, n, P, M, nb, k, vmax, symmetric) -> None:
    scene, kern = random_case(seed, n, P, M, nb, k, vmax, symmetric)
    res = compute_cspace(scene, kern, mode="pad", keep_stacks=True)
    assert res.ce is not None and res.ace is not None
    for p in range(P):
        for m in range(M):
            ce, ace = direct(scene, kern, p, m, "pad")
            np.testing.assert_array_equal(res.ce[p, m], ce)
            np.testing.assert_array_equal(res.ace[p, m], ace)
            np.testing.assert_array_equal(res.free(p, m), ce == 0)
            bnd = np.where((ce == 0) & (ace > 0), ace, 0)
            np.testing.assert_array_equal(res.boundary.slice_values(p, m, n), bnd)


def test_precision_is_chosen_from_the_error_bound() -> None:
    small = compute_cspace(
        *random_case(4, (32, 32), 1, 2, 1, 2, 3, False), mode="pad", method="fft"
    )
    large = compute_cspace(
        *random_case(2, (32, 32), 2, 5, 3, 2, 3000, False), mode="pad", method="fft"
    )
    assert small.dtypes == ("float32", "float32")
    assert large.dtypes[1] == "float64"


def test_valid_mode_equals_direct_inside_and_refuses_outside() -> None:
    scene, kern = random_case(5, (30, 34), 1, 4, 2, 3, 7, True)
    res = compute_cspace(scene, kern, mode="valid", keep_stacks=True)
    assert res.ce is not None
    c = kern.centre
    for m in range(4):
        ce, ace = direct(scene, kern, 0, m, "valid")
        np.testing.assert_array_equal(res.ce[0, m, c:-c, c:-c], ce[c:-c, c:-c])
        assert not res.free(0, m)[:c].any() and not res.free(0, m)[:, -c:].any()


def blocky_scene(border: bool) -> tuple[SceneBitmaps, RobotKernels]:
    grid = Grid((0.0, 0.0), 0.1, (60, 50))
    solids = [
        SceneSolid(Box((2.0, 2.0, 0.5), (1.0, 0.6, 1.0), 0.4), "movable"),
        SceneSolid(Box((4.2, 3.4, 0.5), (0.3, 1.6, 1.0), -0.2)),
    ]
    scene = rasterise_scene(solids, grid, border=border)
    robot = [
        Box((0.0, 0.0, 0.5), (0.9, 0.3, 1.0)),
        Box((0.5, 0.2, 0.5), (0.3, 0.1, 1.0), grasp_faces=("-y",)),
        Box((0.5, -0.2, 0.5), (0.3, 0.1, 1.0), grasp_faces=("+y",)),
    ]
    return scene, robot_kernels(robot, 0.1, orientations(12))


def test_border_mode_circular_equals_zero_padding_on_the_free_set_and_boundary() -> None:
    scene, kern = blocky_scene(border=True)
    res = compute_cspace(scene, kern, keep_stacks=True)
    assert res.mode == "border" and res.ace is not None
    for m in range(12):
        ce, ace = direct(scene, kern, 0, m, "border")
        free = ce == 0
        np.testing.assert_array_equal(res.free(0, m), free)
        np.testing.assert_array_equal(res.ace[0, m][free], ace[free])
    assert len(res.boundary) > 0


def test_the_robot_may_not_leave_the_grid() -> None:
    scene, kern = blocky_scene(border=True)
    res = compute_cspace(scene, kern)
    c = 5  # the robot reaches 0.45 m = 4.5 cells from its origin
    for m in range(12):
        f = res.free(0, m)
        assert not f[:1].any() and not f[-1:].any() and not f[:, :1].any()
        assert f[c:-c, c:-c].any()


def test_bad_input_is_refused_with_a_clear_error() -> None:
    scene, kern = blocky_scene(border=True)
    with pytest.raises(ValueError, match="n_theta"):
        orientations(0)
    with pytest.raises(ValueError, match="n_theta"):
        orientations(10**6)
    with pytest.raises(ValueError, match="resolution_m"):
        robot_kernels([Box((0, 0, 0.5), (0.1, 0.1, 1.0))], 0.2, orientations(4))
    with pytest.raises(ValueError, match="parts"):
        robot_kernels([], 0.1, orientations(4))
    with pytest.raises(ValueError, match="mode"):
        compute_cspace(scene, kern, mode="wrap")
    tiny = rasterise_scene([], Grid((0.0, 0.0), 0.1, (6, 6)))
    with pytest.raises(ValueError, match="larger than the floor"):
        compute_cspace(tiny, kern)
    other = robot_kernels([Box((0, 0, 0.5), (0.9, 0.3, 1.0))], 0.05, orientations(4))
    with pytest.raises(ValueError, match="resolution"):
        compute_cspace(scene, other)


def test_memory_is_checked_before_allocating() -> None:
    scene, kern = blocky_scene(border=True)
    with pytest.raises(ValueError, match="GB"):
        compute_cspace(scene, kern, keep_stacks=True, max_bytes=1e5)
    with pytest.raises(ValueError, match="GB"):
        robot_kernels([Box((0, 0, 0.5), (0.9, 0.3, 1.0))], 0.001, orientations(256), max_bytes=1e8)
    with pytest.raises(ValueError, match="GB"):
        rasterise_scene([], Grid((0.0, 0.0), 0.001, (200_000, 200_000)))


def test_single_precision_failure_falls_back_to_double(monkeypatch) -> None:
    import planners.cspace as cspace_module

    scene, kern = random_case(6, (32, 32), 1, 4, 1, 3, 2_000_000, True)
    monkeypatch.setattr(cspace_module, "_choose_dtype", lambda bound: np.float32)
    res = compute_cspace(scene, kern, mode="pad", keep_stacks=True)
    assert res.dtypes == ("float64", "float64")
    assert res.ace is not None
    for m in range(4):
        _, ace = direct(scene, kern, 0, m, "pad")
        np.testing.assert_array_equal(res.ace[0, m], ace)


def test_threaded_chunks_give_identical_results() -> None:
    scene, kern = blocky_scene(border=True)
    one = compute_cspace(scene, kern, workers=1, chunk=1, method="fft")
    for _ in range(3):
        two = compute_cspace(scene, kern, workers=2, chunk=1, method="fft")
        np.testing.assert_array_equal(one.free_bits, two.free_bits)
        for name in ("p", "m", "i", "j", "ace"):
            np.testing.assert_array_equal(getattr(one.boundary, name), getattr(two.boundary, name))
