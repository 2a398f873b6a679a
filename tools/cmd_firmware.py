"""`hurohil firmware`: run the PC104 and/or Atmega nodes on any bus.

`--node all` starts the two nodes as two processes (two bus nodes, as on the robot), each its own
python; `--node pc104` or `--node atmega` runs one in this process.
"""
from __future__ import annotations

import argparse
import logging
import subprocess
import sys
from pathlib import Path
from typing import Any

from bus.spec import add_bus_arguments, open_bus, spec_from_args

log = logging.getLogger(__name__)

MOTIONS = ("stand", "walk")
FEEDFORWARDS = ("static", "dynamic")    # firmware_py.gait.FEEDFORWARDS (not imported: a fast --help)


def add_controller_arguments(p: argparse.ArgumentParser) -> None:
    """Flags that choose and tune the PC104's controller; `hurohil run` passes them through."""
    g = p.add_argument_group("controller")
    g.add_argument("--controller", choices=("hurosot", "ifpc"), default="hurosot",
                   help="PC104 controller: hurosot (seed 000) or ifpc (seed 001)")
    g.add_argument("--motion", choices=MOTIONS, default="stand",
                   help="what the gait player plays: stand (double support) or walk")
    g.add_argument("--steps", type=int, default=20, help="walk: number of steps")
    g.add_argument("--zmp-x-mm", type=float, default=-15.0,
                   help="stand: pre-designed ZMP x in the feet frame, mm (default -15: 15 mm behind "
                        "the sole centre, towards the heel; see firmware_py/hurosot.py)")
    g.add_argument("--pivot", choices=("hip", "waist"), default="hip",
                   help="joint that swings the upper body for x compensation (hip pitch or waist pitch)")
    g.add_argument("--no-compensation", dest="compensation", action="store_false",
                   help="disable the online upper-body ZMP compensation")
    g.add_argument("--no-arm-swing", dest="arm_swing", action="store_false",
                   help="disable the yaw-moment-cancelling arm swing")
    g.add_argument("--no-push-hold", dest="push_hold", action="store_false",
                   help="the paper's compensation only: do not hold it through a push seen by the IMU "
                        "(see firmware_py/hurosot.py PUSH_RATE_RAD_S)")
    g.add_argument("--feedforward", choices=FEEDFORWARDS, default="static",
                   help="walk: the joint PIDs' torque feedforward, static (gravity and the weight at the "
                        "planned ZMP, default) or dynamic (inverse dynamics of the planned motion; see "
                        "firmware_py/gait.py FEEDFORWARDS)")
    g.add_argument("--servo-calibration", metavar="FILE|datasheet", default=None,
                   help="the Atmega's servo trim table (default: firmware_py/servo_calibration.json, "
                        "measured on the seed-0 plant build; `datasheet`: the datasheet's trims; "
                        "make one for another build with `python -m tools.calibrate_servos --seed N`)")


