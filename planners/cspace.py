"""C-space of a robot by FFT correlation (thesis algorithm 4.5 inside the loops of 4.3 / 4.4).

For every spread p, orientation m and band b the robot bitmap ``A*_{p,m,b}`` (K x K, origin
at the kernel's centre cell c) is correlated with the scene bitmaps of that band:

    CE(p, m, q)  = Σ_b Σ_a A*_{p,m,b}[a] · E_b[q + a - c]
    ACE(p, m, q) = Σ_b Σ_a A*_{p,m,b}[a] · AE_b[q + a - c]

(``occ`` is the robot's occupancy, 1 on every robot cell: CE counts overlapping cells, so
``CE = 0`` exactly when the weighted ∫A·E of the thesis is 0; ACE uses the weighted A* with
``V_A`` on FA). A pose is free iff free in every band, so the bands' products are summed in
the Fourier domain and one inverse transform per (p, m) gives CE (another gives ACE).

The scene spectra are computed once per band and reused for every kernel; the kernels'
spectra are pruned transforms (a real FFT of the K rows, then a complex FFT of the columns).
Results are rounded to integers and equal direct correlation exactly: single precision is
used while ``8 ε · ‖A‖₁ · max|S|`` (eight times the unit round-off times the largest value
possible) stays below a half — the round-off measured is about ``4 ε · max`` — and every
result is checked after rounding: a residual above a quarter reruns in double precision.

Borders (``mode``):

* ``"border"`` — the thesis's way: the scene carries a one-cell obstacle border (set by
  ``rasterise_scene``) and the correlation is circular. When the robot's cells (the union
  over bands) are 8-connected this is exactly the zero-padded correlation on every pose: a
  robot that reaches outside the grid has a cell on the border ring.
* ``"pad"`` — the outside of the grid is an obstacle (padded with ones): exact linear
  correlation for any robot.
* ``"valid"`` — only poses whose whole K x K kernel lies inside the grid are evaluated; the
  others are reported as not free. For local windows cut out of a larger scene.
"""

from __future__ import annotations

import math
import os
import sys
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy.fft as sfft
from numpy.typing import NDArray
from scipy import ndimage

from planners.fft_boundary import TapsAce, boundary_by_fft
from planners.fft_boundary import work_bytes as taps_work_bytes
from planners.raster import BoolArray, Grid, IntArray, RobotKernels, SceneBitmaps

MODES = ("border", "pad", "valid")
#: Unit round-off of float32 / float64.
_EPS = {np.float32: 2.0**-24, np.float64: 2.0**-53}
#: Default memory limit for the stacks and spectra (bytes).
MAX_BYTES = 2e9


class _Inexact(Exception):
    """Raised inside the computation when a rounding residual exceeds a quarter."""


@dataclass(frozen=True, eq=False)
class GraspBoundary:
    """The grasp boundary ``CE = 0 ∧ ACE > 0`` as sparse cells (thesis eq. 4.22).

    p, m, i, j : (n,) int32 spread, orientation and cell indices; values : (n,) int64 ACE
    values, or a ``fft_boundary.TapsAce`` that computes them when first asked. ``ace`` is
    the (n,) int64 values either way; ``top`` the cells a relative threshold keeps.
    """

    p: NDArray[np.int32]
    m: NDArray[np.int32]
    i: NDArray[np.int32]
    j: NDArray[np.int32]
    values: IntArray | TapsAce

    @property
    def ace(self) -> IntArray:
        """(n,) int64 ACE of every cell."""
        v = self.values
        return v.all() if isinstance(v, TapsAce) else v

    def __len__(self) -> int:
        return int(self.p.size)

    def top(self, relative: float) -> tuple[NDArray[np.intp], IntArray]:
        """Cells (ascending indices into the boundary) and their ACE: at least every cell
        whose ACE is ``>= max(1, ceil(relative · max ACE))`` and a cell of the maximum (all
        cells when the values are known), so the maximum and the cells above a threshold
        read from them are those of ``ace``."""
        v = self.values
        if isinstance(v, TapsAce):
            return v.top(relative)
        return np.arange(v.size), v

    def slice_values(self, p: int, m: int, shape: tuple[int, int]) -> IntArray:
        """(nx, ny) int64 ACE on the boundary of slice (p, m), 0 elsewhere."""
        out = np.zeros(shape, dtype=np.int64)
        sel = (self.p == p) & (self.m == m)
        out[self.i[sel], self.j[sel]] = self.ace[sel]
        return out


