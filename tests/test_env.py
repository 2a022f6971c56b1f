"""ForkliftPallet-v0: registration, Gymnasium conformance, determinism, pallet handling,
contacts, rewards, rendering and bad input."""

from __future__ import annotations

import math
import os
import pickle
import subprocess
import sys
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from gymnasium.utils.passive_env_checker import env_render_passive_checker

import forklift_env
from forklift_env.contacts import ContactMonitor, MovingState
from forklift_env.env import (
    DEFAULT_MAX_EPISODE_STEPS,
    DT_S,
    OBS,
    ForkliftPalletEnv,
    action_from_commands,
    commands_from_action,
)
from forklift_env.kinematics import TruckLimits
from forklift_env.models import EPAL, FORKLIFT
from forklift_env.pockets import PocketGeometry
from forklift_env.scene import SceneError

ROOT = Path(__file__).resolve().parent.parent
LIMITS = TruckLimits.from_spec(FORKLIFT)
SHORT_SPREAD_M = 2.0 * EPAL.pocket_centres_m("short")[1]
#: Truck x (m) with the fork tips 0.3 m short of a pallet at the origin (yaw 0, short side).
PRE_GRASP_X_M = -0.5 * EPAL.length_m - 0.3 - FORKLIFT.fork_tip_x_m
#: Distance (m) from the pre-grasp pose until the heel touches the pallet face.
INSERT_M = (-0.5 * EPAL.length_m - FORKLIFT.heel_x_m) - PRE_GRASP_X_M


def open_floor(goal: tuple[float, float, float] = (4.0, 0.0, 0.0), **extra: Any) -> dict[str, Any]:
    """A 20 x 12 m floor, the task pallet at the origin, the truck in front of it."""
    scene: dict[str, Any] = {
        "name": "open",
        "bounds": [-10.0, -6.0, 10.0, 6.0],
        "forklift": {"pose": [PRE_GRASP_X_M, 0.0, 0.0]},
        "pallets": [{"id": "P", "pose": [0.0, 0.0, 0.0]}],
        "task": {"pallet": "P", "goal": list(goal)},
    }
    scene.update(extra)
    return scene


def drive(env: ForkliftPalletEnv, commands: tuple[float, float, float, float], steps: int) -> Any:
    """Step ``steps`` times with physical commands; returns the last step's result."""
    out = None
    for _ in range(steps):
        out = env.step(action_from_commands(*commands, env.limits))
        if out[2] or out[3]:
            break
    return out


def travel(env: ForkliftPalletEnv, distance_m: float, speed_mps: float = 0.5) -> Any:
    """Drive straight ``distance_m`` (negative = reverse) exactly, landing on the distance."""
    n = int(math.floor(abs(distance_m) / (speed_mps * DT_S)))
    out = drive(env, (math.copysign(speed_mps, distance_m), 0.0, 0.0, 0.0), n)
    rest = abs(distance_m) - n * speed_mps * DT_S
    if rest > 1e-12 and not (out is not None and (out[2] or out[3])):  # not past the end
        out = drive(env, (math.copysign(rest / DT_S, distance_m), 0.0, 0.0, 0.0), 1)
    return out


def set_spread(env: ForkliftPalletEnv, spread_m: float) -> None:
    while abs(env.truck.spread_m - spread_m) > 1e-9:
        rate = max(
            -LIMITS.spread_rate_mps,
            min(LIMITS.spread_rate_mps, (spread_m - env.truck.spread_m) / DT_S),
        )
        drive(env, (0.0, 0.0, 0.0, rate), 1)


def set_lift(env: ForkliftPalletEnv, lift_m: float) -> Any:
    out = None
    while abs(env.truck.lift_m - lift_m) > 1e-9:
        rate = max(
            -LIMITS.lift_rate_mps, min(LIMITS.lift_rate_mps, (lift_m - env.truck.lift_m) / DT_S)
        )
        out = drive(env, (0.0, 0.0, rate, 0.0), 1)
        assert out is not None
        if out[2] or out[3]:
            break
    return out


# --------------------------------------------------------------------------- registration


