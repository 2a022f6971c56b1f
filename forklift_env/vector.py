"""A vector env that scales: blocks of envs, each stepped per message.

Gymnasium's ``AsyncVectorEnv`` sends one message per env and step; a forklift step costs
less than that message, so two workers were slower than one env in a loop. ``BatchedVectorEnv``
splits its ``num_envs`` envs into one block per worker: the caller's own process steps the
first block (``in_caller``, the default) while worker processes step the others, one message
carrying a block's actions and its answer the block already batched: observations stacked
into arrays, rewards and flags as arrays, infos by key (an array per key when its values
allow, else a list). In a block of ``ForkliftPalletEnv``s made by ``gym.make`` the block does
the work of the wrappers, and the envs whose truck moves in free space (most steps under
random actions) are stepped together: one compiled call and a few array operations for all of
them (``forklift_env.free_runs``), the same numbers as each env's own step; the others by
their ``step_row`` (``step``'s numbers without its dicts). The caller only joins the blocks'
arrays, however many envs there are.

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

import contextlib
import itertools
import math
import multiprocessing
import operator
import os
import pickle
import signal
import traceback
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, cast

import gymnasium as gym
import numpy as np
from gymnasium.error import ClosedEnvironmentError
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space, concatenate, create_empty_array, iterate

from forklift_env.channel import Channel, ChannelEnd, channel_pair
from forklift_env.free_runs import FreeRuns, Results, free_actions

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
    first = infos[0]
    if "final_obs" in first:
        return ("raw", list(infos))
    keys = first.keys()
    if not all(info.keys() == keys for info in infos):
        return _partial_info_block(infos)
    block: dict[str, tuple[Any, list[int] | None]] = {}
    for key in keys:  # every env has every key: one column per key, transposed at once
        values = [info[key] for info in infos]
        kinds = set(map(type, values))
        if any(issubclass(kind, dict) for kind in kinds):
            return ("raw", list(infos))
        block[key] = (_uniform_array(values, kinds), None)
    return ("columns", block)


def _partial_info_block(infos: Sequence[dict[str, Any]]) -> InfoBlock:
    """``_info_block`` of envs whose infos have different keys."""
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
        if len(at) < n:
            block[key] = (values, at)
        else:
            block[key] = (_uniform_array(values, set(map(type, values))), None)
    return ("columns", block)


def _uniform_array(values: list[Any], kinds: set[type]) -> Any:
    """``values`` (of the types ``kinds``) as the array ``VectorEnv._add_info`` would build
    of them when they share one numeric type (or are arrays of one dtype and shape), else
    the list itself."""
    if len(kinds) != 1:
        return values
    first = values[0]
    kind = type(first)
    if _numeric(first):
        return np.array(values, dtype=kind)
    if kind is np.ndarray:
        try:
            stacked = np.array(values)
        except ValueError:  # of several shapes
            return values
        # the first's dtype and shape for all (arrays of other dtypes of the same shape
        # would make the result another dtype unless they convert into the first's, as
        # ``_add_info`` converts them)
        if stacked.dtype == first.dtype and stacked.shape == (len(values), *first.shape):
            return stacked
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
    elif isinstance(at, slice):  # every env: the values are the elements, whatever they are
        return np.fromiter(values, dtype=object, count=n)
    else:
        array = np.full(n, fill_value=None, dtype=object)
        for i, value in zip(at, values, strict=True):
            array[i] = value
        return array
    array[at] = values
    return array


class _Arrays:
    """Numeric arrays carried beside a message (their bytes copied as they are, not
    pickled: pickling many small arrays costs far more than their bytes); ``take`` puts
    one in and returns its place."""

    def __init__(self) -> None:
        self.arrays: list[np.ndarray] = []

    def take(self, array: np.ndarray) -> int:
        self.arrays.append(np.ascontiguousarray(array))
        return len(self.arrays) - 1


def _take_tree(tree: Any, arrays: _Arrays) -> Any:
    """``tree`` (batched observations: arrays in dicts and tuples) with every numeric array
    replaced by its place in ``arrays``."""
    if isinstance(tree, dict):
        return {key: _take_tree(value, arrays) for key, value in tree.items()}
    if isinstance(tree, tuple):
        return tuple(_take_tree(value, arrays) for value in tree)
    if isinstance(tree, np.ndarray) and not tree.dtype.hasobject:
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


#: A reply: its description (pickled) and the numeric arrays carried beside it.
#: The description is ``("fields", keys, n_flags, columns)`` when the observations are
#: arrays (or a dict of them, ``keys`` their keys, None for one array) and every env has
#: every info key: the arrays are the observations', then ``n_flags`` flags, then the info
#: columns that are arrays; ``columns`` gives per info key ``(key, place)``, ``place`` the
#: index of its array, ``("list", values)``, or as ``ListMemo.place`` gives it
#: (``("same",)``: the very objects of this worker's last list for that key; ``("changed",
#: places, values)``: those places changed). Otherwise ``("parts", layout,
#: flag places, info block)``: each array has its place in a tree.
Reply = tuple[Any, list[np.ndarray]]


#: Types whose values cannot change in place (nor can a tuple of them).
_IMMUTABLE = frozenset({type(None), bool, int, float, complex, str, bytes})


def _immutable(value: Any) -> bool:
    """Whether ``value`` cannot change in place (so that the same object is the same
    value): None, a number, a string, or a tuple of those."""
    if type(value) in _IMMUTABLE or isinstance(value, np.number | np.bool_):
        return True
    return type(value) is tuple and all(
        type(x) in _IMMUTABLE or isinstance(x, np.number | np.bool_) for x in value
    )


_SAME = ("same",)


def _plain(message: Any) -> bool:
    """Whether ``message`` is a reply's description in the fields form that holds no
    objects of an env: each info key's place an array's index or ``("same",)``."""
    return (
        type(message) is tuple
        and len(message) == 4
        and message[0] == "fields"
        and all(type(place) is int or place == _SAME for _, place in message[3])
    )


class ListMemo:
    """A worker's last list of objects per info key, so that a reply sends only the places
    whose objects are not the very ones of its last list for that key (the infos' tuples
    of envs in runs of free steps do not change, lists of None neither) or may have
    changed in place (any object but None, numbers, strings and tuples of them: always
    sent); the parent keeps the lists it got (``resolved``)."""

    def __init__(self) -> None:
        self.lists: dict[str, list[Any]] = {}
        #: per key, the places of its last list whose objects may change in place
        self.mutable: dict[str, list[int]] = {}
        #: the last description ``kept`` gave that holds no objects (see ``_plain``)
        self.message: Any = None
        #: the last description ``resolved`` took that holds no objects, and its answer
        self.taken: tuple[Any, Any] | None = None

    def kept(self, message: Any) -> Any:
        """``message`` (a worker's reply's description), or the very object last given
        here when it is equal to that and holds no objects of an env (``_plain``): sent
        with ``reuse``, its pickled bytes are sent again."""
        if not _plain(message):
            self.message = None
            return message
        if message != self.message:
            self.message = message
        return self.message

    def place(self, key: str, values: list[Any]) -> tuple[tuple[Any, ...], list[int] | None]:
        """The place of a list column in a reply: ``("same",)``, ``("changed", places,
        their values)`` or ``("list", values)``, and the places sent (None: all). ``commit``
        then remembers the lists of the reply, once it is made."""
        last = self.lists.get(key)
        if last is None or len(last) != len(values):
            return ("list", values), None
        changed = list(itertools.compress(range(len(values)), map(operator.is_not, last, values)))
        mutable = self.mutable[key]
        if mutable:
            changed = sorted(set(changed).union(mutable))
        if not changed:
            return ("same",), []
        if 4 * len(changed) > len(values):
            return ("list", values), None
        return ("changed", changed, [values[i] for i in changed]), changed

    def commit(self, lists: dict[str, tuple[list[Any], list[int] | None]]) -> None:
        """Remember the lists of a reply that is made: by key, the list and the places
        ``place`` sent of it."""
        for key, (values, sent) in lists.items():
            # the places not sent hold the objects of the last list, none of them mutable
            places = range(len(values)) if sent is None else sent
            self.mutable[key] = [i for i in places if not _immutable(values[i])]
            self.lists[key] = values

    def resolved(self, meta: Any) -> Any:
        """A reply's description (a worker's, as its ``place`` made it) with every list in
        place: this memo (the parent's copy of the worker's) follows the worker's. Taking
        the same reply again gives the same answer (a read that was interrupted)."""
        if type(meta) is not tuple or type(meta[0]) is not str or meta[0] != "fields":
            return meta
        taken = self.taken
        if taken is not None and taken[0] is meta:  # (its lists are the ones kept here)
            return taken[1]
        kind, keys, n_flags, columns = meta
        out = []
        for key, place in columns:
            if type(place) is tuple:
                if place[0] == "same":
                    place = ("list", self.lists[key])
                elif place[0] == "changed":
                    values = self.lists[key].copy()
                    for i, value in zip(place[1], place[2], strict=True):
                        values[i] = value
                    self.lists[key] = values
                    place = ("list", values)
                else:
                    self.lists[key] = place[1]
            out.append((key, place))
        answer = kind, keys, n_flags, tuple(out)
        self.taken = (meta, answer) if _plain(meta) else None
        return answer


def _pack_reply(
    obs: Any, flags: Sequence[np.ndarray], info: InfoBlock, memo: ListMemo | None = None
) -> Reply:
    """A block's answer as a reply (see ``Reply``); ``memo``: the worker's, for its lists
    of objects (None: every list sent)."""
    fields = _fields_reply(obs, flags, info, memo)
    if fields is not None:
        return fields
    arrays = _Arrays()
    obs_layout = _take_tree(obs, arrays)
    flag_places = [arrays.take(f) for f in flags]
    kind, data = info
    if kind == "columns":  # numeric arrays beside the message, others in it
        data = {
            key: (
                ("array", arrays.take(col))
                if isinstance(col, np.ndarray) and not col.dtype.hasobject
                else col,
                at,
            )
            for key, (col, at) in data.items()
        }
    return ("parts", obs_layout, flag_places, (kind, data)), arrays.arrays


def _fields_reply(
    obs: Any, flags: Sequence[np.ndarray], info: InfoBlock, memo: ListMemo | None
) -> Reply | None:
    """The fields form of a reply (see ``Reply``), or None when it does not apply."""
    kind, data = info
    if kind != "columns" or any(at is not None for _, at in data.values()):
        return None
    keys = tuple(obs) if isinstance(obs, dict) else None
    arrays = [obs[k] for k in keys] if keys is not None else [obs]
    if not all(isinstance(a, np.ndarray) and not a.dtype.hasobject for a in arrays):
        return None
    arrays += flags
    columns: list[tuple[str, Any]] = []
    lists: dict[str, tuple[list[Any], list[int] | None]] = {}
    for key, (column, _) in data.items():
        if isinstance(column, np.ndarray) and not column.dtype.hasobject:
            columns.append((key, len(arrays)))
            arrays.append(column)
        elif isinstance(column, list):
            if memo is None:
                columns.append((key, ("list", column)))
            else:
                place, sent = memo.place(key, column)
                columns.append((key, place))
                lists[key] = (column, sent)
        else:
            return None
    message = ("fields", keys, len(flags), tuple(columns))
    if memo is not None:
        memo.commit(lists)
        message = memo.kept(message)
    return message, arrays


@dataclass(frozen=True)
class _Join:
    """A join of replies in the fields form begun with the first block's: its
    description, its ``_fields_shape`` (the others must have the same) and the arrays for
    all the envs, that block's rows written."""

    meta: Any
    shape: tuple[Any, ...]
    fields: list[np.ndarray]


