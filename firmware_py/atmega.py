"""The Atmega servo controller as a CAN node: 20 ms loop, upper-body targets -> RC servo pulse widths.

Lockstep: the 20 ms task of slot k runs when UpperBodyTarget(Tick=k) arrives (the PC104 sends it
at every 20th tick) and answers ServoPulse(Tick=k) at once, which the plant latches for the next
20 ms period. Real time: the same, released by the targets (the PC104's are released by SimTick),
so the pulses of slot k follow the targets of slot k whatever the host's clock phase. Targets older than ``stale_periods`` (3) periods: the node keeps sending the last pulses
(servos hold) and reports StaleTargets in AtmegaStatus (every 100 ms).
"""
from __future__ import annotations

import logging
import time
from typing import Any, Protocol

import can
import numpy as np

from bus.clock import disable_realtime, enable_realtime
from bus.codec import Codec, signal_names
from firmware_py.node_runtime import ComputeTimer, RunLog, StopFlag, loop_summary, send_message, write_summary

log = logging.getLogger(__name__)

PERIOD_S = 0.020
STATUS_EVERY = 5            # periods: 100 ms
NAP_FRACTION = 0.6          # lockstep: nap through this share of the last 20-tick interval ...
NAP_MAX_S = 0.002           # ... in naps of at most this long, draining the bus after each
MODE_INIT, MODE_RUN, MODE_SAFE = 0, 1, 2


class PulseConverter(Protocol):
    """Target angles (rad, DBC order) -> (pulse widths us, commanded angles rad), with limits,
    trims and rate limits (firmware_py.servo_map.ServoMapper)."""

    rate_limited_frames: int

    def update(self, target_rad: np.ndarray) -> tuple[np.ndarray, np.ndarray]: ...


