"""A python-can bus between processes of one host over UNIX-domain datagram sockets.

``UnixDatagramBus(channel=DIR)`` (``can.Bus(interface="unix", channel=DIR)`` once the entry
point is registered): the channel is a directory, the bus. Each bus binds a socket file of its
own in it (``<pid>-<token>.sock``) and sends every frame as one datagram
(:mod:`protocol.unix_datagram`) to every other socket file there. Receiving is a non-blocking
``recv`` in the caller's thread (a ``select`` when a timeout is given): no thread of the bus
ever runs, so a receiving process takes its interpreter lock only when it asks for a frame.

Bounded everywhere, and never blocking a sender:

- a datagram of any other size or content is dropped and counted (``rx_malformed``);
- a peer whose queue is full (EAGAIN) misses that frame, counted (``tx_dropped_full``); the
  queue holds ``net.unix.max_dgram_qlen`` datagrams (10 by default, read into
  :attr:`UnixDatagramBus.queue_datagrams`), so a receiver away for longer than that many
  frames loses the newest ones, as a CAN controller's full receive FIFO does;
- the peer list is re-read every ``refresh_s`` and after a send finds a peer gone; a socket
  file nobody is bound to any more (a killed process's) is removed; at most
  :data:`MAX_PEERS` peers, and a scan reads at most :data:`MAX_SCAN` directory entries.

Timestamps are ``time.time()`` at receipt, python-can's convention.

Written here because no python-can interface receives across processes in the caller's thread
on the loopback only: ``virtual`` is one process; ``remote`` (python-can-remote) and a Zenoh
bus deliver on a thread of their own that takes the receiver's interpreter lock for every
frame; ``udp_multicast`` needs multicast routing on an interface; ``socketcan`` needs the
kernel's ``vcan`` module. It lives in fieldloop, not protocol, because protocol does not
import python-can (tests/test_layering.py); the datagram format is protocol's.
"""

from __future__ import annotations

import errno
import os
import secrets
import select
import socket
import stat
import struct
import time
from dataclasses import dataclass
from pathlib import Path

import can

from protocol.errors import ConfigurationError
from protocol.unix_datagram import (
    FD_SIZE, FLAG_BRS, FLAG_ERROR, FLAG_ESI, FLAG_EXTENDED, FLAG_FD, FLAG_REMOTE, DatagramError,
    decode_datagram, encode_datagram,
)

INTERFACE = "unix"  # the python-can interface name (entry point group can.interface)
SUFFIX = ".sock"
MAX_PEERS = 64
MAX_SCAN = 1024  # directory entries read per scan: a directory full of junk costs a bounded time
DEFAULT_REFRESH_S = 0.5
_SUN_PATH_MAX = 107  # sun_path is 108 bytes with the terminating NUL (Linux)
_GONE = (errno.ECONNREFUSED, errno.ENOENT, errno.ENOTDIR)  # nobody bound there any more
_RECV_SIZE = FD_SIZE + 1  # one byte more than the largest frame: a longer datagram is seen as too long
# Linux's SO_TIMESTAMP (socket(7)), which Python's socket module does not name: the kernel stamps
# each datagram as it is queued, so a frame that waited in the queue (the reader stalled) shows
# its age. The control message carries a struct timeval.
_SO_TIMESTAMP = 29
_TIMEVAL = struct.Struct("@ll")
_ANC_SIZE = socket.CMSG_SPACE(_TIMEVAL.size)
_MAX_MALFORMED_PER_TAKE = 1024  # a flood of malformed datagrams costs a reader bounded work


@dataclass(frozen=True)
class UnixBusCounters:
    """What one bus did since it opened (frames, datagrams, peers)."""

    frames_tx: int  # frames sent (each to every peer)
    frames_rx: int  # frames received
    rx_malformed: int  # datagrams dropped: wrong size or content
    tx_dropped_full: int  # (frame, peer) deliveries dropped because the peer's queue was full
    tx_errors: int  # (frame, peer) deliveries refused otherwise (permissions, buffers)
    peers: int  # peers in the current list
    peers_dropped: int  # peers found gone


def queue_datagrams(path: str = "/proc/sys/net/unix/max_dgram_qlen") -> int | None:
    """Datagrams a receiving socket queues before senders get EAGAIN (None where unknown)."""
    try:
        with open(path, encoding="ascii") as fh:
            return int(fh.read().strip())
    except (OSError, ValueError):
        return None


