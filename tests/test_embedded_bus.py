"""The embedded bus across real processes: delivery both ways, FD frames intact, filters, echo rules,
killed peers, full receivers, python-can's own tools, and the same delivery check over vcan."""
from __future__ import annotations

import logging
import multiprocessing as mp
import os
import select
import signal
import socket
import stat
import subprocess
import sys
import time
from concurrent.futures import Future, ThreadPoolExecutor
from types import SimpleNamespace

import can
import pytest

from bus.embedded import EmbeddedBus, EmbeddedBusError, _compile_filters, _entries_match, _exact_sets, runtime_dir

CTX = mp.get_context("spawn")
FD_LENGTHS = (0, 1, 2, 3, 4, 5, 6, 7, 8, 12, 16, 20, 24, 32, 48, 64)


# ---------------------------------------------------------------- peer processes
def _peer_main(config: dict, cmds, out) -> None:
    """A bus in its own process, driven by commands: send frames, receive n frames, report stats."""
    bus = can.Bus(**config)
    out.put(("ready", os.getpid()))
    try:
        while True:
            cmd = cmds.get()
            if cmd[0] == "send":
                for msg in cmd[1]:
                    bus.send(msg)
                out.put(("sent", len(cmd[1])))
            elif cmd[0] == "recv":
                n, timeout = cmd[1], cmd[2]
                got, deadline = [], time.monotonic() + timeout
                while len(got) < n and time.monotonic() < deadline:
                    msg = bus.recv(timeout=max(0.0, deadline - time.monotonic()))
                    if msg is not None:
                        got.append(msg)
                out.put(("got", got))
            elif cmd[0] == "peers":
                deadline = time.monotonic() + 5
                while len(bus.peers()) < cmd[1] and time.monotonic() < deadline:
                    time.sleep(0.005)
                out.put(("peers", len(bus.peers())))
            elif cmd[0] == "filters":
                bus.set_filters(cmd[1])
                out.put(("filters", None))  # returned: the board is updated
            elif cmd[0] == "exit":
                break
    finally:
        bus.shutdown()
        out.put(("closed", None))


class Peer:
    """Handle on a bus living in a spawned process."""

    def __init__(self, config: dict) -> None:
        self.cmds, self.out = CTX.Queue(), CTX.Queue()
        self.proc = CTX.Process(target=_peer_main, args=(config, self.cmds, self.out), daemon=True)
        self.proc.start()
        kind, self.pid = self.out.get(timeout=30)
        assert kind == "ready"

    def _ask(self, *cmd, timeout: float = 30):
        self.cmds.put(cmd)
        return self.out.get(timeout=timeout)[1]

    def send(self, msgs: list[can.Message]) -> int:
        return self._ask("send", msgs)

    def recv(self, n: int, timeout: float = 5.0) -> list[can.Message]:
        return self._ask("recv", n, timeout, timeout=timeout + 30)

    def start_recv(self, n: int, timeout: float = 5.0) -> None:
        """Start receiving n frames in the child (collect them with :meth:`result`)."""
        self.cmds.put(("recv", n, timeout))
        self._recv_timeout = timeout + 30

    def result(self) -> list[can.Message]:
        return self.out.get(timeout=self._recv_timeout)[1]

    def wait_peers(self, n: int) -> int:
        return self._ask("peers", n)

    def set_filters(self, filters) -> None:
        self._ask("filters", filters)

    def close(self) -> None:
        if self.proc.is_alive():
            self.cmds.put(("exit",))
            self.proc.join(10)
        if self.proc.is_alive():
            self.proc.kill()
            self.proc.join(5)


def wait_peers(bus: EmbeddedBus, n: int, timeout: float = 5.0) -> None:
    deadline = time.monotonic() + timeout
    while len(bus.peers()) < n:
        assert time.monotonic() < deadline, f"only {len(bus.peers())} of {n} peers appeared"
        time.sleep(0.005)


def recv_n(bus: can.BusABC, n: int, timeout: float = 5.0) -> list[can.Message]:
    got, deadline = [], time.monotonic() + timeout
    while len(got) < n and time.monotonic() < deadline:
        msg = bus.recv(timeout=max(0.0, deadline - time.monotonic()))
        if msg is not None:
            got.append(msg)
    return got


def recv_n_in_thread(bus: can.BusABC, n: int, timeout: float = 5.0) -> Future:
    """Receive in a thread so the parent reads while a child sends (a full queue drops frames)."""
    pool = ThreadPoolExecutor(1)
    fut = pool.submit(recv_n, bus, n, timeout)
    pool.shutdown(wait=False)
    return fut


def same_frame(a: can.Message, b: can.Message) -> bool:
    return (a.arbitration_id, a.is_extended_id, a.is_remote_frame, a.is_error_frame, a.is_fd,
            a.bitrate_switch, a.error_state_indicator, a.dlc, bytes(a.data)) == \
           (b.arbitration_id, b.is_extended_id, b.is_remote_frame, b.is_error_frame, b.is_fd,
            b.bitrate_switch, b.error_state_indicator, b.dlc, bytes(b.data))


