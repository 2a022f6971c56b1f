"""Top views of an episode drawn in tiles: the static floor once, moving bodies' tiles anew.

The world's top camera is orthographic and straight down, so a body covers only the pixels
below its bounding box. ``TopView`` splits the picture into tiles (``World.render`` with a
``region``): every tile is rendered once with the moving bodies hidden (the static floor),
and for each frame only the tiles that the moving bodies' boxes (grown by a margin) reach
are rendered again, with everything in them. A tile no moving body reaches holds exactly
the static floor's pixels, so every frame equals the picture rendered tile by tile from
scratch, bit for bit (``render_all`` is that reference; a test compares them), at the cost
of a few small tiles instead of the whole floor.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray

from forklift_env.world import World

#: Side (px) of the square tiles of the top view.
TILE_PX = 50
#: Growth (m) of the moving bodies' boxes when choosing the tiles to render again (their
#: pictures may reach a little past the collision boxes pybullet reports).
BODY_MARGIN_M = 0.3


def top_pixel(
    bounds: tuple[float, float, float, float], width: int, height: int, x: float, y: float
) -> tuple[float, float]:
    """Pixel (u right, v down) of floor point (x, y) in the world's top camera: the whole
    floor centred, orthographic, +x right and +y up."""
    xmin, ymin, xmax, ymax = bounds
    aspect = width / height
    half_w = max(0.5 * (xmax - xmin), 0.5 * (ymax - ymin) * aspect)
    half_h = half_w / aspect
    cx, cy = 0.5 * (xmin + xmax), 0.5 * (ymin + ymax)
    return (0.5 * width * (1.0 + (x - cx) / half_w), 0.5 * height * (1.0 - (y - cy) / half_h))


class TopView:
    """Top views (height, width, 3) uint8 of ``world`` with the ``moving`` bodies (names).

    The static tiles are rendered on the first ``render`` (the bodies not in ``moving``
    must not move afterwards). ``render()`` is the current picture; ``tiles_rendered``
    counts the tiles drawn so far.
    """

    def __init__(
        self, world: World, width: int, height: int, moving: Sequence[str], tile_px: int = TILE_PX
    ) -> None:
        self.world = world
        self.width, self.height = int(width), int(height)
        self.moving = tuple(moving)
        self.tile_px = int(tile_px)
        self.tiles_rendered = 0
        self._static: NDArray[np.uint8] | None = None

    def _tiles(self) -> list[tuple[int, int, int, int]]:
        t = self.tile_px
        return [
            (u, v, min(u + t, self.width), min(v + t, self.height))
            for v in range(0, self.height, t)
            for u in range(0, self.width, t)
        ]

    def _draw(
        self,
        image: NDArray[np.uint8],
        tiles: Sequence[tuple[int, int, int, int]],
        hidden: Sequence[str],
    ) -> None:
        for u0, v0, u1, v1 in tiles:
            image[v0:v1, u0:u1] = self.world.render(
                "top", self.width, self.height, region=(u0, v0, u1, v1), hidden=hidden
            )
            self.tiles_rendered += 1

    def render_all(self, hidden: Sequence[str] = ()) -> NDArray[np.uint8]:
        """Every tile rendered now (the reference the frames equal)."""
        image = np.zeros((self.height, self.width, 3), dtype=np.uint8)
        self._draw(image, self._tiles(), hidden)
        return image

    def _moving_tiles(self) -> list[tuple[int, int, int, int]]:
        """The tiles that the moving bodies' boxes, grown by BODY_MARGIN_M, reach."""
        bounds = self.world.scene.bounds
        reached: list[tuple[int, int, int, int]] = []
        boxes = []
        for name in self.moving:
            lo, hi = self.world.aabb(name)
            x0, y0 = lo[0] - BODY_MARGIN_M, lo[1] - BODY_MARGIN_M
            x1, y1 = hi[0] + BODY_MARGIN_M, hi[1] + BODY_MARGIN_M
            ua, va = top_pixel(bounds, self.width, self.height, x0, y1)
            ub, vb = top_pixel(bounds, self.width, self.height, x1, y0)
            boxes.append((math.floor(ua), math.floor(va), math.ceil(ub), math.ceil(vb)))
        for tile in self._tiles():
            u0, v0, u1, v1 = tile
            if any(ua < u1 and u0 < ub and va < v1 and v0 < vb for ua, va, ub, vb in boxes):
                reached.append(tile)
        return reached

    def render(self) -> NDArray[np.uint8]:
        """The current top view: the static tiles with the moving bodies' tiles drawn anew."""
        if self._static is None:
            self._static = self.render_all(hidden=self.moving)
        image = self._static.copy()
        self._draw(image, self._moving_tiles(), ())
        return image
