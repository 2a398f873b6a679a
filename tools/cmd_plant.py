"""`hurohil plant`: run the PyBullet plant alone as a CAN node on any bus (lockstep or real time)."""
from __future__ import annotations

import argparse
import contextlib
import importlib
import json
import logging
from pathlib import Path
from typing import Any

from bus.spec import add_bus_arguments, open_bus, spec_from_args

log = logging.getLogger(__name__)


def scenario_param(item: str) -> tuple[str, Any]:
    """KEY=VALUE; VALUE is JSON when it parses (5, 2.5, true, null, [8, 0, 0]), a list of numbers
    when comma-separated (8,0,0), else a string."""
    key, sep, value = item.partition("=")
    if not sep or not key:
        raise argparse.ArgumentTypeError(f"{item!r} is not KEY=VALUE (e.g. --param angle_deg=5)")
    try:
        return key, json.loads(value)
    except ValueError:
        pass
    if "," in value:
        try:
            return key, [float(v) for v in value.split(",")]
        except ValueError:
            pass
    return key, value


def _await(text: str) -> tuple[str, ...]:
    names = tuple(n.strip().lower() for n in text.split(",") if n.strip())
    if names == ("none",):
        return ()
    bad = [n for n in names if n not in ("pc104", "atmega")]
    if bad or not names:
        raise argparse.ArgumentTypeError(f"--await takes pc104, atmega, pc104,atmega or none, not {text!r}")
    return names


