"""Scenario configuration: TOML parsed once, at the boundary, into frozen dataclasses.

Every type and range check lives here. Errors are :class:`ConfigError` with one line that
names the key (``limits.v_min_mps``), what was expected and what was received. Angles in
files are in degrees (``*_deg``); the dataclasses carry radians.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path as FsPath
from typing import Any

import numpy as np

from gcs.config.bus import BusConfig, parse_bus
from gcs.config.estimation import FilterConfig, parse_filter
from gcs.config.links import parse_url
from gcs.config.obstacles import parse_obstacles
from gcs.config.section import _MISSING, _Section
from gcs.config.sim import SimConfig, parse_sim
from gcs.errors import ConfigError, GcsError, describe
from gcs.formation.law import LawParams
from gcs.formation.shapes import (
    Formation,
    circle,
    densified,
    echelon,
    generated,
    line_abreast,
    make_formation,
    parallelogram_lattice,
    rotated,
    square_triangle,
    triangle_lattice,
    v_shape,
)
from gcs.planning.dubins import WORDS
from gcs.planning.obstacles import AnyObstacle
from gcs.profiles import PROFILES

FENCE_MODES = ("read", "write", "off")
SHAPES = ("triangle", "square-triangle", "lattice", "v", "echelon", "line", "circle", "explicit")


@dataclass(frozen=True)
class GainsConfig:
    method: str = "sdp"
    gain_max_per_s: float = 1.0
    formulation: str = "auto"


@dataclass(frozen=True)
class InitialConfig:
    mode: str = "chaotic"  # "chaotic" (uniform box) or "near-nominal" (nominal + noise)
    centre_m: tuple[float, float] = (0.0, 0.0)
    spread_m: float = 40.0
    heading_spread_deg: float = 180.0
    seed: int = 1
    # chaotic starts at least this far apart (None: twice [report] safety_distance_m; 0: the
    # plain uniform box, as the paper's chaotic scenario was drawn)
    min_spacing_m: float | None = None


@dataclass(frozen=True)
class AssemblyConfig:
    distance_tol_m: float = 0.5
    heading_tol_deg: float = 2.0
    dwell_s: float = 2.0
    timeout_s: float = 600.0
    # "rendezvous": time-coordinated Dubins paths into assigned slots, then the law for the
    # fine convergence (beyond the paper); "law": the paper's law from wherever they start
    method: str = "rendezvous"
    objective: str = "max"  # slot assignment: "max" (earliest T, then total) or "sum" (total)
    repel: bool = True  # last-resort separation below [report] safety_distance_m (paper: false)
    # of omega_max the rendezvous legs turn at; None: 0.9, or 0.75 for vehicles that bank to turn
    turn_fraction: float | None = None
    # a vehicle the filter moved on the path: path-tracking guidance for the rest of it
    guidance_after_push: bool = True


@dataclass(frozen=True)
class PathConfig:
    start: tuple[float, float, float]  # x_m, y_m, psi_rad
    goal: tuple[float, float, float]
    radius_m: float
    word: str | None = None
    waypoints: int = 6
    anchor: str = "replan"  # "replan" from the formation's pose, or "translate" the planned path
    margin_m: float = 5.0
    retime_ahead_m: float = 2.0  # re-time the reference when the formation is this far ahead; 0: never
    # the formation arrived in shape when every agent is this close to its slot as it arrives
    # (None: a quarter of the smallest desired neighbour distance)
    arrival_tol_m: float | None = None


@dataclass(frozen=True)
class TrackingConfig:
    enabled: bool = False  # False: the paper's law, p(t) = path tangent at the time-based reference
    lookahead_m: float = 20.0


@dataclass(frozen=True)
class ReportConfig:
    agents: tuple[int, ...] = ()
    safety_distance_m: float = 1.0
    paper_waypoint_errors_m: dict[int, tuple[float, ...]] = field(default_factory=dict)


@dataclass(frozen=True)
class LiveConfig:
    """How a live run reaches its vehicles (``[live]``); ``--sim`` overrides the addresses."""

    rate_hz: float = 20.0  # control loop, in vehicle (simulated) time
    telemetry_hz: float = 20.0  # LOCAL_POSITION_NED and ATTITUDE rate requested from each vehicle
    sysid: int = 255
    host: str = "127.0.0.1"
    base_port: int = 14600  # vehicle k at udpout:host:(base_port + k)
    urls: tuple[str, ...] = ()  # explicit addresses, one per agent (overrides host/base_port)
    speedup: float = 1.0  # simulated seconds per real second (the pool's --speedup, with --sim)
    ack_timeout_s: float = 1.0
    ack_retries: int = 3
    down_after_periods: float = 3.0
    min_down_after_s: float = 0.3
    connect_timeout_s: float = 15.0
    signing_passphrase: str | None = None
    forward: str | None = None  # udpout:HOST:PORT receiving a copy of all traffic
    command_ttl_s: float = 0.5  # the vehicles' guided-command timeout (vehicle s): a longer gap is degraded
    # with --sim, the pool's timeout is at least this much real time (times the speed-up): a
    # desktop OS can deschedule a process for 100-200 ms, which at speed-up 4 exceeded 0.5 s
    # of vehicle time and sent vehicles into their failsafe on an arc
    min_command_ttl_real_s: float = 0.4
    # path-tracking guidance engages only when a vehicle flew its failsafe longer than this
    # (vehicle s); 0 (default): on any gap past command_ttl_s (the evidence is mixed: one run
    # lost 6.5 m to guidance on a blip, one lost 10.3 m to a 0.35 s failsafe without it)
    guidance_after_failsafe_s: float = 0.0
    # how the others predict a vehicle that stops hearing the ground station (the safety
    # filter keeps clear of it): "auto" as its autopilot does (ArduPlane keeps its last guided
    # targets: straight on; a velocity autopilot holds its heading for command_ttl_s plus
    # failsafe_hold_s, then loiters at v_min clockwise on failsafe_loiter_radius_m, 0 the
    # tightest circle), or "straight" / "loiter" for every vehicle
    lost_model: str = "auto"
    failsafe_hold_s: float = 2.0
    failsafe_loiter_radius_m: float = 0.0
    agents_per_process: int | None = None  # distributed: None = the fleet spread over the cores
    delay_compensation: bool = True  # predict states over the TIMESYNC-measured loop delay
    # distributed agents: carry a neighbour's sample over its age by the formation reference's
    # motion ("reference", robust to bus delay) or by its own speed and turn rate ("state")
    neighbour_prediction: str = "reference"
    # with --sim in real time: "adaptive" lowers the pool's speed-up (never below min_speedup)
    # while the control loops run late (this machine cannot hold it), "fixed" keeps it and says so
    pace: str = "adaptive"
    min_speedup: float = 1.0
    # "shared": udpout links share a few sockets, demultiplexed by the vehicle's address (fewer
    # open files and system calls); "per-vehicle": each link has a socket of its own
    sockets: str = "shared"
    # the command profile (gcs.profiles): "auto" follows the vehicles (ArduPlane's GUIDED
    # interface for an ArduPlane, body velocity + yaw rate otherwise)
    command: str = "auto"
    # the velocity profile's speeds as airspeeds, the wind added by the law's course
    # ("auto": for fixed-wing vehicles, which fly through the air; a multirotor holds ground velocity)
    wind_compensation: str = "auto"
    # the speed a velocity autopilot holds its heading at once its commands time out (its
    # cruise: SIM_CRUISE / AIRSPEED_CRUISE); unset: [sim] cruise_mps, else the pool's own
    # default (v_min + v_max) / 2 (resolved when the scenario is read)
    failsafe_hold_mps: float | None = None
    # the vehicles' fence mission at connect: "read" (its exclusion polygons and circles are
    # planned round with [[obstacles]]), "write" ([[obstacles]] uploaded as every vehicle's
    # fence) or "off"
    fence: str = "read"

    def vehicle_url(self, k: int) -> str:
        """Vehicle ``k``'s address: ``urls[k - 1]``, else ``udpout:host:(base_port + k)``."""
        return self.urls[k - 1] if self.urls else f"udpout:{self.host}:{self.base_port + k}"


