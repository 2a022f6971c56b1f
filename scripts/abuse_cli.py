"""Hostile input against the command line: each case runs ``forklift-env`` in a child
process under a time-out and a memory limit and is judged by what it must do.

Every case either must be refused (exit 2, exactly one line on stderr naming the field or
option, no traceback) or must run (exit 0 or 1, no traceback, no library warning on
stderr); in both, no file the user had may be replaced
and the run must stay within 60 s of CPU time (user and system, the command and its
processes: what it takes on a core of its own, whatever the machine's load) and 2 GB of
peak resident memory, summed over the command's process tree; a run still going after
300 s of wall time is killed and fails (a blocked read uses no CPU time). Prints one table
row per case (exit status, stderr lines, wall and CPU seconds, peak MB, most processes at
once, verdict, first stderr line) and a summary with the load average; exits 1 if any case
fails.

    python scripts/abuse_cli.py            # every case (several minutes on 2 cores)
    python scripts/abuse_cli.py --quick    # the refusals only (a minute or two)
    python scripts/abuse_cli.py --only mesh --only sigterm   # cases whose name has a word
    python scripts/abuse_cli.py --memory   # peak memory of `plan` against the estimate
"""

from __future__ import annotations

import argparse
import json
import math
import os
import re
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import yaml

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))  # this tree's forklift_env, as in the child processes
#: Scene files of the test suite that are refused (shared with ``tests/test_bad_input.py``).
BAD_SCENES = ROOT / "tests" / "bad_scenes"
TIME_LIMIT_S = 60.0  # CPU seconds
#: Wall time after which a case is killed (and fails), so a blocked command cannot hang
#: the run; far above ``TIME_LIMIT_S`` so that a busy machine does not fail a case.
WALL_LIMIT_S = 300.0
MEMORY_LIMIT_BYTES = 2 << 30
#: Address-space limit of each child: above the 2 GB judged, so an overrun is measured
#: rather than hidden, and below what would hurt the machine.
ADDRESS_SPACE_LIMIT_BYTES = 3 << 30

THESIS = yaml.safe_load((ROOT / "forklift_env" / "scenes" / "thesis.yaml").read_text())


@dataclass
class Case:
    name: str
    args: list[str]
    refuse: bool  # True: exit 2 with one line; False: a normal run (exit 0 or 1)
    names: str = ""  # the field or option a refusal must name
    guarded: list[Path] = field(default_factory=list)  # files that must stay as they were
    check: Callable[[Outcome], str] | None = None  # extra check: "" when fine, else what
    #: send ``signal_number`` once the command has used this much CPU time (s; or what the
    #: callable says, asked when the case starts): the same point of its work whatever the
    #: machine's load
    signal_after_cpu_s: float | Callable[[], float] | None = None
    signal_number: int = signal.SIGTERM
    expect_codes: tuple[int, ...] | None = None  # instead of refuse's 2 or a run's 0 or 1


@dataclass
class Outcome:
    code: int
    seconds: float  # wall time
    peak_bytes: int  # resident memory of the process tree at its peak
    stderr: str
    stdout: str
    processes: int = 1  # most processes of the tree at one time
    cpu_seconds: float = 0.0  # user + system time of the command and its reaped children
    killed: bool = False  # still running at WALL_LIMIT_S


_PAGE_BYTES = os.sysconf("SC_PAGE_SIZE")


def _tree(root: int) -> list[int]:
    """``root`` and its living descendants (from ``/proc/<pid>/task/<tid>/children``)."""
    found, todo = [], [root]
    while todo:
        pid = todo.pop()
        found.append(pid)
        try:
            for task in os.listdir(f"/proc/{pid}/task"):
                with open(f"/proc/{pid}/task/{task}/children") as f:
                    todo.extend(int(child) for child in f.read().split())
        except OSError:  # the process has just ended
            continue
    return found


_TICK_S = 1.0 / os.sysconf("SC_CLK_TCK")


