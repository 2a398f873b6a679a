"""`hurohil sweep SCENARIO`: one experiment over a grid of plant parameters, seeds and run flags.

Why: robustness is a curve, not a point. How far can the board tilt before the robot falls, how
much does the ZMP error grow with a 10 % heavier robot, does a result hold for other builds of
the plant (seeds)? Each point is a whole `hurohil run` (its own folder: trace, metrics.json, logs,
its own embedded-bus channel), run one after the other (each keeps two cores busy) or --jobs N at
once on a larger machine: lockstep points give the same results either way. The sweep writes one
table of them.

Axes, crossed with each other:
  --param KEY=VALUE   a plant scenario parameter; a key given more than once is swept over its values
  --seed N            the plant build (repeatable, or a comma list)
  --variant='FLAGS'   extra `hurohil run` flags for a variant, as one string after `=` (repeatable),
                      e.g. --variant= --variant='--no-compensation' --variant='--mass-scale 1.1'
Writes DIR/sweep.json (every point's axes, exit code and metrics.json) and DIR/sweep.csv (one row a
point, the table's columns), prints the table; --plot METRIC draws DIR/sweep.png. Ctrl-C stops the point that runs (its trace stays
readable) and keeps what is done. Exit 0 when every point ran, 1 when one failed.
"""
from __future__ import annotations

import argparse
import contextlib
import csv
import io
import itertools
import json
import shlex
import signal
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from tools.cli import UserError
from tools.cmd_plant import scenario_param
from tools.cmd_run import last_line
from tools.run_scenarios import get_scenario

# headline metrics, in this order, where a scenario has them (--metric chooses others)
DEFAULT_METRICS = ("fell", "fell_at_s", "zmp_x_err_rms_mm", "zmp_y_err_rms_mm", "zmp_fsr_vs_truth_rms_mm",
                   "yaw_moment_peak_ma20ms_kgcm2s2", "steps", "heading_drift_deg", "hand_err_after_1s_mm",
                   "zmp_margin_min_mm", "realtime_factor")


@dataclass(frozen=True)
class Point:
    params: tuple[tuple[str, Any], ...]   # the swept scenario parameters (with the fixed ones)
    seed: int
    variant: str                          # extra run flags, as given

    def name(self, index: int) -> str:
        """Folder name: the index, then what varies (kept short and file-system safe)."""
        bits = [f"{k}={_short(v)}" for k, v in self.params] + [f"seed={self.seed}"]
        if self.variant:
            bits.append(self.variant.replace("--", "").replace(" ", "_"))
        safe = "".join(c if c.isalnum() or c in "=._,-" else "_" for c in "-".join(bits))
        return f"p{index:03d}-{safe}"[:120]


def _short(v: Any) -> str:
    return ",".join(f"{x:g}" for x in v) if isinstance(v, list) else f"{v:g}" if isinstance(v, float) else str(v)


def _seeds(values: list[str]) -> list[int]:
    out = []
    for v in values:
        for s in v.split(","):
            try:
                out.append(int(s))
            except ValueError:
                raise UserError(f"--seed {v!r}: seeds are whole numbers, e.g. --seed 0,1,2") from None
    return out


def grid(params: list[tuple[str, Any]], seeds: list[int], variants: list[str]) -> list[Point]:
    """Every combination of the swept values (a key's values in the order given)."""
    by_key: dict[str, list[Any]] = {}
    for k, v in params:
        if v not in by_key.setdefault(k, []):
            by_key[k].append(v)
    keys = list(by_key)
    return [Point(tuple(zip(keys, combo)), seed, variant)
            for combo in itertools.product(*(by_key[k] for k in keys))
            for seed in seeds for variant in variants]


