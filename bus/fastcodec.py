"""A faster codec for plain little-endian DBC messages, generated from the DBC and checked against cantools.

Why: a lockstep tick moves five to seven frames through each node, and cantools' general codec
costs 10-40 us per frame for these 12-16-signal messages (profiled: about half of a PC104 tick).
For a message whose signals are all little-endian integers (no multiplexing, no floats), the
payload read as one little-endian integer holds every raw value at its start bit, so a shift, a
mask and a sign fix per signal decode it, and the reverse encodes it. The code is generated per
message from cantools' own parse of the DBC (straight-line Python, one line per signal), range
checks only where the DBC's min/max is narrower than the raw range, and every fast codec is
compared with cantools on random payloads and values when it is built; a message that does not
qualify or does not match keeps cantools.
"""
from __future__ import annotations

import logging
import random
import struct
from typing import Any, Callable, Mapping

from cantools.database.can import Message, Signal

log = logging.getLogger(__name__)


def _raw_range(s: Signal) -> tuple[int, int]:
    return (-(1 << (s.length - 1)), (1 << (s.length - 1)) - 1) if s.is_signed else (0, (1 << s.length) - 1)


def _physical_range(s: Signal) -> tuple[float, float]:
    """The DBC's [min, max], or where one is missing, the end of what the raw bits can hold."""
    rlo, rhi = _raw_range(s)
    ends = (rlo * s.scale + s.offset, rhi * s.scale + s.offset)
    return (s.minimum if s.minimum is not None else min(ends),
            s.maximum if s.maximum is not None else max(ends))


def _is_identity(s: Signal) -> bool:
    return s.scale == 1 and s.offset == 0 and isinstance(s.scale, int)


_FORMATS = {8: "B", 16: "H", 32: "I", 64: "Q"}   # struct codes (unsigned; lower case = signed)


def _raw_expr(s: Signal, var: str) -> str:
    """Python expression of the raw integer of physical value `var` (round half to even, as cantools)."""
    return f"round(({var} - {float(s.offset)!r}) / {float(s.scale)!r})"


def _narrowed(s: Signal) -> bool:
    """Whether the DBC's [min, max] excludes some raw values (then it must be checked)."""
    lo, hi = _raw_range(s)
    plo, phi = sorted((lo * s.scale + s.offset, hi * s.scale + s.offset))
    return (s.minimum is not None and s.minimum > plo + 1e-12) or (s.maximum is not None and s.maximum < phi - 1e-12)


