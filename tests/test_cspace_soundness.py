"""Adversarial soundness of the navigation C-space: poses next to contact.

Thousands of poses within half a cell and half an orientation step of a grid configuration
on the border of the free set (free, with an occupied neighbour in x, y or θ): every one the
C-space calls free must be free by the exact 3-D box test. Without the rotation-sweep
margin (or the translation margin) of ``planners.collision.soundness_margins`` some of them
touch.
"""

from __future__ import annotations

import math

import numpy as np

from forklift_env.models import FORKLIFT
from planners.box_collision import BoxCollisionTest
from planners.collision import build_cspace
from planners.geometry import Box
from planners.pallet_grasps import forklift_bands
from planners.raster import Grid

#: Few orientations: a wide orientation step, where a missing rotation margin shows.
N_THETA = 32
RESOLUTION_M = 0.1
SAMPLES = 4000


def test_poses_next_to_contact_that_the_cspace_calls_free_touch_nothing() -> None:
    bounds = (-4.0, -4.0, 4.0, 4.0)
    solids = [
        Box((2.2, 0.0, 1.0), (0.2, 5.0, 2.0), 0.0, name="wall"),
        Box((-1.5, 2.4, 0.5), (0.6, 0.6, 1.0), 0.4, name="column"),
        Box((-2.0, -2.6, 0.07), (1.2, 0.8, 0.144), 0.0, name="low_box"),  # pallet-high
    ]
    robot = FORKLIFT.parts(FORKLIFT.insert_lift_m, FORKLIFT.spread_min_m)
    grid = Grid.covering(bounds, RESOLUTION_M)
    cs = build_cspace(robot, solids, grid, N_THETA, (FORKLIFT.spread_min_m,), forklift_bands(robot))
    exact = BoxCollisionTest(robot, solids, clearance_m=0.0, bounds=bounds)

    free = np.stack([cs.free_mask(m) for m in range(N_THETA)])  # (M, nx, ny)
    blocked_neighbour = np.zeros_like(free)
    for axis, shift in ((0, 1), (0, -1), (1, 1), (1, -1), (2, 1), (2, -1)):
        blocked_neighbour |= ~np.roll(free, shift, axis=axis)
    border = free & blocked_neighbour
    border[:, [0, -1], :] = False
    border[:, :, [0, -1]] = False
    m, i, j = np.nonzero(border)
    assert m.size > SAMPLES  # plenty of configurations next to contact

    rng = np.random.default_rng(0)
    pick = rng.choice(m.size, SAMPLES, replace=False)
    centres = np.column_stack(
        [
            grid.origin_m[0] + (i[pick] + 0.5) * RESOLUTION_M,
            grid.origin_m[1] + (j[pick] + 0.5) * RESOLUTION_M,
            cs.thetas_rad[m[pick]],
        ]
    )
    half_step = math.pi / N_THETA
    jitter = rng.uniform(-1.0, 1.0, (SAMPLES, 3)) * (
        0.5 * RESOLUTION_M * (1 - 1e-9),
        0.5 * RESOLUTION_M * (1 - 1e-9),
        half_step * (1 - 1e-9),
    )
    poses = centres + jitter
    called_free = cs.are_free(poses)
    assert called_free.all()  # the jitter stays within the looked-up cell and orientation
    touching = ~exact.are_free(poses)
    assert not touching.any(), (
        f"{int(touching.sum())} of {SAMPLES} poses called free touch a solid, "
        f"e.g. {poses[touching][0].tolist()}"
    )
