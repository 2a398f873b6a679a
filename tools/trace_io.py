"""Open any log python-can reads, stream its frames, and say where reading stopped if it did.

python-can picks the reader from the suffix (.asc .blf .csv .db .log .mf4 .trc, and ``X.gz`` for
gzip'ed logs: its reader takes .blf.gz too, though its writer refuses to make one; .mf4 needs the
optional asammdf, which hurohil does not require). Readers raise assorted exceptions on a corrupt file (struct.error, zlib.error,
ValueError, EOFError for a cut gzip stream) and BLFReader stops silently on a truncated one;
:class:`TraceSource` turns both into ``stopped``, one line saying after which frame and why, so
callers report what could be read instead of a traceback.
"""
from __future__ import annotations

import gzip
import importlib.util
import itertools
import pathlib
import sys
import time
from dataclasses import dataclass
from typing import Callable, Iterable, Iterator

import can
from can.io.player import MESSAGE_READERS

from tools.cli import UserError


def _suffix(path: pathlib.Path) -> tuple[str, bool]:
    """(format suffix, gzip'ed) of a log file name."""
    suffixes = [s.lower() for s in path.suffixes]
    if suffixes and suffixes[-1] == ".gz":
        return (suffixes[-2] if len(suffixes) >= 2 else ""), True
    return (suffixes[-1] if suffixes else ""), False


def check_readable(path: str | pathlib.Path) -> pathlib.Path:
    """The path, or a UserError saying why python-can cannot read it."""
    p = pathlib.Path(path)
    if not p.is_file():
        raise UserError(f"{p}: no such log file")
    fmt, _gz = _suffix(p)
    known = sorted(MESSAGE_READERS)
    if fmt not in MESSAGE_READERS:
        raise UserError(f"{p}: python-can reads {', '.join(known)} (optionally .gz), not {fmt or 'no suffix'}")
    if fmt == ".mf4" and importlib.util.find_spec("asammdf") is None:
        raise UserError(f"{p}: reading MF4 needs asammdf: pip install asammdf")
    return p


PROGRESS_AFTER_S = 1.0      # a file read for longer than this shows how far it has got (stderr, a terminal)
PROGRESS_EVERY = 20_000     # frames between two looks at the clock and the file position


class ReadProgress:
    """A transient bar on stderr for a long read: the share of the file's bytes behind the reader.

    Why: a million-frame trace takes 10-30 s to check or compare, and a long run shows progress.
    It appears only after PROGRESS_AFTER_S, and only on a terminal (pipes and CI logs stay clean)."""

    def __init__(self, path: pathlib.Path, enabled: bool | None = None) -> None:
        self.path = path
        self.enabled = sys.stderr.isatty() if enabled is None else enabled
        self.t0 = time.monotonic()
        self.size = path.stat().st_size
        self.gzipped = _suffix(path)[1]       # the reader's position is then in the unpacked stream
        self._bar = None
        self._task = None

    def update(self, reader: object, frames: int) -> None:
        if not self.enabled or time.monotonic() - self.t0 < PROGRESS_AFTER_S:
            return
        f = getattr(reader, "file", None)
        try:
            pos = f.tell() if f is not None and not self.gzipped else None
        except (OSError, ValueError):
            pos = None
        if self._bar is None:
            from rich.console import Console
            from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn
            self._bar = Progress(TextColumn(f"reading {self.path.name}"), BarColumn(),
                                 TextColumn("{task.fields[frames]} frames"), TimeElapsedColumn(),
                                 console=Console(stderr=True), transient=True)
            self._bar.start()
            self._task = self._bar.add_task("read", total=self.size if pos is not None else None, frames=0)
        self._bar.update(self._task, completed=pos or 0, frames=f"{frames:,}")

    def close(self) -> None:
        if self._bar is not None:
            self._bar.stop()
            self._bar = None


