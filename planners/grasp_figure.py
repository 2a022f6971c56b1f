"""Picture of a grasp synthesis (like thesis figs. 5.12-5.13): scene, grasps, grasp boundary.

Drawn with matplotlib's object API on an Agg canvas (no pyplot, no global backend change;
matplotlib is imported when a picture is drawn):
the solids' footprints from above (obstacles grey, movable objects green), every grasp as the
outline of the truck at its pose (the best in red, the others in blue, numbered by rank) and
the grasp boundary of the best grasp's orientation and spread as points coloured by ACE.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Sequence
from typing import IO

import numpy as np

from planners.geometry import Box, FloatArray, Mesh, boxes_placed
from planners.grasps import Grasp
from planners.raster import Prism, Shape


def _outline(shape: Shape) -> FloatArray:
    """(k, 2) footprint polygon of a solid (convex hull of a mesh's vertices)."""
    if isinstance(shape, Box):
        return shape.footprint()
    if isinstance(shape, Prism):
        return np.asarray(shape.vertices_m)
    if isinstance(shape, Mesh):
        from scipy.spatial import ConvexHull

        pts = shape.vertices_m[:, :2]
        return pts[ConvexHull(pts).vertices]
    raise ValueError(f"solids must be Box, Prism or Mesh, got {type(shape).__name__}")


def draw_grasp_figure(
    path: str | os.PathLike[str] | IO[bytes],
    solids: Sequence[Shape],
    grasps: Sequence[Grasp],
    *,
    movable: Sequence[Shape] = (),
    robot_at_spread: Callable[[float], Sequence[Box]] | None = None,
    boundary: tuple[FloatArray, np.ndarray] | None = None,
    bounds_m: Sequence[float] | None = None,
    title: str = "",
    max_grasps: int = 12,
    dpi: int = 120,
) -> None:
    """Write a PNG of the scene, the grasps and a grasp boundary.

    path : file name or binary file object. solids : obstacles (world frame); movable :
    the objects to grasp. grasps : best first; the first ``max_grasps`` are drawn, as the
    outline of ``robot_at_spread(spread)`` at their pose when given, else as arrows.
    boundary : ((n, 2) world points m, (n,) ACE values), e.g. ``PalletGrasps.boundary_points``.
    bounds_m : (xmin, ymin, xmax, ymax) of the view (default: everything drawn).
    """
    # matplotlib is imported here, not with the module: a plan without a picture never
    # pays for it
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.collections import PatchCollection
    from matplotlib.figure import Figure
    from matplotlib.patches import Polygon

    fig = Figure(figsize=(7.5, 7.0), dpi=dpi)
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(1, 1, 1)
    ax.set_aspect("equal")
    obst = [Polygon(_outline(s), closed=True) for s in solids]
    ax.add_collection(PatchCollection(obst, facecolor="0.55", edgecolor="0.3", linewidth=0.5))
    mov = [Polygon(_outline(s), closed=True) for s in movable]
    ax.add_collection(PatchCollection(mov, facecolor="#7fc97f", edgecolor="#1b7837", linewidth=0.5))
    pts = [p.get_xy() for p in obst + mov]
    if boundary is not None and len(boundary[0]):
        xy, val = np.asarray(boundary[0]), np.asarray(boundary[1], dtype=float)
        sc = ax.scatter(xy[:, 0], xy[:, 1], c=val, s=2, cmap="viridis", linewidths=0, zorder=3)
        fig.colorbar(sc, ax=ax, shrink=0.7, label="ACE on the grasp boundary")
        pts.append(xy)
    for rank, g in reversed(list(enumerate(grasps[:max_grasps]))):
        color = "#d7191c" if rank == 0 else "#2c7bb6"
        x, y, th = g.pose
        if robot_at_spread is not None:
            for b in boxes_placed(robot_at_spread(g.spread_m), g.pose):
                poly = b.footprint()
                ax.add_patch(Polygon(poly, closed=True, fill=False, edgecolor=color, lw=0.6))
                pts.append(poly)
        ax.annotate(
            "",
            xy=(x + 0.6 * np.cos(th), y + 0.6 * np.sin(th)),
            xytext=(x, y),
            arrowprops={"arrowstyle": "->", "color": color, "lw": 1.2},
            zorder=4,
        )
        ax.text(x, y, f" {rank + 1}", color=color, fontsize=7, zorder=5)
        pts.append(np.array([[x, y]]))
    if bounds_m is not None:
        xmin, ymin, xmax, ymax = (float(v) for v in bounds_m)
    elif pts:
        allp = np.vstack(pts)
        (xmin, ymin), (xmax, ymax) = allp.min(axis=0) - 0.5, allp.max(axis=0) + 0.5
    else:
        xmin, ymin, xmax, ymax = -1.0, -1.0, 1.0, 1.0
    ax.set_xlim(xmin, xmax)
    ax.set_ylim(ymin, ymax)
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    best = grasps[0] if grasps else None
    bx, by, bt = (round(float(v), 2) + 0.0 for v in best.pose) if best else (0.0, 0.0, 0.0)
    subtitle = (
        f"{len(grasps)} grasps; best ({bx:.2f}, {by:.2f}, {bt:.2f}) spread {best.spread_m:.3f} m"
        if best
        else "no grasp"
    )
    ax.set_title(f"{title}\n{subtitle}" if title else subtitle, fontsize=9)
    fig.savefig(path, format="png")
