"""What both firmware nodes need around their loop: stop signals, compute-time stats, the run log.

Kept apart from the loops so the PC104 and Atmega nodes share one implementation.
"""
from __future__ import annotations

import json
import logging
import signal
import threading
import time
from pathlib import Path
from typing import Any

import can
import numpy as np

log = logging.getLogger(__name__)


class StopFlag:
    """Set by SIGTERM/SIGINT (or by code); a node loop checks it once per frame or period."""

    def __init__(self) -> None:
        self._event = threading.Event()
        self._set = False        # what bool() reads: a node's loop asks once per frame
        self.reason = ""

    def install(self) -> "StopFlag":
        def handler(signum: int, _frame: Any) -> None:
            self.set(signal.Signals(signum).name)
        if threading.current_thread() is threading.main_thread():
            signal.signal(signal.SIGTERM, handler)
            signal.signal(signal.SIGINT, handler)
        return self

    def set(self, reason: str) -> None:
        self.reason = self.reason or reason
        self._set = True
        self._event.set()

    def __bool__(self) -> bool:
        return self._set

    def wait(self, timeout_s: float) -> bool:
        """Sleep up to `timeout_s` wall seconds, less if the flag is set meanwhile; True if set."""
        return self._event.wait(timeout_s)


class ComputeTimer:
    """Compute time of a periodic task, for the p99 in status frames and the summary."""

    def __init__(self, window: int = 1000, cpu_at_each_stop: bool = True) -> None:
        """cpu_at_each_stop=False: the loop's end is marked by mark_end() instead of every
        stop() (process_time() is a system call here, ~1.4 us)."""
        self._buf = np.zeros(window)
        self._cpu_each = cpu_at_each_stop
        self._n = 0
        self._all: list[float] = []
        self._t0 = 0.0
        self._cpu0: float | None = None   # process CPU time at the first period's start ...
        self._cpu1 = 0.0                   # ... and at the last one's end

    def start(self) -> None:
        if self._cpu0 is None:
            self._cpu0 = time.process_time()
        self._t0 = time.perf_counter()

    def stop(self) -> float:
        dt = time.perf_counter() - self._t0
        if self._cpu_each:
            self._cpu1 = time.process_time()
        self._buf[self._n % len(self._buf)] = dt
        self._n += 1
        self._all.append(dt)
        return dt

    def mark_end(self) -> None:
        """The end of the loop, for loop_cpu_s (when stop() does not record it)."""
        if self._cpu0 is not None:
            self._cpu1 = time.process_time()

    def p99_us(self) -> float:
        """np.percentile(window, 99) (linear method) from a partition: the status frame wants it
        every 10 ms, and a full percentile cost ~80-180 us there, a fifth of a lockstep tick."""
        v = self._buf[:min(self._n, len(self._buf))]
        n = len(v)
        if n == 0:
            return 0.0
        idx = 0.99 * (n - 1)
        lo = int(idx)
        hi = min(lo + 1, n - 1)
        part = np.partition(v, [lo, hi])
        a, b, t = float(part[lo]), float(part[hi]), idx - lo
        val = b - (b - a) * (1.0 - t) if t >= 0.5 else a + (b - a) * t   # numpy's _lerp
        return val * 1e6

    def summary(self) -> dict[str, float]:
        """Compute time p50/p99 and ``loop_cpu_s``: the process's CPU time from the start of its
        first period to the end of its last (receiving, decoding, computing, sending; start-up and
        writing the log at the end excluded)."""
        if not self._all:
            return {"compute_p50_us": 0.0, "compute_p99_us": 0.0, "loop_cpu_s": 0.0}
        v = np.asarray(self._all)
        return {"compute_p50_us": float(np.median(v) * 1e6), "compute_p99_us": float(np.percentile(v, 99) * 1e6),
                "loop_cpu_s": self._cpu1 - (self._cpu0 or 0.0)}


class RunLog:
    """Per-tick firmware log: rows of scalars/arrays, written once as .npz (keys -> stacked arrays)."""

    def __init__(self, path: str | Path | None) -> None:
        self.path = Path(path) if path else None
        self._rows: list[dict[str, Any]] = []

    def append(self, row: dict[str, Any]) -> None:
        if self.path is not None:
            self._rows.append(row)

    def write(self) -> None:
        if self.path is None or not self._rows:
            return
        keys: dict[str, Any] = {}
        for r in self._rows:                  # every key any row has; its first value's shape
            for k, v in r.items():
                keys.setdefault(k, v)
        arrays = {}
        for k, first in keys.items():         # rows without a key (e.g. SAFE ticks) get NaN there
            fill = np.full(np.shape(first), np.nan)
            arrays[k] = np.asarray([r[k] if k in r else fill for r in self._rows], dtype=float)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        np.savez_compressed(self.path, **arrays)
        log.info("wrote %s (%d ticks)", self.path, len(self._rows))


def send_message(bus: Any, codec: Any, name: str, signals: dict[str, float]) -> None:
    """Encode and send one DBC message; a bus error is logged, never raised into a node's loop."""
    try:
        bus.send(codec.encode(name, signals))
    except can.CanError as exc:
        log.warning("send %s failed: %s", name, exc)


def send_frame(bus: Any, msg: can.Message) -> None:
    """send_message for a frame already built."""
    try:
        bus.send(msg)
    except can.CanError as exc:
        log.warning("send 0x%03X failed: %s", msg.arbitration_id, exc)


def loop_summary(codec: Any, timer: ComputeTimer, stop: StopFlag) -> dict[str, Any]:
    """The part of a node's end-of-run summary every node shares: frames, stop reason, compute time."""
    return {"frames": {"decoded": codec.decoded, **codec.error_summary()}, "stop_reason": stop.reason,
            **timer.summary()}


def acceptance_filters(codec: Any, node: str) -> list[dict[str, Any]]:
    """python-can filters that pass exactly the DBC messages `node` is a receiver of.

    A CAN controller's acceptance filter: the node never wakes for the rest of the bus. Where
    the interface filters below the node (SocketCAN in the kernel; the embedded bus at the
    sender) that saves the node's CPU for each frame it does not need: for the Atmega, about
    4 of every 5 frames of a 1 ms tick. Frames with IDs the DBC does not define are then not seen
    (and not counted) by the node, as on a filtered controller."""
    out = []
    for m in codec.db.messages:
        if node in (m.receivers or ()):
            out.append({"can_id": m.frame_id, "can_mask": 0x1FFFFFFF if m.is_extended_frame else 0x7FF,
                        "extended": bool(m.is_extended_frame)})
    return out


def write_summary(path: str | Path | None, summary: dict[str, Any]) -> None:
    if path:
        Path(path).parent.mkdir(parents=True, exist_ok=True)
        Path(path).write_text(json.dumps(summary, indent=2, default=float))
