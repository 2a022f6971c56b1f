"""BatchedVectorEnv steps like SyncVectorEnv: same observations, rewards, flags and infos,
autoresets included; bad arguments are refused."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
import pytest

import forklift_env  # noqa: F401
from forklift_env.vector import BatchedVectorEnv

KWARGS: dict[str, Any] = {"scene": "thesis", "max_episode_steps": 12}


def assert_same(a: Any, b: Any, path: str = "") -> None:
    if isinstance(a, dict):
        assert set(a) == set(b), (path, set(a) ^ set(b))
        for key in a:
            assert_same(a[key], b[key], f"{path}/{key}")
        return
    x, y = np.asarray(a), np.asarray(b)
    assert x.dtype == y.dtype and x.shape == y.shape, (path, x.dtype, y.dtype)
    if x.dtype == object:
        assert list(x) == list(y), path
    else:
        np.testing.assert_array_equal(x, y, err_msg=path)


def test_batched_equals_sync_vector_env() -> None:
    batched = BatchedVectorEnv("ForkliftPallet-v0", num_envs=3, workers=2, **KWARGS)
    sync = gym.vector.SyncVectorEnv(
        [lambda: gym.make("ForkliftPallet-v0", **KWARGS) for _ in range(3)]
    )
    try:
        assert batched.observation_space == sync.observation_space
        assert batched.action_space == sync.action_space
        for x, y in zip(batched.reset(seed=7), sync.reset(seed=7), strict=True):
            assert_same(x, y)
        batched.action_space.seed(2)
        for _ in range(30):  # 12-step episodes: two autoresets per env
            action = batched.action_space.sample()
            for x, y in zip(batched.step(action), sync.step(action), strict=True):
                assert_same(x, y)
    finally:
        batched.close()
        sync.close()


def test_bad_arguments() -> None:
    with pytest.raises(ValueError, match="num_envs"):
        BatchedVectorEnv("ForkliftPallet-v0", num_envs=0)
    with pytest.raises(ValueError, match="workers"):
        BatchedVectorEnv("ForkliftPallet-v0", num_envs=2, workers=3)


def test_info_batching_equals_add_info() -> None:
    """Blocks batched by key and merged give what ``VectorEnv._add_info`` gives env by env:
    missing keys, types that change between envs or blocks, objects, arrays, nested dicts."""
    import pickle

    from forklift_env import vector

    def merged(infos: list[dict[str, Any]], blocks: list[tuple[int, int]]) -> dict[str, Any]:
        env = object.__new__(BatchedVectorEnv)
        env.num_envs, env._blocks = len(infos), blocks
        replies = []
        for start, stop in blocks:
            block = vector._info_block(infos[start:stop])
            reply = vector._pack_reply({"x": np.zeros((stop - start, 2))}, [], block)
            replies.append(vector._unpack_reply(pickle.loads(pickle.dumps(reply)))[2])
        return env._infos(replies)

    def reference(infos: list[dict[str, Any]]) -> dict[str, Any]:
        env = object.__new__(BatchedVectorEnv)
        env.num_envs = len(infos)
        out: dict[str, Any] = {}
        for k, info in enumerate(infos):
            out = env._add_info(out, info, k)
        return out

    flat: list[dict[str, Any]] = [
        {"f": 1.5, "b": True, "o": None, "a": np.arange(3.0), "i": 2},
        {"f": 2.5, "b": False, "o": ("x", "y"), "a": np.ones(3), "i": 3},
        {"f": 3.5, "b": True, "o": None, "a": np.arange(3.0), "i": 4.75, "late": np.float32(1)},
        {"f": 4.5, "b": np.bool_(True), "o": 7, "a": np.zeros(3), "i": 5},
        {"f": 5.5, "b": False, "a": np.arange(3.0), "i": 6},
    ]
    for infos in (flat, [*flat[:4], {"nested": {"g": 1.0}}]):
        for blocks in ([(0, 5)], [(0, 2), (2, 5)], [(0, 1), (1, 3), (3, 5)]):
            assert_same(merged(infos, blocks), reference(infos))
