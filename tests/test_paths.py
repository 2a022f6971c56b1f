"""Path value object and sampling: exact endpoints, spacing, curvature, arc length, speed."""

from __future__ import annotations

import math
import pathlib
import subprocess
import sys
import timeit

import numpy as np
import pytest

from planners import dubins, reeds_shepp
from planners.paths import Path, wrap_angle, wrap_angles

RADIUS = 1.71


def _random_poses(rng: np.random.Generator, n: int, box: float = 20.0) -> np.ndarray:
    return np.column_stack(
        [rng.uniform(0, box, n), rng.uniform(0, box, n), rng.uniform(-math.pi, math.pi, n)]
    )


def _sample_paths(seed: int, n_queries: int) -> list[Path]:
    rng = np.random.default_rng(seed)
    q0s, q1s = _random_poses(rng, n_queries), _random_poses(rng, n_queries)
    paths: list[Path] = []
    for q0, q1 in zip(q0s, q1s, strict=True):
        paths += dubins.candidates(q0, q1, RADIUS)
        paths += reeds_shepp.candidates(q0, q1, RADIUS)[:8]
    return paths


def _segment_at(path: Path, s: float) -> int:
    """Index of the segment containing arc length ``s`` (interior point)."""
    ends = np.cumsum([abs(v) for v in path.segment_lengths])
    return int(np.searchsorted(ends, s))


def _check_samples(path: Path, step: float) -> None:
    """Check one sampling against the path's definition, reconstructing each interval
    from the two poses alone (no use of the sampler's internals)."""
    poses, direction = path.sample_with_direction(step)
    assert poses.shape[1] == 3 and poses.shape[0] >= 2
    assert direction.shape == (poses.shape[0],)
    # exact endpoints
    assert np.max(np.abs(poses[0] - np.asarray(path.q0))) <= 1e-9
    assert np.max(np.abs(poses[-1] - np.asarray(path.q1))) <= 1e-9
    assert np.all(poses[:, 2] > -math.pi) and np.all(poses[:, 2] <= math.pi)
    d_pos = np.diff(poses[:, :2], axis=0)
    chord = np.hypot(d_pos[:, 0], d_pos[:, 1])
    d_yaw = wrap_angles(np.diff(poses[:, 2]))
    arc = np.empty_like(chord)
    s = 0.0
    for i in range(chord.size):
        th0, dth = poses[i, 2], d_yaw[i]
        if abs(dth) < 1e-12:
            # straight: displacement along the heading
            heading = np.array([math.cos(th0), math.sin(th0)])
            assert abs(heading[0] * d_pos[i, 1] - heading[1] * d_pos[i, 0]) < 1e-9
            arc[i] = chord[i]
            moved = float(heading @ d_pos[i])
            kind = "S"
        else:
            # arc: the chord of a circle of radius r turned by dth
            assert chord[i] == pytest.approx(2 * RADIUS * abs(math.sin(dth / 2)), abs=1e-9)
            mid = th0 + dth / 2
            along = math.cos(mid) * d_pos[i, 0] + math.sin(mid) * d_pos[i, 1]
            assert abs(-math.sin(mid) * d_pos[i, 0] + math.cos(mid) * d_pos[i, 1]) < 1e-9
            arc[i] = RADIUS * abs(dth)
            moved = along
            kind = "L" if (dth > 0) == (along > 0) else "R"
        seg = _segment_at(path, s + arc[i] / 2)
        s += arc[i]
        if arc[i] > 1e-9:
            assert kind == path.segment_types[seg], (path.word, i)
            assert (moved > 0) == (direction[i] > 0) == (path.segment_lengths[seg] > 0)
    assert np.all(arc <= step * (1 + 1e-9))
    assert np.all(chord <= step * (1 + 1e-9))
    assert arc.sum() == pytest.approx(path.length, rel=1e-9, abs=1e-9)


@pytest.mark.parametrize("step", [0.05, 0.37, 2.5])
def test_sampling_matches_path_definition(step: float) -> None:
    for path in _sample_paths(seed=11, n_queries=6):
        _check_samples(path, step)


def test_sample_hits_segment_ends_and_pose_at_agrees() -> None:
    for path in _sample_paths(seed=12, n_queries=5):
        poses = path.sample(0.1)
        bounds = np.concatenate([[0.0], np.cumsum([abs(v) for v in path.segment_lengths])])
        ends = path.pose_at(bounds)
        # every segment end (in particular every cusp) is one of the samples
        for end in ends:
            gap = np.min(np.hypot(*(poses[:, :2] - end[:2]).T))
            assert gap < 1e-9
        assert np.allclose(path.pose_at(0.0), path.q0, atol=1e-12)
        assert np.allclose(path.pose_at(path.length), path.q1, atol=0.0)
        assert np.allclose(path.end_pose()[:2], path.q1[:2], atol=1e-9)