def _fields_shape(meta: Any, arrays: Sequence[np.ndarray]) -> tuple[Any, ...]:
    """What replies in the fields form (``meta``, ``arrays``) must share to be joined
    array by array: the observation keys, the number of flags, each info key with its
    array's place (or None for a list), and each array's dtype and shape past its first
    axis."""
    _, keys, n_flags, columns = meta
    return (
        keys,
        n_flags,
        [(key, place if type(place) is int else None) for key, place in columns],
        [(a.dtype, a.shape[1:]) for a in arrays],
    )


def _unpack_reply(reply: Reply) -> tuple[Any, list[np.ndarray], InfoBlock]:
    """A reply (lists resolved, see ``ListMemo.resolved``) as the block gave it: the
    observations, flags and info block (of copies of the arrays carried beside it)."""
    meta, views = reply
    arrays = [np.array(a) for a in views]
    if meta[0] == "fields":
        _, keys, n_flags, columns = meta
        n_obs = 1 if keys is None else len(keys)
        obs = arrays[0] if keys is None else dict(zip(keys, arrays[:n_obs], strict=True))
        data = {
            key: (arrays[place] if isinstance(place, int) else place[1], None)
            for key, place in columns
        }
        return obs, arrays[n_obs : n_obs + n_flags], ("columns", data)
    _, obs_layout, flag_places, (kind, data) = meta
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


