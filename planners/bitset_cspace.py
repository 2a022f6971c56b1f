"""Collision-only C-space (``CE == 0``) by exact bit-set operations (thesis eq. 4.6 by sets).

For a 0/1 robot bitmap and 0/1 scene bitmaps the obstacle region in C-space is a union of
shifted copies of the obstacles: pose q is occupied iff some band b and some robot cell a
of that band has ``E_b[q + a - c] = 1``. Each kernel row is a set of runs (maximal
intervals of robot cells along y); a run of L cells starting at column a_y occupies the
poses whose scene row ``q_x + a_x - c`` holds an obstacle bit in ``[q_y + a_y - c,
q_y + a_y - c + L)``, i.e. the scene row OR-ed with itself over L consecutive shifts (its
"run dilation" ``D_L``), shifted by ``a_y - c``. So, per orientation:

    occupied[q_x] = OR over bands b, kernel rows a_x, runs (a_y, L):
                    D_{L, b}[q_x + a_x - c] >> (a_y - c)

on rows packed 64 cells to a machine word. The dilations are computed once per scene for
every run length the kernels use; the per-orientation work is one shifted OR of a packed
row per run and grid row. The result is the same set as ``CE == 0`` of the FFT path, bit
for bit (it is integer logic; a test compares both), at a fraction of its cost.

Outside the grid is free (``outside=0``: modes "border" and "valid") or an obstacle
(``outside=1``: mode "pad"). Compiled with numba (``cache=True``: the machine code is kept
next to this module, or in ``NUMBA_CACHE_DIR``, after the first process).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor

import numba
import numpy as np
from numpy.typing import NDArray

from planners.fft_boundary import touch_within_dilation as _touch_within_dilation
from planners.raster import BoolArray

#: Bits of one packed word.
_WORD = 64


def kernel_runs(occupancy: BoolArray) -> tuple[NDArray[np.int32], NDArray[np.int64]]:
    """The runs of robot cells along y of every kernel, longest first within a kernel.

    occupancy : (S, nb, K, K) bool kernels (S = spreads x orientations flattened).
    Returns ``runs`` (R, 4) int32 rows (band, a_x, a_y, length), grouped by kernel, and
    ``starts`` (S + 1,) int64: the runs of kernel s are ``runs[starts[s]:starts[s + 1]]``.
    """
    occ = np.ascontiguousarray(occupancy, dtype=bool)
    return _kernel_runs(occ.view(np.uint8))


@numba.njit(cache=True, nogil=True)
def _kernel_runs(occ: NDArray[np.uint8]) -> tuple[NDArray[np.int32], NDArray[np.int64]]:
    S, nb, K, _ = occ.shape
    count = 0
    for s in range(S):
        for b in range(nb):
            for x in range(K):
                prev = 0
                for y in range(K):
                    if occ[s, b, x, y] and not prev:
                        count += 1
                    prev = occ[s, b, x, y]
    runs = np.empty((count, 4), dtype=np.int32)
    starts = np.zeros(S + 1, dtype=np.int64)
    n = 0
    for s in range(S):
        first = n
        for b in range(nb):
            for x in range(K):
                y = 0
                while y < K:
                    if occ[s, b, x, y]:
                        y0 = y
                        while y < K and occ[s, b, x, y]:
                            y += 1
                        runs[n, 0], runs[n, 1], runs[n, 2], runs[n, 3] = b, x, y0, y - y0
                        n += 1
                    else:
                        y += 1
        order = np.argsort(-runs[first:n, 3], kind="mergesort")
        runs[first:n] = runs[first:n][order]
        starts[s + 1] = n
    return runs, starts


def pack_rows(bits: BoolArray, words: int) -> NDArray[np.uint64]:
    """(..., n) bool rows as (..., words) uint64, cell j in bit j % 64 of word j // 64."""
    n = bits.shape[-1]
    wide = np.zeros((*bits.shape[:-1], words * _WORD), dtype=bool)
    wide[..., :n] = bits
    packed = np.packbits(wide, axis=-1, bitorder="little")
    return np.ascontiguousarray(packed).view(np.uint64)


