"""Headless episodes driven by the planner agent, and batches of them.

``run_episode(scene_source, seed, json_path, png_path, gif_path)`` plans the scene's task,
executes the plan in ``ForkliftPalletEnv`` and returns the result dict of the ``run`` command
(``forklift-env run``): ``delivered``, ``collisions``, ``steps``, ``sim_time_s``,
``plan_time_s``, ``pallet_final_pose``, ``goal``, ``position_error_m``, ``yaw_error_rad``,
``reason`` (null, ``no_grasp``, ``no_transit``, ``no_transfer``, ``collision`` or
``timeout``), plus ``scene``, ``seed``, ``collision_bodies`` and ``wall_time_s``. It can
write that dict as JSON, a PNG of the final state seen from above with the path driven,
and a GIF of the episode (top view with the trail beside the chase view).

Batches of episodes (a local pool or Ray, one summary) are in ``forklift_env.batch``;
``forklift-env batch`` (``forklift_env.cli``) is their command line.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from forklift_env.env import DEFAULT_MAX_EPISODE_STEPS, DT_S, ForkliftPalletEnv
from forklift_env.kinematics import TruckLimits
from forklift_env.scene import Scene, load_scene
from forklift_env.top_view import TopView, top_pixel
from forklift_env.world import FORKLIFT_NAME, PALLET_PREFIX

#: Simulated seconds between two GIF frames, and the GIF's frame rate (2x real time).
GIF_FRAME_INTERVAL_S = 0.2
GIF_FPS = 10.0
#: Size (pixels) of each of the two views of a GIF frame, and of the PNG.
GIF_VIEW_SIZE = (400, 300)
#: The chase view of a GIF frame is rendered this many times smaller in each direction and
#: scaled up (each pixel as a square) to ``GIF_VIEW_SIZE``: the renderer's cost is its
#: pixels, and the moving perspective view cannot be tiled like the top view.
GIF_CHASE_SCALE = 2
PNG_SIZE = (960, 720)
#: Trail colours (RGB) of the path driven empty and with the pallet, and its width (px).
TRAIL_EMPTY_RGB = (30, 110, 220)
TRAIL_LOADED_RGB = (220, 60, 30)
TRAIL_WIDTH_PX = 3

REASONS = ("no_grasp", "no_transit", "no_transfer", "collision", "timeout")


def run_episode(
    scene_source: str | Path | Scene,
    seed: int = 0,
    json_path: str | Path | None = None,
    png_path: str | Path | None = None,
    gif_path: str | Path | None = None,
    *,
    max_episode_steps: int = DEFAULT_MAX_EPISODE_STEPS,
) -> dict[str, Any]:
    """Plan and execute one episode headless; write the outputs that are asked for.

    ``scene_source``: a file, built-in name, ``random:<seed>`` or a ``Scene`` (invalid
    input raises ``SceneError``); ``seed``: the env's reset seed (a fixed scene starts the
    same way whatever it is); paths: where to write the JSON result, the PNG and the GIF
    (None = not written). Returns the result dict (see the module docstring).
    """
    from forklift_env.agents import PlannerAgent
    from forklift_env.outputs import write_json
    from forklift_env.scene_planning import plan_scene

    t_start = time.perf_counter()
    scene = scene_source if isinstance(scene_source, Scene) else load_scene(scene_source)
    plan = plan_scene(scene)
    plan_time = time.perf_counter() - t_start
    pictures = png_path is not None or gif_path is not None
    env = ForkliftPalletEnv(
        scene=scene,
        render_mode="rgb_array" if pictures else None,
        max_episode_steps=max_episode_steps,
    )
    try:
        obs, info = env.reset(seed=seed)
        trail: list[tuple[float, float, bool]] = [(*scene.forklift.pose[:2], False)]
        frames: list[NDArray[np.uint8]] = []
        every = max(1, round(GIF_FRAME_INTERVAL_S / DT_S))
        movie = _Movie(env, scene) if gif_path is not None else None
        if movie is not None:
            frames.append(movie.frame(trail))
        steps, terminated, truncated = 0, False, False
        if plan.found:
            limits = TruckLimits.from_spec(scene.forklift.model, scene.forklift.min_turn_radius_m)
            agent = PlannerAgent(plan, limits, DT_S)
            while not (terminated or truncated or agent.done):
                obs, _, terminated, truncated, info = env.step(agent.act(obs))
                steps += 1
                truck = env.truck
                trail.append((truck.x_m, truck.y_m, bool(info["attached"])))
                if movie is not None and (steps % every == 0 or terminated or truncated):
                    frames.append(movie.frame(trail))
        if not info["is_success"] and plan.found and not (terminated or truncated):
            # the plan is over but the pallet is not delivered: let the clock run out
            while not (terminated or truncated):
                obs, _, terminated, truncated, info = env.step(np.zeros(4, dtype=np.float32))
                steps += 1
        result = _result(scene, seed, plan.reason, plan_time, steps, info)
        if not isinstance(scene_source, Scene):
            result["scene"] = str(scene_source)
        result["wall_time_s"] = round(time.perf_counter() - t_start, 4)
        if json_path is not None:  # the verdict first: pictures take longer to draw
            write_json(json_path, result)
        if png_path is not None:
            _write_picture(png_path, _top_with_trail(env, trail, PNG_SIZE))
        if gif_path is not None:
            from forklift_env.outputs import write_gif

            write_gif(gif_path, frames, GIF_FPS)
    finally:
        env.close()
    return result


def _result(
    scene: Scene,
    seed: int,
    plan_reason: str | None,
    plan_time_s: float,
    steps: int,
    info: dict[str, Any],
) -> dict[str, Any]:
    x, y, yaw, _ = info["pallet_pose"]
    collision = info["collision"]
    if plan_reason is not None:
        reason: str | None = plan_reason
    elif info["is_success"]:
        reason = None
    elif collision is not None:
        reason = "collision"
    else:
        reason = "timeout"
    return {
        "delivered": bool(info["is_success"]),
        "collisions": 0 if collision is None else 1,
        "steps": int(steps),
        "sim_time_s": round(steps * DT_S, 4),
        "plan_time_s": round(plan_time_s, 4),
        "pallet_final_pose": [round(float(v), 6) for v in (x, y, yaw)],
        "goal": [float(v) for v in scene.task.goal],
        "position_error_m": round(float(info["position_error_m"]), 6),
        "yaw_error_rad": round(float(info["yaw_error_rad"]), 6),
        "reason": reason,
        "scene": scene.source or scene.name,
        "seed": int(seed),
        "collision_bodies": None if collision is None else list(collision),
    }


# --------------------------------------------------------------------------- pictures


def _top_with_trail(
    env: ForkliftPalletEnv, trail: Sequence[tuple[float, float, bool]], size: tuple[int, int]
) -> NDArray[np.uint8]:
    """The top view (h, w, 3) uint8 with the path driven drawn over it."""
    from PIL import Image, ImageDraw

    assert env.scene is not None
    width, height = size
    image = Image.fromarray(env.render_view("top", width, height))
    draw = ImageDraw.Draw(image)
    pixels = [(*top_pixel(env.scene.bounds, width, height, x, y), loaded) for x, y, loaded in trail]
    for (u0, v0, _), (u1, v1, loaded) in zip(pixels[:-1], pixels[1:], strict=True):
        colour = TRAIL_LOADED_RGB if loaded else TRAIL_EMPTY_RGB
        draw.line([(u0, v0), (u1, v1)], fill=colour, width=TRAIL_WIDTH_PX)
    return np.asarray(image, dtype=np.uint8)


class _Movie:
    """The GIF's frames: the top view (``TopView``: the static floor drawn once, the moving
    bodies' tiles anew) with the trail drawn on a layer that only grows, beside the chase
    view (rendered at 1 / ``GIF_CHASE_SCALE`` of the size and scaled up)."""

    def __init__(self, env: ForkliftPalletEnv, scene: Scene) -> None:
        from PIL import Image, ImageDraw

        assert env.world is not None
        width, height = GIF_VIEW_SIZE
        moving = (FORKLIFT_NAME, PALLET_PREFIX + scene.task.pallet)
        self.env = env
        self.bounds = scene.bounds
        self.top = TopView(env.world, width, height, moving)
        self.layer = Image.new("RGBA", GIF_VIEW_SIZE, (0, 0, 0, 0))
        self.pen = ImageDraw.Draw(self.layer)
        self.drawn = 1  # trail points whose segment into them is on the layer

    def frame(self, trail: Sequence[tuple[float, float, bool]]) -> NDArray[np.uint8]:
        """One frame (h, 2 w, 3) uint8: top view with the trail | chase view."""
        from PIL import Image

        width, height = GIF_VIEW_SIZE
        small = self.env.render_view(  # also syncs the bodies
            "chase", width // GIF_CHASE_SCALE, height // GIF_CHASE_SCALE
        )
        chase = Image.fromarray(small).resize((width, height), Image.Resampling.NEAREST)
        for k in range(self.drawn, len(trail)):
            (x0, y0, _), (x1, y1, loaded) = trail[k - 1], trail[k]
            u0, v0 = top_pixel(self.bounds, width, height, x0, y0)
            u1, v1 = top_pixel(self.bounds, width, height, x1, y1)
            colour = TRAIL_LOADED_RGB if loaded else TRAIL_EMPTY_RGB
            self.pen.line([(u0, v0), (u1, v1)], fill=(*colour, 255), width=TRAIL_WIDTH_PX)
        self.drawn = max(self.drawn, len(trail))
        top = Image.fromarray(self.top.render())
        top.paste(self.layer, (0, 0), self.layer)
        return np.ascontiguousarray(np.concatenate([np.asarray(top), np.asarray(chase)], axis=1))


def _write_picture(path: str | Path, image: NDArray[np.uint8]) -> None:
    from forklift_env.outputs import write_png

    write_png(path, image)