def numbered(base_id: int, n: int, size: int = 8) -> list[can.Message]:
    return [can.Message(arbitration_id=base_id + i % 16, is_extended_id=False, is_fd=size > 8,
                        data=i.to_bytes(4, "little") + bytes(size - 4)) for i in range(n)]


@pytest.fixture
def cfg(channel: str) -> dict:
    return {"interface": "hurohil", "channel": channel}


@pytest.fixture
def peers():
    started: list[Peer] = []

    def start(config: dict) -> Peer:
        p = Peer(config)
        started.append(p)
        return p

    yield start
    for p in started:
        p.close()


def check_delivery_both_ways(config: dict, peers, wait=None) -> None:
    """Parent <-> child process, 200 frames each way, in order and intact."""
    with can.Bus(**config) as bus:
        child = peers(config)
        if wait:
            wait(bus, child)
        out = numbered(0x100, 200, 8)
        child.start_recv(200)
        for m in out:
            bus.send(m)
        got = child.result()
        assert len(got) == 200
        assert all(same_frame(a, b) for a, b in zip(out, got))
        assert all(m.is_rx for m in got)
        back = numbered(0x200, 200, 8)
        fut = recv_n_in_thread(bus, 200)
        assert child.send(back) == 200
        got = fut.result()
        assert [bytes(m.data) for m in got] == [bytes(m.data) for m in back]
        assert bus.recv(timeout=0.05) is None  # nothing extra, no echo of our own frames


def _wait_embedded(bus: EmbeddedBus, child: Peer) -> None:
    wait_peers(bus, 1)
    child.wait_peers(1)


# ---------------------------------------------------------------- delivery
def test_two_processes_deliver_both_ways(cfg, peers):
    check_delivery_both_ways(cfg, peers, _wait_embedded)


def test_three_processes_each_frame_reaches_every_other_bus(cfg, peers):
    with can.Bus(**cfg) as bus:
        b, c = peers(cfg), peers(cfg)
        wait_peers(bus, 2)
        assert b.wait_peers(2) == 2 and c.wait_peers(2) == 2
        from_a = numbered(0x10, 50)
        b.start_recv(50)
        c.start_recv(50)
        for m in from_a:
            bus.send(m)
        for p in (b, c):
            assert [bytes(m.data) for m in p.result()] == [bytes(m.data) for m in from_a]
        from_b = numbered(0x20, 8)  # fits the receivers' kernel queues: no one needs to be reading
        b.send(from_b)
        assert [bytes(m.data) for m in recv_n(bus, 8)] == [bytes(m.data) for m in from_b]
        assert [m.arbitration_id for m in c.recv(8)] == [m.arbitration_id for m in from_b]
        assert bus.stats["dropped"] == 0
        assert b.recv(1, timeout=0.1) == []  # the sender does not hear itself
        assert bus.recv(timeout=0.05) is None


def test_two_senders_at_once_every_frame_arrives_in_each_senders_order(cfg, peers):
    with can.Bus(**cfg) as bus:
        b, c = peers(cfg), peers(cfg)
        wait_peers(bus, 2)
        b.wait_peers(2)
        c.wait_peers(2)
        n = 3000
        fut = recv_n_in_thread(bus, 2 * n, timeout=20)
        b.cmds.put(("send", [can.Message(arbitration_id=0x100, data=i.to_bytes(4, "little")) for i in range(n)]))
        c.cmds.put(("send", [can.Message(arbitration_id=0x200, data=i.to_bytes(4, "little")) for i in range(n)]))
        assert b.out.get(timeout=30) == ("sent", n) and c.out.get(timeout=30) == ("sent", n)
        got = fut.result()
    for sender_id in (0x100, 0x200):
        seq = [int.from_bytes(m.data, "little") for m in got if m.arbitration_id == sender_id]
        assert seq == list(range(n))


def test_fd_frames_of_every_dlc_extended_remote_and_error_frames_intact(cfg, peers):
    frames = []
    for i, n in enumerate(FD_LENGTHS):
        frames.append(can.Message(arbitration_id=0x1ABCDE00 + n, is_extended_id=True, is_fd=True,
                                  bitrate_switch=bool(i % 2), error_state_indicator=bool(i % 3 == 0),
                                  data=bytes((n * 7 + k) & 0xFF for k in range(n))))
        frames.append(can.Message(arbitration_id=0x7FF - n, is_extended_id=False, is_fd=True,
                                  bitrate_switch=True, error_state_indicator=True, data=bytes([0xA5]) * n))
    frames.append(can.Message(arbitration_id=0x123, is_extended_id=False, is_remote_frame=True, dlc=5))
    frames.append(can.Message(arbitration_id=0x1FFFFFFF, is_extended_id=True, is_remote_frame=True, dlc=8))
    frames.append(can.Message(arbitration_id=0x20000004, is_error_frame=True, data=bytes(8)))
    frames.append(can.Message(arbitration_id=0x55, is_extended_id=False, data=b"\x01\x02\x03"))
    with can.Bus(**cfg) as bus:
        child = peers(cfg)
        _wait_embedded(bus, child)
        fut = recv_n_in_thread(bus, len(frames))
        child.send(frames)
        got = fut.result()
    assert len(got) == len(frames)
    for sent, recd in zip(frames, got):
        assert same_frame(sent, recd), (sent, recd)
        assert recd.channel == cfg["channel"]


