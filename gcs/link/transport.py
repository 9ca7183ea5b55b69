"""Transports of MAVLink frames (thin I/O): one non-blocking socket per link, UDP or TCP.

Link addresses are URLs, and :func:`make_transport` is the one factory for them (it refuses an
unknown scheme): ``udpout:HOST:PORT`` (we send first, the vehicle answers), ``udpin:HOST:PORT``
(we listen, answer the last sender), ``tcp:HOST:PORT``. Each datagram comes with its age from
the kernel's receive stamp where Linux gives one.
"""

from __future__ import annotations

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
_ANC_SIZE = socket.CMSG_SPACE(_TIMESPEC.size) if hasattr(socket, "CMSG_SPACE") else 0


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
        self.kernel_stamps = False
        if not self.stream and _SO_TIMESTAMPNS is not None and _ANC_SIZE:
            try:
                sock.setsockopt(socket.SOL_SOCKET, _SO_TIMESTAMPNS, 1)
                self.kernel_stamps = True
            except OSError:
                pass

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
        """Every datagram waiting, each with how long ago it arrived (real seconds, from the
        kernel's receive stamp; 0 where there is none)."""
        out = []
        stamps = self.kernel_stamps
        wall = time.time() if stamps else 0.0  # one read for the batch: ages differ by microseconds
        for _ in range(256):
            try:
                if stamps:
                    data, anc, _flags, addr = self.sock.recvmsg(65535, _ANC_SIZE)
                else:
                    data, addr = self.sock.recvfrom(65535)
                    anc = []
            except (BlockingIOError, InterruptedError):
                break
            except OSError:  # e.g. ICMP port unreachable from a vanished vehicle: counted
                self.count("recv_error")
                break
            if self.stream and not data:
                break
            if not self._accept(addr):
                self.count("foreign_datagram")
                continue
            age = 0.0
            for level, kind, raw in anc:
                if level == socket.SOL_SOCKET and kind == _SO_TIMESTAMPNS and len(raw) >= _TIMESPEC.size:
                    sec, nsec = _TIMESPEC.unpack_from(raw)
                    age = min(max(wall - (sec + 1e-9 * nsec), 0.0), 1.0)
            out.append((data, age))
        return out

    def _accept(self, addr: tuple[str, int]) -> bool:
        """udpout: only the vehicle's own address is heard (anything else is counted)."""
        return self.stream or self.peer is None or tuple(addr[:2]) == self.peer

    def close(self) -> None:
        self.sock.close()


class UdpIn(Transport):
    def _accept(self, addr: tuple[str, int]) -> bool:
        self.peer = addr  # udpin: whoever speaks to us is the vehicle
        return True


class TcpClient(Transport):
    stream = True


def make_transport(url: str) -> Transport:
    """The one factory for link addresses; refuses an unknown scheme."""
    scheme, host, port = parse_url(url)
    if scheme == "udpout":
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
        s.bind(("127.0.0.1" if host.startswith("127.") or host == "localhost" else "0.0.0.0", 0))
        try:
            ip = socket.gethostbyname(host)
        except OSError:
            s.close()
            raise InputError(expected("link url", "a resolvable host", url)) from None
        return Transport(s, (ip, port))
    if scheme == "udpin":
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.bind((host, port))
        return UdpIn(s, None)
    s = socket.create_connection((host, port), timeout=5.0)
    return TcpClient(s, (host, port))
