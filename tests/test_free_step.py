"""The compiled free step (``forklift_env.free_step``) gives the Python path's numbers.

Two envs of the same scene and seed, one stepping in Python only (``_free_steps = False``),
step the same actions from the same states; observations, rewards, flags, infos and the
truck's state must be equal bit for bit, and the compiled step must have taken most steps.
The states include ones placed on the edges of the compiled step's tests (the far-blades
radius, the free box, the floor's bounds), where it must either fall back or agree.
"""

from __future__ import annotations

import math
from typing import Any, cast

import gymnasium as gym
import numpy as np
import pytest

import forklift_env  # noqa: F401  (registers the ids)
from forklift_env import free_step as fs
from forklift_env.env import ForkliftPalletEnv
from forklift_env.frames import world_aabb
from forklift_env.free_runs import truck_state
from forklift_env.pockets import FAR_SLACK_M
from planners.poses import wrap_angle


def _truck(env: ForkliftPalletEnv) -> tuple[float, ...]:
    return cast(tuple[float, ...], truck_state(env.truck))


def _same(a: Any, b: Any, where: str) -> None:
    if isinstance(a, dict):
        assert list(a) == list(b), where
        for key in a:
            _same(a[key], b[key], f"{where} {key}")
    elif isinstance(a, np.ndarray):
        assert isinstance(b, np.ndarray), where
        assert a.dtype == b.dtype and a.tobytes() == b.tobytes(), (where, a, b)
    else:
        assert type(a) is type(b) and repr(a) == repr(b), (where, a, b)


class Counted:
    """Counts the steps the compiled free step took."""

    def __init__(self, env: ForkliftPalletEnv) -> None:
        self.taken = 0
        inner = env._free_step

        def counted(action: Any) -> Any:
            out = inner(action)
            self.taken += out is not None
            return out

        env._free_step = counted  # type: ignore[method-assign]


def _pair(env_id: str = "ForkliftPallet-v0", **kwargs: Any) -> tuple[Any, Any]:
    fast = gym.make(env_id, **kwargs)
    slow = gym.make(env_id, **kwargs)
    slow.unwrapped._free_steps = False  # type: ignore[attr-defined]
    return fast, slow


def _step_both(fast: Any, slow: Any, action: Any, where: str) -> bool:
    a = fast.step(action)
    b = slow.step(action)
    for k, (x, y) in enumerate(zip(a, b, strict=True)):
        _same(x, y, f"{where} [{k}]")
    assert _truck(fast.unwrapped) == _truck(slow.unwrapped), where
    assert fast.unwrapped._monitor.clearance_m == slow.unwrapped._monitor.clearance_m, where
    return bool(a[2] or a[3])


@pytest.mark.parametrize(
    ("env_id", "scene", "forward", "kwargs", "steps"),
    [
        ("ForkliftPallet-v0", "thesis", -0.6, {"max_episode_steps": 250}, 700),
        ("ForkliftPallet-v0", "aisles", 0.4, {"reward_type": "sparse"}, 700),
        ("ForkliftPallet-v0", "loading", 0.2, {"max_episode_steps": 120}, 700),
        ("ForkliftApproach-v0", "thesis", 0.6, {"max_episode_steps": 100}, 300),
        ("ForkliftPick-v0", "aisles", -0.3, {"max_episode_steps": 100}, 300),
    ],
)
def test_random_actions_as_the_python_path(
    env_id: str, scene: str, forward: float, kwargs: dict[str, Any], steps: int
) -> None:
    fast, slow = _pair(env_id, scene=scene, **kwargs)
    counter = Counted(fast.unwrapped)
    actions = np.random.default_rng(5).uniform(-1.0, 1.0, (steps, 4)).astype(np.float32)
    actions[:, 0] = np.clip(actions[:, 0] + forward, -1.0, 1.0)
    try:
        _same(fast.reset(seed=5), slow.reset(seed=5), "reset")
        ends = 0
        for k, a in enumerate(actions):
            # float32 arrays, float64 arrays and lists take the same way
            action: Any = a if k % 3 == 0 else a.astype(np.float64) if k % 3 == 1 else a.tolist()
            if _step_both(fast, slow, action, f"step {k}"):
                ends += 1
                _same(fast.reset(), slow.reset(), f"reset {k}")
    finally:
        fast.close()
        slow.close()
    assert counter.taken > 0.3 * len(actions)
    assert counter.taken < len(actions)  # and the Python path some of them
    assert ends >= 1


