"""The scene format: YAML files, built-in scene names and seeded random warehouses.

A scene is loaded into frozen value objects and validated field by field. Every error is a
``SceneError`` (a ``ValueError``) whose message starts with the offending field, e.g.
``pallets[0].pose: expected [x, y, yaw], got 2 numbers``. Units are metres and radians;
poses are ``(x, y, yaw)``.
"""

from __future__ import annotations

import functools
import math
import numbers
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from forklift_env.limits import (
    MAX_ABS_NUMBER,
    MAX_MESH_FACES,
    MAX_MESH_FILE_BYTES,
    MAX_MESH_VERTICES,
    MAX_NAME_CHARS,
    MAX_OBSTACLES,
    MAX_PALLETS,
    MAX_PLANNING_BYTES,
    MAX_SCENE_BOXES,
    planning_bytes,
    show,
)
from forklift_env.models import (
    EPAL,
    FORKLIFT,
    PALLETS,
    RACK,
    TRUCKS,
    ForkliftSpec,
    PalletModel,
)
from forklift_env.scene_file import InputError, check_path, parse_yaml, read_bytes, read_text
from planners.geometry import Box, Mesh, Solid, boxes_placed
from planners.poses import Pose

#: Largest floor raster accepted, in cells, at the scene's resolution (a 16384 x 16384 grid).
MAX_RASTER_CELLS = 16384 * 16384
#: Most boxes one obstacle may have (a rack has two uprights per bay end, two beams per
#: level and a deck between levels): what one static body of the simulator holds.
MAX_OBSTACLE_BOXES = 2048
#: Overlap area (m^2) below which two footprints are considered touching, not overlapping.
OVERLAP_TOLERANCE_M2 = 1e-6
DEFAULT_RESOLUTION_M = 0.1
#: Finest raster accepted (m per cell); the planning memory estimate bounds it further.
MIN_RESOLUTION_M = 0.001
#: Largest magnitude of an angle (rad): any finite angle is wrapped to (-pi, pi].
MAX_ABS_ANGLE = 1e300
#: Smallest side, thickness or height of an obstacle (m).
MIN_SIZE_M = 0.001
#: Coarsest raster accepted (m per cell): a coarser grid does not resolve the truck (its
#: 0.1 m forks, a 1.1 m body) well enough to plan with.
MAX_RESOLUTION_M = 0.25
#: Range of the minimum turning radius of the front-axle centre (m) the truck can follow:
#: below it the rear wheels would steer past 80 degrees, above it a curve is a straight line.
TURN_RADIUS_RANGE_M = (0.5, 20.0)
DEFAULT_TOLERANCE_POSITION_M = 0.10
DEFAULT_TOLERANCE_YAW_RAD = math.radians(5.0)


class SceneError(ValueError):
    """An invalid scene: the message names the field and says what is wrong."""


# --------------------------------------------------------------------------- value objects


@dataclass(frozen=True)
class ForkliftStart:
    """Where the truck starts: ``pose`` of the front-axle centre, forks along yaw;
    ``model`` is the truck (``forklift_env.models``)."""

    pose: Pose
    min_turn_radius_m: float = FORKLIFT.min_turn_radius_m
    model: ForkliftSpec = FORKLIFT


@dataclass(frozen=True)
class Pallet:
    """A pallet of type ``model``: ``pose`` of the footprint centre, yaw along its length
    (for an EPAL the 1200 mm side)."""

    id: str
    pose: Pose
    movable: bool = True
    model: PalletModel = EPAL

    def boxes(self) -> list[Box]:
        return boxes_placed(self.model.boxes(), self.pose)


@dataclass(frozen=True)
class Wall:
    start: tuple[float, float]
    end: tuple[float, float]
    thickness_m: float = 0.2
    height_m: float = 3.0
    kind: str = field(default="wall", init=False)

    def boxes(self) -> list[Box]:
        (x0, y0), (x1, y1) = self.start, self.end
        length = math.hypot(x1 - x0, y1 - y0)
        yaw = math.atan2(y1 - y0, x1 - x0)
        return [
            Box(
                (0.5 * (x0 + x1), 0.5 * (y0 + y1), 0.5 * self.height_m),
                (length + self.thickness_m, self.thickness_m, self.height_m),
                yaw,
                name="wall",
            )
        ]


@dataclass(frozen=True)
class Column:
    center: tuple[float, float]
    size: tuple[float, float]
    height_m: float = 4.0
    kind: str = field(default="column", init=False)

    def boxes(self) -> list[Box]:
        c = self.center
        return [Box((c[0], c[1], 0.5 * self.height_m), (*self.size, self.height_m), name="column")]


