"""The Gymnasium environment ``ForkliftPallet-v0``: pick up an EPAL pallet, deliver it.

The truck is the kinematic model of ``forklift_env.kinematics``; pybullet (through
``forklift_env.world``, the one module that imports it) only holds the bodies for contact
checks, lidar rays and pictures. The pieces, each usable alone:

- ``commands_from_action`` / ``action_from_commands``: the normalised action <-> physical
  commands;
- ``forklift_env.pockets.PocketGeometry``: where the fork blades are relative to a pallet
  (inside its pockets, clear of it), pure geometry;
- ``forklift_env.contacts.ContactMonitor``: the swept contact check of one step (broad
  phase on axis-aligned boxes, conservative advancement between the poses of the step);
- ``ForkliftPalletEnv``: the environment composing them (see its docstring).
"""

from __future__ import annotations

import math
import os
import sys
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, SupportsFloat

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.utils import EzPickle
from numpy.typing import NDArray

from forklift_env.contacts import ContactMonitor, MovingState
from forklift_env.frames import world_aabb
from forklift_env.kinematics import Truck, TruckLimits
from forklift_env.models import TRUCKS, ForkliftSpec
from forklift_env.pockets import VERTICAL_TOLERANCE_M, PocketGeometry
from forklift_env.scene import Scene, load_scene
from forklift_env.world import FORKLIFT_NAME, Contact, World
from planners.poses import FloatArray, Pose, compose, relative, wrap_angle

#: Duration of one ``step`` (s); ``render_fps`` is its inverse.
DT_S = 0.05
#: Episode length of the registered env (steps; 150 s of simulated time).
DEFAULT_MAX_EPISODE_STEPS = 3000
#: Height of the lidar's scan plane above the floor (m): through the top deck of a pallet.
LIDAR_HEIGHT_M = 0.13
#: Lidar range (m), measured from the truck's bounding rectangle.
LIDAR_RANGE_M = 10.0
#: The pallet rests on the floor when its underside is lower than this (m).
RESTING_TOLERANCE_M = 1e-6
#: Dense reward: metres of penalty per radian of yaw error (half a pallet length).
YAW_WEIGHT_M_PER_RAD = 0.6
#: Dense reward: penalty (m) while the pallet is not placed (lifted, attached or forks in it).
PLACED_WEIGHT_M = 1.0
#: Reward added on the step of a collision, both reward types (``collision_reward``).
DEFAULT_COLLISION_REWARD = -100.0
#: Position bound (m) of the observation when every reset draws a random scene.
RANDOM_SCENE_POSITION_LIMIT_M = 50.0
#: Pseudo-body named in ``info["collision"]`` when the truck or its load leaves the floor.
BOUNDS_NAME = "bounds"

OBSERVATION_FIELDS = (
    "x_m",
    "y_m",
    "cos_yaw",
    "sin_yaw",
    "speed_mps",
    "steer_rad",
    "lift_m",
    "spread_m",
    "attached",
    "pallet_dx_m",
    "pallet_dy_m",
    "pallet_cos_2dyaw",
    "pallet_sin_2dyaw",
    "pallet_z_m",
)
#: Index of each field in ``observation["observation"]`` (lidar ranges follow the last).
OBS = {name: i for i, name in enumerate(OBSERVATION_FIELDS)}
GOAL_FIELDS = ("x_m", "y_m", "cos_2yaw", "sin_2yaw", "placed")

REWARD_TYPES = ("dense", "sparse")
CAMERAS = ("top", "chase")


# --------------------------------------------------------------------------- actions


def commands_from_action(
    action: Sequence[float] | NDArray[np.floating[Any]], limits: TruckLimits
) -> tuple[float, float, float, float]:
    """Physical commands of a normalised action (each component clipped to [-1, 1]).

    Returns ``(speed_mps, steer_target_rad, lift_rate_mps, spread_rate_mps)``:
    ``a[0]`` scales ``max_speed_mps`` forwards (> 0) or ``max_reverse_speed_mps`` backwards;
    ``a[1] = +1`` asks for ``-max_steer_rad`` at the rear wheels, the tightest left turn
    when driving forwards; ``a[2]``, ``a[3]`` scale the lift and spread rates.
    """
    a0, a1, a2, a3 = (min(1.0, max(-1.0, float(v))) for v in action)
    speed = a0 * (limits.max_speed_mps if a0 >= 0.0 else limits.max_reverse_speed_mps)
    return (
        speed,
        -a1 * limits.max_steer_rad,
        a2 * limits.lift_rate_mps,
        a3 * limits.spread_rate_mps,
    )


