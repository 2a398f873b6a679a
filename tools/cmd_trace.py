"""`hurohil trace stats|decode|plot|check`: inspect any CAN log python-can reads against any DBC.

stats   per-message counts, periods, cycle-time conformance, counters, decode errors, bus load
        (table or --json); --live watches a bus instead of a file, refreshing once a second.
decode  decoded signals with timestamps, streamed as CSV (long format) or JSON lines.
plot    signals against time, one axis per unit; --zmp for the ZMP view of a hurohil trace.
check   one line per violation and exit 1 (cycle time, counters, decoding), else exit 0.
replay  a recorded run's inputs into a firmware node again; exit 1 if its answers differ
        (tools.trace_replay).
diff    two recordings compared frame for frame, signal by signal; exit 1 if they differ
        (tools.trace_diff).

Reading is python-can's (tools.trace_io), decoding cantools' through bus.codec; the statistics
and their definitions live in tools.trace_stats.
"""
from __future__ import annotations

import argparse
import functools
import json
import os
import shlex
import subprocess
import sys
from pathlib import Path
from typing import Any

from bus.codec import Codec, load_dbc
from bus.spec import add_bus_arguments, open_bus, spec_from_args
from dbc import hsrv_dbc_path
from tools.cli import UserError
from tools.trace_io import StartInfo, TraceSource, iter_bus, start_at
from tools.trace_stats import Tolerance, TraceStats, dbc_bitrates

DBC_HELP = "DBC file ('hsrv' = the shipped dbc/hsrv.dbc)"
DEFINITIONS = """definitions (T = GenMsgCycleTime, gap = time since the previous frame of the same ID):
  lost (gaps) round(gap/T) - 1 frames when >= 2    repeated (gaps) gap < T/2
  late     gap > T + tolerance, not lost        period error    |gap - T|, p50/p99
  early    gap < T - tolerance, not repeated, not the catch-up after a late frame
           (where the counter stepped exactly, nothing is lost or repeated: the gap is late/early)
  counters an unsigned 2..32-bit signal named like *Alive*/*Rolling*/*Tick*/*Counter*/*Cnt*/*Ctr*
           (not *Err*/*Fault*/*Miss*/*Fail*/*Drop*/*Lost*/*Overrun*/*Reset*); with a time unit
           (s/ms/us) it must advance by T in that unit (hsrv.dbc Tick: +cycle ms), else by 1
           modulo max+1; lost = missed steps, repeated = no step, jumps = anything else
  bus load worst-case frame bits (bus.frame_timing, stuffing + intermission) per window
           at the DBC's Baudrate/BaudrateCANFD, or -b/--data-bitrate, else 1M/5M
Details: tools/trace_stats.py and tools/trace_signals.py."""


def _db(arg: str | None, default_hsrv: bool):
    if arg is None and not default_hsrv:
        return None
    path = hsrv_dbc_path() if arg in (None, "hsrv") else Path(arg)
    return load_dbc(path, strict=False)


def _pipe_safe(func):
    """`hurohil trace ... | head` closes the pipe early: that is the reader's choice, not an error."""
    @functools.wraps(func)
    def wrapper(args: argparse.Namespace) -> int:
        try:
            return func(args)
        except BrokenPipeError:
            devnull = os.open(os.devnull, os.O_WRONLY)
            os.dup2(devnull, sys.stdout.fileno())
            return 0
    return wrapper


def _tolerance(text: str) -> Tolerance:
    try:
        return Tolerance.parse(text)
    except ValueError as exc:
        raise UserError(str(exc)) from None


def _start(frames, db, arg: str) -> tuple[object, StartInfo | None]:
    """Apply --start-at: 'auto' = the DBC's SimTick if it has one (hurohil), 'none', or a message
    name / ID."""
    if arg == "none" or (arg == "auto" and db is None):
        return frames, None
    if arg == "auto":
        try:
            m = db.get_message_by_name("SimTick")
        except KeyError:
            return frames, None
        return start_at(frames, m.frame_id, m.is_extended_frame, m.name)
    try:
        aid = int(arg, 0)
        m = None
        if db is not None:
            m = next((x for x in db.messages if x.frame_id == aid), None)
        return start_at(frames, aid, aid > 0x7FF if m is None else m.is_extended_frame, m.name if m else arg)
    except ValueError:
        pass
    if db is None:
        raise UserError(f"--start-at {arg}: a message name needs --dbc (or give an ID like 0x10)")
    try:
        m = db.get_message_by_name(arg)
    except KeyError:
        raise UserError(f"--start-at {arg}: no such message in the DBC") from None
    return start_at(frames, m.frame_id, m.is_extended_frame, m.name)


