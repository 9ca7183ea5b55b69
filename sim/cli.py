"""``gcs-sim``: run a pool of simulated MAVLink 2 vehicles on loopback UDP.

Prints one JSON line when ready: ``{"ready": true, "control": PORT, "vehicles": {"1": PORT, ...}}``.
Exit status 2 with one line on bad arguments; 0 on SIGINT/SIGTERM after a clean shutdown.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import os
import signal
import subprocess
import sys
import tomllib
from pathlib import Path
from typing import Any

import numpy as np

from sim import signing
from sim.dynamics import MODELS
from sim.pool import Pool, PoolConfig, VehicleSpec
from sim.procs import parent_watch, stop_on_signals
from sim.vehicle import AUTOPILOTS, VehicleParams

NONNEGATIVE_KEYS = (
    "cmd_ttl_s",
    "fs_hold_s",
    "gcs_timeout_s",
    "loiter_radius_m",
    "cruise_mps",
    "lag_v_s",
    "lag_omega_s",
    "pos_noise_m",
    "yaw_noise_rad",
    "gust_mps",
    "roll_tau_s",
    "roll_limit_deg",
    "accel_max_mps2",
    "climb_max_mps",
    "sink_max_mps",
    "guided_timeout_s",
)
SIGNED_KEYS = ("wind_n_mps", "wind_e_mps")
POOL_KEYS = ("home_lat_deg", "home_lon_deg", "home_alt_m", "altitude_m")
CHOICE_KEYS = {"vehicle": MODELS, "autopilot": AUTOPILOTS}
SIM_KEYS = {
    *NONNEGATIVE_KEYS,
    *SIGNED_KEYS,
    *POOL_KEYS,
    *CHOICE_KEYS,
    "mav_type",
    "arm_deny_ids",
    "seed",
    "aircraft",
    "fdm_hz",
}


class UsageError(ValueError):
    pass


def _num(d: dict[str, Any], key: str, where: str, lo: float | None = None) -> float | None:
    if key not in d:
        return None
    v = d[key]
    if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(float(v)):
        raise UsageError(f"{where}.{key}: expected a finite number, got {v!r}")
    if lo is not None and v < lo:
        raise UsageError(f"{where}.{key}: expected a number >= {lo:g}, got {v!r}")
    return float(v)


def load_config(path: str) -> tuple[VehicleParams, dict[str, Any], list[int]]:
    """Read ``[limits]`` (the same keys as the ground station's scenario files) and ``[sim]``."""
    try:
        data = tomllib.loads(Path(path).read_text(encoding="utf-8"))
    except OSError as exc:
        raise UsageError(f"--config: expected a readable TOML file, got {path!r} ({exc.strerror})") from None
    except tomllib.TOMLDecodeError as exc:
        raise UsageError(f"--config: expected valid TOML in {path!r}: {exc}") from None
    p = VehicleParams()
    lim = data.get("limits", {})
    for key, attr in (
        ("v_min_mps", "v_min_mps"),
        ("v_max_mps", "v_max_mps"),
        ("omega_max_radps", "omega_max_radps"),
    ):
        v = _num(lim, key, "limits", lo=0.0)
        if v is not None:
            setattr(p, attr, v)
    if p.v_min_mps > p.v_max_mps:
        raise UsageError(
            f"limits.v_min_mps: expected <= limits.v_max_mps ({p.v_max_mps:g}), got {p.v_min_mps:g}"
        )
    sim = data.get("sim", {})
    extra = set(sim) - SIM_KEYS
    if extra:
        raise UsageError(f"sim.{sorted(extra)[0]}: expected one of {', '.join(sorted(SIM_KEYS))}")
    for key in NONNEGATIVE_KEYS:
        v = _num(sim, key, "sim", lo=0.0)
        if v is not None:
            setattr(p, key, v)
    for key in SIGNED_KEYS:
        v = _num(sim, key, "sim")
        if v is not None:
            setattr(p, key, v)
    if "cruise_mps" not in sim:
        p.cruise_mps = (p.v_min_mps + p.v_max_mps) / 2.0
    pool_kw: dict[str, Any] = {}
    for key in POOL_KEYS:
        v = _num(sim, key, "sim")
        if v is not None:
            pool_kw[key] = v
    if "mav_type" in sim:
        pool_kw["mav_type"] = int(_num(sim, "mav_type", "sim", lo=0.0) or 0)
    if "seed" in sim:
        pool_kw["seed"] = int(_num(sim, "seed", "sim", lo=0.0) or 0)
    if "aircraft" in sim:
        if not isinstance(sim["aircraft"], str) or not sim["aircraft"]:
            raise UsageError(f"sim.aircraft: expected an aircraft name or folder, got {sim['aircraft']!r}")
        pool_kw["aircraft"] = sim["aircraft"]
    if "fdm_hz" in sim:
        pool_kw["fdm_hz"] = _num(sim, "fdm_hz", "sim", lo=10.0)
    for key, choices in CHOICE_KEYS.items():
        if key in sim:
            if sim[key] not in choices:
                raise UsageError(f"sim.{key}: expected one of {', '.join(choices)}, got {sim[key]!r}")
            pool_kw[key] = sim[key]
    if not 5.0 <= p.roll_limit_deg <= 89.0:
        raise UsageError(
            f"sim.roll_limit_deg: expected a bank limit in [5, 89] degrees, got {p.roll_limit_deg:g}"
        )
    deny = sim.get("arm_deny_ids", [])
    if not isinstance(deny, list) or not all(isinstance(k, int) for k in deny):
        raise UsageError(f"sim.arm_deny_ids: expected a list of vehicle ids, got {deny!r}")
    return p, pool_kw, deny


def load_initial(path: str, count: int) -> list[tuple[float, float, float]]:
    """JSON list of ``{"north_m", "east_m", "yaw_deg"}`` objects (NED), one per vehicle."""
    try:
        data = json.loads(Path(path).read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError) as exc:
        raise UsageError(f"--initial: expected a readable JSON file, got {path!r} ({exc})") from None
    if not isinstance(data, list) or len(data) != count:
        raise UsageError(
            f"--initial: expected a list of {count} states, got "
            f"{len(data) if isinstance(data, list) else type(data).__name__}"
        )
    out = []
    for i, s in enumerate(data):
        try:
            vals = (float(s["north_m"]), float(s["east_m"]), math.radians(float(s["yaw_deg"])))
        except (KeyError, TypeError, ValueError):
            raise UsageError(
                f"--initial[{i}]: expected {{north_m, east_m, yaw_deg}} numbers, got {s!r}"
            ) from None
        if not all(math.isfinite(v) for v in vals):
            raise UsageError(f"--initial[{i}]: expected finite numbers, got {s!r}")
        out.append(vals)
    return out


def parse_ids(text: str | None, count: int) -> list[int]:
    if text is None:
        return list(range(1, count + 1))
    try:
        a, _, b = text.partition("-")
        ids = list(range(int(a), int(b or a) + 1))
    except ValueError:
        raise UsageError(f"--ids: expected FIRST-LAST, got {text!r}") from None
    if not ids or ids[0] < 1 or ids[-1] > 250:
        raise UsageError(f"--ids: expected ids within 1..250, got {text!r}")
    return ids


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="gcs-sim", description="Simulated MAVLink 2 fixed-wing vehicles on UDP.")
    p.add_argument("--count", type=int, required=True, help="number of vehicles (system ids 1..N)")
    p.add_argument("--base-port", type=int, default=14600, help="vehicle k listens on BASE+k (0: ephemeral)")
    p.add_argument("--host", default="127.0.0.1")
    p.add_argument("--rate-hz", type=float, default=50.0, help="physics rate of simulated time")
    p.add_argument("--speedup", type=float, default=1.0, help="simulated seconds per real second")
    p.add_argument("--lockstep", action="store_true", help="advance only on 'step' control requests")
    p.add_argument("--control-port", type=int, default=None, help="JSON control port (0: ephemeral)")
    p.add_argument("--config", help="TOML with [limits] and [sim] tables")
    p.add_argument("--initial", help="JSON initial states (NED), one per vehicle")
    p.add_argument("--spread-m", type=float, default=100.0, help="random starts: half-width of the box")
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--mav-type", type=int, default=None, help="MAV_TYPE (1 fixed wing)")
    p.add_argument("--vehicle", choices=MODELS, default=None, help="airframe model (default: unicycle)")
    p.add_argument(
        "--autopilot", choices=AUTOPILOTS, default=None, help="guided interface (default: velocity)"
    )
    p.add_argument(
        "--aircraft", default=None, help="--vehicle jsbsim: a shipped aircraft or a folder (J3Cub)"
    )
    key = p.add_mutually_exclusive_group()
    key.add_argument("--sign-passphrase", help="sign with SHA-256(passphrase) as MAVProxy does")
    key.add_argument("--sign-key-file", help="32-byte key (raw or 64 hex digits)")
    p.add_argument("--workers", type=int, default=1, help="split the fleet over K processes")
    p.add_argument("--ids", help=argparse.SUPPRESS)  # FIRST-LAST, used by --workers
    p.add_argument("--log-level", default="WARNING")
    return p


