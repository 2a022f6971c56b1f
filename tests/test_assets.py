"""The URDFs and meshes in assets/: they load cleanly, match EPAL and the truck, and are current.

The EPAL figures below are written out from the EPAL standard, not read
from ``forklift_env.models``, so that a wrong model fails here.
"""

from __future__ import annotations

import ctypes
import importlib.util
import math
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest
import trimesh
from shapely.geometry import Polygon

from forklift_env.asset_paths import asset_path, assets_dir
from forklift_env.models import FORKLIFT, PALLETS, TRUCKS
from forklift_env.world import urdf_joints

MM = 1e-3
TOL_M = 1e-3  # 1 mm

# EPAL (EUR 1), mm: 1200 x 800 x 144, boards 22 thick, blocks 78 high.
LENGTH, WIDTH, HEIGHT = 1200.0, 800.0, 144.0
BOARD, BLOCK_H = 22.0, 78.0
BLOCK_X = (-(600 - 72.5), 0.0, 600 - 72.5)  # block columns: 145 long, flush with the ends
ROW_Y = (-(400 - 50), 0.0, 400 - 50)  # block rows: outer 100 wide flush with the sides
ROW_W = (100.0, 145.0, 100.0)
# Top deck: wide boards flush with the sides and in the middle, narrow ones centred between.
DECK_Y = (-(400 - 72.5), -(255 + 72.5) / 2, 0.0, (255 + 72.5) / 2, 400 - 72.5)
DECK_W = (145.0, 100.0, 145.0, 100.0, 145.0)


def epal_boxes_mm() -> list[tuple[tuple[float, float, float], tuple[float, float, float]]]:
    """(centre, size) in mm of the 20 parts of an EPAL pallet, independent of models.py."""
    out = []
    for y, w in zip(ROW_Y, ROW_W, strict=True):  # bottom boards
        out.append(((0.0, y, BOARD / 2), (LENGTH, w, BOARD)))
    for x in BLOCK_X:  # blocks
        for y, w in zip(ROW_Y, ROW_W, strict=True):
            out.append(((x, y, BOARD + BLOCK_H / 2), (145.0, w, BLOCK_H)))
    for x in BLOCK_X:  # cross boards
        out.append(((x, 0.0, BOARD + BLOCK_H + BOARD / 2), (145.0, WIDTH, BOARD)))
    for y, w in zip(DECK_Y, DECK_W, strict=True):  # deck boards
        out.append(((0.0, y, 2 * BOARD + BLOCK_H + BOARD / 2), (LENGTH, w, BOARD)))
    return out


URDFS = [
    "pallet/epal.urdf",
    "pallet/iso1200x1000.urdf",
    "pallet/gma48x40.urdf",
    "forklift/forklift.urdf",
    "forklift/cb1500-3w.urdf",
]
MESHES = [
    "pallet/epal.obj",
    "pallet/iso1200x1000.obj",
    "pallet/gma48x40.obj",
    "warehouse/wall.obj",
    "warehouse/column.obj",
    "warehouse/rack.obj",
    "warehouse/box.obj",
]
FORKLIFT_JOINT_TYPES = {
    "front_left_wheel": "continuous",
    "front_right_wheel": "continuous",
    "rear_left_steer": "revolute",
    "rear_right_steer": "revolute",
    "rear_left_wheel": "continuous",
    "rear_right_wheel": "continuous",
    "lift": "prismatic",
    "fork_left": "prismatic",
    "fork_right": "prismatic",
}
WARNING_WORDS = ("warning", "error")


def _load_mesh(relative: str) -> trimesh.Trimesh:
    mesh = trimesh.load(str(asset_path(relative)), force="mesh", process=True)
    assert isinstance(mesh, trimesh.Trimesh)
    return mesh


def _pybullet_output(capfd: pytest.CaptureFixture[str], path: str) -> str:
    """Everything pybullet prints (fd-level stdout and stderr) while loading ``path``."""
    capfd.readouterr()
    urdf_joints(path)
    ctypes.CDLL(None).fflush(None)  # flush C stdio buffers into the captured descriptors
    captured = capfd.readouterr()
    return captured.out + captured.err


def _collisions(urdf: str) -> list[tuple[tuple[float, ...], tuple[float, ...]]]:
    root = ET.parse(asset_path(urdf)).getroot()
    out = []
    for c in root.iter("collision"):
        origin = c.find("origin")
        box = c.find("geometry/box")
        assert origin is not None and box is not None
        xyz = tuple(float(v) for v in origin.get("xyz", "0 0 0").split())
        size = tuple(float(v) for v in box.get("size", "").split())
        out.append((xyz, size))
    return out


def _geometry(element: ET.Element) -> tuple[object, ...]:
    """The origin and the shape of a visual or collision element."""
    origin = element.find("origin")
    geometry = element.find("geometry")
    shapes = [] if geometry is None else list(geometry)
    return (
        None if origin is None else sorted(origin.attrib.items()),
        [(shape.tag, sorted(shape.attrib.items())) for shape in shapes],
    )


# --------------------------------------------------------------------------- loading


