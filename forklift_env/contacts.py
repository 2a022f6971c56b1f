"""The swept contact check of one env step, through the pybullet world.

``ContactMonitor`` does a broad phase on axis-aligned boxes of the truck (and the carried
pallet) against every body, then conservative advancement between the poses of the step,
asking ``World`` for closest points only where something is near.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import NamedTuple

from forklift_env.frames import rectangle_union, truck_rectangle, world_aabb
from forklift_env.kinematics import arc_end
from forklift_env.scene import Scene
from forklift_env.world import CONTACT_DISTANCE_M, FORKLIFT_NAME, PALLET_PREFIX, Contact, World
from planners.poses import Pose, compose, wrap_angle

#: A world-axis box (xmin, ymin, xmax, ymax) in m.
Box = tuple[float, float, float, float]

#: Conservative advancement never moves less than this (m) between two contact queries;
#: thinner than any part in the warehouse (the thinnest, a pallet board, is 22 mm).
MIN_ADVANCE_M = 0.005
#: The broad phase remembers a box around a step's swept box with nothing near (no body's
#: box within the margin): the next steps inside it need no broad phase. The box stops this
#: far (m) short of the margin around the nearest bodies, so that the broad phase's own
#: sums (a side plus the margin) find nothing in it whatever their rounding; a body counts
#: as beside a side when it is nearer than half this beyond the margin.
FREE_BOX_GAP_M = 1e-6
#: Links of the truck that may touch the pallet they are engaged in (their blades only).
FORK_LINKS = frozenset({"fork_left", "fork_right"})
#: A fork link's contact with the engaged pallet counts when its point lies this far (m)
#: above the blade's top face: it is the fork's shank, not its blade, that touches.
SHANK_TOLERANCE_M = 0.005


def _grown_along(
    axis: int, bodies: Sequence[Box], box: Box, floor: Box, m: float, band: float
) -> tuple[float, float]:
    """The two sides of ``box`` along ``axis`` (0: x, 1: y), each moved out up to ``m``
    short of the nearest of ``bodies`` beside it (a body nearer than ``band`` across the
    other axis) and no farther than the ``floor``'s edge (a side already beyond it stays)."""
    other = 1 - axis
    lo, hi = box[axis], box[axis + 2]
    across_lo, across_hi = box[other] - band, box[other + 2] + band
    low, high = min(lo, floor[axis]), max(hi, floor[axis + 2])
    for body in bodies:
        if body[other] <= across_hi and body[other + 2] >= across_lo:  # beside the box
            if body[axis + 2] < lo:
                low = max(low, body[axis + 2] + m)
            elif body[axis] > hi:
                high = min(high, body[axis] - m)
    return min(lo, low), max(hi, high)


class MovingState(NamedTuple):
    """The bodies that move in one step: truck pose and joints, the carried pallet (its
    pose relative to the truck and the height of its underside), and what may touch."""

    pose: Pose
    lift_m: float
    spread_m: float
    steer_rad: float
    wheel_angle_rad: float
    carried: Pose | None
    carried_z_m: float
    forks_engaged: bool


