"""The pybullet world of a scene: the one module of the project that talks to pybullet.

``World(scene)`` builds, in its own headless pybullet client, a static floor, every
obstacle of the scene, every EPAL pallet (``assets/pallet/epal.urdf``) and the forklift
(``assets/forklift/forklift.urdf``). Bodies are addressed by name (``"forklift"``,
``"floor"``, ``"pallet:<id>"``, ``"obstacle:<index>:<kind>"``); joints and links of the truck
by their URDF names. The project moves bodies kinematically (``set_forklift``,
``set_pallet``) and asks the world for contacts, ray hits and pictures; it never steps the
dynamics.

Frames and units: metres and radians; floor poses are ``(x, y, yaw)``. The truck's pose is
the pose of its base link frame, the centre of the front axle on the floor with x along the
forks; a pallet's pose is the centre of its footprint, ``z`` the height of its underside.
pybullet places a base at its centre of mass (the URDF inertial frame), so the world converts
between link frames and inertial frames; callers only ever see link frames.
"""

from __future__ import annotations

import contextlib
import math
import os
import sys
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from forklift_env.asset_paths import asset_path
from forklift_env.models import ForkliftSpec
from forklift_env.scene import MeshObstacle, Obstacle, Scene, load_scene
from planners.geometry import Box
from planners.poses import Pose, wrap_angle


@contextlib.contextmanager
def _stderr_silenced() -> Iterator[None]:
    """Standard error (file descriptor 2) sent to the null device for the block: pybullet
    prints its build time there when it is first imported."""
    sys.stderr.flush()
    saved = os.dup(2)
    try:
        null = os.open(os.devnull, os.O_WRONLY)
        os.dup2(null, 2)
        os.close(null)
        yield
    finally:
        os.dup2(saved, 2)
        os.close(saved)


with _stderr_silenced():
    import pybullet
from pybullet_utils.bullet_client import BulletClient  # noqa: E402

#: Two bodies are in contact when the signed distance of their closest points is below this
#: (m): a penetration deeper than 0.1 mm. Touching (distance 0, e.g. a pallet flush against
#: a wall or resting on the forks) is not a contact, as in the scene's layout check. Bullet's
#: distances are exact between faces and up to (sqrt(3) - 1) mm too large at box corners,
#: which it rounds with its 1 mm collision margin.
CONTACT_DISTANCE_M = -1e-4
#: Thickness (m) of the static floor slab whose top face is z = 0.
FLOOR_THICKNESS_M = 0.10
#: How far (m) the floor slab reaches beyond the scene bounds on every side.
FLOOR_MARGIN_M = 2.0
#: Largest number of rays per pybullet ``rayTestBatch`` call.
RAY_BATCH_SIZE = 8192
#: Collision filter group of the bodies a ray test passes through (``ray_test_batch``'s
#: ``skip``). Contact queries ignore filter groups, and every other body's mask keeps this
#: bit, so only rays tell it apart from pybullet's default groups (1 for a body with mass,
#: 2 for a static one).
RAY_SKIP_GROUP = 1 << 7
#: Largest side of a rendered picture (pixels); the tiny renderer allocates w x h buffers.
MAX_IMAGE_SIDE_PX = 8192
#: Slack (m) accepted on the lift and spread limits of ``set_forklift``.
JOINT_LIMIT_SLACK_M = 1e-9
#: Most children pybullet keeps in one compound collision or visual shape
#: (``MAX_COMPOUND_COLLISION_SHAPES`` in its ``SharedMemoryPublic.h``): it silently drops the
#: rest, so an obstacle's boxes go into links of at most this many boxes each.
COMPOUND_SHAPE_LIMIT = 16
#: Most links pybullet gives one ``createMultiBody`` (it silently drops the rest).
MULTIBODY_LINK_LIMIT = 127
#: Most boxes one obstacle body holds: the base and every link full.
MAX_BODY_BOXES = (MULTIBODY_LINK_LIMIT + 1) * COMPOUND_SHAPE_LIMIT

#: How URDFs are loaded: with the inertia written in the file (not one pybullet derives from
#: the collision shapes) and with true cylinders for the wheels (by default pybullet turns
#: a URDF cylinder into a convex hull that its collision margin makes 1 mm too large).
URDF_FLAGS = pybullet.URDF_USE_INERTIA_FROM_FILE | pybullet.URDF_USE_IMPLICIT_CYLINDER

FORKLIFT_NAME = "forklift"
FLOOR_NAME = "floor"
PALLET_PREFIX = "pallet:"
OBSTACLE_PREFIX = "obstacle:"

FORKLIFT_JOINTS = (
    "front_left_wheel",
    "front_right_wheel",
    "rear_left_steer",
    "rear_right_steer",
    "rear_left_wheel",
    "rear_right_wheel",
    "lift",
    "fork_left",
    "fork_right",
)

COLORS: dict[str, tuple[float, float, float, float]] = {
    "floor": (0.82, 0.82, 0.80, 1.0),
    "wall": (0.62, 0.64, 0.68, 1.0),
    "column": (0.50, 0.52, 0.56, 1.0),
    "box": (0.70, 0.52, 0.30, 1.0),
    "rack": (0.20, 0.35, 0.70, 1.0),
    "mesh": (0.55, 0.60, 0.55, 1.0),
    "fixed_pallet": (0.55, 0.42, 0.30, 1.0),
}

#: Cameras of ``render``: the top-down orthographic view of the whole floor and a
#: perspective view from behind and above the truck (distances in m, field of view in deg).
TOP_CAMERA_HEIGHT_M = 50.0
CHASE_DISTANCE_M = 7.0
CHASE_HEIGHT_M = 4.5
CHASE_LOOK_AHEAD_M = 2.0
CHASE_FOV_DEG = 60.0
#: Direction towards the light of ``render`` (world frame, from above and the side).
LIGHT_DIRECTION = (0.4, -0.3, 1.0)


