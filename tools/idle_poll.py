"""Keep every CPU busy at idle priority during a real-time run, so that a virtual CPU never halts.

Why: on a virtual machine an idle vCPU executes HLT and the hypervisor takes the physical core
away (this VM: Firecracker, cpuidle driver "none", so every idle period is a halt). Waking it
again costs a VM entry, and the node that wakes finds its caches cold: a real-time plant that
sleeps between its 1 ms ticks paid ~60 % more for its physics step than one stepped back to back.
The usual cure is the kernel's idle=poll or the KVM guest's haltpoll cpuidle driver; neither can
be switched on from a process, so this module does the same from user space: one busy loop per
CPU, pinned, at SCHED_IDLE. SCHED_IDLE runs only when no other task on that CPU wants to, and any
wake-up preempts it at once, so it takes no time from the plant or the firmware; what it changes
is that their CPU is never halted.
Measured (tilt-board, 10 s real time, 5 interleaved pairs, 2026-12-14): CPU per 1 ms tick plant
680-724 -> 536-591 us, PC104 404-424 -> 284-316 us, physics step p50 417-449 -> 343-376 us;
DcMotorCmd deadline misses 1.05-9.46 % -> 0.26-2.51 % (4 of 5 runs below 1 %, none without).
In lockstep the nodes hardly sleep, and the polling changed nothing (stack 1.95 / 1.96x without,
1.84 / 1.92x with), so `hurohil run` polls only in real time. The cost: both CPUs show 100 %
busy for the length of the run (the hypervisor sees a busy guest), and on a contended host that
is worse than halting, so each poller backs off while the host steals (StealGovernor).
Run by IdlePoller as ``python -m tools.idle_poll CPU PARENT_PID`` (one process per CPU: a polling thread
would take the GIL from the recorder in the run process).
"""
from __future__ import annotations

import ctypes
import os
import signal
import subprocess
import sys
import time
from typing import Iterable

_PR_SET_PDEATHSIG = 1
_SPINS = 20_000          # busy-loop iterations between checks that the parent still runs (~0.3 ms)
WINDOW_S = 0.5           # steal is judged over windows of this length (/proc/stat: 10 ms ticks)
STEAL_BACKOFF = 0.05     # a polling window with this share of steal: the host is contended ...
BACKOFF_S = 2.0          # ... so halt like an idle CPU for this long, then poll again


def _die_with_parent() -> None:
    """SIGTERM when the parent dies (Linux); the getppid() check in poll() covers the rest."""
    try:
        ctypes.CDLL(None, use_errno=True).prctl(_PR_SET_PDEATHSIG, int(signal.SIGTERM), 0, 0, 0)
    except (OSError, AttributeError):
        pass


def cpu_times(cpu: int | None = None) -> list[int] | None:
    """One line of /proc/stat: all CPUs' ('cpu', the default) or CPU `cpu`'s counters (jiffies:
    user nice system idle iowait irq softirq steal ...), or None where there is none."""
    name = "cpu" if cpu is None else f"cpu{cpu}"
    try:
        with open("/proc/stat") as f:
            for line in f:
                parts = line.split()
                if parts and parts[0] == name:
                    return [int(v) for v in parts[1:]]
    except (OSError, ValueError):
        pass
    return None


def steal_pct(before: list[int] | None, after: list[int] | None) -> float | None:
    """Share of the CPU time between two cpu_times() that the hypervisor gave to others (%)."""
    if not before or not after or len(before) < 8 or len(after) < 8:
        return None
    total = sum(after) - sum(before)
    return 100.0 * (after[7] - before[7]) / total if total > 0 else 0.0


class StealGovernor:
    """Whether to keep polling: not while the hypervisor steals STEAL_BACKOFF of a polling window.

    Why: polling pays while the host has room (this VM, hypervisor steal 0-4 % while halting: a
    bare 1 ms loop woke p99 93-1227 us late halting, 34-70 us polling, and the steal itself fell
    to 0-0.5 %, most of it having been the halted vCPU's wake-ups). On a contended host (15 %
    steal halting) a vCPU that never idles is preempted for whole host time slices instead: p99
    9.6-10.6 ms and 22-25 % steal while polling. So a window with that much steal ends the
    polling for BACKOFF_S; then it tries again."""

    def __init__(self, threshold: float = STEAL_BACKOFF) -> None:
        self.threshold = threshold
        self.backoffs = 0

    def keep_polling(self, before: list[int] | None, after: list[int] | None) -> bool:
        """From two cpu_times() of the polled CPU around a window of polling."""
        steal = steal_pct(before, after)
        if steal is not None and steal >= 100.0 * self.threshold:
            self.backoffs += 1
            return False
        return True


def poll(cpu: int | None, parent: int, window_s: float = WINDOW_S, backoff_s: float = BACKOFF_S) -> None:
    """Busy-loop on `cpu` (None: anywhere) at SCHED_IDLE until `parent` is no longer our parent,
    halting for backoff_s whenever a window_s of polling saw the host steal (StealGovernor)."""
    if cpu is not None:
        try:
            os.sched_setaffinity(0, {cpu})
        except (OSError, ValueError):
            cpu = None               # a cpuset without that CPU: poll wherever we are allowed
    try:
        os.sched_setscheduler(0, os.SCHED_IDLE, os.sched_param(0))
    except (OSError, AttributeError):
        os.nice(19)                  # no SCHED_IDLE (not Linux): the next best thing
    getppid, monotonic = os.getppid, time.monotonic
    governor = StealGovernor()
    while getppid() == parent:
        before = cpu_times(cpu)
        end = monotonic() + window_s
        while monotonic() < end and getppid() == parent:
            for _ in range(_SPINS):
                pass
        if not governor.keep_polling(before, cpu_times(cpu)):
            end = monotonic() + backoff_s
            while monotonic() < end and getppid() == parent:
                time.sleep(0.1)


class IdlePoller:
    """One SCHED_IDLE busy-loop process per CPU this process may use, for the length of a with-block."""

    def __init__(self, cpus: Iterable[int] | None = None) -> None:
        if cpus is None:
            try:
                cpus = os.sched_getaffinity(0)
            except AttributeError:
                cpus = range(os.cpu_count() or 1)
        self.cpus = sorted(cpus)
        self.procs: list[subprocess.Popen[bytes]] = []

    def start(self) -> "IdlePoller":
        for cpu in self.cpus:
            self.procs.append(subprocess.Popen([sys.executable, "-m", "tools.idle_poll", str(cpu), str(os.getpid())],
                                               stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                                               stderr=subprocess.DEVNULL, start_new_session=True))
        return self

    def stop(self) -> None:
        """Stop the pollers (idempotent)."""
        for p in self.procs:
            if p.poll() is None:
                p.terminate()
        for p in self.procs:
            try:
                p.wait(timeout=2)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
        self.procs = []

    def __enter__(self) -> "IdlePoller":
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()


def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else argv
    # the parent's pid from the command line, not getppid() now: a parent that died while this
    # process started would otherwise be taken for init and polled after forever
    parent = int(args[1]) if len(args) > 1 else os.getppid()
    _die_with_parent()
    signal.signal(signal.SIGINT, signal.SIG_IGN)   # the run stops us; a terminal's Ctrl-C is its to handle
    try:
        poll(int(args[0]) if args else None, parent)
    except KeyboardInterrupt:
        pass
    return 0


if __name__ == "__main__":
    sys.exit(main())
