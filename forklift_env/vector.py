"""A vector env that scales: several envs per worker process, stepped per message.

Gymnasium's ``AsyncVectorEnv`` sends one message per env and step; a forklift step costs
less than that message, so two workers were slower than one env in a loop. ``BatchedVectorEnv``
gives each of ``workers`` processes a block of the ``num_envs`` envs: one message carries
the block's actions, the worker steps its envs in a loop and answers with the block already
batched: observations stacked into arrays, rewards and flags as arrays, infos by key (one
list of values per key). The parent only copies blocks into place and turns each info key
into its array once per step, however many envs there are, so the message and batching cost
is shared by the block.

It is a ``gymnasium.vector.VectorEnv`` with the same semantics as ``SyncVectorEnv``
(autoreset on the next step, infos as dicts of arrays with ``_key`` masks, fresh arrays
every step), so

    envs = BatchedVectorEnv("ForkliftPallet-v0", num_envs=8, workers=2, scene="thesis")
    obs, infos = envs.reset(seed=0)
    obs, rewards, terminations, truncations, infos = envs.step(envs.action_space.sample())

gives, for the same seeds and actions, what ``SyncVectorEnv`` of the same envs gives (a test
compares them). Env k is seeded ``seed + k`` on reset, whatever worker holds it.
"""

from __future__ import annotations

import multiprocessing
from collections.abc import Sequence
from multiprocessing.connection import Connection
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space, concatenate, create_empty_array

#: The infos of a block: ``("columns", keys)`` with ``keys`` mapping each info key to
#: (its values, their indices in the block or None for every env), the values an array
#: when every env has the key with values of one numeric type (or arrays of one dtype and
#: shape) and a list otherwise; or ``("raw", infos)`` when an info holds a nested dict or
#: ``final_obs`` (merged env by env).
InfoBlock = tuple[str, Any]


def _numeric(value: Any) -> bool:
    """A value ``VectorEnv._add_info`` batches into an array of its own type."""
    return type(value) in (int, float, bool) or issubclass(type(value), np.number)


def _info_block(infos: Sequence[dict[str, Any]]) -> InfoBlock:
    """The infos of a block's envs, by key."""
    columns: dict[str, tuple[list[Any], list[int]]] = {}
    for k, info in enumerate(infos):
        for key, value in info.items():
            if key == "final_obs" or isinstance(value, dict):
                return ("raw", list(infos))
            column = columns.get(key)
            if column is None:
                column = columns[key] = ([], [])
            column[0].append(value)
            column[1].append(k)
    n = len(infos)
    block: dict[str, tuple[Any, list[int] | None]] = {}
    for key, (values, at) in columns.items():
        block[key] = (values, at) if len(at) < n else (_uniform_array(values), None)
    return ("columns", block)


def _uniform_array(values: list[Any]) -> Any:
    """``values`` as the array ``VectorEnv._add_info`` would build of them when they share
    one numeric type (or are arrays of one dtype and shape), else the list itself."""
    first = values[0]
    kind = type(first)
    if not all(type(v) is kind for v in values):
        return values
    if _numeric(first):
        return np.array(values, dtype=kind)
    if kind is np.ndarray and all(
        v.dtype == first.dtype and v.shape == first.shape for v in values
    ):
        return np.stack(values)
    return values


def _values(column: Any) -> list[Any]:
    """The values of a column (an array's elements as ``_add_info`` would see them)."""
    if not isinstance(column, np.ndarray):
        return list(column)
    return column.tolist() if column.dtype == np.bool_ else list(column)


def _info_array(values: list[Any], n: int, at: list[int] | slice) -> Any:
    """The array ``VectorEnv._add_info`` builds of one key's values (its type from the
    first value, as there)."""
    first = values[0]
    if _numeric(first):
        array: Any = np.zeros(n, dtype=type(first))
    elif isinstance(first, np.ndarray):
        array = np.zeros((n, *first.shape), dtype=first.dtype)
    else:
        array = np.full(n, fill_value=None, dtype=object)
        indices = range(n)[at] if isinstance(at, slice) else at
        for i, value in zip(indices, values, strict=True):
            array[i] = value
        return array
    array[at] = values
    return array


