"""The Gymnasium environments of the task family: ``ForkliftApproach-v0``,
``ForkliftPick-v0``, ``ForkliftDeliver-v0`` and ``ForkliftPallet-v0`` (one class, a ``task``
argument).

The truck is the kinematic model of ``forklift_env.kinematics``; pybullet (through
``forklift_env.world``, the one module that imports it) only holds the bodies for contact
checks, lidar rays and pictures. The pieces, each usable alone:

- ``commands_from_action`` / ``action_from_commands``: the normalised action <-> physical
  commands;
- ``forklift_env.pockets.PocketGeometry``: where the fork blades are relative to a pallet
  (inside its pockets, clear of it), pure geometry;
- ``forklift_env.contacts.ContactMonitor``: the swept contact check of one step (broad
  phase on axis-aligned boxes, conservative advancement between the poses of the step);
- ``forklift_env.tasks``: goals, success tests and rewards of each task (pure numpy);
- ``forklift_env.free_step``: a step in free space (far from the pallet and every obstacle)
  as one compiled call, the same numbers as the Python path;
- ``forklift_env.expert``: the scene's reference plan and the starts drawn from its free
  C-space;
- ``ForkliftPalletEnv``: the environment composing them (see its docstring).
"""

from __future__ import annotations

import copy
import dataclasses
import math
import os
import sys
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, NamedTuple, SupportsFloat, cast

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.utils import EzPickle
from numpy.typing import NDArray

from forklift_env.contacts import ContactMonitor, MovingState
from forklift_env.kinematics import Truck, TruckLimits
from forklift_env.models import TRUCKS, ForkliftSpec
from forklift_env.pockets import FAR_SLACK_M, VERTICAL_TOLERANCE_M, PocketGeometry
from forklift_env.scene import Scene, load_scene
from forklift_env.tasks import (
    PICK_LIFT_M,
    PICKUP_STAGE_M,
    PREVIOUS_GOAL_KEY,
    PREVIOUS_STAGE_KEY,
    REWARD_TYPES,
    STAGE_KEY,
    TASK_SPECS,
    TASKS,
    TRUCK_YAW_WEIGHT_M_PER_RAD,
    GoalErrors,
    TaskSpec,
    Tolerances,
    goal_distance_m,
    is_success,
    pallet_goal,
    pick_goal,
    step_bound_m,
    task_spec,
    truck_goal,
)
from forklift_env.tasks import compute_reward as task_reward
from forklift_env.world import FORKLIFT_NAME, Contact, World
from planners.poses import FloatArray, Pose, compose, relative, wrap_angle

#: Duration of one ``step`` (s); ``render_fps`` is its inverse.
DT_S = 0.05
#: Episode length of the registered ``ForkliftPallet-v0`` (steps; 100 s of simulated time,
#: about three times the expert's steps on the built-in and random scenes).
DEFAULT_MAX_EPISODE_STEPS = TASK_SPECS["pallet"].max_episode_steps
#: Height of the lidar's scan plane above the floor (m): through the top deck of a pallet.
LIDAR_HEIGHT_M = 0.13
#: Lidar range (m), measured from the truck's bounding rectangle.
LIDAR_RANGE_M = 10.0
#: The pallet rests on the floor when its underside is lower than this (m).
RESTING_TOLERANCE_M = 1e-6
#: Position bound (m) of the observation when every reset draws a random scene.
RANDOM_SCENE_POSITION_LIMIT_M = 50.0
#: Pseudo-body named in ``info["collision"]`` when the truck or its load leaves the floor.
BOUNDS_NAME = "bounds"
#: Keys of ``reset(options=...)``.
RESET_OPTIONS = ("start", "goal")
#: Steps in Python, after one the compiled free step could not take, before it is asked again.
FREE_STEP_RETRY_STEPS = 8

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
#: Goal fields of ``ForkliftPallet-v0`` (see ``forklift_env.tasks`` for every task).
GOAL_FIELDS = TASK_SPECS["pallet"].goal_fields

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
    if len(action) != 4:
        raise ValueError(f"an action has 4 components, got {len(action)}")
    a0 = min(1.0, max(-1.0, float(action[0])))
    a1 = min(1.0, max(-1.0, float(action[1])))
    a2 = min(1.0, max(-1.0, float(action[2])))
    a3 = min(1.0, max(-1.0, float(action[3])))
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


def _has_display() -> bool:
    if sys.platform.startswith("linux"):
        return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))
    return True


