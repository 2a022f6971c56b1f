"""BatchedVectorEnv steps like SyncVectorEnv: same observations, rewards, flags and infos,
autoresets included; bad arguments are refused."""

from __future__ import annotations

import functools
import re
from pathlib import Path
from typing import Any, cast

import gymnasium as gym
import numpy as np
import pytest

import forklift_env  # noqa: F401
from forklift_env.vector import BatchedVectorEnv

KWARGS: dict[str, Any] = {"scene": "thesis", "max_episode_steps": 30}


def assert_same(a: Any, b: Any, path: str = "") -> None:
    if isinstance(a, dict):
        assert list(a) == list(b), (path, list(a), list(b))  # the same keys in the same order
        for key in a:
            assert_same(a[key], b[key], f"{path}/{key}")
        return
    x, y = np.asarray(a), np.asarray(b)
    assert x.dtype == y.dtype and x.shape == y.shape, (path, x.dtype, y.dtype)
    if x.dtype == object:
        assert list(x) == list(y), path
    else:
        np.testing.assert_array_equal(x, y, err_msg=path)


class Wire:
    """A reply's way from a worker to the caller in this process: packed with the
    worker's list memo, through a real channel, its lists resolved by the caller's memo."""

    def __init__(self) -> None:
        import multiprocessing

        from forklift_env import vector
        from forklift_env.channel import channel_pair

        worker, caller = channel_pair(multiprocessing.get_context("spawn"), 1 << 16)
        self.worker = worker.open(0.0, lambda: True)
        self.caller = caller.open(0.0, lambda: True)
        self.worker_memo, self.caller_memo = vector.ListMemo(), vector.ListMemo()
        self.same = 0  # lists sent as the same objects as the last
        self.changed = 0  # lists sent as the places that changed

    def __call__(self, obs: Any, flags: Any, info: Any) -> Any:
        from forklift_env import vector

        meta, arrays = vector._pack_reply(obs, flags, info, self.worker_memo)
        if meta[0] == "fields":
            kinds = [place[0] for _, place in meta[3] if isinstance(place, tuple)]
            self.same += kinds.count("same")
            self.changed += kinds.count("changed")
        self.worker.send(meta, arrays, reuse=True)
        message, views = self.caller.recv_arrays(reuse=vector._plain)
        return vector._unpack_reply((self.caller_memo.resolved(message), views))


def actions(steps: int, n: int) -> np.ndarray:
    """A fixed action sequence for ``n`` envs: env 0 backs into the floor's bounds (a
    collision ends its episodes after about 20 steps), env 1 drives forward turning (into
    the bounds after about 37 steps), the others act at random (their episodes end at the
    time limit); every env autoresets at least once."""
    rng = np.random.default_rng(2)
    out = rng.uniform(-1.0, 1.0, (steps, n, 4)).astype(np.float32)
    out[:, 0] = (-1.0, 0.0, 0.0, 0.0)
    out[:, 1] = (1.0, 1.0, 0.0, 0.0)
    return out


def _copies(tree: Any) -> Any:
    """A deep copy of a step's answer (tuples, dicts and arrays)."""
    if isinstance(tree, dict):
        return {key: _copies(value) for key, value in tree.items()}
    if isinstance(tree, tuple):
        return tuple(_copies(value) for value in tree)
    return np.array(tree, copy=True)


def _closed(env: gym.Env[Any, Any]) -> bool:
    """Whether a ``ForkliftPalletEnv`` (under its wrappers) has released its world."""
    return cast(Any, env.unwrapped)._world is None


def _joiner(envs: list[gym.Env[Any, Any]]) -> BatchedVectorEnv:
    """A vector env without processes that joins the replies of one block of ``envs``
    (its ``_observations`` and ``_infos``)."""
    parent = object.__new__(BatchedVectorEnv)
    parent.num_envs, parent._blocks = len(envs), [(0, len(envs))]
    parent.single_observation_space = envs[0].observation_space
    return parent


def sync_env(n: int) -> gym.vector.SyncVectorEnv:
    return gym.vector.SyncVectorEnv([lambda: gym.make("ForkliftPallet-v0", **KWARGS)] * n)


