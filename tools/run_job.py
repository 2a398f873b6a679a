"""One whole experiment: firmware nodes, plant and trace recorder as separate processes on one bus.

Order of start-up: the recorder's bus connection opens first (so it hears every frame), then the
two firmware nodes (they announce themselves with INIT status frames), then the plant, which
re-announces tick 0 until every awaited node answered it. The run ends when the plant has run
its duration; the firmware nodes see the plant's STOPPING tick (or a SIGTERM) and write their
logs. Ctrl-C stops every process, and the trace written so far stays readable.
"""
from __future__ import annotations

import json
import logging
import os
import signal
import subprocess
import sys
import time
import uuid
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from bus.codec import Codec
from bus.spec import EMBEDDED_INTERFACE, BusSpec, open_bus
from tools.idle_poll import IdlePoller
from tools.recorder import TraceRecorder
from tools.run_scenarios import RunScenario

log = logging.getLogger(__name__)

PROGRESS_REFRESH_S = 0.5   # progress bar redraw period (s): 2 Hz, enough for a sim-seconds counter


@dataclass
class RunOptions:
    scenario: RunScenario
    out: Path
    mode: str = "lockstep"
    compensation: bool = True
    arm_swing: bool = True
    push_hold: bool = True                 # --no-push-hold of the firmware (HuroSot)
    feedforward: str = "static"            # --feedforward of the firmware (walking)
    controller: str | None = None
    duration_s: float | None = None
    seed: int = 0
    bus: BusSpec = field(default_factory=BusSpec)
    bus_argv: list[str] = field(default_factory=list)
    plant_argv: list[str] = field(default_factory=list)   # extra plant flags (perturbations)
    trace_format: str = "blf"
    progress: bool = True
    startup_timeout_s: float = 60.0
    servo_calibration: str | None = None   # --servo-calibration for both firmware nodes
    idle_poll: bool = False                # tools.idle_poll for the run (real time on a VM)


@dataclass
class RunResult:
    out: Path
    wall_s: float
    interrupted: bool
    returncodes: dict[str, int | None]
    trace: Path
    frames: int
    sim_s: float
    recorder_cpu_s: float = 0.0


def _unique_channel() -> str:
    return f"run-{os.getpid()}-{uuid.uuid4().hex[:6]}"


def _cli() -> list[str]:
    return [sys.executable, "-m", "tools.cli"]