@dataclass(frozen=True)
class Contact:
    """A pair of bodies closer than the contact distance.

    ``body_a`` / ``body_b`` are body names (``body_a`` is the body that was checked),
    ``link_a`` / ``link_b`` link names (``"chassis"``, ``"fork_left"``, ``"pallet"``, the
    obstacle kind, ``"floor"``), ``distance_m`` the signed distance (negative: penetration
    depth) and ``position`` the closest point on ``body_a`` in world coordinates (m).
    """

    body_a: str
    body_b: str
    link_a: str
    link_b: str
    distance_m: float
    position: tuple[float, float, float]


#: pybullet geometry type -> name, as ``CollisionShape.geometry`` reports it.
GEOMETRY_NAMES = {
    pybullet.GEOM_SPHERE: "sphere",
    pybullet.GEOM_BOX: "box",
    pybullet.GEOM_CYLINDER: "cylinder",
    pybullet.GEOM_MESH: "mesh",
    pybullet.GEOM_PLANE: "plane",
    pybullet.GEOM_CAPSULE: "capsule",
}


@dataclass(frozen=True)
class CollisionShape:
    """One collision shape of a body as pybullet holds it, in world coordinates.

    ``link`` is the link name, ``geometry`` ``"box"``, ``"mesh"``, ``"cylinder"``, ...;
    ``center_m`` (3,) the shape frame's origin and ``orientation`` its unit quaternion
    (x, y, z, w); ``size_m`` (3,) the full box sides for a box (m), pybullet's dimensions
    (radius, length, mesh scale) for the other geometries.
    """

    link: str
    geometry: str
    center_m: tuple[float, float, float]
    size_m: tuple[float, float, float]
    orientation: tuple[float, float, float, float]


@dataclass(frozen=True)
class JointInfo:
    """A joint of a URDF as pybullet reads it: ``kind`` is ``"revolute"``, ``"continuous"``
    (a revolute joint without limits), ``"prismatic"`` or ``"fixed"``; limits in m or rad
    (``None`` for continuous and fixed joints)."""

    name: str
    index: int
    kind: str
    child_link: str
    lower: float | None
    upper: float | None
    axis: tuple[float, float, float]


class _Client(BulletClient):
    """A ``BulletClient`` (every pybullet call bound to its own physics client) that connects
    without an ``options`` string: pybullet echoes any options string to stdout."""

    def __init__(self, connection_mode: int) -> None:
        self._shapes: dict[Any, Any] = {}
        self._pid = os.getpid()
        self._client = -1
        try:
            client = pybullet.connect(connection_mode)
        except pybullet.error as exc:
            raise RuntimeError(f"cannot connect to a pybullet physics server: {exc}") from None
        if client < 0:
            raise RuntimeError("cannot connect to a pybullet physics server")
        self._client = client


def urdf_joints(path: str) -> list[JointInfo]:
    """Load the URDF at ``path`` in a fresh headless client and describe its joints."""
    client = _Client(pybullet.DIRECT)
    try:
        try:
            body = client.loadURDF(str(path), flags=URDF_FLAGS)
        except pybullet.error as exc:
            raise ValueError(f"cannot load URDF {str(path)!r}: {exc}") from None
        return [_joint_info(client, body, j) for j in range(client.getNumJoints(body))]
    finally:
        client.disconnect()


def _joint_info(client: Any, body: int, index: int) -> JointInfo:
    info = client.getJointInfo(body, index)
    lower, upper = float(info[8]), float(info[9])
    kinds = {pybullet.JOINT_PRISMATIC: "prismatic", pybullet.JOINT_FIXED: "fixed"}
    kind = kinds.get(info[2], "revolute")
    if info[2] == pybullet.JOINT_REVOLUTE and lower > upper:
        kind = "continuous"
    limited = kind in ("revolute", "prismatic")
    return JointInfo(
        name=info[1].decode(),
        index=index,
        kind=kind,
        child_link=info[12].decode(),
        lower=lower if limited else None,
        upper=upper if limited else None,
        axis=(float(info[13][0]), float(info[13][1]), float(info[13][2])),
    )


