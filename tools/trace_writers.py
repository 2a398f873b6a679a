"""python-can's BLF and ASC writers with a cached per-kind fast path: the same bytes, less CPU per frame.

Why: `hurohil run` records 5-10 frames per 1 ms tick in a thread of the run process, next to
the plant and PC104 on a 2-core machine, and python-can's writers build every frame's record
from scratch (BLF: channel2int, len2dlc, three struct packs, four list appends; ASC: a
17-field str.format). All of a record but its time stamp and payload depends only on the
frame's kind (ID, flags, lengths, channel), so the writers here build that part once per kind
*with python-can's own code* (the first frame of a kind is written by it and its output kept as
the template; ASC: where the payload sits is found from a second, unwritten line with every
payload nibble flipped) and per frame only pack the stamp and the payload. Frames the template
cannot describe (error frames, a record whose payload is not the data as is) always go through
python-can. tests/test_trace_writers.py checks the files are byte for byte python-can's. Per
frame of a yaw run here: BLF 4.9 -> 3.3 us (2.7 of it zlib, which stays: same bytes), ASC
12.5 -> 1.8 us.
"""
from __future__ import annotations

import copy
import struct
from pathlib import Path
from typing import Any, Iterable

import can
from can.io import blf as _blf

# BLF object = base header (16 B) + v1 object header (flags, client index, version: 8 B; stamp: Q)
# + the frame body: CAN_FD_MSG_STRUCT (20 B header + 64 s payload) or CAN_MSG_STRUCT (8 + 8 s)
_BODIES = {_blf.CAN_FD_MESSAGE: (_blf.CAN_FD_MSG_STRUCT.size - 64, 64),
           _blf.CAN_MESSAGE: (_blf.CAN_MSG_STRUCT.size - 8, 8)}
_HEADER_SIZE = _blf.OBJ_HEADER_BASE_STRUCT.size + _blf.OBJ_HEADER_V1_STRUCT.size
_EVENT_FORMAT = "{timestamp: 9.6f} {message}\n"   # ASCWriter.FORMAT_EVENT the fast path writes


def _kind_key(msg: can.Message) -> tuple:
    """What a record depends on besides stamp and payload (write_many spells it out inline)."""
    return (msg.arbitration_id, msg.is_extended_id, msg.is_fd, msg.bitrate_switch, msg.error_state_indicator,
            msg.is_remote_frame, msg.is_error_frame, msg.is_rx, msg.dlc, len(msg.data), msg.channel)


class FastBLFWriter(can.BLFWriter):
    """can.BLFWriter whose `write_many(msgs)` packs a known kind of frame in one struct call."""

    def __init__(self, file: Any, *args: Any, **kwargs: Any) -> None:
        super().__init__(file, *args, **kwargs)
        self._kinds: dict[tuple, tuple[struct.Struct, bytes, bytes, int] | None] = {}

    def on_message_received(self, msg: can.Message) -> None:
        self.write_many((msg,))

    def _learn(self, msg: can.Message) -> tuple[struct.Struct, bytes, bytes, int] | None:
        """Write msg with python-can and keep its record as the template of its kind (None: never fast)."""
        seen: list[tuple[int, bytes]] = []
        add = self._add_object

        def capture(obj_type: int, data: bytes, timestamp: float | None = None) -> None:
            seen.append((obj_type, data))
            add(obj_type, data, timestamp)
        self._add_object = capture  # type: ignore[method-assign]
        try:
            super().on_message_received(msg)
        finally:
            del self._add_object
        if len(seen) != 1 or seen[0][0] not in _BODIES:
            return None
        obj_type, body = seen[0]
        head_len, payload_len = _BODIES[obj_type]
        if len(body) != head_len + payload_len or len(body) % 4 or len(msg.data) > payload_len \
                or body[head_len:] != bytes(msg.data).ljust(payload_len, b"\0"):
            return None
        obj_size = _HEADER_SIZE + len(body)
        pre = (_blf.OBJ_HEADER_BASE_STRUCT.pack(b"LOBJ", _HEADER_SIZE, 1, obj_size, obj_type)
               + _blf.OBJ_HEADER_V1_STRUCT.pack(_blf.TIME_ONE_NANS, 0, 0, 0)[:8])
        st = struct.Struct(f"<{len(pre)}sQ{head_len}s{payload_len}s")
        return st, pre, body[:head_len], obj_size

    def write_many(self, msgs: Iterable[can.Message]) -> None:
        """Write frames in order (what on_message_received does for each, in fewer steps)."""
        kinds = self._kinds
        limit = self.max_container_size
        buf, size, count = self._buffer, self._buffer_size, self.object_count
        start, stop = self.start_timestamp, self.stop_timestamp
        for msg in msgs:
            kind = kinds.get((msg.arbitration_id, msg.is_extended_id, msg.is_fd, msg.bitrate_switch,
                              msg.error_state_indicator, msg.is_remote_frame, msg.is_error_frame, msg.is_rx,
                              msg.dlc, len(msg.data), msg.channel), False) if start is not None else False
            ts = msg.timestamp
            if not kind or ts is None:
                self._buffer_size, self.object_count, self.stop_timestamp = size, count, stop
                if kind is False:
                    kinds[_kind_key(msg)] = self._learn(msg)
                else:
                    super().on_message_received(msg)
                buf, size, count = self._buffer, self._buffer_size, self.object_count
                start, stop = self.start_timestamp, self.stop_timestamp
                continue
            st, pre, head, obj_size = kind
            stop = ts
            t = int((ts - start) * 1e9)
            buf.append(st.pack(pre, t if t > 0 else 0, head, msg.data))
            size += obj_size
            count += 1
            if size >= limit:
                self._buffer_size, self.object_count, self.stop_timestamp = size, count, stop
                self._flush()
                buf, size = self._buffer, self._buffer_size
        self._buffer_size, self.object_count, self.stop_timestamp = size, count, stop


