"""Grasp synthesis on a scene: the ``grasps`` command's computation, JSON and picture.

``scene_grasp_synthesis(scene)`` runs the thesis's grasp synthesis (``planners.pallet_grasps``:
FFT C-space of the truck at insertion lift against the task pallet and every other solid,
on a fine local grid in the pallet's frame, height bands, grasp boundary, quality maxima)
and ``timed_grasp_synthesis(scene)`` times it for the ``grasps`` command. (The method on
any robot and object is ``planners.grasps.synthesise_grasps``; on a forklift and a pallet
``planners.pallet_grasps.synthesise_pallet_grasps``.) The grasps are the truck's
front-axle poses at the grasp, best first. Units: metres, radians, seconds.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from forklift_env.outputs import write_atomic
from forklift_env.scene import Scene
from planners.cache import cached, content_key
from planners.geometry import Solid
from planners.grasp_figure import draw_grasp_figure
from planners.pallet_grasps import PalletGrasps, synthesise_pallet_grasps

#: Fine grid (m) of the grasp synthesis around the pallet: 2 cm resolves the 227.5 mm
#: pockets of the 800 mm sides for 100 mm forks with 2-3 cells of play.
GRASP_RESOLUTION_M = 0.02
#: Orientations of the grasp synthesis, in the pallet's frame (θ_m = -π + m 2π/M), so the
#: four approach axes are orientations of the grid; 16 give the same grasps as 32 on the
#: built-in scenes in half the time.
GRASP_N_THETA = 16


def grasp_obstacles(scene: Scene) -> list[Solid]:
    """Every solid of the scene but the task pallet: obstacles and the other pallets."""
    solids: list[Solid] = list(scene.obstacle_solids())
    for p in scene.pallets:
        if p.movable and p.id != scene.task.pallet:
            solids.extend(p.boxes())
    return solids


def scene_grasp_synthesis(scene: Scene, obstacles: list[Solid] | None = None) -> PalletGrasps:
    """The grasp synthesis of the scene's task pallet (see the module docstring).

    Kept per truck model, pallet (its boxes and pose), obstacles and floor
    (``planners.cache``, kind ``"grasps"``): a second plan of a scene, or a reset of an env
    on it, reuses the synthesis; the reused value's ``timings_s`` are zeros.
    """
    pallet = scene.task_pallet
    truck = scene.forklift.model
    solids = grasp_obstacles(scene) if obstacles is None else obstacles
    boxes = pallet.boxes()

    def compute() -> PalletGrasps:
        return synthesise_pallet_grasps(
            lambda s: truck.parts(truck.insert_lift_m, s),
            boxes,
            pallet.pose,
            solids,
            floor_bounds_m=scene.bounds,
            spread_limits_m=(truck.spread_min_m, truck.spread_max_m),
            resolution_m=GRASP_RESOLUTION_M,
            n_theta=GRASP_N_THETA,
        )

    key = content_key(
        "scene_grasp_synthesis",
        truck,
        boxes,
        pallet.pose,
        solids,
        scene.bounds,
        GRASP_RESOLUTION_M,
        GRASP_N_THETA,
    )
    computed: list[PalletGrasps] = []

    def compute_once() -> PalletGrasps:
        computed.append(compute())
        return computed[0]

    result = cached("grasps", key, compute_once)
    if computed:
        return result
    return replace(result, timings_s={k: 0.0 for k in result.timings_s})


@dataclass(frozen=True)
class GraspResult:
    """The grasp synthesis of a scene and its wall-clock time (s)."""

    synthesis: PalletGrasps
    total_s: float


def timed_grasp_synthesis(scene: Scene) -> GraspResult:
    """Run the grasp synthesis on ``scene`` and time it."""
    t0 = time.perf_counter()
    synthesis = scene_grasp_synthesis(scene)
    return GraspResult(synthesis, time.perf_counter() - t0)


def grasps_to_dict(result: GraspResult) -> dict[str, Any]:
    """The JSON of the ``grasps`` command (keys ``grasps``, ``timings_s``, ``reason``)."""
    s = result.synthesis
    grasps = [
        {
            "pose": [round(float(v), 4) + 0.0 for v in g.pose],  # no -0.0
            "spread": round(float(g.spread_m), 4),
            "quality": int(g.quality),
        }
        for g in s.grasps
    ]
    cspace_s = float(s.timings_s.get("raster", 0.0) + s.timings_s.get("cspace", 0.0))
    return {
        "grasps": grasps,
        "threshold": int(s.threshold),
        "timings_s": {
            "cspace": round(cspace_s, 4),
            "grasps": round(float(s.timings_s.get("grasps", 0.0)), 4),
            "total": round(result.total_s, 4),
        },
        "reason": None if grasps else "no_grasp",
    }


def draw_grasps(scene: Scene, result: GraspResult, png_path: str | Path) -> Path:
    """Picture of the scene around the pallet, the grasps as truck outlines and the grasp
    boundary of the best grasp's orientation and spread (like thesis figs. 5.12-5.13)."""
    s = result.synthesis
    boundary = None
    if s.grasps:
        _, _, m, p = s.grasps[0].cell
        boundary = s.boundary_points(p, m)
    px, py, _ = scene.task_pallet.pose
    truck = scene.forklift.model
    reach = 5.5
    xmin, ymin, xmax, ymax = scene.bounds
    view = (
        max(xmin, px - reach),
        max(ymin, py - reach),
        min(xmax, px + reach),
        min(ymax, py + reach),
    )

    def draw(tmp: Path) -> None:
        draw_grasp_figure(
            tmp,
            grasp_obstacles(scene),
            s.grasps,
            movable=scene.task_pallet.boxes(),
            robot_at_spread=lambda spread: truck.parts(truck.insert_lift_m, spread),
            boundary=boundary,
            bounds_m=view,
            title=f"{scene.name}: {len(s.grasps)} grasps of pallet {scene.task.pallet}",
        )

    return write_atomic(png_path, draw)
