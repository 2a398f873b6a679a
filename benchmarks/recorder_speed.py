"""CPU per 1 ms tick of `hurohil run`'s trace recorder, and the same for another source tree side by side.

Why: the recorder is a thread of the run process that stamps and writes every frame (5-6 per
lockstep tick) while the plant and the PC104 already fill this 2-core machine; its CPU per tick
is metrics.json `cpu_per_tick_us.recorder`. This replays one lockstep frame stream (synthetic:
tools.trace_synth, every hsrv.dbc message at its cycle time; or --frames TRACE, a recorded run)
through tools.recorder.TraceRecorder:

- offline: frames handed to the recorder in batches of --batch, as its thread does after a
  drain (CPU of this thread: stamping, arbitration, writing, zlib for BLF);
- bus: a sender process puts the frames on the embedded bus (--rtf times real time, in bursts of
  10 ticks) and the recorder's own thread reads them (its thread CPU: the bus's recv() too).

With --baseline TREE (say a `git worktree add /tmp/head HEAD`) each variant also runs from that
tree; runs alternate between the trees and the medians are printed with their ratio, and whether
the two trees wrote the same trace bytes (ASC: but its "date" line). CPU is thread CPU time
(time.thread_time), since wall times on this shared VM swing with the other work. "lost": frames
the sender dropped because the recorder's queue was full (it was not scheduled for ~0.5 s: on
this shared machine other runs' SCHED_FIFO nodes can starve it); such runs are not compared.

    python benchmarks/recorder_speed.py [--seconds 5] [--repeat 5] [--format blf|asc]
        [--modes offline,bus] [--baseline TREE] [--frames TRACE] [--batch 600] [--rtf 2]
"""
from __future__ import annotations

import argparse
import hashlib
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
import uuid
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def _frames(args: argparse.Namespace) -> list:
    import can
    if args.frames:
        return list(can.LogReader(str(args.frames)))
    from tools.trace_synth import lockstep_frames
    return list(lockstep_frames(args.seconds))


class _IdleBus:
    """Stands in for the bus in offline mode: the recorder's thread finds nothing to read."""

    def recv(self, timeout: float | None = None) -> None:
        time.sleep(timeout or 0)


def _digest(path: Path) -> str:
    data = path.read_bytes()
    if path.suffix == ".asc":
        data = data.split(b"\n", 1)[1]   # the "date" line says when the file was opened
    return hashlib.sha256(data).hexdigest()[:16]


def _offline(frames: list, out: Path, batch: int) -> tuple[float, int]:
    from tools.recorder import TraceRecorder
    rec = TraceRecorder(_IdleBus(), out, lockstep=True).start()
    many = getattr(rec, "on_frames", None)
    c = time.thread_time()
    if many is not None:
        for i in range(0, len(frames), batch):
            many(frames[i:i + batch])
    else:                                # a tree from before on_frames
        for msg in frames:
            rec.on_frame(msg)
    rec.stop()
    return time.thread_time() - c, max(rec.tick, 0), rec.frames


_SENDER = r"""
import sys, time, can, pickle
frames = pickle.load(open(sys.argv[2], "rb"))
bus = can.Bus(interface="hurohil", channel=sys.argv[1], fd=True)
deadline = time.monotonic() + 10
while not bus.peers() and time.monotonic() < deadline:
    time.sleep(0.01)
period = 10e-3 / float(sys.argv[3])
t0 = time.monotonic(); burst = 0; i = 0
ticks = [int.from_bytes(bytes(f.data[:4]), "little") for f in frames]
while i < len(frames):
    end = ticks[i] - ticks[i] % 10 + 10
    while i < len(frames) and ticks[i] < end:
        bus.send(frames[i]); i += 1
    burst += 1
    time.sleep(max(0.0, t0 + burst * period - time.monotonic()))
time.sleep(0.2)
bus.shutdown()
"""


def _bus(frames: list, out: Path, rtf: float) -> tuple[float, int]:
    import pickle

    import can
    from tools.recorder import TraceRecorder
    channel = f"recbench-{os.getpid()}-{uuid.uuid4().hex[:6]}-x"   # no trailing digits: the same trace channel each run
    bus = can.Bus(interface="hurohil", channel=channel, fd=True)
    rec = TraceRecorder(bus, out, lockstep=True).start()
    pkl = out.with_suffix(".frames.pkl")
    pkl.write_bytes(pickle.dumps(frames))
    subprocess.run([sys.executable, "-c", _SENDER, channel, str(pkl), str(rtf)], check=True,
                   env=os.environ.copy())
    rec.stop()
    bus.shutdown()
    return rec.cpu_s, max(rec.tick, 0), rec.frames


