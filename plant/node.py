"""The plant as a CAN node: read frames -> update -> write frames, in lockstep or in real time.

The node owns a :class:`plant.hardware.PlantHardware` (or anything with its interface) and a
python-can bus; it speaks only the frames of dbc/hsrv.dbc.

Lockstep (interfaces.md section 4; the plant owns time, tick k = k ms), iteration k:
  1. (k >= 1) wait for DcMotorCmd stamped k-1 from PC104 and, when (k-1) % 20 == 0, ServoPulse
     stamped k-1 from ATMEGA, for every awaited node that is present. The wait is bounded by a
     wall-clock timeout: a node that misses it is counted (``timeouts``) and marked absent, and is
     not waited for again until it sends its message again, so a dead firmware costs one timeout,
     not one per tick. Tick 0 is re-announced every 0.2 s until every awaited node has answered
     it once (a node may open its bus after the plant), bounded by the startup timeout.
  2. publish SimTick(k), then EncoderFeedback(k), FsrFeedback(k), ImuFeedback(k), and every 10th
     tick PlantStatus and SimGroundTruth;
  3. apply DcMotorCmd(k-1) and any ServoPulse(k-1), step physics k -> k+1.
  A command computed from feedback k acts over [k+1, k+2] ms: the one-period delay of a sampled
  controller, which lets plant and firmware compute in parallel on two cores. The plant runs
  SCHED_FIFO (when permitted) while all awaited nodes are present: see _lockstep_fifo.

Real time: the same iteration paced by bus.clock.PeriodicScheduler every 1 ms (SCHED_FIFO when
permitted); frames that arrived are taken without waiting, the last command holds, periods
without a new command are counted missing, iterations that end past the next deadline are
``StepOverruns``. Up to 5 overdue periods after a stall are caught up back to back so sim time
stays in phase with the wall; longer stalls skip periods (counted). A plant that overruns 200
periods in a row cannot keep real time on this machine: it drops SCHED_FIFO (and says so) so
that it does not starve the firmware processes.

Both modes: frames go through bus.codec.Codec; malformed and unknown frames are counted and
ignored; rates and watchdogs are plant.rate_monitor's. Every tick is logged (ground truth, sensor
readings, the commands applied) and written as .npz at the end, also on Ctrl-C/SIGTERM.
"""
from __future__ import annotations

import gc
import json
import logging
import operator
import signal
import threading
import struct
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable, Protocol

import can
import numpy as np

from bus.clock import PeriodicScheduler, RealtimeResult, disable_realtime, enable_realtime
from bus.codec import Codec
from plant.rate_monitor import (DC_SAFE_MODES, DC_TRIP_PERIODS, SERVO_SAFE_MODES, SERVO_TRIP_PERIODS,
                                DcWatchdog, ServoWatchdog, dc_monitor, saturate16,
                                servo_monitor)
from plant.faults import fault_plan
from plant.ground_truth import FLAT_BASE_POS, FLAT_BASE_RPY, FLAT_BOARD, FLAT_FELL, FLAT_YAW, FLAT_ZMP

log = logging.getLogger(__name__)
_new_message = can.Message.__new__
_DC_OK, _SERVO_OK = int(DcWatchdog.OK), int(ServoWatchdog.OK)

LEG_JOINTS = ("LHipYaw", "LHipRoll", "LHipPitch", "LKneePitch", "LAnklePitch", "LAnkleRoll",
              "RHipYaw", "RHipRoll", "RHipPitch", "RKneePitch", "RAnklePitch", "RAnkleRoll")
UPPER_JOINTS = ("WaistPitch", "WaistRoll", "NeckYaw", "NeckPitch", "LShoulderPitch", "LShoulderRoll",
                "LUpperArmYaw", "LElbowPitch", "LWristRoll", "LGripper", "RShoulderPitch",
                "RShoulderRoll", "RUpperArmYaw", "RElbowPitch", "RWristRoll", "RGripper")
FSR_PADS = ("L_FL", "L_FR", "L_RL", "L_RR", "R_FL", "R_FR", "R_RL", "R_RR")

MODE_LOCKSTEP, MODE_REALTIME, MODE_STOPPING = 0, 1, 2
STATUS_EVERY = 10          # ticks: PlantStatus and SimGroundTruth every 10 ms
STATUS_PHASE = 5           # ... at ticks 5, 15, 25, ...: an offset that keeps them off the ticks
                           # where the 20 ms frames (k % 20 == 0) already fill the bus
NODES = ("pc104", "atmega")
OWES = {"pc104": "DcMotorCmd", "atmega": "ServoPulse"}
CONSUMED = ("DcMotorCmd", "ServoPulse")
ANNOUNCE_EVERY_S = 0.2     # startup: re-announce tick 0 this often until answered
FIFO_GIVE_UP_OVERRUNS = 200   # real time: consecutive overruns after which SCHED_FIFO is dropped


class Hardware(Protocol):
    """What the node needs of plant.hardware.PlantHardware (interfaces.md section 3)."""

    DT: float
    tick: int

    def set_dc_duty(self, duty: np.ndarray | list[float], enable: bool = True) -> None: ...
    def set_dc_safe(self, mode: str) -> None: ...
    def latch_servo_pulses(self, pulses_us: np.ndarray | list[float]) -> None: ...
    def set_servo_safe(self, mode: str) -> None: ...
    def step(self) -> None: ...
    def read_encoders(self) -> np.ndarray: ...
    def read_fsr_adc(self) -> np.ndarray: ...
    def read_imu(self) -> tuple[np.ndarray, np.ndarray]: ...
    def read_feedback(self) -> tuple[list[float], list[int], list[float]]: ...
    def ground_truth(self) -> Any: ...
    # optional: ground_truth_flat() -> tuple (plant.ground_truth.measure_flat's), used when present
    def close(self) -> None: ...


