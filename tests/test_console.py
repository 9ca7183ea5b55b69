"""The console process: the control loop hands it snapshots and never waits for it."""

from __future__ import annotations

import os
import signal
import threading

from rich.console import Console

from gcs.live.console import ConsoleProcess, render


def _snap(n: int, k: int) -> dict:
    rows = [
        {
            "id": i,
            "mode": "GUIDED",
            "armed": True,
            "x": 1.0 * i,
            "y": 2.0,
            "speed": 8.0,
            "omega": 0.01,
            "loss": 0.0,
            "age": 0.01,
            "err": 0.5,
            "active": True,
        }
        for i in range(1, n + 1)
    ]
    return {
        "name": "t",
        "state": "flying",
        "phase": "path",
        "t_s": k,
        "ticks": k,
        "late_ticks": 0,
        "progress": 0.5,
        "rows": rows,
        "warnings": ["late ticks"],
    }


def test_a_stopped_console_never_blocks_the_loop_and_frames_are_dropped() -> None:
    con = ConsoleProcess(hz=1e9)  # every offer is due
    os.kill(con.proc.pid, signal.SIGSTOP)  # a console that draws nothing (a stuck terminal)
    try:
        done = threading.Event()

        def offer_many() -> None:
            for k in range(2000):  # ~400 kB of snapshots: far more than a pipe holds
                con.offer(lambda k=k: _snap(50, k))
            done.set()

        th = threading.Thread(target=offer_many, daemon=True)
        th.start()
        th.join(60.0)
        assert done.is_set(), "offer() blocked on a console that does not read"
        assert con.dropped > 0 and con.sent > 0, (con.sent, con.dropped)
    finally:
        os.kill(con.proc.pid, signal.SIGCONT)
        con.close()
    assert con.proc.returncode == 0


def test_render_shows_every_vehicle_and_the_warnings() -> None:
    c = Console(record=True, width=160)
    c.print(render(_snap(3, 7)))
    text = c.export_text()
    assert "phase path" in text and "DEGRADED: late ticks" in text
    assert all(f"│  {i} │" in text for i in (1, 2, 3))
