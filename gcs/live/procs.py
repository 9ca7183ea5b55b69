"""Child processes that never outlive the bridge (pool, agents, console, planning workers).

A ``gcs run`` killed hard (SIGKILL, a CI timeout) cannot run its clean-up; without this its
vehicle pool and agent processes would keep flying. Linux's ``PR_SET_PDEATHSIG`` makes the
kernel send each child SIGTERM when the process that started it dies; elsewhere it is a no-op.
"""

from __future__ import annotations

import concurrent.futures
import ctypes
import importlib
import pickle
import signal
import subprocess
import sys
from collections.abc import Callable
from typing import Any

from gcs.errors import GcsError

_PR_SET_PDEATHSIG = 1


def stop_on_signals(
    stop: Callable[[], None], signals: tuple[signal.Signals, ...] = (signal.SIGTERM, signal.SIGINT)
) -> None:
    """Call ``stop`` on the first of ``signals``; later ones are ignored, the process being
    already on its way out. ``threading.Event.set`` takes a lock, and a second signal handled
    while the first handler held it (handlers nest, in the main thread) waited for that lock
    forever: a ``gcs agent`` process sent a burst of SIGTERMs at shutdown was found an hour
    later, its main thread four handlers deep. The handlers are switched off before ``stop``
    runs, so none can nest inside it."""

    def handler(_signum: int, _frame: object) -> None:
        for s in signals:
            signal.signal(s, signal.SIG_IGN)
        stop()

    for s in signals:
        signal.signal(s, handler)


def die_with_parent() -> None:
    """``preexec_fn`` for :class:`subprocess.Popen`: SIGTERM this child when its parent dies."""
    if not sys.platform.startswith("linux"):
        return
    try:
        ctypes.CDLL(None, use_errno=True).prctl(_PR_SET_PDEATHSIG, int(signal.SIGTERM))
    except (OSError, AttributeError):
        return


def call_in_subprocess(module: str, function: str, *args: Any) -> concurrent.futures.Future[Any]:
    """``module.function(*args)`` in a fresh interpreter (``python -m gcs.live.procs``), arguments
    and result pickled through its pipes; a thread waits for it so the caller's loop does not.

    Unlike a ``multiprocessing`` spawn pool this never re-imports the caller's ``__main__``, so
    an operator script without an ``if __name__ == "__main__"`` guard can plan off its loop too.
    The child dies with its parent; its error comes back as the future's exception.
    """
    payload = pickle.dumps((module, function, args), protocol=pickle.HIGHEST_PROTOCOL)

    def run() -> Any:
        proc = subprocess.run(
            [sys.executable, "-m", "gcs.live.procs"],
            input=payload,
            capture_output=True,
            preexec_fn=die_with_parent,
            check=False,
        )
        if proc.returncode != 0:
            tail = proc.stderr.decode(errors="replace").strip().splitlines()[-3:]
            raise GcsError(
                f"{module}.{function} in a worker process: exit {proc.returncode}: {' | '.join(tail)}"
            )
        return pickle.loads(proc.stdout)

    ex = concurrent.futures.ThreadPoolExecutor(1, thread_name_prefix="gcs-worker")
    fut = ex.submit(run)
    ex.shutdown(wait=False)
    return fut


def _worker_main() -> None:
    module, function, args = pickle.loads(sys.stdin.buffer.read())
    result = getattr(importlib.import_module(module), function)(*args)
    sys.stdout.buffer.write(pickle.dumps(result, protocol=pickle.HIGHEST_PROTOCOL))
    sys.stdout.buffer.flush()


if __name__ == "__main__":
    _worker_main()
