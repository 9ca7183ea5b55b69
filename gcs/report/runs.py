"""A run's report written into its folder (:mod:`gcs.runfolder` names the files), read back,
or rebuilt from the vehicles' own telemetry (the states :func:`gcs.link.tlog.read_states`
reads from the tlogs)."""

from __future__ import annotations

import dataclasses
import json
import shutil
from collections.abc import Callable
from pathlib import Path as FsPath
from typing import Any

import numpy as np
from numpy.typing import NDArray

from gcs.errors import ConfigError
from gcs.model import RunResult, slot_ordered
from gcs.planning.dubins import Path
from gcs.predict import MAX_PREDICT_S
from gcs.report.figures import figures
from gcs.report.markdown import markdown
from gcs.report.metrics import metrics, to_json
from gcs.runfolder import METRICS as METRICS_FILE
from gcs.runfolder import MISSION, RUN_DATA, SCENARIO, RunFolder
from gcs.runfolder import REPORT as REPORT_FILE


def save_run(result: RunResult, out: FsPath) -> None:
    """Raw run data (``run.npz``) so the report can be rebuilt later."""
    arrays = dict(result.data)
    if result.offsets_m is not None:
        arrays["offsets_m"] = result.offsets_m
    dest = RunFolder(out).file(RUN_DATA)
    tmp = dest.with_name(f".{dest.name}.tmp.npz")
    np.savez_compressed(tmp, **arrays)
    tmp.replace(dest)


def from_states(
    result: RunResult,
    positions: dict[int, NDArray[np.float64]],
    headings: dict[int, NDArray[np.float64]],
    vehicle_t0_s: float,
) -> RunResult:
    """The same run with positions and headings rebuilt from the vehicles' own telemetry
    (:func:`gcs.link.tlog.read_states`: per agent, rows ``(t_boot_s, x_m, y_m)`` and
    ``(t_boot_s, psi_rad)``) on the recorded tick times; ``vehicle_t0_s`` is the vehicles'
    clock at mission time 0 (``mission.json``'s ``vehicle_time_at_start_s``)."""
    n = result.cfg.formation.n
    grid = result.data["t_s"] + vehicle_t0_s
    q = np.full((len(grid), n, 2), np.nan)
    psi = np.full((len(grid), n), np.nan)
    for k in range(1, n + 1):
        p, a = positions.get(k), headings.get(k)
        if p is None or a is None or len(p) < 2 or len(a) < 2:
            continue
        # the ticks are stamped when their commands act (up to the loop delay after the last
        # sample): hold the last sample that long, no longer
        x = np.interp(grid, p[:, 0], p[:, 1], left=np.nan)
        y = np.interp(grid, p[:, 0], p[:, 2], left=np.nan)
        ps = np.interp(grid, a[:, 0], a[:, 1], left=np.nan)
        stale = (grid > p[-1, 0] + MAX_PREDICT_S) | (grid > a[-1, 0] + MAX_PREDICT_S)
        q[:, k - 1, 0], q[:, k - 1, 1], psi[:, k - 1] = (np.where(stale, np.nan, v) for v in (x, y, ps))
    data = dict(result.data)
    data["q_m"], data["psi_rad"] = q, psi
    return dataclasses.replace(result, data=data)


_MISSION_KEYS = {
    "scenario", "seed", "assembly_time_s", "plan_method", "plan_time_s", "anchor_offset_m",
    "completed", "arrival_error_m", "gains", "path",
}  # fmt: skip


def run_extras(run_dir: str | FsPath) -> dict[str, Any]:
    """What a live run added to its ``mission.json`` (the vehicles' clock at the start, the
    speed-up, the signal that interrupted it), for a rebuilt report to keep."""
    doc = json.loads(RunFolder(FsPath(run_dir)).read_text(MISSION))
    return {k: v for k, v in doc.items() if k not in _MISSION_KEYS}


