"""The lockstep trace's bus model: release phases plus non-preemptive priority arbitration."""
from __future__ import annotations

import can
import pytest

from bus.sim_schedule import ArbitrationStamper

PHASE = {0x10: 0.0, 0x30: 0.0, 0x200: 0.0, 0x20: 500e-6}


def _msg(i: int) -> can.Message:
    return can.Message(arbitration_id=i, data=bytes(8), is_extended_id=False)


def _stamper() -> ArbitrationStamper:
    return ArbitrationStamper(lambda m: PHASE[m.arbitration_id], lambda m: 100e-6)


def test_frames_go_by_priority_then_wait_for_their_release_and_are_stamped_at_their_end():
    s = _stamper()
    for i in (0x200, 0x20, 0x30, 0x10):          # arrival order is not bus order
        s.add(3, _msg(i))
    out = s.flush()
    assert [m.arbitration_id for m in out] == [0x10, 0x30, 0x200, 0x20]
    assert [m.timestamp for m in out] == pytest.approx([3.1e-3, 3.2e-3, 3.3e-3, 3.6e-3])


def test_a_busy_bus_delays_a_higher_priority_frame_without_preempting_it():
    s = ArbitrationStamper(lambda m: {0x400: 0.0, 0x10: 50e-6}[m.arbitration_id], lambda m: 100e-6)
    s.add(0, _msg(0x400))
    s.add(0, _msg(0x10))
    out = s.flush()
    assert [(m.arbitration_id, round(m.timestamp * 1e6)) for m in out] == [(0x400, 100), (0x10, 200)]


def test_flush_upto_keeps_frames_that_may_still_meet_later_arrivals():
    s = _stamper()
    s.add(0, _msg(0x10))
    s.add(1, _msg(0x30))
    first = s.flush(upto_s=1e-3)
    assert [m.arbitration_id for m in first] == [0x10]
    s.add(1, _msg(0x10))                          # arrives late but wins arbitration in tick 1
    assert [m.arbitration_id for m in s.flush()] == [0x10, 0x30]


class _Reference:
    """The model spelled out plainly (one heap by release time, one by priority), to check the
    grouped queue against: same frames, same order, same stamps."""

    def __init__(self, release, duration) -> None:
        self.release, self.duration, self.queue, self.seq, self.free = release, duration, [], 0, 0.0

    def add(self, tick: int, msg: can.Message) -> None:
        import heapq
        self.seq += 1
        heapq.heappush(self.queue, (tick * 1e-3 + self.release(msg), msg.arbitration_id, self.seq, msg))

    def flush(self, upto_s=None) -> list[tuple[int, float]]:
        import heapq
        out, ready = [], []
        while self.queue or ready:
            t = self.free if ready else max(self.free, self.queue[0][0])
            while self.queue and self.queue[0][0] <= t:
                p = heapq.heappop(self.queue)
                heapq.heappush(ready, (p[1], p[2], p))
            if upto_s is not None and t >= upto_s:
                for _, _, p in ready:
                    heapq.heappush(self.queue, p)
                break
            p = heapq.heappop(ready)[2]
            self.free = t + self.duration(p[3])
            out.append((p[3].arbitration_id, self.free))
        return out


@pytest.mark.parametrize("seed", range(4))
def test_grouped_queue_matches_the_plain_model_with_late_frames_and_a_busy_bus(seed):
    import random
    rng = random.Random(seed)
    phase = {i: rng.choice((0.0, 0.0, 520e-6, 620e-6, 990e-6)) for i in range(0x10, 0x30)}
    dur = {i: rng.choice((30e-6, 110e-6, 260e-6)) for i in phase}      # some ticks overrun 1 ms
    release, duration = (lambda m: phase[m.arbitration_id]), (lambda m: dur[m.arbitration_id])
    fast, ref = ArbitrationStamper(release, duration), _Reference(release, duration)
    got, want = [], []
    for k in range(300):
        for _ in range(rng.randrange(0, 9)):
            msg = _msg(rng.choice(list(phase)))
            tick = max(0, k - rng.choice((0, 0, 0, 1, 3)))          # some frames arrive late
            fast.add(tick, msg)
            ref.add(tick, _msg(msg.arbitration_id))
        if rng.random() < 0.7:
            upto = (k - rng.choice((2, 5))) * 1e-3
            got += [(m.arbitration_id, m.timestamp) for m in fast.flush(upto)]
            want += ref.flush(upto)
    got += [(m.arbitration_id, m.timestamp) for m in fast.flush()]
    want += ref.flush()
    assert len(got) > 500 and got == want
