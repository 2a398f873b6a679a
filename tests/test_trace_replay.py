"""tools/trace_replay.py and `hurohil trace replay`: a recorded run's inputs into a node again.

Units on frames made with the DBC's codec; end to end on a short `hurohil run stand`: the PC104,
the Atmega and the plant, each started from the run's command.json on a fresh embedded-bus
channel, give the recorded answers frame for frame; a changed firmware flag shows where they
depart (exit 1).
"""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from bus.codec import Codec
from tools.trace_replay import build_plan, compare

REPO = Path(__file__).resolve().parents[1]
CODEC = Codec()


def _frame(name: str, **values: float):
    msg = CODEC.message(name)
    full = {s.name: 0 for s in msg.signals}
    full.update(values)
    return CODEC.encode(name, full)


def _recording() -> list:
    return [_frame("Pc104Status", Tick=0, Mode=0),                 # start-up chatter: not compared
            _frame("SimTick", Tick=0), _frame("EncoderFeedback", Tick=0), _frame("SimGroundTruth", Tick=0),
            _frame("DcMotorCmd", Tick=0, DutyLHipPitch=0.25, Enable=1),
            _frame("SimTick", Tick=1), _frame("EncoderFeedback", Tick=1),
            _frame("DcMotorCmd", Tick=1, DutyLHipPitch=0.5, Enable=1),
            _frame("SimTick", Tick=2, Mode=2)]


def test_plan_sends_the_nodes_inputs_in_order_and_waits_where_it_answered():
    plan = build_plan(_recording(), CODEC, "PC104")
    kinds = [(k, CODEC.decode(x)[0] if k == "send" else x) for k, x in plan.steps]
    assert kinds == [("send", "SimTick"), ("send", "EncoderFeedback"), ("wait", ("DcMotorCmd", 0)),
                     ("send", "SimTick"), ("send", "EncoderFeedback"), ("wait", ("DcMotorCmd", 1)),
                     ("send", "SimTick")]               # no ground truth: the PC104 does not receive it
    assert plan.ticks == 2 and plan.stops and plan.order == [("DcMotorCmd", 0), ("DcMotorCmd", 1)]


def test_compare_finds_the_first_departure_and_what_never_came():
    plan = build_plan(_recording(), CODEC, "PC104")
    same = {k: dict(v) for k, v in plan.recorded.items()}
    r = compare(plan, same)
    assert (r.compared, r.identical, r.first, r.missing) == (2, 2, None, [])
    changed = {k: dict(v) for k, v in plan.recorded.items()}
    changed[("DcMotorCmd", 1)]["DutyLHipPitch"] = 0.375
    r = compare(plan, changed)
    assert r.identical == 1 and (r.first.tick, r.first.message, r.first.signal) == (1, "DcMotorCmd", "DutyLHipPitch")
    assert (r.first.recorded, r.first.replayed) == (0.5, 0.375)
    assert r.max_abs_diff == {"DcMotorCmd.DutyLHipPitch": 0.125}
    r = compare(plan, {("DcMotorCmd", 0): same[("DcMotorCmd", 0)]})
    assert r.missing == [("DcMotorCmd", 1)] and r.compared == 1


def test_the_wall_clock_loop_time_is_not_a_departure():
    rec = [_frame("SimTick", Tick=5), _frame("Pc104Status", Tick=5, Mode=1, LoopTimeP99=120)]
    plan = build_plan(rec, CODEC, "PC104")
    other = {k: {**v, "LoopTimeP99": 180} for k, v in plan.recorded.items()}
    assert compare(plan, other).identical == 1


def _replay(run: Path, *args: str) -> tuple[int, dict]:
    proc = subprocess.run([sys.executable, "-m", "tools.cli", "trace", "replay", str(run), "--json", *args],
                          cwd=REPO, capture_output=True, text=True, timeout=300)
    assert proc.returncode in (0, 1), proc.stderr[-2000:]
    return proc.returncode, json.loads(proc.stdout.strip().splitlines()[-1])


@pytest.fixture(scope="module")
def stand_run(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("replay") / "run"
    proc = subprocess.run([sys.executable, "-m", "tools.cli", "run", "stand", "--duration", "1.5", "--out", str(out),
                           "--no-plots", "--no-progress"], cwd=REPO, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    return out


@pytest.mark.slow
def test_replayed_nodes_give_the_recorded_answers_frame_for_frame(stand_run):
    rc, r = _replay(stand_run)
    assert rc == 0 and r["same"] and r["missing"] == 0 and r["differing"] == 0
    assert r["per_message"]["DcMotorCmd"] == [1500, 1500] and r["compared"] > 1500
    rc, r = _replay(stand_run, "--node", "atmega")
    assert rc == 0 and r["same"] and r["per_message"]["ServoPulse"][1] == 75
    rc, r = _replay(stand_run, "--node", "plant")           # the recorded commands into the plant
    assert rc == 0 and r["same"] and r["per_message"]["SimGroundTruth"] == [150, 150]
    assert r["per_message"]["EncoderFeedback"] == [1500, 1500]


@pytest.mark.slow
def test_a_changed_firmware_flag_departs_and_says_where(stand_run):
    rc, r = _replay(stand_run, "--node-args=--zmp-x-mm -10")
    assert rc == 1 and not r["same"] and r["node_args"] == ["--zmp-x-mm", "-10"]
    first = r["first_departure"]
    assert first["message"] == "Pc104Telemetry" and first["signal"] == "ZmpDesX"
    assert first["recorded"] == pytest.approx(-0.015) and first["replayed"] == pytest.approx(-0.010)
    assert r["per_message"]["DcMotorCmd"][1] < 1500          # the commands follow the other ZMP


def test_replay_without_a_run_folder_needs_no_start(tmp_path, capsys):
    from tools.cli import main
    trace = tmp_path / "t.asc"
    trace.write_text("date Mon Dec 14 00:00:00 2026\nbase hex timestamps absolute\nend of measurement\n")
    assert main(["trace", "replay", str(trace)]) == 2
    assert "no command.json" in capsys.readouterr().err
