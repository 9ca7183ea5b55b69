"""A simulated fixed-wing autopilot: planar unicycle in NED, modes, arming, failsafes.

Pure: no sockets, no clocks. Time enters only through ``step(dt_s)`` and the ``t_s``
arguments; noise comes from a seeded generator. The frame is ``LOCAL_NED``: ``x`` north,
``y`` east, ``yaw`` clockwise from north, ``yaw_rate`` positive clockwise seen from above.

Behaviour follows ArduPlane where it matters to a ground station:

* custom modes MANUAL 0, RTL 11, LOITER 12, GUIDED 15 (ArduPlane numbers);
* a disarmed vehicle sits still; an armed one flies (take-off is not simulated);
* guided velocity + yaw-rate commands are accepted only armed and in GUIDED, clamped to
  the limits, and live for ``CMD_TTL`` seconds; then the vehicle holds its heading at cruise
  for ``FS_HOLD_S`` seconds, then loiters (a fixed wing cannot stop), until the next valid
  command;
* no ground-station heartbeat for ``FS_GCS_TIMEOUT`` seconds while armed in GUIDED switches
  the mode to LOITER (and it stays there until a ground station sets another mode, as ArduPilot does).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields
from enum import IntEnum

import numpy as np


class Mode(IntEnum):
    """ArduPlane custom mode numbers."""

    MANUAL = 0
    RTL = 11
    LOITER = 12
    GUIDED = 15


@dataclass
class VehicleParams:
    """Limits and failsafe settings; each is also a MAVLink parameter (see ``PARAMS``)."""

    v_min_mps: float = 8.0  # paper Sec. 5.2
    v_max_mps: float = 15.0
    omega_max_radps: float = math.pi / 35.0
    cruise_mps: float = 11.5  # MANUAL / RTL / failsafe hold speed
    cmd_ttl_s: float = 0.5
    fs_hold_s: float = 2.0
    gcs_timeout_s: float = 5.0
    loiter_radius_m: float = 0.0  # 0: the tightest circle, v_min / omega_max
    lag_v_s: float = 0.0  # first-order lag time constants (0: off)
    lag_omega_s: float = 0.0
    pos_noise_m: float = 0.0  # telemetry noise (standard deviations; 0: off)
    yaw_noise_rad: float = 0.0
    wind_n_mps: float = 0.0
    wind_e_mps: float = 0.0
    arm_deny: bool = False  # pre-arm check failure: arming is DENIED

    def loiter_rate_radps(self) -> float:
        """Clockwise loiter turn rate at ``v_min``."""
        r = self.loiter_radius_m if self.loiter_radius_m > 0 else self.v_min_mps / self.omega_max_radps
        return min(self.v_min_mps / r, self.omega_max_radps)


# MAVLink parameter name -> (VehicleParams field, minimum, maximum)
PARAMS: dict[str, tuple[str, float, float]] = {
    "SIM_V_MIN": ("v_min_mps", 0.0, 100.0),
    "SIM_V_MAX": ("v_max_mps", 0.1, 100.0),
    "SIM_OMEGA_MAX": ("omega_max_radps", 0.001, 10.0),
    "SIM_CRUISE": ("cruise_mps", 0.0, 100.0),
    "CMD_TTL": ("cmd_ttl_s", 0.05, 3600.0),
    "FS_HOLD_S": ("fs_hold_s", 0.0, 3600.0),
    "FS_GCS_TIMEOUT": ("gcs_timeout_s", 0.5, 3600.0),
    "LOITER_RAD": ("loiter_radius_m", 0.0, 10000.0),
    "SIM_LAG_V": ("lag_v_s", 0.0, 100.0),
    "SIM_LAG_W": ("lag_omega_s", 0.0, 100.0),
    "SIM_POS_NOISE": ("pos_noise_m", 0.0, 100.0),
    "SIM_YAW_NOISE": ("yaw_noise_rad", 0.0, 1.0),
    "SIM_WIND_N": ("wind_n_mps", -50.0, 50.0),
    "SIM_WIND_E": ("wind_e_mps", -50.0, 50.0),
    "SIM_ARM_DENY": ("arm_deny", 0.0, 1.0),
}


def param_value(params: VehicleParams, name: str) -> float:
    return float(getattr(params, PARAMS[name][0]))


def set_param(params: VehicleParams, name: str, value: float) -> str | None:
    """Set a parameter; returns a reason string when refused (unknown, non-finite, range, order)."""
    if name not in PARAMS:
        return f"unknown parameter {name}"
    attr, lo, hi = PARAMS[name]
    if not math.isfinite(value) or not lo <= value <= hi:
        return f"{name}: expected a value in [{lo:g}, {hi:g}], got {value:g}"
    new = bool(round(value)) if attr == "arm_deny" else float(value)
    trial = VehicleParams(**{f.name: getattr(params, f.name) for f in fields(params)})
    setattr(trial, attr, new)
    if trial.v_min_mps > trial.v_max_mps:
        return f"{name}: expected SIM_V_MIN <= SIM_V_MAX, got {trial.v_min_mps:g} > {trial.v_max_mps:g}"
    setattr(params, attr, new)
    return None


@dataclass
class VehicleState:
    """Everything that evolves; positions in metres (NED), angles in radians."""

    t_s: float = 0.0
    north_m: float = 0.0
    east_m: float = 0.0
    yaw_rad: float = 0.0
    v_mps: float = 0.0  # actual forward airspeed
    yaw_rate_radps: float = 0.0  # actual, clockwise positive
    armed: bool = False
    mode: Mode = Mode.MANUAL
    cmd_v_mps: float = 0.0
    cmd_yaw_rate_radps: float = 0.0
    cmd_time_s: float | None = None  # when the last valid guided command arrived
    gcs_time_s: float | None = None  # when the last ground-station heartbeat arrived
    failsafe: str = ""  # "", "hold", "loiter", "gcs"
    counters: dict[str, int] = field(default_factory=dict)
    events: list[tuple[int, str]] = field(default_factory=list)  # (MAV_SEVERITY, text) to report


@dataclass(frozen=True)
class Telemetry:
    """What the sensors report (noisy if noise is on)."""

    t_s: float
    north_m: float
    east_m: float
    yaw_rad: float
    vn_mps: float
    ve_mps: float
    v_mps: float
    yaw_rate_radps: float


FRAME_LOCAL_NED = 1
FRAME_BODY_NED = 8
MASK_BODY_RATE = 1511  # vx, vy, yaw_rate used (this project's bridge)
MASK_MAVSDK = 1479  # vx, vy, vz, yaw_rate used (MAVSDK's velocity + yaw rate)
ACCEPTED_MASKS = (MASK_BODY_RATE, MASK_MAVSDK)
ACCEPTED_FRAMES = (FRAME_LOCAL_NED, FRAME_BODY_NED)


def wrap_pi(a: float) -> float:
    return math.atan2(math.sin(a), math.cos(a))


class Vehicle:
    """One simulated autopilot. ``step(dt_s)`` advances it; the methods below are its inputs."""

    def __init__(
        self,
        sysid: int,
        params: VehicleParams | None = None,
        north_m: float = 0.0,
        east_m: float = 0.0,
        yaw_rad: float = 0.0,
        seed: int = 0,
    ) -> None:
        self.sysid = sysid
        self.params = params or VehicleParams()
        self.state = VehicleState(north_m=north_m, east_m=east_m, yaw_rad=yaw_rad)
        self.home = (north_m, east_m)
        self.rng = np.random.default_rng(seed)

    # ------------------------------------------------------------------ inputs

    def count(self, name: str) -> None:
        self.state.counters[name] = self.state.counters.get(name, 0) + 1

    def event(self, severity: int, text: str) -> None:
        self.state.events.append((severity, text))
        del self.state.events[:-16]

    def drain_events(self) -> list[tuple[int, str]]:
        ev, self.state.events = self.state.events, []
        return ev

    def gcs_heartbeat(self) -> None:
        self.state.gcs_time_s = self.state.t_s

    def arm(self, arm: bool, force: bool = False) -> tuple[bool, str]:
        """Arm or disarm; returns (accepted, reason)."""
        st = self.state
        if arm:
            if st.armed:
                return True, "already armed"
            if self.params.arm_deny and not force:
                self.count("arm_denied")
                return False, "PreArm: SIM_ARM_DENY is set"
            st.armed = True
            st.v_mps = max(self.params.v_min_mps, min(self.params.cruise_mps, self.params.v_max_mps))
            st.gcs_time_s = st.t_s if st.gcs_time_s is None else st.gcs_time_s
            return True, "armed"
        if not st.armed:
            return True, "already disarmed"
        if st.v_mps > 1.0 and not force:
            self.count("disarm_denied")
            return False, "disarm denied: flying (use force)"
        st.armed = False
        st.v_mps = st.yaw_rate_radps = 0.0
        st.cmd_time_s = None
        st.failsafe = ""
        return True, "disarmed"

    def set_mode(self, mode: int) -> tuple[bool, str]:
        try:
            m = Mode(mode)
        except ValueError:
            self.count("mode_denied")
            return False, f"unknown mode {mode}"
        self.state.mode = m
        if m != Mode.GUIDED:
            self.state.cmd_time_s = None
        if self.state.failsafe == "gcs":
            self.state.failsafe = ""
        return True, m.name

    def command(
        self, frame: int, type_mask: int, vx: float, vy: float, vz: float, yaw_rate: float
    ) -> tuple[bool, str]:
        """A ``SET_POSITION_TARGET_LOCAL_NED``; returns (accepted, reason or counter name)."""
        st, p = self.state, self.params
        reason = None
        if frame not in ACCEPTED_FRAMES:
            reason = "rejected_frame"
        elif type_mask not in ACCEPTED_MASKS:
            reason = "rejected_mask"
        elif not all(
            math.isfinite(x) for x in (vx, vy, yaw_rate) + ((vz,) if type_mask == MASK_MAVSDK else ())
        ):
            reason = "rejected_non_finite"
        elif not st.armed:
            reason = "rejected_disarmed"
        elif st.mode != Mode.GUIDED:
            reason = "rejected_mode"
        if reason is not None:
            self.count(reason)
            return False, reason
        if frame == FRAME_BODY_NED:
            v, rate = vx, yaw_rate
        else:  # LOCAL_NED: speed along the vector, steer toward its course
            v = math.hypot(vx, vy)
            rate = yaw_rate + (wrap_pi(math.atan2(vy, vx) - st.yaw_rad) if v > 1e-6 else 0.0)
        vc = min(max(v, p.v_min_mps), p.v_max_mps)
        wc = min(max(rate, -p.omega_max_radps), p.omega_max_radps)
        if vc != v or wc != rate:
            self.count("clamped")
        st.cmd_v_mps, st.cmd_yaw_rate_radps, st.cmd_time_s = vc, wc, st.t_s
        if st.failsafe in ("hold", "loiter"):
            st.failsafe = ""
        self.count("commands")
        return True, "accepted"

    # ------------------------------------------------------------------ dynamics

    def _targets(self) -> tuple[float, float]:
        """Desired (speed, yaw rate) for the current mode and failsafe state; updates ``failsafe``."""
        st, p = self.state, self.params
        cruise = min(max(p.cruise_mps, p.v_min_mps), p.v_max_mps)
        if (
            st.armed
            and st.mode == Mode.GUIDED
            and st.gcs_time_s is not None
            and (st.t_s - st.gcs_time_s > p.gcs_timeout_s)
        ):
            st.mode, st.failsafe = Mode.LOITER, "gcs"
            self.count("failsafe_gcs")
            self.event(2, "Failsafe: GCS heartbeat lost, LOITER")
        if st.mode == Mode.LOITER:
            return p.v_min_mps, p.loiter_rate_radps()
        if st.mode == Mode.RTL:
            dn, de = self.home[0] - st.north_m, self.home[1] - st.east_m
            if math.hypot(dn, de) < p.v_min_mps / p.omega_max_radps:
                return p.v_min_mps, p.loiter_rate_radps()
            err = wrap_pi(math.atan2(de, dn) - st.yaw_rad)
            return cruise, min(max(err, -p.omega_max_radps), p.omega_max_radps)
        if st.mode == Mode.GUIDED:
            if st.cmd_time_s is None:
                return cruise, 0.0
            age = st.t_s - st.cmd_time_s
            if age <= p.cmd_ttl_s:
                return st.cmd_v_mps, st.cmd_yaw_rate_radps
            if age <= p.cmd_ttl_s + p.fs_hold_s:
                if st.failsafe != "hold":
                    st.failsafe = "hold"
                    self.count("failsafe_cmd_hold")
                    self.event(4, "Guided command timeout: holding heading")
                return cruise, 0.0
            if st.failsafe != "loiter":
                st.failsafe = "loiter"
                self.count("failsafe_cmd_loiter")
                self.event(4, "Guided command timeout: loitering")
            return p.v_min_mps, p.loiter_rate_radps()
        return cruise, 0.0  # MANUAL with no pilot input: wings level at cruise

    def step(self, dt_s: float) -> None:
        """Advance ``dt_s`` seconds: exact unicycle arc for constant (v, yaw rate) over the step."""
        st, p = self.state, self.params
        if st.armed:
            v_t, w_t = self._targets()
            a_v = 1.0 if p.lag_v_s <= 0 else 1.0 - math.exp(-dt_s / p.lag_v_s)
            a_w = 1.0 if p.lag_omega_s <= 0 else 1.0 - math.exp(-dt_s / p.lag_omega_s)
            st.v_mps += a_v * (v_t - st.v_mps)
            st.yaw_rate_radps += a_w * (w_t - st.yaw_rate_radps)
            dyaw = st.yaw_rate_radps * dt_s
            if abs(dyaw) < 1e-9:
                chord = dt_s * (1.0 - dyaw * dyaw / 24.0)
            else:
                chord = 2.0 * math.sin(dyaw / 2.0) / st.yaw_rate_radps
            mid = st.yaw_rad + dyaw / 2.0
            st.north_m += st.v_mps * chord * math.cos(mid) + p.wind_n_mps * dt_s
            st.east_m += st.v_mps * chord * math.sin(mid) + p.wind_e_mps * dt_s
            st.yaw_rad = wrap_pi(st.yaw_rad + dyaw)
        st.t_s += dt_s

    def telemetry(self) -> Telemetry:
        st, p = self.state, self.params
        n, e, y = st.north_m, st.east_m, st.yaw_rad
        if p.pos_noise_m > 0:
            n += float(self.rng.normal(0.0, p.pos_noise_m))
            e += float(self.rng.normal(0.0, p.pos_noise_m))
        if p.yaw_noise_rad > 0:
            y = wrap_pi(y + float(self.rng.normal(0.0, p.yaw_noise_rad)))
        vn = st.v_mps * math.cos(st.yaw_rad) + (p.wind_n_mps if st.armed else 0.0)
        ve = st.v_mps * math.sin(st.yaw_rad) + (p.wind_e_mps if st.armed else 0.0)
        return Telemetry(st.t_s, n, e, y, vn, ve, st.v_mps, st.yaw_rate_radps)