def test_turned_states_as_the_python_path() -> None:
    """The truck set down around its start at any yaw and spread (the stage distance's
    yaw terms over their whole range), then a few small steps."""
    fast, slow = _pair(scene="thesis")
    counter = Counted(fast.unwrapped)
    rng = np.random.default_rng(11)
    try:
        fast.reset(seed=0)
        slow.reset(seed=0)
        x0, y0, _ = fast.unwrapped.scene.forklift.pose
        steps = 0
        for k in range(150):
            pose = (
                x0 + float(rng.uniform(-1.0, 1.0)),
                y0 + float(rng.uniform(-1.0, 1.0)),
                float(rng.uniform(-math.pi, math.pi)),
            )
            spread = float(rng.uniform(0.3, 0.7))
            for e in (fast.unwrapped, slow.unwrapped):
                t = e.truck
                t.x_m, t.y_m, t.yaw_rad = pose
                t.spread_m = spread
                e._state = None  # the truck's state as it is now
                e._free_skip = 0
            for j in range(3):
                steps += 1
                action = rng.uniform(-0.3, 0.3, 4).astype(np.float32)
                if _step_both(fast, slow, action, f"state {k} step {j}"):
                    fast.reset(seed=k)
                    slow.reset(seed=k)
                    break
    finally:
        fast.close()
        slow.close()
    assert counter.taken > 0.3 * steps


def _decide(p: Any, pose: tuple[float, float, float], spread: float) -> int:
    """The compiled step's answer for a standing step (zero action) at ``pose``."""
    out = np.zeros(14, np.float32)
    x, y, yaw = pose
    return int(fs.free_step(p, out, 0.0, 0.0, 0.0, 0.0, x, y, yaw, 0.0, 0.03, spread, 0.0, 0.0)[0])


def test_compiled_tests_on_their_edges() -> None:
    """The far-blades radius (to a few units in the last place), the free box's and the
    floor's edges: where the Python path's test says "near", "outside the free box" or
    "out of bounds", the compiled step falls back; where the Python tests say the step is
    free, it falls back only within two units in the last place of the far-blades radius."""
    env = ForkliftPalletEnv(scene="thesis")
    env.reset(seed=0)
    try:
        base = env._free_parameters()
        assert base is not None
        pockets = env.pockets
        assert pockets is not None and env._monitor is not None
        rect = env._monitor.truck_rect_m
        rng = np.random.default_rng(7)
        huge = [-1e9, -1e9, 1e9, 1e9]
        counts = {"far": 0, "near": 0, "band": 0, "in": 0, "out": 0}
        pallet = (1.5, -0.5, 0.3)
        cx = pockets._blade_centre_x_m
        for _ in range(4000):  # the far-blades radius
            p = base.copy()
            p[fs.P_FREE_BOX : fs.P_FREE_BOX + 4] = huge
            p[fs.P_BOUNDS : fs.P_BOUNDS + 4] = huge
            p[fs.P_PALLET : fs.P_PALLET + 3] = pallet
            p[fs.P_STAGE] = 0.0
            spread = float(rng.uniform(0.3, 0.7))
            yaw = float(rng.uniform(-math.pi, math.pi))
            reach = (
                math.hypot(pockets._blade_half_length_m, 0.5 * spread + pockets.half_width_m)
                + pockets._pallet_radius_m
                + FAR_SLACK_M
            )
            d = reach * (1.0 + float(rng.choice([-1, 1])) * 10.0 ** -rng.uniform(12, 16.5))
            bearing = float(rng.uniform(-math.pi, math.pi))
            bx, by = pallet[0] + d * math.cos(bearing), pallet[1] + d * math.sin(bearing)
            pose = (bx - math.cos(yaw) * cx, by - math.sin(yaw) * cx, yaw)
            far = pockets.blades_far(pose, spread, pallet)
            code = _decide(p, pose, spread)
            if not far:
                counts["near"] += 1
                assert code == fs.FALLBACK, (pose, spread)
            elif code == fs.FALLBACK:
                counts["band"] += 1
            else:
                counts["far"] += 1
        assert counts["near"] > 500 and counts["far"] > 500
        assert counts["band"] < 0.2 * counts["far"]
        # spreads where Python's hypot rounds above C's: blades as far as C's radius says
        # "far" and Python's says "near"
        critical = 0
        for _ in range(20000):
            spread = float(rng.uniform(0.3, 0.7))
            a, b = pockets._blade_half_length_m, 0.5 * spread + pockets.half_width_m
            if not math.hypot(a, b) > abs(complex(a, b)):
                continue
            yaw = float(rng.uniform(-math.pi, math.pi))
            bearing = float(rng.uniform(-math.pi, math.pi))
            d = abs(complex(a, b)) + pockets._pallet_radius_m + FAR_SLACK_M
            bx, by = pallet[0] + d * math.cos(bearing), pallet[1] + d * math.sin(bearing)
            pose = (bx - math.cos(yaw) * cx, by - math.sin(yaw) * cx, yaw)
            dx = pose[0] + math.cos(yaw) * cx - pallet[0]
            dy = pose[1] + math.sin(yaw) * cx - pallet[1]
            if dx * dx + dy * dy > d * d and not pockets.blades_far(pose, spread, pallet):
                critical += 1
                p = base.copy()
                p[fs.P_FREE_BOX : fs.P_FREE_BOX + 4] = huge
                p[fs.P_BOUNDS : fs.P_BOUNDS + 4] = huge
                p[fs.P_PALLET : fs.P_PALLET + 3] = pallet
                p[fs.P_STAGE] = 0.0
                assert _decide(p, pose, spread) == fs.FALLBACK, (pose, spread)
        assert critical >= 3
        for k in range(4000):  # the free box's and the floor's edges
            p = base.copy()
            p[fs.P_PALLET : fs.P_PALLET + 3] = (1e6, 1e6, 0.0)
            p[fs.P_STAGE] = 0.0
            yaw = float(rng.uniform(-math.pi, math.pi))
            pose = (float(rng.uniform(-5, 5)), float(rng.uniform(-5, 5)), yaw)
            box = list(world_aabb(pose, rect))
            side = int(rng.integers(4))
            gap = float(rng.choice([-1e-12, -1e-15, 0.0, 1e-15, 1e-12]))
            edge = box.copy()
            edge[side] += -gap if side < 2 else gap  # gap > 0: the box inside
            edge = [v + (-1.0 if i < 2 else 1.0) * (i != side) for i, v in enumerate(edge)]
            inside = (
                edge[0] <= box[0] and edge[1] <= box[1] and box[2] <= edge[2] and box[3] <= edge[3]
            )
            if k % 2:
                p[fs.P_FREE_BOX : fs.P_FREE_BOX + 4] = edge
                p[fs.P_BOUNDS : fs.P_BOUNDS + 4] = huge
            else:
                p[fs.P_FREE_BOX : fs.P_FREE_BOX + 4] = huge
                p[fs.P_BOUNDS : fs.P_BOUNDS + 4] = edge
            code = _decide(p, pose, 0.5)
            counts["in" if inside else "out"] += 1
            assert (code != fs.FALLBACK) == inside, (k, pose, edge)
        assert counts["in"] > 1000 and counts["out"] > 1000
    finally:
        env.close()