@dataclass(frozen=True)
class BoxObstacle:
    center: tuple[float, float]
    size: tuple[float, float, float]
    yaw: float = 0.0
    kind: str = field(default="box", init=False)

    def boxes(self) -> list[Box]:
        c = self.center
        return [Box((c[0], c[1], 0.5 * self.size[2]), self.size, self.yaw, name="box")]


@dataclass(frozen=True)
class Rack:
    center: tuple[float, float]
    size: tuple[float, float, float]  # length, depth, height
    yaw: float = 0.0
    levels: int = 3
    kind: str = field(default="rack", init=False)

    def boxes(self) -> list[Box]:
        local = RACK.boxes(*self.size, self.levels)
        return boxes_placed(local, (self.center[0], self.center[1], self.yaw))


@dataclass(frozen=True)
class MeshObstacle:
    """A triangle mesh from a file (any format trimesh reads), placed on the floor."""

    file: Path
    pose: Pose = (0.0, 0.0, 0.0)
    scale: float = 1.0
    kind: str = field(default="mesh", init=False)

    def mesh(self) -> Mesh:
        return _load_mesh(self.file, self.pose, self.scale)

    def boxes(self) -> list[Box]:
        return []


Obstacle = Wall | Column | BoxObstacle | Rack | MeshObstacle


@dataclass(frozen=True)
class Task:
    """Deliver pallet ``pallet`` to the pallet pose ``goal`` (yaw and yaw + pi are equal)."""

    pallet: str
    goal: Pose
    tolerance_position_m: float = DEFAULT_TOLERANCE_POSITION_M
    tolerance_yaw_rad: float = DEFAULT_TOLERANCE_YAW_RAD


@dataclass(frozen=True)
class Scene:
    """A validated scene. ``bounds`` = (xmin, ymin, xmax, ymax) of the floor in metres."""

    name: str
    bounds: tuple[float, float, float, float]
    resolution_m: float
    forklift: ForkliftStart
    pallets: tuple[Pallet, ...]
    obstacles: tuple[Obstacle, ...]
    task: Task
    source: str = ""

    def pallet(self, pallet_id: str) -> Pallet:
        for p in self.pallets:
            if p.id == pallet_id:
                return p
        raise KeyError(pallet_id)

    @property
    def task_pallet(self) -> Pallet:
        return self.pallet(self.task.pallet)

    def obstacle_solids(self) -> list[Solid]:
        """Every fixed solid: obstacles and the pallets that are not movable."""
        solids: list[Solid] = []
        for o in self.obstacles:
            if isinstance(o, MeshObstacle):
                solids.append(o.mesh())
            else:
                solids.extend(o.boxes())
        for p in self.pallets:
            if not p.movable:
                solids.extend(p.boxes())
        return solids

    def with_task_pallet_at(self, pose: Pose) -> Scene:
        """The same scene with the task pallet moved to ``pose``."""
        pallets = tuple(
            replace(p, pose=(float(pose[0]), float(pose[1]), float(pose[2])))
            if p.id == self.task.pallet
            else p
            for p in self.pallets
        )
        return replace(self, pallets=pallets)


# --------------------------------------------------------------------------- loading


def load_scene(source: str | Path | Mapping[str, Any]) -> Scene:
    """Load and validate a scene.

    ``source`` is a path to a YAML file, a built-in name (``thesis``, ``aisles``,
    ``loading``; see ``builtin_scene_names()``), ``random:<seed>``, or an already parsed
    mapping. Raises ``SceneError`` naming the field on any invalid input.
    """
    if isinstance(source, Mapping):
        return parse_scene(source, base_dir=Path.cwd(), source="<mapping>")
    text = str(source)
    if not text.strip():
        raise SceneError("scene: empty scene name; give a file, a built-in name or random:<seed>")
    if text.startswith("random:"):
        from forklift_env.random_scene import random_scene

        seed_text = text[len("random:") :]
        try:
            seed = int(seed_text)
        except ValueError:
            raise SceneError(
                f"scene: random seed must be an integer, got {show(seed_text)}"
            ) from None
        if seed < 0:
            raise SceneError(f"scene: random seed must be >= 0, got {seed}")
        return parse_scene(random_scene(seed), base_dir=Path.cwd(), source=text)
    try:
        check_path(text, "scene")
    except InputError as exc:
        raise SceneError(str(exc)) from None
    path = Path(text)
    if not path.suffix and text in builtin_scene_names():
        path = Path(str(_scenes_dir() / f"{text}.yaml"))
    elif not path.suffix and not os.path.lexists(text):
        names = ", ".join(builtin_scene_names())
        raise SceneError(
            f"scene: {show(text)} is neither a file nor a built-in scene "
            f"(built-in: {names}; or random:<seed>)"
        )
    try:
        raw = parse_yaml(read_text(path, "scene", noun="file"), "scene", show(text))
    except InputError as exc:
        raise SceneError(str(exc)) from None
    if not isinstance(raw, Mapping):
        raise SceneError(f"scene: {show(text)} must hold a mapping, got {type(raw).__name__}")
    return parse_scene(raw, base_dir=path.parent, source=str(path))