def _cpu_seconds(pids: list[int]) -> float:
    """User and system time of the living processes ``pids`` (s)."""
    total = 0
    for pid in pids:
        try:
            with open(f"/proc/{pid}/stat") as f:
                fields = f.read().rsplit(")", 1)[1].split()
            total += int(fields[11]) + int(fields[12])  # utime, stime (fields 14 and 15)
        except (OSError, IndexError, ValueError):
            continue
    return total * _TICK_S


def _resident_bytes(pids: list[int]) -> int:
    total = 0
    for pid in pids:
        try:
            with open(f"/proc/{pid}/statm") as f:
                total += int(f.read().split()[1]) * _PAGE_BYTES
        except (OSError, IndexError, ValueError):
            continue
    return total


def run(case: Case) -> Outcome:
    """Run ``case`` in a child process with the limits: its exit status, time, the peak
    resident memory of its process tree (sampled every 20 ms, and at least the largest
    single process's own peak) and the most processes it had at once."""

    def limits() -> None:
        import resource

        resource.setrlimit(
            resource.RLIMIT_AS, (ADDRESS_SPACE_LIMIT_BYTES, ADDRESS_SPACE_LIMIT_BYTES)
        )

    env = dict(os.environ, PYTHONPATH=str(ROOT), PYTHONWARNINGS="default")
    env.pop("FORKLIFT_ENV_CACHE_DIR", None)  # every case plans from scratch
    after = case.signal_after_cpu_s
    signal_after = after() if callable(after) else after
    t0 = time.perf_counter()
    with (
        tempfile.TemporaryFile() as out,
        tempfile.TemporaryFile() as err,
    ):
        proc = subprocess.Popen(
            [sys.executable, "-m", "forklift_env.cli", *case.args],
            cwd=ROOT,
            env=env,
            stdout=out,
            stderr=err,
            stdin=subprocess.DEVNULL,
            preexec_fn=limits,
        )
        deadline = t0 + WALL_LIMIT_S
        signalled = killed = False
        peak = processes = 0
        while True:
            pid, status, usage = os.wait4(proc.pid, os.WNOHANG)
            if pid:
                break
            tree = _tree(proc.pid)
            peak = max(peak, _resident_bytes(tree))
            processes = max(processes, len(tree))
            now = time.perf_counter()
            if signal_after is not None and not signalled and _cpu_seconds(tree) > signal_after:
                proc.send_signal(case.signal_number)
                signalled = True
            if now > deadline and not killed:
                proc.kill()
                killed = True
            time.sleep(0.02)
        seconds = time.perf_counter() - t0
        proc.returncode = os.waitstatus_to_exitcode(status)
        out.seek(0)
        err.seek(0)
        return Outcome(
            proc.returncode,
            seconds,
            max(peak, usage.ru_maxrss * 1024),
            err.read().decode(errors="replace"),
            out.read().decode(errors="replace"),
            max(processes, 1),
            usage.ru_utime + usage.ru_stime,
            killed,
        )


def judge(case: Case, outcome: Outcome, before: dict[Path, bytes | None]) -> list[str]:
    """What is wrong with ``outcome`` (empty: the case passed)."""
    problems = []
    lines = [line for line in outcome.stderr.splitlines() if line.strip()]
    if "Traceback" in outcome.stderr:
        problems.append("traceback")
    if outcome.killed:
        problems.append(f"killed after {WALL_LIMIT_S:.0f} s")
    if outcome.cpu_seconds > TIME_LIMIT_S:
        problems.append(f"{outcome.cpu_seconds:.0f} CPU s")
    if outcome.peak_bytes > MEMORY_LIMIT_BYTES:
        problems.append(f"{outcome.peak_bytes / 2**30:.1f} GB")
    if case.expect_codes is not None:
        if outcome.code not in case.expect_codes:
            expected = " or ".join(map(str, case.expect_codes))
            problems.append(f"exit {outcome.code}, expected {expected}")
    elif case.refuse:
        if outcome.code != 2:
            problems.append(f"exit {outcome.code}, expected 2")
        if len(lines) != 1:
            problems.append(f"{len(lines)} stderr lines")
        elif case.names and case.names not in re.sub(r"'(?:[^'\\]|\\.)*'", "''", lines[0]):
            problems.append(f"does not name {case.names}")  # (quoted values do not count)
    elif outcome.code not in (0, 1):
        problems.append(f"exit {outcome.code}")
    if not case.refuse:  # a run's stderr: the command's own lines (e.g. progress) only
        leaked = [line for line in lines if "warn" in line.lower() or line.startswith("  File ")]
        if leaked:
            problems.append(f"{len(leaked)} warning lines")
    for path, content in before.items():
        if _content(path) != content:
            problems.append(f"{path.name} changed")
    if case.check is not None:
        problem = case.check(outcome)
        if problem:
            problems.append(problem)
    return problems