@numba.njit(cache=True, nogil=True)
def _shifted_word(row: NDArray[np.uint64], w: int, shift: int) -> np.uint64:
    """Word w of ``row >> shift`` (a row of packed words, bits past its end are 0)."""
    q = w + shift // 64
    r = shift % 64
    n = row.shape[0]
    lo = row[q] if q < n else np.uint64(0)
    if r == 0:
        return lo
    hi = row[q + 1] if q + 1 < n else np.uint64(0)
    return (lo >> np.uint64(r)) | (hi << np.uint64(64 - r))


@numba.njit(cache=True, nogil=True)
def _run_dilations(scene: NDArray[np.uint64], lengths: NDArray[np.int64]) -> NDArray[np.uint64]:
    """``D[l, b] = OR_{t < lengths[l]} scene[b] >> t`` along each row, for sorted lengths.

    scene : (nb, rows, words) packed rows. Returns (nl, nb, (rows + 1) * words): the rows
    flattened one after the other, plus a row of zeros (reads past the last row).
    """
    nb, rows, nw = scene.shape
    out = np.zeros((lengths.size, nb, (rows + 1) * nw), dtype=np.uint64)
    acc = scene.copy()
    done = 1
    for li in range(lengths.size):
        while done < lengths[li]:
            for b in range(nb):
                for x in range(rows):
                    for w in range(nw):
                        acc[b, x, w] |= _shifted_word(scene[b, x], w, done)
            done += 1
        for b in range(nb):
            for x in range(rows):
                for w in range(nw):
                    out[li, b, x * nw + w] = acc[b, x, w]
    return out


@numba.njit(cache=True, nogil=True)
def _occupied_rows(
    dil: NDArray[np.uint64],
    length_index: NDArray[np.int64],
    runs: NDArray[np.int32],
    starts: NDArray[np.int64],
    kernels: NDArray[np.int64],
    words: int,
    out: NDArray[np.uint64],
    window: NDArray[np.int64],
) -> None:
    """OR of the shifted run dilations of each listed kernel s into ``out[s]``.

    dil : (nl, nb, (rows + 1) * words) from ``_run_dilations``; out : (S, nx * words), the
    packed rows of the grid with the same row length as ``dil`` (only the first
    ``ceil(ny / 64)`` of its ``words`` are meaningful); window : (r0, r1, w0, w1), the
    grid rows and words computed (the others are left as they are). Every run is one pass
    over a block: run (b, a_x, a_y, L) reads the rows from a_x on, a_y bits further.
    """
    r0, r1, w0, w1 = window[0], window[1], window[2], window[3]
    full = w0 == 0 and w1 == words
    for s in kernels:
        o = out[s]
        for r in range(starts[s], starts[s + 1]):
            d = dil[length_index[runs[r, 3]], runs[r, 0]]
            ay = runs[r, 2]
            shift = runs[r, 1] * words + (ay >> 6)
            if full:  # the rows one after the other: one block
                _or_shifted(o, d, shift, r0 * words, r1 * words, ay & 63)
            else:
                for x in range(r0, r1):
                    _or_shifted(o, d, shift, x * words + w0, x * words + w1, ay & 63)


@numba.njit(cache=True, nogil=True, inline="always")
def _or_shifted(
    o: NDArray[np.uint64], d: NDArray[np.uint64], shift: int, i0: int, i1: int, sh: int
) -> None:
    """``o[i] |= (d >> sh)[shift + i]`` for i in [i0, i1), d read as one bit string.
    (Loops over slices from 0: indices the compiler knows are not negative vectorise.)"""
    n = i1 - i0
    ov = o[i0:i1]
    if sh == 0:
        dv = d[shift + i0 : shift + i1]
        for k in range(n):
            ov[k] |= dv[k]
    else:
        lo = np.uint64(sh)
        hi = np.uint64(64 - sh)
        dv = d[shift + i0 : shift + i1 + 1]
        for k in range(n):
            ov[k] |= (dv[k] >> lo) | (dv[k + 1] << hi)