def builtin_scene_names() -> list[str]:
    return sorted(
        p.name[: -len(".yaml")] for p in _scenes_dir().iterdir() if p.name.endswith(".yaml")
    )


def _scenes_dir() -> Any:
    return resources.files("forklift_env") / "scenes"


# --------------------------------------------------------------------------- parsing


_TOP_KEYS = {"name", "bounds", "resolution", "forklift", "pallets", "obstacles", "task"}
_OBSTACLE_KEYS = {
    "wall": ({"start", "end"}, {"thickness", "height"}),
    "column": ({"center", "size"}, {"height"}),
    "box": ({"center", "size"}, {"yaw"}),
    "rack": ({"center", "size"}, {"yaw", "levels"}),
    "mesh": ({"file"}, {"pose", "scale"}),
}


def parse_scene(raw: Mapping[str, Any], base_dir: Path, source: str = "") -> Scene:
    """Validate a parsed YAML mapping into a ``Scene`` (see ``load_scene``)."""
    _check_keys(
        raw, "scene", required={"bounds", "forklift", "pallets", "task"}, optional=_TOP_KEYS
    )
    name = _text(raw.get("name", Path(source).stem if source else "scene"), "name")
    bounds = _numbers(raw["bounds"], "bounds", 4)
    if bounds[2] <= bounds[0] or bounds[3] <= bounds[1]:
        raise SceneError(
            f"bounds: expected [xmin, ymin, xmax, ymax] with xmin < xmax and ymin < ymax, got {list(bounds)}"
        )
    resolution = _positive(raw.get("resolution", DEFAULT_RESOLUTION_M), "resolution")
    if resolution < MIN_RESOLUTION_M:
        raise SceneError(
            f"resolution: {resolution:g} m per cell is finer than the {MIN_RESOLUTION_M:g} m "
            "accepted"
        )
    if resolution > MAX_RESOLUTION_M:
        raise SceneError(
            f"resolution: {resolution:g} m per cell does not resolve the forklift; "
            f"use at most {MAX_RESOLUTION_M:g} m"
        )
    cells = math.ceil((bounds[2] - bounds[0]) / resolution) * math.ceil(
        (bounds[3] - bounds[1]) / resolution
    )
    if cells > MAX_RASTER_CELLS:
        raise SceneError(
            f"bounds: a {bounds[2] - bounds[0]:g} x {bounds[3] - bounds[1]:g} m floor at "
            f"resolution {resolution:g} m needs {cells:.3g} raster cells, more than the "
            f"{MAX_RASTER_CELLS:.3g} allowed; use a smaller floor or a coarser resolution"
        )
    if planning_bytes(cells) > MAX_PLANNING_BYTES:
        raise SceneError(
            f"resolution: planning a {bounds[2] - bounds[0]:g} x {bounds[3] - bounds[1]:g} m "
            f"floor at {resolution:g} m per cell ({cells:.3g} cells) needs about "
            f"{planning_bytes(cells) / 1e9:.1f} GB, more than the "
            f"{MAX_PLANNING_BYTES / 1e9:g} GB accepted; use a coarser resolution"
        )

    fk_raw = raw["forklift"]
    _check_keys(
        fk_raw, "forklift", required={"pose"}, optional={"pose", "min_turn_radius", "model"}
    )
    truck = TRUCKS[_model_name(fk_raw.get("model", FORKLIFT.name), "forklift.model", TRUCKS)]
    radius = _positive(
        fk_raw.get("min_turn_radius", truck.min_turn_radius_m), "forklift.min_turn_radius"
    )
    if not TURN_RADIUS_RANGE_M[0] <= radius <= TURN_RADIUS_RANGE_M[1]:
        raise SceneError(
            f"forklift.min_turn_radius: {radius:g} m is outside the range the truck can "
            f"follow, {TURN_RADIUS_RANGE_M[0]:g} to {TURN_RADIUS_RANGE_M[1]:g} m"
        )
    forklift = ForkliftStart(_pose(fk_raw["pose"], "forklift.pose"), radius, truck)

    pallets_raw = _list(raw["pallets"], "pallets", MAX_PALLETS)
    if not pallets_raw:
        raise SceneError("pallets: expected a non-empty list of pallets")
    pallets: list[Pallet] = []
    for i, p in enumerate(pallets_raw):
        where = f"pallets[{i}]"
        _check_keys(p, where, required={"id", "pose"}, optional={"id", "pose", "movable", "type"})
        pid = p["id"]
        if isinstance(pid, int) and not isinstance(pid, bool) and abs(pid) < 10**MAX_NAME_CHARS:
            pid = str(pid)
        pid = _text(pid, f"{where}.id")
        if any(q.id == str(pid) for q in pallets):
            raise SceneError(f"{where}.id: duplicate pallet id {show(str(pid))}")
        movable = p.get("movable", True)
        if not isinstance(movable, bool):
            raise SceneError(f"{where}.movable: expected true or false, got {show(movable)}")
        model = PALLETS[_model_name(p.get("type", EPAL.name), f"{where}.type", PALLETS)]
        pallets.append(Pallet(str(pid), _pose(p["pose"], f"{where}.pose"), movable, model))

    obstacles_raw = _list(raw.get("obstacles"), "obstacles", MAX_OBSTACLES)
    obstacles = []
    boxes = 0
    for i, o in enumerate(obstacles_raw):
        obstacles.append(_obstacle(o, f"obstacles[{i}]", base_dir))
        boxes += len(obstacles[-1].boxes())
        if boxes > MAX_SCENE_BOXES:
            raise SceneError(
                f"obstacles[{i}]: the obstacles up to here have {boxes} boxes, more than the "
                f"{MAX_SCENE_BOXES} accepted in one scene"
            )

    task_raw = raw["task"]
    _check_keys(
        task_raw, "task", required={"pallet", "goal"}, optional={"pallet", "goal", "tolerance"}
    )
    task_pallet = task_raw["pallet"]
    if isinstance(task_pallet, int) and not isinstance(task_pallet, bool):
        if abs(task_pallet) < 10**MAX_NAME_CHARS:
            task_pallet = str(task_pallet)
    task_pallet = _text(task_pallet, "task.pallet")
    match = [p for p in pallets if p.id == task_pallet]
    if not match:
        ids = ", ".join(p.id for p in pallets)
        raise SceneError(f"task.pallet: no pallet with id {show(task_pallet)} (pallets: {ids})")
    if not match[0].movable:
        raise SceneError(f"task.pallet: pallet {show(task_pallet)} is not movable")
    tol_pos, tol_yaw = DEFAULT_TOLERANCE_POSITION_M, DEFAULT_TOLERANCE_YAW_RAD
    if "tolerance" in task_raw:
        tol = task_raw["tolerance"]
        _check_keys(tol, "task.tolerance", required=set(), optional={"position", "yaw"})
        tol_pos = _positive(tol.get("position", tol_pos), "task.tolerance.position")
        tol_yaw = _positive(tol.get("yaw", tol_yaw), "task.tolerance.yaw")
    task = Task(task_pallet, _pose(task_raw["goal"], "task.goal"), tol_pos, tol_yaw)

    scene = Scene(
        name=name,
        bounds=(bounds[0], bounds[1], bounds[2], bounds[3]),
        resolution_m=resolution,
        forklift=forklift,
        pallets=tuple(pallets),
        obstacles=tuple(obstacles),
        task=task,
        source=source,
    )
    check_layout(scene)
    return scene