class LockstepPace:
    """Holds a lockstep plant to at most one tick per `period_s` of wall time, as ArduPilot SITL's
    --speedup does: to watch the GUI at 1x, or to let a slow node keep up without time-outs. It
    only delays ticks, so the frames are those of an unpaced run (tests/test_run_determinism.py).
    Behind by more than REANCHOR_S (a stall, a slow node): it starts counting again from there
    instead of catching up in a burst."""

    REANCHOR_S = 0.05

    def __init__(self, period_s: float, stop: threading.Event) -> None:
        self.period_ns = int(period_s * 1e9)
        self.stop = stop
        self.next_ns: int | None = None

    def wait(self) -> None:
        now = time.monotonic_ns()
        if self.next_ns is None or now - self.next_ns > self.REANCHOR_S * 1e9:
            self.next_ns = now
        elif self.next_ns > now:
            self.stop.wait((self.next_ns - now) / 1e9)
        self.next_ns += self.period_ns


@dataclass
class NodeOptions:
    """How the node runs; the CLI (tools/cmd_plant.py) fills it from flags."""

    mode: str = "lockstep"                        # "lockstep" | "realtime"
    await_nodes: tuple[str, ...] = NODES          # lockstep: whose frames to wait for
    duration_s: float | None = None               # sim seconds; None: until stopped
    lockstep_timeout_s: float = 0.5               # wall seconds to wait for a node each tick
    startup_timeout_s: float = 10.0               # wall seconds to wait for the first answers
    dc_safe: str = "brake"
    servo_safe: str = "hold"
    dc_trip_periods: int = DC_TRIP_PERIODS
    servo_trip_periods: int = SERVO_TRIP_PERIODS
    log_path: Path | None = None
    realtime_priority: int = 10
    max_catch_up: int = 5
    stop_when_fallen_s: float | None = None       # stop this many sim seconds after a fall
    truth_every: int | None = None                # ticks between logged ground truths (None: 1 in
                                                  # lockstep, 10 in real time; see GroundTruthLog)
    faults: tuple[str, ...] = ()                  # plant.faults specs, e.g. "drop:EncoderFeedback@2-2.02"
    speed: float | None = None                    # lockstep: at most this many times real time (None: as
                                                  # fast as the nodes answer); the frames do not change

    def __post_init__(self) -> None:
        if self.mode not in ("lockstep", "realtime"):
            raise ValueError(f"mode must be lockstep or realtime, not {self.mode!r}")
        bad = [n for n in self.await_nodes if n not in NODES]
        if bad:
            raise ValueError(f"unknown node(s) to await: {', '.join(bad)}; choose from {', '.join(NODES)}")
        if self.dc_safe not in DC_SAFE_MODES:
            raise ValueError(f"DC safe state must be one of {DC_SAFE_MODES}, not {self.dc_safe!r}")
        if self.servo_safe not in SERVO_SAFE_MODES:
            raise ValueError(f"servo safe state must be one of {SERVO_SAFE_MODES}, not {self.servo_safe!r}")
        if self.lockstep_timeout_s <= 0 or self.startup_timeout_s <= 0:
            raise ValueError("timeouts must be > 0 s")
        if self.speed is not None:
            if self.mode != "lockstep":
                raise ValueError("speed paces lockstep runs; a real-time plant runs at 1x by definition")
            if not self.speed > 0:
                raise ValueError(f"speed must be > 0 (times real time), got {self.speed}")
        if self.truth_every is None:
            self.truth_every = 1 if self.mode == "lockstep" else STATUS_EVERY
        if self.truth_every < 1:
            raise ValueError("truth_every must be >= 1 tick")
        if self.faults:   # a bad spec: one line now, before anything is built
            fault_plan(self.faults, Codec(), CONSUMED, self.mode == "lockstep")


