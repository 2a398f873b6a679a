"""`hurohil doctor`: which CAN transports work on this machine, and the system's reason when not.

Exit code 0 when at least one bus hurohil can run on (the embedded bus or SocketCAN) works, 1 when
none does.
"""
from __future__ import annotations

import argparse
import json
import sys

from bus import transports


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "doctor", help="which CAN transports work here, and why not",
        description="Probe SocketCAN (with the kernel's answer), whether a vcan link could be "
        "created, the embedded hurohil bus (two buses exchange one CAN FD frame on a throwaway "
        "channel) and every python-can interface (does its module import). Changes nothing.")
    p.add_argument("--socketcan-channel", default="vcan0", metavar="NAME",
                   help="SocketCAN channel to try (default: vcan0)")
    p.add_argument("--realtime", type=float, nargs="?", const=2.0, default=None, metavar="S",
                   help="also run a 1 ms loop for S seconds (default 2), then S more with idle polling "
                        "(hurohil run's real-time default), and report how late it wakes, SCHED_FIFO "
                        "permission, RT throttling and steal time: what --mode realtime can expect")
    p.add_argument("--json", action="store_true", help="print the result as JSON")
    p.set_defaults(func=run)


def collect(socketcan_channel: str = "vcan0") -> dict[str, object]:
    """Everything doctor reports, as plain data (the --json output)."""
    sc_ok, sc_why = transports.socketcan_status(socketcan_channel)
    vc_ok, vc_why = transports.vcan_status()
    em_ok, em_why = transports.embedded_status()
    return {
        "socketcan": {"ok": sc_ok, "channel": socketcan_channel, "reason": sc_why},
        "vcan": {"ok": vc_ok, "reason": vc_why, "links": transports.ip_vcan_links()},
        "embedded": {"ok": em_ok, "interface": transports.EMBEDDED_INTERFACE, "reason": em_why},
        "interfaces": [s.to_dict() for s in transports.interface_statuses()],
    }


def run(args: argparse.Namespace) -> int:
    realtime = None
    if args.realtime is not None:            # first: a quiet process, and a bad value fails at once
        from tools.cli import UserError
        from tools.rt_probe import probe
        from tools.idle_poll import IdlePoller
        try:
            realtime = probe(args.realtime)
        except ValueError as exc:
            raise UserError(f"--realtime: {exc}") from None
        with IdlePoller():
            polled = probe(args.realtime)
        realtime["idle_poll"] = {k: polled[k] for k in (
            "steal_pct", "lateness_p50_us", "lateness_p99_us", "lateness_max_us", "periods", "missed",
            "late_beyond_slack")}
    report = collect(args.socketcan_channel)
    if realtime is not None:
        report["realtime"] = realtime
    usable = report["embedded"]["ok"] or report["socketcan"]["ok"]  # type: ignore[index]
    if args.json:
        print(json.dumps(report, indent=2))
        return 0 if usable else 1
    from rich.console import Console
    from rich.markup import escape
    from rich.table import Table

    console = Console(file=sys.stdout, width=None if sys.stdout.isatty() else 120)
    mark = {True: "[green]yes[/green]", False: "[red]no[/red]"}
    t = Table(title="hurohil transports on this machine")
    t.add_column("transport")
    t.add_column("works")
    t.add_column("why", overflow="fold")
    sc, vc, em = report["socketcan"], report["vcan"], report["embedded"]
    t.add_row(f"socketcan ({sc['channel']})", mark[sc["ok"]], escape(sc["reason"]))  # type: ignore[index]
    t.add_row("vcan link creation", mark[vc["ok"]], escape(vc["reason"]))  # type: ignore[index]
    t.add_row("embedded (-i hurohil)", mark[em["ok"]], escape(em["reason"]))  # type: ignore[index]
    console.print(t)
    it = Table(title="python-can interfaces (importable is necessary, not sufficient: the "
               "driver or device is checked only when a bus opens)")
    it.add_column("interface")
    it.add_column("imports")
    it.add_column("from")
    it.add_column("notes", overflow="fold")
    for s in report["interfaces"]:  # type: ignore[union-attr]
        it.add_row(s["name"], mark[s["importable"]], s["source"], escape(s["reason"]))
    console.print(it)
    if "realtime" in report:
        _print_realtime(console, report["realtime"])  # type: ignore[arg-type]
    console.print("usable here: " + (", ".join(
        n for n, ok in (("embedded bus (default)", em["ok"]), ("socketcan", sc["ok"])) if ok)  # type: ignore[index]
        or "none: see the reasons above"), markup=False)
    return 0 if usable else 1


def _print_realtime(console, r: dict[str, object]) -> None:  # type: ignore[no-untyped-def]
    from rich.table import Table

    from tools.rt_probe import verdict
    t = Table(title=f"real time: an idle 1 ms loop for {r['duration_s']:g} s, as the real-time plant runs it")
    t.add_column("fact")
    t.add_column("value", overflow="fold")
    throttle = (f"{r['rt_runtime_us']} of every {r['rt_period_us']} us" if r["rt_runtime_us"] is not None
                else "unknown")
    steal = f"{r['steal_pct']:.1f} %" if r["steal_pct"] is not None else "unknown"
    for fact, value in (("CPUs", r["cpus"]), ("scheduling", r["scheduling"]),
                        ("RT throttling (SCHED_FIFO may run)", throttle),
                        ("hypervisor", {True: "yes", False: "no", None: "unknown"}[r["hypervisor"]]),  # type: ignore[index]
                        ("steal during the probe", steal),
                        ("wake-up lateness p50 / p99 / max",
                         f"{r['lateness_p50_us']:.0f} / {r['lateness_p99_us']:.0f} / {r['lateness_max_us']:.0f} us"),
                        ("periods run / missed", f"{r['periods']} / {r['missed']}")):
        t.add_row(fact, str(value))
    polled = r.get("idle_poll")
    if isinstance(polled, dict):
        ps = f"{polled['steal_pct']:.1f} %" if polled["steal_pct"] is not None else "unknown"
        t.add_row("idle polling (real-time default): lateness p50 / p99 / max, missed, steal",
                  f"{polled['lateness_p50_us']:.0f} / {polled['lateness_p99_us']:.0f} / "
                  f"{polled['lateness_max_us']:.0f} us, {polled['missed']}, {ps}")
    console.print(t)
    console.print(verdict(r), markup=False)
    if isinstance(polled, dict):
        console.print("with idle polling, " + verdict({**r, **polled}), markup=False)