def test_import_registers_the_env() -> None:
    spec = gym.spec("ForkliftPallet-v0")
    assert spec.entry_point == "forklift_env.env:ForkliftPalletEnv"
    assert spec.max_episode_steps == DEFAULT_MAX_EPISODE_STEPS
    assert forklift_env._MAX_EPISODE_STEPS == DEFAULT_MAX_EPISODE_STEPS
    env = gym.make("ForkliftPallet-v0", scene="thesis", max_episode_steps=7)
    env.reset(seed=0)
    for _ in range(7):
        *_, truncated, _ = env.step(np.zeros(4, dtype=np.float32))
    assert truncated
    env.close()


def test_make_with_module_prefix_imports_the_package() -> None:
    code = (
        "import gymnasium as gym\n"
        "env = gym.make('forklift_env:ForkliftPallet-v0', scene='thesis')\n"
        "obs, info = env.reset(seed=3)\n"
        "print(obs['observation'].shape[0])\n"
        "env.close()\n"
    )
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, env=env, check=True
    )
    assert out.stdout.strip().splitlines()[-1] == "14"


# --------------------------------------------------------------------------- conformance


@pytest.mark.parametrize(
    "kwargs",
    [
        {"scene": "thesis"},
        {"scene": "thesis", "lidar_rays": 16, "reward_type": "sparse"},
        {},  # a random scene per reset
    ],
)
def test_check_env_passes_without_warnings(kwargs: dict[str, Any]) -> None:
    env = gym.make("ForkliftPallet-v0", **kwargs)
    check_env(env.unwrapped, skip_render_check=True)
    env.close()


def test_render_rgb_array_passes_the_passive_checker() -> None:
    for camera in ("top", "chase"):
        env = gym.make("ForkliftPallet-v0", scene="thesis", render_mode="rgb_array", camera=camera)
        env.reset(seed=0)
        env_render_passive_checker(env.unwrapped)
        frame = env.render()
        assert (
            isinstance(frame, np.ndarray)
            and frame.shape == (240, 320, 3)
            and frame.dtype == np.uint8
        )
        assert frame.std() > 0
        env.close()
    assert ForkliftPalletEnv.metadata["render_fps"] == round(1.0 / DT_S)


