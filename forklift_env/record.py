"""Expert demonstrations as a Minari dataset: ``forklift-env record``.

``episode_tasks`` lists the episodes of a recording as plain tuples
``(env_id, scene_source, seed, index)``; ``record_episode`` runs one of them with the expert
(``PlannerAgent.for_env``) and returns its arrays, a function of those four values alone
(picklable in and out, so any pool or cluster can run it); ``write_dataset`` writes the
episodes as a Minari dataset, atomically: into a hidden folder beside the datasets, renamed
into place once complete, so an interrupted run leaves no dataset at all.

Every key of the env's ``info`` is kept on every step (the reset's info first, so infos
have one entry more than actions): booleans and numbers as arrays, ``collision`` and
``collision_links`` as (steps + 1, 2) byte strings, ``b""`` where there is none. Minari is
an optional dependency (``pip install "forklift-env[datasets]"``).
"""

from __future__ import annotations

import dataclasses
import os
import shutil
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

#: Keys of ``info`` whose values are None or a pair of names (stored as byte strings).
NAME_PAIR_KEYS = ("collision", "collision_links")
EpisodeTask = tuple[str, str | None, int, int]


class RecordError(ValueError):
    """Bad input to a recording (the message names the option)."""


@dataclass(frozen=True)
class EpisodeRecord:
    """One recorded episode: observations (dict of (T + 1, ...) arrays), actions (T, 4),
    rewards, terminations, truncations (T,), infos (dict of (T + 1, ...) arrays), the
    reset seed, the scene source, the success of the last step and, when the expert had no
    plan, why (then the arrays hold the reset alone)."""

    env_id: str
    scene: str | None
    seed: int
    index: int
    observations: dict[str, NDArray[Any]]
    actions: NDArray[np.float32]
    rewards: NDArray[np.float64]
    terminations: NDArray[np.bool_]
    truncations: NDArray[np.bool_]
    infos: dict[str, NDArray[Any]] = field(default_factory=dict)
    success: bool = False
    failure: str | None = None

    @property
    def steps(self) -> int:
        return int(self.actions.shape[0])


def episode_tasks(
    env_id: str, scenes: Sequence[str] | None, episodes: int, seed: int = 0
) -> list[EpisodeTask]:
    """The episodes of a recording: episode ``i`` on ``scenes[i % len(scenes)]`` (or, with
    ``scenes`` None, a new random scene per reset) with reset seed ``seed + i``."""
    if episodes < 1:
        raise RecordError(f"--episodes: must be >= 1, got {episodes}")
    out: list[EpisodeTask] = []
    for i in range(episodes):
        scene = None if not scenes else scenes[i % len(scenes)]
        out.append((env_id, scene, seed + i, i))
    return out


def info_arrays(infos: Sequence[Mapping[str, Any]]) -> dict[str, NDArray[Any]]:
    """The infos of an episode as one array per key; ``ValueError`` for a key missing on
    some step or a value that has no array form (nothing is dropped)."""
    keys = list(infos[0].keys())
    for k, info in enumerate(infos):
        if list(info.keys()) != keys:
            raise ValueError(f"info keys differ on step {k}: {sorted(info)} vs {sorted(keys)}")
    out: dict[str, NDArray[Any]] = {}
    for key in keys:
        values = [info[key] for info in infos]
        if key in NAME_PAIR_KEYS:
            rows = [("", "") if v is None else (str(v[0]), str(v[1])) for v in values]
            out[key] = np.array(rows, dtype=np.bytes_).reshape(len(rows), 2)
            continue
        array = np.asarray(values)
        if array.dtype == object:
            raise ValueError(f"info[{key!r}] has no array form: {values[0]!r}")
        out[key] = array
    return out


def record_episode(env_id: str, scene: str | None, seed: int, index: int) -> EpisodeRecord:
    """Run episode ``index`` of ``env_id`` on ``scene`` (None: a random scene per reset)
    from ``reset(seed=seed)`` with the expert until it terminates or is truncated."""
    import gymnasium as gym

    import forklift_env  # noqa: F401  (registers the ids)
    from forklift_env.agents import PlannerAgent
    from forklift_env.expert import NoPlanError

    env = gym.make(env_id, scene=scene)
    try:
        obs, info = env.reset(seed=seed)
        observations = [obs]
        infos = [info]
        actions: list[NDArray[np.float32]] = []
        rewards: list[float] = []
        terminations: list[bool] = []
        truncations: list[bool] = []
        failure = None
        try:
            agent = PlannerAgent.for_env(env)
        except NoPlanError as exc:
            failure = str(exc)
        while failure is None:
            action = agent.act(obs)
            obs, reward, terminated, truncated, info = env.step(action)
            actions.append(np.asarray(action, dtype=np.float32))
            observations.append(obs)
            infos.append(info)
            rewards.append(float(reward))
            terminations.append(bool(terminated))
            truncations.append(bool(truncated))
            if terminated or truncated:
                break
        return EpisodeRecord(
            env_id=env_id,
            scene=scene,
            seed=seed,
            index=index,
            observations={k: np.stack([o[k] for o in observations]) for k in observations[0]},
            actions=np.asarray(actions, dtype=np.float32).reshape(-1, 4),
            rewards=np.asarray(rewards, dtype=np.float64),
            terminations=np.asarray(terminations, dtype=bool),
            truncations=np.asarray(truncations, dtype=bool),
            infos=info_arrays(infos),
            success=bool(infos[-1]["is_success"]) and failure is None,
            failure=failure,
        )
    finally:
        env.close()