@numba.njit(cache=True, nogil=True)
def _free_packbits(occupied: NDArray[np.uint64], nx: int, words: int, ny: int) -> NDArray[np.uint8]:
    """``np.packbits`` (big bit order) of the complement of (S, nx * words) packed rows."""
    S = occupied.shape[0]
    nbytes = (ny + 7) // 8
    out = np.empty((S, nx, nbytes), dtype=np.uint8)
    for s in range(S):
        for x in range(nx):
            for k in range(nbytes):
                word = ~occupied[s, x * words + (k >> 3)]
                byte = (word >> np.uint64(8 * (k & 7))) & np.uint64(0xFF)
                # reverse the bits of the byte: cell 8k is bit 0 here, bit 7 in packbits
                byte = ((byte & np.uint64(0xF0)) >> np.uint64(4)) | (
                    (byte & np.uint64(0x0F)) << np.uint64(4)
                )
                byte = ((byte & np.uint64(0xCC)) >> np.uint64(2)) | (
                    (byte & np.uint64(0x33)) << np.uint64(2)
                )
                byte = ((byte & np.uint64(0xAA)) >> np.uint64(1)) | (
                    (byte & np.uint64(0x55)) << np.uint64(1)
                )
                out[s, x, k] = np.uint8(byte)
            tail = ny % 8
            if tail:  # cells past ny are 0 in packbits
                out[s, x, nbytes - 1] &= np.uint8((0xFF << (8 - tail)) & 0xFF)
    return out


def free_bits_by_sets(
    e: BoolArray,
    occupancy: BoolArray,
    centre: int,
    *,
    outside: int = 0,
    runs: tuple[NDArray[np.int32], NDArray[np.int64]] | None = None,
    workers: int = 1,
) -> NDArray[np.uint8]:
    """The packed free stack ``CE == 0`` of 0/1 kernels on 0/1 scene bands, exactly.

    e : (nb, nx, ny) bool obstacles per band; occupancy : (P, M, nb, K, K) bool robot cells,
    the robot origin at cell (centre, centre); outside : 0 (outside the grid is free) or 1
    (an obstacle); runs : ``kernel_runs`` of the kernels, if already known; workers :
    threads (the compiled loops release the GIL). Returns (P, M, nx, ceil(ny / 8)) uint8
    as ``np.packbits`` along y.
    """
    occ = np.asarray(occupancy, dtype=bool)
    P, M, nb, K, _ = occ.shape
    nb_e, nx, ny = e.shape
    if nb_e != nb:
        raise ValueError(f"scene has {nb_e} bands, kernels {nb}")
    if outside not in (0, 1):
        raise ValueError(f"outside must be 0 or 1, got {outside!r}")
    c = int(centre)
    if K != 2 * c + 1:
        raise ValueError(f"kernels of {K} cells need centre {(K - 1) // 2}, got {centre}")
    # The scene padded by c on every side: padded cell (x + c, y + c) is grid cell (x, y).
    # A padded row of ny + 2c cells takes `words` words; the grid's rows take the same
    # stride in the result (reads of a run stay within the first ny + 2c cells of a row).
    words = math.ceil((ny + 2 * c) / _WORD)
    padded = np.full((nb, nx + 2 * c, ny + 2 * c), bool(outside))
    padded[:, c : c + nx, c : c + ny] = e
    scene = pack_rows(padded, words)
    run_list, starts = kernel_runs(occ.reshape(P * M, nb, K, K)) if runs is None else runs
    lengths = np.unique(run_list[:, 3]).astype(np.int64) if run_list.size else np.ones(1, np.int64)
    length_index = np.zeros(K + 1, dtype=np.int64)
    length_index[lengths] = np.arange(lengths.size)
    dil = _run_dilations(scene, lengths)
    occupied = np.zeros((P * M, nx * words), dtype=np.uint64)
    order = np.arange(P * M, dtype=np.int64)
    threads = max(1, min(int(workers), P * M))
    parts = np.array_split(order, threads)
    args = (dil, length_index, run_list, starts)
    full = np.array([0, nx, 0, words], dtype=np.int64)
    if threads == 1:
        _occupied_rows(*args, order, words, occupied, full)
    else:
        with ThreadPoolExecutor(max_workers=threads) as pool:
            jobs = [
                pool.submit(_occupied_rows, *args, part, words, occupied, full) for part in parts
            ]
            for job in jobs:
                job.result()
    return _free_packbits(occupied, nx, words, ny).reshape(P, M, nx, math.ceil(ny / 8))