def test_reply_to_a_newcomers_first_frame_always_reaches_it(cfg):
    """Request/response at start-up (lockstep tick 0): a bus that heard a newcomer can answer it,
    even when its own periodic peer re-scan is not due yet."""
    with can.Bus(**cfg) as old:
        for _ in range(20):
            old.send(can.Message(arbitration_id=0x1, data=b"tick"))  # old's re-scan just ran
            with can.Bus(**cfg) as newcomer:
                newcomer.send(can.Message(arbitration_id=0x2, data=b"hello"))
                heard = old.recv(timeout=2)
                assert heard is not None and heard.arbitration_id == 0x2
                old.send(can.Message(arbitration_id=0x3, data=b"reply"))
                reply = newcomer.recv(timeout=1)
                assert reply is not None and reply.arbitration_id == 0x3


def test_timestamps_are_the_wall_clock_send_time(cfg):
    """As on vcan (stamped in the sender's write): a frame read late keeps the time it was sent."""
    with can.Bus(**cfg, receive_own_messages=True) as a, can.Bus(**cfg) as b:
        wait_peers(a, 1)
        before = time.time()
        a.send(can.Message(arbitration_id=1, data=b"x"))
        sent = time.time()
        time.sleep(0.2)
        msg, own = b.recv(timeout=2), a.recv(timeout=2)
    assert msg is not None and before <= msg.timestamp <= sent
    assert own is not None and not own.is_rx and own.timestamp == msg.timestamp


def test_filters_at_open_and_at_run_time(cfg, peers):
    filt = [{"can_id": 0x100, "can_mask": 0x7F0, "extended": False},
            {"can_id": 0x18FF0000, "can_mask": 0x1FFF0000, "extended": True}]
    frames = [can.Message(arbitration_id=i, is_extended_id=False, data=b"s") for i in (0x0FF, 0x100, 0x10F, 0x110)]
    frames += [can.Message(arbitration_id=i, is_extended_id=True, data=b"e") for i in (0x100, 0x18FF1234, 0x18FE0000)]
    with can.Bus(can_filters=filt, **cfg) as bus:
        child = peers(cfg)
        _wait_embedded(bus, child)
        child.send(frames)
        got = recv_n(bus, 3, timeout=2)
        assert [(m.arbitration_id, m.is_extended_id) for m in got] == [(0x100, False), (0x10F, False),
                                                                       (0x18FF1234, True)]
        assert bus.recv(timeout=0.1) is None
        bus.set_filters([{"can_id": 0x0FF, "can_mask": 0x7FF}])
        child.send(frames)
        got = recv_n(bus, 1, timeout=2)
        assert [(m.arbitration_id, m.is_extended_id) for m in got] == [(0x0FF, False)]
        assert bus.recv(timeout=0.1) is None


# ------------------------------------------------ filters published to the senders
def _random_filters(rng) -> list[dict]:
    """python-can filter lists as users write them, with the odd cases python-can allows."""
    out = []
    for _ in range(rng.randrange(1, 5)):
        ext = rng.random() < 0.5
        top = 0x1FFFFFFF if ext else 0x7FF
        f = {"can_id": rng.choice([rng.randrange(top + 1), rng.randrange(1 << 33), -rng.randrange(1, 99)]),
             "can_mask": rng.choice([top, 0x7F0, 0, rng.randrange(top + 1), rng.randrange(1 << 34), -1])}
        k = rng.random()
        if k < 0.4:
            f["extended"] = ext
        elif k < 0.5:
            f["extended"] = rng.choice([None, 0, 1])  # python-can compares with !=: keep its answer
        out.append(f)
    return out


def _random_frame(rng) -> can.Message:
    ext = rng.random() < 0.5
    arb = rng.randrange(0x20000000 if ext else 0x800)
    if rng.random() < 0.3:
        arb = rng.choice([0, 0x7FF, 0x100, 0x1FFFFFFF if ext else 0x7F0])
    return can.Message(arbitration_id=arb, is_extended_id=ext, data=b"f")