class _Arrays:
    """Numeric arrays carried in one message as a single bytes buffer: pickling many small
    arrays costs far more than their bytes; ``take`` puts one in and returns its place."""

    def __init__(self) -> None:
        self.arrays: list[np.ndarray] = []

    def take(self, array: np.ndarray) -> int:
        self.arrays.append(np.ascontiguousarray(array))
        return len(self.arrays) - 1

    def packed(self) -> tuple[tuple[tuple[str, tuple[int, ...], int, int], ...], bytes]:
        """(dtype, shape, size, bytes) of each array, and their bytes end to end."""
        header = tuple((a.dtype.str, a.shape, a.size, a.nbytes) for a in self.arrays)
        return header, b"".join([a.tobytes() for a in self.arrays])


def _unpacked(
    header: tuple[tuple[str, tuple[int, ...], int, int], ...], blob: bytes
) -> list[np.ndarray]:
    """The arrays of ``_Arrays.packed`` (read-only views of ``blob``)."""
    out, offset = [], 0
    for dtype, shape, size, nbytes in header:
        out.append(np.frombuffer(blob, dtype, size, offset).reshape(shape))
        offset += nbytes
    return out


def _take_tree(tree: Any, arrays: _Arrays) -> Any:
    """``tree`` (batched observations: arrays in dicts and tuples) with every numeric array
    replaced by its place in ``arrays``."""
    if isinstance(tree, dict):
        return {key: _take_tree(value, arrays) for key, value in tree.items()}
    if isinstance(tree, tuple):
        return tuple(_take_tree(value, arrays) for value in tree)
    if isinstance(tree, np.ndarray) and tree.dtype != object:
        return arrays.take(tree)
    return ("object", tree)


def _put_tree(tree: Any, arrays: list[np.ndarray]) -> Any:
    """The inverse of ``_take_tree``."""
    if isinstance(tree, dict):
        return {key: _put_tree(value, arrays) for key, value in tree.items()}
    if isinstance(tree, int):
        return arrays[tree]
    if isinstance(tree, tuple) and len(tree) == 2 and tree[0] == "object":
        return tree[1]
    return tuple(_put_tree(value, arrays) for value in tree)


def _pack_reply(obs: Any, flags: Sequence[np.ndarray], info: InfoBlock) -> tuple[Any, ...]:
    """A worker's answer: observations, rewards and flags and the info columns that are
    arrays in one buffer; the rest (lists of objects, raw infos) pickled as they are."""
    arrays = _Arrays()
    obs_layout = _take_tree(obs, arrays)
    flag_places = [arrays.take(f) for f in flags]
    kind, data = info
    if kind == "columns":
        data = {
            key: (("array", arrays.take(col)) if isinstance(col, np.ndarray) else col, at)
            for key, (col, at) in data.items()
        }
    header, blob = arrays.packed()
    return obs_layout, flag_places, (kind, data), header, blob


def _unpack_reply(reply: tuple[Any, ...]) -> tuple[Any, list[np.ndarray], InfoBlock]:
    obs_layout, flag_places, (kind, data), header, blob = reply
    arrays = _unpacked(header, blob)
    if kind == "columns":
        data = {
            key: (
                (arrays[col[1]] if isinstance(col, tuple) and col[:1] == ("array",) else col),
                at,
            )
            for key, (col, at) in data.items()
        }
    return _put_tree(obs_layout, arrays), [arrays[i] for i in flag_places], (kind, data)


def _empty(space: gym.Space[Any], n: int) -> Any:
    """A batch of ``n`` zeroed observations of ``space``."""
    return create_empty_array(space, n=n, fn=np.zeros)


def _write(out: Any, block: Any, start: int, stop: int) -> None:
    """Copy a block of batched observations into rows ``start:stop`` of ``out``."""
    if isinstance(out, dict):
        for key, value in out.items():
            _write(value, block[key], start, stop)
    elif isinstance(out, tuple):
        for o, b in zip(out, block, strict=True):
            _write(o, b, start, stop)
    else:
        out[start:stop] = block


