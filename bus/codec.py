"""DBC codecs: encode/decode messages with cantools; bad frames become counted errors, never exceptions.

A node's loop calls :meth:`Codec.decode` on every frame it receives. A frame with an unknown ID, a
wrong length or a signal outside the DBC's min/max returns None and is counted in
:attr:`Codec.errors` (and logged, rate-limited), so that a malformed frame can never escape the loop.
"""
from __future__ import annotations

import logging
from collections import Counter
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterable, Mapping

import can
import cantools
from cantools.database.can import Database, Message

from bus.frame_timing import fd_dlc_length as _fd_dlc_length
from bus.fastcodec import FastMessageCodec, fast_codec_for
from dbc import hsrv_dbc_path

log = logging.getLogger(__name__)

UNKNOWN_ID = "unknown_id"
WRONG_LENGTH = "wrong_length"
OUT_OF_RANGE = "out_of_range"
UNDECODABLE = "undecodable"
ERROR_FRAME = "error_frame"
REMOTE_FRAME = "remote_frame"
ERROR_KINDS = (UNKNOWN_ID, WRONG_LENGTH, OUT_OF_RANGE, UNDECODABLE, ERROR_FRAME, REMOTE_FRAME)


class DbcLoadError(ValueError):
    """A DBC that cannot be read; the message names the file and the reason."""


def load_dbc(path: str | Path | None = None, strict: bool = True) -> Database:
    """Load a DBC (default: the shipped hsrv.dbc), turning any parser failure into one clear error."""
    path = Path(path) if path is not None else hsrv_dbc_path()
    if not path.is_file():
        raise DbcLoadError(f"{path}: no such DBC file")
    try:
        db = cantools.database.load_file(str(path), database_format="dbc", strict=strict)
    except Exception as exc:  # cantools raises many types (ParseError, UnicodeError, ValueError...)
        raise DbcLoadError(f"{path}: not a readable DBC ({type(exc).__name__}: {exc})") from None
    return db


def brs_of(message: Message, db: Database | None = None) -> bool:
    """Whether an FD message switches bit rate: its CANFD_BRS attribute, else the DBC's default
    for CANFD_BRS (when the database is given), else on. Classical frames never switch."""
    if not message.is_fd:
        return False
    attr = message.dbc.attributes.get("CANFD_BRS") if message.dbc is not None else None
    definition = getattr(attr, "definition", None)
    value: Any = attr.value if attr is not None else None
    if value is None and db is not None and db.dbc is not None:
        definition = db.dbc.attribute_definitions.get("CANFD_BRS")
        value = definition.default_value if definition is not None else None
    if value is None:
        return True
    choices = getattr(definition, "choices", None)
    if isinstance(value, int) and choices and 0 <= value < len(choices):
        value = choices[value]  # enum attributes come back as the index of the label
    return str(value).strip().lower() in ("1", "true", "on", "yes")


@dataclass
class _Limits:
    names: tuple[str, ...]
    lo: tuple[float, ...]
    hi: tuple[float, ...]


def _limits(message: Message) -> _Limits:
    sigs = [s for s in message.signals if s.minimum is not None or s.maximum is not None]
    return _Limits(tuple(s.name for s in sigs),
                   tuple(s.minimum if s.minimum is not None else float("-inf") for s in sigs),
                   tuple(s.maximum if s.maximum is not None else float("inf") for s in sigs))