def test_filters_published_to_senders_match_python_can_exactly(cfg):
    """The sender's check of a peer's filters == python-can's own BusABC._matches_filters."""
    import random
    rng = random.Random(1234)
    with can.Bus(**cfg) as ref:
        mismatches = checked = 0
        for _ in range(400):
            filters = rng.choice([None, []]) if rng.random() < 0.05 else _random_filters(rng)
            ref.set_filters(filters)
            entries = _compile_filters(filters)
            for _ in range(50):
                msg = _random_frame(rng)
                mine = entries is None or _entries_match(entries, msg.arbitration_id, msg.is_extended_id)
                checked += 1
                mismatches += mine != ref._matches_filters(msg)
    assert checked == 20000 and mismatches == 0


def _id_list_filters(rng) -> list[dict]:
    """Acceptance-filter lists: exact IDs, one mask per kind (what the receive fast path takes)."""
    ext = rng.random() < 0.3
    top = 0x1FFFFFFF if ext else 0x7FF
    return [{"can_id": rng.randrange(top + 1), "can_mask": top, "extended": ext} for _ in range(rng.randrange(1, 12))]


def test_receive_side_set_lookup_answers_as_python_can(cfg):
    """recv()'s one-lookup check (_exact_sets) == BusABC._matches_filters, where it applies."""
    import random
    rng = random.Random(4321)
    with can.Bus(**cfg) as ref:
        used = checked = 0
        for i in range(600):
            filters = _id_list_filters(rng) if i % 2 else _random_filters(rng)
            ref.set_filters(filters)
            sets = _exact_sets(_compile_filters(filters))
            if sets is None:
                continue
            used += 1
            for _ in range(40):
                msg = _random_frame(rng)
                if rng.random() < 0.3 and filters:                # a frame some filter names
                    f = rng.choice(filters)
                    msg = can.Message(arbitration_id=f["can_id"] & 0x1FFFFFFF if f.get("extended") else
                                      f["can_id"] & 0x7FF, is_extended_id=bool(f.get("extended")), data=b"f")
                kind = sets.get(2 if msg.is_extended_id else 1)
                mine = kind is not None and (msg.arbitration_id & kind[0]) in kind[1]
                checked += 1
                assert mine == ref._matches_filters(msg), (filters, msg)
    assert used >= 300 and checked >= 12000


def test_receiver_filtering_alone_takes_the_fast_path_and_passes_what_python_can_passes(cfg, peers):
    import random
    rng = random.Random(7)
    filt = [{"can_id": i, "can_mask": 0x7FF, "extended": False} for i in (0x10, 0x30, 0x40, 0x50, 0x200)]
    frames = [can.Message(arbitration_id=rng.choice([0x10, 0x20, 0x30, 0x40, 0x50, 0x100, 0x200, 0x400]),
                          is_extended_id=False, data=b"x") for _ in range(300)]
    frames += [can.Message(arbitration_id=0x30, is_extended_id=True, data=b"e")]   # same ID, other kind
    with can.Bus(can_filters=filt, filter_at_sender=False, **cfg) as bus:
        assert bus._accept_sets is not None
        child = peers(cfg)
        _wait_embedded(bus, child)
        child.send(frames)
        want = [m.arbitration_id for m in frames if _matches(filt, m)]
        got = [m.arbitration_id for m in recv_n(bus, len(want), timeout=3)]
        assert got == want and bus.recv(timeout=0.2) is None


def _filtered_send_and_check(sender: EmbeddedBus, receivers: dict, frames: list[can.Message]) -> None:
    """Send ``frames``; each receiver (Peer -> filters) gets exactly what python-can's filters pass."""
    for p in receivers:
        p.start_recv(len(frames), timeout=1.0)
    for m in frames:
        sender.send(m)
    for p, filters in receivers.items():
        want = [(m.arbitration_id, m.is_extended_id) for m in frames
                if _matches(filters, m)]
        got = [(m.arbitration_id, m.is_extended_id) for m in p.result()]
        assert got == want


def _matches(filters, msg: can.Message) -> bool:
    """python-can's own filter code (BusABC._matches_filters), outside any bus."""
    return can.BusABC._matches_filters(SimpleNamespace(_filters=filters or None), msg)


def test_sender_skips_peers_whose_filters_reject_and_drops_nothing_that_passes(cfg, peers):
    import random
    rng = random.Random(99)
    filt = [{"can_id": 0x100, "can_mask": 0x7F0, "extended": False},
            {"can_id": 0x18FF0000, "can_mask": 0x1FFF0000}]
    with can.Bus(**cfg) as bus:
        child = peers(dict(cfg, can_filters=filt))
        _wait_embedded(bus, child)
        frames = [_random_frame(rng) for _ in range(300)]
        frames += [can.Message(arbitration_id=0x100 + i, is_extended_id=False, data=b"p") for i in range(16)]
        frames += [can.Message(arbitration_id=0x18FF0000 + i, is_extended_id=i % 2 == 0, data=b"q") for i in range(8)]
        passing = sum(_matches(filt, m) for m in frames)
        assert 20 < passing < len(frames) - 200
        _filtered_send_and_check(bus, {child: filt}, frames)
        assert bus.stats["skipped_by_filter"] == len(frames) - passing  # skipped at the sender
        assert bus.stats["delivered"] == passing


