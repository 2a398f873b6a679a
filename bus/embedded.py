"""hurohil's embedded cross-process virtual CAN bus: python-can interface ``hurohil``.

Why: many kernels (this machine's, containers, Macs, CI) have no SocketCAN/vcan, and the
alternatives measured in DESIGN section 4 are slow, lossy or leave the machine. This bus needs
no daemon, no root and no network. Open it like any python-can bus::

    can.Bus(interface="hurohil", channel="hsrv", receive_own_messages=False)
    python -m can.logger -i hurohil -c hsrv

How it works: every bus instance binds one Unix datagram socket file in
``<runtime dir>/<channel>/`` (its "door"). A bus that finds a new door in the channel directory
makes a ``socketpair(AF_UNIX, SOCK_DGRAM)`` and hands the receiving end through the door
(SCM_RIGHTS); from then on ``send()`` writes each frame once into every such pair. Why pairs and
not ``sendto(door)``: the kernel caps an unconnected datagram socket's queue at
``net.unix.max_dgram_qlen`` (10 frames by default), but not a connected pair's, which is bounded
by the sender's SO_SNDBUF instead (asked for 1 MiB: a few thousand frames, fewer where
``net.core.wmem_max`` is small). So bursts and short stalls of a receiver cost no back-pressure,
and each sender's frames arrive in order. The receiving bus waits on one epoll descriptor
(``fileno()``) over its door, its pairs and its own-echo pair, and serves ready pairs round-robin.

Runtime directory: ``$HUROHIL_BUS_DIR`` if set, else ``$XDG_RUNTIME_DIR/hurohil`` when that
directory is ours, else ``/tmp/hurohil-<uid>``; it and each channel directory are mode 0700 and
must be owned by the current user (checked; never followed through a symlink).

Delivery rules (tested in tests/test_embedded_bus*.py):

- every other bus on the channel gets each frame; the sender gets its own frames only with
  ``receive_own_messages=True``, then flagged ``is_rx=False`` (like socketcan). Frames of one
  sender keep their order; frames of different senders have no global order (vcan has one);
- a frame's ``timestamp`` is the wall clock (``time.time()``) when it was sent, the same at
  every receiver and on the own echo, as vcan stamps a frame in the sender's write: it says when
  the frame was on the bus, not how late a receiver read it (a recorder may read in batches);
- a bus opened with ``fd=False`` neither sends nor receives CAN FD frames (like a classical
  socketcan socket);
- peers are discovered by re-listing the channel directory only when its mtime changed (checked
  at most every ``_RESCAN_S``), and for a short while after any change, because directory mtimes
  are coarse. A new bus pairs with every existing one when it opens, and a bus pairs back at
  once with a bus whose pair it accepts, so replies to a newcomer always reach it; but a frame
  an older bus sends within ``_RESCAN_S`` of a newcomer's arrival, before hearing from it, may
  miss it (a late joiner). ``peers()`` forces a re-scan, for callers that must know who listens;
- a peer that crashed leaves a stale door: handing it a pair fails with ECONNREFUSED, or sending
  into its pair does; the file is removed and the channel goes on;
- a full receiver (its pair is full: it has not read for a while): ``send()`` waits up to
  ``timeout`` seconds (default ``send_timeout``, 50 ms; ``None`` never means forever here) for
  room, then drops the frame for that peer, counts it and logs a rate-limited warning. (python-can
  would raise on a send timeout; on a broadcast bus one full receiver must not fail the send for
  the others, so this bus counts instead.) A peer
  that timed out is marked congested and further frames to it are dropped without waiting until
  it reads again, so one stuck receiver cannot slow the channel down for the others. ``stats``
  shows the counters and ``shutdown()`` logs the drops;
- python-can filters (``can_filters``, ``set_filters``) work as on any bus, and are also
  published to the senders (``<door>.flt``, see "receive filters" below) so that a sender skips a
  bus for frames its filters reject, the way a SocketCAN socket with CAN_RAW_FILTER is never
  woken for them: a node that wants 2 of the channel's IDs no longer wakes for all of them. Once
  ``set_filters()`` returns, every frame sent afterwards is checked against the new filters; a frame
  already in flight is still filtered by the receiver, so nothing that passes is lost.
  ``filter_at_sender=False`` keeps the old receiver-only filtering.

Latency (benchmarks/bus_throughput.py, this 2-core VM, 5 kHz, both sides SCHED_FIFO): p50 27-31
us one-way, p99 65-180 us in runs where the machine did not stall. The tail is not the bus, and
the script shows where it comes from: without SCHED_FIFO, runqueue wait behind other processes
(75-90 % of the late frames; other hurohil nodes run SCHED_FIFO); with it, stalls of the VM that
delay the sender's own timer wake-ups just as much (1-5 ms, steal time; a SCHED_FIFO busy loop
alone here loses 1-3 ms about ten times a second); garbage collection never ran in the loops.
Placement matters on a VM: with sender and receiver pinned to one CPU, a frame never waits for a
second vCPU to be scheduled, and under 12-24 % steal p99 fell from 1-4 ms to 190-430 us. The opt-in ``spin_us`` (python-can config key ``spin_us``, capped at 1 ms)
makes ``recv()`` poll for that long before it sleeps in epoll: it only helps frames that arrive
within the spin, and costs the core meanwhile (spin 100 us at 5 kHz: the same p99 at 4x the CPU;
a spin longer than the frame period, i.e. never sleeping: p50 -10 us, but at SCHED_FIFO it runs
into the kernel's RT throttling and other real-time nodes, p99 up to 40 ms). The nodes leave it off.
"""
from __future__ import annotations