@dataclass(frozen=True, eq=False)
class ScenarioConfig:
    """One scenario: formation, gains, law, limits, start states, path and obstacles."""

    name: str
    formation: Formation  # nominal, already rotated to heading_rad
    heading_rad: float
    gains: GainsConfig
    law: LawParams
    tracking: TrackingConfig
    initial: InitialConfig
    assembly: AssemblyConfig
    path: PathConfig | None
    obstacles: tuple[AnyObstacle, ...]
    dt_s: float
    max_time_s: float
    report: ReportConfig
    live: LiveConfig = field(default_factory=LiveConfig)
    source: str = ""
    bus: BusConfig = field(default_factory=BusConfig)
    sim: SimConfig = field(default_factory=SimConfig)
    filter: FilterConfig = field(default_factory=FilterConfig)


def _formation(sec: _Section) -> Formation:
    shape = sec.string("shape", choices=SHAPES)
    name = sec.string("name", shape)
    try:
        if shape == "explicit":
            pos = sec._get("positions_m", _MISSING)
            edges = sec._get("edges", None)
            dist = sec._get("distances_m", None)
            if edges is None:  # the generated rigid graph, as the built-in shapes have
                if dist is not None:
                    raise ConfigError(
                        f"{sec.key('distances_m')}: expected edges to go with it (one distance per edge), "
                        "got distances without edges"
                    )
                return generated(pos, name)
            if not isinstance(edges, list) or not all(
                isinstance(e, list)
                and len(e) == 2
                and all(isinstance(k, int) and not isinstance(k, bool) for k in e)
                for e in edges
            ):
                raise ConfigError(
                    f"{sec.key('edges')}: expected a list of [agent, agent] id pairs (1-based), "
                    f"got {describe(edges)}"
                )
            e0 = np.array(edges, dtype=np.int64) - 1
            return make_formation(pos, e0, dist, name=name)
        if shape in ("v", "echelon", "line", "circle"):
            n = sec.integer("agents", lo=3, hi=2000)
            if shape == "circle":
                return circle(n, sec.number("radius_m", lo=0.0, lo_open=True), name)
            spacing = sec.number("spacing_m", lo=0.0, lo_open=True)
            if shape == "line":
                return line_abreast(n, spacing, name)
            if shape == "v":
                return v_shape(n, spacing, sec.number("angle_deg", 45.0, lo=1.0, hi=89.0), name)
            return echelon(n, spacing, sec.number("angle_deg", 45.0, lo=-89.0, hi=89.0), name)
        spacing = sec.number("spacing_m", lo=0.0, lo_open=True)
        rows = sec.integer("rows", lo=2, hi=2000)
        if shape == "triangle":
            f = triangle_lattice(rows, spacing, name)
        elif shape == "square-triangle":
            f = square_triangle(rows, spacing, name)
        else:
            f = parallelogram_lattice(rows, sec.integer("cols", lo=2, hi=2000), spacing, name)
        # every pair within k spacings joined too (a denser graph: a faster law, more traffic)
        k = sec.number("neighbours_within_spacings", 0.0, lo=0.0, hi=100.0)
        return densified(f, k * spacing) if k > 0 else f
    except ConfigError:
        raise
    except GcsError as exc:
        raise ConfigError(f"{sec.prefix}.{exc}") from None


