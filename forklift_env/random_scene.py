"""Seeded random warehouses whose task is solvable by construction.

``random_scene(seed)`` returns the scene mapping of the YAML format (``load_scene`` parses
and validates it). The same seed gives the same scene on every machine: all draws come
from one ``numpy.random.Generator(PCG64(seed))`` in a fixed order.

Construction: a walled hall with rack rows along the long walls, the task pallet in the
left half and the goal in the right half, the truck starting near the bottom wall. Columns,
boxes and other pallets are kept out of discs of radius ``KEEP_CLEAR_M`` around the task
pallet, the goal and the start, so that each of them can be reached by a truck turning at
its minimum radius; one fixed pallet may stand right next to the task pallet to block one
of its faces (the other three stay open).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from forklift_env.models import pallet_model

#: Radius (m) around the task pallet, the goal and the start kept free of clutter.
KEEP_CLEAR_M = 5.5
#: Least distance (m) from the start to the task pallet and to the goal.
START_CLEAR_M = 5.0
#: Gap (m) between the task pallet and a fixed pallet placed to block one face.
BLOCKER_GAP_M = 0.15
WALL_THICKNESS_M = 0.2
WALL_HEIGHT_M = 4.0
MAX_ATTEMPTS = 200


def random_scene(seed: int) -> dict[str, Any]:
    """The scene mapping of random warehouse number ``seed`` (an integer >= 0)."""
    from forklift_env.scene import SceneError, parse_scene

    rng = np.random.Generator(np.random.PCG64(seed))
    last_error = ""
    for _ in range(MAX_ATTEMPTS):
        candidate = _draw(rng, seed)
        try:
            from pathlib import Path

            parse_scene(candidate, base_dir=Path.cwd(), source=f"random:{seed}")
        except SceneError as exc:
            last_error = str(exc)
            continue
        return candidate
    raise SceneError(f"scene: random:{seed} found no valid layout ({last_error})")


def _draw(rng: np.random.Generator, seed: int) -> dict[str, Any]:
    width = float(np.round(rng.uniform(22.0, 28.0) * 2) / 2)
    height = float(np.round(rng.uniform(17.0, 21.0) * 2) / 2)
    xmax, ymax = width / 2, height / 2
    t = WALL_THICKNESS_M
    inner = t / 2
    obstacles: list[dict[str, Any]] = [
        _wall(-xmax + inner, -ymax + inner, xmax - inner, -ymax + inner),
        _wall(-xmax + inner, ymax - inner, xmax - inner, ymax - inner),
        _wall(-xmax + inner, -ymax + inner, -xmax + inner, ymax - inner),
        _wall(xmax - inner, -ymax + inner, xmax - inner, ymax - inner),
    ]
    depth = 1.1
    for side in (1.0, -1.0):
        if side < 0 and rng.random() < 0.5:
            continue
        length = float(np.round(rng.uniform(6.0, width - 8.0), 1))
        cx = float(
            np.round(rng.uniform(-xmax + t + 0.5 + length / 2, xmax - t - 0.5 - length / 2), 2)
        )
        cy = side * (ymax - t - 0.05 - depth / 2)
        obstacles.append(
            {
                "kind": "rack",
                "center": [cx, round(cy, 3)],
                "size": [length, depth, 4.0],
                "yaw": 0.0,
                "levels": int(rng.integers(2, 5)),
            }
        )
    # the open band between the rack rows
    band = ymax - t - depth - 0.1 - 3.0

    pallet = _pose(rng, -xmax + 5.5, -2.0, -band + 1.0, band - 1.0)
    goal = _pose(rng, 2.0, xmax - 5.5, -band + 1.0, band - 1.0)
    start = (0.0, 0.0, 0.0)
    for _ in range(100):
        start = (
            float(np.round(rng.uniform(-xmax + 3.0, xmax - 3.0), 2)),
            float(np.round(rng.uniform(-band + 0.5, band - 0.5), 2)),
            float(np.round(rng.uniform(-math.pi, math.pi), 4)),
        )
        if min(math.dist(start[:2], pallet[:2]), math.dist(start[:2], goal[:2])) >= START_CLEAR_M:
            break
    keep: list[Sequence[float]] = [pallet[:2], goal[:2], start[:2]]

    pallets: list[dict[str, Any]] = [{"id": "P1", "pose": list(pallet), "movable": True}]
    if rng.random() < 0.5:
        # block one face of the task pallet with a fixed pallet standing next to it
        face = int(rng.integers(0, 4))
        along = face in (0, 2)  # faces 0 / 2: the 800 mm ends (+x / -x of the pallet)
        sign = 1.0 if face in (0, 1) else -1.0
        task_model = pallet_model()
        offset = (task_model.length_m if along else task_model.width_m) + BLOCKER_GAP_M
        c, s = math.cos(pallet[2]), math.sin(pallet[2])
        dx, dy = (offset * sign, 0.0) if along else (0.0, offset * sign)
        blocker = (
            round(pallet[0] + c * dx - s * dy, 3),
            round(pallet[1] + s * dx + c * dy, 3),
            pallet[2],
        )
        pallets.append({"id": "B1", "pose": list(blocker), "movable": False})

    clutter = int(rng.integers(1, 6))
    for k in range(clutter):
        spot = _free_spot(rng, xmax - t - 1.0, band + 1.5, keep)
        if spot is None:
            continue
        kind = rng.choice(["column", "box", "pallet"])
        if kind == "column":
            size = float(np.round(rng.uniform(0.4, 0.8), 2))
            obstacles.append(
                {"kind": "column", "center": list(spot), "size": [size, size], "height": 4.0}
            )
        elif kind == "box":
            obstacles.append(
                {
                    "kind": "box",
                    "center": list(spot),
                    "size": [
                        float(np.round(rng.uniform(0.6, 1.6), 2)),
                        float(np.round(rng.uniform(0.6, 1.6), 2)),
                        float(np.round(rng.uniform(0.5, 2.0), 2)),
                    ],
                    "yaw": float(np.round(rng.uniform(-math.pi, math.pi), 3)),
                }
            )
        else:
            pallets.append(
                {
                    "id": f"F{k}",
                    "pose": [spot[0], spot[1], float(np.round(rng.uniform(-math.pi, math.pi), 3))],
                    "movable": False,
                }
            )
        keep.append(spot)

    return {
        "name": f"random-{seed}",
        "bounds": [-xmax, -ymax, xmax, ymax],
        "resolution": 0.1,
        "forklift": {"pose": list(start)},
        "pallets": pallets,
        "obstacles": obstacles,
        "task": {"pallet": "P1", "goal": list(goal)},
    }


def _wall(x0: float, y0: float, x1: float, y1: float) -> dict[str, Any]:
    # the box of a wall extends half a thickness past its end points
    dx, dy = x1 - x0, y1 - y0
    n = math.hypot(dx, dy)
    ux, uy = dx / n * WALL_THICKNESS_M / 2, dy / n * WALL_THICKNESS_M / 2
    return {
        "kind": "wall",
        "start": [round(x0 + ux, 4), round(y0 + uy, 4)],
        "end": [round(x1 - ux, 4), round(y1 - uy, 4)],
        "thickness": WALL_THICKNESS_M,
        "height": WALL_HEIGHT_M,
    }


def _pose(
    rng: np.random.Generator, x0: float, x1: float, y0: float, y1: float
) -> tuple[float, float, float]:
    quarter = int(rng.integers(0, 4)) * math.pi / 2 - math.pi
    yaw = quarter + float(rng.uniform(-0.35, 0.35))
    return (
        float(np.round(rng.uniform(x0, x1), 2)),
        float(np.round(rng.uniform(y0, y1), 2)),
        float(np.round(math.remainder(yaw, 2 * math.pi), 4)),
    )


def _free_spot(
    rng: np.random.Generator,
    half_w: float,
    half_h: float,
    keep: Sequence[Sequence[float]],
) -> tuple[float, float] | None:
    for _ in range(50):
        x = float(np.round(rng.uniform(-half_w, half_w), 2))
        y = float(np.round(rng.uniform(-half_h, half_h), 2))
        if all(math.hypot(x - k[0], y - k[1]) >= KEEP_CLEAR_M for k in keep):
            return (x, y)
    return None