def _start_dict(info: StartInfo | None) -> dict[str, Any] | None:
    if info is None:
        return None
    return {"message": info.name, "found": info.found, "skipped_frames": info.skipped}


def _names(values: list[str] | None) -> list[str]:
    return [n for v in values or [] for n in v.split(",") if n]


# ---- stats ----------------------------------------------------------------------------------
def _stats_engine(args: argparse.Namespace, db) -> tuple[TraceStats, str]:
    nom, dat, src = dbc_bitrates(db, args.bitrate, args.data_bitrate)
    if args.window <= 0:
        raise UserError("--window must be a positive number of seconds")
    st = TraceStats(db, bitrate=nom, data_bitrate=dat, tolerance=_tolerance(args.tolerance),
                    window_s=args.window, full_decode=args.full_decode)
    return st, src


def _snapshot(st: TraceStats, src: str, **extra: Any) -> dict[str, Any]:
    res = st.result()
    res["bus_load"]["bitrate_source"] = src
    res.update(extra)
    return res


def _stats(args: argparse.Namespace) -> int:
    db = _db(args.dbc, default_hsrv=False)
    if args.live:
        return _stats_live(args, db)
    if not args.file:
        raise UserError("give a log FILE, or --live to watch a bus")
    if args.interface or args.channel or args.duration is not None:
        raise UserError("-i/-c/--duration are for --live; reading a FILE needs none of them")
    st, src = _stats_engine(args, db)
    source = TraceSource(args.file)
    frames, start = _start(source, db, args.start_at)
    st.consume(frames)
    res = _snapshot(st, src, file=str(source.path), dbc=args.dbc, start=_start_dict(start),
                    stopped=source.stop_line())
    if args.json:
        print(json.dumps(res, indent=2))
        if res["stopped"]:
            print(res["stopped"], file=sys.stderr)
    else:
        from tools.trace_table import print_table
        print_table(res, f"{source.path}" + (f"  (DBC {args.dbc})" if args.dbc else "  (no DBC)"))
    return 0


def _stats_live(args: argparse.Namespace, db) -> int:
    from rich.live import Live

    from tools.trace_table import console as make_console
    from tools.trace_table import print_table, render
    if args.file:
        raise UserError("--live reads a bus, not a file: drop FILE or drop --live")
    spec = spec_from_args(args)
    st, src = _stats_engine(args, db)
    title = f"live {spec.describe()}" + (f"  (DBC {args.dbc})" if args.dbc else "")
    console = make_console()
    bus = open_bus(spec)
    live = None

    def tick() -> None:
        res = _snapshot(st, src, bus=spec.describe())
        if args.json:
            print(json.dumps(res, separators=(",", ":")), flush=True)
        elif live is not None:
            live.update(render(res, title))
        else:
            print_table(res, title, console)

    try:
        if not args.json and console.is_terminal:
            live = Live(render(_snapshot(st, src), title), console=console, refresh_per_second=4)
            live.start()
        try:
            for msg in iter_bus(bus, args.duration, on_tick=tick, tick_s=1.0):
                st.feed(msg)
        except KeyboardInterrupt:
            pass
    finally:
        if live is not None:
            live.stop()
        bus.shutdown()
    res = _snapshot(st, src, bus=spec.describe())
    if args.json:
        print(json.dumps(res, separators=(",", ":")))
    elif live is None:
        print_table(res, title, console)
    return 0


# ---- decode ---------------------------------------------------------------------------------
def _decode(args: argparse.Namespace) -> int:
    from tools.trace_decode import Decoder, select_signals, write_csv, write_jsonl
    db = _db(args.dbc, default_hsrv=True)
    codec = Codec(db, log_limit=0)
    selection = select_signals(db, _names(args.signals))
    source = TraceSource(args.file)
    dec = Decoder(codec, selection)
    out = open(args.out, "w", newline="") if args.out else sys.stdout
    try:
        (write_csv if args.format == "csv" else write_jsonl)(dec(source), out)
        out.flush()
    finally:
        if args.out:
            out.close()
    errs = {k: v for k, v in codec.errors.items() if v and k not in ("error_frame", "remote_frame")}
    if errs:
        print(f"trace decode: {dec.decoded} frames decoded; not decoded: "
              + ", ".join(f"{k.replace('_', ' ')} {v}" for k, v in errs.items()), file=sys.stderr)
    if source.stop_line():
        print(source.stop_line(), file=sys.stderr)
    return 0


