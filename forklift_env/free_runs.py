"""Free steps of many envs at once: the batched form of ``ForkliftPalletEnv``'s free step.

A ``ForkliftPalletEnv`` whose last step was a free step (``forklift_env.free_step``: the
truck in free space, far from the pallet, not carrying it) stays in a *run*: its next
steps are free steps too until one is not. While an env is in a run its pallet, goal,
achieved goal, grasps and free box do not change; only the truck's state, the step count
and the stage distance do. ``FreeRuns`` keeps those of every env of a block in arrays and
steps all the envs in a run with one compiled call (``free_step.free_steps``) and a few
array operations, with the same float64 operations in the same order as the env's own
step, so the numbers are the env's, bit for bit. The env objects are brought up to date
(``leave``) when an env leaves its run: a step that is not free, an episode end, a reset.

Only ``forklift_env.vector``'s blocks use it: their envs are not reachable through the
vector env's API, so an env's object may lag behind its arrays while it is in a run
(whatever reads the env objects calls ``leave_all`` first).
"""

from __future__ import annotations

import itertools
import operator
from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from forklift_env.kinematics import TRUCK_STATE
from forklift_env.tasks import PICKUP_STAGE_M, TRUCK_YAW_WEIGHT_M_PER_RAD

if TYPE_CHECKING:
    from forklift_env.env import ForkliftPalletEnv

#: The state columns: the truck's attributes ``TRUCK_STATE``: x, y (m), yaw (rad), speed
#: (m/s), steer (rad), lift, spread (m), wheel angle (rad), odometer (m).
STATE_SIZE = len(TRUCK_STATE)
#: A truck's state as a tuple in ``TRUCK_STATE`` order.
truck_state = operator.attrgetter(*TRUCK_STATE)
#: The length of the observation vector without lidar.
OBSERVATION_SIZE = 14

#: A step's results for the envs of one call: observations (m, 14) float32, achieved and
#: desired goals (m, 5) float32, rewards (m,) float64, terminated and truncated (m,) bool,
#: and the info's values as 12 columns in ``INFO_KEYS`` order: lists of m values, or (for
#: a call of the whole block) arrays where every value has the one type the array stands
#: for (``COLUMN_TYPES``): the array its list would make.
Results = tuple[
    NDArray[np.float32],
    NDArray[np.float32],
    NDArray[np.float32],
    NDArray[np.float64],
    NDArray[np.bool_],
    NDArray[np.bool_],
    list[list[Any]],
]


#: Per info column (``INFO_KEYS`` order), the type of the values a column of the whole
#: block holds as an array (bool: a bool array, float: a float64 array, np.ndarray: the
#: float32 goals stacked), None for columns always given as lists.
COLUMN_TYPES: tuple[type | None, ...] = (
    bool,  # is_success
    None,  # collision
    None,  # collision_links
    bool,  # attached
    bool,  # forks_in_pockets
    bool,  # placed
    float,  # position_error_m
    float,  # yaw_error_rad
    None,  # pallet_pose
    np.ndarray,  # previous_achieved_goal
    float,  # stage_distance_m
    float,  # previous_stage_distance_m
)


def free_actions(actions: NDArray[Any], n: int) -> bool:
    """Whether ``actions`` are ``n`` finite float actions of 4 values, as the free steps
    take them (the env's own free step reads the same dtypes as they are)."""
    return (
        actions.shape == (n, 4)
        and actions.dtype in (np.float32, np.float64)
        and bool(np.isfinite(actions).all())
    )