import array
import atexit
import logging
import mmap
import os
import select
import socket
import stat
import struct
import threading
import time
import uuid
import weakref
from typing import Any

import can
from can.bus import BusState, CanProtocol

LOG = logging.getLogger(__name__)

INTERFACE = "hurohil"
DEFAULT_SEND_TIMEOUT_S = 0.05
_SOCK_SUFFIX = ".sock"
_BUF_BYTES = 1024 * 1024              # SO_SNDBUF asked for a pair; the kernel caps it at wmem_max
_RESCAN_S = 0.002                     # at most one channel-directory stat per this interval
_MTIME_SETTLE_NS = 100_000_000        # re-list for this long after a change (coarse mtimes)
_RETRY_S = 0.02                       # retry a door that was full (its bus is not reading)
_WARN_EVERY_S = 1.0
_SUN_PATH_MAX = 107
_RECV_RESCAN_S = 0.1                  # a receiving bus re-checks the directory at most this often
_FAIR_BATCH = 64                      # frames served before looking for newly ready pairs
_SPIN_MAX_US = 1000.0                 # cap on spin_us: a spin is a bounded wait, never a busy loop
_FLT_SUFFIX = ".flt"                  # a bus's published receive filters, next to its door

# Wire format: u32 arbitration id, u8 flags, u8 dlc, u8 magic, f64 send time (time.time(), s),
# then the payload bytes. The magic names the format (0xC7 was the same without the send time):
# a bus of another format is counted malformed, not misread.
_HDR = struct.Struct("<IBBBd")
_HDR_LEN = _HDR.size
_MAGIC = 0xC8
_F_EXT, _F_RTR, _F_ERR, _F_FD, _F_BRS, _F_ESI, _F_OWN = 1, 2, 4, 8, 16, 32, 64
_MAX_DGRAM = _HDR_LEN + 64
# flags byte -> (extended, remote, error, fd, brs, esi, is_rx), precomputed for the receive path
_FLAG_TABLE = tuple(
    (bool(f & _F_EXT), bool(f & _F_RTR), bool(f & _F_ERR), bool(f & _F_FD), bool(f & _F_BRS),
     bool(f & _F_ESI), not f & _F_OWN) for f in range(256))
_HELLO = b"HUROHIL-PAIR1 "            # + sender's socket name; carries the pair's receiving end
_BYE = b"HUROHIL-BYE1"                # last datagram on a pair of a bus that shut down cleanly


class EmbeddedBusError(can.CanInitializationError):
    """The embedded bus cannot be opened; the message says why and how to mend it."""


def runtime_dir() -> str:
    """The per-user directory holding one sub-directory per channel (not created here)."""
    explicit = os.environ.get("HUROHIL_BUS_DIR")
    if explicit:
        return explicit
    xdg = os.environ.get("XDG_RUNTIME_DIR")
    if xdg:
        try:
            st = os.stat(xdg)
            if st.st_uid == os.getuid() and stat.S_ISDIR(st.st_mode):
                return os.path.join(xdg, "hurohil")
        except OSError:
            pass
    return os.path.join("/tmp", f"hurohil-{os.getuid()}")


def _private_dir(path: str) -> None:
    """Create ``path`` mode 0700 if missing; refuse it unless it is our own private directory."""
    try:
        os.mkdir(path, 0o700)
    except FileExistsError:
        pass
    except OSError as exc:
        raise EmbeddedBusError(f"cannot create bus directory {path}: {exc.strerror}; "
                               "set HUROHIL_BUS_DIR to a writable directory") from None
    st = os.lstat(path)
    if not stat.S_ISDIR(st.st_mode):
        raise EmbeddedBusError(f"{path} is not a directory (symlink or file); remove it or set HUROHIL_BUS_DIR")
    if st.st_uid != os.getuid():
        raise EmbeddedBusError(f"bus directory {path} belongs to uid {st.st_uid}, not to you "
                               f"(uid {os.getuid()}); remove it or set HUROHIL_BUS_DIR")
    if stat.S_IMODE(st.st_mode) != 0o700:
        os.chmod(path, 0o700)


def _validate_channel(channel: Any) -> str:
    name = "hsrv" if channel is None else str(channel)
    if not name or name in (".", "..") or "/" in name or "\0" in name or len(name) > 48:
        raise EmbeddedBusError(f"bad embedded-bus channel {name!r}: use 1-48 characters, no '/' "
                               "(e.g. -c hsrv)")
    return name


def _is_live_socket(path: str) -> bool | None:
    """True: a bus listens there; False: stale (nobody bound); None: not a socket / vanished."""
    probe = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    try:
        probe.connect(path)
        return True
    except ConnectionRefusedError:
        return False
    except OSError:
        return None
    finally:
        probe.close()


# ------------------------------------------------------- receive filters, published to senders
# A bus with can_filters publishes them in a small shared file (its "filter board", <door stem>.flt,
# mmap'ed by every peer) so that senders skip it for frames it would drop, as a SocketCAN socket
# with CAN_RAW_FILTER is never woken for them. Layout: u32 sequence (odd while being written: a
# seqlock), u32 entry count (_FLT_ALL: no filters, accept everything), then count entries of
# (u32 id, u32 mask, u8 kinds: 1 = standard frames, 2 = extended frames). The receiver keeps
# applying python-can's filters after recv(), so a frame sent before a sender saw an update is
# still filtered correctly; a board a sender cannot read means "accept everything". The seqlock
# relies on the stores of one writer becoming visible in order, as on x86-64 (TSO), this
# project's machine; on weaker memory models a sender reading a board mid-update could skip a
# frame the new filters pass (the window is one set_filters() call).
_FLT_HDR = struct.Struct("<II")
_FLT_ENT = struct.Struct("<IIB3x")
_FLT_ALL = 0xFFFFFFFF
_FLT_MAX = 256                        # more filters than this: published as "accept everything"
_FLT_SIZE = 4096
_U32 = 0xFFFFFFFF


