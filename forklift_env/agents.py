"""The planner agent: executes a manipulation ``Plan`` (or part of one) in the task family.

``PlannerAgent.for_scene(scene)`` plans the scene's whole task with the manipulation planner
(``forklift_env.scene_planning.plan_scene``); ``PlannerAgent.for_env(env)`` plans from an
env's current state for its task (``ForkliftApproach-v0``, ``ForkliftPick-v0``,
``ForkliftDeliver-v0`` or ``ForkliftPallet-v0``, ``forklift_env.expert``);
``act(observation)`` then returns the action of each step. Path segments (transit, insert, transfer, retreat) are split at every change of
direction into pieces driven by ``PathTracker``; lift and lower stand still and move the
forks to the segment's height.

``PathTracker`` follows the sampled front-axle poses of one piece:

- feed-forward: the curvature of the path ``preview_m`` ahead (half the distance over which
  the steering may change, so that each change of curvature is centred on its point);
- feedback: the rear-wheel-feedback law on the travel frame (Samson; as in PythonRobotics),
  ``k = k_ff cos(e_th) / (1 - k_ff e) - k_th e_th - k_e e sin(e_th) / e_th``, with the
  lateral error ``e`` (m, + left of the path) and the heading error ``e_th`` (rad);
- speed: a profile along the path that slows where the steering must change (it turns at
  ``steer_rate_radps``), accelerates and brakes at ``accel_mps2`` and stops exactly at the
  end of the piece (the last step drives the remaining distance).

The truck's state comes from the observation (pose, speed, steering, lift, spread), so
drift is corrected every step; before a piece starts, the truck stands until its steering
has reached the first curvature of the piece.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from forklift_env.env import DT_S, OBS, action_from_commands
from forklift_env.kinematics import TruckLimits, steer_from_curvature
from forklift_env.scene import Scene
from planners.plan_records import Plan, Segment
from planners.poses import wrap_angle

#: A path piece is finished when less than this remains (m).
ARRIVAL_TOLERANCE_M = 1e-4
#: Lift and spread targets are reached within this (m).
JOINT_TOLERANCE_M = 1e-5
#: The truck sets off on a piece once its steering is this close to the first target (rad).
STEER_READY_RAD = 0.01
#: Intervals of the sampled path shorter than this (m) are merged away.
MIN_INTERVAL_M = 1e-9


@dataclass(frozen=True)
class TrackingGains:
    """Parameters of the path tracker (SI units).

    ``heading_gain_per_m`` (k_th) and ``lateral_gain_per_m2`` (k_e) of the feedback law
    (critically damped when k_th^2 = 4 k_e); ``transition_m``: distance over which the
    steering may change from one curvature to the next (the speed is lowered so that the
    steering rate allows it), with the feed-forward looking ``transition_m / 2`` ahead;
    ``cruise_speed_mps`` for transit and transfer, ``precise_speed_mps`` for the fork
    insertion and the retreat; ``accel_mps2`` for speeding up and braking;
    ``min_speed_mps`` the least speed of the profile before the final stop;
    ``max_rolling_steer_rad``: larger steering changes along a path are made standing.
    """

    heading_gain_per_m: float = 2.0
    lateral_gain_per_m2: float = 1.0
    transition_m: float = 0.6
    cruise_speed_mps: float = 2.0
    precise_speed_mps: float = 0.5
    accel_mps2: float = 1.5
    min_speed_mps: float = 0.05
    max_rolling_steer_rad: float = 0.05


class PathTracker:
    """Follows one constant-direction piece of sampled front-axle poses.

    ``poses`` (k, 3) [m, rad], k >= 2; ``direction`` +1 (forks first) or -1 (reverse);
    ``speed_mps`` the top speed of the piece. ``command(...)`` returns the physical
    commands ``(speed_mps, steer_target_rad)`` for the truck's current state.
    """

    def __init__(
        self,
        poses: NDArray[np.float64],
        direction: int,
        speed_mps: float,
        limits: TruckLimits,
        gains: TrackingGains,
    ) -> None:
        if direction not in (-1, 1):
            raise ValueError(f"direction must be +1 or -1, got {direction!r}")
        pts = np.asarray(poses, dtype=np.float64).reshape(-1, 3)
        keep = [0]
        for i in range(1, len(pts)):
            if math.hypot(*(pts[i, :2] - pts[keep[-1], :2])) > MIN_INTERVAL_M:
                keep.append(i)
        if keep[-1] != len(pts) - 1 and len(keep) > 1:
            keep[-1] = len(pts) - 1
        pts = pts[keep]
        if len(pts) < 2:
            raise ValueError("a path piece needs two distinct poses")
        self.direction = direction
        self.limits = limits
        self.gains = gains
        flip = 0.0 if direction > 0 else math.pi
        self.xs = pts[:, 0].tolist()
        self.ys = pts[:, 1].tolist()
        # travel heading: the direction the front-axle centre moves in
        self.headings = [wrap_angle(float(t) + flip) for t in pts[:, 2]]
        n = len(pts)
        self.lengths = [
            math.hypot(self.xs[i + 1] - self.xs[i], self.ys[i + 1] - self.ys[i])
            for i in range(n - 1)
        ]
        self.s = [0.0]
        for length in self.lengths:
            self.s.append(self.s[-1] + length)
        self.total_m = self.s[-1]
        # travel curvature of each interval (1/m, + = left in the travel frame)
        self.curvatures = [
            wrap_angle(self.headings[i + 1] - self.headings[i]) / self.lengths[i]
            for i in range(n - 1)
        ]
        self.speed_profile = self._profile(speed_mps)
        self.index = 0
        self.finished = False

    # ------------------------------------------------------------------ set-up

    def _truck_steer(self, travel_curvature: float) -> float:
        k = self.direction * travel_curvature
        k = max(-self.limits.max_curvature_per_m, min(self.limits.max_curvature_per_m, k))
        return steer_from_curvature(k, self.limits.wheelbase_m)

    def _profile(self, top_mps: float) -> list[float]:
        """Speed limit (m/s) at each sample: steering-rate caps, then accel/brake passes."""
        g = self.gains
        n = len(self.s)
        steer = [self._truck_steer(k) for k in self.curvatures]
        cap = [top_mps] * n
        for i in range(1, n - 1):
            change = abs(steer[i] - steer[i - 1])
            if change > 1e-9:
                limit = self.limits.steer_rate_radps * g.transition_m / change
                lo, hi = self._window(i, 0.5 * g.transition_m)
                for j in range(lo, hi + 1):
                    cap[j] = min(cap[j], limit)
        cap = [max(g.min_speed_mps, c) for c in cap]
        for i in range(n - 2, -1, -1):  # braking towards the stop at the end
            cap[i] = min(cap[i], math.sqrt(cap[i + 1] ** 2 + 2 * g.accel_mps2 * self.lengths[i]))
        cap[-1] = 0.0
        for i in range(n - 2, -1, -1):
            cap[i] = min(
                cap[i],
                max(g.min_speed_mps, math.sqrt(2 * g.accel_mps2 * (self.total_m - self.s[i]))),
            )
        return cap

    def _window(self, i: int, half_m: float) -> tuple[int, int]:
        lo = i
        while lo > 0 and self.s[i] - self.s[lo - 1] <= half_m:
            lo -= 1
        hi = i
        while hi < len(self.s) - 1 and self.s[hi + 1] - self.s[i] <= half_m:
            hi += 1
        return lo, hi

    # ------------------------------------------------------------------ tracking

    def first_steer_rad(self) -> float:
        """Steering the piece starts with (rad): the curvature of its first interval."""
        return self._truck_steer(self._curvature_at(0.5 * self.gains.transition_m))

    def _curvature_at(self, s_m: float) -> float:
        i = self.index
        while i < len(self.curvatures) - 1 and self.s[i + 1] <= s_m:
            i += 1
        return self.curvatures[i]

    def _project(self, x: float, y: float) -> tuple[float, float, float, float]:
        """(arc length s, lateral error e, reference heading, parameter t) of the nearest
        point, searching forwards from the current interval."""
        n = len(self.lengths)
        while True:
            i = self.index
            x0, y0 = self.xs[i], self.ys[i]
            dx, dy = self.xs[i + 1] - x0, self.ys[i + 1] - y0
            length = self.lengths[i]
            t = ((x - x0) * dx + (y - y0) * dy) / (length * length)
            if t > 1.0 and i < n - 1:
                self.index += 1
                continue
            e = (dx * (y - y0) - dy * (x - x0)) / length
            tc = min(max(t, 0.0), 1.0)
            heading = self.headings[i] + self.curvatures[i] * tc * length
            return self.s[i] + t * length, e, heading, t

    def command(
        self, x: float, y: float, yaw: float, speed_mps: float, dt_s: float
    ) -> tuple[float, float]:
        """(speed_mps signed, steer_target_rad) for the truck at (x, y, yaw) driving at
        ``speed_mps``; sets ``finished`` when the end of the piece is reached."""
        g = self.gains
        s, e, ref_heading, _ = self._project(x, y)
        remaining = self.total_m - s
        if remaining <= ARRIVAL_TOLERANCE_M:
            self.finished = True
            return 0.0, self._truck_steer(self.curvatures[-1])
        travel_yaw = yaw if self.direction > 0 else yaw + math.pi
        e_th = wrap_angle(travel_yaw - ref_heading)
        k_ff = self._curvature_at(s + 0.5 * g.transition_m)
        sinc = 1.0 if abs(e_th) < 1e-6 else math.sin(e_th) / e_th
        denominator = 1.0 - k_ff * e
        feed = k_ff * math.cos(e_th) / denominator if denominator > 0.1 else 0.0
        k = feed - g.heading_gain_per_m * e_th - g.lateral_gain_per_m2 * e * sinc
        steer = self._truck_steer(k)
        i = self.index
        frac = min(max((s - self.s[i]) / self.lengths[i], 0.0), 1.0)
        profile = self.speed_profile[i] + frac * (self.speed_profile[i + 1] - self.speed_profile[i])
        profile = max(profile, g.min_speed_mps)
        current = abs(speed_mps)
        u = min(profile, current + g.accel_mps2 * dt_s + g.min_speed_mps, remaining / dt_s)
        return self.direction * u, steer


def _pieces(
    segment: Segment, limits: TruckLimits, max_rolling_steer_rad: float
) -> list[tuple[NDArray[np.float64], int]]:
    """Split a path segment into (poses (k, 3), direction) pieces: at every change of
    direction, and wherever the steering the path needs jumps by more than
    ``max_rolling_steer_rad`` (a change of curvature the steering rate cannot follow while
    rolling; the truck stops there and steers standing)."""
    poses, dirs = segment.poses, segment.directions
    out: list[tuple[NDArray[np.float64], int]] = []
    if len(poses) < 2:
        return out
    xy = poses[:, :2]
    lengths = np.hypot(*(xy[1:] - xy[:-1]).T)
    turns = np.array(
        [wrap_angle(float(b - a)) for a, b in zip(poses[:-1, 2], poses[1:, 2], strict=True)]
    )
    with np.errstate(divide="ignore", invalid="ignore"):
        curvature = np.where(lengths > MIN_INTERVAL_M, turns / np.maximum(lengths, 1e-300), 0.0)
    steer = -np.arctan(np.clip(curvature, -1e6, 1e6) * limits.wheelbase_m)
    start = 0
    last_moving: int | None = None
    for i in range(len(poses) - 1):
        if lengths[i] <= MIN_INTERVAL_M:
            continue
        cut = last_moving is not None and (
            dirs[i] != dirs[last_moving]
            or abs(steer[i] - steer[last_moving]) > max_rolling_steer_rad
        )
        if cut:
            _append_piece(out, poses[start : i + 1], int(dirs[start]))
            start = i
        last_moving = i
    _append_piece(out, poses[start:], int(dirs[start]))
    return out


def _append_piece(
    out: list[tuple[NDArray[np.float64], int]], piece: NDArray[np.float64], direction: int
) -> None:
    if direction != 0 and len(piece) >= 2:
        if np.any(np.hypot(*(piece[1:, :2] - piece[:-1, :2]).T) > MIN_INTERVAL_M):
            out.append((piece, direction))


@dataclass
class _Stage:
    """One step of execution: drive a piece, or move the forks while standing."""

    kind: str
    lift_m: float
    spread_m: float
    tracker: PathTracker | None = None


class PlannerAgent:
    """Turns a ``Plan`` into actions for ``ForkliftPallet-v0``.

    ``plan``: a found plan (``plan.found``); ``limits``: the truck limits of the scene (its
    minimum turning radius); ``dt_s``: the env's step. ``act(observation)`` takes the Dict
    observation of the env and returns a (4,) float32 action; ``done`` is True once the
    last stage is finished (the truck then stands still).
    """

    def __init__(
        self,
        plan: Plan | Sequence[Segment],
        limits: TruckLimits,
        dt_s: float = DT_S,
        gains: TrackingGains | None = None,
    ) -> None:
        if isinstance(plan, Plan):
            if not plan.found:
                raise ValueError(f"the plan was not found ({plan.reason}); nothing to execute")
            segments: Sequence[Segment] = plan.segments
            self.plan: Plan | None = plan
        else:
            segments = tuple(plan)
            self.plan = None
        self.segments = tuple(segments)
        self.limits = limits
        self.dt_s = float(dt_s)
        self.gains = gains or TrackingGains()
        self.stages: list[_Stage] = []
        for segment in self.segments:
            self._add_segment(segment)
        self.stage_index = 0
        self._ready = False

    @classmethod
    def for_scene(cls, scene: Scene, gains: TrackingGains | None = None) -> PlannerAgent:
        """Plan the scene's task; ``ValueError`` if there is no plan (see ``plan_scene``)."""
        from forklift_env.scene_planning import plan_scene

        plan = plan_scene(scene)
        limits = TruckLimits.from_spec(scene.forklift.model, scene.forklift.min_turn_radius_m)
        return cls(plan, limits, DT_S, gains)

    @classmethod
    def for_env(cls, env: Any, gains: TrackingGains | None = None) -> PlannerAgent:
        """The expert for an env of the task family in its current state (after
        ``reset``, any task, any options): it plans from the truck's pose (and its load)
        to the episode's goal (``forklift_env.expert``). ``env`` may be wrapped.
        ``ValueError`` (``NoPlanError``) if the planner finds no plan from there."""
        from forklift_env.env import ForkliftPalletEnv
        from forklift_env.expert import scene_tasks

        raw = getattr(env, "unwrapped", env)
        if not isinstance(raw, ForkliftPalletEnv):
            raise TypeError(f"for_env needs an env of the task family, got {type(raw).__name__}")
        if raw.scene is None or raw.world is None:
            raise RuntimeError("for_env needs an env after reset() (and not closed)")
        truck = raw.truck
        start = (truck.x_m, truck.y_m, truck.yaw_rad)
        tasks = scene_tasks(raw.scene)
        if raw.task == "approach":
            segments = tasks.approach_segments(start, raw.goal_pose, raw.goal_spread_m)
        elif raw.task == "pick":
            segments = tasks.pick_segments(start, raw.goal_pose, raw.goal_spread_m)
        elif raw.task == "deliver":
            segments = list(tasks.deliver_segments(start, raw.goal_pose))
        else:
            return cls(tasks.pallet_plan(start, raw.goal_pose), raw.limits, DT_S, gains)
        return cls(segments, raw.limits, DT_S, gains)

    def _add_segment(self, segment: Segment) -> None:
        if segment.kind in ("lift", "lower"):
            self.stages.append(_Stage(segment.kind, segment.lift_m, segment.spread_m))
            return
        precise = segment.kind in ("insert", "retreat")
        speed = self.gains.precise_speed_mps if precise else self.gains.cruise_speed_mps
        for poses, direction in _pieces(segment, self.limits, self.gains.max_rolling_steer_rad):
            tracker = PathTracker(poses, direction, speed, self.limits, self.gains)
            self.stages.append(_Stage(segment.kind, segment.lift_m, segment.spread_m, tracker))

    @property
    def done(self) -> bool:
        return self.stage_index >= len(self.stages)

    @property
    def phase(self) -> str:
        """The kind of the current stage (``"transit"``, ``"lift"``, ...) or ``"done"``."""
        return "done" if self.done else self.stages[self.stage_index].kind

    def act(self, observation: Mapping[str, Any]) -> NDArray[np.float32]:
        """The (4,) float32 action for the Dict ``observation`` of the env."""
        o = np.asarray(observation["observation"], dtype=np.float64)
        x, y = float(o[OBS["x_m"]]), float(o[OBS["y_m"]])
        yaw = math.atan2(float(o[OBS["sin_yaw"]]), float(o[OBS["cos_yaw"]]))
        speed, steer = float(o[OBS["speed_mps"]]), float(o[OBS["steer_rad"]])
        lift, spread = float(o[OBS["lift_m"]]), float(o[OBS["spread_m"]])
        commands = self.command(x, y, yaw, speed, steer, lift, spread)
        return action_from_commands(*commands, self.limits)

    def command(
        self, x: float, y: float, yaw: float, speed: float, steer: float, lift: float, spread: float
    ) -> tuple[float, float, float, float]:
        """Physical commands (speed m/s, steer target rad, lift rate m/s, spread rate m/s)."""
        while not self.done:
            stage = self.stages[self.stage_index]
            lift_rate = self._rate(stage.lift_m - lift, self.limits.lift_rate_mps)
            spread_rate = self._rate(stage.spread_m - spread, self.limits.spread_rate_mps)
            joints_ready = (
                abs(stage.lift_m - lift) <= JOINT_TOLERANCE_M
                and abs(stage.spread_m - spread) <= JOINT_TOLERANCE_M
            )
            if stage.tracker is None:
                if joints_ready:
                    self._next()
                    continue
                return 0.0, steer, lift_rate, spread_rate
            tracker = stage.tracker
            if not self._ready:
                # stand until the forks are set (except on the long legs, where they move
                # on the way) and the wheels point along the piece
                target = tracker.first_steer_rad()
                forks_ok = joints_ready or stage.kind in ("transit", "transfer")
                if not forks_ok or abs(target - steer) > STEER_READY_RAD:
                    return 0.0, target, lift_rate, spread_rate
                self._ready = True
            v, steer_target = tracker.command(x, y, yaw, speed, self.dt_s)
            if tracker.finished:
                self._next()
                continue
            return v, steer_target, lift_rate, spread_rate
        return 0.0, steer, 0.0, 0.0

    def _next(self) -> None:
        self.stage_index += 1
        self._ready = False

    def _rate(self, error_m: float, max_rate_mps: float) -> float:
        """A rate (m/s) that closes ``error_m`` within one step if it can."""
        rate = error_m / self.dt_s
        return max(-max_rate_mps, min(max_rate_mps, rate))
