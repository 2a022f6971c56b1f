"""Build the URDFs and meshes in ``assets/`` from the dimensions in ``forklift_env.models``.

Outputs (paths relative to the assets folder), for every model in ``TRUCKS`` and
``PALLETS`` at the path its ``urdf`` names:

- ``pallet/<type>.obj``: each pallet as one watertight mesh (boolean union of its boxes;
  ``pallet/epal.obj`` for the EPAL, 20 boxes);
- ``pallet/<type>.urdf``: one link of the pallet's mass; visual = the mesh, collision = the
  boxes (the fork pockets stay open, which a convex hull of the mesh would close);
- ``forklift/<model>.urdf``: chassis, four wheels, two rear steering knuckles, the lifting
  carriage and two positioned forks, all boxes and cylinders
  (``forklift/forklift.urdf`` for the default truck);
- ``warehouse/{wall,column,rack,box}.obj``: reference meshes of the warehouse furniture.

Every mesh is checked watertight before it is written. The output is deterministic, so a
rebuild with unchanged dimensions leaves the files byte-identical.

Run from the repository root::

    python scripts/build_assets.py            # writes into assets/
    python scripts/build_assets.py --out DIR  # writes elsewhere
"""

from __future__ import annotations

import argparse
import math
import sys
import xml.etree.ElementTree as ET
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import trimesh

ROOT = Path(__file__).resolve().parent.parent
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from forklift_env.models import PALLETS, RACK, TRUCKS, ForkliftSpec, PalletModel  # noqa: E402
from planners.geometry import Box  # noqa: E402

#: Vertex coordinates closer than this (m) to a box face plane are snapped onto it, undoing
#: the single-precision rounding of the boolean engine.
SNAP_TOLERANCE_M = 1e-5

#: Reference warehouse furniture (m): the unit wall segment, the thesis's column, a 2.7 m
#: single-bay rack with three beam levels and a unit box.
WALL_SIZE_M = (1.0, 0.2, 3.0)
COLUMN_SIZE_M = (0.6, 0.6, 4.0)
RACK_SIZE_M = (2.7, 1.1, 4.5)
RACK_LEVELS = 3
BOX_SIZE_M = (1.0, 1.0, 1.0)
#: The rack decks of ``RackSpec`` rest on the beams along an edge only; the reference mesh
#: sinks each deck this far (m) into the beams so that the union is one manifold volume.
RACK_DECK_FUSE_M = 1e-4

#: Mass (kg) of each rear steering knuckle (kingpin housing); not in the truck data sheet.
KNUCKLE_MASS_KG = 10.0
KNUCKLE_RADIUS_M = 0.05
KNUCKLE_HEIGHT_M = 0.20
#: Drive/lift/positioner limits written into the URDF (N, N m); used only by dynamics.
WHEEL_EFFORT_NM = 4000.0
STEER_EFFORT_NM = 2000.0
LIFT_EFFORT_N = 40000.0
FORK_EFFORT_N = 5000.0

COLORS: dict[str, tuple[float, float, float, float]] = {
    "wood": (0.76, 0.60, 0.42, 1.0),
    "truck_yellow": (0.95, 0.70, 0.10, 1.0),
    "counterweight_grey": (0.30, 0.30, 0.32, 1.0),
    "guard_black": (0.12, 0.12, 0.12, 1.0),
    "mast_grey": (0.45, 0.47, 0.50, 1.0),
    "fork_steel": (0.25, 0.25, 0.28, 1.0),
    "tyre_black": (0.08, 0.08, 0.08, 1.0),
}


# --------------------------------------------------------------------------- meshes


def box_mesh(box: Box) -> trimesh.Trimesh:
    """A closed 12-triangle mesh of ``box`` (centre, size, yaw about z) in its own frame."""
    mesh = trimesh.creation.box(extents=box.size_m)
    transform = trimesh.transformations.rotation_matrix(box.yaw_rad, [0.0, 0.0, 1.0])
    transform[:3, 3] = box.center_m
    mesh.apply_transform(transform)
    return mesh


