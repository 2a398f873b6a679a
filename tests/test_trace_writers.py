"""The recorder's fast BLF/ASC writers write exactly python-can's bytes, whatever the frames."""
from __future__ import annotations

import datetime as _dt
import random

import can
import pytest
from can.io import asc as asc_module

from tools.trace_writers import FastASCWriter, FastBLFWriter, open_writer


def _frames(n: int, seed: int) -> list[can.Message]:
    """A mix python-can's writers treat differently: FD/classic, extended, remote, error, Tx,
    channels, lengths, stamps out of order and missing; a few kinds recur, as on a real bus."""
    rng = random.Random(seed)
    kinds = [dict(arbitration_id=0x10, is_fd=True, bitrate_switch=True, data_len=64, channel="run-1-ab12"),
             dict(arbitration_id=0x21, is_fd=True, bitrate_switch=False, data_len=12, channel=0),
             dict(arbitration_id=0x7FF, is_fd=True, bitrate_switch=True, data_len=5, channel=None,
                  error_state_indicator=True),
             dict(arbitration_id=0x1ABCDEF, is_extended_id=True, data_len=8, channel="vcan3"),
             dict(arbitration_id=0x123, data_len=3, channel=2, is_rx=False),
             dict(arbitration_id=0x124, data_len=0, channel=None),
             dict(arbitration_id=0x125, data_len=4, is_remote_frame=True, channel=None),
             dict(arbitration_id=0x0, data_len=8, is_error_frame=True, channel=1)]
    out = []
    t = 1_700_000_000.123456
    for i in range(n):
        k = dict(rng.choice(kinds))
        size = k.pop("data_len")
        data = b"" if k.get("is_remote_frame") else bytes(rng.randrange(256) for _ in range(size))
        t += rng.choice((1e-4, 3.3e-4, 1e-3, -2e-4))      # a stamp older than the last one too
        msg = can.Message(timestamp=t, data=data, dlc=size if k.get("is_remote_frame") else None, **k)
        if i and rng.random() < 0.01:
            msg.timestamp = None
        out.append(msg)
    return out


def _copies(msgs: list[can.Message]) -> list[can.Message]:
    return [can.Message(timestamp=m.timestamp, arbitration_id=m.arbitration_id, is_extended_id=m.is_extended_id,
                        is_remote_frame=m.is_remote_frame, is_error_frame=m.is_error_frame, channel=m.channel,
                        dlc=m.dlc, data=bytes(m.data), is_fd=m.is_fd, is_rx=m.is_rx,
                        bitrate_switch=m.bitrate_switch, error_state_indicator=m.error_state_indicator)
            for m in msgs]


def _write(writer: can.io.generic.MessageWriter, msgs: list[can.Message], batch: int) -> None:
    if batch == 1:
        for m in msgs:
            writer.on_message_received(m)
    else:
        for i in range(0, len(msgs), batch):
            writer.write_many(msgs[i:i + batch])
    writer.stop()


@pytest.mark.parametrize("batch", [1, 7])
def test_fast_blf_is_byte_for_byte_python_can(tmp_path, batch):
    msgs = _frames(6000, seed=batch)        # > 128 KiB of objects: several zlib containers
    ref, fast = tmp_path / "ref.blf", tmp_path / "fast.blf"
    _write(can.BLFWriter(str(ref)), _copies(msgs), 1)
    _write(FastBLFWriter(str(fast)), _copies(msgs), batch)
    assert fast.read_bytes() == ref.read_bytes()
    assert sum(1 for _ in can.BLFReader(str(fast))) == len(msgs)


@pytest.mark.parametrize("batch", [1, 7])
def test_fast_asc_is_byte_for_byte_python_can(tmp_path, batch, monkeypatch):
    class Frozen(_dt.datetime):
        @classmethod
        def now(cls, tz=None):  # type: ignore[override]
            return cls(2026, 12, 14, 12, 0, 0)
    monkeypatch.setattr(asc_module, "datetime", Frozen)     # the header's "date" line
    msgs = _frames(3000, seed=10 + batch)
    ref, fast = tmp_path / "ref.asc", tmp_path / "fast.asc"
    _write(can.ASCWriter(str(ref)), _copies(msgs), 1)
    _write(FastASCWriter(str(fast)), _copies(msgs), batch)
    assert fast.read_bytes() == ref.read_bytes()


def test_the_same_payload_twice_in_a_line_does_not_confuse_the_asc_template(tmp_path, monkeypatch):
    """A one-byte payload 00 also appears in the FD line's flags (3000): the template must put the
    next frame's payload where the payload is, not there."""
    msgs = [can.Message(timestamp=1.0 + i, arbitration_id=0x30, is_fd=True, bitrate_switch=True,
                        data=bytes([v])) for i, v in enumerate((0x00, 0xAB, 0x30))]
    ref, fast = tmp_path / "ref.asc", tmp_path / "fast.asc"
    _write(can.ASCWriter(str(ref)), _copies(msgs), 1)
    _write(FastASCWriter(str(fast)), _copies(msgs), 3)
    drop_date = lambda p: p.read_text().split("\n", 1)[1]  # noqa: E731
    assert drop_date(fast) == drop_date(ref)


def test_open_writer_picks_the_fast_writers_and_python_can_for_other_formats(tmp_path):
    for name, cls in (("t.blf", FastBLFWriter), ("t.ASC", FastASCWriter), ("t.log", can.CanutilsLogWriter)):
        w = open_writer(tmp_path / name)
        assert isinstance(w, cls)
        w.stop()
