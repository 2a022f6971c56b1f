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
from concurrent.futures import ThreadPoolExecutor

import numba
import numpy as np
from numpy.typing import NDArray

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
) -> None:
    """OR of the shifted run dilations of each listed kernel s into ``out[s]``.

    dil : (nl, nb, (rows + 1) * words) from ``_run_dilations``; out : (S, nx * words), the
    packed rows of the grid with the same row length as ``dil`` (only the first
    ``ceil(ny / 64)`` of its ``words`` are meaningful). Every run is one pass over a
    contiguous block: run (b, a_x, a_y, L) reads the rows from a_x on, a_y bits further.
    """
    n = out.shape[1]
    for s in kernels:
        o = out[s]
        for r in range(starts[s], starts[s + 1]):
            d = dil[length_index[runs[r, 3]], runs[r, 0]]
            ay = runs[r, 2]
            base = runs[r, 1] * words + (ay >> 6)
            sh = ay & 63
            if sh == 0:
                for i in range(n):
                    o[i] |= d[base + i]
            else:
                lo = np.uint64(sh)
                hi = np.uint64(64 - sh)
                for i in range(n):
                    o[i] |= (d[base + i] >> lo) | (d[base + i + 1] << hi)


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
    if threads == 1:
        _occupied_rows(*args, order, words, occupied)
    else:
        with ThreadPoolExecutor(max_workers=threads) as pool:
            jobs = [pool.submit(_occupied_rows, *args, part, words, occupied) for part in parts]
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
