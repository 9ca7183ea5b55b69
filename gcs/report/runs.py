"""Run folders: ``run.npz``, ``mission.json``, ``scenario.toml``, the report written whole, a
run rebuilt from its folder or from the vehicles' own telemetry in its tlogs."""

from __future__ import annotations

import json
import re
import shutil
from collections.abc import Callable
from pathlib import Path as FsPath
from typing import Any

import numpy as np

from gcs.model import RunResult, slot_ordered
from gcs.planning.dubins import Path
from gcs.report.figures import figures
from gcs.report.markdown import markdown
from gcs.report.metrics import metrics, to_json


def save_run(result: RunResult, out: FsPath) -> None:
    """Raw run data (``run.npz``) so the report can be rebuilt later."""
    arrays = dict(result.data)
    if result.offsets_m is not None:
        arrays["offsets_m"] = result.offsets_m
    np.savez_compressed(out / "run.npz", **arrays)


def _agents_by_sysid(tlog: FsPath, n: int) -> dict[int, int]:
    """Which agent each system id in ``tlog`` is: the tlog's name says whose links wrote it
    (``flight.tlog`` agents 1-250, ``flight-G.tlog`` group G of 250, ``agents-A-B.tlog`` a
    distributed process's agents A..B); system ids repeat across groups
    (:func:`gcs.link.ids.vehicle_sysid`)."""
    from gcs.link.ids import POOL_MAX_VEHICLES, vehicle_sysid

    first, last = 1, min(n, POOL_MAX_VEHICLES)
    if (m := re.fullmatch(r"flight-(\d+)\.tlog", tlog.name)) is not None:
        first = (int(m.group(1)) - 1) * POOL_MAX_VEHICLES + 1
        last = min(n, first + POOL_MAX_VEHICLES - 1)
    elif (m := re.fullmatch(r"agents-(\d+)-(\d+)\.tlog", tlog.name)) is not None:
        first, last = int(m.group(1)), min(n, int(m.group(2)))
    return {vehicle_sysid(k): k for k in range(first, last + 1)}


def from_tlog(result: RunResult, tlog_path: str | FsPath | list[FsPath]) -> RunResult:
    """The same run with positions and headings rebuilt from the vehicles' own telemetry in the
    tlog (or the tlogs of a distributed run's agent processes: ``LOCAL_POSITION_NED`` and
    ``ATTITUDE`` by ``time_boot_ms``), on the recorded tick times."""
    from pymavlink.dialects.v20 import ardupilotmega as mavlink

    from gcs.link.frames import ned_to_planar
    from gcs.link.tlog import read
    from gcs.predict import MAX_PREDICT_S

    n = result.cfg.formation.n
    paths = [FsPath(p) for p in tlog_path] if isinstance(tlog_path, list) else [FsPath(tlog_path)]
    run_dir = paths[0].parent.parent if paths[0].parent.name == "agents" else paths[0].parent
    mission = json.loads((run_dir / "mission.json").read_text(encoding="utf-8"))
    t0 = mission.get("vehicle_time_at_start_s")
    if t0 is None:
        from gcs.errors import ConfigError

        raise ConfigError("mission.json: expected vehicle_time_at_start_s (a live run), got none")
    pos: dict[int, list[tuple[float, float, float]]] = {k: [] for k in range(1, n + 1)}
    att: dict[int, list[tuple[float, float]]] = {k: [] for k in range(1, n + 1)}
    parser = mavlink.MAVLink(None)
    parser.robust_parsing = True
    for p in paths:
        agent_of = _agents_by_sysid(p, n)
        for _, frame in read(p):
            for m in parser.parse_buffer(frame) or []:
                src = m.get_srcSystem() if hasattr(m, "get_srcSystem") else 0
                k = agent_of.get(src)
                if k is None or m.get_srcComponent() != 1:
                    continue
                if m.get_msgId() == mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED:
                    pos[k].append((m.time_boot_ms / 1e3, m.x, m.y))
                elif m.get_msgId() == mavlink.MAVLINK_MSG_ID_ATTITUDE:
                    att[k].append((m.time_boot_ms / 1e3, m.yaw))
    grid = result.data["t_s"] + t0
    q = np.full((len(grid), n, 2), np.nan)
    psi = np.full((len(grid), n), np.nan)
    for k in range(1, n + 1):
        if len(pos[k]) < 2 or len(att[k]) < 2:
            continue
        p = np.array(sorted(pos[k]))
        a = np.array(sorted(att[k]))
        # the ticks are stamped when their commands act (up to the loop delay after the last
        # sample): hold the last sample that long, no longer
        north = np.interp(grid, p[:, 0], p[:, 1], left=np.nan)
        east = np.interp(grid, p[:, 0], p[:, 2], left=np.nan)
        yaw = np.interp(grid, a[:, 0], np.unwrap(a[:, 1]), left=np.nan)
        stale = (grid > p[-1, 0] + MAX_PREDICT_S) | (grid > a[-1, 0] + MAX_PREDICT_S)
        north, east, yaw = (np.where(stale, np.nan, v) for v in (north, east, yaw))
        x, y, ps = ned_to_planar(north, east, yaw)
        q[:, k - 1, 0], q[:, k - 1, 1], psi[:, k - 1] = x, y, ps
    data = dict(result.data)
    data["q_m"], data["psi_rad"] = q, psi
    import dataclasses

    return dataclasses.replace(result, data=data)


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
        "gains": {
            "method": result.design.method,
            "formulation": result.design.formulation,
            "gain_max_per_s": result.design.gain_max,
        },
        "path": None if path is None else path.to_dict(),
        **(extra or {}),
    }
    (out / "mission.json").write_text(to_json(doc) + "\n", encoding="utf-8")


def load_run(run_dir: str | FsPath) -> RunResult:
    """Rebuild a :class:`RunResult` from a run folder (``scenario.toml``, ``mission.json``, ``run.npz``)."""
    from gcs import config
    from gcs.errors import ConfigError
    from gcs.formation.cache import cached_design

    d = FsPath(run_dir)
    for name in ("scenario.toml", "mission.json", "run.npz"):
        if not (d / name).exists():
            raise ConfigError(f"run folder: expected {name} in {str(d)!r}, got no such file")
    cfg = config.load(d / "scenario.toml")
    doc = json.loads((d / "mission.json").read_text(encoding="utf-8"))
    arrays = dict(np.load(d / "run.npz"))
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
    if result.cfg.source:
        src = FsPath(result.cfg.source)
        if src.resolve() != (out / "scenario.toml").resolve():
            shutil.copy(src, out / "scenario.toml")
    (out / "metrics.json").write_text(to_json(m) + "\n", encoding="utf-8")
    (out / "report.md").write_text(markdown(m, result) + section, encoding="utf-8")
    return m
