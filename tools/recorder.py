"""Trace recorder of `hurohil run`: every frame on the bus into a BLF/ASC file python-can and cantools read.

In lockstep the recorder stamps frames with *simulated* time, so the trace shows the robot's
timing (1 ms frames 1 ms apart) rather than how fast the host ran. Every hsrv frame carries the
tick it belongs to (its Tick signal; a command echoes the feedback tick it answers). The frames of
tick k are stamped by bus.sim_schedule's model of the real bus: the plant releases its frames at
the start of the tick, the PC104 its answers at PC104_PHASE_S, the Atmega at ATMEGA_PHASE_S (a
nominal compute time after their inputs), and CAN arbitration (lowest ID first, worst-case frame
times) orders them. The embedded bus delivers each sender's frames in order but gives no order
across senders (a sender can be preempted between its peers), so frames are held until the
plant is HOLD_TICKS ticks further (checked once per batch of frames read), then written; the
trace is the same from run to run. Frames without a Tick signal belong to the newest tick. In real time frames keep
their bus timestamps (wall clock; on the embedded bus the send time, as on vcan) and are written in
timestamp order by merging the senders' streams (see _write_realtime).
"""
from __future__ import annotations

import heapq
import logging
import operator
import struct
import threading
import time
from collections import Counter, deque
from pathlib import Path

import can
from can.util import channel2int

from bus.codec import Codec
from bus.frame_timing import frame_time_s
from bus.sim_schedule import ArbitrationStamper
from tools.trace_writers import open_writer

log = logging.getLogger(__name__)
_TICK = struct.Struct("<I")
_stamp_of = operator.attrgetter("timestamp")

PC104_PHASE_S = 520e-6    # after the plant's largest per-tick burst (feedback + status, 509 us)
ATMEGA_PHASE_S = 620e-6   # after the UpperBodyTarget it answers
SENDER_PHASE_S = {"PLANT": 0.0, "PC104": PC104_PHASE_S, "ATMEGA": ATMEGA_PHASE_S}
HOLD_TICKS = 50           # frames are written once the plant is this many ticks further
MAX_AHEAD_TICKS = 1000    # a Tick further ahead of the plant's than this is garbage: use the plant's
BATCH_S = 0.005           # drain the queue, then let frames pile up this long (see _loop)
REALTIME_STALE_S = 0.5   # real time: a sender this far behind the newest frame holds no one back
MAX_BATCH = 128           # frames read before they are handled (the rest stay queued meanwhile)


