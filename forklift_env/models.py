"""Truck and pallet models: the bodies of the warehouse as frozen values made of boxes.

Every body is described once here and used everywhere: the asset builder turns these boxes
into meshes and URDFs, the pybullet world loads those, and the rasteriser reads the same
boxes. A scene names its truck (``forklift.model``) and the type of each pallet
(``pallets[].type``); ``truck_model`` and ``pallet_model`` turn those names into the model
values that the world, the env, the planner and the agent are given. The registries
``TRUCKS`` and ``PALLETS`` are the only place the default models are chosen. Units: metres,
radians, kilograms. Sources of the numbers are given per class.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from planners.geometry import Box


@dataclass(frozen=True)
class PalletSpec:
    """A block pallet: three rows of three blocks between bottom boards and a top deck.

    The defaults are the EPAL Euro-pallet (EUR 1), EN 13698-1: 1200 x 800 x 144 mm,
    11 boards, 9 blocks. Frame: origin at the centre of the footprint on the floor, x along
    the length, z up. The three bottom boards run along x under the block rows, three cross
    boards along y over the block columns, the deck boards along x on top. Four-way entry:
    from the ``"short"`` faces (across x) the forks pass between the block rows, from the
    ``"long"`` faces (across y) over the bottom boards, between the block columns.
    """

    name: str = "epal1"
    title: str = "EPAL Euro-pallet (EUR 1) 1200 x 800 x 144 mm"
    urdf: str = "pallet/epal.urdf"  # relative to the assets folder
    length_m: float = 1.200
    width_m: float = 0.800
    board_thickness_m: float = 0.022
    block_height_m: float = 0.078
    block_length_m: float = 0.145  # along x, every block
    outer_block_width_m: float = 0.100  # along y, outer rows
    middle_block_width_m: float = 0.145  # along y, middle row
    #: Widths of the top-deck boards across y, evenly spaced over the width.
    deck_boards_m: tuple[float, ...] = (0.145, 0.100, 0.145, 0.100, 0.145)
    mass_kg: float = 25.0
    #: The faces the forks may enter by: ``"short"`` (the two faces across x, forks along
    #: x) and ``"long"`` (the two faces across y, forks along y).
    entry_sides: tuple[str, ...] = ("short", "long")
    #: The body is the same after a half turn about z (its pose yaw and yaw + pi are equal).
    half_turn_symmetric: bool = True

    @property
    def height_m(self) -> float:
        return 3 * self.board_thickness_m + self.block_height_m

    @property
    def block_x_m(self) -> tuple[float, float, float]:
        """x of the three block columns (centres)."""
        x = 0.5 * (self.length_m - self.block_length_m)
        return (-x, 0.0, x)

    @property
    def block_rows_y_m(self) -> tuple[float, float, float]:
        """y of the three block rows (centres)."""
        y = 0.5 * (self.width_m - self.outer_block_width_m)
        return (-y, 0.0, y)

    def row_width_m(self, row: int) -> float:
        return self.middle_block_width_m if row == 1 else self.outer_block_width_m

    def deck_boards_y_m(self) -> list[tuple[float, float]]:
        """(centre y, width) of the top-deck boards, evenly spaced across the width."""
        widths = list(self.deck_boards_m)
        gap = (self.width_m - sum(widths)) / (len(widths) - 1)
        out, y = [], -0.5 * self.width_m
        for w in widths:
            out.append((y + 0.5 * w, w))
            y += w + gap
        return out

    def boxes(self) -> list[Box]:
        """The parts: 3 bottom boards, 9 blocks, 3 cross boards, the deck boards (EPAL: 20)."""
        t, hb = self.board_thickness_m, self.block_height_m
        parts: list[Box] = []
        for r, y in enumerate(self.block_rows_y_m):
            parts.append(
                Box((0.0, y, 0.5 * t), (self.length_m, self.row_width_m(r), t), name=f"bottom_{r}")
            )
        for c, x in enumerate(self.block_x_m):
            for r, y in enumerate(self.block_rows_y_m):
                parts.append(
                    Box(
                        (x, y, t + 0.5 * hb),
                        (self.block_length_m, self.row_width_m(r), hb),
                        name=f"block_{c}_{r}",
                    )
                )
        for c, x in enumerate(self.block_x_m):
            parts.append(
                Box(
                    (x, 0.0, t + hb + 0.5 * t),
                    (self.block_length_m, self.width_m, t),
                    name=f"cross_{c}",
                )
            )
        for i, (y, w) in enumerate(self.deck_boards_y_m()):
            parts.append(
                Box((0.0, y, 2 * t + hb + 0.5 * t), (self.length_m, w, t), name=f"deck_{i}")
            )
        return parts

    def blocks(self) -> list[Box]:
        """The parts the blades pass between (here the blocks)."""
        return [b for b in self.boxes() if b.name.startswith("block")]

    def pocket_width_m(self, side: str) -> float:
        """Free width between blocks seen from a ``"short"`` (800 mm) or ``"long"`` side."""
        if side == "short":
            return (
                self.block_rows_y_m[2]
                - 0.5 * self.outer_block_width_m
                - 0.5 * self.middle_block_width_m
            )
        if side == "long":
            return self.block_x_m[2] - self.block_length_m
        raise ValueError(f"side must be 'short' or 'long', got {side!r}")

    def pocket_centres_m(self, side: str) -> tuple[float, float]:
        """Offsets of the two pocket centres across the entry face (symmetric, m)."""
        if side == "short":
            c = 0.5 * self.middle_block_width_m + 0.5 * self.pocket_width_m("short")
        elif side == "long":
            c = 0.5 * self.block_length_m + 0.5 * self.pocket_width_m("long")
        else:
            raise ValueError(f"side must be 'short' or 'long', got {side!r}")
        return (-c, c)

    def pocket_height_m(self, side: str) -> tuple[float, float]:
        """(bottom, top) of the clear opening under the deck for an entry side (m)."""
        t = self.board_thickness_m
        if side == "short":
            return (0.0, t + self.block_height_m)
        if side == "long":
            return (t, 2 * t + self.block_height_m)
        raise ValueError(f"side must be 'short' or 'long', got {side!r}")


@dataclass(frozen=True)
class StringerPalletSpec:
    """A stringer pallet: three stringers along x between a bottom and a top deck.

    The defaults are the GMA 48 x 40 in pallet (1219 x 1016 mm): three 1.5 x 3.5 in
    (38 x 89 mm) stringers 48 in long, seven top and five bottom deck boards 5.5 in
    (140 mm) wide and 5/8 in (16 mm) thick, 40 in long across the stringers. Frame: origin
    at the centre of the footprint on the floor, x along the stringers, z up. Two-way
    entry: the forks enter only by the two open ends (``"short"``, the faces across x),
    between the stringers and over the bottom deck; the stringer faces (``"long"``) are
    closed (stringers without fork notches).
    """

    name: str = "gma48x40"
    title: str = "GMA 48 x 40 in stringer pallet 1219 x 1016 x 121 mm, two-way entry"
    urdf: str = "pallet/gma48x40.urdf"
    length_m: float = 1.219  # 48 in, along the stringers
    width_m: float = 1.016  # 40 in, the deck boards' length
    stringer_width_m: float = 0.038  # 1.5 in
    stringer_height_m: float = 0.089  # 3.5 in
    board_thickness_m: float = 0.016  # 5/8 in
    board_width_m: float = 0.140  # 5.5 in
    top_boards: int = 7
    bottom_boards: int = 5
    mass_kg: float = 19.0
    entry_sides: tuple[str, ...] = ("short",)
    half_turn_symmetric: bool = True

    @property
    def height_m(self) -> float:
        return 2 * self.board_thickness_m + self.stringer_height_m

    @property
    def stringer_y_m(self) -> tuple[float, float, float]:
        """y of the three stringers (centres): flush with the sides and in the middle."""
        y = 0.5 * (self.width_m - self.stringer_width_m)
        return (-y, 0.0, y)

    def _boards_x_m(self, count: int) -> list[float]:
        """x of ``count`` deck boards evenly spaced from one end to the other (centres)."""
        x = 0.5 * (self.length_m - self.board_width_m)
        return [-x + 2.0 * x * i / (count - 1) for i in range(count)]

    def boxes(self) -> list[Box]:
        """The parts: the bottom deck boards, 3 stringers, the top deck boards (GMA: 15)."""
        t, hs, w = self.board_thickness_m, self.stringer_height_m, self.board_width_m
        parts = [
            Box((x, 0.0, 0.5 * t), (w, self.width_m, t), name=f"bottom_{i}")
            for i, x in enumerate(self._boards_x_m(self.bottom_boards))
        ]
        parts += [
            Box(
                (0.0, y, t + 0.5 * hs),
                (self.length_m, self.stringer_width_m, hs),
                name=f"stringer_{i}",
            )
            for i, y in enumerate(self.stringer_y_m)
        ]
        parts += [
            Box((x, 0.0, t + hs + 0.5 * t), (w, self.width_m, t), name=f"deck_{i}")
            for i, x in enumerate(self._boards_x_m(self.top_boards))
        ]
        return parts

    def blocks(self) -> list[Box]:
        """The parts the blades pass between (here the stringers)."""
        return [b for b in self.boxes() if b.name.startswith("stringer")]

    def _check_side(self, side: str) -> None:
        if side == "long":
            raise ValueError(f"pallet {self.name!r} has no fork entry on its long sides")
        if side != "short":
            raise ValueError(f"side must be 'short' or 'long', got {side!r}")

    def pocket_width_m(self, side: str) -> float:
        """Free width between two stringers seen from an open end (m)."""
        self._check_side(side)
        return 0.5 * (self.width_m - 3 * self.stringer_width_m)

    def pocket_centres_m(self, side: str) -> tuple[float, float]:
        """Offsets of the two openings' centres across the end face (symmetric, m)."""
        c = 0.5 * self.stringer_width_m + 0.5 * self.pocket_width_m(side)
        return (-c, c)

    def pocket_height_m(self, side: str) -> tuple[float, float]:
        """(bottom, top) of the opening: the bottom deck's top to the top deck's underside."""
        self._check_side(side)
        return (self.board_thickness_m, self.board_thickness_m + self.stringer_height_m)


