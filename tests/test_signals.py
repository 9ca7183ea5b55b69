"""Stopping on SIGTERM / SIGINT: a burst of signals must not deadlock a stopping process
(``gcs agent``, ``gcs router``, the ``gcs-sim`` pool)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.deterministic  # no wall clock in what it asserts (a hang is a failure)

ROOT = Path(__file__).resolve().parents[1]

CHILD = r"""
import os, signal, sys, threading
sys.path.insert(0, {root!r})
from {module} import stop_on_signals

lock = threading.Lock()  # not re-entrant, as the one threading.Event.set takes
calls = []


def stop():
    with lock:
        calls.append(1)
        # more signals while the first stop holds the lock: a handler nested here (they run at
        # the next bytecode boundary, in this thread) would wait for the lock forever
        os.kill(os.getpid(), signal.SIGTERM)
        os.kill(os.getpid(), signal.SIGINT)
        sum(range(100000))


stop_on_signals(stop)
os.kill(os.getpid(), signal.SIGTERM)
sum(range(100000))
assert calls == [1], calls
print("stopped once")
"""


@pytest.mark.parametrize("module", ["gcs.live.procs", "sim.cli"])
def test_a_burst_of_signals_stops_once_without_a_deadlock(module: str) -> None:
    """The first signal calls ``stop`` once; those that come while it runs are ignored. With the
    handlers left on (as before session 15) the child hangs in its second handler."""
    code = CHILD.format(root=str(ROOT), module=module)
    try:
        out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    except subprocess.TimeoutExpired:
        pytest.fail(f"{module}.stop_on_signals: the child deadlocked on a burst of signals")
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "stopped once"