def positive(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if v <= 0:
        raise argparse.ArgumentTypeError(f"{text!r} must be > 0")
    return v


def register(subparsers: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    p = subparsers.add_parser(
        "plant", help="run the robot hardware (PyBullet) as a CAN node",
        description="The HSR-V hardware (DC motors, encoders, RC servos, FSR board, IMU) in PyBullet, "
                    "speaking only the frames of dbc/hsrv.dbc. Lockstep: the plant owns time and waits "
                    "for the firmware each tick; realtime: it steps on the wall clock every 1 ms.")
    p.add_argument("--mode", choices=("lockstep", "realtime"), default="lockstep")
    p.add_argument("--scenario", default="flat", help="scenario name: flat, tilt-board, push")
    p.add_argument("--param", dest="params", action="append", type=scenario_param, default=[], metavar="KEY=VALUE",
                   help="scenario parameter (repeatable), e.g. --param angle_deg=5 --param start_s=2 "
                        "(tilt-board) or --param force_n=8,0,0 --param time_s=1 (push)")
    p.add_argument("--duration", type=positive, metavar="S", help="sim seconds to run (default: until Ctrl-C)")
    p.add_argument("--seed", type=int, default=0, help="seed of every random part of the plant")
    p.add_argument("--mass-scale", type=positive, default=1.0, help="link mass perturbation factor")
    p.add_argument("--friction", type=positive, default=None, help="ground friction coefficient")
    p.add_argument("--fsr-gain", type=positive, default=1.0, help="FSR sensitivity perturbation factor")
    p.add_argument("--gui", action="store_true", help="open PyBullet's window (headless by default)")
    p.add_argument("--speed", type=positive, default=None, metavar="X",
                   help="lockstep: at most X times real time (e.g. 1 with --gui; default: as fast as the "
                        "nodes answer); the frames are the same at any speed")
    p.add_argument("--await", dest="await_nodes", type=_await, default=("pc104", "atmega"), metavar="NODES",
                   help="lockstep: nodes to wait for each tick: pc104,atmega (default), pc104, atmega or none")
    p.add_argument("--lockstep-timeout", type=positive, default=0.5, metavar="S",
                   help="lockstep: wall seconds to wait for a node before counting it missing and absent")
    p.add_argument("--startup-timeout", type=positive, default=10.0, metavar="S",
                   help="lockstep: wall seconds to wait for the first answers to tick 0")
    p.add_argument("--dc-safe", choices=("brake", "coast"), default="brake",
                   help="DC motor state when the watchdog trips (3 ms without DcMotorCmd)")
    p.add_argument("--servo-safe", choices=("hold", "limp"), default="hold",
                   help="RC servo state when the watchdog trips (60 ms without ServoPulse)")
    p.add_argument("--log", type=Path, metavar="PATH.npz", help="write the per-tick ground-truth log here")
    p.add_argument("--truth-every", type=int, default=None, metavar="TICKS",
                   help="log one ground-truth row per this many ticks (default: 1 in lockstep, 10 in "
                        "realtime, where a contact query per tick would eat a third of the period)")
    p.add_argument("--summary-json", type=Path, metavar="PATH", help="write the end-of-run summary as JSON")
    p.add_argument("--rt-priority", type=int, default=10,
                   help="SCHED_FIFO priority when permitted (realtime; lockstep while the awaited nodes "
                        "are present); 0: never SCHED_FIFO")
    p.add_argument("--idle-poll", action="store_true",
                   help="real time: keep every CPU busy at SCHED_IDLE while the plant runs, so a virtual "
                        "CPU never halts (tools/idle_poll.py; `hurohil run --mode realtime` does it itself)")
    p.add_argument("--stop-when-fallen", type=float, default=None, metavar="S",
                   help="stop this many sim seconds after the robot falls")
    p.add_argument("--fault", dest="faults", action="append", default=[], metavar="KIND:MESSAGE@T0-T1",
                   help="inject a fault (repeatable): drop, corrupt, freeze or lag (+D s of latency) a frame "
                        "the plant sends, or lose one it receives, for sim times in [T0, T1) s, e.g. "
                        "drop:EncoderFeedback@2-2.02 or lag:FsrFeedback@0-8+0.005 (plant/faults.py)")
    p.add_argument("--hardware", default="plant.hardware:PlantHardware", help=argparse.SUPPRESS)
    add_bus_arguments(p)
    p.set_defaults(func=run)


def _hardware_class(spec: str) -> Any:
    from tools.cli import UserError
    mod, _, cls = spec.partition(":")
    try:
        return getattr(importlib.import_module(mod), cls or "PlantHardware")
    except (ImportError, AttributeError) as exc:
        raise UserError(f"cannot load the plant hardware {spec!r}: {exc}") from None


def run(args: argparse.Namespace) -> int:
    from tools.cli import UserError
    from plant.node import NodeOptions, PlantNode, format_summary

    try:
        options = NodeOptions(
            mode=args.mode, await_nodes=args.await_nodes, duration_s=args.duration,
            lockstep_timeout_s=args.lockstep_timeout, startup_timeout_s=args.startup_timeout,
            dc_safe=args.dc_safe, servo_safe=args.servo_safe, log_path=args.log,
            realtime_priority=args.rt_priority, stop_when_fallen_s=args.stop_when_fallen,
            truth_every=args.truth_every, faults=tuple(args.faults), speed=args.speed)
    except ValueError as exc:
        raise UserError(str(exc)) from None
    for path in (args.log, args.summary_json):
        if path is not None and path.parent and not path.parent.exists():
            raise UserError(f"{path}: directory {path.parent} does not exist")

    hw_cls = _hardware_class(args.hardware)
    config_cls = getattr(importlib.import_module(hw_cls.__module__), "PlantConfig", None)
    params = dict(args.params)
    spec = spec_from_args(args)
    bus = open_bus(spec)                     # first: a wrong bus flag fails before PyBullet loads
    hardware = None
    try:
        try:
            if config_cls is not None:
                hardware = hw_cls(config_cls(scenario=args.scenario, scenario_params=params, seed=args.seed,
                                             mass_scale=args.mass_scale, friction=args.friction,
                                             fsr_gain=args.fsr_gain, gui=args.gui))
            else:
                hardware = hw_cls()
        except (ValueError, KeyError, TypeError) as exc:
            raise UserError(f"cannot build the plant (scenario {args.scenario!r}, params {params}): {exc}") from None
        meta = {"scenario": args.scenario, "params": params, "seed": args.seed, "mass_scale": args.mass_scale,
                "friction": args.friction, "fsr_gain": args.fsr_gain, "mode": args.mode, "bus": spec.describe()}
        log.info("plant on %s, %s, scenario %s", spec.describe(), args.mode, args.scenario)
        from tools.idle_poll import IdlePoller
        with IdlePoller() if args.idle_poll and args.mode == "realtime" else contextlib.nullcontext():
            summary = PlantNode(bus, hardware, options, meta=meta).run()
    finally:
        bus.shutdown()
        if hardware is not None:
            hardware.close()
    print(format_summary(summary), flush=True)
    if args.summary_json is not None:
        args.summary_json.write_text(json.dumps({**meta, **summary}, indent=2) + "\n")
    return 0