def _obstacle(o: Any, where: str, base_dir: Path) -> Obstacle:
    if not isinstance(o, Mapping):
        raise SceneError(f"{where}: expected a mapping with a 'kind', got {type(o).__name__}")
    kind = o.get("kind")
    if not isinstance(kind, str) or kind not in _OBSTACLE_KEYS:
        raise SceneError(
            f"{where}.kind: expected one of {sorted(_OBSTACLE_KEYS)}, got {show(kind)}"
        )
    required, optional = _OBSTACLE_KEYS[kind]
    _check_keys(o, where, required=required | {"kind"}, optional=required | optional | {"kind"})
    if kind == "wall":
        start = _numbers(o["start"], f"{where}.start", 2)
        end = _numbers(o["end"], f"{where}.end", 2)
        if math.hypot(end[0] - start[0], end[1] - start[1]) <= 0.0:
            raise SceneError(f"{where}.end: a wall needs start != end")
        return Wall(
            (start[0], start[1]),
            (end[0], end[1]),
            _size(o.get("thickness", 0.2), f"{where}.thickness"),
            _size(o.get("height", 3.0), f"{where}.height"),
        )
    if kind == "column":
        c = _numbers(o["center"], f"{where}.center", 2)
        s = _sizes(o["size"], f"{where}.size", 2)
        return Column((c[0], c[1]), (s[0], s[1]), _size(o.get("height", 4.0), f"{where}.height"))
    if kind == "box":
        c = _numbers(o["center"], f"{where}.center", 2)
        s = _sizes(o["size"], f"{where}.size", 3)
        return BoxObstacle(
            (c[0], c[1]),
            (s[0], s[1], s[2]),
            _yaw(_number(o.get("yaw", 0.0), f"{where}.yaw", MAX_ABS_ANGLE)),
        )
    if kind == "rack":
        c = _numbers(o["center"], f"{where}.center", 2)
        s = _sizes(o["size"], f"{where}.size", 3)
        levels = o.get("levels", 3)
        if not isinstance(levels, int) or isinstance(levels, bool) or not 1 <= levels <= 20:
            raise SceneError(
                f"{where}.levels: expected an integer from 1 to 20, got {show(levels)}"
            )
        if s[0] < 2 * RACK.upright_m or s[1] < 2 * RACK.upright_m:
            raise SceneError(
                f"{where}.size: a rack must be at least {2 * RACK.upright_m:g} m long and deep"
            )
        bays = max(1, math.ceil((s[0] - RACK.upright_m) / RACK.max_bay_m))
        parts = 2 * (bays + 1) + 3 * levels - 1
        if parts > MAX_OBSTACLE_BOXES:
            raise SceneError(
                f"{where}.size: a {s[0]:g} m rack with {levels} levels has {parts} parts, "
                f"more than the {MAX_OBSTACLE_BOXES} one obstacle may have; split it into "
                "several racks"
            )
        return Rack(
            (c[0], c[1]),
            (s[0], s[1], s[2]),
            _yaw(_number(o.get("yaw", 0.0), f"{where}.yaw", MAX_ABS_ANGLE)),
            levels,
        )
    # mesh
    file = o["file"]
    if not isinstance(file, str) or not file:
        raise SceneError(f"{where}.file: expected a path string, got {show(file)}")
    try:
        check_path(file, f"{where}.file")
    except InputError as exc:
        raise SceneError(str(exc)) from None
    path = Path(file)
    if not path.is_absolute():
        path = Path(os.path.abspath(base_dir / path))
    obstacle = MeshObstacle(
        path,
        _pose(o.get("pose", [0.0, 0.0, 0.0]), f"{where}.pose"),
        _positive(o.get("scale", 1.0), f"{where}.scale"),
    )
    try:
        obstacle.mesh()
    except SceneError as exc:
        raise SceneError(f"{where}.file: {exc}") from None
    return obstacle


