"""Grasp selection on the grasp boundary (thesis algorithms 4.2-4.4, corollary 3.1).

The grasp boundary is ``CE = 0 ∧ ACE > 0``; a grasp is a configuration of it whose ACE is
the absolute maximum, or a local maximum at or above a threshold ``u`` (corollary 3.1,
algorithms 4.2-4.4). Two readings of "local maximum" (``maxima``):

* ``"xyt"`` (the default): a real maximum over the (x, y, θ) neighbourhood of a boundary
  configuration — no boundary value among its 26 neighbours (θ wrapping round) exceeds
  it; a plateau of equal maxima (a grasp with play) is one grasp, its cell nearest the
  plateau's centroid. The threshold u then only drops the weak maxima.
* ``"profile"``: the maxima of the boundary's profiles per (spread, orientation) slice, as
  the thesis tabulates them (4.3 line 19, 4.4 line 23): a cell not exceeded by its
  neighbours along x, or along y (non-strictly). A ridge — the finger-only grasps sliding
  along a bar, table 4.1, or the grasps along one side of table 4.2 — gives all its cells,
  and u does most of the selecting.

Grasps are sorted best first.

``synthesise_grasps`` runs the whole method from solids: rasterise the scene and the robot,
compute the C-space by FFT, select the grasps.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from planners.cspace import CSpaceResult, compute_cspace
from planners.poses import FloatArray, IntArray, compose
from planners.raster import (
    ALL_HEIGHTS,
    DEFAULT_WEIGHTS,
    NO_MARGINS,
    Band,
    Grid,
    RobotKernels,
    RobotMargins,
    SceneBitmaps,
    SceneSolid,
    SceneWeights,
    Shape,
    orientations,
    rasterise_scene,
    robot_kernels,
)

#: Neighbourhoods of the profile maxima: along x and along y.
_ALONG_X = np.ones((3, 1), dtype=bool)
_ALONG_Y = np.ones((1, 3), dtype=bool)


@dataclass(frozen=True)
class Grasp:
    """One grasp configuration.

    pose : (x_m, y_m, theta_rad) of the robot's origin in world coordinates.
    spread_m : gripper opening (fork spread, centre to centre) in metres.
    quality : the ACE value (an integer, higher is better).
    cell : (i, j, m, p) — cell indices on the grid, orientation index, spread index.
    """

    pose: tuple[float, float, float]
    spread_m: float
    quality: int
    cell: tuple[int, int, int, int]


def _frame_pose(
    grid: Grid, frame: Sequence[float] | None, i: int, j: int, theta: float
) -> tuple[float, float, float]:
    x, y = grid.cell_centre(i, j)
    if frame is None:
        return (float(x), float(y), float(theta))
    wx, wy, wt = compose(frame, (x, y, theta))
    return (float(wx), float(wy), float(wt))


def threshold_value(result: CSpaceResult, threshold: float | None, relative: float | None) -> int:
    """The threshold u as an ACE value: ``threshold`` itself, or ``relative`` x the maximum.

    With neither, u is the absolute maximum (only the best configurations are grasps).
    """
    if threshold is not None and relative is not None:
        raise ValueError("give threshold or relative, not both")
    vmax = int(result.boundary.ace.max()) if len(result.boundary) else 0
    if threshold is not None:
        if not math.isfinite(threshold):
            raise ValueError(f"threshold must be finite, got {threshold!r}")
        return int(math.ceil(threshold))
    if relative is not None:
        if not (math.isfinite(relative) and 0.0 <= relative <= 1.0):
            raise ValueError(f"relative must be in [0, 1], got {relative!r}")
        return int(math.ceil(relative * vmax))
    return vmax


def select_grasps(
    result: CSpaceResult,
    threshold: float | None = None,
    *,
    relative: float | None = None,
    frame: Sequence[float] | None = None,
    max_grasps: int | None = None,
    maxima: str = "xyt",
) -> list[Grasp]:
    """The absolute maximum and the local maxima of ACE on the grasp boundary, ``>= u``.

    threshold : u as an ACE value; relative : u as a fraction of the absolute maximum;
        neither: u = the maximum. The absolute maximum is always included.
    frame : (x, y, yaw) of the grid's frame in the world, when the grid is a local frame.
    maxima : ``"xyt"`` (maxima over (x, y, θ) neighbourhoods) or ``"profile"`` (the
        thesis's per-slice profile maxima); see the module docstring.
    Returns grasps sorted by quality (best first), ties by (p, m, i, j). Empty if the grasp
    boundary is empty.
    """
    if maxima not in ("xyt", "profile"):
        raise ValueError(f"maxima must be 'xyt' or 'profile', got {maxima!r}")
    bnd = result.boundary
    if len(bnd) == 0:
        return []
    vmax = int(bnd.ace.max())
    u = min(threshold_value(result, threshold, relative), vmax)
    if maxima == "xyt":
        out = _volume_maxima(result, u, frame)
        out.sort(key=lambda g: (-g.quality, g.cell[3], g.cell[2], g.cell[0], g.cell[1]))
        return out[:max_grasps] if max_grasps is not None else out
    shape = result.grid.shape
    out = []
    keys = np.unique(np.stack([bnd.p[bnd.ace >= u], bnd.m[bnd.ace >= u]], axis=1), axis=0)
    for p, m in keys:
        v = bnd.slice_values(int(p), int(m), shape)
        ridge = (v >= ndimage.maximum_filter(v, footprint=_ALONG_X, mode="constant")) | (
            v >= ndimage.maximum_filter(v, footprint=_ALONG_Y, mode="constant")
        )
        ii, jj = np.nonzero(ridge & (v >= u) & (v > 0))
        theta = float(result.thetas_rad[m])
        for i, j in zip(ii, jj, strict=False):
            out.append(
                Grasp(
                    _frame_pose(result.grid, frame, int(i), int(j), theta),
                    float(result.spreads_m[p]),
                    int(v[i, j]),
                    (int(i), int(j), int(m), int(p)),
                )
            )
    out.sort(key=lambda g: (-g.quality, g.cell[3], g.cell[2], g.cell[0], g.cell[1]))
    return out[:max_grasps] if max_grasps is not None else out


#: The (θ, x, y) neighbourhood of a configuration: its 26 neighbours and itself.
_CUBE = np.ones((3, 3, 3), dtype=bool)


def boundary_volume(result: CSpaceResult, p: int) -> IntArray:
    """(M, nx, ny) int64 ACE on the grasp boundary of spread index ``p`` (0 off it)."""
    bnd = result.boundary
    nx, ny = result.grid.shape
    vol = np.zeros((len(result.thetas_rad), nx, ny), dtype=np.int64)
    sel = bnd.p == p
    vol[bnd.m[sel], bnd.i[sel], bnd.j[sel]] = bnd.ace[sel]
    return vol


def _full_circle(thetas_rad: FloatArray) -> bool:
    """True when the orientations are M evenly spaced angles round the whole circle."""
    M = thetas_rad.size
    steps = np.diff(np.concatenate([thetas_rad, thetas_rad[:1] + 2 * math.pi]))
    return M > 2 and bool(np.allclose(steps, 2 * math.pi / M, atol=1e-9))


def _root(parent: list[int], a: int) -> int:
    """The representative of ``a`` in the union-find forest ``parent``."""
    while parent[a] != a:
        a = parent[a]
    return a


def _volume_maxima(result: CSpaceResult, u: int, frame: Sequence[float] | None) -> list[Grasp]:
    """The boundary configurations no (x, y, θ) neighbour exceeds, ``>= u``; one per plateau
    (8-connected in x, y and neighbouring in θ, round the circle when the orientations go
    round it), its cell nearest the plateau's centroid."""
    out: list[Grasp] = []
    circle = _full_circle(np.asarray(result.thetas_rad, dtype=float))
    M = len(result.thetas_rad)
    for p in np.unique(result.boundary.p):
        vol = boundary_volume(result, int(p))
        # x and y end at the grid (0 outside: no boundary there)
        mode = ("wrap" if circle else "constant", "constant", "constant")
        peak = ndimage.maximum_filter(vol, footprint=_CUBE, mode=mode)
        top = (vol == peak) & (vol >= u) & (vol > 0)
        labels, n = ndimage.label(top, structure=_CUBE)
        if circle and n > 1:  # plateaus crossing θ = -π are one
            pairs = {
                (int(labels[0][i, j]), int(labels[-1][i2, j2]))
                for i, j in zip(*np.nonzero(top[0]), strict=True)
                for i2 in range(max(0, i - 1), min(top.shape[1], i + 2))
                for j2 in range(max(0, j - 1), min(top.shape[2], j + 2))
                if top[-1][i2, j2]
            }
            parent = list(range(n + 1))
            for a, b in pairs:
                parent[_root(parent, b)] = _root(parent, a)
            labels = np.asarray([_root(parent, a) for a in range(n + 1)])[labels]
        for k in np.unique(labels[labels > 0]):
            mm, ii, jj = np.nonzero(labels == k)
            if circle and mm.min() == 0 and mm.max() == M - 1:
                mm = np.where(mm < M // 2, mm + M, mm)  # unwrap across θ = -π
            c = np.array([mm.mean(), ii.mean(), jj.mean()])
            n_best = int(np.argmin((mm - c[0]) ** 2 + (ii - c[1]) ** 2 + (jj - c[2]) ** 2))
            m, i, j = int(mm[n_best]) % M, int(ii[n_best]), int(jj[n_best])
            theta = float(result.thetas_rad[m])
            out.append(
                Grasp(
                    _frame_pose(result.grid, frame, i, j, theta),
                    float(result.spreads_m[int(p)]),
                    int(vol[m, i, j]),
                    (i, j, m, int(p)),
                )
            )
    return out


def quality_curves(result: CSpaceResult) -> FloatArray:
    """(P, M) the best ACE on the grasp boundary per spread and orientation (0 where the
    boundary is empty): the quality curves of the thesis's figs. 4.27, 5.4 and 5.8."""
    bnd = result.boundary
    curves = np.zeros((len(result.spreads_m), len(result.thetas_rad)), dtype=np.float64)
    if len(bnd):
        np.maximum.at(curves, (bnd.p, bnd.m), bnd.ace.astype(np.float64))
    return curves


@dataclass(frozen=True, eq=False)
class GraspSynthesis:
    """Everything the synthesis computed: bitmaps, C-space and grasps (best first)."""

    scene: SceneBitmaps
    kernels: RobotKernels
    cspace: CSpaceResult
    grasps: list[Grasp]


def synthesise_grasps(
    robot: Sequence[Shape] | Callable[[float], Sequence[Shape]],
    solids: Sequence[SceneSolid],
    grid: Grid,
    n_theta: int = 1,
    spreads_m: Sequence[float] = (0.0,),
    bands: Sequence[Band] = ALL_HEIGHTS,
    *,
    thetas_rad: Sequence[float] | None = None,
    threshold: float | None = None,
    relative: float | None = None,
    weights: SceneWeights = DEFAULT_WEIGHTS,
    v_grasp: int | None = None,
    margins: RobotMargins = NO_MARGINS,
    mode: str | None = None,
    border: bool = True,
    maxima: str = "xyt",
) -> GraspSynthesis:
    """Grasps of a robot (a gripper) on the movable objects of a scene (algorithm 4.4).

    robot : the robot's solids in its frame (grasp zone FA = box ``grasp_faces`` / prism
        ``grasp_edges``), or a callable ``spread_m -> solids`` for a variable opening.
    solids : the scene, with roles and preferred grasp zones FM.
    grid : the workspace; n_theta : M orientations θ_m = -π + m 2π/M (or ``thetas_rad``).
    spreads_m : the openings to try; bands : height bands.
    threshold / relative : the threshold u; maxima : which local maxima (see
    ``select_grasps``).
    """
    if not any(s.role == "movable" for s in solids):
        raise ValueError("solids: no movable object to grasp (the scene is empty of objects)")
    th = orientations(n_theta) if thetas_rad is None else np.asarray(thetas_rad, dtype=float)
    scene = rasterise_scene(solids, grid, bands, weights=weights, border=border)
    kernels = robot_kernels(
        robot,
        grid.resolution_m,
        th,
        spreads_m,
        bands,
        margins=margins,
        v_grasp=v_grasp,
        k=weights.k,
    )
    cs = compute_cspace(scene, kernels, mode=mode)
    grasps = select_grasps(cs, threshold, relative=relative, maxima=maxima)
    return GraspSynthesis(scene, kernels, cs, grasps)
