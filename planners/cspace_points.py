"""The collision-only C-space (``CE == 0``) answered pose by pose, exactly, in numpy.

A plan asks a navigation C-space a few thousand poses, spread over nearly every orientation;
computing the whole stack (``planners.bitset_cspace``, compiled) costs little once numba is
loaded, but loading it costs more than a whole plan. So the kept C-space answers the poses
it is asked directly, with the bit sets' own rule (thesis eq. 4.6 by sets): pose q of kernel
s is occupied iff some run of robot cells (band b, kernel row a_x, first column a_y, length
L) covers an obstacle cell of the padded scene row ``q_x + a_x`` in ``[q_y + a_y, q_y + a_y +
L)``. With ``P[b, x, y]`` the number of obstacle cells of padded row x before column y, that
is ``P[b, x, q_y + a_y + L] - P[b, x, q_y + a_y] > 0``: integer arithmetic, so the answer is
the full stack's bit, exactly (a test compares both). A pose whose runs' bounding box holds
no obstacle cell in any band is free without its runs: four reads a band from the scene's
summed-area table (``clear_of_obstacles``: the poses in the open).

``PointwiseFreeBits`` answers look-ups this way and, once it has been asked more than
``MATERIALISE_POSES`` poses (a search's free grid, say), computes the whole stack once and
looks the bits up from then on. ``DenseFreeBits`` holds a computed stack.
"""

from __future__ import annotations

import math
import os
import threading
from dataclasses import InitVar, dataclass, field

import numpy as np
from numpy.typing import NDArray

from planners.poses import BoolArray

#: Poses answered one by one before the whole stack is computed (about 0.1 s of look-ups).
MATERIALISE_POSES = 100_000
#: Poses evaluated per numpy batch (keeps the temporary arrays in the cache).
_BATCH_POSES = 2048


#: Kernel cells whose runs ``kernel_runs`` finds per block (small temporaries, reused).
_RUN_BLOCK_CELLS = 1 << 17