@pytest.mark.parametrize("urdf", URDFS)
def test_urdf_loads_without_warnings(urdf: str, capfd: pytest.CaptureFixture[str]) -> None:
    text = _pybullet_output(capfd, str(asset_path(urdf))).lower()
    for word in WARNING_WORDS:
        assert word not in text, f"pybullet printed {word!r} loading {urdf}:\n{text}"


def test_warning_capture_sees_pybullet_warnings(
    tmp_path: Path, capfd: pytest.CaptureFixture[str]
) -> None:
    """The check above would catch a URDF pybullet complains about (a link without mass)."""
    bad = tmp_path / "no_inertia.urdf"
    bad.write_text(
        '<robot name="r"><link name="a"><visual><geometry><box size="1 1 1"/></geometry></visual></link></robot>'
    )
    assert "warning" in _pybullet_output(capfd, str(bad)).lower()


def test_forklift_joints_names_types_and_limits() -> None:
    joints = {j.name: j for j in urdf_joints(str(asset_path("forklift/forklift.urdf")))}
    assert set(joints) == set(FORKLIFT_JOINT_TYPES)
    urdf_types = {
        j.get("name"): j.get("type")
        for j in ET.parse(asset_path("forklift/forklift.urdf")).getroot().iter("joint")
    }
    for name, kind in FORKLIFT_JOINT_TYPES.items():
        assert urdf_types[name] == kind
        assert joints[name].kind == kind
        if kind == "continuous":
            assert joints[name].lower is None
            continue
        lower, upper = joints[name].lower, joints[name].upper
        assert lower is not None and upper is not None and lower < upper
    steer = math.atan(1.40 / 1.71)  # wheelbase over the thesis's turning radius
    assert joints["rear_left_steer"].lower == pytest.approx(-steer, abs=1e-6)
    assert joints["rear_right_steer"].upper == pytest.approx(steer, abs=1e-6)
    assert (joints["lift"].lower, joints["lift"].upper) == pytest.approx((0.0, 1.8))
    assert (joints["fork_left"].lower, joints["fork_left"].upper) == pytest.approx((0.15, 0.35))
    assert (joints["fork_right"].lower, joints["fork_right"].upper) == pytest.approx((-0.35, -0.15))
    assert joints["lift"].axis == pytest.approx((0.0, 0.0, 1.0))
    assert joints["fork_left"].axis == pytest.approx((0.0, 1.0, 0.0))
    assert joints["front_left_wheel"].axis == pytest.approx((0.0, 1.0, 0.0))
    assert joints["rear_left_steer"].axis == pytest.approx((0.0, 0.0, 1.0))


def test_forklift_links_collide_as_they_look_and_weigh_as_specified() -> None:
    root = ET.parse(asset_path("forklift/forklift.urdf")).getroot()
    total = 0.0
    for link in root.iter("link"):
        mass = link.find("inertial/mass")
        assert mass is not None, f"link {link.get('name')} has no mass"
        total += float(mass.get("value", "nan"))
        inertia = link.find("inertial/inertia")
        assert inertia is not None
        tensor = np.array(
            [
                [float(inertia.get(a, "nan")) for a in row]
                for row in (("ixx", "ixy", "ixz"), ("ixy", "iyy", "iyz"), ("ixz", "iyz", "izz"))
            ]
        )
        assert np.all(np.linalg.eigvalsh(tensor) > 0.0), link.get("name")
        visuals = [_geometry(v) for v in link.iter("visual")]
        collisions = [_geometry(c) for c in link.iter("collision")]
        assert visuals == collisions, f"link {link.get('name')}: collision != visual geometry"
    f = FORKLIFT
    expected = (
        f.chassis_mass_kg
        + f.counterweight_mass_kg
        + f.mast_mass_kg
        + 4 * f.wheel_mass_kg
        + f.carriage_mass_kg
        + 2 * f.fork_mass_kg
    )
    assert expected < total < expected + 50.0  # plus the two steering knuckles


# --------------------------------------------------------------------------- EPAL


def test_pallet_urdf_collision_boxes_are_the_epal_parts() -> None:
    got = sorted(
        (tuple(np.round(np.array(c) / MM, 3)), tuple(np.round(np.array(s) / MM, 3)))
        for c, s in _collisions("pallet/epal.urdf")
    )
    want = sorted(epal_boxes_mm())
    assert len(got) == 20
    for (gc, gs), (wc, ws) in zip(got, want, strict=True):
        assert gc == pytest.approx(wc, abs=1.0) and gs == pytest.approx(ws, abs=1.0)


def test_pallet_urdf_mass_and_centre_of_mass() -> None:
    root = ET.parse(asset_path("pallet/epal.urdf")).getroot()
    links = list(root.iter("link"))
    assert len(links) == 1
    mass = links[0].find("inertial/mass")
    origin = links[0].find("inertial/origin")
    assert mass is not None and origin is not None
    assert float(mass.get("value", "nan")) == pytest.approx(25.0)
    volumes = [s[0] * s[1] * s[2] for _, s in epal_boxes_mm()]
    z_com = sum(v * c[2] for v, (c, _) in zip(volumes, epal_boxes_mm(), strict=True)) / sum(volumes)
    com = [float(v) for v in origin.get("xyz", "").split()]
    assert com == pytest.approx([0.0, 0.0, z_com * MM], abs=1e-6)