def _worker(args: argparse.Namespace) -> int:
    frames = _frames(args)
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / f"trace.{args.format}"
        cpu, ticks, got = (_offline(frames, out, args.batch) if args.worker == "offline"
                           else _bus(frames, out, args.rtf))
        print(json.dumps({"cpu_s": cpu, "ticks": ticks, "frames": len(frames), "lost": len(frames) - got,
                          "digest": _digest(out)}))
    return 0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seconds", type=float, default=5.0, help="simulated seconds of synthetic frames")
    ap.add_argument("--frames", type=Path, help="replay this trace's frames instead (in its order)")
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--format", choices=("blf", "asc"), default="blf")
    ap.add_argument("--modes", default="offline,bus")
    ap.add_argument("--batch", type=int, default=600, help="offline: frames per batch (a loaded run drains ~600)")
    ap.add_argument("--rtf", type=float, default=2.0, help="bus: sender's speed, times real time")
    ap.add_argument("--baseline", type=Path, help="another source tree to run side by side")
    ap.add_argument("--worker", choices=("offline", "bus"), help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.worker:
        return _worker(args)
    trees = {"this tree": ROOT}
    if args.baseline:
        trees = {"baseline": args.baseline.resolve(), "this tree": ROOT}
    modes = [m for m in args.modes.split(",") if m]
    res: dict[tuple[str, str], list[dict]] = {(m, t): [] for m in modes for t in trees}
    passthru = ["--seconds", str(args.seconds), "--format", args.format, "--batch", str(args.batch),
                "--rtf", str(args.rtf)] + (["--frames", str(args.frames.resolve())] if args.frames else [])
    for r in range(args.repeat):
        for m in modes:
            for name, tree in trees.items():
                env = dict(os.environ, PYTHONPATH=str(tree))
                p = subprocess.run([sys.executable, str(Path(__file__).resolve()), "--worker", m, *passthru],
                                   capture_output=True, text=True, env=env, cwd=str(tree))
                if p.returncode != 0:
                    sys.stderr.write(p.stderr)
                    raise SystemExit(f"{m} run from {tree} failed")
                res[(m, name)].append(json.loads(p.stdout.strip().splitlines()[-1]))
        print(f"  round {r + 1}/{args.repeat}: " + ", ".join(
            f"{m} {n} {v[-1]['cpu_s'] / max(v[-1]['ticks'], 1) * 1e6:.1f}" for (m, n), v in res.items())
            + " us/tick", flush=True)
    any_run = next(iter(res.values()))[0]
    print(f"\n{any_run['frames']} frames, {any_run['ticks']} ticks, {args.format}, {os.cpu_count()} cores, "
          f"medians of {args.repeat} (load average {os.getloadavg()[0]:.1f})")
    print(f"{'mode':8s} {'tree':10s} {'CPU us/tick':>11s} {'us/frame':>9s} {'ratio':>6s}  {'lost':>5s}  trace")
    for m in modes:
        base = None
        for name in trees:
            runs = res[(m, name)]
            per_tick = statistics.median(x["cpu_s"] / max(x["ticks"], 1) * 1e6 for x in runs)
            per_frame = statistics.median(x["cpu_s"] / x["frames"] * 1e6 for x in runs)
            base = per_tick if base is None else base
            digests = sorted({x["digest"] for x in runs if not x["lost"]})
            lost = sum(x["lost"] for x in runs)
            print(f"{m:8s} {name:10s} {per_tick:11.1f} {per_frame:9.2f} {per_tick / base:6.2f}  {lost:5d}  "
                  f"{','.join(digests)}")
        if len(trees) > 1:
            same = {x["digest"] for t in trees for x in res[(m, t)] if not x["lost"]}
            print(f"{'':8s} same trace bytes from both trees (runs that lost no frame): "
                  f"{'yes' if len(same) == 1 else 'NO'}")
    print("target: recorder <= ~50 us per tick in a lockstep run (metrics.json cpu_per_tick_us.recorder)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
