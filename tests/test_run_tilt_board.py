"""seed 000 section 4.3 (Figs. 6-7) end to end: `hurohil run tilt-board`, plant and firmware in their
own processes over the embedded bus, judged from metrics.json and the recorded trace."""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import can
import numpy as np
import pytest

pytestmark = pytest.mark.slow


def test_compensation_holds_the_zmp_within_2mm_after_the_tilt(tilt_board_run):
    _, m = tilt_board_run
    assert m["scenario"] == "tilt-board" and m["compensation"] and m["mode"] == "lockstep"
    assert m["fell"] is False
    assert m["zmp_x_err_rms_mm"] <= 2.0
    assert m["zmp_fsr_vs_truth_rms_mm"] <= 3.0          # the FSR estimate is what the plant did
    assert m["frames"]["malformed"] == 0 and m["frames"]["unknown"] == 0
    assert m["deadline_misses"]["DcMotorCmd"] == 0 and m["deadline_misses"]["ServoPulse"] == 0
    steal = m["host_steal_pct"]                        # the VM's lost CPU over the run (/proc/stat)
    assert steal is None or 0.0 <= steal <= 100.0


def test_the_tilting_board_never_trips_the_push_hold(tilt_board_run):
    """The push hold (firmware_py/hurosot.py) is for fast disturbances: the board must not trip it."""
    out, _ = tilt_board_run
    assert not np.load(out / "pc104.npz")["push_hold"].any()


def test_without_compensation_the_error_is_five_times_larger_or_it_falls(tilt_board_run, hurohil_run, tmp_path):
    _, comp = tilt_board_run
    base = hurohil_run(tmp_path / "base", "tilt-board", "--no-compensation")
    assert base["compensation"] is False
    assert base["fell"] or base["zmp_x_err_rms_mm"] >= 5 * comp["zmp_x_err_rms_mm"]


def test_the_trace_is_readable_and_stamped_in_simulated_time(tilt_board_run):
    out, m = tilt_board_run
    trace = out / "trace.blf"
    ticks = []
    n = 0
    with can.LogReader(str(trace)) as reader:
        for msg in reader:
            n += 1
            if msg.arbitration_id == 0x010:
                ticks.append(msg.timestamp)
    assert n == m["frames"]["total"] > 0
    periods = [b - a for a, b in zip(ticks, ticks[1:])]
    assert len(ticks) >= 7900
    assert max(abs(p - 1e-3) for p in periods) < 1e-6      # 1 ms apart in sim time, whatever the host did
    for png in ("zmp.png", "yaw_moment.png", "joints.png"):
        assert (out / png).stat().st_size > 10_000


def test_trace_check_passes_on_the_lockstep_trace(tilt_board_run):
    out, _ = tilt_board_run
    proc = subprocess.run([sys.executable, "-m", "tools.cli", "trace", "check", str(out / "trace.blf"),
                           "--dbc", "dbc/hsrv.dbc"], capture_output=True, text=True, timeout=300,
                          cwd=Path(__file__).resolve().parents[1])
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]


def test_trace_check_names_the_message_and_time_of_frames_removed_from_the_run_trace(tilt_board_run, hurohil_run, tmp_path):
    out, _ = tilt_board_run
    cut = tmp_path / "cut.blf"
    removed_at = None
    with can.LogReader(str(out / "trace.blf")) as reader, can.Logger(str(cut)) as writer:
        for msg in reader:
            if msg.arbitration_id == 0x030 and 3.0 <= msg.timestamp < 3.003:   # three EncoderFeedback
                removed_at = removed_at or msg.timestamp
                continue
            writer.on_message_received(msg)
    proc = subprocess.run([sys.executable, "-m", "tools.cli", "trace", "check", str(cut), "--dbc", "dbc/hsrv.dbc"],
                          capture_output=True, text=True, timeout=300, cwd=Path(__file__).resolve().parents[1])
    assert proc.returncode == 1
    lines = [ln for ln in proc.stdout.splitlines() if ln.startswith("EncoderFeedback")]
    assert lines and "t=3.00" in lines[0], proc.stdout[-2000:]


