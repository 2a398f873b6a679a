"""Faults injected at the plant's CAN interface: frames it does not send, sends garbled, or loses.

Why: a HIL run should show what the firmware does when a sensor board goes quiet or a frame is
garbled on the wire (the PC104's stale-feedback SAFE mode, the codecs' malformed counts), and what
the plant's watchdogs do when commands are lost, in a whole run over the bus and, in lockstep, the
same way every time. A fault names a DBC message and a window of simulated time:

    drop:MESSAGE@T0-T1      the plant does not send MESSAGE (a frame it sends) for ticks in [T0, T1) s
    corrupt:MESSAGE@T0-T1   it sends MESSAGE one byte short: a malformed frame for every receiver
    freeze:MESSAGE@T0-T1    it sends MESSAGE on time with a fresh Tick but the other signals as they
                            were at T0: a sensor board stuck on one reading, which no
                            frame-age check sees (the PC104 spots stuck FSR and IMU readings)
    lose:MESSAGE@T0-T1      it discards MESSAGE (a frame it receives) as if the wire had lost it
    lag:MESSAGE@T0-T1+D     it sends MESSAGE on time with a fresh Tick but the readings of D s
                            earlier: a sensor with D of latency (a filter, a slow ADC, a gateway),
                            for latency-margin experiments (`hurohil sweep --variant=...`)

Ticks are plant ticks (the feedback of tick k and the commands stamped k); T1 is exclusive, so
``drop:EncoderFeedback@2-2.01`` takes the 10 encoder frames of ticks 2000..2009. A lost command
counts as missing in the plant's rate monitor, as a frame that never came would; in lockstep the
plant does not wait for it (it was sent, the fault took it), so the run keeps its pace and its
determinism.
"""
from __future__ import annotations

import math
import re
from collections import deque
from dataclasses import dataclass

import can

KINDS = ("drop", "corrupt", "freeze", "lose", "lag")
RECODED = ("freeze", "lag")   # kinds that re-encode the frame (they need the DBC's codec)
TICK_S = 1e-3       # the plant tick the windows are counted in
_NUM = r"[0-9]*\.?[0-9]+(?:[eE][+-]?[0-9]+)?"
_SPEC = re.compile(rf"^(?P<kind>[a-z]+):(?P<msg>[A-Za-z0-9_]+)@(?P<t0>{_NUM})-(?P<t1>{_NUM})"
                   rf"(?:\+(?P<lag>{_NUM}))?$")
_FORM = ("KIND:MESSAGE@T0-T1 (e.g. drop:EncoderFeedback@2-2.02, times in simulated seconds; "
         "lag:MESSAGE@T0-T1+D adds the latency D s)")


@dataclass(frozen=True)
class Fault:
    kind: str           # one of KINDS
    message: str        # DBC message name
    frame_id: int
    start_tick: int     # first plant tick it acts on
    end_tick: int       # first tick it no longer acts on
    lag_ticks: int = 0  # lag: how many ticks old the readings sent are

    @property
    def spec(self) -> str:
        lag = f"+{self.lag_ticks * TICK_S:g}" if self.kind == "lag" else ""
        return f"{self.kind}:{self.message}@{self.start_tick * TICK_S:g}-{self.end_tick * TICK_S:g}{lag}"


def parse_fault(text: str, sent: dict[str, int], received: dict[str, int]) -> Fault:
    """One fault from its spec; `sent` / `received` map the plant's DBC messages to frame IDs.

    Raises ValueError with one line saying what is wrong and what would do."""
    m = _SPEC.match(text.strip())
    if m is None:
        raise ValueError(f"fault {text!r} is not {_FORM}")
    kind, msg = m["kind"], m["msg"]
    if kind not in KINDS:
        raise ValueError(f"fault {text!r}: unknown kind {kind!r}; choose one of {', '.join(KINDS)}")
    pool, what = (received, "receives") if kind == "lose" else (sent, "sends")
    if msg not in pool:
        raise ValueError(f"fault {text!r}: {kind} needs a message the plant {what}; choose one of "
                         f"{', '.join(sorted(pool))}")
    try:
        t0, t1 = float(m["t0"]), float(m["t1"])
    except ValueError:
        raise ValueError(f"fault {text!r}: the window is not two numbers; write {_FORM}") from None
    if not (math.isfinite(t0) and math.isfinite(t1)) or t0 < 0 or t1 <= t0:
        raise ValueError(f"fault {text!r}: the window needs 0 <= T0 < T1 (simulated seconds)")
    start, end = int(math.ceil(t0 / TICK_S - 1e-9)), int(math.ceil(t1 / TICK_S - 1e-9))
    if end <= start:
        raise ValueError(f"fault {text!r}: the window holds no {TICK_S * 1e3:g} ms tick; make it longer")
    lag = 0
    if (m["lag"] is None) != (kind != "lag"):
        raise ValueError(f"fault {text!r}: " + ("lag needs its latency, e.g. lag:FsrFeedback@2-4+0.005"
                                                if kind == "lag" else f"only lag takes +D, not {kind}"))
    if kind == "lag":
        lag = int(round(float(m["lag"]) / TICK_S))
        if lag < 1:
            raise ValueError(f"fault {text!r}: a latency of at least one {TICK_S * 1e3:g} ms tick, e.g. +0.003")
    return Fault(kind, msg, pool[msg], start, end, lag)


