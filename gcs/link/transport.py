"""Transports of MAVLink frames (thin I/O): non-blocking sockets, UDP or TCP.

Link addresses are URLs, and :func:`make_transport` is the one factory for them (it refuses an
unknown scheme): ``udpout:HOST:PORT`` (we send first, the vehicle answers), ``udpin:HOST:PORT``
(we listen, answer the last sender), ``tcp:HOST:PORT``. Each datagram comes with its age from
the kernel's receive stamp where Linux gives one, and the kernel's count of datagrams it dropped
on a full receive buffer is kept (``SO_RXQ_OVFL``).

A link has a socket of its own, or, given :class:`UdpHubs`, ``udpout`` links share sockets: one
:class:`UdpHub` sends to many vehicles and demultiplexes what it receives by source address (a
vehicle answers the address it heard from). A fleet then needs a few sockets, not one per
vehicle (a 1,000-vehicle fleet exceeds a desktop's default 1,024 open files), and a poll reads
one socket, not one per vehicle with a datagram waiting.
"""

from __future__ import annotations

import math
import socket
import struct
import sys
import time
from collections.abc import Callable

from gcs.config.links import parse_url
from gcs.errors import InputError, expected

# Linux's SO_TIMESTAMPNS (asm-generic; Python's socket module does not name it)
_SO_TIMESTAMPNS: int | None = getattr(
    socket, "SO_TIMESTAMPNS", 35 if sys.platform.startswith("linux") else None
)
_TIMESPEC = struct.Struct("@qq")  # struct timespec on 64-bit Linux
# Linux's SO_RXQ_OVFL: each datagram carries the socket's count of datagrams dropped so far
_SO_RXQ_OVFL: int | None = getattr(socket, "SO_RXQ_OVFL", 40 if sys.platform.startswith("linux") else None)
_DROPS = struct.Struct("@I")
_ANC_SIZE = (
    socket.CMSG_SPACE(_TIMESPEC.size) + socket.CMSG_SPACE(_DROPS.size) if hasattr(socket, "CMSG_SPACE") else 0
)
RCVBUF_BYTES = 1 << 22  # asked of the kernel for a UDP socket (it grants up to net.core.rmem_max)
# the kernel's receive buffer a vehicle gets on a shared socket (about 16 datagrams of position
# and attitude: a skb takes about 1 KiB whatever the datagram's size): what a hub can hold
HUB_BYTES_PER_VEHICLE = 16 * 1024


def _enable_stamps(sock: socket.socket) -> tuple[bool, bool]:
    """Kernel receive stamps and drop counts on a UDP socket, where this OS gives them."""

    def enable(option: int | None) -> bool:
        if option is None or not _ANC_SIZE:
            return False
        try:
            sock.setsockopt(socket.SOL_SOCKET, option, 1)
        except OSError:
            return False
        return True

    return enable(_SO_TIMESTAMPNS), enable(_SO_RXQ_OVFL)


class _Reader:
    """Reads a datagram socket until it is empty: each datagram with its source address and
    age (real seconds from the kernel's receive stamp, 0 where there is none), and the kernel's
    drop count (:attr:`kernel_drops`)."""

    def __init__(self, sock: socket.socket, stamps: bool, drops: bool) -> None:
        self.sock = sock
        self.ancillary = stamps or drops
        self.kernel_drops = 0  # datagrams the kernel dropped on this socket (its buffer was full)
        self.errors = 0

    def read(self, limit: int) -> list[tuple[bytes, float, tuple[str, int]]]:
        out = []
        anc_on = self.ancillary
        wall = time.time() if anc_on else 0.0  # one read for the batch: ages differ by microseconds
        for _ in range(limit):
            try:
                if anc_on:
                    data, anc, _flags, addr = self.sock.recvmsg(65535, _ANC_SIZE)
                else:
                    data, addr = self.sock.recvfrom(65535)
                    anc = []
            except (BlockingIOError, InterruptedError):
                break
            except OSError:  # e.g. ICMP port unreachable from a vanished vehicle: counted
                self.errors += 1
                break
            age = 0.0
            for level, kind, raw in anc:
                if level != socket.SOL_SOCKET:
                    continue
                if kind == _SO_TIMESTAMPNS and len(raw) >= _TIMESPEC.size:
                    sec, nsec = _TIMESPEC.unpack_from(raw)
                    age = min(max(wall - (sec + 1e-9 * nsec), 0.0), 1.0)
                elif kind == _SO_RXQ_OVFL and len(raw) >= _DROPS.size:
                    self.kernel_drops = _DROPS.unpack_from(raw)[0]
            out.append((data, age, addr))
        return out