def _worker(conn: Connection, env_id: str, count: int, kwargs: dict[str, Any]) -> None:
    """Hold ``count`` envs and answer the parent's messages until ``close``."""
    import forklift_env  # noqa: F401  (registers the ids)

    envs = [gym.make(env_id, **kwargs) for _ in range(count)]
    space = envs[0].observation_space
    ended = [False] * count
    try:
        while True:
            command, payload = conn.recv()
            if command == "reset":
                seeds, options = payload
                out = [
                    env.reset(seed=s, options=options) for env, s in zip(envs, seeds, strict=True)
                ]
                ended = [False] * count
                obs = concatenate(space, [o for o, _ in out], _empty(space, count))
                conn.send(_pack_reply(obs, [], _info_block([i for _, i in out])))
            elif command == "step":
                observations, infos = [], []
                rewards = np.zeros(count, dtype=np.float64)
                terms = np.zeros(count, dtype=np.bool_)
                truncs = np.zeros(count, dtype=np.bool_)
                for k, (env, action) in enumerate(zip(envs, payload, strict=True)):
                    if ended[k]:  # next-step autoreset, as SyncVectorEnv does
                        o, info = env.reset()
                    else:
                        o, r, te, tr, info = env.step(action)
                        rewards[k], terms[k], truncs[k] = r, te, tr
                    ended[k] = bool(terms[k] or truncs[k])
                    observations.append(o)
                    infos.append(info)
                obs = concatenate(space, observations, _empty(space, count))
                conn.send(_pack_reply(obs, [rewards, terms, truncs], _info_block(infos)))
            elif command == "spaces":
                conn.send((envs[0].observation_space, envs[0].action_space, envs[0].metadata))
            elif command == "close":
                conn.send(None)
                return
            else:
                raise ValueError(f"unknown command {command!r}")
    finally:
        for env in envs:
            env.close()
        conn.close()