class TraceRecorder:
    """A thread that drains one bus connection into a log file and follows the plant's tick."""

    def __init__(self, bus: can.BusABC, path: str | Path, *, lockstep: bool, codec: Codec | None = None,
                 bitrate: int = 1_000_000, data_bitrate: int = 5_000_000,
                 batch_s: float | None = None) -> None:
        self.bus = bus
        self.path = Path(path)
        self.lockstep = lockstep
        self.codec = codec or Codec()
        self.bitrate = bitrate
        self.data_bitrate = data_bitrate
        self.batch_s = BATCH_S if batch_s is None else float(batch_s)
        # real time: per sender (DBC node), frames read and not yet written, and the newest stamp
        self._rt_queues: dict[str, deque[can.Message]] = {}
        self._rt_newest: dict[str, float] = {}
        self._sender_of = {m.frame_id: (m.senders or ["?"])[0] for m in self.codec.db.messages}
        self.writer = open_writer(self.path)
        self._write_many = getattr(self.writer, "write_many", None) or self._write_each
        self.frames = 0
        self.by_id: Counter[int] = Counter()
        self.tick = -1               # newest SimTick seen
        self.tick_mode = -1
        self.first_tick_wall: float | None = None
        self.last_tick_wall: float | None = None
        self._tick_id = self.codec.message("SimTick").frame_id
        # IDs whose first 32 bits are the Tick signal (hsrv.dbc: all of them)
        self._tick_ids = {m.frame_id for m in self.codec.db.messages
                          if any(sg.name == "Tick" and sg.start == 0 and sg.length == 32
                                 and sg.byte_order == "little_endian" for sg in m.signals)}
        self._phase = {m.frame_id: SENDER_PHASE_S.get((m.senders or [""])[0], 0.0) for m in self.codec.db.messages}
        self._stamper = ArbitrationStamper(lambda msg: self._phase.get(msg.arbitration_id, 0.0), self._duration)
        # per kind of frame (id, extended, payload length, fd, brs): (is SimTick, Tick readable,
        # release offset s, duration s), so a frame costs one dict look-up (see on_frames)
        self._kinds: dict[tuple, tuple[bool, bool, float, float]] = {}
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, name="trace-recorder", daemon=True)
        self._frame_time: dict[tuple[int, bool, bool, bool], float] = {}
        self._channels: dict = {}
        self.cpu_s = 0.0             # CPU time of the recorder thread (reading, stamping, writing)

    def start(self) -> "TraceRecorder":
        self._thread.start()
        return self

    def _duration(self, msg: can.Message) -> float:
        key = (len(msg.data), msg.is_fd, msg.bitrate_switch, msg.is_extended_id)
        d = self._frame_time.get(key)
        if d is None:
            d = frame_time_s(len(msg.data), fd=msg.is_fd, brs=msg.bitrate_switch, extended=msg.is_extended_id,
                             bitrate=self.bitrate, data_bitrate=self.data_bitrate if msg.is_fd else None)
            self._frame_time[key] = d
        return d

    def _loop(self) -> None:
        """Drain the bus. In lockstep the stamps come from the model, not from when a frame was
        read, so the thread reads in batches: everything queued, then a `batch_s` nap (the bus
        queues thousands of frames per receiver). One wake-up per batch instead of one per frame
        leaves the CPU to the plant and the firmware on a 2-core machine, and frames are stamped
        and written a chunk at a time (on_frames). The nap: 5 ms cost 10 % less CPU than 2 ms
        (benchmarks/recorder_speed.py bus mode, 3x real time: 73 -> 66 us per tick) and queues
        ~80 frames at 3x real time, far below what a sender's pair holds (~2700 frames). A chunk
        is at most MAX_BATCH frames, read again between chunks: a starved thread (this one is
        SCHED_OTHER, the nodes SCHED_FIFO) that read its whole backlog before handling any of it
        left the senders' queues filling at the full frame rate meanwhile, and in loaded runs
        they overflowed (frames dropped); handled as read, a queue only grows by the difference
        of the two rates. From tick 1 on (see below). Real time the same: the stamps are the
        bus's (the send time on the embedded bus), so reading late does not move them; read frame
        by frame (until 2026-12-14, with receive stamps) the thread woke ~6 times a tick and took
        128-144 us of CPU a tick from the cores the real-time nodes need, batched 66-72 us."""
        recv = self.bus.recv
        cpu0 = time.thread_time()
        try:
            while not self._stop.is_set():
                msg = recv(timeout=0.05)
                if msg is None:
                    continue
                # not before tick 1: until then INIT announcements (Tick 0, any sender) and the first
                # SimTick race, and a batch read round-robin across senders would slot an INIT frame
                # sent before SimTick(0) into tick 0 (a "repeated" status in the trace check)
                if self.batch_s > 0 and self.tick >= 1:
                    batch = [msg]
                    while True:
                        append = batch.append
                        while len(batch) < MAX_BATCH and (msg := recv(timeout=0)) is not None:
                            append(msg)
                        self.on_frames(batch)
                        if len(batch) < MAX_BATCH:
                            break
                        batch = []
                    self._stop.wait(self.batch_s)
                else:
                    self.on_frames((msg,))
        finally:
            self.cpu_s = time.thread_time() - cpu0

    def _channel(self, channel):  # type: ignore[no-untyped-def]
        """The frame's channel as the trace writers take it: python-can's BLF/ASC writers turn a
        channel name into the number its trailing digits spell (channel2int), and BLF packs it as
        an unsigned short, so a run channel such as 'run-123-a123456' crashed the writer (about 1
        run in 20: random hex). Names whose number does not fit become None (the writer's default)."""
        c = self._channels.get(channel, self)
        if c is self:
            n = channel2int(channel) if channel is not None else None
            c = channel if n is not None and 0 <= n <= 65535 else None
            self._channels[channel] = c
        return c

    def on_frame(self, msg: can.Message) -> None:
        self.on_frames((msg,))

    def _kind(self, key: tuple) -> tuple[bool, bool, float, float]:
        """(is SimTick, Tick readable, release offset s, duration s) of frames like key's."""
        aid, ext, n, fd, brs = key
        d = frame_time_s(n, fd=fd, brs=brs, extended=ext, bitrate=self.bitrate,
                         data_bitrate=self.data_bitrate if fd else None)
        kind = (aid == self._tick_id and not ext and n >= 5, aid in self._tick_ids and not ext and n >= 4,
                self._phase.get(aid, 0.0), d)
        self._kinds[key] = kind
        return kind

    def on_frames(self, msgs: "list[can.Message] | tuple[can.Message, ...]") -> None:
        """Count and stamp frames in the order they were received; then write those HOLD_TICKS
        older than the newest SimTick.

        Per frame a dict look-up of its kind replaces the ID tests and the release/duration
        calls; the flush (arbitration and writing) runs once per call, not once per new tick: the
        same trace whenever every frame arrives within HOLD_TICKS ticks (the model's output does
        not depend on where it is cut, only on which frames it has)."""
        self.frames += len(msgs)
        by_id = self.by_id
        kinds = self._kinds
        add = self._stamper.add_at
        channels = self._channels
        chan_in = chan_out = self     # last channel seen and its trace name (a bus has one)
        tick_of = _TICK.unpack_from   # Tick: the first 32 bits, little-endian (hsrv.dbc)
        lockstep = self.lockstep
        tick = self.tick
        direct = not lockstep or tick < 0   # real time, or before time starts (INIT announcements)
        flush_to = None
        for msg in msgs:
            ch = msg.channel
            if ch is not chan_in:
                chan_in = ch
                chan_out = channels[ch] if ch in channels else self._channel(ch)
            msg.channel = chan_out
            aid = msg.arbitration_id
            by_id[aid] += 1
            data = msg.data
            key = (aid, msg.is_extended_id, len(data), msg.is_fd, msg.bitrate_switch)
            kind = kinds.get(key) or self._kind(key)
            if kind[0]:       # SimTick
                k = tick_of(data)[0]
                self.tick_mode = data[4] & 0x3
                if k > tick:
                    self.tick = tick = k
                    direct = not lockstep
                    now = time.monotonic()
                    if self.first_tick_wall is None:
                        self.first_tick_wall = now
                    self.last_tick_wall = now
                    if not direct:
                        add(k, msg, kind[2], kind[3])
                        flush_to = tick
                        continue
            if direct:
                if lockstep:
                    msg.timestamp = 0.0
                    self._write_many((msg,))
                else:
                    sender = self._sender_of.get(aid, "?")
                    q = self._rt_queues.get(sender)
                    if q is None:
                        q = self._rt_queues[sender] = deque()
                    q.append(msg)
                    self._rt_newest[sender] = msg.timestamp
            elif kind[1]:
                k = tick_of(data)[0]
                add(k if k <= tick + MAX_AHEAD_TICKS else tick + MAX_AHEAD_TICKS, msg, kind[2], kind[3])
            else:
                add(tick, msg, kind[2], kind[3])
        if flush_to is not None:
            self._flush(upto_s=(flush_to - HOLD_TICKS) * 1e-3)
        if self._rt_newest:
            self._write_realtime(final=False)

    def _write_realtime(self, final: bool) -> None:
        """Write the real-time frames every sender has moved past, merged in timestamp order.

        Each sender's frames arrive in their own order, but the streams of different senders reach
        the reader with no common order: when this thread falls behind, the plant's backlog (5
        frames a tick) is longer than the PC104's (1-2), so reading round-robin brings current
        PC104 frames while the plant's of 30 ms ago are still queued (seen: a trace 12 ms out of
        order with a 20 ms hold). So a frame is written once every live sender has sent a newer
        one: the oldest of the senders' newest stamps is the watermark. A sender whose newest is
        REALTIME_STALE_S behind the newest frame of all (gone, or silent) is not waited for."""
        if final:
            mark = float("inf")
        else:
            newest = self._rt_newest.values()
            live = max(newest) - REALTIME_STALE_S
            mark = min(t for t in newest if t >= live)
        runs = []
        for q in self._rt_queues.values():
            n = 0
            for msg in q:
                if msg.timestamp > mark:
                    break
                n += 1
            if n:
                runs.append([q.popleft() for _ in range(n)])
        if len(runs) == 1:
            self._write_many(runs[0])
        elif runs:
            self._write_many(list(heapq.merge(*runs, key=_stamp_of)))

    def _write_each(self, msgs: "list[can.Message] | tuple[can.Message, ...]") -> None:
        for msg in msgs:
            self.writer.on_message_received(msg)

    def _flush(self, upto_s: float | None = None) -> None:
        """Write the frames the simulated bus sent before `upto_s` (all with None)."""
        out = self._stamper.flush(upto_s)
        if out:
            self._write_many(out)

    def stop(self) -> None:
        """Drain what is still queued, then close the file (idempotent)."""
        if self._stop.is_set():
            return
        self._stop.set()
        self._thread.join(timeout=5)
        while (msg := self.bus.recv(timeout=0.05)) is not None:
            self.on_frame(msg)
        self._flush()
        if self._rt_newest:
            self._write_realtime(final=True)
        self.writer.stop()
