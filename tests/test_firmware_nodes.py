"""The PC104 and Atmega nodes over the embedded bus: the test plays the plant frame by frame.

The nodes run in threads of the test process but talk only through their own bus connections,
so what is tested is the node's I/O, timing and fault handling, not the controller (a tiny
joint-hold controller defined here stands in for HuroSot, whose algorithms have their own tests).
"""
from __future__ import annotations

import threading
import time

import can
import numpy as np
import pytest

from bus.codec import Codec, signal_names
from bus.spec import BusSpec, open_bus
from firmware_py.atmega import AtmegaNode
from firmware_py.controller import Command, Sensors
from firmware_py.pc104 import FROZEN_FRAMES, MODE_RUN, MODE_SAFE, Pc104Node

CODEC = Codec()
POS = signal_names(CODEC, "EncoderFeedback", "Pos")
FSR = signal_names(CODEC, "FsrFeedback", "Fsr")


class HoldController:
    """Joint PD towards zero; enough to see duties depend on the encoder frames."""

    name = "hurosot"

    def update(self, s: Sensors) -> Command:
        return Command(duty=np.clip(-2.0 * s.leg_q, -1, 1), upper_targets=np.full(16, 0.1),
                       telemetry={"ZmpMeasX": 0.001 * (s.tick % 10)}, log={"zmp_meas": np.zeros(2)})

    def safe(self, s: Sensors) -> Command:
        return Command(duty=np.zeros(12), upper_targets=np.full(16, 0.1), enable=False)