class ForkliftPalletEnv(gym.Env[dict[str, Any], NDArray[np.float32]], EzPickle):
    """A forklift and EPAL Euro-pallets: approach, pick up, deliver — the task family.

    ## Description

    A counterbalance forklift (front drive axle, rear steered wheels, a fork positioner)
    drives kinematically in a warehouse scene (``forklift_env.scene``). pybullet checks
    contacts after every step: the truck (every link) and the carried pallet against
    everything else. One class serves four registered tasks (``task``), from "drive to the
    pallet" to the whole pick and delivery, each goal-conditioned like highway-env's
    ``parking-v0`` so hindsight experience replay works (``compute_reward`` is vectorised):

    | id | ``task`` | goal | success | horizon |
    |---|---|---|---|---|
    | ``ForkliftApproach-v0`` | ``approach`` | the truck at the pre-grasp pose of a grasp of the task pallet, forks at its spread | within 0.15 m, 0.10 rad, 0.03 m of spread | 300 |
    | ``ForkliftPick-v0`` | ``pick`` | forks in the pockets at that grasp, the pallet lifted | the pallet on the forks, its underside >= 0.10 m above the floor, the truck within 0.30 m, 0.15 rad of the grasp | 600 |
    | ``ForkliftDeliver-v0`` | ``deliver`` | the pallet, carried from the start, on its goal | placed on the goal within the scene's tolerances, released, forks withdrawn | 600 |
    | ``ForkliftPallet-v0`` | ``pallet`` | the whole task: pick the pallet up and deliver it | as ``deliver`` | 2000 |

    The grasp is the one the manipulation planner uses on the scene's own task
    (``forklift_env.expert``: grasp synthesis, C-spaces, plan); the pre-grasp pose is that
    grasp backed off along its heading until the fork tips are 0.30 m short of the pallet.
    Horizons are about three times the expert's steps (``BENCHMARKS.md``).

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

    Which spread fits which face of an EPAL (blades 100 mm wide, each in one pocket): from
    an 800 mm face (blades along the pallet's 1200 mm length, between the block rows;
    pockets 227.5 mm wide centred 186 mm off the middle) a spread of 0.30–0.50 m, 0.37 m
    centred; from a 1200 mm face (blades across, over the bottom boards; pockets 382.5 mm
    wide centred 264 mm off the middle) 0.30–0.70 m, 0.53 m centred.

    ## Observation Space

    ``Dict`` with ``observation``, ``achieved_goal`` and ``desired_goal`` (float32).
    ``L`` is the position bound: the largest ``|coordinate|`` of the scene's floor bounds
    plus 1 m (``RANDOM_SCENE_POSITION_LIMIT_M`` = 50 m when every reset draws a random scene).

    ``observation`` (14 + ``lidar_rays``,), the same for every task:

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

    ``achieved_goal`` and ``desired_goal``:

    - ``approach`` (5,): x, y (m, in [-L, L]), cos yaw, sin yaw of the truck, spread (m);
    - ``pick`` (6,): the same and the height of the pallet's underside (m, [0, 1.8]); the
      desired height is 0.10 m, reached or exceeded;
    - ``deliver``, ``pallet`` (5,): x, y, cos 2 yaw, sin 2 yaw of the pallet (so yaw and
      yaw + pi, the same placement of a symmetric pallet, coincide) and ``placed`` (0/1):
      the pallet rests on the floor, released, with the forks withdrawn clear of it. The
      desired goal is the scene's ``task.goal`` with ``placed = 1``.

    ## Rewards

    ``reward = compute_reward(achieved_goal, desired_goal, info)`` (``forklift_env.tasks``):

    - ``"sparse"``: 0 on success (the achieved goal within the task's tolerances of the
      desired one), else -1;
    - ``"dense"`` (default), shaped by a potential (Ng et al. 1999) so the optimal policy
      is unchanged: ``clip(-1/2 - (D' - D) / (2 B), -1, 0)``, 0 on success, with ``D`` the
      distance-to-go (m) before and after the step and ``B`` the most one step can change
      it. Moving towards the goal pays from the first step (up to 0), standing still costs
      -1/2 a step, moving away -1. ``D`` is the position error plus 1.0 m/rad of yaw error
      and 1.0 m/m of spread error (approach, pick; plus 2.0 m/m of missing lift for pick),
      or the pallet's position error plus 0.6 m/rad of yaw error (modulo pi) and 1.0 m
      while it is not placed (deliver, pallet). For ``pallet``, until the pallet rides on
      the forks and while it is off its goal, ``D`` also counts the truck's way to the
      nearest grasp of the pallet (as approach's distance) plus 1.0 m for the pick-up,
      so the truck is drawn to the pallet first, then the pallet to its goal. ``info``
      carries what the shaping needs (``previous_achieved_goal``, ``stage_distance_m``,
      ``previous_stage_distance_m``), so relabelled goals get the exact shaped reward;
    - both: plus ``collision_reward`` on the step of a collision (``info["collision"]``
      is not None). By default it is ``-(horizon + 1)``: every step earns at least -1, so
      an episode that ends in a collision at any step scores below every collision-free
      episode of the same horizon — a collision never pays. ``info`` may be one dict or a
      sequence / array of dicts (vectorised calls); without it (None) only the sparse
      reward can be computed, without the collision term.

    ## Starting State

    - ``pallet``: the truck at the scene's ``forklift.pose``, standing, wheels straight,
      lift 0.03 m (``insert_lift_m``), spread 0.30 m; every pallet at its scene pose.
    - ``approach``, ``pick``: the same truck and pallets, the truck drawn from the
      scene's free C-space with the env's seeded generator: 1–3 m from the pre-grasp pose,
      within 30 degrees of straight behind it (the side the forks come from) and facing
      its heading within 30 degrees (approach), 0.5–2.5 m at any bearing within 45
      degrees of its heading (pick); a pose the exact box test finds free and from which
      a single Dubins or Reeds–Shepp curve to the pre-grasp pose is free in the planner's
      C-space. Where 400 draws in the cone find no such pose (the space behind the
      pre-grasp pose blocked), the draws go on at any bearing and heading.
      ``start_radius_m``, ``start_yaw_spread_rad`` and ``start_bearing_spread_rad``
      (Arguments) change the distribution: ``start_yaw_spread_rad=math.pi,
      start_bearing_spread_rad=math.pi`` gives the harder Approach of any heading from
      any side.
    - ``deliver``: the truck holding the pallet on its forks as the grasp holds it, at
      carrying lift (0.20 m) and the grasp's spread, drawn likewise 1–4 m from the
      placement pose, free with its load, with a free curve to the placement.

    The same seed gives the same start, other seeds other starts. With ``scene=None``
    each reset first draws the scene ``random:<k>`` with ``k`` from the same generator.

    ``reset(options=...)`` takes (unknown keys raise ``ValueError``):

    - ``"start"``: the truck pose [x, y, yaw] (m, rad) to start from (collision-free,
      else ``ValueError``); for ``deliver`` the truck holds the pallet there;
    - ``"goal"``: ``approach``: the truck pose [x, y, yaw] or [x, y, yaw, spread];
      ``pick``: the grasp, a truck pose [x, y, yaw] or [x, y, yaw, spread] with the forks
      in the pockets; ``deliver``, ``pallet``: the pallet pose [x, y, yaw].

    ## Pallet handling

    The blades are *in the pockets* when, seen from above, each lies in one pocket of the
    face it entered by, at least half the pallet's depth in, and in height between the
    pocket's floor (the floor, or the bottom boards from a 1200 mm face) and the underside
    of the deck. The task pallet becomes attached when the blades are in its pockets and
    a step raises them into the deck; it then rides on the forks (its pose fixed in the
    truck frame, its underside at ``lift + 0.04 m - pocket top``) and is released, resting
    on the floor, when the forks are lowered until it touches down. A lift with the blades
    outside the pockets, or above the deck, lifts nothing. Other pallets are obstacles.

    ## Episode End

    - Termination, success (``info["is_success"]``): see the table above.
    - Termination, collision: any contact (penetration > 0.1 mm) other than the fork
      blades with the task pallet they are in; ``info["collision"]`` names the two bodies,
      e.g. ``("forklift", "obstacle:0:wall")`` (the carriage or mast touching the engaged
      pallet is a collision too). Leaving the floor's bounds is a collision with
      ``"bounds"``. The check covers the swept motion of the step (``ContactMonitor``).
    - Truncation: ``max_episode_steps`` steps (the horizon of the table above).

    ``info`` holds ``is_success``, ``collision`` (None or two body names),
    ``collision_links`` (None or two link names), ``attached``, ``forks_in_pockets``,
    ``placed``, ``position_error_m`` and ``yaw_error_rad`` (of the achieved goal: the
    truck for approach and pick, the pallet otherwise), ``pallet_pose``
    (x, y, yaw, z_underside) and the shaping terms above.

    ## Arguments

    ```python
    import gymnasium as gym
    import forklift_env  # registers the four ids

    env = gym.make("ForkliftApproach-v0", scene="thesis", render_mode="rgb_array")
    ```

    - ``task``: ``"approach"``, ``"pick"``, ``"deliver"`` or ``"pallet"`` (default; each
      registered id sets it).
    - ``scene``: a scene file, a built-in name (``thesis``, ``aisles``, ``loading``),
      ``random:<seed>``, a parsed mapping or a ``Scene``; ``None`` (default) draws a
      random scene at every reset. Invalid scenes raise ``SceneError``.
    - ``render_mode``: ``None``, ``"rgb_array"`` (headless, pybullet's TinyRenderer) or
      ``"human"`` (the pybullet window; needs a display).
    - ``reward_type``: ``"dense"`` (default) or ``"sparse"``.
    - ``lidar_rays``: number of lidar rays, 0 (default) for none.
    - ``max_episode_steps``: ``gym.make``'s time limit (default the task's horizon);
      given to the class itself, the env truncates on its own.
    - ``tolerance_position_m``, ``tolerance_yaw_rad``: success tolerances (> 0); default the
      task's (the scene's for deliver and pallet: 0.10 m and 5 degrees unless it says
      otherwise).
    - ``collision_reward``: reward added on a collision (default ``-(horizon + 1)``; 0 for
      a pure 0/-1 sparse reward).
    - ``camera``: ``"top"`` (default, the whole floor from above) or ``"chase"`` (behind
      the truck); ``render_width``, ``render_height``: picture size in pixels (320 x 240).
    - ``start_radius_m`` (min, max; m), ``start_yaw_spread_rad``,
      ``start_bearing_spread_rad`` (in [0, pi]): the drawn starts of approach, pick and
      deliver (see Starting State; default the task's); ``ValueError`` for ``pallet``.

    ``copy.deepcopy(env)`` gives an independent env with its own pybullet world, in the
    state of a fresh one (reset it before stepping): a pybullet client cannot be copied.

    ## Version History

    - v0: ``ForkliftPallet-v0`` first; the task family, shaped dense reward, drawn starts,
      ``reset`` options and the pocket height check added in the same version.
    - v0, before its first release: ``ForkliftApproach-v0``'s starts narrowed from any
      heading at any bearing to the 30-degree cones behind the pre-grasp pose (a goal a
      few metres ahead in open space, as parking-v0's); the start arguments added.
    """

    metadata: dict[str, Any] = {
        "render_modes": ["human", "rgb_array"],
        "render_fps": round(1.0 / DT_S),
    }
    #: Whether a step in free space goes through the compiled ``forklift_env.free_step``
    #: (the same numbers as the Python path; False: every step in Python).
    _free_steps = True

    def __init__(
        self,
        scene: str | Path | Scene | Mapping[str, Any] | None = None,
        render_mode: str | None = None,
        reward_type: str = "dense",
        lidar_rays: int = 0,
        max_episode_steps: int | None = None,
        tolerance_position_m: float | None = None,
        tolerance_yaw_rad: float | None = None,
        collision_reward: float | None = None,
        camera: str = "top",
        render_width: int = 320,
        render_height: int = 240,
        task: str = "pallet",
        start_radius_m: tuple[float, float] | None = None,
        start_yaw_spread_rad: float | None = None,
        start_bearing_spread_rad: float | None = None,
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
            task=task,
            start_radius_m=start_radius_m,
            start_yaw_spread_rad=start_yaw_spread_rad,
            start_bearing_spread_rad=start_bearing_spread_rad,
        )
        self._world: World | None = None
        if task not in TASKS:
            raise ValueError(f"task must be one of {', '.join(TASKS)}, got {task!r}")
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
                isinstance(value, (int, float, np.integer, np.floating))
                and not isinstance(value, bool)
                and math.isfinite(value)
                and value > 0
            ):
                raise ValueError(f"{name} must be a finite number > 0, got {value!r}")
        if collision_reward is not None and not (
            isinstance(collision_reward, (int, float, np.integer, np.floating))
            and not isinstance(collision_reward, bool)
            and math.isfinite(collision_reward)
        ):
            raise ValueError(
                f"collision_reward must be a finite number or None, got {collision_reward!r}"
            )
        if camera not in CAMERAS:
            raise ValueError(f"camera must be 'top' or 'chase', got {camera!r}")
        for name, size in (("render_width", render_width), ("render_height", render_height)):
            if isinstance(size, bool) or not isinstance(size, (int, np.integer)) or size < 1:
                raise ValueError(f"{name} must be a positive integer, got {size!r}")

        self.task = task
        self.task_spec = _with_starts(
            task_spec(task), start_radius_m, start_yaw_spread_rad, start_bearing_spread_rad
        )
        self.render_mode = render_mode
        self.reward_type = reward_type
        self.lidar_rays = int(lidar_rays)
        self.max_episode_steps = None if max_episode_steps is None else int(max_episode_steps)
        self._collision_reward = None if collision_reward is None else float(collision_reward)
        self.camera = camera
        self.render_size = (int(render_width), int(render_height))
        self._tolerance_override = tuple(
            None if v is None else float(v) for v in (tolerance_position_m, tolerance_yaw_rad)
        )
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
        # lidar and a human render: no free steps
        self._free_steps = self._free_steps and not (self.lidar_rays or render_mode == "human")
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
        if self.task in ("deliver", "pallet"):
            g_low, g_high = [-L, -L, -1, -1, 0], [L, L, 1, 1, 1]
        else:
            g_low, g_high = [-L, -L, -1, -1, spread_lo], [L, L, 1, 1, spread_hi]
            if self.task == "pick":
                g_low, g_high = g_low + [0.0], g_high + [lift_hi]
        goal_low = np.array(g_low, dtype=np.float32)
        goal_high = np.array(g_high, dtype=np.float32)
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
        self._ended = False  # terminated or truncated: step() refuses until reset()
        self.pallet_pose: Pose = (0.0, 0.0, 0.0)
        self.pallet_z_m = 0.0
        self.carried: Pose | None = None
        self.forks_in_pockets = False
        self.tolerance_position_m = 0.0
        self.tolerance_yaw_rad = 0.0
        self.goal_pose: Pose = (0.0, 0.0, 0.0)
        self.goal_spread_m = self.model.spread_min_m
        self._goal = np.zeros(self.task_spec.goal_size, dtype=np.float32)
        self._tolerances = Tolerances(math.inf, math.inf)
        self._grasps_in_pallet: FloatArray = np.zeros((0, 3))
        self._previous_goal = self._goal.copy()
        self._previous_stage_m = 0.0
        self._stage_m = 0.0
        # what each step computes once (``_update_goal``) and what stays until the pallet
        # moves: the goals, their errors, the grasps in the world
        self._placed_now = False
        self._achieved = self._goal.copy()
        self._achieved_terms = _GoalTerms(
            _goal_errors(self.task, self._achieved, self._goal), 0.0, False
        )
        self._previous_terms = self._achieved_terms
        self._pallet_errors_cache: tuple[tuple[Pose, float], tuple[float, float, bool]] | None = (
            None
        )
        self._pallet_goal_cache: tuple[tuple[Pose, bool], NDArray[np.float32]] | None = None
        self._grasps_world: tuple[Pose, list[complex], list[float]] | None = None
        self._bound_m = 1.0
        self._collision_value = 0.0
        self._episode_constants = False  # _bound_m and _collision_value set by a reset
        self._state: MovingState | None = self._moving_state()
        # the compiled free step (``_free_step``): its parameters while they hold
        self._free: NDArray[np.float64] | None = None
        self._free_skip = 0
        self._free_fell_back = False
        # (is_success, position error m, yaw error rad, pallet pose) of a free step's info
        self._free_info: tuple[bool, float, float, tuple[float, ...]] = (False, 0.0, 0.0, ())
        # indices of the achieved goal in the observation (approach, pick), else None
        self._free_goal_index: NDArray[np.intp] | None = None

    @property
    def horizon(self) -> int:
        """The episode's step limit: ``max_episode_steps`` given to the class, else the
        registered time limit, else the task's default."""
        if self.max_episode_steps is not None:
            return self.max_episode_steps
        spec = self.spec
        if spec is not None and spec.max_episode_steps is not None:
            return int(spec.max_episode_steps)
        return self.task_spec.max_episode_steps

    @property
    def collision_reward(self) -> float:
        """Reward added on the step of a collision (default ``-(horizon + 1)``)."""
        if self._collision_reward is not None:
            return self._collision_reward
        return -float(self.horizon + 1)

    @property
    def step_bound_m(self) -> float:
        """``B`` of the dense reward: the most one step changes the distance-to-go (m)."""
        lim = self.limits
        pallet = self.scene.task_pallet.model if self.scene is not None else None
        # the farthest a carried pallet's centre can be from the front-axle centre
        reach = self.model.fork_tip_x_m + (0.5 * pallet.length_m if pallet is not None else 1.0)
        return step_bound_m(
            self.task,
            max(lim.max_speed_mps, lim.max_reverse_speed_mps),
            lim.max_curvature_per_m,
            lim.lift_rate_mps,
            lim.spread_rate_mps,
            DT_S,
            reach,
        )

    # ------------------------------------------------------------------ lifetime

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, NDArray[np.float32]], dict[str, Any]]:
        """Start an episode (see Starting State for the start and ``options``)."""
        if isinstance(seed, np.integer):  # gymnasium's seeding takes Python integers only
            seed = int(seed)
        super().reset(seed=seed)
        if self._fixed_scene is not None:
            scene = self._fixed_scene
        else:
            scene = load_scene(f"random:{int(self.np_random.integers(0, 2**31 - 1))}")
            if max(abs(v) for v in scene.bounds) > self.position_limit_m:
                raise RuntimeError(f"random scene {scene.source} exceeds the observation bounds")
        start_option, goal_option = _parse_options(options, self.task, scene.forklift.model)
        if scene is not self.scene or self._world is None:
            self._build_world(scene)
        assert self._world is not None and self._monitor is not None and self.scene is not None
        self._reset_episode_state()
        spec = self.task_spec
        tol_p, tol_y = self._tolerance_override
        default_p = spec.tolerance_position_m or scene.task.tolerance_position_m
        default_y = spec.tolerance_yaw_rad or scene.task.tolerance_yaw_rad
        self.tolerance_position_m = float(tol_p if tol_p is not None else default_p)
        self.tolerance_yaw_rad = float(tol_y if tol_y is not None else default_y)
        self._tolerances = Tolerances(
            self.tolerance_position_m,
            self.tolerance_yaw_rad,
            spec.tolerance_spread_m if spec.tolerance_spread_m is not None else math.inf,
        )
        model = self.model = scene.forklift.model
        self.limits = TruckLimits.from_spec(model, scene.forklift.min_turn_radius_m)
        self.pallet_pose = scene.task_pallet.pose
        start = self._set_goal_and_start(scene, start_option, goal_option)
        lift, spread = model.insert_lift_m, model.spread_min_m
        if self.task == "deliver":
            ref = self.reference
            lift, spread = ref.carry_lift_m, ref.spread_m
            self.carried = ref.pallet_in_truck
            self.pallet_pose = compose(start, ref.pallet_in_truck)
            self.pallet_z_m = ref.carried_z_m
        self.truck = Truck(self.limits, start, lift, spread)
        self._monitor.invalidate()
        if self.carried is None:
            self._monitor.place_task_pallet(self.pallet_pose)
        else:
            self._monitor.place_task_pallet(scene.task_pallet.pose)
            self._monitor.carry_task_pallet()
        self._monitor.clearance_m = 0.0
        self._lidar_local = None
        self._collision = None
        self._out_of_bounds = False
        self.forks_in_pockets = self.carried is None and self._in_pockets()
        state = self._state = self._moving_state()
        self._monitor.check_step(state, state, 0.0, 0.0, restart=True)
        self._bound_m = self.step_bound_m
        self._collision_value = self.collision_reward
        self._episode_constants = True
        self._update_goal()
        self._stage_m = self._stage_distance()
        self._previous_stage_m = self._stage_m
        self._previous_goal = self._achieved
        self._previous_terms = self._achieved_terms
        if self.render_mode == "human":
            self.render()
        return self._observation(), self._info()

    def _set_goal_and_start(
        self, scene: Scene, start: Pose | None, goal: tuple[float, ...] | None
    ) -> Pose:
        """Set the episode's goal (``goal_pose``, ``goal_spread_m``, the desired goal) and
        return the truck's start pose."""
        from forklift_env.expert import scene_tasks

        spec = self.task_spec
        if self.task == "pallet":
            gx, gy, gyaw = goal[:3] if goal is not None else scene.task.goal
            self.goal_pose = (float(gx), float(gy), float(gyaw))
            self._goal = pallet_goal(*self.goal_pose, True)
            self._grasps_in_pallet = self._pallet_grasps(scene)
            if start is None:
                return scene.forklift.pose
            _check_start_free(scene, start)
            return start
        tasks = scene_tasks(scene)
        self.reference = ref = tasks.reference
        target: Pose
        if self.task == "deliver":
            gx, gy, gyaw = goal[:3] if goal is not None else scene.task.goal
            self.goal_pose = (float(gx), float(gy), float(gyaw))
            self._goal = pallet_goal(*self.goal_pose, True)
            target = ref.placement_pose
            if goal is not None:
                places = tasks.placements(self.goal_pose)
                if not places:
                    raise ValueError(
                        f"options['goal']: the pallet cannot be put down at {list(goal)}"
                    )
                target = places[0][0]
        else:
            default = ref.pregrasp_pose if self.task == "approach" else ref.grasp_pose
            pose = goal[:3] if goal is not None else default
            self.goal_pose = (float(pose[0]), float(pose[1]), float(pose[2]))
            self.goal_spread_m = (
                float(goal[3]) if goal is not None and len(goal) > 3 else ref.spread_m
            )
            if self.task == "approach":
                self._goal = truck_goal(*self.goal_pose, self.goal_spread_m)
                target = self.goal_pose
            else:
                self._goal = pick_goal(*self.goal_pose, self.goal_spread_m, PICK_LIFT_M)
                target = ref.pregrasp_pose
        if start is not None:
            if not tasks.start_free(self.task, start):
                raise ValueError(
                    f"options['start']: the truck at {list(start)} is in collision"
                    + (" with its load" if self.task == "deliver" else "")
                )
            return start
        assert spec.start_radius_m is not None
        return tasks.draw_start(
            self.task,
            self.np_random,
            spec.start_radius_m,
            spec.start_yaw_spread_rad,
            target,
            spec.start_bearing_spread_rad,
        )

    def _pallet_grasps(self, scene: Scene) -> FloatArray:
        """(g, 3) truck poses of the grasp synthesis in the pallet's frame (pallet task)."""
        if self.reward_type != "dense":
            return np.zeros((0, 3))
        from forklift_env.expert import scene_grasps

        pallet = scene.task_pallet.pose
        return np.asarray(
            [relative(pallet, tuple(g.pose)) for g in scene_grasps(scene)], dtype=float
        ).reshape(-1, 3)

    def _build_world(self, scene: Scene) -> None:
        if self._world is not None:
            self._world.close()
            self._world = None
        self._world = World(scene, gui=self.render_mode == "human")
        self.scene = scene
        self.pockets = PocketGeometry(scene.forklift.model, scene.task_pallet.model)
        self._monitor = ContactMonitor(self._world, scene, 1.0)
        # bodies the lidar passes through: the truck, and the task pallet while carried
        self._lidar_skip = ((FORKLIFT_NAME,), (FORKLIFT_NAME, self._monitor.task_body))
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
        self._free = None

    def __deepcopy__(self, memo: dict[int, Any]) -> ForkliftPalletEnv:
        """A fresh env with the same arguments and its own pybullet world (a pybullet
        client cannot be copied): reset it before stepping."""
        kwargs: dict[str, Any] = copy.deepcopy(self._ezpickle_kwargs, memo)
        args: tuple[Any, ...] = copy.deepcopy(self._ezpickle_args, memo)
        clone = type(self)(*args, **kwargs)
        clone.spec = self.spec
        return clone

    # ------------------------------------------------------------------ step

    def step(
        self, action: Any
    ) -> tuple[dict[str, NDArray[np.float32]], SupportsFloat, bool, bool, dict[str, Any]]:
        """Advance ``DT_S`` seconds under ``action`` (see Action Space). Once an episode
        has ended (terminated or truncated) ``step`` raises ``RuntimeError`` and moves
        nothing until ``reset()``."""
        free = self._free_step(action) if self._free_steps else None
        if free is not None:
            o, reward, terminated, truncated = free
            success, position_error, yaw_error, pallet_pose = self._free_info
            return (
                {
                    "observation": o,
                    "achieved_goal": self._achieved.copy(),
                    "desired_goal": self._goal.copy(),
                },
                reward,
                terminated,
                truncated,
                {
                    "is_success": success,
                    "collision": None,
                    "collision_links": None,
                    "attached": False,
                    "forks_in_pockets": False,
                    "placed": self._placed_now,
                    "position_error_m": position_error,
                    "yaw_error_rad": yaw_error,
                    "pallet_pose": pallet_pose,
                    PREVIOUS_GOAL_KEY: self._previous_goal.copy(),
                    STAGE_KEY: self._stage_m,
                    PREVIOUS_STAGE_KEY: self._previous_stage_m,
                },
            )
        values, achieved, desired, reward, terminated, truncated, row = self._python_step(action)
        observation = {
            "observation": np.array(values, dtype=np.float32),
            "achieved_goal": achieved.copy(),
            "desired_goal": desired.copy(),
        }
        info = dict(zip(INFO_KEYS, row, strict=True))
        info[PREVIOUS_GOAL_KEY] = row[_PREVIOUS_GOAL_AT].copy()
        return observation, reward, terminated, truncated, info

    def step_row(
        self, action: Any
    ) -> tuple[
        list[float] | NDArray[np.float32],
        NDArray[np.float32],
        NDArray[np.float32],
        float,
        bool,
        bool,
        tuple[Any, ...],
    ]:
        """``step`` without its dicts, for batching many envs: (the observation vector, as
        its float64 values or as the float32 array ``step`` returns, the achieved goal and
        the desired goal as the env holds them (copy before keeping), reward, terminated,
        truncated, the info's values in ``INFO_KEYS`` order (the previous goal not
        copied)). The same numbers as ``step``."""
        free = self._free_step(action) if self._free_steps else None
        if free is not None:
            o, reward, terminated, truncated = free
            success, position_error, yaw_error, pallet_pose = self._free_info
            row = (
                success,
                None,
                None,
                False,
                False,
                self._placed_now,
                position_error,
                yaw_error,
                pallet_pose,
                self._previous_goal,
                self._stage_m,
                self._previous_stage_m,
            )
            return o, self._achieved, self._goal, reward, terminated, truncated, row
        return self._python_step(action)

    def _python_step(
        self, action: Any
    ) -> tuple[
        list[float], NDArray[np.float32], NDArray[np.float32], float, bool, bool, tuple[Any, ...]
    ]:
        """``step_row`` in Python: every step the compiled free step does not take."""
        if self._world is None or self._monitor is None or self.scene is None:
            raise RuntimeError("call reset() before step() (or the env is closed)")
        if self._ended:
            raise RuntimeError(
                "step() after the episode ended (terminated or truncated): call reset() first"
            )
        a = np.asarray(action, dtype=np.float64)
        if a.shape != (4,):
            raise ValueError(f"action must have shape (4,), got {a.shape}")
        values = a.tolist()
        if not all(map(math.isfinite, values)):
            raise ValueError(f"action must be finite, got {values}")
        speed, steer, lift_rate, spread_rate = commands_from_action(values, self.limits)

        # the state has not changed since the last step (or reset) computed its goal
        self._previous_goal = self._achieved
        self._previous_terms = self._achieved_terms
        self._previous_stage_m = self._stage_m
        truck = self.truck
        before = self._state  # as the last step (or reset) left it (None: as it is now)
        if before is None:
            before = self._moving_state()
        odometer = truck.odometer_m
        truck.step(speed, steer, lift_rate, spread_rate, DT_S)
        distance = math.copysign(truck.odometer_m - odometer, speed)
        self.steps += 1

        engaged_before = self.forks_in_pockets or self.carried is not None
        attached_before = self.carried is not None
        self._handle_pallet(before.pose, before.lift_m)
        after = self._moving_state()
        changed = engaged_before != after.forks_engaged or attached_before != (
            self.carried is not None
        )
        contact = self._monitor.check_step(
            before, after, distance, truck.curvature_per_m, restart=changed
        )
        self._state = after
        self._collision = contact
        self._out_of_bounds = contact is None and self._outside_bounds(after)
        self._update_goal()
        self._stage_m = self._stage_distance()

        observation = self._observation_values()
        row = self._info_row()
        collided = row[_COLLISION_AT] is not None
        reward = self._step_reward(collided)
        terminated = bool(row[_SUCCESS_AT] or collided)
        truncated = (
            not terminated
            and self.max_episode_steps is not None
            and self.steps >= self.max_episode_steps
        )
        self._ended = terminated or bool(truncated)
        if self._free is not None:
            self._free_after_slow_step()
        if self.render_mode == "human":
            self.render()
        return observation, self._achieved, self._goal, reward, terminated, bool(truncated), row

    # ------------------------------------------------------------------ free steps

    def _free_step(self, action: Any) -> tuple[NDArray[np.float32], float, bool, bool] | None:
        """The step by ``forklift_env.free_step`` when the truck moves in free space
        (see there), the env's state updated as the Python path updates it: (observation,
        reward, terminated, truncated); None (nothing changed) where it does not apply."""
        if self._free_skip:
            self._free_skip -= 1
            return None
        p = self._free
        if p is None:
            p = self._free_parameters()
            if p is None:
                self._free_skip = FREE_STEP_RETRY_STEPS
                return None
        if self._ended:
            return None
        if type(action) is not np.ndarray or action.dtype not in _FREE_DTYPES:
            action = np.asarray(action, dtype=np.float64)
        if action.shape != (4,):
            return None
        a0, a1, a2, a3 = action.tolist()
        t = self.truck
        o = np.empty(len(OBSERVATION_FIELDS), dtype=np.float32)
        code, x, y, yaw, speed, steer, lift, spread, wheel, odometer, r, s, c = self._free_call(
            p,
            o,
            a0,
            a1,
            a2,
            a3,
            t.x_m,
            t.y_m,
            t.yaw_rad,
            t.steer_rad,
            t.lift_m,
            t.spread_m,
            t.wheel_angle_rad,
            t.odometer_m,
        )
        if code < 0:  # not a free step: nothing changed
            self._free_fell_back = True
            return None
        t.x_m, t.y_m, t.yaw_rad, t.speed_mps, t.steer_rad = x, y, yaw, speed, steer
        t.lift_m, t.spread_m, t.wheel_angle_rad, t.odometer_m = lift, spread, wheel, odometer
        self.steps += 1
        self._previous_goal = self._achieved
        self._previous_terms = self._achieved_terms
        self._previous_stage_m = self._stage_m
        self.forks_in_pockets = False
        self._state = None  # the truck's state as it is now
        self._collision = None
        self._out_of_bounds = False
        self._free_monitor.clearance_m = self._free_margin_m
        if code == 0:
            self._stage_m = 0.0
        else:
            self._stage_m = (
                r + TRUCK_YAW_WEIGHT_M_PER_RAD * abs(float(_arctan2(s, c))) + PICKUP_STAGE_M
            )
        index = self._free_goal_index
        if index is not None:  # approach, pick: the achieved goal moves with the truck
            achieved = o[index]  # the truck's goal values of the observation, a copy
            terms = self._achieved_terms = self._goal_terms(achieved)
            self._achieved = achieved
            position_error, yaw_error = self._errors()
            self._free_info = (terms.success, position_error, yaw_error, self._free_info[3])
        reward = self._step_reward(False)
        terminated = self._free_info[0]
        truncated = (
            not terminated
            and self.max_episode_steps is not None
            and self.steps >= self.max_episode_steps
        )
        self._ended = terminated or truncated
        return o, reward, terminated, truncated

    def _free_parameters(self) -> NDArray[np.float64] | None:
        """The parameter vector of ``forklift_env.free_step`` for the env's state (kept
        until a Python step changes what it holds), or None when no step can be free now:
        lidar, a human render, the pallet carried, no free box, an overridden step."""
        monitor, pockets, scene = self._monitor, self.pockets, self.scene
        if (
            self.lidar_rays
            or self.render_mode == "human"
            or self.carried is not None
            or monitor is None
            or pockets is None
            or scene is None
            or self._world is None
            or type(monitor) is not ContactMonitor
            or type(pockets) is not PocketGeometry
            or type(self.truck) is not Truck
            or monitor._free_box is None
            or not _plain_step(type(self))
        ):
            return None
        placed = self.pallet_z_m <= RESTING_TOLERANCE_M  # the blades far: clear of it
        if self._placed_now != placed:
            return None
        from forklift_env import free_step as fs

        grasps: list[tuple[float, float, float]] = []
        stage = 0.0
        if self.task in ("approach", "pick"):  # the truck's goal fields of the observation
            fields: tuple[str, ...] = ("x_m", "y_m", "cos_yaw", "sin_yaw", "spread_m")
            if self.task == "pick":
                fields += ("pallet_z_m",)
            self._free_goal_index = np.array([OBS[f] for f in fields], dtype=np.intp)
            position, yaw = self._errors()
            success = self._achieved_terms.success
        else:  # the pallet's goal: kept while the pallet does not move
            cached = self._pallet_goal_cache
            if (
                cached is None
                or cached[0] != (self.pallet_pose, placed)
                or cached[1] is not self._achieved
            ):
                return None
            self._free_goal_index = None
            position, yaw, success = self._pallet_errors()
        if self.task == "pallet" and len(self._grasps_in_pallet):
            if not (position <= self.tolerance_position_m and yaw <= self.tolerance_yaw_rad):
                stage = 1.0
                positions, yaws = self._grasps_in_world()
                grasps = [(g.real, g.imag, h) for g, h in zip(positions, yaws, strict=True)]
        lim, cmd = self.truck.limits, self.limits
        r = monitor.truck_rect_m
        values = [0.0] * fs.P_SIZE
        values[fs.P_WHEELBASE] = lim.wheelbase_m
        values[fs.P_MAX_STEER] = lim.max_steer_rad
        values[fs.P_MAX_TURN] = lim.steer_rate_radps * DT_S
        values[fs.P_MAX_SPEED] = lim.max_speed_mps
        values[fs.P_MAX_REVERSE] = lim.max_reverse_speed_mps
        values[fs.P_LIFT_MIN] = lim.lift_min_m
        values[fs.P_LIFT_MAX] = lim.lift_max_m
        values[fs.P_LIFT_RATE] = lim.lift_rate_mps
        values[fs.P_SPREAD_MIN] = lim.spread_min_m
        values[fs.P_SPREAD_MAX] = lim.spread_max_m
        values[fs.P_SPREAD_RATE] = lim.spread_rate_mps
        values[fs.P_WHEEL_RADIUS] = lim.front_wheel_radius_m
        values[fs.P_DT] = DT_S
        values[fs.P_CMD_MAX_SPEED] = cmd.max_speed_mps
        values[fs.P_CMD_MAX_REVERSE] = cmd.max_reverse_speed_mps
        values[fs.P_CMD_MAX_STEER] = cmd.max_steer_rad
        values[fs.P_CMD_LIFT_RATE] = cmd.lift_rate_mps
        values[fs.P_CMD_SPREAD_RATE] = cmd.spread_rate_mps
        # as frames.world_aabb derives them from the rectangle
        values[fs.P_RECT : fs.P_RECT + 4] = [
            0.5 * (r[0] + r[1]),
            0.5 * (r[2] + r[3]),
            0.5 * (r[1] - r[0]),
            0.5 * (r[3] - r[2]),
        ]
        values[fs.P_FREE_BOX : fs.P_FREE_BOX + 4] = monitor._free_box
        values[fs.P_BOUNDS : fs.P_BOUNDS + 4] = scene.bounds
        values[fs.P_PALLET : fs.P_PALLET + 4] = [*self.pallet_pose, self.pallet_z_m]
        values[fs.P_BLADE_CENTRE_X] = pockets._blade_centre_x_m
        values[fs.P_BLADE_HALF_LENGTH] = pockets._blade_half_length_m
        values[fs.P_BLADE_HALF_WIDTH] = pockets.half_width_m
        values[fs.P_PALLET_RADIUS] = pockets._pallet_radius_m
        values[fs.P_FAR_SLACK] = FAR_SLACK_M
        values[fs.P_STAGE] = stage
        values[fs.P_YAW_WEIGHT] = TRUCK_YAW_WEIGHT_M_PER_RAD
        values[fs.P_ROUNDING_SLACK] = _ROUNDING_SLACK_M
        p = self._free = fs.parameters(values, grasps)
        self._free_call = fs.free_step
        self._free_monitor = monitor
        self._free_margin_m = monitor.margin_m
        self._free_info = (bool(success), position, yaw, (*self.pallet_pose, self.pallet_z_m))
        self._free_key = self._free_inputs()
        self._free_fell_back = False
        return p

    def _free_inputs(self) -> tuple[Any, ...]:
        """What a Python step may change of the free step's parameters."""
        assert self._monitor is not None
        return (
            self._monitor._free_box,
            self.pallet_pose,
            self.pallet_z_m,
            self.carried,
            self._placed_now,
            id(self._achieved) if self._free_goal_index is None else 0,
        )

    def _free_after_slow_step(self) -> None:
        """After a Python step: follow a new free box, drop the parameters if it changed
        anything else; if the compiled step fell back and nothing changed (near the
        pallet or an obstacle), do not ask it again for a few steps."""
        inputs = self._free_inputs()
        if inputs != self._free_key:
            box = inputs[0]
            if self._free is not None and box is not None and inputs[1:] == self._free_key[1:]:
                from forklift_env.free_step import P_FREE_BOX

                self._free[P_FREE_BOX : P_FREE_BOX + 4] = box
                self._free_key = inputs
            else:
                self._free = None
        elif self._free_fell_back:
            self._free_skip = FREE_STEP_RETRY_STEPS
        self._free_fell_back = False

    def _moving_state(self) -> MovingState:
        t = self.truck
        carried = self.carried
        return MovingState(
            (t.x_m, t.y_m, t.yaw_rad),  # pose
            t.lift_m,
            t.spread_m,
            t.steer_rad,
            t.wheel_angle_rad,
            carried,
            self.pallet_z_m if carried is not None else 0.0,  # carried_z_m
            self.forks_in_pockets or carried is not None,  # forks_engaged
        )

    def _in_pockets(self) -> bool:
        t = self.truck
        assert self.pockets is not None
        return self.pockets.in_pockets(
            (t.x_m, t.y_m, t.yaw_rad), t.lift_m, t.spread_m, self.pallet_pose
        )

    def _handle_pallet(self, pose_before: Pose, lift_before_m: float) -> None:
        """Attach, carry and release the task pallet after the truck moved.

        Attach: the blades were in the pockets (in height too: under the deck) at the
        start of the step's lift, are still over the pockets after it, and the step raised
        their top faces to the underside of the deck.
        """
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
        if self.pockets.blades_far(pose, t.spread_m, self.pallet_pose):
            self.forks_in_pockets = False  # and in no pockets before the lift either
            return
        self.forks_in_pockets = self._in_pockets()
        rise = t.lift_m > lift_before_m
        if not rise:
            return
        entry = self.pockets.entry_for(pose, self.pallet_pose)
        if entry is None:  # no pockets on the face the forks point into
            return
        if t.lift_m + thickness < entry.top_m - VERTICAL_TOLERANCE_M:
            return
        if self.pockets.in_pockets(pose, lift_before_m, t.spread_m, self.pallet_pose):
            self.carried = relative(pose, self.pallet_pose)
            self.pallet_z_m = max(0.0, t.lift_m + thickness - entry.top_m)
            self.forks_in_pockets = True
            self._monitor.carry_task_pallet()

    def _outside_bounds(self, state: MovingState) -> bool:
        assert self.scene is not None
        assert self._monitor is not None
        x0, y0, x1, y1 = self._monitor.box(state.pose, self._monitor.rectangle(state))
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

    def _achieved_goal(self) -> NDArray[np.float32]:
        t = self.truck
        if self.task == "approach":
            return truck_goal(t.x_m, t.y_m, t.yaw_rad, t.spread_m)
        if self.task == "pick":
            return pick_goal(t.x_m, t.y_m, t.yaw_rad, t.spread_m, self.pallet_z_m)
        placed = self._placed_now
        key = (self.pallet_pose, placed)
        cached = self._pallet_goal_cache
        if cached is not None and cached[0] == key:
            return cached[1]  # the pallet has not moved
        goal = pallet_goal(*self.pallet_pose, placed)
        self._pallet_goal_cache = (key, goal)
        return goal

    def _update_goal(self) -> None:
        """The state's ``placed``, achieved goal and its reward terms, once per step (the
        observation, the info and the reward read them)."""
        self._placed_now = self._placed()
        achieved = self._achieved_goal()
        if achieved is not self._achieved:
            self._achieved_terms = self._goal_terms(achieved)
        self._achieved = achieved

    def _goal_terms(self, achieved: NDArray[np.float32]) -> _GoalTerms:
        errors = _goal_errors(self.task, achieved, self._goal)
        return _GoalTerms(
            errors,
            float(goal_distance_m(self.task, errors)),
            bool(is_success(self.task, errors, self._tolerances_for_reward())),
        )

    def _pallet_errors(self) -> tuple[float, float, bool]:
        """``_errors()`` of deliver and pallet and the success they give with the achieved
        goal's ``placed``; kept until the pallet moves."""
        key = (self.pallet_pose, float(self._achieved_terms.errors.placed))
        cached = self._pallet_errors_cache
        if cached is not None and cached[0] == key:
            return cached[1]
        position, yaw = self._errors()
        errors = _scalar_errors(position, yaw, 0.0, 0.0, key[1])
        value = (position, yaw, bool(is_success(self.task, errors, self._tolerances)))
        self._pallet_errors_cache = (key, value)
        return value

    def _stage_distance(self) -> float:
        """The goal-independent part of the distance-to-go (m; see Rewards): for
        ``pallet``, the truck's way to the nearest grasp plus the pick-up while the pallet
        is neither carried nor on its goal; 0 otherwise."""
        if self.task != "pallet" or self.carried is not None or not len(self._grasps_in_pallet):
            return 0.0
        position, yaw, _ = self._pallet_errors()
        if position <= self.tolerance_position_m and yaw <= self.tolerance_yaw_rad:
            return 0.0
        grasps, gyaw = self._grasps_in_world()
        t = self.truck
        # d_i = hypot(gx_i - x, gy_i - y) + w |angle(exp(i (yaw - gyaw_i)))|, its minimum
        # exactly as numpy gives it over the array: bounds from math first, then numpy's
        # hypot and arctan2 (cos and sin are the parts of numpy's complex exp) only for the
        # grasps the bounds cannot rule out
        w = TRUCK_YAW_WEIGHT_M_PER_RAD
        yaw = t.yaw_rad
        here = complex(t.x_m, t.y_m)
        # the position terms are exact: abs of a complex number is C's hypot, as numpy's
        remainder = math.remainder
        terms = [
            (r, r + w * abs(remainder(yaw - h, _TAU)), h)
            for r, h in zip([abs(g - here) for g in grasps], gyaw, strict=True)
        ]
        bound = min([q for _, q, _ in terms]) + _ROUNDING_SLACK_M
        best = math.inf
        for r, q, h in terms:
            if q <= bound:
                v = yaw - h
                best = min(best, r + w * abs(float(_arctan2(math.sin(v), math.cos(v)))))
        return best + PICKUP_STAGE_M

    def _grasps_in_world(self) -> tuple[list[complex], list[float]]:
        """Positions x + i y (m) and yaws (rad) of the pallet's grasps where the pallet is
        now (kept until it moves)."""
        cached = self._grasps_world
        if cached is not None and cached[0] == self.pallet_pose:
            return cached[1], cached[2]
        px, py, pyaw = self.pallet_pose
        g = self._grasps_in_pallet
        c, s = math.cos(pyaw), math.sin(pyaw)
        gx = px + c * g[:, 0] - s * g[:, 1]
        gy = py + s * g[:, 0] + c * g[:, 1]
        positions = [complex(x, y) for x, y in zip(gx.tolist(), gy.tolist(), strict=True)]
        yaws = (pyaw + g[:, 2]).tolist()
        self._grasps_world = (self.pallet_pose, positions, yaws)
        return positions, yaws

    def _observation(self) -> dict[str, NDArray[np.float32]]:
        return {
            "observation": np.array(self._observation_values(), dtype=np.float32),
            "achieved_goal": self._achieved.copy(),
            "desired_goal": self._goal.copy(),
        }

    def _observation_values(self) -> list[float]:
        """The observation vector's values (see Observation Space), as float64."""
        t = self.truck
        x, y, yaw = t.x_m, t.y_m, t.yaw_rad
        c, s = math.cos(yaw), math.sin(yaw)
        px, py, pyaw = self.pallet_pose
        dx, dy = px - x, py - y  # the pallet in the truck frame, as ``relative`` gives it
        rel_yaw = 2.0 * wrap_angle(pyaw - yaw)
        values = [
            x,
            y,
            c,
            s,
            t.speed_mps,
            t.steer_rad,
            t.lift_m,
            t.spread_m,
            1.0 if self.carried is not None else 0.0,
            c * dx + s * dy,
            -s * dx + c * dy,
            math.cos(rel_yaw),
            math.sin(rel_yaw),
            self.pallet_z_m,
        ]
        if self.lidar_rays:
            values += self._lidar().astype(np.float32).tolist()
        return values

    def _lidar(self) -> FloatArray:
        """(lidar_rays,) free distances (m) from the bounding rectangle, capped at the range."""
        assert self._world is not None
        # the rays start on the truck's bounding rectangle and pass through the truck and
        # its load: the bodies pybullet holds for them need not be where the truck is
        origins, ends = self._lidar_rays()
        skip = self._lidar_skip[self.carried is not None]
        return self._world.ray_test_batch(origins, ends, skip) * LIDAR_RANGE_M

    def _lidar_rays(self) -> tuple[FloatArray, FloatArray]:
        """(lidar_rays, 3) world origins and ends of the lidar's rays (m)."""
        assert self._monitor is not None
        state = self._state  # None after a free step: the truck's state as it is now
        if state is None:
            state = self._moving_state()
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
        return origins, ends

    def _errors(self) -> tuple[float, float]:
        """(position m, yaw rad) errors of the pallet from the goal (yaw modulo pi) for
        deliver and pallet, of the truck from the goal pose otherwise."""
        gx, gy, gyaw = self.goal_pose
        if self.task in ("approach", "pick"):
            t = self.truck
            return math.hypot(t.x_m - gx, t.y_m - gy), abs(wrap_angle(t.yaw_rad - gyaw))
        px, py, pyaw = self.pallet_pose
        dyaw = abs(wrap_angle(2.0 * (pyaw - gyaw))) / 2.0
        return math.hypot(px - gx, py - gy), dyaw

    def _info(self) -> dict[str, Any]:
        info = dict(zip(INFO_KEYS, self._info_row(), strict=True))
        info[PREVIOUS_GOAL_KEY] = self._previous_goal.copy()
        return info

    def _info_row(self) -> tuple[Any, ...]:
        """The info's values in ``INFO_KEYS`` order (the previous goal not copied)."""
        placed = self._placed_now
        contact = self._collision
        collision: tuple[str, str] | None = None
        links: tuple[str, str] | None = None
        if contact is not None:
            collision, links = (contact.body_a, contact.body_b), (contact.link_a, contact.link_b)
        elif self._out_of_bounds:
            collision, links = (FORKLIFT_NAME, BOUNDS_NAME), ("chassis", BOUNDS_NAME)
        if self.task in ("deliver", "pallet"):
            position_error, yaw_error, success = self._pallet_errors()
        else:
            position_error, yaw_error = self._errors()
            success = self._achieved_terms.success
        success = collision is None and success
        return (
            bool(success),
            collision,
            links,
            self.carried is not None,
            bool(self.forks_in_pockets),
            bool(placed),
            position_error,
            yaw_error,
            (*self.pallet_pose, self.pallet_z_m),
            self._previous_goal,
            self._stage_m,
            self._previous_stage_m,
        )

    # ------------------------------------------------------------------ reward

    def _step_reward(self, collided: bool) -> float:
        """``compute_reward(achieved_goal, desired_goal, info)`` of this step, number for
        number, from the errors of both achieved goals kept by ``_update_goal`` and the
        stage distances of the info (the formula of ``forklift_env.tasks.compute_reward``
        on scalars)."""
        terms = self._achieved_terms
        if self.reward_type == "sparse":
            reward = 0.0 if terms.success else -1.0
        elif terms.success:
            reward = 0.0
        else:
            d_now = terms.distance_m + float(self._stage_m)
            d_before = self._previous_terms.distance_m + float(self._previous_stage_m)
            shaped = -0.5 - 0.5 * (d_now - d_before) / self._bound_m
            reward = min(max(shaped, -1.0), 0.0)
        return reward + self._collision_value * (1.0 if collided else 0.0)

    def compute_reward(
        self, achieved_goal: Any, desired_goal: Any, info: Any = None
    ) -> NDArray[np.float64] | float:
        """Reward of achieved vs desired goals, (..., n) each (see Rewards); vectorised.

        ``info``: None (sparse only), one info dict, or a sequence / object array of info
        dicts (one per goal pair) whose ``"collision"`` entries add ``collision_reward``
        and whose shaping entries the dense reward reads. Returns a float for a single
        pair, else an array of the goals' leading shape. ``collision_reward`` and the
        dense reward's step bound are the ones ``step`` uses: read at the last reset (a
        change of ``max_episode_steps`` counts from the next episode on).
        """
        constants = self._episode_constants
        reward = task_reward(
            self.task,
            self.reward_type,
            achieved_goal,
            desired_goal,
            info,
            self._tolerances_for_reward(),
            self._bound_m if constants else self.step_bound_m,
            self._collision_value if constants else self.collision_reward,
        )
        if reward.ndim == 0:
            return float(reward)
        return reward

    def _tolerances_for_reward(self) -> Tolerances:
        if math.isfinite(self._tolerances.position_m):
            return self._tolerances
        # before the first reset: the task's (or given) tolerances, the scene's otherwise
        spec = self.task_spec
        scene = self._fixed_scene
        tol_p, tol_y = self._tolerance_override
        p = (
            tol_p
            or spec.tolerance_position_m
            or (scene.task.tolerance_position_m if scene else 0.1)
        )
        y = tol_y or spec.tolerance_yaw_rad or (scene.task.tolerance_yaw_rad if scene else 0.0873)
        return Tolerances(float(p), float(y), spec.tolerance_spread_m or math.inf)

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