def _datasets_root() -> Path:
    root = os.environ.get("MINARI_DATASETS_PATH")
    return Path(root) if root else Path.home() / ".minari" / "datasets"


def check_dataset_id(dataset_id: str) -> Path:
    """The folder a new dataset ``namespace/NAME-vN`` goes to; ``RecordError`` if the id is
    malformed or the dataset exists."""
    from minari.dataset.minari_dataset import parse_dataset_id

    try:
        namespace, name, version = parse_dataset_id(dataset_id)
    except Exception as exc:
        raise RecordError(f"--dataset-id: {exc}") from None
    if version is None:
        raise RecordError(f"--dataset-id: needs a version, e.g. {dataset_id}-v0")
    target = _datasets_root() / dataset_id
    if target.exists():
        raise RecordError(f"--dataset-id: the dataset {dataset_id} exists at {target}")
    return target


def write_dataset(
    dataset_id: str,
    env_id: str,
    scene: str | None,
    records: Iterable[EpisodeRecord],
    description: str,
) -> Path:
    """Write the episodes (in index order) as the Minari dataset ``dataset_id``: built in
    a hidden folder beside the datasets, then renamed into place. Returns its folder."""
    import gymnasium as gym
    import minari
    from minari.data_collector import EpisodeBuffer
    from minari.namespace import create_namespace, list_local_namespaces

    target = check_dataset_id(dataset_id)
    root = _datasets_root()
    root.mkdir(parents=True, exist_ok=True)
    staging = root / f".tmp-record-{os.getpid()}-{dataset_id.replace('/', '-')}"
    shutil.rmtree(staging, ignore_errors=True)
    buffers: list[Any] = []
    metadata: list[dict[str, Any]] = []
    for r in sorted(records, key=lambda r: r.index):
        buffers.append(
            EpisodeBuffer(
                id=len(buffers),
                seed=r.seed,
                observations=r.observations,
                actions=r.actions,
                rewards=list(r.rewards),
                terminations=list(r.terminations),
                truncations=list(r.truncations),
                infos=r.infos,
            )
        )
        metadata.append({"scene": r.scene or "", "success": r.success})
    if not buffers:
        raise RecordError("no episode to write")
    import forklift_env  # noqa: F401  (registers the ids)

    registered = gym.spec(env_id)
    spec = dataclasses.replace(registered, kwargs={**registered.kwargs, "scene": scene})
    previous = os.environ.get("MINARI_DATASETS_PATH")
    try:
        os.environ["MINARI_DATASETS_PATH"] = str(staging)
        try:
            dataset = minari.create_dataset_from_buffers(
                dataset_id=dataset_id,
                buffer=buffers,
                env=spec,
                eval_env=spec,
                algorithm_name="PlannerAgent.for_env (forklift_env.expert)",
                author="forklift-env",
                author_email="forklift-env@users.noreply.invalid",
                code_permalink="forklift_env/record.py",
                description=description,
            )
            dataset.storage.update_episode_metadata(metadata, range(len(metadata)))
            del dataset
        finally:
            if previous is None:
                os.environ.pop("MINARI_DATASETS_PATH", None)
            else:
                os.environ["MINARI_DATASETS_PATH"] = previous
        namespace = dataset_id.split("/")[0] if "/" in dataset_id else None
        if namespace is not None and namespace not in list_local_namespaces():
            create_namespace(namespace)
        target.parent.mkdir(parents=True, exist_ok=True)
        os.replace(staging / dataset_id, target)
    finally:
        shutil.rmtree(staging, ignore_errors=True)
    return target


def record_dataset(
    env_id: str,
    scenes: Sequence[str] | None,
    episodes: int,
    dataset_id: str,
    seed: int = 0,
    run: Callable[[Iterable[EpisodeTask]], Iterable[EpisodeRecord]] | None = None,
    progress: bool = True,
) -> tuple[Path, list[EpisodeRecord]]:
    """Record ``episodes`` expert episodes (``episode_tasks``) and write them with
    ``write_dataset``; ``run`` maps the tasks to records (default: one after the other in
    this process). A tqdm bar shows the episodes and their success."""
    from tqdm import tqdm

    import forklift_env  # noqa: F401

    if env_id not in [i for i, _, _ in forklift_env.ENV_IDS]:
        ids = ", ".join(i for i, _, _ in forklift_env.ENV_IDS)
        raise RecordError(f"--env: must be one of {ids}, got {env_id!r}")
    check_dataset_id(dataset_id)
    tasks = episode_tasks(env_id, scenes, episodes, seed)
    mapper = run or (lambda ts: (record_episode(*t) for t in ts))
    records: list[EpisodeRecord] = []
    bar = tqdm(total=len(tasks), disable=not progress, unit="episode")
    ok = 0
    for r in mapper(tasks):
        records.append(r)
        ok += r.success
        bar.update(1)
        bar.set_postfix(success=f"{ok}/{len(records)}")
    bar.close()
    kept = [r for r in records if r.failure is None]
    scene = scenes[0] if scenes is not None and len(scenes) == 1 else None
    source = f"every episode on {scene}" if scene else "random scenes"
    description = (
        f"{len(kept)} expert episodes of {env_id} ({source}), recorded by forklift-env "
        f"record with PlannerAgent.for_env; reset seeds {seed}..{seed + episodes - 1}."
    )
    path = write_dataset(dataset_id, env_id, scene, kept, description)
    return path, records