class BatchedVectorEnv(VectorEnv):
    """``num_envs`` copies of ``gym.make(env_id, **kwargs)`` in ``workers`` processes (see
    the module docstring). Envs are split into contiguous blocks, as even as possible."""

    metadata = {"autoreset_mode": AutoresetMode.NEXT_STEP}

    def __init__(self, env_id: str, num_envs: int, workers: int = 2, **kwargs: Any) -> None:
        if (
            isinstance(num_envs, bool)
            or not isinstance(num_envs, (int, np.integer))
            or num_envs < 1
        ):
            raise ValueError(f"num_envs must be a positive integer, got {num_envs!r}")
        if (
            isinstance(workers, bool)
            or not isinstance(workers, (int, np.integer))
            or not 1 <= workers <= num_envs
        ):
            raise ValueError(f"workers must be an integer in [1, num_envs], got {workers!r}")
        num_envs, workers = int(num_envs), int(workers)
        self.num_envs = num_envs
        blocks = np.array_split(np.arange(num_envs), workers)
        self._blocks = [(int(b[0]), int(b[-1]) + 1) for b in blocks]
        context = multiprocessing.get_context("spawn")  # no inherited pybullet or BLAS state
        self._conns: list[Connection] = []
        self._procs = []
        for start, stop in self._blocks:
            parent, child = context.Pipe()
            proc = context.Process(
                target=_worker, args=(child, env_id, stop - start, kwargs), daemon=True
            )
            proc.start()
            child.close()
            self._conns.append(parent)
            self._procs.append(proc)
        self._conns[0].send(("spaces", None))
        single_obs, single_action, env_metadata = self._conns[0].recv()
        self.single_observation_space = single_obs
        self.single_action_space = single_action
        self.observation_space = batch_space(single_obs, num_envs)
        self.action_space = batch_space(single_action, num_envs)
        self.metadata = {**env_metadata, "autoreset_mode": AutoresetMode.NEXT_STEP}
        self.render_mode = None
        self.closed = False

    def _observations(self, blocks: Sequence[Any]) -> Any:
        obs = create_empty_array(self.single_observation_space, n=self.num_envs, fn=np.zeros)
        for block, (start, stop) in zip(blocks, self._blocks, strict=True):
            _write(obs, block, start, stop)
        return obs

    def _infos(self, blocks: Sequence[InfoBlock]) -> dict[str, Any]:
        """The vector infos of the blocks' infos, as ``VectorEnv._add_info`` gives them."""
        if any(kind == "raw" for kind, _ in blocks):
            infos: dict[str, Any] = {}
            for (kind, data), (start, stop) in zip(blocks, self._blocks, strict=True):
                raw = data if kind == "raw" else _unbatched(data, stop - start)
                for k, info in enumerate(raw):
                    infos = self._add_info(infos, info, start + k)
            return infos
        keys: dict[str, None] = {}  # in the order of first appearance, as _add_info
        for _, data in blocks:
            keys.update(dict.fromkeys(data))
        infos = {}
        n = self.num_envs
        for key in keys:
            parts = [data.get(key) for _, data in blocks]
            arrays = [p[0] for p in parts if p is not None and isinstance(p[0], np.ndarray)]
            if len(arrays) == len(parts) and all(
                a.dtype == arrays[0].dtype and a.shape[1:] == arrays[0].shape[1:] for a in arrays
            ):  # every env has it, all of one type: the blocks' arrays end to end
                infos[key] = np.concatenate(arrays)
                infos[f"_{key}"] = np.ones(n, dtype=np.bool_)
                continue
            values: list[Any] = []
            at: list[int] = []
            for part, (start, stop) in zip(parts, self._blocks, strict=True):
                if part is not None:
                    values += _values(part[0])
                    at += range(start, stop) if part[1] is None else [start + i for i in part[1]]
            where: list[int] | slice = slice(None) if len(at) == n else at
            infos[key] = _info_array(values, n, where)
            mask = np.zeros(n, dtype=np.bool_)
            mask[where] = True
            infos[f"_{key}"] = mask
        return infos

    def reset(
        self,
        *,
        seed: int | Sequence[int | None] | None = None,
        options: dict[str, Any] | None = None,
    ) -> tuple[Any, dict[str, Any]]:
        """Reset every env: env k with ``seed + k`` (or ``seed[k]``, or unseeded)."""
        if seed is None or isinstance(seed, int | np.integer):
            seeds = [None if seed is None else int(seed) + k for k in range(self.num_envs)]
        else:
            seeds = [None if s is None else int(s) for s in seed]
            if len(seeds) != self.num_envs:
                raise ValueError(f"seed must have {self.num_envs} entries, got {len(seeds)}")
        for conn, (start, stop) in zip(self._conns, self._blocks, strict=True):
            conn.send(("reset", (seeds[start:stop], options)))
        replies = [_unpack_reply(conn.recv()) for conn in self._conns]
        return self._observations([r[0] for r in replies]), self._infos([r[2] for r in replies])

    def step(self, actions: Any) -> tuple[Any, Any, Any, Any, dict[str, Any]]:
        """Step every env with its row of ``actions`` (one message per worker)."""
        acts = np.asarray(actions)
        for conn, (start, stop) in zip(self._conns, self._blocks, strict=True):
            conn.send(("step", acts[start:stop]))
        replies = [_unpack_reply(conn.recv()) for conn in self._conns]
        return (
            self._observations([r[0] for r in replies]),
            np.concatenate([r[1][0] for r in replies]),
            np.concatenate([r[1][1] for r in replies]),
            np.concatenate([r[1][2] for r in replies]),
            self._infos([r[2] for r in replies]),
        )

    def close_extras(self, **kwargs: Any) -> None:
        for conn in self._conns:
            try:
                conn.send(("close", None))
                conn.recv()
            except (BrokenPipeError, EOFError, OSError):
                pass
            conn.close()
        for proc in self._procs:
            proc.join(timeout=10)
            if proc.is_alive():
                proc.terminate()


def _unbatched(columns: dict[str, tuple[Any, list[int] | None]], n: int) -> list[dict[str, Any]]:
    """The per-env infos of a block given by key."""
    infos: list[dict[str, Any]] = [{} for _ in range(n)]
    for key, (column, at) in columns.items():
        for i, value in zip(range(n) if at is None else at, _values(column), strict=True):
            infos[i][key] = value
    return infos
