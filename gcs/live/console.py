"""The live console of ``gcs run``, drawn by its own low-priority process.

The control loop never renders: at most ``hz`` times a second it hands a small snapshot
(plain numbers, built from what its last tick already computed) to :class:`ConsoleProcess`,
which writes it as one JSON line to a pipe without blocking (a frame the console cannot take
yet is dropped and counted, never waited for). ``python -m gcs.live.console`` reads the newest
line and draws the table with rich on the terminal it inherited, at ``nice`` +10, so on a
busy machine the vehicles' controllers get the CPU first.
"""

from __future__ import annotations

import json
import logging
import math
import os
import subprocess
import sys
import time
from collections.abc import Callable
from typing import Any

from sim.procs import parent_watch

log = logging.getLogger("gcs.live.console")

SNAPSHOT_HZ = 4.0
NICE = 10


class ConsoleProcess:
    """The writer side: rate-limited, non-blocking snapshots to the console process."""

    def __init__(self, hz: float = SNAPSHOT_HZ, clock: Callable[[], float] = time.monotonic) -> None:
        self.period_s = 1.0 / hz
        self.clock = clock
        self.sent = 0
        self.dropped = 0
        self._next = -math.inf
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "gcs.live.console"],
            stdin=subprocess.PIPE,
            preexec_fn=_child_setup(),
        )
        assert self.proc.stdin is not None
        self._fd = self.proc.stdin.fileno()
        os.set_blocking(self._fd, False)
        self._pending = b""

    def offer(self, snapshot: Callable[[], dict[str, Any]]) -> None:
        """Build and send a snapshot if a frame is due (else nothing is built); never blocks."""
        now = self.clock()
        if now < self._next:
            return
        self._next = now + self.period_s
        if self.proc.poll() is not None:
            return
        if self._pending:  # finish a line the pipe took only part of, or skip this frame
            self._write(self._pending)
            if self._pending:
                self.dropped += 1
                return
        snap = snapshot()
        self._write((json.dumps(snap, default=_plain) + "\n").encode())

    def _write(self, data: bytes) -> None:
        try:
            n = os.write(self._fd, data)
        except BlockingIOError:
            self.dropped += 1
            return
        except BrokenPipeError:
            return
        self._pending = data[n:]
        if not self._pending:
            self.sent += 1

    def close(self, final: dict[str, Any] | None = None, timeout_s: float = 5.0) -> None:
        """Draw ``final`` (if given), then end the console process."""
        if self.proc.poll() is None:
            os.set_blocking(self._fd, True)
            try:
                if self._pending:
                    os.write(self._fd, self._pending)
                if final is not None:
                    os.write(self._fd, (json.dumps(final, default=_plain) + "\n").encode())
            except OSError as exc:  # the console went away first: nothing left to draw
                log.debug("console gone before the final frame: %s", exc)
        try:
            assert self.proc.stdin is not None
            self.proc.stdin.close()
        except OSError as exc:  # already closed by a broken pipe
            log.debug("console pipe already closed: %s", exc)
        try:
            self.proc.wait(timeout_s)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()


def _child_setup() -> Callable[[], None]:
    """The console child's ``preexec_fn``: it dies with its parent and runs at a lower
    priority than the loop it draws."""
    watch = parent_watch()

    def setup() -> None:
        watch()
        try:
            os.nice(NICE)
        except OSError:
            return  # not allowed here: the console still runs off the control loop

    return setup


def _plain(x: Any) -> Any:
    try:
        return float(x)
    except (TypeError, ValueError):
        return str(x)


# ----------------------------------------------------------------------------- the drawing side


def _fmt(x: Any, spec: str, none: str = "-") -> str:
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return none
    return format(x, spec)


def vehicle_table(rows: list[dict[str, Any]], title: str) -> Any:
    """One row per vehicle (``gcs run``'s console and ``gcs status``)."""
    from rich.table import Table

    t = Table(title=title)
    cols = ("id", "mode", "armed", "x (m)", "y (m)", "speed", "omega", "loss", "heard", "error", "in law")
    for c in cols:
        t.add_column(c, justify="right")
    for r in rows:
        t.add_row(
            str(r.get("id")),
            str(r.get("mode")),
            "yes" if r.get("armed") else "no",
            _fmt(r.get("x"), ".1f"),
            _fmt(r.get("y"), ".1f"),
            _fmt(r.get("speed"), ".1f"),
            _fmt(r.get("omega"), "+.3f"),
            _fmt(100 * r["loss"] if r.get("loss") is not None else None, ".1f") + "%",
            _fmt(r.get("age"), ".2f") + "s",
            _fmt(r.get("err"), ".2f"),
            "yes" if r.get("active") else "no",
        )
    return t


def render(snap: dict[str, Any]) -> Any:
    """The rich renderable of one snapshot (a table of vehicles, progress, warnings)."""
    from rich.console import Group
    from rich.progress_bar import ProgressBar
    from rich.text import Text

    title = (
        f"{snap.get('name', '')}: {snap.get('state', '?')}, phase {snap.get('phase', '?')}, "
        f"t = {_fmt(snap.get('t_s'), '.1f')} s, ticks {snap.get('ticks', 0)}, "
        f"late {snap.get('late_ticks', 0)}"
    )
    parts: list[Any] = [
        vehicle_table(snap.get("rows", []), title),
        ProgressBar(total=1.0, completed=float(snap.get("progress", 0.0)), width=60),
    ]
    for w in snap.get("warnings", []):
        parts.append(Text(f"DEGRADED: {w}", style="bold red"))
    return Group(*parts)


def main() -> int:
    """Draw every snapshot line read from stdin until it closes, then print the last frame.

    On a terminal the live table is drawn on the alternate screen and redrawn whole each frame,
    so lines other processes write to the same terminal meanwhile (a warning on stderr) cannot
    shift it and leave stale rows behind; the last frame stays in the scrollback."""
    from rich.console import Console
    from rich.live import Live

    console = Console()
    last: dict[str, Any] | None = None
    with Live(console=console, auto_refresh=False, transient=False, screen=console.is_terminal) as live:
        for line in sys.stdin:
            try:
                snap = json.loads(line)
            except ValueError:
                continue  # a torn line from a killed writer: the next one will do
            if isinstance(snap, dict):
                last = snap
                live.update(render(snap), refresh=True)
    if last is not None and console.is_terminal:
        console.print(render(last))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
