"""IFPC controller tick time on the HSR-V model (issue 6 target: median <= 300 us).

Why: the PC104 runs the IFPC in its 1 ms loop next to the codecs and the joint PIDs; the tick
must leave room for them. Run from the repo root:
    python benchmarks/ifpc_tick.py [--ticks 4000] [--repeats 3] [--angular torso|momentum]

Method: IfpcController over the nominal URDF, reset in the standing pose with the IFPC arm
pose, run through the ifpc-ellipse motion with an emulated Atmega (commanded angles step toward
the targets every 20 ms, rate-limited). The phases before and after t = 4 s are timed
separately, because the hand PD only runs once the hands move (every hand_every-th tick). The
ticks timed are the --ticks around t = 4 s, half on each side. One timed tick = IfpcController.update() (servo estimate, motion
generator, model pass, hands, eq. 19-20 solve, integration). Printed per phase: median and p99
wall time and thread CPU time (less swayed by other load), and the ratio to the 1 ms budget.
The machine is shared with other work: quote medians, run it twice.
"""
from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import tools.cli  # noqa: E402,F401  first: one BLAS thread per process, as every hurohil process runs

import numpy as np  # noqa: E402

from firmware_py.ifpc import IfpcController, IfpcParams, ifpc_start_pose  # noqa: E402
from firmware_py.ifpc_model import IfpcModel  # noqa: E402
from hsrv_description import urdf_path  # noqa: E402

SERVO_STEP = 6.5 * 0.02   # rad per 20 ms slot


def run(ticks: int, angular: str) -> dict[str, dict[str, float]]:
    """Per-tick wall/CPU times (us) before and after the hands start (t = 4 s)."""
    model = IfpcModel.from_urdf(urdf_path())
    leg, up = ifpc_start_pose()
    ctl = IfpcController(model, IfpcParams(angular=angular))
    ctl.reset(leg, up)
    cmd = up.copy()
    start = 4000 - ticks // 2           # half the ticks before the hands start, half after
    times: dict[str, list[tuple[float, float]]] = {"arms fixed": [], "hands moving": []}
    for k in range(1, 4000 + ticks // 2 + 1):
        meas = {"upper_q_commanded": cmd, "leg_q": ctl.leg_q}
        w0, c0 = time.perf_counter(), time.thread_time()
        out = ctl.update(k * 1e-3, meas)
        w1, c1 = time.perf_counter(), time.thread_time()
        if k % 20 == 0:
            cmd = cmd + np.clip(out.upper_q_target - cmd, -SERVO_STEP, SERVO_STEP)
        if k > start:
            times["arms fixed" if k <= 4000 else "hands moving"].append((w1 - w0, c1 - c0))
    res = {}
    for phase, tt in times.items():
        a = np.array(tt) * 1e6
        res[phase] = {"wall_p50": float(np.median(a[:, 0])), "wall_p99": float(np.percentile(a[:, 0], 99)),
                      "cpu_p50": float(np.median(a[:, 1])), "cpu_p99": float(np.percentile(a[:, 1], 99))}
    return res


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ticks", type=int, default=4000, help="timed ticks (half each phase)")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--angular", choices=("torso", "momentum"), default="torso")
    args = ap.parse_args()
    if args.ticks < 2 or args.ticks > 8000:
        print("--ticks must be between 2 and 8000", file=sys.stderr)
        return 2
    runs = [run(args.ticks, args.angular) for _ in range(args.repeats)]
    print(f"IFPC tick, HSR-V model, angular={args.angular}, {args.ticks} ticks x {args.repeats} runs"
          " (median over runs)")
    for phase in runs[0]:
        f = {k: statistics.median(r[phase][k] for r in runs) for k in runs[0][phase]}
        print(f"  {phase:13s} wall p50 {f['wall_p50']:6.0f} us  p99 {f['wall_p99']:6.0f} us | "
              f"cpu p50 {f['cpu_p50']:6.0f} us  p99 {f['cpu_p99']:6.0f} us | "
              f"p50 = {f['wall_p50'] / 1000:.2f} of the 1 ms tick, target <= 0.30")
    return 0


if __name__ == "__main__":
    sys.exit(main())