def register(subparsers: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    p = subparsers.add_parser("firmware", help="run the PC104 and/or Atmega firmware nodes",
                              description="The controller firmware as CAN nodes: PC104 (1 ms: legs, "
                                          "ZMP, gait, balance) and Atmega (20 ms: upper-body RC servos).")
    p.add_argument("--node", choices=("pc104", "atmega", "all"), default="all")
    p.add_argument("--mode", choices=("lockstep", "realtime"), default="lockstep")
    p.add_argument("--log", type=Path, metavar="DIR", help="write <node>.npz per-tick logs into DIR")
    p.add_argument("--summary-dir", type=Path, metavar="DIR", help="write <node>_summary.json into DIR")
    p.add_argument("--receive-all", action="store_true",
                   help="the node receives (and counts) every frame on the bus; default: an acceptance "
                        "filter passes only the messages the DBC names it a receiver of, as a CAN "
                        "controller's filter does")
    add_controller_arguments(p)
    add_bus_arguments(p)
    p.set_defaults(func=main)


def controller_argv(args: argparse.Namespace) -> list[str]:
    """The controller flags of `args` as a command line (for child processes)."""
    argv = ["--controller", args.controller, "--motion", args.motion, "--steps", str(args.steps),
            "--zmp-x-mm", str(args.zmp_x_mm), "--pivot", args.pivot]
    if not args.compensation:
        argv.append("--no-compensation")
    if not args.arm_swing:
        argv.append("--no-arm-swing")
    if not args.push_hold:
        argv.append("--no-push-hold")
    if args.feedforward != "static":
        argv += ["--feedforward", args.feedforward]
    if args.servo_calibration is not None:
        argv += ["--servo-calibration", args.servo_calibration]
    return argv


def bus_argv(args: argparse.Namespace) -> list[str]:
    """The bus flags of `args` as a command line (for child processes)."""
    argv: list[str] = []
    for flag, value in (("--interface", args.interface), ("--channel", args.channel),
                        ("--bitrate", args.bitrate), ("--data-bitrate", args.data_bitrate)):
        if value is not None:
            argv += [flag, str(value)]
    if args.fd is not None:
        argv.append("--fd" if args.fd else "--no-fd")
    for item in args.bus_arg:
        argv += ["--bus-arg", item]
    return argv


def servo_calibration(value: str | None) -> Path | None:
    """The trim table a --servo-calibration value names (UserError when it cannot be used)."""
    from firmware_py.servo_map import calibration_from_arg
    from tools.cli import UserError
    try:
        return calibration_from_arg(value)
    except ValueError as exc:
        raise UserError(str(exc)) from None


def build_controller(args: argparse.Namespace) -> Any:
    if args.controller == "ifpc":
        from firmware_py.ifpc_controller import IfpcOptions, IfpcPc104Controller
        return IfpcPc104Controller(IfpcOptions(servo_calibration=servo_calibration(args.servo_calibration)))
    from firmware_py.hurosot import HuroSotController, HuroSotOptions
    return HuroSotController(HuroSotOptions(motion=args.motion, steps=args.steps, zmp_x_m=args.zmp_x_mm / 1000.0,
                                            compensation=args.compensation, arm_swing=args.arm_swing,
                                            pivot=args.pivot, feedforward=args.feedforward,
                                            push_hold=args.push_hold))


def _paths(args: argparse.Namespace, node: str) -> tuple[str | None, str | None]:
    logp = str(args.log / f"{node}.npz") if args.log else None
    sump = str(args.summary_dir / f"{node}_summary.json") if args.summary_dir else None
    return logp, sump


def main(args: argparse.Namespace) -> int:
    calibration = servo_calibration(args.servo_calibration)   # a bad table fails here, before any bus opens
    if args.node == "all":
        base = [sys.executable, "-m", "tools.cli", "firmware", "--mode", args.mode]
        extra = controller_argv(args) + bus_argv(args)
        if args.log:
            extra += ["--log", str(args.log)]
        if args.summary_dir:
            extra += ["--summary-dir", str(args.summary_dir)]
        if args.receive_all:
            extra.append("--receive-all")
        procs = [subprocess.Popen(base + ["--node", n] + extra) for n in ("pc104", "atmega")]
        try:
            return max(p.wait() for p in procs)
        except KeyboardInterrupt:
            return max(p.wait() for p in procs)
    spec = spec_from_args(args)
    if args.receive_all:
        bus = open_bus(spec)
    else:
        from bus.codec import Codec
        from firmware_py.node_runtime import acceptance_filters
        bus = open_bus(spec, can_filters=acceptance_filters(Codec(), args.node.upper()))
    logp, sump = _paths(args, args.node)
    try:
        if args.node == "pc104":
            from firmware_py.pc104 import Pc104Node
            node: Any = Pc104Node(bus, build_controller(args), mode=args.mode, log_path=logp, summary_path=sump)
        else:
            from firmware_py.atmega import AtmegaNode
            from firmware_py.model import nominal_model
            from firmware_py.servo_map import ServoMapper, ServoTable
            model = nominal_model()
            mapper = ServoMapper(ServoTable.from_hardware(model.hardware, calibration),
                                 initial_rad=model.standing_upper_q)
            node = AtmegaNode(bus, mapper, mode=args.mode, log_path=logp, summary_path=sump)
        summary = node.run()
    finally:
        bus.shutdown()
    frames = summary.get("frames", {})
    print(f"{args.node} {args.mode}: {summary.get('ticks', summary.get('periods'))} periods, "
          f"{summary.get('deadline_misses', 0)} deadline misses, "
          f"compute p50 {summary.get('compute_p50_us', 0):.0f} us p99 {summary.get('compute_p99_us', 0):.0f} us, "
          f"bad frames {sum(v for k, v in frames.items() if k != 'decoded')}"
          f" ({summary.get('stop_reason') or 'stopped'})", file=sys.stderr)
    return 0