class _Writer:
    """Encodes one DBC message from values in signal order (Tick first), clipped to the DBC range.

    The plant sends four to six frames per 1 ms tick; cantools' general encoder costs about 20 us
    a frame here, so the writer packs with bus.fastcodec's generated clipping packer (straight-line
    shifts from the DBC's own layout, checked byte for byte against cantools at construction) and
    falls back to cantools for a message that does not qualify or does not match. Clipping first:
    a value out of range is a saturated sensor.
    """

    def __init__(self, codec: Codec, name: str, names: Iterable[str]) -> None:
        self.msg = codec.message(name)
        self._frame_id = self.msg.frame_id
        self.names = ["Tick", *names]
        sig = {s.name: s for s in self.msg.signals}
        if set(sig) != set(self.names):
            raise ValueError(f"{name}: writer signals {self.names} do not match the DBC {sorted(sig)}")
        sigs = [sig[n] for n in self.names[1:]]
        self.lo = np.array([s.minimum for s in sigs], dtype=float)
        self.hi = np.array([s.maximum for s in sigs], dtype=float)
        self.scale = np.array([s.scale for s in sigs], dtype=float)
        self.offset = np.array([s.offset for s in sigs], dtype=float)
        fc = codec.fast_codec(name)
        self._pack = fc.clipped_packer(self.names, positional=True) if fc is not None else None
        self.fast = self._pack is not None
        if self.fast and not self._matches_cantools():
            log.warning("%s: fast encoder differs from cantools; using cantools", name)
            self.fast = False

    def _pack_cantools(self, tick: int, v: np.ndarray) -> bytes:
        v = np.nan_to_num(np.clip(v, self.lo, self.hi), nan=0.0)
        d = dict(zip(self.names[1:], v.tolist()))
        d["Tick"] = tick
        return self.msg.encode(d, scaling=True, padding=True, strict=False)

    def _pack_fast(self, tick: int, values: np.ndarray | list[float]) -> bytes:
        assert self._pack is not None
        return self._pack(tick, *values)

    def _matches_cantools(self) -> bool:
        rng = np.random.default_rng(1)
        for trial in range(32):
            v = rng.uniform(self.lo, self.hi)
            if trial == 0:
                v = self.lo.copy()
            elif trial == 1:
                v = self.hi.copy()
            v = np.rint((v - self.offset) / self.scale) * self.scale + self.offset
            tick = int(rng.integers(0, 2**32))
            if self._pack_fast(tick, v) != self._pack_cantools(tick, v):
                return False
        return True

    def encode(self, tick: int, values: np.ndarray | list[float]) -> can.Message:
        """The frame for `values` in the writer's signal order (a list, or an array).

        The Message is filled slot by slot, as can.Message(..., check=False) would fill it
        (timestamp 0, no channel, is_rx): its keyword __init__ cost more than the packing."""
        tick &= 0xFFFFFFFF
        data = (self._pack(tick, *values) if self.fast
                else self._pack_cantools(tick, np.asarray(values, dtype=float)))
        msg = _new_message(can.Message)
        msg.timestamp = 0.0
        msg.arbitration_id = self._frame_id
        msg.is_extended_id = False
        msg.is_remote_frame = False
        msg.is_error_frame = False
        msg.channel = None
        msg.dlc = len(data)
        msg.data = bytearray(data)
        msg.is_fd = True
        msg.is_rx = True
        msg.bitrate_switch = True
        msg.error_state_indicator = False
        return msg


class GroundTruthLog:
    """Every tick's truth, sensor readings and applied commands, in growing numpy chunks -> .npz.

    Row k is the state at t = k * DT (when feedback k was sampled) and the commands that act
    over [k, k+1]. float32 except t/tick (about 0.4 kB per tick, 25 MB per sim minute).
    A full ground truth (plant.ground_truth.measure_flat on the contacts World.read fetched,
    plus two base-state queries) costs about 30 us a tick here (50 us inside a running plant,
    caches cold after the physics step), its row about 5 us: in lockstep every tick is logged
    (the run is just slower); in real time one row per 10 ticks by default (``--truth-every``),
    at the ticks of the SimGroundTruth frames (5, 15, 25, ...) so one query serves both. The
    `tick` column says which ticks a log holds. Rows are packed flat (one struct.pack of plain
    floats per tick) and cast to the field dtypes a chunk at a time: the per-field numpy
    conversions this replaced cost ~30 us a tick.
    """

    FIELDS: dict[str, tuple[int, type]] = {
        "tick": (1, np.int64), "t": (1, np.float64), "zmp_xy": (2, np.float32),
        "yaw_moment": (1, np.float32), "grf": (3, np.float32), "base_pos": (3, np.float32),
        "base_rpy": (3, np.float32), "base_vel": (3, np.float32), "fell": (1, np.bool_),
        "fsr_force_true": (8, np.float32), "leg_q": (12, np.float32), "upper_q": (16, np.float32),
        "encoders": (12, np.float32), "fsr_adc": (8, np.int16), "gyro": (3, np.float32),
        "accel": (3, np.float32), "dc_duty": (12, np.float32), "dc_enable": (1, np.bool_),
        "dc_safe": (1, np.int8), "servo_pulse_us": (16, np.float32), "servo_safe": (1, np.int8),
        "board_angle": (1, np.float32), "base_ang_vel": (3, np.float32),
    }
    WIDTH = sum(w for w, _dt in FIELDS.values())   # floats in one flat row
    CHUNK = 1024

    def __init__(self) -> None:
        self._chunks: list[dict[str, np.ndarray]] = []
        self._packed: list[bytes] = []              # the rows not stacked yet, packed float64
        self._pack = struct.Struct(f"<{self.WIDTH}d").pack
        self.rows = 0

    def append(self, row: tuple) -> None:
        """One row: the FIELDS' values in their order (scalars, or arrays/sequences of their
        width). Copied at once, so the caller may reuse its arrays."""
        flat: list[float] = []
        for v, (w, _dt) in zip(row, self.FIELDS.values()):
            if w == 1:
                flat.append(float(v))
            else:
                flat.extend(np.asarray(v, dtype=float).reshape(-1).tolist())
        self.append_flat(flat)

    def append_flat(self, values: tuple | list) -> None:
        """One row as WIDTH plain numbers, the FIELDS flattened in their order (the per-tick path).

        Each value is packed as a float64 and cast to its field's dtype CHUNK rows at a time:
        the same numbers as a cast of the value itself (the integers and bools here are exact
        in a float64). One struct pack per tick (~3 us), where per-field numpy work cost
        10-30 us a tick."""
        try:
            self._packed.append(self._pack(*values))
        except struct.error:
            raise ValueError(f"a log row has {self.WIDTH} numbers, got {len(values)}") from None
        self.rows += 1
        if len(self._packed) >= self.CHUNK:
            self._stack()

    def _stack(self) -> None:
        if self._packed:
            a = np.frombuffer(b"".join(self._packed), dtype="<f8").reshape(len(self._packed), self.WIDTH)
            chunk, col = {}, 0
            for k, (w, dt) in self.FIELDS.items():
                chunk[k] = (a[:, col] if w == 1 else a[:, col:col + w]).astype(dt)
                col += w
            self._chunks.append(chunk)
            self._packed = []

    def arrays(self) -> dict[str, np.ndarray]:
        self._stack()
        if not self._chunks:
            return {k: np.zeros((0, w) if w > 1 else 0, dtype=dt) for k, (w, dt) in self.FIELDS.items()}
        return {k: np.concatenate([c[k] for c in self._chunks]) for k in self.FIELDS}

    def save(self, path: Path, meta: dict[str, Any]) -> None:
        path.parent.mkdir(parents=True, exist_ok=True)
        arrays = self.arrays()
        arrays["leg_joints"] = np.array(LEG_JOINTS)
        arrays["upper_joints"] = np.array(UPPER_JOINTS)
        arrays["fsr_pads"] = np.array(FSR_PADS)
        arrays["meta_json"] = np.array(json.dumps(meta))
        tmp = path.with_name(path.name + ".part.npz")
        np.savez_compressed(tmp, **arrays)
        tmp.replace(path)