def _flags(msg: can.Message) -> int:
    return ((FLAG_EXTENDED if msg.is_extended_id else 0) | (FLAG_REMOTE if msg.is_remote_frame else 0)
            | (FLAG_ERROR if msg.is_error_frame else 0) | (FLAG_FD if msg.is_fd else 0)
            | (FLAG_BRS if msg.bitrate_switch else 0) | (FLAG_ESI if msg.error_state_indicator else 0))


class UnixDatagramBus(can.BusABC):
    """One node on a directory of datagram sockets (module docstring)."""

    def __init__(self, channel: str | os.PathLike[str], can_filters=None, *, receive_own_messages: bool = False,
                 refresh_s: float = DEFAULT_REFRESH_S, **kwargs: object) -> None:
        """``channel``: the bus's directory (made, mode 0700, if missing). ``refresh_s``: how
        often the peer list is re-read, s (> 0)."""
        if not isinstance(channel, (str, os.PathLike)) or not os.fspath(channel):
            raise ConfigurationError("channel", f"a directory is needed, got {channel!r}")
        if not refresh_s > 0:
            raise ConfigurationError("refresh_s", f"must be > 0 s, got {refresh_s}")
        directory = Path(channel).absolute()
        own = directory / f"{os.getpid()}-{secrets.token_hex(4)}{SUFFIX}"
        if len(os.fsencode(own)) > _SUN_PATH_MAX:
            raise ConfigurationError("channel", f"{directory} is too long for a socket path ({_SUN_PATH_MAX} bytes "
                                                "with the socket's own name); use a shorter directory")
        self._dir, self._path = directory, own
        self._own_name = own.name
        self._channel = str(directory)
        self._refresh_s = refresh_s
        self._receive_own = receive_own_messages
        self._peers: list[str] = []
        self._next_refresh = 0.0  # the first send reads the directory
        self._tx = self._rx = self._malformed = self._full = self._tx_errors = self._dropped = 0
        self.queue_datagrams = queue_datagrams()
        self.channel_info = f"unix datagram bus {directory}"
        super().__init__(self._channel, can_filters, **kwargs)
        self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        try:
            directory.mkdir(mode=0o700, parents=True, exist_ok=True)
            _check_private(directory)
            self._sock.bind(str(own))
        except (OSError, ConfigurationError):
            self._sock.close()
            self._is_shutdown = True
            raise
        self._sock.setblocking(False)
        try:
            self._sock.setsockopt(socket.SOL_SOCKET, _SO_TIMESTAMP, 1)
            self.kernel_stamps = True  # msg.timestamp: when the kernel queued the frame
        except OSError:
            self.kernel_stamps = False  # not Linux: msg.timestamp is when the reader took it

    @property
    def path(self) -> Path:
        """This bus's own socket file."""
        return self._path

    def counters(self) -> UnixBusCounters:
        return UnixBusCounters(self._tx, self._rx, self._malformed, self._full, self._tx_errors,
                               len(self._peers), self._dropped)

    def fileno(self) -> int:
        return self._sock.fileno()

    # --- peers --------------------------------------------------------------------------------

    def refresh_peers(self) -> list[str]:
        """Re-read the directory: every socket file but this bus's own (and it too with
        ``receive_own_messages``), at most :data:`MAX_PEERS`."""
        peers = []
        try:
            with os.scandir(self._dir) as entries:
                for scanned, entry in enumerate(entries):
                    if scanned >= MAX_SCAN or len(peers) >= MAX_PEERS:
                        break
                    if not entry.name.endswith(SUFFIX) or (entry.name == self._own_name and not self._receive_own):
                        continue
                    try:
                        if stat.S_ISSOCK(entry.stat(follow_symlinks=False).st_mode):
                            peers.append(entry.path)
                    except OSError:  # removed while scanning
                        continue
        except OSError:
            peers = []  # the directory is gone: nobody to send to
        self._peers = peers
        self._next_refresh = time.monotonic() + self._refresh_s
        return list(peers)

    # --- send -----------------------------------------------------------------------------------

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        """Send ``msg`` to every peer; never blocks (``timeout`` unused). A frame that does not
        fit the datagram format raises ``can.CanOperationError``."""
        if self._is_shutdown:
            raise can.CanOperationError("the bus is shut down")
        flags = _flags(msg)
        try:
            datagram = encode_datagram(msg.arbitration_id, b"" if msg.is_remote_frame else bytes(msg.data), flags,
                                       msg.dlc if msg.is_remote_frame else 0)
        except DatagramError as exc:
            raise can.CanOperationError(str(exc)) from exc
        if time.monotonic() >= self._next_refresh:
            self.refresh_peers()
        gone: list[tuple[str, int]] = []
        sendto = self._sock.sendto
        for peer in self._peers:
            try:
                sendto(datagram, peer)
            except BlockingIOError:
                self._full += 1
            except OSError as exc:
                if exc.errno in _GONE:
                    gone.append((peer, exc.errno))
                else:
                    self._tx_errors += 1
        self._tx += 1
        if gone:
            self._drop(gone)

    def _drop(self, gone: list[tuple[str, int]]) -> None:
        """Peers found gone leave the list; a socket file nobody is bound to any more is
        removed (its process died without doing so), and the list is re-read at the next send."""
        for peer, code in gone:
            self._dropped += 1
            if code == errno.ECONNREFUSED:
                try:
                    os.unlink(peer)
                except OSError:
                    pass
        lost = {peer for peer, _ in gone}
        self._peers = [p for p in self._peers if p not in lost]
        self._next_refresh = 0.0

    # --- receive ----------------------------------------------------------------------------

    def recv(self, timeout: float | None = None) -> can.Message | None:
        # The poll of an unfiltered bus (every cycle) skips python-can's timeout loop.
        if timeout == 0 and self._filters is None and not self._is_shutdown:
            return self._take()
        return super().recv(timeout)

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        if self._is_shutdown:
            raise can.CanOperationError("the bus is shut down")
        deadline = None if timeout is None else time.monotonic() + timeout
        while True:
            msg = self._take()
            if msg is not None:
                return msg, False
            remaining = None if deadline is None else deadline - time.monotonic()
            if remaining is not None and remaining <= 0:
                return None, False
            ready, _, _ = select.select([self._sock], [], [], remaining)
            if not ready:
                return None, False

    def _take(self) -> can.Message | None:
        """The next well-formed frame waiting, or None; malformed datagrams are counted and skipped."""
        recvmsg = self._sock.recvmsg
        for _ in range(_MAX_MALFORMED_PER_TAKE):
            try:
                datagram, ancillary, _, _ = recvmsg(_RECV_SIZE, _ANC_SIZE)
            except BlockingIOError:
                return None
            try:
                frame = decode_datagram(datagram)
            except DatagramError:
                self._malformed += 1
                continue
            self._rx += 1
            flags = frame.flags
            return can.Message(
                timestamp=_received_at(ancillary), arbitration_id=frame.arbitration_id, is_extended_id=bool(flags & FLAG_EXTENDED),
                is_remote_frame=bool(flags & FLAG_REMOTE), is_error_frame=bool(flags & FLAG_ERROR),
                channel=self._channel, dlc=frame.length, data=frame.data, is_fd=bool(flags & FLAG_FD), is_rx=True,
                bitrate_switch=bool(flags & FLAG_BRS), error_state_indicator=bool(flags & FLAG_ESI),
            )

    def shutdown(self) -> None:
        if not self._is_shutdown:
            self._sock.close()
            try:
                os.unlink(self._path)
            except OSError:
                pass
        super().shutdown()


def _received_at(ancillary) -> float:
    """The kernel's receive stamp of a datagram (s since the epoch, as time.time()), or now."""
    for level, kind, data in ancillary:
        if level == socket.SOL_SOCKET and kind == _SO_TIMESTAMP and len(data) >= _TIMEVAL.size:
            seconds, microseconds = _TIMEVAL.unpack_from(data)
            return seconds + microseconds * 1e-6
    return time.time()


def _check_private(directory: Path) -> None:
    """Refuse a bus directory another user could reach: whoever can create a socket file in it
    can put frames on the bus."""
    info = os.lstat(directory)
    if stat.S_ISLNK(info.st_mode) or not stat.S_ISDIR(info.st_mode):
        raise ConfigurationError("channel", f"{directory}: must be a directory, not a link")
    if info.st_uid != os.getuid() or info.st_mode & 0o077:
        raise ConfigurationError("channel", f"{directory}: must belong to this user and be closed to others "
                                            f"(mode 0700; it is {stat.S_IMODE(info.st_mode):o})")
