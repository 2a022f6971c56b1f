"""Solid primitives shared by the scene, the simulator and the rasteriser.

Everything that stands in the warehouse is a union of oriented boxes (``Box``) or a
triangle mesh (``Mesh``), expressed in a frame with x, y on the floor and z up. Poses on
the floor are ``(x, y, yaw)`` in metres and radians, yaw counter-clockwise from +x; their
algebra (``compose``, ``relative``, ``wrap_angle``) lives in ``planners.poses`` and is
re-exported here.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field, fields

import numpy as np
from numpy.typing import NDArray

from planners.poses import FloatArray, compose, relative, wrap_angle

__all__ = [
    "Box",
    "FloatArray",
    "Mesh",
    "Solid",
    "bounds_xy",
    "boxes_placed",
    "compose",
    "relative",
    "rotation_2d",
    "wrap_angle",
]


def rotation_2d(yaw_rad: float) -> FloatArray:
    """(2, 2) rotation matrix for a counter-clockwise angle ``yaw_rad``."""
    c, s = np.cos(yaw_rad), np.sin(yaw_rad)
    return np.array([[c, -s], [s, c]])


@dataclass(frozen=True)
class Box:
    """An oriented box: centre (m), full size (m) and yaw (rad) about the vertical axis.

    ``name`` labels the part (``"block_0_1"``, ``"fork_left"``), ``role`` tags it for the
    rasteriser (``"solid"``; robot parts may use ``"grasp"`` faces through ``grasp_faces``).
    ``grasp_faces`` lists the box faces (``"+x"``, ``"-x"``, ``"+y"``, ``"-y"``) that belong
    to a grasp zone (FA on a robot, FM on an object), in the box's own frame.
    ``grasp_weight`` scales the zone's weight (V_A on a robot: ``ceil(grasp_weight · V_A)``),
    so one robot can have several levels of grasp zone (thesis §4.3.2: fingertips weighted
    above the inner faces of the fingers).
    """

    center_m: tuple[float, float, float]
    size_m: tuple[float, float, float]
    yaw_rad: float = 0.0
    name: str = ""
    grasp_faces: tuple[str, ...] = field(default=())
    grasp_weight: float = 1.0

    def __hash__(self) -> int:
        """The hash of the fields (as the dataclass's own), computed once per box: boxes key
        many caches, a plan hashing each of its boxes hundreds of times."""
        known: int | None = self.__dict__.get("_hash")
        if known is None:
            known = hash(tuple(getattr(self, f.name) for f in fields(self)))
            self.__dict__["_hash"] = known  # not a field, and never pickled
        return known

    def __getstate__(self) -> dict[str, object]:
        """The box's attributes without its hash (string hashes differ between processes)."""
        state = dict(self.__dict__)
        state.pop("_hash", None)
        return state

    @property
    def z_min_m(self) -> float:
        return self.center_m[2] - 0.5 * self.size_m[2]

    @property
    def z_max_m(self) -> float:
        return self.center_m[2] + 0.5 * self.size_m[2]

    def footprint(self) -> FloatArray:
        """(4, 2) corners of the box seen from above, counter-clockwise, in metres (a new
        array each call; computed once per box, a scene's boxes being asked many times)."""
        corners = self.__dict__.get("_corners")
        if corners is None:
            hx, hy = 0.5 * self.size_m[0], 0.5 * self.size_m[1]
            local = np.array([[-hx, -hy], [hx, -hy], [hx, hy], [-hx, hy]])
            corners = local @ rotation_2d(self.yaw_rad).T + np.asarray(self.center_m[:2])
            self.__dict__["_corners"] = corners  # not a field: equality and keys ignore it
        return corners.copy()

    def face_segment(self, face: str) -> FloatArray:
        """(2, 2) end points (m) of one vertical face seen from above (``"+x"`` etc.)."""
        c = self.footprint()
        segments = {"-y": (0, 1), "+x": (1, 2), "+y": (2, 3), "-x": (3, 0)}
        if face not in segments:
            raise ValueError(f"face must be one of {sorted(segments)}, got {face!r}")
        i, j = segments[face]
        return np.stack([c[i], c[j]])

    def placed(self, pose: Sequence[float], z_offset_m: float = 0.0) -> Box:
        """This box (given in a body frame) moved to the floor pose ``pose`` = (x, y, yaw)."""
        x, y, _ = compose(pose, (self.center_m[0], self.center_m[1], 0.0))
        return Box(
            center_m=(x, y, self.center_m[2] + z_offset_m),
            size_m=self.size_m,
            yaw_rad=float(wrap_angle(self.yaw_rad + pose[2])),
            name=self.name,
            grasp_faces=self.grasp_faces,
            grasp_weight=self.grasp_weight,
        )

    def corners_3d(self) -> FloatArray:
        """(8, 3) corners in metres: the four footprint corners at z_min, then at z_max."""
        f = self.footprint()
        lo = np.column_stack([f, np.full(4, self.z_min_m)])
        hi = np.column_stack([f, np.full(4, self.z_max_m)])
        return np.vstack([lo, hi])


@dataclass(frozen=True, eq=False)
class Mesh:
    """A triangle mesh in world coordinates: ``vertices_m`` (n, 3) float, ``faces`` (m, 3) int."""

    vertices_m: FloatArray
    faces: NDArray[np.int64]
    name: str = ""

    @property
    def z_min_m(self) -> float:
        return float(self.vertices_m[:, 2].min())

    @property
    def z_max_m(self) -> float:
        return float(self.vertices_m[:, 2].max())


Solid = Box | Mesh


def boxes_placed(boxes: Iterable[Box], pose: Sequence[float], z_offset_m: float = 0.0) -> list[Box]:
    """Every box of a body moved to the floor pose ``pose``."""
    return [b.placed(pose, z_offset_m) for b in boxes]


def bounds_xy(solids: Iterable[Solid]) -> tuple[float, float, float, float]:
    """(xmin, ymin, xmax, ymax) in metres of the footprints of ``solids``."""
    pts = [s.footprint() if isinstance(s, Box) else s.vertices_m[:, :2] for s in solids]
    if not pts:
        raise ValueError("solids is empty")
    allp = np.vstack(pts)
    return (
        float(allp[:, 0].min()),
        float(allp[:, 1].min()),
        float(allp[:, 0].max()),
        float(allp[:, 1].max()),
    )
