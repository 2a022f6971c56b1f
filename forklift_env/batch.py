"""Batches of planner-agent episodes: one episode function, two engines, one summary.

An episode is an ``EpisodeSpec`` — its index in the batch, the scene source and the env
seed — and ``run_spec(spec)`` is the only function that runs one, in every engine. What
travels to a worker is that small value: a built-in name or ``random:<seed>`` as it is, a
scene file as its path *and its text* (a worker that has no such file, or a different
one, runs the text the batch was started with), never pybullet state. The seed is the
batch's ``seed`` plus the episode's repeat index on its scene, so a result depends on the
scene and the index alone, never on the worker or the order in which episodes finish.

Engines yield ``Done``, ``Retry`` and ``Failed`` events as episodes end:

- ``LocalPool(workers)``: in this process (1 worker) or a spawned process pool; a pool
  whose worker process dies is restarted and the episodes that were in flight run again
  (at most ``max_retries`` more times each).
- ``forklift_env.distributed.RayEngine``: Ray tasks on a local instance or a cluster; a
  task whose worker dies runs again (at most ``max_retries`` more times).

``run_batch(specs, engine)`` drives an engine with a tqdm progress bar and returns a
``BatchReport``: every finished result in batch order, the retries, the episodes that
failed, and whether the batch was interrupted (Ctrl-C or SIGTERM), in which case it is
partial and says so in its summary and its JSON.
"""

from __future__ import annotations

import hashlib
import multiprocessing
import os
import tempfile
from collections.abc import Callable, Generator, Iterable, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

from forklift_env.scene import builtin_scene_names

#: Retries of an episode whose worker died, by default.
DEFAULT_MAX_RETRIES = 2
#: Result keys that measure time, not behaviour: they differ between runs of one episode.
TIMING_KEYS = ("plan_time_s", "wall_time_s")


@dataclass(frozen=True)
class EpisodeSpec:
    """One episode of a batch: what a worker receives.

    ``index``: position in the batch (0-based); ``source``: the scene source as the user
    gave it; ``seed``: the env's reset seed; ``text``: the YAML text of a scene file as the
    batch read it (None for built-in names and ``random:<seed>``).
    """

    index: int
    source: str
    seed: int
    text: str | None = None


def episode_specs(sources: Iterable[str], seed: int = 0, repeat: int = 1) -> list[EpisodeSpec]:
    """The batch's episodes: ``repeat`` per scene source, with seeds ``seed`` ..
    ``seed + repeat - 1``, scene by scene. A file's text is read once, here."""
    specs: list[EpisodeSpec] = []
    builtins = set(builtin_scene_names())
    for source in sources:
        text = None
        if not source.startswith("random:") and not (
            source in builtins and not Path(source).suffix
        ):
            text = Path(source).read_text(encoding="utf-8")
        for j in range(repeat):
            specs.append(EpisodeSpec(len(specs), source, seed + j, text))
    return specs


def run_spec(spec: EpisodeSpec) -> dict[str, Any]:
    """Run one episode headless (``forklift_env.episode.run_episode``) and return its
    result dict, whose ``scene`` is ``spec.source`` and ``seed`` is ``spec.seed``."""
    from forklift_env.episode import run_episode

    source = spec.source if spec.text is None else scene_path_for(spec.source, spec.text)
    result = run_episode(source, spec.seed)
    result["scene"] = spec.source
    return result


def scene_path_for(source: str, text: str) -> str:
    """A path holding ``text``: ``source`` itself if it holds that text here, else a copy
    under the temporary folder named by the text's hash (same file name, so the scene's
    default name is the same)."""
    path = Path(source)
    try:
        if path.is_file() and path.read_text(encoding="utf-8") == text:
            return source
    except (OSError, UnicodeDecodeError):
        pass
    digest = hashlib.sha256(text.encode("utf-8")).hexdigest()[:16]
    folder = Path(tempfile.gettempdir()) / "forklift-env-scenes" / digest
    folder.mkdir(parents=True, exist_ok=True)
    copy = folder / path.name
    if not copy.is_file():
        fd, tmp = tempfile.mkstemp(dir=folder, prefix=f".{path.name}.")
        with os.fdopen(fd, "w", encoding="utf-8") as fh:
            fh.write(text)
        os.replace(tmp, copy)
    return str(copy)


# --------------------------------------------------------------------------- events


@dataclass(frozen=True)
class Done:
    """An episode finished: its result; ``attempts`` counts the runs it took (1 = first)."""

    spec: EpisodeSpec
    result: dict[str, Any]
    attempts: int = 1


@dataclass(frozen=True)
class Retry:
    """An episode's worker died during run ``attempt``; it runs again."""

    spec: EpisodeSpec
    attempt: int
    error: str


