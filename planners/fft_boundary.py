"""The grasp boundary ``CE = 0 ∧ ACE > 0`` from one 0/1 FFT correlation and integer taps.

Every weight of A* and AE* is non-negative, so (thesis eqs. 4.6, 4.22):

* ``CE = 0`` iff no robot cell (a cell of weight > 0) lies on an obstacle: one correlation of
  the 0/1 robot with the 0/1 obstacles, an integer count, computed by FFT and rounded;
* ``ACE > 0`` iff some robot cell lies on a cell with AE* > 0. ``rasterise_scene`` puts AE*
  only on obstacles and on their 8 neighbours, so a free pose touches AE* only where a
  neighbouring pose (3 x 3) meets an obstacle: the same correlation, one cell further out
  (when AE* is not of that form, a second 0/1 correlation against ``AE* > 0`` decides);
* ACE itself is needed on the boundary cells only: the kernels' taps on the row prefix sums
  of AE* (summation by parts along y, ``row_taps``), exact integer arithmetic.

The result is the same free stack and boundary, bit for bit, as ``compute_cspace`` by the
weighted FFT correlations (whose ACE runs in double precision) and by the bit sets, at a
fraction of the FFT's work: one single-precision correlation instead of a single and a
double one. The correlation takes the orientations' half-turn symmetry and the bands shared
by every spread as the FFT path does; its transforms run along the last axis only (the
kernels' and scene's spectra stored transposed, (L2 // 2 + 1, L1)), and the inverse
transform along y only for the rows the boundary needs. The transforms are as short as the
scenes' cells, the kernels' and the poses allow (``circular_length``): in a grasp window,
whose pallet lies in the middle of the grid, much shorter than the grid and the kernels
together. numpy and scipy only (no compiled code to load: the cold plan's way to the grasp
window).

The precision rule is the FFT path's (``cspace._choose_dtype``: single precision while
eight unit round-offs of the largest possible count stay below a half), and every value
computed is checked after rounding: a residual above a quarter reruns in double precision.
"""

from __future__ import annotations

import math
import threading
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import scipy.fft as sfft
from numpy.typing import NDArray

from planners.raster import BoolArray

#: Unit round-off of float32 / float64.
_EPS = {np.float32: 2.0**-24, np.float64: 2.0**-53}
_COMPLEX: dict[Any, Any] = {np.float32: np.complex64, np.float64: np.complex128}


def dilated(e: BoolArray, outside: int) -> BoolArray:
    """(nb, nx, ny) bool: the obstacles of each band and their 8 neighbours (outside the
    grid is ``outside``). e : (nb, nx, ny) bool obstacles; outside : 0 or 1."""
    nb, nx, ny = e.shape
    grown = np.full((nb, nx + 2, ny + 2), bool(outside))
    grown[:, 1:-1, 1:-1] = e
    near = np.zeros((nb, nx, ny), dtype=bool)
    for dx in range(3):
        for dy in range(3):
            near |= grown[:, dx : dx + nx, dy : dy + ny]
    return near


def touch_within_dilation(e: BoolArray, ae: NDArray[np.integer], outside: int) -> bool:
    """True when every cell with AE* > 0 is an obstacle of its band or next to one (8
    neighbours; outside the grid is ``outside``), as ``rasterise_scene`` makes AE*.

    e : (nb, nx, ny) bool obstacles; ae : (nb, nx, ny) AE*; outside : 0 or 1."""
    return not bool(((ae > 0) & ~dilated(e, outside)).any())


def kernel_weights(
    occupancy: BoolArray,
    fa: BoolArray,
    v_grasp: int,
    levels: tuple[tuple[int, BoolArray], ...] = (),
    dtype: Any = np.int64,
) -> NDArray[np.integer]:
    """A* as ``RobotKernels.band_weights``: 1 on the robot, ``v_grasp`` on FA and, where a
    level's mask is set, at least that level's weight. Arrays of any common shape; returns
    that shape, of ``dtype``."""
    w = np.asarray(occupancy, dtype=dtype)
    w = np.where(np.asarray(fa, dtype=bool), dtype(v_grasp), w)
    for v, mask in levels:
        w = np.where(np.asarray(mask, dtype=bool), np.maximum(w, dtype(v)), w)
    return w


#: Kernels per block in ``row_taps`` (small blocks keep the temporaries in cache).
_TAP_BLOCK = 8


def row_taps(
    occupancy: BoolArray,
    fa: BoolArray,
    v_grasp: int,
    levels: tuple[tuple[int, BoolArray], ...] = (),
    less_robot: bool = False,
) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """The weighted kernels A* as taps on row prefix sums (summation by parts along y).

    With ``Q[b, x, y]`` the sum of scene row x of band b before column y, a kernel row w
    gives ``Σ_y w[y] · S[x, q + y] = Σ_{y=0..K} (w[y-1] - w[y]) · Q[x, q + y]`` (w = 0 outside
    the row): one tap per change of weight along the row, integer and exact.

    occupancy, fa : (S, nb, K, K) bool robot and FA cells; v_grasp, levels : the weights
    (``kernel_weights``). Returns ``taps`` (T, 4) int64 rows (band, kernel row x, column y,
    coefficient), grouped by kernel in (band, x, y) order, and ``starts`` (S + 1,) int64:
    the taps of kernel s are ``taps[starts[s]:starts[s + 1]]``.

    The weight changes only where one of the masks (robot, FA, a level) does: those
    places, found a block of kernels at a time with one comparison per cell and mask, are
    weighed (``kernel_weights`` on the cells either side) and kept where the weight changes.

    less_robot : the taps of A* less the 0/1 robot (``occupancy | fa | masks``): the weight
    above 1, ``max(V_A, V) - 1`` on FA and ``V - 1`` on a level's other cells, 0 elsewhere
    (it changes only where FA or a level's mask does: only those masks are compared).
    """
    occ = np.asarray(occupancy, dtype=bool)
    S, nb, K, _ = occ.shape
    fa_b = np.asarray(fa, dtype=bool)
    masks = [(int(v), np.asarray(m, dtype=bool).reshape(occ.shape)) for v, m in levels]
    n0 = min(S, _TAP_BLOCK)
    padded = np.zeros((n0, nb, K, K + 2), dtype=bool)  # a cleared column on either side
    changed = np.empty((n0, nb, K, K + 1), dtype=bool)
    change = np.empty_like(changed)
    parts = [np.zeros((0, 4), np.int64)]
    counts = np.zeros(S, dtype=np.int64)
    for s0 in range(0, S, _TAP_BLOCK):
        s1 = min(S, s0 + _TAP_BLOCK)
        pad, any_change, one = padded[: s1 - s0], changed[: s1 - s0], change[: s1 - s0]
        any_change[...] = False
        for mask in ([] if less_robot else [occ]) + [fa_b] + [m for _, m in masks]:
            pad[..., 1:-1] = mask[s0:s1]
            np.not_equal(pad[..., 1:], pad[..., :-1], out=one)
            any_change |= one
        s, b, x, y = _nonzero(any_change)
        s += s0
        coef = _weights_in_rows(occ, fa_b, v_grasp, masks, s, b, x, y - 1, less_robot)
        coef -= _weights_in_rows(occ, fa_b, v_grasp, masks, s, b, x, y, less_robot)
        keep = coef != 0
        parts.append(np.stack([b[keep], x[keep], y[keep], coef[keep]], axis=1).astype(np.int64))
        counts[s0:s1] = np.bincount(s[keep] - s0, minlength=s1 - s0)
    starts = np.zeros(S + 1, dtype=np.int64)
    np.cumsum(counts, out=starts[1:])
    return np.concatenate(parts), starts


