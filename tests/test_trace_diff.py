"""tools/trace_diff.py and `hurohil trace diff`: two recordings compared frame for frame.

Units on synthetic lockstep traces (tools/trace_synth) and on frames made with the DBC's codec;
the end-to-end use (an embedded-bus and a python-can-remote run of tilt-board give the same trace)
is in tests/test_run_other_interface.py.
"""
from __future__ import annotations

import copy
import json
import subprocess
import sys
from pathlib import Path

import can
import pytest

from bus.codec import Codec
from tools.trace_diff import diff
from tools.trace_synth import lockstep_frames, write_frames

REPO = Path(__file__).resolve().parents[1]
CODEC = Codec()


def _frames(**kw) -> list[can.Message]:
    return list(lockstep_frames(0.1, codec=CODEC, **kw))


def _with(frames: list[can.Message], name: str, tick: int, **values: float) -> list[can.Message]:
    """A copy of the frames with the `name` frame of `tick` re-encoded with changed signals."""
    out = []
    for f in frames:
        got = CODEC.decode(f)
        if got is not None and got[0] == name and int(got[1]["Tick"]) == tick:
            g = CODEC.encode(name, {**got[1], **values})
            g.timestamp = f.timestamp
            f = g
        out.append(f)
    return out


def test_a_trace_is_the_same_as_itself_in_another_order_within_each_tick():
    a = _frames()
    by_tick: dict[float, list[can.Message]] = {}
    for f in a:
        by_tick.setdefault(round(f.timestamp, 6), []).append(f)
    b = [f for t in sorted(by_tick) for f in reversed(by_tick[t])]   # other senders' order within a tick
    assert [f.arbitration_id for f in a] != [f.arbitration_id for f in b]
    res = diff(a, b, CODEC, stamps=True)
    assert res.same and res.compared == len(a) == res.identical


def test_a_changed_signal_is_found_at_its_tick_with_its_size():
    a = _frames()
    b = _with(a, "DcMotorCmd", 42, DutyLKneePitch=0.5)
    res = diff(a, b, CODEC)
    assert not res.same and res.differing == 1
    d = res.departures[0]
    assert (d.tick, d.message, d.signal) == (42, "DcMotorCmd", "DutyLKneePitch")
    assert d.replayed == pytest.approx(0.5, abs=1e-3)
    assert res.max_abs_diff["DcMotorCmd.DutyLKneePitch"] == pytest.approx(abs(0.5 - d.recorded), abs=1e-3)
    assert res.per_message["DcMotorCmd"][0] - res.per_message["DcMotorCmd"][1] == 1


def test_a_tolerance_takes_small_differences_and_still_reports_them():
    a = _frames()
    b = _with(a, "DcMotorCmd", 42, DutyLKneePitch=0.5)
    d = diff(a, b, CODEC).max_abs_diff["DcMotorCmd.DutyLKneePitch"]
    near = diff(a, b, CODEC, atol=d + 1e-9)
    assert near.same and near.max_abs_diff["DcMotorCmd.DutyLKneePitch"] == pytest.approx(d)
    assert not diff(a, b, CODEC, atol=d / 2).same


def test_a_tick_window_compares_the_common_part_of_runs_of_different_lengths():
    a = _frames()                                           # 100 ticks
    b = list(lockstep_frames(0.05, codec=CODEC))             # its first 50
    assert not diff(a, b, CODEC).same
    res = diff(a, b, CODEC, stamps=True, ticks=(None, 50))
    assert res.same and res.compared == len(b)
    mid = diff(a, b, CODEC, ticks=(20, 50))
    in_window = [f for f in b if 20 <= int(CODEC.decode(f)[1]["Tick"]) < 50]
    assert mid.same and mid.compared == len(in_window) > 0


def test_missing_extra_and_undecodable_frames_are_counted_per_side():
    a = _frames()
    b = _frames(drop=[("EncoderFeedback", 0.05)])
    garbled = can.Message(arbitration_id=CODEC.message("FsrFeedback").frame_id, is_extended_id=False,
                          data=b"\x01\x02", is_fd=True, timestamp=0.0995)
    res = diff(a, b + [garbled], CODEC)
    assert res.only_a == [("EncoderFeedback", 50, 0)] and not res.only_b
    assert (res.raw_only_a, res.raw_only_b) == (0, 1)
    assert not res.same
    back = diff(b, a, CODEC)
    assert back.only_b == [("EncoderFeedback", 50, 0)] and not back.only_a


def test_ignore_takes_messages_and_signals_and_stamps_are_compared_only_when_asked():
    a = _frames()
    b = _with(a, "DcMotorCmd", 7, DutyLKneePitch=0.5)
    assert diff(a, b, CODEC, ignore=["DcMotorCmd.DutyLKneePitch"]).same
    assert diff(a, b, CODEC, ignore=["DcMotorCmd"]).same
    assert not diff(a, b, CODEC, ignore=["DcMotorCmd.DutyRKneePitch"]).same
    late = [copy.copy(f) for f in a]
    late[10].timestamp += 0.0005
    assert diff(a, late, CODEC).same
    res = diff(a, late, CODEC, stamps=True)
    assert res.differing == 1 and res.departures[0].signal == "(timestamp)"


def test_the_command_exits_1_with_the_first_departure_and_0_when_the_same(tmp_path):
    a = _frames()
    pa = write_frames(tmp_path / "a.blf", [CODEC.encode("Pc104Status", {s.name: 0 for s in
                                                                        CODEC.message("Pc104Status").signals})] + a)
    pb = write_frames(tmp_path / "b.asc", _with(a, "FsrFeedback", 30, FsrL_FL=100))
    cli = [sys.executable, "-m", "tools.cli", "trace", "diff"]
    same = subprocess.run(cli + [str(pa), str(pa), "--stamps"], cwd=REPO, capture_output=True, text=True)
    assert same.returncode == 0, same.stdout + same.stderr
    assert "the same frames" in same.stdout
    other = subprocess.run(cli + [str(pa), str(pb), "--json"], cwd=REPO, capture_output=True, text=True)
    assert other.returncode == 1, other.stdout + other.stderr
    out = json.loads(other.stdout)
    assert out["differing"] == 1 and out["first_departure"]["tick"] == 30
    assert out["start"][0]["skipped_frames"] == 1            # start-up chatter before the first SimTick
    bad = subprocess.run(cli + [str(pa), str(pb), "--ignore", "DcMotorCmd.NoSuchSignal"], cwd=REPO,
                         capture_output=True, text=True)
    assert bad.returncode == 2 and "no signal 'NoSuchSignal'" in bad.stderr
    assert len(bad.stderr.strip().splitlines()) == 1