class Job:
    """Start, watch and stop the processes of one run."""

    def __init__(self, opt: RunOptions) -> None:
        self.opt = opt
        self.procs: dict[str, subprocess.Popen[bytes]] = {}
        spec = opt.bus
        cfg = spec.resolved()
        self.embedded = cfg.get("interface") == EMBEDDED_INTERFACE
        if self.embedded and spec.channel is None:
            spec = spec.with_channel(_unique_channel())
        self.spec = spec
        self.bus_argv = list(opt.bus_argv)
        if self.embedded and opt.bus.channel is None:
            self.bus_argv += ["--interface", EMBEDDED_INTERFACE, "--channel", spec.channel or ""]
        self.duration = opt.duration_s or opt.scenario.duration_s

    def _firmware_cmd(self, node: str) -> list[str]:
        sc = self.opt.scenario
        cmd = _cli() + ["firmware", "--node", node, "--mode", self.opt.mode,
                        "--controller", self.opt.controller or sc.controller, "--motion", sc.motion,
                        "--log", str(self.opt.out), "--summary-dir", str(self.opt.out)]
        for k, v in sc.firmware_args.items():
            cmd += [f"--{k.replace('_', '-')}", str(v)]
        if not self.opt.compensation:
            cmd.append("--no-compensation")
        if not self.opt.arm_swing:
            cmd.append("--no-arm-swing")
        if not self.opt.push_hold:
            cmd.append("--no-push-hold")
        if self.opt.feedforward != "static":
            cmd += ["--feedforward", self.opt.feedforward]
        if self.opt.servo_calibration is not None:
            cmd += ["--servo-calibration", self.opt.servo_calibration]
        return cmd + self.bus_argv

    def _plant_cmd(self) -> list[str]:
        sc = self.opt.scenario
        cmd = _cli() + ["plant", "--mode", self.opt.mode, "--scenario", sc.plant_scenario,
                        "--duration", f"{self.duration:g}", "--seed", str(self.opt.seed),
                        "--log", str(self.opt.out / "plant.npz"),
                        "--summary-json", str(self.opt.out / "plant_summary.json")]
        for k, v in sc.plant_params.items():
            cmd += ["--param", f"{k}={v}"]
        return cmd + self.opt.plant_argv + self.bus_argv

    def _spawn(self, name: str, cmd: list[str]) -> None:
        logf = open(self.opt.out / f"{name}.log", "wb")
        log.info("start %s: %s", name, " ".join(cmd))
        # own process group: a terminal's Ctrl-C reaches us, and we stop the children in order
        self.procs[name] = subprocess.Popen(cmd, stdout=logf, stderr=subprocess.STDOUT,
                                            start_new_session=True)

    def run(self) -> RunResult:
        out = self.opt.out
        out.mkdir(parents=True, exist_ok=True)
        (out / "command.json").write_text(json.dumps({
            "scenario": self.opt.scenario.name, "mode": self.opt.mode, "bus": self.spec.describe(),
            "firmware_pc104": self._firmware_cmd("pc104"), "firmware_atmega": self._firmware_cmd("atmega"),
            "plant": self._plant_cmd()}, indent=2))
        trace = out / f"trace.{self.opt.trace_format}"
        bus = open_bus(self.spec)
        cfg = self.spec.resolved()
        rec = TraceRecorder(bus, trace, lockstep=self.opt.mode == "lockstep", codec=Codec(),
                            bitrate=int(cfg.get("bitrate") or 1_000_000),
                            data_bitrate=int(cfg.get("data_bitrate") or 5_000_000)).start()
        t0 = time.monotonic()
        interrupted = False

        def _interrupt(signum: int, _frame: Any) -> None:
            raise KeyboardInterrupt(signal.Signals(signum).name)
        # SIGTERM too, and SIGINT even where a shell started us with it ignored (a background job)
        previous = {sig: signal.signal(sig, _interrupt) for sig in (signal.SIGINT, signal.SIGTERM)}
        poller = IdlePoller() if self.opt.idle_poll else None
        try:
            if poller is not None:
                poller.start()
            self._spawn("pc104", self._firmware_cmd("pc104"))
            self._spawn("atmega", self._firmware_cmd("atmega"))
            self._wait_nodes_up(rec)
            self._spawn("plant", self._plant_cmd())
            self._watch(rec)
        except KeyboardInterrupt:
            interrupted = True
            print("\ninterrupted: stopping the plant and firmware, keeping the trace so far", file=sys.stderr)
        finally:
            for sig, handler in previous.items():
                signal.signal(sig, signal.SIG_IGN)   # no second interrupt while stopping
            self._stop_all()
            if poller is not None:
                poller.stop()
            rec.stop()
            bus.shutdown()
            for sig, handler in previous.items():
                signal.signal(sig, handler)
        wall = time.monotonic() - t0
        return RunResult(out, wall, interrupted, {n: p.returncode for n, p in self.procs.items()},
                         trace, rec.frames, max(rec.tick, 0) * 1e-3, rec.cpu_s)

    def _wait_nodes_up(self, rec: TraceRecorder) -> None:
        """Wait until both firmware nodes have put a status frame on the bus."""
        codec = Codec()
        want = {codec.message("Pc104Status").frame_id: "pc104", codec.message("AtmegaStatus").frame_id: "atmega"}
        deadline = time.monotonic() + self.opt.startup_timeout_s
        while time.monotonic() < deadline:
            if all(rec.by_id[i] > 0 for i in want):
                return
            for name, p in self.procs.items():
                if p.poll() is not None:
                    raise RuntimeError(f"{name} exited with code {p.returncode} during start-up; "
                                       f"see {self.opt.out / (name + '.log')}")
            time.sleep(0.05)
        missing = [n for i, n in want.items() if rec.by_id[i] == 0]
        raise RuntimeError(f"firmware node(s) {', '.join(missing)} not heard on the bus within "
                           f"{self.opt.startup_timeout_s:.0f} s; see their logs in {self.opt.out}")

    def _watch(self, rec: TraceRecorder) -> None:
        """Show progress in sim time until the plant exits.

        The bar is redrawn here every PROGRESS_REFRESH_S, not by rich's own 10 Hz refresh thread:
        a redraw costs this process 2-3 ms of CPU in a terminal, taken from the plant and the
        firmware on a 2-core machine (yaw run in a pty: 23 us per tick at 10 Hz, 9 at 2 Hz)."""
        plant = self.procs["plant"]
        progress = None
        task = None
        if self.opt.progress:
            from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn
            progress = Progress(TextColumn("[bold]{task.description}"), BarColumn(),
                                TextColumn("{task.fields[sim]:>6.2f} / {task.total:.1f} s sim"),
                                TextColumn("{task.fields[rtf]}"), TimeElapsedColumn(), transient=False,
                                auto_refresh=False)
            progress.start()
            task = progress.add_task(self.opt.scenario.name, total=self.duration, sim=0.0, rtf="")
        next_draw = 0.0
        try:
            while plant.poll() is None:
                for name in ("pc104", "atmega"):
                    p = self.procs[name]
                    if p.poll() is not None and p.returncode != 0:
                        log.warning("%s exited early with code %s", name, p.returncode)
                time.sleep(0.1)
                if progress is not None and task is not None and time.monotonic() >= next_draw:
                    next_draw = time.monotonic() + PROGRESS_REFRESH_S
                    sim = max(rec.tick, 0) * 1e-3
                    rtf = ""
                    if rec.first_tick_wall and rec.last_tick_wall and rec.last_tick_wall > rec.first_tick_wall:
                        rtf = f"{sim / (rec.last_tick_wall - rec.first_tick_wall):.1f}x real time"
                    progress.update(task, completed=min(sim, self.duration), sim=sim, rtf=rtf, refresh=True)
        finally:
            if progress is not None:
                progress.stop()

    def _stop_all(self) -> None:
        """Plant first (it writes its log), then the firmware nodes; SIGKILL what does not stop."""
        for name in ("plant", "pc104", "atmega"):
            p = self.procs.get(name)
            if p is None:
                continue
            if p.poll() is None and name != "plant":
                # the plant's STOPPING tick normally ends them; give it a moment
                try:
                    p.wait(timeout=3)
                except subprocess.TimeoutExpired:
                    pass
            if p.poll() is None:
                p.send_signal(signal.SIGTERM)
                try:
                    p.wait(timeout=15)
                except subprocess.TimeoutExpired:
                    log.warning("%s did not stop on SIGTERM: killing it", name)
                    p.kill()
                    p.wait()


def read_json(path: Path) -> dict[str, Any]:
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return {}