def test_set_filters_at_run_time_takes_effect_at_the_sender(cfg, peers):
    import random
    rng = random.Random(7)
    with can.Bus(**cfg) as bus:
        child = peers(cfg)
        _wait_embedded(bus, child)
        frames = [_random_frame(rng) for _ in range(200)]
        _filtered_send_and_check(bus, {child: None}, frames)
        assert bus.stats["skipped_by_filter"] == 0
        skipped = 0
        for _ in range(4):
            filters = _random_filters(rng) + [{"can_id": 0x010, "can_mask": 0x7F0, "extended": False}]
            child.set_filters(filters)  # returned: every frame sent from now on sees them
            frames = [_random_frame(rng) for _ in range(150)]
            frames += [can.Message(arbitration_id=0x010 + i, is_extended_id=False, data=b"w") for i in range(16)]
            _filtered_send_and_check(bus, {child: filters}, frames)
            skipped += sum(not _matches(filters, m) for m in frames)
            assert bus.stats["skipped_by_filter"] == skipped
        child.set_filters(None)  # back to everything
        frames = [_random_frame(rng) for _ in range(100)]
        _filtered_send_and_check(bus, {child: None}, frames)
        assert bus.stats["skipped_by_filter"] == skipped


def test_three_processes_each_receiver_gets_what_its_own_filters_pass(cfg, peers):
    import random
    rng = random.Random(3)
    f_b = [{"can_id": 0x080, "can_mask": 0x7C0, "extended": False}]   # 0x080..0x0BF only
    f_c = [{"can_id": 0x1, "can_mask": 0x1}]                           # odd IDs, both kinds
    with can.Bus(**cfg) as bus:
        b, c, d = peers(dict(cfg, can_filters=f_b)), peers(dict(cfg, can_filters=f_c)), peers(cfg)
        wait_peers(bus, 3)
        for p in (b, c, d):
            assert p.wait_peers(3) == 3
        frames = [_random_frame(rng) for _ in range(300)]
        frames += [can.Message(arbitration_id=0x080 + i, is_extended_id=False, data=b"b") for i in range(0, 64, 3)]
        _filtered_send_and_check(bus, {b: f_b, c: f_c, d: None}, frames)
        assert bus.stats["skipped_by_filter"] == sum(not _matches(f, m) for f in (f_b, f_c) for m in frames)
        # and a filtered bus still sends to everyone as usual
        d.start_recv(5)
        b.send([can.Message(arbitration_id=0x300 + i, data=b"x") for i in range(5)])
        assert [m.arbitration_id for m in d.result()] == [0x300 + i for i in range(5)]
        assert len(recv_n(bus, 5, timeout=2)) == 5


def test_filter_at_sender_off_leaves_filtering_to_the_receiver(cfg, peers):
    filt = [{"can_id": 0x100, "can_mask": 0x7FF}]
    with can.Bus(**cfg) as bus:
        child = peers(dict(cfg, can_filters=filt, filter_at_sender=False))
        _wait_embedded(bus, child)
        frames = [can.Message(arbitration_id=0x0FE + i, is_extended_id=False, data=b"o") for i in range(6)]
        _filtered_send_and_check(bus, {child: filt}, frames)
        assert bus.stats["skipped_by_filter"] == 0 and bus.stats["delivered"] == 6


def test_own_echo_follows_own_filters(cfg):
    with can.Bus(receive_own_messages=True, can_filters=[{"can_id": 0x5, "can_mask": 0x7FF}], **cfg) as bus:
        bus.send(can.Message(arbitration_id=0x4, data=b"no"))
        bus.send(can.Message(arbitration_id=0x5, data=b"yes"))
        got = recv_n(bus, 2, timeout=0.3)
        assert [m.arbitration_id for m in got] == [0x5]


def test_torn_or_foreign_filter_board_means_send_everything(cfg, channel):
    """A board mid-update (odd sequence) or garbage: the sender delivers, the receiver filters."""
    import mmap
    with can.Bus(can_filters=[{"can_id": 0x1, "can_mask": 0x7FF}], **cfg) as rx, can.Bus(**cfg) as tx:
        wait_peers(tx, 1)
        with open(rx._board_path, "r+b") as f, mmap.mmap(f.fileno(), 0) as board:
            board[0:4] = (int.from_bytes(board[0:4], "little") | 1).to_bytes(4, "little")  # "writing"
            tx.send(can.Message(arbitration_id=0x2, data=b"a"))
            tx.send(can.Message(arbitration_id=0x1, data=b"b"))
            assert tx.stats["skipped_by_filter"] == 0 and tx.stats["delivered"] == 2
            board[4:8] = (10 ** 6).to_bytes(4, "little")  # more entries than a board holds
            board[0:4] = (int.from_bytes(board[0:4], "little") + 1).to_bytes(4, "little")
            tx.send(can.Message(arbitration_id=0x2, data=b"c"))
            assert tx.stats["delivered"] == 3
        got = recv_n(rx, 3, timeout=0.3)
        assert [bytes(m.data) for m in got] == [b"b"]  # python-can's filters still ran at rx