def test_a_realtime_run_reports_misses_per_message_polls_idle_cpus_and_stamps_send_times(hurohil_run, tmp_path):
    """The wall-clock run (shortened to 2 s): misses counted per message against the periods due,
    idle polling on by default and gone afterwards, and a trace in send-time order."""
    out = tmp_path / "rt"
    m = hurohil_run(out, "tilt-board", "--mode", "realtime", "--duration", "2", "--no-plots")
    assert m["mode"] == "realtime" and m["idle_poll"] is True and m["fell"] is False
    assert m["deadline_periods"] == {"DcMotorCmd": 2000, "ServoPulse": 100}
    for msg in ("DcMotorCmd", "ServoPulse"):
        assert 0 <= m["deadline_misses"][msg] <= m["deadline_periods"][msg]
    left = subprocess.run(["pgrep", "-f", "tools.idle_poll"], capture_output=True, text=True).stdout.split()
    assert left == []
    frames = list(can.BLFReader(str(out / "trace.blf")))
    stamps = [f.timestamp for f in frames]
    assert len(stamps) > 2000 * 5 and 1.5 <= stamps[-1] - stamps[0] <= 60   # wall-clock s, not sim
    for aid in {f.arbitration_id for f in frames}:   # each message in its sender's order ...
        own = [f.timestamp for f in frames if f.arbitration_id == aid]
        assert own == sorted(own)
    inversions = sum(b < a for a, b in zip(stamps, stamps[1:]))
    assert inversions <= len(stamps) // 1000          # ... and the senders merged in time order


def test_the_realtime_summary_explains_misses_only_when_there_are_many():
    from tools.cmd_run import realtime_note
    base = {"mode": "realtime", "deadline_periods": {"DcMotorCmd": 10000},
            "deadline_misses_after_plant_overrun": {"DcMotorCmd": 30}, "host_steal_pct": 6.2}
    assert realtime_note({**base, "deadline_misses": {"DcMotorCmd": 99}}) is None          # < 1 %
    note = realtime_note({**base, "deadline_misses": {"DcMotorCmd": 250}})
    assert note is not None and "2.5 %" in note and "30 of 250" in note and "6.2 %" in note
    quiet = realtime_note({**base, "host_steal_pct": 0.2, "deadline_misses": {"DcMotorCmd": 250}})
    assert quiet is not None and "hypervisor" not in quiet
    assert realtime_note({**base, "mode": "lockstep", "deadline_misses": {"DcMotorCmd": 250}}) is None


def test_param_overrides_the_scenarios_plant_parameters_and_its_judging_window(hurohil_run, tmp_path):
    """`--param angle_deg=3 --param start_s=0.5`: the board tilts 3 deg from 0.5 s, and the ZMP
    error is judged from the end of that tilt (plus the settling second), not the default's."""
    import numpy as np
    out = tmp_path / "run"
    m = hurohil_run(out, "tilt-board", "--param", "angle_deg=3", "--param", "start_s=0.5", "--duration", "3", "--no-plots")
    assert m["plant_params"] == {"angle_deg": 3, "start_s": 0.5, "rate_deg_s": 2.5}
    board = np.load(out / "plant.npz")["board_angle"]
    assert abs(np.degrees(np.abs(board).max()) - 3.0) < 0.05
    tilt_starts = np.flatnonzero(np.abs(board) > 1e-6)[0] * 1e-3
    assert abs(tilt_starts - 0.5) < 0.01
    assert m["fell"] is False and m["zmp_x_err_rms_mm"] is not None   # judged over 2.7..3 s


def test_param_a_scenario_does_not_take_is_one_line_before_anything_starts(tmp_path, capsys):
    from tools.cli import main
    assert main(["run", "tilt-board", "--param", "angle=3", "--out", str(tmp_path / "x")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "no parameter(s) ['angle']" in err[0] and "angle_deg" in err[0]
    assert not (tmp_path / "x").exists()
