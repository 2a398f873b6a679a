"""`hurohil run [SCENARIO]`: the main job, one of the papers' experiments end to end over a CAN bus.

Starts (on the embedded bus by default, a fresh channel per run) the two firmware nodes and the
plant as separate processes and records the bus; prints a summary table and writes into --out:
trace.blf (python-can/cantools readable), metrics.json, zmp.png / yaw_moment.png / joints.png,
each process's log and summary.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path
from typing import Any

from bus.spec import add_bus_arguments, spec_from_args
from tools.cli import UserError
from tools.cmd_firmware import FEEDFORWARDS, bus_argv
from tools.cmd_plant import positive, scenario_param
from tools.run_scenarios import SCENARIOS, get_scenario

PROCESS_LOCAL_INTERFACES = ("virtual",)   # python-can buses that reach no other process


def register(subparsers: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    lines = "\n".join(f"  {s.name:<13} {s.description}" for s in SCENARIOS.values())
    p = subparsers.add_parser(
        "run", help="run a paper experiment end to end (default: tilt-board, lockstep, embedded bus)",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        description="Run plant, PC104 and Atmega as separate processes over one CAN bus and record it.\n\n"
                    f"scenarios:\n{lines}")
    p.add_argument("scenario", nargs="?", default="tilt-board", help="experiment name (default tilt-board)")
    p.add_argument("--mode", choices=("lockstep", "realtime"), default="lockstep")
    p.add_argument("--controller", choices=("hurosot", "ifpc"), default=None,
                   help="PC104 controller (default: the scenario's)")
    p.add_argument("--no-compensation", dest="compensation", action="store_false",
                   help="baseline: no online upper-body ZMP compensation")
    p.add_argument("--no-arm-swing", dest="arm_swing", action="store_false",
                   help="baseline: no yaw-moment-cancelling arm swing")
    p.add_argument("--no-push-hold", dest="push_hold", action="store_false",
                   help="the paper's compensation only: no hold through a push the IMU sees (push falls)")
    p.add_argument("--feedforward", choices=FEEDFORWARDS, default="static",
                   help="walking scenarios: the joint PIDs' torque feedforward (see `hurohil firmware --help`)")
    p.add_argument("--duration", type=float, default=None, metavar="S", help="sim seconds (default: the scenario's)")
    p.add_argument("--seed", type=int, default=0,
                   help="plant build (part spread, sensor noise); the shipped servo trim table is "
                        "seed 0's, so another seed runs on the datasheet trims unless "
                        "--servo-calibration names its table")
    p.add_argument("--servo-calibration", metavar="FILE|datasheet", default=None,
                   help="the Atmega's servo trim table (see `hurohil firmware --help`)")
    p.add_argument("--param", dest="params", action="append", type=scenario_param, default=[], metavar="KEY=VALUE",
                   help="plant scenario parameter over the scenario's own (repeatable), e.g. tilt-board "
                        "--param angle_deg=8, push --param force_n=12,0,0 (see `hurohil plant --help`)")
    p.add_argument("--mass-scale", type=positive, default=None, help="plant perturbation: link mass factor")
    p.add_argument("--friction", type=positive, default=None, help="plant perturbation: ground friction")
    p.add_argument("--fsr-gain", type=positive, default=None, help="plant perturbation: FSR gain factor")
    p.add_argument("--out", type=Path, default=None, metavar="DIR",
                   help="output folder (default: a new folder under ./runs/)")
    p.add_argument("--speed", type=positive, default=None, metavar="X",
                   help="lockstep: at most X times real time (e.g. --speed 1 --gui to watch; default: as fast "
                        "as the nodes answer); the frames and the trace are the same at any speed")
    p.add_argument("--gui", action="store_true", help="open PyBullet's window on the plant (needs a display)")
    p.add_argument("--trace-format", choices=("blf", "asc"), default="blf")
    p.add_argument("--no-plots", dest="plots", action="store_false")
    p.add_argument("--no-progress", dest="progress", action="store_false")
    p.add_argument("--idle-poll", action=argparse.BooleanOptionalAction, default=None,
                   help="keep every CPU busy at SCHED_IDLE for the run so a virtual CPU never halts "
                        "(tools/idle_poll.py; default: on in real time, off in lockstep)")
    p.add_argument("--fault", dest="faults", action="append", default=[], metavar="KIND:MESSAGE@T0-T1",
                   help="inject a fault at the plant (repeatable), e.g. drop:EncoderFeedback@2-2.02 or "
                        "lose:DcMotorCmd@2-2.005 (see `hurohil plant --help`); metrics.json says what "
                        "the firmware and the watchdogs did")
    add_bus_arguments(p)
    p.set_defaults(func=main)


def main(args: argparse.Namespace) -> int:
    from tools.run_job import Job, RunOptions
    from tools.run_metrics import compute_metrics
    try:
        sc = get_scenario(args.scenario)
    except KeyError as exc:
        raise UserError(str(exc.args[0])) from None
    if args.params:    # the experiment with other plant parameters: checked here, judged by them
        from plant.scenarios import make_scenario
        params = {**sc.plant_params, **dict(args.params)}
        try:
            make_scenario(sc.plant_scenario, params)
        except ValueError as exc:
            raise UserError(f"--param: {exc}") from None
        sc = dataclasses.replace(sc, plant_params=params)
    if args.duration is not None and args.duration <= 0:
        raise UserError(f"--duration must be > 0 s, got {args.duration}")
    bus_spec = spec_from_args(args)
    if bus_spec.resolved().get("interface") in PROCESS_LOCAL_INTERFACES:
        raise UserError("python-can's 'virtual' interface (from -i, CAN_INTERFACE or python-can's config) links "
                        "buses inside one process only, and hurohil run starts the plant and each firmware node "
                        "as a process of its own: use the embedded bus (the default) or e.g. -i socketcan -c vcan0")
    out = args.out or Path("runs") / f"{time.strftime('%Y%m%d-%H%M%S')}-{sc.name}"
    if out.exists() and any(out.iterdir()):
        raise UserError(f"{out} exists and is not empty; choose another --out")
    plant_argv: list[str] = []
    if args.faults or args.speed is not None:
        from plant.node import NodeOptions
        try:   # a bad fault spec or speed: one line before anything starts
            NodeOptions(mode=args.mode, faults=tuple(args.faults), speed=args.speed)
        except ValueError as exc:
            raise UserError(str(exc)) from None
        for spec in args.faults:
            plant_argv += ["--fault", spec]
        if args.speed is not None:
            plant_argv += ["--speed", f"{args.speed:g}"]
    if args.gui:
        from plant.world import gui_unavailable
        if why := gui_unavailable():
            raise UserError(why)
        plant_argv.append("--gui")
    for flag, value in (("--mass-scale", args.mass_scale), ("--friction", args.friction),
                        ("--fsr-gain", args.fsr_gain)):
        if value is not None:
            plant_argv += [flag, str(value)]
    calibration = args.servo_calibration
    if calibration is None and args.seed != 0:
        calibration = "datasheet"
        print(f"note: the shipped servo trim table is the seed-0 build's; seed {args.seed} runs on the "
              "datasheet trims (calibrate it with `python -m tools.calibrate_servos --seed "
              f"{args.seed} --out FILE` and pass --servo-calibration FILE)", file=sys.stderr)
    if calibration is not None:
        from tools.cmd_firmware import servo_calibration
        servo_calibration(calibration)   # one line if unusable
    opt = RunOptions(scenario=sc, out=out, mode=args.mode, compensation=args.compensation,
                     arm_swing=args.arm_swing, push_hold=args.push_hold, feedforward=args.feedforward,
                     controller=args.controller,
                     duration_s=args.duration,
                     seed=args.seed, bus=bus_spec, bus_argv=bus_argv(args),
                     plant_argv=plant_argv, trace_format=args.trace_format, progress=args.progress,
                     servo_calibration=calibration,
                     idle_poll=args.mode == "realtime" if args.idle_poll is None else args.idle_poll)
    job = Job(opt)
    print(f"hurohil run {sc.name}: {opt.mode} on {job.spec.describe()} -> {out}", file=sys.stderr)
    from tools.idle_poll import cpu_times, steal_pct
    times0 = cpu_times()
    try:
        result = job.run()
    except RuntimeError as exc:
        raise UserError(str(exc)) from None
    steal = steal_pct(times0, cpu_times())   # a virtual machine's lost CPU: explains wall-clock figures
    metrics = compute_metrics(out, scenario=sc.name, controller=args.controller or sc.controller, mode=args.mode,
                              compensation=args.compensation, arm_swing=args.arm_swing, wall_s=result.wall_s,
                              frames_total=result.frames, judged_from_s=sc.judged_from_s(),
                              walking=sc.motion == "walk")
    ticks = round(metrics["sim_s"] * 1000)
    if ticks:
        metrics["cpu_per_tick_us"]["recorder"] = result.recorder_cpu_s / ticks * 1e6
    if sc.motion == "walk":
        metrics["feedforward"] = args.feedforward
    metrics["plant_params"] = dict(sc.plant_params)
    metrics["speed_limit"] = args.speed
    metrics["host_steal_pct"] = steal
    metrics["idle_poll"] = opt.idle_poll
    metrics["interrupted"] = result.interrupted
    metrics["trace"] = str(result.trace)
    metrics["returncodes"] = result.returncodes
    (out / "metrics.json").write_text(json.dumps(metrics, indent=2, default=_jsonable))
    if args.plots:
        from tools.run_plots import plot_run
        plot_run(out)
    print_summary(metrics)
    bad = [n for n, rc in result.returncodes.items() if rc not in (0, None, -15)]
    for name in bad:   # say why at once: the table above is then of a broken run
        print(f"hurohil run: the {name} exited with code {result.returncodes[name]}: "
              f"{last_line(out / (name + '.log'))}  (whole log: {out / (name + '.log')})", file=sys.stderr)
    if result.interrupted:
        return 130
    return 1 if bad else 0


def last_line(path: Path) -> str:
    """The last non-empty line of a log (what a failing process said last), or a placeholder."""
    try:
        lines = [ln.strip() for ln in path.read_text(errors="replace").splitlines() if ln.strip()]
    except OSError:
        return "(no log)"
    return lines[-1] if lines else "(empty log)"


def _jsonable(v: Any) -> Any:
    try:
        return float(v)
    except (TypeError, ValueError):
        return str(v)


def print_summary(m: dict[str, Any]) -> None:
    from rich.console import Console
    from rich.table import Table
    t = Table(title=f"hurohil run {m['scenario']} ({m['controller']}, {m['mode']}, "
                    f"compensation {'on' if m['compensation'] else 'off'}, arm swing {'on' if m['arm_swing'] else 'off'})")
    t.add_column("metric")
    t.add_column("value", justify="right")

    def fmt(v: Any) -> str:
        if v is None:
            return "-"
        if isinstance(v, float):
            return f"{v:.3g}" if abs(v) < 1000 else f"{v:.0f}"
        if isinstance(v, dict):
            return ", ".join(f"{k} {fmt(x)}" for k, x in v.items())
        return str(v)
    for key in ("sim_s", "wall_s", "realtime_factor", "fell", "zmp_x_err_rms_mm", "zmp_y_err_rms_mm",
                "zmp_fsr_vs_truth_rms_mm", "yaw_moment_peak_kgcm2s2", "yaw_moment_peak_ma20ms_kgcm2s2",
                "yaw_moment_peak_planned_kgcm2s2",
                "steps", "heading_drift_deg", "grf_x_rms_err_N", "grf_z_rms_err_N", "zmp_margin_min_mm",
                "hand_err_after_1s_mm", "push_hold_ms", "deadline_misses", "faults", "fault_response",
                "host_steal_pct", "frames", "trace"):
        if key == "push_hold_ms" and not m.get(key):
            continue                       # shown only for a run in which a push was held
        if key in m:
            t.add_row(key, fmt(m[key]))
        if key == "host_steal_pct" and m.get("mode") == "realtime" and "idle_poll" in m:
            t.add_row("idle_poll", fmt(m["idle_poll"]))
    Console(stderr=False).print(t)
    note = realtime_note(m)
    if note:
        Console(stderr=False).print(note, markup=False)


def realtime_note(m: dict[str, Any]) -> str | None:
    """One line on a real-time run whose DcMotorCmd missed 1 % or more of its periods: what the
    plant's own overruns and the hypervisor's steal say about why (None when there is nothing to say)."""
    if m.get("mode") != "realtime":
        return None
    periods = (m.get("deadline_periods") or {}).get("DcMotorCmd") or 0
    missed = (m.get("deadline_misses") or {}).get("DcMotorCmd") or 0
    if not periods or missed < 0.01 * periods:
        return None
    after = (m.get("deadline_misses_after_plant_overrun") or {}).get("DcMotorCmd") or 0
    steal = m.get("host_steal_pct")
    why = (f"; the hypervisor took {steal:.1f} % of the CPU meanwhile, and misses follow it"
           if steal is not None and steal >= 1.0 else "")
    return (f"note: DcMotorCmd missed {100 * missed / periods:.1f} % of its 1 ms periods ({after} of {missed} right "
            f"after a plant overrun){why}. `hurohil doctor --realtime` measures how late a bare 1 ms loop "
            "wakes here.")