def union_mesh(boxes: Sequence[Box]) -> trimesh.Trimesh:
    """Watertight boolean union of ``boxes`` (manifold3d), vertices snapped to the box faces.

    Raises ``RuntimeError`` if the result is not a single watertight volume.
    """
    parts = [box_mesh(b) for b in boxes]
    merged = trimesh.boolean.union(parts, engine="manifold") if len(parts) > 1 else parts[0]
    if all(abs(math.remainder(b.yaw_rad, math.pi / 2)) < 1e-12 for b in boxes):
        vertices = np.array(merged.vertices, dtype=float)
        for axis in range(3):
            planes = np.unique(np.concatenate([p.bounds[:, axis] for p in parts]))
            nearest = planes[np.abs(vertices[:, axis, None] - planes[None, :]).argmin(axis=1)]
            close = np.abs(vertices[:, axis] - nearest) < SNAP_TOLERANCE_M
            vertices[close, axis] = nearest[close]
        merged = trimesh.Trimesh(vertices=vertices, faces=np.array(merged.faces), process=True)
    if not (merged.is_watertight and merged.is_volume):
        raise RuntimeError("the union of the boxes is not a watertight volume")
    if len(merged.split(only_watertight=False)) != 1:
        raise RuntimeError("the union of the boxes falls apart into several bodies")
    return merged


def obj_text(mesh: trimesh.Trimesh, comment: str) -> str:
    """Wavefront OBJ text of ``mesh`` (vertices in metres, 1-based triangle indices)."""
    lines = [f"# {line}" for line in comment.splitlines()]
    lines += [f"v {_num(x)} {_num(y)} {_num(z)}" for x, y, z in np.asarray(mesh.vertices)]
    lines += [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in np.asarray(mesh.faces)]
    return "\n".join(lines) + "\n"


def _num(value: float) -> str:
    """A float with up to 9 significant digits, no trailing zeros; below 1e-12 it is 0."""
    if abs(value) < 1e-12:
        return "0"
    text = f"{float(value):.9g}"
    return "0" if text in ("-0", "0") else text


# --------------------------------------------------------------------------- inertia


@dataclass(frozen=True)
class Inertial:
    """Mass (kg), centre of mass (m, link frame) and inertia tensor (kg m^2, about the COM,
    link axes)."""

    mass_kg: float
    com_m: tuple[float, float, float]
    tensor: np.ndarray


def box_inertia(mass_kg: float, size_m: Sequence[float]) -> np.ndarray:
    """(3, 3) inertia tensor (kg m^2) of a solid box about its centre, box axes."""
    x, y, z = size_m
    return mass_kg / 12.0 * np.diag([y * y + z * z, x * x + z * z, x * x + y * y])


def cylinder_inertia(mass_kg: float, radius_m: float, length_m: float, axis: int) -> np.ndarray:
    """(3, 3) inertia tensor (kg m^2) of a solid cylinder about its centre; ``axis`` 0/1/2."""
    across = mass_kg * (3 * radius_m**2 + length_m**2) / 12.0
    diag = np.full(3, across)
    diag[axis] = 0.5 * mass_kg * radius_m**2
    return np.diag(diag)


def combine(parts: Iterable[tuple[float, Sequence[float], np.ndarray]]) -> Inertial:
    """Combine (mass kg, centre m, tensor about own centre) parts by the parallel-axis rule."""
    items = list(parts)
    mass = sum(m for m, _, _ in items)
    com = np.sum([m * np.asarray(c, dtype=float) for m, c, _ in items], axis=0) / mass
    tensor = np.zeros((3, 3))
    for m, c, inertia in items:
        d = np.asarray(c, dtype=float) - com
        tensor += inertia + m * (np.dot(d, d) * np.eye(3) - np.outer(d, d))
    return Inertial(mass, (float(com[0]), float(com[1]), float(com[2])), tensor)


def boxes_inertial(boxes: Sequence[Box], mass_kg: float) -> Inertial:
    """Inertia of ``boxes`` (disjoint, axis-aligned) sharing ``mass_kg`` by volume."""
    volumes = np.array([float(np.prod(b.size_m)) for b in boxes])
    masses = mass_kg * volumes / volumes.sum()
    return combine(
        (m, b.center_m, box_inertia(m, b.size_m)) for m, b in zip(masses, boxes, strict=True)
    )


# --------------------------------------------------------------------------- URDF writing


def _vec(values: Iterable[float]) -> str:
    return " ".join(_num(v) for v in values)


def _sub(parent: ET.Element, tag: str, **attrs: str) -> ET.Element:
    return ET.SubElement(parent, tag, attrs)