def build(args: argparse.Namespace) -> Pool:
    if not 1 <= args.count <= 250:
        raise UsageError(f"--count: expected 1..250 vehicles, got {args.count}")
    if args.base_port != 0 and not 1024 <= args.base_port <= 65535 - 250:
        raise UsageError(f"--base-port: expected 0 or 1024..65285, got {args.base_port}")
    if args.base_port <= 14550 <= args.base_port + args.count and args.base_port != 0:
        raise UsageError(
            f"--base-port: vehicle ports {args.base_port + 1}..{args.base_port + args.count} "
            "would include 14550, QGroundControl's port"
        )
    params, pool_kw, deny = load_config(args.config) if args.config else (VehicleParams(), {}, [])
    ids = parse_ids(args.ids, args.count)
    rng = np.random.default_rng(args.seed)
    if args.initial:
        states = load_initial(args.initial, args.count)
    else:
        if not (math.isfinite(args.spread_m) and args.spread_m >= 0):
            raise UsageError(f"--spread-m: expected a finite number >= 0, got {args.spread_m}")
        xy = rng.uniform(-args.spread_m, args.spread_m, (args.count, 2))
        yaw = rng.uniform(-math.pi, math.pi, args.count)
        states = [(float(n), float(e), float(y)) for (n, e), y in zip(xy, yaw, strict=True)]
    specs = []
    for k in ids:
        n, e, y = states[k - 1]
        p = VehicleParams(**{f: getattr(params, f) for f in params.__dataclass_fields__})
        p.arm_deny = k in deny
        specs.append(VehicleSpec(k, n, e, y, p, seed=args.seed * 1000 + k))
    key = None
    if args.sign_passphrase:
        key = signing.key_from_passphrase(args.sign_passphrase)
    elif args.sign_key_file:
        try:
            key = signing.key_from_file(args.sign_key_file)
        except (OSError, ValueError) as exc:
            raise UsageError(f"--sign-key-file: {exc}") from None
    if args.mav_type is not None:
        pool_kw["mav_type"] = args.mav_type
    for name in (*CHOICE_KEYS, "aircraft"):
        if getattr(args, name) is not None:
            pool_kw[name] = getattr(args, name)
    pool_kw.setdefault("seed", args.seed)
    if "aircraft" in pool_kw and pool_kw.get("vehicle") != "jsbsim":
        vehicle = pool_kw.get("vehicle", "unicycle")
        raise UsageError(f"--aircraft: expected --vehicle jsbsim with an aircraft, got vehicle {vehicle!r}")
    cfg = PoolConfig(
        host=args.host,
        base_port=args.base_port,
        rate_hz=args.rate_hz,
        speedup=args.speedup,
        lockstep=args.lockstep,
        control_port=args.control_port,
        signing_key=key,
        **pool_kw,
    )
    try:
        return Pool(cfg, specs)
    except ValueError as exc:
        raise UsageError(str(exc)) from None