class Transport:
    """A non-blocking socket carrying MAVLink frames to one vehicle."""

    stream = False

    def __init__(self, sock: socket.socket, peer: tuple[str, int] | None) -> None:
        self.sock = sock
        self.peer = peer
        self.count: Callable[[str], None] = lambda name: None  # the owning link's counters
        sock.setblocking(False)
        # the kernel's receive time of each datagram (wall clock), so a process that reads late
        # (descheduled on a busy machine) does not stamp a late arrival: see VehicleClock
        stamps, drops = (False, False) if self.stream else _enable_stamps(sock)
        self.kernel_stamps = stamps
        self._reader = _Reader(sock, stamps, drops)

    @property
    def kernel_drops(self) -> int:
        """Datagrams the kernel dropped on this link's socket because its buffer was full."""
        return self._reader.kernel_drops

    def fileno(self) -> int:
        return self.sock.fileno()

    def send(self, data: bytes) -> bool:
        if self.peer is None:
            return False
        try:
            if self.stream:
                self.sock.sendall(data)
            else:
                self.sock.sendto(data, self.peer)
            return True
        except OSError:  # vehicle gone or buffer full: counted by the link
            return False

    def recv(self) -> list[tuple[bytes, float]]:
        """Every datagram waiting (at most 256), each with how long ago it arrived (real
        seconds, from the kernel's receive stamp; 0 where there is none)."""
        if self.stream:
            return self._recv_stream()
        errors = self._reader.errors
        out = []
        for data, age, addr in self._reader.read(256):
            if self._accept(addr):
                out.append((data, age))
            else:
                self.count("foreign_datagram")
        if self._reader.errors != errors:
            self.count("recv_error")
        return out

    def _recv_stream(self) -> list[tuple[bytes, float]]:
        out = []
        for _ in range(256):
            try:
                data = self.sock.recv(65535)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:
                self.count("recv_error")
                break
            if not data:
                break
            out.append((data, 0.0))
        return out

    def _accept(self, addr: tuple[str, int]) -> bool:
        """udpout: only the vehicle's own address is heard (anything else is counted)."""
        return self.peer is None or tuple(addr[:2]) == self.peer

    def close(self) -> None:
        self.sock.close()