def _compile_filters(filters: Any) -> tuple[tuple[int, int, int], ...] | None:
    """python-can filters as board entries (id, mask, kinds), exactly ``BusABC._matches_filters``.

    A frame passes if any filter matches: ``(arbitration_id ^ can_id) & can_mask == 0`` and, when
    the filter has ``extended``, ``extended == is_extended_id``. Wire IDs are u32, so the mask's
    higher bits only decide whether a filter can match at all. None: accept everything (no
    filters, or filters this bus cannot represent; the receiver then filters alone, as before).
    """
    if not filters:
        return None
    out = []
    try:
        for f in filters:
            can_id, mask = f["can_id"], f["can_mask"]
            if not isinstance(can_id, int) or not isinstance(mask, int):
                return None
            if "extended" in f:
                ext = f["extended"]
                kinds = (0 if ext != False else 1) | (0 if ext != True else 2)  # noqa: E712
            else:
                kinds = 3
            if kinds == 0 or (can_id & mask & ~_U32):
                continue  # matches no frame with a u32 ID
            mask32 = mask & _U32
            out.append((can_id & mask32, mask32, kinds))
    except Exception:  # noqa: BLE001 - odd filter objects: let python-can judge them in recv()
        return None
    if len(out) > _FLT_MAX:
        return None
    return tuple(out)


def _entries_match(entries: tuple[tuple[int, int, int], ...], arb_id: int, ext: bool) -> bool:
    kind = 2 if ext else 1
    for can_id, mask, kinds in entries:
        if kinds & kind and arb_id & mask == can_id:
            return True
    return False


def _exact_sets(entries: tuple[tuple[int, int, int], ...] | None) -> dict[int, tuple[int, frozenset[int]]] | None:
    """{kind (1 standard, 2 extended): (mask, ids)} when all the filters for a kind share one mask,
    so that a frame passes iff ``arbitration_id & mask in ids`` (_entries_match in one lookup);
    None when they do not or there are no filters. A kind no filter names passes nothing."""
    if entries is None:
        return None
    sets: dict[int, tuple[int, set[int]]] = {}
    for can_id, mask, kinds in entries:
        for kind in (1, 2):
            if kinds & kind:
                have = sets.setdefault(kind, (mask, set()))
                if have[0] != mask:
                    return None
                have[1].add(can_id)
    return {k: (m, frozenset(ids)) for k, (m, ids) in sets.items()}


def _read_board(board: mmap.mmap) -> tuple[bytes, tuple[tuple[int, int, int], ...] | None]:
    """(sequence bytes, entries) of a peer's filter board; a torn or odd board: accept all."""
    for _ in range(8):
        seq = board[0:4]
        if seq[0] & 1:
            continue
        count = _FLT_HDR.unpack_from(board, 0)[1]
        if count == _FLT_ALL or count > _FLT_MAX:
            entries = None
        else:
            entries = tuple(_FLT_ENT.iter_unpack(board[8:8 + count * _FLT_ENT.size]))
        if board[0:4] == seq:
            return seq, entries
    return board[0:4], None  # a writer mid-update (or died in it): send everything for now


class _Peer:
    """Another bus on the channel, as we send to it: our end of a pair whose other end it holds."""

    __slots__ = ("name", "path", "sock", "send", "fileno", "dropped", "congested", "board", "seq",
                 "accept", "cache", "skipped")

    def __init__(self, name: str, path: str, sock: socket.socket) -> None:
        self.name = name
        self.path = path
        self.sock = sock
        self.send = sock.send
        self.fileno = sock.fileno()
        self.dropped = 0
        self.congested = False
        self.board: mmap.mmap | None = None  # its published filters (None: it accepts everything)
        self.seq = b""
        self.accept: tuple[tuple[int, int, int], ...] | None = None
        self.cache: dict[int, bool] = {}     # (arbitration id << 1 | extended) -> passes
        self.skipped = 0                     # frames not sent because its filters reject them
        try:
            fd = os.open(path[:-len(_SOCK_SUFFIX)] + _FLT_SUFFIX, os.O_RDONLY | os.O_NOFOLLOW)
        except OSError:
            return  # an older bus, or one that is leaving
        try:
            if os.fstat(fd).st_size >= _FLT_SIZE:
                self.board = mmap.mmap(fd, _FLT_SIZE, access=mmap.ACCESS_READ)
        except OSError:
            pass
        finally:
            os.close(fd)

    def reload(self) -> None:
        self.seq, self.accept = _read_board(self.board)
        self.cache = {}

    def close(self) -> None:
        self.sock.close()
        if self.board is not None:
            try:
                self.board.close()
            except (BufferError, OSError):
                pass
            self.board = None


