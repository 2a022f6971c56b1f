"""Batches on a local pool and on Ray: the same results, workers killed mid-batch cost only
a retry of their episode, Ctrl-C keeps what finished and says the batch is partial."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from forklift_env.batch import (
    BatchReport,
    EpisodeSpec,
    LocalPool,
    episode_specs,
    run_batch,
    scene_path_for,
    without_timings,
)
from forklift_env.cli import main
from forklift_env.distributed import (
    TASK_NAME,
    RayEngine,
    connect,
    forklift_env_ids,
    register_envs,
)
from forklift_env.scene import _scenes_dir, load_scene

#: Two short episodes: a scene file (shipped as its text) and a random warehouse.
RANDOM_SCENE = "random:1"


@pytest.fixture(scope="module")
def scene_file(tmp_path_factory: pytest.TempPathFactory) -> str:
    path = tmp_path_factory.mktemp("scenes") / "dock.yaml"
    shutil.copyfile(str(_scenes_dir() / "loading.yaml"), path)
    return str(path)


@pytest.fixture(scope="module")
def specs(scene_file: str) -> list[EpisodeSpec]:
    return episode_specs([scene_file, RANDOM_SCENE])


@pytest.fixture(scope="module")
def local(specs: list[EpisodeSpec]) -> list[dict[str, Any]]:
    report = run_batch(specs, LocalPool(1), progress=False)
    assert report.complete and not report.retried and not report.failed
    assert all(r["delivered"] for r in report.results)
    return [without_timings(r) for r in report.results]


@pytest.fixture(scope="module")
def ray_instance() -> Iterator[None]:
    import ray

    assert connect(None, num_cpus=2)  # a local instance, shared by this module's tests
    assert ray.cluster_resources()["CPU"] == 2
    yield
    ray.shutdown()


def test_specs_ship_scene_sources_and_seeds(scene_file: str) -> None:
    specs = episode_specs(["thesis", RANDOM_SCENE, scene_file], seed=5, repeat=2)
    assert [(s.index, s.source, s.seed) for s in specs] == [
        (0, "thesis", 5),
        (1, "thesis", 6),
        (2, RANDOM_SCENE, 5),
        (3, RANDOM_SCENE, 6),
        (4, scene_file, 5),
        (5, scene_file, 6),
    ]
    assert specs[0].text is None and specs[2].text is None
    assert specs[4].text == Path(scene_file).read_text(encoding="utf-8")


def test_a_node_without_the_scene_file_runs_its_text(scene_file: str, tmp_path: Path) -> None:
    text = Path(scene_file).read_text(encoding="utf-8")
    assert scene_path_for(scene_file, text) == scene_file  # the same file here: used as it is
    elsewhere = str(tmp_path / "gone" / "dock.yaml")
    copy = scene_path_for(elsewhere, text)
    assert copy != elsewhere and Path(copy).name == "dock.yaml"
    assert replace(load_scene(copy), source="") == replace(load_scene(scene_file), source="")


def _fake_episodes(monkeypatch: pytest.MonkeyPatch, behave: Callable[[EpisodeSpec], None]) -> None:
    """Replace the episode function by one that returns a delivered result unless
    ``behave(spec)`` raises."""

    def episode(spec: EpisodeSpec) -> dict[str, Any]:
        behave(spec)
        return {
            "delivered": True,
            "collisions": 0,
            "plan_time_s": 1.0,
            "sim_time_s": 20.0,
            "reason": None,
            "collision_bodies": None,
            "scene": spec.source,
            "seed": spec.seed,
        }

    monkeypatch.setattr("forklift_env.batch.run_spec", episode)


def test_ctrl_c_keeps_what_finished_and_marks_the_batch_partial(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    def behave(spec: EpisodeSpec) -> None:
        if spec.index == 1:
            raise KeyboardInterrupt

    _fake_episodes(monkeypatch, behave)
    out = tmp_path / "batch.json"
    assert main(["batch", "--scenes", "thesis", "aisles", "loading", "--json", str(out)]) == 130
    printed = capsys.readouterr().out
    assert "delivered 1/1 (100.0 %)" in printed
    assert "partial: 1 of 3 episodes finished (interrupted)" in printed
    data = json.loads(out.read_text())
    assert data["complete"] is False and data["stopped"] == "interrupted"
    assert data["episodes"] == 3 and data["finished"] == 1
    assert [r["scene"] for r in data["results"]] == ["thesis"]


def test_an_episode_that_raises_fails_alone(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    def behave(spec: EpisodeSpec) -> None:
        if spec.source == "aisles":
            raise ValueError("no such thing")

    _fake_episodes(monkeypatch, behave)
    assert main(["batch", "--scenes", "thesis", "aisles", "loading"]) == 1
    printed = capsys.readouterr().out
    assert "failed: aisles (seed 0) after 1 attempt(s): ValueError: no such thing" in printed
    assert "delivered 2/2 (100.0 %), collisions 0" in printed and "failed 1" in printed


def test_batch_options_are_checked(capsys: pytest.CaptureFixture[str]) -> None:
    for bad in (["--repeat", "0"], ["--max-retries", "-1"], ["--seed", "-2"]):
        with pytest.raises(SystemExit) as exit_:
            main(["batch", "--scenes", "thesis", *bad])
        assert exit_.value.code == 2
    assert "--repeat must be >= 1" in capsys.readouterr().err


def test_an_unreachable_cluster_is_one_line(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["batch", "--scenes", "thesis", "--ray", "127.0.0.1:1"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1
    assert err.startswith("forklift-env batch: error: --ray: cannot reach Ray at '127.0.0.1:1'")


def test_ray_batch_equals_the_local_pool(
    ray_instance: None,
    scene_file: str,
    local: list[dict[str, Any]],
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
) -> None:
    out = tmp_path / "ray.json"
    argv = ["batch", "--scenes", scene_file, RANDOM_SCENE, "--ray", "--json", str(out)]
    assert main(argv) == 0
    assert "delivered 2/2 (100.0 %), collisions 0" in capsys.readouterr().out
    data = json.loads(out.read_text())
    assert data["complete"] and not data["retried"] and not data["failed"]
    assert [without_timings(r) for r in data["results"]] == local


def _processes() -> Iterator[tuple[int, int, str]]:
    """(pid, parent pid, command line) of every process that can be read."""
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            cmdline = (entry / "cmdline").read_bytes().replace(b"\0", b" ").decode()
            ppid = int((entry / "stat").read_text().rsplit(")", 1)[1].split()[1])
        except (OSError, ValueError, IndexError):
            continue
        yield int(entry.name), ppid, cmdline


def _kill_first(match: Callable[[int, str], bool], done: threading.Event) -> int | None:
    """SIGKILL the first descendant of this process that ``match(ppid, cmdline)`` accepts
    (never another program's process), polling until one appears or ``done`` is set; its
    pid, or None."""
    me = os.getpid()
    while not done.is_set():
        table = list(_processes())
        parents = {pid: ppid for pid, ppid, _ in table}
        for pid, ppid, cmdline in table:
            if match(ppid, cmdline) and _descends_from(pid, me, parents):
                os.kill(pid, signal.SIGKILL)
                return pid
        time.sleep(0.05)
    return None


def _descends_from(pid: int, ancestor: int, parents: dict[int, int]) -> bool:
    seen = set()
    while pid in parents and pid not in seen:
        seen.add(pid)
        pid = parents[pid]
        if pid == ancestor:
            return True
    return False


def _batch_with_a_kill(
    specs: list[EpisodeSpec], engine: Any, match: Callable[[int, str], bool]
) -> tuple[BatchReport, int | None]:
    reports: list[BatchReport] = []
    done = threading.Event()

    def batch() -> None:
        try:
            reports.append(run_batch(specs, engine, progress=False))
        finally:
            done.set()

    thread = threading.Thread(target=batch)
    thread.start()
    killed = _kill_first(match, done)
    thread.join()
    return reports[0], killed


def test_a_killed_ray_worker_costs_a_retry_of_its_episode(
    ray_instance: None, specs: list[EpisodeSpec], local: list[dict[str, Any]]
) -> None:
    # a worker shows the task it runs in its command line: ray::forklift_episode; the
    # local instance's raylet, a child of this process, starts the workers
    def episode_worker(ppid: int, cmdline: str) -> bool:
        return cmdline.startswith(f"ray::{TASK_NAME}")

    # a kill can land just after a task returned, before Ray renames the idle worker: that
    # batch owes no retry, so the kill is repeated (at most three batches) until one hits a
    # running episode; every batch must still be complete and equal to the local pool
    retried: list[dict[str, Any]] = []
    for _ in range(3):
        report, killed = _batch_with_a_kill(specs, RayEngine(max_retries=2), episode_worker)
        assert killed is not None
        assert report.complete and not report.failed
        assert [without_timings(r) for r in report.results] == local
        assert len(report.retried) <= 1
        retried = report.retried
        if retried:
            break
    assert len(retried) == 1 and retried[0]["attempt"] == 1
    assert "WorkerCrashedError" in retried[0]["error"]


def test_a_killed_pool_worker_costs_a_retry_of_the_episodes_in_flight(
    specs: list[EpisodeSpec], local: list[dict[str, Any]]
) -> None:
    me = os.getpid()

    def pool_worker(ppid: int, cmdline: str) -> bool:
        return ppid == me and "spawn_main" in cmdline

    report, killed = _batch_with_a_kill(specs, LocalPool(2, max_retries=1), pool_worker)
    assert killed is not None
    assert report.complete and not report.failed
    assert 1 <= len(report.retried) <= len(specs)
    assert [without_timings(r) for r in report.results] == local


def test_the_task_family_is_registered_with_ray_by_its_gymnasium_ids() -> None:
    from ray.tune.registry import ENV_CREATOR, _global_registry

    ids = register_envs()
    assert "ForkliftPallet-v0" in ids and ids == forklift_env_ids()
    for env_id in ids:
        assert _global_registry.contains(ENV_CREATOR, env_id)
    creator = _global_registry.get(ENV_CREATOR, "ForkliftPallet-v0")
    env = creator({"scene": "thesis", "max_episode_steps": 5})
    try:
        obs, _ = env.reset(seed=0)
        assert obs.ndim == 1 and obs in env.observation_space  # flattened for RLlib's models
        steps = 0
        truncated = terminated = False
        while not (terminated or truncated):
            _, _, terminated, truncated, _ = env.step(env.action_space.sample())
            steps += 1
        assert steps <= 5
    finally:
        env.close()


def test_rllib_trains_with_two_env_runners(ray_instance: None) -> None:
    import ray

    address = ray.get_runtime_context().gcs_address
    script = Path(__file__).resolve().parent.parent / "scripts" / "train_rllib.py"
    argv = [sys.executable, str(script), "--ray", address, "--env-runners", "2"]
    argv += ["--iterations", "2", "--train-batch", "200", "--epochs", "1"]
    argv += ["--max-episode-steps", "100"]
    run = subprocess.run(argv, capture_output=True, text=True, timeout=900)
    assert run.returncode == 0, run.stdout + run.stderr[-3000:]
    rows = [line.split() for line in run.stdout.splitlines() if line[:4].strip().isdigit()]
    assert [int(row[0]) for row in rows] == [1, 2]
    assert [int(row[1]) for row in rows] == [200, 400]  # env steps sampled, in total
    assert int(rows[-1][2]) >= 4  # episodes of 100 steps ended


def _episodes(minari: Any, dataset_id: str) -> list[Any]:
    return list(minari.load_dataset(dataset_id).iterate_episodes())


def _same_episode(a: Any, b: Any) -> bool:
    arrays = [(a.actions, b.actions), (a.rewards, b.rewards)]
    arrays += [(a.terminations, b.terminations), (a.truncations, b.truncations)]
    arrays += [(a.observations[k], b.observations[k]) for k in a.observations]
    arrays += [(a.infos[k], b.infos[k]) for k in a.infos]
    same_keys = a.observations.keys() == b.observations.keys() and a.infos.keys() == b.infos.keys()
    return same_keys and all(np.array_equal(x, y) for x, y in arrays)


def test_record_on_ray_writes_the_dataset_the_local_run_writes(
    ray_instance: None, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import minari

    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "datasets"))
    args = ["record", "--env", "ForkliftApproach-v0", "--scene", "thesis", "--episodes", "2"]
    assert main([*args, "--dataset-id", "forklift/local-v0"]) == 0
    assert main([*args, "--dataset-id", "forklift/ray-v0", "--ray"]) == 0
    local, on_ray = _episodes(minari, "forklift/local-v0"), _episodes(minari, "forklift/ray-v0")
    assert len(local) == len(on_ray) == 2
    assert all(_same_episode(a, b) for a, b in zip(local, on_ray, strict=True))


def _fail_first(spec: Any) -> Any:
    from forklift_env.distributed import run_record

    if spec.index == 0:
        raise RuntimeError("this episode breaks")
    return run_record(spec)


def test_a_record_that_loses_an_episode_leaves_no_dataset(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from forklift_env.distributed import record_runner
    from forklift_env.record import RecordError, record_dataset

    root = tmp_path / "datasets"
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(root))
    run = record_runner(LocalPool(1, function=_fail_first))
    with pytest.raises(RecordError, match="episode 0 .* failed after 1 attempt"):
        record_dataset("ForkliftApproach-v0", ["thesis"], 2, "forklift/broken-v0", 0, run, False)
    assert not root.exists() or not list(root.rglob("*.hdf5"))