def test_render_without_mode_warns_and_human_needs_a_display(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    env = ForkliftPalletEnv(scene="thesis")
    env.reset(seed=0)
    with pytest.warns(UserWarning, match="render_mode"):
        assert env.render() is None
    env.close()
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    if sys.platform.startswith("linux"):
        with pytest.raises(RuntimeError, match="display"):
            ForkliftPalletEnv(scene="thesis", render_mode="human")


def test_close_twice_and_step_after_close() -> None:
    env = gym.make("ForkliftPallet-v0", scene="thesis")
    env.reset(seed=0)
    env.close()
    env.close()
    raw = ForkliftPalletEnv(scene="thesis")
    raw.close()  # never reset
    with pytest.raises(RuntimeError, match="reset"):
        raw.step(np.zeros(4, dtype=np.float32))


def rollout(kwargs: dict[str, Any], seed: int, steps: int) -> list[Any]:
    env = ForkliftPalletEnv(**kwargs)
    rng = np.random.default_rng(seed)
    obs, info = env.reset(seed=seed)
    out: list[Any] = [obs, info]
    for _ in range(steps):
        step = env.step(rng.uniform(-1.0, 1.0, 4).astype(np.float32))
        out.append(step)
        if step[2] or step[3]:
            obs, info = env.reset()
            out.append((obs, info))
    env.close()
    return out


def same(a: Any, b: Any) -> bool:
    if isinstance(a, dict):
        return a.keys() == b.keys() and all(same(a[k], b[k]) for k in a)
    if isinstance(a, (list, tuple)):
        return len(a) == len(b) and all(same(x, y) for x, y in zip(a, b, strict=True))
    if isinstance(a, np.ndarray):
        return a.dtype == b.dtype and np.array_equal(a, b)
    return bool(a == b)


def test_same_seed_and_actions_give_identical_rollouts() -> None:
    for kwargs in ({"scene": "aisles", "lidar_rays": 8}, {}):
        assert same(rollout(kwargs, 11, 300), rollout(kwargs, 11, 300))


ROLLOUT_DIGEST = """
import hashlib, sys
import numpy as np
sys.path.insert(0, {root!r})
from forklift_env.env import ForkliftPalletEnv
env = ForkliftPalletEnv(scene="loading", lidar_rays=8)
rng = np.random.default_rng(5)
obs, info = env.reset(seed=5)
h = hashlib.sha256()
for _ in range(400):
    obs, r, term, trunc, info = env.step(rng.uniform(-1, 1, 4).astype(np.float32))
    for k in sorted(obs):
        h.update(obs[k].tobytes())
    h.update(repr((r, term, trunc, sorted(info.items()))).encode())
    if term or trunc:
        obs, info = env.reset()
print(h.hexdigest())
"""


def test_rollouts_are_identical_across_processes() -> None:
    code = ROLLOUT_DIGEST.format(root=str(ROOT))
    digests = {
        subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
        .stdout.strip()
        .splitlines()[-1]
        for _ in range(2)
    }
    assert len(digests) == 1


def test_env_pickles() -> None:
    env = ForkliftPalletEnv(scene="thesis", lidar_rays=4, reward_type="sparse")
    first, _ = env.reset(seed=2)
    clone = pickle.loads(pickle.dumps(env))
    again, _ = clone.reset(seed=2)
    assert same(first, again)
    assert clone.reward_type == "sparse" and clone.lidar_rays == 4
    env.close()
    clone.close()


def test_async_vector_env_with_four_workers() -> None:
    envs = gym.vector.AsyncVectorEnv(
        [
            lambda: gym.make("forklift_env:ForkliftPallet-v0", scene="thesis", lidar_rays=8)
            for _ in range(4)
        ],
        context="spawn",
    )
    obs, _ = envs.reset(seed=[0, 1, 2, 3])
    assert obs["observation"].shape == (4, 22)
    for _ in range(20):
        obs, rewards, terminated, truncated, infos = envs.step(envs.action_space.sample())
    assert rewards.shape == (4,)
    envs.close()


def test_record_video_with_rgb_array(tmp_path: Path) -> None:
    # RecordVideo writes through moviepy, a test dependency (pyproject's test extras)
    env = gym.make(
        "ForkliftPallet-v0", scene="thesis", render_mode="rgb_array", max_episode_steps=30
    )
    videos = tmp_path / "videos"  # a folder that does not exist yet
    env = gym.wrappers.RecordVideo(
        env, str(videos), episode_trigger=lambda e: True, disable_logger=True
    )
    env.reset(seed=0)
    done = False
    while not done:
        _, _, terminated, truncated, _ = env.step(np.array([1.0, 0.3, 0.0, 0.0], dtype=np.float32))
        done = terminated or truncated
    env.close()
    assert list(videos.glob("*.mp4"))


# --------------------------------------------------------------------------- actions


def test_action_scaling_round_trips_and_clips() -> None:
    for commands in ((1.3, 0.2, -0.1, 0.05), (-0.7, -0.5, 0.4, -0.2)):
        action = action_from_commands(*commands, LIMITS)
        assert commands_from_action(action, LIMITS) == pytest.approx(commands, abs=1e-6)
    assert commands_from_action((5.0, -9.0, 2.0, -3.0), LIMITS) == commands_from_action(
        (1.0, -1.0, 1.0, -1.0), LIMITS
    )
    # +1 steering turns left when driving forwards
    speed, steer, _, _ = commands_from_action((1.0, 1.0, 0.0, 0.0), LIMITS)
    assert speed == FORKLIFT.max_speed_mps and steer == pytest.approx(-FORKLIFT.max_steer_rad)


def test_out_of_range_actions_are_clipped() -> None:
    a, b = ForkliftPalletEnv(scene="thesis"), ForkliftPalletEnv(scene="thesis")
    a.reset(seed=0)
    b.reset(seed=0)
    for _ in range(10):
        oa, *_ = a.step(np.array([9.0, -4.0, 3.0, 2.0]))
        ob, *_ = b.step(np.array([1.0, -1.0, 1.0, 1.0], dtype=np.float32))
    assert same(oa, ob)
    assert oa["observation"][OBS["y_m"]] > -8.0  # it drove (the truck faces +y)


@pytest.mark.parametrize(
    "action, match",
    [
        (np.zeros(3), "shape"),
        (np.zeros((2, 4)), "shape"),
        (np.array([0.0, np.nan, 0.0, 0.0]), "finite"),
        (np.array([np.inf, 0.0, 0.0, 0.0]), "finite"),
    ],
)
def test_bad_actions_raise(action: Any, match: str) -> None:
    env = ForkliftPalletEnv(scene="thesis")
    env.reset(seed=0)
    with pytest.raises(ValueError, match=match):
        env.step(action)
    env.close()


# --------------------------------------------------------------------------- bad kwargs


@pytest.mark.parametrize(
    "kwargs, error, match",
    [
        ({"scene": "no_such_scene"}, SceneError, "neither a file nor a built-in"),
        ({"scene": "random:x"}, SceneError, "random seed"),
        ({"scene": open_floor(bounds=[0, 0, 1])}, SceneError, "bounds"),
        ({"reward_type": "shaped"}, ValueError, "reward_type"),
        ({"tolerance_position_m": -0.1}, ValueError, "tolerance_position_m"),
        ({"tolerance_yaw_rad": 0.0}, ValueError, "tolerance_yaw_rad"),
        ({"lidar_rays": -1}, ValueError, "lidar_rays"),
        ({"max_episode_steps": 0}, ValueError, "max_episode_steps"),
        ({"render_mode": "ansi"}, ValueError, "render_mode"),
        ({"camera": "side"}, ValueError, "camera"),
        ({"collision_reward": float("nan")}, ValueError, "collision_reward"),
    ],
)
def test_bad_arguments_raise_clear_errors(kwargs: dict[str, Any], error: type, match: str) -> None:
    with pytest.raises(error, match=match):
        ForkliftPalletEnv(**kwargs)


def test_bad_scene_file_is_rejected(tmp_path: Path) -> None:
    path = tmp_path / "bad.yaml"
    path.write_text("bounds: [0, 0, 10, 10]\nforklift: {pose: [1, 1]}\npallets: []\ntask: {}\n")
    with pytest.raises(SceneError, match="forklift.pose"):
        gym.make("ForkliftPallet-v0", scene=str(path))


# --------------------------------------------------------------------------- pallet handling


def test_pick_carry_place_and_withdraw() -> None:
    env = ForkliftPalletEnv(scene=open_floor(goal=(1.0, 0.0, math.pi)), reward_type="sparse")
    env.reset(seed=0)
    set_spread(env, SHORT_SPREAD_M)
    _, _, terminated, _, info = travel(env, INSERT_M)
    assert not terminated and info["forks_in_pockets"] and not info["attached"]
    assert info["collision"] is None
    _, _, terminated, _, info = set_lift(env, FORKLIFT.carry_lift_m)
    assert not terminated and info["attached"]
    pallet_z = FORKLIFT.carry_lift_m + FORKLIFT.fork_thickness_m - EPAL.pocket_height_m("short")[1]
    assert info["pallet_pose"][3] == pytest.approx(pallet_z)
    obs, _, terminated, _, info = travel(env, 1.0)
    assert not terminated and info["attached"]
    assert info["pallet_pose"][:2] == pytest.approx((1.0, 0.0), abs=1e-9)
    assert obs["observation"][OBS["attached"]] == 1.0
    assert obs["observation"][OBS["pallet_z_m"]] == pytest.approx(pallet_z, abs=1e-6)
    _, reward, terminated, _, info = set_lift(env, FORKLIFT.insert_lift_m)
    assert not info["attached"] and info["pallet_pose"][3] == 0.0 and not terminated
    assert not info["placed"] and reward == -1.0  # the forks are still in the pockets
    assert env.world is not None
    assert env.world.pallet_pose("P") == pytest.approx((1.0, 0.0, 0.0, 0.0), abs=1e-6)
    obs, reward, terminated, _, info = travel(env, -(INSERT_M + 0.1))
    assert info["placed"] and info["is_success"] and terminated and reward == 0.0
    assert obs["achieved_goal"][4] == 1.0
    assert info["position_error_m"] == pytest.approx(0.0, abs=1e-9)  # goal yaw pi == yaw 0
    env.close()


def test_lift_outside_the_pockets_lifts_nothing() -> None:
    env = ForkliftPalletEnv(scene=open_floor())
    env.reset(seed=0)
    set_spread(env, SHORT_SPREAD_M)
    travel(env, 0.25)  # fork tips 5 cm short of the pallet face
    _, _, terminated, _, info = set_lift(env, 0.5)
    assert not terminated and not info["attached"] and not info["forks_in_pockets"]
    assert info["pallet_pose"] == (0.0, 0.0, 0.0, 0.0)
    env.close()


def test_forks_barely_in_the_pockets_lift_into_the_deck_and_collide() -> None:
    env = ForkliftPalletEnv(scene=open_floor())
    env.reset(seed=0)
    set_spread(env, SHORT_SPREAD_M)
    _, _, terminated, _, info = travel(env, 0.3 + 0.3)  # blades 0.3 m in: less than half
    assert not terminated and not info["forks_in_pockets"]
    _, _, terminated, _, info = set_lift(env, FORKLIFT.carry_lift_m)
    assert terminated and not info["attached"]
    assert info["collision"] == ("forklift", "pallet:P")
    assert info["collision_links"][0] in ("fork_left", "fork_right")
    env.close()


def test_forks_above_the_deck_lift_nothing_and_at_insert_height_lift_it() -> None:
    for lift, lifts in ((1.0, False), (FORKLIFT.insert_lift_m, True)):
        env = ForkliftPalletEnv(scene=open_floor())
        env.reset(seed=0)
        set_spread(env, SHORT_SPREAD_M)
        set_lift(env, lift)
        _, _, terminated, _, info = travel(env, INSERT_M)  # over the deck, or into the pockets
        assert not terminated and info["collision"] is None
        assert info["forks_in_pockets"] == lifts
        _, _, terminated, _, info = set_lift(env, lift + 0.2)
        assert not terminated and info["attached"] == lifts
        assert (info["pallet_pose"][3] > 0.1) == lifts
        env.close()


def test_blades_at_deck_height_are_not_in_the_pockets_and_collide() -> None:
    env = ForkliftPalletEnv(scene=open_floor())
    env.reset(seed=0)
    set_spread(env, SHORT_SPREAD_M)
    # blade top faces 2 cm above the underside of the deck: they run into the cross board
    set_lift(env, EPAL.pocket_height_m("short")[1] - FORKLIFT.fork_thickness_m + 0.02)
    _, _, terminated, _, info = travel(env, INSERT_M)
    assert terminated and not info["forks_in_pockets"] and not info["attached"]
    assert info["collision"] == ("forklift", "pallet:P")
    assert info["collision_links"][0] in ("fork_left", "fork_right")
    env.close()


def test_pushing_the_engaged_forks_past_the_heel_is_a_collision() -> None:
    env = ForkliftPalletEnv(scene=open_floor())
    env.reset(seed=0)
    set_spread(env, SHORT_SPREAD_M)
    _, _, terminated, _, info = travel(env, INSERT_M - 0.01)
    assert not terminated and info["forks_in_pockets"]  # engaged: the blades may touch
    _, _, terminated, _, info = drive(env, (0.5, 0.0, 0.0, 0.0), 12)  # heel into the face
    assert terminated and info["forks_in_pockets"]
    assert info["collision"] == ("forklift", "pallet:P")
    heel = env.truck.x_m + FORKLIFT.heel_x_m
    assert -0.5 * EPAL.length_m < heel <= -0.5 * EPAL.length_m + 0.5 * DT_S + 1e-9
    env.close()


@pytest.mark.parametrize(
    ("link", "z_m", "counts"),
    [
        ("carriage", 0.10, True),  # carriage and backrest
        ("chassis", 0.12, True),  # the mast is part of the chassis link
        ("fork_left", 0.10, True),  # the shank, above the blade's top face
        ("fork_right", FORKLIFT.insert_lift_m + FORKLIFT.fork_thickness_m, False),  # blade
        ("fork_left", FORKLIFT.insert_lift_m, False),  # the blade's underside
    ],
)
def test_only_the_blades_may_touch_the_engaged_pallet(link: str, z_m: float, counts: bool) -> None:
    from forklift_env.contacts import MovingState
    from forklift_env.world import Contact

    env = ForkliftPalletEnv(scene=open_floor())
    env.reset(seed=0)
    monitor = env._monitor
    assert monitor is not None
    engaged = MovingState((0.0, 0.0, 0.0), FORKLIFT.insert_lift_m, 0.37, 0.0, 0.0, None, 0.0, True)
    loose = MovingState((0.0, 0.0, 0.0), FORKLIFT.insert_lift_m, 0.37, 0.0, 0.0, None, 0.0, False)
    contact = Contact("forklift", "pallet:P", link, "pallet", -0.01, (-0.6, 0.18, z_m))
    assert monitor.counts(contact, engaged) == counts
    assert monitor.counts(contact, loose)  # not engaged: every contact is a collision
    env.close()


def test_pocket_geometry() -> None:
    pockets = PocketGeometry(FORKLIFT, EPAL)
    pallet = (2.0, 1.0, 0.7)
    c, s = math.cos(0.7), math.sin(0.7)
    # forks fully in from the short side, and from the long side
    depth = -0.5 * EPAL.length_m - FORKLIFT.heel_x_m
    truck = (2.0 + c * depth, 1.0 + s * depth, 0.7)
    assert pockets.in_pockets(truck, FORKLIFT.insert_lift_m, SHORT_SPREAD_M, pallet)
    assert not pockets.in_pockets(truck, FORKLIFT.insert_lift_m, FORKLIFT.spread_max_m, pallet)
    assert not pockets.clear_of(truck, SHORT_SPREAD_M, pallet)
    long_spread = 2.0 * EPAL.pocket_centres_m("long")[1]
    depth = -0.5 * EPAL.width_m - FORKLIFT.heel_x_m
    yaw = 0.7 + 0.5 * math.pi
    truck = (2.0 + math.cos(yaw) * depth, 1.0 + math.sin(yaw) * depth, yaw)
    assert pockets.in_pockets(truck, FORKLIFT.insert_lift_m, long_spread, pallet)
    # the long-side pocket floor is the bottom boards: blades below it are not in the pockets
    assert not pockets.in_pockets(truck, 0.0, long_spread, pallet)
    far = (truck[0] - 3.0 * math.cos(yaw), truck[1] - 3.0 * math.sin(yaw), yaw)
    assert pockets.clear_of(far, long_spread, pallet)
    assert not pockets.in_pockets(far, FORKLIFT.insert_lift_m, long_spread, pallet)


# --------------------------------------------------------------------------- contacts


def test_driving_into_a_wall_ends_the_episode_the_step_it_happens() -> None:
    wall_x = 3.0
    scene = open_floor(
        obstacles=[
            {"kind": "wall", "start": [wall_x, -3.0], "end": [wall_x, 3.0], "thickness": 0.2}
        ],
        pallets=[{"id": "P", "pose": [-7.0, 4.0, 0.0]}],
        task={"pallet": "P", "goal": [-7.0, -4.0, 0.0]},
        forklift={"pose": [-4.0, 0.0, 0.0]},
    )
    env = ForkliftPalletEnv(scene=scene)
    env.reset(seed=0)
    step = FORKLIFT.max_speed_mps * DT_S
    _, reward, terminated, truncated, info = drive(
        env, (FORKLIFT.max_speed_mps, 0.0, 0.0, 0.0), 200
    )
    assert terminated and not truncated
    assert info["collision"] == ("forklift", "obstacle:0:wall")
    assert (
        info["collision_links"] == ("fork_left", "wall")
        or info["collision_links"][0] == "fork_right"
    )
    tip = env.truck.x_m + FORKLIFT.fork_tip_x_m
    face = wall_x - 0.1
    assert face < tip <= face + step + 1e-9  # caught on the first step that touches
    assert reward <= -(DEFAULT_MAX_EPISODE_STEPS + 1)  # the default collision_reward
    env.close()


def test_swept_check_catches_a_thin_wall_crossed_in_one_long_step() -> None:
    scene = open_floor(
        obstacles=[{"kind": "wall", "start": [0.0, -3.0], "end": [0.0, 3.0], "thickness": 0.02}],
        pallets=[{"id": "P", "pose": [-7.0, 4.0, 0.0]}],
        task={"pallet": "P", "goal": [-7.0, -4.0, 0.0]},
        forklift={"pose": [-4.0, 0.0, 0.0]},
    )
    env = ForkliftPalletEnv(scene=scene)
    env.reset(seed=0)
    monitor = env._monitor
    assert isinstance(monitor, ContactMonitor)

    def state(x: float) -> MovingState:
        return MovingState((x, 0.0, 0.0), 0.03, 0.3, 0.0, 0.0, None, 0.0, False)

    # both ends free: the truck is wholly before the wall, then wholly beyond it
    assert monitor.query(state(-2.5), monitor.candidates(((-5, -1, 5, 1),)))[1] is None
    assert monitor.query(state(2.5), monitor.candidates(((-5, -1, 5, 1),)))[1] is None
    monitor.clearance_m = 0.0
    contact = monitor.check_step(state(-2.5), state(2.5), 5.0, 0.0, restart=True)
    assert contact is not None and contact.body_b == "obstacle:0:wall"
    assert monitor.check_step(state(-5.0), state(-2.5), 2.5, 0.0, restart=True) is None
    env.close()


def test_leaving_the_floor_is_a_collision_with_its_bounds() -> None:
    env = ForkliftPalletEnv(scene=open_floor(forklift={"pose": [-7.0, 0.0, math.pi]}))
    env.reset(seed=0)
    *_, terminated, _, info = drive(env, (FORKLIFT.max_speed_mps, 0.0, 0.0, 0.0), 100)
    assert terminated and info["collision"] == ("forklift", "bounds")
    env.close()


# --------------------------------------------------------------------------- observation


def test_observation_layout_and_lidar() -> None:
    scene = open_floor(
        obstacles=[{"kind": "wall", "start": [3.0, -3.0], "end": [3.0, 3.0], "thickness": 0.2}],
        pallets=[{"id": "P", "pose": [-7.0, 4.0, 0.0]}],
        task={"pallet": "P", "goal": [-7.0, -4.0, 0.0]},
        forklift={"pose": [-2.0, 0.0, 0.0]},
    )
    env = ForkliftPalletEnv(scene=scene, lidar_rays=4)
    obs, info = env.reset(seed=0)
    o = obs["observation"]
    assert o.shape == (18,) and o.dtype == np.float32
    assert o[OBS["x_m"]] == -2.0 and o[OBS["cos_yaw"]] == 1.0
    assert o[OBS["lift_m"]] == pytest.approx(FORKLIFT.insert_lift_m)
    assert o[OBS["spread_m"]] == pytest.approx(FORKLIFT.spread_min_m)
    assert (o[OBS["pallet_dx_m"]], o[OBS["pallet_dy_m"]]) == pytest.approx((-5.0, 4.0))
    ahead = 2.9 - (-2.0 + FORKLIFT.fork_tip_x_m)  # wall face minus fork tips
    lidar = o[14:]
    assert lidar[0] == pytest.approx(ahead, abs=2e-3)
    assert lidar[1] == pytest.approx(10.0) and lidar[3] == pytest.approx(10.0)
    assert obs["desired_goal"].tolist() == pytest.approx([-7.0, -4.0, 1.0, 0.0, 1.0])
    assert obs["achieved_goal"].tolist() == pytest.approx([-7.0, 4.0, 1.0, 0.0, 1.0])
    assert obs in env.observation_space
    env.close()


def test_compute_reward_is_vectorised_and_matches_step() -> None:
    for reward_type in ("dense", "sparse"):
        env = ForkliftPalletEnv(scene="thesis", reward_type=reward_type)
        obs, _ = env.reset(seed=0)
        rng = np.random.default_rng(0)
        achieved, desired, infos, rewards = [], [], [], []
        for _ in range(30):
            obs, reward, _, _, info = env.step(rng.uniform(-1, 1, 4).astype(np.float32))
            assert reward == env.compute_reward(obs["achieved_goal"], obs["desired_goal"], info)
            achieved.append(obs["achieved_goal"])
            desired.append(obs["desired_goal"])
            infos.append(info)
            rewards.append(reward)
        batch = env.compute_reward(np.stack(achieved), np.stack(desired), np.array(infos))
        assert isinstance(batch, np.ndarray) and batch.shape == (30,)
        assert np.array_equal(batch, np.array(rewards))
        # hindsight: the achieved goal as the desired one is a success
        her = np.asarray(
            env.compute_reward(np.stack(achieved), np.stack(achieved), np.array(infos))
        )
        collided = np.array([i["collision"] is not None for i in infos])
        assert np.all(her[~collided] == 0.0)
        env.close()
    env = ForkliftPalletEnv(scene="thesis", reward_type="sparse", collision_reward=-100.0)
    a = np.array([1.0, 0.0, math.cos(2 * 0.1), math.sin(2 * 0.1), 1.0])
    d = np.array([0.0, 0.0, 1.0, 0.0, 1.0])
    assert env.compute_reward(a, d, {"collision": None}) == -1.0
    assert env.compute_reward(a, d, {"collision": ("forklift", "bounds")}) == -101.0
    flipped = np.array([0.0, 0.0, math.cos(2 * math.pi), math.sin(2 * math.pi), 1.0])
    assert env.compute_reward(flipped, d) == 0.0  # yaw + pi: the same goal
    env.close()


def test_tolerances_override_the_scene() -> None:
    env = ForkliftPalletEnv(scene="thesis", tolerance_position_m=0.5, tolerance_yaw_rad=0.2)
    env.reset(seed=0)
    assert (env.tolerance_position_m, env.tolerance_yaw_rad) == (0.5, 0.2)
    env.close()
    env = ForkliftPalletEnv(scene="thesis")
    env.reset(seed=0)
    assert env.tolerance_position_m == pytest.approx(0.10)
    assert env.tolerance_yaw_rad == pytest.approx(0.0873)
    env.close()


def test_thousand_random_steps_stay_in_the_observation_space() -> None:
    env = gym.make("ForkliftPallet-v0", scene="aisles", lidar_rays=8)
    env.action_space.seed(0)
    obs, _ = env.reset(seed=0)
    for _ in range(1000):
        obs, _, terminated, truncated, _ = env.step(env.action_space.sample())
        assert obs in env.observation_space
        if terminated or truncated:
            obs, _ = env.reset()
    env.close()
    env.close()


def test_compute_reward_refuses_goals_of_the_wrong_shape() -> None:
    env = ForkliftPalletEnv(scene="thesis")
    with pytest.raises(ValueError, match=r"shape \(\.\.\., 5\)"):
        env.compute_reward(np.zeros(3), np.zeros(5), {})
    env.close()


def test_step_reward_equals_compute_reward_after_a_horizon_change() -> None:
    """The collision reward is read at reset: step and compute_reward agree on it even when
    ``max_episode_steps`` changes in the middle of an episode."""
    env = gym.make("ForkliftPallet-v0", scene="thesis")
    u = env.unwrapped
    assert isinstance(u, ForkliftPalletEnv)
    obs, _ = env.reset(seed=0)
    before = u.collision_reward
    u.max_episode_steps = 1000
    assert u.collision_reward != before
    for _ in range(200):  # backwards into the floor's bounds
        obs, r, terminated, truncated, info = env.step(np.array([-1.0, 0, 0, 0], np.float32))
        if terminated or truncated:
            break
    assert info["collision"]
    assert r == u.compute_reward(obs["achieved_goal"], obs["desired_goal"], info)
    assert float(r) < before / 2  # the collision reward of the episode's own horizon
    env.close()