@pytest.mark.parametrize(
    ("spin_s", "in_caller", "workers"),
    [(0.0, False, 2), (0.002, False, 2), (0.0, True, 2), (0.002, True, 3), (0.0, True, 1)],
)
def test_batched_equals_sync_vector_env(spin_s: float, in_caller: bool, workers: int) -> None:
    """Worker processes only; the caller stepping the first block too (with one or two
    worker processes, or none)."""
    batched = BatchedVectorEnv(
        "ForkliftPallet-v0",
        num_envs=3,
        workers=workers,
        spin_s=spin_s,
        in_caller=in_caller,
        **KWARGS,
    )
    assert len(batched._procs) == workers - in_caller
    sync = sync_env(3)
    try:
        assert batched.observation_space == sync.observation_space
        assert batched.action_space == sync.action_space
        for x, y in zip(batched.reset(seed=7), sync.reset(seed=7), strict=True):
            assert_same(x, y)
        ended = np.zeros(3, dtype=np.int64)
        last: Any = None
        for action in actions(70, 3):
            out = batched.step(action)
            expected = sync.step(action)
            for x, y in zip(out, expected, strict=True):
                assert_same(x, y)
            if last is not None:  # fresh arrays every step: the last step's are unchanged
                for x, y in zip(last[0], last[1], strict=True):
                    assert_same(x, y)
            last = out, _copies(out)
            ended += out[2] + 2 * out[3]
        assert ended[0] >= 2 and ended[1] >= 1 and ended[2] >= 4  # collisions, time limits
    finally:
        batched.close()
        sync.close()


def test_infos_changed_by_the_caller_leave_the_next_steps_as_sync_vector_envs() -> None:
    """The info arrays of a step are the caller's to change: the arrays of objects kept
    for the next steps (while the envs give the very same objects) and the masks are
    copies, not shared with later steps."""
    batched = BatchedVectorEnv("ForkliftPallet-v0", num_envs=4, workers=2, **KWARGS)
    sync = sync_env(4)
    try:
        for x, y in zip(batched.reset(seed=3), sync.reset(seed=3), strict=True):
            assert_same(x, y)
        for action in actions(40, 4):
            out = batched.step(action)
            for x, y in zip(out, sync.step(action), strict=True):
                assert_same(x, y)
            infos = out[4]
            masks = [key for key in infos if key.startswith("_")]
            infos[masks[0]][:] = False  # one key's mask, not the others'
            assert all(infos[key].all() for key in masks[1:])
            for key, value in infos.items():
                if key.startswith("_"):
                    value[:] = False
                elif value.dtype == object:
                    value[:] = "changed"
        assert "pallet_pose" in batched._columns  # the kept arrays of objects were used
    finally:
        batched.close()
        sync.close()


def test_block_steps_rows_like_sync_vector_env() -> None:
    """A worker's block of envs, stepped by ``step_row`` with the wrappers' work done by
    the block, gives what ``SyncVectorEnv`` gives (in this process, env by env), its
    replies through a channel."""
    from forklift_env import vector

    n = 3
    envs = [gym.make("ForkliftPallet-v0", **KWARGS) for _ in range(n)]
    block = vector._Block(envs)
    assert all(step is not None for step in block.direct)
    parent = _joiner(envs)
    sync = sync_env(n)

    wire = Wire()

    def merged(reply: tuple[Any, ...]) -> tuple[Any, ...]:
        obs, flags, info = wire(*reply)
        return (parent._observations([obs]), *flags, parent._infos([info]))

    try:
        obs, info = block.reset(list(range(n)), None)
        first = merged((obs, [], info))
        for x, y in zip(first, sync.reset(seed=0), strict=True):
            assert_same(x, y)
        direct = 0
        for action in actions(70, n):
            reply = block.step(action)
            direct += sum(block.idle) - sum(block.ended)
            for x, y in zip(merged(reply), sync.step(action), strict=True):
                assert_same(x, y)
        assert direct > 150  # most steps were made by rows
        assert wire.same > 70  # lists of the same objects as the last reply's, not sent
    finally:
        for env in envs:
            env.close()
        sync.close()


def test_bad_arguments() -> None:
    with pytest.raises(ValueError, match="num_envs"):
        BatchedVectorEnv("ForkliftPallet-v0", num_envs=0)
    with pytest.raises(ValueError, match="workers"):
        BatchedVectorEnv("ForkliftPallet-v0", num_envs=2, workers=3)
    with pytest.raises(ValueError, match="spin_s"):
        BatchedVectorEnv("ForkliftPallet-v0", num_envs=2, spin_s=-1.0)
    with pytest.raises(ValueError, match="spin_s"):
        BatchedVectorEnv("ForkliftPallet-v0", num_envs=2, spin_s=float("nan"))
    with pytest.raises(ValueError, match="in_caller"):
        BatchedVectorEnv("ForkliftPallet-v0", num_envs=2, in_caller=1)  # type: ignore[arg-type]