def _load_mesh(path: Path, pose: Pose, scale: float) -> Mesh:
    """The mesh file at ``path`` placed at ``pose`` and scaled (read once per file state)."""
    try:
        info = os.stat(path)
    except OSError:
        info = None  # read_mesh_file names the problem
    key = (str(path), None if info is None else (info.st_ino, info.st_size, info.st_mtime_ns))
    faces, vertices = _read_mesh(*key)
    v = vertices * scale
    if not np.all(np.isfinite(v)):
        raise SceneError(f"mesh {show(str(path))} has non-finite vertices")
    c, s = math.cos(pose[2]), math.sin(pose[2])
    world = np.column_stack(
        [c * v[:, 0] - s * v[:, 1] + pose[0], s * v[:, 0] + c * v[:, 1] + pose[1], v[:, 2]]
    )
    return Mesh(world, faces, name=path.stem)


@functools.lru_cache(maxsize=16)
def _read_mesh(path: str, state: object) -> tuple[NDArray[np.int64], NDArray[np.float64]]:
    """(faces (F, 3), vertices (V, 3) in m) of the mesh file ``path``; ``state`` (inode,
    size, modification time) keys the cache. Refuses what is not a regular file, a file
    over ``MAX_MESH_FILE_BYTES``, a header announcing more than ``MAX_MESH_FACES`` faces,
    and meshes over the face and vertex limits, before the simulator sees them."""
    try:
        data = read_bytes(path, "mesh", MAX_MESH_FILE_BYTES, noun="mesh file")
    except InputError as exc:
        raise SceneError(str(exc).removeprefix("mesh: ")) from None
    suffix = Path(path).suffix.lower().lstrip(".")
    announced = announced_faces(data, suffix)
    if announced is not None and announced > MAX_MESH_FACES:
        raise SceneError(
            f"mesh {show(path)} has {announced} faces, more than the {MAX_MESH_FACES} accepted"
        )
    loaded = _trimesh_load(data, suffix, path)
    if len(loaded.faces) > MAX_MESH_FACES or len(loaded.vertices) > MAX_MESH_VERTICES:
        raise SceneError(
            f"mesh {show(path)} has {len(loaded.faces)} faces and {len(loaded.vertices)} "
            f"vertices, more than the {MAX_MESH_FACES} and {MAX_MESH_VERTICES} accepted"
        )
    vertices = np.array(loaded.vertices, dtype=float)
    faces = np.array(loaded.faces, dtype=np.int64)
    vertices.flags.writeable = False
    faces.flags.writeable = False
    return faces, vertices


