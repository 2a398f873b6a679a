"""One-way throughput and latency between two processes: hurohil embedded bus vs python-can-remote.

Why: DESIGN section 4 chose a Unix-datagram bus over the alternatives on measured figures; this
script re-measures them on the machine at hand, side by side in one run, so a regression shows up
as a ratio. Run it from the repo root:  python benchmarks/bus_throughput.py [--repeats 3]

Method (both transports, 8- and 64-byte CAN FD frames):
- throughput: the parent process sends ``--frames`` frames as fast as ``send()`` lets it (the
  embedded bus applies back-pressure from a full receiver, up to its send timeout); a spawned
  child receives them. Rate = frames received / (last receive time - first send time); loss =
  1 - received/sent, plus the bus's own drop counter for the embedded bus.
- latency: the parent sends frames paced at a fixed rate, each carrying its send time
  (time.time(), one clock for both processes); the child takes time.time() right after recv()
  returns. p50/p99 in microseconds, at two rates: ``--latency-rate`` (default 5 kHz, about the
  robot bus's aggregate frame rate: the figure the targets apply to) and 1 kHz (a mostly idle
  receiver).
- CPU us/frame: CPU time per frame of the sender and of the receiving thread during the
  throughput runs; the least noisy figure on a shared machine.
- latency variants, interleaved run by run so that the machine's load hits them alike: the
  default bus, a receiver with ``spin_us`` (polls instead of sleeping in epoll; 100 us, shorter
  than the 200 us frame period, and 250 us, longer, so that it never sleeps: the upper bound of
  what a spin buys, at a whole core), both sides with the garbage collector frozen, both sides
  pinned to one CPU ("samecore": the receiver's wake-up then needs no second vCPU to be running;
  "pin", not run by default: one CPU each), each SCHED_FIFO and SCHED_OTHER. Next to p50/p99 each row shows where the tail came from: steal time (the
  hypervisor ran someone else), the sender's own timer lateness p99 (its sleeps wake late by as
  much when the vCPUs stall), the receiver's runqueue wait per frame (another process had the
  core), garbage collections during the loop, and how many frames over 200 us were "roots"
  (the receiver was idle when they were sent) rather than queued behind an earlier late one.
  ``--diagnose`` also reads the receiver's run_delay per frame (~2 us each) and counts the roots
  during which it waited in the runqueue.
- filters at the sender: a receiver whose can_filters pass 1 of 6 IDs, with the filters
  published to the sender (default) and with ``filter_at_sender=False`` (the receiver drops 5 of
  6 after recv, as before): the sender's offered rate (frames/s over all 6 IDs), the receiver's
  CPU per frame it delivers, and at a paced 6 kHz (what the Atmega node sees on the robot bus)
  the receiver's CPU share of a core.
Each figure is the median over ``--repeats`` runs. The machine is shared: expect noise.
python-can-remote's server is started bound to 127.0.0.1 on a free port (never 0.0.0.0), serving
python-can's in-process ``virtual`` interface; clients use interface ``remote``.
"""
from __future__ import annotations

import argparse
import gc
import multiprocessing as mp
import os
import socket
import statistics
import struct
import subprocess
import sys
import time
import uuid

import can

DATA_ID = 0x100
END_ID = 0x7F0
FILTER_IDS = tuple(DATA_ID + i for i in range(6))  # the filter phase: only DATA_ID passes
_STAMP = struct.Struct("<d")  # send time (s), time.time()
_US = 1e6


def _bus_kwargs(config: dict) -> dict:
    return {k: v for k, v in config.items() if k not in ("fifo", "gc", "pin", "pin_parent")}


def _set_sched(fifo: bool) -> None:
    """SCHED_FIFO (when permitted, as hurohil's nodes run: bus/clock.py) or back to SCHED_OTHER."""
    from bus.clock import disable_realtime, enable_realtime
    if fifo:
        enable_realtime(quiet=True)
    else:
        disable_realtime()


def _steal() -> tuple[int, int]:
    """(steal, total) jiffies of all CPUs from /proc/stat; (0, 0) where there is none."""
    try:
        with open("/proc/stat") as f:
            cols = [int(x) for x in f.readline().split()[1:]]
        return cols[7], sum(cols[:8])
    except (OSError, ValueError, IndexError):
        return 0, 0


