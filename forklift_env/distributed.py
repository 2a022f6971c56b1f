"""Episodes as Ray tasks, on a local Ray instance or a cluster (the ``ray`` extra).

``RayEngine`` is a ``forklift_env.batch`` engine: each ``EpisodeSpec`` (scene source, seed,
a scene file's text) is one Ray task running ``forklift_env.batch.run_spec`` — the function
the local pool runs — so the results are the same. A task whose worker process or node dies
is submitted again, at most ``max_retries`` more times, and reported as a ``Retry``; an
episode that raises is a ``Failed`` at once (it would raise again).

``connect(address, num_cpus)``: with an address (``auto``, ``HOST:PORT`` of a ``ray start
--head`` node, ``ray://HOST:10001``) or ``RAY_ADDRESS`` set, join that cluster; otherwise
start a small local instance: ``num_cpus`` CPUs, no dashboard, quiet logs, a 256 MB
object store. Usage statistics are off unless ``RAY_USAGE_STATS_ENABLED`` says otherwise.
"""

from __future__ import annotations

import logging
import os
import socket
import sys
from collections.abc import Callable, Generator, Iterable, Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, replace
from functools import partial
from typing import Any

from forklift_env.batch import (
    DEFAULT_MAX_RETRIES,
    Done,
    EpisodeSpec,
    Event,
    Failed,
    Retry,
    episode_specs,
    run_spec,
    scene_path_for,
)

#: Object store of a local instance (bytes): results are small dicts, scenes are text.
LOCAL_OBJECT_STORE_BYTES = 256 * 1024 * 1024
#: Name of the episode task (worker processes show it as ``ray::forklift_episode``).
TASK_NAME = "forklift_episode"
#: Seconds to wait for a cluster's address to answer before giving up.
CONNECT_TIMEOUT_S = 10.0
#: Tasks in flight per CPU of the cluster: enough to keep every CPU busy, few enough to stream.
IN_FLIGHT_PER_CPU = 2


class RayUnavailable(RuntimeError):
    """Ray is not installed, or the cluster cannot be reached (the message says which)."""


def import_ray() -> Any:
    """The ``ray`` module, or ``RayUnavailable`` naming the extra to install."""
    try:
        import ray
    except ImportError:
        raise RayUnavailable(
            "Ray is not installed; install the extra: pip install 'forklift-env[ray]'"
        ) from None
    return ray


def connect(address: str | None = None, num_cpus: int = 2) -> bool:
    """Connect to Ray unless already connected; True if this call started the connection
    (the caller then shuts it down). ``address`` None or empty: ``RAY_ADDRESS`` if set,
    else a new local instance with ``num_cpus`` CPUs."""
    ray = import_ray()
    if ray.is_initialized():
        return False
    os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
    address = address or os.environ.get("RAY_ADDRESS") or None
    if address is not None:
        _check_reachable(address)
    try:
        if address is not None:
            ray.init(address=address, log_to_driver=False, logging_level=logging.WARNING)
        else:
            ray.init(
                num_cpus=num_cpus,
                include_dashboard=False,
                log_to_driver=False,
                logging_level=logging.WARNING,
                object_store_memory=LOCAL_OBJECT_STORE_BYTES,
            )
    except (ConnectionError, ValueError, RuntimeError) as exc:
        where = f"at {address!r}" if address else "locally"
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise RayUnavailable(f"cannot start or reach Ray {where}: {first}") from None
    return True


@contextmanager
def ray_session(address: str | None = None, num_cpus: int = 2) -> Iterator[None]:
    """``connect`` for the duration of a ``with`` block; the connection is shut down at the
    end if the block started it."""
    started = connect(address, num_cpus)
    try:
        yield
    finally:
        if started:
            import_ray().shutdown()


def _check_reachable(address: str) -> None:
    """``RayUnavailable`` at once if nothing listens at a ``HOST:PORT`` or
    ``ray://HOST:PORT`` address (Ray itself retries for minutes); ``auto`` and other forms
    are left to Ray."""
    hostport = address.removeprefix("ray://")
    host, _, port = hostport.rpartition(":")
    if not host or not port.isdigit() or "/" in hostport:
        return
    try:
        with socket.create_connection((host.strip("[]"), int(port)), timeout=CONNECT_TIMEOUT_S):
            pass
    except OSError as exc:
        raise RayUnavailable(f"cannot reach Ray at {address!r}: {exc.strerror or exc}") from None


@dataclass(frozen=True)
class RayEngine:
    """Episodes as Ray tasks (one CPU each). ``address``: see ``connect``; ``workers``: the
    CPUs of a local instance (a cluster uses all of its CPUs)."""

    address: str | None = None
    workers: int = 2
    max_retries: int = DEFAULT_MAX_RETRIES
    #: What runs each spec (default ``run_spec``: a batch episode).
    function: Callable[[Any], Any] | None = None
    name: str = "ray"

    def run(self, specs: Sequence[EpisodeSpec]) -> Generator[Event, None, None]:
        ray = import_ray()
        started = connect(self.address, self.workers)
        function = self.function or run_spec
        task = ray.remote(num_cpus=1, max_retries=0)(function).options(name=TASK_NAME)
        cpus = max(1, int(ray.cluster_resources().get("CPU", 1)))
        pending = list(reversed(specs))  # popped from the end: batch order
        attempts: dict[int, int] = {}
        running: dict[Any, EpisodeSpec] = {}
        try:
            while pending or running:
                while pending and len(running) < IN_FLIGHT_PER_CPU * cpus:
                    spec = pending.pop()
                    attempts[spec.index] = attempts.get(spec.index, 0) + 1
                    running[task.remote(spec)] = spec
                ready, _ = ray.wait(list(running), num_returns=1)
                for ref in ready:
                    spec = running.pop(ref)
                    tries = attempts[spec.index]
                    try:
                        result = ray.get(ref)
                    except ray.exceptions.RayTaskError as exc:  # the episode itself raised
                        yield Failed(spec, tries, _cause(exc))
                    except ray.exceptions.RayError as exc:  # its worker or node died
                        error = type(exc).__name__
                        if tries > self.max_retries:
                            yield Failed(spec, tries, error)
                        else:
                            yield Retry(spec, tries, error)
                            pending.append(spec)
                    else:
                        yield Done(spec, result, tries)
        finally:
            for ref in running:
                ray.cancel(ref, force=True)
            if started:
                ray.shutdown()