def test_pallet_mesh_bounds_and_volume() -> None:
    mesh = _load_mesh("pallet/epal.obj")
    assert mesh.is_watertight and mesh.is_volume
    extents = mesh.bounds[1] - mesh.bounds[0]
    assert extents == pytest.approx([LENGTH * MM, WIDTH * MM, HEIGHT * MM], abs=TOL_M)
    assert mesh.bounds[0] == pytest.approx([-0.6, -0.4, 0.0], abs=TOL_M)
    volume = sum(s[0] * s[1] * s[2] for _, s in epal_boxes_mm()) * MM**3
    assert mesh.volume == pytest.approx(volume, rel=1e-6)


def _section_rectangles(mesh: trimesh.Trimesh, z_m: float) -> list[tuple[float, ...]]:
    """(centre x, centre y, size x, size y) in mm of the rectangles cut at height ``z_m``."""
    section = mesh.section(plane_origin=[0.0, 0.0, z_m], plane_normal=[0.0, 0.0, 1.0])
    assert section is not None
    drop = np.eye(4)
    drop[2, 3] = -z_m  # onto the plane z = 0 keeping the world's x and y axes
    planar, _ = section.to_2D(to_2D=drop)
    out = []
    for loop in planar.discrete:  # closed outlines, (n, 2) each; the rectangles have no holes
        polygon = Polygon(loop)
        x0, y0, x1, y1 = polygon.bounds
        assert polygon.area == pytest.approx((x1 - x0) * (y1 - y0), rel=1e-6), "not a rectangle"
        out.append(
            (
                round((x0 + x1) / 2 / MM, 2),
                round((y0 + y1) / 2 / MM, 2),
                (x1 - x0) / MM,
                (y1 - y0) / MM,
            )
        )
    return sorted(out)


@pytest.mark.parametrize(
    ("z_mm", "expected"),
    [
        (11.0, [(0.0, y, LENGTH, w) for y, w in zip(ROW_Y, ROW_W, strict=True)]),
        (60.0, [(x, y, 145.0, w) for x in BLOCK_X for y, w in zip(ROW_Y, ROW_W, strict=True)]),
        (111.0, [(x, 0.0, 145.0, WIDTH) for x in BLOCK_X]),
        (133.0, [(0.0, y, LENGTH, w) for y, w in zip(DECK_Y, DECK_W, strict=True)]),
    ],
    ids=["bottom_boards", "blocks", "cross_boards", "deck"],
)
def test_pallet_mesh_cross_sections(z_mm: float, expected: list[tuple[float, ...]]) -> None:
    got = _section_rectangles(_load_mesh("pallet/epal.obj"), z_mm * MM)
    assert len(got) == len(expected)
    for g, e in zip(got, sorted(expected), strict=True):
        assert g == pytest.approx(e, abs=1.0)


# --------------------------------------------------------------------------- meshes


@pytest.mark.parametrize("relative", MESHES)
def test_meshes_are_watertight_single_bodies(relative: str) -> None:
    mesh = _load_mesh(relative)
    assert mesh.is_watertight and mesh.is_volume
    assert len(mesh.split(only_watertight=False)) == 1
    assert mesh.bounds[0][2] == pytest.approx(0.0, abs=1e-9)  # stands on the floor


@pytest.mark.parametrize(
    ("relative", "size_m"),
    [
        ("warehouse/wall.obj", (1.0, 0.2, 3.0)),
        ("warehouse/column.obj", (0.6, 0.6, 4.0)),
        ("warehouse/rack.obj", (2.7, 1.1, 4.5)),
        ("warehouse/box.obj", (1.0, 1.0, 1.0)),
    ],
)
def test_warehouse_mesh_sizes(relative: str, size_m: tuple[float, float, float]) -> None:
    mesh = _load_mesh(relative)
    assert mesh.bounds[1] - mesh.bounds[0] == pytest.approx(size_m, abs=TOL_M)
    assert (mesh.bounds[0] + mesh.bounds[1])[:2] == pytest.approx((0.0, 0.0), abs=TOL_M)


def test_assets_are_current(tmp_path: Path) -> None:
    """Rebuilding from models.py reproduces the committed files byte for byte."""
    script = Path(__file__).resolve().parent.parent / "scripts" / "build_assets.py"
    spec = importlib.util.spec_from_file_location("build_assets", script)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # dataclasses look their module up while being defined
    try:
        spec.loader.exec_module(module)
    finally:
        del sys.modules[spec.name]
    written = module.build(tmp_path)
    assert len(written) == 2 * len(PALLETS) + len(TRUCKS) + 4  # and four warehouse meshes
    for path in written:
        relative = path.relative_to(tmp_path)
        committed = assets_dir() / relative
        assert committed.read_bytes() == path.read_bytes(), (
            f"assets/{relative} is stale: run scripts/build_assets.py"
        )
