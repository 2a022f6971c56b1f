"""Hostile and edge-case input: clear refusals, never a traceback, nothing overwritten."""

from __future__ import annotations

import copy
import math
import os
import pickle
import signal
import warnings
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml

from forklift_env import cli
from forklift_env.limits import (
    MAX_MESH_FACES,
    MAX_OBSTACLES,
    MAX_SCENE_FILE_BYTES,
    NAVIGATION_ORIENTATIONS,
    show,
)
from forklift_env.outputs import OutputError, check_writable, output_set, write_json
from forklift_env.scene import SceneError, load_scene
from forklift_env.scene_file import InputError, parse_yaml
from forklift_env.world import World

ROOT = Path(__file__).resolve().parent.parent
THESIS = yaml.safe_load((ROOT / "forklift_env" / "scenes" / "thesis.yaml").read_text())


def thesis(**changes: Any) -> dict[str, Any]:
    raw = copy.deepcopy(THESIS)
    raw.update(changes)
    return raw


@pytest.fixture()
def alarm() -> Iterator[None]:
    """Fail instead of hanging: a test that blocks (e.g. on a FIFO) gets SIGALRM."""

    def fire(signum: int, frame: object) -> None:
        raise TimeoutError("blocked")

    old = signal.signal(signal.SIGALRM, fire)
    signal.alarm(20)
    yield
    signal.alarm(0)
    signal.signal(signal.SIGALRM, old)


# --------------------------------------------------------------------------- YAML


@pytest.mark.parametrize(
    ("text", "value"),
    [
        ("a: 1:30", "1:30"),  # YAML 1.1 read 90
        ("a: 012", 12),  # 1.1: octal 10
        ("a: 0o12", 10),
        ("a: 0x1F", 31),
        ("a: 1e3", 1000.0),  # 1.1: a string
        ("a: yes", "yes"),  # 1.1: true
        ("a: off", "off"),
        ("a: 2001-12-14", "2001-12-14"),  # 1.1: a date
        ("a: 1_000", "1_000"),
        ("a: ~", None),
        ("a: True", True),
        ("a: -.inf", -math.inf),
    ],
)
def test_yaml_is_read_by_the_1_2_core_schema(text: str, value: Any) -> None:
    assert parse_yaml(text, "scene") == {"a": value}


@pytest.mark.parametrize(
    ("text", "reason"),
    [
        ("a: 1\na: 2\n", "line 2, column 1: duplicate key 'a'"),
        ("{a: 1, a: 1}", "duplicate key 'a'"),
        ("a: &x [1]\nb: *x\n", "aliases (*name) are not accepted"),
        ("a: " + "[" * 3000 + "]" * 3000, "nested more than 16 levels deep"),
        ("a: " + "9" * 5000, "an integer of more than 4000 digits"),
        ("a: !!float 1:30", "'1:30' is not a YAML 1.2 number"),
        ("a: !!binary aGk=", "is not accepted"),
        ("? [1, 2]\n: 3\n", "a mapping key must be a plain value"),
        ("a: !!python/object:os.system x", "could not determine a constructor"),
    ],
)
def test_yaml_surprises_are_refused_with_their_line(text: str, reason: str) -> None:
    with pytest.raises(InputError) as info:
        parse_yaml(text, "scene", "'s.yaml'")
    message = str(info.value)
    assert message.startswith("scene: malformed YAML in 's.yaml' at line ")
    assert reason in message and "\n" not in message


def test_an_alias_bomb_is_refused_at_once(tmp_path: Path) -> None:
    bomb = ["a0: &a0 [x, x, x, x, x, x, x, x, x]"] + [
        f"a{i}: &a{i} [" + ", ".join([f"*a{i - 1}"] * 9) + "]" for i in range(1, 9)
    ]
    path = tmp_path / "bomb.yaml"
    path.write_text("\n".join(bomb) + "\nname: *a8\n" + yaml.safe_dump(THESIS))
    with pytest.raises(SceneError, match=r"^scene: malformed YAML .* aliases"):
        load_scene(path)