#: Any pallet model.
PalletModel = PalletSpec | StringerPalletSpec


@dataclass(frozen=True)
class ForkliftSpec:
    """A 2.5 t class counterbalance forklift with a fork positioner.

    Frame (the thesis's): origin at the centre of the front (drive) axle on the floor, x
    along the forks, z up. Figures follow typical 2.0-2.5 t electric counterbalance trucks
    (overall width about 1.1 m, wheelbase about 1.4 m, ISO 2328 class II forks
    1150 x 100 x 40 mm, 7.00-12 front tyres); the minimum turning radius of the front-axle
    centre is the thesis's 1.71 m.
    """

    name: str = "cb2500"
    title: str = "2.5 t class counterbalance forklift with fork positioner"
    urdf: str = "forklift/forklift.urdf"  # relative to the assets folder
    wheelbase_m: float = 1.40
    front_track_m: float = 0.92
    rear_track_m: float = 0.62  # steered rear wheels sweep inside the body outline
    front_wheel_radius_m: float = 0.33
    front_wheel_width_m: float = 0.18
    rear_wheel_radius_m: float = 0.27
    rear_wheel_width_m: float = 0.16
    body_width_m: float = 1.10
    body_rear_x_m: float = -1.98  # rear face of the counterweight
    body_front_x_m: float = 0.22  # front face of the chassis
    body_bottom_z_m: float = 0.10
    body_top_z_m: float = 1.05
    counterweight_front_x_m: float = -1.70
    counterweight_top_z_m: float = 1.15
    guard_height_m: float = 2.12
    guard_rear_x_m: float = -1.30  # rear and front posts of the overhead guard
    guard_front_x_m: float = 0.05
    seat_x_m: float = -0.85
    mast_x_m: float = 0.40  # centre of the mast uprights
    mast_depth_m: float = 0.10
    mast_upright_width_m: float = 0.08
    mast_spacing_m: float = 0.70  # centre to centre of the uprights
    mast_height_m: float = 2.20
    carriage_front_x_m: float = 0.52
    carriage_thickness_m: float = 0.06
    carriage_width_m: float = 0.94
    carriage_height_m: float = 0.50
    backrest_height_m: float = 0.80  # above the fork blades
    fork_length_m: float = 1.15
    fork_width_m: float = 0.10
    fork_thickness_m: float = 0.04
    fork_shank_height_m: float = 0.50
    lift_min_m: float = 0.0  # fork blade underside above the floor
    lift_max_m: float = 1.80
    insert_lift_m: float = 0.03  # blades clear the EPAL bottom boards (22 mm)
    carry_lift_m: float = 0.20
    spread_min_m: float = 0.30  # fork centre to fork centre
    spread_max_m: float = 0.70
    min_turn_radius_m: float = 1.71
    max_speed_mps: float = 2.0
    max_reverse_speed_mps: float = 2.0
    lift_rate_mps: float = 0.40
    spread_rate_mps: float = 0.20
    steer_rate_radps: float = 1.5
    chassis_mass_kg: float = 2600.0
    counterweight_mass_kg: float = 1400.0
    wheel_mass_kg: float = 40.0
    mast_mass_kg: float = 300.0
    carriage_mass_kg: float = 120.0
    fork_mass_kg: float = 45.0

    @property
    def heel_x_m(self) -> float:
        """x of the fork heel: the front face of the fork shanks, where the blades start."""
        return self.carriage_front_x_m + self.fork_thickness_m

    @property
    def fork_tip_x_m(self) -> float:
        return self.heel_x_m + self.fork_length_m

    @property
    def max_steer_rad(self) -> float:
        """Rear steering angle giving ``min_turn_radius_m`` at the front-axle centre."""
        return math.atan(self.wheelbase_m / self.min_turn_radius_m)

    def chassis_boxes(self) -> list[Box]:
        """Chassis, counterweight, overhead guard and mast: the parts that do not move."""
        w = self.body_width_m
        between = self.front_track_m - self.front_wheel_width_m - 0.02  # between the tyres
        z0, z1 = self.body_bottom_z_m, self.body_top_z_m
        wheel_top = 2 * self.front_wheel_radius_m + 0.04
        x0, x1 = self.counterweight_front_x_m, self.body_front_x_m
        parts = [
            Box(
                (0.5 * (x0 + x1), 0.0, 0.5 * (z0 + wheel_top)),
                (x1 - x0, between, wheel_top - z0),
                name="frame",
            ),
            Box(
                (0.5 * (x0 + x1), 0.0, 0.5 * (wheel_top + z1)),
                (x1 - x0, w, z1 - wheel_top),
                name="deck",
            ),
            Box(
                (0.5 * (self.body_rear_x_m + x0), 0.0, 0.5 * (z0 + self.counterweight_top_z_m)),
                (x0 - self.body_rear_x_m, w, self.counterweight_top_z_m - z0),
                name="counterweight",
            ),
        ]
        post = 0.06
        roof_x0, roof_x1 = self.guard_rear_x_m, self.guard_front_x_m
        for i, x in enumerate((roof_x0 + 0.5 * post, roof_x1 - 0.5 * post)):
            for j, y in enumerate((-0.5 * w + 0.5 * post, 0.5 * w - 0.5 * post)):
                parts.append(
                    Box(
                        (x, y, 0.5 * (z1 + self.guard_height_m)),
                        (post, post, self.guard_height_m - z1),
                        name=f"guard_post_{i}{j}",
                    )
                )
        parts.append(
            Box(
                (0.5 * (roof_x0 + roof_x1), 0.0, self.guard_height_m - 0.03),
                (roof_x1 - roof_x0, w, 0.06),
                name="guard_roof",
            )
        )
        parts.append(Box((self.seat_x_m, 0.0, z1 + 0.25), (0.45, 0.45, 0.50), name="seat"))
        for j, y in enumerate((-0.5 * self.mast_spacing_m, 0.5 * self.mast_spacing_m)):
            parts.append(
                Box(
                    (self.mast_x_m, y, 0.5 * (0.12 + self.mast_height_m)),
                    (self.mast_depth_m, self.mast_upright_width_m, self.mast_height_m - 0.12),
                    name=f"mast_{j}",
                )
            )
        parts.append(
            Box(
                (self.mast_x_m, 0.0, self.mast_height_m - 0.05),
                (self.mast_depth_m, self.mast_spacing_m, 0.10),
                name="mast_top",
            )
        )
        return parts

    def carriage_boxes(self) -> list[Box]:
        """Fork carriage plate and load backrest, in the carriage frame (z = 0 at the blade
        underside, so the carriage frame height equals the lift joint value)."""
        t = self.carriage_thickness_m
        x = self.carriage_front_x_m - 0.5 * t
        return [
            Box(
                (x, 0.0, 0.5 * self.carriage_height_m + 0.10),
                (t, self.carriage_width_m, self.carriage_height_m),
                name="carriage",
            ),
            Box(
                (x, 0.0, self.fork_shank_height_m + 0.5 * (self.backrest_height_m - 0.5)),
                (t * 0.5, self.carriage_width_m, self.backrest_height_m - 0.5),
                name="backrest",
            ),
        ]

    def fork_boxes(self) -> list[Box]:
        """One fork (shank + blade) in the fork frame: x as the truck, y = 0 at the fork
        centre, z = 0 at the blade underside. The blade's faces +x (tip) are not grasp
        faces; the shank's front face ``+x`` is the heel."""
        t, wf = self.fork_thickness_m, self.fork_width_m
        x0 = self.carriage_front_x_m
        return [
            Box(
                (x0 + 0.5 * t, 0.0, 0.5 * self.fork_shank_height_m),
                (t, wf, self.fork_shank_height_m),
                name="shank",
                grasp_faces=("+x",),
            ),
            Box(
                (self.heel_x_m + 0.5 * self.fork_length_m, 0.0, 0.5 * t),
                (self.fork_length_m, wf, t),
                name="blade",
            ),
        ]

    def boxes(self, lift_m: float, spread_m: float) -> list[Box]:
        """Every part of the truck at a lift height and fork spread (truck frame)."""
        parts = list(self.chassis_boxes())
        parts += [
            Box((b.center_m[0], b.center_m[1], b.center_m[2] + lift_m), b.size_m, name=b.name)
            for b in self.carriage_boxes()
        ]
        for side, sign in (("right", -1.0), ("left", 1.0)):
            for b in self.fork_boxes():
                faces = b.grasp_faces
                if b.name == "blade":
                    faces = ("-y",) if sign > 0 else ("+y",)  # inner faces face each other
                parts.append(
                    Box(
                        (b.center_m[0], sign * 0.5 * spread_m, b.center_m[2] + lift_m),
                        b.size_m,
                        name=f"fork_{side}_{b.name}",
                        grasp_faces=faces,
                    )
                )
        return parts

    def parts(self, lift_m: float, spread_m: float) -> list[Box]:
        """``boxes`` plus the boxes bounding the four tyres: the whole truck as the
        rasteriser and the layout checks see it (truck frame, m)."""
        from planners.pallet_grasps import wheel_boxes

        return self.boxes(lift_m, spread_m) + wheel_boxes(self.wheels())

    def wheels(self) -> list[tuple[str, float, float, float, float]]:
        """(name, x, y, radius, width) of the four wheels (front drive, rear steered)."""
        fr, rr = self.front_wheel_radius_m, self.rear_wheel_radius_m
        return [
            ("front_left", 0.0, 0.5 * self.front_track_m, fr, self.front_wheel_width_m),
            ("front_right", 0.0, -0.5 * self.front_track_m, fr, self.front_wheel_width_m),
            ("rear_left", -self.wheelbase_m, 0.5 * self.rear_track_m, rr, self.rear_wheel_width_m),
            (
                "rear_right",
                -self.wheelbase_m,
                -0.5 * self.rear_track_m,
                rr,
                self.rear_wheel_width_m,
            ),
        ]


