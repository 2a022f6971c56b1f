"""``forklift-env record``: expert episodes as a Minari dataset, complete and atomic."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from forklift_env.cli import main
from forklift_env.record import episode_tasks, info_arrays, record_episode, write_dataset

minari = pytest.importorskip("minari")
ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture
def datasets(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    root = tmp_path / "datasets"
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(root))
    return root


def test_record_writes_a_dataset_minari_loads(
    datasets: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    code = main(
        [
            "record",
            "--env",
            "ForkliftApproach-v0",
            "--scene",
            "thesis",
            "--episodes",
            "2",
            "--dataset-id",
            "forklift/approach-test-v0",
        ]
    )
    assert code == 0
    assert "success 2/2" in capsys.readouterr().out
    dataset = minari.load_dataset("forklift/approach-test-v0")
    assert dataset.total_episodes == 2
    assert dataset.spec.env_spec.id == "ForkliftApproach-v0"
    assert dataset.spec.env_spec.kwargs["scene"] == "thesis"
    env = dataset.recover_environment()
    assert env.unwrapped.task == "approach"
    env.close()
    for episode in dataset.iterate_episodes():
        steps = episode.actions.shape[0]
        assert episode.observations["achieved_goal"].shape == (steps + 1, 5)
        assert episode.rewards.shape == (steps,) and episode.terminations[-1]
        infos = episode.infos
        for key in ("is_success", "collision", "collision_links", "pallet_pose", "attached"):
            assert infos[key].shape[0] == steps + 1, key
        assert infos["collision"].shape == (steps + 1, 2)
        assert (infos["collision"] == b"").all()  # representable on every step
        assert infos["is_success"][-1] and not infos["is_success"][:-1].any()
    assert not [p for p in datasets.iterdir() if p.name.startswith(".")]  # no staging left


def test_same_dataset_id_again_is_refused(
    datasets: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    records = [record_episode(*t) for t in episode_tasks("ForkliftPick-v0", ["thesis"], 1)]
    write_dataset("forklift/twice-v0", "ForkliftPick-v0", "thesis", records, "test")
    code = main(
        ["record", "--env", "ForkliftPick-v0", "--scene", "thesis", "--episodes", "1"]
        + ["--dataset-id", "forklift/twice-v0"]
    )
    assert code == 2
    assert "exists" in capsys.readouterr().err
    code = main(
        ["record", "--env", "ForkliftLift-v0", "--scene", "thesis", "--episodes", "1"]
        + ["--dataset-id", "forklift/other-v0"]
    )
    assert code == 2
    assert "--env: must be one of" in capsys.readouterr().err


def test_an_interrupted_write_leaves_no_dataset(
    datasets: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from minari.dataset._storages.hdf5_storage import HDF5Storage

    records = [record_episode(*t) for t in episode_tasks("ForkliftDeliver-v0", ["thesis"], 1)]

    def broken(self: object, episodes: object) -> None:
        raise KeyboardInterrupt

    monkeypatch.setattr(HDF5Storage, "update_episodes", broken)
    with pytest.raises(KeyboardInterrupt):
        write_dataset("forklift/broken-v0", "ForkliftDeliver-v0", "thesis", records, "test")
    assert not (datasets / "forklift" / "broken-v0").exists()
    assert not [p for p in datasets.iterdir() if p.name.startswith(".")]


def test_info_arrays_keep_every_key_or_refuse() -> None:
    infos: list[dict[str, Any]] = [
        {"collision": None, "x": 1.0, "flag": True},
        {"collision": ("forklift", "obstacle:0:wall"), "x": 2.0, "flag": False},
    ]
    arrays = info_arrays(infos)
    assert arrays["collision"].tolist() == [[b"", b""], [b"forklift", b"obstacle:0:wall"]]
    assert arrays["x"].tolist() == [1.0, 2.0] and arrays["flag"].dtype == np.bool_
    with pytest.raises(ValueError, match="keys differ"):
        info_arrays([{"a": 1}, {"b": 1}])
    with pytest.raises(ValueError, match="no array form"):
        info_arrays([{"a": {"nested": 1}}, {"a": {"nested": 2}}])


def test_record_help_and_version() -> None:
    out = subprocess.run(
        [sys.executable, "-m", "forklift_env.cli", "record", "--help"],
        capture_output=True,
        text=True,
        cwd=ROOT,
        check=True,
    )
    assert "--dataset-id" in out.stdout and "--random" in out.stdout
    out = subprocess.run(
        [sys.executable, "-m", "forklift_env.cli", "--version"],
        capture_output=True,
        text=True,
        cwd=ROOT,
        check=True,
    )
    from forklift_env import __version__

    assert out.stdout.strip() == f"forklift-env {__version__}"