class LinearConverter:
    rate_limited_frames = 0

    def update(self, targets: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return 1500.0 + 600.0 * targets, targets


def _feedback(plant: can.BusABC, k: int, q: float, fsr: bool = True, stuck: bool = False) -> None:
    """Feedback k; the FSR and IMU readings wobble as real ones do (noise), unless `stuck`."""
    wobble = 5 if stuck else k % 3
    plant.send(CODEC.encode("SimTick", {"Tick": k, "Mode": 0}))
    plant.send(CODEC.encode("EncoderFeedback", {"Tick": k, **{n: q for n in POS}}))
    if fsr:
        plant.send(CODEC.encode("FsrFeedback", {"Tick": k, **{n: 300 + wobble for n in FSR}}))
    plant.send(CODEC.encode("ImuFeedback", {"Tick": k, "GyroX": 0, "GyroY": 0, "GyroZ": 0.01 * wobble,
                                            "AccX": 0, "AccY": 0, "AccZ": 9.81}))


def _collect(plant: can.BusABC, want: str, tick: int, timeout: float = 2.0) -> dict[str, dict]:
    """Frames decoded until `want` with Tick == tick arrives; returns name -> last values."""
    got: dict[str, dict] = {}
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        f = plant.recv(timeout=0.05)
        if f is None:
            continue
        d = CODEC.decode(f)
        if d is None:
            continue
        got[d[0]] = d[1]
        if d[0] == want and int(d[1]["Tick"]) == tick:
            return got
    raise AssertionError(f"no {want} for tick {tick}; got {sorted(got)}")


def _running(node, bus: can.BusABC, other: can.BusABC, announce: str):
    """A node's lockstep loop in a thread, past its first `announce` frame; stopped and its
    buses closed when the test is over (the fixtures' body)."""
    th = threading.Thread(target=node._run_lockstep, daemon=True)
    th.start()
    _collect(other, announce, 0)
    yield node, other
    node.stop.set("test over")
    th.join(timeout=5)
    bus.shutdown()
    other.shutdown()


@pytest.fixture
def pc104(channel):
    bus = open_bus(BusSpec(channel=channel))
    plant = open_bus(BusSpec(channel=channel))
    node = Pc104Node(bus, HoldController(), feedback_timeout_s=0.02, lost_plant_s=3.0)
    yield from _running(node, bus, plant, "Pc104Status")   # it announces itself before time starts


def test_pc104_answers_every_tick_with_its_tick_and_sends_the_20ms_and_10ms_frames(pc104):
    node, plant = pc104
    seen_targets, seen_status = [], []
    for k in range(41):
        _feedback(plant, k, q=0.2)
        last = "UpperBodyTarget" if k % 20 == 0 else "Pc104Status" if k % 10 == 5 else "DcMotorCmd"
        got = _collect(plant, last, k)           # the frame the node sends last in this tick
        cmd = got["DcMotorCmd"]
        assert cmd["Enable"] == 1
        assert cmd["DutyLHipYaw"] == pytest.approx(-0.4, abs=1e-3)
        if "UpperBodyTarget" in got:
            seen_targets.append(int(got["UpperBodyTarget"]["Tick"]))
        if "Pc104Status" in got:
            seen_status.append(int(got["Pc104Status"]["Tick"]))
    assert seen_targets == [0, 20, 40]
    assert [t for t in seen_status if t > 0] == [5, 15, 25, 35]
    assert node.deadline_misses == 0


def test_pc104_goes_safe_on_stale_fsr_and_recovers(pc104):
    node, plant = pc104
    for k in range(5):
        _feedback(plant, k, q=0.0)
        _collect(plant, "DcMotorCmd", k)
    modes = []
    for k in range(5, 15):                     # FSR board silent: ticks time out until it is gone
        _feedback(plant, k, q=0.0, fsr=False)
        modes.append(_collect(plant, "DcMotorCmd", k)["DcMotorCmd"]["Enable"])
    assert modes[:4] == [1, 1, 1, 1] and modes[-1] == 0       # SAFE after 5 stale periods
    # 4 ticks waited for it; from the 5th it is not waited for again until it sends again
    assert node.node_mode == MODE_SAFE and node.feedback_timeouts == node.deadline_misses == 4
    for k in range(15, 26):
        _feedback(plant, k, q=0.0)
        got = _collect(plant, "Pc104Status" if k % 10 == 5 else "DcMotorCmd", k)
    assert got["DcMotorCmd"]["Enable"] == 1 and node.node_mode == MODE_RUN
    assert got["Pc104Status"]["StaleFsr"] == 0


def test_pc104_takes_a_board_stuck_on_one_reading_for_stale(pc104):
    """Frames on time with fresh Ticks but the same FSR and IMU readings: stale after FROZEN_FRAMES
    repeats plus the stale periods; fresh readings end it at once."""
    node, plant = pc104
    modes = []
    for k in range(FROZEN_FRAMES + 10):
        _feedback(plant, k, q=0.0, stuck=True)
        modes.append(_collect(plant, "DcMotorCmd", k)["DcMotorCmd"]["Enable"])
    first_safe = modes.index(0)
    assert FROZEN_FRAMES + 4 <= first_safe <= FROZEN_FRAMES + 6 and node.node_mode == MODE_SAFE
    assert node.deadline_misses == 0                      # the frames came: nothing timed out
    k = FROZEN_FRAMES + 10
    _feedback(plant, k, q=0.0)
    assert _collect(plant, "DcMotorCmd", k)["DcMotorCmd"]["Enable"] == 1 and node.node_mode == MODE_RUN
    s = node.summary()
    assert s["frozen_frames"]["FsrFeedback"] == s["frozen_frames"]["ImuFeedback"] == len(modes) - FROZEN_FRAMES
    assert s["stale_ticks"]["FsrFeedback"] == len(modes) - first_safe


class FsrFreeController(HoldController):
    """A controller that rides through stale FSRs (as HuroSot does, holding its compensation)."""

    runs_without = frozenset({"FsrFeedback"})

    def __init__(self) -> None:
        self.stale_seen: list[tuple[str, ...]] = []

    def update(self, s: Sensors) -> Command:
        self.stale_seen.append(s.stale)
        return super().update(s)


def test_pc104_stays_in_run_when_only_a_kind_its_controller_runs_without_is_stale(channel):
    bus, plant = open_bus(BusSpec(channel=channel)), open_bus(BusSpec(channel=channel))
    ctl = FsrFreeController()
    node = Pc104Node(bus, ctl, feedback_timeout_s=0.02, lost_plant_s=3.0)
    for node, plant in _running(node, bus, plant, "Pc104Status"):
        for k in range(5):
            _feedback(plant, k, q=0.0)
            _collect(plant, "DcMotorCmd", k)
        for k in range(5, 16):                # FSR board silent
            _feedback(plant, k, q=0.0, fsr=False)
            got = _collect(plant, "Pc104Status" if k % 10 == 5 else "DcMotorCmd", k)
            assert got["DcMotorCmd"]["Enable"] == 1
        assert got["Pc104Status"]["StaleFsr"] == 1 and got["Pc104Status"]["Mode"] == MODE_RUN
        assert node.node_mode == MODE_RUN and ctl.stale_seen[-1] == ("FsrFeedback",)
        k = 16
        _feedback(plant, k, q=0.2, fsr=False)          # the legs still answer the encoders
        assert _collect(plant, "DcMotorCmd", k)["DcMotorCmd"]["DutyLHipYaw"] == pytest.approx(-0.4, abs=1e-3)


def test_pc104_does_not_time_out_on_feedback_queued_while_it_was_descheduled(pc104):
    """A stall of the node's own process (a busy or stalled host) longer than the feedback
    timeout, between two feedback frames that are both already queued, must not count as lost
    feedback: answering from the last values would make lockstep runs differ from run to run."""
    node, plant = pc104
    for k in range(3):
        _feedback(plant, k, q=0.1)
        _collect(plant, "DcMotorCmd", k)
    real_recv = node.bus.recv
    stalled = []

    def recv(timeout=None):
        frame = real_recv(timeout)
        if frame is not None and not stalled and CODEC.decode(frame)[0] == "EncoderFeedback":
            stalled.append(True)
            time.sleep(3 * node.feedback_timeout_s)   # descheduled with the rest queued
        return frame

    node.bus.recv = recv
    _feedback(plant, 3, q=0.3)
    cmd = _collect(plant, "DcMotorCmd", 3)["DcMotorCmd"]
    assert stalled and node.feedback_timeouts == 0
    assert cmd["DutyLHipYaw"] == pytest.approx(-0.6, abs=1e-3)    # from this tick's encoders


def test_pc104_counts_malformed_and_unknown_frames_and_keeps_answering(pc104):
    node, plant = pc104
    plant.send(can.Message(arbitration_id=0x7AB, data=b"\x01\x02", is_extended_id=False))      # unknown
    plant.send(can.Message(arbitration_id=0x30, data=b"\x00" * 8, is_fd=True, is_extended_id=False))  # short
    for k in range(16):
        _feedback(plant, k, q=0.1)
        got = _collect(plant, "Pc104Status" if k % 10 == 5 else "DcMotorCmd", k)
    assert got["Pc104Status"]["Unknown"] == 1
    assert got["Pc104Status"]["Malformed"] == 1
    assert node.codec.unknown == 1 and node.codec.malformed == 1


@pytest.fixture
def atmega(channel):
    bus = open_bus(BusSpec(channel=channel))
    other = open_bus(BusSpec(channel=channel))     # the PC104 and the plant, as the test plays them
    node = AtmegaNode(bus, LinearConverter(), lost_pc104_s=3.0)
    yield from _running(node, bus, other, "AtmegaStatus")  # INIT announcements before time starts


def test_atmega_answers_each_target_with_pulses_of_the_same_tick(atmega):
    _node, pc = atmega
    names = signal_names(CODEC, "UpperBodyTarget", "Target")
    for i, k in enumerate((0, 20, 40)):
        pc.send(CODEC.encode("UpperBodyTarget", {"Tick": k, **{n: 0.1 * i for n in names}}))
        pulse = _collect(pc, "ServoPulse", k)["ServoPulse"]
        assert pulse["PulseWaistPitch"] == pytest.approx(1500 + 60 * i, abs=1)


def test_atmega_stops_its_init_status_once_time_has_started(atmega):
    _node, plant = atmega
    plant.send(CODEC.encode("SimTick", {"Tick": 0, "Mode": 0}))
    time.sleep(0.05)                                  # an announcement may be in flight
    while plant.recv(timeout=0) is not None:
        pass
    deadline, statuses = time.monotonic() + 0.35, 0   # > 3 announcement periods of 100 ms
    while time.monotonic() < deadline:
        frame = plant.recv(timeout=0.05)
        if frame is not None and frame.arbitration_id == CODEC.message("AtmegaStatus").frame_id:
            statuses += 1
    assert statuses == 0


def test_acceptance_filters_pass_what_the_dbc_sends_a_node_and_nothing_else(channel: str) -> None:
    from firmware_py.node_runtime import acceptance_filters
    codec = Codec()

    def passed(node: str) -> set[str]:
        bus = open_bus(BusSpec(channel=channel), can_filters=acceptance_filters(codec, node))
        try:
            return {m.name for m in codec.db.messages
                    if bus._matches_filters(can.Message(arbitration_id=m.frame_id, is_extended_id=False))}
        finally:
            bus.shutdown()
    atmega, pc104 = passed("ATMEGA"), passed("PC104")
    assert {"UpperBodyTarget", "SimTick"} <= atmega
    assert not atmega & {"EncoderFeedback", "FsrFeedback", "ImuFeedback", "DcMotorCmd", "ServoPulse"}
    assert {"SimTick", "EncoderFeedback", "FsrFeedback", "ImuFeedback"} <= pc104
    assert not pc104 & {"SimGroundTruth", "ServoPulse", "DcMotorCmd"}   # no firmware sees ground truth