def work_bytes(nb: int, nx: int, ny: int, centre: int, kernels: int) -> float:
    """Bytes ``free_bits_by_sets`` allocates besides its result (an upper bound: a run
    dilation per possible run length, the occupied rows of every kernel)."""
    words = math.ceil((ny + 2 * centre) / _WORD)
    rows = nx + 2 * centre + 1
    lengths = 2 * centre + 1
    return float(8 * words * (rows * nb * (lengths + 2) + nx * kernels))


def row_taps(
    occupancy: BoolArray,
    fa: BoolArray,
    v_grasp: int,
    levels: tuple[tuple[int, BoolArray], ...] = (),
) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """The weighted kernels A* as taps on row prefix sums (summation by parts along y).

    With ``Q[b, x, y]`` the sum of scene row x of band b before column y, a kernel row w
    gives ``Σ_y w[y] · S[x, q + y] = Σ_{y=0..K} (w[y-1] - w[y]) · Q[x, q + y]`` (w = 0 outside
    the row): one tap per change of weight along the row, integer and exact.

    occupancy, fa : (S, nb, K, K) bool robot and FA cells; A* = 1 on the robot, ``v_grasp``
    on FA and, where a level's mask is set, at least that level's weight (``levels``: (V,
    mask) pairs as ``RobotKernels.fa_levels``). Returns ``taps`` (T, 4) int64 rows (band,
    kernel row x, column y, coefficient), grouped by kernel, and ``starts`` (S + 1,) int64:
    the taps of kernel s are ``taps[starts[s]:starts[s + 1]]``.
    """
    occ = np.ascontiguousarray(occupancy, dtype=bool).view(np.uint8)
    fa_u8 = np.ascontiguousarray(fa, dtype=bool).view(np.uint8)
    shape = occ.shape
    masks = np.zeros((len(levels), *shape), dtype=np.uint8)
    values = np.zeros(len(levels), dtype=np.int64)
    for n, (v, mask) in enumerate(levels):
        masks[n] = np.asarray(mask, dtype=bool).reshape(shape)
        values[n] = int(v)
    return _row_taps(occ, fa_u8, np.int64(v_grasp), masks, values)


@numba.njit(cache=True, nogil=True)
def _row_taps(
    occ: NDArray[np.uint8],
    fa: NDArray[np.uint8],
    v_grasp: np.int64,
    masks: NDArray[np.uint8],
    values: NDArray[np.int64],
) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    S, nb, K, _ = occ.shape
    w = np.zeros(K + 2, dtype=np.int64)  # one kernel row, w[0] = w[K + 1] = 0
    for_count = True
    taps = np.empty((0, 4), dtype=np.int64)
    starts = np.zeros(S + 1, dtype=np.int64)
    for _ in range(2):  # count, then fill
        n = 0
        for s in range(S):
            for b in range(nb):
                for x in range(K):
                    for y in range(K):  # as RobotKernels.band_weights
                        w[y + 1] = v_grasp if fa[s, b, x, y] else np.int64(occ[s, b, x, y])
                    for k in range(values.size):
                        for y in range(K):
                            if masks[k, s, b, x, y] and values[k] > w[y + 1]:
                                w[y + 1] = values[k]
                    for y in range(K + 1):
                        if w[y] != w[y + 1]:
                            if not for_count:
                                taps[n, 0], taps[n, 1], taps[n, 2] = b, x, y
                                taps[n, 3] = w[y] - w[y + 1]
                            n += 1
            starts[s + 1] = n
        if for_count:
            taps = np.empty((n, 4), dtype=np.int64)
            for_count = False
    return taps, starts


@numba.njit(cache=True, nogil=True)
def _row_cells(
    e_row: NDArray[np.uint64], t_row: NDArray[np.uint64], c0: int, c1: int, out: NDArray[np.int64]
) -> int:
    """Columns y in [c0, c1) with the bit of ``~e_row & t_row`` set, into ``out``; their
    number."""
    n = 0
    for w in range(c0 >> 6, ((c1 - 1) >> 6) + 1):
        word = ~e_row[w] & t_row[w]
        y = w << 6
        while word:
            if word & np.uint64(0xFF) == 0:
                word >>= np.uint64(8)
                y += 8
                continue
            if word & np.uint64(1) and c0 <= y < c1:
                out[n] = y
                n += 1
            word >>= np.uint64(1)
            y += 1
    return n


