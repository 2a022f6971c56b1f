"""The installed package carries its assets and scenes (run from outside the checkout)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

CHECK = """
import json, forklift_env
from forklift_env.asset_paths import asset_path
from forklift_env import World, load_scene
scene = load_scene("thesis")
with World(scene) as world:
    names = sorted(world.body_names)
print(json.dumps({
    "package": forklift_env.__file__,
    "urdf": str(asset_path("forklift/forklift.urdf")),
    "pallet": str(asset_path("pallet/epal.urdf")),
    "bodies": names,
}))
"""


def test_package_finds_assets_and_scenes_from_any_folder(tmp_path: Path) -> None:
    out = subprocess.run(
        [sys.executable, "-c", CHECK], cwd=tmp_path, capture_output=True, text=True, check=True
    )
    info = json.loads(out.stdout.strip().splitlines()[-1])
    for key in ("urdf", "pallet"):
        assert Path(info[key]).is_file()
    assert "forklift" in info["bodies"] and "pallet:M1" in info["bodies"]
    assert (Path(info["package"]).parent / "py.typed").is_file()  # typed for mypy users