@dataclass(frozen=True)
class Failed:
    """An episode gave no result: it raised, or its worker died on every attempt."""

    spec: EpisodeSpec
    attempts: int
    error: str


Event = Done | Retry | Failed


class Engine(Protocol):
    """Runs episodes and yields an event whenever one ends or is retried."""

    @property
    def name(self) -> str: ...

    def run(self, specs: Sequence[EpisodeSpec]) -> Generator[Event, None, None]: ...


# --------------------------------------------------------------------------- local pool


@dataclass(frozen=True)
class LocalPool:
    """Episodes in this process (``workers`` = 1) or in a pool of spawned processes.

    At most ``2 * workers`` episodes are queued at a time, so huge batches stream. When a
    worker process dies the pool is broken: a new pool takes over, and each episode that
    was in flight runs again, at most ``max_retries`` more times.
    """

    workers: int = 1
    max_retries: int = DEFAULT_MAX_RETRIES
    #: What runs each spec (a module-level function, so that a spawned process finds it).
    function: Callable[[Any], Any] | None = None
    name: str = "local"

    def run(self, specs: Sequence[EpisodeSpec]) -> Generator[Event, None, None]:
        if self.workers <= 1:
            for spec in specs:
                try:
                    result = (self.function or run_spec)(spec)
                except Exception as exc:  # an episode that raises fails alone
                    yield Failed(spec, 1, _describe(exc))
                else:
                    yield Done(spec, result)
            return
        pending = list(reversed(specs))  # popped from the end: batch order
        attempts: dict[int, int] = {}
        while pending:
            yield from self._pool_run(pending, attempts)

    def _pool_run(
        self, pending: list[EpisodeSpec], attempts: dict[int, int]
    ) -> Generator[Event, None, None]:
        """Run ``pending`` in one pool until it is done or the pool breaks."""
        # spawn, not fork: the parent may hold threads (BLAS) and pybullet state
        context = multiprocessing.get_context("spawn")
        pool = ProcessPoolExecutor(max_workers=self.workers, mp_context=context)
        running: dict[Future[dict[str, Any]], EpisodeSpec] = {}
        try:
            while pending or running:
                while pending and len(running) < 2 * self.workers:
                    spec = pending.pop()
                    attempts[spec.index] = attempts.get(spec.index, 0) + 1
                    running[pool.submit(self.function or run_spec, spec)] = spec
                finished, _ = wait(running, return_when=FIRST_COMPLETED)
                broken: list[EpisodeSpec] = []
                for future in finished:
                    spec = running.pop(future)
                    exc = future.exception()
                    if isinstance(exc, BrokenProcessPool):
                        broken.append(spec)
                    elif exc is not None:
                        yield Failed(spec, attempts[spec.index], _describe(exc))
                    else:
                        yield Done(spec, future.result(), attempts[spec.index])
                if broken:
                    broken += running.values()  # a broken pool fails every future
                    running.clear()
                    for spec in sorted(broken, key=lambda s: s.index, reverse=True):
                        error = "a worker process died"
                        if attempts[spec.index] > self.max_retries:
                            yield Failed(spec, attempts[spec.index], error)
                        else:
                            yield Retry(spec, attempts[spec.index], error)
                            pending.append(spec)
                    return
        finally:
            _stop_pool(pool)


def _stop_pool(pool: ProcessPoolExecutor) -> None:
    """Shut a pool down without waiting for episodes still running (on Ctrl-C)."""
    # the executor has no public way to end running work before Python 3.14
    processes = list(getattr(pool, "_processes", {}).values())
    pool.shutdown(wait=False, cancel_futures=True)
    for process in processes:
        if process.is_alive():
            process.terminate()
    for process in processes:
        process.join(timeout=5.0)


def _describe(exc: BaseException) -> str:
    text = f"{type(exc).__name__}: {exc}".splitlines()[0]
    return text if len(text) <= 300 else text[:297] + "..."


# --------------------------------------------------------------------------- the driver


@dataclass
class BatchReport:
    """What a batch produced. ``results`` holds the finished episodes in batch order."""

    episodes: int
    engine: str
    results: list[dict[str, Any]] = field(default_factory=list)
    retried: list[dict[str, Any]] = field(default_factory=list)
    failed: list[dict[str, Any]] = field(default_factory=list)
    #: None, or why the batch stopped early (``"interrupted"``, ``"terminated"``).
    stopped: str | None = None
    #: The exit status the stop asks for (130 for Ctrl-C, 128 + signal for SIGTERM).
    stop_status: int | None = None

    @property
    def complete(self) -> bool:
        """Every episode ended (delivered, not delivered or failed), none was cut off."""
        return self.stopped is None and len(self.results) + len(self.failed) == self.episodes

    def to_dict(self) -> dict[str, Any]:
        """The batch's JSON: ``complete``, ``episodes``, ``finished``, ``results`` (batch
        order), ``retried`` and ``failed`` (``index``, ``scene``, ``seed``, ``attempts`` /
        ``attempt``, ``error``), ``stopped``."""
        return {
            "complete": self.complete,
            "episodes": self.episodes,
            "finished": len(self.results),
            "stopped": self.stopped,
            "results": self.results,
            "retried": self.retried,
            "failed": self.failed,
        }