def test_show_is_short_whatever_the_value() -> None:
    huge = [["x" * 10**6] * 10**3] * 10**3  # shared references: 10^12 characters as text
    for value in (huge, "y" * 10**7, 10**4000, {"k": huge}, b"z" * 10**6, float("nan")):
        assert len(show(value)) <= 100


# --------------------------------------------------------------------------- files


def test_scene_files_that_are_not_regular_files_are_refused_by_name(
    tmp_path: Path, alarm: None
) -> None:
    fifo = tmp_path / "fifo.yaml"
    os.mkfifo(fifo)
    loop = tmp_path / "loop.yaml"
    loop.symlink_to(tmp_path / "loop2.yaml")
    (tmp_path / "loop2.yaml").symlink_to(loop)
    sparse = tmp_path / "big.yaml"
    with open(sparse, "wb") as f:
        f.truncate(MAX_SCENE_FILE_BYTES + 1)
    cases: list[tuple[str | Path, str]] = [
        (fifo, "is a FIFO, not a regular file"),
        ("/dev/zero", "is a character device, not a regular file"),
        (tmp_path, "is a folder, not a regular file"),
        (loop, "a symbolic link loop"),
        (sparse, f"is {MAX_SCENE_FILE_BYTES + 1} bytes, more than the {MAX_SCENE_FILE_BYTES}"),
        ("x" * 5000, "is 5000 bytes long, more than 4096"),
        (str(tmp_path / ("y" * 300)) + ".yaml", "has a name of 305 bytes, more than 255"),
        ("a\0b.yaml", "contains a NUL byte"),
        (tmp_path / "missing.yaml", "does not exist"),
    ]
    for source, reason in cases:
        with pytest.raises(SceneError) as info:
            load_scene(source)
        assert str(info.value).startswith("scene: ") and reason in str(info.value), source


def _with_mesh(file: str) -> dict[str, Any]:
    return thesis(obstacles=[{"kind": "mesh", "file": file, "pose": [0.0, -9.0, 0.0]}])


def test_mesh_files_are_checked_before_they_are_loaded(tmp_path: Path, alarm: None) -> None:
    fifo = tmp_path / "m.obj"
    os.mkfifo(fifo)
    sparse = tmp_path / "huge.obj"
    with open(sparse, "wb") as f:
        f.truncate(6 << 30)  # 6 GB, sparse: refused by its size, never read
    many = tmp_path / "many.obj"
    many.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\n" + "f 1 2 3\n" * (MAX_MESH_FACES + 1))
    stl = tmp_path / "claims.stl"
    stl.write_bytes(b"\0" * 80 + (10**6).to_bytes(4, "little") + b"\0" * 500)
    for file, reason in [
        (str(fifo), "is a FIFO, not a regular file"),
        (str(sparse), "is 6442450944 bytes, more than the"),
        (str(many), f"has {MAX_MESH_FACES + 1} faces, more than the {MAX_MESH_FACES}"),
        (str(stl), "has 1000000 faces"),
        ("/dev/zero", "is a character device"),
        ("a\0b.obj", "contains a NUL byte"),
        ("m" * 300 + ".obj", "has a name of 304 bytes"),
    ]:
        with pytest.raises(SceneError) as info:
            load_scene(_with_mesh(file))
        assert str(info.value).startswith("obstacles[0].file: "), str(info.value)
        assert reason in str(info.value), str(info.value)


# --------------------------------------------------------------------------- values


