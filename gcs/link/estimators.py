"""Pure estimators of one link's timing, fed numbers and never reading a socket or a clock:
sequence-number loss (:class:`SeqWindow`), the vehicle's boot clock mapped onto the bridge's
(:class:`VehicleClock`), the loop delay (:class:`LoopDelay`) and the reorder test of
telemetry samples (:func:`older`)."""

from __future__ import annotations

import math
from collections import deque


class SeqWindow:
    """Sequence-number loss for one sender in a 128-wide window (duplicates, reordering: not loss)."""

    _FULL = (1 << 128) - 1

    def __init__(self) -> None:
        self.top: int | None = None
        self.start = 0
        self.window = 0  # bit k set: position ``top - k`` was received (k < 128)
        self.received = 0
        self.duplicates = 0

    def add(self, seq: int) -> None:
        if self.top is None:
            self.top = self.start = seq
            self.window = 1
            self.received = 1
            return
        step = (seq - self.top) % 256
        if step and step < 128:
            self.top += step
            self.window = ((self.window << step) | 1) & self._FULL
            self.received += 1
            return
        back = (256 - step) % 256
        bit = 1 << back
        if back >= 128 or self.window & bit:  # seen, or too old to tell
            self.duplicates += 1
            return
        self.window |= bit
        self.received += 1

    @property
    def lost(self) -> int:
        return 0 if self.top is None else max(0, self.top - self.start + 1 - self.received)

    @property
    def loss(self) -> float:
        n = self.received + self.lost
        return self.lost / n if n else 0.0


class VehicleClock:
    """A vehicle's clock mapped onto a local clock without arrival jitter.

    The offset is the smallest ``arrival wall time - vehicle time / speedup`` seen over the
    last ``window_s`` (the sample that waited least), so a late poll or a busy process does not
    move where the vehicle *was*; the window is short so that a simulator lagging its speed-up
    (its clock drifting against the wall) is followed. Stamping states by their arrival instead put several
    centimetres of independent noise (jitter x speed-up x speed) into the neighbours' relative
    positions, which the law differences: Example 1's distributed formation chattered (20 m
    waypoint error). The centralised supervisor keeps arrival times (one process reads every
    vehicle, so most of the delay is common; the stamps did not help it in a loaded test run).
    """

    def __init__(self, window_s: float = 1.0) -> None:
        self.window_s = window_s
        self._q: deque[tuple[float, float]] = deque()
        self._last_vehicle_s = -math.inf
        self.offset_s: float | None = None  # local minus vehicle time (None: no sample yet)
        self.speedup = 1.0  # vehicle seconds per local second of the samples
        self.resets = 0

    def update(self, vehicle_s: float, arrival_wall_s: float, speedup: float) -> None:
        if vehicle_s < self._last_vehicle_s or speedup != self.speedup:  # a reboot, a new speed-up
            self._q.clear()
            self.resets += 1
        self._last_vehicle_s, self.speedup = vehicle_s, speedup
        off = arrival_wall_s - vehicle_s / speedup
        while self._q and self._q[-1][1] >= off:
            self._q.pop()
        self._q.append((arrival_wall_s, off))
        while self._q[0][0] < arrival_wall_s - self.window_s:
            self._q.popleft()
        self.offset_s = self._q[0][1]

    def local_time(self, vehicle_s: float) -> float:
        assert self.offset_s is not None
        return self.offset_s + vehicle_s / self.speedup

    def vehicle_time(self, local_s: float) -> float:
        assert self.offset_s is not None
        return (local_s - self.offset_s) * self.speedup


class LoopDelay:
    """How long after a command is sent the vehicle acts on it, on the clock states are stamped in.

    Each ``TIMESYNC`` answer carries the vehicle's clock when it read the request (``tc1``, the
    clock of ``time_boot_ms``). ``tc1 / speedup - sent`` is the uplink delay minus the
    clock offset; adding the link's current :class:`VehicleClock` offset (which holds the
    least downlink delay seen) gives the lead that carries a state stamped by that same
    mapping to the instant a command sent now takes effect. Offset and lead then move
    together, so ``stamp + lead`` is the vehicle's own time of measurement and of action
    whatever the split between the two directions (which round trips cannot tell apart). The
    least of the last ``window`` answers is kept.
    """

    def __init__(self, window: int = 4) -> None:
        self._raw: deque[float] = deque(maxlen=window)
        self.least_s = math.nan  # the least kept answer (NaN: none)

    def add(self, tc1_s: float, sent_local_s: float, speedup: float) -> None:
        """One answer: the vehicle's time in it (vehicle seconds) and when we asked (local)."""
        r = tc1_s / speedup - sent_local_s
        if math.isfinite(r):
            self._raw.append(r)
            self.least_s = min(self._raw)

    def delay_s(self, offset_s: float | None) -> float | None:
        """Local seconds from a state's stamp to when a command sent now acts, for the clock
        mapping's current ``offset_s``; None before the first answer."""
        if not self._raw or offset_s is None:
            return None
        return max(0.0, self.least_s + offset_s)

    def clear(self) -> None:
        self._raw.clear()
        self.least_s = math.nan


REBOOT_BACKSTEP_MS = 2000  # a sample older than the newest by more than this: the vehicle rebooted


def older(boot_ms: int, newest_ms: int) -> bool:
    """A telemetry sample measured no later than the newest one already taken (reordered or
    duplicated on the way), unless the step back is large enough to be a reboot."""
    return newest_ms - REBOOT_BACKSTEP_MS < boot_ms <= newest_ms and newest_ms > 0
