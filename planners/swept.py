"""The C-space cells a sampled motion passes through between its samples.

A path is checked at samples a few centimetres apart; the C-space answers for the cell
(x, y, θ) each sample falls in. Between two consecutive samples the motion can pass through
a cell neither sample is in — cutting the corner of an occupied cell — so a path whose
samples are all free may still cross an occupied cell. ``crossing_poses`` returns one pose
in each such intermediate cell, so that checking them together with the samples checks
every cell the motion visits (the motion between two samples taken as the straight line in
(x, y, θ), θ the short way round: over a 5 cm sample step on a 2.7 m turning radius the arc
leaves that line by 0.1 mm, inside the C-space's soundness slack).

Cells are the C-space's: position cells of ``resolution_m`` from ``origin_m`` (the cell of a
point is ``floor((p - origin) / resolution)``), orientation cells of width 2π/M centred on
θ_m = -π + 2πm/M (the nearest orientation). Units: metres and radians.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from planners.poses import BoolArray, FloatArray, wrap_angles

IntArray = NDArray[np.int64]
CollisionFn = Callable[[FloatArray], BoolArray]


@dataclass(frozen=True)
class CellLattice:
    """The cells of a C-space: ``origin_m`` (x, y) of cell (0, 0)'s corner, square cells of
    ``resolution_m``, and ``n_theta`` orientation cells centred on -π + 2πm/M."""

    origin_m: tuple[float, float]
    resolution_m: float
    n_theta: int


def crossing_poses(paths: FloatArray, cells: CellLattice) -> tuple[FloatArray, IntArray]:
    """Poses in the cells the motions between consecutive samples pass through, other than
    the cells of the samples themselves.

    paths : (n, m, 3) n sampled paths of m poses (x_m, y_m, θ_rad), or (m, 3) one path.
    Returns ``(extra (e, 3), arrival (e,))``: one pose inside each intermediate cell, and
    the flat index ``i * m + j`` of the sample ``j`` of path ``i`` whose incoming motion
    (from sample ``j - 1``) passes through it; in path order (``arrival`` non-decreasing,
    and along each motion in the order it passes them).
    """
    p = np.asarray(paths, dtype=float)
    if p.ndim == 2:
        p = p[None]
    if p.ndim != 3 or p.shape[2] != 3:
        raise ValueError(f"paths must have shape (n, m, 3) or (m, 3), got {np.shape(paths)}")
    n, m = p.shape[:2]
    if m < 2:
        return np.empty((0, 3)), np.empty(0, dtype=np.int64)
    a, b = p[:, :-1], p[:, 1:]
    res = float(cells.resolution_m)
    per_rad = cells.n_theta / (2.0 * math.pi)
    dyaw = wrap_angles(b[..., 2] - a[..., 2])
    # continuous cell coordinates: the cell is floor(coordinate) on every axis
    ua = np.stack(
        [
            (a[..., 0] - cells.origin_m[0]) / res,
            (a[..., 1] - cells.origin_m[1]) / res,
            (a[..., 2] + math.pi) * per_rad + 0.5,
        ],
        axis=-1,
    )
    du = np.stack(
        [(b[..., 0] - a[..., 0]) / res, (b[..., 1] - a[..., 1]) / res, dyaw * per_rad], -1
    )
    ub = ua + du
    ca, cb = np.floor(ua), np.floor(ub)
    steps = int(np.abs(cb - ca).max(initial=0.0))
    if steps > 1:
        # a motion longer than a cell on some axis: split every motion into pieces that
        # cross at most one boundary per axis; the split points are samples to check too
        return _crossings_split(p, cells, steps + 1)
    # the parameter t in (0, 1) where each axis crosses its boundary (inf: it does not)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.where(ca != cb, (np.maximum(ca, cb) - ua) / du, np.inf)
    t.sort(axis=-1)
    mids = np.stack([0.5 * (t[..., 0] + t[..., 1]), 0.5 * (t[..., 1] + t[..., 2])], axis=-1)
    valid = np.isfinite(mids)  # (n, m-1, 2): a third crossing makes the second cell valid
    if not valid.any():
        return np.empty((0, 3)), np.empty(0, dtype=np.int64)
    pi, ji, ki = np.nonzero(valid)
    tm = mids[pi, ji, ki][:, None]
    a_sel = a[pi, ji]
    out = np.empty((pi.size, 3))
    out[:, :2] = a_sel[:, :2] + tm * (b[pi, ji, :2] - a_sel[:, :2])
    out[:, 2] = wrap_angles(a_sel[:, 2] + tm[:, 0] * dyaw[pi, ji])
    return out, (pi * m + ji + 1).astype(np.int64)


def _crossings_split(p: FloatArray, cells: CellLattice, k: int) -> tuple[FloatArray, IntArray]:
    """``crossing_poses`` of paths (n, m, 3) whose motions are first cut into ``k`` pieces."""
    n, m = p.shape[:2]
    a, b = p[:, :-1], p[:, 1:]
    dyaw = wrap_angles(b[..., 2] - a[..., 2])
    f = (np.arange(k) / k)[None, None, :, None]  # (1, 1, k, 1)
    fine = np.empty((n, m - 1, k, 3))
    fine[..., :2] = a[:, :, None, :2] + f * (b - a)[:, :, None, :2]
    fine[..., 2] = wrap_angles(a[:, :, None, 2] + f[..., 0] * dyaw[..., None])
    dense = np.concatenate([fine.reshape(n, (m - 1) * k, 3), p[:, -1:]], axis=1)
    extra, arrival = crossing_poses(dense, cells)
    # the split points (not the original samples) are poses to check as well
    split = fine[:, :, 1:].reshape(-1, 3)
    into = np.arange(n)[:, None] * m + np.arange(1, m)[None, :]  # (n, m-1): sample j+1
    split_arrival = np.repeat(into.reshape(-1), k - 1)
    dense_m = (m - 1) * k + 1
    row, col = np.divmod(arrival, dense_m)
    back = row * m + (col + k - 1) // k  # dense sample -> the original sample it leads to
    # in path order (the callers settle doubtful poses in order and stop at a collision):
    # a split point by its place in the dense path, a crossing just before the sample
    # its motion arrives at
    split_at = (
        np.arange(n)[:, None, None] * dense_m
        + np.arange(m - 1)[None, :, None] * k
        + np.arange(1, k)[None, None, :]
    ).reshape(-1)
    order = np.argsort(np.concatenate([split_at, arrival - 0.5]), kind="stable")
    poses = np.vstack([split, extra])[order]
    return poses, np.concatenate([split_arrival, back]).astype(np.int64)[order]


def free_along(fn: CollisionFn, paths: FloatArray, cells: CellLattice | None) -> BoolArray:
    """(n, m) bool: which samples of ``paths`` (n, m, 3) are free *and reached* freely — a
    sample also counts as colliding when the motion into it from the previous sample
    crosses a cell ``fn`` calls occupied. ``cells`` is the lattice of ``fn``'s C-space
    (None: the samples alone are checked, as for an exact test)."""
    p = np.asarray(paths, dtype=float)
    n, m = p.shape[:2]
    free = np.asarray(fn(p.reshape(-1, 3)), dtype=bool).copy()
    if cells is not None and m > 1:
        extra, arrival = crossing_poses(p, cells)
        if extra.shape[0]:
            ok = np.asarray(fn(extra), dtype=bool)
            free[arrival[~ok]] = False
    return free.reshape(n, m)


def lattice_of(fn: object) -> CellLattice | None:
    """The cell lattice of a collision test (its ``cells`` attribute), None if it has none
    (an exact test, whose answers are not per cell)."""
    cells = getattr(fn, "cells", None)
    return cells if isinstance(cells, CellLattice) else None