@numba.njit(cache=True, nogil=True)
def _boundary_counts(
    occ_e: NDArray[np.uint64],
    occ_t: NDArray[np.uint64],
    kernels: NDArray[np.int64],
    words: int,
    window: NDArray[np.int64],
    out: NDArray[np.int64],
) -> None:
    """out[s]: cells of the window free of E but touching T (``~occ_e & occ_t``)."""
    r0, r1, c0, c1 = window[0], window[1], window[2], window[3]
    ys = np.empty(max(c1 - c0, 1), dtype=np.int64)
    for s in kernels:
        n = 0
        for x in range(r0, r1):
            row = slice(x * words, (x + 1) * words)
            n += _row_cells(occ_e[s, row], occ_t[s, row], c0, c1, ys)
        out[s] = n


@numba.njit(cache=True, nogil=True)
def _boundary_values(
    occ_e: NDArray[np.uint64],
    occ_t: NDArray[np.uint64],
    kernels: NDArray[np.int64],
    words: int,
    window: NDArray[np.int64],
    first: NDArray[np.int64],
    prefix: NDArray[np.int32],
    row_length: int,
    offsets: NDArray[np.int64],
    coefs: NDArray[np.int64],
    tap_starts: NDArray[np.int64],
    out_i: NDArray[np.int32],
    out_j: NDArray[np.int32],
    out_v: NDArray[np.int64],
) -> None:
    """The boundary cells of each listed kernel s (from index ``first[s]``, in row, column
    order) and their values: the kernel's taps on the prefix sums, a tap at a time over
    every cell of the kernel."""
    r0, r1, c0, c1 = window[0], window[1], window[2], window[3]
    ys = np.empty(max(c1 - c0, 1), dtype=np.int64)
    for s in kernels:
        n0 = first[s]
        n = n0
        for x in range(r0, r1):
            row = slice(x * words, (x + 1) * words)
            k = _row_cells(occ_e[s, row], occ_t[s, row], c0, c1, ys)
            for q in range(k):
                out_i[n] = x
                out_j[n] = ys[q]
                n += 1
        cells = n - n0
        if cells == 0:
            continue
        # unsigned indices from 0: no check for negative indices in the inner loop
        base = np.empty(cells, dtype=np.uint64)
        for q in range(cells):
            base[q] = np.uint64(out_i[n0 + q] * row_length + out_j[n0 + q])
        acc = np.zeros(cells, dtype=np.int64)
        for t in range(tap_starts[s], tap_starts[s + 1]):
            pv = prefix[offsets[t] :]
            cf = coefs[t]
            for q in range(cells):
                acc[q] += cf * np.int64(pv[base[q]])
        out_v[n0:n] = acc


def _occupied(
    scene: BoolArray,
    outside: int,
    centre: int,
    run_list: NDArray[np.int32],
    starts: NDArray[np.int64],
    words: int,
    S: int,
    window: NDArray[np.int64],
    workers: int,
) -> NDArray[np.uint64]:
    """(S, nx * words) packed rows of the poses where the kernels' runs meet ``scene``
    (the rows and words of ``window`` only, 0 elsewhere)."""
    nb, nx, ny = scene.shape
    c = int(centre)
    padded = np.full((nb, nx + 2 * c, ny + 2 * c), bool(outside))
    padded[:, c : c + nx, c : c + ny] = scene
    packed = pack_rows(padded, words)
    lengths = np.unique(run_list[:, 3]).astype(np.int64) if run_list.size else np.ones(1, np.int64)
    length_index = np.zeros(2 * c + 2, dtype=np.int64)
    length_index[lengths] = np.arange(lengths.size)
    dil = _run_dilations(packed, lengths)
    occupied = np.zeros((S, nx * words), dtype=np.uint64)
    _in_threads(
        lambda part: _occupied_rows(
            dil, length_index, run_list, starts, part, words, occupied, window
        ),
        S,
        workers,
    )
    return occupied


