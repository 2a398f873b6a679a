"""The trace recorder in real time: it reads in batches, yet every frame keeps its send time and
the trace comes out in timestamp order (the senders' streams merged), with nothing lost."""
from __future__ import annotations

import threading
import time

import can

from tools.recorder import BATCH_S, TraceRecorder


def _sender(cfg: dict, arb_id: int, n: int, sent: list, start: threading.Event) -> None:
    with can.Bus(**cfg) as bus:
        deadline = time.monotonic() + 5
        while len(bus.peers()) < 2 and time.monotonic() < deadline:   # the recorder and the other sender
            time.sleep(0.01)
        bus.send(can.Message(arbitration_id=arb_id, data=(0xFFFFFFFF).to_bytes(4, "little"), is_extended_id=False))
        start.wait(5)      # a first frame from each sender before the run: the recorder knows both
        for i in range(n):
            t0 = time.time()
            bus.send(can.Message(arbitration_id=arb_id, data=i.to_bytes(4, "little"), is_extended_id=False))
            sent.append((arb_id, i, t0, time.time()))
            if i % 50 == 49:
                time.sleep(0.003)


def test_realtime_trace_is_batched_in_send_time_order(tmp_path, channel):
    cfg = {"interface": "hurohil", "channel": channel}
    path = tmp_path / "rt.blf"
    with can.Bus(**cfg) as rbus:
        rec = TraceRecorder(rbus, path, lockstep=False).start()
        assert rec.batch_s == BATCH_S > 0
        sent: list = []
        start = threading.Event()
        threads = [threading.Thread(target=_sender, args=(cfg, aid, 1000, sent, start)) for aid in (0x300, 0x301)]
        for t in threads:
            t.start()
        time.sleep(0.3)
        start.set()
        for t in threads:
            t.join(10)
        time.sleep(0.1)
        rec.stop()
    frames = [f for f in can.BLFReader(str(path)) if f.data[:4] != b"\xff\xff\xff\xff"]
    assert len(frames) == rec.frames - 2 == 2000
    stamps = [f.timestamp for f in frames]
    assert stamps == sorted(stamps)
    window = {(aid, i): (lo, hi) for aid, i, lo, hi in sent}
    for f in frames:     # the send time, not when the batching recorder got to the frame
        lo, hi = window[(f.arbitration_id, int.from_bytes(f.data[:4], "little"))]
        assert lo - 1e-6 <= f.timestamp <= hi + 1e-6
    for aid in (0x300, 0x301):   # each sender's frames in its order, none repeated
        seq = [int.from_bytes(f.data[:4], "little") for f in frames if f.arbitration_id == aid]
        assert seq == list(range(1000))
