"""Truck and pallet models are values passed to every consumer, never module singletons.

Only the assembly points choose a default model: ``forklift_env/models.py`` (the registries)
and ``forklift_env/scene.py`` (the defaults of a scene's fields). Every other module of the
package, of ``planners/`` and of ``scripts/`` receives its models from a scene or asks the
registries by name.
"""

from __future__ import annotations

import ast
import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml

from forklift_env import SceneError, builtin_scene_names, load_scene
from forklift_env.asset_paths import asset_path
from forklift_env.cli import main as cli_main
from forklift_env.models import PALLETS, TRUCKS, pallet_model, truck_model
from forklift_env.pockets import PocketGeometry
from forklift_env.scene_planning import plan_scene
from forklift_env.world import urdf_joints
from planners.geometry import boxes_placed
from planners.pallet_grasps import synthesise_pallet_grasps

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


# --------------------------------------------------------------------------- shipped models

INCH = 0.0254


def test_pallet_dimensions_are_those_of_their_standards() -> None:
    """The outlines written out from the sources (docs/models.md), not read from models.py."""
    iso, gma = pallet_model("iso1200x1000"), pallet_model("gma48x40")
    assert (iso.length_m, iso.width_m, iso.height_m) == pytest.approx((1.200, 1.000, 0.162))
    assert (gma.length_m, gma.width_m) == pytest.approx((48 * INCH, 40 * INCH), abs=1e-3)
    assert gma.height_m == pytest.approx(2 * 0.625 * INCH + 3.5 * INCH, abs=1e-3)
    assert len([b for b in gma.boxes() if b.name.startswith("stringer")]) == 3
    assert len([b for b in gma.boxes() if b.name.startswith("deck")]) == 7
    assert len([b for b in gma.boxes() if b.name.startswith("bottom")]) == 5
    assert gma.entry_sides == ("short",)
    with pytest.raises(ValueError, match="no fork entry on its long sides"):
        gma.pocket_width_m("long")
    for pallet in PALLETS.values():
        pts = np.vstack([b.footprint() for b in pallet.boxes()])
        assert pts.min(axis=0) == pytest.approx([-0.5 * pallet.length_m, -0.5 * pallet.width_m])
        assert pts.max(axis=0) == pytest.approx([0.5 * pallet.length_m, 0.5 * pallet.width_m])
        assert max(b.z_max_m for b in pallet.boxes()) == pytest.approx(pallet.height_m)


def test_the_second_truck_turns_tighter_on_a_shorter_wheelbase() -> None:
    big, small = truck_model("cb2500"), truck_model("cb1500-3w")
    assert small.wheelbase_m < big.wheelbase_m and small.min_turn_radius_m < big.min_turn_radius_m
    assert small.rear_track_m < 0.25  # twin rear wheels in the middle: a three-wheel truck
    from forklift_env.frames import truck_rectangle

    rb, rs = truck_rectangle(big), truck_rectangle(small)
    assert rs[1] - rs[0] < rb[1] - rb[0] - 0.5  # over half a metre shorter, forks included
    joints = {j.name: j for j in urdf_joints(str(asset_path(small.urdf)))}
    assert joints["rear_left_steer"].upper == pytest.approx(math.atan(1.16 / 1.00), abs=1e-6)


def _approaches(pallet_name: str) -> set[int]:
    """Approach directions (truck yaw relative to the pallet, in quarter turns) of the grasps
    on a free-standing pallet of type ``pallet_name``."""
    truck, pallet = truck_model(), pallet_model(pallet_name)
    pose = (0.0, 0.0, 0.0)
    result = synthesise_pallet_grasps(
        lambda s: truck.parts(truck.insert_lift_m, s),
        boxes_placed(pallet.boxes(), pose),
        pose,
        spread_limits_m=(truck.spread_min_m, truck.spread_max_m),
        n_theta=16,
    )
    return {round(g.pose[2] / (0.5 * math.pi)) % 4 for g in result.grasps}


@pytest.mark.parametrize(
    ("pallet_name", "approaches"),
    [("epal1", {0, 1, 2, 3}), ("iso1200x1000", {0, 1, 2, 3}), ("gma48x40", {0, 2})],
)
def test_grasps_come_only_from_the_entry_faces(pallet_name: str, approaches: set[int]) -> None:
    assert _approaches(pallet_name) == approaches


def test_stringer_faces_are_not_pockets() -> None:
    truck, gma = truck_model(), pallet_model("gma48x40")
    pockets = PocketGeometry(truck, gma)
    spread = 2 * gma.pocket_centres_m("short")[1]
    end = (-0.5 * gma.length_m - truck.heel_x_m, 0.0, 0.0)  # heel on the open end
    assert pockets.in_pockets(end, truck.insert_lift_m, spread, (0.0, 0.0, 0.0))
    side = (0.0, -0.5 * gma.width_m - truck.heel_x_m, 0.5 * math.pi)  # heel on a stringer
    assert not pockets.in_pockets(side, truck.insert_lift_m, spread, (0.0, 0.0, 0.0))


# --------------------------------------------------------------------------- scene fields


def _thesis_with(**fields: Any) -> dict[str, Any]:
    raw = yaml.safe_load((ROOT / "forklift_env" / "scenes" / "thesis.yaml").read_text())
    raw["forklift"].pop("min_turn_radius")
    if "model" in fields:
        raw["forklift"]["model"] = fields["model"]
    if "type" in fields:
        for p in raw["pallets"]:
            p["type"] = fields["type"]
    return raw


