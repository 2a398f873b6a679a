"""`hurohil trace replay`: a recorded run's inputs into a firmware node again, its answers compared.

Why: in lockstep the firmware is deterministic, so a recorded trace is a regression test. Feed a
node the frames it received in the recording, in the recorded order, and its answers must be the
recorded ones bit for bit; a changed controller shows the first tick and signal where it departs.
The replay is open loop: the inputs are the recording's whatever the node answers (no plant
reacts), so after a first departure more are expected, and the first one says where.

Pacing is causal, as lockstep is: the replayer sends the recorded inputs in trace order and,
wherever the recording holds one of the node's own frames, waits until the node has sent that
frame (same message, same Tick) before it goes on. Frames before the recording's first SimTick
(start-up chatter) are neither sent nor compared; the recording's stopping SimTick ends the node.
The node is started from the run's command.json on a fresh embedded-bus channel, or (no_start)
is whatever listens on the bus given: e.g. a firmware on a real CAN interface. The plant is a node
like the others: replayed the recorded commands, its feedback and ground truth say whether a
change to the plant moved the physics, and from which tick.
"""
from __future__ import annotations

import json
import math
import subprocess
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable

import can

# signals that carry the host's wall clock, not the controller's result: never compared
WALL_CLOCK_SIGNALS = {("Pc104Status", "LoopTimeP99")}
MODE_STOPPING = 2     # SimTick.Mode of the plant's last frame


@dataclass
class ReplayPlan:
    """What to send, in order, and where the recording says the node had answered."""
    node: str                                            # DBC node name: PC104 | ATMEGA | PLANT
    steps: list[tuple[str, Any]] = field(default_factory=list)   # ("send", Message) | ("wait", key)
    recorded: dict[tuple[str, int], dict[str, float]] = field(default_factory=dict)
    order: list[tuple[str, int]] = field(default_factory=list)   # recorded keys in trace order
    ticks: int = 0                                       # plant ticks the recording holds
    stops: bool = False                                  # the recording ends with a stopping SimTick


def build_plan(frames: Iterable[can.Message], codec, node: str) -> ReplayPlan:
    """Split a recording into the node's inputs and its own (recorded) answers."""
    plan = ReplayPlan(node)
    started = False
    for frame in frames:
        decoded = codec.decode(frame)
        if decoded is None:    # a garbled frame the node received is an input like any other
            msg = codec.lookup(frame)
            if started and msg is not None and node in (msg.receivers or ()) and node not in (msg.senders or ()):
                plan.steps.append(("send", frame))
            continue
        name, values = decoded
        msg = codec.message(name)
        if name == "SimTick":
            started = True
            plan.stops = int(values.get("Mode", 0)) == MODE_STOPPING
            if not plan.stops:
                plan.ticks = max(plan.ticks, int(values["Tick"]) + 1)
        if not started:
            continue
        if node in (msg.senders or ()):
            key = (name, int(values["Tick"]))
            if key not in plan.recorded:
                plan.recorded[key] = dict(values)
                plan.order.append(key)
                plan.steps.append(("wait", key))
        elif node in (msg.receivers or ()):
            plan.steps.append(("send", frame))
    return plan


@dataclass
class Departure:
    tick: int
    message: str
    signal: str
    recorded: float | None
    replayed: float | None


@dataclass
class ReplayResult:
    compared: int = 0
    identical: int = 0
    missing: list[tuple[str, int]] = field(default_factory=list)
    departures: list[Departure] = field(default_factory=list)     # the first one per frame
    max_abs_diff: dict[str, float] = field(default_factory=dict)  # "Message.Signal" -> largest |delta|
    per_message: dict[str, list[int]] = field(default_factory=dict)  # name -> [compared, identical]
    wall_s: float = 0.0

    @property
    def first(self) -> Departure | None:
        return self.departures[0] if self.departures else None

    def as_dict(self) -> dict[str, Any]:
        return {"compared": self.compared, "identical": self.identical, "missing": len(self.missing),
                "first_missing": list(self.missing[0]) if self.missing else None,
                "differing": len(self.departures),
                "first_departure": vars(self.first) if self.first else None,
                "max_abs_diff": self.max_abs_diff, "per_message": self.per_message, "wall_s": self.wall_s}


def _difference(a: Any, b: Any) -> float:
    """|a - b| (0 for equal values and for two NaNs; inf for what cannot be subtracted)."""
    if a == b or (isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b)):
        return 0.0
    try:
        d = abs(float(b) - float(a))
    except (TypeError, ValueError):
        return math.inf
    return math.inf if math.isnan(d) else d