def test_info_batching_equals_add_info() -> None:
    """Blocks batched by key and merged give what ``VectorEnv._add_info`` gives env by env:
    missing keys, types that change between envs or blocks, objects, arrays, nested dicts."""
    from forklift_env import vector

    def merged(infos: list[dict[str, Any]], blocks: list[tuple[int, int]]) -> dict[str, Any]:
        env = object.__new__(BatchedVectorEnv)
        env.num_envs, env._blocks = len(infos), blocks
        replies = []
        for start, stop in blocks:
            block = vector._info_block(infos[start:stop])
            replies.append(Wire()({"x": np.zeros((stop - start, 2))}, [], block)[2])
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


def test_lists_of_the_same_objects_are_sent_once() -> None:
    """A worker's info list sends only the places whose objects are not the very ones of
    its last reply, and the caller puts them into the list it last got, not an older one."""
    from forklift_env import vector

    wire = Wire()
    first = [(0, 1), (0, 2), None, "x", (3,), (4,), 5.0, 6.0]
    second = [*first[:3], ("y",), *first[4:]]  # one place changed
    third = [(k,) for k in range(8)]  # every place: sent whole
    steps = (  # the values, then how many lists went as the same and as changes so far
        (first, 0, 0),
        (list(first), 1, 0),
        (second, 1, 1),
        (list(second), 2, 1),
        (first, 2, 2),
        (third, 2, 2),
        (list(third), 3, 2),
    )
    for values, same, changed in steps:
        block = vector._info_block([{"o": v, "f": 1.5} for v in values])
        _, _, (kind, data) = wire({"x": np.zeros((8, 1))}, [], block)
        assert kind == "columns" and data["o"][0] == values
        assert (wire.same, wire.changed) == (same, changed)
    # an object that changes in place is sent every time, not as "the same"
    history = [1]
    for _ in range(3):
        block = vector._info_block([{"o": history, "f": 1.5}, {"o": None, "f": 2.5}])
        _, _, (_, data) = wire({"x": np.zeros((2, 1))}, [], block)
        assert data["o"][0] == [history, None]
        history.append(len(history) + 1)
    # arrays of objects stay in the description (not beside it, as raw bytes)
    tags = [np.array(["a", None], dtype=object), np.array([None, (1, 2)], dtype=object)]
    block = vector._info_block([{"tags": t} for t in tags])
    _, _, (_, data) = wire({"x": np.zeros((2, 1))}, [], block)
    assert data["tags"][0].dtype == object and data["tags"][0].tolist() == [
        t.tolist() for t in tags
    ]


def test_block_of_other_envs_steps_like_sync_vector_env() -> None:
    """Envs under another wrapper are stepped by their ``step`` (the block's generic
    loop) and still give what ``SyncVectorEnv`` gives."""
    from forklift_env import vector

    def make() -> gym.Env[Any, Any]:
        return gym.wrappers.TransformReward(
            gym.make("ForkliftPallet-v0", **KWARGS), lambda r: 2.0 * float(r)
        )

    n = 3
    envs = [make() for _ in range(n)]
    block = vector._Block(envs)
    assert not block.by_rows
    parent = _joiner(envs)
    sync = gym.vector.SyncVectorEnv([make] * n)
    wire = Wire()
    try:
        block.reset(list(range(n)), None)
        sync.reset(seed=0)
        for action in actions(70, n):
            obs, flags, info = wire(*block.step(action))
            got = (parent._observations([obs]), *flags, parent._infos([info]))
            for x, y in zip(got, sync.step(action), strict=True):
                assert_same(x, y)
    finally:
        for env in envs:
            env.close()
        sync.close()