def _add_inertial(link: ET.Element, inertial: Inertial) -> None:
    el = _sub(link, "inertial")
    _sub(el, "origin", xyz=_vec(inertial.com_m), rpy="0 0 0")
    _sub(el, "mass", value=_num(inertial.mass_kg))
    t = inertial.tensor
    _sub(
        el,
        "inertia",
        ixx=_num(t[0, 0]),
        ixy=_num(t[0, 1]),
        ixz=_num(t[0, 2]),
        iyy=_num(t[1, 1]),
        iyz=_num(t[1, 2]),
        izz=_num(t[2, 2]),
    )


def _add_box(link: ET.Element, box: Box, material: str | None) -> None:
    """A collision element of ``box`` and, unless ``material`` is None, a visual one."""
    kinds = ["collision"] if material is None else ["visual", "collision"]
    for kind in kinds:
        el = _sub(link, kind, name=box.name) if box.name else _sub(link, kind)
        _sub(el, "origin", xyz=_vec(box.center_m), rpy=f"0 0 {_num(box.yaw_rad)}")
        geometry = _sub(el, "geometry")
        _sub(geometry, "box", size=_vec(box.size_m))
        if kind == "visual" and material is not None:
            _sub(el, "material", name=material)


def _add_materials(robot: ET.Element, names: Iterable[str]) -> None:
    for name in names:
        material = _sub(robot, "material", name=name)
        _sub(material, "color", rgba=_vec(COLORS[name]))


def _urdf_text(robot: ET.Element, comment: str) -> str:
    ET.indent(robot, space="  ")
    body = ET.tostring(robot, encoding="unicode")
    return f'<?xml version="1.0"?>\n<!-- {comment} -->\n{body}\n'


def pallet_urdf(spec: PalletModel, mesh: trimesh.Trimesh, mesh_file: str) -> str:
    """URDF of the pallet: one link, inertia of the box union, visual mesh, box collisions."""
    density = spec.mass_kg / mesh.volume
    com = np.asarray(mesh.center_mass, dtype=float)
    inertial = Inertial(
        spec.mass_kg,
        (float(com[0]), float(com[1]), float(com[2])),
        np.asarray(mesh.moment_inertia, dtype=float) * density,
    )
    robot = ET.Element("robot", name="epal")
    _add_materials(robot, ["wood"])
    link = _sub(robot, "link", name="pallet")
    _add_inertial(link, inertial)
    visual = _sub(link, "visual", name="pallet")
    _sub(visual, "origin", xyz="0 0 0", rpy="0 0 0")
    geometry = _sub(visual, "geometry")
    _sub(geometry, "mesh", filename=mesh_file, scale="1 1 1")
    _sub(visual, "material", name="wood")
    for box in spec.boxes():
        _add_box(link, box, material=None)
    return _urdf_text(
        robot,
        f"{spec.title}; generated by scripts/build_assets.py",
    )


def _chassis_groups(spec: ForkliftSpec) -> list[tuple[list[Box], float, str]]:
    """The chassis boxes grouped as (boxes, mass kg, material)."""
    boxes = spec.chassis_boxes()
    counterweight = [b for b in boxes if b.name == "counterweight"]
    mast = [b for b in boxes if b.name.startswith("mast")]
    guard = [b for b in boxes if b.name.startswith("guard") or b.name == "seat"]
    body = [b for b in boxes if b.name in ("frame", "deck")]
    rest = counterweight + mast + guard + body
    if len(rest) != len(boxes):
        missing = sorted({b.name for b in boxes} - {b.name for b in rest})
        raise RuntimeError(f"chassis boxes without a mass group: {missing}")
    chassis_parts = body + guard
    return [
        (body, spec.chassis_mass_kg * _volume(body) / _volume(chassis_parts), "truck_yellow"),
        (guard, spec.chassis_mass_kg * _volume(guard) / _volume(chassis_parts), "guard_black"),
        (counterweight, spec.counterweight_mass_kg, "counterweight_grey"),
        (mast, spec.mast_mass_kg, "mast_grey"),
    ]


def _volume(boxes: Sequence[Box]) -> float:
    return float(sum(np.prod(b.size_m) for b in boxes))


def _add_wheel_link(
    robot: ET.Element, name: str, radius_m: float, width_m: float, mass_kg: float
) -> None:
    link = _sub(robot, "link", name=name)
    _add_inertial(
        link, Inertial(mass_kg, (0.0, 0.0, 0.0), cylinder_inertia(mass_kg, radius_m, width_m, 1))
    )
    for kind in ("visual", "collision"):
        el = _sub(link, kind, name="tyre")
        # a URDF cylinder runs along its z axis: turn it about x onto the axle (y)
        _sub(el, "origin", xyz="0 0 0", rpy=f"{_num(math.pi / 2)} 0 0")
        geometry = _sub(el, "geometry")
        _sub(geometry, "cylinder", radius=_num(radius_m), length=_num(width_m))
        if kind == "visual":
            _sub(el, "material", name="tyre_black")


