"""A simulated autopilot: modes, arming, guided commands, failsafes, on an airframe row.

Pure: no sockets, no clocks. Time enters only through ``step(dt_s)`` (or the pool's
``prepare``/airframe step/``advance``) and the ``t_s`` arguments; noise comes from a seeded
generator. The frame is ``LOCAL_NED``: ``north_m``, ``east_m``, ``alt_m`` up, ``yaw_rad``
clockwise from north, ``yaw_rate_radps`` positive clockwise seen from above. The motion itself
lives in :class:`sim.dynamics.Airframes` (one row per vehicle, stepped for all at once).

Two autopilots (``autopilot``):

``"velocity"``, the interface ArduCopter's GUIDED and PX4's offboard mode accept:

* custom modes MANUAL 0, RTL 11, LOITER 12, GUIDED 15 (ArduPilot numbers);
* a disarmed vehicle sits still; an armed one flies (take-off is not simulated);
* ``SET_POSITION_TARGET_LOCAL_NED`` velocity + yaw-rate commands are accepted only armed and in
  GUIDED, clamped to the limits, and live for ``CMD_TTL`` seconds; then the vehicle holds its
  heading at cruise for ``FS_HOLD_S`` seconds, then loiters (a fixed wing cannot stop), until
  the next valid command;
* no ground-station heartbeat for ``FS_GCS_TIMEOUT`` seconds while armed in GUIDED switches the
  mode to LOITER (and it stays there until a ground station sets another mode).

``"arduplane"``, stock ArduPlane's GUIDED interface (:mod:`sim.arduplane`): airspeed, altitude
and heading targets by ``COMMAND_INT`` 43000-43002, roll/pitch/throttle by
``SET_ATTITUDE_TARGET``, velocity set-points ignored; targets held until changed; with
``FS_GCS_ENABL`` set, no ground-station heartbeat for ``FS_LONG_TIMEOUT`` seconds in GUIDED
switches to RTL (``FS_LONG_ACTN`` 0 or 1, as ArduPlane does outside AUTO).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from enum import IntEnum

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sim.arduplane import GuidedPlane, PlaneLimits, Pose
from sim.dynamics import G_MPS2, ROW, Airframes

AUTOPILOTS = ("velocity", "arduplane")


class Mode(IntEnum):
    """ArduPlane custom mode numbers."""

    MANUAL = 0
    CIRCLE = 1
    RTL = 11
    LOITER = 12
    GUIDED = 15


@dataclass
class VehicleParams:
    """Limits, airframe constants and failsafe settings; each is also a MAVLink parameter."""

    v_min_mps: float = 8.0  # paper Sec. 5.2 (ArduPlane: AIRSPEED_MIN)
    v_max_mps: float = 15.0  # AIRSPEED_MAX
    omega_max_radps: float = math.pi / 35.0
    cruise_mps: float = 11.5  # MANUAL / RTL / failsafe hold speed (AIRSPEED_CRUISE)
    cmd_ttl_s: float = 0.5
    fs_hold_s: float = 2.0
    gcs_timeout_s: float = 5.0  # velocity: FS_GCS_TIMEOUT; arduplane: FS_LONG_TIMEOUT
    fs_gcs_enable: bool = False  # arduplane: FS_GCS_ENABL (ArduPlane default 0)
    fs_long_action: int = 1  # arduplane: FS_LONG_ACTN (0 and 1: RTL outside AUTO)
    loiter_radius_m: float = 0.0  # 0: the tightest circle (velocity); arduplane WP_LOITER_RAD
    lag_v_s: float = 0.0  # first-order lag time constants (0: off)
    lag_omega_s: float = 0.0
    roll_tau_s: float = 0.5  # fixed wing: roll time constant (RLL2SRV_TCONST)
    roll_limit_deg: float = 45.0  # ROLL_LIMIT_DEG
    accel_max_mps2: float = 2.0  # fixed wing: airspeed change limit
    climb_max_mps: float = 5.0  # TECS_CLMB_MAX
    sink_max_mps: float = 5.0  # TECS_SINK_MAX
    sink_min_mps: float = 2.0  # TECS_SINK_MIN (the speed demand's deceleration limit)
    guided_timeout_s: float = 3.0  # GUIDED_TIMEOUT: SET_ATTITUDE_TARGET's life
    pos_noise_m: float = 0.0  # telemetry noise (standard deviations; 0: off)
    yaw_noise_rad: float = 0.0
    wind_n_mps: float = 0.0
    wind_e_mps: float = 0.0
    gust_mps: float = 0.0  # fixed wing: turbulence standard deviation per axis
    arm_deny: bool = False  # pre-arm check failure: arming is DENIED

    def loiter_rate_radps(self) -> float:
        """Clockwise loiter turn rate at ``v_min``."""
        r = self.loiter_radius_m if self.loiter_radius_m > 0 else self.v_min_mps / self.omega_max_radps
        return min(self.v_min_mps / r, self.omega_max_radps)


# MAVLink parameter name -> (VehicleParams field, minimum, maximum)
_SIM_PARAMS: dict[str, tuple[str, float, float]] = {
    "SIM_LAG_V": ("lag_v_s", 0.0, 100.0),
    "SIM_LAG_W": ("lag_omega_s", 0.0, 100.0),
    "SIM_POS_NOISE": ("pos_noise_m", 0.0, 100.0),
    "SIM_YAW_NOISE": ("yaw_noise_rad", 0.0, 1.0),
    "SIM_WIND_N": ("wind_n_mps", -50.0, 50.0),
    "SIM_WIND_E": ("wind_e_mps", -50.0, 50.0),
    "SIM_GUST": ("gust_mps", 0.0, 20.0),
    "SIM_ARM_DENY": ("arm_deny", 0.0, 1.0),
    "SIM_ACCEL_MAX": ("accel_max_mps2", 0.1, 50.0),
}
PARAMS: dict[str, tuple[str, float, float]] = {
    "SIM_V_MIN": ("v_min_mps", 0.0, 100.0),
    "SIM_V_MAX": ("v_max_mps", 0.1, 100.0),
    "SIM_OMEGA_MAX": ("omega_max_radps", 0.001, 10.0),
    "SIM_CRUISE": ("cruise_mps", 0.0, 100.0),
    "CMD_TTL": ("cmd_ttl_s", 0.05, 3600.0),
    "FS_HOLD_S": ("fs_hold_s", 0.0, 3600.0),
    "FS_GCS_TIMEOUT": ("gcs_timeout_s", 0.5, 3600.0),
    "LOITER_RAD": ("loiter_radius_m", 0.0, 10000.0),
    "SIM_ROLL_TC": ("roll_tau_s", 0.05, 10.0),
    "SIM_ROLL_LIM": ("roll_limit_deg", 5.0, 89.0),
    "SIM_CLMB_MAX": ("climb_max_mps", 0.1, 50.0),
    "SIM_SINK_MAX": ("sink_max_mps", 0.1, 50.0),
    **_SIM_PARAMS,
}
# ArduPlane's names and ranges (ArduPlane/Parameters.cpp, libraries' @Range), plus the pool's SIM_
ARDUPLANE_PARAMS: dict[str, tuple[str, float, float]] = {
    "AIRSPEED_MIN": ("v_min_mps", 5.0, 100.0),
    "AIRSPEED_MAX": ("v_max_mps", 5.0, 100.0),
    "AIRSPEED_CRUISE": ("cruise_mps", 5.0, 100.0),
    "ROLL_LIMIT_DEG": ("roll_limit_deg", 0.0, 90.0),
    "RLL2SRV_TCONST": ("roll_tau_s", 0.4, 1.0),
    "TECS_CLMB_MAX": ("climb_max_mps", 0.1, 20.0),
    "TECS_SINK_MAX": ("sink_max_mps", 0.0, 20.0),
    "TECS_SINK_MIN": ("sink_min_mps", 0.1, 10.0),
    "GUIDED_TIMEOUT": ("guided_timeout_s", 0.0, 10.0),
    "WP_LOITER_RAD": ("loiter_radius_m", -32767.0, 32767.0),
    "FS_GCS_ENABL": ("fs_gcs_enable", 0.0, 1.0),
    "FS_LONG_TIMEOUT": ("gcs_timeout_s", 1.0, 300.0),
    "FS_LONG_ACTN": ("fs_long_action", 0.0, 1.0),
    **_SIM_PARAMS,
}
_BOOL_FIELDS = ("arm_deny", "fs_gcs_enable")
_INT_FIELDS = ("fs_long_action",)


def param_table(autopilot: str) -> dict[str, tuple[str, float, float]]:
    """The parameter names a vehicle with this autopilot answers to."""
    return ARDUPLANE_PARAMS if autopilot == "arduplane" else PARAMS


def param_value(
    params: VehicleParams, name: str, table: dict[str, tuple[str, float, float]] = PARAMS
) -> float:
    return float(getattr(params, table[name][0]))


def set_param(
    params: VehicleParams, name: str, value: float, table: dict[str, tuple[str, float, float]] = PARAMS
) -> str | None:
    """Set a parameter; returns a reason string when refused (unknown, non-finite, range, order)."""
    if name not in table:
        return f"unknown parameter {name}"
    attr, lo, hi = table[name]
    if not math.isfinite(value) or not lo <= value <= hi:
        return f"{name}: expected a value in [{lo:g}, {hi:g}], got {value:g}"
    new: float | bool | int = (
        bool(round(value)) if attr in _BOOL_FIELDS else round(value) if attr in _INT_FIELDS else float(value)
    )
    trial = VehicleParams(**{f.name: getattr(params, f.name) for f in fields(params)})
    setattr(trial, attr, new)
    if trial.v_min_mps > trial.v_max_mps:
        lo_name = next(k for k, v in table.items() if v[0] == "v_min_mps")
        hi_name = next(k for k, v in table.items() if v[0] == "v_max_mps")
        return f"{name}: expected {lo_name} <= {hi_name}, got {trial.v_min_mps:g} > {trial.v_max_mps:g}"
    setattr(params, attr, new)
    return None


def _row_field(name: str) -> property:
    """One airframe array's element for this state's row, read and written as a float."""

    k = ROW[name]

    def get(self: VehicleState) -> float:
        return self.af.rows()[self.row][k]

    def put(self: VehicleState, value: float) -> None:
        getattr(self.af, name)[self.row] = value
        self.af.changed(self.row)

    return property(get, put)


class VehicleState:
    """Everything that evolves. The motion (``north_m`` ... ``climb_mps``) is the vehicle's row
    of its :class:`~sim.dynamics.Airframes`; the rest is the autopilot's."""

    def __init__(self, airframes: Airframes, row: int) -> None:
        self.af, self.row = airframes, row
        self.t_s = 0.0
        self.armed = False
        self.mode = Mode.MANUAL
        self.cmd_v_mps = 0.0
        self.cmd_yaw_rate_radps = 0.0
        self.cmd_time_s: float | None = None  # when the last valid guided command arrived
        self.gcs_time_s: float | None = None  # when the last ground-station heartbeat arrived
        self.failsafe = ""  # "", "hold", "loiter", "gcs"
        self.counters: dict[str, int] = {}
        self.events: list[tuple[int, str]] = []  # (MAV_SEVERITY, text) to report

    north_m = _row_field("north_m")
    east_m = _row_field("east_m")
    alt_m = _row_field("alt_m")
    yaw_rad = _row_field("yaw_rad")
    v_mps = _row_field("v_mps")  # airspeed
    yaw_rate_radps = _row_field("yaw_rate_radps")
    bank_rad = _row_field("bank_rad")
    climb_mps = _row_field("climb_mps")