class World:
    """The pybullet world of ``scene``: a context manager owning one pybullet client.

    Built at the scene's initial state: the truck ``scene.forklift.model`` (its URDF) at
    ``scene.forklift.pose`` with lift ``model.insert_lift_m`` and spread
    ``model.spread_min_m``, each pallet (the URDF of its model) at its
    poses on the floor. ``gui=True`` opens the pybullet window instead of running headless.

    Example::

        with World(load_scene("thesis")) as world:
            world.set_forklift((-5.0, -1.0, 0.0), lift_m=0.03, spread_m=0.5)
            hits = world.forklift_contacts()
    """

    def __init__(self, scene: Scene | str | Path, gui: bool = False) -> None:
        self._closed = True
        if not isinstance(scene, Scene):
            if not isinstance(scene, (str, Path)):
                raise TypeError(
                    f"scene must be a Scene, a scene file or a built-in name, got {type(scene).__name__}"
                )
            scene = load_scene(scene)
        self._scene = scene
        self._bc = _Client(pybullet.GUI if gui else pybullet.DIRECT)
        self._closed = False
        self._names: dict[str, int] = {}
        self._by_id: dict[int, str] = {}
        self._link_names: dict[int, dict[int, str]] = {}
        self._inertial: dict[int, tuple[Transform, Transform]] = {}
        self._placed: dict[int, Transform] = {}  # base COM frame last set by _place
        self._pallet_movable: dict[str, bool] = {}
        self._ray_skipped: frozenset[str] = frozenset()  # bodies now in RAY_SKIP_GROUP
        self.truck: ForkliftSpec = scene.forklift.model
        """The truck model: its limits bound ``set_forklift``."""
        self.max_steer_rad = math.atan(self.truck.wheelbase_m / scene.forklift.min_turn_radius_m)
        """Largest ``steer_rad`` accepted: the steering angle of the scene's turning radius."""
        try:
            if gui:
                self._bc.configureDebugVisualizer(pybullet.COV_ENABLE_GUI, 0)
            self._build()
        except pybullet.error as exc:
            self.close()
            raise RuntimeError(f"cannot build the world of scene {scene.name!r}: {exc}") from None
        except BaseException:
            self.close()
            raise
        self._closest = self._bc.getClosestPoints

    # ----------------------------------------------------------------- construction

    def _build(self) -> None:
        bc = self._bc
        self._add_body(FLOOR_NAME, self._floor(), {-1: FLOOR_NAME})
        for i, obstacle in enumerate(self._scene.obstacles):
            body, links = self._obstacle(obstacle)
            self._add_body(f"{OBSTACLE_PREFIX}{i}:{obstacle.kind}", body, links)

        for pallet in self._scene.pallets:
            body = self._load_urdf(str(asset_path(pallet.model.urdf)), fixed=not pallet.movable)
            if not pallet.movable:
                bc.changeVisualShape(body, -1, rgbaColor=COLORS["fixed_pallet"])
            self._add_body(PALLET_PREFIX + pallet.id, body, self._links(body))
            self._pallet_movable[pallet.id] = pallet.movable
            self._place(body, pallet.pose, 0.0)

        truck = self._load_urdf(str(asset_path(self.truck.urdf)), fixed=False)
        links = self._links(truck)
        self._add_body(FORKLIFT_NAME, truck, links)
        self._forklift = truck
        self.joint_index: dict[str, int] = {}
        """Forklift joint name -> pybullet joint index (equal to its child link index)."""
        for j in range(bc.getNumJoints(truck)):
            self.joint_index[bc.getJointInfo(truck, j)[1].decode()] = j
        missing = [n for n in FORKLIFT_JOINTS if n not in self.joint_index]
        if missing:
            raise RuntimeError(
                f"{self.truck.urdf} lacks the joints {missing}; run scripts/build_assets.py"
            )
        self.link_index: dict[str, int] = {name: i for i, name in links.items()}
        """Forklift link name -> pybullet link index (``"chassis"`` is the base, -1)."""
        self._joint_order = [self.joint_index[n] for n in FORKLIFT_JOINTS]
        self.set_forklift(
            self._scene.forklift.pose, self.truck.insert_lift_m, self.truck.spread_min_m
        )

    def _add_body(self, name: str, body: int, links: dict[int, str]) -> None:
        self._names[name] = body
        self._by_id[body] = name
        self._link_names[body] = links

    def _links(self, body: int) -> dict[int, str]:
        bc = self._bc
        links = {-1: bc.getBodyInfo(body)[0].decode()}
        for j in range(bc.getNumJoints(body)):
            links[j] = bc.getJointInfo(body, j)[12].decode()
        return links

    def _load_urdf(self, path: str, fixed: bool) -> int:
        bc = self._bc
        try:
            body = bc.loadURDF(path, useFixedBase=fixed, flags=URDF_FLAGS)
        except pybullet.error as exc:
            raise RuntimeError(f"cannot load {path!r}: {exc}") from None
        pos, orn = bc.getDynamicsInfo(body, -1)[3:5]
        local: Transform = (tuple(pos), tuple(orn))
        self._inertial[body] = (local, _invert(local))
        return body

    def _floor(self) -> int:
        xmin, ymin, xmax, ymax = self._scene.bounds
        half = (
            0.5 * (xmax - xmin) + FLOOR_MARGIN_M,
            0.5 * (ymax - ymin) + FLOOR_MARGIN_M,
            0.5 * FLOOR_THICKNESS_M,
        )
        centre = (0.5 * (xmin + xmax), 0.5 * (ymin + ymax), -0.5 * FLOOR_THICKNESS_M)
        bc = self._bc
        shape = bc.createCollisionShape(pybullet.GEOM_BOX, halfExtents=half)
        visual = bc.createVisualShape(
            pybullet.GEOM_BOX, halfExtents=half, rgbaColor=COLORS["floor"]
        )
        return int(bc.createMultiBody(0.0, shape, visual, centre))

    def _obstacle(self, obstacle: Obstacle) -> tuple[int, dict[int, str]]:
        """The static body of ``obstacle`` and its link names (every link is named by the
        obstacle's kind). A box obstacle is one body whose base and links each hold at most
        ``COMPOUND_SHAPE_LIMIT`` of its boxes, so pybullet keeps every box."""
        bc = self._bc
        color = COLORS.get(obstacle.kind, COLORS["mesh"])
        if isinstance(obstacle, MeshObstacle):
            mesh = obstacle.mesh()
            vertices = mesh.vertices_m.tolist()
            indices = mesh.faces.ravel().tolist()
            shape = bc.createCollisionShape(
                pybullet.GEOM_MESH,
                vertices=vertices,
                indices=indices,
                flags=pybullet.GEOM_FORCE_CONCAVE_TRIMESH,
            )
            visual = bc.createVisualShape(
                pybullet.GEOM_MESH, vertices=vertices, indices=indices, rgbaColor=color
            )
            if shape < 0 or visual < 0:
                raise RuntimeError("pybullet could not create the shape of a mesh obstacle")
            body = int(bc.createMultiBody(0.0, shape, visual))
            bc.changeVisualShape(body, -1, rgbaColor=color)
            # a triangle mesh is padded by its margin on both sides; without it distances
            # to the mesh are exact like those to boxes
            bc.changeDynamics(body, -1, collisionMargin=0.0)
            return body, {-1: obstacle.kind}
        boxes = obstacle.boxes()
        if not boxes or len(boxes) > MAX_BODY_BOXES:
            raise RuntimeError(
                f"a {obstacle.kind} obstacle of {len(boxes)} boxes does not fit one pybullet "
                f"body (1 to {MAX_BODY_BOXES} boxes)"
            )
        step = COMPOUND_SHAPE_LIMIT
        shapes = [self._box_shapes(boxes[i : i + step]) for i in range(0, len(boxes), step)]
        (base_shape, base_visual), links = shapes[0], shapes[1:]
        k = len(links)
        body = int(
            bc.createMultiBody(
                0.0,
                base_shape,
                base_visual,
                linkMasses=[0.0] * k,
                linkCollisionShapeIndices=[s for s, _ in links],
                linkVisualShapeIndices=[v for _, v in links],
                linkPositions=[(0.0, 0.0, 0.0)] * k,
                linkOrientations=[(0.0, 0.0, 0.0, 1.0)] * k,
                linkInertialFramePositions=[(0.0, 0.0, 0.0)] * k,
                linkInertialFrameOrientations=[(0.0, 0.0, 0.0, 1.0)] * k,
                linkParentIndices=[0] * k,
                linkJointTypes=[pybullet.JOINT_FIXED] * k,
                linkJointAxis=[(0.0, 0.0, 1.0)] * k,
            )
        )
        if bc.getNumJoints(body) != k:
            raise RuntimeError(f"pybullet kept {bc.getNumJoints(body)} of the {k} links asked for")
        for link in range(-1, k):
            bc.changeVisualShape(body, link, rgbaColor=color)
        return body, {link: obstacle.kind for link in range(-1, k)}

    def _box_shapes(self, boxes: Sequence[Box]) -> tuple[int, int]:
        """A compound collision shape and visual shape of at most ``COMPOUND_SHAPE_LIMIT``
        world-frame ``boxes``."""
        bc = self._bc
        n = len(boxes)
        if not 1 <= n <= COMPOUND_SHAPE_LIMIT:
            raise ValueError(f"a compound shape holds 1 to {COMPOUND_SHAPE_LIMIT} boxes, got {n}")
        half = [[0.5 * s for s in b.size_m] for b in boxes]
        centres = [list(b.center_m) for b in boxes]
        orns = [bc.getQuaternionFromEuler((0.0, 0.0, b.yaw_rad)) for b in boxes]
        shape = bc.createCollisionShapeArray(
            shapeTypes=[pybullet.GEOM_BOX] * n,
            halfExtents=half,
            collisionFramePositions=centres,
            collisionFrameOrientations=orns,
        )
        visual = bc.createVisualShapeArray(
            shapeTypes=[pybullet.GEOM_BOX] * n,
            halfExtents=half,
            visualFramePositions=centres,
            visualFrameOrientations=orns,
        )
        if shape < 0 or visual < 0:
            raise RuntimeError("pybullet could not create the shape of a box obstacle")
        return int(shape), int(visual)

    # ----------------------------------------------------------------- lifetime

    def close(self) -> None:
        """Disconnect the pybullet client; closing twice is harmless."""
        if getattr(self, "_closed", True):
            return
        self._closed = True
        with contextlib.suppress(pybullet.error):  # the server may already be gone
            self._bc.disconnect()

    @property
    def closed(self) -> bool:
        return self._closed

    def __enter__(self) -> World:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __del__(self) -> None:
        # at interpreter exit pybullet may be torn down before this object
        with contextlib.suppress(Exception):
            self.close()

    def __copy__(self) -> World:
        raise TypeError(
            "a World owns its pybullet client and cannot be copied; build another World(scene)"
        )

    def __deepcopy__(self, memo: dict[int, Any]) -> World:
        return self.__copy__()

    def __reduce_ex__(self, protocol: Any) -> Any:
        raise TypeError(
            "a World owns its pybullet client and cannot be pickled; pickle its scene and "
            "build World(scene) where it is needed"
        )

    def _check_open(self) -> None:
        if self._closed:
            raise RuntimeError("the World is closed")

    # ----------------------------------------------------------------- names

    @property
    def scene(self) -> Scene:
        return self._scene

    @property
    def body_names(self) -> dict[str, int]:
        """Body name -> pybullet body id, e.g. ``{"floor": 0, ..., "forklift": 7}``."""
        return dict(self._names)

    def name_of(self, body_id: int) -> str:
        """The name of pybullet body ``body_id``; ``KeyError`` if there is none."""
        try:
            return self._by_id[body_id]
        except KeyError:
            raise KeyError(f"no body with id {body_id} (ids: {sorted(self._by_id)})") from None

    def body_id(self, name: str) -> int:
        """The pybullet body id of body ``name``; ``KeyError`` naming it if unknown."""
        try:
            return self._names[name]
        except KeyError:
            raise KeyError(f"no body named {name!r} (bodies: {', '.join(self._names)})") from None

    @property
    def pallet_ids(self) -> tuple[str, ...]:
        return tuple(self._pallet_movable)

    @property
    def fork_link_ids(self) -> tuple[int, int]:
        """Link indices of the (left, right) forks of the truck."""
        return (self.link_index["fork_left"], self.link_index["fork_right"])

    def link_name(self, body_id: int, link_index: int) -> str:
        """The name of link ``link_index`` of body ``body_id`` (-1 is the base link)."""
        return self._link_names[body_id].get(link_index, str(link_index))

    # ----------------------------------------------------------------- kinematic state

    def set_forklift(
        self,
        pose: Sequence[float],
        lift_m: float,
        spread_m: float,
        steer_rad: float = 0.0,
        wheel_angle_rad: float = 0.0,
    ) -> None:
        """Place the truck: base pose (x, y, yaw) of the front-axle centre, lift (blade
        underside above the floor, m), spread (fork centre to fork centre, m), rear steering
        angle of the equivalent centre wheel (rad, positive counter-clockwise, i.e. turning
        right when driving forwards; each rear wheel gets its Ackermann angle, clipped to
        its joint limits) and the rolling angle of the front wheels (rad).

        Raises ``ValueError`` naming the argument if a value is not finite or outside the
        truck's limits (lift and spread from ``self.truck``, steering ``max_steer_rad``).
        """
        self._check_open()
        x, y, yaw = _pose3(pose, "pose")
        lift = _finite(lift_m, "lift_m")
        spread = _finite(spread_m, "spread_m")
        steer = _finite(steer_rad, "steer_rad")
        wheel = _finite(wheel_angle_rad, "wheel_angle_rad")
        f = self.truck
        _within(lift, f.lift_min_m, f.lift_max_m, "lift_m")
        _within(spread, f.spread_min_m, f.spread_max_m, "spread_m")
        _within(steer, -self.max_steer_rad, self.max_steer_rad, "steer_rad")
        self._place(self._forklift, (x, y, yaw), 0.0)
        left_steer, right_steer = _ackermann(f, steer)
        rear_wheel = wheel * f.front_wheel_radius_m / f.rear_wheel_radius_m
        positions = {
            "front_left_wheel": wheel,
            "front_right_wheel": wheel,
            "rear_left_steer": left_steer,
            "rear_right_steer": right_steer,
            "rear_left_wheel": rear_wheel,
            "rear_right_wheel": rear_wheel,
            "lift": lift,
            "fork_left": 0.5 * spread,
            "fork_right": -0.5 * spread,
        }
        values = [positions[name] for name in FORKLIFT_JOINTS]
        self._bc.resetJointStatesMultiDof(
            self._forklift, self._joint_order, [[v] for v in values], [[0.0]] * len(values)
        )

    def forklift_pose(self) -> Pose:
        """(x, y, yaw) of the truck's base link frame (front-axle centre), m and rad."""
        self._check_open()
        x, y, yaw, _ = self._link_pose(self._forklift)
        return (x, y, yaw)

    def forklift_joint_positions(self) -> dict[str, float]:
        """Joint name -> position (m or rad) of every truck joint."""
        self._check_open()
        states = self._bc.getJointStates(self._forklift, self._joint_order)
        return {n: float(s[0]) for n, s in zip(FORKLIFT_JOINTS, states, strict=True)}

    def forklift_lift_m(self) -> float:
        """Lift joint value: height (m) of the blade underside above the floor."""
        self._check_open()
        return float(self._bc.getJointState(self._forklift, self.joint_index["lift"])[0])

    def forklift_spread_m(self) -> float:
        """Fork spread (m): distance between the fork centres."""
        self._check_open()
        left = self._bc.getJointState(self._forklift, self.joint_index["fork_left"])[0]
        right = self._bc.getJointState(self._forklift, self.joint_index["fork_right"])[0]
        return float(left - right)

    def set_pallet(self, pallet_id: str, pose: Sequence[float], z_m: float = 0.0) -> None:
        """Place movable pallet ``pallet_id`` at floor pose (x, y, yaw) with its underside
        ``z_m`` above the floor (m). ``KeyError`` for an unknown id, ``ValueError`` for a
        fixed pallet or a non-finite value."""
        self._check_open()
        body = self._pallet_body(pallet_id)
        if not self._pallet_movable[pallet_id]:
            raise ValueError(f"pallet {pallet_id!r} is fixed (movable: false) and cannot be moved")
        self._place(body, _pose3(pose, "pose"), _finite(z_m, "z_m"))

    def pallet_pose(self, pallet_id: str) -> tuple[float, float, float, float]:
        """(x, y, yaw, z) of pallet ``pallet_id``: footprint centre, yaw along its 1200 mm
        side, height of its underside (m, rad). ``KeyError`` for an unknown id."""
        self._check_open()
        return self._link_pose(self._pallet_body(pallet_id))

    def aabb(self, name: str) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """(min (3,), max (3,)) world-axis bounding box (m) of body ``name``, all links,
        including Bullet's collision margin (1 mm)."""
        self._check_open()
        body = self.body_id(name)
        boxes = [self._bc.getAABB(body, link) for link in self._link_names[body]]
        lo = np.min([b[0] for b in boxes], axis=0)
        hi = np.max([b[1] for b in boxes], axis=0)
        return np.asarray(lo, dtype=float), np.asarray(hi, dtype=float)

    def collision_shapes(self, name: str) -> list[CollisionShape]:
        """Every collision shape pybullet holds for body ``name``, all links, in world
        coordinates: what contacts and rays see (a box obstacle gives one ``"box"`` per box
        of its scene obstacle, a mesh obstacle one ``"mesh"``)."""
        self._check_open()
        body = self.body_id(name)
        bc = self._bc
        shapes: list[CollisionShape] = []
        for link, link_name in sorted(self._link_names[body].items()):
            if link == -1:
                frame_pos, frame_orn = bc.getBasePositionAndOrientation(body)
            else:
                frame_pos, frame_orn = bc.getLinkState(body, link, computeForwardKinematics=True)[
                    :2
                ]
            frame: Transform = (tuple(frame_pos), tuple(frame_orn))
            for data in bc.getCollisionShapeData(body, link):
                geometry = GEOMETRY_NAMES.get(data[2], str(data[2]))
                pos, orn = _compose(frame, (tuple(data[5]), tuple(data[6])))
                dims = tuple(float(d) for d in data[3])
                shapes.append(
                    CollisionShape(
                        link=link_name,
                        geometry=geometry,
                        center_m=(float(pos[0]), float(pos[1]), float(pos[2])),
                        size_m=(dims[0], dims[1], dims[2]),
                        orientation=(
                            float(orn[0]),
                            float(orn[1]),
                            float(orn[2]),
                            float(orn[3]),
                        ),
                    )
                )
        return shapes

    def link_position(self, body: str, link: str) -> tuple[float, float, float]:
        """World position (m) of the frame of link ``link`` of body ``body`` (both names;
        the base link's frame for its name, e.g. ``"chassis"`` or ``"pallet"``)."""
        self._check_open()
        body_id = self.body_id(body)
        links = {name: index for index, name in self._link_names[body_id].items()}
        if link not in links:
            raise KeyError(f"body {body!r} has no link {link!r} (links: {', '.join(links)})")
        index = links[link]
        if index == -1:
            if body_id in self._inertial:
                x, y, _, z = self._link_pose(body_id)
                return (x, y, z)
            pos = self._bc.getBasePositionAndOrientation(body_id)[0]
        else:
            pos = self._bc.getLinkState(body_id, index, computeForwardKinematics=True)[4]
        return (float(pos[0]), float(pos[1]), float(pos[2]))

    def _pallet_body(self, pallet_id: str) -> int:
        body = self._names.get(PALLET_PREFIX + str(pallet_id))
        if body is None:
            ids = ", ".join(self._pallet_movable)
            raise KeyError(f"no pallet with id {pallet_id!r} (pallets: {ids})")
        return body

    def _place(self, body: int, pose: Pose, z_m: float) -> None:
        """Put the base link frame of ``body`` at (x, y, z_m) with yaw ``pose[2]``."""
        x, y, yaw = pose
        link: Transform = ((x, y, z_m), (0.0, 0.0, math.sin(0.5 * yaw), math.cos(0.5 * yaw)))
        com_pos, com_orn = _compose(link, self._inertial[body][0])
        self._bc.resetBasePositionAndOrientation(body, com_pos, com_orn)
        self._placed[body] = (com_pos, com_orn)  # what render(hidden=...) puts back
        self._bc.resetBaseVelocity(body, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))

    def _link_pose(self, body: int) -> tuple[float, float, float, float]:
        com_pos, com_orn = self._bc.getBasePositionAndOrientation(body)
        pos, orn = _compose((tuple(com_pos), tuple(com_orn)), self._inertial[body][1])
        qx, qy, qz, qw = orn
        yaw = math.atan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))
        return (float(pos[0]), float(pos[1]), float(wrap_angle(yaw)), float(pos[2]))

    # ----------------------------------------------------------------- queries

    def contacts(
        self,
        bodies: Iterable[str] | None = None,
        ignore_pairs: Iterable[tuple[str, str]] = (),
        include_floor: bool = False,
        distance_m: float = CONTACT_DISTANCE_M,
        among: Iterable[str] | None = None,
    ) -> list[Contact]:
        """Contacts of ``bodies`` (names; default: the truck and every pallet) with every
        other body, closer than ``distance_m`` (default ``CONTACT_DISTANCE_M``).

        Pairs in ``ignore_pairs`` (body names, either order) are skipped, and so is the floor
        unless ``include_floor`` (or ``"floor"`` is one of ``bodies``). Obstacles are only checked against the bodies asked for.
        ``among``: only these other bodies (names) are checked, as if every pair with any
        other body were in ``ignore_pairs`` (the broad phase's candidates).
        One ``Contact`` per pair of links (the deepest point), sorted by names. A mesh
        obstacle collides as a surface: a body wholly inside a closed mesh does not touch it.
        """
        self._check_open()
        if bodies is None:
            checked = [FORKLIFT_NAME] + [PALLET_PREFIX + p for p in self._pallet_movable]
        else:
            checked = [bodies] if isinstance(bodies, str) else list(bodies)
            for name in checked:
                self.body_id(name)
        ignored = set()
        for pair in ignore_pairs:
            if isinstance(pair, str) or len(pair) != 2:
                raise ValueError(f"ignore_pairs: expected pairs of body names, got {pair!r}")
            for name in pair:
                self.body_id(name)
            ignored.add(frozenset(pair))
        threshold = _finite(distance_m, "distance_m")
        others = list(self._names.items())
        if among is not None:
            others = [(name, self.body_id(name)) for name in among]
        found: dict[tuple[str, str, str, str], Contact] = {}
        done: set[frozenset[str]] = set()
        for name_a in checked:
            body_a = self._names[name_a]
            for name_b, body_b in others:
                if name_b == name_a or (name_b == FLOOR_NAME and not include_floor):
                    continue
                key = frozenset((name_a, name_b))
                if key in done or key in ignored:
                    continue
                done.add(key)
                for point in self._closest(body_a, body_b, threshold):
                    distance = float(point[8])
                    if distance >= threshold:
                        continue
                    link_a = self._link_names[body_a].get(point[3], str(point[3]))
                    link_b = self._link_names[body_b].get(point[4], str(point[4]))
                    k = (name_a, name_b, link_a, link_b)
                    if k not in found or distance < found[k].distance_m:
                        p = point[5]
                        found[k] = Contact(
                            name_a, name_b, link_a, link_b, distance, (p[0], p[1], p[2])
                        )
        return [found[k] for k in sorted(found)]

    def forklift_contacts(
        self,
        ignore_pairs: Iterable[tuple[str, str]] = (),
        include_floor: bool = False,
        distance_m: float = CONTACT_DISTANCE_M,
    ) -> list[Contact]:
        """Contacts of the truck with every other body (see ``contacts``)."""
        return self.contacts([FORKLIFT_NAME], ignore_pairs, include_floor, distance_m)

    def ray_test_batch(
        self, origins: Any, ends: Any, skip: Iterable[str] = ()
    ) -> NDArray[np.float64]:
        """Cast rays from ``origins`` (n, 3) to ``ends`` (n, 3) in world coordinates (m).

        Returns (n,) float hit fractions in [0, 1] along each ray to the first body hit,
        1.0 where nothing is hit. A ray starting inside a body does not hit that body.
        ``skip``: names of bodies the rays pass through (the truck and movable pallets),
        wherever pybullet holds them.
        """
        self._check_open()
        skipped = frozenset(skip)
        if skipped and skipped != self._ray_skipped:
            self._skip_rays(skipped)
        a = np.asarray(origins, dtype=float)
        b = np.asarray(ends, dtype=float)
        if a.ndim != 2 or a.shape[1] != 3 or a.shape != b.shape:
            raise ValueError(
                f"origins and ends must both be (n, 3) arrays, got {a.shape} and {b.shape}"
            )
        if not (np.all(np.isfinite(a)) and np.all(np.isfinite(b))):
            raise ValueError("origins and ends must be finite")
        out = np.ones(len(a))
        for start in range(0, len(a), RAY_BATCH_SIZE):
            stop = min(start + RAY_BATCH_SIZE, len(a))
            hits = self._bc.rayTestBatch(
                a[start:stop].tolist(),
                b[start:stop].tolist(),
                collisionFilterMask=~RAY_SKIP_GROUP if skipped else -1,
            )
            out[start:stop] = [h[2] if h[0] >= 0 else 1.0 for h in hits]
        return out

    def _skip_rays(self, names: frozenset[str]) -> None:
        """Put exactly ``names`` in ``RAY_SKIP_GROUP`` and the others back in pybullet's
        default group of each link (1 with mass, 2 without), masks unchanged."""
        for name in names:
            self.body_id(name)
            pallet = name[len(PALLET_PREFIX) :] if name.startswith(PALLET_PREFIX) else None
            if name != FORKLIFT_NAME and not self._pallet_movable.get(pallet or "", False):
                raise ValueError(f"skip: only the truck and movable pallets, got {name!r}")
        for name in self._ray_skipped ^ names:
            body = self._names[name]
            for link in self._link_names[body]:
                dynamic = self._bc.getDynamicsInfo(body, link)[0] > 0.0
                group = RAY_SKIP_GROUP if name in names else (1 if dynamic else 2)
                mask = -1 if dynamic else ~2
                self._bc.setCollisionFilterGroupMask(body, link, group, mask)
        self._ray_skipped = names

    def render(
        self,
        camera: str = "top",
        width: int = 640,
        height: int = 480,
        *,
        region: tuple[int, int, int, int] | None = None,
        hidden: Iterable[str] = (),
    ) -> NDArray[np.uint8]:
        """An RGB picture (height, width, 3) uint8 from the headless tiny renderer.

        ``camera="top"``: orthographic, straight down over the whole floor (+x right, +y
        up). ``camera="chase"``: perspective from behind and above the truck, looking along
        its forks.

        region : (u0, v0, u1, v1) pixels, top camera only: that window of the width x height
            picture, (v1 - v0, u1 - u0, 3), drawn by the full picture's projection cropped
            (the renderer's cost is its pixels). The same region of the same world always
            gives the same pixels; against a whole picture, pixels where an edge falls
            exactly on a pixel centre may round to the other side.
        hidden : names of bodies left out of the picture (moved out of view and put back
            exactly where they were placed).
        """
        self._check_open()
        if (
            not isinstance(width, (int, np.integer))
            or not isinstance(height, (int, np.integer))
            or isinstance(width, bool)
            or isinstance(height, bool)
            or width < 1
            or height < 1
        ):
            raise ValueError(
                f"width and height must be positive integers, got {width!r}, {height!r}"
            )
        width, height = int(width), int(height)
        if width > MAX_IMAGE_SIDE_PX or height > MAX_IMAGE_SIDE_PX:
            raise ValueError(
                f"width and height must be at most {MAX_IMAGE_SIDE_PX} pixels, got {width}, {height}"
            )
        if camera == "top":
            view, projection = self._top_camera(width, height)
        elif camera == "chase":
            view, projection = self._chase_camera(width, height)
        else:
            raise ValueError(f"camera must be 'top' or 'chase', got {camera!r}")
        if region is not None:
            if camera != "top":
                raise ValueError("region is for the top camera only")
            u0, v0, u1, v1 = (int(v) for v in region)
            if not (0 <= u0 < u1 <= width and 0 <= v0 < v1 <= height):
                raise ValueError(
                    f"region must lie within {width} x {height} pixels, got {region!r}"
                )
            projection = _cropped(projection, (u0, v0, u1, v1), width, height)
            width, height = u1 - u0, v1 - v0
        away = [self.body_id(name) for name in hidden]
        kept = [self._placed.get(b) or self._bc.getBasePositionAndOrientation(b) for b in away]
        for b in away:  # far off to the side and below the floor: in no view
            self._bc.resetBasePositionAndOrientation(b, (1e6, 1e6, -1e6), (0.0, 0.0, 0.0, 1.0))
        try:
            rgba = self._camera_image(view, projection, width, height)
        finally:
            for b, (position, orientation) in zip(away, kept, strict=True):
                self._bc.resetBasePositionAndOrientation(b, position, orientation)
        return np.ascontiguousarray(rgba[:, :, :3])

    def _camera_image(
        self, view: Any, projection: Any, width: int, height: int
    ) -> NDArray[np.uint8]:
        """(height, width, 4) uint8 RGBA of the tiny renderer."""
        image = self._bc.getCameraImage(
            width,
            height,
            viewMatrix=view,
            projectionMatrix=projection,
            shadow=0,
            lightDirection=LIGHT_DIRECTION,
            renderer=pybullet.ER_TINY_RENDERER,
            flags=pybullet.ER_NO_SEGMENTATION_MASK,
        )
        return np.asarray(image[2], dtype=np.uint8).reshape(height, width, 4)

    def _top_camera(self, width: int, height: int) -> tuple[Any, list[float]]:
        xmin, ymin, xmax, ymax = self._scene.bounds
        cx, cy = 0.5 * (xmin + xmax), 0.5 * (ymin + ymax)
        aspect = width / height
        half_w = max(0.5 * (xmax - xmin), 0.5 * (ymax - ymin) * aspect)
        half_h = half_w / aspect
        view = self._bc.computeViewMatrix((cx, cy, TOP_CAMERA_HEIGHT_M), (cx, cy, 0.0), (0, 1, 0))
        # Orthographic in x and y. The tiny renderer keeps a fragment by its clip-space z
        # against near/far planes it reads off a perspective matrix, so z carries the eye
        # distance itself (w = 1): nearer fragments win the depth test and none is clipped.
        projection = [
            1.0 / half_w, 0.0, 0.0, 0.0,
            0.0, 1.0 / half_h, 0.0, 0.0,
            0.0, 0.0, -1.0, 0.0,
            0.0, 0.0, 0.0, 1.0,
        ]  # fmt: skip
        return view, projection

    def _chase_camera(self, width: int, height: int) -> tuple[Any, Any]:
        x, y, yaw = self.forklift_pose()
        c, s = math.cos(yaw), math.sin(yaw)
        eye = (x - CHASE_DISTANCE_M * c, y - CHASE_DISTANCE_M * s, CHASE_HEIGHT_M)
        target = (x + CHASE_LOOK_AHEAD_M * c, y + CHASE_LOOK_AHEAD_M * s, 0.5)
        view = self._bc.computeViewMatrix(eye, target, (0, 0, 1))
        projection = self._bc.computeProjectionMatrixFOV(CHASE_FOV_DEG, width / height, 0.1, 100.0)
        return view, projection


