"""The idle poller: one SCHED_IDLE busy loop per CPU, pinned, gone when stopped or when its parent dies."""
from __future__ import annotations

import os
import subprocess
import sys
import textwrap
import time
from pathlib import Path

from tools.idle_poll import IdlePoller

ROOT = Path(__file__).resolve().parent.parent
SCHED_IDLE = 5


def _policy(pid: int) -> int:
    stat = Path(f"/proc/{pid}/stat").read_text()
    return int(stat.rsplit(")", 1)[1].split()[38])      # field 41: policy


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except FileNotFoundError:
        return False
    return state != "Z"


def _wait_until(cond, timeout_s: float = 5.0) -> bool:  # type: ignore[no-untyped-def]
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if cond():
            return True
        time.sleep(0.02)
    return cond()


def test_one_idle_priority_poller_pinned_to_each_cpu_until_stopped():
    cpus = sorted(os.sched_getaffinity(0))
    with IdlePoller() as poller:
        pids = [p.pid for p in poller.procs]
        assert len(pids) == len(cpus)
        assert _wait_until(lambda: all(_policy(pid) == SCHED_IDLE for pid in pids))
        assert [sorted(os.sched_getaffinity(pid)) for pid in pids] == [[c] for c in cpus]
        t0 = [Path(f"/proc/{pid}/stat").read_text() for pid in pids]
        assert all(p.poll() is None for p in poller.procs)
        time.sleep(0.3)
        busy = [int(Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[11])
                - int(s.rsplit(")", 1)[1].split()[11]) for pid, s in zip(pids, t0)]
        assert sum(busy) > 0                                  # they spin (utime grows) ...
    assert not any(_alive(pid) for pid in pids)               # ... and are gone once stopped
    assert poller.procs == []


def test_pollers_exit_when_their_parent_dies_without_stopping_them():
    script = textwrap.dedent("""
        import os, sys
        from tools.idle_poll import IdlePoller
        p = IdlePoller([sorted(os.sched_getaffinity(0))[0]]).start()
        print(p.procs[0].pid, flush=True)
        os._exit(0)
    """)
    out = subprocess.run([sys.executable, "-c", script], cwd=ROOT, capture_output=True, text=True, timeout=30)
    pid = int(out.stdout.split()[0])
    assert _wait_until(lambda: not _alive(pid), 5.0)


def test_the_governor_backs_off_only_when_the_host_steals_a_polling_window():
    from tools.idle_poll import StealGovernor
    g = StealGovernor(threshold=0.05)
    before = [100, 0, 20, 880, 0, 0, 0, 10]                  # user nice system idle iowait irq softirq steal
    assert g.keep_polling(before, [149, 0, 20, 880, 0, 0, 0, 11])     # 1 of 50 jiffies stolen: 2 %
    assert not g.keep_polling(before, [147, 0, 20, 880, 0, 0, 0, 13])  # 3 of 50: 6 %, contended
    assert g.keep_polling(None, before) and g.keep_polling(before, before)   # unknown, no time passed
    assert g.backoffs == 1


def test_cpu_times_reads_all_and_each_cpu():
    from tools.idle_poll import cpu_times, steal_pct
    total = cpu_times()
    assert total is not None and len(total) >= 8 and sum(total) > 0
    first = cpu_times(sorted(os.sched_getaffinity(0))[0])
    assert first is not None and sum(first) <= sum(total)
    assert cpu_times(10_000) is None
    assert steal_pct(total, total) == 0.0
