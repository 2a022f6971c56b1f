"""Truck and pallet models are values passed to every consumer, never module singletons.

Only the assembly points choose a default model: ``forklift_env/models.py`` (the registries)
and ``forklift_env/scene.py`` (the defaults of a scene's fields). Every other module of the
package, of ``planners/`` and of ``scripts/`` receives its models from a scene or asks the
registries by name.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

from forklift_env.models import PALLETS, TRUCKS, pallet_model, truck_model

ROOT = Path(__file__).resolve().parent.parent
SINGLETONS = {"FORKLIFT", "EPAL"}
ASSEMBLY_POINTS = {"forklift_env/models.py", "forklift_env/scene.py"}


def singleton_uses(path: Path) -> list[str]:
    """``module.NAME`` and ``from ... import NAME`` uses of the singletons in ``path``."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    uses: list[str] = []
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.module and "models" in node.module:
            uses += [
                f"line {node.lineno}: import {a.name}" for a in node.names if a.name in SINGLETONS
            ]
        elif (
            isinstance(node, ast.Attribute)
            and node.attr in SINGLETONS
            and isinstance(node.value, ast.Name)
            and node.value.id == "models"
        ):
            uses.append(f"line {node.lineno}: models.{node.attr}")
    return uses


def test_no_module_outside_the_assembly_points_uses_the_singletons() -> None:
    offenders = {}
    for folder in ("forklift_env", "planners", "scripts"):
        for path in sorted((ROOT / folder).rglob("*.py")):
            rel = path.relative_to(ROOT).as_posix()
            if rel in ASSEMBLY_POINTS:
                continue
            uses = singleton_uses(path)
            if uses:
                offenders[rel] = uses
    assert offenders == {}


def test_the_scan_sees_an_import(tmp_path: Path) -> None:
    bad = tmp_path / "bad.py"
    bad.write_text(
        "from forklift_env.models import EPAL, ForkliftSpec\n"
        "import forklift_env.models as models\n"
        "x = models.FORKLIFT\n",
        encoding="utf-8",
    )
    assert singleton_uses(bad) == ["line 1: import EPAL", "line 3: models.FORKLIFT"]


def test_registries_name_their_models() -> None:
    assert list(TRUCKS)[0] == truck_model().name
    assert list(PALLETS)[0] == pallet_model().name == "epal1"
    for name, truck in TRUCKS.items():
        assert truck.name == name and truck_model(name) is truck
    for name, pallet in PALLETS.items():
        assert pallet.name == name and pallet_model(name) is pallet
    with pytest.raises(KeyError, match="unknown truck model 'nope'"):
        truck_model("nope")
    with pytest.raises(KeyError, match="unknown pallet type 'nope'; known: epal1"):
        pallet_model("nope")


def test_frames_computes_no_truck_geometry_at_import() -> None:
    import forklift_env.frames as frames

    assert not any(
        isinstance(v, tuple) and len(v) == 4 for k, v in vars(frames).items() if k.isupper()
    )
    rect = frames.truck_rectangle(truck_model())
    assert rect[0] < -1.9 and rect[1] > 1.7  # counterweight behind, fork tips ahead