def _pose(sec: _Section, name: str) -> tuple[float, float, float]:
    x, y, psi_deg = sec.vector(name, 3)
    return (x, y, math.radians(psi_deg))


def parse(data: Mapping[str, Any], source: str = "") -> ScenarioConfig:
    """Validate a parsed TOML document into a :class:`ScenarioConfig`."""
    root = _Section(data, "")
    name = root.string("name")
    fsec = root.table("formation", required=True)
    heading_rad = math.radians(fsec.number("heading_deg", 0.0))
    formation = rotated(_formation(fsec), heading_rad)
    fsec.check_unknown()

    gsec = root.table("gains")
    gains = GainsConfig(
        gsec.string("method", "sdp", choices=("sdp", "closed-form")),
        gsec.number("gain_max_per_s", 1.0, lo=0.0, lo_open=True),
        gsec.string("formulation", "auto", choices=("auto", "dense", "sparse", "anchored")),
    )
    gsec.check_unknown()

    lim = root.table("limits", required=True)
    v_min = lim.number("v_min_mps", lo=0.0, lo_open=True)
    v_max = lim.number("v_max_mps", lo=0.0, lo_open=True)
    if v_min > v_max:
        raise ConfigError(
            f"limits.v_min_mps: expected a number <= limits.v_max_mps ({v_max:g}), got {v_min:g}"
        )
    omega_max = lim.number("omega_max_radps", lo=0.0, lo_open=True)
    lim.check_unknown()

    lsec = root.table("law", required=True)
    c = lsec.number("c_mps", lo=0.0, lo_open=True)
    if not v_min <= c <= v_max:
        raise ConfigError(f"law.c_mps: expected a speed within limits [{v_min:g}, {v_max:g}] m/s, got {c:g}")
    law = LawParams(
        c,
        lsec.number("m", 3.0, lo=0.0, lo_open=True),
        v_min,
        v_max,
        omega_max,
        lsec.number("turn_length_m", 1.0, lo=0.0, lo_open=True),
    )
    tracking = TrackingConfig(
        lsec.boolean("path_tracking", False), lsec.number("tracking_lookahead_m", 20.0, lo=0.0, lo_open=True)
    )
    lsec.check_unknown()

    isec = root.table("initial")
    centre = isec.vector("centre_m", 2, [0.0, 0.0])
    initial = InitialConfig(
        isec.string("mode", "chaotic", choices=("chaotic", "near-nominal")),
        (centre[0], centre[1]),
        isec.number("spread_m", 40.0, lo=0.0),
        isec.number("heading_spread_deg", 180.0, lo=0.0, hi=180.0),
        isec.integer("seed", 1, lo=0),
        isec.number("min_spacing_m", 0.0, lo=0.0) if "min_spacing_m" in isec.data else None,
    )
    isec.check_unknown()

    asec = root.table("assembly")
    assembly = AssemblyConfig(
        asec.number("distance_tol_m", 0.5, lo=0.0, lo_open=True),
        asec.number("heading_tol_deg", 2.0, lo=0.0, lo_open=True),
        asec.number("dwell_s", 2.0, lo=0.0),
        asec.number("timeout_s", 600.0, lo=0.0, lo_open=True),
        asec.string("method", "rendezvous", choices=("rendezvous", "law")),
        asec.string("objective", "max", choices=("max", "sum")),
        asec.boolean("repel", True),
        asec.number("turn_fraction", lo=0.0, lo_open=True, hi=1.0) if "turn_fraction" in asec.data else None,
        asec.boolean("guidance_after_push", True),
    )
    asec.check_unknown()

    path = None
    if "path" in data:
        psec = root.table("path")
        word = psec._get("word", None)
        if word is not None and word not in WORDS:
            raise ConfigError(f"path.word: expected one of {', '.join(WORDS)}, got {describe(word)}")
        path = PathConfig(
            _pose(psec, "start"),
            _pose(psec, "goal"),
            psec.number("radius_m", lo=0.0, lo_open=True),
            word,
            psec.integer("waypoints", 6, lo=2, hi=1000),
            psec.string("anchor", "replan", choices=("replan", "translate")),
            psec.number("margin_m", 5.0, lo=0.0),
            psec.number("retime_ahead_m", 2.0, lo=0.0),
            psec.number("arrival_tol_m", lo=0.0, lo_open=True) if "arrival_tol_m" in psec.data else None,
        )
        psec.check_unknown()
        if path.radius_m * omega_max < c * (1 - 1e-9):
            raise ConfigError(
                f"path.radius_m: expected a turning radius >= law.c_mps / limits.omega_max_radps "
                f"({c / omega_max:.2f} m) so the formation can fly the arcs, got {path.radius_m:g}"
            )
    obstacles = parse_obstacles(root._get("obstacles", []))
    if obstacles and path is None:
        raise ConfigError(
            "obstacles: expected a [path] table to plan around them, got obstacles without a path"
        )
    if obstacles and path is not None and path.anchor == "translate":
        raise ConfigError(
            "path.anchor: expected 'replan' when obstacles are present ('translate' would move the "
            "path relative to them), got 'translate'"
        )

    rsec = root.table("run")
    dt = rsec.number("dt_s", 0.05, lo=0.0, lo_open=True, hi=1.0)
    max_time = rsec.number("max_time_s", 1200.0, lo=0.0, lo_open=True)
    rsec.check_unknown()

    repsec = root.table("report")
    agents = tuple(int(a) for a in repsec.vector("agents", None, []))
    for a in agents:
        if not 1 <= a <= formation.n:
            raise ConfigError(f"report.agents: expected agent ids in 1..{formation.n}, got {a}")
    paper_tab = repsec.table("paper_waypoint_errors_m")
    paper: dict[int, tuple[float, ...]] = {}
    for key in list(paper_tab.data):
        if not key.isdigit() or not 1 <= int(key) <= formation.n:
            raise ConfigError(
                f"report.paper_waypoint_errors_m.{key}: expected an agent id in 1..{formation.n}"
            )
        paper[int(key)] = paper_tab.vector(key, None)
    report = ReportConfig(agents, repsec.number("safety_distance_m", 1.0, lo=0.0), paper)
    repsec.check_unknown()
    live = _live(root.table("live"), formation.n, v_min, v_max)
    ssec = root.table("sim")
    sim = parse_sim(ssec.data, ssec.number, v_min, v_max)
    if live.failsafe_hold_mps is None:  # as the pool's vehicles cruise (sim/cli.py's default)
        cruise = sim.cruise_mps if sim.cruise_mps is not None else (v_min + v_max) / 2.0
        live = dataclasses.replace(live, failsafe_hold_mps=cruise)
    fisec = root.table("filter")
    filt = parse_filter(fisec.data, fisec.number)
    bus = parse_bus(root.table("bus").data, base_dir=str(FsPath(source).parent) if source else ".")
    root._get("description", "")
    root.check_unknown()
    return ScenarioConfig(
        name,
        formation,
        heading_rad,
        gains,
        law,
        tracking,
        initial,
        assembly,
        path,
        tuple(obstacles),
        dt,
        max_time,
        report,
        live,
        source,
        bus,
        sim,
        filt,
    )