def test_directions_follow_word() -> None:
    p = reeds_shepp.shortest_path((0.0, 0.0, 0.0), (0.0, 3.0, 0.0), RADIUS)
    assert p.directions == tuple(1 if c == "+" else -1 for c in p.word if c in "+-")
    assert p.n_cusps >= 1
    d = dubins.shortest_path((0.0, 0.0, 0.0), (5.0, 3.0, 1.0), RADIUS)
    assert d.directions == (1, 1, 1) and d.n_cusps == 0
    assert d.segment_types == tuple(d.word)


def test_straight_path_samples() -> None:
    p = Path((0.0, 0.0, 0.0), (1.0, 0.0, 0.0), RADIUS, "S", (("S", 1.0),))
    poses = p.sample(0.25)
    assert np.allclose(poses[:, 0], [0, 0.25, 0.5, 0.75, 1.0]) and np.all(poses[:, 1:] == 0)
    back = Path((0.0, 0.0, 0.0), (-1.0, 0.0, 0.0), RADIUS, "S-", (("S", -1.0),))
    poses, direction = back.sample_with_direction(0.3)
    assert poses.shape == (5, 3) and np.all(direction == -1)
    assert np.all(np.diff(poses[:, 0]) < 0)


def test_zero_length_path_is_one_pose() -> None:
    (p,) = dubins.candidates((1.0, 2.0, 3.0), (1.0, 2.0, 3.0), RADIUS)
    assert p.length == 0.0
    poses = p.sample(0.05)
    assert poses.shape == (1, 3) and np.allclose(poses[0], (1.0, 2.0, 3.0))


def test_path_rejects_inconsistent_segments() -> None:
    with pytest.raises(ValueError, match="q1"):
        Path((0.0, 0.0, 0.0), (2.0, 0.0, 0.0), RADIUS, "S", (("S", 1.0),))
    with pytest.raises(ValueError, match="segments"):
        Path((0.0, 0.0, 0.0), (1.0, 0.0, 0.0), RADIUS, "X", (("X", 1.0),))
    with pytest.raises(ValueError, match="radius"):
        Path((0.0, 0.0, 0.0), (1.0, 0.0, 0.0), 0.0, "S", (("S", 1.0),))
    with pytest.raises(ValueError, match="q0"):
        Path((math.nan, 0.0, 0.0), (1.0, 0.0, 0.0), RADIUS, "S", (("S", 1.0),))


@pytest.mark.parametrize("step", [0.0, -1.0, math.nan, math.inf, "a"])
def test_bad_step(step: object) -> None:
    p = dubins.shortest_path((0.0, 0.0, 0.0), (5.0, 1.0, 0.5), RADIUS)
    with pytest.raises(ValueError, match="step"):
        p.sample(step)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="step"):
        p.sample_with_direction(step)  # type: ignore[arg-type]


def test_yaw_is_normalised() -> None:
    p = dubins.shortest_path((0.0, 0.0, 7.0), (4.0, 4.0, -9.0), RADIUS)
    assert -math.pi < p.q0[2] <= math.pi and -math.pi < p.q1[2] <= math.pi
    assert p.q0[2] == pytest.approx(wrap_angle(7.0))
    for a in (-math.pi, math.pi, 3 * math.pi, -3 * math.pi, 0.0, 1e-300):
        assert -math.pi < wrap_angle(a) <= math.pi
        assert -math.pi < float(wrap_angles(a)) <= math.pi
    assert wrap_angle(-math.pi) == math.pi


def test_sampling_30m_at_5cm_is_fast() -> None:
    """A 30 m path at 5 cm must sample well under a millisecond (vectorised, no
    per-sample loop); the test allows 5 ms for slow CI machines."""
    p = dubins.shortest_path((0.0, 0.0, 0.0), (26.0, 6.0, 2.0), RADIUS)
    assert 28.0 < p.length < 32.0
    best = min(timeit.repeat(lambda: p.sample(0.05), number=20, repeat=5)) / 20
    assert best < 5e-3
    assert p.sample(0.05).shape[0] >= p.length / 0.05


def test_planners_curves_import_without_simulator() -> None:
    code = (
        "import sys; import planners.paths, planners.dubins, planners.reeds_shepp; "
        "bad = [m for m in sys.modules if m.split('.')[0] in ('pybullet', 'forklift_env')]; "
        "sys.exit(1 if bad else 0)"
    )
    root = pathlib.Path(__file__).resolve().parents[1]
    done = subprocess.run([sys.executable, "-c", code], cwd=root, check=False)
    assert done.returncode == 0


def test_radius_must_be_a_usable_number_of_metres() -> None:
    import pytest

    from planners import dubins, reeds_shepp

    for module in (dubins, reeds_shepp):
        for bad in (True, 1e-300, 0.0, float("nan")):
            with pytest.raises(ValueError, match="radius"):
                module.shortest_length((0.0, 0.0, 0.0), (1.0, 1.0, 1.0), bad)