def _run_workers(args: argparse.Namespace, argv: list[str]) -> int:
    """Split ids over K child processes with disjoint ports; forward signals; wait."""
    k = args.workers
    if not 1 <= k <= 64 or k > args.count:
        raise UsageError(f"--workers: expected 1..min(64, count), got {k}")
    if args.control_port is not None:
        raise UsageError("--workers: expected no --control-port (each worker gets its own)")
    chunks = np.array_split(np.arange(1, args.count + 1), k)
    base = [a for a in argv if not a.startswith("--workers")]
    children = [
        subprocess.Popen(
            [sys.executable, "-m", "sim.cli", *base, "--ids", f"{c[0]}-{c[-1]}"],
            stdout=subprocess.PIPE,
            preexec_fn=parent_watch(),
        )
        for c in chunks
    ]

    def forward(signum: int, _frame: object) -> None:
        for ch in children:
            if ch.poll() is None:
                ch.send_signal(signum)

    signal.signal(signal.SIGINT, forward)
    signal.signal(signal.SIGTERM, forward)
    # Each child prints one ready line; relay them whole, in worker order, so two
    # children's lines never interleave on the shared stdout.
    for ch in children:
        assert ch.stdout is not None
        line = ch.stdout.readline()
        if line:
            sys.stdout.buffer.write(line if line.endswith(b"\n") else line + b"\n")
            sys.stdout.buffer.flush()

    codes = [ch.wait() for ch in children]
    return max(codes)


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    args = parser().parse_args(argv)
    logging.basicConfig(level=args.log_level.upper(), format="%(asctime)s gcs-sim %(levelname)s %(message)s")
    try:
        if args.workers > 1:
            return _run_workers(
                args,
                [a for a in argv if not a.startswith("--workers")]
                if "--workers=" in " ".join(argv)
                else _strip_workers(argv),
            )
        pool = build(args)
        pool.open()
    except UsageError as exc:
        print(f"gcs-sim: error: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:
        print(f"gcs-sim: error: cannot bind the vehicle sockets ({exc.strerror})", file=sys.stderr)
        return 2

    stop_on_signals(pool.stop)
    print(
        json.dumps(
            {
                "ready": True,
                "pid": os.getpid(),
                "control": pool.control_port or None,
                "vehicles": {str(k): p for k, p in pool.ports.items()},
            }
        ),
        flush=True,
    )
    try:
        pool.serve()
    finally:
        pool.close()
    return 0


def _strip_workers(argv: list[str]) -> list[str]:
    out, skip = [], False
    for a in argv:
        if skip:
            skip = False
            continue
        if a == "--workers":
            skip = True
            continue
        out.append(a)
    return out


if __name__ == "__main__":
    sys.exit(main())