def test_planner_delivery_as_the_python_path() -> None:
    """Up to the pallet, into its pockets, carrying, placing and withdrawing: the
    compiled step's parameters follow the pallet and the goal."""
    from forklift_env.agents import PlannerAgent
    from forklift_env.scene import load_scene

    scene = load_scene("thesis")
    agent = PlannerAgent.for_scene(scene)
    fast = ForkliftPalletEnv(scene=scene, max_episode_steps=4000)
    slow = ForkliftPalletEnv(scene=scene, max_episode_steps=4000)
    slow._free_steps = False
    counter = Counted(fast)
    try:
        obs, _ = fast.reset(seed=0)
        _same((obs, {}), (slow.reset(seed=0)[0], {}), "reset")
        steps = 0
        while not agent.done:
            action = agent.act(obs)
            a = fast.step(action)
            b = slow.step(action)
            for k, (x, y) in enumerate(zip(a, b, strict=True)):
                _same(x, y, f"step {steps} [{k}]")
            assert _truck(fast) == _truck(slow), steps
            obs = a[0]
            steps += 1
            if a[2] or a[3]:
                break
        assert a[4]["is_success"]
    finally:
        fast.close()
        slow.close()
    assert counter.taken >= 10


def test_python_path_when_the_step_is_not_free() -> None:
    """Lidar and a subclass's own step pieces keep every step in Python."""

    class Own(ForkliftPalletEnv):
        def _observation_values(self) -> list[float]:
            return super()._observation_values()

    for env in (
        ForkliftPalletEnv(scene="thesis", lidar_rays=4),
        Own(scene="thesis"),
    ):
        counter = Counted(env)
        env.reset(seed=0)
        for _ in range(30):
            env.step(np.array([0.5, 0.2, 0.0, 0.0], np.float32))
        assert counter.taken == 0
        assert env._free is None
        env.close()
    plain = ForkliftPalletEnv(scene="thesis")
    counter = Counted(plain)
    plain.reset(seed=0)
    for _ in range(30):
        plain.step(np.array([0.5, 0.2, 0.0, 0.0], np.float32))
    assert counter.taken >= 20
    with pytest.raises(ValueError, match="finite"):
        plain.step(np.array([math.nan, 0.0, 0.0, 0.0], np.float32))
    with pytest.raises(ValueError, match="shape"):
        plain.step(np.zeros(5, np.float32))
    plain.close()


def test_compiled_pieces_equal_python_math() -> None:
    """``remainder`` and ``wrap_angle`` bit for bit, halfway cases included."""
    rng = np.random.default_rng(3)
    tau = 2.0 * math.pi
    values = np.concatenate(
        [
            rng.uniform(-20.0, 20.0, 20000),
            (rng.integers(-6, 7, 2000) + 0.5) * tau,  # halfway: the even multiple
            rng.integers(-6, 7, 2000) * math.pi,
            [math.pi, -math.pi, 0.0, -0.0, 3 * math.pi, -3 * math.pi],
        ]
    ).tolist()
    for v in values:
        assert repr(fs.remainder(v, tau)) == repr(math.remainder(v, tau)), v
        assert repr(fs.wrap_angle(v)) == repr(wrap_angle(v)), v
    for v in values[:2000]:
        for y in (1.0, 0.75, 3.0):
            assert repr(fs.remainder(v, y)) == repr(math.remainder(v, y)), (v, y)