def _live(sec: _Section, n: int, v_min_mps: float, v_max_mps: float) -> LiveConfig:
    urls = sec._get("urls", [])
    if not isinstance(urls, list) or not all(isinstance(u, str) for u in urls):
        raise ConfigError(f"live.urls: expected a list of link URLs, got {describe(urls)}")
    if urls and len(urls) != n:
        raise ConfigError(f"live.urls: expected one URL per agent ({n}), got {len(urls)}")
    for k, u in enumerate(urls):
        try:
            parse_url(u)
        except GcsError as exc:
            raise ConfigError(f"live.urls[{k}]: {exc}") from None
    forward = sec._get("forward", None)
    if forward is not None:
        if not isinstance(forward, str) or not forward.startswith("udpout:"):
            raise ConfigError(f"live.forward: expected udpout:HOST:PORT, got {describe(forward)}")
        parse_url(forward)
    pw = sec._get("signing_passphrase", None)
    if pw is not None and (not isinstance(pw, str) or not pw):
        raise ConfigError(f"live.signing_passphrase: expected a non-empty string, got {describe(pw)}")
    base_port = sec.integer("base_port", 14600, lo=1024, hi=65535 - 250)
    if base_port < 14550 <= base_port + n:
        raise ConfigError(
            "live.base_port: expected vehicle ports that avoid 14550 (QGroundControl's), "
            f"got {base_port} + 1..{n}"
        )
    rate = sec.number("rate_hz", 20.0, lo=0.0, lo_open=True, hi=1000.0)
    live = LiveConfig(
        rate_hz=rate,
        telemetry_hz=sec.number("telemetry_hz", rate, lo=0.0, lo_open=True, hi=400.0),
        sysid=sec.integer("sysid", 255, lo=1, hi=255),
        host=sec.string("host", "127.0.0.1"),
        base_port=base_port,
        urls=tuple(urls),
        speedup=sec.number("speedup", 1.0, lo=0.0, lo_open=True, hi=100.0),
        ack_timeout_s=sec.number("ack_timeout_s", 1.0, lo=0.0, lo_open=True),
        ack_retries=sec.integer("ack_retries", 3, lo=0, hi=20),
        down_after_periods=sec.number("down_after_periods", 3.0, lo=1.0),
        min_down_after_s=sec.number("min_down_after_s", 0.3, lo=0.0),
        connect_timeout_s=sec.number("connect_timeout_s", 15.0, lo=0.0, lo_open=True),
        signing_passphrase=pw,
        forward=forward,
        command_ttl_s=sec.number("command_ttl_s", 0.5, lo=0.0, lo_open=True, hi=3600.0),
        min_command_ttl_real_s=sec.number("min_command_ttl_real_s", 0.4, lo=0.0, hi=60.0),
        guidance_after_failsafe_s=sec.number("guidance_after_failsafe_s", 0.0, lo=0.0, hi=3600.0),
        lost_model=sec.string("lost_model", "auto", choices=("auto", "straight", "loiter")),
        failsafe_hold_s=sec.number("failsafe_hold_s", 2.0, lo=0.0, hi=3600.0),
        failsafe_loiter_radius_m=sec.number("failsafe_loiter_radius_m", 0.0, lo=0.0, hi=10000.0),
        agents_per_process=(
            sec.integer("agents_per_process", 1, lo=1, hi=n) if "agents_per_process" in sec.data else None
        ),
        delay_compensation=sec.boolean("delay_compensation", True),
        neighbour_prediction=sec.string("neighbour_prediction", "reference", choices=("reference", "state")),
        pace=sec.string("pace", "adaptive", choices=("adaptive", "fixed")),
        min_speedup=sec.number("min_speedup", 1.0, lo=0.0, lo_open=True, hi=100.0),
        sockets=sec.string("sockets", "shared", choices=("shared", "per-vehicle")),
        command=sec.string("command", "auto", choices=("auto", *PROFILES)),
        wind_compensation=sec.string("wind_compensation", "auto", choices=("auto", "on", "off")),
        fence=sec.string("fence", "read", choices=FENCE_MODES),
        failsafe_hold_mps=(
            sec.number("failsafe_hold_mps", lo=v_min_mps, hi=v_max_mps)
            if "failsafe_hold_mps" in sec.data
            else None
        ),
    )
    sec.check_unknown()
    return live


def load(path: str | FsPath) -> ScenarioConfig:
    """Read and validate a scenario TOML file."""
    p = FsPath(path)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as exc:
        raise ConfigError(f"config: expected a readable TOML file, got {str(p)!r} ({exc.strerror})") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"config: expected valid TOML in {str(p)!r}, got a syntax error: {exc}") from None
    return parse(data, str(p))