def _batch(space: gym.Space[Any], items: Sequence[Any], out: Any) -> Any:
    """``concatenate(space, items, out)``; a Box's (or a Dict of Boxes') arrays of its
    dtype and shape stacked at once (the same array)."""
    if isinstance(space, gym.spaces.Dict):
        return {
            key: _batch(sub, [item[key] for item in items], out[key]) for key, sub in space.items()
        }
    if isinstance(space, gym.spaces.Box):
        stacked = np.array(items)
        if stacked.dtype == space.dtype and stacked.shape == out.shape:
            return stacked
    return concatenate(space, items, out)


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


def _rows(space: gym.Space[Any], out: Any) -> list[tuple[str | None, np.ndarray]] | None:
    """(key, array) of each Box of a Dict of Boxes, or [(None, out)] for a Box: the arrays
    an env's observation is written into row by row; None for other spaces."""
    if isinstance(space, gym.spaces.Box):
        return [(None, out)]
    if isinstance(space, gym.spaces.Dict) and all(
        isinstance(sub, gym.spaces.Box) for sub in space.values()
    ):
        return [(key, out[key]) for key in space]
    return None


def _direct_env(env: gym.Env[Any, Any]) -> Any:
    """The ``ForkliftPalletEnv`` under no other wrappers than those ``gym.make`` adds
    (``TimeLimit``, ``OrderEnforcing``, ``PassiveEnvChecker``), which ``_Block`` then does
    the work of; None for any other env."""
    from gymnasium.wrappers import OrderEnforcing, PassiveEnvChecker, TimeLimit

    from forklift_env.env import ForkliftPalletEnv

    inner = env
    while isinstance(inner, gym.Wrapper):
        if type(inner) not in (TimeLimit, OrderEnforcing, PassiveEnvChecker):
            return None
        inner = inner.env
    return inner if type(inner) is ForkliftPalletEnv else None


def _wrappers_idle(env: gym.Env[Any, Any]) -> bool:
    """Whether ``env``'s ``OrderEnforcing`` and ``PassiveEnvChecker`` only pass a step on
    (reset done, first steps checked): from then on they always do."""
    from gymnasium.wrappers import OrderEnforcing, PassiveEnvChecker

    inner = env
    while isinstance(inner, gym.Wrapper):
        if isinstance(inner, OrderEnforcing) and not inner.has_reset:
            return False
        if isinstance(inner, PassiveEnvChecker) and not (
            inner.checked_step and inner.checked_data_reuse
        ):
            return False
        inner = inner.env
    return True


def _time_limit(env: gym.Env[Any, Any]) -> Any:
    """The ``TimeLimit`` wrapper of ``env``, or None."""
    from gymnasium.wrappers import TimeLimit

    inner = env
    while isinstance(inner, gym.Wrapper):
        if isinstance(inner, TimeLimit):
            return inner
        inner = inner.env
    return None


