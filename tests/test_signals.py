"""Stopping on SIGTERM / SIGINT: a burst of signals must not deadlock a stopping process
(``gcs agent``, ``gcs router``, the ``gcs-sim`` pool), and an orphan's stop is bounded."""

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


@pytest.mark.parametrize("module", ["sim.procs"])
def test_a_burst_of_signals_stops_once_without_a_deadlock(module: str) -> None:
    """The first signal calls ``stop`` once; those that come while it runs are ignored. With the
    handlers left on the child hangs in its second handler."""
    code = CHILD.format(root=str(ROOT), module=module)
    try:
        out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    except subprocess.TimeoutExpired:
        pytest.fail(f"{module}.stop_on_signals: the child deadlocked on a burst of signals")
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "stopped once"


ORPHAN = r"""
import os, signal, subprocess, sys, time
sys.path.insert(0, {root!r})
from sim.procs import parent_watch

# this process starts a grandchild that dies with it, then dies by SIGKILL: the grandchild's
# stop never returns, and only the orphan's grace timer can end it
code = (
    "import sys, time; sys.path.insert(0, %r)\n"
    "from sim.procs import stop_on_signals\n"
    "stop_on_signals(lambda: time.sleep(3600))\n"
    "print('ready', flush=True)\n"
    "time.sleep(3600)\n"
) % {root!r}
p = subprocess.Popen(
    [sys.executable, "-c", code], stdout=subprocess.PIPE, text=True, preexec_fn=parent_watch()
)
assert p.stdout.readline().strip() == "ready"
print(p.pid, flush=True)
os.kill(os.getpid(), signal.SIGKILL)
"""


def test_an_orphan_whose_stop_hangs_ends_within_its_grace() -> None:
    """The parent dies by SIGKILL; the kernel's death signal reaches the child, whose stop
    hangs; the grace timer (sim.procs.ORPHAN_GRACE_S) ends it anyway, well within 2 s."""
    import time

    from sim.procs import ORPHAN_GRACE_S

    out = subprocess.run(
        [sys.executable, "-c", ORPHAN.format(root=str(ROOT))], capture_output=True, text=True, timeout=60
    )
    assert out.returncode == -9, out.stderr
    pid = int(out.stdout.split()[-1])
    t_end = time.monotonic() + 30.0
    while time.monotonic() < t_end and _alive(pid):
        time.sleep(0.05)
    assert not _alive(pid), f"the orphan {pid} is still running"
    assert ORPHAN_GRACE_S <= 1.0


def _alive(pid: int) -> bool:
    """A process that runs (a zombie waiting for its reaper does not)."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return False
    return stat.rsplit(")", 1)[1].split()[0] != "Z"
