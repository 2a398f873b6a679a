"""HIL speed: the whole stack over the embedded bus against the same code in one process, side by side.

Why: issue 4 wants the lockstep whole stack (plant, PC104 and Atmega nodes, trace recorder, each a
process on the embedded bus, as `hurohil run` starts them) at >= 3x real time, and at most 2x
slower than the same plant and controller code stepped in one process without a bus
(tools/inprocess.py). The ratio says what the bus and the process split cost; the in-process
figure says what the code itself costs.
Run from the repo root:  python benchmarks/hil_speed.py [--scenario stand] [--duration 4] [--repeats 3]

Method: the two kinds of run alternate (stack, in-process, stack, ...) so that the load of other
processes on this shared 2-core machine sways both alike; each figure is the median over
--repeats runs. Whole stack: `hurohil run SCENARIO --duration D --no-plots` as a subprocess; its
real-time factor is the plant node's (sim time / wall time of its lockstep loop, start-up
excluded: plant_summary.json), its CPU per tick the plant's own loop CPU and, for the whole job,
every process's CPU time (start-up included) over the ticks. In-process: run_inprocess() with the
scenario's plant and the controller the PC104 node would build from the same flags, ground truth
logged every tick as the lockstep plant node does; wall and CPU time of its loop. Also printed:
the load average before and after, since wall-clock figures here depend on it (CPU figures less).
Third, the plant node alone against a responder that answers every tick at once
(benchmarks/plant_speed.py, flat ground, the per-tick log on): the ceiling of the whole stack.
Figures, 2026-12-14 evening, a quiet hour (load 0.2): whole stack 2.16x (runs 2.09-2.52),
in-process 3.25x, plant alone 2.85x (tick p50 273 us); plant CPU per tick 439 / 349 us in the
stack / alone: sharing two cores with the firmware and the recorder costs the plant ~90 us a tick.
Also printed: each stack process's loop CPU per simulated ms (metrics.json cpu_per_tick_us) and their
sum as a share of what the CPUs give in one tick's wall time. 2026-12-14 late evening, two runs ten
minutes apart: plant 479, PC104 278, Atmega 64, recorder 66 = 886 us (1.98x) and 585 / 342 / 81 / 84
= 1091 us (1.59x), 87 % of the 2 CPUs both times: the stack is bound by the machine, and 3x would
leave 667 us for all four. The same code's CPU per tick moved 1.5x between the two (in-process 324 ->
503 us): on this host CPU time depends on the neighbours too, so only ratios within a run count.
The firmware is not the critical path: with both nodes in one process (the Atmega's 20 ms task run
by the PC104's loop after each tick, on its own bus object; a trial, 2026-12-14 night, not kept) the
firmware's CPU fell ~40 us per simulated ms and the trace was identical, but the stack's speed did
not move (`stand` 4 s, 6 interleaved pairs: median 1.53x against 1.56x for two processes). The plant
steps while the PC104 computes (the one-tick delay), and its serial tick (physics step p50 ~320 us
in the stack, tick p50 ~470) sets the pace; the plant alone is the ceiling printed third.
The same night, an hour later, the host turned fast: every process's CPU per tick about halved
(plant 265, PC104 138, Atmega 29, recorder 34 = 467 us; plant step p50 158 us) and the stack ran
`stand` at 3.57x and 3.36x (in-process 3.86x / 3.67x, ratio 1.08 / 1.09) and tilt-board 8 s at
3.09x (runs 2.98-3.11, ratio 1.03): both targets met. The code was the same as in the 1.81x run
of that evening; only the host's state differed (load average ~1 both times, no steal).
2026-12-15, the same way: stand 2.39x at 00:13 (CPU 731 us per simulated ms, in-process 3.06x),
1.93x at 00:48 (896 us, 2.52x), 3.15x at 01:41 (530 us, 3.39x, ratio 1.07: met), 2.43x at 01:51
(719 us, 3.33x): the ratio stays 1.07-1.37 whatever the phase; the stack's CPU, what the VM
charges for the processes' wake-ups, moves more than the code's own speed.
"""
from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
sys.path.insert(0, str(ROOT))

import tools.cli  # noqa: E402,F401  first: one BLAS thread per process, as every hurohil process runs

from tools.run_scenarios import SCENARIOS, get_scenario  # noqa: E402

TARGET_STACK_RTF = 3.0
TARGET_RATIO = 2.0
PROCESSES = ("plant", "pc104", "atmega", "recorder")   # metrics.json cpu_per_tick_us keys


def _children_cpu_s() -> float:
    ru = resource.getrusage(resource.RUSAGE_CHILDREN)
    return ru.ru_utime + ru.ru_stime