@pytest.mark.parametrize(
    ("changes", "field", "reason"),
    [
        ({"bounds": [-(10**400), -12, 12, 12]}, "bounds[0]", "an integer of 401 digits"),
        ({"bounds": [-1e300, -12, 12, 12]}, "bounds[0]", "beyond the 1e+06 accepted"),
        (
            {"obstacles": [{"kind": "box", "center": [0, -9], "size": [1, 1, 1e308]}]},
            "obstacles[0].size[2]",
            "beyond",
        ),
        ({"obstacles": [{"kind": [], "center": [0, 0]}]}, "obstacles[0].kind", "got []"),
        ({"obstacles": [{"kind": {"a": 1}}]}, "obstacles[0].kind", "expected one of"),
        ({"name": "n" * 10**6}, "name", "(1000000 characters) is longer than the 200"),
        ({"resolution": 0.005}, "resolution", "more than the 1 GB accepted"),
        ({"resolution": 0.002}, "resolution", "more than the 1 GB accepted"),
        ({"resolution": 1e-300}, "resolution", "finer than the 0.001 m"),
        (
            {"obstacles": [{"kind": "column", "center": [0, 0], "size": [1, 1]}] * 5000},
            "obstacles",
            f"5000 items, more than the {MAX_OBSTACLES} accepted",
        ),
        ({"pallets": "P"}, "pallets", "expected a list"),
        ({"name": "a\0b"}, "name", "contains a control character"),
        ({"name": "two\nlines"}, "name", "contains a control character"),
    ],
)
def test_values_are_range_checked_before_use(
    changes: dict[str, Any], field: str, reason: str
) -> None:
    with pytest.raises(SceneError) as info:
        load_scene(thesis(**changes))
    message = str(info.value)
    assert message.startswith(field + ": ") and reason in message, message
    assert len(message) <= 300


def test_numpy_scalars_are_numbers() -> None:
    raw = thesis()
    raw["task"] = dict(raw["task"], tolerance={"position": np.float32(0.1), "yaw": np.float64(0.1)})
    raw["forklift"] = {"pose": np.array([-8.0, -8.0, 1.5708], dtype=np.float32)}
    raw["resolution"] = np.float32(0.1)
    scene = load_scene(raw)
    assert scene.task.tolerance_position_m == pytest.approx(0.1)
    assert type(scene.task.tolerance_position_m) is float


def test_the_planning_estimate_counts_the_planner_orientations() -> None:
    from forklift_env.scene_planning import N_THETA

    assert NAVIGATION_ORIENTATIONS == N_THETA


def test_a_rack_too_long_for_one_body_is_refused_by_its_size() -> None:
    path = ROOT / "tests" / "bad_scenes" / "rack_2790_m_20_levels.yaml"
    with pytest.raises(SceneError, match=r"^obstacles\[0\]\.size: .* 2055 parts, more than"):
        load_scene(path)


# --------------------------------------------------------------------------- outputs


def test_outputs_write_through_symbolic_links(tmp_path: Path) -> None:
    target = tmp_path / "real.json"
    target.write_text("old")
    target.chmod(0o640)
    link = tmp_path / "link.json"
    link.symlink_to(target)
    path = check_writable(link, "--json")
    assert path == target
    write_json(link, {"a": 1})
    assert link.is_symlink() and yaml.safe_load(target.read_text()) == {"a": 1}
    assert target.stat().st_mode & 0o777 == 0o640
    assert sorted(p.name for p in tmp_path.iterdir()) == ["link.json", "real.json"]


def test_outputs_refuse_what_they_cannot_replace(tmp_path: Path) -> None:
    readonly = tmp_path / "ro.json"
    readonly.write_text("{}")
    readonly.chmod(0o444)
    loop = tmp_path / "loop.json"
    loop.symlink_to(tmp_path / "loop2.json")
    (tmp_path / "loop2.json").symlink_to(loop)
    cases: list[tuple[str | Path, str]] = [
        (readonly, "is read-only"),
        ("/dev/null", "is a character device, not a regular file; use - for standard output"),
        ("/dev/stdout", "use - for standard output"),
        (tmp_path, "is a folder"),
        (loop, "a symbolic link loop"),
        (tmp_path / ("j" * 300 + ".json"), "has a name of 305 bytes"),
        (tmp_path / "no" / "x.json", "does not exist"),
    ]
    for path, reason in cases:
        with pytest.raises(OutputError) as info:
            check_writable(path, "--json")
        assert str(info.value).startswith("--json: ") and reason in str(info.value), path
    assert readonly.read_text() == "{}"


