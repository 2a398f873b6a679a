"""plant/faults.py: fault specs, what a FaultPlan does to frames, and a whole run with faults over the bus.

End to end (`hurohil run stand --fault ...`, plant and firmware in their own processes): an encoder
board that goes quiet for 20 ms sends the PC104 into SAFE mode and back; 10 ms of lost DcMotorCmd
trips the plant's DC watchdog and it recovers; a garbled FSR frame is counted malformed; and the
run is the same frame for frame when repeated, as every lockstep run is.
"""
from __future__ import annotations

import json
from pathlib import Path

import can
import numpy as np
import pytest

from bus.codec import Codec
from plant.faults import FaultPlan, fault_plan, parse_fault
from plant.node import CONSUMED

REPO = Path(__file__).resolve().parents[1]
SENT = {"EncoderFeedback": 0x10, "SimTick": 0x1}
RECEIVED = {"DcMotorCmd": 0x20}


def test_window_is_half_open_in_plant_ticks():
    f = parse_fault("drop:EncoderFeedback@2-2.01", SENT, RECEIVED)
    assert (f.kind, f.message, f.frame_id, f.start_tick, f.end_tick) == ("drop", "EncoderFeedback", 0x10, 2000, 2010)
    assert f.spec == "drop:EncoderFeedback@2-2.01"
    assert parse_fault("lose:DcMotorCmd@0.0005-0.003", SENT, RECEIVED).start_tick == 1   # first whole tick in it


@pytest.mark.parametrize("spec, says", [
    ("drop:EncoderFeedback", "is not KIND:MESSAGE@T0-T1"),
    ("smash:EncoderFeedback@1-2", "unknown kind 'smash'"),
    ("drop:DcMotorCmd@1-2", "a message the plant sends"),
    ("lose:EncoderFeedback@1-2", "a message the plant receives"),
    ("drop:EncoderFeedback@2-1", "0 <= T0 < T1"),
    ("drop:EncoderFeedback@1.0001-1.0004", "holds no 1 ms tick"),
])
def test_bad_specs_say_what_is_wrong(spec, says):
    with pytest.raises(ValueError, match=says.replace("(", r"\(")):
        parse_fault(spec, SENT, RECEIVED)


def test_simtick_cannot_be_faulted_in_lockstep_only():
    codec = Codec()
    with pytest.raises(ValueError, match="lockstep clock"):
        fault_plan(["drop:SimTick@1-2"], codec, CONSUMED, lockstep=True)
    assert fault_plan(["drop:SimTick@1-2"], codec, CONSUMED, lockstep=False) is not None
    assert fault_plan([], codec, CONSUMED, lockstep=True) is None


def test_plan_drops_garbles_and_loses_only_inside_its_windows():
    plan = FaultPlan([parse_fault("drop:EncoderFeedback@0.01-0.012", SENT, RECEIVED),
                      parse_fault("corrupt:SimTick@0.02-0.021", SENT, RECEIVED),
                      parse_fault("lose:DcMotorCmd@0.03-0.033", SENT, RECEIVED)])
    enc = can.Message(arbitration_id=0x10, data=bytes(range(24)), is_fd=True, is_extended_id=False)
    tick = can.Message(arbitration_id=0x1, data=bytes(5), is_extended_id=False)
    assert plan.outgoing(enc, 9) is enc and plan.outgoing(enc, 12) is enc
    assert plan.outgoing(enc, 10) is None and plan.outgoing(enc, 11) is None
    bad = plan.outgoing(tick, 20)
    assert bad is not tick and bad.arbitration_id == 0x1 and len(bad.data) == 4 and bad.dlc == 4
    assert plan.outgoing(tick, 21) is tick
    assert [plan.loses(0x20, s) for s in (29, 30, 32, 33)] == [False, True, True, False]
    assert not plan.loses(0x10, 30)                      # only the message the fault names
    assert [f["frames"] for f in plan.summary()] == [2, 1, 2]