class _Block:
    """A worker's envs, stepped together.

    When every env is a ``ForkliftPalletEnv`` made by ``gym.make``, each is stepped by its
    ``step_row`` (the same numbers as ``step`` without building its dicts), the wrappers'
    work done here: the time limit counted and applied as ``TimeLimit`` does, once
    ``OrderEnforcing`` and ``PassiveEnvChecker`` have nothing left to check (the first
    steps go through them); the rows of the block are then turned into arrays and info
    columns at once; the envs in runs of free steps are stepped together by ``runs``
    (``forklift_env.free_runs.FreeRuns``), whose env objects lag behind until they leave
    their run: anything that reads the envs themselves calls ``runs.leave_all()`` first.
    Other envs are stepped by ``step``, each observation written into the block's arrays as
    soon as it is made."""

    def __init__(self, envs: Sequence[gym.Env[Any, Any]]) -> None:
        from forklift_env.env import INFO_KEYS

        self.envs = envs
        self.steps = [env.step for env in envs]
        self.resets = [env.reset for env in envs]
        self.space = envs[0].observation_space
        self.action_batch = batch_space(envs[0].action_space, len(envs))
        self.out = _empty(self.space, len(envs))  # packed (copied) into each reply
        self.rows = _rows(self.space, self.out)
        self.ended = [False] * len(envs)
        self.direct = [_direct_env(env) for env in envs]
        self.limits = [_time_limit(env) for env in envs]
        self.idle = [False] * len(envs)
        self.info_keys = INFO_KEYS
        self.by_rows = (
            isinstance(self.space, gym.spaces.Dict)
            and set(self.space.keys()) == set(GOAL_KEYS)
            and all(isinstance(self.space[key], gym.spaces.Box) for key in GOAL_KEYS)
            and all(step is not None for step in self.direct)
        )
        self.runs = FreeRuns(self.direct) if self.by_rows else None
        #: whether every env's wrappers only pass a step on (``idle`` is then all True)
        self.all_idle = False
        #: every env of the block, in order
        self.every = list(range(len(envs)))
        # the time limits of envs stepped by rows, counted here (``TimeLimit`` counts
        # them when it steps an env itself: its count is set before and read after)
        self.elapsed = np.zeros(len(envs), dtype=np.int64)
        self.max_elapsed = np.array(
            [
                np.iinfo(np.int64).max if limit is None else limit._max_episode_steps
                for limit in self.limits
            ],
            dtype=np.int64,
        )

    def reset(self, seeds: Sequence[int | None], options: Any) -> tuple[Any, InfoBlock]:
        if self.runs is not None:
            self.runs.leave_all()
        first = []
        for k, (env, s) in enumerate(zip(self.envs, seeds, strict=True)):
            self.elapsed[k] = 0  # as TimeLimit.reset, before its env resets (or raises)
            first.append(env.reset(seed=s, options=options))
        self.ended = [False] * len(self.envs)
        return _batch(self.space, [o for o, _ in first], self.out), _info_block(
            [i for _, i in first]
        )

    def step(self, actions: Any) -> tuple[Any, list[np.ndarray], InfoBlock]:
        """Step every env with its row of ``actions``; an env that ended at the last step
        is reset instead (next-step autoreset, as ``SyncVectorEnv``: reward 0, not
        terminated, not truncated). Returns the observations, [rewards, terminations,
        truncations] and the infos.

        If an env raises, the exception goes to the caller and the step's answer is lost,
        as in ``SyncVectorEnv``; which of the other envs had stepped by then may differ:
        envs stepped together by rows step after every reset of the step, so a reset that
        raises leaves them unstepped even where ``SyncVectorEnv`` (in env order) would have
        stepped those before it."""
        if isinstance(actions, dict | tuple):  # a Dict or Tuple space's batch: per env
            actions = list(iterate(self.action_batch, actions))
        if self.by_rows:
            return self._step_rows(actions)
        return self._step_envs(actions)

    def _step_rows(self, actions: Any) -> tuple[Any, list[np.ndarray], InfoBlock]:
        ended, idle, runs = self.ended, self.idle, self.runs
        assert runs is not None
        n = len(self.steps)
        acts = np.asarray(actions)
        if not free_actions(acts, n):
            # an action a free step does not take (an env will refuse it, or convert it):
            # every env by its own step, in order, as SyncVectorEnv steps them (the envs
            # before one that raises have stepped, the others have not)
            runs.leave_all()
            return self._step_rows_in_order(actions)
        rows: list[Any] = [None] * n
        if self.all_idle:  # every env by rows, together; those that ended reset first
            if not any(ended):
                stepped = runs.step(self.every, acts)
                return self._rows_block(stepped, self._count_steps(self.every))
            given: dict[int, tuple[Any, ...]] = {}
            for k in itertools.compress(range(n), ended):
                runs.leave(k)
                rows[k] = self._reset_row(k)
                info = _row(rows[k][-1], self.info_keys)
                if info is None:  # another info: the rows' reply below
                    given.clear()
                    break
                given[k] = (*rows[k][:-1], info)
            else:
                stepped = runs.step(self.every, acts, given)
                counted = [k for k in self.every if k not in given]
                return self._rows_block(stepped, self._count_steps(counted))
        by_rows: list[int] = []  # envs stepped by rows (together, by ``runs``)
        for k in range(n):
            if ended[k]:
                if rows[k] is None:
                    runs.leave(k)
                    rows[k] = self._reset_row(k)
            elif idle[k] or self._check_idle(k):
                by_rows.append(k)
            else:
                runs.leave(k)
                o, r, te, tr, info = self._wrapped_step(k, actions[k])
                rows[k] = (*(o[key] for key in GOAL_KEYS), r, te, tr, info)
        self.all_idle = all(idle)
        limited: list[int] = []  # envs truncated by the time limit
        if by_rows:
            stepped = runs.step(by_rows, acts if len(by_rows) == n else acts[by_rows])
            limited = self._count_steps(by_rows)
            if len(by_rows) == n:
                return self._rows_block(stepped, limited)
            o_rows, a_rows, d_rows, r_rows, te_rows, tr_rows, columns = stepped
            r_list, te_list, tr_list = r_rows.tolist(), te_rows.tolist(), tr_rows.tolist()
            for j, k in enumerate(by_rows):
                row_info = tuple(column[j] for column in columns)
                rows[k] = (
                    o_rows[j],
                    a_rows[j],
                    d_rows[j],
                    r_list[j],
                    te_list[j],
                    tr_list[j],
                    row_info,
                )
        return self._rows_reply(rows, limited)

    def _count_steps(self, ks: list[int]) -> list[int]:
        """Count a step of each env ``ks`` (stepped by rows) against its time limit, as
        ``TimeLimit.step`` counts it; the envs it truncates."""
        if len(ks) == len(self.steps):
            self.elapsed += 1
            return np.flatnonzero(self.elapsed >= self.max_elapsed).tolist()
        at = np.array(ks, dtype=np.int64)
        self.elapsed[at] += 1
        return at[self.elapsed[at] >= self.max_elapsed[at]].tolist()

    def _reset_row(self, k: int) -> tuple[Any, ...]:
        """Reset env ``k`` (an autoreset: no seed, no options); its row."""
        o, info = self.resets[k]()
        self.elapsed[k] = 0  # as TimeLimit.reset
        return (*(o[key] for key in GOAL_KEYS), 0.0, False, False, info)

    def _wrapped_step(self, k: int, action: Any) -> Any:
        """Env ``k``'s ``step`` through its wrappers, its ``TimeLimit`` counting from
        this block's count."""
        limit = self.limits[k]
        if limit is None:
            return self.steps[k](action)
        limit._elapsed_steps = int(self.elapsed[k])
        try:
            return self.steps[k](action)
        finally:
            self.elapsed[k] = limit._elapsed_steps

    def _rows_reply(
        self, rows: list[tuple[Any, ...]], limited: list[int]
    ) -> tuple[Any, list[np.ndarray], InfoBlock]:
        """The reply of a step from each env's row (``step_row``'s answer, or an answer
        of ``step`` or ``reset`` in that form); ``limited``: the envs the time limit
        truncated."""
        vectors, achieved, desired, rewards, terms, truncs, infos = zip(*rows, strict=True)
        obs = {}
        space: Any = self.space
        by_key = dict(zip(GOAL_KEYS, (vectors, achieved, desired), strict=True))
        for key in space.keys():  # the space's order, as reset and SyncVectorEnv give it
            box = space[key]
            obs[key] = np.array(by_key[key], dtype=box.dtype)
            if obs[key].shape != (len(rows), *box.shape):
                raise ValueError(f"observation {key!r} of shape {obs[key].shape[1:]}")
        terminations = np.array(terms, dtype=np.bool_)
        truncations = np.array(truncs, dtype=np.bool_)
        truncations[limited] = True
        self.ended = (terminations | truncations).tolist()
        flags = [np.array(rewards, dtype=np.float64), terminations, truncations]
        keys = self.info_keys
        values = [i if type(i) is tuple else _row(i, keys) for i in infos]
        if all(v is not None for v in values):
            return obs, flags, _columns(keys, cast(list[tuple[Any, ...]], values))
        return obs, flags, _info_block(self._infos(list(infos)))

    def _step_rows_in_order(self, actions: Any) -> tuple[Any, list[np.ndarray], InfoBlock]:
        """``_step_rows`` env by env in order, each by its own ``step_row``."""
        ended, idle, direct = self.ended, self.idle, self.direct
        rows: list[tuple[Any, ...]] = []
        limited: list[int] = []  # envs truncated by the time limit
        for k in range(len(self.steps)):
            if ended[k]:
                rows.append(self._reset_row(k))
            elif idle[k] or self._check_idle(k):
                rows.append(direct[k].step_row(actions[k]))
                limited += self._count_steps([k])
            else:
                o, r, te, tr, info = self._wrapped_step(k, actions[k])
                rows.append((*(o[key] for key in GOAL_KEYS), r, te, tr, info))
        return self._rows_reply(rows, limited)

    def _rows_block(
        self, stepped: Results, limited: list[int]
    ) -> tuple[Any, list[np.ndarray], InfoBlock]:
        """The reply of a step in which every env was stepped by rows: ``stepped`` as
        ``FreeRuns.step`` answers, ``limited`` the envs the time limit truncated."""
        vectors, achieved, desired, rewards, terminations, truncations, columns = stepped
        by_key = dict(zip(GOAL_KEYS, (vectors, achieved, desired), strict=True))
        space: Any = self.space
        obs = {}
        for key in space.keys():  # the space's order, as reset and SyncVectorEnv give it
            box = space[key]
            array = by_key[key]
            if array.shape[1:] != box.shape:
                raise ValueError(f"observation {key!r} of shape {array.shape[1:]}")
            obs[key] = array.astype(box.dtype, copy=False)
        truncations[limited] = True
        self.ended = (terminations | truncations).tolist()
        flags = [rewards, terminations, truncations]
        block: dict[str, tuple[Any, list[int] | None]] = {}
        for key, column in zip(self.info_keys, columns, strict=True):
            if type(column) is np.ndarray:  # given as the array its list would make
                block[key] = (column, None)
            else:
                block[key] = (_uniform_array(column, set(map(type, column))), None)
        return obs, flags, ("columns", block)

    def _step_envs(self, actions: Any) -> tuple[Any, list[np.ndarray], InfoBlock]:
        n = len(self.steps)
        rewards: list[Any] = [0.0] * n
        terms, truncs = [False] * n, [False] * n
        rows, ended, resets = self.rows, self.ended, self.resets
        items: list[Any] = []
        infos: list[dict[str, Any]] = []
        values: list[tuple[Any, ...]] = []
        keys: tuple[str, ...] | None = None
        for k, step in enumerate(self.steps):
            if ended[k]:
                o, info = resets[k]()
            else:
                o, rewards[k], terms[k], truncs[k], info = step(actions[k])
            if rows is None:
                items.append(o)
            else:
                for key, array in rows:
                    array[k] = o if key is None else o[key]
            infos.append(info)
            if keys is None:
                keys = tuple(info)
            if len(values) == k and tuple(info) == keys:
                values.append(tuple(info.values()))
        terminations = np.array(terms, dtype=np.bool_)
        truncations = np.array(truncs, dtype=np.bool_)
        self.ended = (terminations | truncations).tolist()
        obs = self.out if rows is not None else _batch(self.space, items, self.out)
        flags = [np.array(rewards, dtype=np.float64), terminations, truncations]
        if keys is not None and len(values) == n and "final_obs" not in keys:
            return obs, flags, _columns(keys, values)
        return obs, flags, _info_block(infos)

    def _check_idle(self, k: int) -> bool:
        self.idle[k] = _wrappers_idle(self.envs[k])
        return self.idle[k]

    def _infos(self, infos: list[dict[str, Any] | tuple[Any, ...]]) -> list[dict[str, Any]]:
        """The infos as dicts (those of the envs stepped by ``step_row`` made of its rows,
        as its ``step`` makes them)."""
        out = []
        at = _previous_goal_at(self.info_keys)
        for info in infos:
            if isinstance(info, tuple):
                info = dict(zip(self.info_keys, info, strict=True))
                info[self.info_keys[at]] = info[self.info_keys[at]].copy()
            out.append(info)
        return out


