"""Grasp selection on the grasp boundary (thesis algorithms 4.2-4.4, corollary 3.1).

The grasp boundary is ``CE = 0 ∧ ACE > 0``; a grasp is a configuration of it whose ACE is
the absolute maximum, or a local maximum at or above a threshold ``u``. Local maxima are
taken per (spread, orientation) slice, as in the thesis (4.3 line 19, 4.4 line 23), as the
maxima of the boundary's profiles: a cell not exceeded by its neighbours along x, or not
exceeded by its neighbours along y (non-strictly). So a ridge of the boundary — the finger-only
grasps sliding along a bar, table 4.1, or the grasps along one side of table 4.2 — gives all
its cells, as in the thesis's tables. Grasps are sorted best first.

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
from planners.poses import compose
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
) -> list[Grasp]:
    """The absolute maximum and the local maxima of ACE on the grasp boundary, ``>= u``.

    threshold : u as an ACE value; relative : u as a fraction of the absolute maximum;
        neither: u = the maximum. The absolute maximum is always included.
    frame : (x, y, yaw) of the grid's frame in the world, when the grid is a local frame.
    Returns grasps sorted by quality (best first), ties by (p, m, i, j). Empty if the grasp
    boundary is empty.
    """
    bnd = result.boundary
    if len(bnd) == 0:
        return []
    vmax = int(bnd.ace.max())
    u = min(threshold_value(result, threshold, relative), vmax)
    shape = result.grid.shape
    out: list[Grasp] = []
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
) -> GraspSynthesis:
    """Grasps of a robot (a gripper) on the movable objects of a scene (algorithm 4.4).

    robot : the robot's solids in its frame (grasp zone FA = box ``grasp_faces`` / prism
        ``grasp_edges``), or a callable ``spread_m -> solids`` for a variable opening.
    solids : the scene, with roles and preferred grasp zones FM.
    grid : the workspace; n_theta : M orientations θ_m = -π + m 2π/M (or ``thetas_rad``).
    spreads_m : the openings to try; bands : height bands.
    threshold / relative : the threshold u (see ``select_grasps``).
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
    grasps = select_grasps(cs, threshold, relative=relative)
    return GraspSynthesis(scene, kernels, cs, grasps)
