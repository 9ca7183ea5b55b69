"""Timing helpers: medians of repeated runs, ratios against a baseline timed in the same process;
and what several benches share: a lockstep flight, the law ``gcs check`` suggests."""

from __future__ import annotations

import statistics
import time
from collections.abc import Callable
from typing import Any


def median_s(fn: Callable[[], object], repeat: int = 7, number: int = 1) -> float:
    """Median wall time of ``number`` calls, over ``repeat`` rounds, per call."""
    fn()  # warm up
    rounds = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        for _ in range(number):
            fn()
        rounds.append((time.perf_counter() - t0) / number)
    return statistics.median(rounds)


def fmt_s(seconds: float) -> str:
    for unit, scale in (("s", 1.0), ("ms", 1e-3), ("us", 1e-6)):
        if seconds >= scale:
            return f"{seconds / scale:8.2f} {unit}"
    return f"{seconds * 1e9:8.1f} ns"


def fly_lockstep(data: dict[str, Any]) -> tuple[str, dict[str, Any]]:
    """Fly the scenario ``data`` (a parsed TOML table) centralised in lockstep on the simulated
    pool, in a temporary folder: the final state and the run's metrics."""
    import tempfile
    from pathlib import Path

    import tomli_w

    from gcs.fleet import Fleet

    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "scenario.toml"
        path.write_text(tomli_w.dumps(data))
        with Fleet.connect(path, sim=True, lockstep=True, out_dir=Path(tmp) / "run") as fleet:
            fleet.arm()
            final = fleet.fly()
            return final, fleet.write_report(compare_model=False, figures_png=False)


def fitted_law(data: dict[str, Any], delay_s: float = 0.0) -> dict[str, Any]:
    """``data`` (a parsed scenario table) with the ``[gains]`` cap, ``m`` and ``turn_length_m``
    ``gcs check`` suggests for its vehicles answering ``delay_s`` later
    (:func:`gcs.preflight.loop_fit`), as a user who heeds its ``loop_gain`` finding flies them;
    unchanged where the loop gain already fits (``K tau < 1``)."""
    from gcs import config
    from gcs.formation.cache import cached_design
    from gcs.preflight import loop_fit

    cfg = config.parse(data)
    d = cached_design(cfg.formation, cfg.gains.method, cfg.gains.gain_max_per_s, cfg.gains.formulation)
    f = loop_fit(cfg, d, delay_s=delay_s)
    if f.k_tau < 1.0:
        return data
    gains = {**data.get("gains", {}), "gain_max_per_s": f.gain_max_per_s}
    return {**data, "gains": gains, "law": {**data["law"], "m": f.m, "turn_length_m": f.turn_length_m}}
