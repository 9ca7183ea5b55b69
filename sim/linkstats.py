"""What a vehicle counts of its link, pure: sequence-number loss per sender
(:class:`SeqTracker`) and the endpoint's traffic counters (:class:`LinkStats`)."""

from __future__ import annotations

from dataclasses import dataclass, field


class SeqTracker:
    """Windowed sequence-number accounting for one sender: duplicates and reordering are not loss.

    Sequence numbers (mod 256) are unwrapped against the newest one; a number behind it but
    inside the 128-wide window fills its gap (reordered), a number seen before is a duplicate.
    ``lost = expected - received`` with ``expected`` the span from the first to the newest.
    """

    WINDOW = 128
    _FULL = (1 << WINDOW) - 1

    def __init__(self) -> None:
        self.newest: int | None = None  # unwrapped position of the newest sequence number
        self.first = 0
        self.seen = 0  # bit k set: position ``newest - k`` was received (k < WINDOW)
        self.received = self.duplicates = self.reordered = self.late = 0

    def add(self, seq: int) -> None:
        """Account one received sequence number (O(1): the window is a bit mask, so a busy
        pool does not rebuild a set per frame)."""
        if self.newest is None:
            self.newest = self.first = seq
            self.seen = 1
            self.received = 1
            return
        delta = (seq - self.newest) % 256
        if 0 < delta < 128:
            self.newest += delta
            self.seen = ((self.seen << delta) | 1) & self._FULL
            self.received += 1
            return
        back = (256 - delta) % 256  # how far behind the newest (0: the newest again)
        if back >= self.WINDOW:
            self.late += 1
            return
        bit = 1 << back
        if self.seen & bit:
            self.duplicates += 1
            return
        self.reordered += 1
        self.seen |= bit
        self.received += 1

    @property
    def lost(self) -> int:
        return 0 if self.newest is None else max(0, self.newest - self.first + 1 - self.received)

    @property
    def loss_ratio(self) -> float:
        expected = self.received + self.lost
        return self.lost / expected if expected else 0.0


@dataclass
class LinkStats:
    rx_datagrams: int = 0
    rx_bytes: int = 0
    rx_frames: int = 0
    tx_frames: int = 0
    tx_bytes: int = 0
    counters: dict[str, int] = field(default_factory=dict)

    def count(self, name: str, k: int = 1) -> None:
        self.counters[name] = self.counters.get(name, 0) + k