def test_a_refused_reset_and_bad_actions_leave_it_as_sync_vector_env() -> None:
    """A reset refused (an unknown option) zeroes env 0's time-limit count in both, as
    TimeLimit.reset does before its env raises (one block: with several, the first env of
    each tries the reset); actions of records are refused by the env (not by the
    channel), too few rows by a clear error."""
    kwargs: dict[str, Any] = {"scene": "thesis", "max_episode_steps": 6}
    batched = BatchedVectorEnv("ForkliftPallet-v0", num_envs=2, workers=1, **kwargs)
    sync = gym.vector.SyncVectorEnv([lambda: gym.make("ForkliftPallet-v0", **kwargs)] * 2)
    rng = np.random.default_rng(0)
    try:
        batched.reset(seed=0)
        sync.reset(seed=0)
        for t in range(12):
            if t == 3:
                for env in (batched, sync):
                    with pytest.raises(ValueError, match="bogus"):
                        env.reset(seed=0, options={"bogus": 1})
            action = rng.uniform(-0.3, 0.3, (2, 4)).astype(np.float32)
            for x, y in zip(batched.step(action), sync.step(action), strict=True):
                assert_same(x, y)
    finally:
        batched.close()
    two = BatchedVectorEnv("ForkliftPallet-v0", num_envs=2, workers=2, **kwargs)
    try:  # a worker process: actions go to it through the channel
        two.reset(seed=0)
        records = np.zeros(2, dtype=[("a", "f4", (4,))])
        with pytest.raises(ValueError) as expected:
            sync.step(records)
        with pytest.raises(ValueError, match=re.escape(str(expected.value)[:20])):
            two.step(records)
        with pytest.raises(ValueError, match="one row per env"):
            two.step(np.zeros((1, 4), dtype=np.float32))
    finally:
        two.close()
        sync.close()


@pytest.mark.parametrize("in_caller", [False, True])
def test_dict_actions_are_split_by_rows(in_caller: bool) -> None:
    """A Dict action space's batch (a dict of arrays) is split into each block's rows and
    each env's own action, as SyncVectorEnv gives them."""
    env_id = "vector_probe_envs:DictAction-v0"
    batched = BatchedVectorEnv(env_id, num_envs=3, workers=2, in_caller=in_caller)
    sync = gym.vector.SyncVectorEnv([lambda: gym.make(env_id)] * 3)
    try:
        assert batched.action_space == sync.action_space
        for x, y in zip(batched.reset(seed=3), sync.reset(seed=3), strict=True):
            assert_same(x, y)
        sync.action_space.seed(4)
        for _ in range(6):  # an episode's end and autoreset included
            action = sync.action_space.sample()
            for x, y in zip(batched.step(action), sync.step(action), strict=True):
                assert_same(x, y)
    finally:
        batched.close()
        sync.close()


@pytest.mark.parametrize(("num_envs", "workers"), [(2, 1), (4, 2)])
def test_info_values_changed_in_place_are_read_every_step(num_envs: int, workers: int) -> None:
    """Envs that give the same array object every step, changed in place, in a column of
    several dtypes (a list): every step's values, not the first's kept."""
    env_id = "vector_probe_envs:InPlaceInfo-v0"
    batched = BatchedVectorEnv(env_id, num_envs=num_envs, workers=workers)
    sync = gym.vector.SyncVectorEnv([lambda: gym.make(env_id)] * num_envs)
    try:
        for x, y in zip(batched.reset(seed=1), sync.reset(seed=1), strict=True):
            assert_same(x, y)
        action = np.zeros((num_envs, 1), dtype=np.float32)
        for _ in range(6):
            out, expected = batched.step(action), sync.step(action)
            for x, y in zip(out, expected, strict=True):
                assert_same(x, y)
    finally:
        batched.close()
        sync.close()


def test_a_ctrl_c_of_the_terminal_leaves_the_workers_working() -> None:
    """SIGINT sent to a worker process (a terminal's Ctrl-C reaches the whole process
    group) is ignored there: the worker lives on and answers."""
    import os
    import signal
    import time

    batched = BatchedVectorEnv("ForkliftPallet-v0", num_envs=2, workers=2, **KWARGS)
    sync = sync_env(2)
    try:
        batched.reset(seed=0)
        sync.reset(seed=0)
        (proc,) = batched._procs
        assert proc.pid is not None
        os.kill(proc.pid, signal.SIGINT)
        time.sleep(0.2)  # time for a signal to act
        assert proc.is_alive()
        for action in actions(3, 2):
            for x, y in zip(batched.step(action), sync.step(action), strict=True):
                assert_same(x, y)
    finally:
        batched.close()
        sync.close()
    assert proc.exitcode == 0


