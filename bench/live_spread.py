"""The headline live run repeated: Example 1 over real UDP (and Zenoh with --distributed), on
a pseudo-terminal (the console drawn, as `make demo` in a terminal) or not, with optional
telemetry delay, and optionally with one core kept busy (``--load``, as a loaded CI box).
Prints one JSON line per run and a min / median / max summary.

    .venv/bin/python bench/live_spread.py --runs 5 [--config CONFIG] [--tracking] [--distributed]
        [--tty] [--load] [--delay-ms D] [--jitter-ms J] [--bus-delay-ms B]
"""

from __future__ import annotations

import argparse
import json
import shlex
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

FIELDS = (
    "waypoint_error_max_m",
    "final_distance_error_max_m",
    "assembly_time_s",
    "late_ticks",
    "ticks",
    "min_interagent_distance_m",
    "speedup_final",
    "completed",
    "min_obstacle_clearance_m",
    "plan_time_s",
)


def one(
    config: str,
    distributed: bool,
    tty: bool,
    delay_ms: float,
    out: Path,
    bus_delay_ms: float = 0.0,
    jitter_ms: float = 0.0,
) -> dict:
    cmd = [sys.executable, "-m", "gcs.cli", "run", config, "--sim", "--out", str(out), "--no-compare"]
    if distributed:
        cmd.append("--distributed")
    if delay_ms:
        cmd += ["--telemetry-delay-ms", repr(delay_ms)]
    if jitter_ms:
        cmd += ["--telemetry-jitter-ms", repr(jitter_ms)]
    if bus_delay_ms:
        cmd += ["--bus-delay-ms", repr(bus_delay_ms)]
    if tty:  # a pseudo-terminal, so the console is drawn exactly as in a terminal
        cmd = ["script", "-qec", shlex.join(cmd), "/dev/null"]
    tic = time.monotonic()
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=1800)
    wall_s = time.monotonic() - tic
    try:
        m = json.loads((out / "metrics.json").read_text())
    except OSError:
        return {"error": proc.stderr[-400:]}
    row = {k: m.get(k) for k in FIELDS}
    row["late_pct"] = round(100 * m["late_ticks"] / max(1, m["ticks"]), 3)
    row["degraded"] = [r["key"] for r in m.get("degraded_reasons", [])]
    row["neighbour_age_p99_ms"] = m.get("neighbour_age_p99_ms")
    row["wall_s"] = round(wall_s, 1)
    return row


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--config", default="configs/paper-example1-16.toml")
    ap.add_argument("--runs", type=int, default=5)
    ap.add_argument("--tracking", action="store_true", help="the config with [law] path_tracking = true")
    ap.add_argument("--distributed", action="store_true")
    ap.add_argument("--tty", action="store_true")
    ap.add_argument("--load", action="store_true", help="one core kept busy meanwhile")
    ap.add_argument("--delay-ms", type=float, default=0.0, help="telemetry delay (vehicle ms)")
    ap.add_argument("--jitter-ms", type=float, default=0.0, help="telemetry jitter (vehicle ms)")
    ap.add_argument(
        "--bus-delay-ms", type=float, default=0.0, help="with --distributed: neighbour data delay"
    )
    args = ap.parse_args()
    label = {
        "mode": "distributed" if args.distributed else "centralised",
        "tty": args.tty,
        "telemetry_delay_ms": args.delay_ms,
        "telemetry_jitter_ms": args.jitter_ms,
        "bus_delay_ms": args.bus_delay_ms,
        "load": args.load,
        "tracking": args.tracking,
    }
    rows = []
    busy = None
    if args.load:  # a spinning process for the whole spread
        busy = subprocess.Popen([sys.executable, "-c", "while True: pass"])
    try:
        with tempfile.TemporaryDirectory() as tmp:
            config = args.config
            if args.tracking:
                text = Path(config).read_text()
                if "path_tracking = false" not in text:
                    raise SystemExit(f"--tracking: expected 'path_tracking = false' in {config}")
                config = str(Path(tmp) / Path(config).name)
                Path(config).write_text(text.replace("path_tracking = false", "path_tracking = true"))
            for i in range(args.runs):
                r = one(
                    config,
                    args.distributed,
                    args.tty,
                    args.delay_ms,
                    Path(tmp) / f"run{i}",
                    args.bus_delay_ms,
                    args.jitter_ms,
                )
                rows.append(r)
                print(json.dumps({**label, "run": i, **r}), flush=True)
    finally:
        if busy is not None:
            busy.kill()
            busy.wait()
    errs = [r["waypoint_error_max_m"] for r in rows if r.get("waypoint_error_max_m") is not None]
    late = [r["late_pct"] for r in rows if "late_pct" in r]
    summary = {**label, "runs": len(rows), "completed": len(errs)}
    if errs:
        summary |= {"wp_err_min_m": min(errs), "wp_err_median_m": statistics.median(errs)}
        summary |= {"wp_err_max_m": max(errs)}
    if late:
        summary |= {"late_pct_max": max(late)}
    speeds = [r["speedup_final"] for r in rows if r.get("speedup_final") is not None]
    if speeds:
        summary |= {"speedup_final_min": min(speeds), "speedup_final_max": max(speeds)}
    print(json.dumps({"summary": summary}), flush=True)


if __name__ == "__main__":
    main()