def action_from_commands(
    speed_mps: float,
    steer_target_rad: float,
    lift_rate_mps: float,
    spread_rate_mps: float,
    limits: TruckLimits,
) -> NDArray[np.float32]:
    """The normalised action (4,) float32 of physical commands (inverse of
    ``commands_from_action``, clipped to [-1, 1])."""
    top = limits.max_speed_mps if speed_mps >= 0.0 else limits.max_reverse_speed_mps
    raw = (
        speed_mps / top,
        -steer_target_rad / limits.max_steer_rad,
        lift_rate_mps / limits.lift_rate_mps,
        spread_rate_mps / limits.spread_rate_mps,
    )
    return np.clip(np.array(raw, dtype=np.float32), -1.0, 1.0)


# --------------------------------------------------------------------------- the env


def _goal_vector(x: float, y: float, yaw: float, placed: bool) -> NDArray[np.float32]:
    return np.array(
        (x, y, math.cos(2.0 * yaw), math.sin(2.0 * yaw), 1.0 if placed else 0.0), dtype=np.float32
    )


def _has_display() -> bool:
    if sys.platform.startswith("linux"):
        return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))
    return True


class ForkliftPalletEnv(gym.Env[dict[str, Any], NDArray[np.float32]], EzPickle):
    """Pick up an EPAL Euro-pallet with a forklift and deliver it to a goal pose.

    ## Description

    A counterbalance forklift (front drive axle, rear steered wheels, a fork positioner)
    drives kinematically in a warehouse scene (``forklift_env.scene``), slides its forks
    into the pockets of the task pallet, lifts it, carries it to the goal pose, lowers it
    onto the floor and backs out. pybullet checks contacts after every step: the truck
    (every link) and the carried pallet against everything else. The task is
    goal-conditioned like highway-env's ``parking-v0``, so hindsight experience replay
    works (``compute_reward`` is vectorised).

    ## Action Space

    ``Box(-1, 1, (4,), float32)``; values outside are clipped, non-finite values or a
    wrong shape raise ``ValueError``.

    | index | action | -1 | +1 | unit |
    |---|---|---|---|---|
    | 0 | drive speed of the front-axle centre | -2.0 (reverse) | +2.0 (forks first) | m/s |
    | 1 | steering target (rear wheels, 1.5 rad/s) | right at min. radius | left at min. radius | rad (+-0.686) |
    | 2 | lift rate of the forks | -0.40 | +0.40 | m/s |
    | 3 | spread rate of the fork positioner | -0.20 | +0.20 | m/s |

    The numbers are those of the scene's truck model (``scene.forklift.model``, the
    default ``cb2500`` of ``forklift_env.models`` quoted here): ``max_speed_mps``,
    ``max_reverse_speed_mps``, ``lift_rate_mps``, ``spread_rate_mps``,
    ``steer_rate_radps``; the steering limit is ``atan(wheelbase / min_turn_radius)`` with
    the scene's minimum turning radius (1.71 m by default: the planner's radius). The lift
    stays in [0, 1.80] m and the spread in [0.30, 0.70] m. One step lasts ``DT_S`` = 0.05 s:
    the steering moves towards its target at its rate, then the truck drives an exact
    circular arc (``forklift_env.kinematics``).

    ## Observation Space

    ``Dict`` with ``observation``, ``achieved_goal`` and ``desired_goal`` (float32).
    ``L`` is the position bound: the largest ``|coordinate|`` of the scene's floor bounds
    plus 1 m (``RANDOM_SCENE_POSITION_LIMIT_M`` = 50 m when every reset draws a random scene).

    ``observation`` (14 + ``lidar_rays``,):

    | index | observation | min | max | unit |
    |---|---|---|---|---|
    | 0, 1 | x, y of the front-axle centre | -L | L | m |
    | 2, 3 | cos, sin of the truck's yaw | -1 | 1 | |
    | 4 | speed (signed, + = forks first) | -2.0 | 2.0 | m/s |
    | 5 | rear steering angle (+ = wheels turned counter-clockwise) | -pi/2 | pi/2 | rad |
    | 6 | lift: blade underside above the floor | 0 | 1.8 | m |
    | 7 | spread: fork centre to fork centre | 0.3 | 0.7 | m |
    | 8 | pallet attached to the forks | 0 | 1 | |
    | 9, 10 | task pallet centre in the truck frame (x along the forks) | -3L | 3L | m |
    | 11, 12 | cos, sin of twice the pallet's yaw relative to the truck | -1 | 1 | |
    | 13 | height of the pallet's underside | 0 | 1.8 | m |
    | 14... | lidar: free distance from the truck's bounding rectangle along ray ``i`` at ``2 pi i / lidar_rays`` from the forks, 0.13 m above the floor (pybullet ``rayTestBatch``) | 0 | 10 | m |

    ``achieved_goal`` and ``desired_goal`` (5,): x, y (m, in [-L, L]), cos 2 yaw, sin 2 yaw
    (so yaw and yaw + pi, the same placement of a symmetric pallet, coincide) and
    ``placed`` (0/1): the pallet rests on the floor, released, with the forks withdrawn
    clear of it. The desired goal is the scene's ``task.goal`` with ``placed = 1``.

    ## Rewards

    ``reward = compute_reward(achieved_goal, desired_goal, info)``:

    - ``"sparse"``: 0 when the achieved goal is within the tolerances of the desired one
      (position, yaw modulo pi, same ``placed``), else -1;
    - ``"dense"``: ``-(d + 0.6 m/rad * dyaw + 1.0 m * |placed - placed_goal|)`` with the
      position error ``d`` (m) and the yaw error modulo pi ``dyaw`` (rad);
    - both: plus ``collision_reward`` (default -100) on the step of a collision
      (``info["collision"]`` is not None). ``info`` may be one dict or a sequence of
      dicts (vectorised calls); without it no collision term is added.

    ## Starting State

    The truck at the scene's ``forklift.pose``, standing, wheels straight, lift 0.03 m
    (``insert_lift_m``), spread 0.30 m; every pallet at its scene pose on the floor. Fixed
    scenes start identically on every reset; with ``scene=None`` each reset draws the scene
    ``random:<k>`` with ``k`` from the env's seeded generator.

    ## Pallet handling

    The task pallet becomes attached when both blades are in its pockets
    (``PocketGeometry``) and rise to touch the underside of its deck; it then rides on the
    forks (its pose fixed in the truck frame, its underside at ``lift + 0.04 m - pocket
    top``) and is released, resting on the floor, when the forks are lowered until it
    touches down. A lift with the blades outside the pockets lifts nothing. Other pallets
    are obstacles.

    ## Episode End

    - Termination, success (``info["is_success"]``): the pallet within
      ``tolerance_position_m`` of the goal position and ``tolerance_yaw_rad`` of its yaw
      (modulo pi), resting on the floor, released, forks withdrawn clear of it.
    - Termination, collision: any contact (penetration > 0.1 mm) other than the engaged
      forks with the task pallet; ``info["collision"]`` names the two bodies, e.g.
      ``("forklift", "obstacle:0:wall")``. Leaving the floor's bounds is a collision with
      ``"bounds"``. The check covers the swept motion of the step (``ContactMonitor``).
    - Truncation: ``max_episode_steps`` steps (3000 = 150 s for the registered env).

    ``info`` holds ``is_success``, ``collision`` (None or two body names),
    ``collision_links`` (None or two link names), ``attached``, ``forks_in_pockets``,
    ``placed``, ``position_error_m``, ``yaw_error_rad`` and ``pallet_pose``
    (x, y, yaw, z_underside).

    ## Arguments

    ```python
    import gymnasium as gym
    import forklift_env  # registers ForkliftPallet-v0

    env = gym.make("ForkliftPallet-v0", scene="thesis", render_mode="rgb_array")
    ```

    - ``scene``: a scene file, a built-in name (``thesis``, ``aisles``, ``loading``),
      ``random:<seed>``, a parsed mapping or a ``Scene``; ``None`` (default) draws a
      random scene at every reset. Invalid scenes raise ``SceneError``.
    - ``render_mode``: ``None``, ``"rgb_array"`` (headless, pybullet's TinyRenderer) or
      ``"human"`` (the pybullet window; needs a display).
    - ``reward_type``: ``"dense"`` (default) or ``"sparse"``.
    - ``lidar_rays``: number of lidar rays, 0 (default) for none.
    - ``max_episode_steps``: ``gym.make``'s time limit (default 3000); given to the class
      itself, the env truncates on its own.
    - ``tolerance_position_m``, ``tolerance_yaw_rad``: success tolerances (> 0); default the
      scene's (0.10 m and 5 degrees unless the scene says otherwise).
    - ``collision_reward``: reward added on a collision (default -100; 0 for a pure 0/-1
      sparse reward).
    - ``camera``: ``"top"`` (default, the whole floor from above) or ``"chase"`` (behind
      the truck); ``render_width``, ``render_height``: picture size in pixels (320 x 240).

    ## Version History

    - v0: initial version.
    """

    metadata: dict[str, Any] = {
        "render_modes": ["human", "rgb_array"],
        "render_fps": round(1.0 / DT_S),
    }

    def __init__(
        self,
        scene: str | Path | Scene | Mapping[str, Any] | None = None,
        render_mode: str | None = None,
        reward_type: str = "dense",
        lidar_rays: int = 0,
        max_episode_steps: int | None = None,
        tolerance_position_m: float | None = None,
        tolerance_yaw_rad: float | None = None,
        collision_reward: float = DEFAULT_COLLISION_REWARD,
        camera: str = "top",
        render_width: int = 320,
        render_height: int = 240,
    ) -> None:
        EzPickle.__init__(
            self,
            scene=scene,
            render_mode=render_mode,
            reward_type=reward_type,
            lidar_rays=lidar_rays,
            max_episode_steps=max_episode_steps,
            tolerance_position_m=tolerance_position_m,
            tolerance_yaw_rad=tolerance_yaw_rad,
            collision_reward=collision_reward,
            camera=camera,
            render_width=render_width,
            render_height=render_height,
        )
        self._world: World | None = None
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(
                f"render_mode must be None, 'human' or 'rgb_array', got {render_mode!r}"
            )
        if render_mode == "human" and not _has_display():
            raise RuntimeError(
                "render_mode='human' needs a display (DISPLAY is not set); use 'rgb_array' headless"
            )
        if reward_type not in REWARD_TYPES:
            raise ValueError(f"reward_type must be 'dense' or 'sparse', got {reward_type!r}")
        if (
            isinstance(lidar_rays, bool)
            or not isinstance(lidar_rays, (int, np.integer))
            or lidar_rays < 0
        ):
            raise ValueError(f"lidar_rays must be an integer >= 0, got {lidar_rays!r}")
        if max_episode_steps is not None and (
            isinstance(max_episode_steps, bool)
            or not isinstance(max_episode_steps, (int, np.integer))
            or max_episode_steps < 1
        ):
            raise ValueError(
                f"max_episode_steps must be an integer >= 1 or None, got {max_episode_steps!r}"
            )
        for name, value in (
            ("tolerance_position_m", tolerance_position_m),
            ("tolerance_yaw_rad", tolerance_yaw_rad),
        ):
            if value is not None and not (
                isinstance(value, (int, float)) and math.isfinite(value) and value > 0
            ):
                raise ValueError(f"{name} must be a finite number > 0, got {value!r}")
        if not (isinstance(collision_reward, (int, float)) and math.isfinite(collision_reward)):
            raise ValueError(f"collision_reward must be a finite number, got {collision_reward!r}")
        if camera not in CAMERAS:
            raise ValueError(f"camera must be 'top' or 'chase', got {camera!r}")
        for name, size in (("render_width", render_width), ("render_height", render_height)):
            if isinstance(size, bool) or not isinstance(size, int) or size < 1:
                raise ValueError(f"{name} must be a positive integer, got {size!r}")

        self.render_mode = render_mode
        self.reward_type = reward_type
        self.lidar_rays = int(lidar_rays)
        self.max_episode_steps = None if max_episode_steps is None else int(max_episode_steps)
        self.collision_reward = float(collision_reward)
        self.camera = camera
        self.render_size = (render_width, render_height)
        self._tolerance_override = (tolerance_position_m, tolerance_yaw_rad)
        self._fixed_scene: Scene | None = None
        if scene is not None:
            self._fixed_scene = scene if isinstance(scene, Scene) else load_scene(scene)
            limit = max(abs(v) for v in self._fixed_scene.bounds) + 1.0
        else:
            limit = RANDOM_SCENE_POSITION_LIMIT_M
        self.position_limit_m = float(limit)
        models = (
            [self._fixed_scene.forklift.model]
            if self._fixed_scene is not None
            else list(TRUCKS.values())
        )
        self.model: ForkliftSpec = models[0]
        """The truck model of the current (or, before ``reset``, the first) scene."""
        self.pockets: PocketGeometry | None = None
        self.limits = TruckLimits.from_spec(self.model)
        self.truck = Truck(self.limits)
        self.scene: Scene | None = None
        self._monitor: ContactMonitor | None = None
        self._lidar_local: tuple[FloatArray, FloatArray] | None = None
        self._lidar_rect: tuple[float, float, float, float] | None = None
        self._collision: Contact | None = None
        self._out_of_bounds = False
        self._last_render_s = 0.0
        self._define_spaces(models)
        self._reset_episode_state()

    # ------------------------------------------------------------------ spaces

    def _define_spaces(self, models: list[ForkliftSpec]) -> None:
        """Spaces wide enough for every truck in ``models`` (the scene's, or every
        registered truck for random scenes)."""
        L = self.position_limit_m
        reverse = max(f.max_reverse_speed_mps for f in models)
        speed = max(f.max_speed_mps for f in models)
        lift_lo, lift_hi = min(f.lift_min_m for f in models), max(f.lift_max_m for f in models)
        spread_lo = min(f.spread_min_m for f in models)
        spread_hi = max(f.spread_max_m for f in models)
        low = [-L, -L, -1, -1, -reverse, -0.5 * math.pi, lift_lo, spread_lo, 0]
        high = [L, L, 1, 1, speed, 0.5 * math.pi, lift_hi, spread_hi, 1]
        low += [-3 * L, -3 * L, -1, -1, 0.0] + [0.0] * self.lidar_rays
        high += [3 * L, 3 * L, 1, 1, lift_hi] + [LIDAR_RANGE_M] * self.lidar_rays
        goal_low = np.array([-L, -L, -1, -1, 0], dtype=np.float32)
        goal_high = np.array([L, L, 1, 1, 1], dtype=np.float32)
        self.observation_space = spaces.Dict(
            {
                "observation": spaces.Box(
                    np.array(low, dtype=np.float32),
                    np.array(high, dtype=np.float32),
                    dtype=np.float32,
                ),
                "achieved_goal": spaces.Box(goal_low, goal_high, dtype=np.float32),
                "desired_goal": spaces.Box(goal_low.copy(), goal_high.copy(), dtype=np.float32),
            }
        )
        self.action_space = spaces.Box(-1.0, 1.0, shape=(4,), dtype=np.float32)

    def _reset_episode_state(self) -> None:
        self.steps = 0
        self.pallet_pose: Pose = (0.0, 0.0, 0.0)
        self.pallet_z_m = 0.0
        self.carried: Pose | None = None
        self.forks_in_pockets = False
        self.tolerance_position_m = 0.0
        self.tolerance_yaw_rad = 0.0
        self._goal = np.zeros(5, dtype=np.float32)

    # ------------------------------------------------------------------ lifetime

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, NDArray[np.float32]], dict[str, Any]]:
        """Start an episode (see Starting State); ``options`` is accepted and unused."""
        super().reset(seed=seed)
        if self._fixed_scene is not None:
            scene = self._fixed_scene
        else:
            scene = load_scene(f"random:{int(self.np_random.integers(0, 2**31 - 1))}")
            if max(abs(v) for v in scene.bounds) > self.position_limit_m:
                raise RuntimeError(f"random scene {scene.source} exceeds the observation bounds")
        if scene is not self.scene or self._world is None:
            self._build_world(scene)
        assert self._world is not None and self._monitor is not None and self.scene is not None
        self._reset_episode_state()
        tol_p, tol_y = self._tolerance_override
        self.tolerance_position_m = float(
            tol_p if tol_p is not None else scene.task.tolerance_position_m
        )
        self.tolerance_yaw_rad = float(tol_y if tol_y is not None else scene.task.tolerance_yaw_rad)
        model = self.model = scene.forklift.model
        self.limits = TruckLimits.from_spec(model, scene.forklift.min_turn_radius_m)
        self.truck = Truck(
            self.limits, scene.forklift.pose, model.insert_lift_m, model.spread_min_m
        )
        self.pallet_pose = scene.task_pallet.pose
        self._monitor.invalidate()
        self._monitor.place_task_pallet(self.pallet_pose)
        self._monitor.clearance_m = 0.0
        self._lidar_local = None
        gx, gy, gyaw = scene.task.goal
        self._goal = _goal_vector(gx, gy, gyaw, True)
        self._collision = None
        self._out_of_bounds = False
        self.forks_in_pockets = self._in_pockets()
        state = self._moving_state()
        self._monitor.check_step(state, state, 0.0, 0.0, restart=True)
        if self.render_mode == "human":
            self.render()
        return self._observation(), self._info()

    def _build_world(self, scene: Scene) -> None:
        if self._world is not None:
            self._world.close()
            self._world = None
        self._world = World(scene, gui=self.render_mode == "human")
        self.scene = scene
        self.pockets = PocketGeometry(scene.forklift.model, scene.task_pallet.model)
        self._monitor = ContactMonitor(self._world, scene, 1.0)
        self._monitor.margin_m = 1.1 * self._max_step_motion_m(scene, self._monitor) + 0.05

    @staticmethod
    def _max_step_motion_m(scene: Scene, monitor: ContactMonitor) -> float:
        model = scene.forklift.model
        lim = TruckLimits.from_spec(model, scene.forklift.min_turn_radius_m)
        rect = monitor.rectangle(
            MovingState((0, 0, 0), 0, 0, 0, 0, (model.heel_x_m + 0.6, 0.0, 0.0), 0, False)
        )
        reach = max(math.hypot(rect[i], rect[j]) for i in (0, 1) for j in (2, 3))
        speed = max(lim.max_speed_mps, lim.max_reverse_speed_mps)
        return DT_S * (
            speed * (1.0 + reach * lim.max_curvature_per_m)
            + lim.lift_rate_mps
            + lim.spread_rate_mps
        )

    def close(self) -> None:
        """Release the pybullet client; closing twice is harmless."""
        if self._world is not None:
            self._world.close()
            self._world = None
        self._monitor = None

    # ------------------------------------------------------------------ step

    def step(
        self, action: Any
    ) -> tuple[dict[str, NDArray[np.float32]], SupportsFloat, bool, bool, dict[str, Any]]:
        """Advance ``DT_S`` seconds under ``action`` (see Action Space)."""
        if self._world is None or self._monitor is None or self.scene is None:
            raise RuntimeError("call reset() before step() (or the env is closed)")
        a = np.asarray(action, dtype=np.float64)
        if a.shape != (4,):
            raise ValueError(f"action must have shape (4,), got {a.shape}")
        if not np.all(np.isfinite(a)):
            raise ValueError(f"action must be finite, got {a.tolist()}")
        speed, steer, lift_rate, spread_rate = commands_from_action(a.tolist(), self.limits)

        truck = self.truck
        before = self._moving_state()
        odometer = truck.odometer_m
        truck.step(speed, steer, lift_rate, spread_rate, DT_S)
        distance = math.copysign(truck.odometer_m - odometer, speed)
        self.steps += 1

        engaged_before = self.forks_in_pockets or self.carried is not None
        attached_before = self.carried is not None
        self._handle_pallet(before.lift_m)
        after = self._moving_state()
        changed = engaged_before != after.forks_engaged or attached_before != (
            self.carried is not None
        )
        contact = self._monitor.check_step(
            before, after, distance, truck.curvature_per_m, restart=changed
        )
        self._collision = contact
        self._out_of_bounds = contact is None and self._outside_bounds(after)

        observation = self._observation()
        info = self._info()
        reward = float(
            self.compute_reward(observation["achieved_goal"], observation["desired_goal"], info)
        )
        terminated = bool(info["is_success"] or info["collision"] is not None)
        truncated = (
            not terminated
            and self.max_episode_steps is not None
            and self.steps >= self.max_episode_steps
        )
        if self.render_mode == "human":
            self.render()
        return observation, reward, terminated, bool(truncated), info

    def _moving_state(self) -> MovingState:
        t = self.truck
        return MovingState(
            pose=(t.x_m, t.y_m, t.yaw_rad),
            lift_m=t.lift_m,
            spread_m=t.spread_m,
            steer_rad=t.steer_rad,
            wheel_angle_rad=t.wheel_angle_rad,
            carried=self.carried,
            carried_z_m=self.pallet_z_m if self.carried is not None else 0.0,
            forks_engaged=self.forks_in_pockets or self.carried is not None,
        )

    def _in_pockets(self) -> bool:
        t = self.truck
        assert self.pockets is not None
        return self.pockets.in_pockets(
            (t.x_m, t.y_m, t.yaw_rad), t.lift_m, t.spread_m, self.pallet_pose
        )

    def _handle_pallet(self, lift_before_m: float) -> None:
        """Attach, carry and release the task pallet after the truck moved."""
        assert self._monitor is not None
        t = self.truck
        pose = (t.x_m, t.y_m, t.yaw_rad)
        assert self.pockets is not None
        thickness = self.model.fork_thickness_m
        if self.carried is not None:
            entry = self.pockets.entry_for(pose, compose(pose, self.carried))
            assert entry is not None  # the pallet was picked up by this entry
            z = t.lift_m + thickness - entry.top_m
            self.pallet_pose = compose(pose, self.carried)
            if z <= RESTING_TOLERANCE_M:
                self.pallet_z_m = 0.0
                self.carried = None
                self._monitor.place_task_pallet(self.pallet_pose)
                self.forks_in_pockets = self._in_pockets()
            else:
                self.pallet_z_m = z
            return
        self.forks_in_pockets = self._in_pockets()
        if not self.forks_in_pockets:
            return
        entry = self.pockets.entry_for(pose, self.pallet_pose)
        assert entry is not None  # the forks are in the pockets of this entry
        rise = t.lift_m > lift_before_m
        if rise and t.lift_m + thickness >= entry.top_m - VERTICAL_TOLERANCE_M:
            self.carried = relative(pose, self.pallet_pose)
            self.pallet_z_m = max(0.0, t.lift_m + thickness - entry.top_m)
            self._monitor.carry_task_pallet()

    def _outside_bounds(self, state: MovingState) -> bool:
        assert self.scene is not None
        assert self._monitor is not None
        x0, y0, x1, y1 = world_aabb(state.pose, self._monitor.rectangle(state))
        bx0, by0, bx1, by1 = self.scene.bounds
        return x0 < bx0 or y0 < by0 or x1 > bx1 or y1 > by1

    # ------------------------------------------------------------------ observation

    def _placed(self) -> bool:
        t = self.truck
        assert self.pockets is not None
        return (
            self.carried is None
            and self.pallet_z_m <= RESTING_TOLERANCE_M
            and self.pockets.clear_of((t.x_m, t.y_m, t.yaw_rad), t.spread_m, self.pallet_pose)
        )

    def _observation(self) -> dict[str, NDArray[np.float32]]:
        t = self.truck
        px, py, pyaw = self.pallet_pose
        rel = relative((t.x_m, t.y_m, t.yaw_rad), self.pallet_pose)
        values = [
            t.x_m,
            t.y_m,
            math.cos(t.yaw_rad),
            math.sin(t.yaw_rad),
            t.speed_mps,
            t.steer_rad,
            t.lift_m,
            t.spread_m,
            1.0 if self.carried is not None else 0.0,
            rel[0],
            rel[1],
            math.cos(2.0 * rel[2]),
            math.sin(2.0 * rel[2]),
            self.pallet_z_m,
        ]
        obs = np.array(values, dtype=np.float32)
        if self.lidar_rays:
            obs = np.concatenate([obs, self._lidar().astype(np.float32)])
        return {
            "observation": obs,
            "achieved_goal": _goal_vector(px, py, pyaw, self._placed()),
            "desired_goal": self._goal.copy(),
        }

    def _lidar(self) -> FloatArray:
        """(lidar_rays,) free distances (m) from the bounding rectangle, capped at the range."""
        assert self._world is not None and self._monitor is not None
        state = self._moving_state()
        self._monitor.sync(state)
        rect = self._monitor.rectangle(state)
        if self._lidar_local is None or self._lidar_rect != rect:
            angles = 2.0 * np.pi * np.arange(self.lidar_rays) / self.lidar_rays
            d = np.column_stack([np.cos(angles), np.sin(angles)])
            centre = np.array([0.5 * (rect[0] + rect[1]), 0.5 * (rect[2] + rect[3])])
            half = np.array([0.5 * (rect[1] - rect[0]), 0.5 * (rect[3] - rect[2])])
            with np.errstate(divide="ignore"):
                exit_t = np.min(half / np.maximum(np.abs(d), 1e-12), axis=1)
            start = centre + d * exit_t[:, None]
            self._lidar_local = (start, start + d * LIDAR_RANGE_M)
            self._lidar_rect = rect
        start, end = self._lidar_local
        x, y, yaw = state.pose
        rot = np.array([[math.cos(yaw), -math.sin(yaw)], [math.sin(yaw), math.cos(yaw)]])
        origins = np.empty((self.lidar_rays, 3))
        ends = np.empty((self.lidar_rays, 3))
        origins[:, :2] = start @ rot.T + (x, y)
        ends[:, :2] = end @ rot.T + (x, y)
        origins[:, 2] = ends[:, 2] = LIDAR_HEIGHT_M
        return self._world.ray_test_batch(origins, ends) * LIDAR_RANGE_M

    def _errors(self) -> tuple[float, float]:
        assert self.scene is not None
        gx, gy, gyaw = self.scene.task.goal
        px, py, pyaw = self.pallet_pose
        dyaw = abs(wrap_angle(2.0 * (pyaw - gyaw))) / 2.0
        return math.hypot(px - gx, py - gy), dyaw

    def _info(self) -> dict[str, Any]:
        position_error, yaw_error = self._errors()
        placed = self._placed()
        contact = self._collision
        collision: tuple[str, str] | None = None
        links: tuple[str, str] | None = None
        if contact is not None:
            collision, links = (contact.body_a, contact.body_b), (contact.link_a, contact.link_b)
        elif self._out_of_bounds:
            collision, links = (FORKLIFT_NAME, BOUNDS_NAME), ("chassis", BOUNDS_NAME)
        success = (
            collision is None
            and placed
            and position_error <= self.tolerance_position_m
            and yaw_error <= self.tolerance_yaw_rad
        )
        return {
            "is_success": bool(success),
            "collision": collision,
            "collision_links": links,
            "attached": self.carried is not None,
            "forks_in_pockets": bool(self.forks_in_pockets),
            "placed": bool(placed),
            "position_error_m": position_error,
            "yaw_error_rad": yaw_error,
            "pallet_pose": (*self.pallet_pose, self.pallet_z_m),
        }

    # ------------------------------------------------------------------ reward

    def compute_reward(
        self, achieved_goal: Any, desired_goal: Any, info: Any = None
    ) -> NDArray[np.float64] | float:
        """Reward of achieved vs desired goals, (..., 5) each (see Rewards); vectorised.

        ``info``: None, one info dict, or a sequence / object array of info dicts (one per
        goal pair) whose ``"collision"`` entries add ``collision_reward``. Returns a float
        for a single pair, else an array of the goals' leading shape.
        """
        a = np.asarray(achieved_goal, dtype=np.float64)
        d = np.asarray(desired_goal, dtype=np.float64)
        n = len(GOAL_FIELDS)
        if a.ndim == 0 or a.shape[-1] != n or d.ndim == 0 or d.shape[-1] != n:
            raise ValueError(
                f"achieved_goal and desired_goal must have shape (..., {n}), "
                f"got {a.shape} and {d.shape}"
            )
        position = np.hypot(a[..., 0] - d[..., 0], a[..., 1] - d[..., 1])
        dot = a[..., 2] * d[..., 2] + a[..., 3] * d[..., 3]
        cross = a[..., 2] * d[..., 3] - a[..., 3] * d[..., 2]
        yaw = 0.5 * np.arctan2(np.abs(cross), dot)
        placed = np.abs(a[..., 4] - d[..., 4])
        if self.reward_type == "sparse":
            ok = (
                (position <= self.tolerance_position_m)
                & (yaw <= self.tolerance_yaw_rad + 1e-6)
                & (placed < 0.5)
            )
            reward = np.where(ok, 0.0, -1.0)
        else:
            reward = -(position + YAW_WEIGHT_M_PER_RAD * yaw + PLACED_WEIGHT_M * placed)
        reward = reward + self.collision_reward * _collided(info, reward.shape)
        if reward.ndim == 0:
            return float(reward)
        return reward

    # ------------------------------------------------------------------ rendering

    def render(self) -> NDArray[np.uint8] | None:
        """``rgb_array``: an (h, w, 3) uint8 picture from the env's camera; ``human``:
        update the pybullet window (paced to ``render_fps``); None without a render mode."""
        if self.render_mode is None:
            gym.logger.warn("render() called without a render_mode; pass render_mode='rgb_array'")
            return None
        if self._world is None or self._monitor is None:
            raise RuntimeError("call reset() before render() (or the env is closed)")
        self._sync()
        if self.render_mode == "rgb_array":
            return self._world.render(self.camera, *self.render_size)
        wait = DT_S - (time.perf_counter() - self._last_render_s)
        if wait > 0:
            time.sleep(wait)
        self._last_render_s = time.perf_counter()
        return None

    def render_view(self, camera: str, width: int, height: int) -> NDArray[np.uint8]:
        """An (height, width, 3) uint8 picture of the current state from ``camera``."""
        if self._world is None:
            raise RuntimeError("call reset() before render_view() (or the env is closed)")
        self._sync()
        return self._world.render(camera, width, height)

    def _sync(self) -> None:
        assert self._monitor is not None
        self._monitor.sync(self._moving_state())

    @property
    def world(self) -> World | None:
        """The pybullet world of the current scene (None before ``reset`` or after ``close``)."""
        return self._world


def _collided(info: Any, shape: tuple[int, ...]) -> NDArray[np.float64]:
    """1.0 where an info dict reports a collision, broadcast to ``shape``."""
    if info is None:
        return np.zeros(shape)
    if isinstance(info, Mapping):
        return np.full(shape, 1.0 if info.get("collision") is not None else 0.0)
    flags = np.array(
        [
            1.0 if (isinstance(i, Mapping) and i.get("collision") is not None) else 0.0
            for i in np.ravel(info)
        ]
    )
    return (
        flags.reshape(shape) if flags.size == int(np.prod(shape)) else np.broadcast_to(flags, shape)
    )
