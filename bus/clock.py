"""Clocks a node asks instead of calling time.time()/sleep() itself (DESIGN section 1).

One rule makes lockstep possible: a node never reads the wall clock directly, it asks its clock.
Three pieces, nothing about robots:

- :class:`PeriodicScheduler` (and :class:`WallClock` on top of it): sleep to *absolute* deadlines
  ``start + n * period`` on CLOCK_MONOTONIC (``clock_nanosleep(TIMER_ABSTIME)`` through libc when
  available, else ``time.sleep`` of the remainder), so lateness never accumulates into drift. A
  wake-up later than a whole period either catches up (the late periods run back to back, at most
  ``max_catch_up`` of them, which keeps a simulated clock in phase with the wall) or skips to the
  current period and counts the skipped ones as missed. Lateness is kept for p50/p99.
- :func:`enable_realtime`: SCHED_FIFO when the process may have it (root, CAP_SYS_NICE,
  RLIMIT_RTPRIO), else stays SCHED_OTHER and says why. Either way it asks for a 1 us timer slack
  (Linux adds 50 us to every sleep of a SCHED_OTHER thread by default).
- :class:`LockstepClock`: time that follows tick frames (tick k means k * period), for firmware
  nodes in lockstep; it never reads the wall clock, so a run is the same at any speed.

Measured here (DESIGN section 3): a 1 kHz CPython loop sleeping to absolute deadlines is late by
about 90 us p50 / 200 us p99 without SCHED_FIFO; quote p50/p99 and miss rates, never the max alone.
"""
from __future__ import annotations

import ctypes
import ctypes.util
import logging
import os
import time
from dataclasses import dataclass
from typing import Callable, Protocol

import numpy as np

log = logging.getLogger(__name__)

NS_PER_S = 1_000_000_000


class Clock(Protocol):
    """What a node asks for the time: the current period index and the time in seconds."""

    @property
    def tick(self) -> int: ...

    def now(self) -> float: ...


# --- absolute-deadline sleep -------------------------------------------------------------------

_CLOCK_MONOTONIC = 1
_TIMER_ABSTIME = 1


class _Timespec(ctypes.Structure):
    _fields_ = [("tv_sec", ctypes.c_long), ("tv_nsec", ctypes.c_long)]


def _libc_sleeper() -> Callable[[int], None] | None:
    """clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME) from libc, or None where there is none."""
    name = ctypes.util.find_library("c")
    if name is None or not hasattr(time, "CLOCK_MONOTONIC"):
        return None
    try:
        fn = ctypes.CDLL(name, use_errno=True).clock_nanosleep  # CDLL calls release the GIL
    except (OSError, AttributeError):
        return None
    fn.argtypes = [ctypes.c_int, ctypes.c_int, ctypes.POINTER(_Timespec), ctypes.POINTER(_Timespec)]
    fn.restype = ctypes.c_int
    ts = _Timespec()
    ref = ctypes.byref(ts)

    def sleep_until_ns(deadline_ns: int) -> None:
        ts.tv_sec, ts.tv_nsec = divmod(deadline_ns, NS_PER_S)
        while fn(_CLOCK_MONOTONIC, _TIMER_ABSTIME, ref, None) == 4:  # EINTR: a signal; sleep on
            pass
    return sleep_until_ns


def _portable_sleep_until_ns(deadline_ns: int) -> None:
    remaining = deadline_ns - time.monotonic_ns()
    if remaining > 0:
        time.sleep(remaining / NS_PER_S)


_SLEEP_UNTIL_NS: Callable[[int], None] = _libc_sleeper() or _portable_sleep_until_ns


def sleep_until_ns(deadline_ns: int) -> None:
    """Sleep until time.monotonic_ns() >= deadline_ns (returns at once if it already passed)."""
    if deadline_ns > time.monotonic_ns():
        _SLEEP_UNTIL_NS(deadline_ns)


# --- lateness statistics -----------------------------------------------------------------------