def stack_run(scenario: str, duration_s: float) -> dict:
    """One `hurohil run` (lockstep, embedded bus, recorder); figures from its summaries."""
    with tempfile.TemporaryDirectory(prefix="hil_speed-") as tmp:
        out = Path(tmp) / "run"
        cpu0 = _children_cpu_s()
        t0 = time.perf_counter()
        proc = subprocess.run([sys.executable, "-m", "tools.cli", "run", scenario, "--duration", f"{duration_s:g}",
                               "--out", str(out), "--no-plots", "--no-progress"], cwd=ROOT,
                              stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        wall = time.perf_counter() - t0
        cpu = _children_cpu_s() - cpu0        # every process of the job (the run process's children too)
        if proc.returncode != 0:
            raise RuntimeError(f"hurohil run failed ({proc.returncode}): {proc.stderr.strip()[-400:]}")
        plant = json.loads((out / "plant_summary.json").read_text())
        metrics = json.loads((out / "metrics.json").read_text())
        pc104 = json.loads((out / "pc104_summary.json").read_text())
    ticks = max(int(plant["ticks"]), 1)
    return {"rtf": float(plant["real_time_factor"]), "loop_wall_s": float(plant["wall_time_s"]),
            "job_wall_s": wall, "ticks": ticks, "plant_cpu_per_tick_us": float(plant["cpu_per_tick_us"]),
            "job_cpu_per_tick_us": cpu / ticks * 1e6, "plant_step_p50_us": float(plant["step_p50_us"]),
            "wait_p50_us": float(plant["lockstep"]["wait_p50_us"]),
            "plant_tick_p50_us": float(plant["lockstep"]["tick_p50_us"]),
            "pc104_compute_p50_us": float(pc104.get("compute_p50_us", 0.0)),
            "timeouts": sum(plant["lockstep"]["timeouts"].values()), "fell": bool(metrics.get("fell")),
            **{f"cpu_{k}_us": float(v) for k, v in (metrics.get("cpu_per_tick_us") or {}).items()}}


def _controller(scenario: str):  # type: ignore[no-untyped-def]
    """The controller `hurohil firmware --node pc104` builds for this scenario's flags."""
    from tools.cmd_firmware import add_controller_arguments, build_controller
    sc = get_scenario(scenario)
    p = argparse.ArgumentParser()
    add_controller_arguments(p)
    argv = ["--controller", sc.controller, "--motion", sc.motion]
    for k, v in sc.firmware_args.items():
        argv += [f"--{k.replace('_', '-')}", str(v)]
    return build_controller(p.parse_args(argv))


def inprocess_run(scenario: str, duration_s: float) -> dict:
    """The same plant and controller in this process, no bus (tools/inprocess.py)."""
    from plant.hardware import PlantConfig
    from tools.inprocess import run_inprocess
    sc = get_scenario(scenario)
    ctl = _controller(scenario)
    cfg = PlantConfig(scenario=sc.plant_scenario, scenario_params=dict(sc.plant_params))
    res = run_inprocess(ctl, cfg, duration_s, keep_log=True)
    fell = bool(res.truth["fell"].any()) if len(res.truth["fell"]) else False
    return {"rtf": res.realtime_factor, "loop_wall_s": res.wall_s, "ticks": res.ticks,
            "cpu_per_tick_us": res.cpu_s / res.ticks * 1e6, "fell": fell}


def plant_alone_run(duration_s: float) -> dict:
    """The plant node alone on flat ground, with the per-tick log as in a run, against a responder
    that answers every tick at once (benchmarks/plant_speed.py): the most the whole stack could
    reach if the firmware and the recorder cost nothing."""
    if str(HERE) not in sys.path:
        sys.path.insert(0, str(HERE))
    import plant_speed
    s = plant_speed.lockstep_run(duration_s, with_log=True)
    return {"rtf": float(s["real_time_factor"]), "loop_wall_s": float(s["wall_time_s"]),
            "cpu_per_tick_us": float(s["cpu_per_tick_us"]), "tick_p50_us": float(s["lockstep"]["tick_p50_us"])}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="stand", choices=sorted(SCENARIOS),
                    help="hurohil run scenario (default stand: flat ground, HuroSot standing)")
    ap.add_argument("--duration", type=float, default=4.0, help="sim seconds per run (default 4)")
    ap.add_argument("--repeats", type=int, default=3, help="runs of each kind; medians reported (default 3)")
    ap.add_argument("--json", action="store_true", help="print one JSON object instead of text")
    args = ap.parse_args(argv)
    if args.duration <= 0 or args.repeats < 1:
        print("hil_speed: --duration must be > 0 and --repeats >= 1", file=sys.stderr)
        return 2
    load0 = os.getloadavg()
    stack, inproc, alone = [], [], []
    try:
        for _ in range(args.repeats):
            stack.append(stack_run(args.scenario, args.duration))
            inproc.append(inprocess_run(args.scenario, args.duration))
            alone.append(plant_alone_run(args.duration))
    except (RuntimeError, subprocess.CalledProcessError) as exc:
        print(f"hil_speed: {exc}", file=sys.stderr)
        return 1
    load1 = os.getloadavg()
    med = lambda runs, k: statistics.median(r[k] for r in runs)  # noqa: E731
    s_rtf, i_rtf = med(stack, "rtf"), med(inproc, "rtf")
    res = {
        "scenario": args.scenario, "duration_s": args.duration, "repeats": args.repeats,
        "load_avg_1min": [load0[0], load1[0]], "cpus": os.cpu_count(),
        "stack": {k: med(stack, k) for k in ("rtf", "loop_wall_s", "plant_cpu_per_tick_us", "job_cpu_per_tick_us",
                                             "plant_step_p50_us", "plant_tick_p50_us", "wait_p50_us",
                                             "pc104_compute_p50_us")},
        "stack_cpu_per_tick_us": {p: med(stack, f"cpu_{p}_us") for p in PROCESSES if all(f"cpu_{p}_us" in r for r in stack)},
        "inprocess": {k: med(inproc, k) for k in ("rtf", "loop_wall_s", "cpu_per_tick_us")},
        "plant_alone": {k: med(alone, k) for k in ("rtf", "loop_wall_s", "cpu_per_tick_us", "tick_p50_us")},
        "stack_rtf_runs": [r["rtf"] for r in stack], "inprocess_rtf_runs": [r["rtf"] for r in inproc],
        "plant_alone_rtf_runs": [r["rtf"] for r in alone],
        "ratio_inprocess_over_stack": i_rtf / s_rtf if s_rtf > 0 else float("inf"),
        "timeouts": sum(r["timeouts"] for r in stack), "fell": any(r["fell"] for r in stack + inproc),
    }
    # the CPU the stack's processes use per simulated ms against what the machine's CPUs give in
    # the wall time of one tick: near 1, the stack is bound by the machine, not by one process
    budget = res["stack_cpu_per_tick_us"]
    wall_tick_us = res["stack"]["loop_wall_s"] * 1e6 / (args.duration * 1e3)
    res["stack_cpu_share_of_machine"] = sum(budget.values()) / (res["cpus"] * wall_tick_us) if budget else None
    res["meets_stack_target"] = s_rtf >= TARGET_STACK_RTF
    res["meets_ratio_target"] = res["ratio_inprocess_over_stack"] <= TARGET_RATIO
    if args.json:
        print(json.dumps(res))
        return 0
    st, ip, pa = res["stack"], res["inprocess"], res["plant_alone"]
    print(f"hil_speed: {args.scenario}, {args.duration:g} s sim x {args.repeats} runs each, "
          f"load average {load0[0]:.2f} -> {load1[0]:.2f} on {res['cpus']} CPUs")
    print(f"  {'':34}{'whole stack':>14}{'in-process':>16}{'plant alone':>16}")
    print(f"  {'lockstep real-time factor (median)':34}{s_rtf:>13.2f}x{i_rtf:>15.2f}x{pa['rtf']:>15.2f}x")
    print(f"  {'  each run':34}{' '.join(f'{v:.2f}' for v in res['stack_rtf_runs']):>14}  "
          f"{' '.join(f'{v:.2f}' for v in res['inprocess_rtf_runs']):>14}  "
          f"{' '.join(f'{v:.2f}' for v in res['plant_alone_rtf_runs']):>14}")
    print(f"  {'loop wall time (s)':34}{st['loop_wall_s']:>14.2f}{ip['loop_wall_s']:>16.2f}{pa['loop_wall_s']:>16.2f}")
    print(f"  {'CPU per tick, loop (us)':34}{st['plant_cpu_per_tick_us']:>14.0f}{ip['cpu_per_tick_us']:>16.0f}"
          f"{pa['cpu_per_tick_us']:>16.0f}   (stack, plant alone: the plant process)")
    print(f"  {'CPU per tick, all processes (us)':34}{st['job_cpu_per_tick_us']:>14.0f}{'':>14}"
          "   (start-up included)")
    if budget:
        need = res["cpus"] * 1e3 / TARGET_STACK_RTF
        print("  stack CPU per simulated ms, each process's loop: "
              + ", ".join(f"{p} {v:.0f}" for p, v in budget.items())
              + f" = {sum(budget.values()):.0f} us, {res['stack_cpu_share_of_machine']:.0%} of {res['cpus']} CPUs "
              f"at this speed ({TARGET_STACK_RTF:g}x leaves {need:.0f} us for all of them)")
    print(f"  stack: plant step p50 {st['plant_step_p50_us']:.0f} us, plant tick p50 {st['plant_tick_p50_us']:.0f} us, "
          f"wait for firmware p50 {st['wait_p50_us']:.0f} us, PC104 compute p50 {st['pc104_compute_p50_us']:.0f} us, "
          f"lockstep timeouts {res['timeouts']}")
    print(f"  ratio in-process / whole stack: {res['ratio_inprocess_over_stack']:.2f} (target <= {TARGET_RATIO:g}: "
          f"{'met' if res['meets_ratio_target'] else 'NOT met'}); whole stack target >= {TARGET_STACK_RTF:g}x: "
          f"{'met' if res['meets_stack_target'] else 'NOT met'}")
    print(f"  plant alone: the plant node against a responder that answers at once (flat ground, per-tick "
          f"log), tick p50 {pa['tick_p50_us']:.0f} us: the ceiling of the whole stack")
    if res["fell"]:
        print("  warning: the robot fell in a run; figures are not for standing")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
