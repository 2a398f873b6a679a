"""The plant node over the embedded bus, in its own process (`hurohil plant`), against a test that
plays the firmware: a joint PD on the legs sent as DcMotorCmd frames and centred servo pulses.

Plus unit tests of plant.rate_monitor (no bus, no physics).
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import can
import numpy as np
import pytest

import hsrv_description
from bus.codec import Codec
from bus.spec import BusSpec, open_bus
from plant.node import FSR_PADS, LEG_JOINTS, STATUS_EVERY, STATUS_PHASE, UPPER_JOINTS
from plant.rate_monitor import (DC_TRIP_PERIODS, SERVO_PERIOD_TICKS, SERVO_TRIP_PERIODS, RateMonitor,
                                dc_monitor, servo_monitor)

REPO = Path(__file__).resolve().parents[1]
HARDWARE = os.environ.get("HUROHIL_TEST_PLANT_HARDWARE", "plant.hardware:PlantHardware")
HW = hsrv_description.load_hardware()
Q_STAND = np.array([HW["standing_pose"]["joints"][j] for j in LEG_JOINTS])
KP, KD = 12.0, 0.06          # duty per rad, duty per rad/s: stiff enough to stand, damped by back-EMF


# --- rate monitor units ----------------------------------------------------------------------

def feed(mon: RateMonitor, ticks: range, send: Callable[[int], bool]) -> list[bool]:
    """Lockstep-style drive: at iteration k offer stamp k-1 when send(k-1); return tripped per k."""
    out = []
    for k in ticks:
        if k >= 1 and mon.is_due(k) and send(k - 1):
            mon.offer(k - 1, k)
        mon.end_of_period(k)
        mon.take_transition()
        out.append(mon.tripped)
    return out


def test_dc_watchdog_trips_after_documented_missing_periods_and_recovers() -> None:
    mon = dc_monitor(lockstep=True)
    mon.arm()
    stop, resume = 100, 150
    tripped = feed(mon, range(0, 200), lambda s: not (stop <= s < resume))
    first = tripped.index(True)
    assert first == stop + DC_TRIP_PERIODS           # stamps stop..stop+2 missing -> trip at stop+3
    assert not any(tripped[:first])
    assert tripped[resume] is True and tripped[resume + 1] is False   # stamp `resume` arrives at resume+1
    assert mon.counters.missing == resume - stop and mon.counters.trips == 1
    assert mon.counters.recoveries == 1


def test_servo_watchdog_counts_20ms_periods() -> None:
    mon = servo_monitor(lockstep=True)
    mon.arm()
    stop = 200
    tripped = feed(mon, range(0, 400), lambda s: s < stop)
    first = tripped.index(True)
    # stamps 200, 220, 240 missing (due at iterations 201, 221, 241) -> trips at 241
    assert first == stop + (SERVO_TRIP_PERIODS - 1) * SERVO_PERIOD_TICKS + 1
    assert mon.trip_time_ticks == 60


def test_rate_monitor_classifies_duplicated_late_and_future_stamps() -> None:
    mon = dc_monitor(lockstep=True)
    assert mon.offer(4, 5)
    assert not mon.offer(4, 5) and mon.counters.duplicated == 1
    assert not mon.offer(3, 5) and mon.counters.late == 1          # older than the last accepted
    assert not mon.offer(9, 5) and mon.counters.bad_stamp == 1     # feedback 9 not published yet
    assert mon.offer(5, 8) and mon.counters.late == 2              # newer but after its deadline: applied, late
    rt = dc_monitor(lockstep=False)
    assert rt.offer(3, 5) and rt.counters.late == 0                # one tick of phase slack in real time
    assert rt.offer(4, 7) and rt.counters.late == 1


def test_real_time_missing_means_no_new_frame_in_the_period() -> None:
    mon = dc_monitor(lockstep=False)
    mon.offer(0, 1)
    mon.end_of_period(1)
    mon.end_of_period(2)                                           # nothing new during period 1
    assert mon.counters.missing == 1
    mon.offer(1, 3)
    mon.end_of_period(3)
    assert mon.counters.missing == 1


def test_misses_right_after_a_plant_overrun_are_counted_apart() -> None:
    mon = dc_monitor(lockstep=False)
    mon.offer(0, 1)
    mon.end_of_period(1)
    mon.end_of_period(2)                     # the firmware's own miss: the plant was on time
    mon.plant_late = True
    mon.end_of_period(3)                     # the plant overran: missing, and counted apart
    assert mon.offer(1, 4) and mon.counters.late == 1 and mon.counters.after_plant_overrun == 2
    mon.plant_late = False
    mon.end_of_period(4)                     # the late frame fills period 4
    mon.end_of_period(5)                     # the firmware's own miss again
    assert mon.counters.missing == 3 and mon.counters.after_plant_overrun == 2


def test_unarmed_monitor_counts_nothing() -> None:
    mon = dc_monitor(lockstep=True)
    for k in range(10):
        mon.end_of_period(k)
    assert mon.counters.missing == 0 and not mon.tripped


def test_log_rows_keep_their_values_the_hardware_hands_out_fresh_arrays() -> None:
    # GroundTruthLog keeps each tick's arrays by reference until it stacks a chunk: the hardware
    # must not hand out views of buffers it reuses, and the log must give back what went in
    from plant.hardware import PlantConfig, PlantHardware
    from plant.node import GroundTruthLog
    hw = PlantHardware(PlantConfig(seed=0))
    try:
        log, kept = GroundTruthLog(), []
        for k in range(GroundTruthLog.CHUNK + 7):
            gt = hw.ground_truth()
            gyro, acc = hw.read_imu()
            row = (k, k * hw.DT, gt.zmp_xy, gt.yaw_moment, gt.grf, gt.base_pos, gt.base_rpy,
                   np.asarray(gt.base_vel).reshape(-1)[:3], bool(gt.fell), gt.fsr_force_true, gt.leg_q,
                   gt.upper_q, hw.read_encoders(), hw.read_fsr_adc(), gyro, acc, np.zeros(12), True, 0,
                   np.full(16, 1500.0), 0, 0.0, (0.0, 0.0, 0.0))
            log.append(row)
            kept.append([np.array(v, dtype=float, copy=True) for v in row])
            hw.set_dc_duty(np.full(12, 0.05 * np.sin(k / 50)))
            hw.step()
        got = log.arrays()
    finally:
        hw.close()
    for i, name in enumerate(GroundTruthLog.FIELDS):
        want = np.array([r[i] for r in kept])
        assert np.allclose(got[name].astype(float), want.reshape(got[name].shape), atol=1e-4, equal_nan=True), name
    assert np.ptp(got["leg_q"][:, 2]) > 0 and np.ptp(got["fsr_adc"].astype(float)) > 0   # the values moved


def test_fast_frame_writer_is_byte_for_byte_cantools() -> None:
    from plant.node import _Writer
    codec = Codec()
    rng = np.random.default_rng(5)
    for name in ("SimTick", "EncoderFeedback", "FsrFeedback", "ImuFeedback", "PlantStatus", "SimGroundTruth"):
        m = codec.message(name)
        names = [s.name for s in m.signals if s.name != "Tick"]
        w = _Writer(codec, name, names)
        assert w.fast, name
        for _ in range(50):
            v = np.array([rng.uniform(s.minimum, s.maximum) for s in m.signals if s.name != "Tick"])
            v = np.round((v - w.offset) / w.scale) * w.scale + w.offset
            tick = int(rng.integers(0, 2**32))
            ref = codec.encode(name, {"Tick": tick, **dict(zip(names, v.tolist()))})
            assert bytes(w.encode(tick, v).data) == bytes(ref.data), name
    # out of range saturates instead of raising; NaN reads the minimum
    w = _Writer(codec, "FsrFeedback", [f"Fsr{p}" for p in FSR_PADS])
    got = codec.decode(w.encode(1, np.array([-5, 2000, np.nan, 1, 2, 3, 4, 5])))
    assert got is not None and [got[1][f"Fsr{p}"] for p in FSR_PADS[:3]] == [0, 1023, 0]


# --- the firmware player -----------------------------------------------------------------------

FEEDBACK = ("EncoderFeedback", "FsrFeedback", "ImuFeedback")


@dataclass
class Player:
    """Plays PC104 and ATMEGA on the bus: answers complete feedback k with DcMotorCmd(k) (joint PD
    towards the standing pose) and, when k % 20 == 0, ServoPulse(k) at each servo's centre.

    `dc_on(k)` / `servo_on(k)` say whether to answer tick k; `inject(player, k)` may send more.
    """

    channel: str
    dc_on: Callable[[int], bool] = lambda k: True
    servo_on: Callable[[int], bool] = lambda k: True
    inject: Callable[["Player", int], None] | None = None
    codec: Codec = field(default_factory=Codec)
    feedback: dict[str, dict[int, dict[str, float]]] = field(default_factory=lambda: {n: {} for n in FEEDBACK})
    raw: dict[str, dict[int, bytes]] = field(default_factory=dict)
    status: list[dict[str, float]] = field(default_factory=list)
    truth: dict[int, dict[str, float]] = field(default_factory=dict)
    answered: list[int] = field(default_factory=list)
    stopping: bool = False
    newest_only: bool = False          # real time: answer only the newest complete tick
    pause_wall_s: tuple[float, float] | None = None   # send nothing in this wall window (s after the first frame)

    def __post_init__(self) -> None:
        self.bus = open_bus(BusSpec(channel=self.channel))
        self._last_q: np.ndarray | None = None
        self._last = -1
        self._names = {n: [s.name for s in self.codec.message(n).signals] for n in FEEDBACK}

    def close(self) -> None:
        self.bus.shutdown()

    def _take(self, frame: can.Message) -> None:
        d = self.codec.decode(frame)
        if d is None:
            return
        name, v = d
        k = int(v["Tick"])
        if name in FEEDBACK or name == "SimGroundTruth":
            self.raw.setdefault(name, {})[k] = bytes(frame.data)
        if name in FEEDBACK:
            self.feedback[name][k] = v
        elif name == "PlantStatus":
            self.status.append(v)
        elif name == "SimGroundTruth":
            self.truth[k] = v
        elif name == "SimTick" and int(v["Mode"]) == 2:   # the plant's last frame
            self.stopping = True

    def _answer(self, k: int) -> None:
        enc = self.feedback["EncoderFeedback"][k]
        q = np.array([enc[f"Pos{j}"] for j in LEG_JOINTS])
        qd = np.zeros(12) if self._last_q is None else (q - self._last_q) / 1e-3
        self._last_q = q
        duty = np.clip(KP * (Q_STAND - q) - KD * qd, -1.0, 1.0)
        if self.dc_on(k):
            self.bus.send(self.codec.encode("DcMotorCmd", {"Tick": k, "Enable": 1,
                                                           **{f"Duty{j}": float(u) for j, u in zip(LEG_JOINTS, duty)}}))
        if k % 20 == 0 and self.servo_on(k):
            self.bus.send(self.codec.encode("ServoPulse", {"Tick": k, **{
                f"Pulse{j}": float(HW["rc_servos"][j]["pulse_centre_us"]) for j in UPPER_JOINTS}}))
        if self.inject is not None:
            self.inject(self, k)
        self.answered.append(k)

    def run(self, proc: subprocess.Popen, wall_timeout_s: float = 120.0) -> None:
        """Play until the plant says it is stopping (or exits); fail on the wall timeout."""
        deadline = time.monotonic() + wall_timeout_s
        while not self.stopping:
            if time.monotonic() > deadline:
                proc.kill()
                pytest.fail(f"plant did not finish within {wall_timeout_s} s wall")
            frame = self.bus.recv(0.05)
            if frame is None:
                if proc.poll() is not None:
                    break
                continue
            self._take(frame)
            while (frame := self.bus.recv(0.0)) is not None:
                self._take(frame)
            complete = sorted(k for k in self.feedback["ImuFeedback"]
                              if k > self._last and all(k in self.feedback[n] for n in FEEDBACK))
            if self.newest_only:
                complete = complete[-1:]
            t = time.monotonic()
            t0 = self._t0 = getattr(self, "_t0", None) or t
            if self.pause_wall_s is not None and self.pause_wall_s[0] <= t - t0 < self.pause_wall_s[1]:
                complete = []
                self.paused_ticks = getattr(self, "paused_ticks", [])
                self.paused_ticks.append(max(self.feedback["ImuFeedback"], default=-1))
            for k in complete:                      # every tick in order, as a lockstep PC104 does
                self._last = k
                self._answer(k)


def start_plant(channel: str, tmp: Path, *args: str) -> subprocess.Popen:
    cmd = [sys.executable, "-m", "plant", "-c", channel, "--hardware", HARDWARE,
           "--log", str(tmp / "log.npz"), "--summary-json", str(tmp / "summary.json"), *args]
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(REPO), os.environ.get("PYTHONPATH", "")])}
    return subprocess.Popen(cmd, cwd=REPO, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


@dataclass
class Run:
    player: Player
    summary: dict
    log: dict[str, np.ndarray]
    stdout: str
    stderr: str


def play(channel: str, tmp: Path, *args: str, wall_timeout_s: float = 120.0, **player_kw) -> Run:
    """Start `hurohil plant` with args, play the firmware until it stops, return what happened."""
    tmp.mkdir(parents=True, exist_ok=True)
    if HARDWARE.startswith("plant.hardware:"):
        pytest.importorskip("plant.hardware", reason="plant/hardware.py not written yet")
    player = Player(channel, **player_kw)
    try:
        proc = start_plant(channel, tmp, *args)
        player.run(proc, wall_timeout_s)
        out, err = proc.communicate(timeout=60)
    finally:
        player.close()
    assert proc.returncode == 0, f"plant exited {proc.returncode}:\n{err[-3000:]}"
    summary = json.loads((tmp / "summary.json").read_text())
    with np.load(tmp / "log.npz") as z:
        log = {k: z[k] for k in z.files}
    return Run(player, summary, log, out, err)


# --- acceptance: standing ------------------------------------------------------------------------

def _feet_frame_pads(leg_q: np.ndarray) -> np.ndarray:
    """(8, 2) pad positions in the feet frame (interfaces.md 2) from forward kinematics of the URDF."""
    import pinocchio as pin
    model = pin.buildModelFromUrdf(str(hsrv_description.urdf_path()))
    data = model.createData()
    q = pin.neutral(model)
    for j, v in zip(LEG_JOINTS, leg_q):
        jid = model.getJointId(j)
        q[model.joints[jid].idx_q] = v
    pin.framesForwardKinematics(model, data, q)
    feet = {f: data.oMf[model.getFrameId(f)] for f in ("l_foot", "r_foot")}
    mid = 0.5 * (feet["l_foot"].translation + feet["r_foot"].translation)
    x = feet["l_foot"].rotation[:, 0] + feet["r_foot"].rotation[:, 0]
    z = feet["l_foot"].rotation[:, 2] + feet["r_foot"].rotation[:, 2]
    z /= np.linalg.norm(z)
    x -= z * (x @ z)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    out = []
    for pad in FSR_PADS:
        spec = HW["fsr"]["pads"][pad]
        p = feet[spec["foot_link"]].act(np.array([spec["x_m"], spec["y_m"], 0.0]))
        out.append([(p - mid) @ x, (p - mid) @ y])
    return np.array(out)


@pytest.mark.slow
def test_robot_stands_5s_fsr_sum_and_zmp_match_ground_truth(channel: str, tmp_path: Path) -> None:
    from plant.fsr import nominal_counts_to_force
    run = play(channel, tmp_path, "--duration", "5", "--seed", "3")
    s = run.summary
    assert s["ticks"] == 5000 and not s["fell"]
    assert s["dc"]["missing"] == 0 and s["lockstep"]["timeouts"] == {"pc104": 0, "atmega": 0}
    fsr = run.player.feedback["FsrFeedback"]
    ticks = np.array(sorted(t for t in run.player.truth if t >= 500 and t in fsr))   # after 0.5 s settling
    counts = np.array([[fsr[int(t)][f"Fsr{p}"] for p in FSR_PADS] for t in ticks])
    force = nominal_counts_to_force(counts, HW["fsr"])                     # (n, 8) N, nominal chain
    mg = HW["robot"]["total_mass_kg"] * 9.81
    calib = mg / force[ticks < 1000].sum(axis=1).mean()                    # once, over 0.5-1.0 s
    total = calib * force.sum(axis=1)
    assert np.all(np.abs(total - mg) <= 0.05 * mg), f"FSR sum {total.min():.2f}..{total.max():.2f} N vs m g {mg:.2f} N"
    pads = _feet_frame_pads(np.array([run.player.feedback["EncoderFeedback"][int(ticks[0])][f"Pos{j}"]
                                      for j in LEG_JOINTS]))
    zmp = (force @ pads) / force.sum(axis=1, keepdims=True)
    true = np.array([[run.player.truth[int(t)]["TrueZmpX"], run.player.truth[int(t)]["TrueZmpY"]] for t in ticks])
    rms = float(np.sqrt(np.mean(np.sum((zmp - true) ** 2, axis=1))))
    assert rms < 0.003, f"ZMP from FSRs vs ground truth: {rms * 1e3:.2f} mm RMS"
    # the ground-truth log agrees with the frames and covers every tick
    assert len(run.log["tick"]) == 5000 and np.array_equal(run.log["tick"], np.arange(5000))
    np.testing.assert_allclose(run.log["zmp_xy"][ticks], true, atol=1.5e-4)


# --- acceptance: watchdogs ---------------------------------------------------------------------

DC_STOP, DC_RESUME = 200, 400          # ticks the player stops / resumes DcMotorCmd
SV_STOP, SV_RESUME = 600, 800          # ticks the player stops / resumes ServoPulse


@pytest.fixture(scope="module")
def watchdog_run(tmp_path_factory: pytest.TempPathFactory) -> Run:
    import uuid
    channel = f"wd-{os.getpid()}-{uuid.uuid4().hex[:6]}"
    return play(channel, tmp_path_factory.mktemp("wd"), "--duration", "1.0", "--lockstep-timeout", "0.3",
                dc_on=lambda k: not (DC_STOP <= k < DC_RESUME),
                servo_on=lambda k: not (SV_STOP <= k < SV_RESUME))


def _status_tick_from(tick: int) -> int:
    """The first PlantStatus tick at or after `tick` (status goes out after the watchdog update)."""
    return tick + (STATUS_PHASE - tick) % STATUS_EVERY


def _first(mask: np.ndarray, after: int) -> int:
    idx = np.flatnonzero(mask[after:])
    return int(idx[0]) + after if len(idx) else -1


@pytest.mark.slow
def test_dc_watchdog_trips_in_3ms_reports_it_and_recovers(watchdog_run: Run) -> None:
    run, log = watchdog_run, watchdog_run.log
    tick = log["tick"]
    assert run.summary["ticks"] == 1000                                   # the plant kept running
    trip = _first(log["dc_safe"] == 1, 0)                                  # 1 = TRIPPED_BRAKE
    assert trip == DC_STOP + DC_TRIP_PERIODS, f"DC watchdog tripped at tick {trip}"
    recovered = _first(log["dc_safe"] == 0, trip)
    assert DC_RESUME < recovered < DC_RESUME + 100                         # back once commands return
    st = [v for v in run.player.status if v["Mode"] != 2]
    said = [int(v["Tick"]) for v in st if int(v["DcWatchdog"]) == 1]
    assert said and min(said) == _status_tick_from(trip)                   # the first PlantStatus after the trip
    assert int(st[-1]["DcWatchdog"]) == 0 and st[-1]["DcMissing"] >= DC_RESUME - DC_STOP - 5
    assert run.summary["dc"]["trips"] == 1 and run.summary["dc"]["recoveries"] == 1
    assert run.summary["lockstep"]["timeouts"]["pc104"] == 1               # one timeout, then absent
    assert np.all(np.diff(tick) == 1)


@pytest.mark.slow
def test_servo_watchdog_trips_in_60ms_reports_it_and_recovers(watchdog_run: Run) -> None:
    run, log = watchdog_run, watchdog_run.log
    trip = _first(log["servo_safe"] == 1, SV_STOP)                         # 1 = TRIPPED_HOLD
    # stamps 600, 620, 640 missing (due at 601, 621, 641) -> trip at 641
    assert trip == SV_STOP + (SERVO_TRIP_PERIODS - 1) * SERVO_PERIOD_TICKS + 1
    recovered = _first(log["servo_safe"] == 0, trip)
    assert SV_RESUME < recovered <= SV_RESUME + 41
    said = [int(v["Tick"]) for v in run.player.status if int(v["ServoWatchdog"]) == 1]
    assert said and min(said) == _status_tick_from(trip)
    assert run.summary["servo"]["trips"] == 1 and run.summary["servo"]["recoveries"] == 1
    assert not run.summary["fell"]


# --- acceptance: malformed frames ----------------------------------------------------------------

def _bad_frames(codec: Codec) -> tuple[list[can.Message], list[can.Message]]:
    """(malformed, unknown) frames: wrong length, out-of-range values, a future stamp; unknown IDs."""
    dc = codec.message("DcMotorCmd")
    sp = codec.message("ServoPulse")
    ok_dc = {"Tick": 0, "Enable": 1, **{f"Duty{j}": 0.0 for j in LEG_JOINTS}}
    ok_sp = {"Tick": 0, **{f"Pulse{j}": 1500 for j in UPPER_JOINTS}}

    def frame(m, data: bytes) -> can.Message:
        return can.Message(arbitration_id=m.frame_id, is_extended_id=False, is_fd=True, bitrate_switch=True,
                           data=data, dlc=len(data))
    malformed = [
        frame(dc, bytes(8)),                                              # wrong length
        frame(sp, bytes(20)),                                             # wrong length (FD size 20)
        frame(dc, dc.encode({**ok_dc, "DutyLKneePitch": 2.5}, strict=False)),   # duty 2.5 > 1
        frame(sp, sp.encode({**ok_sp, "PulseNeckYaw": 3000}, strict=False)),    # 3000 us > 2500
    ]
    unknown = [can.Message(arbitration_id=0x7AB, is_fd=True, data=bytes(8), is_extended_id=False),
               can.Message(arbitration_id=0x123456, is_extended_id=True, data=bytes(4))]
    return malformed, unknown


@pytest.mark.slow
def test_malformed_and_unknown_frames_are_counted_and_ignored(channel: str, tmp_path: Path) -> None:
    codec = Codec()
    malformed, unknown = _bad_frames(codec)
    sent = {"future": 0}

    def inject(player: Player, k: int) -> None:
        if k == 100:
            for f in malformed + unknown:
                player.bus.send(f)
        if k == 150:                                                       # stamp of a tick not yet published
            player.bus.send(codec.encode("DcMotorCmd", {"Tick": k + 50, "Enable": 1,
                                                        **{f"Duty{j}": 0.9 for j in LEG_JOINTS}}))
            sent["future"] += 1
    run = play(channel, tmp_path, "--duration", "0.3", inject=inject)
    final = run.player.status[-1]
    assert int(final["Malformed"]) == len(malformed) + sent["future"]
    assert int(final["Unknown"]) == len(unknown)
    assert run.summary["codec_errors"]["wrong_length"] == 2 and run.summary["codec_errors"]["out_of_range"] == 2
    # ignored: every applied duty is the PD's (|duty| <= 1, never the injected 2.5 or 0.9 everywhere)
    assert np.all(np.abs(run.log["dc_duty"]) <= 1.0)
    assert not np.any(np.all(np.isclose(run.log["dc_duty"], 0.9, atol=1e-3), axis=1))
    assert run.summary["dc"]["missing"] == 0 and run.summary["ticks"] == 300


# --- acceptance: determinism ---------------------------------------------------------------------

@pytest.mark.slow
def test_lockstep_same_seed_same_feedback_frames_tick_for_tick(tmp_path: Path) -> None:
    import uuid
    runs = [play(f"det{i}-{uuid.uuid4().hex[:6]}", tmp_path / f"r{i}", "--duration", "0.4", "--seed", str(seed))
            for i, seed in enumerate((7, 7, 8))]
    a, b, c = (r.player.raw for r in runs)
    for name in (*FEEDBACK, "SimGroundTruth"):
        assert a[name].keys() == b[name].keys() and len(a[name]) >= 40
        diff = [k for k in a[name] if a[name][k] != b[name][k]]
        assert not diff, f"{name} differs at ticks {diff[:5]}"
    # and the comparison can fail: another seed gives other sensor noise
    assert any(a["FsrFeedback"][k] != c["FsrFeedback"].get(k) for k in a["FsrFeedback"])


# --- acceptance: a firmware that disappears --------------------------------------------------------

@pytest.mark.slow
def test_vanished_firmware_costs_one_timeout_not_a_hang(channel: str, tmp_path: Path) -> None:
    timeout = 0.3
    t0 = time.monotonic()
    run = play(channel, tmp_path, "--duration", "1.0", "--lockstep-timeout", str(timeout),
               "--dc-safe", "coast", "--servo-safe", "limp",
               dc_on=lambda k: k < 100, servo_on=lambda k: k < 100)
    wall = time.monotonic() - t0
    s = run.summary
    assert s["ticks"] == 1000
    assert s["lockstep"]["timeouts"] == {"pc104": 1, "atmega": 1}         # both in the same wait
    assert sorted(s["lockstep"]["absent"]) == ["atmega", "pc104"]
    # 900 ticks without firmware cost one timeout, not 900 x 0.3 s = 270 s
    assert s["wall_time_s"] < timeout + 20 and wall < 60
    # the optional safe states: motors coast, servos limp
    assert s["dc"]["watchdog"] == "TRIPPED_COAST" and s["servo"]["watchdog"] == "TRIPPED_LIMP"
    assert int(run.player.status[-1]["DcWatchdog"]) == 2 and int(run.player.status[-1]["ServoWatchdog"]) == 2
    assert run.log["dc_safe"][100 + DC_TRIP_PERIODS] == 2 and run.log["dc_safe"][100 + DC_TRIP_PERIODS - 1] == 0


def test_real_time_servo_windows_tolerate_the_chains_jitter_but_trip_when_pulses_stop() -> None:
    # pulses stamped 20 m (m < 20) arrive 1-3 ticks later (PC104 -> Atmega chain jitter): none is
    # missing; then they stop: the 3rd empty window trips the watchdog 60-70 ms after the last one
    mon = servo_monitor(lockstep=False)
    rng = np.random.default_rng(3)
    arrivals = {20 * m + int(rng.integers(1, 4)): 20 * m for m in range(20)}
    trip_at, missing_while_sent = None, None
    for k in range(1, 600):
        if k in arrivals:
            assert mon.offer(arrivals[k], k)
        mon.end_of_period(k)
        if k == max(arrivals):
            missing_while_sent = mon.counters.missing
        if mon.take_transition() == "tripped":
            trip_at = k
    assert missing_while_sent == 0 and mon.counters.late == 0
    assert trip_at is not None and 60 <= trip_at - max(arrivals) <= 70


# --- real time -------------------------------------------------------------------------------------

@pytest.mark.slow
def test_real_time_paces_on_the_wall_clock_and_trips_and_recovers_the_watchdog(channel: str,
                                                                                tmp_path: Path) -> None:
    # the player goes silent for 150 ms of wall time; it answers only the newest feedback, as a
    # firmware on its own timer does (the machine is shared, so no exact tick is asserted here;
    # the exact trip times are the lockstep tests' job)
    run = play(channel, tmp_path, "--mode", "realtime", "--duration", "1.0", "--idle-poll", newest_only=True,
               pause_wall_s=(0.3, 0.45))
    left = subprocess.run(["pgrep", "-f", "tools.idle_poll"], capture_output=True, text=True).stdout.split()
    assert left == []                                       # the plant's idle pollers ended with it
    s = run.summary
    assert s["mode"] == "realtime" and s["ticks"] == 1000
    assert s["wall_time_s"] >= 0.99                        # paced by the wall clock, not faster
    rt = s["realtime"]
    assert rt["periods"] + rt["missed"] >= 1000 and rt["lateness_p99_us"] >= rt["lateness_p50_us"] >= 0
    assert s["dc"]["trips"] >= 1 and s["dc"]["recoveries"] >= 1
    tick, safe = run.log["tick"], run.log["dc_safe"]
    assert np.array_equal(tick, np.arange(STATUS_PHASE, 1000, 10))   # one log row per 10 ticks in real time
    # a stretch of >= 100 ms tripped (150 ms silence minus trip time and slack), then recovered
    runs = np.diff(np.flatnonzero(np.diff(np.concatenate([[0], (safe == 1).astype(int), [0]]))))[::2]
    assert runs.max() >= 10, f"longest tripped stretch {runs.max() * 10} ms"
    assert np.any(safe[np.argmax(safe == 1):] == 0)       # recovered once commands came back


# --- start-up and stopping -------------------------------------------------------------------------

@pytest.mark.slow
def test_firmware_that_joins_after_the_plant_is_picked_up_by_the_tick_0_reannouncement(
        channel: str, tmp_path: Path) -> None:
    codec = Codec()
    watcher = open_bus(BusSpec(channel=channel))
    proc = start_plant(channel, tmp_path, "--duration", "0.2")
    try:                                                # wait until the plant has announced tick 0
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            frame = watcher.recv(0.1)
            if frame is not None and frame.arbitration_id == codec.message("SimTick").frame_id:
                break
        else:
            pytest.fail("the plant never sent SimTick(0)")
    finally:
        watcher.shutdown()
    time.sleep(0.3)
    player = Player(channel)                            # opens its bus after tick 0 went out
    try:
        player.run(proc, 60)
        proc.communicate(timeout=60)
    finally:
        player.close()
    assert proc.returncode == 0
    s = json.loads((tmp_path / "summary.json").read_text())
    assert s["ticks"] == 200 and s["lockstep"]["timeouts"] == {"pc104": 0, "atmega": 0}
    assert s["dc"]["accepted"] == 200 and s["dc"]["missing"] == 0 and s["dc"]["duplicated"] == 0
    assert player.answered[0] == 0                      # it got tick 0 although it joined late


@pytest.mark.slow
def test_sigint_stops_cleanly_with_log_and_summary(channel: str, tmp_path: Path) -> None:
    import signal
    proc = start_plant(channel, tmp_path, "--await", "none")      # no duration: until stopped
    player = Player(channel)
    try:
        deadline = time.monotonic() + 60
        while not player.feedback["ImuFeedback"] and time.monotonic() < deadline:
            frame = player.bus.recv(0.1)
            if frame is not None:
                player._take(frame)
        time.sleep(0.3)
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=60)
    finally:
        player.close()
    assert proc.returncode == 0, err[-2000:]
    assert "stopped by SIGINT" in out and "Traceback" not in err
    s = json.loads((tmp_path / "summary.json").read_text())
    assert s["stopped_by"] == "SIGINT" and s["ticks"] > 0
    with np.load(tmp_path / "log.npz") as z:
        assert len(z["tick"]) == s["ticks"] and np.array_equal(z["tick"], np.arange(s["ticks"]))


def test_lockstep_pace_spaces_ticks_and_does_not_catch_up_after_a_stall():
    import threading
    import time as _time
    from plant.node import LockstepPace
    pace = LockstepPace(0.01, threading.Event())
    t0 = _time.monotonic()
    for _ in range(5):
        pace.wait()
    assert _time.monotonic() - t0 >= 0.04 - 1e-3        # 5 ticks: 4 periods after the first
    _time.sleep(0.2)                                     # a stall, far beyond REANCHOR_S
    t1 = _time.monotonic()
    for _ in range(3):
        pace.wait()
    assert _time.monotonic() - t1 >= 0.02 - 1e-3        # spaced again, no burst of 20 ticks


def test_speed_is_for_lockstep_and_positive():
    from plant.node import NodeOptions
    with pytest.raises(ValueError, match="lockstep"):
        NodeOptions(mode="realtime", speed=1.0)
    with pytest.raises(ValueError, match="> 0"):
        NodeOptions(speed=0.0)