def test_spin_us_receives_frames_and_still_times_out(cfg, peers):
    """The opt-in spin polls before sleeping: frames still arrive in order, timeouts still hold."""
    with can.Bus(spin_us="200", **cfg) as bus:  # a string, as python-can config files give it
        assert bus._spin_s == pytest.approx(200e-6)
        child = peers(cfg)
        _wait_embedded(bus, child)
        t0 = time.monotonic()
        assert bus.recv(timeout=0.05) is None
        assert 0.045 <= time.monotonic() - t0 < 1.0
        fut = recv_n_in_thread(bus, 300)
        frames = numbered(0x600, 300)
        child.send(frames)
        assert [bytes(m.data) for m in fut.result()] == [bytes(m.data) for m in frames]
    with can.Bus(spin_us=10 ** 9, **cfg) as capped:
        assert capped._spin_s == pytest.approx(1e-3)  # bounded: never a busy loop
    with pytest.raises(EmbeddedBusError, match="bad spin_us"):
        can.Bus(spin_us="fast", **cfg)


def test_own_messages_off_by_default_on_with_receive_own_messages(cfg, peers):
    msg = can.Message(arbitration_id=0x42, is_extended_id=False, is_fd=True, bitrate_switch=True, data=bytes(range(12)))
    with can.Bus(**cfg) as quiet, can.Bus(receive_own_messages=True, **cfg) as echo:
        child = peers(cfg)
        wait_peers(quiet, 2)
        wait_peers(echo, 2)
        quiet.send(msg)
        assert quiet.recv(timeout=0.1) is None
        heard = echo.recv(timeout=2)
        assert heard is not None and heard.is_rx and same_frame(heard, msg)
        echo.send(msg)
        own = echo.recv(timeout=2)
        assert own is not None and own.is_rx is False and same_frame(own, msg)
        assert echo.recv(timeout=0.05) is None  # exactly one copy
        theirs = child.recv(2)
        assert len(theirs) == 2 and all(m.is_rx for m in theirs)
        other = quiet.recv(timeout=2)
        assert other is not None and other.is_rx


def test_burst_into_a_receiver_that_is_busy_for_a_while_loses_nothing(cfg, peers):
    """A pair holds thousands of frames: a node busy for a moment gets them all afterwards."""
    with can.Bus(**cfg) as bus:
        child = peers(cfg)
        _wait_embedded(bus, child)
        burst = numbered(0x500, 500, 64)
        assert child.send(burst) == 500  # nobody reads meanwhile
        got = recv_n(bus, 500)
        assert [bytes(m.data) for m in got] == [bytes(m.data) for m in burst]


def test_listener_closes_pairs_of_senders_that_left(cfg):
    """A bus that only listens (like can.logger) must not pile up sockets of departed senders."""
    with can.Bus(**cfg) as listener:
        fds_before = len(os.listdir("/proc/self/fd"))
        for i in range(6):
            with can.Bus(**cfg) as talker:
                wait_peers(talker, 1)
                talker.send(can.Message(arbitration_id=i, data=b"hi"))
            msg = listener.recv(timeout=2)
            assert msg is not None and msg.arbitration_id == i
        assert listener.recv(timeout=0.2) is None
        assert len(os.listdir("/proc/self/fd")) <= fds_before + 1


# ---------------------------------------------------------------- faults
def test_sigkilled_peer_leaves_stale_socket_that_is_cleaned_and_channel_survives(cfg, peers, channel):
    with can.Bus(**cfg) as a, can.Bus(**cfg) as b:
        victim = peers(cfg)
        wait_peers(a, 2)
        chan_dir = os.path.join(runtime_dir(), channel)
        victim_files = [n for n in os.listdir(chan_dir) if n.startswith(f"{victim.pid}-")]
        assert sorted(os.path.splitext(n)[1] for n in victim_files) == [".flt", ".sock"]
        victim_files.sort(key=lambda n: n.endswith(".flt"))  # the door first, its filter board second
        os.kill(victim.pid, signal.SIGKILL)
        victim.proc.join(10)
        assert all(os.path.exists(os.path.join(chan_dir, n)) for n in victim_files)  # stale files left
        for m in numbered(0x300, 8):
            a.send(m)  # must not raise
        assert len(recv_n(b, 8)) == 8
        assert a.stats["dropped"] == 0
        assert not any(os.path.exists(os.path.join(chan_dir, n)) for n in victim_files)
        assert a.stats["stale_removed"] == 1
        b.send(can.Message(arbitration_id=7, data=b"ok"))
        assert a.recv(timeout=2) is not None


