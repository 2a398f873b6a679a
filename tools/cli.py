"""`hurohil`: one console script, one subcommand module per job.

Each module in COMMANDS has `register(subparsers)`, which adds its parser and sets `func` to a
callable taking the parsed args and returning an exit code. Errors a user can mend (bad flags,
unreadable files, a bus that will not open) are `UserError`s and print one line, exit code 2.
"""
from __future__ import annotations

import argparse
import importlib
import logging
import os
import sys
from typing import Sequence

# One BLAS thread per process, set before numpy loads: every hurohil process works on vectors
# and matrices of a few dozen elements, where OpenBLAS's worker threads (one per core, spinning
# after each call) only take CPU from the other nodes of a run on a 2-core machine. The children
# of `hurohil run` inherit it; a user's own setting wins.
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

COMMANDS = [
    "tools.cmd_run",
    "tools.cmd_sweep",
    "tools.cmd_plant",
    "tools.cmd_firmware",
    "tools.cmd_busload",
    "tools.cmd_trace",
    "tools.cmd_doctor",
]


class UserError(Exception):
    """Something the user can mend; printed as one line."""


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="hurohil",
        description="Hardware-in-the-loop emulator for the HSR-V humanoid's CAN controller firmware.")
    parser.add_argument("-v", "--verbose", action="count", default=0, help="more log output (-vv for debug)")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMANDS:
        try:
            module = importlib.import_module(name)
        except ModuleNotFoundError as exc:
            if exc.name == name:  # not written yet
                continue
            raise
        module.register(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(level=[logging.WARNING, logging.INFO, logging.DEBUG][min(args.verbose, 2)],
                        format="%(levelname)s %(name)s: %(message)s")
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    from bus.codec import DbcLoadError
    from bus.spec import BusSpecError
    try:
        return int(args.func(args) or 0)
    except (UserError, DbcLoadError, BusSpecError) as exc:
        print(f"hurohil {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"hurohil {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    # `python -m tools.cli` (how `hurohil run` starts its nodes) runs this file as __main__: run the
    # tools.cli module's main instead, so that the UserError the commands raise (imported from
    # tools.cli) is the class caught here, not a twin of __main__'s
    from tools.cli import main as _main
    sys.exit(_main())
