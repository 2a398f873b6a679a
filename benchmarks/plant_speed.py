"""Plant speed: the physics tick with the hardware models (no bus), and the lockstep real-time factor.

Why: the plant must step 1 ms of robot faster than 1 ms of wall clock, with room left for the
bus and the firmware on a 2-core machine (target: median tick <= 200 us, i.e. >= 5x real time
for the plant alone; issue 3 also wants lockstep >= 3x real time over the embedded bus).
Run from the repo root:  python benchmarks/plant_speed.py [--ticks 5000] [--repeats 3]

Method (physics tick): a PlantHardware on flat ground (seed 0) stands under a joint PD whose
duties are computed OUTSIDE the timed region (that is the firmware's work). One timed tick =
set_dc_duty + (every 20th tick) latch_servo_pulses + step() + read_feedback() (the encoder, FSR
and IMU payloads, as the plant node reads them): every motor, servo, FSR, IMU and encoder model
plus PyBullet's step. The first 500 ticks (settling) are not timed. Also printed: the median of World.step
inside those ticks (the joint-torque command, the rotor correction's base torque and PyBullet's
stepSimulation; before 2026-12-14 the 11 external torques of the correction and no torque
command), so the models' share is visible (and of World.read, the per-tick PyBullet queries with
the pad-force assignment and the rotor correction's update), and the thread CPU time per tick (what the
tick costs this process, less swayed by other load than wall time). Each figure is the median over --repeats runs; the
machine is shared, so expect noise and quote p50/p99, not the max.

The lockstep real-time factor (plant node against a minimal responder over the embedded bus):
lockstep_rtf() below; --lockstep-log runs it with the per-tick ground-truth log, as `hurohil run`.
Figures (2026-12-14, this 2-core VM under other sessions' load, load average 2-6; the plant node
before and after that day's node work on the same tree and physics, runs alternated, medians):
lockstep without the log: plant CPU 580-589 -> 478-504 us/tick, tick p50 minus physics-step p50
104-107 -> 80-85 us, rtf at the p50 tick 1.87 -> 2.1-2.2x; with the per-tick log: tick minus step
189-190 -> 140-166 us. `hurohil run yaw` (3 runs each): plant CPU median 674 -> 600 us/tick,
tick minus step 200 -> 161 us. The 3x target is out of reach of the node alone: the physics
tick (PyBullet's step + World.read + the models) is ~350 us here since the rotor-momentum
correction (World.read ~105 us), i.e. above 1 ms / 3 by itself.
Physics tick, 2026-12-14 late afternoon (the rotor correction as one base torque plus joint
torques, fresh link frames, one axis column per shared axis: plant/PHYSICS.md), the
same tree with the old and the new world.py, 5 x 3000 ticks each, runs interleaved, thread CPU
medians, quiet start (steal 0-11 %): tick 283 -> 272 us, World.step 143 -> 141, World.read
80 -> 77. Under load earlier the same day: 357 -> 347 us. The 200 us target is not met:
stepSimulation (~135 us) and the PyBullet queries and commands (~40) leave ~25 us for the
models, which take ~95 in Python (plant/PHYSICS.md lists them).
2026-12-14 23:50, the host in a fast phase (the same code): tick median 154 us, p99 199 us
(target met), World.step 83, World.read 44, lockstep 3.76x. On this host the figures move ~2x
between phases; only ratios within one run compare code.
"""
from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import tools.cli  # noqa: E402,F401  first: one BLAS thread per process, as every hurohil process runs

import numpy as np  # noqa: E402

import hsrv_description  # noqa: E402
from plant.hardware import PlantConfig, PlantHardware  # noqa: E402

Q0 = np.array([hsrv_description.standing_pose()[n] for n in hsrv_description.load_hardware()["leg_joints"]])


def physics_tick(ticks: int, warmup: int = 500, seed: int = 0) -> dict:
    """Per-tick wall time (us) of the plant with its hardware models, no bus."""
    h = PlantHardware(PlantConfig(seed=seed))
    prev = np.array(h.read_feedback()[0])
    v = np.zeros(12)
    centre = np.full(16, 1500.0)
    dts, cpus, steps = [], [], []
    clock = time.perf_counter
    cpu = time.thread_time
    world_step, world_read = h.world.step, h.world.read
    last = [0.0, 0.0]
    reads = []

    def timed_step() -> None:          # World.step: torque command + base torque + stepSimulation
        t = clock()
        world_step()
        last[0] = clock() - t

    def timed_read() -> None:          # World.read: the joint/link/contact queries + pad forces
        t = clock()
        world_read()
        last[1] = clock() - t

    h.world.step = timed_step
    h.world.read = timed_read
    enc = h.read_feedback()[0]
    for k in range(warmup + ticks):
        q = np.array(enc)              # the PD (the firmware's work) is not timed
        v += 0.2 * ((q - prev) / h.DT - v)
        prev = q
        duty = 10.0 * (Q0 - q) - 0.05 * v
        c0 = cpu()
        t0 = clock()
        h.set_dc_duty(duty)
        if h.tick % 20 == 0:
            h.latch_servo_pulses(centre)
        h.step()
        enc, _fsr, _imu = h.read_feedback()
        t1 = clock()
        c1 = cpu()
        if k >= warmup:
            dts.append(t1 - t0)
            cpus.append(c1 - c0)
            steps.append(last[0])
            reads.append(last[1])
    fell = h.ground_truth().fell
    h.close()
    us = np.array(dts) * 1e6
    return {"ticks": ticks, "median_us": float(np.median(us)), "p90_us": float(np.percentile(us, 90)),
            "p99_us": float(np.percentile(us, 99)), "cpu_median_us": float(np.median(cpus) * 1e6), "step_only_median_us": float(np.median(steps) * 1e6),
            "read_median_us": float(np.median(reads) * 1e6),
            "fell": bool(fell)}