#: The env class under its task-neutral name.
ForkliftEnv = ForkliftPalletEnv

#: The keys of the info of ``step`` and ``reset`` (see Info), in order.
INFO_KEYS = (
    "is_success",
    "collision",
    "collision_links",
    "attached",
    "forks_in_pockets",
    "placed",
    "position_error_m",
    "yaw_error_rad",
    "pallet_pose",
    PREVIOUS_GOAL_KEY,
    STAGE_KEY,
    PREVIOUS_STAGE_KEY,
)
_SUCCESS_AT = INFO_KEYS.index("is_success")
_COLLISION_AT = INFO_KEYS.index("collision")
_PREVIOUS_GOAL_AT = INFO_KEYS.index(PREVIOUS_GOAL_KEY)


_TAU = 2.0 * math.pi
_arctan2 = np.arctan2
#: Action dtypes the free step reads as they are (others are converted to float64 first).
_FREE_DTYPES = (np.dtype(np.float32), np.dtype(np.float64))
#: The methods the free step stands for: a subclass overriding one steps in Python.
_FREE_STEP_METHODS = (
    "step_row",
    "_python_step",
    "_handle_pallet",
    "_outside_bounds",
    "_placed",
    "_achieved_goal",
    "_update_goal",
    "_stage_distance",
    "_observation_values",
    "_info_row",
    "_step_reward",
    "_moving_state",
)
_PLAIN_STEP: dict[type, bool] = {}