@numba.njit(cache=True, nogil=True)
def _own_and_near(
    occ_x: NDArray[np.uint64],
    kernels: NDArray[np.int64],
    words: int,
    window: NDArray[np.int64],
    own: NDArray[np.uint64],
    near: NDArray[np.uint64],
) -> None:
    """From the occupied rows of the grid grown by one cell (pose (x, y) of the grid at
    (x + 1, y + 1)): ``own`` each grid pose's bit, ``near`` the OR over its 3 x 3
    neighbours, in the grid's rows and words of ``window`` (r0, r1, w0, w1)."""
    r0, r1, w0, w1 = window[0], window[1], window[2], window[3]
    for s in kernels:
        for x in range(r0, r1):
            mid = occ_x[s, (x + 1) * words : (x + 2) * words]
            for w in range(w0, w1):
                acc = np.uint64(0)
                for dx in range(3):
                    row = occ_x[s, (x + dx) * words : (x + dx + 1) * words]
                    for dy in range(3):
                        acc |= _shifted_word(row, w, dy)
                own[s, x * words + w] = _shifted_word(mid, w, 1)
                near[s, x * words + w] = acc


def _in_threads(fn: Callable[[NDArray[np.int64]], None], S: int, workers: int) -> None:
    """``fn`` on the kernels 0 .. S-1, split into ``workers`` contiguous parts in threads."""
    threads = max(1, min(int(workers), S))
    parts = np.array_split(np.arange(S, dtype=np.int64), threads)
    if threads == 1:
        fn(parts[0])
        return
    with ThreadPoolExecutor(max_workers=threads) as pool:
        for job in [pool.submit(fn, part) for part in parts]:
            job.result()


