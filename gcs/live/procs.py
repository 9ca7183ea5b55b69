"""Work done in a fresh interpreter off the loop (:func:`call_in_subprocess`: the rendezvous
planner). Like every child the project starts, it dies with its parent
(:func:`sim.procs.parent_watch`)."""

from __future__ import annotations

import concurrent.futures
import importlib
import pickle
import subprocess
import sys
from typing import Any

from gcs.errors import GcsError
from sim.procs import parent_watch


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
            preexec_fn=parent_watch(),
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