# --------------------------------------------------------------------------- helpers

#: A rigid transform: position (3,) in m and unit quaternion (x, y, z, w).
Transform = tuple[Sequence[float], Sequence[float]]


def _cropped(
    projection: Sequence[float], region: tuple[int, int, int, int], width: int, height: int
) -> list[float]:
    """The projection (column-major 4 x 4) whose picture is ``region`` (u0, v0, u1, v1) of
    the width x height picture of ``projection``: clip-space x and y mapped affinely so the
    region's edges become -1 and 1 (v down, clip y up)."""
    u0, v0, u1, v1 = region
    sx, sy = (u1 - u0) / width, (v1 - v0) / height
    cx, cy = (u0 + u1) / width - 1.0, 1.0 - (v0 + v1) / height  # region centre, clip space
    m = [float(v) for v in projection]
    for col in range(4):  # x' = (x - cx w) / sx, y' = (y - cy w) / sy
        w = m[4 * col + 3]
        m[4 * col + 0] = (m[4 * col + 0] - cx * w) / sx
        m[4 * col + 1] = (m[4 * col + 1] - cy * w) / sy
    return m


def _quat_mul(a: Sequence[float], b: Sequence[float]) -> tuple[float, float, float, float]:
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return (
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
        aw * bw - ax * bx - ay * by - az * bz,
    )