@dataclass(frozen=True)
class LatenessStats:
    """How late a periodic loop woke, over the periods it ran (p50/p99 over the last `window`)."""

    periods: int          # periods that ran
    missed: int           # periods skipped because the loop woke too late to run them
    caught_up: int        # periods run back to back after a late wake-up
    p50_us: float
    p99_us: float
    max_us: float

    @property
    def miss_rate(self) -> float:
        total = self.periods + self.missed
        return self.missed / total if total else 0.0

    def as_dict(self) -> dict[str, float]:
        return {"periods": self.periods, "missed": self.missed, "caught_up": self.caught_up,
                "miss_rate": self.miss_rate, "lateness_p50_us": self.p50_us,
                "lateness_p99_us": self.p99_us, "lateness_max_us": self.max_us}


class _Ring:
    """The last `size` samples, cheap to append from a 1 kHz loop."""

    def __init__(self, size: int) -> None:
        self.buf = np.zeros(size, dtype=np.int64)
        self.n = 0

    def append(self, value: int) -> None:
        self.buf[self.n % len(self.buf)] = value
        self.n += 1

    def values(self) -> np.ndarray:
        return self.buf[:min(self.n, len(self.buf))]


# --- wall-clock periodic scheduler -------------------------------------------------------------

class PeriodicScheduler:
    """Sleep to absolute deadlines ``start + n * period``; count late, caught-up and missed periods.

    ``wait()`` returns the index n of the period that starts now. After a wake-up more than one
    period late, up to ``max_catch_up`` overdue periods are returned back to back (no sleep), so a
    simulation stepped once per period stays in phase with the wall clock; periods beyond that are
    skipped and counted in ``missed`` (their indices are never returned).
    """

    def __init__(self, period_s: float, *, max_catch_up: int = 0, window: int = 65536,
                 now_ns: Callable[[], int] = time.monotonic_ns,
                 sleep_until: Callable[[int], None] | None = None) -> None:
        if period_s <= 0:
            raise ValueError(f"period must be > 0 s, got {period_s}")
        self.period_ns = int(round(period_s * NS_PER_S))
        self.max_catch_up = max(0, int(max_catch_up))
        self._now_ns = now_ns
        self._sleep_until = sleep_until or (sleep_until_ns if now_ns is time.monotonic_ns else None)
        if self._sleep_until is None:
            raise ValueError("a custom now_ns needs a matching sleep_until")
        self.start_ns: int | None = None
        self._next = 0                 # index of the next period to return
        self._behind = 0               # consecutive periods returned late (catch-up run)
        self.periods = 0
        self.missed = 0
        self.caught_up = 0
        self.last_late_ns = 0          # how late the period wait() last returned started (ns)
        self._lateness = _Ring(window)
        self._max_late = 0

    def deadline_ns(self, index: int) -> int:
        """Absolute start of period `index` (monotonic ns); the first wait() fixes period 0 at now."""
        assert self.start_ns is not None, "wait() has not run yet"
        return self.start_ns + index * self.period_ns

    def wait(self) -> int:
        """Block until the next period starts and return its index."""
        if self.start_ns is None:
            self.start_ns = self._now_ns()
        n = self._next
        deadline = self.start_ns + n * self.period_ns
        now = self._now_ns()
        if now < deadline:
            self._sleep_until(deadline)
            now = self._now_ns()
            self._behind = 0
        elif now >= deadline + self.period_ns:   # already into a later period
            current = (now - self.start_ns) // self.period_ns
            if self._behind < self.max_catch_up:
                self._behind += 1
                self.caught_up += 1
            else:                                # give up the overdue periods
                self.missed += int(current - n)
                n = int(current)
                deadline = self.start_ns + n * self.period_ns
                self._behind = 0
        else:
            self._behind = 0
        late = max(0, now - deadline)
        self.last_late_ns = late
        self._lateness.append(late)
        self._max_late = max(self._max_late, late)
        self.periods += 1
        self._next = n + 1
        return n

    def overran(self, index: int) -> bool:
        """Whether the work of period `index` ran past the start of the next period."""
        return self._now_ns() > self.deadline_ns(index + 1)

    def stats(self) -> LatenessStats:
        v = self._lateness.values()
        p50, p99 = (np.percentile(v, [50, 99]) / 1e3) if len(v) else (0.0, 0.0)
        return LatenessStats(self.periods, self.missed, self.caught_up, float(p50), float(p99),
                             self._max_late / 1e3)