def test_scene_fields_name_the_models() -> None:
    scene = load_scene(_thesis_with(model="cb1500-3w", type="gma48x40"))
    assert scene.forklift.model is truck_model("cb1500-3w")
    assert scene.forklift.min_turn_radius_m == truck_model("cb1500-3w").min_turn_radius_m
    assert {p.model.name for p in scene.pallets} == {"gma48x40"}
    default = load_scene(_thesis_with())
    assert default.forklift.model is truck_model() and default.task_pallet.model is pallet_model()


@pytest.mark.parametrize(
    ("fields", "message"),
    [
        ({"model": "reach"}, r"forklift\.model: unknown model 'reach'; known: cb2500, cb1500-3w"),
        ({"model": 3}, r"forklift\.model: unknown model 3"),
        ({"type": "epal9"}, r"pallets\[0\]\.type: unknown model 'epal9'; known: epal1, "),
        ({"type": ["epal1"]}, r"pallets\[0\]\.type: unknown model \['epal1'\]"),
    ],
)
def test_scene_fields_refuse_unknown_models(fields: dict[str, Any], message: str) -> None:
    with pytest.raises(SceneError, match=message):
        load_scene(_thesis_with(**fields))


def test_a_larger_pallet_type_can_make_a_layout_overlap() -> None:
    raw = _thesis_with()
    raw["pallets"][1]["pose"] = [-2.95, 1.0, 0.0]  # an EPAL 800 mm deep along y touches M1
    load_scene(raw)
    raw["pallets"][1]["type"] = "iso1200x1000"  # 1000 mm deep: it reaches into M1
    with pytest.raises(SceneError, match=r"pallets\[1\]\.pose: pallet 'B3' overlaps pallet 'M1'"):
        load_scene(raw)


@pytest.mark.parametrize("pallet_name", ["iso1200x1000", "gma48x40"])
def test_the_second_truck_plans_with_every_pallet_type(pallet_name: str) -> None:
    """The combinations the built-in scenes do not deliver (``three_wheel`` is the second
    truck with EPALs; ``iso_pallets`` and ``gma_pallets`` the first truck with the others)."""
    plan = plan_scene(load_scene(_thesis_with(model="cb1500-3w", type=pallet_name)))
    assert plan.found, plan.reason
    approach = {round((g.pose[2] - math.pi / 2) / (0.5 * math.pi)) % 4 for g in plan.grasps}
    assert approach <= ({0, 2} if pallet_name == "gma48x40" else {0, 1, 2, 3})


def test_models_command_lists_every_model(capsys: pytest.CaptureFixture[str]) -> None:
    assert cli_main(["models", "--json", "-"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert [t["name"] for t in data["trucks"]] == list(TRUCKS)
    assert [p["name"] for p in data["pallets"]] == ["epal1", "iso1200x1000", "gma48x40"]
    assert data["pallets"][2]["entry_sides"] == ["short"]
    assert cli_main(["models"]) == 0
    assert "cb1500-3w" in capsys.readouterr().out


# --------------------------------------------------------------------------- obstacle layout


def _with_obstacles(*obstacles: dict[str, Any]) -> dict[str, Any]:
    raw = _thesis_with()
    raw["obstacles"] = [
        {"kind": "wall", "start": [9.0, -9.0], "end": [9.0, 9.0], "thickness": 0.2},
        *obstacles,
    ]
    return raw


@pytest.mark.parametrize(
    "obstacle",
    [
        {"kind": "column", "center": [8.6, 0.0], "size": [0.6, 0.6]},  # touching the wall face
        {"kind": "wall", "start": [5.0, 9.0], "end": [9.0, 9.0], "thickness": 0.2},  # a corner
        {"kind": "wall", "start": [8.0, 3.0], "end": [10.0, 3.0], "thickness": 0.2},  # crossing
        {"kind": "box", "center": [8.0, 2.0], "size": [1.0, 1.0, 1.0], "yaw": 0.0},  # 1 cm apart
    ],
)
def test_obstacles_may_touch_and_walls_may_join(obstacle: dict[str, Any]) -> None:
    load_scene(_with_obstacles(obstacle))


@pytest.mark.parametrize(
    ("obstacles", "message"),
    [
        (
            [{"kind": "column", "center": [8.8, 0.0], "size": [0.6, 0.6]}],
            r"obstacles\[1\]: the column overlaps obstacles\[0\] \(wall\)",
        ),
        (
            [
                {"kind": "rack", "center": [4.0, -8.0], "size": [4.0, 1.1, 3.0]},
                {"kind": "box", "center": [2.1, -8.5], "size": [0.5, 0.5, 0.5]},  # an upright
            ],
            r"obstacles\[2\]: the box overlaps obstacles\[1\] \(rack\)",
        ),
    ],
)
def test_overlapping_obstacles_are_refused(obstacles: list[dict[str, Any]], message: str) -> None:
    with pytest.raises(SceneError, match=message):
        load_scene(_with_obstacles(*obstacles))


def test_built_in_and_random_scenes_still_load() -> None:
    for name in [*builtin_scene_names(), *(f"random:{seed}" for seed in range(40))]:
        load_scene(name)