class FastMessageCodec:
    """Generated decode/encode of one message; build with :func:`fast_codec_for` (checks it)."""

    def __init__(self, message: Message) -> None:
        self.message = message
        self.length = message.length
        sigs = list(message.signals)
        used = 0
        for s in sigs:
            used |= ((1 << s.length) - 1) << s.start
        pad = ((1 << (8 * self.length)) - 1) & ~used   # cantools' padding=True: unused bits set
        self._pad = pad
        self._sigs = sigs
        self._env: dict[str, Any] = {"__builtins__": {"int": int, "round": round, "ValueError": ValueError}}
        # byte-aligned 8/16/32/64-bit signals (most of hsrv.dbc): one struct call packs or unpacks
        # the whole payload, instead of one big-integer shift per signal (~3x faster)
        self._aligned = all(s.start % 8 == 0 and s.length in _FORMATS for s in sigs)
        if self._aligned:
            self._layout()
        dec = ["def decode(data):", "    t = _unpack(data)" if self._aligned else
               "    raw = int.from_bytes(data, 'little')", "    bad = None"]
        enc = ["def encode(sig):"]
        names = []
        for i, s in enumerate(sigs):
            if self._aligned:
                dec.append(f"    v{i} = t[{self._slot[s.name]}]")
            else:
                dec.append(f"    v{i} = (raw >> {s.start}) & {(1 << s.length) - 1}")
                if s.is_signed:
                    dec.append(f"    if v{i} & {1 << (s.length - 1)}: v{i} -= {1 << s.length}")
            if not _is_identity(s):
                dec.append(f"    v{i} = v{i} * {float(s.scale)!r} + {float(s.offset)!r}")
            lo = float(s.minimum) if s.minimum is not None else float("-inf")
            hi = float(s.maximum) if s.maximum is not None else float("inf")
            if _narrowed(s):
                dec.append(f"    if bad is None and not ({lo!r} - 1e-9 <= v{i} <= {hi!r} + 1e-9): bad = {s.name!r}")
            enc.append(f"    v = sig[{s.name!r}]")
            enc.append(f"    if not ({lo!r} <= v <= {hi!r}): raise ValueError("
                       f"'{message.name}.{s.name} = %r outside [{lo}, {hi}]' % (v,))")
            enc.append(f"    r{i} = {'int(v)' if _is_identity(s) else _raw_expr(s, 'v')}")
            names.append(f"{s.name!r}: v{i}")
        dec.append("    return {" + ", ".join(names) + "}, bad")
        enc += self._pack_lines({s.name: f"r{i}" for i, s in enumerate(sigs)})
        ns = self._exec("\n".join(dec) + "\n" + "\n".join(enc))
        self.decode_checked: Callable[[bytes], tuple[dict[str, float], str | None]] = ns["decode"]
        self.encode: Callable[[Mapping[str, Any]], bytes] = ns["encode"]

    def _layout(self) -> None:
        """struct formats over the whole payload: a field per signal, a byte per unused byte."""
        at = {s.start // 8: s for s in self._sigs}
        signed, unsigned, self._slot, self._fill = ["<"], ["<"], {}, []
        byte, field = 0, 0
        while byte < self.length:
            s = at.get(byte)
            if s is None:
                signed.append("x")          # decode skips it
                unsigned.append("B")        # encode writes cantools' padding (all ones)
                self._fill.append(None)
                byte += 1
                continue
            c = _FORMATS[s.length]
            signed.append(c.lower() if s.is_signed else c)
            unsigned.append(c)
            self._slot[s.name] = field
            self._fill.append(s.name)
            field += 1
            byte += s.length // 8
        self._env["_unpack"] = struct.Struct("".join(signed)).unpack
        self._env["_pack"] = struct.Struct("".join(unsigned)).pack

    def _pack_lines(self, raw: dict[str, str]) -> list[str]:
        """The return statement(s) that pack raw integer expressions (by signal name) into bytes."""
        if self._aligned:
            length = {s.name: s.length for s in self._sigs}
            args = [f"{raw[n]} & {(1 << length[n]) - 1}" if n is not None else "255" for n in self._fill]
            return [f"    return _pack({', '.join(args)})"]
        out = [f"    acc = {self._pad}"]
        out += [f"    acc |= ({raw[s.name]} & {(1 << s.length) - 1}) << {s.start}" for s in self._sigs]
        return out + [f"    return acc.to_bytes({self.length}, 'little')"]

    def _exec(self, code: str) -> dict[str, Any]:
        ns: dict[str, Any] = {}
        exec(code, dict(self._env), ns)
        return ns

    def decode(self, data: bytes) -> dict[str, float]:
        return self.decode_checked(data)[0]

    def clipped_packer(self, order: list[str], positional: bool = False) -> Callable[..., bytes]:
        """A generated ``pack(values) -> bytes`` for a sender of sampled data (the plant's sensors).

        ``values`` are the signals in ``order`` (every signal once); with ``positional`` the
        packer takes them as separate arguments instead, ``pack(*values)`` (no list to build
        and index: the plant node's per-tick path). Unlike ``encode`` a value outside its DBC
        range saturates at the limit, and NaN reads the minimum (a sensor that blew up),
        instead of raising: a sensor's reading is clipped, not refused. Straight-line code per
        signal, as ``encode``: about 3x faster than a loop over the signals. Where the clipped
        range cannot leave the signal's raw range (every signal of hsrv.dbc) the raw value is
        packed without a mask, signed fields by a signed struct code (the same bytes)."""
        sig = {s.name: s for s in self.message.signals}
        if sorted(order) != sorted(sig):
            raise ValueError(f"{self.message.name}: packer order {order} does not match the DBC {sorted(sig)}")
        arg = [f"a{i}" for i in range(len(order))] if positional else [f"v[{i}]" for i in range(len(order))]
        lines = [f"def pack({', '.join(arg) if positional else 'v'}):"]
        fits: dict[str, bool] = {}
        for i, name in enumerate(order):
            s = sig[name]
            lo, hi = (float(v) for v in _physical_range(s))
            x = arg[i] if positional else "x"
            if not positional:
                lines.append(f"    x = {arg[i]}")
            lines.append(f"    if not {x} >= {lo!r}: {x} = {lo!r}")
            lines.append(f"    elif {x} > {hi!r}: {x} = {hi!r}")
            if _is_identity(s):
                raw = f"round({x})"
                ends = (round(lo), round(hi))
            elif float(s.offset) == 0.0:     # x - 0.0 is x (also -0.0): the same raw value
                raw = f"round({x} / {float(s.scale)!r})"
                ends = (round(lo / float(s.scale)), round(hi / float(s.scale)))
            else:
                raw = _raw_expr(s, x)
                ends = (round((lo - float(s.offset)) / float(s.scale)), round((hi - float(s.offset)) / float(s.scale)))
            rlo, rhi = _raw_range(s)
            fits[name] = rlo <= min(ends) and max(ends) <= rhi   # round and /scale are monotonic
            lines.append(f"    r{i} = {raw}")
        lines += self._clipped_pack_lines({name: f"r{i}" for i, name in enumerate(order)}, fits)
        ns = self._exec("\n".join(lines))
        return ns["pack"]

    def _clipped_pack_lines(self, raw: dict[str, str], fits: dict[str, bool]) -> list[str]:
        """_pack_lines for raw values known to lie in their signal's raw range where `fits`."""
        if self._aligned:
            codes, args = ["<"], []
            for n in self._fill:
                if n is None:
                    codes.append("B")
                    args.append("255")
                    continue
                s = next(x for x in self._sigs if x.name == n)
                c = _FORMATS[s.length]
                if fits[n]:
                    codes.append(c.lower() if s.is_signed else c)
                    args.append(raw[n])
                else:
                    codes.append(c)
                    args.append(f"{raw[n]} & {(1 << s.length) - 1}")
            self._env["_pack_clipped"] = struct.Struct("".join(codes)).pack
            return [f"    return _pack_clipped({', '.join(args)})"]
        terms = [str(self._pad)]
        for s in self._sigs:
            r = raw[s.name] if fits[s.name] and not s.is_signed else f"({raw[s.name]} & {(1 << s.length) - 1})"
            terms.append(f"({r} << {s.start})" if s.start else r)
        return [f"    return ({' | '.join(terms)}).to_bytes({self.length}, 'little')"]


def _qualifies(message: Message) -> bool:
    return (not message.is_multiplexed() and bool(message.signals)
            and all(s.byte_order == "little_endian" and not s.is_float and not s.is_multiplexer
                    and s.multiplexer_ids is None for s in message.signals))


def _random_values(message: Message, rng: random.Random) -> dict[str, float]:
    out = {}
    for s in message.signals:
        lo, hi = _physical_range(s)
        v = round((rng.uniform(lo, hi) - s.offset) / s.scale) * s.scale + s.offset
        v = min(max(v, lo), hi)
        out[s.name] = int(v) if _is_identity(s) else v
    return out


def fast_codec_for(message: Message, trials: int = 64) -> FastMessageCodec | None:
    """A FastMessageCodec equal to cantools on `trials` random payloads and values, or None."""
    if not _qualifies(message):
        return None
    try:
        fast = FastMessageCodec(message)
        rng = random.Random(message.frame_id)
        for _ in range(trials):
            data = bytes(rng.getrandbits(8) for _ in range(message.length))
            ref = message.decode(data, decode_choices=False, scaling=True)
            got = fast.decode(data)
            if ref.keys() != got.keys() or any(
                    abs(float(ref[k]) - float(got[k])) > 1e-9 * max(1.0, abs(float(ref[k]))) for k in ref):
                raise AssertionError(f"decode differs: {ref} != {got}")
            values = _random_values(message, rng)
            if fast.encode(values) != message.encode(values, scaling=True, padding=True, strict=True):
                raise AssertionError(f"encode differs for {values}")
    except Exception as exc:  # noqa: BLE001 - any disagreement keeps cantools for this message
        log.info("%s: no fast codec (%s); using cantools", message.name, exc)
        return None
    return fast
