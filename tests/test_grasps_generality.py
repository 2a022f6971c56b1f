"""The method does not depend on the part's shape nor on the gripper (thesis ch. 4).

Small scenes in cell units (1 m cells) with a parallel gripper drawn from boxes: a palm and
two one-cell fingers along +x, the inner faces and the palm's front face being the grasp zone
FA. The gripper's box edges lie on half-integers (its origin is at a cell centre) and the
parts' edges on integers, so every bitmap is exact.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from planners.geometry import Box
from planners.grasps import select_grasps, synthesise_grasps
from planners.raster import Grid, SceneSolid, SceneWeights

FINGER = 8  # finger length, cells


def gripper(opening: float, finger: int = FINGER, palm: bool = True) -> list[Box]:
    """Palm (x = -1) and fingers (x = 0 .. finger-1); ``opening`` odd, the free cells between.

    FA: the fingers' inner faces, and the palm's front face when ``palm``.
    """
    h = 0.5 * opening  # inner faces at +-h (a half-integer)
    faces = ("+x",) if palm else ()
    return [
        Box((-1.0, 0.0, 0.5), (1.0, 2 * h + 2, 1.0), name="palm", grasp_faces=faces),
        Box(
            (0.5 * (finger - 1), h + 0.5, 0.5), (finger, 1.0, 1.0), name="f_l", grasp_faces=("-y",)
        ),
        Box(
            (0.5 * (finger - 1), -h - 0.5, 0.5), (finger, 1.0, 1.0), name="f_r", grasp_faces=("+y",)
        ),
    ]


def box_xy(x0: float, x1: float, y0: float, y1: float, name: str = "") -> Box:
    return Box((0.5 * (x0 + x1), 0.5 * (y0 + y1), 0.5), (x1 - x0, y1 - y0, 1.0), name=name)


GRID = Grid((0.0, 0.0), 1.0, (48, 48))


def test_bar_palm_and_fingers_is_the_strict_maximum_fingers_only_share_a_lower_value() -> None:
    # A short bar (4 cells) as wide as the opening (3): with the palm against its end the
    # fingers and the palm touch it (strict best); backing off, the longer fingers still
    # cover the whole bar: a row of equal, lower values (the pattern of table 4.1).
    bar = SceneSolid(box_xy(20, 24, 20, 23), "movable")
    res = synthesise_grasps(
        gripper(3), [bar], GRID, thetas_rad=[0.0], relative=0.5, maxima="profile"
    )
    g = res.grasps
    assert len(g) >= 3
    best = g[0]
    assert best.quality > g[1].quality  # strict maximum
    assert best.cell[:2] == (20, 21)  # palm in cell 19 against the bar, fingers from cell 20
    plateau = [q for q in g if q.quality == g[1].quality]
    xs = sorted(q.cell[0] for q in plateau)
    assert len(plateau) == FINGER - 4 - 1
    assert xs == list(range(best.cell[0] - len(plateau), best.cell[0]))
    assert all(q.cell[1] == best.cell[1] for q in plateau)
    # real (x, y, θ) maxima: the strict best, and the plateau as one grasp (its last cell
    # touches the best, so it is no maximum)
    real = select_grasps(res.cspace, relative=0.5)
    assert [q.quality for q in real] == [best.quality, g[1].quality]
    assert real[1].cell[0] in xs[:-1] and real[1].cell[1] == best.cell[1]
    # the grasp boundary really is CE = 0 and ACE > 0 there
    cs = res.cspace
    assert cs.free(0, 0)[best.cell[0], best.cell[1]]
    assert not cs.free(0, 0)[best.cell[0] + 1, best.cell[1]]  # one cell deeper collides


def l_part() -> list[SceneSolid]:
    # horizontal arm 3 cells thick with a free end at +x, vertical arm 3 thick, free end at +y
    return [
        SceneSolid(box_xy(14, 30, 14, 17), "movable"),
        SceneSolid(box_xy(14, 17, 17, 32), "movable"),
    ]


def test_l_shaped_part_best_grasps_only_where_the_gripper_fits() -> None:
    res = synthesise_grasps(gripper(3), l_part(), GRID, n_theta=8, relative=0.0)
    cs = res.cspace
    best_per_theta = np.zeros(8, dtype=np.int64)
    for m in range(8):
        sel = cs.boundary.m == m
        best_per_theta[m] = cs.boundary.ace[sel].max() if sel.any() else 0
    top = best_per_theta.max()
    winners = {float(cs.thetas_rad[m]) for m in range(8) if best_per_theta[m] == top}
    # fingers pointing -x (θ = -π) on the horizontal arm, pointing -y (θ = -π/2) on the other
    assert winners == {-math.pi, -math.pi / 2}
    others = [best_per_theta[m] for m in range(8) if cs.thetas_rad[m] not in winners]
    assert max(others) < 0.75 * top
    assert res.grasps[0].pose[2] in winners


def mallet(fm_on_handle: bool) -> list[SceneSolid]:
    # handle 3 wide, 12 long (x 8..20); head 7 wide, 8 long (x 20..28)
    handle = box_xy(8, 20, 20, 23, "handle")
    head = box_xy(20, 28, 18, 25, "head")
    segs: tuple[np.ndarray, ...] = ()
    if fm_on_handle:
        segs = (np.array([[8.0, 20.0], [20.0, 20.0]]), np.array([[8.0, 23.0], [20.0, 23.0]]))
    return [SceneSolid(handle, "movable", segs), SceneSolid(head, "movable")]


OPENINGS = (3.0, 5.0, 7.0, 9.0)


def pads_only(opening: float) -> list[Box]:
    return gripper(opening, palm=False)


def test_variable_opening_only_the_openings_that_fit_reach_the_threshold() -> None:
    # FA on the finger pads only (as in table 4.3): openings 3 (handle) and 7 (head) let both
    # fingers touch along their length; openings 5 and 9 touch with one finger at most.
    res = synthesise_grasps(
        pads_only, mallet(False), GRID, n_theta=4, spreads_m=OPENINGS, relative=0.75
    )
    assert {g.spread_m for g in res.grasps} == {3.0, 7.0}
    top = res.grasps[0].quality
    bnd = res.cspace.boundary
    for p, s in enumerate(OPENINGS):
        best = bnd.ace[bnd.p == p].max()
        if s in (3.0, 7.0):
            assert best >= 0.95 * top
        else:
            assert best < 0.6 * top


def test_grasp_zone_on_the_mallet_handle_moves_the_best_grasp_there() -> None:
    plain = synthesise_grasps(gripper, mallet(False), GRID, n_theta=4, spreads_m=OPENINGS)
    marked = synthesise_grasps(gripper, mallet(True), GRID, n_theta=4, spreads_m=OPENINGS)
    assert plain.grasps[0].spread_m == 7.0  # without FM the head gives the longest contact
    best = marked.grasps[0]
    assert best.spread_m == 3.0
    x, y, _ = best.pose
    assert 8.0 <= x <= 20.0 and 20.0 <= y <= 23.0  # on the handle, between its ends
    assert marked.scene.fm.any()
    assert best.quality > 10 * plain.grasps[0].quality


def test_select_grasps_threshold_and_ordering() -> None:
    bar = SceneSolid(box_xy(20, 24, 20, 23), "movable")
    res = synthesise_grasps(gripper(3), [bar], GRID, thetas_rad=[0.0])
    only_best = select_grasps(res.cspace)
    assert len(only_best) == 1 and only_best[0] == res.grasps[0]
    many = select_grasps(res.cspace, threshold=1)
    q = [g.quality for g in many]
    assert q == sorted(q, reverse=True) and len(many) > len(only_best)
    assert select_grasps(res.cspace, relative=1.0) == only_best
    with pytest.raises(ValueError, match="threshold or relative"):
        select_grasps(res.cspace, 1, relative=0.5)


def test_weights_follow_the_thesis() -> None:
    bar = SceneSolid(box_xy(20, 24, 20, 23), "movable")
    res = synthesise_grasps(gripper(3), [bar], GRID, thetas_rad=[0.0], weights=SceneWeights(k=3))
    ring = int(np.count_nonzero(res.scene.ae[0] == 2))  # V_M on M and its exterior boundary
    assert ring == 6 * 5  # the 4 x 3 bar plus its ring
    assert res.scene.v_grasp == math.ceil(3 * (6 * 5 - 4 * 3))  # V_FM = k len(∂ᵉM)
    assert res.kernels.v_grasp > 1
    aug = synthesise_grasps(
        gripper(3), [bar], GRID, thetas_rad=[0.0], weights=SceneWeights(grasp_length="augmented")
    )
    assert aug.scene.v_grasp > res.scene.v_grasp  # the border's contour counts too
    assert aug.grasps[0].cell == res.grasps[0].cell


def test_an_empty_scene_is_refused() -> None:
    with pytest.raises(ValueError, match="solids"):
        synthesise_grasps(gripper(3), [], GRID)
    with pytest.raises(ValueError, match="solids"):
        synthesise_grasps(gripper(3), [SceneSolid(box_xy(2, 4, 2, 4))], GRID)