def _plain_step(cls: type) -> bool:
    """Whether ``cls`` keeps every method the free step stands for."""
    plain = _PLAIN_STEP.get(cls)
    if plain is None:
        plain = _PLAIN_STEP[cls] = all(
            getattr(cls, name) is getattr(ForkliftPalletEnv, name) for name in _FREE_STEP_METHODS
        )
    return plain


#: Slack (m) between math's and numpy's roundings of a distance when bounds decide which
#: terms numpy must evaluate (they differ by a few units in the last place).
_ROUNDING_SLACK_M = 1e-9


class _ScalarErrors(NamedTuple):
    """``GoalErrors`` of one goal pair as floats (``is_success`` and ``goal_distance_m``
    read them as they read arrays)."""

    position_m: float
    yaw_rad: float
    spread_m: float
    missing_lift_m: float
    placed: float


def _scalar_errors(
    position_m: float, yaw_rad: float, spread_m: float, missing_lift_m: float, placed: float
) -> GoalErrors:
    return cast(GoalErrors, _ScalarErrors(position_m, yaw_rad, spread_m, missing_lift_m, placed))


class _GoalTerms(NamedTuple):
    """What the reward reads of one achieved goal against the desired goal: its errors,
    its goal distance (m) and whether it is a success (``forklift_env.tasks``)."""

    errors: GoalErrors
    distance_m: float
    success: bool