def run_batch(
    specs: Sequence[EpisodeSpec], engine: Engine | None = None, progress: bool = True
) -> BatchReport:
    """Run ``specs`` on ``engine`` (default: ``LocalPool(1)``) with a progress bar.

    Ctrl-C (``KeyboardInterrupt``) or a ``SystemExit`` raised by a signal handler stops the
    batch; what finished before is kept and the report says it is partial.
    """
    from tqdm import tqdm

    engine = LocalPool() if engine is None else engine
    report = BatchReport(episodes=len(specs), engine=engine.name)
    by_index: dict[int, dict[str, Any]] = {}
    delivered = 0
    bar = tqdm(total=len(specs), disable=not progress, unit="episode")
    events = engine.run(specs)
    try:
        for event in events:
            if isinstance(event, Retry):
                report.retried.append(_entry(event.spec, attempt=event.attempt, error=event.error))
            elif isinstance(event, Failed):
                report.failed.append(_entry(event.spec, attempts=event.attempts, error=event.error))
            else:
                by_index[event.spec.index] = event.result
                delivered += bool(event.result["delivered"])
            postfix = {"delivered": f"{delivered}/{len(by_index)}"}
            if report.retried:
                postfix["retried"] = str(len(report.retried))
            if report.failed:
                postfix["failed"] = str(len(report.failed))
            bar.set_postfix(postfix, refresh=False)
            bar.update(0 if isinstance(event, Retry) else 1)
    except KeyboardInterrupt:
        report.stopped, report.stop_status = "interrupted", 130
    except SystemExit as exc:
        code = exc.code if isinstance(exc.code, int) else 1
        report.stopped, report.stop_status = "terminated", code
    finally:
        events.close()
        bar.close()
    report.results = [by_index[i] for i in sorted(by_index)]
    report.failed.sort(key=lambda e: e["index"])
    return report


def _entry(spec: EpisodeSpec, **extra: Any) -> dict[str, Any]:
    return {"index": spec.index, "scene": spec.source, "seed": spec.seed, **extra}


def without_timings(result: dict[str, Any]) -> dict[str, Any]:
    """A result without the keys that measure time (``TIMING_KEYS``)."""
    return {k: v for k, v in result.items() if k not in TIMING_KEYS}


def summary_line(results: Sequence[dict[str, Any]]) -> str:
    """``delivered 19/20 (95.0 %), collisions 1, mean plan 1.52 s, mean sim 27.1 s``."""
    n = len(results)
    if n == 0:
        return "no episodes"
    ok = sum(bool(r["delivered"]) for r in results)
    collisions = sum(int(r["collisions"]) for r in results)
    plan = sum(float(r["plan_time_s"]) for r in results) / n
    sim = sum(float(r["sim_time_s"]) for r in results) / n
    return (
        f"delivered {ok}/{n} ({100.0 * ok / n:.1f} %), collisions {collisions}, "
        f"mean plan {plan:.2f} s, mean sim {sim:.1f} s"
    )


def report_lines(report: BatchReport) -> list[str]:
    """What the ``batch`` command prints after the progress bar: each episode not
    delivered, each retry and failure, the summary line, and a partial-batch warning."""
    lines = []
    for r in report.results:
        if not r["delivered"]:
            bodies = r["collision_bodies"] or ""
            lines.append(f"not delivered: {r['scene']}: {r['reason']} {bodies}".rstrip())
    for e in report.retried:
        lines.append(
            f"retried: {e['scene']} (seed {e['seed']}) after attempt {e['attempt']}: {e['error']}"
        )
    for e in report.failed:
        lines.append(
            f"failed: {e['scene']} (seed {e['seed']}) after {e['attempts']} attempt(s): {e['error']}"
        )
    summary = summary_line(report.results)
    if report.failed:
        summary += f", failed {len(report.failed)}"
    if report.retried:
        summary += f", retried {len(report.retried)}"
    lines.append(summary)
    if not report.complete:
        lines.append(
            f"partial: {len(report.results)} of {report.episodes} episodes finished "
            f"({report.stopped or 'stopped'})"
        )
    return lines
