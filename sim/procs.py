"""Process lifetimes, for every process the project starts (pools, agents, console, workers):
a child never outlives the process that started it, and a stop signal ends a process
cleanly, or within :data:`ORPHAN_GRACE_S` once its parent is gone.

No MAVLink, no Zenoh: ``sim`` and ``gcs`` both use it (``gcs`` takes from ``sim`` only this
module and :mod:`sim.fixedrate`; tests/test_layering.py holds the rule).

Linux's ``PR_SET_PDEATHSIG`` makes the kernel send a child SIGTERM when the thread that started
it ends (the parent's main thread here, so: when the parent dies, by any signal, SIGKILL
included). Elsewhere :func:`parent_watch` is a no-op.
"""

from __future__ import annotations

import ctypes
import os
import signal
import sys
from collections.abc import Callable

ORPHAN_GRACE_S = 1.0  # an orphan's clean stop gets this long, then the process ends
_PR_SET_PDEATHSIG = 1


def parent_watch() -> Callable[[], None]:
    """A ``preexec_fn`` for :class:`subprocess.Popen`, made in the parent: the child gets
    SIGTERM when its parent dies, and ends at once if the parent died before it could ask
    (the gap between ``fork`` and ``prctl``)."""
    parent = os.getpid()

    def preexec() -> None:
        if not sys.platform.startswith("linux"):
            return
        try:
            ctypes.CDLL(None, use_errno=True).prctl(_PR_SET_PDEATHSIG, int(signal.SIGTERM))
        except (OSError, AttributeError):
            return
        if os.getppid() != parent:
            os._exit(1)

    return preexec


def stop_on_signals(
    stop: Callable[[], None], signals: tuple[int, ...] = (signal.SIGTERM, signal.SIGINT)
) -> None:
    """Call ``stop`` on the first of ``signals``; later ones are ignored, the process being
    already on its way out. ``stop`` typically sets a ``threading.Event``, which takes a lock:
    a second signal handled while the first handler held it (handlers nest, in the main
    thread) would wait for that lock forever, so the handlers are switched off before
    ``stop`` runs.

    A signal that finds the parent gone (the kernel's death signal, or anyone's signal to an
    orphan) also arms a timer: the clean stop gets :data:`ORPHAN_GRACE_S`, then SIGALRM's
    default action ends the process. A child whose parent lives stops at its own pace."""
    parent = os.getppid()

    def handler(_signum: int, _frame: object) -> None:
        if os.getppid() != parent:
            signal.signal(signal.SIGALRM, signal.SIG_DFL)
            signal.setitimer(signal.ITIMER_REAL, ORPHAN_GRACE_S)
        for s in signals:
            signal.signal(s, signal.SIG_IGN)
        stop()

    for s in signals:
        signal.signal(s, handler)