def frame_departure(name: str, tick: int, want: dict[str, float], have: dict[str, float],
                    max_abs_diff: dict[str, float], ignore: set[tuple[str, str]] = frozenset(),
                    atol: float = 0.0) -> Departure | None:
    """The first signal of one frame that differs by more than `atol` (None: the frame is the
    same); the largest |difference| per "Message.Signal" goes into max_abs_diff, within atol or
    not. Wall-clock signals are skipped."""
    if want == have:     # the lockstep case, one C-level comparison (two NaNs fall through to the loop)
        return None
    first: Departure | None = None
    for sig, w in want.items():
        if (name, sig) in WALL_CLOCK_SIGNALS or (name, sig) in ignore:
            continue
        h = have.get(sig)
        d = _difference(w, h)
        if d == 0.0:
            continue
        k = f"{name}.{sig}"
        max_abs_diff[k] = max(max_abs_diff.get(k, 0.0), d)
        if first is None and d > atol:
            first = Departure(tick, name, sig, w, h)
    return first


def compare(plan: ReplayPlan, replayed: dict[tuple[str, int], dict[str, float]]) -> ReplayResult:
    """The node's answers against the recorded ones, frame by frame in trace order."""
    res = ReplayResult()
    for key in plan.order:
        name, tick = key
        counts = res.per_message.setdefault(name, [0, 0])
        counts[0] += 1
        got = replayed.get(key)
        if got is None:
            res.missing.append(key)
            continue
        res.compared += 1
        first = frame_departure(name, tick, plan.recorded[key], got, res.max_abs_diff)
        if first is None:
            res.identical += 1
            counts[1] += 1
        else:
            res.departures.append(first)
    return res


def node_ids(codec, node: str) -> list[int]:
    return [m.frame_id for m in codec.db.messages if node in (m.senders or ())]


def wait_for_node(bus: can.BusABC, ids: set[int], timeout_s: float, alive=lambda: True) -> bool:
    """True once any frame of the node is on the bus (its start-up status), within timeout_s;
    False at once when `alive()` says the node's process ended."""
    end = time.monotonic() + timeout_s
    while (left := end - time.monotonic()) > 0 and alive():
        frame = bus.recv(min(left, 0.2))
        if frame is not None and frame.arbitration_id in ids:
            return True
    return False


def replay(plan: ReplayPlan, bus: can.BusABC, codec, *, answer_timeout_s: float = 2.0,
           alive=lambda: True, stopping_frame: can.Message | None = None) -> ReplayResult:
    """Play the plan on `bus` against the node listening there; compare its answers.

    `alive()` False (the node's process ended) stops the replay early; the answers not given
    are then missing. `stopping_frame` is sent at the end when the recording has none."""
    ids = set(node_ids(codec, plan.node))
    got: dict[tuple[str, int], dict[str, float]] = {}
    t0 = time.monotonic()

    def take(frame: can.Message | None) -> None:
        if frame is None or frame.arbitration_id not in ids:
            return
        decoded = codec.decode(frame)
        if decoded is not None:
            name, values = decoded
            got.setdefault((name, int(values["Tick"])), dict(values))

    while (frame := bus.recv(0.0)) is not None:   # start-up chatter: not compared
        pass
    for kind, item in plan.steps:
        if kind == "send":
            bus.send(item)
            continue
        end = time.monotonic() + answer_timeout_s
        while item not in got and time.monotonic() < end:
            take(bus.recv(0.05))
            if item not in got and not alive():
                break
        if item not in got and not alive():
            break
    if not plan.stops and stopping_frame is not None:
        bus.send(stopping_frame)
    end = time.monotonic() + 0.5                     # the node's last answers
    while time.monotonic() < end:
        frame = bus.recv(0.05)
        if frame is None:
            break
        take(frame)
    res = compare(plan, got)
    res.wall_s = time.monotonic() - t0
    return res


def node_command(run_dir: Path, node: str, channel: str, extra: list[str]) -> list[str]:
    """The node's command line from a run's command.json, moved onto `channel` (embedded bus)."""
    key = {"PC104": "firmware_pc104", "ATMEGA": "firmware_atmega", "PLANT": "plant"}[node]
    argv = list(json.loads((run_dir / "command.json").read_text())[key])
    for flag in ("--log", "--summary-dir", "--summary-json", "--interface", "--channel", "--bitrate",
                 "--data-bitrate"):
        while flag in argv:
            i = argv.index(flag)
            del argv[i:i + 2]
    argv = [a for a in argv if a not in ("--fd", "--no-fd")]
    return argv + ["--interface", "hurohil", "--channel", channel, *extra]


def start_node(argv: list[str], log_path: Path) -> subprocess.Popen:
    log = open(log_path, "w")   # noqa: SIM115 - closed with the process by the caller's wait
    return subprocess.Popen(argv, stdout=log, stderr=subprocess.STDOUT)