def test_dash_is_standard_output(capfdbinary: Any) -> None:
    with output_set():
        write_json("-", {"b": 2})
        assert capfdbinary.readouterr().out == b""  # not before the set is complete
    assert yaml.safe_load(capfdbinary.readouterr().out) == {"b": 2}


@pytest.mark.parametrize("stop", [RuntimeError("failed"), KeyboardInterrupt(), SystemExit(143)])
def test_an_output_set_is_complete_or_absent(tmp_path: Path, stop: BaseException) -> None:
    kept = tmp_path / "b.json"
    kept.write_text("mine")
    with pytest.raises(type(stop)), output_set():
        write_json(tmp_path / "a.json", {"a": 1})
        write_json(kept, {"b": 1})
        raise stop
    assert sorted(p.name for p in tmp_path.iterdir()) == ["b.json"]
    assert kept.read_text() == "mine"
    with output_set():
        write_json(tmp_path / "a.json", {"a": 1})
        write_json(kept, {"b": 1})
        assert not (tmp_path / "a.json").exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.json", "b.json"]


# --------------------------------------------------------------------------- command line


@pytest.mark.parametrize(
    "argv",
    [
        [],
        ["fly"],
        ["plan", "--bogus"],
        ["run", "--seed", "9" * 5000],
        ["render"],
        ["batch", "--workers", "x"],
        ["record", "--env", "ForkliftPick-v0"],
    ],
)
def test_argparse_errors_are_one_line(argv: list[str], capsys: Any) -> None:
    with pytest.raises(SystemExit) as info:
        cli.main(argv)
    assert info.value.code == 2
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 1 and err[0].startswith("forklift-env") and ": error: " in err[0]
    assert len(err[0]) <= cli.MAX_ERROR_CHARS + 40


def test_ctrl_c_exits_130_without_a_traceback(monkeypatch: pytest.MonkeyPatch, capsys: Any) -> None:
    def interrupted(source: Any) -> Any:
        raise KeyboardInterrupt

    monkeypatch.setattr(cli, "load_scene", interrupted)
    assert cli.main(["plan"]) == cli.EXIT_INTERRUPTED
    assert capsys.readouterr().err == "forklift-env: interrupted\n"


def test_library_warnings_do_not_reach_the_output(
    monkeypatch: pytest.MonkeyPatch, capsys: Any
) -> None:
    def noisy(source: Any) -> Any:
        warnings.warn("a library talks", UserWarning, stacklevel=1)
        raise SceneError("bounds: bad")

    monkeypatch.setattr(cli, "load_scene", noisy)
    assert cli.main(["plan"]) == 2
    assert capsys.readouterr().err == "forklift-env: error: bounds: bad\n"


# --------------------------------------------------------------------------- World


def test_world_refuses_copy_and_pickle() -> None:
    with World(load_scene("thesis")) as world:
        for attempt in (copy.copy, copy.deepcopy, pickle.dumps):
            with pytest.raises(TypeError, match="owns its pybullet client"):
                attempt(world)
        assert world.forklift_contacts() == []  # the original still works


def test_batch_refuses_huge_batches_in_one_line(capsys: Any) -> None:
    with pytest.raises(SystemExit) as info:
        cli.main(["batch", "--random", "100000000"])
    assert info.value.code == 2
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 1 and err[0].startswith("forklift-env batch: error: --random: 100000000")


RECORD = ["--env", "ForkliftPick-v0", "--dataset-id", "forklift/pick-v0"]