def _rotate(q: Sequence[float], v: Sequence[float]) -> tuple[float, float, float]:
    x, y, z, w = q
    vx, vy, vz = v
    # v + 2 w (u x v) + 2 u x (u x v), u = (x, y, z)
    cx, cy, cz = y * vz - z * vy, z * vx - x * vz, x * vy - y * vx
    return (
        vx + 2.0 * (w * cx + y * cz - z * cy),
        vy + 2.0 * (w * cy + z * cx - x * cz),
        vz + 2.0 * (w * cz + x * cy - y * cx),
    )


def _compose(a: Transform, b: Transform) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """``a * b`` in double precision (pybullet's ``multiplyTransforms`` rounds to float32)."""
    r = _rotate(a[1], b[0])
    return (
        (a[0][0] + r[0], a[0][1] + r[1], a[0][2] + r[2]),
        _quat_mul(a[1], b[1]),
    )


def _invert(t: Transform) -> tuple[tuple[float, ...], tuple[float, ...]]:
    x, y, z, w = t[1]
    conj = (-x, -y, -z, w)
    p = _rotate(conj, t[0])
    return ((-p[0], -p[1], -p[2]), conj)


def _finite(value: Any, where: str) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{where}: expected a number, got {value!r}") from None
    if not math.isfinite(v):
        raise ValueError(f"{where}: expected a finite number, got {value!r}")
    return v