def kernel_runs(occupancy: BoolArray) -> tuple[NDArray[np.int32], NDArray[np.int64]]:
    """The runs of robot cells along y of every kernel (numpy).

    occupancy : (S, nb, K, K) bool kernels. Returns ``runs`` (R, 4) int32 rows (band, a_x,
    a_y, length), grouped by kernel (in band, row, column order within a kernel), and
    ``starts`` (S + 1,) int64: the runs of kernel s are ``runs[starts[s]:starts[s + 1]]``.
    The same runs as ``planners.bitset_cspace.kernel_runs`` (which orders them by length).

    Each row, a cleared cell before and after it, changes value at the first cell of a
    run and one past its last, in pairs: one comparison per cell, over the rows of a block
    of kernels laid end to end.
    """
    occ = np.asarray(occupancy, dtype=bool)
    S, nb, K, width = occ.shape
    per_kernel = nb * K  # rows of a kernel
    block = max(1, _RUN_BLOCK_CELLS // max(1, per_kernel * (width + 2)))
    padded = np.zeros((min(S, block) * per_kernel, width + 2), dtype=bool)
    found = []
    for s0 in range(0, S, block):
        s1 = min(S, s0 + block)
        rows = padded[: (s1 - s0) * per_kernel]
        rows[:, 1:-1] = occ[s0:s1].reshape(-1, width)
        # the changes along the rows laid end to end (their cleared ends never differ):
        # change f lies between cells f and f + 1 of the flat rows, in row f // (width + 2)
        flat = rows.reshape(-1)
        change = np.flatnonzero(flat[1:] != flat[:-1])
        row, y = np.divmod(change[0::2], width + 2)
        kernel_band, x = np.divmod(row, K)
        s, b = np.divmod(kernel_band, nb)
        run = np.empty((row.size, 5), dtype=np.int64)
        run[:, 0], run[:, 1], run[:, 2], run[:, 3] = b, x, y, change[1::2] - change[0::2]
        run[:, 4] = s + s0
        found.append(run)
    every = np.concatenate(found) if found else np.zeros((0, 5), np.int64)
    runs = every[:, :4].astype(np.int32)
    starts = np.zeros(S + 1, dtype=np.int64)
    np.cumsum(np.bincount(every[:, 4], minlength=S), out=starts[1:])
    return runs, starts


def stack_runs(
    occupancy: BoolArray, half_turn: bool = False
) -> tuple[NDArray[np.int32], NDArray[np.int64]]:
    """``kernel_runs`` of a (P, M, nb, K, K) stack flattened to its P * M kernels (kernel
    p * M + m). With ``half_turn`` (orientation m + M/2 the point reflection of m) the runs
    of the first half of each spread are found and reflected for the second: run (b, x, y,
    L) of a kernel is (b, K - 1 - x, K - y - L, L) of its reflection, and those come in the
    reverse order within a band (the same runs in the same order as ``kernel_runs``)."""
    occ = np.asarray(occupancy, dtype=bool)
    P, M, nb, K, _ = occ.shape
    if not (half_turn and M % 2 == 0 and M > 1):
        return kernel_runs(occ.reshape(P * M, nb, K, K))
    half = M // 2
    parts, counts = [], []
    for p in range(P):
        runs, starts = kernel_runs(occ[p, :half])
        n = np.diff(starts)
        parts += [runs, reflected_runs(runs, starts, K, nb)]
        counts += [n, n]
    starts = np.zeros(P * M + 1, dtype=np.int64)
    np.cumsum(np.concatenate(counts), out=starts[1:])
    return np.concatenate(parts), starts


def reflected_runs(
    runs: NDArray[np.int32], starts: NDArray[np.int64], size: int, nb: int
) -> NDArray[np.int32]:
    """The ``kernel_runs`` of the point reflections of the kernels (cell (x, y) to (K - 1 -
    x, K - 1 - y), K = ``size``), kernel by kernel in the same order (so with the same
    ``starts``): run (b, x, y, L) becomes (b, K - 1 - x, K - y - L, L), and within a
    kernel and band the reflected runs come in the reverse order (rows and columns both
    turn round), so each (kernel, band) group of runs is read backwards."""
    n = runs.shape[0]
    if n == 0:
        return runs.copy()
    kernel = np.repeat(np.arange(starts.size - 1, dtype=np.int64), np.diff(starts))
    key = kernel * nb + runs[:, 0]  # non-decreasing: runs come by kernel, then band
    edges = np.flatnonzero(key[1:] != key[:-1]) + 1
    first = np.concatenate(([0], edges))  # each group's first run and one past its last
    stop = np.concatenate((edges, [n]))
    size_of = stop - first
    back = np.repeat(first + stop - 1, size_of) - np.arange(n)  # read each group backwards
    out = runs[back]
    out[:, 1] = size - 1 - out[:, 1]
    out[:, 2] = size - out[:, 2] - out[:, 3]
    return out


@dataclass(frozen=True, eq=False)
class RunStack:
    """A (P, M, nb, K, K) bool kernel stack held as its runs of set cells along the last
    axis (``np.asarray`` of it draws the dense stack, anew on every call).

    shape : (P, M, nb, K, K).
    runs : (R, 4) int32 rows (band b, row a_x, first column a_y, length L), maximal runs,
        grouped by kernel (kernel p * M + m), in band, row, column order within a kernel:
        ``stack_runs`` of the dense stack (read-only).
    starts : (P * M + 1,) int64: the runs of kernel s are ``runs[starts[s]:starts[s + 1]]``.
    """

    shape: tuple[int, int, int, int, int]
    runs: NDArray[np.int32]
    starts: NDArray[np.int64]

    def dense(self) -> BoolArray:
        """The (P, M, nb, K, K) bool stack."""
        P, M, nb, K, W = self.shape
        out = np.zeros(self.shape, dtype=bool)
        kernel = np.repeat(np.arange(P * M, dtype=np.int64), np.diff(self.starts))
        r = self.runs.astype(np.int64)
        head = ((kernel * nb + r[:, 0]) * K + r[:, 1]) * W + r[:, 2]
        ends = np.cumsum(r[:, 3])
        along = np.arange(int(ends[-1]) if ends.size else 0) - np.repeat(ends - r[:, 3], r[:, 3])
        out.reshape(-1)[np.repeat(head, r[:, 3]) + along] = True
        return out

    def __array__(self, dtype: object = None, copy: object = None) -> NDArray[np.generic]:
        a = self.dense()
        return a if dtype is None else a.astype(dtype, copy=False)  # type: ignore[call-overload]


def row_prefix_counts(e: BoolArray, centre: int, outside: int) -> NDArray[np.int32]:
    """(nb, nx + 2c, ny + 2c + 1) int32: obstacle cells of each padded scene row before
    each column; the scene padded by c = ``centre`` on every side with ``outside`` (0 or 1)."""
    nb, nx, ny = e.shape
    c = int(centre)
    padded = np.full((nb, nx + 2 * c, ny + 2 * c), bool(outside))
    padded[:, c : c + nx, c : c + ny] = e
    out = np.zeros((nb, nx + 2 * c, ny + 2 * c + 1), dtype=np.int32)
    np.cumsum(padded, axis=2, dtype=np.int32, out=out[:, :, 1:])
    return out


def run_offsets(
    prefix_shape: tuple[int, int, int], runs: NDArray[np.int32]
) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """Per run of ``kernel_runs``, the flat index into a ``row_prefix_counts`` array of that
    shape of its first cell for the pose (0, 0), and its length: a pose (i, j) adds
    ``i * cols + j`` (``occupied_at``)."""
    _, rows, cols = prefix_shape
    at = (runs[:, 0].astype(np.int64) * rows + runs[:, 1]) * cols + runs[:, 2]
    return at, runs[:, 3].astype(np.int64)


def run_boxes(runs: NDArray[np.int32], starts: NDArray[np.int64], nb: int) -> NDArray[np.int64]:
    """(S, nb, 4) int64: per kernel and band the bounding box (x0, x1, y0, y1) of its runs
    (``kernel_runs``, grouped by kernel and band): at pose (i, j) they lie in the padded
    rows ``i + x0 .. i + x1 - 1`` and columns ``j + y0 .. j + y1 - 1``; (0, 0, 0, 0) for a
    band without runs."""
    S = starts.size - 1
    out = np.zeros((S, nb, 4), dtype=np.int64)
    if runs.shape[0] == 0:
        return out
    kernel = np.repeat(np.arange(S, dtype=np.int64), np.diff(starts))
    key = kernel * nb + runs[:, 0]
    first = np.flatnonzero(np.r_[True, key[1:] != key[:-1]])  # each (kernel, band) group
    flat = out.reshape(S * nb, 4)
    at = key[first]
    flat[at, 0] = np.minimum.reduceat(runs[:, 1], first)
    flat[at, 1] = np.maximum.reduceat(runs[:, 1], first) + 1
    flat[at, 2] = np.minimum.reduceat(runs[:, 2], first)
    flat[at, 3] = np.maximum.reduceat(runs[:, 2] + runs[:, 3], first)
    return out


def area_counts(prefix: NDArray[np.int32]) -> NDArray[np.int32]:
    """(nb, rows + 1, cols) int32 from a ``row_prefix_counts`` array (nb, rows, cols): the
    obstacle cells of the padded scene in rows before X and columns before Y at [b, X, Y]."""
    nb, rows, cols = prefix.shape
    out = np.zeros((nb, rows + 1, cols), dtype=np.int32)
    np.cumsum(prefix, axis=1, out=out[:, 1:])
    return out


def clear_of_obstacles(
    areas: NDArray[np.int32],
    boxes: NDArray[np.int64],
    kernel: NDArray[np.int64],
    i: NDArray[np.int64],
    j: NDArray[np.int64],
) -> BoolArray:
    """(k,) bool: pose k (grid cell (i[k], j[k]), kernel index kernel[k]) has no obstacle
    cell in the bounding box of its runs in any band (``areas`` from ``area_counts``,
    ``boxes`` from ``run_boxes``), four reads a band: such a pose is free (every run lies
    in its band's box). A pose not clear may be free or not (``occupied_at`` decides)."""
    nb, rows, cols = areas.shape
    box = boxes[kernel]  # (k, nb, 4)
    r0 = (np.asarray(i, np.int64)[:, None] + box[..., 0]) * cols
    r1 = (np.asarray(i, np.int64)[:, None] + box[..., 1]) * cols
    c0 = np.asarray(j, np.int64)[:, None] + box[..., 2]
    c1 = np.asarray(j, np.int64)[:, None] + box[..., 3]
    band = (np.arange(nb, dtype=np.int64) * (rows * cols))[None, :]
    flat = areas.reshape(-1)
    count = (
        flat[band + r1 + c1] - flat[band + r0 + c1] - flat[band + r1 + c0] + flat[band + r0 + c0]
    )
    clear: BoolArray = ~(count != 0).any(axis=1)
    return clear


def occupied_at(
    prefix: NDArray[np.int32],
    runs: NDArray[np.int32],
    starts: NDArray[np.int64],
    kernel: NDArray[np.int64],
    i: NDArray[np.int64],
    j: NDArray[np.int64],
    offsets_of_runs: tuple[NDArray[np.int64], NDArray[np.int64]] | None = None,
) -> BoolArray:
    """(k,) bool: pose k at grid cell (i[k], j[k]) with kernel index kernel[k] has a robot
    cell on an obstacle (``prefix`` from ``row_prefix_counts``; runs from ``kernel_runs``;
    ``offsets_of_runs``: their ``run_offsets``, if already known)."""
    k = i.size
    out = np.zeros(k, dtype=bool)
    _, rows, cols = prefix.shape
    flat = prefix.reshape(-1)
    run_at, run_len = (
        offsets_of_runs if offsets_of_runs is not None else run_offsets(prefix.shape, runs)
    )
    for a in range(0, k, _BATCH_POSES):
        sl = slice(a, min(k, a + _BATCH_POSES))
        first, count = starts[kernel[sl]], starts[kernel[sl] + 1] - starts[kernel[sl]]
        total = int(count.sum())
        if total == 0:
            continue
        offsets = np.zeros(count.size, dtype=np.int64)
        np.cumsum(count[:-1], out=offsets[1:])
        pose = np.repeat(np.arange(count.size), count)
        run = np.repeat(first - offsets, count) + np.arange(total)
        base = run_at[run] + (np.asarray(i[sl], np.int64) * cols + j[sl])[pose]
        hit = flat[base + run_len[run]] > flat[base]
        out[sl] = np.bincount(pose[hit], minlength=count.size) > 0
    return out


class DenseFreeBits:
    """A computed free stack: (P, M, nx, ceil(ny / 8)) uint8, ``np.packbits`` along y."""

    def __init__(self, packed: NDArray[np.uint8]):
        self.packed = packed

    def lookup(
        self, p: int, m: NDArray[np.int64], i: NDArray[np.int64], j: NDArray[np.int64]
    ) -> BoolArray:
        """(k,) bool free bits of spread p, orientations m, cells (i, j)."""
        byte = self.packed[p, m, i, j >> 3]
        return ((byte >> (7 - (j & 7))) & 1).astype(bool)


#: Packed free stacks' bytes a ``PointwiseFreeBits`` may hold at once: its answers' memo (at
#: most the bytes of all but one) and, once computed, the whole stack.
POINTWISE_STACKS = 3


@dataclass(eq=False)
class PointwiseFreeBits:
    """The free stack of 0/1 kernels on 0/1 scene bands, answered pose by pose.

    e : (nb, nx, ny) bool obstacles per band; occupancy : (P, M, nb, K, K) bool robot cells,
    the robot origin at cell (centre, centre), or a ``RunStack`` of them (its runs taken as
    they are, the dense stack drawn only for the whole stack); outside : 0 (outside the grid is free) or 1
    (an obstacle); half_turn : orientation m + M/2 is the point reflection of m
    (``RobotKernels.half_turn``: the runs of half the kernels are found, then reflected). The whole stack (``planners.bitset_cspace.free_bits_by_sets``) is computed
    once ``MATERIALISE_POSES`` poses have been asked, or when ``packed`` is read.
    """

    e: BoolArray
    occupancy: BoolArray | RunStack
    centre: int
    outside: int
    half_turn: bool = False
    asked: int = 0
    dense: DenseFreeBits | None = None
    #: the answers so far (a plan asks many poses again; not pickled): the poses answered as
    #: sorted flat indices ``(kernel * nx + i) * ny + j`` and whether each is free
    known: NDArray[np.int64] = field(default_factory=lambda: np.zeros(0, np.int64), repr=False)
    found_free: BoolArray = field(default_factory=lambda: np.zeros(0, bool), repr=False)
    #: ``row_prefix_counts(e, centre, outside)`` and its ``area_counts``, if already known
    #: (read only)
    prefix_counts: InitVar[NDArray[np.int32] | None] = None
    prefix_areas: InitVar[NDArray[np.int32] | None] = None
    prefix: NDArray[np.int32] = field(init=False, repr=False)
    runs: NDArray[np.int32] = field(init=False, repr=False)
    starts: NDArray[np.int64] = field(init=False, repr=False)
    run_at: tuple[NDArray[np.int64], NDArray[np.int64]] = field(init=False, repr=False)
    #: ``area_counts`` of the prefix and ``run_boxes`` of the runs: poses whose runs' boxes
    #: hold no obstacle are free without their runs (``clear_of_obstacles``)
    areas: NDArray[np.int32] = field(init=False, repr=False)
    boxes: NDArray[np.int64] = field(init=False, repr=False)
    _lock: threading.Lock = field(init=False, repr=False)

    def __post_init__(
        self,
        prefix_counts: NDArray[np.int32] | None = None,
        prefix_areas: NDArray[np.int32] | None = None,
    ) -> None:
        self.prefix = (
            prefix_counts
            if prefix_counts is not None
            else row_prefix_counts(self.e, self.centre, self.outside)
        )
        if isinstance(self.occupancy, RunStack):
            self.runs, self.starts = self.occupancy.runs, self.occupancy.starts
        else:
            self.runs, self.starts = stack_runs(self.occupancy, self.half_turn)
        self.run_at = run_offsets(self.prefix.shape, self.runs)
        self.areas = (
            prefix_areas
            if prefix_counts is not None and prefix_areas is not None
            else area_counts(self.prefix)  # the areas given are those of the prefix given
        )
        self.boxes = run_boxes(self.runs, self.starts, self.e.shape[0])
        self._lock = threading.Lock()

    @property
    def shape(self) -> tuple[int, int, int, int]:
        """(P, M, nx, ny) of the C-space."""
        P, M = self.occupancy.shape[:2]
        return (P, M, self.e.shape[1], self.e.shape[2])

    @property
    def packed(self) -> NDArray[np.uint8]:
        """The whole packed stack (computed on first use)."""
        with self._lock:
            if self.dense is None:
                from planners.bitset_cspace import free_bits_by_sets

                workers = len(os.sched_getaffinity(0)) or 1
                self.dense = DenseFreeBits(
                    free_bits_by_sets(
                        self.e,
                        np.asarray(self.occupancy, dtype=bool),
                        self.centre,
                        outside=self.outside,
                        runs=(self.runs, self.starts),
                        workers=workers,
                    )
                )
            return self.dense.packed

    def lookup(
        self, p: int, m: NDArray[np.int64], i: NDArray[np.int64], j: NDArray[np.int64]
    ) -> BoolArray:
        """(k,) bool free bits of spread p, orientations m, cells (i, j)."""
        if self.dense is None:
            self.asked += int(i.size)
            if self.asked > MATERIALISE_POSES:
                self.packed  # noqa: B018 -- computes the stack
        if self.dense is not None:
            return self.dense.lookup(p, m, i, j)
        kernel = int(p) * self.shape[1] + np.asarray(m, dtype=np.int64)
        _, _, nx, ny = self.shape
        key = (kernel * nx + i) * ny + j
        with self._lock:
            known, found = self.known, self.found_free
            if known.size:
                at = np.minimum(np.searchsorted(known, key), known.size - 1)
                was_known = known[at] == key
                free = was_known & found[at]
            else:
                was_known = np.zeros(key.size, dtype=bool)
                free = np.zeros(key.size, dtype=bool)
            new = np.flatnonzero(~was_known)
            if new.size:
                k_new, i_new, j_new = kernel[new], i[new], j[new]
                occupied = np.zeros(new.size, dtype=bool)
                near = np.flatnonzero(
                    ~clear_of_obstacles(self.areas, self.boxes, k_new, i_new, j_new)
                )
                if near.size:
                    occupied[near] = occupied_at(
                        self.prefix,
                        self.runs,
                        self.starts,
                        k_new[near],
                        i_new[near],
                        j_new[near],
                        self.run_at,
                    )
                free[new] = ~occupied
                self._remember(key[new], ~occupied)
        return free

    def _remember(self, keys: NDArray[np.int64], free: BoolArray) -> None:
        """Add answers to the memo, which holds at most the bytes of ``POINTWISE_STACKS - 1``
        packed stacks (9 bytes an answer): beyond that it forgets the older answers."""
        keys, first = np.unique(keys, return_index=True)
        limit = int((POINTWISE_STACKS - 1) * math.prod(packed_shape(self.shape)) // 9)
        known, found = self.known, self.found_free
        if known.size + keys.size > limit:
            known, found = known[:0], found[:0]
            if keys.size > limit:
                keys, first = keys[:limit], first[:limit]
        # the new keys (sorted, none known) merged in: ``np.insert`` at their places,
        # shared by both arrays
        at = np.searchsorted(known, keys) + np.arange(keys.size)
        old = np.ones(known.size + keys.size, dtype=bool)
        old[at] = False
        merged_keys = np.empty(old.size, dtype=np.int64)
        merged_keys[at], merged_keys[old] = keys, known
        merged_free = np.empty(old.size, dtype=bool)
        merged_free[at], merged_free[old] = free[first], found
        self.known, self.found_free = merged_keys, merged_free

    def __getstate__(self) -> dict[str, object]:
        state = dict(self.__dict__)
        state.pop("_lock")
        state["known"] = np.zeros(0, np.int64)  # the answers are recomputed
        state["found_free"] = np.zeros(0, bool)
        return state

    def __setstate__(self, state: dict[str, object]) -> None:
        self.__dict__.update(state)
        self._lock = threading.Lock()


def packed_shape(shape: tuple[int, int, int, int]) -> tuple[int, int, int, int]:
    """The shape of the packed stack of a (P, M, nx, ny) C-space."""
    P, M, nx, ny = shape
    return (P, M, nx, math.ceil(ny / 8))