class FastASCWriter(can.ASCWriter):
    """can.ASCWriter whose `write_many(msgs)` fills a known kind's line with stamp and payload only."""

    def __init__(self, file: Any, *args: Any, **kwargs: Any) -> None:
        super().__init__(file, *args, **kwargs)
        self._kinds: dict[tuple, tuple[str, str, bool] | None] = {}

    def on_message_received(self, msg: can.Message) -> None:
        self.write_many((msg,))

    def _line(self, msg: can.Message, write: bool) -> list[str]:
        """The line(s) python-can makes of msg (written to the file only when `write`)."""
        seen: list[str] = []
        log_event = self.log_event

        def capture(message: str, timestamp: float | None = None) -> None:
            seen.append(message)
            if write:
                log_event(message, timestamp)
        self.log_event = capture  # type: ignore[method-assign]
        try:
            super().on_message_received(msg)
        finally:
            del self.log_event
        return seen

    def _learn(self, msg: can.Message) -> tuple[str, str, bool] | None:
        """Write msg with python-can; its line split around the payload is its kind's template.

        Where the payload sits: python-can's line for a copy of msg whose every payload nibble
        differs (byte ^ 0xFF) differs from msg's exactly there."""
        seen = self._line(msg, True)
        if len(seen) != 1 or msg.is_error_frame or self.FORMAT_EVENT != _EVENT_FORMAT:
            return None
        line = seen[0]
        if msg.is_remote_frame or not msg.data:
            return line, "", False   # no payload in the line: the same line for every frame of the kind
        probe = copy.copy(msg)
        probe.data = bytearray(b ^ 0xFF for b in msg.data)
        other = self._line(probe, False)
        if len(other) != 1 or len(other[0]) != len(line):
            return None
        n = 0
        while n < len(line) and line[n] == other[0][n]:
            n += 1
        payload, payload2 = msg.data.hex(" ").upper(), probe.data.hex(" ").upper()
        prefix, suffix = line[:n], line[n + len(payload):]
        if prefix + payload + suffix != line or prefix + payload2 + suffix != other[0]:
            return None
        return prefix, suffix, True

    def write_many(self, msgs: Iterable[can.Message]) -> None:
        """Write frames in order (what on_message_received does for each), one file write per call."""
        kinds = self._kinds
        lines: list[str] = []
        started = self.started
        for msg in msgs:
            kind = kinds.get(_kind_key(msg), False) if self.header_written else False
            ts = msg.timestamp
            if not kind or ts is None:
                if lines:
                    self.file.write("".join(lines))
                    lines.clear()
                if kind is False:
                    kinds[_kind_key(msg)] = self._learn(msg)
                else:
                    super().on_message_received(msg)
                started = self.started
                continue
            prefix, suffix, payload = kind
            if ts >= started:
                ts -= started
            lines.append(f"{ts: 9.6f} {prefix}{msg.data.hex(' ').upper() if payload else ''}{suffix}\n")
        if lines:
            self.file.write("".join(lines))


def open_writer(path: str | Path) -> can.io.generic.MessageWriter:
    """The fast writer for a .blf/.asc path, else whatever can.Logger picks for its suffix."""
    suffix = Path(path).suffix.lower()
    if suffix == ".blf":
        return FastBLFWriter(str(path))
    if suffix == ".asc":
        return FastASCWriter(str(path))
    return can.Logger(str(path))