def _trimesh_load(data: bytes, suffix: str, path: str) -> Any:
    import io
    import logging
    import warnings

    import trimesh

    log = logging.getLogger("trimesh")
    level = log.level
    log.setLevel(logging.CRITICAL)  # trimesh logs what it skips; the error below says it
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            loaded = trimesh.load(
                io.BytesIO(data), file_type=suffix or None, force="mesh", process=True
            )
    except Exception:  # trimesh raises many types (IndexError, KeyError, ...) for bad files
        raise SceneError(
            f"cannot read mesh {show(path)}: not a valid {'.' + suffix if suffix else 'mesh'} file"
        ) from None
    finally:
        log.setLevel(level)
    if not isinstance(loaded, trimesh.Trimesh) or len(loaded.faces) == 0:
        raise SceneError(f"mesh {show(path)} holds no triangles")
    return loaded


def announced_faces(data: bytes, suffix: str) -> int | None:
    """The face count a mesh file announces before its geometry, read without parsing
    it: a binary STL's triangle count, a PLY or OFF header's face count, the number of
    ``f`` lines of an OBJ; ``None`` for other formats."""
    if suffix == "stl" and not data[:5].lower().startswith(b"solid") and len(data) >= 84:
        return int.from_bytes(data[80:84], "little")
    if suffix == "stl":
        return data.count(b"facet")
    if suffix == "obj":
        return data.count(b"\nf ") + data.startswith(b"f ")
    if suffix == "ply":
        header = data[: data.find(b"end_header")] if b"end_header" in data else b""
        for line in header.splitlines():
            words = line.split()
            if words[:2] == [b"element", b"face"] and len(words) == 3 and words[2].isdigit():
                return int(words[2]) if len(words[2]) < 20 else MAX_MESH_FACES + 1
        return None
    if suffix == "off":
        words = data[:4096].split()
        if words[:1] == [b"OFF"] and len(words) >= 3 and words[2].isdigit():
            return int(words[2]) if len(words[2]) < 20 else MAX_MESH_FACES + 1
    return None


# --------------------------------------------------------------------------- layout checks


def check_layout(scene: Scene) -> None:
    """Reject bodies outside the floor and bodies that overlap (3-D, with a small tolerance).

    Bodies may touch. Obstacles may not overlap one another, except walls with walls: a
    wall's box reaches half its thickness past each end, so segments that meet at a corner
    or cross share a square. Pallets may overlap nothing; nor may the truck at its start or
    the task pallet at its goal.
    """
    obstacle_parts: list[tuple[str, list[Solid]]] = []
    extents: list[tuple[float, float, float, float]] = []
    for i, o in enumerate(scene.obstacles):
        solids: list[Solid] = [o.mesh()] if isinstance(o, MeshObstacle) else list(o.boxes())
        _inside_bounds(scene, solids, f"obstacles[{i}]")
        extent = _extent(solids)
        for j, earlier in enumerate(scene.obstacles[:i]):
            if (o.kind == earlier.kind == "wall") or not _extents_meet(extent, extents[j]):
                continue
            if solids_overlap(solids, obstacle_parts[j][1]):
                raise SceneError(
                    f"obstacles[{i}]: the {o.kind} overlaps obstacles[{j}] ({earlier.kind}); "
                    "obstacles may touch but not overlap (only walls may cross walls)"
                )
        obstacle_parts.append((f"obstacles[{i}]", solids))
        extents.append(extent)
    pallet_parts: list[tuple[str, list[Solid]]] = []
    for i, p in enumerate(scene.pallets):
        solids = list(p.boxes())
        _inside_bounds(scene, solids, f"pallets[{i}].pose")
        for name, other in obstacle_parts + pallet_parts:
            if solids_overlap(solids, other):
                raise SceneError(
                    f"pallets[{i}].pose: pallet {show(p.id)} overlaps {_describe(scene, name)}"
                )
        pallet_parts.append((f"pallets[{i}]", solids))
    model = scene.forklift.model
    truck = boxes_placed(model.parts(model.insert_lift_m, model.spread_min_m), scene.forklift.pose)
    truck_solids: list[Solid] = list(truck)
    _inside_bounds(scene, truck_solids, "forklift.pose")
    for name, other in obstacle_parts + pallet_parts:
        if solids_overlap(truck_solids, other):
            raise SceneError(f"forklift.pose: the forklift overlaps {_describe(scene, name)}")
    goal_pallet = boxes_placed(scene.task_pallet.model.boxes(), scene.task.goal)
    goal_solids: list[Solid] = list(goal_pallet)
    _inside_bounds(scene, goal_solids, "task.goal")
    for name, other in obstacle_parts + pallet_parts:
        if name == f"pallets[{_pallet_index(scene, scene.task.pallet)}]":
            continue
        if solids_overlap(goal_solids, other):
            raise SceneError(
                f"task.goal: the pallet at the goal would overlap {_describe(scene, name)}"
            )