def _run_delay_ns(fd: int | None) -> int:
    """This thread's time waiting in a runqueue (ns, /proc/thread-self/schedstat); 0 if unknown."""
    if fd is None:
        return 0
    return int(os.pread(fd, 64, 0).split()[1])


def _open_schedstat() -> int | None:
    try:
        return os.open("/proc/thread-self/schedstat", os.O_RDONLY)
    except OSError:
        return None


def _gc_count() -> int:
    return sum(s["collections"] for s in gc.get_stats())


def _receiver(config: dict, ready, cmds, results) -> None:
    """Child: per command receive one phase until the end marker (or 1 s idle); report figures."""
    if config.get("pin") is not None:
        os.sched_setaffinity(0, {config["pin"]})
    bus = can.Bus(**_bus_kwargs(config))
    _set_sched(bool(config.get("fifo")))
    if config.get("gc") == "freeze":
        gc.collect()
        gc.freeze()
        gc.disable()
    if config["interface"] == "remote":
        time.sleep(0.3)  # let the websocket session settle before saying ready
    ss = _open_schedstat()
    ready.set()
    try:
        while True:
            cmd = cmds.get()
            if cmd == "exit":
                break
            per_frame_rd = cmd == "diagnose"
            count = 0
            first = last = 0.0
            cpu_first = cpu_last = 0.0
            lat: list[float] = []
            rx_at: list[float] = []
            rds: list[int] = []
            gc0, rd0 = _gc_count(), _run_delay_ns(ss)
            results.put("listening")
            while True:
                msg = bus.recv(timeout=1.0)
                now = time.time()
                if msg is None:
                    break
                if msg.arbitration_id == END_ID:
                    cpu_last = time.thread_time()
                    break
                if msg.arbitration_id != DATA_ID:
                    continue
                if count == 0:
                    first = now
                    cpu_first = time.thread_time()
                count += 1
                last = now
                lat.append(now - _STAMP.unpack_from(msg.data)[0])
                rx_at.append(now)
                if per_frame_rd:
                    rds.append(_run_delay_ns(ss))
            rx_cpu = (cpu_last - cpu_first) / (count - 1) if count > 1 and cpu_last else float("nan")
            results.put({"count": count, "first": first, "last": last, "lat": lat, "rx_at": rx_at,
                         "rds": rds, "rx_cpu": rx_cpu, "rx_cpu_total": cpu_last - cpu_first if cpu_last else 0.0,
                         "gc": _gc_count() - gc0, "run_delay": (_run_delay_ns(ss) - rd0) * 1e-9})
    finally:
        bus.shutdown()


def _frame(size: int, stamp: float, arb_id: int = DATA_ID) -> can.Message:
    data = bytearray(size)
    _STAMP.pack_into(data, 0, stamp)
    return can.Message(arbitration_id=arb_id, is_extended_id=False, data=data, is_fd=True,
                       bitrate_switch=True)


class Link:
    """The parent's bus and one receiving child process (its own channel), for one variant."""

    def __init__(self, name: str, config: dict) -> None:
        self.name, self.config = name, config
        ctx = mp.get_context("spawn")
        self.ready, self.cmds, self.results = ctx.Event(), ctx.Queue(), ctx.Queue()
        self.child = ctx.Process(target=_receiver, args=(config, self.ready, self.cmds, self.results),
                                 daemon=True)
        self.child.start()
        rx_only = ("can_filters", "filter_at_sender", "spin_us")
        self.bus = can.Bus(**{k: v for k, v in _bus_kwargs(config).items() if k not in rx_only})

    def wait_ready(self) -> None:
        if not self.ready.wait(30):
            raise SystemExit(f"{self.name}: receiver process did not come up")
        if hasattr(self.bus, "peers"):
            deadline = time.time() + 5
            while not self.bus.peers() and time.time() < deadline:
                time.sleep(0.01)

    def begin(self, diagnose: bool = False) -> None:
        """Start one receive phase in the child; the parent runs with the child's schedule."""
        _set_sched(bool(self.config.get("fifo")))
        if self.config.get("pin") is not None:
            os.sched_setaffinity(0, {self.config.get("pin_parent", 1 - self.config["pin"])})
        self.frozen = self.config.get("gc") == "freeze"
        if self.frozen:
            gc.collect()
            gc.freeze()
            gc.disable()
        self.cmds.put("diagnose" if diagnose else "go")
        if self.results.get(timeout=30) != "listening":
            raise SystemExit(f"{self.name}: receiver out of step")
        time.sleep(0.02)

    def end(self) -> dict:
        time.sleep(0.05)
        self.bus.send(can.Message(arbitration_id=END_ID, is_extended_id=False, data=b"\0" * 8, is_fd=True))
        r = self.results.get(timeout=60)
        if self.frozen:
            gc.enable()
            gc.unfreeze()
        if self.config.get("pin") is not None:
            os.sched_setaffinity(0, set(range(os.cpu_count() or 1)))
        _set_sched(False)
        return r

    def close(self) -> None:
        try:
            self.cmds.put("exit")
            self.bus.shutdown()
        finally:
            self.child.join(10)
            if self.child.is_alive():
                self.child.kill()