class Codec:
    """Encode and decode the messages of one DBC, counting every frame that does not fit it."""

    def __init__(self, dbc: Database | str | Path | None = None, log_limit: int = 20, fast: bool = True) -> None:
        self.db: Database = dbc if isinstance(dbc, Database) else load_dbc(dbc)
        self._by_id: dict[tuple[int, bool], Message] = {
            (m.frame_id, m.is_extended_frame): m for m in self.db.messages}
        self._limits = {m.name: _limits(m) for m in self.db.messages}
        self._brs = {m.name: brs_of(m, self.db) for m in self.db.messages}
        self._fast = {m.name: fast_codec_for(m) for m in self.db.messages} if fast else {}
        self._limits_by_signal = {name: dict(zip(lim.names, zip(lim.lo, lim.hi))) for name, lim in self._limits.items()}
        self.errors: Counter[str] = Counter()
        self.errors_by_id: Counter[tuple[int, str]] = Counter()
        self.decoded = 0
        self._log_limit = log_limit

    def message(self, name: str) -> Message:
        return self.db.get_message_by_name(name)

    def fast_codec(self, name: str) -> "FastMessageCodec | None":
        """The generated codec of message `name` (None where cantools is used)."""
        return self._fast.get(name)

    def encode(self, name: str, signals: Mapping[str, Any]) -> can.Message:
        """A python-can frame for message `name`; raises on a programming error (unknown name or
        signal, value out of its DBC range): the sender must clip before it sends."""
        m = self.db.get_message_by_name(name)
        fc = self._fast.get(name)
        data = fc.encode(signals) if fc is not None else m.encode(dict(signals), scaling=True, padding=True, strict=True)
        return can.Message(arbitration_id=m.frame_id, is_extended_id=m.is_extended_frame,
                           is_fd=bool(m.is_fd), bitrate_switch=self._brs[name] and bool(m.is_fd),
                           data=data, dlc=len(data))

    def lookup(self, frame: can.Message) -> Message | None:
        return self._by_id.get((frame.arbitration_id, frame.is_extended_id))

    def decode(self, frame: can.Message) -> tuple[str, dict[str, float]] | None:
        """(message name, physical signal values), or None after counting why the frame is bad."""
        if frame.is_error_frame:
            return self._bad(frame, ERROR_FRAME, "error frame on the bus")
        if frame.is_remote_frame:
            return self._bad(frame, REMOTE_FRAME, "remote frame (the DBC defines data frames only)")
        m = self._by_id.get((frame.arbitration_id, frame.is_extended_id))
        if m is None:
            return self._bad(frame, UNKNOWN_ID, "no message with this ID in the DBC")
        data = bytes(frame.data)
        if len(data) != m.length:
            # an FD payload that is not a DLC size (e.g. 13 bytes) travels padded to the next one
            if not (m.is_fd and m.length < len(data) == _fd_dlc_length(m.length)):
                return self._bad(frame, WRONG_LENGTH, f"{m.name} has {len(data)} bytes, DBC says {m.length}")
            data = data[:m.length]
        fc = self._fast.get(m.name)
        if fc is not None:   # generated codec: the range check is part of it
            values, bad = fc.decode_checked(data)
            if bad is not None:
                lo, hi = self._limits_by_signal[m.name][bad]
                return self._bad(frame, OUT_OF_RANGE, f"{m.name}.{bad} = {values[bad]} outside [{lo}, {hi}]")
            self.decoded += 1
            return m.name, values
        try:
            values = m.decode(data, decode_choices=False, scaling=True, allow_truncated=False, allow_excess=False)
        except Exception as exc:  # noqa: BLE001 - any decoder failure is a counted bad frame
            return self._bad(frame, UNDECODABLE, f"{m.name}: {exc}")
        lim = self._limits[m.name]
        for n, lo, hi in zip(lim.names, lim.lo, lim.hi):
            v = values[n]
            if not lo - 1e-9 <= v <= hi + 1e-9:  # also catches NaN from float signals
                return self._bad(frame, OUT_OF_RANGE, f"{m.name}.{n} = {v} outside [{lo}, {hi}]")
        self.decoded += 1
        return m.name, values  # type: ignore[return-value]

    def _bad(self, frame: can.Message, kind: str, why: str) -> None:
        self.errors[kind] += 1
        self.errors_by_id[(frame.arbitration_id, kind)] += 1
        total = sum(self.errors.values())
        if total <= self._log_limit:
            log.warning("bad frame 0x%03X (%s): %s%s", frame.arbitration_id, kind, why,
                        "; further bad frames are only counted" if total == self._log_limit else "")
        return None

    @property
    def malformed(self) -> int:
        """Frames with a known ID that did not decode cleanly."""
        return self.errors[WRONG_LENGTH] + self.errors[OUT_OF_RANGE] + self.errors[UNDECODABLE]

    @property
    def unknown(self) -> int:
        return self.errors[UNKNOWN_ID]

    def error_summary(self) -> dict[str, int]:
        return {k: self.errors[k] for k in ERROR_KINDS}


def signal_names(codec: Codec, message: str, prefix: str = "") -> list[str]:
    """Signal names of a message, in DBC order, optionally only those with a prefix."""
    return [s.name for s in codec.message(message).signals if s.name.startswith(prefix)]


def pack_values(names: Iterable[str], values: Iterable[float]) -> dict[str, float]:
    """Signal dict from parallel names/values (arrays of joint quantities -> DBC signals)."""
    return dict(zip(names, (float(v) for v in values)))
