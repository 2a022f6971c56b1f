"""Hostile and edge-case input: clear refusals, never a traceback, nothing overwritten."""

from __future__ import annotations

import copy
import pickle

import pytest

from forklift_env.scene import load_scene
from forklift_env.world import World


def test_world_refuses_copy_and_pickle() -> None:
    with World(load_scene("thesis")) as world:
        for attempt in (copy.copy, copy.deepcopy, pickle.dumps):
            with pytest.raises(TypeError, match="owns its pybullet client"):
                attempt(world)
        assert world.forklift_contacts() == []  # the original still works