# ---- plot -----------------------------------------------------------------------------------
def _plot(args: argparse.Namespace) -> int:
    from tools.trace_plot import collect, plot_signals, plot_zmp, resolve_plot_signals, zmp_selection
    db = _db(args.dbc, default_hsrv=True)
    names = _names(args.signal)
    if not names and not args.zmp:
        raise UserError("say what to plot: --signal NAME [...] and/or --zmp")
    if args.out and not args.out.lower().endswith((".png", ".svg", ".pdf")):
        raise UserError(f"--out {args.out}: write a .png (or .svg/.pdf) file name")
    selection = resolve_plot_signals(db, names) if names else {}
    zsel = zmp_selection(db) if args.zmp else {}
    merged = {k: list(dict.fromkeys(selection.get(k, []) + zsel.get(k, []))) for k in {**selection, **zsel}}
    codec = Codec(db, log_limit=0)
    source = TraceSource(args.file)
    series, t0 = collect(source, codec, merged)
    if source.stop_line():
        print(source.stop_line(), file=sys.stderr)
    if not any(len(s.t) for s in series.values()):
        raise UserError(f"{args.file}: none of the chosen signals occur in the trace")
    title = str(source.path)
    if names:
        sel_series = {f"{m}.{s}": series[f"{m}.{s}"] for m, sigs in selection.items() for s in sigs}
        out = args.out
        if args.zmp and out:
            p = Path(out)
            out = str(p.with_name(p.stem + "_signals" + p.suffix))
        plot_signals(sel_series, t0, out, title)  # type: ignore[arg-type]
        if out:
            print(f"wrote {out}", file=sys.stderr)
    if args.zmp:
        plot_zmp(series, t0, args.out, title + " - ZMP")
        if args.out:
            print(f"wrote {args.out}", file=sys.stderr)
    return 0


# ---- check ----------------------------------------------------------------------------------
def _check(args: argparse.Namespace) -> int:
    from tools.trace_check import Checker
    db = _db(args.dbc, default_hsrv=True)
    if args.max_lines is not None and args.max_lines < 0:
        raise UserError("--max-lines must be >= 0")
    checker = Checker(db, lambda line: print(line, flush=False), tolerance=_tolerance(args.tolerance),
                      allow_unknown=args.allow_unknown, max_lines=args.max_lines,
                      full_decode=args.full_decode, source_name=args.file)
    source = TraceSource(args.file)
    frames, start = _start(source, db, args.start_at)
    checker.consume(frames)
    n = checker.finish(source.stop_line())
    sys.stdout.flush()
    frames = checker.stats.frames
    if start is not None and start.skipped:
        print(f"trace check: {start.skipped} frames before the first {start.name} not checked", file=sys.stderr)
    if n:
        print(f"trace check: {n} violation{'s' if n != 1 else ''} in {frames} frames of {source.path}", file=sys.stderr)
        return 1
    print(f"trace check: ok, {frames} frames of {source.path} (tolerance {checker.stats.tolerance.describe()})",
          file=sys.stderr)
    return 0


def _trace_of(arg: str) -> Path:
    """A trace file, or the trace of a `hurohil run` folder."""
    path = Path(arg)
    if not path.is_dir():
        return path
    traces = sorted(p for p in path.iterdir() if p.name.startswith("trace."))
    if not traces:
        raise UserError(f"{path}: no trace.blf or trace.asc in this folder; give a run folder or a trace file")
    return traces[0]


