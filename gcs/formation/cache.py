"""On-disk cache of gain designs, keyed by a hash of the formation and the method.

A thin I/O adapter around the pure designers: a cached design is verified again when it is
loaded (cheap), so a corrupt or stale file is never used; it is re-designed and rewritten.
The key also holds the designer's code and the solver's versions: on larger graphs the SDP's
optimum is not unique (the anchored LMI certifies stability, not the rate), so another
designer or solver may return other gains of another rate, and a design cached by them must
not stand in for this one's (a 10 x 10 lattice: 0.0051 /s with cvxpy 1.8.2 and clarabel 0.10.0,
0.0102 /s with cvxpy 1.9.4 and clarabel 0.11.1; ``constraints.txt`` pins the stack).
"""

from __future__ import annotations

import functools
import hashlib
import json
import os
from collections.abc import Callable
from importlib import metadata
from pathlib import Path

import numpy as np

from gcs.formation import gains
from gcs.formation.gains import GainDesign, design, verify
from gcs.formation.shapes import Formation

FORMAT_VERSION = 1


def default_dir() -> Path:
    """``$GCS_CACHE_DIR``, else ``$XDG_CACHE_HOME/gcs/gains``, else ``~/.cache/gcs/gains``."""
    if os.environ.get("GCS_CACHE_DIR"):
        return Path(os.environ["GCS_CACHE_DIR"])
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "gcs" / "gains"


@functools.cache
def designer_version() -> str:
    """What a design depends on besides its inputs: the designer's source and the versions of
    the solver stack (hashed)."""
    h = hashlib.sha256(Path(gains.__file__).read_bytes())
    for pkg in ("cvxpy", "clarabel", "numpy", "scipy"):
        try:
            h.update(f"|{pkg}={metadata.version(pkg)}".encode())
        except metadata.PackageNotFoundError:
            h.update(f"|{pkg}=none".encode())
    return h.hexdigest()[:16]


def design_key(formation: Formation, method: str, gain_max: float, formulation: str) -> str:
    h = hashlib.sha256()
    h.update(f"v{FORMAT_VERSION}|{designer_version()}|{method}|{formulation}|{gain_max!r}|".encode())
    h.update(formation.key())
    return h.hexdigest()[:32]


def cached_design(
    formation: Formation,
    method: str,
    gain_max: float,
    formulation: str = "auto",
    directory: Path | None = None,
    on_status: Callable[[str], None] | None = None,
) -> GainDesign:
    """Load a verified design from the cache, or design, verify and store it."""
    say = on_status or (lambda _m: None)
    root = directory or default_dir()
    key = design_key(formation, method, gain_max, formulation if method == "sdp" else "triangles")
    npz, meta_path = root / f"{key}.npz", root / f"{key}.json"
    if npz.exists() and meta_path.exists():
        try:
            w = np.load(npz)["edge_gains"]
            meta = json.loads(meta_path.read_text(encoding="utf-8"))
            ver = verify(formation, w)
            if ver.ok:
                return GainDesign(
                    method=meta["method"],
                    formulation=meta["formulation"],
                    edge_gains=w,
                    gain_max=float(meta["gain_max"]),
                    design_time_s=float(meta["design_time_s"]),
                    verification=ver,
                    certificate_eps=float(meta["certificate_eps"]),
                    solver_status=meta["solver_status"],
                    from_cache=True,
                )
            say(f"cached design {key} failed verification ({ver.reason}); designing again")
        except (OSError, ValueError, KeyError, json.JSONDecodeError) as exc:
            say(f"cached design {key} unreadable ({exc}); designing again")
    d = design(formation, method, gain_max, formulation, on_status)
    try:
        root.mkdir(parents=True, exist_ok=True)
        np.savez(npz, edge_gains=d.edge_gains)
        meta = {
            "method": d.method,
            "formulation": d.formulation,
            "gain_max": d.gain_max,
            "design_time_s": d.design_time_s,
            "certificate_eps": d.certificate_eps,
            "solver_status": d.solver_status,
            "formation": formation.name,
            "n": formation.n,
        }
        meta_path.write_text(json.dumps(meta, allow_nan=True), encoding="utf-8")
    except OSError as exc:
        say(f"could not write the design cache in {root} ({exc.strerror}); continuing without it")
    return d