EPAL = PalletSpec()
FORKLIFT = ForkliftSpec()

#: A 1.5 t three-wheel electric counterbalance truck: twin steered rear wheels close
#: together under the counterweight turn up to about 90 degrees, so with its short
#: wheelbase the truck turns far tighter than ``FORKLIFT``; 1000 mm forks. Figures typical
#: of the class (see ``docs/models.md``).
THREE_WHEEL = ForkliftSpec(
    name="cb1500-3w",
    title="1.5 t three-wheel electric counterbalance forklift with fork positioner",
    urdf="forklift/cb1500-3w.urdf",
    wheelbase_m=1.16,
    front_track_m=0.89,
    rear_track_m=0.17,  # twin rear wheels, centre to centre
    front_wheel_radius_m=0.23,  # 18 x 7-8 tyres
    front_wheel_width_m=0.18,
    rear_wheel_radius_m=0.19,  # 15 x 4.5-8 tyres
    rear_wheel_width_m=0.11,
    body_width_m=1.02,
    body_rear_x_m=-1.48,
    body_front_x_m=0.12,
    body_bottom_z_m=0.09,
    body_top_z_m=1.00,
    counterweight_front_x_m=-1.15,
    counterweight_top_z_m=1.08,
    guard_height_m=2.02,
    guard_rear_x_m=-1.05,
    guard_front_x_m=0.00,
    seat_x_m=-0.65,
    mast_x_m=0.21,
    mast_depth_m=0.09,
    mast_upright_width_m=0.07,
    mast_spacing_m=0.64,
    mast_height_m=2.05,
    carriage_front_x_m=0.32,
    carriage_thickness_m=0.05,
    carriage_width_m=0.90,
    carriage_height_m=0.45,
    backrest_height_m=0.80,
    fork_length_m=1.00,
    fork_width_m=0.10,
    fork_thickness_m=0.04,
    fork_shank_height_m=0.45,
    lift_min_m=0.0,
    lift_max_m=1.80,
    insert_lift_m=0.03,
    carry_lift_m=0.20,
    spread_min_m=0.30,
    spread_max_m=0.70,
    min_turn_radius_m=1.00,
    max_speed_mps=2.0,
    max_reverse_speed_mps=2.0,
    lift_rate_mps=0.40,
    spread_rate_mps=0.20,
    steer_rate_radps=1.5,
    chassis_mass_kg=1500.0,
    counterweight_mass_kg=900.0,
    wheel_mass_kg=25.0,
    mast_mass_kg=250.0,
    carriage_mass_kg=90.0,
    fork_mass_kg=35.0,
)

