"""When to send ArduPlane's GUIDED set-points, and what their acknowledgements said.

ArduPlane keeps a ``GUIDED_CHANGE_SPEED`` / ``_HEADING`` target until the next one, so a value
is sent when it moved beyond its deadband, or again after ``REFRESH_S`` (a repeat only covers a
lost datagram). Every ``COMMAND_ACK`` is counted by command and result; a command refused
``GIVE_UP_AFTER`` times in a row (DENIED, FAILED, UNSUPPORTED) is no longer sent, and the
refusal is kept for the supervisor to say. Pure: time enters as arguments."""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field

from gcs.link.ids import (
    CHANGE_ALTITUDE,
    CHANGE_HEADING,
    CHANGE_SPEED,
    RESULT_ACCEPTED,
    RESULT_IN_PROGRESS,
    RESULT_NAMES,
)

GUIDED_SLEW = (CHANGE_SPEED, CHANGE_ALTITUDE, CHANGE_HEADING)
NAMES = {
    CHANGE_SPEED: "GUIDED_CHANGE_SPEED",
    CHANGE_ALTITUDE: "GUIDED_CHANGE_ALTITUDE",
    CHANGE_HEADING: "GUIDED_CHANGE_HEADING",
}
DEADBAND = {CHANGE_SPEED: 0.05, CHANGE_ALTITUDE: 0.2, CHANGE_HEADING: 0.2}  # m/s, m, degrees
REFRESH_S = 1.0
GIVE_UP_AFTER = 5
HISTORY = 64  # set-points kept with their send times (which one a vehicle holds, if its link went)


@dataclass
class SetpointSender:
    """One vehicle's GUIDED set-points in flight."""

    last: dict[int, tuple[float, float]] = field(default_factory=dict)  # command -> (value, sent at)
    acks: dict[str, int] = field(default_factory=dict)  # "GUIDED_CHANGE_SPEED DENIED" -> count
    refused_in_row: dict[int, int] = field(default_factory=dict)
    gave_up: dict[int, str] = field(default_factory=dict)  # command -> the last refusal's result
    history: deque[tuple[int, float, float]] = field(default_factory=lambda: deque(maxlen=HISTORY))

    def due(self, command: int, value: float, now_s: float) -> bool:
        """Whether ``value`` should go out now."""
        if command in self.gave_up:
            return False
        prev = self.last.get(command)
        if prev is None:
            return True
        old, at = prev
        moved = abs(value - old)
        if command == CHANGE_HEADING:
            moved = abs(math.remainder(value - old, 360.0))
        return moved > DEADBAND[command] or now_s - at >= REFRESH_S

    def sent(self, command: int, value: float, now_s: float) -> None:
        self.last[command] = (value, now_s)
        self.history.append((command, value, now_s))

    def held_since(self, command: int, since_s: float) -> list[float]:
        """The values of ``command`` the vehicle may hold if nothing sent after ``since_s`` is
        known to have arrived: each one sent since then, and the last one before."""
        sent = [(v, t) for c, v, t in self.history if c == command]
        before = [v for v, t in sent if t < since_s][-1:]
        return before + [v for v, t in sent if t >= since_s]

    def acked(self, command: int, result: int, now_s: float) -> None:
        name = f"{NAMES.get(command, command)} {RESULT_NAMES.get(result, result)}"
        self.acks[name] = self.acks.get(name, 0) + 1
        if result in (RESULT_ACCEPTED, RESULT_IN_PROGRESS):
            self.refused_in_row[command] = 0
            return
        n = self.refused_in_row.get(command, 0) + 1
        self.refused_in_row[command] = n
        if n >= GIVE_UP_AFTER and command not in self.gave_up:
            self.gave_up[command] = RESULT_NAMES.get(result, str(result))

    @property
    def refusals(self) -> int:
        return sum(n for k, n in self.acks.items() if not k.endswith(("ACCEPTED", "IN_PROGRESS")))
