"""The README's Python snippets run as written, and its test command is the CI's."""

from __future__ import annotations

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
README = (ROOT / "README.md").read_text(encoding="utf-8")


def test_python_snippets_run(capsys, tmp_path, monkeypatch) -> None:
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "datasets"))
    blocks = re.findall(r"```python\n(.*?)```", README, re.S)
    assert len(blocks) >= 3
    for i, block in enumerate(blocks):
        namespace: dict[str, object] = {}  # each snippet runs on its own
        exec(compile(block, f"README.md python block {i}", "exec"), namespace)
    out = capsys.readouterr().out
    # the agent snippets print their verdicts; the dataset snippet what Minari loaded
    assert out.count("True None") >= 2
    assert "3 ForkliftPick-v0" in out and "True [b'' b'']" in out


def test_ci_runs_the_readme_test_command() -> None:
    ci = (ROOT / ".ci" / "run").read_text(encoding="utf-8")
    command = next(
        line for line in ci.splitlines() if line.startswith("python3 -m venv") and "pytest" in line
    )
    assert command in README
