"""Top views in tiles: each frame equals the tiles rendered from scratch, bit for bit; hidden
bodies are put back exactly; crops are checked."""

from __future__ import annotations

import numpy as np
import pytest

from forklift_env.env import ForkliftPalletEnv
from forklift_env.top_view import TopView
from forklift_env.world import FORKLIFT_NAME, PALLET_PREFIX


def test_frames_equal_every_tile_rendered_anew() -> None:
    env = ForkliftPalletEnv(scene="thesis", render_mode="rgb_array", max_episode_steps=200)
    try:
        env.reset(seed=0)
        env.action_space.seed(3)
        world, scene = env.world, env.scene
        assert world is not None and scene is not None
        pallet = scene.task.pallet
        moving = (FORKLIFT_NAME, PALLET_PREFIX + pallet)
        view = TopView(world, 160, 120, moving, tile_px=20)
        for k in range(12):
            for _ in range(6):
                env.step(np.array([1.0, 0.6 * np.sin(k), 0.0, 0.0], dtype=np.float32))
            env.render_view("chase", 8, 6)  # syncs the bodies, as the GIF does
            before = [world.forklift_pose(), world.pallet_pose(pallet)]
            frame = view.render()
            assert [world.forklift_pose(), world.pallet_pose(pallet)] == before
            np.testing.assert_array_equal(frame, view.render_all())
        assert view.tiles_rendered < 48 + 12 * 48 + 12 * 48  # fewer than tile-by-tile frames
        full = world.render("top", 160, 120)
        # against one whole picture: only pixels where an edge falls on a pixel centre differ
        assert (full != view.render()).any(axis=-1).mean() < 0.02
    finally:
        env.close()


def test_region_and_hidden_are_checked() -> None:
    env = ForkliftPalletEnv(scene="thesis", render_mode="rgb_array")
    try:
        env.reset(seed=0)
        world = env.world
        assert world is not None
        part = world.render("top", 64, 48, region=(0, 0, 32, 24))
        assert part.shape == (24, 32, 3)
        with pytest.raises(ValueError, match="region must lie within"):
            world.render("top", 64, 48, region=(0, 0, 65, 24))
        with pytest.raises(ValueError, match="top camera only"):
            world.render("chase", 64, 48, region=(0, 0, 32, 24))
        with pytest.raises(KeyError):
            world.render("top", 64, 48, hidden=["no such body"])
        empty = world.render("top", 64, 48, hidden=[FORKLIFT_NAME])
        assert (empty != world.render("top", 64, 48)).any()  # the truck was left out
    finally:
        env.close()


def test_gif_frame_is_the_top_view_beside_the_scaled_up_chase_view() -> None:
    from PIL import Image

    from forklift_env.episode import GIF_CHASE_SCALE, GIF_VIEW_SIZE, _Movie

    env = ForkliftPalletEnv(scene="thesis", render_mode="rgb_array")
    try:
        env.reset(seed=0)
        assert env.scene is not None
        movie = _Movie(env, env.scene)
        trail = [(*env.scene.forklift.pose[:2], False)]
        frame = movie.frame(trail)
        width, height = GIF_VIEW_SIZE
        assert frame.shape == (height, 2 * width, 3)
        small = env.render_view("chase", width // GIF_CHASE_SCALE, height // GIF_CHASE_SCALE)
        chase = Image.fromarray(small).resize((width, height), Image.Resampling.NEAREST)
        np.testing.assert_array_equal(frame[:, width:], np.asarray(chase))
    finally:
        env.close()