# ---- lockstep real-time factor (plant-node engineer's section) ------------------------------
# `python -m plant` (the plant node, lockstep, both nodes awaited) in its own process against a
# minimal responder process over the embedded bus: the responder answers every ImuFeedback(k)
# (the last feedback frame of tick k) with DcMotorCmd(k) (a joint PD on EncoderFeedback(k), so
# the robot stands) and, every 20th tick, ServoPulse(k).
# The figure is the plant's own sim time / wall time of its run loop (PyBullet start-up
# excluded), median over the runs, and the plant process's CPU per tick (summary
# cpu_per_tick_us: what `hurohil run` reports as metrics.json cpu_per_tick_us.plant). By default
# no ground-truth log (the ground truth every 10th tick, for SimGroundTruth); --lockstep-log runs
# the plant as `hurohil run` does, with the per-tick ground-truth log (a contact query per tick).

def lockstep_responder(channel: str, ready=None) -> None:
    """A minimal PC104 + ATMEGA: each tick a joint PD to the standing pose (so the robot stands,
    as in physics_tick), answered at once; centred servo pulses every 20th tick."""
    from bus.clock import enable_realtime
    from bus.codec import Codec
    from bus.spec import BusSpec, open_bus
    enable_realtime()   # as the plant in lockstep: a SCHED_OTHER sender is preempted by its wake-ups
    codec = Codec()
    bus = open_bus(BusSpec(channel=channel))
    enc_id = codec.message("EncoderFeedback").frame_id
    imu_id = codec.message("ImuFeedback").frame_id
    tick_id = codec.message("SimTick").frame_id
    legs = hsrv_description.load_hardware()["leg_joints"]
    pos = [f"Pos{j}" for j in legs]
    duty_names = [f"Duty{j}" for j in legs]
    sp = {s.name: 1500 for s in codec.message("ServoPulse").signals}
    duty = np.zeros(12)
    prev, v = None, np.zeros(12)
    if ready is not None:
        ready.set()
    try:
        while True:
            frame = bus.recv(10.0)
            if frame is None:
                return
            fid = frame.arbitration_id
            if fid == enc_id:
                decoded = codec.decode(frame)
                if decoded is not None:
                    q = np.array([decoded[1][n] for n in pos])
                    if prev is not None:
                        v += 0.2 * ((q - prev) / 1e-3 - v)
                    prev = q
                    duty = np.clip(10.0 * (Q0 - q) - 0.05 * v, -1.0, 1.0)
            elif fid == imu_id:          # the last feedback frame of tick k: answer it
                decoded = codec.decode(frame)
                if decoded is None:
                    continue
                k = int(decoded[1]["Tick"])
                bus.send(codec.encode("DcMotorCmd", {"Tick": k, "Enable": 1,
                                                     **dict(zip(duty_names, duty.tolist()))}))
                if k % 20 == 0:
                    sp["Tick"] = k
                    bus.send(codec.encode("ServoPulse", sp))
            elif fid == tick_id:
                decoded = codec.decode(frame)
                if decoded is not None and int(decoded[1]["Mode"]) == 2:   # the plant is stopping
                    return
    finally:
        bus.shutdown()


def lockstep_run(sim_s: float, with_log: bool = False) -> dict:
    """One lockstep run of the plant node against the responder; the node's summary dict."""
    import multiprocessing as mp
    import os
    import subprocess
    import tempfile
    import uuid

    channel = f"bench-{os.getpid()}-{uuid.uuid4().hex[:6]}"
    ctx = mp.get_context("spawn")
    ready = ctx.Event()
    responder = ctx.Process(target=lockstep_responder, args=(channel, ready), daemon=True)
    responder.start()
    try:
        ready.wait(60)
        with tempfile.TemporaryDirectory() as tmp:
            out = Path(tmp) / "summary.json"
            log = ["--log", str(Path(tmp) / "plant.npz")] if with_log else []
            subprocess.run([sys.executable, "-m", "plant", "-c", channel, "--duration", f"{sim_s:g}",
                            "--summary-json", str(out), *log], check=True, stdout=subprocess.DEVNULL,
                           cwd=Path(__file__).resolve().parent.parent)
            return json.loads(out.read_text())
    finally:
        responder.join(15)
        if responder.is_alive():
            responder.terminate()