class ContactMonitor:
    """The contact check of a step, swept over the motion between its two states.

    Broad phase: each static body's axis-aligned box (from the world, once; the task
    pallet's from its pose when it is not carried) against the box of the truck's
    bounding rectangle (and the carried pallet's) grown by ``margin_m``. Bodies outside
    are farther than ``margin_m`` and are not queried at all. Narrow phase: pybullet
    closest points closer than ``margin_m`` between the truck (every link) and the
    carried pallet and the candidate bodies. Any pair closer than the world's
    ``CONTACT_DISTANCE_M`` is a contact, except the fork links with the task pallet while
    the blades are in its pockets (or carry it).

    Swept motion: every point of the moving bodies travels at most ``bound`` metres in a
    step (``|ds| + r_max |dyaw| + |dlift| + |dspread| / 2``). With clearance ``d0`` at the
    start and ``d1`` at the end nothing can be touched in between when ``d0 + d1 >= bound``;
    otherwise the monitor advances from the start by the current clearance (never less
    than ``MIN_ADVANCE_M``) and queries again (conservative advancement), so a thin wall
    cannot be tunnelled through at any speed.
    """

    def __init__(self, world: World, scene: Scene, margin_m: float) -> None:
        self.world = world
        self._free_box: Box | None = None  # nothing comes within margin_m of it
        self._margin_m = margin_m
        self.task_body = PALLET_PREFIX + scene.task.pallet
        self.truck_rect_m = truck_rectangle(scene.forklift.model)
        self.floor_m: Box = scene.bounds
        self.fork_thickness_m = scene.forklift.model.fork_thickness_m
        pallet = scene.task_pallet.model
        self.pallet_half_m = (0.5 * pallet.length_m, 0.5 * pallet.width_m)
        self.static: list[tuple[str, float, float, float, float]] = []
        for name in world.body_names:
            if name in (FORKLIFT_NAME, "floor", self.task_body):
                continue
            lo, hi = world.aabb(name)
            self.static.append((name, float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1])))
        self.task_aabb: tuple[float, float, float, float] | None = None
        self.clearance_m = 0.0
        self._boxes: dict[tuple[Pose, tuple[float, float, float, float]], Box] = {}
        self._synced: MovingState | None = None

    @property
    def margin_m(self) -> float:
        """Distance (m) within which the broad phase keeps bodies and the narrow phase
        measures clearances."""
        return self._margin_m

    @margin_m.setter
    def margin_m(self, value: float) -> None:
        self._margin_m = value
        self._free_box = None

    # ------------------------------------------------------------------ geometry

    def place_task_pallet(self, pose: Pose) -> None:
        """The task pallet rests on the floor at ``pose``: a static body again."""
        self.world.set_pallet(self.task_body[len(PALLET_PREFIX) :], pose, 0.0)
        hx, hy = self.pallet_half_m
        self.task_aabb = world_aabb(pose, (-hx, hx, -hy, hy))
        self._free_box = None

    def carry_task_pallet(self) -> None:
        """The task pallet is carried: it moves with the truck from now on."""
        self.task_aabb = None

    def rectangle(self, state: MovingState) -> tuple[float, float, float, float]:
        """Truck-frame rectangle covering the truck and its load."""
        if state.carried is None:
            return self.truck_rect_m
        hx, hy = self.pallet_half_m
        corners = [
            compose(state.carried, (sx * hx, sy * hy, 0.0))[:2]
            for sx in (-1.0, 1.0)
            for sy in (-1.0, 1.0)
        ]
        return rectangle_union(self.truck_rect_m, corners)

    def box(self, pose: Pose, rect: tuple[float, float, float, float]) -> Box:
        """World box (xmin, ymin, xmax, ymax) of truck-frame rectangle ``rect`` at ``pose``
        (the last few are kept: consecutive steps share their poses)."""
        key = (pose, rect)
        box = self._boxes.get(key)
        if box is None:
            if len(self._boxes) >= 4:
                self._boxes.clear()
            box = self._boxes[key] = world_aabb(pose, rect)
        return box

    def candidates(self, boxes: Sequence[tuple[float, float, float, float]]) -> tuple[str, ...]:
        """Bodies whose boxes come within ``margin_m`` of any of ``boxes``."""
        m = self.margin_m
        x0 = min(b[0] for b in boxes) - m
        y0 = min(b[1] for b in boxes) - m
        x1 = max(b[2] for b in boxes) + m
        y1 = max(b[3] for b in boxes) + m
        out = [
            name
            for name, a0, b0, a1, b1 in self.static
            if a0 <= x1 and a1 >= x0 and b0 <= y1 and b1 >= y0
        ]
        t = self.task_aabb
        if t is not None and t[0] <= x1 and t[2] >= x0 and t[1] <= y1 and t[3] >= y0:
            out.append(self.task_body)
        return tuple(out)

    def swept_candidates(self, swept: Box) -> tuple[str, ...]:
        """``candidates((swept,))``, answered without a look at the bodies while ``swept``
        lies inside a box that was found to have nothing within ``margin_m``."""
        free = self._free_box
        if free is not None and (
            free[0] <= swept[0]
            and free[1] <= swept[1]
            and swept[2] <= free[2]
            and swept[3] <= free[3]
        ):
            return ()
        names = self.candidates((swept,))
        if not names:  # remember the largest box around it with nothing within the margin
            grown = self.free_box_around(swept)
            if not self.candidates((grown,)):
                self._free_box = grown
        return names

    def free_box_around(self, swept: Box) -> Box:
        """A box containing ``swept`` (which has no body within ``margin_m``) grown as far
        as the bodies let it: on every side by the same amount first, up to the margin
        around the nearest body (less ``FREE_BOX_GAP_M``), then each side in turn as far
        as the bodies beside it let it; no side beyond the floor's edge (a free step does
        not leave the floor). The bodies are the static ones and the task pallet where it
        rests."""
        m = self.margin_m + FREE_BOX_GAP_M  # where a side stops short of a body
        band = self.margin_m + 0.5 * FREE_BOX_GAP_M  # a body nearer across an axis is beside
        bodies = [body[1:] for body in self.static]
        if self.task_aabb is not None:
            bodies.append(self.task_aabb)
        x0, y0, x1, y1 = swept
        f0, g0, f1, g1 = self.floor_m
        # the same growth on every side: a body's box and the grown box meet when the
        # growth reaches their larger gap along the two axes
        grow = max(x0 - f0, y0 - g0, f1 - x1, g1 - y1, 0.0)
        for a0, b0, a1, b1 in bodies:
            grow = min(grow, max(a0 - x1, x0 - a1, b0 - y1, y0 - b1) - m)
        grow = max(grow, 0.0)
        x0, y0 = max(x0 - grow, min(x0, f0)), max(y0 - grow, min(y0, g0))
        x1, y1 = min(x1 + grow, max(x1, f1)), min(y1 + grow, max(y1, g1))
        # then each side in turn, up to the nearest body beside it
        x0, x1 = _grown_along(0, bodies, (x0, y0, x1, y1), self.floor_m, m, band)
        y0, y1 = _grown_along(1, bodies, (x0, y0, x1, y1), self.floor_m, m, band)
        return (x0, y0, x1, y1)

    # ------------------------------------------------------------------ queries

    def sync(self, state: MovingState) -> None:
        """Put the pybullet bodies where ``state`` says (only if they moved)."""
        if state == self._synced:
            return
        self.world.set_forklift(
            state.pose,
            state.lift_m,
            state.spread_m,
            min(max(state.steer_rad, -self.world.max_steer_rad), self.world.max_steer_rad),
            state.wheel_angle_rad,
        )
        if state.carried is not None:
            x, y, yaw = compose(state.pose, state.carried)
            self.world.set_pallet(
                self.task_body[len(PALLET_PREFIX) :], (x, y, yaw), state.carried_z_m
            )
        self._synced = state

    def invalidate(self) -> None:
        """Forget what pybullet holds (after bodies were moved by someone else)."""
        self._synced = None

    def query(self, state: MovingState, names: tuple[str, ...]) -> tuple[float, Contact | None]:
        """(clearance in m, capped at ``margin_m``; the deepest contact or None) at ``state``."""
        self.sync(state)
        carrying = state.carried is not None
        # the moving bodies against the candidates only (never against each other)
        moving = (FORKLIFT_NAME, self.task_body) if carrying else (FORKLIFT_NAME,)
        among = [b for b in names if b not in moving]
        clearance = self.margin_m
        worst: Contact | None = None
        for c in self.world.contacts(moving, distance_m=self.margin_m, among=among):
            if not self.counts(c, state):
                continue
            clearance = min(clearance, max(c.distance_m, 0.0))
            if c.distance_m < CONTACT_DISTANCE_M and (
                worst is None or c.distance_m < worst.distance_m
            ):
                worst = c
        return clearance, worst

    def counts(self, contact: Contact, state: MovingState) -> bool:
        """Whether ``contact`` (of the truck or its load, at ``state``) is a collision.

        Everything counts except the blades of the forks touching the task pallet they
        are engaged in (in its pockets, or carrying it): a fork link's point on the blade
        (not above its top face) while engaged. The carriage, the mast, the backrest and
        the fork shanks touching the engaged pallet are collisions.
        """
        if not (
            state.forks_engaged
            and contact.body_a == FORKLIFT_NAME
            and contact.body_b == self.task_body
            and contact.link_a in FORK_LINKS
        ):
            return True
        blade_top = state.lift_m + self.fork_thickness_m
        return contact.position[2] > blade_top + SHANK_TOLERANCE_M

    def check_step(
        self,
        before: MovingState,
        after: MovingState,
        distance_m: float,
        curvature_per_m: float,
        restart: bool,
    ) -> Contact | None:
        """The first contact on the way from ``before`` to ``after`` (the truck drove
        ``distance_m`` on an arc of ``curvature_per_m``), or None. ``restart`` discards the
        clearance remembered from the previous step (what may touch has changed)."""
        rect_b, rect_a = self.rectangle(before), self.rectangle(after)
        b, a = self.box(before.pose, rect_b), self.box(after.pose, rect_a)
        swept = (min(a[0], b[0]), min(a[1], b[1]), max(a[2], b[2]), max(a[3], b[3]))
        names = self.swept_candidates(swept)
        if not names:
            self.clearance_m = self.margin_m
            return None
        reach = max(math.hypot(rect_a[i], rect_a[j]) for i in (0, 1) for j in (2, 3))
        dyaw = abs(wrap_angle(after.pose[2] - before.pose[2]))
        dz = abs(after.lift_m - before.lift_m)
        bound = abs(distance_m) + reach * dyaw + dz + 0.5 * abs(after.spread_m - before.spread_m)
        d_end, contact = self.query(after, names)
        if contact is not None:
            self.clearance_m = 0.0
            return contact
        d_start = 0.0 if restart else self.clearance_m
        self.clearance_m = d_end
        if bound <= 0.0 or d_start + d_end >= bound:
            return None
        tau = d_start / bound
        stop = 1.0 - d_end / bound
        try:
            while tau < stop:
                state = self._between(before, after, distance_m, curvature_per_m, tau)
                d, contact = self.query(state, names)
                if contact is not None:
                    self.clearance_m = 0.0
                    return contact
                tau += max(d, MIN_ADVANCE_M) / bound
        finally:
            self.sync(after)
        return None

    @staticmethod
    def _between(
        a: MovingState, b: MovingState, distance_m: float, curvature_per_m: float, tau: float
    ) -> MovingState:
        x, y, yaw = arc_end(*a.pose, tau * distance_m, curvature_per_m)
        # a pallet picked up in this step rides along from its start; one set down in this
        # step already rests where it was released
        return b._replace(
            pose=(x, y, yaw),
            lift_m=a.lift_m + tau * (b.lift_m - a.lift_m),
            spread_m=a.spread_m + tau * (b.spread_m - a.spread_m),
            carried_z_m=a.carried_z_m + tau * (b.carried_z_m - a.carried_z_m),
            forks_engaged=a.forks_engaged or b.forks_engaged,
        )