def _replay(args: argparse.Namespace) -> int:
    import tempfile
    import uuid
    from tools.trace_replay import build_plan, node_command, node_ids, replay, start_node, wait_for_node
    node = args.node.upper()
    run_dir = Path(args.run) if Path(args.run).is_dir() else Path(args.run).parent
    path = _trace_of(args.run)
    start = not args.no_start
    if start and not (run_dir / "command.json").exists():
        raise UserError(f"{run_dir}: no command.json to start the {args.node} from; give a `hurohil run` folder, "
                        "or --no-start with the node already on the bus (bus flags)")
    try:
        extra = shlex.split(args.node_args)
    except ValueError as exc:
        raise UserError(f"--node-args {args.node_args!r}: {exc}") from None
    if extra and not start:
        raise UserError("--node-args needs a node this command starts (drop --no-start)")
    codec = Codec()
    source = TraceSource(path)
    plan = build_plan(source, codec, node)
    if source.stop_line():
        print(f"trace replay: {source.stop_line()}", file=sys.stderr)
    if not plan.order:
        raise UserError(f"{path}: the recording holds no frame the {args.node} sent after the first SimTick; "
                        "nothing to compare")
    spec = spec_from_args(args)
    proc = None
    tmp = tempfile.TemporaryDirectory(prefix="hurohil-replay-")
    try:
        if start:
            from bus.spec import BusSpec
            channel = f"replay-{os.getpid()}-{uuid.uuid4().hex[:6]}"
            spec = BusSpec(interface="hurohil", channel=channel)
            argv = node_command(run_dir, node, channel, extra)
            proc = start_node(argv, Path(tmp.name) / "node.log")
        ids = node_ids(codec, node)
        bus = open_bus(spec, can_filters=[{"can_id": i, "can_mask": 0x7FF, "extended": False} for i in ids])
        try:
            alive = (lambda: proc.poll() is None) if proc is not None else (lambda: True)
            if not wait_for_node(bus, set(ids), args.startup_timeout, alive):
                tail = (Path(tmp.name) / "node.log").read_text().strip()[-1500:] if start else ""
                why = "exited" if not alive() else f"sent nothing within {args.startup_timeout:g} s"
                raise UserError(f"the {args.node} {why} on {spec.describe()}"
                                + (f"; its log ends:\n{tail}" if tail else ""))
            stopping = codec.encode("SimTick", {"Tick": plan.ticks, "Mode": 2})
            res = replay(plan, bus, codec, answer_timeout_s=args.answer_timeout, alive=alive,
                         stopping_frame=stopping)
        finally:
            bus.shutdown()
        if proc is not None:
            try:
                proc.wait(30)
            except subprocess.TimeoutExpired:
                proc.terminate()
                proc.wait(10)
    finally:
        if proc is not None and proc.poll() is None:
            proc.kill()
        tmp.cleanup()
    same = not res.missing and not res.departures
    if args.json:
        print(json.dumps({"trace": str(path), "node": args.node, "ticks": plan.ticks, "same": same,
                          "node_args": extra, **res.as_dict()}))
    else:
        print(f"trace replay: {plan.ticks} ticks of {path} into the {args.node}"
              + (f" ({' '.join(extra)})" if extra else "") + f", {res.wall_s:.1f} s")
        for name, (n, ok) in res.per_message.items():
            print(f"  {name:<16} {ok:>6} of {n:>6} identical")
        if res.first is not None:
            f = res.first
            print(f"  first departure: tick {f.tick}, {f.message}.{f.signal} recorded {f.recorded!r}, "
                  f"replayed {f.replayed!r} ({len(res.departures)} frames differ)")
            worst = sorted(res.max_abs_diff.items(), key=lambda kv: -kv[1])[:5]
            print("  largest differences: " + ", ".join(f"{k} {v:.4g}" for k, v in worst))
        if res.missing:
            name, tick = res.missing[0]
            print(f"  {len(res.missing)} recorded frames never came back, the first {name} of tick {tick}")
        print("  same answers, frame for frame" if same else "  answers differ from the recording")
    return 0 if same else 1


