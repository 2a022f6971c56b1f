"""forklift-env: a pybullet forklift that picks up EPAL pallets and delivers them.

``load_scene`` reads and validates a scene (file, built-in name or ``random:<seed>``),
``World`` builds its pybullet world, and importing the package registers the Gymnasium
environments of the task family: ``ForkliftApproach-v0``, ``ForkliftPick-v0``,
``ForkliftDeliver-v0`` and ``ForkliftPallet-v0`` (``forklift_env.env``).
"""

from __future__ import annotations

from typing import Any

import gymnasium

from forklift_env.scene import Scene, SceneError, builtin_scene_names, load_scene
from forklift_env.tasks import TASK_SPECS

__all__ = ["Scene", "SceneError", "World", "builtin_scene_names", "load_scene"]
__version__ = "0.1.0"

#: The registered ids: (id, task, time limit in steps), from ``forklift_env.tasks``.
ENV_IDS = tuple((spec.env_id, spec.name, spec.max_episode_steps) for spec in TASK_SPECS.values())
_MAX_EPISODE_STEPS = ENV_IDS[-1][2]
for _id, _task, _steps in ENV_IDS:
    if _id not in gymnasium.registry:
        gymnasium.register(
            id=_id,
            entry_point="forklift_env.env:ForkliftPalletEnv",
            max_episode_steps=_steps,
            kwargs={"task": _task},
        )


def __getattr__(name: str) -> Any:
    # the pybullet world is imported on first use, so scene tools work without a simulator
    if name == "World":
        from forklift_env.world import World

        return World
    raise AttributeError(f"module 'forklift_env' has no attribute {name!r}")
