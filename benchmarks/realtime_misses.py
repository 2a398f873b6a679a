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
After the recorder's batched reading (2026-12-14 evening; frames carry their send time): in a quiet
spell (steal 0-0.1 %) three runs gave DcMotorCmd 0.36 / 0.28 / 0.43 %, ServoPulse 0, recorder CPU
66-72 us/tick (was 128-144); minutes later, steal 1.5-12.7 %: 2.95-21.6 %, the old tree alike.
With idle polling (tools/idle_poll.py, the real-time default since), alternated off / on in one
benchmark run as the host went from quiet to busy: DcMotorCmd 0.85 / 0.88, 15.6 / 6.7, 8.1 / 2.5 %
(plant CPU 703 / 600 us per tick); later, quiet (steal 0-0.2 %): 0.69 / 0.22, 0.26 / 0.13,
0.33 / 0.38 %, plant overruns 214-488 / 29-108, lateness p99 330-738 / 22-74 us.
The steal printed is the share of CPU time the hypervisor gave to other guests during the run
(/proc/stat, metrics.json host_steal_pct); `hurohil doctor --realtime` measures how late a bare
1 ms loop wakes on the machine as it is.
Run from the repo root:  python benchmarks/realtime_misses.py [--duration 10] [--repeats 3]
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def one_run(duration_s: float, idle_poll: bool) -> dict | None:
    """One `hurohil run tilt-board --mode realtime`: its metrics and the plant's summary."""
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "rt"
        proc = subprocess.run([sys.executable, "-m", "tools.cli", "run", "tilt-board", "--mode", "realtime",
                               "--duration", str(duration_s), "--out", str(out), "--no-progress", "--no-plots",
                               "--idle-poll" if idle_poll else "--no-idle-poll"],
                              cwd=ROOT, capture_output=True, text=True)
        if proc.returncode != 0:
            print(proc.stderr[-2000:], file=sys.stderr)
            return None
        m = json.loads((out / "metrics.json").read_text())
        ps = json.loads((out / "plant_summary.json").read_text())
    per = m["deadline_periods"]
    miss = m["deadline_misses"]
    rt = ps.get("realtime", {})
    after = m.get("deadline_misses_after_plant_overrun", {}).get("DcMotorCmd", 0)
    return {"idle_poll": idle_poll, "dc_pct": 100 * miss["DcMotorCmd"] / max(per["DcMotorCmd"], 1),
            "dc_after_overrun_pct": 100 * after / max(per["DcMotorCmd"], 1),
            "servo_pct": 100 * miss["ServoPulse"] / max(per["ServoPulse"], 1),
            "task_misses": miss["pc104_task"] + miss["atmega_task"],
            "steal_pct": m.get("host_steal_pct") or 0.0,
            "cpu_us": m.get("cpu_per_tick_us", {}),
            "step_p50_us": ps.get("step_p50_us", 0.0), "overruns": rt.get("step_overruns", 0),
            "lateness_p99_us": rt.get("lateness_p99_us", 0.0), "scheduling": rt.get("scheduling", "")}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=10.0)
    ap.add_argument("--repeats", type=int, default=3, help="runs per setting (default 3); medians printed")
    ap.add_argument("--idle-poll", choices=("on", "off", "both"), default="both",
                    help="tools/idle_poll.py during the runs: on, off, or both alternated (default)")
    args = ap.parse_args()
    if args.repeats < 1 or args.duration <= 0:
        print("realtime_misses: --repeats must be >= 1 and --duration > 0", file=sys.stderr)
        return 2
    load0 = os.getloadavg()[0]
    settings = {"on": [True], "off": [False], "both": [False, True]}[args.idle_poll]
    print(f"real-time tilt-board, {args.duration:g} s x {args.repeats} runs per setting "
          "(target: DcMotorCmd and ServoPulse < 1 %)")
    print(f"{'run':>3} {'poll':>4} {'DcMotorCmd':>10} {'of which after':>15} {'ServoPulse':>10} {'steal':>6} {'plant':>6} "
          f"{'pc104':>6} {'atmega':>6} {'recorder':>8} {'step p50':>8} {'overruns':>8} {'lateness p99':>12}")
    print(f"{'':>3} {'':>4} {'misses':>10} {'plant overrun':>15} {'misses':>10} {'':>6} {'CPU us per tick':^31} {'us':>8} "
          f"{'':>8} {'us':>12}")
    runs = []
    for i in range(args.repeats * len(settings)):
        r = one_run(args.duration, settings[i % len(settings)])
        if r is None:
            return 1
        runs.append(r)
        c = r["cpu_us"]
        print(f"{i + 1:>3} {'on' if r['idle_poll'] else 'off':>4} {r['dc_pct']:>9.2f}% {r['dc_after_overrun_pct']:>14.2f}% {r['servo_pct']:>9.2f}% "
              f"{r['steal_pct']:>5.1f}% {c.get('plant', 0):>6.0f} {c.get('pc104', 0):>6.0f} {c.get('atmega', 0):>6.0f} "
              f"{c.get('recorder', 0):>8.0f} {r['step_p50_us']:>8.0f} {r['overruns']:>8} {r['lateness_p99_us']:>12.0f}",
              flush=True)
    for setting in settings:
        rs = [r for r in runs if r["idle_poll"] == setting]
        med = lambda k: statistics.median(r[k] for r in rs)  # noqa: E731
        plant_cpu = statistics.median(r["cpu_us"].get("plant", 0.0) for r in rs)
        below = sum(r["dc_pct"] < 1 and r["servo_pct"] < 1 for r in rs)
        print(f"idle poll {'on' if setting else 'off':>3}, median: DcMotorCmd {med('dc_pct'):.2f} %, ServoPulse "
              f"{med('servo_pct'):.2f} %, steal {med('steal_pct'):.1f} %, plant CPU {plant_cpu:.0f} us/tick; "
              f"{below} of {len(rs)} runs below 1 % on both; firmware task misses {sum(r['task_misses'] for r in rs)}")
    print(f"load average {load0:.1f} -> {os.getloadavg()[0]:.1f}; plant {runs[0]['scheduling']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
