"""Child processes that never outlive the bridge (pool, agents, console).

A ``gcs run`` killed hard (SIGKILL, a CI timeout) cannot run its clean-up; without this its
vehicle pool and agent processes would keep flying. Linux's ``PR_SET_PDEATHSIG`` makes the
kernel send each child SIGTERM when the process that started it dies; elsewhere it is a no-op.
"""

from __future__ import annotations

import ctypes
import signal
import sys

_PR_SET_PDEATHSIG = 1


def die_with_parent() -> None:
    """``preexec_fn`` for :class:`subprocess.Popen`: SIGTERM this child when its parent dies."""
    if not sys.platform.startswith("linux"):
        return
    try:
        ctypes.CDLL(None, use_errno=True).prctl(_PR_SET_PDEATHSIG, int(signal.SIGTERM))
    except (OSError, AttributeError):
        return