@pytest.mark.parametrize("in_caller", [False, True])
def test_partial_reset_and_worker_errors_are_clear(in_caller: bool) -> None:
    """What a worker cannot do is raised in the caller, with the worker's message, and
    the vector env goes on working (or closes cleanly)."""
    batched = BatchedVectorEnv(
        "ForkliftPallet-v0", num_envs=2, workers=2, in_caller=in_caller, **KWARGS
    )
    try:
        batched.reset(seed=0)
        with pytest.raises(ValueError, match="reset_mask"):
            batched.reset(seed=0, options={"reset_mask": np.array([True, False])})
        with pytest.raises(ValueError, match="unknown reset option") as raised:
            batched.reset(seed=0, options={"no_such_option": 1})
        where = "the caller's process" if in_caller else "its process"
        assert f"worker 0 (envs 0 to 0, in {where})" in "".join(raised.value.__notes__)
        obs, info = batched.reset(seed=3)  # every pipe is in step again
        sync = sync_env(2)
        try:
            for x, y in zip((obs, info), sync.reset(seed=3), strict=True):
                assert_same(x, y)
            action = actions(1, 2)[0]
            for x, y in zip(batched.step(action), sync.step(action), strict=True):
                assert_same(x, y)
        finally:
            sync.close()
    finally:
        batched.close()
    from forklift_env.scene import SceneError

    with pytest.raises(SceneError, match="no_such_scene"):
        BatchedVectorEnv(
            "ForkliftPallet-v0", num_envs=2, workers=2, in_caller=in_caller, scene="no_such_scene"
        )


def test_default_polling_follows_the_cores(monkeypatch: pytest.MonkeyPatch) -> None:
    """Workers poll by default only when they fit on the cores the caller may use."""
    from forklift_env import vector

    monkeypatch.setattr(vector.os, "sched_getaffinity", lambda pid: {0, 1}, raising=False)
    assert vector.default_spin_s(2) == vector.SPIN_S > 0.0
    assert vector.default_spin_s(3) == 0.0
    one = BatchedVectorEnv("ForkliftPallet-v0", num_envs=1, workers=1, **KWARGS)
    assert one.spin_s == vector.SPIN_S
    one.close()
    monkeypatch.setattr(vector.os, "sched_getaffinity", lambda pid: {0}, raising=False)
    assert vector.default_spin_s(1) == vector.SPIN_S
    assert vector.default_spin_s(2) == 0.0
    two = BatchedVectorEnv("ForkliftPallet-v0", num_envs=2, workers=2, **KWARGS)
    assert two.spin_s == 0.0
    two.close()


@pytest.mark.parametrize("in_caller", [False, True])
def test_a_worker_process_that_dies_is_named(in_caller: bool) -> None:
    """A worker process killed between steps: the next step raises an error naming it and
    its exit code (not a bare EOFError), and the vector env is closed."""
    import os
    import signal

    batched = BatchedVectorEnv(
        "ForkliftPallet-v0", num_envs=3, workers=2, in_caller=in_caller, **KWARGS
    )
    try:
        batched.reset(seed=0)
        batched.step(actions(1, 3)[0])
        proc = batched._procs[-1]
        assert proc.pid is not None
        os.kill(proc.pid, signal.SIGKILL)
        proc.join(timeout=10)
        envs = "1 to 2" if in_caller else "2 to 2"  # the caller holds the smallest block
        with pytest.raises(RuntimeError, match=rf"worker 1 \(envs {envs}.*exit code -9"):
            batched.step(actions(1, 3)[0])
        assert batched.closed
        assert all(p.exitcode == 0 for p in batched._procs[:-1])  # the others closed cleanly
        if in_caller:
            assert batched._local is not None
            assert all(_closed(env) for env in batched._local.envs)
        with pytest.raises(gym.error.ClosedEnvironmentError):
            batched.step(actions(1, 3)[0])
    finally:
        batched.close()


def test_interrupted_calls_and_copies_leave_it_working() -> None:
    """A call interrupted in the caller's block (Ctrl-C) or while it waits for a worker
    leaves no stale reply behind (the next call is answered by its own replies); a copy
    is refused before anything is copied; close closes the caller's envs and stops the
    workers. The caller holds the smallest block."""
    import copy

    batched = BatchedVectorEnv("ForkliftPallet-v0", num_envs=4, workers=3, **KWARGS)
    sync = sync_env(4)
    block = batched._local
    assert block is not None
    try:
        assert batched._blocks == [(0, 1), (1, 2), (2, 4)]
        batched.reset(seed=1)
        real_step = block.step

        def interrupted(acts: Any) -> Any:
            raise KeyboardInterrupt

        block.step = interrupted  # type: ignore[method-assign,assignment]
        with pytest.raises(KeyboardInterrupt):
            batched.step(actions(1, 4)[0])  # the workers stepped, the caller's block not
        block.step = real_step  # type: ignore[method-assign]
        for x, y in zip(batched.reset(seed=1), sync.reset(seed=1), strict=True):
            assert_same(x, y)
        a = actions(1, 4)[0]
        batched._send([("step", a[start:stop]) for start, stop in batched._remote])  # unread
        for x, y in zip(batched.reset(seed=2), sync.reset(seed=2), strict=True):
            assert_same(x, y)
        for action in actions(5, 4):
            for x, y in zip(batched.step(action), sync.step(action), strict=True):
                assert_same(x, y)
        with pytest.raises(TypeError, match="cannot be copied"):
            copy.deepcopy(batched)
        for x, y in zip(batched.step(a), sync.step(a), strict=True):
            assert_same(x, y)
    finally:
        batched.close()
        sync.close()
    assert all(_closed(env) for env in block.envs)
    assert all(p.exitcode == 0 for p in batched._procs)


