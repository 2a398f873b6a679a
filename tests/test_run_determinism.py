"""Lockstep determinism of the whole stack (issue 3): plant, PC104 and Atmega processes over the
embedded bus give the same feedback tick for tick, and the same trace frame for frame, also when a
node's process is stopped for a while in the middle of the run (a loaded or stalled host), which
must only cost wall time.

The narrow race that broke this on a loaded machine (the PC104 stopped between SimTick and its
feedback frames, then judging the feedback lost although it was queued) is rarely hit by stops
from outside; tests/test_firmware_nodes.py provokes it inside the node."""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
import uuid
from pathlib import Path

import numpy as np
import pytest

pytestmark = pytest.mark.slow

COMPARED = ("encoders", "fsr_adc", "dc_duty", "servo_pulse_us", "leg_q", "zmp_xy")


def _pids_with(*words: str) -> list[int]:
    """PIDs of processes whose command line holds every word."""
    out = []
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            argv = (d / "cmdline").read_bytes().split(b"\0")
        except OSError:
            continue
        text = [a.decode(errors="replace") for a in argv]
        if all(any(w == a for a in text) for w in words):
            out.append(int(d.name))
    return out


def _cmdline(pid: int) -> str:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes().decode(errors="replace")
    except OSError:
        return ""


def _running(pid: int, wait_s: float = 20.0) -> bool:
    """Wait until the node follows the plant's ticks: it switches to SCHED_FIFO then (when
    permitted; otherwise give it wait_s to get there)."""
    end = time.monotonic() + wait_s
    while time.monotonic() < end:
        try:
            if os.sched_getscheduler(pid) == os.SCHED_FIFO:
                return True
        except OSError:
            return False
        time.sleep(0.02)
    return True


def _run(out: Path, stall_node: str | None = None) -> dict[str, np.ndarray]:
    channel = f"det-{uuid.uuid4().hex[:8]}"
    cmd = [sys.executable, "-m", "tools.cli", "run", "tilt-board", "--duration", "4", "--out", str(out),
           "--no-progress", "--no-plots", "-c", channel]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    stalled: list[float] = []
    if stall_node:
        def stall() -> None:
            deadline = time.monotonic() + 60
            while time.monotonic() < deadline and proc.poll() is None:
                pids = _pids_with("firmware", "--node", stall_node)
                pids = [p for p in pids if _cmdline(p) and channel in _cmdline(p)]
                if pids and _running(pids[0]):
                    time.sleep(0.3)
                    for _ in range(8):              # stopped for 0.15 s (> the PC104's 50 ms feedback
                        if proc.poll() is not None:   # timeout, < the plant's 0.5 s) every 0.4 s
                            break
                        try:
                            os.kill(pids[0], signal.SIGSTOP)
                            time.sleep(0.15)
                            os.kill(pids[0], signal.SIGCONT)
                        except ProcessLookupError:     # the node has finished
                            return
                        stalled.append(0.15)
                        time.sleep(0.25)
                    return
                time.sleep(0.05)
        th = threading.Thread(target=stall, daemon=True)
        th.start()
    stdout, stderr = proc.communicate(timeout=600)
    assert proc.returncode == 0, stdout[-2000:] + stderr[-2000:]
    if stall_node:
        assert len(stalled) >= 3, f"the node was stopped {len(stalled)} times"
    with np.load(out / "plant.npz") as z:
        return {k: z[k] for k in (*COMPARED, "tick")} | {
            "summary": json.loads((out / "plant_summary.json").read_text())}


def test_the_whole_stack_gives_the_same_feedback_tick_for_tick_even_when_a_node_stalls(tmp_path: Path) -> None:
    a = _run(tmp_path / "a")
    b = _run(tmp_path / "b", stall_node="pc104")
    assert a["summary"]["lockstep"]["timeouts"] == b["summary"]["lockstep"]["timeouts"] == {"pc104": 0, "atmega": 0}
    assert len(a["tick"]) == len(b["tick"]) >= 4000
    for k in COMPARED:
        same = (a[k] == b[k]) | (np.isnan(a[k]) & np.isnan(b[k])) if a[k].dtype.kind == "f" else a[k] == b[k]
        rows = np.flatnonzero(~np.all(same.reshape(len(same), -1), axis=1))
        assert rows.size == 0, f"{k} differs from tick {int(a['tick'][rows[0]])} on"
    # and so does everything that crossed the bus, stamped in simulated time (trace diff)
    from bus.codec import Codec
    from tools.trace_diff import diff
    from tools.trace_io import TraceSource, start_at
    codec = Codec()
    tick = codec.message("SimTick")
    frames = [start_at(TraceSource(run / "trace.blf"), tick.frame_id, False, tick.name)[0]
              for run in (tmp_path / "a", tmp_path / "b")]
    res = diff(*frames, codec, stamps=True)
    assert res.same and res.compared > 20_000, res.as_dict()


def test_a_paced_run_takes_its_time_and_gives_the_same_trace(hurohil_run, tmp_path: Path) -> None:
    """`--speed 0.5`: the plant holds lockstep to half real time (ArduPilot SITL's --speedup), and
    the trace is the unpaced run's frame for frame and stamp for stamp: change the speed-up, get
    the same flight."""
    fast = hurohil_run(tmp_path / "fast", "stand", "--duration", "1", "--no-plots")
    slow = hurohil_run(tmp_path / "slow", "stand", "--duration", "1", "--no-plots", "--speed", "0.5")
    assert slow["speed_limit"] == 0.5 and fast["speed_limit"] is None
    assert 0.4 <= slow["realtime_factor"] <= 0.51
    diff = subprocess.run([sys.executable, "-m", "tools.cli", "trace", "diff", str(tmp_path / "fast"),
                           str(tmp_path / "slow"), "--stamps", "--json"], capture_output=True, text=True, timeout=120)
    assert diff.returncode == 0, diff.stdout[-2000:] + diff.stderr[-2000:]
    assert json.loads(diff.stdout)["compared"] > 5000
