"""Rasterisation of solids into the bitmaps of the thesis's grasp method (thesis ch. 3-4).

One import for the whole rasterisation API, which lives in four modules by what they hold:

- ``planners.grid``: the ``Grid`` (cells ``[i, j]``, i along x, j along y), height
  ``Band`` s, exterior boundaries and contour lengths;
- ``planners.rasterise``: conservative rasterisation of boxes, prisms and meshes, per band;
- ``planners.scene_bitmaps``: the scene's E* and AE* with the weights ``V_M`` and ``V_FM``
  (``SceneSolid``, ``SceneWeights``, ``rasterise_scene``);
- ``planners.robot_kernels``: the robot's A* with its grasp zone FA and sound margins
  (``RobotMargins``, ``RobotKernels``, ``robot_kernels``).
"""

from __future__ import annotations

from planners.grid import (
    ALL_HEIGHTS,
    EIGHT,
    FOUR,
    ArrayLike2,
    Band,
    Grid,
    bands_from_breaks,
    contour_length,
    exterior_boundary,
)
from planners.poses import BoolArray, IntArray
from planners.rasterise import (
    Prism,
    Shape,
    convex_batch_columns,
    grasp_segments,
    outside_polygon,
    rasterise_convex_batch,
    rasterise_polygons,
    rasterise_shape,
    shape_polygons,
    z_range,
)
from planners.robot_kernels import (
    NO_MARGINS,
    RobotKernels,
    RobotMargins,
    RobotParts,
    orientations,
    robot_kernels,
    shape_radius,
)
from planners.scene_bitmaps import (
    DEFAULT_WEIGHTS,
    ROLES,
    SceneBitmaps,
    SceneSolid,
    SceneWeights,
    rasterise_scene,
)

__all__ = [
    "ALL_HEIGHTS",
    "DEFAULT_WEIGHTS",
    "EIGHT",
    "FOUR",
    "NO_MARGINS",
    "ROLES",
    "ArrayLike2",
    "Band",
    "BoolArray",
    "Grid",
    "IntArray",
    "Prism",
    "RobotKernels",
    "RobotMargins",
    "RobotParts",
    "SceneBitmaps",
    "SceneSolid",
    "SceneWeights",
    "Shape",
    "bands_from_breaks",
    "contour_length",
    "exterior_boundary",
    "grasp_segments",
    "orientations",
    "outside_polygon",
    "convex_batch_columns",
    "rasterise_convex_batch",
    "rasterise_polygons",
    "rasterise_scene",
    "rasterise_shape",
    "robot_kernels",
    "shape_polygons",
    "shape_radius",
    "z_range",
]
