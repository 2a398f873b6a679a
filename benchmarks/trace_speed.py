"""How much slower is `hurohil trace stats --dbc` than python-can merely reading the same BLF?

Builds a BLF of N frames (default 1 000 000; the hsrv.dbc lockstep mix of tools.trace_synth: five
1 ms messages, 10/20/100 ms status, targets and telemetry), then times, in this process, (a)
``for msg in can.LogReader(path): pass`` and (b) ``hurohil trace stats PATH --dbc hsrv --json``
with its output discarded, alternating, and prints the medians side by side with their ratio.
Target: ratio <= 2. The machine is shared and wall times swing by 2-4x when other work runs, so
the ratio is taken on process CPU time (time.process_time: this process only, no waiting for a
core); wall-clock medians are printed next to it. Run it once or twice, read medians.
--diff also times `trace diff` of the file against itself (both sides read and decoded, one held):
2026-12-14, 300 000 frames, medians of 2: bare read 5.6 us a frame, stats 7.9 (1.41x), diff 30.3
(5.4x: two reads and two decodes; identical frames take one dict comparison).

    python benchmarks/trace_speed.py [--frames N] [--repeat R] [--file PATH] [--full-decode] [--diff]
"""
from __future__ import annotations

import argparse
import contextlib
import io
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

import can

from tools.cli import main as hurohil
from tools.trace_synth import lockstep_frames, write_frames


def build(path: Path, frames: int) -> float:
    t = time.perf_counter()
    # 5510 frames per simulated second in the hsrv.dbc schedule; ask for enough seconds.
    write_frames(path, lockstep_frames(frames / 5000 + 1, max_frames=frames))
    return time.perf_counter() - t


def bare(path: Path) -> tuple[tuple[float, float], int]:
    """((CPU s, wall s), frames) of merely iterating the file with python-can."""
    c, t = time.process_time(), time.perf_counter()
    n = 0
    for _ in can.LogReader(str(path)):
        n += 1
    return (time.process_time() - c, time.perf_counter() - t), n


def timed(argv: list[str]) -> tuple[float, float]:
    """(CPU s, wall s) of `hurohil ARGV` in this process, its output discarded."""
    sink = io.StringIO()
    c, t = time.process_time(), time.perf_counter()
    with contextlib.redirect_stdout(sink):
        rc = hurohil(argv)
    dt = (time.process_time() - c, time.perf_counter() - t)
    if rc != 0:
        raise SystemExit(f"hurohil {' '.join(argv[:2])} failed with exit code {rc}")
    return dt


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--frames", type=int, default=1_000_000)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--file", type=Path, help="BLF to use (built if missing; default: a temporary file)")
    ap.add_argument("--full-decode", action="store_true", help="also time stats --full-decode (cantools per frame)")
    ap.add_argument("--diff", action="store_true", help="also time `trace diff` of the file against itself")
    a = ap.parse_args()
    tmp = None
    path = a.file
    if path is None:
        tmp = tempfile.TemporaryDirectory()
        path = Path(tmp.name) / "trace_speed.blf"
    if not path.exists():
        print(f"building {path} with {a.frames} frames ...", flush=True)
        print(f"  built in {build(path, a.frames):.1f} s, {path.stat().st_size / 1e6:.1f} MB", flush=True)
    stats = ["trace", "stats", str(path), "--dbc", "hsrv", "--json"]
    variants = {"stats --dbc": stats}
    if a.full_decode:
        variants["stats --dbc --full-decode"] = stats + ["--full-decode"]
    if a.diff:   # reads and decodes the file twice, holds one side: expect about 2x stats
        variants["diff (the file against itself)"] = ["trace", "diff", str(path), str(path), "--json"]
    t_bare: list[tuple[float, float]] = []
    t_var: dict[str, list[tuple[float, float]]] = {k: [] for k in variants}
    n = 0
    for r in range(a.repeat):
        dt, n = bare(path)
        t_bare.append(dt)
        for name, argv in variants.items():
            t_var[name].append(timed(argv))
        print(f"  run {r + 1}/{a.repeat} (CPU / wall s): bare {dt[0]:.2f} / {dt[1]:.2f}, " +
              ", ".join(f"{k} {v[-1][0]:.2f} / {v[-1][1]:.2f}" for k, v in t_var.items()), flush=True)

    def med(ts: list[tuple[float, float]], i: int) -> float:
        return statistics.median(t[i] for t in ts)

    cb, wb = med(t_bare, 0), med(t_bare, 1)
    print(f"\n{n} frames, {os.cpu_count()} cores, python-can {can.__version__}, medians of {a.repeat}")
    print(f"{'what':34s} {'CPU s':>7s} {'us/frame':>9s} {'ratio':>6s}   {'wall s':>7s} {'ratio':>6s}")
    print(f"{'LogReader iteration (bare read)':34s} {cb:7.2f} {cb / n * 1e6:9.2f} {1.0:6.2f}   {wb:7.2f} {1.0:6.2f}")
    for name, ts in t_var.items():
        c, w = med(ts, 0), med(ts, 1)
        print(f"{'trace ' + name:34s} {c:7.2f} {c / n * 1e6:9.2f} {c / cb:6.2f}   {w:7.2f} {w / wb:6.2f}")
    print("target: trace stats --dbc <= 2.00 x bare read (CPU-time ratio)")
    if tmp is not None:
        tmp.cleanup()
    return 0


if __name__ == "__main__":
    sys.exit(main())
