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


def test_grasps_command_on_the_thesis_scene(tmp_path: Path) -> None:
    import json
    import math

    out_json, out_png = tmp_path / "g.json", tmp_path / "g.png"
    assert (
        main(["grasps", "--scene", "thesis", "--json", str(out_json), "--png", str(out_png)]) == 0
    )
    data = json.loads(out_json.read_text())
    assert set(data) >= {"grasps", "timings_s", "reason"}
    assert set(data["timings_s"]) == {"cspace", "grasps", "total"}
    assert data["reason"] is None
    qualities = [g["quality"] for g in data["grasps"]]
    assert qualities == sorted(qualities, reverse=True)
    # the movable pallet M1 stands at (-2.95, 0) with its long side along y; the fixed
    # pallet B3 just above it leaves no room on that side: grasps from left, right, below
    headings = sorted(round(math.degrees(g["pose"][2])) % 360 for g in data["grasps"])
    assert headings == [0, 90, 180]
    for g in data["grasps"]:
        x, y, _ = g["pose"]
        assert math.hypot(x + 2.95, y) < 1.3  # front axle next to the pallet: forks inside
    assert out_png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_batch_command(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    import json

    assert main(["batch", "--scenes", "thesis", "nope"]) == 2
    assert "'nope' is neither a file nor a built-in scene" in capsys.readouterr().err
    out = tmp_path / "batch.json"
    assert main(["batch", "--scenes", "thesis", "--json", str(out)]) == 0
    assert "delivered 1/1 (100.0 %), collisions 0" in capsys.readouterr().out
    data = json.loads(out.read_text())
    assert data["complete"] and data["episodes"] == data["finished"] == 1
    (result,) = data["results"]
    assert result["delivered"] is True and result["scene"] == "thesis"