class EmbeddedBus(can.BusABC):
    """Cross-process virtual CAN FD bus over Unix datagram sockets (python-can interface ``hurohil``).

    :param channel: channel name (default ``hsrv``); buses on the same channel hear each other.
    :param receive_own_messages: also deliver this bus's own frames to it (``is_rx=False``).
    :param fd: CAN FD mode (default True); with False, FD frames are neither sent nor received.
    :param send_timeout: seconds ``send()`` waits for a full receiver when no ``timeout`` is given.
    :param spin_us: opt-in, microseconds ``recv()`` keeps polling (non-blocking) before it sleeps
        in epoll when nothing is ready (default 0: sleep at once). A spin burns its core for up to
        that long on every idle ``recv()``; see the module doc for what it buys on a VM.
    :param filter_at_sender: publish ``can_filters`` to the senders on the channel so that they
        skip this bus for frames it would drop (default True; False: filter after recv() only).
    :param bitrate, data_bitrate: accepted for compatibility; this bus does not time frames.
    """

    def __init__(self, channel: Any = None, can_filters: can.typechecking.CanFilters | None = None,
                 receive_own_messages: bool = False, fd: bool = True,
                 send_timeout: float = DEFAULT_SEND_TIMEOUT_S, spin_us: float = 0.0,
                 filter_at_sender: bool = True, bitrate: int | None = None, data_bitrate: int | None = None, **kwargs: Any) -> None:
        self.channel = _validate_channel(channel)
        try:  # python-can config files hand every value over as a string
            self._spin_s = min(max(float(spin_us), 0.0), _SPIN_MAX_US) * 1e-6
        except (TypeError, ValueError):
            raise EmbeddedBusError(f"bad spin_us {spin_us!r}: give microseconds, 0..{_SPIN_MAX_US:g}") from None
        self.channel_info = f"hurohil embedded bus, channel {self.channel!r}"
        self._fd = bool(fd) if fd is not None else True
        self._can_protocol = CanProtocol.CAN_FD if self._fd else CanProtocol.CAN_20
        self._send_timeout = float(send_timeout)
        self.bitrate = bitrate
        self.data_bitrate = data_bitrate
        self._lock = threading.Lock()      # send side: peers, counters, scanning
        self._in_lock = threading.Lock()   # receive side: incoming pairs and the epoll set
        self._peers: dict[str, _Peer] = {}
        self._peer_list: list[_Peer] = []  # snapshot of _peers.values() for the send loop
        self._retry: dict[str, float] = {}  # door name -> monotonic time to try again
        self._sent = self._received = self._delivered = self._malformed = self._stale_removed = 0
        self._gone_dropped = 0  # drops counted for peers that have since left
        self._own_dropped = 0
        self._warned_at = 0.0
        self._unwarned = 0
        self._sock: socket.socket | None = None
        self._ep: select.epoll | None = None
        self._path = ""
        # receive side: fd -> (sender name, socket); ready list of (fd, recv) served round-robin
        self._in: dict[int, tuple[str, socket.socket]] = {}
        self._in_gone: set[int] = set()
        self._ready: list[tuple[int, Any]] = []
        self._ri = 0
        self._served = 0

        base = runtime_dir()
        _private_dir(base)
        self._dir = os.path.join(base, self.channel)
        self._pid = os.getpid()
        self._name = f"{self._pid}-{uuid.uuid4().hex[:10]}{_SOCK_SUFFIX}"
        self._path = os.path.join(self._dir, self._name)
        if len(os.fsencode(self._path)) > _SUN_PATH_MAX:
            raise EmbeddedBusError(f"socket path {self._path} is longer than the {_SUN_PATH_MAX} bytes a "
                                   "Unix socket allows; use a shorter channel or HUROHIL_BUS_DIR")
        self._board_path = self._path[:-len(_SOCK_SUFFIX)] + _FLT_SUFFIX
        self._board: mmap.mmap | None = None
        self._filter_at_sender = bool(filter_at_sender) and filter_at_sender not in ("0", "false", "False")
        self._own_accept: tuple[tuple[int, int, int], ...] | None = None
        self._accept_sets: dict[int, tuple[int, frozenset[int]]] | None = None   # see _exact_sets
        self._skipped_gone = 0
        door = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        for attempt in range(5):  # the channel dir can be rmdir'ed by a leaving peer in between
            _private_dir(self._dir)
            try:
                self._open_board()  # before the door: a peer that finds the door finds the board
                door.bind(self._path)
                break
            except FileNotFoundError:
                if attempt == 4:
                    door.close()
                    self._close_board()
                    raise EmbeddedBusError(f"cannot bind {self._path}: directory keeps vanishing") from None
            except OSError as exc:
                door.close()
                self._close_board()
                raise EmbeddedBusError(f"cannot bind {self._path}: {exc.strerror}") from None
        door.setblocking(False)
        self._sock = door
        self._door_fd = door.fileno()
        self._ctl = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)  # hands pairs to doors
        self._ctl.setblocking(False)
        self._ep = select.epoll()
        self._ep.register(self._door_fd, select.EPOLLIN)
        self._own_tx: socket.socket | None = None
        if receive_own_messages:
            tx, rx = self._make_pair()
            self._own_tx = tx
            self._add_incoming(self._name, rx)
        self._dir_mtime = -1
        self._dir_ino = -1
        self._scanned_ns = 0
        self._next_check = 0.0
        self._next_recv_check = 0.0
        with self._lock:
            self._rescan(force=True)
        super().__init__(channel=self.channel, can_filters=can_filters, **kwargs)
        _OPEN_BUSES.add(self)

    # ---------------------------------------------------------------- filters
    def _open_board(self) -> None:
        """Create our filter board (mode 0600, "accept everything"); without one, peers send all."""
        if self._board is not None:
            return
        try:
            fd = os.open(self._board_path, os.O_RDWR | os.O_CREAT | os.O_EXCL | os.O_NOFOLLOW, 0o600)
        except FileNotFoundError:
            raise
        except OSError as exc:
            LOG.info("no filter board %s (%s): senders will not skip this bus", self._board_path, exc)
            return
        try:
            os.ftruncate(fd, _FLT_SIZE)
            self._board = mmap.mmap(fd, _FLT_SIZE)
            _FLT_HDR.pack_into(self._board, 0, 0, _FLT_ALL)
        except OSError:
            self._close_board()
        finally:
            os.close(fd)

    def _close_board(self) -> None:
        if self._board is not None:
            self._board.close()
            self._board = None
        try:
            os.unlink(self._board_path)
        except OSError:
            pass

    def _apply_filters(self, filters: can.typechecking.CanFilters | None) -> None:
        """python-can's hook (set_filters, and can_filters at open): publish them to the senders.

        Returns once the board is updated: every frame a peer sends from then on is checked
        against the new filters. The receive side applies python-can's filters as well.
        """
        entries = _compile_filters(filters)
        self._own_accept = entries
        self._accept_sets = _exact_sets(entries)
        board = self._board
        if board is None:
            return
        if not self._filter_at_sender:
            entries = None
        with self._lock:
            seq = _FLT_HDR.unpack_from(board, 0)[0]
            struct.pack_into("<I", board, 0, (seq + 1) & _U32 | 1)  # odd: being written
            if entries is None:
                struct.pack_into("<I", board, 4, _FLT_ALL)
            else:
                struct.pack_into("<I", board, 4, len(entries))
                for i, entry in enumerate(entries):
                    _FLT_ENT.pack_into(board, 8 + i * _FLT_ENT.size, *entry)
            struct.pack_into("<I", board, 0, (seq + 2) & _U32 & ~1)

    # ------------------------------------------------------------------ peers
    @staticmethod
    def _make_pair() -> tuple[socket.socket, socket.socket]:
        tx, rx = socket.socketpair(socket.AF_UNIX, socket.SOCK_DGRAM)
        try:
            tx.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, _BUF_BYTES)
        except OSError:
            pass
        tx.setblocking(False)
        rx.setblocking(False)
        return tx, rx

    def _connect(self, name: str) -> _Peer | None:
        """Hand a new pair to the bus behind door ``name``; None if it is stale, gone or full."""
        path = os.path.join(self._dir, name)
        tx, rx = self._make_pair()
        try:
            self._ctl.sendmsg([_HELLO + self._name.encode()],
                              [(socket.SOL_SOCKET, socket.SCM_RIGHTS, array.array("i", [rx.fileno()]))],
                              0, path)
        except BlockingIOError:  # its door is full: that bus is not reading; try again later
            tx.close()
            self._retry[name] = time.monotonic() + _RETRY_S
            return None
        except ConnectionRefusedError:  # stale: its bus died without unlinking
            tx.close()
            self._remove_stale(path)
            return None
        except OSError:
            tx.close()
            return None
        finally:
            rx.close()  # the fd in flight keeps its own reference
        self._retry.pop(name, None)
        return _Peer(name, path, tx)

    def _remove_stale(self, path: str) -> None:
        if _is_live_socket(path) is False:
            try:
                os.unlink(path)
                self._stale_removed += 1
                LOG.info("removed stale socket %s of a bus that died", path)
            except OSError:
                pass
            try:
                os.unlink(path[:-len(_SOCK_SUFFIX)] + _FLT_SUFFIX)
            except OSError:
                pass

    def _drop_peer(self, peer: _Peer, stale: bool) -> None:
        if self._peers.pop(peer.name, None) is None:
            return
        self._peer_list = list(self._peers.values())
        self._gone_dropped += peer.dropped
        self._skipped_gone += peer.skipped
        peer.close()
        if stale:
            self._remove_stale(peer.path)

    def _rescan(self, force: bool = False) -> None:
        """Re-list the channel directory if it changed (or changed recently: mtimes are coarse).

        Caller holds ``self._lock``. Also accepts pairs waiting at our door, so that a bus that
        only sends still takes the pairs others hand it (else its door would fill up).
        """
        if self._sock is None:
            return
        self._accept_pairs()
        try:
            st = os.stat(self._dir)
        except OSError:
            return
        now_ns = time.time_ns()
        retry_due = bool(self._retry) and min(self._retry.values()) <= time.monotonic()
        if (not force and not retry_due and st.st_mtime_ns == self._dir_mtime and st.st_ino == self._dir_ino
                and self._scanned_ns - st.st_mtime_ns > _MTIME_SETTLE_NS):
            return
        self._dir_mtime, self._dir_ino, self._scanned_ns = st.st_mtime_ns, st.st_ino, now_ns
        try:
            names = {n for n in os.listdir(self._dir) if n.endswith(_SOCK_SUFFIX) and n != self._name}
        except OSError:
            return
        self._prune_incoming(names)
        for name in list(self._peers):
            if name not in names:
                self._drop_peer(self._peers[name], stale=False)
        for name in list(self._retry):
            if name not in names:
                del self._retry[name]
        now = time.monotonic()
        for name in names:
            if name not in self._peers and self._retry.get(name, 0.0) <= now:
                peer = self._connect(name)
                if peer is not None:
                    self._peers[name] = peer
        self._peer_list = list(self._peers.values())

    def peers(self) -> list[str]:
        """Socket names of the other buses on the channel that this bus sends to, re-scanned now."""
        with self._lock:
            self._rescan(force=True)
            return sorted(self._peers)

    # ---------------------------------------------------------- incoming pairs
    def _add_incoming(self, name: str, sock: socket.socket) -> None:
        with self._in_lock:
            if self._ep is None:
                sock.close()
                return
            for fd, (old, _s) in list(self._in.items()):
                if old == name:  # that bus re-paired with us: retire the old pair once drained
                    self._in_gone.add(fd)
            fd = sock.fileno()
            self._in[fd] = (name, sock)
            self._ep.register(fd, select.EPOLLIN)

    def _close_incoming(self, fd: int, sock: socket.socket | None = None) -> None:
        """Close incoming pair ``fd`` (only if it still is ``sock``: fd numbers get reused)."""
        with self._in_lock:
            entry = self._in.get(fd)
            if entry is None or (sock is not None and entry[1] is not sock):
                return
            del self._in[fd]
            self._in_gone.discard(fd)
            if self._ep is not None:
                try:
                    self._ep.unregister(fd)
                except (OSError, ValueError):
                    pass
            entry[1].close()

    def _accept_pairs(self) -> None:
        """Take every pair waiting at our door (datagrams with SCM_RIGHTS). Caller holds _lock."""
        door = self._sock
        if door is None:
            return
        anc_size = socket.CMSG_SPACE(4 * 4)
        while True:
            try:
                data, anc, _flags, _addr = door.recvmsg(256, anc_size)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                return
            fds = array.array("i")
            for level, kind, payload in anc:
                if level == socket.SOL_SOCKET and kind == socket.SCM_RIGHTS:
                    fds.frombytes(payload[:len(payload) - len(payload) % fds.itemsize])
            name = data[len(_HELLO):].decode(errors="replace") if data.startswith(_HELLO) else ""
            if len(fds) != 1 or not name.endswith(_SOCK_SUFFIX) or "/" in name:
                self._malformed += 1
                for fd in fds:
                    os.close(fd)
                continue
            try:
                sock = socket.socket(fileno=fds[0])
            except OSError:
                os.close(fds[0])
                self._malformed += 1
                continue
            if sock.family != socket.AF_UNIX or sock.type != socket.SOCK_DGRAM:
                sock.close()
                self._malformed += 1
                continue
            sock.setblocking(False)
            self._add_incoming(name, sock)
            if name not in self._peers and name != self._name:
                # it knows us before we know it: pair back now, so that whatever we send after
                # reading its frames reaches it (a reply is never lost to the re-scan interval)
                peer = self._connect(name)
                if peer is not None:
                    self._peers[name] = peer
                    self._peer_list = list(self._peers.values())

    def _prune_incoming(self, live: set[str]) -> None:
        """Close drained pairs whose sender left (its door is not in ``live``, or it re-paired).

        ``live`` must be listed after the door was last drained: a pair accepted then has a door.
        """
        for fd, (name, sock) in list(self._in.items()):
            if name == self._name:
                continue
            if name in live and fd not in self._in_gone:
                continue
            try:
                sock.recv(1, socket.MSG_PEEK)
            except BlockingIOError:
                self._close_incoming(fd, sock)  # nothing left to read from it
                continue
            except OSError:
                self._close_incoming(fd, sock)
                continue
            self._in_gone.add(fd)  # still has frames: closed once drained

    # ------------------------------------------------------------------- send
    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        """Deliver ``msg`` to every other bus on the channel (see the module doc for full receivers).

        :param timeout: seconds to wait for a full receiver; None: the bus's ``send_timeout``.
        :raises can.CanOperationError: on a closed bus, a payload over 64 bytes, or an FD frame
            on a bus opened with ``fd=False``.
        """
        if self._sock is None:
            raise can.CanOperationError("send() on a shut-down hurohil bus")
        is_fd = msg.is_fd
        data = msg.data
        size = len(data)
        if size > 8 and (size > 64 or not is_fd):
            raise can.CanOperationError(f"{size}-byte payload does not fit a "
                                        f"{'CAN FD' if is_fd else 'classical CAN'} frame")
        if is_fd and not self._fd:
            raise can.CanOperationError("CAN FD frame sent on a hurohil bus opened with fd=False")
        flags = (msg.is_extended_id | (msg.is_remote_frame << 1) | (msg.is_error_frame << 2)
                 | (is_fd << 3) | (msg.bitrate_switch << 4) | (msg.error_state_indicator << 5))
        if msg.is_remote_frame:
            data = b""
        with self._lock:
            # the send time is the frame's timestamp at every receiver (vcan's: the kernel stamps
            # a vcan frame in the sender's write), so it says when the frame was on the bus, not
            # when a receiver got round to reading it; taken under the lock, a sender's stamps
            # follow its frames' order
            stamp = time.time()
            try:
                frame = _HDR.pack(msg.arbitration_id, flags, msg.dlc, _MAGIC, stamp) + data
            except (struct.error, TypeError):
                raise can.CanOperationError(f"frame not sendable: arbitration_id={msg.arbitration_id!r}, "
                                            f"dlc={msg.dlc!r} (need 0..0x1FFFFFFF and 0..255)") from None
            now = time.monotonic()
            if now >= self._next_check:
                self._next_check = now + _RESCAN_S
                self._rescan()
            self._sent += 1
            waiting = None
            arb_id = msg.arbitration_id
            key = arb_id << 1 | (flags & _F_EXT)
            for peer in self._peer_list:
                board = peer.board
                if board is not None:  # skip a peer whose published filters reject the frame
                    if board[0:4] != peer.seq:
                        peer.reload()
                    if peer.accept is not None:
                        cache = peer.cache
                        ok = cache.get(key)
                        if ok is None:
                            if len(cache) > 4096:
                                cache.clear()
                            ok = cache[key] = _entries_match(peer.accept, arb_id, flags & _F_EXT)
                        if not ok:
                            peer.skipped += 1
                            continue
                try:
                    peer.send(frame)
                    self._delivered += 1
                    peer.congested = False
                except BlockingIOError:
                    if peer.congested:
                        self._count_drop(peer)
                    elif waiting is None:
                        waiting = [peer]
                    else:
                        waiting.append(peer)
                except OSError:  # ECONNREFUSED: the bus holding the other end is gone
                    self._drop_peer(peer, stale=True)
            if waiting:
                self._wait_and_send(waiting, frame, self._send_timeout if timeout is None else timeout)
            own = self._own_tx
            if own is not None and (self._own_accept is None
                                    or _entries_match(self._own_accept, arb_id, flags & _F_EXT)):
                try:
                    own.send(_HDR.pack(msg.arbitration_id, flags | _F_OWN, msg.dlc, _MAGIC, stamp) + data)
                except OSError:
                    self._own_dropped += 1

    def _wait_and_send(self, waiting: list[_Peer], frame: bytes, timeout: float) -> None:
        """Wait up to ``timeout`` s for full receivers to make room; drop and count on time-out.

        Retries every millisecond as well as on POLLOUT: the kernel signals POLLOUT only once a
        pair is three quarters empty, but a frame fits as soon as the receiver has read one, so
        a receiver that is slow but reading never makes us drop, only one that stalls.
        """
        deadline = time.monotonic() + max(0.0, timeout)
        poller = select.poll()
        by_fd = {}
        for peer in waiting:
            poller.register(peer.fileno, select.POLLOUT)
            by_fd[peer.fileno] = peer
        while by_fd:
            if deadline - time.monotonic() <= 0:
                break
            poller.poll(1)
            for fd, peer in list(by_fd.items()):
                try:
                    peer.send(frame)
                    self._delivered += 1
                except BlockingIOError:
                    continue
                except OSError:
                    self._drop_peer(peer, stale=True)
                poller.unregister(fd)
                del by_fd[fd]
        for peer in by_fd.values():
            peer.congested = True
            self._count_drop(peer)

    def _count_drop(self, peer: _Peer) -> None:
        peer.dropped += 1
        self._unwarned += 1
        now = time.monotonic()
        if now - self._warned_at >= _WARN_EVERY_S:
            LOG.warning("hurohil bus %s: receiver %s is full; dropped %d frame(s) since last warning "
                        "(%d to it in total)", self.channel, peer.name, self._unwarned, peer.dropped)
            self._warned_at = now
            self._unwarned = 0

    # ---------------------------------------------------------------- receive
    def recv(self, timeout: float | None = None) -> can.Message | None:
        """Next frame (or None after ``timeout`` s) that passes the filters.

        Filters of one mask per frame kind (ID lists, as a node's acceptance filters are) are
        checked with one set lookup a frame, the same answers as BusABC._matches_filters in
        ~1 us instead of 3-4; other filters go through BusABC's generic loop."""
        if self._filters is None:
            return self._recv_frame(timeout)
        sets = self._accept_sets
        if sets is None:
            return super().recv(timeout)
        end = None if timeout is None else time.monotonic() + timeout
        left = timeout
        while True:      # BusABC.recv's loop: the time left shrinks with every frame that fails
            msg = self._recv_frame(left)
            if msg is None:
                return None
            kind = sets.get(2 if msg.is_extended_id else 1)
            if kind is not None and (msg.arbitration_id & kind[0]) in kind[1]:
                return msg
            if end is not None:
                left = end - time.monotonic()
                if left <= 0:
                    return None

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        return self._recv_frame(timeout), False

    def _recv_frame(self, timeout: float | None) -> can.Message | None:
        """The receive path: round-robin over ready pairs, epoll when none is ready."""
        ep = self._ep
        if ep is None:
            raise can.CanOperationError("recv() on a shut-down hurohil bus")
        deadline = None
        ready = self._ready
        while True:
            if ready:
                i = self._ri
                if i >= len(ready):
                    i = 0
                fd, recv = ready[i]
                try:
                    raw = recv(_MAX_DGRAM + 1)
                except BlockingIOError:
                    del ready[i]
                    self._ri = i
                    if fd in self._in_gone:
                        self._close_incoming(fd, recv.__self__)
                    continue
                except OSError:
                    del ready[i]
                    self._ri = i
                    if self._ep is None:
                        return None
                    self._close_incoming(fd, recv.__self__)
                    continue
                self._ri = i + 1
                self._served += 1
                if self._served >= _FAIR_BATCH:  # let pairs that became ready meanwhile take turns
                    self._served = 0
                    try:
                        self._refresh_ready(0)
                    except (OSError, ValueError):
                        pass
            else:
                left = -1.0
                if timeout is not None:
                    now = time.monotonic()
                    if deadline is None:
                        deadline = now + timeout
                    left = deadline - now
                    if left < 0:
                        return None
                now = time.monotonic()
                if now >= self._next_recv_check and self._lock.acquire(False):
                    try:  # a bus that only listens still notices peers that left
                        self._next_recv_check = now + _RECV_RESCAN_S
                        self._rescan()
                    finally:
                        self._lock.release()
                try:
                    if self._spin_s and left != 0 and self._spin(left):
                        continue
                    if not self._refresh_ready(left):
                        if timeout is not None and left <= 0:
                            return None
                except (OSError, ValueError):  # closed under us by shutdown() from another thread
                    return None
                continue
            if not _HDR_LEN <= len(raw) <= _MAX_DGRAM or raw[6] != _MAGIC:
                if raw == _BYE:
                    del ready[self._ri - 1]
                    self._ri -= 1
                    self._close_incoming(fd, recv.__self__)
                else:
                    self._malformed += 1
                continue
            arb_id, flags, dlc, _, stamp = _HDR.unpack_from(raw)
            ext, rtr, err, is_fd, brs, esi, is_rx = _FLAG_TABLE[flags]
            if is_fd and not self._fd:
                continue
            msg = _new_message(can.Message)
            msg.timestamp = stamp
            msg.arbitration_id = arb_id
            msg.is_extended_id = ext
            msg.is_remote_frame = rtr
            msg.is_error_frame = err
            msg.channel = self.channel
            msg.dlc = dlc
            msg.data = bytearray(raw[_HDR_LEN:])
            msg.is_fd = is_fd
            msg.is_rx = is_rx
            msg.bitrate_switch = brs
            msg.error_state_indicator = esi
            self._received += 1
            return msg

    def _spin(self, left: float) -> bool:
        """Poll without sleeping for up to ``spin_us`` (and ``left`` s, -1 = no limit): True if ready."""
        spin = self._spin_s if left < 0 else min(self._spin_s, left)
        end = time.perf_counter() + spin
        poll = self._ep.poll
        while True:
            events = poll(0)
            if events:
                return self._take_events(events)
            if time.perf_counter() >= end:
                return False

    def _refresh_ready(self, timeout: float) -> bool:
        """epoll for ready pairs (``timeout`` s, -1 forever); add them to the ready list."""
        events = self._ep.poll(timeout)
        if not events:
            return False
        return self._take_events(events)

    def _take_events(self, events: list[tuple[int, int]]) -> bool:
        ready = self._ready
        have = {fd for fd, _r in ready}
        for fd, _ev in events:
            if fd == self._door_fd:
                with self._lock:
                    self._accept_pairs()
                for new_fd, entry in list(self._in.items()):  # new pairs may hold frames already
                    if new_fd not in have:
                        have.add(new_fd)
                        ready.append((new_fd, entry[1].recv))
                continue
            if fd in have:
                continue
            entry = self._in.get(fd)
            if entry is not None:
                ready.append((fd, entry[1].recv))
        return True

    def fileno(self) -> int:
        """An epoll descriptor that is readable when a frame waits, for select() and can.Notifier."""
        return self._ep.fileno() if self._ep is not None else -1

    # ------------------------------------------------------------ state/info
    @property
    def state(self) -> BusState:
        return BusState.ACTIVE

    @state.setter
    def state(self, new_state: BusState) -> None:
        if new_state != BusState.ACTIVE:
            raise NotImplementedError("the hurohil embedded bus is always ACTIVE")

    @property
    def stats(self) -> dict[str, Any]:
        """Counters: sent (send() calls), delivered (frames written to peers), received,
        skipped_by_filter (frames not written to a peer whose published filters reject them),
        dropped (total, and per live peer), malformed datagrams, stale sockets removed, live peers."""
        with self._lock:
            per_peer = {p.name: p.dropped for p in self._peers.values()}
            skipped = sum(p.skipped for p in self._peers.values()) + self._skipped_gone
            return {"sent": self._sent, "delivered": self._delivered, "received": self._received,
                    "skipped_by_filter": skipped,
                    "dropped": sum(per_peer.values()) + self._gone_dropped + self._own_dropped,
                    "dropped_per_peer": per_peer, "malformed": self._malformed,
                    "stale_removed": self._stale_removed, "peers": len(self._peers)}

    def flush_tx_buffer(self) -> None:
        """Nothing is buffered on the sending side: frames go straight to the receivers' queues."""

    def shutdown(self) -> None:
        """Say goodbye on every pair, close everything and remove our socket file; idempotent."""
        if self._is_shutdown:
            return
        super().shutdown()
        with self._lock:
            dropped = sum(p.dropped for p in self._peers.values()) + self._gone_dropped + self._own_dropped
            for peer in list(self._peers.values()):
                try:
                    peer.send(_BYE)
                except OSError:
                    pass
                peer.close()
            self._peers.clear()
            self._peer_list = []
            if self._own_tx is not None:
                self._own_tx.close()
                self._own_tx = None
            if self._path and os.getpid() == self._pid:  # a forked child must not unlink our door
                try:
                    os.unlink(self._path)
                except OSError:
                    pass
                self._close_board()
                try:
                    os.rmdir(self._dir)  # only succeeds when we were the last one
                except OSError:
                    pass
            elif self._board is not None:
                self._board.close()
                self._board = None
            if self._sock is not None:
                self._sock.close()
                self._sock = None
                self._ctl.close()
        with self._in_lock:
            for _name, sock in self._in.values():
                sock.close()
            self._in.clear()
            self._ready = []
            if self._ep is not None:
                self._ep.close()
                self._ep = None
        if dropped:
            LOG.warning("hurohil bus %s shut down: %d frame(s) dropped at full receivers",
                        self.channel, dropped)

    @staticmethod
    def _detect_available_configs() -> list[can.typechecking.AutoDetectedConfig]:
        """Channels that have at least one live bus right now."""
        base = runtime_dir()
        found = []
        try:
            channels = sorted(os.listdir(base))
        except OSError:
            return []
        for ch in channels:
            try:
                names = os.listdir(os.path.join(base, ch))
            except OSError:
                continue
            if any(n.endswith(_SOCK_SUFFIX) and _is_live_socket(os.path.join(base, ch, n))
                   for n in names):
                found.append({"interface": INTERFACE, "channel": ch})
        return found


_new_message = can.Message.__new__
_OPEN_BUSES: "weakref.WeakSet[EmbeddedBus]" = weakref.WeakSet()


@atexit.register
def _shutdown_open_buses() -> None:
    """Tools that exit without shutdown() (e.g. on Ctrl-C) still remove their socket files."""
    for bus in list(_OPEN_BUSES):
        try:
            bus.shutdown()
        except Exception:  # noqa: BLE001 - best effort at interpreter exit
            pass
