"""The README's Python API section runs as written, and prints what it says it prints."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

README = Path(__file__).resolve().parents[1] / "README.md"


def _api_blocks() -> list[str]:
    text = README.read_text()
    section = text.split("\n## Python API\n", 1)[1].split("\n## ", 1)[0]
    return re.findall(r"```python\n(.*?)```", section, flags=re.S)


BLOCKS = _api_blocks()


def test_the_section_has_the_three_uses() -> None:
    assert len(BLOCKS) == 3


def _run(code: str, cwd: Path) -> str:
    done = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, cwd=cwd, timeout=300
    )
    assert done.returncode == 0, done.stderr[-3000:]
    return done.stdout


def test_estimator_accuracy_block(tmp_path: Path) -> None:
    lines = _run(BLOCKS[0], tmp_path).splitlines()
    assert len(lines) == 30  # one line a frame
    rows = [re.findall(r"line +(\S+) deg \(truth +(\S+)\)", line)[0] for line in lines]
    errors = [abs(float(est) - float(truth)) for est, truth in rows]  # nan: no line found
    assert sum(e < 2.0 for e in errors) >= 28  # within the estimator's p95 goal of the truth
    states = [re.findall(r"slip (\w+) \(truth (\w+)\)", line)[0] for line in lines]
    assert sum(e == t for e, t in states) >= 27
    assert {t for _, t in states} >= {"STICK", "PARTIAL", "GROSS"}


def test_offline_dataset_block(tmp_path: Path) -> None:
    # run as a file: its spawned workers import the script (``-c`` code has none to import)
    script = tmp_path / "datasets_example.py"
    script.write_text(BLOCKS[1])
    done = subprocess.run(
        [sys.executable, str(script)], capture_output=True, text=True, cwd=tmp_path, timeout=300
    )
    assert done.returncode == 0, done.stderr[-3000:]
    lines = done.stdout.splitlines()
    assert lines[0].startswith("96 frames, slip accuracy ")
    assert "'slip_state'" in lines[1] and "'line'" in lines[1]
    assert lines[2].startswith("torch.Size([16, 320, 427, 3])")
    assert (tmp_path / "results.report.json").is_file()


def test_live_loop_block(tmp_path: Path) -> None:
    out = _run(BLOCKS[2], tmp_path).strip()
    assert out.startswith("True ")  # the pull reached its goal
    mm = float(re.search(r"(\d+\.\d+) mm from the goal", out).group(1))
    assert mm < 3.0  # the trials' success tolerance
    assert "'STICK'" in out
