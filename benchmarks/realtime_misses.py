"""Real-time tilt-board: deadline misses per message, printed with what the plant costs per tick.

Why a benchmark and not a test: whether a 10 s wall-clock run misses under 1 % of its deadlines
depends on this machine's speed and load. Issue 4 asks for < 1 %. On this 2-core VM
(2026-12-14 afternoon, hypervisor steal coming and going in bursts of 15-40 %) five runs of the
same code gave DcMotorCmd 0.63, 1.76, 3.33, 21 and 43 % (ServoPulse 0-1.6 %, the firmware tasks,
released by SimTick, 0): the processes need ~1.1 ms of CPU per 1 ms tick (metrics.json
cpu_per_tick_us: plant ~650 with its physics step p50 ~415 us when it sleeps between ticks,
PC104 ~310, recorder ~86, Atmega ~60), and when the VM stalls the plant overruns, catches up,
and the commands of the caught-up periods count as missing. A plant that spins to its deadline
instead of sleeping (tried: 0.39-21 %, step p50 354-393 us) did not change that picture.

Later that day (steal 0-2 %, the machine otherwise idle), three runs: DcMotorCmd 8.7, 10.4 and
12.0 %, of which 5.0-5.8 % right after a plant overrun (the plant's iteration ran past its period,
so the PC104 had less than one: counted apart since then) and 3.0-7.0 % with the PC104 given a
full period; ServoPulse 0.2-0.4 %. Why the plant overruns: its physics step costs ~60 % more
when the process sleeps between ticks than back to back (a lone PlantHardware on the tilt-board,
thread CPU p50: 311-328 us back to back, 482-518 us after a 0.4 ms sleep, also when it sleeps
0.25 ms and spins the rest, 350-366 us when it spins all 0.4 ms): the vCPU's idle exit leaves
its caches and predictors cold. A plant that never sleeps does not fit on 2 cores with the
firmware, though: spinning to the deadline (step p50 394-449 us) made it 13.8-16.2 %, mostly
the PC104's own misses (it waits behind the spinning plant when it wakes on the plant's core).
Within one quarter hour after that, same code, steal 0: 0.60, 0.66, 0.76, 0.92, 1.15, 2.0, 3.8,
6.0, 8.2, 11 and 17 %: the runs below 1 % had plant lateness p99 ~150 us and ~120 overruns, the
bad ones p99 1-3 ms and 500-1700 overruns, with the same CPU per tick (~710 us): stalls of the
VM, not the work. Also tried, no clear change in three pairs each: the PC104 above the plant's
priority (11 vs 9), and the plant publishing feedback k+1 right after its step, holding early
answers for their period (the PC104's window 0.9 -> ~1.4 ms).
The steal printed is the share of CPU time the hypervisor gave to other guests during the run
(/proc/stat, metrics.json host_steal_pct); `hurohil doctor --realtime` measures how late a bare
1 ms loop wakes on the machine as it is.
Run from the repo root:  python benchmarks/realtime_misses.py [--duration 10]
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=10.0)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "rt"
        load0 = os.getloadavg()[0]
        proc = subprocess.run([sys.executable, "-m", "tools.cli", "run", "tilt-board", "--mode", "realtime",
                               "--duration", str(args.duration), "--out", str(out), "--no-progress", "--no-plots"],
                              cwd=ROOT, capture_output=True, text=True)
        if proc.returncode != 0:
            print(proc.stderr[-2000:], file=sys.stderr)
            return 1
        m = json.loads((out / "metrics.json").read_text())
        ps = json.loads((out / "plant_summary.json").read_text())
    steal = m.get("host_steal_pct")
    print(f"real-time tilt-board, {m['sim_s']:.1f} s, load average {load0:.1f} -> {os.getloadavg()[0]:.1f}, "
          f"hypervisor steal {'-' if steal is None else f'{steal:.1f} %'} during the run")
    print(f"{'message':<12} {'misses':>7} {'periods':>8} {'rate':>7}   target < 1 %")
    for msg in ("DcMotorCmd", "ServoPulse"):
        miss, per = m["deadline_misses"][msg], m["deadline_periods"][msg]
        print(f"{msg:<12} {miss:>7} {per:>8} {miss / max(per, 1):>7.2%}")
    after = m.get("deadline_misses_after_plant_overrun", {}).get("DcMotorCmd", 0)
    dc_miss = m["deadline_misses"]["DcMotorCmd"]
    print(f"DcMotorCmd misses right after a plant overrun: {after}; the others: {dc_miss - after} "
          f"({(dc_miss - after) / max(m['deadline_periods']['DcMotorCmd'], 1):.2%})")
    print(f"firmware task misses: pc104 {m['deadline_misses']['pc104_task']}, atmega {m['deadline_misses']['atmega_task']}")
    rt = ps.get("realtime", {})
    print(f"plant: CPU {ps.get('cpu_per_tick_us', 0):.0f} us/tick, physics step p50 {ps.get('step_p50_us', 0):.0f} us, "
          f"overruns {rt.get('step_overruns')}, lateness p50 {rt.get('lateness_p50_us', 0):.0f} us p99 "
          f"{rt.get('lateness_p99_us', 0):.0f} us, {rt.get('scheduling', '')}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