def _add_joint(
    robot: ET.Element,
    name: str,
    kind: str,
    parent: str,
    child: str,
    xyz: Sequence[float],
    axis: Sequence[float],
    limit: tuple[float, float, float, float] | None = None,
) -> None:
    """A joint; ``limit`` = (lower, upper, effort, velocity) in m or rad, N or N m, m/s or
    rad/s (a continuous joint writes only effort and velocity)."""
    joint = _sub(robot, "joint", name=name, type=kind)
    _sub(joint, "parent", link=parent)
    _sub(joint, "child", link=child)
    _sub(joint, "origin", xyz=_vec(xyz), rpy="0 0 0")
    _sub(joint, "axis", xyz=_vec(axis))
    if limit is not None:
        lower, upper, effort, velocity = limit
        if kind == "continuous":
            _sub(joint, "limit", effort=_num(effort), velocity=_num(velocity))
        else:
            _sub(
                joint,
                "limit",
                lower=_num(lower),
                upper=_num(upper),
                effort=_num(effort),
                velocity=_num(velocity),
            )


def forklift_urdf(spec: ForkliftSpec) -> str:
    """URDF of the truck: base link ``chassis`` with its origin at the front-axle centre on the
    floor (x along the forks, z up), so the base link frame is the scene pose of the truck.

    Joints: ``front_{left,right}_wheel`` (continuous, y), ``rear_{left,right}_steer``
    (revolute, z, +-max_steer), ``rear_{left,right}_wheel`` (continuous, y), ``lift``
    (prismatic z, value = blade underside above the floor), ``fork_left`` / ``fork_right``
    (prismatic y, value = the fork centre's y offset; left positive, right negative).
    """
    robot = ET.Element("robot", name="forklift")
    _add_materials(
        robot,
        [
            "truck_yellow",
            "counterweight_grey",
            "guard_black",
            "mast_grey",
            "fork_steel",
            "tyre_black",
        ],
    )

    chassis = _sub(robot, "link", name="chassis")
    groups = _chassis_groups(spec)
    _add_inertial(
        chassis,
        combine(
            (m, b.center_m, box_inertia(m, b.size_m))
            for boxes, mass, _ in groups
            for m, b in zip(_masses(boxes, mass), boxes, strict=True)
        ),
    )
    for boxes, _, material in groups:
        for box in boxes:
            _add_box(chassis, box, material)

    top_speed = spec.max_speed_mps / spec.front_wheel_radius_m
    for name, x, y, radius, width in spec.wheels():
        if name.startswith("front"):
            _add_wheel_link(robot, f"{name}_wheel", radius, width, spec.wheel_mass_kg)
            _add_joint(
                robot,
                f"{name}_wheel",
                "continuous",
                "chassis",
                f"{name}_wheel",
                (x, y, radius),
                (0.0, 1.0, 0.0),
                (0.0, 0.0, WHEEL_EFFORT_NM, top_speed),
            )
            continue
        knuckle = _sub(robot, "link", name=f"{name}_knuckle")
        _add_inertial(
            knuckle,
            Inertial(
                KNUCKLE_MASS_KG,
                (0.0, 0.0, 0.0),
                cylinder_inertia(KNUCKLE_MASS_KG, KNUCKLE_RADIUS_M, KNUCKLE_HEIGHT_M, 2),
            ),
        )
        _add_joint(
            robot,
            f"{name}_steer",
            "revolute",
            "chassis",
            f"{name}_knuckle",
            (x, y, radius),
            (0.0, 0.0, 1.0),
            (-spec.max_steer_rad, spec.max_steer_rad, STEER_EFFORT_NM, spec.steer_rate_radps),
        )
        _add_wheel_link(robot, f"{name}_wheel", radius, width, spec.wheel_mass_kg)
        _add_joint(
            robot,
            f"{name}_wheel",
            "continuous",
            f"{name}_knuckle",
            f"{name}_wheel",
            (0.0, 0.0, 0.0),
            (0.0, 1.0, 0.0),
            (0.0, 0.0, WHEEL_EFFORT_NM, spec.max_speed_mps / radius),
        )

    carriage = _sub(robot, "link", name="carriage")
    carriage_boxes = spec.carriage_boxes()
    _add_inertial(carriage, boxes_inertial(carriage_boxes, spec.carriage_mass_kg))
    for box in carriage_boxes:
        _add_box(carriage, box, "mast_grey")
    _add_joint(
        robot,
        "lift",
        "prismatic",
        "chassis",
        "carriage",
        (0.0, 0.0, 0.0),
        (0.0, 0.0, 1.0),
        (spec.lift_min_m, spec.lift_max_m, LIFT_EFFORT_N, spec.lift_rate_mps),
    )

    half_min, half_max = 0.5 * spec.spread_min_m, 0.5 * spec.spread_max_m
    rate = 0.5 * spec.spread_rate_mps  # each fork moves half the spread rate
    for side, lower, upper in (
        ("left", half_min, half_max),
        ("right", -half_max, -half_min),
    ):
        fork = _sub(robot, "link", name=f"fork_{side}")
        fork_boxes = spec.fork_boxes()
        _add_inertial(fork, boxes_inertial(fork_boxes, spec.fork_mass_kg))
        for box in fork_boxes:
            _add_box(fork, box, "fork_steel")
        _add_joint(
            robot,
            f"fork_{side}",
            "prismatic",
            "carriage",
            f"fork_{side}",
            (0.0, 0.0, 0.0),
            (0.0, 1.0, 0.0),
            (lower, upper, FORK_EFFORT_N, rate),
        )
    return _urdf_text(
        robot,
        f"{spec.title}; generated by scripts/build_assets.py from forklift_env/models.py",
    )