#: An ISO 6780 1200 x 1000 mm block pallet of the EPAL 2 class (1200 x 1000 x 162 mm):
#: the EPAL 1 construction widened to 1000 mm, with 96 mm blocks and seven deck boards.
ISO_1200X1000 = PalletSpec(
    name="iso1200x1000",
    title="ISO 1200 x 1000 x 162 mm block pallet (EPAL 2 class)",
    urdf="pallet/iso1200x1000.urdf",
    length_m=1.200,
    width_m=1.000,
    board_thickness_m=0.022,
    block_height_m=0.096,
    block_length_m=0.145,
    outer_block_width_m=0.100,
    middle_block_width_m=0.145,
    deck_boards_m=(0.145, 0.100, 0.100, 0.145, 0.100, 0.100, 0.145),
    mass_kg=33.0,
)

GMA_48X40 = StringerPalletSpec()

#: The truck models by name; the first is the default of a scene's ``forklift.model``.
TRUCKS: dict[str, ForkliftSpec] = {t.name: t for t in (FORKLIFT, THREE_WHEEL)}
#: The pallet models by type name; the first is the default of ``pallets[].type``.
PALLETS: dict[str, PalletModel] = {p.name: p for p in (EPAL, ISO_1200X1000, GMA_48X40)}
DEFAULT_TRUCK = FORKLIFT.name
DEFAULT_PALLET = EPAL.name