def boundary_by_sets(
    e: BoolArray,
    ae: NDArray[np.integer],
    occupancy: BoolArray,
    fa: BoolArray,
    v_grasp: int,
    centre: int,
    *,
    levels: tuple[tuple[int, BoolArray], ...] = (),
    outside: int = 0,
    window: tuple[int, int, int, int] | None = None,
    workers: int = 1,
) -> tuple[NDArray[np.uint8], tuple[NDArray[np.int32], ...], NDArray[np.int64]]:
    """The free stack and the grasp boundary ``CE = 0 ∧ ACE > 0`` with ACE, exactly.

    CE = Σ A*·E is 0 iff no robot cell (weight > 0) meets an obstacle, and ACE = Σ A*·AE*
    is > 0 iff some robot cell meets a cell with AE* > 0 (non-negative weights): both are
    bit-set questions. ACE itself is needed on the boundary cells only: the kernel's taps
    (``row_taps``) on the row prefix sums of AE*, integer arithmetic.

    e : (nb, nx, ny) bool obstacles; ae : (nb, nx, ny) non-negative integer AE*;
    occupancy, fa : (P, M, nb, K, K) bool robot and FA cells, v_grasp and levels their
    weights (``row_taps``, V >= 1); centre : c (K = 2c + 1); outside : 0 or 1,
    the value of E* and AE* outside the grid; window : (r0, r1, c0, c1), the poses
    evaluated (default: every cell; poses outside it are not free); workers : threads.
    Returns the packed free stack (P, M, nx, ceil(ny / 8)) uint8, the boundary's (p, m, i,
    j) int32 arrays in (p, m, i, j) order and its ACE (n,) int64.
    """
    occ = np.asarray(occupancy, dtype=bool)
    P, M, nb, K, _ = occ.shape
    S = P * M
    nb_e, nx, ny = e.shape
    if nb_e != nb or ae.shape != e.shape:
        raise ValueError(f"scene has {nb_e} bands and AE* {ae.shape}, kernels {nb} bands")
    if outside not in (0, 1):
        raise ValueError(f"outside must be 0 or 1, got {outside!r}")
    if int(v_grasp) < 1 or any(int(v) < 1 for v, _ in levels) or (ae < 0).any():
        raise ValueError("the weights must be >= 1 and AE* non-negative")
    c = int(centre)
    if K != 2 * c + 1:
        raise ValueError(f"kernels of {K} cells need centre {(K - 1) // 2}, got {centre}")
    r0, r1, c0, c1 = window if window is not None else (0, nx, 0, ny)
    if not (0 <= r0 < r1 <= nx and 0 <= c0 < c1 <= ny):
        raise ValueError(f"window {window} is not inside the {nx} x {ny} grid")
    words = math.ceil((ny + 2 + 2 * c) / _WORD)  # rows of the grid grown by one cell
    shape = (S, nb, K, K)
    fa_b = np.asarray(fa, dtype=bool).reshape(shape)
    occ = occ.reshape(shape)
    robot = occ | fa_b
    for _, mask in levels:
        robot |= np.asarray(mask, dtype=bool).reshape(shape)
    run_list, starts = kernel_runs(robot)
    if _touch_within_dilation(e, ae, outside):
        # AE* > 0 only where E* is or next to it: a pose touches it only if a neighbouring
        # pose meets E*. The poses of the grid grown by one cell against E* (padded by a
        # cell of `outside`), then each pose's own bit and the OR of its 3 x 3 neighbours.
        grown = np.full((nb, nx + 2, ny + 2), bool(outside))
        grown[:, 1:-1, 1:-1] = e
        win_x = np.array([r0, r1 + 2, c0 // _WORD, min(words, (c1 + 1) // _WORD + 1)])
        occ_x = _occupied(grown, outside, c, run_list, starts, words, S, win_x, workers)
        occ_e = np.zeros((S, nx * words), dtype=np.uint64)
        occ_t = np.zeros((S, nx * words), dtype=np.uint64)
        win_g = np.array([r0, r1, c0 // _WORD, (c1 - 1) // _WORD + 1], dtype=np.int64)
        _in_threads(lambda part: _own_and_near(occ_x, part, words, win_g, occ_e, occ_t), S, workers)
        exact_touch = False
    else:
        win_words = np.array([r0, r1, c0 // _WORD, (c1 - 1) // _WORD + 1], dtype=np.int64)
        occ_e = _occupied(e, outside, c, run_list, starts, words, S, win_words, workers)
        occ_t = _occupied(ae > 0, outside, c, run_list, starts, words, S, win_words, workers)
        exact_touch = True
    # row prefix sums of the padded AE* (int32 while no row sum can overflow it, else int64)
    rows, row_length = nx + 2 * c, ny + 2 * c + 1
    top = max(int(ae.max(initial=0)), outside) * (ny + 2 * c)
    sums_dtype = np.int32 if top < 2**31 else np.int64
    padded = np.full((nb, rows, ny + 2 * c), outside, dtype=sums_dtype)
    padded[:, c : c + nx, c : c + ny] = ae
    prefix = np.zeros((nb, rows, row_length), dtype=sums_dtype)
    np.cumsum(padded, axis=2, out=prefix[:, :, 1:])
    taps, tap_starts = row_taps(occ, fa_b, v_grasp, levels)
    # each ACE value is a sum of taps x prefix sums: bounded by sum|tap| x the largest sum
    if int(np.abs(taps[:, 3]).astype(object).sum()) * top >= 2**63:
        raise ValueError("AE* and the kernel weights are too large for 64-bit ACE values")
    offsets = (taps[:, 0] * rows + taps[:, 1]) * row_length + taps[:, 2]
    coefs = np.ascontiguousarray(taps[:, 3])
    win = np.array([r0, r1, c0, c1], dtype=np.int64)
    counts = np.zeros(S, dtype=np.int64)
    _in_threads(lambda part: _boundary_counts(occ_e, occ_t, part, words, win, counts), S, workers)
    first = np.zeros(S + 1, dtype=np.int64)
    np.cumsum(counts, out=first[1:])
    total = int(first[-1])
    out_i = np.empty(total, dtype=np.int32)
    out_j = np.empty(total, dtype=np.int32)
    out_v = np.empty(total, dtype=np.int64)
    pf = prefix.reshape(-1)
    _in_threads(
        lambda part: _boundary_values(
            occ_e,
            occ_t,
            part,
            words,
            win,
            first,
            pf,
            row_length,
            offsets,
            coefs,
            tap_starts,
            out_i,
            out_j,
            out_v,
        ),
        S,
        workers,
    )
    kernel = np.repeat(np.arange(S, dtype=np.int32), counts)
    if not exact_touch:  # the neighbours' test is wider: keep the cells with ACE > 0
        keep = out_v > 0
        kernel, out_i, out_j, out_v = kernel[keep], out_i[keep], out_j[keep], out_v[keep]
    out_p, out_m = np.divmod(kernel, np.int32(M))
    free_bits = _free_packbits(occ_e, nx, words, ny).reshape(P, M, nx, math.ceil(ny / 8))
    if window is not None:
        inside = np.zeros((nx, ny), dtype=bool)
        inside[r0:r1, c0:c1] = True
        free_bits &= np.packbits(inside, axis=-1)
    return free_bits, (out_p, out_m, out_i, out_j), out_v
