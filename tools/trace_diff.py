"""`hurohil trace diff A B`: two recordings compared frame for frame, signal by signal.

Why: a lockstep run is deterministic, so two recordings of one run (over another interface, at
another host speed, after a change that should not touch the bus) must hold the same frames: the
same messages, Ticks and signal values, and in lockstep the same simulated time stamps. That is
the DESIGN's lockstep acceptance (ArduPilot's: change the speed-up, get the same flight), checked
on the traces alone, with no node running; `trace replay` is the same question asked of one live
node.

Matching: frames pair up by (message, Tick, n-th frame with that Tick), not by position, since two
transports may interleave the senders of one tick differently. Messages without a Tick signal pair
up by their n-th occurrence. Frames the DBC does not decode (unknown IDs, garbled payloads) are
compared as (ID, payload) counts. Not compared: frames before the first SimTick (start-up chatter,
as many as the host's wall clock made), the wall-clock signals of trace_replay.WALL_CLOCK_SIGNALS,
and what --ignore names. Time stamps only with `stamps=True` (to 1 us, BLF's resolution).
Memory and time: A is held decoded (about 1 kB a frame), B is streamed against it; two 44 000-frame
traces (an 8 s run) take 2.2 s and 91 MB here.
"""
from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field
from typing import Any, Iterable

import can

from tools.trace_replay import Departure, frame_departure

STAMP_TOLERANCE_S = 1e-6      # BLF stores 1 us (lockstep stamps are whole sim ms)
KEEP_DEPARTURES = 20          # first departures kept for the report (all are counted)

Key = tuple[str, int, int]    # (message, Tick or -1, n-th frame with that message and Tick)


@dataclass
class _Side:
    """One recording, decoded: what the other is compared with."""
    frames: dict[Key, tuple[float, dict[str, float]]] = field(default_factory=dict)
    raw: Counter = field(default_factory=Counter)       # (ID, payload) of frames the DBC does not decode
    seen: Counter = field(default_factory=Counter)      # (message, Tick) -> frames so far
    total: int = 0

    def key(self, name: str, values: dict[str, float]) -> Key:
        tick = int(values["Tick"]) if "Tick" in values else -1
        n = self.seen[(name, tick)]
        self.seen[(name, tick)] = n + 1
        return name, tick, n


@dataclass
class DiffResult:
    compared: int = 0
    identical: int = 0
    only_a: list[Key] = field(default_factory=list)
    only_b: list[Key] = field(default_factory=list)
    raw_only_a: int = 0                                 # undecodable frames only in A (by ID, payload)
    raw_only_b: int = 0
    differing: int = 0
    departures: list[Departure] = field(default_factory=list)   # the first KEEP_DEPARTURES, B's order
    max_abs_diff: dict[str, float] = field(default_factory=dict)
    per_message: dict[str, list[int]] = field(default_factory=dict)   # name -> [compared, identical]
    frames_a: int = 0
    frames_b: int = 0

    @property
    def same(self) -> bool:
        return not (self.differing or self.only_a or self.only_b or self.raw_only_a or self.raw_only_b)

    def as_dict(self) -> dict[str, Any]:
        return {"same": self.same, "frames_a": self.frames_a, "frames_b": self.frames_b,
                "compared": self.compared, "identical": self.identical, "differing": self.differing,
                "only_a": len(self.only_a), "only_b": len(self.only_b),
                "first_only_a": list(self.only_a[0]) if self.only_a else None,
                "first_only_b": list(self.only_b[0]) if self.only_b else None,
                "undecoded_only_a": self.raw_only_a, "undecoded_only_b": self.raw_only_b,
                "first_departure": vars(self.departures[0]) if self.departures else None,
                "max_abs_diff": self.max_abs_diff, "per_message": self.per_message}


def _decoded(frames: Iterable[can.Message], codec, side: _Side):
    """(key, stamp, values) of each frame the codec decodes; the rest counted into side.raw."""
    for frame in frames:
        side.total += 1
        got = codec.decode(frame)
        if got is None:
            side.raw[(frame.arbitration_id, bytes(frame.data))] += 1
            continue
        name, values = got
        yield side.key(name, values), float(frame.timestamp), values


def diff(frames_a: Iterable[can.Message], frames_b: Iterable[can.Message], codec, *,
         ignore: Iterable[str] = (), stamps: bool = False, atol: float = 0.0,
         ticks: tuple[int | None, int | None] = (None, None)) -> DiffResult:
    """Compare two recordings (each from its first SimTick on: the caller's start_at).

    `ignore` holds message names ("PlantStatus") or signals ("Pc104Status.LoopTimeP99"); `atol`
    is the largest |difference| of a signal's physical value still counted the same (0: equal);
    `ticks` = (first, end): only frames whose Tick is in [first, end) (None: open), e.g. the
    common part of two runs of different lengths. Frames without a Tick are always compared."""
    ignore = set(ignore)
    skip_msgs = {i for i in ignore if "." not in i}
    skip_sigs = {tuple(i.split(".", 1)) for i in ignore if "." in i}
    lo, hi = ticks

    def wanted(name: str, tick: int) -> bool:
        return name not in skip_msgs and (tick < 0 or ((lo is None or tick >= lo) and (hi is None or tick < hi)))

    a, b = _Side(), _Side()
    for key, stamp, values in _decoded(frames_a, codec, a):
        if wanted(key[0], key[1]):
            a.frames[key] = (stamp, values)
    res = DiffResult()
    for key, stamp, values in _decoded(frames_b, codec, b):
        name, tick, _n = key
        if not wanted(name, tick):
            continue
        theirs = a.frames.pop(key, None)
        if theirs is None:
            res.only_b.append(key)
            continue
        counts = res.per_message.setdefault(name, [0, 0])
        counts[0] += 1
        res.compared += 1
        dep = frame_departure(name, tick, theirs[1], values, res.max_abs_diff, skip_sigs, atol)
        if dep is None and stamps and abs(stamp - theirs[0]) > STAMP_TOLERANCE_S:
            dep = Departure(tick, name, "(timestamp)", theirs[0], stamp)
            k = f"{name}.(timestamp)"
            res.max_abs_diff[k] = max(res.max_abs_diff.get(k, 0.0), abs(stamp - theirs[0]))
        if dep is None:
            res.identical += 1
            counts[1] += 1
            continue
        res.differing += 1
        if len(res.departures) < KEEP_DEPARTURES:
            res.departures.append(dep)
    res.only_a = list(a.frames)
    res.raw_only_a = sum((a.raw - b.raw).values())
    res.raw_only_b = sum((b.raw - a.raw).values())
    res.frames_a, res.frames_b = a.total, b.total
    return res