def test_stale_socket_found_at_open_is_removed(cfg, channel):
    with can.Bus(**cfg):
        chan_dir = os.path.join(runtime_dir(), channel)
        stale = os.path.join(chan_dir, "1-deadbeef00.sock")
        s = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        s.bind(stale)
        s.close()  # bound then closed without unlink: what a SIGKILL leaves
        with can.Bus(**cfg) as late:
            assert not os.path.exists(stale)
            assert len(late.peers()) == 1


def test_receiver_that_never_reads_makes_sender_count_drops_without_hanging(cfg, caplog):
    with can.Bus(send_timeout=0.01, **cfg) as sender, can.Bus(**cfg) as deaf, can.Bus(**cfg) as live:
        wait_peers(sender, 2)
        n = 20000  # more than a pair holds (SO_SNDBUF of ~1-2 MiB: a few thousand frames)
        got = []
        caplog.set_level(logging.WARNING, logger="bus.embedded")
        t0 = time.monotonic()
        for m in numbered(0x400, n):
            sender.send(m)
            while (r := live.recv(timeout=0)) is not None:
                got.append(r)
        elapsed = time.monotonic() - t0
        got += recv_n(live, n - len(got), timeout=2)
        stats = sender.stats
        deaf_name = os.path.basename(deaf._path)
        assert stats["sent"] == n
        assert stats["dropped"] > 0 and stats["dropped_per_peer"][deaf_name] == stats["dropped"]
        assert len(got) == n  # the live receiver lost nothing
        deaf_got = recv_n(deaf, n, timeout=1.0)
        assert len(deaf_got) + stats["dropped"] == n  # every frame accounted for: delivered or counted
        assert elapsed < 5.0, "a full receiver must cost one bounded wait, not one per frame"
        assert any("dropped" in r.getMessage() for r in caplog.records)
        # once it reads again, it gets frames again
        sender.send(can.Message(arbitration_id=0x7, data=b"again"))
        assert deaf.recv(timeout=2) is not None


def test_shutdown_is_idempotent_and_removes_socket_file(cfg, channel):
    bus = can.Bus(**cfg)
    path = bus._path
    assert stat.S_ISSOCK(os.stat(path).st_mode)
    board = path[:-len(".sock")] + ".flt"
    assert stat.S_IMODE(os.stat(board).st_mode) == 0o600
    bus.shutdown()
    bus.shutdown()
    assert not os.path.exists(path) and not os.path.exists(board)
    assert not os.path.exists(os.path.dirname(path))  # the last bus leaves no channel directory
    with pytest.raises(can.CanOperationError):
        bus.send(can.Message(arbitration_id=1))


def test_malformed_datagram_is_counted_not_fatal(cfg):
    with can.Bus(**cfg) as bus, can.Bus(**cfg) as other:
        s = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        s.sendto(b"junk", bus._path)
        s.close()
        wait_peers(other, 1)
        other.send(can.Message(arbitration_id=9, data=b"ok"))
        msg = bus.recv(timeout=2)
        assert msg is not None and msg.arbitration_id == 9
        assert bus.stats["malformed"] == 1


def test_classical_bus_neither_sends_nor_receives_fd(cfg):
    fd_msg = can.Message(arbitration_id=3, is_fd=True, data=bytes(16))
    with can.Bus(fd=False, **cfg) as classic, can.Bus(**cfg) as fd:
        assert classic.protocol == can.CanProtocol.CAN_20 and fd.protocol == can.CanProtocol.CAN_FD
        wait_peers(fd, 1)
        with pytest.raises(can.CanOperationError):
            classic.send(fd_msg)
        with pytest.raises(can.CanOperationError):
            fd.send(can.Message(arbitration_id=3, data=bytes(65), is_fd=True))
        fd.send(fd_msg)
        fd.send(can.Message(arbitration_id=4, data=bytes(8)))
        msg = classic.recv(timeout=2)
        assert msg is not None and msg.arbitration_id == 4


# ---------------------------------------------------------------- python-can integration
def test_notifier_and_select_work_on_fileno(cfg):
    with can.Bus(**cfg) as a, can.Bus(**cfg) as b:
        wait_peers(a, 1)
        a.send(can.Message(arbitration_id=0x11, data=b"sel"))
        assert select.select([b.fileno()], [], [], 2)[0] == [b.fileno()]
        assert b.recv(timeout=0).arbitration_id == 0x11
        reader = can.BufferedReader()
        notifier = can.Notifier(b, [reader], timeout=0.1)
        try:
            a.send(can.Message(arbitration_id=0x12, data=b"ntf"))
            msg = reader.get_message(timeout=2)
        finally:
            notifier.stop()
        assert msg is not None and msg.arbitration_id == 0x12


def test_detect_available_configs_lists_live_channels(cfg, channel):
    entry = {"interface": "hurohil", "channel": channel}
    with can.Bus(**cfg):
        assert entry in can.detect_available_configs(interfaces=["hurohil"])
    assert entry not in can.detect_available_configs(interfaces=["hurohil"])