def register(subparsers: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    p = subparsers.add_parser("sweep", help="one experiment over a grid of plant parameters, seeds and run flags",
                              description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("scenario", help="experiment name, as for `hurohil run`")
    p.add_argument("--param", dest="params", action="append", type=scenario_param, default=[], metavar="KEY=VALUE",
                   help="plant scenario parameter; repeat a key to sweep it (--param angle_deg=5 --param angle_deg=8)")
    p.add_argument("--seed", dest="seeds", action="append", default=[], metavar="N[,N...]",
                   help="plant build seeds to sweep (default 0)")
    p.add_argument("--variant", dest="variants", action="append", default=[], metavar="'FLAGS'",
                   help="extra `hurohil run` flags, one variant per use, after '=': --variant= "
                        "--variant='--no-compensation' (default: none)")
    p.add_argument("--duration", type=float, default=None, metavar="S", help="sim seconds of every point")
    p.add_argument("--metric", dest="metrics", action="append", default=[], metavar="KEY",
                   help="metrics.json key for the table and CSV (repeatable; default: the scenario's headline ones)")
    p.add_argument("--out", type=Path, default=None, metavar="DIR",
                   help="output folder (default: a new one under ./runs/)")
    p.add_argument("--plots", action="store_true", help="write each point's PNG plots too (slower)")
    p.add_argument("--plot", dest="plot_metrics", action="append", default=[], metavar="KEY",
                   help="sweep.png: this metric against the first swept axis, a line per other combination "
                        "(repeatable, e.g. --plot zmp_x_err_rms_mm --plot fell)")
    p.add_argument("--jobs", type=int, default=1, metavar="N",
                   help="points run at once (default 1: each run already keeps two cores busy); lockstep "
                        "points give the same results at any N")
    p.add_argument("--no-progress", dest="progress", action="store_false")
    p.set_defaults(func=main)


def _check(scenario_name: str, points: list[Point], duration: float | None) -> None:
    """Everything that can be judged before the first point starts: one line, exit 2."""
    from plant.scenarios import make_scenario
    sc = get_scenario(scenario_name)
    for pt in points:
        try:
            make_scenario(sc.plant_scenario, {**sc.plant_params, **dict(pt.params)})
        except ValueError as exc:
            raise UserError(f"--param: {exc}") from None
        try:
            shlex.split(pt.variant)
        except ValueError as exc:
            raise UserError(f"--variant {pt.variant!r}: {exc}") from None
    if duration is not None and duration <= 0:
        raise UserError(f"--duration must be > 0 s, got {duration}")
    from tools.cli import build_parser
    parser = build_parser()
    for v in dict.fromkeys(pt.variant for pt in points):   # a flag `hurohil run` does not take: now, not at point 7
        said = io.StringIO()
        try:
            with contextlib.redirect_stderr(said):
                parser.parse_args(["run", scenario_name, *shlex.split(v)])
        except SystemExit:
            why = said.getvalue().strip().splitlines()[-1:] or ["not flags `hurohil run` takes"]
            raise UserError(f"--variant {v!r}: {why[0].replace('hurohil run: error: ', '')}") from None


def _command(scenario: str, pt: Point, out: Path, args: argparse.Namespace) -> list[str]:
    cmd = [sys.executable, "-m", "tools.cli", "run", scenario, "--out", str(out), "--no-progress",
           "--seed", str(pt.seed), *(["--duration", f"{args.duration:g}"] if args.duration else []),
           *([] if args.plots else ["--no-plots"])]
    for k, v in pt.params:
        cmd += ["--param", f"{k}={json.dumps(v)}"]
    return cmd + shlex.split(pt.variant)


@dataclass
class _Running:
    index: int
    name: str
    point: Point
    proc: subprocess.Popen
    log: Any


def _sweep(scenario: str, points: list[Point], out: Path, args: argparse.Namespace,
           on_start, on_done) -> tuple[dict[int, dict[str, Any]], bool]:
    """Run the points, up to args.jobs at once (each its own embedded-bus channel); rows by index.

    Ctrl-C: every running point gets SIGINT, stops its processes and keeps its trace; no new one
    starts. A point that was interrupted by itself (a terminal's Ctrl-C reaches it too) ends the
    sweep the same way."""
    rows: dict[int, dict[str, Any]] = {}
    pending = list(enumerate(points))
    running: list[_Running] = []
    interrupted = False

    def finish(r: _Running) -> None:
        r.log.close()
        rc = r.proc.returncode
        rows[r.index] = {"point": r.name, "params": dict(r.point.params), "seed": r.point.seed,
                         "variant": r.point.variant, "returncode": rc, "metrics": _metrics(out / r.name)}
        on_done(r.name, rc)

    try:
        while pending or running:
            while pending and not interrupted and len(running) < args.jobs:
                i, pt = pending.pop(0)
                name = pt.name(i)
                log = open(out / f"{name}.log", "wb")   # noqa: SIM115 - closed in finish()
                running.append(_Running(i, name, pt, subprocess.Popen(
                    _command(scenario, pt, out / name, args), stdout=log, stderr=subprocess.STDOUT), log))
                on_start(name)
            time.sleep(0.1)
            for r in [r for r in running if r.proc.poll() is not None]:
                running.remove(r)
                finish(r)
                interrupted = interrupted or r.proc.returncode in (130, -signal.SIGINT)
            if interrupted:
                pending.clear()
    except KeyboardInterrupt:
        interrupted = True
        for r in running:
            r.proc.send_signal(signal.SIGINT)
        for r in running:
            r.proc.wait()
            finish(r)
    return rows, interrupted


def _metrics(run_dir: Path) -> dict[str, Any] | None:
    """The point's metrics.json, None where its run wrote none."""
    from tools.run_job import read_json
    return read_json(run_dir / "metrics.json") or None


def main(args: argparse.Namespace) -> int:
    try:
        get_scenario(args.scenario)
    except KeyError as exc:
        raise UserError(str(exc.args[0])) from None
    if args.jobs < 1:
        raise UserError(f"--jobs must be at least 1, got {args.jobs}")
    points = grid(args.params, _seeds(args.seeds) or [0], args.variants or [""])
    _check(args.scenario, points, args.duration)
    out = args.out or Path("runs") / f"{time.strftime('%Y%m%d-%H%M%S')}-sweep-{args.scenario}"
    if out.exists() and any(out.iterdir()):
        raise UserError(f"{out} exists and is not empty; choose another --out")
    out.mkdir(parents=True, exist_ok=True)
    print(f"hurohil sweep {args.scenario}: {len(points)} points -> {out}", file=sys.stderr)
    progress = task = None
    if args.progress:
        from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn
        progress = Progress(TextColumn("[bold]sweep"), BarColumn(), MofNCompleteColumn(),
                            TextColumn("{task.fields[point]}"), TimeElapsedColumn())
        progress.start()
        task = progress.add_task("sweep", total=len(points), point="")

    def on_start(name: str) -> None:
        if progress is not None:
            progress.update(task, point=name)

    def on_done(name: str, rc: int) -> None:
        if rc not in (0, 130, -signal.SIGINT):
            print(f"hurohil sweep: {name} exited with code {rc}: {last_line(out / (name + '.log'))}",
                  file=sys.stderr)
        if progress is not None:
            progress.advance(task)

    try:
        by_index, interrupted = _sweep(args.scenario, points, out, args, on_start, on_done)
    finally:
        if progress is not None:
            progress.stop()
    rows = [by_index[i] for i in sorted(by_index)]
    known = {k for r in rows for k in (r["metrics"] or {})}
    unknown = [k for k in dict.fromkeys(args.metrics + args.plot_metrics) if k not in known]
    if unknown and known:   # a typo costs one line here, not the sweep
        numeric = sorted(k for k in known if any(isinstance((r["metrics"] or {}).get(k), (int, float))
                                                 for r in rows))
        print(f"hurohil sweep: no point has {', '.join(unknown)} in its metrics.json; it has e.g. "
              f"{', '.join(numeric[:14])}", file=sys.stderr)
        args.metrics = [k for k in args.metrics if k in known]
        args.plot_metrics = [k for k in args.plot_metrics if k in known]
    metrics_keys = args.metrics or [k for k in DEFAULT_METRICS
                                    if any((r["metrics"] or {}).get(k) is not None for r in rows)]
    (out / "sweep.json").write_text(json.dumps({"scenario": args.scenario, "points": rows,
                                                "interrupted": interrupted}, indent=2, default=str))
    _write_csv(out / "sweep.csv", rows, metrics_keys)
    _print_table(args.scenario, rows, metrics_keys)
    if args.plot_metrics and rows:
        print(f"plot: {plot_sweep(out / 'sweep.png', args.scenario, rows, args.plot_metrics)}")
    if interrupted:
        print(f"interrupted after {len(rows)} of {len(points)} points; what ran is in {out}", file=sys.stderr)
        return 130
    return 0 if all(r["returncode"] == 0 for r in rows) else 1


def _axes(rows: list[dict[str, Any]]) -> list[str]:
    """The columns that tell points apart: swept parameter keys, seed, variant (when they vary)."""
    keys = list(dict.fromkeys(k for r in rows for k in r["params"]))
    cols = [k for k in keys if len({json.dumps(r["params"].get(k)) for r in rows}) > 1]
    cols += [c for c in ("seed", "variant") if len({r[c] for r in rows}) > 1]
    return cols or keys[:1]


def _cell(row: dict[str, Any], col: str) -> Any:
    if col in ("seed", "variant"):
        return row[col]
    if col in row["params"]:
        return row["params"][col]
    return (row["metrics"] or {}).get(col)


def _write_csv(path: Path, rows: list[dict[str, Any]], metrics_keys: list[str]) -> None:
    cols = _axes(rows) if rows else []
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["point", *cols, "returncode", *metrics_keys])
        for r in rows:
            w.writerow([r["point"], *(_short(_cell(r, c)) for c in cols), r["returncode"],
                        *(_cell(r, k) for k in metrics_keys)])


def _print_table(scenario: str, rows: list[dict[str, Any]], metrics_keys: list[str]) -> None:
    from rich.console import Console
    from rich.table import Table
    cols = _axes(rows) if rows else []
    t = Table(title=f"hurohil sweep {scenario}: {len(rows)} points")
    for c in cols:
        t.add_column(c)
    for k in metrics_keys:   # spaced, so that a narrow terminal wraps the header instead of cutting it
        t.add_column(k.replace("_", " "), justify="right")
    for r in rows:
        vals = []
        for k in metrics_keys:
            v = _cell(r, k)
            vals.append("-" if v is None else f"{v:.3g}" if isinstance(v, float) else str(v))
        if r["metrics"] is None:
            vals = [f"exit {r['returncode']}"] + ["-"] * (len(metrics_keys) - 1)
        t.add_row(*(_short(_cell(r, c)) for c in cols), *vals)
    Console().print(t)


def plot_sweep(path: Path, scenario: str, rows: list[dict[str, Any]], metrics: list[str]) -> Path:
    """Each metric against the first axis that varies; one line per combination of the others.

    A point without the metric (its run failed, or the metric is not judged there) is a gap;
    booleans (fell) plot as 0/1."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    axes_cols = _axes(rows)
    x_col, others = (axes_cols[0], axes_cols[1:]) if axes_cols else ("point", [])
    fig, axs = plt.subplots(len(metrics), 1, figsize=(8, 2.6 * len(metrics) + 0.6), sharex=True, squeeze=False)
    lines: dict[str, list[dict[str, Any]]] = {}
    for r in rows:
        lines.setdefault(", ".join(f"{c}={_short(_cell(r, c)) or '(none)'}" for c in others) or scenario,
                         []).append(r)
    numeric_x = all(isinstance(_cell(r, x_col), (int, float)) for r in rows) and x_col != "point"
    labels = list(dict.fromkeys(_short(_cell(r, x_col)) for r in rows))
    for ax, key in zip(axs[:, 0], metrics):
        for label, pts in lines.items():
            xs = [(_cell(r, x_col) if numeric_x else labels.index(_short(_cell(r, x_col)))) for r in pts]
            ys = [float(v) if isinstance(v, (int, float)) else float("nan") for v in (_cell(r, key) for r in pts)]
            ax.plot(xs, ys, "o-" if numeric_x else "o", label=label)   # categories are not a line
        ax.set_ylabel(key.replace("_", " "), fontsize=8)
        ax.grid(alpha=0.3)
    if not numeric_x:
        axs[-1, 0].set_xticks(range(len(labels)), [lab or "(none)" for lab in labels], rotation=20, fontsize=7)
    axs[-1, 0].set_xlabel(x_col)
    if len(lines) > 1:
        axs[0, 0].legend(fontsize=7)
    fig.suptitle(f"hurohil sweep {scenario}")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path