def vehicle_time_at_start_s(run_dir: str | FsPath) -> float:
    """The vehicles' clock at mission time 0 of a live run, from its ``mission.json``."""
    t0 = json.loads(RunFolder(FsPath(run_dir)).read_text(MISSION)).get("vehicle_time_at_start_s")
    if t0 is None:
        raise ConfigError("mission.json: expected vehicle_time_at_start_s (a live run), got none")
    return float(t0)


def save_mission(result: RunResult, out: FsPath, extra: dict[str, Any] | None = None) -> None:
    """What ``gcs report`` needs besides the arrays: the flown path and the mission's events."""
    path = result.path
    doc = {
        "scenario": result.cfg.name,
        "seed": result.seed,
        "assembly_time_s": result.assembly_time_s,
        "plan_method": result.plan_method,
        "plan_time_s": result.plan_time_s,
        "anchor_offset_m": result.anchor_offset_m,
        "completed": result.completed,
        "arrival_error_m": result.arrival_error_m,
        "gains": {
            "method": result.design.method,
            "formulation": result.design.formulation,
            "gain_max_per_s": result.design.gain_max,
        },
        "path": None if path is None else path.to_dict(),
        **(extra or {}),
    }
    RunFolder(out).write_text(MISSION, to_json(doc) + "\n")


def load_run(run_dir: str | FsPath) -> RunResult:
    """Rebuild a :class:`RunResult` from a run folder (``scenario.toml``, ``mission.json``, ``run.npz``)."""
    from gcs import config
    from gcs.formation.cache import cached_design

    d = RunFolder(FsPath(run_dir))
    for name in (SCENARIO, MISSION, RUN_DATA):
        if not d.file(name).exists():
            raise ConfigError(f"run folder: expected {name} in {str(d.path)!r}, got no such file")
    cfg = config.load(d.file(SCENARIO))
    doc = json.loads(d.read_text(MISSION))
    arrays = dict(np.load(d.file(RUN_DATA)))
    offsets = arrays.pop("offsets_m", None)
    g = doc["gains"]
    design = cached_design(
        cfg.formation, g["method"], g["gain_max_per_s"], g["formulation"] if g["method"] == "sdp" else "auto"
    )
    path = None if doc["path"] is None else Path.from_dict(doc["path"])
    return RunResult(
        cfg=cfg,
        design=design,
        data=arrays,
        assembly_time_s=doc["assembly_time_s"],
        path=path,
        offsets_m=offsets,
        plan_method=doc["plan_method"],
        plan_time_s=doc["plan_time_s"],
        anchor_offset_m=doc["anchor_offset_m"],
        completed=doc["completed"],
        arrival_error_m=doc.get("arrival_error_m"),
        seed=doc["seed"],
    )


def write(
    result: RunResult,
    out_dir: str | FsPath,
    extend: Callable[[dict[str, Any]], str] | None = None,
    mission_extra: dict[str, Any] | None = None,
    figures_png: bool = True,
) -> dict[str, Any]:
    """Write metrics.json, report.md, run.npz, mission.json, the PNG figures and a copy of the
    scenario, each once; return the metrics. ``extend`` (a live run's) adds its keys to the
    metrics in place and returns its section of report.md; ``mission_extra`` goes into
    mission.json; ``figures_png=False`` leaves the figures out (they take about a second;
    ``gcs report RUN_DIR`` draws them later from run.npz)."""
    out = FsPath(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    m = metrics(result, str(out))
    section = extend(m) if extend is not None else ""
    if figures_png:
        figures(slot_ordered(result), out)
    save_run(result, out)
    save_mission(result, out, mission_extra)
    folder = RunFolder(out)
    if result.cfg.source:
        src = FsPath(result.cfg.source)
        if src.resolve() != folder.file(SCENARIO).resolve():
            shutil.copy(src, folder.file(SCENARIO))
    folder.write_text(METRICS_FILE, to_json(m) + "\n")
    folder.write_text(REPORT_FILE, markdown(m, result) + section)
    return m