def _nonzero(mask: BoolArray) -> tuple[NDArray[np.intp], ...]:
    """``np.nonzero`` of a multi-dimensional mask (the same arrays, C order) by the flat
    indices: numpy's own walks the cells one multi-index at a time, some ten times slower."""
    return np.unravel_index(np.flatnonzero(mask), mask.shape)


def _weights_in_rows(
    occ: BoolArray,
    fa: BoolArray,
    v_grasp: int,
    levels: list[tuple[int, BoolArray]],
    s: NDArray[np.intp],
    b: NDArray[np.intp],
    x: NDArray[np.intp],
    y: NDArray[np.intp],
    less_robot: bool = False,
) -> NDArray[np.int64]:
    """(n,) int64 A* (``kernel_weights``) of kernels s, bands b at cells (x, y), less 1 on a
    robot cell with ``less_robot``; 0 for a column y outside the kernel."""
    K = occ.shape[-1]
    at = (s, b, x, np.clip(y, 0, K - 1))
    lv = tuple((v, m[at]) for v, m in levels)
    w = kernel_weights(occ[at], fa[at], v_grasp, lv)
    if less_robot:
        robot = occ[at] | fa[at]
        for _, m in lv:
            robot |= m
        w -= robot
    return np.where((y >= 0) & (y < K), w, 0)


def _kernel_taps(
    occ: BoolArray,
    fa: BoolArray,
    v_grasp: int,
    levels: tuple[tuple[int, BoolArray], ...],
    half_turn: bool,
    less_robot: bool = False,
) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """``row_taps`` of the (P, M, nb, K, K) stacks flattened to P * M kernels (kernel
    p * M + m); with ``half_turn`` (orientation m + M/2 the point reflection of m in every
    stack) the taps of the first M/2 orientations of each spread, reflected for the rest."""
    P, M, nb, K, _ = occ.shape
    if not (half_turn and M % 2 == 0 and M > 1):
        return row_taps(
            occ.reshape(P * M, nb, K, K),
            fa.reshape(P * M, nb, K, K),
            v_grasp,
            tuple((v, np.asarray(mask, bool).reshape(P * M, nb, K, K)) for v, mask in levels),
            less_robot,
        )
    half = M // 2
    parts, counts = [], []
    for p in range(P):
        lv = tuple((v, np.asarray(mask, bool).reshape(occ.shape)[p, :half]) for v, mask in levels)
        taps, starts = row_taps(occ[p, :half], fa[p, :half], v_grasp, lv, less_robot)
        parts += [taps, reflected_taps(taps, starts, K, nb)]
        counts += [np.diff(starts)] * 2
    starts = np.zeros(P * M + 1, dtype=np.int64)
    np.cumsum(np.concatenate(counts), out=starts[1:])
    return np.concatenate(parts), starts


def reflected_taps(
    taps: NDArray[np.int64], starts: NDArray[np.int64], size: int, nb: int
) -> NDArray[np.int64]:
    """The ``row_taps`` of the point reflections of the kernels (cell (x, y) to (K - 1 - x,
    K - 1 - y), K = ``size``), kernel by kernel in the same order (so with the same
    ``starts``).

    A reflected row reads the weights backwards: the change between columns Y - 1 and Y
    becomes the change between K - Y - 1 and K - Y, of the opposite sign, so tap (b, x, Y,
    v) becomes (b, K - 1 - x, K - Y, -v). Within a kernel and band those come in the
    reverse order: each kernel's taps reversed, then (stably) by band.
    """
    n = taps.shape[0]
    counts = np.diff(starts)
    kernel = np.repeat(np.arange(counts.size), counts)
    rev = starts[kernel] + starts[kernel + 1] - 1 - np.arange(n)  # within its kernel
    out = taps[rev]
    out[:, 1] = size - 1 - out[:, 1]
    out[:, 2] = size - out[:, 2]
    out[:, 3] = -out[:, 3]
    order = np.argsort(kernel * nb + out[:, 0], kind="stable")
    return out[order]


#: (tap, pose) pairs ``values_at`` gathers at once (its index and value buffers: 8 bytes a
#: pair each, kept small enough to stay in the cache).
_VALUE_PAIRS = 1 << 17

#: ``values_at`` sums in double precision (BLAS) while every partial sum stays below this:
#: integers that large are exact in a double.
_EXACT_DOUBLE = 2.0**53