@pytest.mark.parametrize(
    ("kwargs", "bare", "in_runs_at_least"),
    [
        ({"scene": "thesis", "max_episode_steps": 120}, False, 0.4),
        ({"scene": "aisles", "reward_type": "sparse", "collision_reward": -5.0}, False, 0.4),
        ({"scene": "random:3", "max_episode_steps": 90}, False, 0.4),
        ({"scene": "loading", "max_episode_steps": 150}, False, 0.2),
        # the env's own step limit (no TimeLimit wrapper): runs end by it
        ({"scene": "thesis", "max_episode_steps": 45}, True, 0.4),
        # carrying at the start: put down, then backed out (free once the forks are out)
        ({"scene": "thesis", "task": "deliver", "max_episode_steps": 200}, False, 0.05),
        # the achieved goal moves with the truck: free steps one env at a time
        ({"scene": "thesis", "task": "approach", "max_episode_steps": 90}, False, 0.0),
        ({"scene": "aisles", "task": "pick", "max_episode_steps": 90}, False, 0.0),
        ({"scene": "thesis", "lidar_rays": 8, "max_episode_steps": 90}, False, 0.0),
    ],
)
def test_runs_of_free_steps_equal_sync_vector_env(
    kwargs: dict[str, Any], bare: bool, in_runs_at_least: float
) -> None:
    """A block whose envs spend most steps in runs of free steps (stepped together, their
    objects brought up to date when they leave) gives what ``SyncVectorEnv`` gives, for
    several scenes, rewards, tasks and step limits, episode ends, steps near obstacles and
    refused actions (a NaN) included: after a refusal both go on as they are."""
    from forklift_env import vector
    from forklift_env.env import ForkliftPalletEnv

    def make() -> gym.Env[Any, Any]:
        return ForkliftPalletEnv(**kwargs) if bare else gym.make("ForkliftPallet-v0", **kwargs)

    n, steps = 6, 260
    envs = [make() for _ in range(n)]
    block = vector._Block(envs)
    assert block.runs is not None
    sync = gym.vector.SyncVectorEnv([make] * n)
    parent = _joiner(envs)
    rng = np.random.default_rng(5)
    moves = rng.uniform(-1.0, 1.0, (steps, n, 4)).astype(np.float32)
    moves[:, :, 0] = np.abs(moves[:, :, 0]) * np.where(np.arange(n) % 2, 1.0, -1.0)
    bad = rng.random((steps, n)) < 0.02  # a bad action now and then: refused
    episode_step = np.zeros(n, dtype=np.int64)
    in_runs = refused = 0
    try:
        obs, info = block.reset(list(range(n)), None)
        merged = parent._observations([obs]), parent._infos([info])
        for x, y in zip(merged, sync.reset(seed=0), strict=True):
            assert_same(x, y)
        for t, action in enumerate(moves):
            if kwargs.get("task") == "deliver":  # lower the pallet, then back out
                early = episode_step < 70
                action[early, 0] = np.where(episode_step[early] > 8, -0.5, 0.0)
                action[early, 1] *= 0.1
                action[early, 2] = -1.0
            action[bad[t]] = np.nan
            episode_step += 1
            in_runs += sum(block.runs.in_run)
            try:
                reply = vector._pack_reply(*block.step(action))
            except (ValueError, RuntimeError) as error:
                # a NaN for an env that steps (not one resetting) is refused; after a
                # refusal both step on as they are (an env that ended in the refused
                # call is then stepped, not reset, and refuses: both are started again)
                with pytest.raises(type(error), match=re.escape(str(error)[:20])):
                    sync.step(action)
                refused += 1
                if isinstance(error, RuntimeError):  # stuck in both: start both again
                    episode_step[:] = 0
                    obs, info = block.reset(list(range(n)), None)
                    merged = parent._observations([obs]), parent._infos([info])
                    for x, y in zip(merged, sync.reset(seed=0), strict=True):
                        assert_same(x, y)
                continue
            got = vector._unpack_reply(reply)
            out = (parent._observations([got[0]]), *got[1], parent._infos([got[2]]))
            expected = sync.step(action)
            for x, y in zip(out, expected, strict=True):
                assert_same(x, y)
            episode_step[expected[2] | expected[3]] = -1  # reset at the next step
        assert refused > 0
        assert in_runs >= in_runs_at_least * n * steps  # steps made in runs
    finally:
        for env in envs:
            env.close()
        sync.close()


