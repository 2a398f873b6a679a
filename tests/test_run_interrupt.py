"""Ctrl-C during `hurohil run` stops every process and leaves a readable trace and metrics."""
from __future__ import annotations

import json
import signal
import subprocess
import sys
import time

import can
import pytest

pytestmark = pytest.mark.slow


def test_sigint_stops_plant_and_firmware_and_keeps_the_trace(tmp_path):
    out = tmp_path / "run"
    # 60 s of sim: on a quiet host the 8 s default run could end before the signal comes
    proc = subprocess.Popen([sys.executable, "-m", "tools.cli", "run", "tilt-board", "--duration", "60",
                             "--out", str(out), "--no-progress", "--no-plots"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    trace = out / "trace.blf"
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and not (out / "plant.log").exists():
        time.sleep(0.2)
    time.sleep(4.0)                                  # let the plant tick for a while
    proc.send_signal(signal.SIGINT)
    stdout, stderr = proc.communicate(timeout=90)
    assert proc.returncode == 130, stdout[-2000:] + stderr[-2000:]
    assert "interrupted" in stderr
    m = json.loads((out / "metrics.json").read_text())
    assert m["interrupted"] is True
    with can.LogReader(str(trace)) as reader:
        assert sum(1 for _ in reader) == m["frames"]["total"] > 0
    left = subprocess.run(["pgrep", "-f", str(out)], capture_output=True, text=True)
    assert left.stdout.strip() == "", f"processes left running: {left.stdout}"


def test_a_plant_that_dies_mid_run_is_named_with_its_last_words(tmp_path):
    """A crashed plant (killed here, as the OOM killer would) ends the run with exit 1, the other
    processes stopped, and one line saying which process died and what its log said last."""
    out = tmp_path / "run"
    proc = subprocess.Popen([sys.executable, "-m", "tools.cli", "run", "stand", "--duration", "60", "--out", str(out),
                             "--no-progress", "--no-plots"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 120
    plant: list[str] = []
    while time.monotonic() < deadline and not plant:
        time.sleep(0.2)
        found = subprocess.run(["pgrep", "-f", f"plant .*--summary-json {out}"], capture_output=True, text=True)
        plant = found.stdout.split()
    assert plant, "the plant never started"
    time.sleep(2.0)
    subprocess.run(["kill", "-9", *plant], check=True)
    stdout, stderr = proc.communicate(timeout=90)
    assert proc.returncode == 1, stdout[-2000:] + stderr[-2000:]
    line = [ln for ln in stderr.splitlines() if "the plant exited with code -9" in ln]
    assert line and str(out / "plant.log") in line[0], stderr[-2000:]
    assert json.loads((out / "metrics.json").read_text())["returncodes"]["plant"] == -9
    left = subprocess.run(["pgrep", "-f", str(out)], capture_output=True, text=True)
    assert left.stdout.strip() == "", f"processes left running: {left.stdout}"