@dataclass(frozen=True, eq=False)
class CSpaceResult:
    """The C-space of a robot on a grid.

    grid : the grid of configurations (a pose "at cell (i, j)" has its origin at that centre).
    thetas_rad : (M,); spreads_m : (P,).
    mode : how borders were handled (see the module docstring).
    free_bits : (P, M, nx, ceil(ny / 8)) uint8, ``np.packbits`` of ``CE == 0`` along y.
    boundary : the grasp boundary cells and their ACE values.
    ce, ace : (P, M, nx, ny) int64 full stacks, only when asked for (``keep_stacks``).
    dtypes : the floating types used for CE and ACE.
    """

    grid: Grid
    thetas_rad: NDArray[np.float64]
    spreads_m: NDArray[np.float64]
    mode: str
    free_bits: NDArray[np.uint8]
    boundary: GraspBoundary
    ce: IntArray | None
    ace: IntArray | None
    dtypes: tuple[str, str]

    def free(self, p: int = 0, m: int = 0) -> BoolArray:
        """(nx, ny) bool free configurations of spread p, orientation m."""
        ny = self.grid.shape[1]
        return np.unpackbits(self.free_bits[p, m], axis=-1, count=ny).astype(bool)


def _fft_len(n: int) -> int:
    return int(sfft.next_fast_len(int(n), real=True))


def stack_bytes(kernels: RobotKernels, grid: Grid, keep_stacks: bool) -> float:
    """Bytes of what ``compute_cspace`` keeps: packed free stack, plus int64 stacks if kept."""
    p, m = kernels.occupancy.shape[:2]
    nx, ny = grid.shape
    total = p * m * nx * math.ceil(ny / 8)
    if keep_stacks:
        total += 2 * 8 * p * m * nx * ny
    return float(total)


def _kernel_spectra(
    a: NDArray[np.floating], fft_shape: tuple[int, int], workers: int
) -> NDArray[np.complexfloating]:
    """Spectra of K x K kernels (..., K, K) zero-padded to fft_shape, pruned transform."""
    rows = sfft.rfft(a, n=fft_shape[1], axis=-1, workers=workers)
    return sfft.fft(rows, n=fft_shape[0], axis=-2, workers=workers)


def resolve_mode(scene: SceneBitmaps, kernels: RobotKernels, mode: str | None) -> str:
    """The border handling to use: ``mode`` if given, else "border" when the scene has an
    obstacle border and the robot is 8-connected, else "pad"."""
    if mode is not None:
        if mode not in MODES:
            raise ValueError(f"mode must be one of {MODES}, got {mode!r}")
        if mode == "border" and not kernels.union_connected():
            raise ValueError("mode='border' needs an 8-connected robot bitmap; use 'pad'")
        if mode == "border" and not _has_border(scene):
            raise ValueError(
                "mode='border' needs a scene with a one-cell obstacle border "
                "(rasterise_scene(..., border=True)); use 'pad'"
            )
        return mode
    return "border" if _has_border(scene) and kernels.union_connected() else "pad"


def _has_border(scene: SceneBitmaps) -> bool:
    """Whether every cell of the grid's outer ring is an obstacle in some band."""
    e: BoolArray = np.asarray(scene.e.any(axis=0), dtype=bool)
    return bool(e[0, :].all() and e[-1, :].all() and e[:, 0].all() and e[:, -1].all())


METHODS = ("auto", "fft", "sets", "fft-taps")


