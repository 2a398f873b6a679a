"""Shared fixtures: a fresh embedded-bus channel per test so tests never hear each other, and
`hurohil run` as a subprocess (the job a user starts), with the default tilt-board run made once."""
from __future__ import annotations

import json
import os
import subprocess
import sys
import uuid
from pathlib import Path
from typing import Any, Callable

import pytest

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture
def channel() -> str:
    """A channel name no other test uses."""
    return f"t{os.getpid()}-{uuid.uuid4().hex[:8]}"


def _hurohil_run(out: Path, scenario: str, *args: str, timeout: float = 900) -> dict[str, Any]:
    cmd = [sys.executable, "-m", "tools.cli", "run", scenario, "--out", str(out), "--no-progress", *args]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, cwd=REPO)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    return json.loads((out / "metrics.json").read_text())


@pytest.fixture(scope="session")
def hurohil_run() -> Callable[..., dict[str, Any]]:
    """hurohil_run(out_dir, scenario, *flags) -> metrics.json of a finished `hurohil run`."""
    return _hurohil_run


@pytest.fixture(scope="session")
def tilt_board_run(tmp_path_factory) -> tuple[Path, dict[str, Any]]:
    """The README's main job, `hurohil run tilt-board` on the embedded bus (plots on), made once:
    tests/test_run_tilt_board.py judges it, tests/test_run_other_interface.py compares its trace."""
    out = tmp_path_factory.mktemp("tilt") / "run"
    return out, _hurohil_run(out, "tilt-board")
