"""Simulated-time stamps for a lockstep trace: when each frame would have crossed a real CAN bus.

In lockstep the host's timing means nothing, so a recorder stamps frames from a model instead:
each sender releases the frames of tick k at a nominal phase of that tick (the plant at 0, the
controller nodes after a nominal compute time), and one simulated bus sends the released frames
by non-preemptive fixed-priority arbitration (lowest ID first), each taking its worst-case
transmission time (bus.frame_timing). A frame is stamped when it ends (a receiver's timestamp).
A frame still waiting when the next tick's frames are released competes with them, as on a
real bus. Nothing about robots here: which sender releases when is the caller's table.
"""
from __future__ import annotations

import heapq
import math
from typing import Callable

import can


class ArbitrationStamper:
    """Feed frames of tick k with `add(k, msg)`; `flush(upto)` returns stamped frames in time order.

    `release_offset_s(msg)` gives the phase at which msg's sender releases it within its tick;
    `duration_s(msg)` its worst-case time on the wire. Ticks are `tick_s` long.
    """

    def __init__(self, release_offset_s: Callable[[can.Message], float],
                 duration_s: Callable[[can.Message], float], tick_s: float = 1e-3) -> None:
        self._release = release_offset_s
        self._duration = duration_s
        self.tick_s = tick_s
        # frames wait in groups by release time (a tick has a few: one per sender phase), so a
        # frame costs one list append to queue and one push and pop among the released ones.
        # Entries are plain tuples (arbitration_id, seq, msg, duration_s, release_s): they compare
        # in C, and seq is unique, so msg is never compared
        self._groups: dict[float, list[tuple]] = {}   # release_s -> entries
        self._times: list[float] = []                 # heap of the release times in _groups
        self._seq = 0
        self._bus_free_s = 0.0

    def add(self, tick: int, msg: can.Message) -> None:
        self.add_at(tick, msg, self._release(msg), self._duration(msg))

    def add_at(self, tick: int, msg: can.Message, offset_s: float, duration_s: float) -> None:
        """`add` for a caller that knows msg's release offset and duration (say, cached per ID)."""
        rel = tick * self.tick_s + offset_s
        self._seq += 1
        group = self._groups.get(rel)
        if group is None:
            group = self._groups[rel] = []
            heapq.heappush(self._times, rel)
        group.append((msg.arbitration_id, self._seq, msg, duration_s, rel))

    def flush(self, upto_s: float | None = None) -> list[can.Message]:
        """Arbitrate every frame that starts before `upto_s` (all with None); stamp and return them.

        Frames released after `upto_s` stay queued, so call it with the start of the first tick
        whose frames may still be arriving.
        """
        out: list[can.Message] = []
        append = out.append
        times, groups = self._times, self._groups
        push, pop = heapq.heappush, heapq.heappop
        ready: list[tuple] = []   # released frames, by priority (id, seq)
        upto = math.inf if upto_s is None else upto_s
        free = self._bus_free_s   # when the frame on the wire ends
        while times or ready:
            t = free
            if not ready and times[0] > t:
                t = times[0]
            if t >= upto:
                for e in ready:               # released but not started: back to wait for later frames
                    group = groups.get(e[4])
                    if group is None:
                        group = groups[e[4]] = []
                        push(times, e[4])
                    group.append(e)
                break
            while times and times[0] <= t:
                group = groups.pop(pop(times))
                if ready:
                    for e in group:
                        push(ready, e)
                else:
                    ready = group
                    heapq.heapify(ready)
            # send released frames by priority until the next release or upto_s (no new
            # competitor can join before then)
            until = times[0] if times and times[0] < upto else upto
            while True:
                e = pop(ready)
                free = t + e[3]
                e[2].timestamp = free
                append(e[2])
                if not ready or free >= until:
                    break
                t = free
        self._bus_free_s = free
        return out