def _content(path: Path) -> bytes | None:
    try:
        return path.read_bytes() if path.is_file() else None
    except OSError:
        return None


def scene_file(folder: Path, name: str, text: str) -> Path:
    path = folder / name
    path.write_text(text)
    return path


def thesis_with(**changes: object) -> dict[str, object]:
    raw = yaml.safe_load(yaml.safe_dump(THESIS))
    for key, value in changes.items():
        node = raw
        parts = key.split("__")
        for part in parts[:-1]:
            node = node[int(part)] if part.isdigit() else node[part]
        last = parts[-1]
        node[int(last) if last.isdigit() else last] = value
    return raw


def cases(folder: Path, quick: bool) -> list[Case]:
    d = folder
    out: list[Case] = []

    def bad(name: str, text: str, field_name: str, command: str = "plan") -> None:
        out.append(
            Case(
                name,
                [command, "--scene", str(scene_file(d, name + ".yaml", text))],
                True,
                field_name,
            )
        )

    def bad_raw(name: str, raw: object, field_name: str) -> None:
        bad(name, yaml.safe_dump(raw), field_name)

    def text_with(placeholder: str, **changes: object) -> str:
        return yaml.safe_dump(thesis_with(**changes)).replace("PLACEHOLDER", placeholder)

    thesis_text = yaml.safe_dump(THESIS)
    laughs = "\n".join(
        ["a0: &a0 [lol, lol, lol, lol, lol, lol, lol, lol, lol]"]
        + [f"a{i}: &a{i} [" + ", ".join([f"*a{i - 1}"] * 9) + "]" for i in range(1, 9)]
    )
    bad(
        "alias_bomb_name",
        laughs + "\nname: *a8\n" + thesis_text.replace("name: thesis\n", ""),
        "scene",
    )
    no_bounds = {k: v for k, v in THESIS.items() if k != "bounds"}
    bad("alias_bomb_bounds", laughs + "\n" + yaml.safe_dump(no_bounds) + "bounds: *a8\n", "scene")
    bad("nested_3000", "name: [" * 1 + "[" * 3000 + "]" * 3001 + "\n", "scene")
    bad("duplicate_key", thesis_text + "bounds: [0, 0, 1, 1]\n", "duplicate key")
    bad("nested_200000", "name: " + "[" * 200_000 + "]" * 200_000 + "\n", "scene")
    deep = (
        "name: thesis\n"
        + "".join(" " * (2 * i) + f"k{i}:\n" for i in range(20))
        + "  " * 20
        + "v\n"
    )
    bad("nested_mappings_20", deep + thesis_text.replace("name: thesis\n", ""), "scene")
    bad("sexagesimal_yaw", text_with("1:30", task__goal=[6.0, 2.5, "PLACEHOLDER"]), "task.goal[2]")
    bad("yes_for_bool", text_with("yes", pallets__0__movable="PLACEHOLDER"), "pallets[0].movable")
    bad(
        "octal_like_levels",
        text_with(
            "0o",
            obstacles=[
                {"kind": "rack", "center": [0, -9], "size": [4, 1, 3], "levels": "PLACEHOLDER"}
            ],
        ),
        "obstacles[0].levels",
    )
    bad_raw("huge_int", thesis_with(bounds=[-(10**400), -12, 12, 12]), "bounds[0]")
    bad("int_3000_digits", text_with("9" * 3000, bounds=["PLACEHOLDER", -12, 12, 12]), "bounds[0]")
    bad("int_5000_digits", text_with("9" * 5000, bounds=["PLACEHOLDER", -12, 12, 12]), "scene")
    bad("float_1e400", text_with("1e400", bounds=["PLACEHOLDER", -12, 12, 12]), "bounds[0]")
    bad(
        "float_nan",
        text_with(".nan", forklift__pose=[-8.0, "PLACEHOLDER", 1.5]),
        "forklift.pose[1]",
    )
    bad("name_nul_byte", thesis_text.replace("name: thesis", 'name: "a\\0b"'), "name")
    bad_raw(
        "box_1e308_high",
        thesis_with(obstacles=[{"kind": "box", "center": [0, -9], "size": [1, 1, 1e308]}]),
        "obstacles[0].size[2]",
    )
    bad_raw(
        "kind_list", thesis_with(obstacles=[{"kind": [], "center": [0, 0]}]), "obstacles[0].kind"
    )
    bad_raw(
        "kind_mapping",
        thesis_with(obstacles=[{"kind": {"a": 1}, "center": [0, 0]}]),
        "obstacles[0].kind",
    )
    bad_raw("resolution_0.002", thesis_with(resolution=0.002), "resolution")
    bad_raw("resolution_0.005", thesis_with(resolution=0.005), "resolution")
    bad_raw("resolution_0", thesis_with(resolution=0), "resolution")
    bad_raw("resolution_1e-300", thesis_with(resolution=1e-300), "resolution")
    no_obstacles = yaml.safe_dump({k: v for k, v in THESIS.items() if k != "obstacles"})
    column = "- {kind: column, center: [0, 0], size: [1, 1]}\n"  # 20,000 of them fit in 1 MiB
    bad("20000_obstacles", no_obstacles + "obstacles:\n" + column * 20000, "obstacles")
    rack = BAD_SCENES / "rack_2790_m_20_levels.yaml"
    out.append(
        Case("rack_2790_m_20_levels", ["plan", "--scene", str(rack)], True, "obstacles[0].size")
    )
    bad_raw("name_1mb", thesis_with(name="n" * 500_000), "name")
    bad_raw("pallet_id_list", thesis_with(pallets__0__id=[1, 2]), "pallets[0].id")
    bad_raw("pose_strings", thesis_with(forklift__pose=["a", "b", "c"]), "forklift.pose[0]")
    (d / "binary.yaml").write_bytes(b"name: \xff\xfe\x00\n")
    out.append(Case("binary_yaml", ["plan", "--scene", str(d / "binary.yaml")], True, "scene"))
    big = d / "big.yaml"
    with open(big, "wb") as f:
        f.truncate(50 << 20)  # sparse, 50 MB of NUL bytes
    out.append(Case("scene_50mb_sparse", ["plan", "--scene", str(big)], True, "scene"))

    # file kinds
    fifo = d / "fifo.yaml"
    os.mkfifo(fifo)
    loop_a, loop_b = d / "loop_a.yaml", d / "loop_b.yaml"
    loop_a.symlink_to(loop_b)
    loop_b.symlink_to(loop_a)
    for name, target in [
        ("scene_dev_zero", "/dev/zero"),
        ("scene_dev_urandom", "/dev/urandom"),
        ("scene_fifo", str(fifo)),
        ("scene_folder", str(d)),
        ("scene_symlink_loop", str(loop_a)),
        ("scene_5000_chars", "x" * 5000),
        ("scene_300_char_name", str(d / ("y" * 300 + ".yaml"))),
        ("scene_missing", str(d / "missing.yaml")),
        ("scene_random_text", "random:abc"),
        ("scene_random_5000_digits", "random:" + "9" * 5000),
        ("scene_random_negative", "random:-3"),
    ]:
        out.append(Case(name, ["plan", "--scene", target], True, "scene"))

    # meshes
    def mesh_case(name: str, file: str, field_name: str = "obstacles[0].file") -> None:
        raw = thesis_with(obstacles=[{"kind": "mesh", "file": file, "pose": [0, -9, 0]}])
        bad_raw(name, raw, field_name)

    sparse = d / "sparse.obj"
    with open(sparse, "wb") as f:
        f.truncate(6 << 30)  # a 6 GB sparse file
    mesh_case("mesh_6gb_sparse", str(sparse))
    faces = d / "million.obj"
    faces.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\n" + "f 1 2 3\n" * 1_000_000)
    mesh_case("mesh_1m_faces", str(faces))
    stl = d / "million.stl"
    with open(stl, "wb") as f:
        f.write(b"\0" * 80 + (1_000_000).to_bytes(4, "little"))
        f.truncate(84 + 50 * 1000)
    mesh_case("mesh_stl_claims_1m", str(stl))
    ply = d / "million.ply"
    ply.write_text(
        "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\n"
        "property float z\nelement face 1000000\nproperty list uchar int vertex_indices\n"
        "end_header\n0 0 0\n1 0 0\n0 1 0\n3 0 1 2\n"
    )
    mesh_case("mesh_ply_claims_1m", str(ply))
    off = d / "million.off"
    off.write_text("OFF\n3 1000000 0\n0 0 0\n1 0 0\n0 1 0\n3 0 1 2\n")
    mesh_case("mesh_off_claims_1m", str(off))
    full = d / "full_40mb.stl"
    with open(full, "wb") as f:
        f.write(b"\0" * 80 + (800_000).to_bytes(4, "little") + b"\0" * (50 * 800_000))
    mesh_case("mesh_stl_40mb", str(full))
    mesh_fifo = d / "mesh_fifo.obj"
    os.mkfifo(mesh_fifo)
    mesh_case("mesh_fifo", str(mesh_fifo))
    mesh_case("mesh_dev_zero", "/dev/zero")
    mesh_case("mesh_nul_byte", "a\0b.obj")
    mesh_case("mesh_300_char_name", "m" * 300 + ".obj")
    mloop_a, mloop_b = d / "mloop_a.obj", d / "mloop_b.obj"
    mloop_a.symlink_to(mloop_b)
    mloop_b.symlink_to(mloop_a)
    mesh_case("mesh_symlink_loop", str(mloop_a))
    mesh_case("mesh_folder", str(d))
    garbage = d / "garbage.obj"
    garbage.write_text("v nonsense\nf 1 2 x\n" * 10)
    mesh_case("mesh_garbage", str(garbage))

    # command-line options
    for name, args, field_name in [
        ("unknown_option", ["plan", "--bogus"], "--bogus"),
        ("no_command", [], "required"),
        ("bad_command", ["fly"], "command"),
        ("seed_text", ["run", "--seed", "x"], "--seed"),
        ("seed_5000_digits", ["run", "--seed", "9" * 5000], "--seed"),
        ("seed_negative", ["run", "--seed", "-1"], "--seed"),
        ("camera_bad", ["render", "--png", str(d / "r.png"), "--camera", "moon"], "--camera"),
        ("json_300_char_name", ["plan", "--json", str(d / ("j" * 300 + ".json"))], "--json"),
        ("json_missing_folder", ["plan", "--json", str(d / "nope" / "p.json")], "--json"),
        ("json_folder", ["plan", "--json", str(d)], "--json"),
        ("json_dev_null", ["plan", "--json", "/dev/null"], "--json"),
        ("two_stdouts", ["run", "--json", "-", "--png", "-"], "--png"),
        ("batch_random_1e8", ["batch", "--random", "100000000"], "--random"),
        ("batch_random_100001", ["batch", "--random", "100001"], "--random"),
        ("batch_workers_0", ["batch", "--random", "2", "--workers", "0"], "--workers"),
        ("batch_workers_text", ["batch", "--random", "2", "--workers", "many"], "--workers"),
        ("record_missing_options", ["record", "--env", "ForkliftPick-v0"], "--dataset-id"),
        (
            "record_workers_0",
            ["record", "--env", "ForkliftPick-v0", "--dataset-id", "f/p-v0", "--random", "2"]
            + ["--episodes", "1", "--workers", "0"],
            "--workers",
        ),
        ("json_in_read_only_folder", ["plan", "--json", str(d / "ro" / "p.json")], "--json"),
        ("gif_fifo", ["run", "--gif", str(d / "fifo.yaml")], "--gif"),
        ("png_symlink_loop", ["render", "--png", str(d / "loop_a.yaml")], "--png"),
        ("batch_unknown", ["batch", "--nope"], "--nope"),
        ("batch_scene_5000_chars", ["batch", "--scenes", "x" * 5000], "scene"),
        ("batch_scene_dev_zero", ["batch", "--scenes", "thesis", "/dev/zero"], "scene"),
        ("batch_nothing", ["batch"], "batch"),
    ]:
        out.append(Case(name, args, True, field_name))
    (d / "ro").mkdir()
    (d / "ro").chmod(0o555)
    readonly = d / "readonly.json"
    readonly.write_text("{}\n")
    readonly.chmod(0o444)
    out.append(
        Case("json_read_only", ["plan", "--json", str(readonly)], True, "--json", [readonly])
    )

    def dev_stdout_kept(outcome: Outcome) -> str:
        return "" if os.path.islink("/dev/stdout") else "/dev/stdout is no longer a link"

    out.append(
        Case(
            "json_dev_stdout_kept",
            ["plan", "--json", "/dev/stdout"],
            True,
            "--json",
            check=dev_stdout_kept,
        )
    )
    if quick:
        return out

    # at the limits: accepted, and within the time and memory
    columns = [
        {"kind": "column", "center": [9.6 + 0.12 * (i % 19), -11.8 + 0.225 * (i // 19)]}
        | {"size": [0.05, 0.05], "height": 1.0}
        for i in range(2000)
    ]
    at_limit = d / "obstacles_2000.yaml"
    at_limit.write_text(yaml.safe_dump(thesis_with(obstacles=THESIS["obstacles"] + columns[:1997])))
    out.append(Case("obstacles_2000_runs", ["plan", "--scene", str(at_limit)], False))
    grid = d / "faces_100k.obj"
    grid.write_text(_grid_obj(0.8, 0.8, 0.5, 223))  # 2 x 223 x 223 = 99,458 faces
    mesh_scene = thesis_with(
        obstacles=THESIS["obstacles"]
        + [{"kind": "mesh", "file": str(grid), "pose": [5.0, -8.0, 0]}]
    )
    out.append(
        Case(
            "mesh_99458_faces_runs",
            ["plan", "--scene", str(scene_file(d, "mesh_99458.yaml", yaml.safe_dump(mesh_scene)))],
            False,
        )
    )
    out.append(
        Case(
            "resolution_0.03_runs",
            [
                "plan",
                "--scene",
                str(scene_file(d, "fine.yaml", yaml.safe_dump(thesis_with(resolution=0.03)))),
            ],
            False,
        )
    )
    out.append(Case("random_1e26_seed_runs", ["plan", "--scene", "random:" + "1" * 26], False))
    cpus = len(os.sched_getaffinity(0))

    def capped(outcome: Outcome) -> str:
        # the command, its pool's workers and the pool's helper process
        most = cpus + 2
        return "" if outcome.processes <= most else f"{outcome.processes} processes"

    out.append(
        Case(
            "batch_workers_1000_capped_runs",
            ["batch", "--random", "4", "--workers", "1000"],
            False,
            check=capped,
        )
    )

    # outputs that must be written through links, atomically, or to standard output
    linked = d / "target.json"
    linked.write_text("old\n")
    linked.chmod(0o640)
    link = d / "link.json"
    link.symlink_to(linked)
    old_inode = linked.stat().st_ino

    def link_kept(outcome: Outcome) -> str:
        if not link.is_symlink() or os.readlink(link) != str(linked):
            return "the link was replaced"
        if not linked.read_text().startswith("{"):
            return "the target was not written"
        if linked.stat().st_ino == old_inode:
            return "the target was rewritten in place, not replaced whole"
        if linked.stat().st_mode & 0o777 != 0o640:
            return "the target lost its mode"
        leftovers = sorted(p.name for p in d.iterdir() if p.name.startswith(".target.json"))
        return f"left {leftovers}" if leftovers else ""

    out.append(Case("json_through_symlink", ["plan", "--json", str(link)], False, check=link_kept))

    def json_on_stdout(outcome: Outcome) -> str:
        try:
            data = json.loads(outcome.stdout)
        except ValueError:
            return "standard output is not the JSON alone"
        return "" if "transit" in data else "the JSON is not the plan"

    out.append(Case("json_to_stdout", ["plan", "--json", "-"], False, check=json_on_stdout))

    out.append(Case("json_control_char_runs", ["plan", "--json", str(d / "x\x01y.json")], False))

    # signals: the set of outputs is complete, or none of it is left
    outputs = [d / "sig.json", d / "sig.png", d / "sig.gif"]
    args = ["run", "--json", str(outputs[0]), "--png", str(outputs[1]), "--gif", str(outputs[2])]
    whole_run: list[float] = []

    def complete(outcome: Outcome) -> str:
        whole_run.append(outcome.cpu_seconds)
        missing = [p.name for p in outputs if not p.is_file()]
        for p in outputs:
            p.unlink(missing_ok=True)
        return f"missing {', '.join(missing)}" if missing else ""

    def all_or_none(outcome: Outcome) -> str:
        left = [p.name for p in outputs if p.exists()]
        for p in outputs:
            p.unlink(missing_ok=True)
        if len(left) == len(outputs) or (outcome.code != 0 and not left):
            return ""  # all (the signal came after the outputs were in place) or none
        return f"exit {outcome.code} and left {', '.join(left) or 'nothing'}"

    out.append(Case("run_json_png_gif", args, False, check=complete))
    for fraction in (0.1, 0.4, 0.7, 0.9):
        out.append(
            Case(
                f"sigterm_at_{fraction:g}_of_the_run",
                args,
                False,
                check=all_or_none,
                signal_after_cpu_s=_share_of(fraction, whole_run, 10.0),
                expect_codes=(0, 143, -signal.SIGTERM),
            )
        )
    plan_run: list[float] = []

    def timed(outcome: Outcome) -> str:
        plan_run.append(outcome.cpu_seconds)
        return ""

    def interrupted(outcome: Outcome) -> str:
        if outcome.code != 130:  # the plan was over: its summary must be whole
            return json_on_stdout(outcome)
        lines = outcome.stderr.splitlines()
        return "" if lines == ["forklift-env: interrupted"] else f"stderr {outcome.stderr[:80]!r}"

    out.append(Case("plan_thesis", ["plan"], False, check=timed))
    for fraction in (0.3, 0.7):
        out.append(
            Case(
                f"ctrl_c_at_{fraction:g}_of_plan",
                ["plan"],
                False,
                check=interrupted,
                signal_after_cpu_s=_share_of(fraction, plan_run, 5.0),
                signal_number=signal.SIGINT,
                expect_codes=(130, 0, -signal.SIGINT),
            )
        )
    return out


def _share_of(fraction: float, measured: list[float], default: float) -> Callable[[], float]:
    """``fraction`` of the first CPU time in ``measured`` (filled by an earlier case), asked
    when the case starts."""
    return lambda: fraction * (measured[0] if measured else default)


def _grid_obj(size_x: float, size_y: float, height: float, n: int) -> str:
    """An OBJ height field of ``2 n²`` triangles over ``size_x`` x ``size_y`` m: a dome of
    ``height`` m on the floor."""
    lines = []
    for j in range(n + 1):
        for i in range(n + 1):
            u, v = i / n - 0.5, j / n - 0.5
            z = height * max(0.0, 1.0 - 4.0 * (u * u + v * v)) + 0.01
            lines.append(f"v {u * size_x:.5f} {v * size_y:.5f} {z:.5f}")
    for j in range(n):
        for i in range(n):
            a = j * (n + 1) + i + 1
            b, c, e = a + 1, a + n + 1, a + n + 2
            lines.append(f"f {a} {b} {e}")
            lines.append(f"f {a} {e} {c}")
    return "\n".join(lines) + "\n"


def memory_table() -> int:
    """Peak resident memory of ``plan`` on the thesis and aisles floors at fine resolutions
    against the estimate of ``forklift_env.limits`` (its current constants); 1 if a peak is
    above its estimate or a run above the time limit."""
    from forklift_env.limits import (
        MAX_PLANNING_BYTES,
        NAVIGATION_ORIENTATIONS,
        PLANNING_BASE_BYTES,
        PLANNING_BYTES_PER_CELL_ORIENTATION,
        planning_bytes,
    )

    print(
        f"estimate = {PLANNING_BASE_BYTES / 1e6:g} MB + {PLANNING_BYTES_PER_CELL_ORIENTATION:g} B"
        f" x cells x {NAVIGATION_ORIENTATIONS} orientations, at most {MAX_PLANNING_BYTES / 1e9:g} GB"
    )
    print(
        "| scene | resolution (m) | cells | peak RSS (MB) | estimate (MB) | estimate / peak | s | CPU s "
        "| verdict |"
    )
    print("| --- | --- | --- | --- | --- | --- | --- | --- | --- |")
    failed = 0
    with tempfile.TemporaryDirectory() as tmp:
        aisles = yaml.safe_load((ROOT / "forklift_env" / "scenes" / "aisles.yaml").read_text())
        for name, raw, resolution in [
            *(("thesis", THESIS, r) for r in (0.1, 0.05, 0.035, 0.03)),
            ("aisles", aisles, 0.03),
        ]:
            path = scene_file(
                Path(tmp),
                f"{name}_{resolution}.yaml",
                yaml.safe_dump(dict(raw, resolution=resolution)),
            )
            x0, y0, x1, y1 = raw["bounds"]
            cells = math.ceil((x1 - x0) / resolution) * math.ceil((y1 - y0) / resolution)
            outcome = run(Case("memory", ["plan", "--scene", str(path)], False))
            estimate = planning_bytes(cells, NAVIGATION_ORIENTATIONS)
            ok = (
                outcome.code in (0, 1)
                and estimate >= outcome.peak_bytes
                and outcome.cpu_seconds <= TIME_LIMIT_S
            )
            failed += not ok
            print(
                f"| {name} | {resolution:g} | {cells} | {outcome.peak_bytes / 1e6:.0f} | {estimate / 1e6:.0f} "
                f"| {estimate / outcome.peak_bytes:.2f} | {outcome.seconds:.1f} "
                f"| {outcome.cpu_seconds:.1f} "
                f"| {'ok' if ok else 'FAIL (exit ' + str(outcome.code) + ')'} |",
                flush=True,
            )
    return 1 if failed else 0


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="the refusals only")
    parser.add_argument(
        "--only", action="append", default=[], metavar="WORD", help="cases whose name has WORD"
    )
    parser.add_argument("--memory", action="store_true", help="the planning memory table")
    args = parser.parse_args()
    print(f"load average {' '.join(f'{x:.2f}' for x in os.getloadavg())} on {os.cpu_count()} CPUs")
    if args.memory:
        return memory_table()
    failed = total = tracebacks = 0
    slowest = largest = 0.0
    print("| case | exit | lines | s | CPU s | peak MB | procs | verdict | first stderr line |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- | --- |")
    with tempfile.TemporaryDirectory() as tmp:
        for case in cases(Path(tmp), args.quick):
            if args.only and not any(word in case.name for word in args.only):
                continue
            before = {p: _content(p) for p in case.guarded}
            outcome = run(case)
            problems = judge(case, outcome, before)
            failed += bool(problems)
            total += 1
            tracebacks += "Traceback" in outcome.stderr
            slowest = max(slowest, outcome.cpu_seconds)
            largest = max(largest, outcome.peak_bytes)
            lines = [line for line in outcome.stderr.splitlines() if line.strip()]
            first = (lines[0] if lines else "").replace("|", "/")
            if len(first) > 110:
                first = first[:107] + "..."
            verdict = "ok" if not problems else "FAIL: " + "; ".join(problems)
            print(
                f"| {case.name} | {outcome.code} | {len(lines)} | {outcome.seconds:.1f} | "
                f"{outcome.cpu_seconds:.1f} | {outcome.peak_bytes / 2**20:.0f} | {outcome.processes} | {verdict} | {first} |",
                flush=True,
            )
    print(
        f"\n{total - failed}/{total} cases as required; {failed} failed; {tracebacks} tracebacks;"
        f" most CPU {slowest:.1f} s; largest {largest / 2**20:.0f} MB"
    )
    print(f"load average {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    return 1 if failed else 0


if __name__ == "__main__":
    raise SystemExit(main())