def _diff(args: argparse.Namespace) -> int:
    from tools.trace_diff import KEEP_DEPARTURES, diff
    paths = [_trace_of(a) for a in (args.a, args.b)]
    db = _db(args.dbc, default_hsrv=True)
    codec = Codec(db)
    for name in args.ignore or []:
        msg, _, sig = name.partition(".")
        try:
            m = db.get_message_by_name(msg)
        except KeyError:
            raise UserError(f"--ignore {name}: no message {msg!r} in the DBC") from None
        if sig and sig not in {s.name for s in m.signals}:
            raise UserError(f"--ignore {name}: {msg} has no signal {sig!r}")
    if not args.atol >= 0:
        raise UserError(f"--atol must be >= 0, got {args.atol}")
    window = tuple(None if s is None else int(round(s * 1000)) for s in (args.since, args.until))
    if None not in window and window[1] <= window[0]:
        raise UserError(f"--until {args.until:g} must come after --from {args.since:g}")
    sources = [TraceSource(p) for p in paths]
    starts = [_start(src, db, args.start_at) for src in sources]
    res = diff(starts[0][0], starts[1][0], codec, ignore=args.ignore or [], stamps=args.stamps, atol=args.atol,
               ticks=window)
    for src in sources:
        if src.stop_line():
            print(f"trace diff: {src.stop_line()}", file=sys.stderr)
    if args.json:
        print(json.dumps({"a": str(paths[0]), "b": str(paths[1]), "stamps": args.stamps, "atol": args.atol,
                          "start": [_start_dict(info) for _it, info in starts], **res.as_dict()}))
        return 0 if res.same else 1
    print(f"trace diff: {paths[0]} ({res.frames_a} frames) against {paths[1]} ({res.frames_b})"
          + (", time stamps too" if args.stamps else ""))
    for name, (n, ok) in res.per_message.items():
        print(f"  {name:<16} {ok:>7} of {n:>7} identical")
    for label, keys in (("only in A", res.only_a), ("only in B", res.only_b)):
        if keys:
            name, tick, _n = keys[0]
            print(f"  {len(keys)} frames {label}, the first {name}" + (f" of tick {tick}" if tick >= 0 else ""))
    if res.raw_only_a or res.raw_only_b:
        print(f"  frames the DBC does not decode: {res.raw_only_a} only in A, {res.raw_only_b} only in B")
    for d in res.departures[:args.max_lines]:
        print(f"  tick {d.tick}: {d.message}.{d.signal} A {d.recorded!r}, B {d.replayed!r}")
    if res.differing > min(args.max_lines, KEEP_DEPARTURES):
        print(f"  ... {res.differing} frames differ in all")
    if res.max_abs_diff:
        worst = sorted(res.max_abs_diff.items(), key=lambda kv: -kv[1])[:5]
        print("  largest differences: " + ", ".join(f"{k} {v:.4g}" for k, v in worst))
    print("  the same frames, signal for signal" if res.same else "  the recordings differ")
    return 0 if res.same else 1