@dataclass(frozen=True)
class Telemetry:
    """What the sensors report (noisy if noise is on)."""

    t_s: float
    north_m: float
    east_m: float
    yaw_rad: float
    vn_mps: float  # over the ground
    ve_mps: float
    v_mps: float  # airspeed
    yaw_rate_radps: float
    alt_m: float = 0.0
    climb_mps: float = 0.0
    roll_rad: float = 0.0
    wind_n_mps: float = 0.0
    wind_e_mps: float = 0.0


FRAME_LOCAL_NED = 1
FRAME_BODY_NED = 8
MASK_BODY_RATE = 1511  # vx, vy, yaw_rate used (this project's bridge)
MASK_MAVSDK = 1479  # vx, vy, vz, yaw_rate used (MAVSDK's velocity + yaw rate)
ACCEPTED_MASKS = (MASK_BODY_RATE, MASK_MAVSDK)
ACCEPTED_FRAMES = (FRAME_LOCAL_NED, FRAME_BODY_NED)


def wrap_pi(a: float) -> float:
    return math.atan2(math.sin(a), math.cos(a))


class Vehicle:
    """One simulated autopilot. ``step(dt_s)`` advances it alone; a pool calls ``prepare`` on
    each, steps their shared :class:`~sim.dynamics.Airframes` once, then ``advance``."""

    def __init__(
        self,
        sysid: int,
        params: VehicleParams | None = None,
        north_m: float = 0.0,
        east_m: float = 0.0,
        yaw_rad: float = 0.0,
        seed: int = 0,
        *,
        autopilot: str = "velocity",
        alt_m: float = 100.0,
        home_alt_m: float = 584.0,
        airframes: Airframes | None = None,
        row: int = 0,
    ) -> None:
        if autopilot not in AUTOPILOTS:
            raise ValueError(f"autopilot: expected one of {', '.join(AUTOPILOTS)}, got {autopilot!r}")
        self.sysid = sysid
        self.params = params or VehicleParams()
        self.autopilot = autopilot
        self.param_table = param_table(autopilot)
        self.af = airframes if airframes is not None else Airframes(1)
        self.row = row
        self.af.reset(row, north_m, east_m, alt_m, yaw_rad)
        self.state = VehicleState(self.af, row)
        self.home = (north_m, east_m)
        self.rng = np.random.default_rng(seed)
        self.guided = GuidedPlane(home_alt_m) if autopilot == "arduplane" else None
        self._own = airframes is None
        self._mask = np.ones(1, dtype=bool)
        self.sync_limits()

    # ------------------------------------------------------------------ parameters

    def set_param(self, name: str, value: float) -> str | None:
        why = set_param(self.params, name, value, self.param_table)
        if why is None:
            self.sync_limits()
        return why

    def param_value(self, name: str) -> float:
        return param_value(self.params, name, self.param_table)

    def sync_limits(self) -> None:
        """The parameters the airframe reads, into its row."""
        p, af, i = self.params, self.af, self.row
        af.v_min_mps[i], af.v_max_mps[i] = p.v_min_mps, p.v_max_mps
        af.omega_max_radps[i] = p.omega_max_radps
        af.lag_v_s[i], af.lag_omega_s[i] = p.lag_v_s, p.lag_omega_s
        af.roll_tau_s[i], af.bank_limit_rad[i] = p.roll_tau_s, math.radians(p.roll_limit_deg)
        af.accel_max_mps2[i] = p.accel_max_mps2
        af.climb_max_mps[i], af.sink_max_mps[i] = p.climb_max_mps, p.sink_max_mps
        af.wind_n_mps[i], af.wind_e_mps[i], af.gust_mps[i] = p.wind_n_mps, p.wind_e_mps, p.gust_mps
        af.changed()

    def plane_limits(self) -> PlaneLimits:
        p = self.params
        return PlaneLimits(
            p.v_min_mps,
            p.v_max_mps,
            p.cruise_mps,
            math.radians(p.roll_limit_deg),
            p.guided_timeout_s,
            p.loiter_radius_m or 60.0,
            p.climb_max_mps,
            p.sink_min_mps,
        )

    def pose(self) -> Pose:
        st = self.state
        vn, ve = self.af.ground_velocity(self.row)
        return Pose(st.north_m, st.east_m, st.alt_m, st.yaw_rad, st.v_mps, vn, ve)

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
            if self.guided is not None:
                self.guided.clear(self.pose())
            return True, "armed"
        if not st.armed:
            return True, "already disarmed"
        if st.v_mps > 1.0 and not force:
            self.count("disarm_denied")
            return False, "disarm denied: flying (use force)"
        st.armed = False
        st.v_mps = st.yaw_rate_radps = st.bank_rad = st.climb_mps = 0.0
        st.cmd_time_s = None
        st.failsafe = ""
        return True, "disarmed"

    def set_mode(self, mode: int) -> tuple[bool, str]:
        try:
            m = Mode(mode)
        except ValueError:
            self.count("mode_denied")
            return False, f"unknown mode {mode}"
        if self.autopilot == "velocity" and m == Mode.CIRCLE:
            self.count("mode_denied")
            return False, "CIRCLE: not a mode of this autopilot"
        self.state.mode = m
        if m != Mode.GUIDED:
            self.state.cmd_time_s = None
        if self.state.failsafe == "gcs":
            self.state.failsafe = ""
        if self.guided is not None:
            self.guided.clear(self.pose())
        return True, m.name

    def command(
        self, frame: int, type_mask: int, vx: float, vy: float, vz: float, yaw_rate: float, z: float = 0.0
    ) -> tuple[bool, str]:
        """A ``SET_POSITION_TARGET_LOCAL_NED``; returns (accepted, reason or counter name)."""
        st, p = self.state, self.params
        if self.guided is not None:  # ArduPlane: z in LOCAL_OFFSET_NED only, the rest ignored
            why = self.guided.position_target(st.mode == Mode.GUIDED, frame, z, self.pose())
            self.count("position_target_" + (why or "altitude"))
            return why is None, why or "accepted"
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

    def guided_command(
        self, command: int, frame: int, p1: float, p2: float, p3: float, z: float
    ) -> tuple[int, str]:
        """``COMMAND_INT`` 43000-43002 on an ArduPlane autopilot: (MAV_RESULT, reason)."""
        g = self.guided
        assert g is not None
        guided = self.state.mode == Mode.GUIDED
        if command == mavlink.MAV_CMD_GUIDED_CHANGE_SPEED:
            res = g.change_speed(guided, self.plane_limits(), p1, p2, p3)
        elif command == mavlink.MAV_CMD_GUIDED_CHANGE_ALTITUDE:
            res = g.change_altitude(guided, frame, z, p3)
        else:
            res = g.change_heading(guided, p1, p2, p3)
        self.count(f"guided_{command}_{res[0]}")
        return res

    def attitude_target(
        self, type_mask: int, q: tuple[float, float, float, float], thrust: float
    ) -> str | None:
        """``SET_ATTITUDE_TARGET``: None when taken, else the counter name of why not."""
        if self.guided is None:
            self.count("attitude_unsupported")
            return "attitude_unsupported"
        why = self.guided.attitude_target(
            self.state.mode == Mode.GUIDED, self.state.t_s, type_mask, q, thrust
        )
        self.count("attitude_" + (why or "accepted"))
        return why

    # ------------------------------------------------------------------ dynamics

    def _gcs_lost(self) -> bool:
        st, p = self.state, self.params
        return (
            st.armed
            and st.mode == Mode.GUIDED
            and st.gcs_time_s is not None
            and st.t_s - st.gcs_time_s > p.gcs_timeout_s
            and (self.guided is None or p.fs_gcs_enable)
        )

    def _targets(self) -> tuple[float, float]:
        """Velocity autopilot: desired (speed, yaw rate) for the mode and failsafe state."""
        st, p = self.state, self.params
        cruise = min(max(p.cruise_mps, p.v_min_mps), p.v_max_mps)
        if self._gcs_lost():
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

    def prepare(self, dt_s: float) -> bool:
        """Write this step's targets into the airframe row; True when the airframe flies."""
        st, af, i = self.state, self.af, self.row
        if not st.armed:
            return False
        if self.guided is None:
            v_t, w_t = self._targets()
            af.v_target_mps[i], af.w_target_radps[i], af.bank_target_rad[i] = v_t, w_t, math.nan
            return True
        if self._gcs_lost():
            self.set_mode(Mode.RTL)
            st.failsafe = "gcs"
            self.count("failsafe_gcs")
            self.event(2, "Failsafe: GCS heartbeat lost, RTL")
        v_t, bank_t, alt_t, rate = self.guided.targets(
            st.t_s, dt_s, st.mode.name, self.pose(), self.home, self.plane_limits()
        )
        af.v_target_mps[i], af.w_target_radps[i], af.bank_target_rad[i] = v_t, math.nan, bank_t
        af.alt_target_m[i], af.climb_target_max_mps[i] = alt_t, rate
        return True

    def advance(self, dt_s: float) -> None:
        self.state.t_s += dt_s

    def step(self, dt_s: float) -> None:
        """Advance this vehicle alone ``dt_s`` seconds (its own airframe row)."""
        if self.prepare(dt_s):
            if self._own:
                self.af.step(dt_s, self._mask)
            else:
                mask = np.zeros(self.af.n, dtype=bool)
                mask[self.row] = True
                self.af.step(dt_s, mask)
        self.advance(dt_s)

    def telemetry(self) -> Telemetry:
        st, p = self.state, self.params
        n, e, y = st.north_m, st.east_m, st.yaw_rad
        if p.pos_noise_m > 0:
            n += float(self.rng.normal(0.0, p.pos_noise_m))
            e += float(self.rng.normal(0.0, p.pos_noise_m))
        if p.yaw_noise_rad > 0:
            y = wrap_pi(y + float(self.rng.normal(0.0, p.yaw_noise_rad)))
        wn, we = self.af.wind(self.row)
        if st.armed:
            vn, ve = self.af.ground_velocity(self.row)
        else:
            vn = ve = 0.0
        v, w = st.v_mps, st.yaw_rate_radps
        roll = st.bank_rad if self.af.model != "unicycle" else math.atan2(v * w, G_MPS2)
        return Telemetry(st.t_s, n, e, y, vn, ve, v, w, st.alt_m, st.climb_mps, roll, wn, we)
