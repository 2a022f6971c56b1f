"""A vector env that scales: several envs per worker process, stepped per message.

Gymnasium's ``AsyncVectorEnv`` sends one message per env and step; a forklift step costs
less than that message, so two workers were slower than one env in a loop. ``BatchedVectorEnv``
gives each of ``workers`` processes a block of the ``num_envs`` envs: one message carries
the block's actions, the worker steps its envs in a loop and answers with the block's
stacked observations, rewards, flags and infos. The message cost is shared by the block.

It is a ``gymnasium.vector.VectorEnv`` with the same semantics as ``SyncVectorEnv``
(autoreset on the next step, infos as dicts of arrays with ``_key`` masks), so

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


def _worker(conn: Connection, env_id: str, count: int, kwargs: dict[str, Any]) -> None:
    """Hold ``count`` envs and answer the parent's messages until ``close``."""
    import forklift_env  # noqa: F401  (registers the ids)

    envs = [gym.make(env_id, **kwargs) for _ in range(count)]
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
                conn.send(([o for o, _ in out], [i for _, i in out]))
            elif command == "step":
                obs, rewards, terms, truncs, infos = [], [], [], [], []
                for k, (env, action) in enumerate(zip(envs, payload, strict=True)):
                    if ended[k]:  # next-step autoreset, as SyncVectorEnv does
                        o, info = env.reset()
                        r: Any = 0.0
                        te, tr = False, False
                    else:
                        o, r, te, tr, info = env.step(action)
                    ended[k] = bool(te or tr)
                    obs.append(o)
                    rewards.append(r)
                    terms.append(te)
                    truncs.append(tr)
                    infos.append(info)
                conn.send((obs, rewards, terms, truncs, infos))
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
        if not isinstance(num_envs, int) or num_envs < 1:
            raise ValueError(f"num_envs must be a positive integer, got {num_envs!r}")
        if not isinstance(workers, int) or not 1 <= workers <= num_envs:
            raise ValueError(f"workers must be an integer in [1, num_envs], got {workers!r}")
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
        self._obs: Any = create_empty_array(single_obs, n=num_envs, fn=np.zeros)
        self.closed = False

    def _gather(self, replies: Sequence[Any]) -> list[Any]:
        return [item for reply in replies for item in reply]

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
        replies = [conn.recv() for conn in self._conns]
        obs = self._gather([r[0] for r in replies])
        infos: dict[str, Any] = {}
        for k, info in enumerate(self._gather([r[1] for r in replies])):
            infos = self._add_info(infos, info, k)
        self._obs = concatenate(self.single_observation_space, obs, self._obs)
        return self._obs, infos

    def step(self, actions: Any) -> tuple[Any, Any, Any, Any, dict[str, Any]]:
        """Step every env with its row of ``actions`` (one message per worker)."""
        acts = np.asarray(actions)
        for conn, (start, stop) in zip(self._conns, self._blocks, strict=True):
            conn.send(("step", acts[start:stop]))
        replies = [conn.recv() for conn in self._conns]
        obs = self._gather([r[0] for r in replies])
        rewards = np.array(self._gather([r[1] for r in replies]), dtype=np.float64)
        terms = np.array(self._gather([r[2] for r in replies]), dtype=np.bool_)
        truncs = np.array(self._gather([r[3] for r in replies]), dtype=np.bool_)
        infos: dict[str, Any] = {}
        for k, info in enumerate(self._gather([r[4] for r in replies])):
            infos = self._add_info(infos, info, k)
        self._obs = concatenate(self.single_observation_space, obs, self._obs)
        return self._obs, rewards, terms, truncs, infos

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