def _flat_truth(gt: Any) -> tuple:
    """A GroundTruth-like object as plant.ground_truth.measure_flat's tuple (for a hardware
    without ground_truth_flat)."""
    def floats(v: Any, n: int) -> list[float]:
        return np.asarray(v, dtype=float).reshape(-1)[:n].tolist()
    return (*floats(gt.zmp_xy, 2), float(gt.yaw_moment), *floats(gt.grf, 3), *floats(gt.base_pos, 3),
            *floats(gt.base_rpy, 3), *floats(gt.base_vel, 3), bool(gt.fell), *floats(gt.fsr_force_true, 8),
            *floats(gt.leg_q, 12), *floats(gt.upper_q, 16), float(getattr(gt, "board_angle", 0.0)),
            *floats(getattr(gt, "base_ang_vel", (0.0, 0.0, 0.0)), 3))


@dataclass
class _Presence:
    present: bool = True
    timeouts: int = 0
    rejoins: int = 0


@dataclass
class _Timing:
    """Wall-clock figures of a run (lockstep: per-tick wall time and wait for firmware)."""

    tick_ns: list[int] = field(default_factory=list)
    wait_ns: list[int] = field(default_factory=list)
    step_ns: list[int] = field(default_factory=list)

    @staticmethod
    def pct(v: list[int], q: float) -> float:
        return float(np.percentile(np.asarray(v[-200_000:]), q) / 1e3) if v else 0.0


