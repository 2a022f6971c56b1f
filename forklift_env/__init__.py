"""forklift-env: a pybullet forklift that picks up EPAL pallets and delivers them.

``load_scene`` reads and validates a scene (file, built-in name or ``random:<seed>``),
``World`` builds its pybullet world, and importing the package registers the Gymnasium
environment ``ForkliftPallet-v0``.
"""

from __future__ import annotations

from typing import Any

import gymnasium

from forklift_env.scene import Scene, SceneError, builtin_scene_names, load_scene

__all__ = ["Scene", "SceneError", "World", "builtin_scene_names", "load_scene"]
__version__ = "0.1.0"

#: The registered env's time limit in steps; equal to ``forklift_env.env.DEFAULT_MAX_EPISODE_STEPS``.
_MAX_EPISODE_STEPS = 3000
if "ForkliftPallet-v0" not in gymnasium.registry:
    gymnasium.register(
        id="ForkliftPallet-v0",
        entry_point="forklift_env.env:ForkliftPalletEnv",
        max_episode_steps=_MAX_EPISODE_STEPS,
    )


def __getattr__(name: str) -> Any:
    # the pybullet world is imported on first use, so scene tools work without a simulator
    if name == "World":
        from forklift_env.world import World

        return World
    raise AttributeError(f"module 'forklift_env' has no attribute {name!r}")
