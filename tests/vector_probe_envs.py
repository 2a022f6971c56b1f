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


class InPlaceInfo(gym.Env[np.ndarray, np.ndarray]):
    """An env whose info value ``"v"`` is its own buffer, changed in place every step (of
    int64 in the first env made, float64 in the next, and so on: a vector env's column of
    them is a list, of the same objects every step from the third on)."""

    observation_space = spaces.Box(-1e9, 1e9, (1,), np.float64)
    action_space = spaces.Box(-1.0, 1.0, (1,), np.float32)
    made = 0

    def __init__(self) -> None:
        kind = np.int64 if InPlaceInfo.made % 2 == 0 else np.float64
        InPlaceInfo.made += 1
        self.buffer = np.zeros(2, dtype=kind)
        self.t = 0

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        self.buffer[...] = 0
        self.t = 0
        return np.zeros(1), {"v": self.buffer.copy()}

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        self.buffer += 1
        self.t += 1
        # copies until the env checker has compared its first answers (it warns of reuse)
        value = self.buffer if self.t > 2 else self.buffer.copy()
        return np.array([float(self.buffer[0])]), 0.0, False, False, {"v": value}


gym.register("InPlaceInfo-v0", entry_point=f"{__name__}:InPlaceInfo")