def test_python_can_logger_logs_frames_from_the_embedded_bus(cfg, channel, tmp_path):
    log = tmp_path / "trace.asc"
    proc = subprocess.Popen([sys.executable, "-m", "can.logger", "-i", "hurohil", "-c", channel,
                             "-f", str(log)], stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    try:
        with can.Bus(**cfg) as bus:
            wait_peers(bus, 1, timeout=20)
            time.sleep(0.1)
            bus.send(can.Message(arbitration_id=0x321, is_extended_id=False, is_fd=True,
                                 bitrate_switch=True, data=bytes(range(20))))
            bus.send(can.Message(arbitration_id=0x1234567, is_extended_id=True, data=b"\xde\xad"))
            time.sleep(0.3)
    finally:
        proc.send_signal(signal.SIGINT)
        out = proc.communicate(timeout=20)[0].decode(errors="replace")
    frames = list(can.LogReader(str(log)))
    assert [(m.arbitration_id, bytes(m.data)) for m in frames] == \
        [(0x321, bytes(range(20))), (0x1234567, b"\xde\xad")], out
    assert frames[0].is_fd and frames[0].bitrate_switch


def test_cantools_monitor_shows_frames_from_the_embedded_bus(cfg, channel):
    """`cantools monitor -i hurohil -c CH` (curses, in a pseudo-terminal) decodes our frames."""
    import pty

    import cantools

    from dbc import hsrv_dbc_path

    db = cantools.database.load_file(hsrv_dbc_path())
    spec = db.messages[0]
    data = spec.encode({sig.name: (sig.minimum or 0) for sig in spec.signals}, strict=False)
    master, slave = pty.openpty()
    env = dict(os.environ, TERM="xterm", COLUMNS="120", LINES="40")
    proc = subprocess.Popen(["cantools", "monitor", str(hsrv_dbc_path()), "-i", "hurohil", "-c", channel],
                            stdin=slave, stdout=slave, stderr=slave, env=env, close_fds=True)
    os.close(slave)
    screen = b""
    try:
        with can.Bus(**cfg) as bus:
            wait_peers(bus, 1, timeout=20)
            deadline = time.monotonic() + 10
            while spec.name.encode() not in screen and time.monotonic() < deadline:
                bus.send(can.Message(arbitration_id=spec.frame_id, is_extended_id=False, is_fd=True,
                                     bitrate_switch=True, data=data))
                while select.select([master], [], [], 0.05)[0]:
                    try:
                        screen += os.read(master, 65536)
                    except OSError:
                        break
        assert proc.poll() is None, screen.decode(errors="replace")
        assert spec.name.encode() in screen
    finally:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(5)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(5)
        os.close(master)


# ---------------------------------------------------------------- the runtime directory
def test_runtime_and_channel_directories_are_private(cfg, channel):
    with can.Bus(**cfg):
        for path in (runtime_dir(), os.path.join(runtime_dir(), channel)):
            st = os.lstat(path)
            assert stat.S_ISDIR(st.st_mode) and stat.S_IMODE(st.st_mode) == 0o700
            assert st.st_uid == os.getuid()


def test_loose_directory_is_tightened_and_symlink_refused(tmp_path, monkeypatch, channel):
    loose = tmp_path / "loose"
    loose.mkdir(mode=0o755)
    os.chmod(loose, 0o755)
    monkeypatch.setenv("HUROHIL_BUS_DIR", str(loose))
    with can.Bus(interface="hurohil", channel=channel):
        assert stat.S_IMODE(os.stat(loose).st_mode) == 0o700
    link = tmp_path / "link"
    link.symlink_to(loose)
    monkeypatch.setenv("HUROHIL_BUS_DIR", str(link))
    with pytest.raises(EmbeddedBusError, match="not a directory"):
        can.Bus(interface="hurohil", channel=channel)


@pytest.mark.skipif(os.getuid() != 0, reason="needs root to hand a directory to another uid")
def test_directory_of_another_user_is_refused(tmp_path, monkeypatch, channel):
    foreign = tmp_path / "foreign"
    foreign.mkdir(mode=0o700)
    os.chown(foreign, 12345, 12345)
    monkeypatch.setenv("HUROHIL_BUS_DIR", str(foreign))
    with pytest.raises(EmbeddedBusError, match="belongs to uid 12345"):
        can.Bus(interface="hurohil", channel=channel)


def test_bad_channel_name_is_a_clear_error():
    with pytest.raises(EmbeddedBusError, match="bad embedded-bus channel"):
        can.Bus(interface="hurohil", channel="../etc")


# ---------------------------------------------------------------- the same check over vcan
@pytest.mark.vcan
def test_vcan_delivery_both_ways(peers):
    from bus.transports import socketcan_status

    ok, why = socketcan_status("vcan0")
    if not ok:
        pytest.skip(f"SocketCAN vcan0 unavailable: {why}")
    check_delivery_both_ways({"interface": "socketcan", "channel": "vcan0"}, peers,
                             lambda bus, child: time.sleep(0.2))
