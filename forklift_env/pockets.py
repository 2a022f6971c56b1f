"""Where the fork blades are relative to a pallet: inside its pockets, clear of it.

Pure geometry on the truck's and the pallet's poses (m, rad); used by the env to attach
and release the pallet.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from forklift_env.models import ForkliftSpec, PalletModel
from planners.poses import Pose, compose, relative

#: The forks count as inside a pallet's pockets when each blade overlaps the pallet's
#: depth (along the entry direction) by at least this fraction of it.
POCKET_DEPTH_FRACTION = 0.5
#: Slack (m) on the vertical fit of the blades in the pockets.
VERTICAL_TOLERANCE_M = 1e-3
#: The forks are withdrawn when no blade comes closer than this to the pallet's footprint (m).
CLEAR_MARGIN_M = 0.02
#: Slack (m) of the distance bound that answers ``in_pockets`` and ``clear_of`` without the
#: edge tests when the blades are far from the pallet: far above the rounding of the poses.
FAR_SLACK_M = 1e-6


@dataclass(frozen=True)
class _Entry:
    """One way into a pallet: blades along the pallet's x (``short`` side, for an EPAL the
    800 mm face) or y (``long`` side). ``channels`` are the lateral (lo, hi) extents of the two pockets."""

    side: str
    half_depth_m: float
    half_lateral_m: float
    channels: tuple[tuple[float, float], tuple[float, float]]
    bottom_m: float
    top_m: float


def _entry(pallet: PalletModel, side: str) -> _Entry:
    centres = pallet.pocket_centres_m(side)
    half = 0.5 * pallet.pocket_width_m(side)
    bottom, top = pallet.pocket_height_m(side)
    along_x = side == "short"
    return _Entry(
        side=side,
        half_depth_m=0.5 * (pallet.length_m if along_x else pallet.width_m),
        half_lateral_m=0.5 * (pallet.width_m if along_x else pallet.length_m),
        channels=((centres[0] - half, centres[0] + half), (centres[1] - half, centres[1] + half)),
        bottom_m=bottom,
        top_m=top,
    )


def _clip_segment(
    p0: tuple[float, float], p1: tuple[float, float], half_u: float, half_v: float
) -> tuple[float, float] | None:
    """Parameters (t0, t1) of the part of segment p0-p1 inside |u| <= half_u, |v| <= half_v
    (Liang-Barsky), or None."""
    t0, t1 = 0.0, 1.0
    for start, delta, half in ((p0[0], p1[0] - p0[0], half_u), (p0[1], p1[1] - p0[1], half_v)):
        if delta == 0.0:
            if abs(start) > half:
                return None
            continue
        ta, tb = (-half - start) / delta, (half - start) / delta
        if ta > tb:
            ta, tb = tb, ta
        t0, t1 = max(t0, ta), min(t1, tb)
        if t0 > t1:
            return None
    return (t0, t1)


class PocketGeometry:
    """Where the fork blades of ``truck`` are relative to a ``pallet`` (truck frame as in
    ``models``).

    Each blade is the rectangle from the heel (``truck.heel_x_m``) to the tip, as wide as a
    fork, centred at +-spread/2. The blades are *in the pockets* of a pallet when, seen
    from above, both lie between the block rows (or columns) of the side they entered by,
    one per pocket, each overlapping the pallet's depth by ``POCKET_DEPTH_FRACTION``, and in
    height they fit the opening: undersides not below the pocket floor, top faces not above
    the underside of the deck (``VERTICAL_TOLERANCE_M`` of slack on both). They are *clear*
    of it when neither comes within ``CLEAR_MARGIN_M`` of its footprint.
    """

    def __init__(self, truck: ForkliftSpec, pallet: PalletModel) -> None:
        self.entries = {side: _entry(pallet, side) for side in pallet.entry_sides}
        self.pallet_half_m = (0.5 * pallet.length_m, 0.5 * pallet.width_m)
        self.heel_x_m = truck.heel_x_m
        self.tip_x_m = truck.fork_tip_x_m
        self.half_width_m = 0.5 * truck.fork_width_m
        self.thickness_m = truck.fork_thickness_m
        # every point where the edge tests can answer "in" or "not clear" lies within this
        # distance of the pallet's centre: the footprint grown by the clear margin, and
        # each entry's depth by its pockets' lateral extent
        hx, hy = self.pallet_half_m
        radii = [math.hypot(hx + CLEAR_MARGIN_M, hy + CLEAR_MARGIN_M)]
        for e in self.entries.values():
            lateral = max(abs(v) for channel in e.channels for v in channel)
            radii.append(math.hypot(e.half_depth_m, max(lateral, e.half_lateral_m)))
        self._pallet_radius_m = max(radii)
        self._blade_centre_x_m = 0.5 * (self.heel_x_m + self.tip_x_m)
        self._blade_half_length_m = 0.5 * abs(self.tip_x_m - self.heel_x_m)
        self._far_key: tuple[Pose, float, Pose] | None = None
        self._far = False

    def blades_far(self, truck_pose: Pose, spread_m: float, pallet_pose: Pose) -> bool:
        """True when no point of either blade comes near the pallet (the blades' bounding
        circle and the pallet's are apart by ``FAR_SLACK_M``): then the blades are not in
        its pockets and are clear of it, without the edge tests."""
        key = (truck_pose, spread_m, pallet_pose)
        if key == self._far_key:  # asked again for the same poses (a step asks twice)
            return self._far
        x, y, yaw = truck_pose
        cx = self._blade_centre_x_m
        dx = x + math.cos(yaw) * cx - pallet_pose[0]
        dy = y + math.sin(yaw) * cx - pallet_pose[1]
        reach = (
            math.hypot(self._blade_half_length_m, 0.5 * spread_m + self.half_width_m)
            + self._pallet_radius_m
            + FAR_SLACK_M
        )
        self._far_key, self._far = key, dx * dx + dy * dy > reach * reach
        return self._far

    def entry_for(self, truck_pose: Pose, pallet_pose: Pose) -> _Entry | None:
        """The side the forks point into (``short`` if they run along the pallet's x), or
        None when the pallet has no fork entry on that side."""
        d = truck_pose[2] - pallet_pose[2]
        return self.entries.get("short" if abs(math.cos(d)) >= abs(math.sin(d)) else "long")

    def _blade_edges(
        self, truck_pose: Pose, spread_m: float, pallet_pose: Pose, along_x: bool
    ) -> list[list[tuple[tuple[float, float], tuple[float, float]]]]:
        """Per blade, its two long edges in pallet coordinates (depth, lateral)."""
        blades = []
        for sign in (1.0, -1.0):
            edges = []
            for dy in (-self.half_width_m, self.half_width_m):
                y = sign * 0.5 * spread_m + dy
                ends = []
                for x in (self.heel_x_m, self.tip_x_m):
                    wx, wy, _ = compose(truck_pose, (x, y, 0.0))
                    px, py, _ = relative(pallet_pose, (wx, wy, 0.0))
                    ends.append((px, py) if along_x else (py, px))
                edges.append((ends[0], ends[1]))
            blades.append(edges)
        return blades

    def in_pockets(
        self, truck_pose: Pose, lift_m: float, spread_m: float, pallet_pose: Pose
    ) -> bool:
        """Both blades inside the two pockets of the pallet (see the class docstring)."""
        if self.blades_far(truck_pose, spread_m, pallet_pose):
            return False
        return self._edges_in_pockets(truck_pose, lift_m, spread_m, pallet_pose)

    def _edges_in_pockets(
        self, truck_pose: Pose, lift_m: float, spread_m: float, pallet_pose: Pose
    ) -> bool:
        """``in_pockets`` by the edge tests alone."""
        entry = self.entry_for(truck_pose, pallet_pose)
        if entry is None or lift_m < entry.bottom_m - VERTICAL_TOLERANCE_M:
            return False  # no pocket on that face, or below its floor (bottom boards)
        if lift_m + self.thickness_m > entry.top_m + VERTICAL_TOLERANCE_M:
            return False  # at or above the deck: the blades are not in the pockets
        along_x = entry.side == "short"
        used: set[int] = set()
        min_depth = POCKET_DEPTH_FRACTION * 2.0 * entry.half_depth_m
        for edges in self._blade_edges(truck_pose, spread_m, pallet_pose, along_x):
            channel: int | None = None
            for p0, p1 in edges:
                clip = _clip_segment(p0, p1, entry.half_depth_m, math.inf)
                if clip is None:
                    return False
                t0, t1 = clip
                if abs((p1[0] - p0[0]) * (t1 - t0)) < min_depth:
                    return False
                for t in (t0, t1):
                    lateral = p0[1] + t * (p1[1] - p0[1])
                    inside = [i for i, (lo, hi) in enumerate(entry.channels) if lo <= lateral <= hi]
                    if not inside or (channel is not None and inside[0] != channel):
                        return False
                    channel = inside[0]
            if channel is None or channel in used:
                return False
            used.add(channel)
        return True

    def clear_of(self, truck_pose: Pose, spread_m: float, pallet_pose: Pose) -> bool:
        """No blade within ``CLEAR_MARGIN_M`` of the pallet's footprint (seen from above)."""
        if self.blades_far(truck_pose, spread_m, pallet_pose):
            return True
        return self._edges_clear_of(truck_pose, spread_m, pallet_pose)

    def _edges_clear_of(self, truck_pose: Pose, spread_m: float, pallet_pose: Pose) -> bool:
        """``clear_of`` by the edge tests alone."""
        hx, hy = self.pallet_half_m[0] + CLEAR_MARGIN_M, self.pallet_half_m[1] + CLEAR_MARGIN_M
        for edges in self._blade_edges(truck_pose, spread_m, pallet_pose, along_x=True):
            for p0, p1 in edges:
                if _clip_segment(p0, p1, hx, hy) is not None:
                    return False
        # a blade lying across the pallet without an edge inside is impossible: the
        # blades are narrower than the pallet in both directions
        return True