class FreeRuns:
    """The runs of free steps of ``envs`` (``ForkliftPalletEnv``s without wrappers)."""

    def __init__(self, envs: Sequence[ForkliftPalletEnv]) -> None:
        n = len(envs)
        self.envs = envs
        self.in_run = [False] * n
        #: whether env k made a step here since it joined (its object lags behind)
        self.moved = np.zeros(n, dtype=np.bool_)
        self.state = np.zeros((n, STATE_SIZE))
        self.params = np.zeros((n, 0))
        self.sizes = np.zeros(n, dtype=np.int64)
        self.steps = np.zeros(n, dtype=np.int64)
        self.max_steps = np.zeros(n, dtype=np.int64)  # -1: no limit
        self.stage = np.zeros(n)
        self.previous_stage = np.zeros(n)
        self.distance = np.zeros(n)  # the achieved goal's distance term (m)
        self.goal_success = np.zeros(n, dtype=np.bool_)  # the achieved goal's success
        self.sparse = np.zeros(n, dtype=np.bool_)
        self.bound = np.ones(n)
        self.collision_value = np.zeros(n)
        self.success = np.zeros(n, dtype=np.bool_)  # the info's is_success (terminated)
        # the block's widths: lidar rays follow the observation, pick's goal has 6 values
        # (such envs step by their step_row: they never join a run)
        space: Any = envs[0].observation_space if n else None
        self.observation_size = space["observation"].shape[0] if space else OBSERVATION_SIZE
        self.goal_size = space["achieved_goal"].shape[0] if space else 5
        self.achieved = np.zeros((n, self.goal_size), dtype=np.float32)
        self.desired = np.zeros((n, self.goal_size), dtype=np.float32)
        # the info's values that hold during a run, per env
        self.placed: list[Any] = [None] * n
        self.position_error: list[Any] = [None] * n
        self.yaw_error: list[Any] = [None] * n
        self.pallet_pose: list[Any] = [None] * n
        self.previous_goal: list[Any] = [None] * n  # the env's achieved goal (an array)
        # the same as arrays, valid for env k where ``typed[k]``: its placed a bool, its
        # errors floats, its achieved goal a float32 array of the goal's size (the
        # previous goal is then ``achieved[k]``)
        self.placed_array = np.zeros(n, dtype=np.bool_)
        self.position_error_array = np.zeros(n)
        self.yaw_error_array = np.zeros(n)
        self.typed = [False] * n
        self.every = np.arange(n, dtype=np.int64)
        #: env steps ``step`` made by the env's own path (``step_row``), and of them the
        #: steps of an env in a run that the compiled step handed back (not free)
        self.own_steps = 0
        self.fallbacks = 0
        #: ``free_step.run_results``'s weights and the arrays it updates (these arrays
        #: are never replaced)
        self.weights = np.array([TRUCK_YAW_WEIGHT_M_PER_RAD, PICKUP_STAGE_M])
        self.arrays = (
            self.stage,
            self.previous_stage,
            self.distance,
            self.bound,
            self.sparse,
            self.goal_success,
            self.collision_value,
            self.steps,
            self.max_steps,
            self.success,
            self.moved,
            self.achieved,
            self.desired,
        )

    # ------------------------------------------------------------------ joining, leaving

    def join_if_free(self, k: int) -> None:
        """Start env ``k``'s run if its last step (``step_row``) was a free step."""
        env = self.envs[k]
        if env._state is not None or env._ended or env._free is None or env._free_skip:
            return
        if env._free_goal_index is not None:  # approach, pick: the achieved goal moves
            return
        p = env._free
        if len(p) > self.params.shape[1]:
            grown = np.zeros((len(self.envs), len(p)))
            grown[:, : self.params.shape[1]] = self.params
            self.params = grown
        self.params[k, : len(p)] = p
        self.sizes[k] = len(p)
        self.state[k] = truck_state(env.truck)
        self.steps[k] = env.steps
        self.max_steps[k] = -1 if env.max_episode_steps is None else env.max_episode_steps
        self.stage[k] = env._stage_m
        terms = env._achieved_terms
        self.distance[k] = terms.distance_m
        self.goal_success[k] = terms.success
        self.sparse[k] = env.reward_type == "sparse"
        self.bound[k] = env._bound_m
        self.collision_value[k] = env._collision_value
        success, position, yaw, pose = env._free_info
        self.success[k] = success
        self.achieved[k] = env._achieved
        self.desired[k] = env._goal
        self.placed[k] = placed = env._placed_now
        self.position_error[k] = position
        self.yaw_error[k] = yaw
        self.pallet_pose[k] = pose
        self.previous_goal[k] = goal = env._achieved
        self.typed[k] = typed = (
            type(placed) is bool
            and type(position) is float
            and type(yaw) is float
            and type(goal) is np.ndarray
            and goal.dtype == np.float32
            and goal.shape == (self.goal_size,)
        )
        if typed:
            self.placed_array[k] = placed
            self.position_error_array[k] = position
            self.yaw_error_array[k] = yaw
        self.in_run[k] = True
        self.moved[k] = False

    def leave(self, k: int, ended: bool = False) -> None:
        """End env ``k``'s run (if it is in one): its object as its own free steps would
        have left it."""
        if not self.in_run[k]:
            return
        self.in_run[k] = False
        if not self.moved[k]:
            return
        env = self.envs[k]
        t = env.truck
        for name, value in zip(TRUCK_STATE, self.state[k].tolist(), strict=True):
            setattr(t, name, value)
        env.steps = int(self.steps[k])
        env._previous_goal = env._achieved
        env._previous_terms = env._achieved_terms
        env._previous_stage_m = float(self.previous_stage[k])
        env._stage_m = float(self.stage[k])
        env.forks_in_pockets = False
        env._state = None
        env._collision = None
        env._out_of_bounds = False
        env._free_monitor.clearance_m = env._free_margin_m
        env._ended = ended

    def leave_all(self) -> None:
        for k in range(len(self.envs)):
            self.leave(k)

    # ------------------------------------------------------------------ stepping

    def step(
        self,
        ks: Sequence[int],
        actions: NDArray[Any],
        given: Mapping[int, tuple[Any, ...]] | None = None,
    ) -> Results:
        """Step envs ``ks`` (not ended; increasing) with the rows of ``actions``
        (len(ks), 4; finite float32 or float64, as ``free_actions`` checks): those in a run
        together, the others (and those whose step is not free) by their ``step_row``; then
        the envs whose step was free join a run.

        ``given``: places j of ``ks`` whose answer is already made (a row in
        ``step_row``'s form: the reset of an env that ended, reset instead of stepped; it
        must not be in a run): put into the results as an answer of ``step_row`` is, the
        env neither stepped nor joined to a run (its next step is its ``step_row``)."""
        from forklift_env.free_step import FALLBACK, free_steps, run_results

        m = len(ks)
        whole = m == len(self.envs)  # ks is every env, in order
        obs = np.empty((m, self.observation_size), dtype=np.float32)
        achieved = np.empty((m, self.goal_size), dtype=np.float32)
        desired = np.empty((m, self.goal_size), dtype=np.float32)
        rewards = np.empty(m)
        terminated = np.zeros(m, dtype=np.bool_)
        truncated = np.zeros(m, dtype=np.bool_)
        in_run = self.in_run if whole else [self.in_run[k] for k in ks]
        # whether the values of every env in a run are of the columns' types: those that
        # stay in it, and those whose run ends at this step, answer from the arrays
        typed = whole and all(itertools.compress(self.typed, in_run))
        runs = list(itertools.compress(range(m), in_run))  # the places of envs in a run
        given = {} if given is None else given
        outside = [
            j for j in itertools.compress(range(m), map(operator.not_, in_run)) if j not in given
        ]
        others: dict[int, tuple[Any, ...]] = {}  # j -> step_row's answer
        if runs:
            every = len(runs) == m  # ks are then the rows themselves
            if every and whole:
                rows = self.every
            else:
                rows = np.array(runs if whole else [ks[j] for j in runs], dtype=np.int64)
            acts = (actions if every else actions[runs]).astype(np.float64)
            run_obs = obs if every else np.empty((len(runs), OBSERVATION_SIZE), np.float32)
            out = np.zeros((len(runs), 4))  # a row that falls back keeps its zeros
            free_steps(self.params, self.sizes, rows, acts, self.state, run_obs, out)
            code = out[:, 0]
            fell = code == FALLBACK
            if fell.any():
                self.fallbacks += int(fell.sum())
                # not a free step: the env's own path, from its state now (free_steps left
                # it as it was); the numbers below of its row are then overwritten by its
                # answer, and those of its arrays unused (it left its run)
                for i in np.flatnonzero(fell).tolist():
                    j, k = runs[i], ks[runs[i]]
                    self.leave(k)
                    env = self.envs[k]
                    env._free_fell_back = True
                    others[j] = env._python_step(actions[j])
            # the stage distance, then the reward, as ForkliftPalletEnv._free_step and
            # _step_reward compute them
            places = self.every[:m] if every else np.array(runs, dtype=np.int64)
            ended = np.empty(len(runs), dtype=np.bool_)
            if run_results(
                rows,
                places,
                out,
                np.arctan2(out[:, 2], out[:, 3]),
                self.weights,
                self.arrays,
                (achieved, desired, rewards, terminated, truncated, ended),
            ):  # (an env that fell back has left its run: leave passes it)
                for k in rows[ended].tolist():
                    self.leave(k, ended=True)
            if not every:
                obs[runs] = run_obs
        for j in outside:
            others[j] = self.envs[ks[j]].step_row(actions[j])
        self.own_steps += len(others)
        columns = self._info_columns(ks, typed)
        for j, row in itertools.chain(others.items(), given.items()):
            o, a, d, r, te, tr, info = row
            obs[j] = o
            achieved[j] = a
            desired[j] = d
            rewards[j] = r
            terminated[j] = te
            truncated[j] = tr
            for c, value in enumerate(info):
                column = columns[c]
                if type(column) is np.ndarray and not _fits(value, column, COLUMN_TYPES[c]):
                    columns[c] = column = _as_list(column)
                column[j] = value
            if j not in given:
                self.join_if_free(ks[j])
        return obs, achieved, desired, rewards, terminated, truncated, columns

    def _info_columns(self, ks: Sequence[int], typed: bool = False) -> list[Any]:
        """The info's columns for envs ``ks``: at the places of the envs in a run their
        values (the other places are the caller's to fill: for a column held as an array,
        with a value ``_fits``, else into the column as a list). For the whole block (``ks``
        every env in order) the columns of ``COLUMN_TYPES`` are arrays, those of the values
        that hold during a run only where ``typed`` (the values of every env that answers
        from the arrays are of the columns' types)."""
        m = len(ks)
        if m == len(self.envs):  # the whole block, in order
            no = np.zeros(m, dtype=np.bool_)
            return [
                self.success.copy(),
                [None] * m,
                [None] * m,
                no,
                no.copy(),
                self.placed_array.copy() if typed else self.placed[:],
                self.position_error_array.copy() if typed else self.position_error[:],
                self.yaw_error_array.copy() if typed else self.yaw_error[:],
                self.pallet_pose[:],
                self.achieved.copy() if typed else self.previous_goal[:],
                self.stage.copy(),
                self.previous_stage.copy(),
            ]
        at = list(ks)
        lists = [
            [values[k] for k in at]
            for values in (
                self.placed,
                self.position_error,
                self.yaw_error,
                self.pallet_pose,
                self.previous_goal,
            )
        ]
        return [
            self.success[at].tolist(),
            [None] * m,
            [None] * m,
            [False] * m,
            [False] * m,
            *lists[:4],
            lists[4],
            self.stage[at].tolist(),
            self.previous_stage[at].tolist(),
        ]


def _fits(value: Any, column: NDArray[Any], kind: type | None) -> bool:
    """Whether ``value`` goes into the array ``column`` as its list would hold it: of the
    column's one type (an array: of its dtype and row shape)."""
    if type(value) is not kind:
        return False
    if isinstance(value, np.ndarray):
        return bool(value.dtype == column.dtype and value.shape == column.shape[1:])
    return True


def _as_list(column: NDArray[Any]) -> list[Any]:
    """An array column as the list of values it stands for (bools, floats; rows of goals
    as arrays)."""
    return list(column) if column.ndim > 1 else column.tolist()