def _throughput(link: Link, size: int, n: int, time_cap: float, ids: tuple[int, ...] = (DATA_ID,)) -> dict:
    bus = link.bus
    msgs = [_frame(size, 0.0, ids[i % len(ids)]) for i in range(64 * len(ids))]
    mask = len(msgs) - 1 if len(msgs) & (len(msgs) - 1) == 0 else None
    link.begin()
    sent = 0
    cpu0 = time.thread_time()
    t0 = time.time()
    stop = t0 + time_cap
    for i in range(n):
        m = msgs[i & mask] if mask is not None else msgs[i % len(msgs)]
        _STAMP.pack_into(m.data, 0, time.time())
        bus.send(m)
        sent += 1
        if (i & 1023) == 0 and time.time() > stop:
            break
    t_sent = time.time()
    tx_cpu = (time.thread_time() - cpu0) / max(sent, 1)
    r = link.end()
    elapsed = max(r["last"] - t0, 1e-9)
    want = sum(1 for i in range(sent) if ids[i % len(ids)] == DATA_ID)
    return {"rate": r["count"] / elapsed, "sent": sent, "want": want, "received": r["count"],
            "loss": 1.0 - r["count"] / want if want else 0.0, "send_rate": sent / (t_sent - t0),
            "tx_cpu": tx_cpu, "rx_cpu": r["rx_cpu"], "rx_cpu_total": r["rx_cpu_total"]}


def _paced(link: Link, size: int, n: int, rate_hz: float, ids: tuple[int, ...] = (DATA_ID,),
           diagnose: bool = False) -> dict:
    """Send n frames at rate_hz (absolute deadlines); latency of the DATA_ID ones and diagnostics."""
    bus = link.bus
    msgs = [_frame(size, 0.0, arb) for arb in ids]
    period = 1.0 / rate_hz
    link.begin(diagnose)
    gc0 = _gc_count()
    st0 = _steal()
    late: list[float] = []
    t0 = time.time() + 0.01
    wall0 = time.monotonic()
    for i in range(n):
        deadline = t0 + i * period
        delay = deadline - time.time()
        if delay > 0:
            time.sleep(delay)
        now = time.time()
        late.append(now - deadline)
        msg = msgs[i % len(msgs)]
        _STAMP.pack_into(msg.data, 0, now)
        bus.send(msg)
    wall = time.monotonic() - wall0
    tx_gc = _gc_count() - gc0
    st1 = _steal()
    r = link.end()
    lat = r["lat"]
    out = {"received": len(lat), "tx_gc": tx_gc, "rx_gc": r["gc"], "rx_cpu_share": r["rx_cpu_total"] / wall,
           "steal": (st1[0] - st0[0]) / max(st1[1] - st0[1], 1), "rq_us": r["run_delay"] / max(len(lat), 1) * _US,
           "late_p99": _q(late, 98) * _US}
    if not lat:
        return dict(out, p50=float("nan"), p99=float("nan"), roots=0, queued=0, roots_rq=0, burst=0)
    roots = queued = roots_rq = burst = 0
    rx_at, rds = r["rx_at"], r["rds"]
    gap = period * len(ids) / 4  # DATA_ID frames are len(ids) periods apart
    for i, l in enumerate(lat):
        if l <= 200e-6:
            continue
        if i and (rx_at[i] - l) - (rx_at[i - 1] - lat[i - 1]) < gap:
            burst += 1  # sent right after the previous one: the sender catching up after a stall
        if i and rx_at[i - 1] > rx_at[i] - l:  # the receiver was still busy with an earlier frame
            queued += 1
        else:
            roots += 1
            if rds and i and (rds[i] - rds[i - 1]) * 1e-9 > 0.5 * l:
                roots_rq += 1
    return dict(out, p50=_q(lat, 49) * _US, p99=_q(lat, 98) * _US, roots=roots, queued=queued, roots_rq=roots_rq,
                burst=burst)


