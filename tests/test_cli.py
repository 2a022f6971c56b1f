"""The command line: bad input exits 2 with one line naming the field, outputs stay intact."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from forklift_env.cli import main


def test_scenes_lists_builtins(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["scenes"]) == 0
    names = capsys.readouterr().out.split()
    assert {"thesis", "aisles", "loading"} <= set(names)


@pytest.mark.parametrize("command", ["run", "plan", "grasps"])
def test_bad_scene_exits_2_with_one_line(
    command: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    bad = tmp_path / "bad.yaml"
    bad.write_text(
        "bounds: [-10, -10, 10, 10]\n"
        "forklift: {pose: [0, 0, 0]}\n"
        "pallets: [{id: P1, pose: [5, 5, .nan]}]\n"
        "task: {pallet: P1, goal: [-5, 5, 0]}\n"
    )
    out_json = tmp_path / "result.json"
    out_json.write_text("previous result\n")
    code = main([command, "--scene", str(bad), "--json", str(out_json)])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2
    assert len(err) == 1
    assert "pallets[0].pose[2]" in err[0] and "finite" in err[0]
    assert out_json.read_text() == "previous result\n"


def test_missing_output_folder_exits_2(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    code = main(["plan", "--scene", "thesis", "--png", str(tmp_path / "no" / "such" / "p.png")])
    assert code == 2
    assert "--png: folder" in capsys.readouterr().err


def test_negative_seed_exits_2(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["run", "--scene", "thesis", "--seed", "-1"]) == 2
    assert "--seed" in capsys.readouterr().err


def test_console_script_entry_point_runs() -> None:
    out = subprocess.run(
        [sys.executable, "-m", "forklift_env.cli", "--scene"],
        capture_output=True,
        text=True,
    )
    assert out.returncode == 2  # argparse usage error
    out = subprocess.run(
        [sys.executable, "-m", "forklift_env.cli", "grasps", "--scene", "random:x"],
        capture_output=True,
        text=True,
    )
    assert out.returncode == 2
    assert out.stderr.strip() == (
        "forklift-env: error: scene: random seed must be an integer, got 'x'"
    )
