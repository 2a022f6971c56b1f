"""Small envs for the vector env's tests, importable by its worker processes (by the id
``vector_probe_envs:DictAction-v0``)."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces


class DictAction(gym.Env[np.ndarray, dict[str, Any]]):
    """An env whose actions are a Dict of a Box and a Discrete: its observation echoes the
    last action (and counts the steps); episodes end after 4 steps."""

    observation_space = spaces.Box(-10.0, 10.0, (4,), np.float64)
    action_space = spaces.Dict(
        {"move": spaces.Box(-1.0, 1.0, (2,), np.float32), "gear": spaces.Discrete(3)}
    )

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        self.t = 0
        return np.zeros(4), {"gear": -1}

    def step(self, action: dict[str, Any]) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        self.t += 1
        move, gear = action["move"], int(action["gear"])
        obs = np.array([move[0], move[1], gear, self.t], dtype=np.float64)
        return obs, float(gear), False, self.t >= 4, {"gear": gear}


gym.register("DictAction-v0", entry_point=f"{__name__}:DictAction")
