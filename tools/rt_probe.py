"""Real-time readiness of this machine: what `--mode realtime` can expect, measured, not guessed.

Why: in a wall-clock run the plant needs ~0.7 ms of CPU in every 1 ms period here
(benchmarks/realtime_misses.py), so whether it keeps its deadlines depends on how late a 1 ms
loop wakes, and on stalls of a virtual CPU, which no setting shows. The probe runs the plant's
own 1 ms loop (bus.clock.PeriodicScheduler, SCHED_FIFO when permitted) doing nothing for a while,
and reads the facts that matter: CPUs, SCHED_FIFO permission, the kernel's RT throttling, a
hypervisor and its steal time over the probe. It changes nothing it does not restore.
"""
from __future__ import annotations

import os
from pathlib import Path
from typing import Any

from bus.clock import PeriodicScheduler, disable_realtime, enable_realtime
from tools.idle_poll import cpu_times, steal_pct

PLANT_SLACK_US: float = 300.0
"""What a real-time plant period leaves for a late wake-up: 1 ms less the ~0.7 ms of CPU the
plant's iteration takes here (tilt-board, metrics cpu_per_tick_us 650-720 us, 2026-12-14)."""


def _read_int(path: str) -> int | None:
    try:
        return int(Path(path).read_text().split()[0])
    except (OSError, ValueError, IndexError):
        return None


def _scheduling() -> tuple[int, int] | None:
    """This process's (policy, priority), to put back after the probe."""
    try:
        return os.sched_getscheduler(0), os.sched_getparam(0).sched_priority
    except (AttributeError, OSError):
        return None


def _restore(policy: tuple[int, int] | None) -> None:
    if policy is None:
        disable_realtime()
        return
    try:
        os.sched_setscheduler(0, policy[0], os.sched_param(policy[1]))
    except OSError:
        disable_realtime()


def _hypervisor() -> bool | None:
    try:
        return any(line.startswith("flags") and " hypervisor" in line
                   for line in Path("/proc/cpuinfo").read_text().splitlines())
    except OSError:
        return None


def probe(duration_s: float = 2.0, period_s: float = 1e-3, priority: int = 10) -> dict[str, Any]:
    """Run an idle periodic loop for duration_s and report how late it woke, with the machine's
    scheduling facts. Lateness in us; steal_pct over the probe (None without /proc/stat)."""
    if not 0 < duration_s <= 60:
        raise ValueError(f"the probe's duration must be in (0, 60] s, got {duration_s}")
    policy = _scheduling()
    rt = enable_realtime(priority, quiet=True)
    before = cpu_times()
    sched = PeriodicScheduler(period_s)
    try:
        n_periods = int(round(duration_s / period_s))
        while sched.wait() < n_periods - 1:
            pass
    finally:
        if rt.fifo:
            _restore(policy)
    steal = steal_pct(before, cpu_times())
    st = sched.stats()
    return {
        "cpus": os.cpu_count(),
        "scheduling": rt.describe(),
        "sched_fifo": rt.fifo,
        "rt_runtime_us": _read_int("/proc/sys/kernel/sched_rt_runtime_us"),
        "rt_period_us": _read_int("/proc/sys/kernel/sched_rt_period_us"),
        "hypervisor": _hypervisor(),
        "steal_pct": steal,
        "duration_s": duration_s,
        "period_us": period_s * 1e6,
        **st.as_dict(),
        "plant_slack_us": PLANT_SLACK_US,
        "late_beyond_slack": st.p99_us > PLANT_SLACK_US,
    }


def verdict(r: dict[str, Any]) -> str:
    """One line on what a real-time run can expect, from a probe() result."""
    where = "on a virtual machine, " if r.get("hypervisor") else ""
    p99 = r["lateness_p99_us"]
    if r["late_beyond_slack"]:
        return (f"{where}a 1 ms loop woke p99 {p99:.0f} us late (max {r['lateness_max_us']:.0f} us): beyond the "
                f"~{PLANT_SLACK_US:.0f} us a real-time plant period leaves, so expect deadline misses")
    if r["missed"]:
        return (f"{where}a 1 ms loop woke p99 {p99:.0f} us late, within the ~{PLANT_SLACK_US:.0f} us a real-time "
                f"plant period leaves, but {r['missed']} periods passed whole (stalls up to "
                f"{r['lateness_max_us']:.0f} us): expect a few deadline misses")
    return (f"{where}a 1 ms loop woke p99 {p99:.0f} us late (max {r['lateness_max_us']:.0f} us): within the "
            f"~{PLANT_SLACK_US:.0f} us a real-time plant period leaves; misses then come from stalls longer than that")