class TraceSource:
    """Frames of one log file, streamed; after iteration ``stopped`` is None or a one-line reason.

    progress: None = a bar on stderr when it is a terminal and the read takes a while
    (ReadProgress), True / False to force it on or off."""

    def __init__(self, path: str | pathlib.Path, progress: bool | None = None) -> None:
        self.path = check_readable(path)
        self.frames = 0
        self.last_timestamp: float | None = None
        self.stopped: str | None = None
        self.progress = progress

    def _open(self) -> can.io.generic.MessageReader:
        try:
            return can.LogReader(str(self.path))
        except Exception as exc:  # noqa: BLE001 - reader constructors raise anything on junk
            raise UserError(f"{self.path}: cannot open as a CAN log ({type(exc).__name__}: {exc})") from None

    def __iter__(self) -> Iterator[can.Message]:
        reader = self._open()
        bar = ReadProgress(self.path, self.progress)
        n = 0
        msg = None
        try:
            for msg in reader:
                n += 1
                if n % PROGRESS_EVERY == 0:
                    bar.update(reader, n)
                yield msg
        except Exception as exc:  # noqa: BLE001 - a corrupt file ends the stream, it never crashes
            self.stopped = f"{type(exc).__name__}: {exc}".strip()
        finally:
            bar.close()
            self.frames = n
            if msg is not None:
                self.last_timestamp = msg.timestamp
            if self.stopped is None:
                self.stopped = self._blf_truncation(reader)
            try:
                reader.stop()
            except Exception:  # noqa: BLE001
                pass

    def _blf_truncation(self, reader: object) -> str | None:
        """BLFReader stops silently at a cut; the BLF header knows the file's real size."""
        header_size = getattr(reader, "file_size", None)
        if not isinstance(reader, can.BLFReader) or not header_size:
            return None
        if _suffix(self.path)[1]:
            with gzip.open(self.path, "rb") as f:
                actual = sum(len(chunk) for chunk in iter(lambda: f.read(1 << 20), b""))
        else:
            actual = self.path.stat().st_size
        if actual < header_size:
            return f"file is truncated: {actual} of {header_size} bytes (BLF header)"
        return None

    def stop_line(self) -> str | None:
        """'reading stopped after frame N (t=...): why', or None when the file was read to its end."""
        if self.stopped is None:
            return None
        where = f"t={self.last_timestamp:.6f} s" if self.last_timestamp is not None else "no frame read"
        return f"{self.path}: reading stopped after frame {self.frames} ({where}): {self.stopped}"


def iter_bus(bus: can.BusABC, duration_s: float | None = None,
             on_tick: Callable[[], None] | None = None, tick_s: float = 1.0,
             clock: Callable[[], float] = time.monotonic) -> Iterator[can.Message]:
    """Frames received from a live bus until duration_s (None: until Ctrl-C), calling on_tick
    every tick_s seconds of wall time (for a refreshing display)."""
    start = clock()
    next_tick = start + tick_s
    end = None if duration_s is None else start + duration_s
    while True:
        now = clock()
        if end is not None and now >= end:
            return
        if on_tick is not None and now >= next_tick:
            on_tick()
            next_tick += tick_s * max(1, int((now - next_tick) // tick_s) + 1)
        wait = next_tick - now
        if end is not None:
            wait = min(wait, end - now)
        msg = bus.recv(timeout=max(0.0, min(wait, 0.1)))
        if msg is not None:
            yield msg


@dataclass
class StartInfo:
    """What :func:`start_at` skipped: frames before the first start frame (none if not found)."""

    name: str
    found: bool = False
    skipped: int = 0


def start_at(frames: Iterable[can.Message], arbitration_id: int, extended: bool, name: str,
             lookahead: int = 20_000) -> tuple[Iterator[can.Message], StartInfo]:
    """The frames from the first data frame with this ID on, and how many came before it.

    Why: hurohil nodes announce themselves (INIT status, Tick 0) until time starts with the first
    SimTick; those frames are not periodic and would read as repeated. Bounded memory: if the
    start frame is not among the first ``lookahead`` frames, nothing is skipped."""
    info = StartInfo(name)
    it = iter(frames)
    buf: list[can.Message] = []
    for msg in it:
        if (msg.arbitration_id == arbitration_id and msg.is_extended_id == extended
                and not msg.is_error_frame and not msg.is_remote_frame):
            info.found, info.skipped = True, len(buf)
            return itertools.chain((msg,), it), info
        buf.append(msg)
        if len(buf) >= lookahead:
            break
    return itertools.chain(buf, it), info
