"""The PC104 main controller as a CAN node: 1 ms loop of read frames -> controller.update -> write frames.

Lockstep: the node's clock follows SimTick; tick k is computed once EncoderFeedback, FsrFeedback
and ImuFeedback stamped k have all arrived (or, if one never comes, after ``feedback_timeout_s``
of wall time, with the last values: a lost frame costs a counted fault, not a hang; a kind that
sent nothing for the stale periods is not waited for again until it sends again). The answer is
DcMotorCmd(Tick=k); every 20th tick UpperBodyTarget(Tick=k) for the Atmega; every 10th tick
(k % 10 == 5) Pc104Telemetry and Pc104Status.

Real time: the same loop, against a plant that steps on the wall clock. The 1 ms task is released
by SimTick, as a CANopen SYNC consumer's is, so its deadline is the real one (DcMotorCmd(k) must
reach the plant before it steps tick k+1); a free-running 1 ms clock of its own would beat against
the plant's and count phase slips as misses (measured: ~45 % "missing" + "duplicated" periods with
nothing late). If SimTick stops, the feedback timeout and the stale rule take over.

Stale feedback: a feedback kind is stale when its newest frame is ``stale_periods`` (5) periods
old, or when its readings have not changed for FROZEN_FRAMES (20) frames in a row (a board stuck
on one reading keeps sending on time with a fresh Tick; only FSR and IMU frames are watched for
that, since their ADC and gyro noise never repeats 20 times, while encoder counts legitimately
hold still on a robot that stands still). Pc104Status carries the stale flags. What the node does
depends on what the controller can run without (``Controller.runs_without``):
- a kind the controller needs (the encoders, for both controllers; IFPC's FSRs): SAFE mode, the
  controller's safe command (HuroSot and IFPC: the H-bridges brake, duty 0 with the bridges
  enabled; the upper body holds), Pc104Status.Mode = SAFE. It returns to RUN by itself when fresh
  feedback comes back, without a kick (the speed estimate restarts, HuroSot's joint targets blend
  back in 50 ms). Braking rather than opening the bridges, measured on `stand` with the encoder
  frames dropped (plant/faults.py): 20 ms, ZMP error RMS over the next 3 s 4.1 -> 2.5 mm; 50 ms,
  fell at 3.16 s -> stands (5.6 mm); 100 ms falls either way.
- a kind it runs without: Mode stays RUN and the controller holds what depends on it (HuroSot
  holds its ZMP compensation while the FSRs are stale; without the IMU only its push hold is off).
  Before, every stale kind meant SAFE, and on the tilt-board 0.5 s without IMU frames, a sensor
  HuroSot then did not read, braked the legs and the robot fell at 3.58 s (the same with FSRs).
The plant's watchdog, not this node, is what protects the hardware when the PC104 itself dies.
"""
from __future__ import annotations

import gc
import logging
import operator
import time
from typing import Any

import can
import numpy as np

from bus.clock import LockstepClock, disable_realtime, enable_realtime
from bus.codec import Codec, brs_of, signal_names
from firmware_py.controller import Command, Controller, Sensors
from firmware_py.node_runtime import (ComputeTimer, RunLog, StopFlag, loop_summary, send_frame, send_message,
                                      write_summary)

log = logging.getLogger(__name__)

FEEDBACK = ("EncoderFeedback", "FsrFeedback", "ImuFeedback")
MODE_INIT, MODE_RUN, MODE_SAFE = 0, 1, 2
CONTROLLER_IDS = {"hurosot": 0, "ifpc": 1}
UPPER_PERIOD_TICKS = 20
STATUS_PERIOD_TICKS = 10
_IMU_SIGNALS = ["GyroX", "GyroY", "GyroZ", "AccX", "AccY", "AccZ"]
STATUS_PHASE_TICKS = 5      # status/telemetry at ticks 5, 15, ...: off the 20 ms ticks (bus load offset)
FROZEN_FRAMES = 20          # frames in a row with the same readings: the board is stuck (module doc)