def _extent(solids: Sequence[Solid]) -> tuple[float, float, float, float]:
    """(xmin, ymin, xmax, ymax) of the footprints of ``solids`` (m)."""
    pts = np.vstack([s.footprint() if isinstance(s, Box) else s.vertices_m[:, :2] for s in solids])
    return (
        float(pts[:, 0].min()),
        float(pts[:, 1].min()),
        float(pts[:, 0].max()),
        float(pts[:, 1].max()),
    )


def _extents_meet(
    a: tuple[float, float, float, float], b: tuple[float, float, float, float]
) -> bool:
    return a[0] < b[2] and b[0] < a[2] and a[1] < b[3] and b[1] < a[3]


def _pallet_index(scene: Scene, pallet_id: str) -> int:
    return next(i for i, p in enumerate(scene.pallets) if p.id == pallet_id)


def _describe(scene: Scene, name: str) -> str:
    if name.startswith("pallets["):
        idx = int(name[len("pallets[") : -1])
        return f"pallet {show(scene.pallets[idx].id)} ({name})"
    idx = int(name[len("obstacles[") : -1])
    return f"{name} ({scene.obstacles[idx].kind})"


def _inside_bounds(scene: Scene, solids: Sequence[Solid], where: str) -> None:
    xmin, ymin, xmax, ymax = scene.bounds
    tol = 1e-9
    for s in solids:
        pts = s.footprint() if isinstance(s, Box) else s.vertices_m[:, :2]
        if (
            pts[:, 0].min() < xmin - tol
            or pts[:, 1].min() < ymin - tol
            or pts[:, 0].max() > xmax + tol
            or pts[:, 1].max() > ymax + tol
        ):
            raise SceneError(
                f"{where}: reaches outside the floor bounds {list(scene.bounds)} "
                f"(extent x {pts[:, 0].min():.3f}..{pts[:, 0].max():.3f}, "
                f"y {pts[:, 1].min():.3f}..{pts[:, 1].max():.3f})"
            )


def solids_overlap(
    a: Sequence[Solid], b: Sequence[Solid], tolerance_m2: float = OVERLAP_TOLERANCE_M2
) -> bool:
    """True iff some solid of ``a`` and some solid of ``b`` share volume.

    Boxes are compared exactly (footprint intersection area > ``tolerance_m2`` and open
    height intervals overlapping); meshes by the convex hull of their footprint.
    """
    from shapely.geometry import MultiPoint, Polygon

    def shape(s: Solid) -> Any:
        if isinstance(s, Box):
            return Polygon(s.footprint())
        return MultiPoint(s.vertices_m[:, :2]).convex_hull

    def bounds(s: Solid) -> tuple[float, float, float, float]:
        pts = s.footprint() if isinstance(s, Box) else s.vertices_m[:, :2]
        lo, hi = pts.min(axis=0), pts.max(axis=0)
        return float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1])

    if not a or not b:
        return False
    # pairs whose footprints' bounding boxes are apart cannot intersect: shapely decides
    # only the others
    box_a, box_b = np.array([bounds(s) for s in a]), np.array([bounds(s) for s in b])
    near = (
        (box_a[:, None, 0] <= box_b[None, :, 2])
        & (box_b[None, :, 0] <= box_a[:, None, 2])
        & (box_a[:, None, 1] <= box_b[None, :, 3])
        & (box_b[None, :, 1] <= box_a[:, None, 3])
    )
    shapes_b: dict[int, tuple[Any, float, float]] = {}
    for i, s in enumerate(a):
        if not near[i].any():
            continue
        pa, za0, za1 = shape(s), s.z_min_m, s.z_max_m
        for j in np.flatnonzero(near[i]):
            if int(j) not in shapes_b:
                t = b[int(j)]
                shapes_b[int(j)] = (shape(t), t.z_min_m, t.z_max_m)
            pb, zb0, zb1 = shapes_b[int(j)]
            if min(za1, zb1) - max(za0, zb0) <= 1e-9:
                continue
            if not pa.intersects(pb):
                continue
            if pa.intersection(pb).area > tolerance_m2:
                return True
    return False


# --------------------------------------------------------------------------- field helpers


def _check_keys(raw: Any, where: str, required: set[str], optional: set[str]) -> None:
    if not isinstance(raw, Mapping):
        raise SceneError(f"{where}: expected a mapping, got {type(raw).__name__}")
    for key in raw:
        if not isinstance(key, str) or (key not in optional and key not in required):
            raise SceneError(
                f"{where}.{_key_text(key)}: unknown key "
                f"(allowed: {', '.join(sorted(optional | required))})"
            )
    for key in sorted(required):
        if key not in raw:
            raise SceneError(f"{where}.{key}: missing required key")