def truck_model(name: str = DEFAULT_TRUCK) -> ForkliftSpec:
    """The truck model called ``name``; ``KeyError`` naming the known ones otherwise."""
    try:
        return TRUCKS[name]
    except (KeyError, TypeError):
        raise KeyError(f"unknown truck model {name!r}; known: {', '.join(TRUCKS)}") from None


def pallet_model(name: str = DEFAULT_PALLET) -> PalletModel:
    """The pallet model of type ``name``; ``KeyError`` naming the known ones otherwise."""
    try:
        return PALLETS[name]
    except (KeyError, TypeError):
        raise KeyError(f"unknown pallet type {name!r}; known: {', '.join(PALLETS)}") from None


@dataclass(frozen=True)
class RackSpec:
    """A selective pallet rack: upright frames at every bay, a pair of beams per level.

    Frame: origin at the centre of the footprint, x along the rack length, y across its
    depth. ``levels`` beam levels are evenly spaced up to the full height; the floor level
    under the first beam stays open. Section sizes follow common 100 mm uprights and beams.
    """

    upright_m: float = 0.10
    beam_height_m: float = 0.12
    beam_depth_m: float = 0.05
    deck_thickness_m: float = 0.03
    max_bay_m: float = 2.80

    def boxes(self, length_m: float, depth_m: float, height_m: float, levels: int) -> list[Box]:
        if levels < 1:
            raise ValueError(f"levels must be >= 1, got {levels}")
        u = self.upright_m
        bays = max(1, math.ceil((length_m - u) / self.max_bay_m))
        xs = [-0.5 * length_m + 0.5 * u + i * (length_m - u) / bays for i in range(bays + 1)]
        parts: list[Box] = []
        for i, x in enumerate(xs):
            for j, y in enumerate((-0.5 * depth_m + 0.5 * u, 0.5 * depth_m - 0.5 * u)):
                parts.append(Box((x, y, 0.5 * height_m), (u, u, height_m), name=f"upright_{i}{j}"))
        for k in range(1, levels + 1):
            z = k * height_m / levels - 0.5 * self.beam_height_m
            for j, y in enumerate(
                (-0.5 * depth_m + 0.5 * self.beam_depth_m, 0.5 * depth_m - 0.5 * self.beam_depth_m)
            ):
                parts.append(
                    Box(
                        (0.0, y, z),
                        (length_m, self.beam_depth_m, self.beam_height_m),
                        name=f"beam_{k}{j}",
                    )
                )
            if k < levels:
                parts.append(
                    Box(
                        (0.0, 0.0, z + 0.5 * (self.beam_height_m + self.deck_thickness_m)),
                        (length_m - 2 * u, depth_m - 2 * self.beam_depth_m, self.deck_thickness_m),
                        name=f"deck_{k}",
                    )
                )
        return parts


