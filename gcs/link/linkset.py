"""The fleet's links (:class:`LinkSet`): one selector over every link's transport, receive
budgets, heartbeats, the tlog and the traffic forward."""

from __future__ import annotations

import logging
import math
import selectors
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from gcs.config.links import parse_url
from gcs.errors import InputError, LinkError, expected
from gcs.link.ids import RESULT_NAMES
from gcs.link.tlog import TlogWriter, close_all
from gcs.link.transport import SharedUdp, Transport, UdpHub, make_transport
from gcs.link.vehicle import VehicleLink

log = logging.getLogger("gcs.link")


def _some_vehicles(names: list[str], of: int, shown: int = 8) -> str:
    """``vehicle 3`` / ``vehicles 3, 5`` / ``40 of 1000 vehicles (1, 2, ... and 32 more)``: an
    error about a large fleet stays readable."""
    if len(names) == 1:
        return f"vehicle {names[0]}"
    if len(names) <= shown:
        return "vehicles " + ", ".join(names)
    return f"{len(names)} of {of} vehicles ({', '.join(names[:shown])} and {len(names) - shown} more)"


@dataclass
class LinkSet:
    """All vehicle links with one selector; optional tlog and traffic forward."""

    links: list[VehicleLink]
    tlog: TlogWriter | None = None
    forward_url: str | None = None
    clock: Callable[[], float] = time.monotonic
    sel: selectors.BaseSelector = field(default_factory=selectors.DefaultSelector)
    heartbeat_s: float = 1.0  # ground-station heartbeat period (real seconds)
    rx_busy_s: float = 0.0  # time spent reading and parsing (not waiting)
    pump: Callable[[], object] | None = None  # lockstep: advance the pool one period (and read it)
    receive_budget_s: float | None = None  # real seconds of reading per poll (None: no limit)

    def __post_init__(self) -> None:
        self._deferred: set[VehicleLink | UdpHub] = set()  # sockets the last poll left unread
        self._carried: list[VehicleLink] = []  # shared-socket links read but left unhandled
        self.behind = False  # the last poll left ready sockets unread
        self.budget_spent_polls = self.shed_datagrams = 0
        self._fwd: Transport | None = None
        self._fwd_parser = VehicleLink._new_parser()
        if self.forward_url is not None:
            scheme, _host, _port = parse_url(self.forward_url)
            if scheme != "udpout":
                raise InputError(expected("forward", "udpout:HOST:PORT", self.forward_url))
            self._fwd = make_transport(self.forward_url)
            self.sel.register(self._fwd.sock, selectors.EVENT_READ, None)
        self.hubs: list[UdpHub] = []  # the shared sockets among the links' transports
        self._by_transport = {lk.transport: lk for lk in self.links}
        for link in self.links:
            if link.tlog is None:  # a link may bring its own (a fleet over several pools: one per pool)
                link.tlog = self.tlog
            if self._fwd is not None:
                link.forward = self._fwd.send
            t = link.transport
            if isinstance(t, SharedUdp):
                if t.hub not in self.hubs:
                    self.hubs.append(t.hub)
                    self.sel.register(t.hub.sock, selectors.EVENT_READ, t.hub)
            else:
                self.sel.register(t.sock, selectors.EVENT_READ, link)
        self._sockets: list[Transport | UdpHub] = [
            *self.hubs,
            *(lk.transport for lk in self.links if not isinstance(lk.transport, SharedUdp)),
        ]

    @property
    def kernel_drops(self) -> int:
        """Datagrams the kernel dropped on the links' sockets (their buffers were full)."""
        return sum(x.kernel_drops for x in self._sockets)

    @property
    def foreign_datagrams(self) -> int:
        """Datagrams the shared sockets received from no link's vehicle (a link's own socket
        counts them in the link's counters, ``foreign_datagram``)."""
        return sum(h.foreign_datagrams for h in self.hubs)

    def poll(self, timeout_s: float) -> int:
        """Read the ready sockets; returns the number of datagrams handled.

        With a :attr:`receive_budget_s` the reading stops once the budget is spent: the
        sockets not read yet go first at the next poll (so none starves), and until a poll
        gets through them all the set is *behind*. Behind, an older datagram of nothing but
        streamed state (``LOCAL_POSITION_NED`` / ``ATTITUDE``) is dropped unread when a newer
        one of the same messages from the same vehicle is waiting: the newest state is what the
        law needs, and a backlog then shrinks instead of growing. Commands' answers, heartbeats
        and text are always read. Both are counted (:attr:`shed_datagrams`,
        :attr:`budget_spent_polls`) and the supervisor says them."""
        n = 0
        # datagrams the last poll read and left in inboxes are here already: do not wait for more
        events = self.sel.select(0.0 if self._carried else max(0.0, timeout_s))
        t0 = time.perf_counter()
        budget = self.receive_budget_s
        deadline = math.inf if budget is None else t0 + budget
        first = self._deferred  # last poll's unread sockets go first
        if first:
            events.sort(key=lambda e: e[0].data not in first)
        deferred: set[VehicleLink | UdpHub] = set()
        carried: list[VehicleLink] = []  # their datagrams wait in their inboxes
        shed = self.behind
        done = 0  # links handled: one at least a poll, so the reading always progresses

        def handle(lk: VehicleLink) -> int:
            nonlocal done
            if done and time.perf_counter() > deadline:
                carried.append(lk)
                return 0
            done += 1
            return self._handle(lk, shed)

        for lk in self._carried:  # what the last poll read and left first
            n += handle(lk)
        for key, _ in events:
            src = key.data
            if src is None:
                n += self._from_forward()
            elif deferred or (done and time.perf_counter() > deadline):
                deferred.add(src)
            elif isinstance(src, UdpHub):
                waiting = set(carried)
                for t in src.read(deadline):
                    lk = self._by_transport[t]
                    if lk not in waiting:  # a carried link's older datagrams go first next poll
                        n += handle(lk)
            else:  # a socket of its own (read now: the deadline was checked above)
                done += 1
                n += self._handle(src, shed)
        self._carried = carried
        self._deferred = deferred
        if deferred or carried:
            self.budget_spent_polls += 1
        self.behind = bool(deferred or carried)
        self.rx_busy_s += time.perf_counter() - t0
        return n

    def _handle(self, link: VehicleLink, shed: bool) -> int:
        """Read one link's waiting datagrams (behind: without the superseded ones)."""
        batch = link.transport.recv()
        if shed and len(batch) > 1:
            kept = link.shed_superseded(batch)
            self.shed_datagrams += len(batch) - len(kept)
            for d, age, frames in kept:
                link.receive(d, age, frames)
            return len(kept)
        for d, age in batch:
            link.receive(d, age)
        return len(batch)

    def _from_forward(self) -> int:
        """Frames from the forward peer (a ground station watching) go to the vehicle they target."""
        assert self._fwd is not None
        targets = [(lk.sysid, lk) for lk in self.links if lk.sysid is not None]  # ids repeat across pools
        n = 0
        for d, _ in self._fwd.recv():
            for m in self._fwd_parser.parse_buffer(d) or []:
                if isinstance(m, mavlink.MAVLink_bad_data | mavlink.MAVLink_unknown):
                    continue
                ts = getattr(m, "target_system", 0)
                for sysid, link in targets:
                    if ts in (0, sysid):
                        link.transport.send(bytes(m.get_msgbuf()))
                n += 1
            self._fwd_parser = VehicleLink._new_parser()
        return n

    def wait(self, done: Callable[[], bool], timeout_s: float) -> bool:
        """Pump the links until ``done()`` or the timeout; heartbeats keep flowing meanwhile."""
        heartbeat_s = self.heartbeat_s
        t_end = self.clock() + timeout_s
        next_hb = self.clock()
        while True:
            if done():
                return True
            now = self.clock()
            if now >= t_end:
                return False
            if now >= next_hb:
                for lk in self.links:
                    lk.heartbeat()
                next_hb = now + heartbeat_s
            if self.pump is not None:
                self.pump()
            else:
                self.poll(min(0.02, t_end - now))

    def command(
        self,
        links: list[VehicleLink],
        command: int,
        params: tuple[float, ...],
        timeout_s: float = 1.0,
        retries: int = 3,
        what: str = "",
    ) -> None:
        """Send one ``COMMAND_LONG`` to each link and wait for every ``COMMAND_ACK``, retrying a
        silent vehicle up to ``retries`` times (silent: no answer ``timeout_s`` after the last
        answer of any link). Raises :class:`LinkError` naming each vehicle that
        answered other than ACCEPTED (with its last STATUSTEXT) or never answered."""
        label = what or f"command {command}"
        for lk in links:
            lk.command_long(command, *params)
        for attempt in range(retries + 1):
            self._await_answers(links, command, timeout_s)
            silent = [lk for lk in links if lk.pending[command].result is None]
            if not silent or attempt == retries:
                break
            for lk in silent:
                lk.command_long(command, *params)
        problems: dict[str, list[str]] = {}  # what went wrong -> the vehicles it went wrong for
        reasons = self.refusal_reasons(links, command, timeout_s)
        ids = Counter(lk.sysid for lk in links)
        for lk in links:
            r = lk.pending[command].result
            # system ids repeat across pools (vehicle_sysid): then the link's URL says which
            name = lk.name if ids[lk.sysid] < 2 else f"{lk.sysid} at {lk.url}"
            if r is None:
                problems.setdefault(f"no COMMAND_ACK after {retries + 1} tries", []).append(name)
            elif r != mavlink.MAV_RESULT_ACCEPTED:
                why = f" ({reasons[lk.url]})" if reasons.get(lk.url) else ""
                problems.setdefault(f"{RESULT_NAMES.get(r, r)}{why}", []).append(name)
        if problems:
            raise LinkError(
                f"{label}: expected ACCEPTED from every vehicle, got "
                + "; ".join(
                    _some_vehicles(names, len(links)) + f": {what}" for what, names in problems.items()
                )
            )

    def _await_answers(self, links: list[VehicleLink], command: int, timeout_s: float) -> None:
        """Until every link answered ``command``, or ``timeout_s`` passed with no new answer: a
        large fleet on a busy machine answers in a queue, and a vehicle is silent only once the
        answers stopped coming (bounded: each extension needs one more answer)."""

        def answered() -> int:
            return sum(lk.pending[command].result is not None for lk in links)

        got = answered()
        while got < len(links):
            before = got
            self.wait(lambda before=before: answered() > before, timeout_s)
            got = answered()
            if got == before:
                return

    def refusal_reasons(
        self, links: list[VehicleLink], command: int, timeout_s: float = 0.5
    ) -> dict[str, str | None]:
        """For each link (by its URL) whose last ``command`` was refused: the STATUSTEXT the
        vehicle sent with the refusal (it follows the ``COMMAND_ACK``; waited for at most
        ``timeout_s``), else its last STATUSTEXT, else None."""
        refused = [
            lk
            for lk in links
            if (p := lk.pending.get(command)) is not None
            and p.result is not None
            and p.result != mavlink.MAV_RESULT_ACCEPTED
        ]
        self.wait(
            lambda: all(lk.texts_received > lk.pending[command].texts_at_ack for lk in refused), timeout_s
        )
        return {lk.url: (lk.texts[-1] if lk.texts else None) for lk in refused}

    def close(self) -> None:
        for hub in self.hubs:
            self.sel.unregister(hub.sock)
        for lk in self.links:
            if not isinstance(lk.transport, SharedUdp):
                try:
                    self.sel.unregister(lk.transport.sock)
                except (KeyError, ValueError):
                    log.debug("link %s was not registered", lk.url)
            lk.close()
        if self._fwd is not None:
            self.sel.unregister(self._fwd.sock)
            self._fwd.close()
        self.sel.close()
        close_all([self.tlog, *(lk.tlog for lk in self.links)])