class UdpHub:
    """One UDP socket serving many ``udpout`` links (:class:`SharedUdp`): it sends to each
    vehicle's address and hands each datagram it receives to the link of its source address;
    a datagram from any other address is counted (:attr:`foreign_datagrams`) and dropped."""

    def __init__(self, bind_host: str) -> None:
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, RCVBUF_BYTES)
            sock.bind((bind_host, 0))
            sock.setblocking(False)
        except OSError:
            sock.close()
            raise
        self.sock = sock
        self.bind_host = bind_host
        stamps, drops = _enable_stamps(sock)
        self.kernel_stamps = stamps
        self._reader = _Reader(sock, stamps, drops)
        # what the kernel granted (Linux reports twice the usable size): how many vehicles fit
        granted = sock.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF)
        self.capacity = max(1, granted // HUB_BYTES_PER_VEHICLE)
        self.peers: dict[tuple[str, int], SharedUdp] = {}
        self.foreign_datagrams = 0

    @property
    def kernel_drops(self) -> int:
        return self._reader.kernel_drops

    @property
    def recv_errors(self) -> int:
        return self._reader.errors

    def join(self, peer: tuple[str, int]) -> SharedUdp:
        if peer in self.peers:
            raise ValueError(f"peer: expected an address this hub does not serve yet, got {peer}")
        t = SharedUdp(self, peer)
        self.peers[peer] = t
        return t

    def leave(self, t: SharedUdp) -> None:
        if self.peers.get(t.peer) is t:  # type: ignore[arg-type]
            del self.peers[t.peer]  # type: ignore[arg-type]
        if not self.peers:
            self.sock.close()

    def read(self, deadline: float = math.inf) -> list[SharedUdp]:
        """Read what waits (in rounds of one datagram a vehicle, stopping between rounds once
        ``perf_counter`` passes ``deadline``; the rest waits in the kernel) into the links'
        inboxes; returns the links that got datagrams, in the order of their first one."""
        ready: dict[SharedUdp, None] = {}
        peers = self.peers
        n = max(len(peers), 1)
        while True:
            got = self._reader.read(n)
            for data, age, addr in got:
                t = peers.get(addr[:2])
                if t is None:
                    self.foreign_datagrams += 1
                    continue
                t.inbox.append((data, age))
                ready[t] = None
            if len(got) < n or time.perf_counter() > deadline:
                break
        return list(ready)


class SharedUdp(Transport):
    """A ``udpout`` link's view of a :class:`UdpHub`: it sends from the hub's socket, and
    receives what the hub read from its vehicle's address."""

    def __init__(self, hub: UdpHub, peer: tuple[str, int]) -> None:
        self.hub = hub
        self.sock = hub.sock
        self.peer = peer
        self.count = lambda name: None
        self.kernel_stamps = hub.kernel_stamps
        self.inbox: list[tuple[bytes, float]] = []

    @property
    def kernel_drops(self) -> int:
        return 0  # the hub's, counted once for all its links

    def recv(self) -> list[tuple[bytes, float]]:
        """What the hub read for this link (the hub is read first when nothing waits here)."""
        if not self.inbox:
            self.hub.read()
        out, self.inbox = self.inbox, []
        return out

    def close(self) -> None:
        self.hub.leave(self)


class UdpHubs:
    """The shared sockets of a fleet's ``udpout`` links: a link joins a hub bound like its own
    socket would be (loopback or any address) that has room (:attr:`UdpHub.capacity`, from the
    receive buffer the kernel grants) and no link to the same address yet, else a new hub."""

    def __init__(self, max_links: int | None = None) -> None:
        """``max_links``: at most this many links a socket (besides the buffer's capacity)."""
        self.hubs: list[UdpHub] = []
        self.max_links = max_links

    @classmethod
    def for_links(cls, sockets: str) -> UdpHubs | None:
        """The hubs for ``[live] sockets``: shared sockets for ``"shared"``, None (a socket a
        link) for ``"per-vehicle"``."""
        return cls() if sockets == "shared" else None

    def join(self, bind_host: str, peer: tuple[str, int]) -> SharedUdp:
        for hub in self.hubs:
            cap = hub.capacity if self.max_links is None else min(hub.capacity, self.max_links)
            room = 0 < len(hub.peers) < cap  # a hub whose links all left has closed its socket
            if room and hub.bind_host == bind_host and peer not in hub.peers:
                return hub.join(peer)
        hub = UdpHub(bind_host)
        self.hubs = [h for h in self.hubs if h.peers] + [hub]
        return hub.join(peer)


class UdpIn(Transport):
    def _accept(self, addr: tuple[str, int]) -> bool:
        self.peer = addr  # udpin: whoever speaks to us is the vehicle
        return True


class TcpClient(Transport):
    stream = True


def make_transport(url: str, hubs: UdpHubs | None = None) -> Transport:
    """The one factory for link addresses; refuses an unknown scheme. With ``hubs``, a
    ``udpout`` link shares a socket (:class:`UdpHubs`); the other schemes never do."""
    scheme, host, port = parse_url(url)
    if scheme == "udpout":
        bind_host = "127.0.0.1" if host.startswith("127.") or host == "localhost" else "0.0.0.0"
        try:
            ip = socket.gethostbyname(host)
        except OSError:
            raise InputError(expected("link url", "a resolvable host", url)) from None
        if hubs is not None:
            return hubs.join(bind_host, (ip, port))
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
        s.bind((bind_host, 0))
        return Transport(s, (ip, port))
    if scheme == "udpin":
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.bind((host, port))
        return UdpIn(s, None)
    s = socket.create_connection((host, port), timeout=5.0)
    return TcpClient(s, (host, port))
