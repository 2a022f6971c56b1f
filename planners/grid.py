"""The grid of the thesis's bitmaps, its height bands and the bitmap morphology.

A floor region is a ``Grid``: ``shape = (nx, ny)`` square cells of side ``resolution_m``;
array index ``[i, j]`` is the cell ``[x0 + i r, x0 + (i + 1) r] x [y0 + j r, y0 + (j + 1) r]``
(index i along x, j along y, ``origin_m = (x0, y0)`` the lower-left corner of cell (0, 0)).
A configuration "at cell (i, j)" puts the body's origin at that cell's centre.

The scene is cut into height ``Band`` s (z intervals); a solid takes part in every band its
z-range overlaps (open intervals: solids whose z-ranges only touch are not in contact).

The exterior boundary of a set X is the boundary of its complement: the cells outside X that
touch X in the 8-neighbourhood (so corner contacts count). The contour length ``len(∂X*)``
is the number of cells of X with a 4-neighbour outside X.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from planners.poses import BoolArray, FloatArray, IntArray

#: 8-neighbourhood structuring element.
EIGHT = np.ones((3, 3), dtype=bool)
#: 4-neighbourhood structuring element.
FOUR = ndimage.generate_binary_structure(2, 1)


@dataclass(frozen=True)
class Grid:
    """A regular grid on the floor.

    origin_m : (x0, y0) in metres, the lower-left corner of cell (0, 0).
    resolution_m : cell side in metres (> 0).
    shape : (nx, ny) cells; arrays on the grid are indexed ``[i, j]``, i along x, j along y.
    """

    origin_m: tuple[float, float]
    resolution_m: float
    shape: tuple[int, int]

    def __post_init__(self) -> None:
        r = float(self.resolution_m)
        if not math.isfinite(r) or r <= 0.0:
            raise ValueError(f"resolution_m must be a positive finite number, got {r!r}")
        if len(self.shape) != 2 or min(int(s) for s in self.shape) < 1:
            raise ValueError(f"shape must be two positive integers, got {self.shape!r}")
        if not all(math.isfinite(float(v)) for v in self.origin_m):
            raise ValueError(f"origin_m must be finite, got {self.origin_m!r}")
        object.__setattr__(self, "origin_m", (float(self.origin_m[0]), float(self.origin_m[1])))
        object.__setattr__(self, "resolution_m", r)
        object.__setattr__(self, "shape", (int(self.shape[0]), int(self.shape[1])))

    @classmethod
    def covering(
        cls, bounds_m: Sequence[float], resolution_m: float, *, square: bool = False
    ) -> Grid:
        """The grid whose cells cover ``bounds_m = (xmin, ymin, xmax, ymax)`` from its corner.

        With ``square`` the grid has ``N x N`` cells, N covering the longer side.
        """
        xmin, ymin, xmax, ymax = (float(v) for v in bounds_m)
        if not all(math.isfinite(v) for v in (xmin, ymin, xmax, ymax)):
            raise ValueError(f"bounds_m must be finite, got {bounds_m!r}")
        if xmax <= xmin or ymax <= ymin:
            raise ValueError(f"bounds_m must have xmax > xmin and ymax > ymin, got {bounds_m!r}")
        r = float(resolution_m)
        if not math.isfinite(r) or r <= 0.0:
            raise ValueError(f"resolution_m must be a positive finite number, got {r!r}")
        nx = max(1, math.ceil((xmax - xmin) / r - 1e-9))
        ny = max(1, math.ceil((ymax - ymin) / r - 1e-9))
        if square:
            nx = ny = max(nx, ny)
        return cls((xmin, ymin), r, (nx, ny))

    @property
    def bounds_m(self) -> tuple[float, float, float, float]:
        """(xmin, ymin, xmax, ymax) of the grid in metres."""
        x0, y0 = self.origin_m
        r = self.resolution_m
        return (x0, y0, x0 + self.shape[0] * r, y0 + self.shape[1] * r)

    def centres_x(self) -> FloatArray:
        """(nx,) x of the cell centres (m)."""
        return np.asarray(
            self.origin_m[0] + (np.arange(self.shape[0]) + 0.5) * self.resolution_m, dtype=float
        )

    def centres_y(self) -> FloatArray:
        """(ny,) y of the cell centres (m)."""
        return np.asarray(
            self.origin_m[1] + (np.arange(self.shape[1]) + 0.5) * self.resolution_m, dtype=float
        )

    def cell_centre(self, i: float, j: float) -> tuple[float, float]:
        """World (x, y) in metres of the centre of cell (i, j)."""
        r = self.resolution_m
        return (self.origin_m[0] + (i + 0.5) * r, self.origin_m[1] + (j + 0.5) * r)

    def cell_of(self, xy: ArrayLike2) -> IntArray:
        """(k, 2) int indices (i, j) of the cells containing the points ``xy`` (k, 2) in metres.

        The cell containing a point is the one whose centre is nearest (L-inf). Points outside
        the grid get indices outside ``[0, nx) x [0, ny)``.
        """
        p = np.atleast_2d(np.asarray(xy, dtype=float))
        ij = np.floor((p - np.asarray(self.origin_m)) / self.resolution_m)
        return ij.astype(np.int64)


ArrayLike2 = FloatArray | Sequence[Sequence[float]] | Sequence[float]


@dataclass(frozen=True)
class Band:
    """A height band [z_min_m, z_max_m) in metres (infinite ends allowed)."""

    z_min_m: float
    z_max_m: float
    name: str = ""

    def __post_init__(self) -> None:
        if not self.z_max_m > self.z_min_m:
            raise ValueError(f"band needs z_max_m > z_min_m, got {self.z_min_m}, {self.z_max_m}")

    def overlaps(self, z_min_m: float, z_max_m: float) -> bool:
        """True when the open z-range (z_min_m, z_max_m) overlaps this band."""
        return z_min_m < self.z_max_m and z_max_m > self.z_min_m


ALL_HEIGHTS = (Band(-math.inf, math.inf, "all"),)


def bands_from_breaks(breaks_m: Sequence[float], names: Sequence[str] = ()) -> tuple[Band, ...]:
    """Bands that partition the z axis at the increasing heights ``breaks_m`` (m).

    ``k`` breaks give ``k + 1`` bands, from -inf to +inf. A partition is what makes the band
    test sound: two solids whose z-ranges overlap share at least one band.
    """
    b = [float(v) for v in breaks_m]
    if any(not math.isfinite(v) for v in b) or any(
        b2 <= b1 for b1, b2 in zip(b, b[1:], strict=False)
    ):
        raise ValueError(f"breaks_m must be finite and strictly increasing, got {breaks_m!r}")
    edges = [-math.inf, *b, math.inf]
    labels = list(names) if names else [f"band{k}" for k in range(len(edges) - 1)]
    if len(labels) != len(edges) - 1:
        raise ValueError(f"names needs {len(edges) - 1} entries, got {len(labels)}")
    return tuple(Band(lo, hi, n) for lo, hi, n in zip(edges[:-1], edges[1:], labels, strict=False))


# ---------------------------------------------------------------------------------------------
# Boundaries and contour lengths


def exterior_boundary(mask: BoolArray) -> BoolArray:
    """Exterior boundary ∂ᵉX of a bitmap: cells outside X with an 8-neighbour in X.

    mask : (nx, ny) bool. Returns (nx, ny) bool (one cell thick). The 3 x 3 dilation is
    separable: along x, then along y (nothing beyond the array).
    """
    m = np.asarray(mask, dtype=bool)
    along_x = m.copy()
    along_x[1:] |= m[:-1]
    along_x[:-1] |= m[1:]
    grown = along_x.copy()
    grown[:, 1:] |= along_x[:, :-1]
    grown[:, :-1] |= along_x[:, 1:]
    return grown & ~m


def contour_length(mask: BoolArray) -> int:
    """``len(∂X*)``: the number of cells of X with a 4-neighbour outside X (or off the array)."""
    m = np.asarray(mask, dtype=bool)
    if not m.any():
        return 0
    inner = m.copy()  # cells whose four neighbours are in X (none off the array)
    inner[1:] &= m[:-1]
    inner[:-1] &= m[1:]
    inner[:, 1:] &= m[:, :-1]
    inner[:, :-1] &= m[:, 1:]
    inner[0] = inner[-1] = False
    inner[:, 0] = inner[:, -1] = False
    return int(np.count_nonzero(m & ~inner))