class FaultPlan:
    """The faults of one run, looked up per frame; counts what each one did."""

    def __init__(self, faults: list[Fault], codec=None) -> None:
        self.faults = list(faults)
        self.hits = [0] * len(self.faults)
        self.codec = codec                  # freeze and lag re-encode held values with the fresh Tick
        self._held: dict[int, dict[str, float]] = {}      # fault index -> the values frozen at T0
        self._past: dict[int, deque] = {}                  # lag fault index -> the last lag_ticks + 1 readings
        if codec is None and any(f.kind in RECODED for f in self.faults):
            raise ValueError(f"a {' or '.join(RECODED)} fault needs the codec of the plant's DBC")
        self._out: dict[int, list[int]] = {}
        self._in: dict[int, list[int]] = {}
        for i, f in enumerate(self.faults):
            (self._in if f.kind == "lose" else self._out).setdefault(f.frame_id, []).append(i)

    def _acting(self, idx: list[int] | None, tick: int) -> int | None:
        """The first of the faults `idx` whose window holds `tick` (counted as a hit), else None."""
        for i in idx or ():
            f = self.faults[i]
            if f.start_tick <= tick < f.end_tick:
                self.hits[i] += 1
                return i
        return None

    def outgoing(self, frame: can.Message, tick: int) -> can.Message | None:
        """The frame to send at plant tick `tick`: as it is, None (dropped), garbled or re-encoded."""
        idx = self._out.get(frame.arbitration_id)
        if idx is None:
            return frame
        for j in idx:   # a lag fault remembers the readings before its window too, none after it
            if self.faults[j].kind == "lag" and tick < self.faults[j].end_tick:
                self._remember(j, frame)
        i = self._acting(idx, tick)
        if i is None:
            return frame
        kind = self.faults[i].kind
        if kind == "drop":
            return None
        if kind in RECODED:
            return self._frozen(i, frame) if kind == "freeze" else self._lagged(i, frame)
        data = bytes(frame.data[:-1])           # one byte short: no receiver can decode it
        return can.Message(arbitration_id=frame.arbitration_id, is_extended_id=frame.is_extended_id,
                           is_fd=frame.is_fd, bitrate_switch=frame.bitrate_switch, data=data,
                           dlc=len(data), check=False)

    def _frozen(self, i: int, frame: can.Message) -> can.Message:
        decoded = self.codec.decode(frame)
        if decoded is None:
            return frame
        name, values = decoded
        held = self._held.setdefault(i, dict(values))
        return self.codec.encode(name, {**held, "Tick": values["Tick"]})

    def _remember(self, i: int, frame: can.Message) -> None:
        decoded = self.codec.decode(frame)
        if decoded is not None:
            self._past.setdefault(i, deque(maxlen=self.faults[i].lag_ticks + 1)).append(decoded)

    def _lagged(self, i: int, frame: can.Message) -> can.Message:
        """The oldest reading kept (lag_ticks old once the plant has run that long), stamped now."""
        past = self._past.get(i)
        if not past:
            return frame
        name, values = past[-1]
        return self.codec.encode(name, {**past[0][1], "Tick": values["Tick"]})

    def loses(self, frame_id: int, stamp: int) -> bool:
        """Whether a received frame stamped `stamp` (the tick it answers) is lost to a fault."""
        return self._acting(self._in.get(frame_id), stamp) is not None

    def summary(self) -> list[dict[str, object]]:
        return [{"fault": f.spec, "frames": n, "start_s": f.start_tick * TICK_S, "end_s": f.end_tick * TICK_S}
                for f, n in zip(self.faults, self.hits)]


def fault_plan(specs: list[str] | tuple[str, ...], codec, consumed: tuple[str, ...],
               lockstep: bool) -> FaultPlan | None:
    """The FaultPlan for a run's fault specs (None for none); ValueError names the first bad one.

    `consumed`: the messages the plant takes (the ones a 'lose' fault can name)."""
    if not specs:
        return None
    sent = {m.name: m.frame_id for m in codec.db.messages if "PLANT" in (m.senders or ())}
    received = {n: codec.message(n).frame_id for n in consumed}
    faults = [parse_fault(s, sent, received) for s in specs]
    for f in faults:
        if lockstep and f.message == "SimTick":
            raise ValueError(f"fault {f.spec!r}: SimTick is the lockstep clock, without it the nodes cannot "
                             "answer the tick at all; fault it with --mode realtime, or fault a feedback frame")
    return FaultPlan(faults, codec)