#: The keys of the observation of ``ForkliftPalletEnv``, in ``step_row``'s order.
GOAL_KEYS = ("observation", "achieved_goal", "desired_goal")


def _row(info: dict[str, Any], keys: tuple[str, ...]) -> tuple[Any, ...] | None:
    """The values of ``info`` if it has exactly ``keys`` in that order, else None."""
    return tuple(info.values()) if tuple(info) == keys else None


def _previous_goal_at(keys: tuple[str, ...]) -> int:
    from forklift_env.tasks import PREVIOUS_GOAL_KEY

    return keys.index(PREVIOUS_GOAL_KEY)


def _columns(keys: tuple[str, ...], values: list[tuple[Any, ...]]) -> InfoBlock:
    """The info block of infos that all have ``keys``, given as rows of ``values``."""
    block: dict[str, tuple[Any, list[int] | None]] = {}
    for key, column in zip(keys, zip(*values, strict=True), strict=True):
        kinds = set(map(type, column))
        if any(issubclass(kind, dict) for kind in kinds):
            return ("raw", [dict(zip(keys, row, strict=True)) for row in values])
        block[key] = (_uniform_array(list(column), kinds), None)
    return ("columns", block)


def _worker(
    end: ChannelEnd, env_id: str, count: int, kwargs: dict[str, Any], spin_s: float, parent: int
) -> None:
    """Hold ``count`` envs and answer the parent's messages until ``close`` (or until
    the parent is gone). A Ctrl-C in a terminal reaches every process of its group: the
    worker ignores it, the caller's call is interrupted (the worker's answer is read by the
    caller's next call) and the caller closes the worker."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    import forklift_env  # noqa: F401  (registers the ids)

    conn = end.open(spin_s, lambda: os.getppid() == parent)  # parent: the caller's pid

    try:
        envs = [gym.make(env_id, **kwargs) for _ in range(count)]
    except Exception as exc:  # the parent raises it (its first message asks the spaces)
        conn.recv()
        conn.send(_WorkerError.of(exc))
        conn.close()
        return
    block = _Block(envs)
    memo = ListMemo()
    try:
        while True:
            (command, payload), arrays = conn.recv_arrays()
            reply: Reply
            try:
                if command == "reset":
                    obs, info = block.reset(*payload)
                    reply = _pack_reply(obs, [], info, memo)
                elif command == "step":  # the actions beside the message, or in it
                    actions = np.array(arrays[0]) if arrays else payload
                    reply = _pack_reply(*block.step(actions), memo)
                elif command == "spaces":
                    space = (envs[0].observation_space, envs[0].action_space, envs[0].metadata)
                    reply = space, []
                elif command == "close":
                    conn.send(None)
                    return
                else:
                    raise ValueError(f"unknown command {command!r}")
            except Exception as exc:  # sent to the parent, which raises it
                reply = _WorkerError.of(exc), []
            try:
                message, beside = reply  # unchanged descriptions: ListMemo.kept
                conn.send(message, beside, reuse=True)
            except (EOFError, OSError):
                raise
            except Exception as exc:  # a reply that cannot be sent (pickled): raised there
                conn.send(_WorkerError.of(exc))
    except EOFError:  # the parent is gone
        return
    finally:
        for env in envs:
            env.close()
        conn.close()


@dataclass(frozen=True)
class _WorkerError:
    """An exception raised in a worker: the exception itself where it can be pickled, and
    its type's name, message and traceback."""

    kind: str
    message: str
    trace: str
    error: BaseException | None

    @classmethod
    def of(cls, exc: BaseException) -> _WorkerError:
        try:
            pickle.loads(pickle.dumps(exc))
            kept: BaseException | None = exc
        except Exception:
            kept = None
        return cls(type(exc).__name__, str(exc), traceback.format_exc(), kept)

    def exception(self, worker: str) -> BaseException:
        """The exception to raise in the parent: the worker's own (a ``SceneError`` for a
        bad scene, a ``ValueError`` for a bad option), else a ``RuntimeError`` with its
        message; a note names the worker and holds its traceback."""
        exc = self.error if self.error is not None else RuntimeError(f"{self.kind}: {self.message}")
        exc.add_note(f"raised in BatchedVectorEnv {worker}:\n{self.trace}")
        return exc