def _q(values: list[float], i: int) -> float:
    """The (i+1)-th percentile (statistics.quantiles, inclusive)."""
    if len(values) < 2:
        return values[0] if values else float("nan")
    return statistics.quantiles(values, n=100, method="inclusive")[i]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _start_remote_server() -> tuple[subprocess.Popen, str]:
    port = _free_port()
    chan = f"bench{uuid.uuid4().hex[:6]}"
    proc = subprocess.Popen([sys.executable, "-m", "can_remote", "-i", "virtual", "-c", chan,
                             "-H", "127.0.0.1", "-p", str(port), "-v"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.time() + 10
    while time.time() < deadline:
        try:
            with socket.create_connection(("127.0.0.1", port), timeout=0.2):
                return proc, f"ws://127.0.0.1:{port}/"
        except OSError:
            if proc.poll() is not None:
                raise SystemExit("python-can-remote server did not start (python -m can_remote failed)")
            time.sleep(0.05)
    proc.kill()
    raise SystemExit("python-can-remote server did not open its port within 10 s")


def run_main(link: Link, args: argparse.Namespace, frames: int) -> dict:
    """Throughput and latency rows of one transport; medians over the repeats."""
    out = {}
    for size in (8, 64):
        tp, lt, idle = [], [], []
        for _ in range(args.repeats):
            tp.append(_throughput(link, size, frames, args.time_cap))
            lt.append(_paced(link, size, args.latency_frames, args.latency_rate))
            idle.append(_paced(link, size, args.latency_frames // 5, 1000.0))
        out[size] = {
            "rate": statistics.median(x["rate"] for x in tp),
            "loss": statistics.median(x["loss"] for x in tp),
            "lost_total": sum(x["sent"] - x["received"] for x in tp),
            "tx_cpu": statistics.median(x["tx_cpu"] for x in tp) * _US,
            "rx_cpu": statistics.median(x["rx_cpu"] for x in tp) * _US,
            "sent_total": sum(x["sent"] for x in tp),
            "p50": statistics.median(x["p50"] for x in lt),
            "p99": statistics.median(x["p99"] for x in lt),
            "p99_runs": [x["p99"] for x in lt],
            "late_runs": [x["late_p99"] for x in lt],
            "lat_lost": sum(args.latency_frames - x["received"] for x in lt),
            "idle_p50": statistics.median(x["p50"] for x in idle),
            "idle_p99": statistics.median(x["p99"] for x in idle),
        }
    stats = getattr(link.bus, "stats", None)
    if stats is not None:
        out["dropped"] = stats["dropped"]
    return out


STALL_US = 200.0  # a run whose sender's own timer wake-ups were later than this at p99 had a stalled machine

VARIANTS = {  # name -> receiver config additions (the parent mirrors fifo/gc/pin)
    "base": {},
    "spin": {"spin_us": None},  # filled from --spin-us
    "gcfreeze": {"gc": "freeze"},
    "pin": {"pin": 1},                       # receiver on CPU 1, sender on CPU 0
    "samecore": {"pin": 1, "pin_parent": 1},  # both on CPU 1: the wake-up needs no second vCPU
}


def run_variants(args: argparse.Namespace, emb_cfg: dict) -> list[dict]:
    """Latency of each variant x schedule, interleaved repeat by repeat."""
    scheds = {"both": (True, False), "fifo": (True,), "other": (False,)}[args.variant_sched]
    links = []
    try:
        for v in args.variants:
            for spin in (args.spin_us if v == "spin" else [None]):
                extra = dict(VARIANTS[v])
                label = v
                if spin is not None:
                    extra["spin_us"], label = spin, f"spin {spin:g} us"
                for fifo in scheds:
                    cfg = dict(emb_cfg, channel=f"bench-{os.getpid()}-{len(links)}", fifo=fifo, **extra)
                    links.append(Link(label, cfg))
        for link in links:
            link.wait_ready()
        runs: dict[tuple[str, bool, int], list[dict]] = {}
        for _ in range(args.repeats):
            for size in (8, 64):
                for link in links:
                    r = _paced(link, size, args.latency_frames, args.latency_rate, diagnose=args.diagnose)
                    runs.setdefault((link.name, link.config["fifo"], size), []).append(r)
        rows = []
        for (name, fifo, size), rs in runs.items():
            med = {k: statistics.median(r[k] for r in rs) for k in
                   ("p50", "p99", "steal", "late_p99", "rq_us", "rx_cpu_share")}
            rows.append(dict(med, name=name, fifo=fifo, size=size, n=len(rs),
                             ok=sum(r["p99"] <= 200 for r in rs), p99_min=min(r["p99"] for r in rs),
                             p99_max=max(r["p99"] for r in rs), gc=sum(r["tx_gc"] + r["rx_gc"] for r in rs),
                             roots=sum(r["roots"] for r in rs), queued=sum(r["queued"] for r in rs),
                             roots_rq=sum(r["roots_rq"] for r in rs), burst=sum(r["burst"] for r in rs),
                             quiet=[r["p99"] for r in rs if r["late_p99"] <= STALL_US]))
        return rows
    finally:
        for link in links:
            link.close()


def run_filter(args: argparse.Namespace, emb_cfg: dict) -> dict:
    """A receiver passing 1 of 6 IDs: filters published to the sender vs applied after recv only."""
    filt = [{"can_id": DATA_ID, "can_mask": 0x7FF, "extended": False},
            {"can_id": END_ID, "can_mask": 0x7FF, "extended": False}]
    links = {}
    try:
        for mode, at_sender in (("at sender", True), ("receiver only", False)):
            cfg = dict(emb_cfg, channel=f"bench-{os.getpid()}-flt{int(at_sender)}", fifo=args.fifo,
                       can_filters=filt, filter_at_sender=at_sender)
            links[mode] = Link(mode, cfg)
        for link in links.values():
            link.wait_ready()
        runs: dict[str, dict[str, list]] = {m: {"tp": [], "paced": []} for m in links}
        for _ in range(args.repeats):
            for mode, link in links.items():
                runs[mode]["tp"].append(_throughput(link, 8, args.frames, args.time_cap, FILTER_IDS))
                runs[mode]["paced"].append(_paced(link, 8, args.filter_paced_frames, 6000.0, FILTER_IDS))
        out = {}
        for mode, r in runs.items():
            tp, pc = r["tp"], r["paced"]
            out[mode] = {
                "send_rate": statistics.median(x["send_rate"] for x in tp),
                "tx_cpu": statistics.median(x["tx_cpu"] for x in tp) * _US,
                "rx_cpu_delivered": statistics.median(x["rx_cpu"] for x in tp) * _US,
                "lost": sum(x["want"] - x["received"] for x in tp) + sum(
                    -(-args.filter_paced_frames // 6) - x["received"] for x in pc),
                "delivered": sum(x["received"] for x in tp) + sum(x["received"] for x in pc),
                "paced_share": statistics.median(x["rx_cpu_share"] for x in pc),
                "paced_p50": statistics.median(x["p50"] for x in pc),
                "paced_p99": statistics.median(x["p99"] for x in pc),
                "skipped": links[mode].bus.stats["skipped_by_filter"],
            }
        return out
    finally:
        for link in links.values():
            link.close()


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--frames", type=int, default=100_000, help="frames per throughput run (embedded)")
    p.add_argument("--remote-frames", type=int, default=20_000, help="frames per throughput run (remote)")
    p.add_argument("--time-cap", type=float, default=5.0, help="s, cap on one throughput run")
    p.add_argument("--latency-frames", type=int, default=5000, help="frames per latency run "
                   "(a fifth of it for the 1 kHz run)")
    p.add_argument("--latency-rate", type=float, default=5000.0, help="Hz, pacing of latency frames")
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--skip-remote", action="store_true")
    p.add_argument("--no-fifo", dest="fifo", action="store_false",
                   help="main table and filter phase SCHED_OTHER (default: SCHED_FIFO when permitted, as the nodes run)")
    p.add_argument("--variants", type=lambda s: [v for v in s.split(",") if v], default=["base", "samecore", "spin", "gcfreeze"],
                   help=f"latency variants, comma-separated, of {','.join(VARIANTS)} (empty: none)")
    p.add_argument("--variant-sched", choices=("both", "fifo", "other"), default="both")
    p.add_argument("--spin-us", type=lambda s: [float(x) for x in s.split(",")], default=[100.0, 250.0],
                   help="receiver spin_us of the 'spin' variant, comma-separated (one row each)")
    p.add_argument("--diagnose", action="store_true", help="variants: read the receiver's run_delay per frame")
    p.add_argument("--skip-filter", action="store_true")
    p.add_argument("--filter-paced-frames", type=int, default=6000, help="frames of the 6 kHz filter run")
    args = p.parse_args(argv)
    bad = [v for v in args.variants if v not in VARIANTS]
    if bad:
        p.error(f"unknown variant(s) {','.join(bad)}: choose from {','.join(VARIANTS)}")

    load_before = os.getloadavg()[0]
    emb_cfg = {"interface": "hurohil", "channel": f"bench-{os.getpid()}", "fd": True, "fifo": args.fifo}
    results = {}
    link = Link("embedded", emb_cfg)
    try:
        link.wait_ready()
        results["embedded"] = run_main(link, args, args.frames)
    finally:
        link.close()
    if not args.skip_remote:
        server, url = _start_remote_server()
        link = Link("remote", {"interface": "remote", "channel": url, "fifo": args.fifo})
        try:
            link.wait_ready()
            results["remote"] = run_main(link, args, args.remote_frames)
        finally:
            link.close()
            server.terminate()
            server.wait(5)
    variants = run_variants(args, emb_cfg) if args.variants else []
    filt = None if args.skip_filter else run_filter(args, emb_cfg)

    sched = "SCHED_FIFO (when permitted)" if args.fifo else "SCHED_OTHER"
    print(f"machine: {os.cpu_count()} CPUs, 1-min load average {load_before:.2f} before, "
          f"{os.getloadavg()[0]:.2f} after (this benchmark itself adds about 2)")
    print(f"one-way, two processes, {sched}, medians of {args.repeats} runs; throughput runs "
          f"{args.frames} (embedded) / {args.remote_frames} (remote) frames; latency "
          f"{args.latency_frames} frames paced at {args.latency_rate:g} Hz (p50/p99), "
          f"{args.latency_frames // 5} at 1 kHz")
    hdr = (f"{'transport':<10} {'bytes':>5} {'frames/s':>10} {'loss':>8} {'p50 us':>8} {'p99 us':>8}"
           f"   {'p50@1kHz':>9} {'p99@1kHz':>9}   {'CPU us/frame tx/rx':>18}")
    print(hdr)
    print("-" * len(hdr))
    for name, res in results.items():
        for size in (8, 64):
            r = res[size]
            print(f"{name:<10} {size:>5} {r['rate']:>10.0f} {r['loss']:>8.2%} {r['p50']:>8.1f} {r['p99']:>8.1f}"
                  f"   {r['idle_p50']:>9.1f} {r['idle_p99']:>9.1f}   {r['tx_cpu']:>8.2f} / {r['rx_cpu']:<7.2f}")
    emb = results["embedded"]
    print(f"embedded drops counted by the bus: {emb.get('dropped', 0)}; frames lost in throughput runs: "
          + ", ".join(f"{s} B {emb[s]['lost_total']}/{emb[s]['sent_total']}" for s in (8, 64))
          + "; p99 per run: " + ", ".join(f"{s} B " + "/".join(f"{x:.0f}" for x in emb[s]["p99_runs"])
                                          for s in (8, 64)))
    if "remote" in results:
        for size in (8, 64):
            ratio = emb[size]["rate"] / max(results["remote"][size]["rate"], 1e-9)
            print(f"ratio embedded/remote, {size:>2} B: {ratio:5.1f}x")
    if variants:
        print()
        print(f"latency variants at {args.latency_rate:g} Hz, interleaved, medians of {args.repeats} runs "
              "(tail columns: steal = hypervisor share of CPU time in the run; sender late = p99 of the "
              "sender's own wake-up lateness; rq = receiver runqueue wait per frame; roots/queued = "
              "frames > 200 us sent to an idle receiver / queued behind a late one"
              + ("; rq roots = roots during which the receiver waited in a runqueue" if args.diagnose else "")
              + "; burst = of those, sent in the sender's catch-up after its own late wake-up"
              + "; gc = collections during the loops; quiet = runs whose sender woke <= "
              + f"{STALL_US:g} us late at p99: p99 <= 200 us in how many)")
        vh = (f"{'variant':<14} {'sched':<5} {'B':>2} {'p50 us':>7} {'p99 us':>7} {'p99 range':>13} {'<=200':>6}"
              f" {'rx core':>7} {'steal':>6} {'snd late':>8} {'rq us':>6} {'roots/queued/burst':>18}"
              + (f" {'rq roots':>8}" if args.diagnose else "") + f" {'gc':>3} {'quiet':>6}")
        print(vh)
        print("-" * len(vh))
        for r in variants:
            print(f"{r['name']:<14} {'fifo' if r['fifo'] else 'other':<5} {r['size']:>2} {r['p50']:>7.0f} {r['p99']:>7.0f}"
                  f" {r['p99_min']:>6.0f}-{r['p99_max']:<6.0f} {r['ok']:>2}/{r['n']:<3} {r['rx_cpu_share']:>7.0%}"
                  f" {r['steal']:>6.1%} {r['late_p99']:>8.0f} {r['rq_us']:>6.1f} {r['roots']:>6}/{r['queued']:>5}/{r['burst']:<5}"
                  + (f" {r['roots_rq']:>8}" if args.diagnose else "") + f" {r['gc']:>3}"
                  + f" {sum(x <= 200 for x in r['quiet'])}/{len(r['quiet'])}")
    if filt:
        print()
        print(f"filters at the sender: receiver passes 1 of 6 IDs ({sched}); unpaced {args.frames} frames "
              f"(8 B) and paced 6 kHz x {args.filter_paced_frames}; medians of {args.repeats}")
        fh = (f"{'filtering':<14} {'sender frames/s':>15} {'tx us/frame':>11} {'rx us/delivered':>15}"
              f" {'rx core @6kHz':>13} {'p50/p99 us @6kHz':>16} {'lost':>5} {'skipped at sender':>17}")
        print(fh)
        print("-" * len(fh))
        for mode, r in filt.items():
            print(f"{mode:<14} {r['send_rate']:>15.0f} {r['tx_cpu']:>11.2f} {r['rx_cpu_delivered']:>15.2f}"
                  f" {r['paced_share']:>13.1%} {r['paced_p50']:>7.0f}/{r['paced_p99']:<8.0f} {r['lost']:>5}"
                  f" {r['skipped']:>17}")
        a, b = filt["at sender"], filt["receiver only"]
        print(f"ratio at sender / receiver only: sender rate {a['send_rate'] / max(b['send_rate'], 1e-9):.2f}x, "
              f"receiver CPU per delivered frame {a['rx_cpu_delivered'] / max(b['rx_cpu_delivered'], 1e-9):.2f}x, "
              f"receiver core share at 6 kHz {a['paced_share'] / max(b['paced_share'], 1e-9):.2f}x")
    checks = {
        ">= 150000 frames/s": all(emb[s]["rate"] >= 150_000 for s in (8, 64)),
        "zero loss": all(emb[s]["lost_total"] == 0 for s in (8, 64)),
        "p99 <= 200 us (at the latency rate)": all(emb[s]["p99"] <= 200 for s in (8, 64)),
    }
    if "remote" in results:
        checks[">= 4x remote"] = all(emb[s]["rate"] >= 4 * results["remote"][s]["rate"] for s in (8, 64))
    if filt:
        checks["filters at sender lose nothing"] = filt["at sender"]["lost"] == 0
    runs = [(p99, late) for s in (8, 64) for p99, late in zip(emb[s]["p99_runs"], emb[s]["late_runs"])]
    quiet = [p99 for p99, late in runs if late <= STALL_US]
    print(f"p99 <= 200 us in {sum(p <= 200 for p, _l in runs)} of {len(runs)} latency runs; in "
          f"{sum(p <= 200 for p in quiet)} of {len(quiet)} runs where the machine did not stall "
          f"(the sender's own timer wake-ups <= {STALL_US:g} us late at p99)")
    print("embedded-bus targets: " + "; ".join(f"{k}: {'met' if v else 'NOT met'}" for k, v in checks.items()))
    return 0


if __name__ == "__main__":
    sys.exit(main())