FAULTS = ("drop:EncoderFeedback@0.3-0.32", "freeze:FsrFeedback@0.4-0.5", "lose:DcMotorCmd@0.6-0.61",
          "corrupt:FsrFeedback@0.9-0.901", "lag:ImuFeedback@1-1.1+0.003")


@pytest.fixture(scope="module")
def fault_runs(tmp_path_factory, hurohil_run) -> tuple[Path, dict, Path, dict]:
    a, b = tmp_path_factory.mktemp("fault_a"), tmp_path_factory.mktemp("fault_b")
    flags = ["--duration", "1.2", "--no-plots", *(arg for f in FAULTS for arg in ("--fault", f))]
    return a, hurohil_run(a / "run", "stand", *flags), b, hurohil_run(b / "run", "stand", *flags)


@pytest.mark.slow
def test_faults_over_the_bus_reach_the_firmware_and_the_watchdogs(fault_runs):
    out, m, _b, _mb = fault_runs
    assert m["faults"] == {"drop:EncoderFeedback@0.3-0.32": 20, "freeze:FsrFeedback@0.4-0.5": 100,
                           "lose:DcMotorCmd@0.6-0.61": 10, "corrupt:FsrFeedback@0.9-0.901": 1,
                           "lag:ImuFeedback@1-1.1+0.003": 100}
    r = m["fault_response"]
    # 20 ticks without encoders: stale from the 5th, SAFE until fresh feedback is back; the stuck
    # FSR board: stale from its 21st repeated reading plus the 5 stale periods, and no SAFE, since
    # HuroSot holds its compensation without FSRs (firmware_py/pc104.py)
    # timeouts: the 4 encoder ticks before the board counts as gone (then not waited for) + 1 FSR
    assert 10 <= r["pc104_safe_ms"] <= 20 and r["pc104_feedback_timeouts"] == 5
    assert 10 <= r["pc104_stale_ms"]["EncoderFeedback"] <= 20
    assert 70 <= r["pc104_stale_ms"]["FsrFeedback"] <= 80 and r["pc104_stale_ms"]["ImuFeedback"] == 0
    assert r["dc_watchdog_trips"] == 1 and r["dc_watchdog_recoveries"] == 1
    assert m["deadline_misses"]["DcMotorCmd"] == 10
    assert m["frames"]["malformed"] == 1                     # the PC104 counted the garbled FSR frame
    assert not m["fell"]
    fw = np.load(out / "run" / "pc104.npz")
    assert int(fw["mode"][-1]) == 1                          # RUN again at the end
    safe_ticks = fw["tick"][fw["mode"] == 2]                 # what the plant applied meanwhile: brake
    plant = np.load(out / "run" / "plant.npz")
    applied = np.isin(plant["tick"], safe_ticks + 1)         # a command of tick k acts from k + 1
    assert applied.sum() == len(safe_ticks) > 0
    assert np.all(plant["dc_duty"][applied] == 0) and np.all(plant["dc_enable"][applied])
    # the lagged IMU frames on the bus: Tick k, the gyro the plant read at k - 3 (to the DBC's 0.001)
    codec = Codec()
    sent, status = {}, {}
    imu_id, status_id = codec.message("ImuFeedback").frame_id, codec.message("Pc104Status").frame_id
    with can.LogReader(str(out / "run" / "trace.blf")) as reader:
        for frame in reader:
            got = codec.decode(frame) if frame.arbitration_id in (imu_id, status_id) else None
            if got is not None and got[0] == "ImuFeedback":
                sent[int(got[1]["Tick"])] = [got[1][s] for s in ("GyroX", "GyroY", "GyroZ")]
            elif got is not None:
                status[int(got[1]["Tick"])] = (int(got[1]["Mode"]), int(got[1]["StaleFsr"]))
    # the stuck FSR board in the status frames: flagged stale from ~26 ms into the freeze, in RUN
    assert status[415] == (1, 0) and status[435] == status[495] == (1, 1) and status[525] == (1, 0)
    row = {int(k): i for i, k in enumerate(plant["tick"])}
    for k, back in ((999, 0), (1000, 3), (1099, 3), (1100, 0)):
        assert np.allclose(sent[k], plant["gyro"][row[k - back]], atol=6e-4), k
    assert not np.allclose(sent[1050], plant["gyro"][row[1050]], atol=6e-4)   # it is not the fresh reading