def compute_cspace(
    scene: SceneBitmaps,
    kernels: RobotKernels,
    *,
    mode: str | None = None,
    keep_stacks: bool = False,
    with_ace: bool = True,
    workers: int | None = None,
    max_bytes: float = MAX_BYTES,
    chunk: int | None = None,
    method: str = "auto",
    runs: tuple[NDArray[np.int32], NDArray[np.int64]] | None = None,
) -> CSpaceResult:
    """CE and ACE for every spread and orientation of ``kernels`` on ``scene``.

    scene : E*, AE* per band (``rasterise_scene``); kernels : A* per (p, m, band), same
        bands and resolution as the scene.
    keep_stacks : also return the full CE and ACE stacks (P, M, nx, ny) int64.
    with_ace : compute ACE and the grasp boundary (False: only the free stack, for a pure
        collision test).
    workers : threads (default: every core; one for method "fft-taps", whose transforms are
        too small for threads to save more than they cost).
    max_bytes : refuse (ValueError) before allocating if the kept stacks and the working
        spectra would exceed this many bytes.
    method : "fft" (the thesis's correlation by FFT), "sets" (exact bit sets,
        ``planners.bitset_cspace``: the free stack, and with ACE the grasp boundary with its
        exact values; no stacks), "fft-taps" (``planners.fft_boundary``: the free stack by
        one 0/1 FFT correlation, the grasp boundary from it and ACE by integer taps; with
        ACE, no stacks, modes "border" and "valid"), or "auto" ("sets" for a free stack
        alone, and with ACE once numba is loaded in the process; else "fft-taps" where it
        applies and the boundary is small enough for its taps (``TAPS_PAIRS_PER_CELL``),
        else "fft"). All give the same free stack and boundary, bit for bit, in
        every mode they accept.
    runs : ``bitset_cspace.kernel_runs`` of the kernels' occupancy, if already known.
    Returns a ``CSpaceResult`` with the packed free stack and the grasp boundary.
    """
    grid = scene.grid
    if method not in METHODS:
        raise ValueError(f"method must be one of {METHODS}, got {method!r}")
    if len(scene.bands) != len(kernels.bands):
        raise ValueError("scene and kernels have different bands")
    if abs(grid.resolution_m - kernels.resolution_m) > 1e-12 * grid.resolution_m:
        raise ValueError(
            f"resolution mismatch: scene {grid.resolution_m} m, kernels {kernels.resolution_m} m"
        )
    mode = resolve_mode(scene, kernels, mode)
    check_fits(scene, kernels, mode)
    taps_workers = workers or 1
    workers = workers or (len(os.sched_getaffinity(0)) or 1)
    if method == "sets" and keep_stacks:
        raise ValueError("method='sets' keeps no CE / ACE stacks: keep_stacks must be False")
    if method == "sets" or (method == "auto" and _sets_preferred(with_ace, keep_stacks)):
        return _sets_cspace(scene, kernels, mode, workers, max_bytes, runs, with_ace)
    if method == "fft-taps" and (keep_stacks or not with_ace or mode == "pad"):
        raise ValueError(
            "method='fft-taps' computes the grasp boundary (with_ace=True) without stacks "
            f"(keep_stacks=False) in modes 'border' and 'valid'; got mode {mode!r}"
        )
    if method == "fft-taps" or (
        method == "auto" and with_ace and not keep_stacks and mode != "pad"
    ):
        taps = _taps_cspace(scene, kernels, mode, taps_workers, max_bytes, method == "auto")
        if taps is not None:
            return taps
    fft_shape = _fft_shape(scene, kernels, mode)
    dts = _precisions(scene, kernels, with_ace)
    for attempt in (0, 1):
        dt_ce, dt_ace = dts if attempt == 0 else (np.float64, np.float64 if with_ace else None)
        out = _fft_cspace(
            scene, kernels, mode, fft_shape, dt_ce, dt_ace, keep_stacks, workers, max_bytes, chunk
        )
        if out is not None:
            return out
        if dt_ce is np.float64 and dt_ace in (np.float64, None):
            break
    raise RuntimeError("FFT round-off exceeded a quarter even in double precision")


