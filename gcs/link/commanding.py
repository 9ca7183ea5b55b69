"""The law's (v, omega) out to each vehicle through its command profile (``[live] command``):
the profile resolved from what the vehicles are, the limits they hold read from their
parameters, and the set-points sent. One class for both modes: the centralised supervisor
sends for every link, a distributed agent for its own.

``auto`` picks ArduPlane's GUIDED interface (``arduplane-heading``) for a fixed-wing ArduPilot
whose ``AUTOPILOT_VERSION`` offers ``SET_ATTITUDE_TARGET`` and not
``SET_POSITION_TARGET_LOCAL_NED`` (stock ArduPlane), and the body velocity + yaw rate stream
otherwise (ArduCopter, PX4 offboard, this project's ``velocity`` pool)."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from gcs.errors import LinkError
from gcs.formation.law import LawParams
from gcs.formation.safety import Response
from gcs.link.frames import COURSE_MIN_SPEED_MPS, body_command, planar_to_ned
from gcs.link.vehicle import VehicleLink
from gcs.profiles import PlaneLimits, airspeed_for, arduplane_setpoints

# the envelope, then how fast the vehicle answers: its roll time constant and TECS's climb and
# sink rates (which bound how fast it changes speed); ArduPlane has all of them
PLANE_PARAMS = (
    "AIRSPEED_MIN",
    "AIRSPEED_MAX",
    "ROLL_LIMIT_DEG",
    "RLL2SRV_TCONST",
    "TECS_CLMB_MAX",
    "TECS_SINK_MIN",
)
CAPS_ASKS = 5  # AUTOPILOT_VERSION requests before an unanswering vehicle is taken as velocity
WIND_FRESH_S = 5.0  # vehicle seconds: an older WIND message gives way to the estimate
# what an ArduPlane profile reads besides the states (airspeed, wind), and how often
PLANE_STREAMS = (mavlink.MAVLINK_MSG_ID_VFR_HUD, mavlink.MAVLINK_MSG_ID_WIND)
PLANE_STREAM_HZ = 4.0
AIR_STREAMS = (mavlink.MAVLINK_MSG_ID_VFR_HUD,)  # a velocity autopilot flying through the air: its airspeed
CAP_LOCAL_NED = mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
CAP_ATTITUDE = mavlink.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET


def is_arduplane(lk: VehicleLink) -> bool:
    """A fixed-wing ArduPilot that takes attitude targets and not local velocity set-points."""
    t = lk.tel
    caps = t.capabilities
    return (
        t.mav_type == mavlink.MAV_TYPE_FIXED_WING
        and t.autopilot == mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA
        and caps is not None
        and bool(caps & CAP_ATTITUDE)
        and not caps & CAP_LOCAL_NED
    )


def resolve(requested: str, links: Sequence[VehicleLink]) -> tuple[str, str]:
    """(profile, why) for ``requested`` (``auto`` or a profile name). A mixed fleet under
    ``auto`` is refused, naming the vehicles of each kind."""
    if requested != "auto":
        return requested, "set by [live] command"
    kinds = [is_arduplane(lk) for lk in links]
    if all(kinds):
        return (
            "arduplane-heading",
            "the vehicles are ArduPlane (fixed-wing ArduPilot without velocity set-points)",
        )
    if not any(kinds):
        return "velocity", "the vehicles take body velocity + yaw rate"
    planes = [lk.name for lk, k in zip(links, kinds, strict=True) if k]
    others = [lk.name for lk, k in zip(links, kinds, strict=True) if not k]
    raise LinkError(
        f"live.command: expected one kind of autopilot for 'auto', got ArduPlane {planes[:8]} and "
        f"velocity autopilots {others[:8]}; set [live] command"
    )


def check_plane_limits(links: Sequence[VehicleLink], v_min_mps: float, v_max_mps: float) -> PlaneLimits:
    """The fleet's common airspeed envelope and bank limit from each vehicle's parameters;
    :class:`LinkError` naming each vehicle whose envelope does not hold the law's speeds (it
    would refuse them)."""
    lo, hi, roll, tau, climb, sink = -math.inf, math.inf, math.inf, 0.0, math.inf, math.inf
    notes: list[str] = []
    for lk in links:
        p = lk.params
        missing = [n for n in PLANE_PARAMS if n not in p]
        if missing:
            raise LinkError(f"connect: expected {', '.join(missing)} from vehicle {lk.name}, got no answer")
        lo, hi = max(lo, p["AIRSPEED_MIN"]), min(hi, p["AIRSPEED_MAX"])
        roll = min(roll, math.radians(p["ROLL_LIMIT_DEG"]))
        # the slowest to answer sets the fleet's: the filter's predictions hold for all
        tau = max(tau, p["RLL2SRV_TCONST"])
        climb, sink = min(climb, p["TECS_CLMB_MAX"]), min(sink, p["TECS_SINK_MIN"])
        if v_min_mps < p["AIRSPEED_MIN"] - 1e-6 or v_max_mps > p["AIRSPEED_MAX"] + 1e-6:
            notes.append(
                f"vehicle {lk.name}: AIRSPEED_MIN..MAX {p['AIRSPEED_MIN']:g}..{p['AIRSPEED_MAX']:g} m/s "
                f"does not hold limits {v_min_mps:g}..{v_max_mps:g} m/s"
            )
    if notes:
        raise LinkError(
            "limits: expected each vehicle's AIRSPEED_MIN..AIRSPEED_MAX to hold the scenario's speeds "
            "(it refuses airspeeds outside them), got " + "; ".join(notes[:5])
        )
    return PlaneLimits(lo, hi, roll, tau, climb, sink)


def wind_of(lk: VehicleLink, now_s: float, speedup: float) -> tuple[float, float]:
    """The vehicle's wind: its ``WIND`` message while fresh, else the link's smoothed estimate
    (ground velocity minus ``VFR_HUD`` airspeed along the attitude's heading, from samples of
    one measurement), else still air."""
    t = lk.tel
    if math.isfinite(t.wind_n_mps) and (now_s - t.t_wind_s) * speedup <= WIND_FRESH_S:
        return t.wind_n_mps, t.wind_e_mps
    if math.isfinite(t.wind_est_n_mps) and (now_s - t.t_wind_est_s) * speedup <= WIND_FRESH_S:
        return t.wind_est_n_mps, t.wind_est_e_mps
    return 0.0, 0.0


def wind_known(lk: VehicleLink, now_s: float, speedup: float) -> bool:
    """Whether :func:`wind_of` has a measurement (a fresh ``WIND`` or estimate), not still air
    by default."""
    t = lk.tel
    return (math.isfinite(t.wind_n_mps) and (now_s - t.t_wind_s) * speedup <= WIND_FRESH_S) or (
        math.isfinite(t.wind_est_n_mps) and (now_s - t.t_wind_est_s) * speedup <= WIND_FRESH_S
    )


def air_relative(requested: str, links: Sequence[VehicleLink]) -> bool:
    """Whether velocity set-points move the vehicles through the air (``[live]
    wind_compensation``; ``auto``: every vehicle says it is a fixed wing, which cannot hold a
    ground velocity as a multirotor's autopilot does)."""
    if requested != "auto":
        return requested == "on"
    return bool(links) and all(lk.tel.mav_type == mavlink.MAV_TYPE_FIXED_WING for lk in links)


AT_ONCE_MPS2 = 1e6  # the speed rate of a vehicle that takes its commands at once


def response_of(
    limits: Sequence[PlaneLimits | None], v_now_mps: NDArray[np.float64], omega_now_radps: NDArray[np.float64]
) -> Response | None:
    """How each vehicle answers a new command, for the safety filter: an ArduPlane (its
    limits) rolls into a turn through ``RLL2SRV_TCONST`` and changes speed at TECS's rates
    (:meth:`PlaneLimits.accel_mps2`); one flown by the velocity profile (None) takes its
    commands at once, as the paper's unicycles do. None when none of them lags."""
    if all(lim is None for lim in limits):
        return None
    v = np.asarray(v_now_mps, dtype=float).reshape(-1)
    lag, up, down = np.zeros(len(v)), np.full(len(v), AT_ONCE_MPS2), np.full(len(v), AT_ONCE_MPS2)
    for lim in {id(x): x for x in limits if x is not None}.values():  # vehicles of one limits at once
        on = np.array([x is lim for x in limits])
        a_up, a_down = lim.accel_mps2(v[on])
        lag[on], up[on], down[on] = max(lim.roll_tau_s, 0.0), np.maximum(a_up, 1e-3), np.maximum(a_down, 1e-3)
    return Response(v, np.asarray(omega_now_radps, dtype=float).reshape(-1), lag, up, down)


class Commander:
    """Sends each vehicle its command in the resolved profile. The velocity profile sends the
    law's numbers unchanged, as the paper's vehicles take them, unless ``air_speeds_mps`` (the
    vehicles' speed limits) says its speeds are airspeeds: then the law steers the course over
    ground and each speed is the airspeed that flies the law's ground speed along the present
    course in the vehicle's wind, inside those limits."""

    def __init__(
        self,
        profile: str,
        omega_max_radps: float,
        limits: PlaneLimits | None = None,
        air_speeds_mps: tuple[float, float] | None = None,
    ) -> None:
        if profile != "velocity" and limits is None:
            raise ValueError(f"profile {profile!r}: expected the vehicles' limits")
        self.profile = profile
        self.omega_max_radps = omega_max_radps
        self.limits = limits
        self.air_speeds_mps = air_speeds_mps if profile == "velocity" else None
        self.airspeed_clamped = 0  # set-points the wind pushed outside the envelope

    @property
    def reads_course(self) -> bool:
        """The law reads the vehicle's course over ground as its heading (an aircraft in wind
        moves along its course, not its heading)."""
        return self.profile != "velocity" or self.air_speeds_mps is not None

    @property
    def envelope_mps(self) -> tuple[float, float] | None:
        """The airspeeds the vehicles fly (the velocity profile's limits as airspeeds, or the
        ArduPlanes' ``AIRSPEED_MIN..MAX``); None where the speeds are ground speeds."""
        if self.air_speeds_mps is not None:
            return self.air_speeds_mps
        lim = self.limits
        return None if lim is None else (lim.airspeed_min_mps, lim.airspeed_max_mps)

    def response(
        self, v_now_mps: NDArray[np.float64], omega_now_radps: NDArray[np.float64]
    ) -> Response | None:
        """How the vehicles answer a new command, for the safety filter (:func:`response_of`,
        every vehicle on this commander's limits)."""
        lim = None if self.profile == "velocity" else self.limits
        return response_of([lim] * len(np.asarray(v_now_mps).reshape(-1)), v_now_mps, omega_now_radps)

    def by_course(self, links: Sequence[VehicleLink]) -> NDArray[np.bool_]:
        """:attr:`reads_course` per link."""
        return np.full(len(links), self.reads_course, dtype=bool)

    def send(
        self,
        links: Sequence[VehicleLink],
        v_mps: NDArray[np.float64],
        omega_radps: NDArray[np.float64],
        now_s: float,
        speedup: float,
        psi_rad: NDArray[np.float64] | None = None,
    ) -> None:
        """``links[i]`` gets ``(v_mps[i], omega_radps[i])`` (the paper's frame). ``psi_rad``:
        the course each flies when the command acts (the paper's frame: the state the law
        read, carried through the loop delay), which the course target turns from; None or
        NaN: the course of its latest telemetry (one loop delay old: in a turn the target then
        lags the vehicle by ``omega`` times the delay and the turn comes out short)."""
        if self.profile == "velocity" and self.air_speeds_mps is None:
            for lk, v, w in zip(links, v_mps.tolist(), omega_radps.tolist(), strict=True):
                lk.velocity(v, w)
            return
        n = len(links)
        course, wn, we, rate = (np.empty(n) for _ in range(4))
        acting = np.full(n, np.nan) if psi_rad is None else planar_to_ned(0.0, 0.0, psi_rad)[2]
        for i, lk in enumerate(links):
            t = lk.tel
            gs = math.hypot(t.vn_mps, t.ve_mps)
            course[i] = math.atan2(t.ve_mps, t.vn_mps) if gs > COURSE_MIN_SPEED_MPS else t.yaw_rad
            if math.isfinite(acting[i]):
                course[i] = acting[i]
            wn[i], we[i] = wind_of(lk, now_s, speedup)
            rate[i] = body_command(0.0, omega_radps[i])[2]  # NED yaw rate, clockwise positive
        if self.air_speeds_mps is not None:
            lo, hi = self.air_speeds_mps
            want = airspeed_for(np.asarray(v_mps, dtype=float), course, wn, we)
            air = np.clip(want, lo, hi)
            self.airspeed_clamped += int(np.count_nonzero((want < lo - 1e-9) | (want > hi + 1e-9)))
            for lk, a, w in zip(links, air.tolist(), omega_radps.tolist(), strict=True):
                lk.velocity(a, w)
            return
        assert self.limits is not None
        sp = arduplane_setpoints(v_mps, rate, course, wn, we, self.limits, self.omega_max_radps)
        self.airspeed_clamped += int(np.count_nonzero(sp.airspeed_clamped))
        attitude = self.profile == "arduplane-attitude"
        for i, lk in enumerate(links):
            lk.plane_setpoints(
                float(sp.airspeed_mps[i]),
                None if attitude else float(sp.course_rad[i]),
                float(sp.accel_limit_mps2[i]),
                float(sp.roll_rad[i]) if attitude else None,
            )


class ProfileResolver:
    """One link's profile, resolved a step at a time without waiting (a distributed agent's,
    called each tick until it returns a :class:`Commander`): ``AUTOPILOT_VERSION`` asked up
    to ``CAPS_ASKS`` times (a vehicle that never answers is taken as a velocity autopilot),
    then, for an ArduPlane profile, the limits' parameters. ``refused`` says why a vehicle
    whose limits do not hold the mission's speeds gets no commander."""

    def __init__(self, requested: str, wind_compensation: str = "auto") -> None:
        self.requested = requested
        self.wind_compensation = wind_compensation
        self.caps_asked = 0
        self.refused = ""
        self.why = ""

    def step(self, lk: VehicleLink, law: LawParams) -> Commander | None:
        if self.requested == "velocity":
            self.why = "set by [live] command"
            return self._velocity(lk, law)
        if self.requested == "auto" and lk.tel.capabilities is None and self.caps_asked < CAPS_ASKS:
            self.caps_asked += 1
            lk.command_long(mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
            return None
        profile, self.why = resolve(self.requested, [lk])
        if profile == "velocity":
            return self._velocity(lk, law)
        if not all(n in lk.params for n in PLANE_PARAMS):
            lk.request_params(PLANE_PARAMS)
            return None
        try:
            limits = check_plane_limits([lk], law.v_min_mps, law.v_max_mps)
        except LinkError as exc:
            self.refused = str(exc)
            return None
        for msg_id in PLANE_STREAMS:
            lk.set_message_interval(msg_id, PLANE_STREAM_HZ)
        return Commander(profile, law.omega_max_radps, limits)

    def _velocity(self, lk: VehicleLink, law: LawParams) -> Commander:
        air = air_relative(self.wind_compensation, [lk])
        if air:
            for msg_id in AIR_STREAMS:
                lk.set_message_interval(msg_id, PLANE_STREAM_HZ)
        return Commander(
            "velocity", law.omega_max_radps, None, (law.v_min_mps, law.v_max_mps) if air else None
        )