@pytest.mark.slow
def test_a_run_with_faults_repeats_frame_for_frame(fault_runs):
    a, _ma, b, _mb = fault_runs
    pa, pb = np.load(a / "run" / "plant.npz"), np.load(b / "run" / "plant.npz")
    for key in ("encoders", "fsr_adc", "dc_duty", "dc_safe", "leg_q"):
        assert np.array_equal(pa[key], pb[key]), key


def test_run_plots_find_the_fault_windows_in_the_plant_summary(tmp_path):
    from tools.run_plots import _fault_windows
    assert _fault_windows(tmp_path) == []                   # no summary: nothing to shade
    plan = FaultPlan([parse_fault("drop:EncoderFeedback@0.3-0.32", SENT, RECEIVED)])
    (tmp_path / "plant_summary.json").write_text(json.dumps({"faults": plan.summary()}))
    assert _fault_windows(tmp_path) == [("drop:EncoderFeedback@0.3-0.32", 0.3, 0.32)]


def test_lag_sends_on_time_with_a_fresh_tick_and_the_readings_of_d_earlier():
    codec = Codec()
    plan = fault_plan(["lag:ImuFeedback@0.01-0.013+0.002"], codec, CONSUMED, lockstep=True)
    assert plan.faults[0].lag_ticks == 2 and plan.faults[0].spec == "lag:ImuFeedback@0.01-0.013+0.002"
    def imu(k: int):
        return codec.encode("ImuFeedback", {"Tick": k, "GyroX": 0.0, "GyroY": 0.0, "GyroZ": 0.1 * k,
                                            "AccX": 0.0, "AccY": 0.0, "AccZ": 9.81})
    sent = [codec.decode(plan.outgoing(imu(k), k))[1] for k in range(5, 15)]
    assert [v["Tick"] for v in sent] == list(range(5, 15))               # never stale by its stamp
    assert [round(v["GyroZ"], 3) for v in sent] == [0.5, 0.6, 0.7, 0.8, 0.9, 0.8, 0.9, 1.0, 1.3, 1.4]
    assert plan.summary()[0]["frames"] == 3


@pytest.mark.parametrize("spec, says", [
    ("lag:ImuFeedback@1-2", "lag needs its latency"),
    ("drop:ImuFeedback@1-2+0.003", "only lag takes"),
    ("lag:ImuFeedback@1-2+0.0002", "at least one 1 ms tick"),
])
def test_lag_specs_say_what_is_wrong(spec, says):
    with pytest.raises(ValueError, match=says):
        fault_plan([spec], Codec(), CONSUMED, lockstep=True)


def test_freeze_sends_on_time_with_a_fresh_tick_and_the_values_held_from_the_window_start():
    codec = Codec()
    plan = fault_plan(["freeze:ImuFeedback@0.01-0.012"], codec, CONSUMED, lockstep=True)
    def imu(k: int, gz: float):
        return codec.encode("ImuFeedback", {"Tick": k, "GyroX": 0.0, "GyroY": 0.0, "GyroZ": gz,
                                            "AccX": 0.0, "AccY": 0.0, "AccZ": 9.81})
    sent = [codec.decode(plan.outgoing(imu(k, 0.1 * k), k))[1] for k in (9, 10, 11, 12)]
    assert [v["Tick"] for v in sent] == [9, 10, 11, 12]                   # never stale by its stamp
    assert [round(v["GyroZ"], 3) for v in sent] == [0.9, 1.0, 1.0, 1.2]   # held at tick 10's reading
    assert plan.summary()[0]["frames"] == 2
    with pytest.raises(ValueError, match="needs the codec"):
        FaultPlan([parse_fault("freeze:EncoderFeedback@1-2", SENT, RECEIVED)])