class Pc104Node:
    """One PC104: owns its bus connection, its clock and a :class:`Controller`."""

    def __init__(self, bus: can.BusABC, controller: Controller, *, codec: Codec | None = None,
                 mode: str = "lockstep", stale_periods: int = 5, feedback_timeout_s: float = 0.05,
                 lost_plant_s: float = 5.0, log_path: str | None = None,
                 summary_path: str | None = None, stop: StopFlag | None = None,
                 lockstep_priority: int = 9) -> None:
        self.bus = bus
        self.codec = codec or Codec()
        self.controller = controller
        self.mode = mode
        self.stale_periods = stale_periods
        self.feedback_timeout_s = feedback_timeout_s
        self.lost_plant_s = lost_plant_s
        self.stop = stop or StopFlag()
        self.lockstep_priority = lockstep_priority   # SCHED_FIFO while time runs in lockstep; 0: off
        self.runlog = RunLog(log_path)
        self.summary_path = summary_path
        self.timer = ComputeTimer(cpu_at_each_stop=False)   # loop end marked by _run_lockstep
        self._pos = [n for n in signal_names(self.codec, "EncoderFeedback", "Pos")]
        self._fsr = [n for n in signal_names(self.codec, "FsrFeedback", "Fsr")]
        self._duty = [n for n in signal_names(self.codec, "DcMotorCmd", "Duty")]
        self._target = [n for n in signal_names(self.codec, "UpperBodyTarget", "Target")]
        self.latest: dict[str, tuple[int, dict[str, float]]] = {}
        self.updated_at: dict[str, int] = {}   # own period index at which each feedback last changed
        self.arrived_at: dict[str, int] = {}   # ... and last came at all (fresh or stuck readings)
        self._period = 0
        self.node_mode = MODE_INIT
        self.deadline_misses = 0
        self.feedback_timeouts = 0
        self.ticks_computed = 0
        self.last_tick = -1
        self._upper = np.zeros(len(self._target))
        self._get_pos = operator.itemgetter(*self._pos)
        self._get_fsr = operator.itemgetter(*self._fsr)
        self._get_imu = operator.itemgetter(*_IMU_SIGNALS)
        # readings watched for a stuck board: name -> [getter, last readings, repeats]
        self._frozen_watch: dict[str, list[Any]] = {"FsrFeedback": [self._get_fsr, None, 0],
                                                    "ImuFeedback": [self._get_imu, None, 0]}
        self.frozen_frames = {n: 0 for n in self._frozen_watch}   # frames received while stuck
        self.runs_without = frozenset(getattr(controller, "runs_without", ()))
        self.stale_ticks = {n: 0 for n in FEEDBACK}               # ticks computed with each kind stale
        # the frames of every tick, decoded by the codec's generated decoder without its general
        # dispatch (frame id -> (name, decoder, payload length)); anything unusual takes codec.decode
        self._fast_rx: dict[int, tuple[str, Any, int]] = {}
        for name in (*FEEDBACK, "SimTick"):
            m, fc = self.codec.message(name), self.codec.fast_codec(name)
            if fc is not None and not m.is_extended_frame:
                self._fast_rx[m.frame_id] = (name, fc.decode_checked, m.length)
        self._tel_limits = _dbc_limits(self.codec, "Pc104Telemetry")
        # the per-tick commands packed by the codec's generated clipping packers (values in this
        # order, saturated at the DBC limits: what np.clip + encode did, the same bytes)
        self._pack_dc = self._packer("DcMotorCmd", ["Tick", "Enable", *self._duty])
        self._pack_upper = self._packer("UpperBodyTarget", ["Tick", *self._target])
        self._tel_names = [n for n, _, _ in self._tel_limits if n != "Tick"]
        self._pack_tel = self._packer("Pc104Telemetry", ["Tick", *self._tel_names])
        self._p99_us = 0.0              # LoopTimeP99 of the status frame, refreshed every 100 ms
        self._status_count = 0
        self._nan_warned = False

    # --- read --------------------------------------------------------------------------------
    def _decode(self, frame: can.Message) -> tuple[str, dict[str, float]] | None:
        """codec.decode(frame), the same result and counts, ~2 us less for the per-tick frames."""
        fast = self._fast_rx.get(frame.arbitration_id)
        if fast is not None and not (frame.is_extended_id or frame.is_error_frame or frame.is_remote_frame):
            name, decode, length = fast
            data = frame.data
            if len(data) == length:
                values, bad = decode(data)
                if bad is None:
                    self.codec.decoded += 1
                    return name, values
        return self.codec.decode(frame)   # counts what is wrong with it

    def _handle(self, frame: can.Message) -> str | None:
        decoded = self._decode(frame)
        if decoded is None:
            return None
        name, values = decoded
        if name in FEEDBACK:
            tick = int(values["Tick"])
            prev = self.latest.get(name)
            if prev is None or tick >= prev[0]:
                self.latest[name] = (tick, values)
                self.arrived_at[name] = self._period
                watch = self._frozen_watch.get(name)
                if watch is not None:
                    readings = watch[0](values)
                    watch[2] = watch[2] + 1 if readings == watch[1] else 0
                    watch[1] = readings
                    if watch[2] >= FROZEN_FRAMES:    # stuck: the frame is not fresh feedback
                        self.frozen_frames[name] += 1
                        return name
                self.updated_at[name] = self._period
        return name

    def _stale(self) -> tuple[str, ...]:
        u, k, lim = self.updated_at, self._period, self.stale_periods
        if len(u) == 3 and k - min(u.values()) < lim:
            return ()
        return tuple(n for n in FEEDBACK if n not in u or k - u[n] >= lim)

    def _sensors(self, tick: int, t: float) -> Sensors:
        latest = self.latest
        stale = self._stale()
        try:       # every tick but the first few: all three are there (itemgetter: one C call each)
            enc = self._get_pos(latest["EncoderFeedback"][1])
            fsr = self._get_fsr(latest["FsrFeedback"][1])
            imu = self._get_imu(latest["ImuFeedback"][1])
        except KeyError:
            def vals(name: str, names: list[str]) -> list[float]:
                d = latest[name][1] if name in latest else {}
                return [d.get(n, 0.0) for n in names]
            enc = vals("EncoderFeedback", self._pos)
            fsr = vals("FsrFeedback", self._fsr)
            imu = vals("ImuFeedback", _IMU_SIGNALS)
        # dtypes as the values come (the codec gives FSR counts as ints: the estimator indexes by them)
        imu_a = np.array(imu)
        return Sensors(tick=tick, t=t, leg_q=np.array(enc), fsr_counts=np.array(fsr),
                       gyro=imu_a[:3], acc=imu_a[3:], stale=stale)

    # --- update + write ----------------------------------------------------------------------
    def _step(self, tick: int, t: float, fb_tick: int) -> None:
        """Compute and send the answer for one period; `fb_tick` is the feedback tick echoed."""
        sensors = self._sensors(fb_tick, t)
        self.timer.start()
        needed = [n for n in sensors.stale if n not in self.runs_without]
        for n in sensors.stale:
            self.stale_ticks[n] += 1
        if needed:
            if self.node_mode != MODE_SAFE:
                log.warning("tick %d: stale feedback %s -> SAFE mode", tick, ", ".join(sensors.stale))
            self.node_mode = MODE_SAFE
            cmd = self.controller.safe(sensors)
        else:
            if self.node_mode == MODE_SAFE:
                log.warning("tick %d: feedback fresh again -> RUN", tick)
            self.node_mode = MODE_RUN
            cmd = self.controller.update(sensors)
        self.timer.stop()
        self._write(tick, fb_tick, cmd)
        self.ticks_computed += 1
        self.last_tick = tick
        row: dict[str, Any] = {"tick": tick, "fb_tick": fb_tick, "mode": self.node_mode,
                               "leg_q": sensors.leg_q, "fsr_counts": sensors.fsr_counts,
                               "duty": cmd.duty, "upper_targets": cmd.upper_targets}
        row.update(cmd.log)
        self.runlog.append(row)

    def _send(self, name: str, signals: dict[str, float]) -> None:
        send_message(self.bus, self.codec, name, signals)

    def _packer(self, name: str, order: list[str]) -> tuple[Any, dict[str, Any]] | None:
        """(pack(*values) -> payload, can.Message arguments) of a message, None without a fast codec."""
        fc = self.codec.fast_codec(name)
        if fc is None:
            return None
        m = self.codec.message(name)
        return fc.clipped_packer(order, positional=True), dict(
            arbitration_id=m.frame_id, is_extended_id=m.is_extended_frame, is_fd=bool(m.is_fd),
            bitrate_switch=brs_of(m, self.codec.db) and bool(m.is_fd))

    def _send_packed(self, packer: tuple[Any, dict[str, Any]], *values: Any) -> None:
        pack, fields = packer
        data = pack(*values)
        send_frame(self.bus, can.Message(data=data, dlc=len(data), **fields))

    def _write(self, tick: int, fb_tick: int, cmd: Command) -> None:
        enable = int(bool(cmd.enable) and self.node_mode != MODE_INIT)   # SAFE may brake (enabled, duty 0)
        if self._pack_dc is not None:          # duties saturated at the DBC's [-1, 1] by the packer
            d = cmd.duty
            duty = d.tolist() if isinstance(d, np.ndarray) else d
            total = sum(duty)
            if total != total:                 # a nan duty (the packer would read -1): motors off
                self._nan_command("duty", tick)
                duty, enable = [0.0] * len(self._duty), 0
            self._send_packed(self._pack_dc, fb_tick, enable, *duty)
        else:
            sig = dict(zip(self._duty, _clip_list(cmd.duty, 1.0)))    # np.clip(duty, -1, 1)
            sig["Tick"] = fb_tick
            sig["Enable"] = enable
            self._send("DcMotorCmd", sig)
        if tick % UPPER_PERIOD_TICKS == 0:
            self._upper = np.asarray(cmd.upper_targets, dtype=float)
            if self._pack_upper is not None:   # saturated at the DBC's +-3.2767 rad
                if np.isnan(self._upper).any():    # not sent: the Atmega holds the last targets
                    self._nan_command("upper-body target", tick)
                else:
                    self._send_packed(self._pack_upper, fb_tick, *self._upper.tolist())
            else:
                tgt = dict(zip(self._target, _clip_list(self._upper, 3.2767)))
                tgt["Tick"] = fb_tick
                self._send("UpperBodyTarget", tgt)
        if tick % STATUS_PERIOD_TICKS == STATUS_PHASE_TICKS:
            tel = cmd.telemetry
            if tel and self._pack_tel is not None:     # saturated at the DBC limits, 0 where absent
                get = tel.get
                self._send_packed(self._pack_tel, fb_tick, *[get(n, 0.0) for n in self._tel_names])
            elif tel:
                tel = {k: float(v) for k, v in tel.items()}
                tel["Tick"] = fb_tick
                self._send("Pc104Telemetry", _clip_to_limits(self._tel_limits, tel))
            self._send_status(fb_tick)

    def _nan_command(self, what: str, tick: int) -> None:
        if not self._nan_warned:
            log.warning("tick %d: controller gave a nan %s: motors disabled / target not sent "
                        "(warned once)", tick, what)
            self._nan_warned = True

    def _send_status(self, tick: int) -> None:
        stale = self._stale() if self.node_mode != MODE_INIT else ()
        if self._status_count % 10 == 0:    # a percentile over the last 1000 periods: ~10 us
            self._p99_us = min(self.timer.p99_us(), 65535)
        self._status_count += 1
        self._send("Pc104Status", {
            "Tick": max(tick, 0), "Mode": self.node_mode,
            "Controller": CONTROLLER_IDS.get(self.controller.name, 0),
            "StaleEncoder": int("EncoderFeedback" in stale), "StaleFsr": int("FsrFeedback" in stale),
            "StaleImu": int("ImuFeedback" in stale),
            "DeadlineMisses": min(self.deadline_misses, 65535),
            "Malformed": min(self.codec.malformed, 65535), "Unknown": min(self.codec.unknown, 65535),
            "LoopTimeP99": self._p99_us})

    # --- loops -------------------------------------------------------------------------------
    def run(self) -> dict[str, Any]:
        """Run until stopped (signal, plant gone); returns and writes the summary."""
        self.stop.install()
        # what is built by now (model, plan, DBC: ~10^5 objects) lives as long as the process: out
        # of the collector's sight, so its full collections do not rescan it while time runs
        # (replayed tilt-board: ~10 us per tick less, as with the collector off)
        gc.collect()
        gc.freeze()
        try:
            self._run_lockstep()   # both modes: the task is released by SimTick (see module doc)
        finally:
            self.runlog.write()
            summary = self.summary()
            write_summary(self.summary_path, summary)
        return summary

    def _announce_until_first(self, want: str) -> can.Message | None:
        """Before time starts: send INIT status every 100 ms so a run can see the node is up."""
        while not self.stop:
            self._send_status(0)
            deadline = time.monotonic() + 0.1
            while not self.stop and (remaining := deadline - time.monotonic()) > 0:
                frame = self.bus.recv(timeout=remaining)
                if frame is not None and self._handle(frame) == want:
                    return frame
        return None

    def _run_lockstep(self) -> None:
        """Follow the plant's ticks. While time runs the node is SCHED_FIFO (when permitted, at
        ``lockstep_priority``, below the plant's 10): in lockstep the plant waits for this node
        every tick, and a SCHED_OTHER PC104 on this shared 2-core machine waited for other
        processes' time slices before it could compute (plant's wait for DcMotorCmd p50 ~580 us
        against ~80 us FIFO, measured). It blocks on the bus between ticks, so it holds a core
        only while it computes; it drops back to SCHED_OTHER when the run ends."""
        clock = LockstepClock(1e-3)
        frame: can.Message | None = self._announce_until_first("SimTick")
        if frame is None:
            return
        fifo = self.lockstep_priority > 0 and enable_realtime(self.lockstep_priority, quiet=True).fifo
        try:
            self._follow_ticks(clock, frame)
        finally:
            self.timer.mark_end()
            if fifo:
                disable_realtime()

    def _follow_ticks(self, clock: LockstepClock, frame: can.Message | None) -> None:
        pending: int | None = None
        pending_since = 0.0
        monotonic = time.monotonic
        last_frame_wall = monotonic()
        tick_id = self.codec.message("SimTick").frame_id
        latest = self.latest
        enc_n, fsr_n, imu_n = FEEDBACK
        recv_timeout = self.feedback_timeout_s / 2
        while not self.stop:
            if frame is not None:
                last_frame_wall = monotonic()
                if frame.arbitration_id == tick_id and not frame.is_extended_id:
                    decoded = self._decode(frame)
                    if decoded is not None:
                        if decoded[1].get("Mode") == 2:  # STOPPING
                            self.stop.set("plant stopping")
                            break
                        k = int(decoded[1]["Tick"])
                        if pending is not None:     # previous tick never completed
                            self._complete(pending, clock, timed_out=True)
                        if clock.on_tick(k):
                            pending, pending_since = k, monotonic()
                            self._period = k
                else:
                    self._handle(frame)  # feedback is stored; bad frames are counted
            if pending is not None:
                e, f, i = latest.get(enc_n), latest.get(fsr_n), latest.get(imu_n)
                if (e is not None and f is not None and i is not None and
                        e[0] >= pending and f[0] >= pending and i[0] >= pending) or self._arrived_but_gone(pending):
                    self._complete(pending, clock, timed_out=False)
                    pending = None
                elif frame is None and monotonic() - pending_since > self.feedback_timeout_s:
                    # judged only once the queue is empty (the last recv timed out): after a stall
                    # of this process the feedback is already queued, and answering from the last
                    # values would break lockstep determinism for nothing
                    self._complete(pending, clock, timed_out=True)
                    pending = None
            frame = self.bus.recv(timeout=recv_timeout)
            if frame is None and monotonic() - last_frame_wall > self.lost_plant_s:
                log.warning("no frame for %.1f s: plant gone, stopping", self.lost_plant_s)
                self.stop.set("plant silent")

    def _arrived_but_gone(self, k: int) -> bool:
        """Tick k's feedback is in, but for kinds gone quiet (no frame at all for the stale
        periods), which are not waited for again until they send again, as the plant does not
        wait for an absent node. Without this every tick of a dropout cost the feedback timeout
        (50 ms of wall clock in lockstep, a late answer in real time). Deterministic: which
        kinds are gone follows the ticks, and one sender's frames arrive in order, so a kind
        that comes back at tick j is seen at the same tick in every run."""
        u, latest, lim = self.arrived_at, self.latest, self.stale_periods
        gone = 0
        for n in FEEDBACK:
            got = latest.get(n)
            if got is not None and got[0] >= k:
                continue
            if n not in u or self._period - u[n] < lim:
                return False          # expected: wait for it (or its timeout)
            gone += 1
        return gone < len(FEEDBACK)   # something of tick k came

    def _complete(self, k: int, clock: LockstepClock, timed_out: bool) -> None:
        if timed_out:
            self.feedback_timeouts += 1
            self.deadline_misses += 1
        self._step(k, clock.now(), k)

    def summary(self) -> dict[str, Any]:
        s: dict[str, Any] = {"node": "pc104", "mode": self.mode, "controller": self.controller.name,
                             "ticks": self.ticks_computed, "last_tick": self.last_tick,
                             "deadline_misses": self.deadline_misses,
                             "feedback_timeouts": self.feedback_timeouts,
                             "stale_ticks": dict(self.stale_ticks), "frozen_frames": dict(self.frozen_frames),
                             **loop_summary(self.codec, self.timer, self.stop)}
        return s


def _clip_to_dbc(codec: Codec, message: str, signals: dict[str, float]) -> dict[str, float]:
    """Telemetry is informative: saturate it at the DBC limits rather than refuse to send it."""
    return _clip_to_limits(_dbc_limits(codec, message), signals)


def _dbc_limits(codec: Codec, message: str) -> list[tuple[str, float | None, float | None]]:
    """(signal, minimum, maximum) of a message in DBC order (None where the DBC gives none)."""
    return [(s.name, s.minimum, s.maximum) for s in codec.message(message).signals]


def _clip_to_limits(limits: list[tuple[str, float | None, float | None]],
                    signals: dict[str, float]) -> dict[str, float]:
    out = {}
    for name, lo, hi in limits:
        if name in signals:
            v = signals[name]
            out[name] = float(min(max(v, v if lo is None else lo), v if hi is None else hi))
        else:
            out[name] = 0.0
    return out


def _clip_list(values: Any, limit: float) -> list[float]:
    """np.clip(values, -limit, limit).tolist() for a short vector, in python (nan passes through)."""
    vals = np.asarray(values, dtype=float).tolist() if isinstance(values, np.ndarray) else values
    lo = -limit
    return [lo if v < lo else (limit if v > limit else v) for v in vals]