def lockstep_rtf(args: argparse.Namespace) -> dict | None:
    """Lockstep real-time factor of the plant node over the embedded bus (target >= 3x)."""
    runs = [lockstep_run(args.ticks / 1000.0, args.lockstep_log) for _ in range(min(args.repeats, 3))]
    med = lambda f: statistics.median(f(r) for r in runs)  # noqa: E731
    rtf = med(lambda r: r["real_time_factor"])
    # what the median tick allows (plant work + wait for the responder): the wall-clock figure
    # above also carries every stall of a shared machine, this one mostly does not
    p50 = med(lambda r: r["lockstep"]["tick_p50_us"] + r["lockstep"]["wait_p50_us"])
    return {"rtf": rtf, "target": 3.0, "meets_target": rtf >= 3.0, "rtf_at_p50_tick": 1000.0 / p50,
            "sim_s": med(lambda r: r["sim_time_s"]),
            "wall_s": med(lambda r: r["wall_time_s"]),
            "plant_tick_p50_us": med(lambda r: r["lockstep"]["tick_p50_us"]),
            "step_p50_us": med(lambda r: r["step_p50_us"]),
            "plant_cpu_per_tick_us": med(lambda r: r["cpu_per_tick_us"]),
            "wait_p50_us": med(lambda r: r["lockstep"]["wait_p50_us"]),
            "wait_p99_us": med(lambda r: r["lockstep"]["wait_p99_us"]),
            "timeouts": sum(sum(r["lockstep"]["timeouts"].values()) for r in runs),
            "dc_missing": sum(r["dc"]["missing"] for r in runs), "fell": any(r["fell"] for r in runs),
            "runs": len(runs), "ground_truth_log": bool(args.lockstep_log)}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ticks", type=int, default=5000, help="timed ticks per run (default 5000)")
    ap.add_argument("--repeats", type=int, default=3, help="runs; medians are reported (default 3)")
    ap.add_argument("--json", action="store_true", help="print one JSON object instead of text")
    ap.add_argument("--lockstep-log", action="store_true",
                    help="lockstep runs write the per-tick ground-truth log, as `hurohil run` does")
    ap.add_argument("--lockstep-only", action="store_true", help="skip the physics tick")
    args = ap.parse_args(argv)
    if args.ticks < 100 or args.repeats < 1:
        print("plant_speed: --ticks must be >= 100 and --repeats >= 1", file=sys.stderr)
        return 2
    if args.lockstep_only:
        lock = lockstep_rtf(args)
        print(json.dumps(lock) if args.json else
              "lockstep: " + ", ".join(f"{k} {v:.3g}" if isinstance(v, float) else f"{k} {v}" for k, v in lock.items()))
        return 0
    runs = [physics_tick(args.ticks) for _ in range(args.repeats)]
    res = {k: statistics.median(r[k] for r in runs) for k in ("median_us", "p90_us", "p99_us", "cpu_median_us", "step_only_median_us",
                                                         "read_median_us")}
    res["real_time_factor"] = 1000.0 / res["median_us"]
    res["target_median_us"] = 200.0
    res["meets_target"] = res["median_us"] <= 200.0
    res["fell"] = any(r["fell"] for r in runs)
    lock = lockstep_rtf(args)
    res["lockstep"] = lock
    if args.json:
        print(json.dumps(res))
        return 0
    print(f"physics tick (models + PyBullet, no bus), {args.ticks} ticks x {args.repeats}:")
    print(f"  median {res['median_us']:.0f} us  p90 {res['p90_us']:.0f} us  p99 {res['p99_us']:.0f} us"
          f"  -> {res['real_time_factor']:.1f}x real time  (target median <= 200 us: "
          f"{'met' if res['meets_target'] else 'NOT met'})")
    print(f"  thread CPU time per tick: median {res['cpu_median_us']:.0f} us (less sensitive to other processes)")
    print(f"  World.step (torque command + stepSimulation): median {res['step_only_median_us']:.0f} us"
          f"  (hardware models and reads: {res['median_us'] - res['step_only_median_us']:.0f} us)")
    print(f"  of which World.read (joint, link and contact queries + pad forces): median {res['read_median_us']:.0f} us")
    if res["fell"]:
        print("  warning: the robot fell during the run; figures are not for standing")
    if lock is None:
        print("lockstep real-time factor: not measured yet (benchmarks/plant_speed.py: lockstep_rtf)")
    else:
        print("lockstep: " + ", ".join(f"{k} {v:.3g}" if isinstance(v, float) else f"{k} {v}" for k, v in lock.items()))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
