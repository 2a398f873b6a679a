"""PC104 node CPU per tick, offline: a lockstep run's plant frames replayed into the node.

Why: in a whole-stack lockstep run the PC104's process CPU per 1 ms tick bounds the stack's speed
(the plant waits for its DcMotorCmd) and its real-time deadline margin. The run's metrics give
that figure with the bus and the other processes around it, so it is noisy; this replays the
same input frames into a Pc104Node on an in-memory bus (no other process, no sockets), which
isolates the node's own work (decode, ZMP, compensation, PIDs, encode, log) and checks that the
frames it sends are the ones the run's trace recorded.

    python benchmarks/pc104_tick.py [--run DIR] [--repeats 5] [--root OLD_TREE ...]

--run: the output folder of a lockstep `hurohil run` (trace.blf + command.json; default: a new
tilt-board run in a temporary folder). --root: other source trees to time side by side (e.g.
`git worktree add /tmp/old HEAD~3`): each repeat runs every tree once, interleaved, in its own
process. Printed per tree: median / min CPU per tick (process CPU from the first period's start
to the loop's end, as metrics.json's cpu_per_tick_us), the ratio to the first tree, and whether
the frames sent equal the trace's (Pc104Status left out: it carries the loop time). The
machine is shared: quote medians.

Measured 2026-12-14 (3 repeats, load ~2): tilt-board 259 -> 154 us/tick, yaw 236 -> 139 us/tick
against the tree before the float/packer rework (e445643), same frames. The same code in the
whole stack costs ~1.5-2x this (cold caches, steal, and ~100 us of bus receive/send per tick):
metrics.json cpu_per_tick_us.pc104, medians of 3 A/B runs, tilt-board 436 -> 309, yaw 416 -> 318.
"""
from __future__ import annotations

import argparse
import hashlib
import json
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

HERE = Path(__file__).resolve().parent.parent


def _child(root: str, run: str) -> None:
    """Replay in this process with the code of `root`; print one JSON line."""
    sys.path.insert(0, root)
    import tools.cli  # noqa: F401  one BLAS thread, as every hurohil process
    import can

    from bus.codec import Codec
    from firmware_py.node_runtime import acceptance_filters
    from firmware_py.pc104 import Pc104Node
    from tools.cmd_firmware import build_controller, register

    argv = json.loads((Path(run) / "command.json").read_text())["firmware_pc104"]
    argv = argv[argv.index("firmware"):]
    for flag in ("--log", "--summary-dir", "--interface", "--channel"):
        if flag in argv:
            i = argv.index(flag)
            del argv[i:i + 2]
    p = argparse.ArgumentParser()
    register(p.add_subparsers())
    args = p.parse_args(argv)
    codec = Codec()
    wanted = {f["can_id"] for f in acceptance_filters(codec, "PC104")}
    plant = {m.frame_id for m in codec.db.messages if m.senders and m.senders[0] == "PLANT"}
    mine = {m.frame_id for m in codec.db.messages if m.senders and m.senders[0] == "PC104"}
    status = codec.message("Pc104Status").frame_id
    frames, ref = [], []
    for m in can.BLFReader(str(Path(run) / "trace.blf")):
        if m.arbitration_id in wanted and m.arbitration_id in plant:
            frames.append(m)
        elif m.arbitration_id in mine and m.arbitration_id != status:
            ref.append((m.arbitration_id, bytes(m.data)))

    class ReplayBus:
        def __init__(self) -> None:
            self.i = 0
            self.sent: list[tuple[int, bytes]] = []

        def recv(self, timeout: float | None = None) -> can.Message | None:
            if self.i >= len(frames):
                node.stop.set("end of replay")
                return None
            self.i += 1
            return frames[self.i - 1]

        def send(self, msg: can.Message, timeout: float | None = None) -> None:
            if msg.arbitration_id != status:
                self.sent.append((msg.arbitration_id, bytes(msg.data)))

    bus = ReplayBus()
    with tempfile.TemporaryDirectory() as tmp:   # the run log is built as in a run (written at the end)
        node = Pc104Node(bus, build_controller(args), lockstep_priority=0, feedback_timeout_s=1e9,
                         log_path=str(Path(tmp) / "pc104.npz"))
        s = node.run()
    digest = hashlib.sha256(repr(bus.sent).encode()).hexdigest()[:12]
    print(json.dumps({"cpu_per_tick_us": s["loop_cpu_s"] / max(s["ticks"], 1) * 1e6, "ticks": s["ticks"],
                      "same_as_trace": bus.sent == ref, "digest": digest}))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--run", help="folder of a lockstep hurohil run (default: a fresh tilt-board run)")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--root", action="append", default=[], help="another source tree to compare")
    ap.add_argument("--child", nargs=2, metavar=("ROOT", "RUN"), help=argparse.SUPPRESS)
    a = ap.parse_args()
    if a.child:
        _child(*a.child)
        return 0
    run = a.run
    if run is None:
        run = tempfile.mkdtemp(prefix="pc104_tick_") + "/run"
        subprocess.run([sys.executable, "-m", "tools.cli", "run", "tilt-board", "--no-progress", "--out", run],
                       cwd=HERE, check=True, stdout=subprocess.DEVNULL)
    roots = [str(HERE)] + [str(Path(r).resolve()) for r in a.root]
    res: dict[str, list[dict]] = {r: [] for r in roots}
    for _ in range(a.repeats):
        for r in roots:
            out = subprocess.run([sys.executable, __file__, "--child", r, run], cwd="/", check=True,
                                 capture_output=True, text=True).stdout.strip().splitlines()[-1]
            res[r].append(json.loads(out))
    base = statistics.median(x["cpu_per_tick_us"] for x in res[roots[0]])
    print(f"replayed {run}: {res[roots[0]][0]['ticks']} ticks, {a.repeats} repeats")
    for r in roots:
        v = [x["cpu_per_tick_us"] for x in res[r]]
        med = statistics.median(v)
        print(f"  {r}: cpu/tick median {med:6.1f} us, min {min(v):6.1f}  ratio {med / base:4.2f}  "
              f"frames == trace: {all(x['same_as_trace'] for x in res[r])}  digest {res[r][0]['digest']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