def _pose3(pose: Any, where: str) -> Pose:
    try:
        n = len(pose)
    except TypeError:
        raise ValueError(f"{where}: expected (x, y, yaw), got {pose!r}") from None
    if n != 3:
        raise ValueError(f"{where}: expected (x, y, yaw), got {n} numbers")
    return (
        _finite(pose[0], f"{where}[0]"),
        _finite(pose[1], f"{where}[1]"),
        _finite(pose[2], f"{where}[2]"),
    )


def _within(value: float, lower: float, upper: float, where: str) -> None:
    if not lower - JOINT_LIMIT_SLACK_M <= value <= upper + JOINT_LIMIT_SLACK_M:
        raise ValueError(f"{where}: {value:g} is outside the limits [{lower:g}, {upper:g}]")


def _ackermann(f: ForkliftSpec, steer_rad: float) -> tuple[float, float]:
    """(left, right) rear wheel angles (rad) of truck ``f`` for the centre-wheel steering
    angle ``steer_rad``: both wheel axles pass through the turning centre on the front axle
    line, each angle clipped to the steering joint limits."""
    if abs(steer_rad) < 1e-12:
        return (0.0, 0.0)
    centre_y = -f.wheelbase_m / math.tan(steer_rad)  # turning centre on the front axle line
    limit = f.max_steer_rad
    angles = []
    for wheel_y in (0.5 * f.rear_track_m, -0.5 * f.rear_track_m):
        angle = math.atan(f.wheelbase_m / (wheel_y - centre_y))
        angles.append(min(max(angle, -limit), limit))
    return (angles[0], angles[1])