def values_at(
    ae: NDArray[np.integer],
    taps: NDArray[np.int64],
    starts: NDArray[np.int64],
    kernel: NDArray[np.integer],
    i: NDArray[np.integer],
    j: NDArray[np.integer],
    centre: int,
    outside: int = 0,
) -> NDArray[np.int64]:
    """ACE = Σ_b Σ_a A*_s[b, a] · AE*_b[q + a - c] at the poses q = (i, j) of kernels s, exact.

    ae : (nb, nx, ny) non-negative integer AE* (``outside`` beyond the grid); taps, starts :
    ``row_taps`` of the kernels; kernel, i, j : (n,) the kernel index and cell of each pose,
    grouped by kernel (any order within). Returns (n,) int64.

    The prefix sums and coefficients are integers and every partial sum of a value is at
    most ``Σ |coefficient| · max prefix``: below ``_EXACT_DOUBLE`` the sums run in double
    precision (exact), else in 64-bit integers.
    """
    nb, nx, ny = ae.shape
    c = int(centre)
    top = max(int(ae.max(initial=0)), int(outside)) * (ny + 2 * c)
    bound = int(np.abs(taps[:, 3]).astype(object).sum()) * top
    if bound >= 2**63:
        raise ValueError("AE* and the kernel weights are too large for 64-bit ACE values")
    exact_double = bound < _EXACT_DOUBLE
    dtype: Any = np.float64 if exact_double else (np.int32 if top < 2**31 else np.int64)
    out = np.zeros(kernel.size, dtype=np.int64)
    if kernel.size == 0 or taps.shape[0] == 0:
        return out
    prefix, (r0, c0) = _padded_prefix(ae, c, outside, dtype, taps, i, j)
    _, rows, row_length = prefix.shape
    flat = prefix.reshape(-1)
    offsets = (taps[:, 0] * rows + taps[:, 1] - r0) * row_length + taps[:, 2] - c0
    coef = taps[:, 3].astype(np.float64) if exact_double else taps[:, 3]
    kernel = np.asarray(kernel, dtype=np.int64)
    bounds = np.flatnonzero(np.diff(kernel)) + 1
    ends = zip(np.r_[0, bounds], np.r_[bounds, kernel.size], strict=True)
    groups = []  # (first pose, end, kernel): at most _VALUE_PAIRS (tap, pose) pairs each
    for lo, hi in ends:
        s = int(kernel[lo]) if hi > lo else 0
        step = max(1, _VALUE_PAIRS // max(1, int(starts[s + 1] - starts[s])))
        groups += [(a, min(hi, a + step), s) for a in range(lo, hi, step)]
    size = max((starts[s + 1] - starts[s]) * (hi - lo) for lo, hi, s in groups)
    where = np.empty(int(size), dtype=np.intp)  # one group's (taps, poses), reused
    sums = np.empty(int(size), dtype=dtype)
    for lo, hi, s in groups:
        t0, t1 = int(starts[s]), int(starts[s + 1])
        base = np.asarray(i[lo:hi], dtype=np.int64) * row_length + np.asarray(j[lo:hi], np.int64)
        at = where[: (t1 - t0) * (hi - lo)].reshape(t1 - t0, hi - lo)
        np.add.outer(offsets[t0:t1], base, out=at)
        got = sums[: at.size].reshape(at.shape)
        np.take(flat, at, out=got, mode="clip")  # (taps, poses); every index is inside
        # einsum's own loops, not BLAS (whose threads would spin on other cores)
        out[lo:hi] = np.einsum(
            "t,tn->n", coef[t0:t1], got if exact_double else got.astype(np.int64)
        )
    return out


def _padded_prefix(
    ae: NDArray[np.integer],
    c: int,
    outside: int,
    dtype: Any,
    taps: NDArray[np.int64],
    i: NDArray[np.integer],
    j: NDArray[np.integer],
) -> tuple[NDArray[Any], tuple[int, int]]:
    """The row prefix sums of AE* padded by c cells of ``outside`` on every side, only over
    the padded rows and columns the taps read at the poses (i, j), and that block's first
    padded row and column.

    Padded row ``x`` holds grid row ``x - c``; column ``y`` of a padded row holds the sum of
    its cells before padded column ``y`` (so a padded row has ``ny + 2c + 1`` columns). Tap
    (b, x, y, ·) at pose (i, j) reads padded row ``i + x``, column ``j + y``. Returns the
    (nb, rows, columns) block of ``dtype``.
    """
    nb, nx, ny = ae.shape
    i_lo, i_hi = int(np.min(i)), int(np.max(i))
    j_lo, j_hi = int(np.min(j)), int(np.max(j))
    r0 = i_lo + int(taps[:, 1].min())
    r1 = i_hi + int(taps[:, 1].max()) + 1
    c0 = j_lo + int(taps[:, 2].min())
    c1 = j_hi + int(taps[:, 2].max()) + 1
    if outside != 0:  # every padded column before c1 counts: the padded rows from column 0
        padded = np.full((nb, r1 - r0, c1 - 1), outside, dtype=dtype)
        g0, g1 = max(r0 - c, 0), min(r1 - c, nx)
        if g1 > g0:
            width = max(0, min(ny, c1 - 1 - c))
            padded[:, g0 + c - r0 : g1 + c - r0, c : c + width] = ae[:, g0:g1, :width]
        prefix = np.zeros((nb, r1 - r0, c1), dtype=dtype)
        np.cumsum(padded, axis=2, out=prefix[:, :, 1:])
        return np.ascontiguousarray(prefix[:, :, c0:]), (r0, c0)
    prefix = np.zeros((nb, r1 - r0, c1 - c0), dtype=dtype)
    g0, g1 = max(r0 - c, 0), min(r1 - c, nx)  # the grid rows among them (the others are 0)
    if g1 <= g0:
        return prefix, (r0, c0)
    rows = prefix[:, g0 + c - r0 : g1 + c - r0]
    # padded column y sums the grid cells before grid column y - c: 0 for y <= c, the
    # row's total for y >= c + ny
    lo, hi = max(c0, c + 1), min(c1, c + ny)
    if hi > lo:
        sums = rows[:, :, lo - c0 : hi - c0]
        if lo == c + 1:  # in place (a cumsum into another dtype makes a whole temporary)
            sums[...] = ae[:, g0:g1, : hi - c - 1]
            np.cumsum(sums, axis=2, out=sums)
        else:
            sums[...] = np.cumsum(ae[:, g0:g1, : hi - c - 1], axis=2, dtype=dtype)[
                :, :, lo - c - 1 :
            ]
    if c1 > c + ny:
        total = ae[:, g0:g1].sum(axis=2, dtype=dtype)
        rows[:, :, max(c0, c + ny) - c0 :] = total[:, :, None]
    return prefix, (r0, c0)


def _choose_dtype(bound: float) -> Any:
    """float32 while 8 ε32 · bound < 1/2 (bound: the largest possible |value|), else float64
    (``cspace._choose_dtype``)."""
    return np.float32 if 8.0 * _EPS[np.float32] * bound < 0.5 else np.float64


def _fast_len(n: int) -> int:
    return int(sfft.next_fast_len(int(n), real=True))


def _extent(mask: BoolArray) -> tuple[int, int] | None:
    """(first, last) index of the set cells of a 1-D bool array, None when there are none."""
    at = np.flatnonzero(mask)
    return (int(at[0]), int(at[-1])) if at.size else None


def circular_length(
    support: tuple[int, int] | None,
    span: tuple[int, int] | None,
    poses: tuple[int, int],
    centre: int,
) -> int:
    """The transform length L along one axis from which on the circular correlation of
    ``_correlation_counts`` equals the linear one at every pose (at L - 1 a scene cell of
    the extents wraps onto a kernel cell, unless the kernel's or the scene's cells need L).

    That correlation at pose q is ``Σ_s S[s] · k[(s + c - q) mod L]`` (the scene rolled by
    c, a kernel k at its own cells 0 .. K - 1). With the scenes' cells in ``support`` = [s0,
    s1], the kernels' in ``span`` = [k0, k1] and the poses in ``poses`` = [q0, q1], the
    offsets d = s + c - q lie in [s0 + c - q1, s1 + c - q0]; the circular value is the
    linear one when no offset meets a kernel cell other than its own by a multiple of L:
    L > k1 - min d and L > max d - k0. L also holds the kernel's cells (L > k1) and the
    scene's without overlap (L > s1 - s0).

    support, span : (first, last) cell along the axis, None when there is none; poses :
    (first, last) pose (may lie outside the grid); centre : c. Returns L >= 1.
    """
    if span is None:
        return 1
    k0, k1 = span
    if support is None:
        return k1 + 1
    s0, s1 = support
    q0, q1 = poses
    c = int(centre)
    return max(k1 + 1, s1 - s0 + 1, k1 - (s0 + c - q1) + 1, s1 + c - q0 - k0 + 1)


def transform_shape(
    scenes: list[BoolArray],
    robot: BoolArray,
    centre: int,
    rows: NDArray[np.integer],
    cols: NDArray[np.integer],
) -> tuple[int, int]:
    """(L1, L2) of ``_correlation_counts`` for the poses ``rows`` x ``cols`` (contiguous,
    ascending): the fast lengths (``scipy.fft.next_fast_len``, real) from ``circular_length``
    along x and y, from the cells of the (nb, nx, ny) bool ``scenes`` (all of them) and of
    ``robot`` (..., K, K) bool (every kernel).

    A scene that fills only part of the grid (the pallet of a grasp window) needs shorter
    transforms than the grid and kernel sizes alone would ask for."""
    K = robot.shape[-1]
    cells = np.logical_or.reduce(robot.reshape(-1, K, K), axis=0)
    x0, x1, y0, y1 = _support_box(scenes)
    along_x = (x0, x1 - 1) if x1 > x0 else None
    along_y = (y0, y1 - 1) if y1 > y0 else None
    span_x, span_y = _extent(cells.any(axis=1)), _extent(cells.any(axis=0))
    return (
        _fast_len(circular_length(along_x, span_x, (int(rows[0]), int(rows[-1])), centre)),
        _fast_len(circular_length(along_y, span_y, (int(cols[0]), int(cols[-1])), centre)),
    )


def _support_box(scenes: list[BoolArray]) -> tuple[int, int, int, int]:
    """(x0, x1, y0, y1): rows x0 .. x1 - 1 and columns y0 .. y1 - 1 hold every set cell of
    the (nb, nx, ny) bool scenes (an empty box at the origin when there are none)."""
    cells = np.logical_or.reduce([np.logical_or.reduce(s, axis=0) for s in scenes])
    ex, ey = _extent(cells.any(axis=1)), _extent(cells.any(axis=0))
    if ex is None or ey is None:
        return 0, 0, 0, 0
    return ex[0], ex[1] + 1, ey[0], ey[1] + 1


class _Inexact(Exception):
    """A rounding residual above a quarter: rerun in double precision."""


def _half_turn_symmetric(robot: BoolArray, thetas_rad: NDArray[np.floating]) -> bool:
    """True when orientation m + M/2 is θ_m + π and its cells are the point reflection of
    those of m about the origin cell (then its spectrum is a phase times the conjugate)."""
    M = robot.shape[1]
    half = M // 2
    if not (M % 2 == 0 and M > 1) or thetas_rad.size != M:
        return False
    dth = thetas_rad[half:] - thetas_rad[:half] - math.pi
    if not np.allclose(np.angle(np.exp(1j * dth)), 0.0, atol=1e-9):
        return False
    return bool(np.array_equal(robot[:, half:], robot[:, :half, :, ::-1, ::-1]))


def _correlation_counts(
    scenes: list[BoolArray],
    robot: BoolArray,
    centre: int,
    thetas_rad: NDArray[np.floating],
    rows: NDArray[np.int64],
    cols: NDArray[np.int64],
    fft_shape: tuple[int, int],
    dt: Any,
    workers: int,
    half_turn: bool | None = None,
) -> list[NDArray[np.floating]]:
    """Per scene ``Σ_b Σ_a robot[p, m, b, a] · scene_b[q + a - c]`` (zero outside the grid) at
    the poses q in ``rows`` x ``cols`` (they may lie outside the grid), not rounded.

    scenes : (nb, nx, ny) bool each; robot : (P, M, nb, K, K) bool; fft_shape (L1, L2): no
    scene cell may wrap onto a pose's kernel (``transform_shape``). Returns (P, M, len(rows),
    len(cols)) arrays of ``dt``. half_turn : whether orientation m + M/2 is the point
    reflection of m (None: tested here).
    """
    P, M, nb, K, _ = robot.shape
    L1, L2 = fft_shape
    c = int(centre)
    cdt = _COMPLEX[dt]
    pool = ThreadPoolExecutor(max_workers=workers) if workers > 1 else None

    def spectra_t(stack: NDArray[Any]) -> NDArray[Any]:
        """(n, R, C) real arrays -> their 2-D spectra transposed, (n, L2 // 2 + 1, L1)."""
        half_y = sfft.rfft(stack, n=L2, axis=-1)
        return np.asarray(sfft.fft(np.swapaxes(half_y, -1, -2), n=L1, axis=-1), dtype=cdt)

    sx0, sx1, sy0, sy1 = _support_box(scenes)  # every scene cell is in this box
    if sx1 - sx0 > L1 or sy1 - sy0 > L2:
        raise ValueError(f"transform size {fft_shape} smaller than the scenes' cells")
    # each scene rolled by the kernel centre (cell (i, j) at ((i + c) % L1, (j + c) % L2)),
    # zero-padded to the transform size
    at_rows, at_cols = np.ix_((np.arange(sx0, sx1) + c) % L1, (np.arange(sy0, sy1) + c) % L2)
    hats = []
    for scene in scenes:
        big = np.zeros((nb, L1, L2), dtype=dt)
        big[:, at_rows, at_cols] = scene[:, sx0:sx1, sy0:sy1]
        hats.append(spectra_t(big))
        del big
    sym = _half_turn_symmetric(robot, np.asarray(thetas_rad)) if half_turn is None else half_turn
    half = M // 2
    base = list(range(half)) if sym else list(range(M))
    if sym:  # θ + π: spectrum exp(-2πi k·2c/L) · conj(spectrum of θ); the scene takes conj(phase)
        along_1 = np.exp(2j * np.pi * ((np.arange(L1) * (2 * c)) % L1 / L1))
        along_2 = np.exp(2j * np.pi * ((np.arange(L2 // 2 + 1) * (2 * c)) % L2 / L2))
        phase = (along_2[:, None] * along_1[None, :]).astype(cdt)  # (L2 // 2 + 1, L1)
        ph_hats = [h * phase for h in hats]
    # Σ_b K_b · conj(Ŝ_b) is the conjugate of the correlation's spectrum Σ_b conj(K_b) · Ŝ_b:
    # one product per kernel, and its inverse transform is the correlation reflected
    # (value at -q): read at the reflected poses
    conj_hats = [np.conjugate(h) for h in hats]
    shared = np.ones((M, nb), dtype=bool)
    for p in range(1, P):  # the drawn half (the reflected one follows it)
        for m in base:
            for b in range(nb):
                shared[m, b] &= bool(np.array_equal(robot[p, m, b], robot[0, m, b]))
    outs = [np.zeros((P, M, rows.size, cols.size), dtype=dt) for _ in scenes]
    x_sel, y_sel = rows % L1, cols % L2
    x_ref, y_ref = (-rows) % L1, (-cols) % L2
    n_scenes = len(scenes)

    def inverse(x: NDArray[Any], at_x: NDArray[Any], at_y: NDArray[Any]) -> NDArray[Any]:
        """(..., L2h, L1) spectra -> real values at the cells at_x x at_y."""
        along_x = sfft.ifft(x, axis=-1, overwrite_x=True)[..., at_x]
        back = sfft.irfft(np.swapaxes(along_x, -1, -2), n=L2, axis=-1)
        return back[..., at_y]

    def todo(m: int) -> list[tuple[int, int]]:
        """The (spread, band) kernels of orientation m to transform (shared bands once), in
        band order (each spread's sums add the bands in order)."""
        return [(p, b) for b in range(nb) for p in ((0,) if shared[m, b] else range(P))]

    L2h = L2 // 2 + 1
    width = min(K, L2)  # a kernel's columns width.. hold no cell (fft_shape holds them)
    local = threading.local()

    def workspace() -> tuple[NDArray[Any], ...]:
        """This thread's buffers, reused for every kernel and orientation (temporaries
        allocated and freed each time would make the allocator return and fetch their
        pages): a kernel zero-padded along y, its spectrum, the sums per scene and spread,
        one product."""
        ws: tuple[NDArray[Any], ...] | None = getattr(local, "ws", None)
        if ws is None:
            ws = local.ws = (
                np.zeros((K, L2), dtype=dt),
                np.empty((L2h, L1), dtype=cdt),
                np.empty((n_scenes, P, L2h, L1), dtype=cdt),
                np.empty((n_scenes, P, L2h, L1), dtype=cdt),
                np.empty((L2h, L1), dtype=cdt),
            )
        return ws

    def chunk(m: int) -> None:
        padded, spectrum, acc, acc2, product = workspace()
        started: set[int] = set()  # spreads whose sums hold a band's products
        for p_k, b in todo(m):
            kernel = robot[p_k, m, b]
            # its rows x0 .. x1 - 1 hold every robot cell: the others' transforms are 0
            used = np.flatnonzero(kernel.any(axis=1))
            if used.size == 0:
                continue
            x0, x1 = int(used[0]), int(used[-1]) + 1
            padded[x0:x1, :width] = kernel[x0:x1, :width]  # the others stay zero
            half_y = sfft.rfft(padded[x0:x1], axis=-1)  # as spectra_t: the same transforms
            spectrum[:, :x0] = 0
            spectrum[:, x0:x1] = half_y.T
            spectrum[:, x1:] = 0
            spec = sfft.fft(spectrum, axis=-1, overwrite_x=True)
            for p in range(P) if shared[m, b] else (p_k,):
                first = p not in started
                started.add(p)
                for n_s in range(n_scenes):
                    for sums, hat in ((acc, conj_hats), (acc2, ph_hats if sym else None)):
                        if hat is None:
                            continue
                        if first:
                            np.multiply(spec, hat[n_s][b], out=sums[n_s, p])
                        else:
                            np.multiply(spec, hat[n_s][b], out=product)
                            sums[n_s, p] += product
        for p in set(range(P)) - started:  # no robot cell in any band
            acc[:, p] = 0
            acc2[:, p] = 0
        for n_s in range(n_scenes):
            outs[n_s][:, m] = inverse(acc[n_s], x_ref, y_ref)
            if sym:
                outs[n_s][:, m + half] = inverse(acc2[n_s], x_sel, y_sel)

    try:
        if pool is not None:
            for f in [pool.submit(chunk, m) for m in base]:
                f.result()
        else:
            for m in base:
                chunk(m)
    finally:
        if pool is not None:
            pool.shutdown()
    return outs


def _counts(values: NDArray[np.floating]) -> BoolArray:
    """``values > 1/2`` (an integer count is positive); raises _Inexact when a value is more
    than a quarter from an integer. ``values`` is overwritten (with the residuals)."""
    r = np.rint(values)
    out: BoolArray = r > 0.5
    np.subtract(values, r, out=values)
    if np.abs(values, out=values).max(initial=0.0) > 0.25:
        raise _Inexact
    return out


def work_bytes(
    nb: int,
    shape: tuple[int, int],
    window: tuple[int, int, int, int],
    centre: int,
    P: int,
    M: int,
    workers: int,
) -> float:
    """Bytes ``boundary_by_fft`` allocates besides its result (an upper bound, double
    precision, with the second correlation): the scene spectra, the counts on the window
    grown by a cell, one orientation's kernel spectra and products per thread, the prefix
    sums and the bit stacks."""
    nx, ny = shape
    r0, r1, c0, c1 = window
    c = int(centre)
    K = 2 * c + 1
    L1 = _fast_len(max(K, nx - r0 + 1 + c, r1 + c + 1))
    L2 = _fast_len(max(K, ny - c0 + 1 + c, c1 + c + 1))
    spectrum = 16.0 * (L2 // 2 + 1) * L1
    counts = 8.0 * P * M * (r1 - r0 + 2) * (c1 - c0 + 2)
    per_thread = spectrum * (nb * P + 4 * P) + 8.0 * K * K * nb * P
    prefix = 8.0 * nb * (nx + 2 * c) * (ny + 2 * c + 1)
    return 2 * (4 * nb * spectrum + counts) + max(1, workers) * per_thread + prefix + 3 * counts


def boundary_by_fft(
    e: BoolArray,
    ae: NDArray[np.integer],
    occupancy: BoolArray,
    fa: BoolArray,
    v_grasp: int,
    centre: int,
    thetas_rad: NDArray[np.floating],
    *,
    levels: tuple[tuple[int, BoolArray], ...] = (),
    window: tuple[int, int, int, int] | None = None,
    workers: int = 1,
    precision: Any = None,
    max_pairs: float | None = None,
    half_turn: bool = False,
    lazy_ace: bool = False,
) -> (
    tuple[NDArray[np.uint8], tuple[NDArray[np.int32], ...], NDArray[np.int64] | TapsAce, str] | None
):
    """The free stack and the grasp boundary ``CE = 0 ∧ ACE > 0`` with ACE, exactly.

    e : (nb, nx, ny) bool obstacles; ae : (nb, nx, ny) non-negative integer AE*; outside the
    grid both are 0 (modes "border" and "valid" of ``compute_cspace``). occupancy, fa :
    (P, M, nb, K, K) bool robot and FA cells, v_grasp and levels their weights (V >= 1);
    centre : c (K = 2c + 1); thetas_rad : (M,) orientations (for the half-turn symmetry);
    window : (r0, r1, c0, c1), the poses evaluated (default every cell; the others are not
    free); workers : threads; precision : np.float32 / np.float64 to force one (default: the
    precision rule, double precision when a rounding check fails); half_turn : True when the
    caller knows that orientation m + M/2 is θ_m + π and that occupancy, FA and every
    level's mask hold there the point reflection of orientation m (``RobotKernels.
    half_turn``): the taps of the second half are then the reflected ones of the first,
    and the symmetry is not tested again.
    lazy_ace : when every kernel of the window lies inside the grid and AE* > 0 is exactly
    the obstacles and their 8 neighbours (``rasterise_scene``'s AE*), every free pose next
    to an occupied one has ACE > 0: the boundary is known without its values, which are
    returned as a ``TapsAce`` (computed when asked; ``TapsAce.top`` evaluates only the cells
    that can reach a relative threshold). Otherwise (and by default) the values.
    Returns the packed free stack (P, M, nx, ceil(ny / 8)) uint8, the boundary's (p, m, i,
    j) int32 arrays in (p, m, i, j) order and its ACE (n,) int64 (or a ``TapsAce``) — as
    ``bitset_cspace.boundary_by_sets`` — and the name of the floating type used.
    """
    occ = np.asarray(occupancy, dtype=bool)
    P, M, nb, K, _ = occ.shape
    nb_e, nx, ny = e.shape
    if nb_e != nb or ae.shape != e.shape:
        raise ValueError(f"scene has {nb_e} bands and AE* {ae.shape}, kernels {nb} bands")
    if int(v_grasp) < 1 or any(int(v) < 1 for v, _ in levels) or (ae < 0).any():
        raise ValueError("the weights must be >= 1 and AE* non-negative")
    c = int(centre)
    if K != 2 * c + 1:
        raise ValueError(f"kernels of {K} cells need centre {(K - 1) // 2}, got {centre}")
    r0, r1, c0, c1 = window if window is not None else (0, nx, 0, ny)
    if not (0 <= r0 < r1 <= nx and 0 <= c0 < c1 <= ny):
        raise ValueError(f"window {window} is not inside the {nx} x {ny} grid")
    fa_b = np.asarray(fa, dtype=bool)
    robot = occ | fa_b
    for _, mask in levels:
        robot |= np.asarray(mask, dtype=bool).reshape(robot.shape)
    e_b = np.asarray(e, dtype=bool)
    near = dilated(e_b, 0)
    positive = ae > 0
    near_test = not bool((positive & ~near).any())  # touch_within_dilation(e_b, ae, 0)
    lazy = (
        lazy_ace
        and near_test
        and (r0 >= c and r1 <= nx - c and c0 >= c and c1 <= ny - c)  # kernels inside
        and bool(np.array_equal(positive, near))
    )
    # poses one cell around the window (their kernels' cells: no wrap onto the grid)
    rows = np.arange(r0 - 1, r1 + 1)
    cols = np.arange(c0 - 1, c1 + 1)
    scenes = [e_b] if near_test else [e_b, positive]
    shape = transform_shape(scenes, robot, c, rows, cols)
    robot_cells = _cells_per_kernel(robot, M // 2 if half_turn and M % 2 == 0 and M > 1 else M)
    bound = float(robot_cells.max())
    first = _choose_dtype(bound) if precision is None else precision
    dts = [first] if first is np.float64 or precision is not None else [first, np.float64]
    hit: list[BoolArray] | None = None
    for dt in dts:
        counts = _correlation_counts(
            scenes,
            robot,
            c,
            np.asarray(thetas_rad),
            rows,
            cols,
            shape,
            dt,
            workers,
            True if half_turn else None,
        )
        try:
            hit = [_counts(v) for v in counts]
            break
        except _Inexact:
            continue
    if hit is None:
        raise RuntimeError("FFT round-off exceeded a quarter in double precision")
    occupied = hit[0]  # (P, M, r1 - r0 + 2, c1 - c0 + 2)
    free = ~occupied[:, :, 1:-1, 1:-1]
    if near_test:
        touch = np.zeros_like(free)
        wx, wy = r1 - r0, c1 - c0
        for dx in range(3):
            for dy in range(3):
                touch |= occupied[:, :, dx : dx + wx, dy : dy + wy]
    else:
        touch = hit[1][:, :, 1:-1, 1:-1]
    pp, mm, ii, jj = _nonzero(free & touch)
    ii = ii + r0
    jj = jj + c0
    kernel = pp * M + mm
    rows_free = np.zeros((P, M, r1 - r0, ny), dtype=bool)  # the window's rows, packed
    rows_free[:, :, :, c0:c1] = free
    free_bits = np.zeros((P, M, nx, (ny + 7) // 8), dtype=np.uint8)
    free_bits[:, :, r0:r1] = np.packbits(rows_free, axis=-1)
    if lazy:  # the boundary is the free poses touching: its values when asked
        ace = TapsAce(
            ae, occ, fa_b, int(v_grasp), levels, c, half_turn, robot, robot_cells, kernel, ii, jj
        )
        if max_pairs is not None and ace.pairs_exceed(max_pairs):
            return None
        parts = tuple(a.astype(np.int32) for a in (pp, mm, ii, jj))
        return free_bits, parts, ace, np.dtype(dt).name
    taps, starts = _kernel_taps(occ, fa_b, v_grasp, levels, half_turn)
    if max_pairs is not None:
        per_kernel = np.bincount(kernel, minlength=P * M).astype(np.float64)
        if float(per_kernel @ np.diff(starts).astype(np.float64)) > max_pairs:
            return None
    vals = values_at(ae, taps, starts, kernel, ii, jj, c)
    keep = vals > 0  # the neighbours' test is wider than ACE > 0
    parts = tuple(a[keep].astype(np.int32) for a in (pp, mm, ii, jj))
    return free_bits, parts, vals[keep], np.dtype(dt).name


@dataclass(eq=False)
class TapsAce:
    """The exact ACE of grasp-boundary cells, computed when asked (``boundary_by_fft``
    with ``lazy_ace``).

    The weights split as A* = R + W: R the 0/1 robot (``occupancy | fa | masks``), W >= 0 the
    weight above it (on FA and the levels' cells). So ACE = Σ R·AE* + Σ W·AE*, both sums
    non-negative. The second, the "extra" part, has few taps (FA is thin). The first is at
    most ``Σ_b max(AE*_b) · n_b``, n_b the robot cells of band b with a non-robot cell among
    their 8 neighbours (outside the kernel counts as non-robot): at a free pose, a robot cell
    on a cell with AE* > 0 lies on an obstacle's neighbour (AE* > 0 only there, and not on
    the obstacle: the pose is free), and were all its 8 neighbours robot cells, one of them
    would lie on that obstacle. So a cell's ACE is between its extra part and that plus its
    kernel's bound, and ``top`` evaluates exactly only the cells whose bound can reach the
    threshold.

    The extra part is needed exactly only where it can be large: AE*'s largest value (the
    grasp zones FM of ``rasterise_scene``) lies on a few cells, and a cell whose W keeps
    clear of them (``hot_hits``) has a small extra part; ``top`` computes it exactly at
    the other cells, and at every cell only when that bound does not settle the threshold.

    ae : (nb, nx, ny) AE*; occupancy, fa, v_grasp, levels, centre, half_turn : as
    ``boundary_by_fft``; robot : (P, M, nb, K, K) bool, R; robot_cells : (P * M,) its cells
    per kernel (all bands); kernel, i, j : (n,) each cell's kernel index p * M + m
    (ascending) and grid cell.
    """

    ae: NDArray[np.integer]
    occupancy: BoolArray
    fa: BoolArray
    v_grasp: int
    levels: tuple[tuple[int, BoolArray], ...]
    centre: int
    half_turn: bool
    robot: BoolArray
    robot_cells: NDArray[np.integer]
    kernel: NDArray[np.integer]
    i: NDArray[np.integer]
    j: NDArray[np.integer]
    _extra_taps: tuple[NDArray[np.int64], NDArray[np.int64]] | None = field(
        default=None, repr=False
    )
    _extra: NDArray[np.int64] | None = field(default=None, repr=False)
    _all: NDArray[np.int64] | None = field(default=None, repr=False)
    _w_cells: NDArray[np.int64] | None = field(default=None, repr=False)
    _bounds: NDArray[np.int64] | None = field(default=None, repr=False)
    _tight: NDArray[np.bool_] | None = field(default=None, repr=False)

    def all(self) -> NDArray[np.int64]:
        """(n,) int64 ACE of every cell (``values_at`` with the kernels' taps)."""
        if self._all is None:
            taps, starts = _kernel_taps(
                self.occupancy, self.fa, self.v_grasp, self.levels, self.half_turn
            )
            self._all = values_at(self.ae, taps, starts, self.kernel, self.i, self.j, self.centre)
        return self._all

    def extra_taps(self) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
        """``row_taps`` (less_robot) of W for every kernel."""
        if self._extra_taps is None:
            self._extra_taps = _kernel_taps(
                self.occupancy, self.fa, self.v_grasp, self.levels, self.half_turn, True
            )
        return self._extra_taps

    def pairs(self) -> float:
        """(tap, pose) pairs the extra part reads at every cell (``extra``)."""
        starts = self.extra_taps()[1]
        per_kernel = np.bincount(self.kernel, minlength=starts.size - 1).astype(np.float64)
        return float(per_kernel @ np.diff(starts).astype(np.float64))

    def pairs_exceed(self, limit: float) -> bool:
        """``pairs() > limit``, without the taps when a bound settles it: a mask changes at
        most twice per cell along its rows, so a kernel has at most 2 · ``w_cells`` taps."""
        per_kernel = np.bincount(self.kernel, minlength=self.robot_cells.size)
        if float(per_kernel.astype(np.float64) @ (2.0 * self.w_cells())) <= limit:
            return False
        return self.pairs() > limit

    def w_cells(self) -> NDArray[np.int64]:
        """(P * M,) int64 per kernel the cells of FA plus those of each level's mask (at
        least the cells where W > 0)."""
        if self._w_cells is None:
            masks = [self.fa] + [m for _, m in self.levels]
            self._w_cells = sum(
                (
                    _cells_per_kernel(np.asarray(m, bool).reshape(self.robot.shape), self._drawn())
                    for m in masks
                ),
                start=np.zeros(self.robot_cells.size, dtype=np.int64),
            )
        return self._w_cells

    def _drawn(self) -> int:
        """The orientations whose kernels are looked at: the first M / 2 with ``half_turn``
        (orientation m + M/2 the point reflection of m), else all M."""
        M = self.robot.shape[1]
        return M // 2 if self.half_turn and M % 2 == 0 and M > 1 else M

    def hot_hits(self) -> tuple[NDArray[np.bool_], NDArray[np.int64]]:
        """The cells whose W may meet AE*'s largest values, and a bound of the extra part of
        the others.

        With t the largest value of AE* below its maximum (0 when it has one value), the
        "hot" cells are those above t. A cell whose W cells (FA and the levels' masks; by
        their bounding box in each band) miss the bounding box of the band's hot cells
        reads values <= t only: its extra part is at most t · (max weight - 1) · ``w_cells``.

        Returns hit (n,) bool (the cells that may meet a hot cell) and that bound (P * M,)
        int64 per kernel.
        """
        P, M, nb, K, _ = self.robot.shape
        c, half = int(self.centre), self._drawn()
        ae = np.ascontiguousarray(self.ae)
        at = np.flatnonzero(ae > 0)  # near the obstacles only: few cells
        values = ae.reshape(-1)[at]
        hi = int(values.max(initial=0))
        t = int(values.max(where=values < hi, initial=0))
        hot_b, hot_x, hot_y = np.unravel_index(at[values > t], ae.shape)
        w_max = max([int(self.v_grasp)] + [int(v) for v, _ in self.levels]) - 1
        cap = self.w_cells() * (t * w_max)
        hit = np.zeros(self.kernel.size, dtype=bool)
        i, j, s = (np.asarray(a, dtype=np.int64) for a in (self.i, self.j, self.kernel))
        for b in np.unique(hot_b):
            sel = hot_b == b
            hx0, hx1 = int(hot_x[sel].min()), int(hot_x[sel].max())
            hy0, hy1 = int(hot_y[sel].min()), int(hot_y[sel].max())
            w = np.asarray(self.fa, dtype=bool)[:, :half, b]
            for _, mask in self.levels:
                w = w | np.asarray(mask, dtype=bool).reshape(self.robot.shape)[:, :half, b]
            rows, cols = np.any(w, axis=3), np.any(w, axis=2)  # (P, half, K) each
            x0, x1 = _first_last(rows.reshape(-1, K))
            y0, y1 = _first_last(cols.reshape(-1, K))
            has = np.any(rows, axis=2).reshape(-1)
            if half < M:  # the reflected orientations: cell x of m is K - 1 - x of m + M/2
                x0, x1 = _reflected_extents(x0, x1, P, half, K)
                y0, y1 = _reflected_extents(y0, y1, P, half, K)
                has = np.tile(has.reshape(P, half), (1, 2)).reshape(-1)
            hit |= (
                has[s]
                & (i + x1[s] - c >= hx0)
                & (i + x0[s] - c <= hx1)
                & (j + y1[s] - c >= hy0)
                & (j + y0[s] - c <= hy1)
            )
        return hit, cap

    def extra(self) -> NDArray[np.int64]:
        """(n,) int64 Σ W·AE* of every cell (a lower bound of ACE)."""
        if self._extra is None:
            taps, starts = self.extra_taps()
            self._extra = values_at(self.ae, taps, starts, self.kernel, self.i, self.j, self.centre)
        return self._extra

    def robot_bounds(self, kernels: NDArray[np.intp] | None = None) -> NDArray[np.int64]:
        """(P * M,) int64 per kernel an upper bound of Σ R·AE* at any free pose (see the
        class): ``Σ_b max(AE*_b) · n_b`` for the ``kernels`` given (default all), the
        looser ``max(AE*) · |R|`` (every robot cell, ``robot_cells``) for the others."""
        P, M, nb, K, _ = self.robot.shape
        top = self.ae.reshape(nb, -1).max(axis=1, initial=0).astype(np.int64)
        bounds: NDArray[np.int64] = self.robot_cells.astype(np.int64) * int(top.max(initial=0))
        if kernels is None:
            kernels = np.arange(P * M)
        if kernels.size:
            stack = self.robot.reshape(P * M, nb, K, K)[kernels]
            edge = edge_cell_counts(stack.reshape(-1, K, K)).reshape(-1, nb)
            bounds[kernels] = (edge * top).sum(axis=1)
        return bounds

    def top(self, relative: float) -> tuple[NDArray[np.intp], NDArray[np.int64]]:
        """Cells (ascending indices) with their exact ACE: every cell whose ACE is at least
        ``max(1, ceil(relative · max ACE))`` and a cell of the maximum, and perhaps others
        (every cell once ``all`` was computed).

        ACE >= its extra part (``extra``); the maximum >= the largest extra part, so a cell
        kept has ACE >= ``max(1, ceil(relative · that))`` or is a maximum: the cells whose
        extra part plus their kernel's bound (``robot_bounds``: the looser one first, the
        tighter one for the kernels that pass it) reaches that, or the largest extra part
        for ``relative > 1``, are evaluated exactly.

        The extra part is computed at the cells that may meet AE*'s largest values
        (``hot_hits``) first: when the others' bound plus their kernels' looser bound stays
        below what those cells ask for, the others are dropped without their extra part
        (they would be: their extra part is below that bound, and the largest extra part is
        one of the first cells'), and the result is the same."""
        if self._all is not None or self.kernel.size == 0:
            return np.arange(self.kernel.size), self.all()
        if self._extra is None:
            hit, cap = self.hot_hits()
            first = np.flatnonzero(hit)
            low = self._values_of(first, less_robot=True)
            need = _need(relative, int(low.max(initial=0)))
            rest = self.kernel[~hit]
            loose = self._known_bounds(np.zeros(0, dtype=np.intp))
            bounds = self._known_bounds(np.unique(rest[cap[rest] + loose[rest] >= need]))
            if not bool((cap[rest] + bounds[rest] >= need).any()):
                return self._top_of(first, low, need)
        low = self.extra()
        return self._top_of(np.arange(low.size), low, _need(relative, int(low.max())))

    def _top_of(
        self, cells: NDArray[np.intp], low: NDArray[np.int64], need: int
    ) -> tuple[NDArray[np.intp], NDArray[np.int64]]:
        """``top`` from the extra parts ``low`` of the cells ``cells`` (ascending): those
        whose extra part plus their kernel's bound (the one known, then the tighter one)
        reaches ``need``, with their exact ACE."""
        known = self._known_bounds(np.zeros(0, dtype=np.intp))
        keep = low + known[self.kernel[cells]] >= need
        near, low_near = cells[keep], low[keep]
        tight = self._known_bounds(np.unique(self.kernel[near]))
        at = near[low_near + tight[self.kernel[near]] >= need]
        return at, self.values(at)

    def _known_bounds(self, kernels: NDArray[np.intp]) -> NDArray[np.int64]:
        """(P * M,) int64 ``robot_bounds``: the tighter bound for ``kernels`` and every
        kernel asked for before, the looser one for the others (each computed once)."""
        if self._bounds is None or self._tight is None:
            self._bounds = self.robot_bounds(np.zeros(0, dtype=np.intp))
            self._tight = np.zeros(self._bounds.size, dtype=bool)
        new = kernels[~self._tight[kernels]]
        if new.size:
            self._bounds[new] = self.robot_bounds(new)[new]
            self._tight[new] = True
        return self._bounds

    def values(self, at: NDArray[np.intp]) -> NDArray[np.int64]:
        """(len(at),) int64 exact ACE of the cells ``at`` (ascending indices), with the taps
        of their kernels only."""
        if self._all is not None:
            return self._all[at]
        return self._values_of(at)

    def _values_of(self, at: NDArray[np.intp], less_robot: bool = False) -> NDArray[np.int64]:
        """(len(at),) int64 ACE (``less_robot``: the extra part) of the cells ``at``
        (ascending indices), with the taps of their kernels only."""
        kernel = np.asarray(self.kernel)[at]
        used = np.unique(kernel)
        P, M, nb, K, _ = self.occupancy.shape
        flat = (P * M, nb, K, K)
        occ, fa = self.occupancy.reshape(flat)[used], self.fa.reshape(flat)[used]
        lv = tuple((v, np.asarray(m, bool).reshape(flat)[used]) for v, m in self.levels)
        taps, starts = row_taps(occ, fa, self.v_grasp, lv, less_robot)
        return values_at(
            self.ae,
            taps,
            starts,
            np.searchsorted(used, kernel),
            np.asarray(self.i)[at],
            np.asarray(self.j)[at],
            self.centre,
        )


def _need(relative: float, low_max: int) -> int:
    """The ACE a cell must be able to reach to be kept by ``TapsAce.top``, from the largest
    extra part: ``max(1, ceil(relative · low_max))``, at most ``low_max``."""
    return min(max(1, int(math.ceil(relative * low_max))), low_max)


def _reflected_extents(
    first: NDArray[np.intp], last: NDArray[np.intp], P: int, half: int, K: int
) -> tuple[NDArray[np.intp], NDArray[np.intp]]:
    """(P * 2 half,) first and last cells of the kernels p * 2 half + m from those (P *
    half,) of the first half of each spread's orientations: orientation m + half reflects
    m (cell x to K - 1 - x)."""
    f, la = first.reshape(P, half), last.reshape(P, half)
    return (
        np.concatenate([f, K - 1 - la], axis=1).reshape(-1),
        np.concatenate([la, K - 1 - f], axis=1).reshape(-1),
    )


def _first_last(masks: BoolArray) -> tuple[NDArray[np.intp], NDArray[np.intp]]:
    """(S,) first and last set index of each row of an (S, K) bool array (0 and K - 1 for
    a row without one)."""
    K = masks.shape[1]
    return np.argmax(masks, axis=1), K - 1 - np.argmax(masks[:, ::-1], axis=1)


def _cells_per_kernel(masks: BoolArray, drawn: int) -> NDArray[np.int64]:
    """(P * M,) int64 the set cells of each (p, m) kernel of a (P, M, ...) bool stack,
    counted for the first ``drawn`` orientations of each spread and repeated for the others
    (``drawn`` = M / 2: orientation m + M/2 a reflection of m, with as many cells)."""
    P, M = masks.shape[:2]
    counts = np.stack([cells_per_slice(masks[p, :drawn].reshape(drawn, -1)) for p in range(P)])
    return np.tile(counts, (1, M // drawn)).reshape(-1)


def edge_cell_counts(masks: BoolArray) -> NDArray[np.int64]:
    """(S,) int64: per (K, W) mask of the (S, K, W) stack, its cells with a cell not in the
    mask among their 8 neighbours (beyond the mask's edges counts as not in it)."""
    m = np.asarray(masks, dtype=bool)
    along = m.copy()  # cells whose neighbours along the last axis are cells too
    along[:, :, 1:] &= m[:, :, :-1]
    along[:, :, :-1] &= m[:, :, 1:]
    along[:, :, [0, -1]] = False
    inner = along.copy()  # ... and those of the rows either side
    inner[:, 1:] &= along[:, :-1]
    inner[:, :-1] &= along[:, 1:]
    inner[:, [0, -1]] = False
    S = m.shape[0]
    count: NDArray[np.int64] = cells_per_slice(m.reshape(S, -1)) - cells_per_slice(
        inner.reshape(S, -1)
    )
    return count


def cells_per_slice(masks: BoolArray) -> NDArray[np.int64]:
    """(S,) int64 the set cells of each row of an (S, n) bool array (a count per row: some
    times faster than a sum or count along an axis, which widen every cell to an integer)."""
    m = np.asarray(masks, dtype=bool)
    return np.fromiter((np.count_nonzero(row) for row in m), dtype=np.int64, count=m.shape[0])