@pytest.mark.skipif(not Path("/proc").is_dir(), reason="reads process states from /proc")
@pytest.mark.parametrize("when", ["after_reset", "while_starting"])
def test_worker_processes_stop_when_the_caller_is_killed(tmp_path: Path, when: str) -> None:
    """A caller that dies without closing (no atexit, as under SIGKILL) leaves no worker
    process behind, whether it dies after a reset or while its worker is still starting:
    each worker notices its caller is gone while it waits and stops."""
    import os
    import subprocess
    import sys
    import time

    early = (
        "import multiprocessing.context as context\n"
        "start = context.SpawnProcess.start\n"
        "def started(self):\n"
        "    start(self)\n"
        "    print(self.pid, flush=True)\n"
        "    os._exit(0)\n"
        "context.SpawnProcess.start = started\n"
    )
    script = (
        "import os, sys\n" + (early if when == "while_starting" else "") + "import forklift_env\n"
        "from forklift_env.vector import BatchedVectorEnv\n"
        "envs = BatchedVectorEnv('ForkliftPallet-v0', num_envs=2, workers=2, scene='thesis')\n"
        "envs.reset(seed=0)\n"
        "print(envs._procs[0].pid, flush=True)\n"
        "os._exit(0)\n"
    )
    # output to a file: a worker left behind would hold a pipe open (and the run with it)
    out = tmp_path / "out.txt"
    with out.open("w") as stream:
        done = subprocess.run([sys.executable, "-c", script], stdout=stream, stderr=stream)
    assert done.returncode == 0, out.read_text()
    pid = int(out.read_text().split()[-1])

    def running() -> bool:
        try:
            state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
        except OSError:
            return False
        return state != "Z"

    for _ in range(600):  # it checks every 0.1 s; a loaded machine may take a while
        if not running():
            break
        time.sleep(0.1)
    else:
        os.kill(pid, 9)
        pytest.fail(f"worker process {pid} still runs after its caller was killed")


def _wide_goal(env: gym.Env[Any, Any]) -> None:
    """The env's achieved goal (the pallet's, kept while the pallet does not move) made
    float64: its info's previous goals are then float64 arrays, not the float32 arrays a
    block's free runs hold (SyncVectorEnv's column takes env 0's dtype)."""
    u = cast(Any, env.unwrapped)
    key, goal = u._pallet_goal_cache
    assert u._achieved is goal
    wide = goal.astype(np.float64)
    u._pallet_goal_cache = (key, wide)
    u._achieved = wide


@pytest.mark.parametrize("free", [True, False])
def test_info_values_of_another_type_keep_sync_vector_envs_dtype(free: bool) -> None:
    """Env 0's previous goals of another dtype (float64) than the block's arrays: in a run
    of free steps (``free``) its info columns are lists, not the block's float32 arrays;
    stepped by its own path beside envs in runs (not ``free``) its values do not fit the
    block's arrays. Either way the info is SyncVectorEnv's (a float64 column)."""
    from forklift_env import vector

    kwargs: dict[str, Any] = {"scene": "thesis", "max_episode_steps": 60}
    n = 3

    def make() -> gym.Env[Any, Any]:
        return gym.make("ForkliftPallet-v0", **kwargs)

    envs = [make() for _ in range(n)]
    block = vector._Block(envs)
    assert block.runs is not None
    sync = gym.vector.SyncVectorEnv([make] * n)
    parent = _joiner(envs)
    wire = Wire()
    rng = np.random.default_rng(11)
    in_run = outside = 0
    try:
        obs, info = block.reset(list(range(n)), None)
        sync.reset(seed=0)
        for t in range(33):
            if t == 3:  # the wrappers' checks done (they would warn of a float64 goal)
                block.runs.leave_all()  # the env objects up to date, out of their runs
                for env in (envs[0], sync.envs[0]):
                    _wide_goal(env)
                    if not free:  # env 0 by its own path only (never in a run)
                        cast(Any, env.unwrapped)._free_steps = False
            action = rng.uniform(-0.4, 0.4, (n, 4)).astype(np.float32)
            whole = block.all_idle and not any(block.ended)
            reply = wire(*block.step(action))
            got = (parent._observations([reply[0]]), *reply[1], parent._infos([reply[2]]))
            expected = sync.step(action)
            for x, y in zip(got, expected, strict=True):
                assert_same(x, y)
            assert t < 4 or expected[4]["previous_achieved_goal"].dtype == np.float64
            if whole:
                in_run += block.runs.in_run[0]
                outside += not block.runs.in_run[0] and any(block.runs.in_run[1:])
        assert (in_run if free else outside) > 10  # the case asked for was stepped
    finally:
        for env in envs:
            env.close()
        sync.close()