class WallClock:
    """A node's clock in real time: tick n starts at n * period on the wall (monotonic) clock."""

    def __init__(self, period_s: float = 1e-3, *, max_catch_up: int = 0) -> None:
        self.period_s = period_s
        self.scheduler = PeriodicScheduler(period_s, max_catch_up=max_catch_up)
        self.tick = -1

    def wait_next(self) -> int:
        """Sleep to the next period boundary; return its tick (skipped ticks are counted missed)."""
        self.tick = self.scheduler.wait()
        return self.tick

    def now(self) -> float:
        """Seconds since tick 0 started (0 before the first wait_next)."""
        s = self.scheduler.start_ns
        return 0.0 if s is None else (time.monotonic_ns() - s) / NS_PER_S


# --- lockstep clock ----------------------------------------------------------------------------

class LockstepClock:
    """Time that follows tick frames: after tick k it is exactly k * period, whatever the wall says.

    ``on_tick(k)`` returns True for a new tick (k greater than the last one) and counts ticks
    jumped over (``skipped``) and stale or repeated tick frames (``stale``), which a node should
    ignore.
    """

    def __init__(self, period_s: float = 1e-3) -> None:
        self.period_s = period_s
        self.tick = -1
        self.skipped = 0
        self.stale = 0

    def on_tick(self, k: int) -> bool:
        if k <= self.tick:
            self.stale += 1
            return False
        if self.tick >= 0:
            self.skipped += k - self.tick - 1
        self.tick = k
        return True

    def now(self) -> float:
        """Simulated seconds: tick * period (0 before the first tick)."""
        return max(self.tick, 0) * self.period_s

    def due(self, every: int) -> bool:
        """Whether the current tick starts a period of `every` ticks (e.g. 20 for a 20 ms task)."""
        return self.tick >= 0 and self.tick % every == 0


# --- SCHED_FIFO --------------------------------------------------------------------------------

@dataclass(frozen=True)
class RealtimeResult:
    """What enable_realtime achieved; `reason` says why not when it did not."""

    fifo: bool
    priority: int
    timer_slack_ns: int | None
    reason: str

    def describe(self) -> str:
        return f"SCHED_FIFO priority {self.priority}" if self.fifo else f"SCHED_OTHER ({self.reason})"


_PR_SET_TIMERSLACK = 29


def _set_timer_slack(ns: int) -> int | None:
    name = ctypes.util.find_library("c")
    if name is None:
        return None
    try:
        libc = ctypes.CDLL(name, use_errno=True)
        ok = libc.prctl(_PR_SET_TIMERSLACK, ctypes.c_ulong(ns), 0, 0, 0) == 0
    except (OSError, AttributeError):
        return None
    return ns if ok else None


def enable_realtime(priority: int = 10, *, timer_slack_ns: int = 1000, quiet: bool = False) -> RealtimeResult:
    """Switch this process to SCHED_FIFO at `priority` when permitted; else log why and carry on.

    A modest priority (10 of 1..99) keeps kernel threads and the other nodes' I/O above us. The
    kernel's RT throttling (sched_rt_runtime_us, 95 % by default) still stops a runaway loop from
    freezing the machine. `quiet` skips the warning when it was already logged once.
    """
    slack = _set_timer_slack(timer_slack_ns)
    if not hasattr(os, "sched_setscheduler") or not hasattr(os, "SCHED_FIFO"):
        result = RealtimeResult(False, 0, slack, "this OS has no sched_setscheduler/SCHED_FIFO")
    else:
        try:
            lo, hi = os.sched_get_priority_min(os.SCHED_FIFO), os.sched_get_priority_max(os.SCHED_FIFO)
            prio = min(max(priority, lo), hi)
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(prio))
            result = RealtimeResult(True, prio, slack, "")
        except PermissionError:
            result = RealtimeResult(False, 0, slack, "not permitted: needs root, CAP_SYS_NICE or RLIMIT_RTPRIO")
        except OSError as exc:
            result = RealtimeResult(False, 0, slack, f"sched_setscheduler failed: {exc.strerror or exc}")
    if not result.fifo and not quiet:
        log.warning("real-time scheduling unavailable, running SCHED_OTHER: %s", result.reason)
    else:
        log.info("running %s", result.describe())
    return result


def disable_realtime() -> None:
    """Back to SCHED_OTHER (e.g. before a long blocking phase such as writing a log)."""
    if hasattr(os, "sched_setscheduler") and hasattr(os, "SCHED_OTHER"):
        try:
            os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
        except OSError:
            pass