# ---- parser ---------------------------------------------------------------------------------
def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("trace", help="inspect CAN logs: stats, decode, plot, check, replay, diff",
                              description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="trace_command", metavar="ACTION")

    def _help(_args: argparse.Namespace) -> int:
        p.print_help()
        return 2

    p.set_defaults(func=_help)
    tol_help = "allowed deviation from GenMsgCycleTime: fraction (0.1), percent (10%%) or time (0.2ms); default 10%%"

    s = sub.add_parser("stats", help="per-message statistics and bus load of a log (or --live bus)",
                       epilog=DEFINITIONS, formatter_class=argparse.RawDescriptionHelpFormatter)
    s.add_argument("file", nargs="?", help="log file (.blf .asc .log .trc .csv .mf4, optionally .gz)")
    s.add_argument("--dbc", help=DBC_HELP + "; without it: timing and load only")
    s.add_argument("--json", action="store_true", help="print JSON instead of a table")
    s.add_argument("--tolerance", default="10%", help=tol_help)
    s.add_argument("--window", type=float, default=1.0, help="bus-load window in s (default 1)")
    s.add_argument("--start-at", default="auto", metavar="MSG",
                   help="(files) analyse from the first frame of this message (name or ID) on; 'auto' (default): "
                   "SimTick when the DBC has it (hurohil nodes announce INIT status before time starts), "
                   "'none': from the first frame")
    s.add_argument("--full-decode", action="store_true",
                   help="decode every frame with cantools instead of the raw fast path (slower, same counts)")
    s.add_argument("--live", action="store_true", help="watch a live bus (bus flags below), refresh every second")
    s.add_argument("--duration", type=float, help="with --live: stop after this many seconds (default: Ctrl-C)")
    add_bus_arguments(s)
    s.set_defaults(func=_pipe_safe(_stats))

    d = sub.add_parser("decode", help="decoded signals with timestamps (CSV or JSON lines), streaming")
    d.add_argument("file")
    d.add_argument("--dbc", help=DBC_HELP + " (default: hsrv)")
    d.add_argument("--signals", nargs="+", metavar="NAME",
                   help="Signal or Message.Signal, globs allowed (default: all)")
    d.add_argument("--format", choices=("csv", "jsonl"), default="csv")
    d.add_argument("-o", "--out", help="output file (default: stdout)")
    d.set_defaults(func=_pipe_safe(_decode))

    pl = sub.add_parser("plot", help="signals against time, one axis per unit; --zmp ZMP view")
    pl.add_argument("file")
    pl.add_argument("--dbc", help=DBC_HELP + " (default: hsrv)")
    pl.add_argument("--signal", action="append", metavar="NAME",
                    help="Signal or Message.Signal to plot (repeatable, comma lists and globs allowed)")
    pl.add_argument("--zmp", action="store_true",
                    help="ZMP view: Pc104Telemetry ZmpMeas/ZmpDes and SimGroundTruth TrueZmp, x and y")
    pl.add_argument("--out", help="write a PNG instead of opening a window")
    pl.set_defaults(func=_pipe_safe(_plot))

    c = sub.add_parser("check", help="exit 1 and one line per violation of the DBC's cycle times, counters, decoding",
                       epilog=DEFINITIONS, formatter_class=argparse.RawDescriptionHelpFormatter)
    c.add_argument("file")
    c.add_argument("--dbc", help=DBC_HELP + " (default: hsrv)")
    c.add_argument("--tolerance", default="10%", help=tol_help)
    c.add_argument("--allow-unknown", action="store_true", help="IDs the DBC does not know are not violations")
    c.add_argument("--start-at", default="auto", metavar="MSG",
                   help="(files) analyse from the first frame of this message (name or ID) on; 'auto' (default): "
                   "SimTick when the DBC has it (hurohil nodes announce INIT status before time starts), "
                   "'none': from the first frame")
    c.add_argument("--max-lines", type=int, help="print at most this many violation lines (all are counted)")
    c.add_argument("--full-decode", action="store_true", help="decode every frame with cantools (slower)")
    c.set_defaults(func=_pipe_safe(_check))

    df = sub.add_parser("diff", help="two recordings compared frame for frame, signal by signal; exit 1 if they differ",
                        description=__import__("tools.trace_diff", fromlist=["x"]).__doc__,
                        formatter_class=argparse.RawDescriptionHelpFormatter)
    df.add_argument("a", help="log file, or a `hurohil run` folder (its trace)")
    df.add_argument("b", help="the other one")
    df.add_argument("--dbc", help=DBC_HELP + " (default: hsrv)")
    df.add_argument("--stamps", action="store_true",
                    help="also compare time stamps (to 1 us): lockstep traces are stamped in simulated time")
    df.add_argument("--ignore", action="append", metavar="MSG[.SIG]",
                    help="a message or one signal not to compare (repeatable)")
    df.add_argument("--from", dest="since", type=float, default=None, metavar="S",
                    help="compare frames from this simulated time on (their Tick, ms in hsrv.dbc)")
    df.add_argument("--until", type=float, default=None, metavar="S",
                    help="compare frames before this simulated time: e.g. the common part of a 1 s and a 4 s run")
    df.add_argument("--atol", type=float, default=0.0, metavar="X",
                    help="signals within X of each other (physical units) count as the same (default 0: "
                         "bit for bit, what lockstep gives); the largest differences are reported either way")
    df.add_argument("--start-at", default="auto", metavar="MSG",
                    help="compare from the first frame of this message on; 'auto' (default): SimTick when the DBC "
                    "has it, 'none': from the first frame")
    df.add_argument("--max-lines", type=int, default=5, help="departures to print (default 5; all are counted)")
    df.add_argument("--json", action="store_true", help="print one JSON object")
    df.set_defaults(func=_pipe_safe(_diff))

    r = sub.add_parser("replay", help="a recorded run's inputs into a firmware node again; exit 1 if its answers differ",
                       description=__import__("tools.trace_replay", fromlist=["x"]).__doc__,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    r.add_argument("run", help="a `hurohil run` folder (its trace and command.json), or a trace file")
    r.add_argument("--node", choices=("pc104", "atmega", "plant"), default="pc104",
                   help="node to replay into (default pc104); plant: the recorded commands into the plant")
    r.add_argument("--no-start", action="store_true",
                   help="do not start the node: replay onto the bus the flags name, where it already listens")
    r.add_argument("--answer-timeout", type=float, default=2.0, metavar="S",
                   help="wall seconds to wait for each recorded answer (default 2)")
    r.add_argument("--startup-timeout", type=float, default=60.0, metavar="S",
                   help="wall seconds to wait for the node's first frame (default 60)")
    r.add_argument("--json", action="store_true", help="print one JSON object")
    add_bus_arguments(r)
    r.add_argument("--node-args", default="", metavar="'FLAGS'",
                   help="extra flags for the node started, as one string: --node-args='--zmp-x-mm -10' "
                        "(the PC104), --node-args='--mass-scale 1.1' (the plant)")
    r.set_defaults(func=_replay)