def _goal_errors(
    task: str, achieved: NDArray[np.float32], desired: NDArray[np.float32]
) -> GoalErrors:
    """``forklift_env.tasks.goal_errors`` of one pair of goal vectors, number for number:
    the same float64 operations, numpy's ``hypot`` and ``arctan2`` where its roundings
    may differ from math's."""
    a = achieved.tolist()
    d = desired.tolist()
    position = float(np.hypot(a[0] - d[0], a[1] - d[1]))
    dot = a[2] * d[2] + a[3] * d[3]
    cross = a[2] * d[3] - a[3] * d[2]
    angle = float(np.arctan2(abs(cross), dot))
    if TASK_SPECS[task].goal_fields[2] == "cos_2yaw":
        return _scalar_errors(position, 0.5 * angle, 0.0, 0.0, abs(a[4] - d[4]))
    lift = max(0.0, d[5] - a[5]) if len(a) > 5 else 0.0
    return _scalar_errors(position, angle, abs(a[4] - d[4]), lift, 0.0)


def _pose_option(value: Any, name: str, sizes: tuple[int, ...]) -> tuple[float, ...]:
    try:
        v = tuple(float(x) for x in value)
    except (TypeError, ValueError):
        raise ValueError(
            f"options[{name!r}] must be a list of {' or '.join(map(str, sizes))} numbers, got {value!r}"
        ) from None
    if len(v) not in sizes or not all(math.isfinite(x) for x in v):
        raise ValueError(
            f"options[{name!r}] must be {' or '.join(map(str, sizes))} finite numbers, got {list(v)}"
        )
    return v