#: Whether the caller's process steps the first block itself, by default (one worker
#: process fewer: the caller works instead of waiting, and the message and wake-up of one
#: worker are saved).
IN_CALLER = True

#: How long (s) a worker polls for its next message before it sleeps, by default when the
#: processes that step envs are no more than the cores this process may use (else 0: the
#: workers sleep at once, leaving the cores to each other). Polling keeps a worker's core and
#: caches between rounds; a worker woken from sleep comes back slowly.
SPIN_S = 0.002


def _capacity_bytes(envs: int) -> int:
    """The shared buffer of a block of ``envs`` envs, per direction: room for the
    pickled replies of ``ForkliftPalletEnv``s (a few hundred bytes an env) many times over;
    a larger message (big observations, options) goes through the channel's pipe."""
    return (1 << 16) + 8192 * envs


def default_spin_s(workers: int) -> float:
    """``spin_s`` when none is given: ``SPIN_S`` if ``workers`` processes fit on the cores
    this process may run on, else 0."""
    try:
        cores = len(os.sched_getaffinity(0))
    except AttributeError:  # no affinity on this platform
        cores = os.cpu_count() or 1
    return SPIN_S if workers <= cores else 0.0


class BatchedVectorEnv(VectorEnv):
    """``num_envs`` copies of ``gym.make(env_id, **kwargs)`` stepped by ``workers``
    processes (see the module docstring). Envs are split into contiguous blocks, as even as
    possible, one per worker.

    ``in_caller`` (default True): the caller's own process is worker 0 and steps the first
    block while ``workers - 1`` worker processes step the others (with ``workers=1`` no
    process is started); False: ``workers`` worker processes, the caller only waits for
    them.

    Messages go through shared memory (``forklift_env.channel``). ``spin_s``: how long (s)
    a worker process polls for its next message after answering, and the caller (when it
    steps a block, ``in_caller``) for the workers' replies, before sleeping on them. By
    default ``SPIN_S`` (2 ms) when the ``workers`` fit on the cores this process may use,
    else 0 (sleep at once). Polling keeps a process's core and caches between rounds (a
    process woken from sleep comes back slowly); where other processes want the cores it
    costs them that time."""

    metadata = {"autoreset_mode": AutoresetMode.NEXT_STEP}

    def __init__(
        self,
        env_id: str,
        num_envs: int,
        workers: int = 2,
        spin_s: float | None = None,
        in_caller: bool = IN_CALLER,
        **kwargs: Any,
    ) -> None:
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
        if spin_s is None:
            spin_s = default_spin_s(int(workers))
        if (
            isinstance(spin_s, bool)
            or not isinstance(spin_s, (int, float, np.integer, np.floating))
            or not math.isfinite(spin_s)
            or spin_s < 0.0
        ):
            raise ValueError(f"spin_s must be a finite number >= 0 (seconds), got {spin_s!r}")
        if not isinstance(in_caller, bool):
            raise ValueError(f"in_caller must be True or False, got {in_caller!r}")
        num_envs, workers = int(num_envs), int(workers)
        self.num_envs = num_envs
        sizes = [len(b) for b in np.array_split(np.arange(num_envs), workers)]
        if in_caller:  # the caller also joins the blocks: it gets the smallest
            sizes.reverse()
        stops = np.cumsum(sizes).tolist()
        self._blocks = [(stop - size, stop) for size, stop in zip(sizes, stops, strict=True)]
        #: the polling time of the worker processes (s)
        self.spin_s = float(spin_s)
        self.closed = False
        self._local: _Block | None = None
        if in_caller:  # made first: a bad argument is raised before any process starts
            start, stop = self._blocks[0]
            self._local = _Block([gym.make(env_id, **kwargs) for _ in range(stop - start)])
        #: the blocks the worker processes hold, in the order of ``_conns``
        self._remote = self._blocks[1:] if in_caller else self._blocks
        context = multiprocessing.get_context("spawn")  # no inherited pybullet or BLAS state
        self._conns: list[Channel] = []
        #: per worker process, its lists of objects as its replies gave them
        self._memos: list[ListMemo] = []
        #: per reply (of ``_replies``), its last description in the fields form and its
        #: ``_fields_shape``
        self._shapes: dict[int, tuple[Any, tuple[Any, ...]]] = {}
        #: per info key whose values are objects, the blocks' last lists and their array
        self._columns: dict[str, tuple[list[list[Any]], Any]] = {}
        self._procs = []
        # the caller polls for the replies only when it steps a block itself (else it is
        # one process more than the workers, and its polling would take their cores)
        caller_spin_s = float(spin_s) if in_caller else 0.0
        for start, stop in self._remote:
            parent, child = channel_pair(context, _capacity_bytes(stop - start))
            proc = context.Process(
                target=_worker,
                args=(child, env_id, stop - start, kwargs, float(spin_s), os.getpid()),
                daemon=True,
            )
            proc.start()
            child.pipe.close()
            self._conns.append(parent.open(caller_spin_s, proc.is_alive))
            self._memos.append(ListMemo())
            self._procs.append(proc)
        self._send([("spaces", None)] * len(self._conns))
        try:
            spaces = [message for message, _ in self._replies((None, []))]
        except Exception:
            self._close_blocks()
            raise
        if self._local is not None:
            env = self._local.envs[0]
            spaces[0] = (env.observation_space, env.action_space, env.metadata)
        single_obs, single_action, env_metadata = spaces[0]
        self.single_observation_space = single_obs
        self.single_action_space = single_action
        self.observation_space = batch_space(single_obs, num_envs)
        self.action_space = batch_space(single_action, num_envs)
        self.metadata = {**env_metadata, "autoreset_mode": AutoresetMode.NEXT_STEP}
        self.render_mode = None

    def _replies(self, local: Any) -> list[Reply]:
        """The replies of every block: ``local`` (the caller's block's, when it steps one;
        an exception it raised, if any) and one from every worker. An exception is raised
        here, once every worker has answered (so the next message finds every channel
        read)."""
        replies = [self._recv(k) for k in range(len(self._conns))]
        if self._local is not None:
            if isinstance(local, BaseException):
                local.add_note(f"raised in BatchedVectorEnv {self._worker_name(0)}")
                raise local
            replies.insert(0, local)
        for k, (message, _) in enumerate(replies):
            if isinstance(message, _WorkerError):
                raise message.exception(self._worker_name(k)) from None
        return replies

    def _recv(self, k: int) -> Reply:
        """Worker process ``k``'s next message and the arrays beside it (views of the
        channel's buffer until the next message to it), its lists of objects in place."""
        try:  # resolved before the reply counts as read (an interrupt leaves it unread)
            return self._conns[k].recv_arrays(self._memos[k].resolved, reuse=_plain)
        except (EOFError, OSError):
            raise self._lost(k) from None

    def _send(self, messages: Sequence[tuple[str, Any]]) -> None:
        """Send worker process k its message ``messages[k]`` (a numeric array as payload
        beside it, unpickled), after reading the replies an interrupted call left
        unread."""
        if self.closed:
            raise ClosedEnvironmentError("BatchedVectorEnv is closed: make a new vector env")
        for k, (conn, (command, payload)) in enumerate(zip(self._conns, messages, strict=True)):
            while conn.pending():  # the answer to a call that was interrupted
                self._recv(k)
            try:
                if (
                    isinstance(payload, np.ndarray)
                    and not payload.dtype.hasobject
                    and payload.dtype.names is None
                ):  # numbers beside the message (objects and records in it)
                    conn.send((command, None), [payload])
                else:
                    conn.send((command, payload))
            except (EOFError, OSError):
                raise self._lost(k) from None

    def _lost(self, k: int) -> RuntimeError:
        """The error for worker process ``k`` (of ``_conns``) found gone: the vector env
        cannot go on (that process's envs are lost) and is closed."""
        proc = self._procs[k]
        proc.join(timeout=1.0)
        name = self._worker_name(k + (self._local is not None))
        error = RuntimeError(
            f"BatchedVectorEnv {name} stopped (exit code {proc.exitcode}); its envs are "
            "lost: make a new vector env"
        )
        self._close_blocks()
        return error

    def _worker_name(self, k: int) -> str:
        """Worker ``k`` as an error note names it: its envs and its process."""
        start, stop = self._blocks[k]
        where = "the caller's process" if k == 0 and self._local is not None else "its process"
        return f"worker {k} (envs {start} to {stop - 1}, in {where})"

    def _local_reply(self, run: Any, *args: Any) -> Reply | BaseException | None:
        """``run(*args)`` of the caller's own block packed as a worker's reply, or the
        exception it raised (a ``KeyboardInterrupt`` too: raised once the workers have
        answered); None without a block of its own."""
        if self._local is None:
            return None
        try:
            return _pack_reply(*run(*args))
        except BaseException as exc:
            return exc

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
        joined = self._joined([data for _, data in blocks])
        if joined is not None:
            return joined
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

    def _start_join(self, first: Reply | BaseException | None) -> _Join | None:
        """The join of replies in the fields form begun with the first block's reply
        (the caller's own, made while the workers step theirs): arrays for all the envs,
        that block's rows written; None for another form (then joined part by part)."""
        if not isinstance(first, tuple) or first[0][0] != "fields":
            return None
        meta, arrays = first
        n = self.num_envs
        start, stop = self._blocks[0]
        fields = []
        for a in arrays:
            field = np.empty((n, *a.shape[1:]), dtype=a.dtype)
            field[start:stop] = a
            fields.append(field)
        return _Join(meta, _fields_shape(meta, arrays), fields)

    def _joined_fields(
        self, replies: Sequence[Reply], join: _Join | None = None
    ) -> tuple[Any, list[np.ndarray], dict[str, Any]] | None:
        """(observations, flags, infos) of replies in the fields form and of one layout,
        each array written block after block into a new one for all the envs (``join``:
        begun with the first reply, else begun here); None for other replies (then joined
        part by part)."""
        if join is None:
            join = self._start_join(replies[0])
            if join is None:
                return None
        for i, (meta, arrays) in enumerate(replies[1:], 1):
            if meta[0] != "fields" or self._reply_shape(i, meta, arrays) != join.shape:
                return None
        fields = join.fields
        for (_, arrays), (start, stop) in zip(replies[1:], self._blocks[1:], strict=True):
            for field, a in zip(fields, arrays, strict=True):
                field[start:stop] = a
        n = self.num_envs
        _, keys, n_flags, columns = join.meta
        n_obs = 1 if keys is None else len(keys)
        obs = fields[0] if keys is None else dict(zip(keys, fields[:n_obs], strict=True))
        masks = np.ones((len(columns), n), dtype=np.bool_)  # every env has every key
        infos: dict[str, Any] = {}
        for i, (key, place) in enumerate(columns):
            if type(place) is int:
                infos[key] = fields[place]
            else:
                infos[key] = self._object_column(key, [meta[3][i][1][1] for meta, _ in replies])
            infos[f"_{key}"] = masks[i]
        return obs, fields[n_obs : n_obs + n_flags], infos

    def _reply_shape(self, i: int, meta: Any, arrays: Sequence[np.ndarray]) -> tuple[Any, ...]:
        """``_fields_shape`` of reply ``i`` (of ``_replies``), kept while its description
        is the very same object (a worker's unchanged reply, ``ListMemo.kept``: of the
        same arrays' layout too)."""
        kept = self._shapes.get(i)
        if kept is not None and kept[0] is meta:
            return kept[1]
        shape = _fields_shape(meta, arrays)
        self._shapes[i] = (meta, shape)
        return shape

    def _object_column(self, key: str, lists: list[list[Any]]) -> Any:
        """The array of info ``key`` for all the envs from its list of objects of every
        block (``_info_array``); a copy of the last one (an array of the objects
        themselves) while every block gives the very same objects again."""
        kept = self._columns.get(key)
        if (
            kept is not None
            and len(kept[0]) == len(lists)
            and all(
                len(a) == len(b) and all(map(operator.is_, a, b))
                for a, b in zip(kept[0], lists, strict=True)
            )
        ):
            return kept[1].copy()
        array = _info_array(list(itertools.chain.from_iterable(lists)), self.num_envs, slice(None))
        if array.dtype == object:  # the objects themselves: the same objects, the same array
            self._columns[key] = ([list(values) for values in lists], array.copy())
        else:  # their values copied (a number or an array first): one may change in place
            self._columns.pop(key, None)
        return array

    def _joined(self, blocks: Sequence[dict[str, tuple[Any, Any]]]) -> dict[str, Any] | None:
        """``_infos`` when every env has every key and each key's columns are arrays of one
        dtype or lists (the common case, joined block after block); None otherwise."""
        first = blocks[0]
        if not all(data.keys() == first.keys() for data in blocks):
            return None
        n = self.num_envs
        ones = np.ones(n, dtype=np.bool_)
        infos: dict[str, Any] = {}
        for key, (column, _) in first.items():
            parts = [data[key] for data in blocks]
            if any(part[1] is not None for part in parts):
                return None
            columns = [part[0] for part in parts]
            if type(column) is np.ndarray:
                if not all(
                    type(c) is np.ndarray
                    and c.dtype == column.dtype
                    and c.shape[1:] == column.shape[1:]
                    for c in columns
                ):
                    return None
                infos[key] = np.concatenate(columns)
            elif all(type(c) is list for c in columns):
                infos[key] = _info_array([v for c in columns for v in c], n, slice(None))
            else:
                return None
            infos[f"_{key}"] = ones.copy()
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
        if options is not None and "reset_mask" in options:
            raise ValueError(
                "BatchedVectorEnv resets every env together: options['reset_mask'] (a "
                "partial reset) is not supported; envs that end are reset on their next step"
            )
        self._send([("reset", (seeds[a:b], options)) for a, b in self._remote])
        local = None
        if self._local is not None:
            start, stop = self._blocks[0]
            local = self._local_reply(self._local_reset, seeds[start:stop], options)
        raw = self._replies(local)
        joined = self._joined_fields(raw)
        if joined is not None:
            return joined[0], joined[2]
        replies = [_unpack_reply(r) for r in raw]
        return self._observations([r[0] for r in replies]), self._infos([r[2] for r in replies])

    def step(self, actions: Any) -> tuple[Any, Any, Any, Any, dict[str, Any]]:
        """Step every env with its row of ``actions`` (one message per worker)."""
        acts = actions if isinstance(actions, dict | tuple) else np.asarray(actions)
        if isinstance(acts, np.ndarray) and (acts.ndim == 0 or len(acts) != self.num_envs):
            raise ValueError(
                f"actions must have one row per env ({self.num_envs}), got an array of "
                f"shape {acts.shape}"
            )
        self._send([("step", _action_rows(acts, a, b)) for a, b in self._remote])
        local = join = None
        if self._local is not None:  # while the workers step theirs
            start, stop = self._blocks[0]
            local = self._local_reply(self._local.step, _action_rows(acts, start, stop))
            join = self._start_join(local)
        raw = self._replies(local)
        joined = self._joined_fields(raw, join)
        if joined is not None:
            obs, flags, infos = joined
            return obs, flags[0], flags[1], flags[2], infos
        replies = [_unpack_reply(r) for r in raw]
        return (
            self._observations([r[0] for r in replies]),
            np.concatenate([r[1][0] for r in replies]),
            np.concatenate([r[1][1] for r in replies]),
            np.concatenate([r[1][2] for r in replies]),
            self._infos([r[2] for r in replies]),
        )

    def _local_reset(
        self, seeds: Sequence[int | None], options: Any
    ) -> tuple[Any, list[np.ndarray], InfoBlock]:
        assert self._local is not None
        obs, info = self._local.reset(seeds, options)
        return obs, [], info

    def close_extras(self, **kwargs: Any) -> None:
        self._close_blocks()

    def _close_blocks(self) -> None:
        """Stop the worker processes and close the caller's own envs (once)."""
        self.closed = True
        try:
            self._conns_close()
        finally:
            if self._local is not None:
                for env in self._local.envs:
                    env.close()

    def __deepcopy__(self, memo: dict[int, Any]) -> BatchedVectorEnv:
        raise TypeError(
            "a BatchedVectorEnv cannot be copied (its worker processes hold the envs): "
            "make another one with the same arguments"
        )

    def __reduce__(self) -> Any:
        raise TypeError(
            "a BatchedVectorEnv cannot be pickled (its worker processes hold the envs): "
            "make another one with the same arguments"
        )

    def _conns_close(self) -> None:
        for conn in self._conns:
            try:
                if conn.pending() and conn.poll(10.0):
                    conn.recv()  # a reply nobody read (an interrupted call, a lost worker)
                conn.send(("close", None))
                if conn.poll(10.0):
                    conn.recv()
            except (EOFError, OSError):
                pass
            with contextlib.suppress(OSError):
                conn.close()
        for proc in self._procs:
            proc.join(timeout=10)
            if proc.is_alive():
                proc.terminate()


def _action_rows(actions: Any, start: int, stop: int) -> Any:
    """Rows ``start:stop`` of a batch of actions (an array, or the dicts and tuples of
    arrays of a Dict or Tuple space's batch)."""
    if isinstance(actions, dict):
        return {key: _action_rows(value, start, stop) for key, value in actions.items()}
    if isinstance(actions, tuple):
        return tuple(_action_rows(value, start, stop) for value in actions)
    return np.asarray(actions)[start:stop]


def _unbatched(columns: dict[str, tuple[Any, list[int] | None]], n: int) -> list[dict[str, Any]]:
    """The per-env infos of a block given by key."""
    infos: list[dict[str, Any]] = [{} for _ in range(n)]
    for key, (column, at) in columns.items():
        for i, value in zip(range(n) if at is None else at, _values(column), strict=True):
            infos[i][key] = value
    return infos