RACK = RackSpec()


def models_to_dict() -> dict[str, list[dict[str, Any]]]:
    """Every registered model as JSON: ``{"trucks": [...], "pallets": [...]}``, each entry
    with its ``name`` (the scene's ``forklift.model`` / ``pallets[].type``), what it is and
    the figures that matter to planning (m, rad, kg)."""
    trucks = [
        {
            "name": t.name,
            "title": t.title,
            "default": t.name == DEFAULT_TRUCK,
            "wheelbase_m": t.wheelbase_m,
            "min_turn_radius_m": t.min_turn_radius_m,
            "max_steer_rad": round(t.max_steer_rad, 4),
            "body_width_m": t.body_width_m,
            "length_to_fork_heel_m": round(t.heel_x_m - t.body_rear_x_m, 4),
            "fork_length_m": t.fork_length_m,
            "spread_m": [t.spread_min_m, t.spread_max_m],
            "lift_m": [t.lift_min_m, t.lift_max_m],
            "urdf": t.urdf,
        }
        for t in TRUCKS.values()
    ]
    pallets = [
        {
            "name": p.name,
            "title": p.title,
            "default": p.name == DEFAULT_PALLET,
            "size_m": [p.length_m, p.width_m, round(p.height_m, 4)],
            "entry_sides": list(p.entry_sides),
            "half_turn_symmetric": p.half_turn_symmetric,
            "mass_kg": p.mass_kg,
            "urdf": p.urdf,
        }
        for p in PALLETS.values()
    ]
    return {"trucks": trucks, "pallets": pallets}