def _model_name(value: Any, where: str, known: Mapping[str, Any]) -> str:
    """A model name of ``known`` (``forklift.model``, ``pallets[i].type``)."""
    if not isinstance(value, str) or value not in known:
        raise SceneError(f"{where}: unknown model {show(value)}; known: {', '.join(known)}")
    return value


def _key_text(key: Any) -> str:
    """A mapping key as a field name: short plain text as is, anything else shown."""
    if isinstance(key, str) and len(key) <= 40 and key.isprintable() and key.strip() == key:
        return key
    if isinstance(key, str):
        return repr(key[:40]) + ("..." if len(key) > 40 else "")
    return show(key)


def _number(value: Any, where: str, max_abs: float = MAX_ABS_NUMBER) -> float:
    """A finite real number (numpy scalars too) of magnitude at most ``max_abs``."""
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, numbers.Real):
        raise SceneError(f"{where}: expected a number, got {show(value)}")
    if isinstance(value, numbers.Integral):
        if abs(int(value)) > max_abs:
            raise SceneError(f"{where}: {show(int(value))} is beyond the {max_abs:g} accepted")
        return float(value)
    v = float(value)
    if not math.isfinite(v):
        raise SceneError(f"{where}: expected a finite number, got {show(value)}")
    if abs(v) > max_abs:
        raise SceneError(f"{where}: {v:g} is beyond the {max_abs:g} accepted")
    return v


def _list(value: Any, where: str, max_items: int) -> list[Any]:
    """``value`` as a list of at most ``max_items`` items (``None`` is empty)."""
    if value is None:
        return []
    if not isinstance(value, (list, tuple)):
        raise SceneError(f"{where}: expected a list, got {show(value)}")
    if len(value) > max_items:
        raise SceneError(f"{where}: {len(value)} items, more than the {max_items} accepted")
    return list(value)


def _text(value: Any, where: str) -> str:
    """A non-empty string of at most ``MAX_NAME_CHARS`` characters, none of them a control
    character."""
    if not isinstance(value, str) or not value:
        raise SceneError(f"{where}: expected a non-empty string, got {show(value)}")
    if len(value) > MAX_NAME_CHARS:
        raise SceneError(
            f"{where}: {show(value)} is longer than the {MAX_NAME_CHARS} characters accepted"
        )
    if any(c < " " or c == "\x7f" for c in value):  # NUL, newlines, escapes: not in a name
        raise SceneError(f"{where}: {show(value)} contains a control character")
    return value


def _numbers(value: Any, where: str, n: int) -> tuple[float, ...]:
    if not isinstance(value, (list, tuple, np.ndarray)):
        raise SceneError(f"{where}: expected a list of {n} numbers, got {show(value)}")
    if len(value) != n:
        raise SceneError(f"{where}: expected {n} numbers, got {len(value)}")
    return tuple(_number(v, f"{where}[{i}]") for i, v in enumerate(value))


def _sizes(value: Any, where: str, n: int) -> tuple[float, ...]:
    sizes = _numbers(value, where, n)
    for i, s in enumerate(sizes):
        _size(s, f"{where}[{i}]")
    return sizes


def _size(value: Any, where: str) -> float:
    """A length of a solid (m): at least ``MIN_SIZE_M``."""
    v = _number(value, where)
    if v <= 0:
        raise SceneError(f"{where}: sizes must be > 0, got {v:g}")
    if v < MIN_SIZE_M:
        raise SceneError(f"{where}: sizes must be at least {MIN_SIZE_M:g} m, got {v:g}")
    return v


def _positive(value: Any, where: str) -> float:
    v = _number(value, where)
    if v <= 0:
        raise SceneError(f"{where}: must be > 0, got {v:g}")
    return v


def _pose(value: Any, where: str) -> Pose:
    if not isinstance(value, (list, tuple, np.ndarray)) or len(value) != 3:
        got = f"{len(value)} numbers" if isinstance(value, (list, tuple)) else show(value)
        raise SceneError(f"{where}: expected [x, y, yaw], got {got}")
    x, y = _number(value[0], f"{where}[0]"), _number(value[1], f"{where}[1]")
    return (x, y, _yaw(_number(value[2], f"{where}[2]", MAX_ABS_ANGLE)))


def _yaw(yaw: float) -> float:
    """An angle (rad) wrapped to (-pi, pi]; values within 1e-12 of the range are kept."""
    if -math.pi < yaw <= math.pi:
        return yaw
    wrapped = math.remainder(yaw, 2.0 * math.pi)
    return math.pi if wrapped <= -math.pi else wrapped