def test_resets_of_another_info_beside_runs_equal_sync_vector_env() -> None:
    """An env whose reset's info has a key more than its step's (first: the count of its
    resets), reset while the others are in runs of free steps: the block resets it once
    as an env of another info (the others stepped by rows without it, some in runs) and
    gives what ``SyncVectorEnv`` gives. Time limits of their own end the envs' episodes at
    different steps."""
    import itertools

    from forklift_env import vector

    limits = (9, 14, 23, 31)
    n = len(limits)

    def make(k: int) -> gym.Env[Any, Any]:
        env = gym.make("ForkliftPallet-v0", scene="thesis", max_episode_steps=limits[k])
        if k == 1:
            reset, resets = env.reset, itertools.count()

            def tagged(**kwargs: Any) -> Any:
                obs, info = reset(**kwargs)
                return obs, {"resets": next(resets), **info}

            env.reset = tagged  # type: ignore[method-assign]
        return env

    envs = [make(k) for k in range(n)]
    block = vector._Block(envs)
    runs = block.runs
    assert runs is not None
    sync = gym.vector.SyncVectorEnv([functools.partial(make, k) for k in range(n)])
    parent = _joiner(envs)
    beside = 0  # calls of some envs of the block with envs in runs among them
    step = runs.step

    def spied(ks: Any, *rest: Any) -> Any:
        nonlocal beside
        beside += len(ks) < n and any(runs.in_run[k] for k in ks)
        return step(ks, *rest)

    runs.step = spied  # type: ignore[method-assign, assignment]
    rng = np.random.default_rng(3)
    moves = rng.uniform(-1.0, 1.0, (100, n, 4)).astype(np.float32)
    moves[:, :, 0] = np.abs(moves[:, :, 0]) * np.where(np.arange(n) % 2, 1.0, -1.0)
    try:
        obs, info = block.reset(list(range(n)), None)
        merged = parent._observations([obs]), parent._infos([info])
        for x, y in zip(merged, sync.reset(seed=0), strict=True):
            assert_same(x, y)
        for action in moves:
            got = vector._unpack_reply(vector._pack_reply(*block.step(action)))
            out = (parent._observations([got[0]]), *got[1], parent._infos([got[2]]))
            for x, y in zip(out, sync.step(action), strict=True):
                assert_same(x, y)
        assert beside >= 3
    finally:
        for env in envs:
            env.close()
        sync.close()


def test_block_counts_the_steps_that_took_the_envs_own_path() -> None:
    """``FreeRuns.own_steps`` counts the env steps made by the env's own path (its
    ``step_row``, or its Python step where the compiled step of a run handed it back),
    ``FreeRuns.fallbacks`` the latter; the other steps were stepped together in runs."""
    from forklift_env import vector

    n = 3
    block = vector._Block([gym.make("ForkliftPallet-v0", **KWARGS) for _ in range(n)])
    runs = block.runs
    assert runs is not None
    calls = {"row": 0, "fell": 0}
    inside = [False]

    def counted(env: Any) -> None:
        row, python_step = env.step_row, env._python_step

        def step_row(action: Any) -> Any:
            calls["row"] += 1
            inside[0] = True
            try:
                return row(action)
            finally:
                inside[0] = False

        def fell_back(action: Any) -> Any:
            if not inside[0]:
                calls["fell"] += 1
            return python_step(action)

        env.step_row, env._python_step = step_row, fell_back

    for env in runs.envs:
        counted(env)
    block.reset(list(range(n)), None)
    steps = 0
    for action in actions(120, n):
        block.step(action)
        steps += n
    assert runs.own_steps == calls["row"] + calls["fell"]
    assert runs.fallbacks == calls["fell"]
    assert 0 < calls["row"] and runs.own_steps < steps  # some steps in runs, some not