def _masses(boxes: Sequence[Box], mass_kg: float) -> list[float]:
    volumes = np.array([float(np.prod(b.size_m)) for b in boxes])
    return [float(m) for m in mass_kg * volumes / volumes.sum()]


# --------------------------------------------------------------------------- main


def warehouse_meshes() -> dict[str, tuple[trimesh.Trimesh, str]]:
    """Reference meshes: name -> (mesh, comment). Each stands on z = 0, centred on x, y."""
    wall = Box((0.0, 0.0, 0.5 * WALL_SIZE_M[2]), WALL_SIZE_M, name="wall")
    column = Box((0.0, 0.0, 0.5 * COLUMN_SIZE_M[2]), COLUMN_SIZE_M, name="column")
    box = Box((0.0, 0.0, 0.5 * BOX_SIZE_M[2]), BOX_SIZE_M, name="box")
    rack = [_fused_deck(b) for b in RACK.boxes(*RACK_SIZE_M, RACK_LEVELS)]
    return {
        "wall": (union_mesh([wall]), "unit wall segment 1 x 0.2 x 3 m"),
        "column": (union_mesh([column]), "column 0.6 x 0.6 x 4 m"),
        "rack": (
            union_mesh(rack),
            f"pallet rack {RACK_SIZE_M[0]:g} x {RACK_SIZE_M[1]:g} x {RACK_SIZE_M[2]:g} m, "
            f"{RACK_LEVELS} beam levels",
        ),
        "box": (union_mesh([box]), "unit box 1 x 1 x 1 m"),
    }


def _fused_deck(box: Box) -> Box:
    """A rack deck thickened downwards by ``RACK_DECK_FUSE_M``; other parts unchanged."""
    if not box.name.startswith("deck"):
        return box
    x, y, z = box.center_m
    sx, sy, sz = box.size_m
    return Box(
        (x, y, z - 0.5 * RACK_DECK_FUSE_M), (sx, sy, sz + RACK_DECK_FUSE_M), box.yaw_rad, box.name
    )


def build(out: Path) -> list[Path]:
    """Write every asset under ``out``; returns the written paths."""
    written: list[Path] = []

    def write(relative: str, text: str) -> None:
        path = out / relative
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text, encoding="utf-8")
        written.append(path)

    for spec in PALLETS.values():
        boxes = spec.boxes()
        pallet = union_mesh(boxes)
        obj = Path(spec.urdf).with_suffix(".obj")
        write(obj.as_posix(), obj_text(pallet, f"{spec.title} (union of {len(boxes)} boxes)"))
        write(spec.urdf, pallet_urdf(spec, pallet, obj.name))
    for truck in TRUCKS.values():
        write(truck.urdf, forklift_urdf(truck))
    for name, (mesh, comment) in warehouse_meshes().items():
        write(f"warehouse/{name}.obj", obj_text(mesh, comment))
    return written


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=ROOT / "assets", help="assets folder")
    args = parser.parse_args(argv)
    for path in build(args.out):
        print(path)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