class AtmegaNode:
    def __init__(self, bus: can.BusABC, converter: PulseConverter, *, codec: Codec | None = None,
                 mode: str = "lockstep", stale_periods: int = 3, lost_pc104_s: float = 5.0,
                 log_path: str | None = None, summary_path: str | None = None,
                 stop: StopFlag | None = None, lockstep_priority: int = 8) -> None:
        self.bus = bus
        self.codec = codec or Codec()
        self.converter = converter
        self.mode = mode
        self.stale_periods = stale_periods
        self.lost_pc104_s = lost_pc104_s
        self.stop = stop or StopFlag()
        self.lockstep_priority = lockstep_priority   # SCHED_FIFO while time runs in lockstep; 0: off
        self.runlog = RunLog(log_path)
        self.summary_path = summary_path
        self.timer = ComputeTimer()
        self._target = signal_names(self.codec, "UpperBodyTarget", "Target")
        self._pulse = signal_names(self.codec, "ServoPulse", "Pulse")
        self.targets: np.ndarray | None = None
        self.target_tick = -1
        self.pulses: np.ndarray | None = None
        self.commanded: np.ndarray | None = None
        self.node_mode = MODE_INIT
        self.periods = 0
        self.deadline_misses = 0
        self._since_target = 0

    def _handle(self, frame: can.Message) -> str | None:
        decoded = self.codec.decode(frame)
        if decoded is None:
            return None
        name, values = decoded
        if name == "UpperBodyTarget":
            tick = int(values["Tick"])
            if tick > self.target_tick:
                self.target_tick = tick
                self.targets = np.array([values[n] for n in self._target])
                self._since_target = 0
                return name
            return None
        if name == "SimTick" and values.get("Mode") == 2:
            return "STOPPING"
        return name

    def _period(self, tick: int) -> None:
        """One 20 ms task: convert the targets, send the pulses (and status every 100 ms)."""
        self.timer.start()
        stale = self._since_target >= self.stale_periods
        if self.targets is not None and not stale:
            self.pulses, self.commanded = self.converter.update(self.targets)
            self.node_mode = MODE_RUN
        elif stale and self.node_mode == MODE_RUN:
            log.warning("targets stale for %d periods: holding the last pulses", self._since_target)
            self.node_mode = MODE_SAFE
        self.timer.stop()
        if self.pulses is not None:
            sig = {n: float(np.clip(p, 500.0, 2500.0)) for n, p in zip(self._pulse, self.pulses)}
            sig["Tick"] = max(self.target_tick, 0)
            self._send("ServoPulse", sig)
            self.runlog.append({"tick": self.target_tick, "pulses": np.asarray(self.pulses, float),
                                "targets": self.targets.copy() if self.targets is not None else np.zeros(16),
                                "commanded": self.commanded if self.commanded is not None else np.zeros(16)})
        if self.periods % STATUS_EVERY == 0:
            self._send_status(tick)
        self.periods += 1
        self._since_target += 1

    def _send(self, name: str, signals: dict[str, float]) -> None:
        send_message(self.bus, self.codec, name, signals)

    def _send_status(self, tick: int) -> None:
        self._send("AtmegaStatus", {
            "Tick": max(tick, 0), "Mode": self.node_mode,
            "StaleTargets": int(self.node_mode == MODE_SAFE),
            "RateLimited": min(self.converter.rate_limited_frames, 65535),
            "Malformed": min(self.codec.malformed, 65535), "Unknown": min(self.codec.unknown, 65535),
            "DeadlineMisses": min(self.deadline_misses, 65535)})

    def run(self) -> dict[str, Any]:
        self.stop.install()
        try:
            self._run_lockstep()   # both modes: the task is released by UpperBodyTarget (module doc)
        finally:
            self.runlog.write()
            summary = self.summary()
            write_summary(self.summary_path, summary)
        return summary

    def _wait_first_target(self) -> bool:
        """Before time starts: INIT status every 100 ms, until the first targets arrive. Once a
        SimTick is on the bus time has started, and the node waits for its targets silently: an
        INIT status sent then would carry Tick 0 next to the first period's own status (a
        repeated frame in the trace, seen when the PC104 was slow to send its first targets)."""
        started = False
        while not self.stop:
            if not started:
                self._send_status(0)
            deadline = time.monotonic() + 0.1
            while not self.stop and (remaining := deadline - time.monotonic()) > 0:
                frame = self.bus.recv(timeout=remaining)
                name = None if frame is None else self._handle(frame)
                if name == "UpperBodyTarget":
                    return True
                started = started or name == "SimTick"
        return False

    def _run_lockstep(self) -> None:
        """Answer each UpperBodyTarget at once. Between two targets (20 ticks) nothing else is
        for this node, but every frame on the bus wakes it (the embedded bus, like a CAN
        controller without acceptance filters, hands it every frame: ~5 a tick): so after a
        target it naps through NAP_FRACTION of the shorter of the last two target intervals, in naps
        of at most NAP_MAX_S each followed by draining what queued up, then waits frame by
        frame for the next target. The answers, their ticks and what the node counts are the
        same; only how often it wakes changes (host scheduling; the interval adapts to the
        lockstep speed, and a target that comes early waits at most one nap)."""
        if not self._wait_first_target():
            return
        # SCHED_FIFO (when permitted; below the PC104's 9 and the plant's 10) while time runs:
        # the plant waits for this node's pulses every 20 ticks, and with the plant and the PC104
        # FIFO a SCHED_OTHER Atmega was starved for 0.5 s once under heavy load (a missed
        # ServoPulse). It naps or blocks between targets, so it holds a core only microseconds.
        fifo = self.lockstep_priority > 0 and enable_realtime(self.lockstep_priority, quiet=True).fifo
        try:
            self._follow_targets()
        finally:
            if fifo:
                disable_realtime()

    def _follow_targets(self) -> None:
        self._period(self.target_tick)
        last = time.monotonic()
        intervals = [1.0, 1.0]            # wall seconds between the last three targets
        nap_until = last
        stop, recv = self.stop, self.bus.recv
        while not stop:
            now = time.monotonic()
            napping = now < nap_until
            if napping:
                stop.wait(min(NAP_MAX_S, nap_until - now))
            frame = recv(timeout=0 if napping else 0.1)
            if frame is None and not napping and time.monotonic() - last > self.lost_pc104_s:
                stop.set("PC104 silent")
            while frame is not None:          # everything queued (one frame unless napping)
                name = self._handle(frame)
                if name == "UpperBodyTarget":
                    now = time.monotonic()
                    intervals = [intervals[1], now - last]
                    last = now
                    self._period(self.target_tick)
                    # the shorter of the last two: one stall does not make the next nap long
                    est = min(intervals)
                    nap_until = now + NAP_FRACTION * est if est < 0.5 else now
                    napping = False
                elif name == "STOPPING":
                    stop.set("plant stopping")
                    break
                frame = recv(timeout=0) if napping else None

    def summary(self) -> dict[str, Any]:
        s: dict[str, Any] = {"node": "atmega", "mode": self.mode, "periods": self.periods,
                             "deadline_misses": self.deadline_misses,
                             "rate_limited": self.converter.rate_limited_frames,
                             **loop_summary(self.codec, self.timer, self.stop)}
        return s
