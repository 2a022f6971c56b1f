"""Smoke test of ``scripts/train_baseline.py``: a few hundred steps of each path."""

from __future__ import annotations

import csv
import importlib.util
import tempfile
from pathlib import Path
from typing import Any

import pytest

pytest.importorskip("stable_baselines3")
pytest.importorskip("minari")
ROOT = Path(__file__).resolve().parent.parent


def _script() -> Any:
    spec = importlib.util.spec_from_file_location(
        "train_baseline", ROOT / "scripts" / "train_baseline.py"
    )
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _curve(folder: Path) -> list[dict[str, str]]:
    with open(folder / "curve.csv") as f:
        return list(csv.DictReader(f))


def test_sac_her_and_behaviour_cloning_run(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    from forklift_env.record import episode_tasks, record_episode, write_dataset

    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "datasets"))
    scratch = tmp_path / "tmp"
    scratch.mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(scratch))  # where SB3's logger would write
    train = _script()
    sac = tmp_path / "sac"
    train.main(
        ["sac", "--steps", "240", "--learning-starts", "100", "--max-episode-steps", "50"]
        + ["--eval-every", "120", "--eval-episodes", "1", "--batch", "32", "--out", str(sac)]
    )
    assert "SAC+HER: final success" in capsys.readouterr().out
    assert [int(r["env_steps"]) for r in _curve(sac)] == [120, 240]
    assert (sac / "model.zip").exists()
    assert not [p for p in scratch.iterdir() if p.name.startswith("SB3-")]  # no logger folder

    records = [record_episode(*t) for t in episode_tasks("ForkliftPick-v0", ["thesis"], 2)]
    write_dataset("forklift/smoke-v0", "ForkliftPick-v0", "thesis", records, "smoke test")
    bc = tmp_path / "bc"
    train.main(
        ["bc", "--env", "ForkliftPick-v0", "--dataset", "forklift/smoke-v0", "--epochs", "2"]
        + ["--eval-episodes", "1", "--max-episode-steps", "50", "--out", str(bc)]
    )
    assert "BC from 2 expert episodes" in capsys.readouterr().out
    assert len(_curve(bc)) == 1
