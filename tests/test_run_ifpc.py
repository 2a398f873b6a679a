"""seed 001 section 4 end to end: `hurohil run ifpc-ellipse --controller ifpc` over the embedded bus,
judged from metrics.json (plant truth) against issue 6's targets.

Shortened to 10 s of sim time: 1.8 s start-up (ramp + settle + FSR calibration), then 8.2 s of the
IFPC's scenario: the CoM ellipse at full amplitude from 2 s, the hands on their circles from 4 s,
so 4.2 s of hands moving and 3.2 s judged for the hand error (from 1 s after they start). The
CoM stop at 12 s and the end at 18 s are not in it (the full run is `hurohil run ifpc-ellipse`).
Measured on the full 18 s run (lockstep, seed 0, deterministic): GRF RMS error x 0.27 N, z 0.63 N
(limit 4.41 N), ZMP margin 21.4 mm, hand error max 2.9 mm (RMS 2.05 mm; it was 5.05 / 3.3 mm
before the servo trims were calibrated, the arm targets led by the chain's own delay and the
deadband sides modelled: firmware_py/ifpc_controller.py); in this 10 s window max 2.4 mm.
"""
from __future__ import annotations

import json
import subprocess
import sys
import uuid
from pathlib import Path

import pytest

pytestmark = pytest.mark.slow

DURATION_S = 10.0


@pytest.fixture(scope="module")
def run(tmp_path_factory) -> tuple[Path, dict]:
    out = tmp_path_factory.mktemp("ifpc") / "run"
    # a channel name that does not end in digits: python-can's BLF writer turns trailing digits
    # into its 16-bit channel number and fails above 65535
    channel = f"ifpc-{uuid.uuid4().hex[:8]}-x"
    cmd = [sys.executable, "-m", "tools.cli", "run", "ifpc-ellipse", "--controller", "ifpc",
           "--duration", str(DURATION_S), "--out", str(out), "--no-progress", "-c", channel]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=600,
                          cwd=Path(__file__).resolve().parents[1])
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    return out, json.loads((out / "metrics.json").read_text())


def test_the_ifpc_runs_the_scenario_over_the_bus_without_falling_or_faulting(run):
    _, m = run
    assert m["controller"] == "ifpc" and m["mode"] == "lockstep"
    assert m["fell"] is False
    assert m["ifpc_fault"] is False
    assert m["ifpc_run_s"] >= DURATION_S - 1.8 - 0.1        # the IFPC ran to the end
    assert m["frames"]["malformed"] == 0 and m["frames"]["unknown"] == 0
    assert m["deadline_misses"]["DcMotorCmd"] == 0 and m["deadline_misses"]["ServoPulse"] == 0


def test_ground_force_tracks_the_desired_within_ten_percent_of_mg(run):
    _, m = run
    lim = m["grf_rms_err_limit_N"]
    assert 4.0 < lim < 5.0                                   # 0.1 m g for the 4.5 kg robot
    assert m["grf_x_rms_err_N"] <= lim
    assert m["grf_z_rms_err_N"] <= lim
    assert m["grf_z_fsr_rms_err_N"] <= lim                   # the FSRs' normal force too


def test_zmp_keeps_10mm_inside_the_pads_support_polygon(run):
    _, m = run
    assert m["zmp_margin_min_mm"] >= 10.0


def test_hands_within_5mm_one_second_after_they_start(run):
    _, m = run
    assert m["hand_err_after_1s_mm"] is not None
    assert m["hand_err_after_1s_mm"] < 5.0


def test_the_run_writes_the_papers_figures(run):
    out, _ = run
    for png in ("ifpc_grf.png", "ifpc_zmp.png", "ifpc_hands.png", "ifpc_com.png"):
        assert (out / png).stat().st_size > 10_000