def _cause(exc: BaseException) -> str:
    """The original exception of a task error, as one line."""
    cause = getattr(exc, "cause", None) or exc
    text = f"{type(cause).__name__}: {cause}".strip().splitlines()[0]
    return text if len(text) <= 300 else text[:297] + "..."


# --------------------------------------------------------------------------- RLlib


def forklift_env_ids() -> list[str]:
    """Every gymnasium id whose entry point is in this package (``ForkliftPallet-v0`` and
    the other tasks of the family), sorted."""
    import gymnasium

    import forklift_env  # noqa: F401  (importing the package registers the ids)

    return sorted(
        env_id
        for env_id, spec in gymnasium.registry.items()
        if isinstance(spec.entry_point, str) and spec.entry_point.startswith("forklift_env")
    )


def register_envs(flatten: bool = True) -> list[str]:
    """Register every forklift task with Ray's env registry under its gymnasium id, so
    ``config.environment("ForkliftPallet-v0", env_config={...})`` works in RLlib on every
    node; ``env_config`` is passed to ``gymnasium.make`` (``scene``, ``max_episode_steps``,
    ``reward_type``, ...). ``flatten``: the dict observation flattened into one vector
    (``gymnasium.wrappers.FlattenObservation``), which RLlib's default models take.
    Needs ``ray[rllib]``. Returns the ids registered."""
    from ray.tune.registry import register_env

    ids = forklift_env_ids()
    for env_id in ids:
        register_env(env_id, partial(make_env, env_id, flatten))
    return ids


def make_env(env_id: str, flatten: bool, config: Mapping[str, Any]) -> Any:
    """``gymnasium.make(env_id, **config)``, flattened if asked (see ``register_envs``)."""
    import gymnasium
    from gymnasium.wrappers import FlattenObservation

    import forklift_env  # noqa: F401  (a fresh worker registers the ids)

    env = gymnasium.make(env_id, **dict(config))
    return FlattenObservation(env) if flatten else env


# --------------------------------------------------------------------------- datasets


@dataclass(frozen=True)
class RecordSpec(EpisodeSpec):
    """One expert episode of ``forklift-env record`` (``forklift_env.record``): task id
    ``env_id`` on ``scene`` (None: a random scene per reset), reset seed ``seed``; ``source``
    names the scene in messages and ``text`` carries a scene file's text as for a batch."""

    env_id: str = ""
    scene: str | None = None


def record_specs(tasks: Iterable[tuple[str, str | None, int, int]]) -> list[RecordSpec]:
    """``RecordSpec``s of ``forklift_env.record.episode_tasks`` tuples
    ``(env_id, scene, seed, index)``; a scene file's text is read once, here."""
    texts: dict[str, str | None] = {}
    specs = []
    for env_id, scene, seed, index in tasks:
        if scene is not None and scene not in texts:
            texts[scene] = episode_specs([scene])[0].text
        text = None if scene is None else texts[scene]
        source = scene if scene is not None else "a random scene per reset"
        specs.append(RecordSpec(index, source, seed, text, env_id=env_id, scene=scene))
    return specs


def run_record(spec: RecordSpec) -> Any:
    """``forklift_env.record.record_episode`` of one spec: the ``EpisodeRecord``, whose
    ``scene`` is the spec's scene source whatever path the worker read it from."""
    from forklift_env.record import record_episode

    scene = spec.scene
    if scene is not None and spec.text is not None:
        scene = scene_path_for(scene, spec.text)
    record = record_episode(spec.env_id, scene, spec.seed, spec.index)
    return replace(record, scene=spec.scene)


def record_runner(engine: Any) -> Callable[[Iterable[Any]], Iterator[Any]]:
    """A ``run`` for ``forklift_env.record.record_dataset``: the episodes on ``engine``
    (a ``LocalPool`` or ``RayEngine`` whose ``function`` is ``run_record``), records as
    they finish. A retry is reported on stderr; an episode that fails for good raises
    ``RecordError``, so no dataset is written."""
    from tqdm import tqdm

    from forklift_env.record import RecordError

    def run(tasks: Iterable[Any]) -> Iterator[Any]:
        for event in engine.run(record_specs(tasks)):
            spec = event.spec
            where = f"episode {spec.index} ({spec.source}, seed {spec.seed})"
            if isinstance(event, Retry):
                tqdm.write(f"retrying {where}: {event.error}", file=sys.stderr)
            elif isinstance(event, Failed):
                raise RecordError(
                    f"{where} failed after {event.attempts} attempt(s): {event.error}; "
                    "no dataset written"
                )
            else:
                yield event.result

    return run