def _parse_options(
    options: Mapping[str, Any] | None, task: str, model: ForkliftSpec
) -> tuple[Pose | None, tuple[float, ...] | None]:
    """(start pose or None, goal or None) of ``reset``'s options; unknown keys raise."""
    if options is None:
        return None, None
    if not isinstance(options, Mapping):
        raise ValueError(f"options must be a dict, got {type(options).__name__}")
    unknown = sorted(set(options) - set(RESET_OPTIONS))
    if unknown:
        raise ValueError(
            f"unknown reset option(s) {', '.join(map(repr, unknown))}; "
            f"known: {', '.join(RESET_OPTIONS)}"
        )
    start = goal = None
    if options.get("start") is not None:
        s = _pose_option(options["start"], "start", (3,))
        start = (s[0], s[1], wrap_angle(s[2]))
    if options.get("goal") is not None:
        sizes = (3,) if task in ("deliver", "pallet") else (3, 4)
        goal = _pose_option(options["goal"], "goal", sizes)
        if len(goal) == 4 and not model.spread_min_m <= goal[3] <= model.spread_max_m:
            raise ValueError(
                f"options['goal'] spread must be in [{model.spread_min_m}, "
                f"{model.spread_max_m}] m, got {goal[3]}"
            )
    return start, goal