def check_fits(scene: SceneBitmaps, kernels: RobotKernels, mode: str) -> None:
    """ValueError when no pose of the robot can be free on this grid, or the grid is too
    small for mode "valid"."""
    nb, nx, ny = scene.e.shape
    K = kernels.size
    occ = kernels.occupancy  # (P, M, nb, K, K): the rows and columns any band uses
    if kernels.half_turn:  # a half turn keeps a slice's spans: the drawn half tells
        occ = occ[:, : occ.shape[1] // 2]
    union = np.logical_or.reduce(occ, axis=2)  # (P, M, K, K) (then contiguous reductions)
    rows: BoolArray = np.asarray(union.any(axis=3), dtype=bool)  # (P, M, K)
    cols: BoolArray = np.asarray(union.any(axis=2), dtype=bool)
    idx = np.arange(K)
    span_x = np.where(rows, idx, -1).max(axis=2) - np.where(rows, idx, K).min(axis=2) + 1
    span_y = np.where(cols, idx, -1).max(axis=2) - np.where(cols, idx, K).min(axis=2) + 1
    room = 0 if mode == "pad" else 2
    if not np.any((span_x <= nx - room) & (span_y <= ny - room)):
        raise ValueError(
            f"the robot (at least {int(span_x.min())} x {int(span_y.min())} cells) is larger "
            f"than the floor ({nx} x {ny} cells): no configuration can be free"
        )
    if mode == "valid" and (nx < K or ny < K):
        raise ValueError(f"mode='valid' needs a grid of at least {K} x {K} cells")


def _sets_preferred(with_ace: bool, keep_stacks: bool) -> bool:
    """Method "auto": the bit sets for the free stack alone; with ACE too once numba is
    loaded in the process (loading it costs about as much CPU as the FFT C-space of a
    grasp window, which the bit sets compute some times faster)."""
    if keep_stacks:
        return False
    return not with_ace or "numba" in sys.modules


def _sets_cspace(
    scene: SceneBitmaps,
    kernels: RobotKernels,
    mode: str,
    workers: int,
    max_bytes: float,
    runs: tuple[NDArray[np.int32], NDArray[np.int64]] | None,
    with_ace: bool = False,
) -> CSpaceResult:
    """The free stack by exact bit sets (``planners.bitset_cspace``), and with ACE the
    grasp boundary with its exact values."""
    from planners.bitset_cspace import free_bits_by_sets, work_bytes

    nb, nx, ny = scene.e.shape
    c = kernels.centre
    P, M = kernels.occupancy.shape[:2]
    need = stack_bytes(kernels, scene.grid, False) + work_bytes(nb, nx, ny, c, P * M)
    if with_ace:  # a second occupied stack, the prefix sums and the weights
        need += work_bytes(nb, nx, ny, c, P * M) + 8 * (
            nb * (nx + 2 * c) * (ny + 2 * c + 1) + P * M * nb * (2 * c + 1) ** 2
        )
    if need > max_bytes:
        raise ValueError(
            f"the C-space needs {need / 1e9:.2f} GB (> max_bytes={max_bytes / 1e9:.2f} GB) for "
            f"{P} spreads x {M} orientations on {nx} x {ny} cells; use a coarser grid or fewer "
            "orientations"
        )
    if with_ace:
        return _sets_boundary(scene, kernels, mode, workers)
    # CE = 0 iff no robot cell (weight 1 or V_A) lies on an obstacle cell: a 0/1 question
    robot = kernels.occupancy | kernels.fa
    free_bits = free_bits_by_sets(
        scene.e != 0,
        robot,
        c,
        outside=1 if mode == "pad" else 0,
        runs=runs,
        workers=workers,
    )
    if mode == "valid":  # poses whose kernel leaves the grid are not evaluated: not free
        inside = np.zeros((nx, ny), dtype=bool)
        inside[c : nx - c, c : ny - c] = True
        free_bits &= np.packbits(inside, axis=-1)
    none = np.zeros(0, np.int32)
    empty = GraspBoundary(none, none, none, none, np.zeros(0, np.int64))
    return _sets_result(scene, kernels, mode, free_bits, empty, "none")


#: Method "auto" takes the taps while they read at most this many prefix sums per cell of
#: the transforms of the FFT's ACE (one per kernel): a few thousand boundary cells (a grasp
#: window) favour the taps, a whole scene's hundreds of thousands the weighted FFT.
TAPS_PAIRS_PER_CELL = 4.0


def _taps_cspace(
    scene: SceneBitmaps,
    kernels: RobotKernels,
    mode: str,
    workers: int,
    max_bytes: float,
    bounded: bool = False,
) -> CSpaceResult | None:
    """Free stack and grasp boundary by one 0/1 FFT correlation and integer taps
    (``fft_boundary.boundary_by_fft``); with ``bounded``, None when the boundary is too
    large for the taps to beat the weighted FFT (``TAPS_PAIRS_PER_CELL``)."""
    nb, nx, ny = scene.e.shape
    c = kernels.centre
    window = (c, nx - c, c, ny - c) if mode == "valid" else (0, nx, 0, ny)
    P, M = kernels.occupancy.shape[:2]
    need = stack_bytes(kernels, scene.grid, False) + taps_work_bytes(
        nb, (nx, ny), window, c, P, M, workers
    )
    if need > max_bytes:
        raise ValueError(
            f"the C-space needs {need / 1e9:.2f} GB (> max_bytes={max_bytes / 1e9:.2f} GB) for "
            f"{P} spreads x {M} orientations on {nx} x {ny} cells; use a coarser grid or fewer "
            "orientations"
        )
    L1, L2 = _fft_shape(scene, kernels, mode)
    out = boundary_by_fft(
        scene.e != 0,
        scene.ae,
        kernels.occupancy,
        kernels.fa,
        kernels.v_grasp,
        c,
        kernels.thetas_rad,
        levels=kernels.fa_levels,
        window=window,
        workers=workers,
        max_pairs=TAPS_PAIRS_PER_CELL * P * M * L1 * L2 if bounded else None,
        half_turn=kernels.half_turn,
        lazy_ace=True,
    )
    if out is None:
        return None
    free_bits, (p, m, i, j), ace, dtype = out
    return _sets_result(
        scene, kernels, mode, free_bits, GraspBoundary(p, m, i, j, ace), (dtype, "int64")
    )


def _sets_result(
    scene: SceneBitmaps,
    kernels: RobotKernels,
    mode: str,
    free_bits: NDArray[np.uint8],
    boundary: GraspBoundary,
    ace_dtype: str | tuple[str, str],
) -> CSpaceResult:
    """A ``CSpaceResult`` without CE / ACE stacks: of the bit sets (``ace_dtype`` the ACE
    values' dtype) or of another method (``ace_dtype`` its (CE, ACE) dtypes)."""
    dtypes = ace_dtype if isinstance(ace_dtype, tuple) else ("sets", ace_dtype)
    return CSpaceResult(
        scene.grid,
        kernels.thetas_rad,
        kernels.spreads_m,
        mode,
        free_bits,
        boundary,
        None,
        None,
        dtypes,
    )


def _sets_boundary(
    scene: SceneBitmaps, kernels: RobotKernels, mode: str, workers: int
) -> CSpaceResult:
    """Free stack and grasp boundary by bit sets and integer taps
    (``bitset_cspace.boundary_by_sets``)."""
    from planners.bitset_cspace import boundary_by_sets

    nb, nx, ny = scene.e.shape
    c = kernels.centre
    window = (c, nx - c, c, ny - c) if mode == "valid" else None
    free_bits, (p, m, i, j), ace = boundary_by_sets(
        scene.e != 0,
        scene.ae,
        kernels.occupancy,
        kernels.fa,
        kernels.v_grasp,
        c,
        levels=kernels.fa_levels,
        outside=1 if mode == "pad" else 0,
        window=window,
        workers=workers,
    )
    return _sets_result(scene, kernels, mode, free_bits, GraspBoundary(p, m, i, j, ace), "int64")


def _fft_shape(scene: SceneBitmaps, kernels: RobotKernels, mode: str) -> tuple[int, int]:
    """The transform size: the grid (circular modes) or the grid plus the kernel's
    half-width (mode "pad"), at least the kernel, rounded up to a fast length."""
    nx, ny = scene.e.shape[1:]
    c, K = kernels.centre, kernels.size
    if mode == "pad":
        return (_fft_len(max(nx + c, K)), _fft_len(max(ny + c, K)))
    return (_fft_len(max(nx, K)), _fft_len(max(ny, K)))


def _precisions(scene: SceneBitmaps, kernels: RobotKernels, with_ace: bool) -> tuple[Any, Any]:
    """The floating types of CE and ACE (None without ACE).

    |result| <= ||A||_1 max|S| bounds every value; FFT round-off stays near 4 ε max|result|
    (measured), so single precision is used while 8 ε ||A||_1 max|S| < 1/2, and every
    result is checked after rounding (residual < 1/4, else double precision).
    """
    a_l1 = kernels.l1_bound()
    e_max = 1.0
    ae_max = float(max(1, int(scene.ae.max()) if scene.ae.size else 1))
    return (_choose_dtype(a_l1 * e_max), _choose_dtype(a_l1 * ae_max) if with_ace else None)


def _choose_dtype(bound: float) -> Any:
    """float32 while 8 ε32 · bound < 1/2 (bound: the largest possible |value|), else float64."""
    return np.float32 if 8.0 * _EPS[np.float32] * bound < 0.5 else np.float64


_COMPLEX: dict[Any, Any] = {np.float32: np.complex64, np.float64: np.complex128}


@dataclass(frozen=True)
class _FFTSetup:
    """What every chunk of orientations of one FFT C-space shares.

    fft_shape : (L1, L2) transform size; dt_ce, dt_ace : precisions (dt_ace None: no ACE);
    dt_k : precision of the kernels' spectra; hats, ph_hats : the scene spectra per key
    ("ce", "ace"), and the same times the phase of the half-turn (``ph_hats`` empty when
    the orientations are not symmetric); shared : (M, nb) bands whose bitmap is the same
    for every spread; sym : the second half of the orientations is the point reflection of
    the first; window : the poses evaluated (slices in x and y).
    """

    fft_shape: tuple[int, int]
    dt_ce: Any
    dt_ace: Any
    dt_k: Any
    hats: dict[str, NDArray[Any]]
    ph_hats: dict[str, NDArray[Any]]
    shared: BoolArray
    sym: bool
    window: tuple[slice, slice]


def _chunk_size(
    scene: SceneBitmaps,
    kernels: RobotKernels,
    fft_shape: tuple[int, int],
    dts: tuple[Any, Any, Any],
    keep_stacks: bool,
    workers: int,
    max_bytes: float,
    chunk: int | None,
) -> int:
    """Orientations per chunk, and the ValueError when the memory needed exceeds max_bytes."""
    dt_ce, dt_a, dt_k = dts
    nb, nx, ny = scene.e.shape
    P, M = kernels.occupancy.shape[:2]
    L1, L2 = fft_shape
    L2h = L2 // 2 + 1
    csize = {t: np.dtype(_COMPLEX[t]).itemsize for t in _COMPLEX}
    per_kernel = nb * L1 * L2h * csize[dt_k] + 2 * L1 * L2h * (csize[dt_ce] + csize[dt_a])
    per_kernel += 3 * L1 * L2 * 8
    scene_bytes = 2 * nb * L1 * L2h * (csize[dt_ce] + csize[dt_a]) + 2 * nb * L1 * L2 * 8
    kept = stack_bytes(kernels, scene.grid, keep_stacks)
    n_base = M // 2 if M % 2 == 0 and M > 1 else M
    if chunk is None:
        # small chunks keep the working spectra in cache: 4 orientations of 256 x 129 complex
        # numbers are 1 MB (measured: 2x less CPU than chunks of 32)
        by_memory = int(1.5e8 // max(per_kernel * P * max(workers, 1), 1))
        by_cache = max(1, int(4 * 256 * 129 // max(L1 * L2h * P, 1)))
        chunk = int(max(1, min(by_cache, by_memory, math.ceil(n_base / max(workers, 1)))))
    need = kept + scene_bytes + chunk * P * per_kernel
    if need > max_bytes:
        raise ValueError(
            f"the C-space needs {need / 1e9:.2f} GB (> max_bytes={max_bytes / 1e9:.2f} GB) for "
            f"{P} spreads x {M} orientations on {nx} x {ny} cells; use a coarser grid, fewer "
            "orientations or keep_stacks=False"
        )
    return chunk


def _scene_spectra(
    scene: SceneBitmaps,
    mode: str,
    centre: int,
    fft_shape: tuple[int, int],
    dt_ce: Any,
    dt_ace: Any,
    workers: int,
) -> dict[str, NDArray[Any]]:
    """The scene's spectra per band ("ce" of E*, "ace" of AE* when dt_ace is given).

    The scene is rolled by the kernel centre c so that the kernels' spectra can be taken
    with the origin cell at index c (no wrap of the kernel needed); mode "pad" pads with 1.
    """
    nb, nx, ny = scene.e.shape
    L1, L2 = fft_shape
    pad_value = 1.0 if mode == "pad" else 0.0

    def spectrum(img: NDArray[Any], dt: Any) -> NDArray[Any]:
        big: NDArray[Any] = np.full((nb, L1, L2), pad_value, dtype=dt)
        big[:, :nx, :ny] = img
        big = np.roll(big, (centre, centre), axis=(1, 2))
        return sfft.rfft2(big, axes=(1, 2), workers=workers)

    hats = {"ce": spectrum(scene.e, dt_ce)}
    if dt_ace is not None:
        hats["ace"] = spectrum(scene.ae, dt_ace)
    return hats


def _shared_bands(kernels: RobotKernels) -> BoolArray:
    """(M, nb) bool: bands whose bitmap does not depend on the spread (one spectrum
    serves every spread)."""
    occ, fa = kernels.occupancy, kernels.fa
    P, M, nb = occ.shape[:3]
    shared = np.ones((M, nb), dtype=bool)
    for p in range(1, P):
        shared &= np.all(occ[p] == occ[0], axis=(2, 3))
        shared &= np.all(fa[p] == fa[0], axis=(2, 3))
    return shared


def _half_turn_symmetric(kernels: RobotKernels) -> bool:
    """True when orientation m + M/2 is θ_m + π and its bitmaps are the point reflection of
    those of m about the origin cell (then its spectrum is a phase times the conjugate)."""
    M = kernels.occupancy.shape[1]
    half = M // 2
    if not (M % 2 == 0 and M > 1):
        return False
    dth = kernels.thetas_rad[half:] - kernels.thetas_rad[:half] - math.pi
    if not np.allclose(np.angle(np.exp(1j * dth)), 0.0, atol=1e-9):
        return False
    if kernels.half_turn:  # drawn so
        return True
    occ, fa = kernels.occupancy, kernels.fa
    return bool(
        np.array_equal(occ[:, half:], occ[:, :half, :, ::-1, ::-1])
        and np.array_equal(fa[:, half:], fa[:, :half, :, ::-1, ::-1])
    )


def _half_turn_spectra(
    hats: dict[str, NDArray[Any]], centre: int, fft_shape: tuple[int, int]
) -> dict[str, NDArray[Any]]:
    """The scene spectra times conj(phase) of the half-turn: θ + π is the point reflection
    of θ about the origin cell, its spectrum exp(-2πi k·2c/L) · conj(spectrum of θ)."""
    L1, L2 = fft_shape
    k1 = sfft.fftfreq(L1, d=1.0 / L1)[:, None]
    k2 = np.arange(L2 // 2 + 1)[None, :]
    c2 = 2 * centre
    phase = np.exp(2j * np.pi * (k1 * c2 / L1 + k2 * c2 / L2))  # conj(phase)
    return {key: (hat * phase).astype(hat.dtype) for key, hat in hats.items()}


def _fft_setup(
    scene: SceneBitmaps,
    kernels: RobotKernels,
    mode: str,
    fft_shape: tuple[int, int],
    dt_ce: Any,
    dt_ace: Any,
    workers: int,
) -> _FFTSetup:
    """Scene spectra, shared bands, symmetry and window of one FFT C-space."""
    nx, ny = scene.e.shape[1:]
    c = kernels.centre
    dt_a = dt_ace if dt_ace is not None else dt_ce
    dt_k = np.float64 if np.float64 in (dt_ce, dt_a) else np.float32
    hats = _scene_spectra(scene, mode, c, fft_shape, dt_ce, dt_ace, workers)
    sym = _half_turn_symmetric(kernels)
    ph_hats = _half_turn_spectra(hats, c, fft_shape) if sym else {}
    window = (
        (slice(c, nx - c), slice(c, ny - c)) if mode == "valid" else (slice(0, nx), slice(0, ny))
    )
    return _FFTSetup(
        fft_shape, dt_ce, dt_ace, dt_k, hats, ph_hats, _shared_bands(kernels), sym, window
    )


def _chunk_products(
    kernels: RobotKernels, setup: _FFTSetup, ms: list[int], fw: int
) -> dict[str, NDArray[Any]]:
    """The band-summed products of the chunk's kernel spectra with the scene spectra.

    X(m) = Σ_b conj(K_b) · S_b (keys "ce", "ace") and, with the half-turn symmetry,
    X(m + M/2) = Σ_b K_b · (conj(phase) · S_b) (keys "ce2", "ace2"); each (P, nm, L1, L2h).
    """
    occ_all = kernels.occupancy
    P, _, nb = occ_all.shape[:3]
    nm = len(ms)
    shared = setup.shared
    # the distinct kernels of this chunk: (p, m, b), p = 0 for shared bands
    todo = [(p, m, b) for m in ms for b in range(nb) for p in ((0,) if shared[m, b] else range(P))]
    where = {key: n for n, key in enumerate(todo)}
    wts = np.zeros((len(todo), kernels.size, kernels.size), dtype=setup.dt_k)
    for n, (p, m, b) in enumerate(todo):
        wts[n] = kernels.band_weights(p, m, b, setup.dt_k)
    spec = _kernel_spectra(wts, setup.fft_shape, fw)
    del wts
    gather = np.array(
        [
            [[where[(0 if shared[m, b] else p, m, b)] for b in range(nb)] for m in ms]
            for p in range(P)
        ]
    )  # (P, nm, nb) indices into spec
    outs: dict[str, NDArray[Any]] = {}
    simple = P == 1 and len(todo) == nm * nb  # spec rows are (m, b) in order
    for b in range(nb):
        kb = spec[b::nb][None] if simple else spec[gather[:, :, b]]
        kc = np.conj(kb)
        for key in setup.hats:
            cd = _COMPLEX[setup.dt_ce if key == "ce" else setup.dt_ace]
            for name, factor, scene_hat in (
                (key, kc, setup.hats[key]),
                (key + "2", kb, setup.ph_hats.get(key)),
            ):
                if scene_hat is None:
                    continue
                f = factor.astype(cd, copy=False)
                if b == 0:
                    outs[name] = f * scene_hat[b]
                else:
                    outs[name] += f * scene_hat[b]
        del kb, kc
    return outs


@dataclass
class _Collected:
    """What the chunks write: the packed free stack, the boundary parts, the full stacks."""

    free_bits: NDArray[np.uint8]
    parts: list[tuple[NDArray[Any], ...]]
    ce: IntArray | None
    ace: IntArray | None


def _rounded(values: NDArray[Any]) -> NDArray[Any]:
    """``np.rint(values)``; raises _Inexact when a residual exceeds a quarter."""
    r = np.rint(values)
    if np.abs(values - r).max(initial=0.0) > 0.25:
        raise _Inexact
    return r


def _collect_orientations(
    setup: _FFTSetup,
    products: dict[str, NDArray[Any]],
    mt: list[int],
    keys: tuple[str, str],
    shape: tuple[int, int],
    fw: int,
    into: _Collected,
) -> None:
    """Inverse transforms of one chunk's products for orientations ``mt``: free bits, the
    grasp boundary cells (``CE = 0 ∧ ACE > 0``) and, if kept, the rounded stacks."""
    nx, ny = shape
    wi, wj = setup.window
    with_ace = setup.dt_ace is not None
    ce = sfft.irfft2(products.pop(keys[0]), s=setup.fft_shape, workers=fw, overwrite_x=True)
    ce = ce[..., wi, wj]
    # the precision rule keeps |error| far below 1/2: the free test needs no rounding
    free_w = ce < 0.5
    mt_arr = np.asarray(mt)
    ace = None
    if with_ace:
        ace = sfft.irfft2(products.pop(keys[1]), s=setup.fft_shape, workers=fw, overwrite_x=True)
        ace = ace[..., wi, wj]
        bnd = ace > 0.5
        bnd &= free_w
        flat = np.flatnonzero(bnd)
        pp, mm, ii, jj = np.unravel_index(flat, bnd.shape)
        vals_r = _rounded(ace.reshape(-1)[flat])
        into.parts.append(  # one append per chunk: atomic across threads
            (
                np.full(1, mt[0], dtype=np.int32),  # sort key: first orientation
                pp.astype(np.int32),
                mt_arr[mm].astype(np.int32),
                (ii + wi.start).astype(np.int32),
                (jj + wj.start).astype(np.int32),
                vals_r.astype(np.int64),
            )
        )
    if wi.start == 0 and wj.start == 0 and wi.stop == nx and wj.stop == ny:
        into.free_bits[:, mt_arr] = np.packbits(free_w, axis=-1)
    else:
        free = np.zeros((*free_w.shape[:2], nx, ny), dtype=bool)
        free[..., wi, wj] = free_w
        into.free_bits[:, mt_arr] = np.packbits(free, axis=-1)
    if into.ce is not None:
        ce_r = _rounded(ce)
        ace_r = _rounded(ace) if ace is not None else None
        for n_m, m in enumerate(mt):
            into.ce[:, m][..., wi, wj] = ce_r[:, n_m].astype(np.int64)
            if ace_r is not None and into.ace is not None:
                into.ace[:, m][..., wi, wj] = ace_r[:, n_m].astype(np.int64)


def _boundary_of(parts: list[tuple[NDArray[Any], ...]], P: int, M: int) -> GraspBoundary:
    """The grasp boundary from the chunks' parts in (p, m, i, j) order (chunks finish in
    any order: sorting makes the result independent of the threads; the bit sets give the
    same order)."""
    parts = sorted(parts, key=lambda q: int(q[0][0]))
    empty = tuple(np.zeros(0, np.int32) for _ in range(4)) + (np.zeros(0, np.int64),)
    cat = [np.concatenate([q[k] for q in parts] + [empty[k - 1]]) for k in range(1, 6)]
    if P > 1:  # a chunk holds every spread of its orientations, each in (i, j) order
        order = np.argsort(cat[0].astype(np.int64) * M + cat[1], kind="stable")
        cat = [a[order] for a in cat]
    return GraspBoundary(cat[0], cat[1], cat[2], cat[3], cat[4])


def _fft_cspace(
    scene: SceneBitmaps,
    kernels: RobotKernels,
    mode: str,
    fft_shape: tuple[int, int],
    dt_ce: Any,
    dt_ace: Any,
    keep_stacks: bool,
    workers: int,
    max_bytes: float,
    chunk: int | None,
) -> CSpaceResult | None:
    """The C-space in the given precisions; None when the rounding check fails.

    Steps: chunk size and memory check, scene spectra (``_fft_setup``), then per chunk of
    orientations the kernel spectra and band-summed products (``_chunk_products``) and the
    inverse transforms (``_collect_orientations``); the chunks run in threads.
    """
    nb, nx, ny = scene.e.shape
    P, M = kernels.occupancy.shape[:2]
    dt_a = dt_ace if dt_ace is not None else dt_ce
    dt_k = np.float64 if np.float64 in (dt_ce, dt_a) else np.float32
    chunk = _chunk_size(
        scene, kernels, fft_shape, (dt_ce, dt_a, dt_k), keep_stacks, workers, max_bytes, chunk
    )
    setup = _fft_setup(scene, kernels, mode, fft_shape, dt_ce, dt_ace, workers)
    into = _Collected(
        np.zeros((P, M, nx, math.ceil(ny / 8)), dtype=np.uint8),
        [],
        np.zeros((P, M, nx, ny), dtype=np.int64) if keep_stacks else None,
        np.zeros((P, M, nx, ny), dtype=np.int64) if keep_stacks else None,
    )
    half = M // 2
    base = list(range(half)) if setup.sym else list(range(M))
    chunks = [base[k : k + chunk] for k in range(0, len(base), chunk)]
    threads = workers if len(chunks) > 1 else 1
    fw = 1 if threads > 1 else workers  # FFT threads inside a chunk

    def process(ms: list[int]) -> None:
        products = _chunk_products(kernels, setup, ms, fw)
        _collect_orientations(setup, products, ms, ("ce", "ace"), (nx, ny), fw, into)
        if setup.sym:
            mirrored = [m + half for m in ms]
            _collect_orientations(setup, products, mirrored, ("ce2", "ace2"), (nx, ny), fw, into)

    # Chunks of orientations run in threads (numpy and pocketfft release the GIL); each
    # writes its own orientations of the stacks.
    try:
        if threads > 1:
            with ThreadPoolExecutor(max_workers=threads) as pool:
                for f in [pool.submit(process, ms) for ms in chunks]:
                    f.result()
        else:
            for ms in chunks:
                process(ms)
    except _Inexact:
        return None
    return CSpaceResult(
        scene.grid,
        kernels.thetas_rad,
        kernels.spreads_m,
        mode,
        into.free_bits,
        _boundary_of(into.parts, P, M),
        into.ce,
        into.ace,
        (np.dtype(dt_ce).name, np.dtype(dt_a).name if dt_ace is not None else "none"),
    )


def correlate_direct(
    scene: NDArray[np.generic], kernel: NDArray[np.generic], mode: str = "border"
) -> IntArray:
    """Direct integer correlation ``Σ_a kernel[a] · scene[q + a - c]`` (scipy.ndimage).

    scene : (nx, ny) integer bitmap; kernel : (K, K) integer, K odd, origin at the centre.
    mode : "border"/"valid" pad with 0, "pad" pads with 1 (outside is an obstacle).
    Returns (nx, ny) int64. The reference the FFT results are tested against.
    """
    k = np.asarray(kernel, dtype=np.int64)
    if k.ndim != 2 or k.shape[0] != k.shape[1] or k.shape[0] % 2 == 0:
        raise ValueError(f"kernel must be square with an odd side, got {k.shape}")
    cval = 1 if mode == "pad" else 0
    return ndimage.correlate(np.asarray(scene, dtype=np.int64), k, mode="constant", cval=cval)