class PlantNode:
    """The robot hardware on a CAN bus. ``run()`` until the duration or ``stop()``; returns a summary."""

    def __init__(self, bus: can.BusABC, hardware: Hardware, options: NodeOptions,
                 codec: Codec | None = None, meta: dict[str, Any] | None = None) -> None:
        self.bus = bus
        self.hw = hardware
        self.opt = options
        self.codec = codec or Codec()
        self.meta = dict(meta or {})
        self.lockstep = options.mode == "lockstep"
        self.dc = dc_monitor(self.lockstep, options.dc_trip_periods)
        self.servo = servo_monitor(self.lockstep, options.servo_trip_periods)
        self._monitor = {"DcMotorCmd": self.dc, "ServoPulse": self.servo}
        self._node_of = {"DcMotorCmd": "pc104", "ServoPulse": "atmega"}
        self.presence = {n: _Presence() for n in options.await_nodes}
        self._awaited = [(n, p, self._monitor[OWES[n]]) for n, p in self.presence.items()]
        self._stop = threading.Event()
        self.stopped_by = "duration"
        self.overruns = 0
        self.frames_in = 0
        self.frames_out = 0
        self.timing = _Timing()
        self.log = GroundTruthLog() if options.log_path else None
        self._truth_every = int(options.truth_every or 1)
        self.fell_at: float | None = None
        self._fell = False
        self._sched: PeriodicScheduler | None = None
        self._rt_desc = ""
        self._fifo = False
        self._fifo_tried = False
        self._presence_changed = False
        self._consumed_ids = {self.codec.message(n).frame_id: n for n in CONSUMED}
        self.faults = fault_plan(options.faults, self.codec, CONSUMED, self.lockstep)
        self._k_out = 0                       # the tick of the frames being sent (what a fault window sees)
        self._lost_stamp = {n: -1 for n in CONSUMED}   # newest command stamp a fault took
        self._duty_names = [f"Duty{j}" for j in LEG_JOINTS]
        self._pulse_names = [f"Pulse{j}" for j in UPPER_JOINTS]
        self._get_duty = operator.itemgetter(*self._duty_names)
        self._get_pulses = operator.itemgetter(*self._pulse_names)
        # the consumed messages' generated decoders: name -> (decode_checked, payload length)
        self._fast_rx: dict[str, tuple[Any, int]] = {}
        for n in CONSUMED:
            fc = self.codec.fast_codec(n)
            if fc is not None and not self.codec.message(n).is_extended_frame:
                self._fast_rx[n] = (fc.decode_checked, self.codec.message(n).length)
        # the commands as applied (held until replaced), plain lists of floats
        self.duty: list[float] = [0.0] * 12
        self.enable = True
        self.pulses: list[float] = [1500.0] * 16
        self._dc_pending: tuple[list[float], bool] | None = None
        self._servo_pending: list[float] | None = None
        flat = getattr(hardware, "ground_truth_flat", None)
        self._truth = flat if callable(flat) else lambda: _flat_truth(hardware.ground_truth())
        self._dc_safe_code = 0
        self._servo_safe_code = 0
        self._dc_tripped_code = int(DcWatchdog.TRIPPED_BRAKE if options.dc_safe == "brake" else DcWatchdog.TRIPPED_COAST)
        self._servo_tripped_code = int(ServoWatchdog.TRIPPED_HOLD if options.servo_safe == "hold"
                                       else ServoWatchdog.TRIPPED_LIMP)
        c = self.codec
        self._w_tick = _Writer(c, "SimTick", ["Mode"])
        self._w_enc = _Writer(c, "EncoderFeedback", [f"Pos{j}" for j in LEG_JOINTS])
        self._w_fsr = _Writer(c, "FsrFeedback", [f"Fsr{p}" for p in FSR_PADS])
        self._w_imu = _Writer(c, "ImuFeedback", ["GyroX", "GyroY", "GyroZ", "AccX", "AccY", "AccZ"])
        self._w_status = _Writer(c, "PlantStatus", [
            "Mode", "DcWatchdog", "ServoWatchdog", "Fell", "DcMissing", "DcLate", "DcDuplicated",
            "ServoMissing", "ServoLate", "ServoDuplicated", "Malformed", "Unknown", "StepOverruns"])
        self._w_truth = _Writer(c, "SimGroundTruth", [
            "TrueZmpX", "TrueZmpY", "GroundYawMoment", "BasePosX", "BasePosY", "BasePosZ",
            "BaseRoll", "BasePitch", "BaseYaw", "Fell"])

    # --- control -------------------------------------------------------------------------------

    def stop(self, reason: str = "stop") -> None:
        """Ask the loop to end after the current iteration (safe from a signal handler or thread)."""
        self.stopped_by = reason
        self._stop.set()

    @property
    def mode_code(self) -> int:
        return MODE_LOCKSTEP if self.lockstep else MODE_REALTIME

    @property
    def malformed(self) -> int:
        return self.codec.malformed + self.dc.counters.bad_stamp + self.servo.counters.bad_stamp

    # --- read ------------------------------------------------------------------------------------

    def _handle(self, frame: can.Message, k: int) -> str | None:
        """Decode one received frame at iteration k; returns the consumed message name it was, if any."""
        self.frames_in += 1
        name = self._consumed_ids.get(frame.arbitration_id)
        if name is None or frame.is_extended_id:
            if self.codec.lookup(frame) is None:
                self.codec.decode(frame)        # counts it as unknown (and logs, rate-limited)
            return None                          # other nodes' traffic: not ours to judge
        values = None
        fast = self._fast_rx.get(name)
        if fast is not None and not (frame.is_error_frame or frame.is_remote_frame):
            decode, length = fast               # codec.decode's result and count, without its dispatch
            data = frame.data
            if len(data) == length:
                v, bad = decode(bytes(data))
                if bad is None:
                    self.codec.decoded += 1
                    values = v
        if values is None:
            decoded = self.codec.decode(frame)   # anything unusual: the codec counts what is wrong
            if decoded is None:
                return None                      # malformed: counted by the codec, ignored
            values = decoded[1]
        mon = self._monitor[name]
        stamp = int(values["Tick"])
        if self.faults is not None and self.faults.loses(frame.arbitration_id, stamp):
            self._lost_stamp[name] = max(self._lost_stamp[name], stamp)
            return None                          # as if the wire had lost it: counted missing, not waited for
        if k == 1 and stamp == 0 and mon.last_stamp == 0:
            return None                          # an answer to a startup re-announcement of tick 0
        if not mon.offer(stamp, k):
            return None
        node = self._node_of[name]
        p = self.presence.get(node)
        if p is not None and not p.present:
            p.present = True
            p.rejoins += 1
            self._presence_changed = True
            log.warning("%s is sending again (%s stamped %d at tick %d); waiting for it again",
                        node.upper(), name, stamp, k)
        if name == "DcMotorCmd":      # plain lists: the hardware and the log take them as they are
            self._dc_pending = (list(self._get_duty(values)), bool(values["Enable"]))
        else:
            self._servo_pending = list(self._get_pulses(values))
        return name

    def _drain(self, k: int) -> None:
        while True:
            frame = self.bus.recv(0.0)
            if frame is None:
                return
            self._handle(frame, k)

    def _owed(self, k: int) -> list[str]:
        """Present awaited nodes that owe a frame at lockstep iteration k and have not sent it."""
        lost = self._lost_stamp
        return [node for node, p, mon in self._awaited
                if p.present and mon.is_due(k) and not mon.has_due(k) and lost[mon.name] < k - 1]

    def _wait_lockstep(self, k: int) -> int:
        """Block until every present awaited node sent its frame for k-1, or the timeout; wall ns waited."""
        t0 = time.monotonic_ns()
        self._drain(k)
        owed = self._owed(k)
        if not owed:
            return time.monotonic_ns() - t0
        startup = k == 1
        timeout = self.opt.startup_timeout_s if startup else self.opt.lockstep_timeout_s
        deadline = t0 + int(timeout * 1e9)
        next_announce = t0 + int(ANNOUNCE_EVERY_S * 1e9)
        while owed and not self._stop.is_set():
            now = time.monotonic_ns()
            if now >= deadline:
                self._drain(k)                 # a stall of this process: what is queued is not late
                owed = self._owed(k)
                if not owed:
                    break
                for node in owed:
                    p = self.presence[node]
                    p.present = False
                    p.timeouts += 1
                    self._presence_changed = True
                    log.warning("%s sent no %s for tick %d within %.3g s: counted missing, marked absent "
                                "(not waited for until it sends again)", node.upper(), OWES[node], k - 1, timeout)
                break
            if startup and now >= next_announce:   # a node may have opened its bus after tick 0
                self._publish(0, announce=True)
                next_announce = now + int(ANNOUNCE_EVERY_S * 1e9)
            wake = min(deadline, next_announce) if startup else deadline
            frame = self.bus.recv(min(0.05, max(0.0, (wake - now) / 1e9)))
            if frame is not None and self._handle(frame, k) is not None:
                owed = self._owed(k)
        return time.monotonic_ns() - t0

    # --- write -----------------------------------------------------------------------------------

    def _send(self, frame: can.Message) -> None:
        if self.faults is not None:
            faulted = self.faults.outgoing(frame, self._k_out)
            if faulted is None:
                return
            frame = faulted
        try:
            self.bus.send(frame)
            self.frames_out += 1
        except can.CanError as exc:            # a full or broken bus: count, keep the plant running
            self.send_errors = getattr(self, "send_errors", 0) + 1
            if self.send_errors <= 5:
                log.warning("send failed (%s); further send failures are only counted", exc)

    def _publish(self, k: int, announce: bool = False) -> tuple[list, list, list]:
        """SimTick(k) and the three feedback frames; returns (encoders, FSR counts, IMU) as sent."""
        self._k_out = k
        if announce:
            enc, fsr, imu = self._last_sensors
        else:
            enc, fsr, imu = self._last_sensors = self.hw.read_feedback()
        self._send(self._w_tick.encode(k, [self.mode_code]))
        self._send(self._w_enc.encode(k, enc))
        self._send(self._w_fsr.encode(k, fsr))
        self._send(self._w_imu.encode(k, imu))
        return enc, fsr, imu

    def _dc_state(self) -> int:
        return self._dc_tripped_code if self.dc.tripped else _DC_OK

    def _servo_state(self) -> int:
        return self._servo_tripped_code if self.servo.tripped else _SERVO_OK

    def _publish_status(self, k: int, gt: tuple | None, mode: int | None = None) -> None:
        """PlantStatus, and SimGroundTruth from `gt` (a measure_flat tuple) when given."""
        d, s = self.dc.counters, self.servo.counters
        self._k_out = k
        self._send(self._w_status.encode(k, [
            self.mode_code if mode is None else mode, self._dc_state(), self._servo_state(), int(self._fell),
            saturate16(d.missing), saturate16(d.late), saturate16(d.duplicated),
            saturate16(s.missing), saturate16(s.late), saturate16(s.duplicated),
            saturate16(self.malformed), saturate16(self.codec.unknown), saturate16(self.overruns)]))
        if gt is not None:   # zmp x y, yaw moment, base x y z, roll pitch yaw (measure_flat order), fell
            self._send(self._w_truth.encode(k, [*gt[FLAT_ZMP:FLAT_YAW + 1], *gt[FLAT_BASE_POS:FLAT_BASE_RPY + 3],
                                                int(bool(gt[FLAT_FELL]))]))

    # --- update ----------------------------------------------------------------------------------

    def _apply(self, k: int) -> None:
        """Rates, watchdogs, then the commands for this step onto the hardware."""
        dc, servo = self.dc, self.servo
        dc.end_of_period(k)
        servo.end_of_period(k)
        if self._dc_pending is not None:
            self.duty, self.enable = self._dc_pending
            self._dc_pending = None
            self.hw.set_dc_duty(self.duty, self.enable)
        if self._servo_pending is not None:      # the servos take one pulse per 20 ms slot themselves
            self.pulses = self._servo_pending
            self._servo_pending = None
            self.hw.latch_servo_pulses(self.pulses)
        if dc.take_transition() == "tripped":
            self.hw.set_dc_safe(self.opt.dc_safe)
            log.warning("DC watchdog tripped at tick %d (%d missing 1 ms periods): motors %s",
                        k, dc.trip_after, self.opt.dc_safe)
        if servo.take_transition() == "tripped":
            self.hw.set_servo_safe(self.opt.servo_safe)
            log.warning("servo watchdog tripped at tick %d (%d missing 20 ms periods): servos %s",
                        k, servo.trip_after, self.opt.servo_safe)
        self._dc_safe_code = self._dc_tripped_code if dc.tripped else _DC_OK
        self._servo_safe_code = self._servo_tripped_code if servo.tripped else _SERVO_OK

    def _record(self, k: int, gt: tuple, sensors: tuple[list, list, list]) -> None:
        if self.log is None:
            return
        enc, fsr, imu = sensors
        self.log.append_flat((   # GroundTruthLog.FIELDS order, flat (imu: gyro xyz, accel xyz)
            k, k * self.hw.DT, *gt[:FLAT_BOARD], *enc, *fsr, *imu, *self.duty, self.enable,
            self._dc_safe_code, *self.pulses, self._servo_safe_code, *gt[FLAT_BOARD:]))

    def _iteration(self, k: int) -> None:
        """Publish feedback k, status, apply the commands for [k, k+1], log, step."""
        sensors = self._publish(k)
        log_row = self.log is not None and k % self._truth_every == STATUS_PHASE % self._truth_every
        need_gt = log_row or k % STATUS_EVERY == STATUS_PHASE
        gt = self._truth() if need_gt else None
        if gt is not None and gt[FLAT_FELL] and not self._fell:
            self._fell = True
            self.fell_at = k * self.hw.DT
            log.warning("the robot fell at t = %.3f s", self.fell_at)
        self._apply(k)
        if k % STATUS_EVERY == STATUS_PHASE:
            self._publish_status(k, gt)
        if log_row:
            self._record(k, gt, sensors)
        t0 = time.perf_counter_ns()
        self.hw.step()
        self.timing.step_ns.append(time.perf_counter_ns() - t0)

    def _done(self, k: int) -> bool:
        if self._stop.is_set():
            return True
        dur = self.opt.duration_s
        if dur is not None and k * self.hw.DT >= dur - 1e-12:
            return True
        if (self.opt.stop_when_fallen_s is not None and self.fell_at is not None
                and k * self.hw.DT >= self.fell_at + self.opt.stop_when_fallen_s):
            self.stopped_by = "fell"
            return True
        return False

    # --- run ---------------------------------------------------------------------------------------

    def run(self) -> dict[str, Any]:
        """Run until the duration, a stop() or SIGINT/SIGTERM; write the log; return the summary."""
        restore = self._install_signals()
        if self.lockstep and "pc104" in self.presence:
            self.dc.arm()          # owed from iteration 1 on
        if self.lockstep and "atmega" in self.presence:
            self.servo.arm()
        # everything built so far lives for the whole run: out of the collector's way, so that a
        # full collection (tens of ms here, about 5 us a tick on average) does not walk it again
        gc.freeze()
        wall0 = time.monotonic_ns()
        cpu0 = time.process_time()
        k = int(self.hw.tick)
        self._k0 = k
        try:
            if self.lockstep:
                k = self._run_lockstep(k)
            else:
                k = self._run_realtime(k)
        finally:
            self._ticks_done = k - self._k0
            self._wall_s = (time.monotonic_ns() - wall0) / 1e9
            self._cpu_s = time.process_time() - cpu0
            try:
                if k % STATUS_EVERY == STATUS_PHASE:   # only when due: a trace keeps its 10 ms cycle
                    self._publish_status(k, self._truth(), mode=MODE_STOPPING)
                self._k_out = -1                       # no fault window holds the stopping frame
                self._send(self._w_tick.encode(k, [MODE_STOPPING]))
            except Exception as exc:  # noqa: BLE001 - shutting down; the log matters more
                log.warning("could not send the stopping frames: %s", exc)
            disable_realtime()
            gc.unfreeze()
            summary = self.summary()
            if self.log is not None and self.opt.log_path is not None:
                self.log.save(Path(self.opt.log_path), {**self.meta, "summary": summary})
            restore()
        return summary

    def _lockstep_fifo(self) -> None:
        """SCHED_FIFO while every awaited node is present, SCHED_OTHER while the plant free-runs.

        Why FIFO in lockstep: a Unix-socket send wakes the receiving firmware with a sync wake-up
        that the scheduler may run on the sender's CPU at once, preempting the plant mid-publish
        (measured here: 70 us per send instead of 5 us, a third of a tick). A FIFO plant is not
        preempted by SCHED_OTHER firmware. It blocks while it waits for the firmware, so it only
        holds a core while it computes; but a free-running plant (no awaited node present) would
        hold one all the time, so then it drops back to SCHED_OTHER.
        """
        want = (self.opt.realtime_priority > 0 and bool(self.presence)
                and all(p.present for p in self.presence.values()))
        if want == self._fifo:
            return
        if want:
            rt = enable_realtime(self.opt.realtime_priority, quiet=self._fifo_tried)
            self._fifo = rt.fifo
            self._rt_desc = rt.describe()
            self._fifo_tried = True
        else:
            disable_realtime()
            self._fifo = False
            if self._rt_desc.startswith("SCHED_FIFO") and "free-running" not in self._rt_desc:
                self._rt_desc += ", SCHED_OTHER while free-running"

    def _run_lockstep(self, k: int) -> int:
        self._lockstep_fifo()
        pace = None if self.opt.speed is None else LockstepPace(self.hw.DT / self.opt.speed, self._stop)
        while True:
            if k >= 1:
                waited = self._wait_lockstep(k)
                self.timing.wait_ns.append(waited)
                if self._presence_changed:
                    self._presence_changed = False
                    self._lockstep_fifo()
            if self._done(k) and k > self._k0:
                return k
            if pace is not None and k > self._k0:
                pace.wait()
            t0 = time.monotonic_ns()
            self._iteration(k)
            self.timing.tick_ns.append(time.monotonic_ns() - t0)
            k += 1

    def _run_realtime(self, k: int) -> int:
        if self.opt.realtime_priority > 0:
            rt = enable_realtime(self.opt.realtime_priority)
            self._rt_desc = rt.describe()
        else:
            rt = RealtimeResult(False, 0, None, "--rt-priority 0")
            self._rt_desc = rt.describe()
        sched = self._sched = PeriodicScheduler(self.hw.DT, max_catch_up=self.opt.max_catch_up)
        fifo, consecutive = rt.fifo, 0
        half = sched.period_ns // 2
        overran = False
        while True:
            n = sched.wait()
            # the PC104 got less than a period for this deadline: counted apart (rate_monitor)
            self.dc.plant_late = overran or sched.last_late_ns >= half
            self._drain(k)
            if self._done(k) and k > self._k0:
                return k
            self._iteration(k)
            overran = sched.overran(n)
            if overran:
                self.overruns += 1
                consecutive += 1
                if fifo and consecutive >= FIFO_GIVE_UP_OVERRUNS:
                    # a SCHED_FIFO loop that never sleeps starves the firmware on a 2-core machine
                    disable_realtime()
                    fifo = False
                    self._rt_desc += f", dropped to SCHED_OTHER after {consecutive} consecutive overruns"
                    log.warning("the plant cannot step in real time here (%d consecutive 1 ms overruns, "
                                "physics step p50 %.0f us): back to SCHED_OTHER so the firmware gets CPU",
                                consecutive, _Timing.pct(self.timing.step_ns, 50))
            else:
                consecutive = 0
            k += 1

    def _install_signals(self):  # type: ignore[no-untyped-def]
        if threading.current_thread() is not threading.main_thread():
            return lambda: None
        old = {}

        def handler(signum: int, _frame: Any) -> None:
            self.stop(signal.Signals(signum).name)
        for s in (signal.SIGINT, signal.SIGTERM):
            old[s] = signal.signal(s, handler)

        def restore() -> None:
            for s, h in old.items():
                signal.signal(s, h)
        return restore

    # --- report --------------------------------------------------------------------------------

    def summary(self) -> dict[str, Any]:
        ticks = getattr(self, "_ticks_done", 0)
        wall = getattr(self, "_wall_s", 0.0)
        sim = ticks * self.hw.DT
        out: dict[str, Any] = {
            "mode": self.opt.mode, "ticks": ticks, "sim_time_s": sim, "wall_time_s": wall,
            "real_time_factor": sim / wall if wall > 0 else 0.0, "stopped_by": self.stopped_by,
            # CPU seconds of this process per tick: what the plant costs, less sensitive to other
            # processes on a shared machine than wall time
            "cpu_per_tick_us": getattr(self, "_cpu_s", 0.0) / ticks * 1e6 if ticks else 0.0,
            "dc": {**self.dc.counters.as_dict(), "watchdog": DcWatchdog(self._dc_state()).name,
                   "trip_after_ms": self.dc.trip_time_ticks * self.hw.DT * 1e3},
            "servo": {**self.servo.counters.as_dict(), "watchdog": ServoWatchdog(self._servo_state()).name,
                      "trip_after_ms": self.servo.trip_time_ticks * self.hw.DT * 1e3},
            "malformed": self.malformed, "unknown": self.codec.unknown,
            "codec_errors": self.codec.error_summary(), "frames_in": self.frames_in,
            "frames_out": self.frames_out, "send_errors": getattr(self, "send_errors", 0),
            "fell": self._fell, "fell_at_s": self.fell_at,
            "step_p50_us": _Timing.pct(self.timing.step_ns, 50),
        }
        if self.faults is not None:
            out["faults"] = self.faults.summary()
        if self.lockstep:
            out["lockstep"] = {
                "awaited": list(self.presence),
                "timeouts": {n: p.timeouts for n, p in self.presence.items()},
                "rejoins": {n: p.rejoins for n, p in self.presence.items()},
                "absent": [n for n, p in self.presence.items() if not p.present],
                "tick_p50_us": _Timing.pct(self.timing.tick_ns, 50),
                "wait_p50_us": _Timing.pct(self.timing.wait_ns, 50),
                "wait_p99_us": _Timing.pct(self.timing.wait_ns, 99),
                "scheduling": self._rt_desc or "SCHED_OTHER",
            }
        else:
            st = self._sched.stats().as_dict() if self._sched else {}
            out["realtime"] = {"scheduling": self._rt_desc, "step_overruns": self.overruns, **st}
        return out