@pytest.mark.parametrize(
    ("argv", "option"),
    [
        (["batch", "--random", "2", "--workers", "0"], "--workers"),
        (["batch", "--random", "2", "--first", "-1"], "--first"),
        (["record", *RECORD, "--random", "2", "--episodes", "1", "--workers", "0"], "--workers"),
        (["record", *RECORD, "--random", "0", "--episodes", "1"], "--random"),
    ],
)
def test_engine_options_below_their_least_are_refused_by_name(
    argv: list[str], option: str, capsys: Any
) -> None:
    with pytest.raises(SystemExit) as info:
        cli.main(argv)
    assert info.value.code == 2
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 1 and f"error: {option} must be >= " in err[0]


def test_batch_workers_are_capped_at_the_cpus(monkeypatch: pytest.MonkeyPatch, capsys: Any) -> None:
    import forklift_env.batch as batch

    engines: list[Any] = []

    def record(specs: Any, engine: Any) -> Any:
        engines.append(engine)
        return batch.BatchReport(episodes=0, engine="local")

    monkeypatch.setattr(batch, "run_batch", record)
    cli.main(["batch", "--random", "3", "--workers", "1000"])
    assert engines[0].workers == cli.usable_cpus() < 1000


def test_step_after_the_episode_ended_is_an_error() -> None:
    from forklift_env.env import ForkliftPalletEnv

    numbers: dict[str, Any] = {  # numpy scalars are numbers too
        "tolerance_position_m": np.float32(0.1),
        "tolerance_yaw_rad": np.float64(0.1),
        "collision_reward": np.float32(-5.0),
    }
    env = ForkliftPalletEnv(scene="thesis", max_episode_steps=3, **numbers)
    try:
        env.reset(seed=0)
        action = np.array([1.0, 0.0, 0.0, 0.0], dtype=np.float32)
        for _ in range(3):
            _, _, terminated, truncated, _ = env.step(action)
        assert truncated and not terminated
        where = (env.truck.x_m, env.truck.y_m)
        with pytest.raises(RuntimeError, match=r"after the episode ended .* call reset\(\)"):
            env.step(action)
        assert (env.truck.x_m, env.truck.y_m) == where
        env.reset(seed=0)
        env.step(action)  # a new episode steps again
        assert env.tolerance_position_m == pytest.approx(0.1)
    finally:
        env.close()


def test_numpy_scalars_are_accepted_wherever_a_number_is() -> None:
    from forklift_env.env import ForkliftPalletEnv
    from forklift_env.vector import BatchedVectorEnv

    scalar: Any = np  # numpy scalars where the signatures say int or float
    numbers: dict[str, Any] = {
        "lidar_rays": np.int32(8),
        "max_episode_steps": np.int64(5),
        "tolerance_position_m": np.int64(1),
        "tolerance_yaw_rad": np.float16(0.5),
        "collision_reward": np.int64(-5),
        "render_width": np.int64(48),
        "render_height": np.int32(32),
    }
    env = ForkliftPalletEnv(scene="thesis", render_mode="rgb_array", **numbers)
    try:
        env.reset(seed=scalar.int64(3))
        assert type(env.tolerance_position_m) is float and env.tolerance_position_m == 1.0
        image = env.render()
        assert image is not None and image.shape == (32, 48, 3)
        world = env.world
        assert world is not None
        assert world.render("top", scalar.int64(24), scalar.uint16(16)).shape == (16, 24, 3)
        spread = scalar.float32(0.5 * (world.truck.spread_min_m + world.truck.spread_max_m))
        pose = scalar.array([-8.0, -8.0, 1.5], dtype=np.float32)
        world.set_forklift(pose, scalar.float32(0.1), spread)
        assert world.forklift_pose()[0] == pytest.approx(-8.0)
    finally:
        env.close()
    bad: Any
    for bad in (True, np.float64(2.0), 0):
        with pytest.raises(ValueError, match="render_width must be a positive integer"):
            ForkliftPalletEnv(scene="thesis", render_width=bad)
    envs = BatchedVectorEnv("ForkliftApproach-v0", scalar.int64(1), workers=scalar.int64(1))
    try:
        assert envs.num_envs == 1 and type(envs.num_envs) is int
    finally:
        envs.close()