def _with_starts(
    spec: TaskSpec,
    radius_m: Any,
    yaw_spread_rad: Any,
    bearing_spread_rad: Any,
) -> TaskSpec:
    """``spec`` with the start distribution's arguments that are not None (``ValueError``
    on bad values, or on any of them for the pallet task, which keeps the scene's start)."""
    given = {
        "start_radius_m": radius_m,
        "start_yaw_spread_rad": yaw_spread_rad,
        "start_bearing_spread_rad": bearing_spread_rad,
    }
    changes: dict[str, Any] = {}
    for name, value in given.items():
        if value is None:
            continue
        if spec.start_radius_m is None:
            raise ValueError(f"{name} is for the drawn starts of approach, pick and deliver")
        if name == "start_radius_m":
            try:
                lo, hi = (float(v) for v in value)
            except (TypeError, ValueError):
                raise ValueError(f"start_radius_m must be (min, max) in m, got {value!r}") from None
            if not (math.isfinite(lo) and math.isfinite(hi) and 0.0 <= lo <= hi):
                raise ValueError(
                    f"start_radius_m must be finite with 0 <= min <= max, got {value!r}"
                )
            changes[name] = (lo, hi)
        else:
            ok = isinstance(value, (int, float, np.floating)) and not isinstance(value, bool)
            if not (ok and 0.0 <= float(value) <= math.pi):
                raise ValueError(f"{name} must be a number in [0, pi] rad, got {value!r}")
            changes[name] = float(value)
    return dataclasses.replace(spec, **changes) if changes else spec


def _check_start_free(scene: Scene, pose: Pose) -> None:
    """``ValueError`` if the empty truck at ``pose`` collides (exact box test)."""
    from forklift_env.expert import empty_truck_test

    spread = scene.forklift.model.spread_min_m
    if not bool(empty_truck_test(scene, spread)(np.asarray([pose]))[0]):
        raise ValueError(f"options['start']: the truck at {list(pose)} is in collision")