def format_summary(s: dict[str, Any]) -> str:
    """The short human summary printed at the end of a run."""
    d, sv = s["dc"], s["servo"]
    lines = [
        f"plant {s['mode']}: {s['ticks']} ticks, {s['sim_time_s']:.3f} s sim in {s['wall_time_s']:.3f} s wall "
        f"({s['real_time_factor']:.2f}x real time), stopped by {s['stopped_by']}"
        + (f", fell at {s['fell_at_s']:.3f} s" if s.get("fell") else ""),
        f"  DcMotorCmd: {d['accepted']} ok, {d['missing']} missing, {d['late']} late, {d['duplicated']} dup, "
        f"watchdog {d['watchdog']} (trips {d['trips']}, recoveries {d['recoveries']}, trips after {d['trip_after_ms']:g} ms)",
        f"  ServoPulse: {sv['accepted']} ok, {sv['missing']} missing, {sv['late']} late, {sv['duplicated']} dup, "
        f"watchdog {sv['watchdog']} (trips {sv['trips']}, recoveries {sv['recoveries']}, trips after {sv['trip_after_ms']:g} ms)",
        f"  frames: {s['frames_in']} in, {s['frames_out']} out, {s['malformed']} malformed, {s['unknown']} unknown",
    ]
    if s.get("faults"):
        lines.append("  faults: " + ", ".join(f"{f['fault']} ({f['frames']} frames)" for f in s["faults"]))
    if "lockstep" in s:
        ls = s["lockstep"]
        lines.append(f"  lockstep ({ls['scheduling']}): tick p50 {ls['tick_p50_us']:.0f} us, wait for firmware p50 "
                     f"{ls['wait_p50_us']:.0f} us p99 {ls['wait_p99_us']:.0f} us, timeouts {ls['timeouts']}, "
                     f"absent {ls['absent'] or 'none'}")
    else:
        rt = s["realtime"]
        lines[1] += f"; {d.get('after_plant_overrun', 0)} of the late/missing right after a plant overrun"
        lines.append(f"  realtime ({rt['scheduling']}): lateness p50 {rt.get('lateness_p50_us', 0):.0f} us "
                     f"p99 {rt.get('lateness_p99_us', 0):.0f} us, {rt.get('missed', 0)} periods missed, "
                     f"{rt.get('caught_up', 0)} caught up, {rt['step_overruns']} step overruns")
    return "\n".join(lines)
