"""ArduPlane's GUIDED interface for a simulated airframe: what a companion computer can ask and
what ArduPlane 4.5+ answers, from its source (ArduPlane/GCS_MAVLink_Plane.cpp,
ArduPlane/mode_guided.cpp, ArduPlane/navigation.cpp, ArduPlane/Parameters.cpp).

Pure: no sockets, no clocks; time enters as ``t_s``. One :class:`GuidedPlane` per vehicle holds
ArduPlane's ``guided_state`` and turns it, each step, into targets for the airframe
(airspeed, bank, altitude, climb-rate limit).

* ``MAV_CMD_GUIDED_CHANGE_SPEED`` (43000): FAILED outside GUIDED; DENIED unless ``param1`` is
  ``SPEED_TYPE_AIRSPEED``; FAILED for an airspeed outside ``AIRSPEED_MIN..AIRSPEED_MAX``
  (``handle_change_airspeed`` returns false); else the target airspeed slews toward it at
  ``param3`` m/s/s (0: at once).
* ``MAV_CMD_GUIDED_CHANGE_ALTITUDE`` (43001): FAILED outside GUIDED; DENIED for ``z`` 0 or -1
  and for a frame that is not global, relative or terrain; the target climbs or sinks at
  ``param3`` m/s (0: as fast as it can).
* ``MAV_CMD_GUIDED_CHANGE_HEADING`` (43002): FAILED outside GUIDED; DENIED for a heading
  outside [0, 360) and for a heading type other than course over ground (0), heading (1) or
  default (2, which clears the target); the bank follows ArduPlane's ``GUIDED_P`` (50° of bank
  per radian of error) inside ``atan(param3 / g)`` (``param3`` at least 0.05 m/s/s) and
  ``ROLL_LIMIT_DEG``.
* ``SET_ATTITUDE_TARGET`` in GUIDED: roll, pitch and throttle, each for ``GUIDED_TIMEOUT``
  seconds after its last message (mask bits as ArduPlane reads them); ignored in other modes.
* ``SET_POSITION_TARGET_LOCAL_NED``: only ``MAV_FRAME_LOCAL_OFFSET_NED`` in GUIDED, and only its
  ``z`` (an altitude change); velocities and yaw rate are ignored.

Targets persist: GUIDED with no new command keeps them. Any mode change clears them (ArduPlane's
``Mode::enter``); GUIDED without a heading or roll target loiters around the point where GUIDED
was entered, at ``WP_LOITER_RAD``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

G_MPS2 = 9.80665

ACCEPTED, DENIED, FAILED = 0, 2, 4
SPEED_TYPE_AIRSPEED = 0
HEADING_TYPE_COG, HEADING_TYPE_HEADING, HEADING_TYPE_DEFAULT = 0, 1, 2
# frames ArduPilot turns into an altitude frame (mavlink_coordinate_frame_to_location_alt_frame)
FRAME_GLOBAL, FRAME_GLOBAL_INT = 0, 5
FRAME_RELATIVE, FRAME_RELATIVE_INT = 3, 6
FRAME_TERRAIN, FRAME_TERRAIN_INT = 10, 11
ALT_FRAMES = {
    FRAME_GLOBAL: "absolute",
    FRAME_GLOBAL_INT: "absolute",
    FRAME_RELATIVE: "home",
    FRAME_RELATIVE_INT: "home",
    FRAME_TERRAIN: "terrain",
    FRAME_TERRAIN_INT: "terrain",
}
FRAME_LOCAL_OFFSET_NED = 7
GUIDED_P_RAD_PER_RAD = math.radians(5000 / 100)  # GUIDED_P 5000 centidegrees of bank per radian
L1_GAIN = 0.5  # lateral acceleration V·sin(error)·L1_GAIN: ArduPlane's L1 with its default period


@dataclass
class Pose:
    """What the autopilot reads of its airframe (NED, altitude above home)."""

    north_m: float
    east_m: float
    alt_m: float
    yaw_rad: float
    v_mps: float  # airspeed
    vn_mps: float  # ground velocity
    ve_mps: float


@dataclass
class PlaneLimits:
    """The parameters the GUIDED interface reads (ArduPlane names in :data:`sim.vehicle.ARDUPLANE_PARAMS`)."""

    airspeed_min_mps: float
    airspeed_max_mps: float
    airspeed_cruise_mps: float
    roll_limit_rad: float
    guided_timeout_s: float
    loiter_radius_m: float  # signed: negative loiters counter-clockwise
    climb_max_mps: float = 5.0  # TECS_CLMB_MAX
    sink_min_mps: float = 2.0  # TECS_SINK_MIN


def wrap_pi(a: float) -> float:
    """ArduPilot's ``wrap_PI``: into (-pi, pi], so an error of exactly half a turn turns right."""
    r = math.fmod(a, 2 * math.pi)
    if r < 0:
        r += 2 * math.pi
    return r - 2 * math.pi if r > math.pi else r


def _finite(*xs: float) -> bool:
    return all(math.isfinite(x) for x in xs)


class GuidedPlane:
    """ArduPlane's ``guided_state`` for one vehicle, and the navigation it drives."""

    def __init__(self, home_alt_m: float) -> None:
        self.home_alt_m = home_alt_m
        self.target_airspeed_mps = math.nan  # the slewed target TECS flies (NaN: cruise)
        self.clear(None)

    def clear(self, pose: Pose | None) -> None:
        """A mode change: ArduPlane's ``Mode::enter`` resets the offboard targets; GUIDED's
        ``_enter`` sets its loiter point to where the vehicle is."""
        self.speed_target_mps: float | None = None
        self.speed_accel_mps2 = 0.0
        self.heading_type: int | None = None
        self.heading_rad = 0.0
        self.heading_accel_mps2 = 0.05
        self.alt_target_m: float | None = None
        self.alt_rate_mps = math.inf
        self.roll_rad = self.pitch_rad = self.throttle = 0.0
        self.roll_time_s = self.pitch_time_s = self.throttle_time_s = -math.inf
        self.loiter_at = None if pose is None else (pose.north_m, pose.east_m)
        self.hold_alt_m = None if pose is None else pose.alt_m

    # ------------------------------------------------------------------ commands

    def change_speed(
        self, guided: bool, lim: PlaneLimits, speed_type: float, airspeed: float, accel: float
    ) -> tuple[int, str]:
        if not guided:
            return FAILED, "GUIDED_CHANGE_SPEED: only in GUIDED"
        if not _finite(speed_type, airspeed, accel):
            return DENIED, "GUIDED_CHANGE_SPEED: non-finite parameter"
        if int(speed_type) != SPEED_TYPE_AIRSPEED:
            return DENIED, f"GUIDED_CHANGE_SPEED: speed type {int(speed_type)}, only airspeed (0)"
        if not lim.airspeed_min_mps <= airspeed <= lim.airspeed_max_mps:
            return FAILED, (
                f"GUIDED_CHANGE_SPEED: {airspeed:g} m/s outside AIRSPEED_MIN..MAX "
                f"{lim.airspeed_min_mps:g}..{lim.airspeed_max_mps:g}"
            )
        if self.speed_target_mps != airspeed:
            self.speed_target_mps = airspeed
            self.speed_accel_mps2 = 1000.0 if accel == 0 else abs(accel)
        return ACCEPTED, ""

    def change_altitude(self, guided: bool, frame: int, z_m: float, rate_mps: float) -> tuple[int, str]:
        if not guided:
            return FAILED, "GUIDED_CHANGE_ALTITUDE: only in GUIDED"
        if not _finite(z_m, rate_mps):
            return DENIED, "GUIDED_CHANGE_ALTITUDE: non-finite parameter"
        if z_m in (-1.0, 0.0):
            return DENIED, f"GUIDED_CHANGE_ALTITUDE: altitude {z_m:g} refused (0 and -1 are)"
        kind = ALT_FRAMES.get(frame)
        if kind is None:
            return DENIED, f"GUIDED_CHANGE_ALTITUDE: frame {frame} has no altitude frame"
        self.alt_target_m = z_m - self.home_alt_m if kind == "absolute" else z_m
        self.alt_rate_mps = math.inf if rate_mps == 0 else abs(rate_mps)
        return ACCEPTED, ""

    def change_heading(
        self, guided: bool, heading_type: float, heading_deg: float, accel: float
    ) -> tuple[int, str]:
        if not guided:
            return FAILED, "GUIDED_CHANGE_HEADING: only in GUIDED"
        if not _finite(heading_type, heading_deg, accel):
            return DENIED, "GUIDED_CHANGE_HEADING: non-finite parameter"
        if not 0.0 <= heading_deg < 360.0:
            return DENIED, f"GUIDED_CHANGE_HEADING: heading {heading_deg:g} outside [0, 360)"
        kind = int(heading_type)
        if kind == HEADING_TYPE_DEFAULT:
            self.heading_type = None
            return ACCEPTED, ""
        if kind not in (HEADING_TYPE_COG, HEADING_TYPE_HEADING):
            return DENIED, f"GUIDED_CHANGE_HEADING: heading type {kind}, expected 0, 1 or 2"
        self.heading_type = kind
        self.heading_rad = wrap_pi(math.radians(heading_deg))
        self.heading_accel_mps2 = max(accel, 0.05)
        return ACCEPTED, ""

    def attitude_target(
        self, guided: bool, t_s: float, type_mask: int, q: tuple[float, float, float, float], thrust: float
    ) -> str | None:
        """``SET_ATTITUDE_TARGET``; returns why it was ignored, or None."""
        if not guided:
            return "ignored_mode"
        use = (type_mask ^ 0xFF) & 0xFF  # ArduPlane inverts the ignore bits
        att = use & 0b10000111
        w, x, y, z = q
        unit = _finite(w, x, y, z) and abs(w * w + x * x + y * y + z * z - 1.0) <= 0.1
        if att & 0b10000011 and not unit:
            return "rejected_quaternion"
        if att & 0b10000001:
            self.roll_rad = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
            self.roll_time_s = t_s
        if att & 0b10000010:
            self.pitch_rad = math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x))))
            self.pitch_time_s = t_s
        if use & 0b01000000:
            if not math.isfinite(thrust):
                return "rejected_non_finite"
            self.throttle = max(0.0, min(1.0, thrust))
            self.throttle_time_s = t_s
        return None

    def position_target(self, guided: bool, frame: int, z_m: float, pose: Pose) -> str | None:
        """``SET_POSITION_TARGET_LOCAL_NED``: ArduPlane acts on ``z`` in LOCAL_OFFSET_NED only."""
        if not guided:
            return "ignored_mode"
        if frame != FRAME_LOCAL_OFFSET_NED:
            return "ignored_frame"
        if not math.isfinite(z_m):
            return "rejected_non_finite"
        base = self.alt_target_m if self.alt_target_m is not None else (self.hold_alt_m or pose.alt_m)
        self.alt_target_m = base - z_m
        self.alt_rate_mps = math.inf
        return None

    # ------------------------------------------------------------------ navigation

    def _loiter_bank(
        self, pose: Pose, center: tuple[float, float], radius_m: float, lim: PlaneLimits
    ) -> float:
        """Circle ``center`` (clockwise for a positive radius): the tangent course, pulled onto the
        circle, flown with the circle's centripetal bank plus an L1-like correction."""
        r = abs(radius_m) or 60.0
        d = 1.0 if radius_m >= 0 else -1.0
        rn, re = pose.north_m - center[0], pose.east_m - center[1]
        rho = math.hypot(rn, re)
        gamma = math.atan2(re, rn)
        want = gamma + d * (math.pi / 2 + math.atan(2.0 * (rho - r) / r))
        return self._course_bank(pose, want, lim, ff=d * pose.v_mps**2 / r if rho < 3 * r else 0.0)

    def _course_bank(self, pose: Pose, course_rad: float, lim: PlaneLimits, ff: float = 0.0) -> float:
        gs = math.hypot(pose.vn_mps, pose.ve_mps)
        course = math.atan2(pose.ve_mps, pose.vn_mps) if gs > 0.5 else pose.yaw_rad
        err = wrap_pi(course_rad - course)
        accel = (
            ff + 2.0 * L1_GAIN * max(gs, 1.0) * math.sin(err)
            if abs(err) < math.pi / 2
            else (math.copysign(G_MPS2 * math.tan(lim.roll_limit_rad), err))
        )
        return max(-lim.roll_limit_rad, min(lim.roll_limit_rad, math.atan(accel / G_MPS2)))

    def targets(
        self, t_s: float, dt_s: float, mode: str, pose: Pose, home: tuple[float, float], lim: PlaneLimits
    ) -> tuple[float, float, float, float]:
        """(airspeed, bank, altitude above home, climb-rate limit) for this step, by mode."""
        cruise = min(max(lim.airspeed_cruise_mps, lim.airspeed_min_mps), lim.airspeed_max_mps)
        hold = self.hold_alt_m if self.hold_alt_m is not None else pose.alt_m
        if mode == "GUIDED":
            v = self._airspeed(dt_s, cruise, lim, pose.v_mps)
            if t_s - self.roll_time_s < lim.guided_timeout_s:
                bank = max(-lim.roll_limit_rad, min(lim.roll_limit_rad, self.roll_rad))
            elif self.heading_type is not None:
                if self.heading_type == HEADING_TYPE_HEADING:
                    err = wrap_pi(self.heading_rad - pose.yaw_rad)
                else:
                    err = wrap_pi(self.heading_rad - math.atan2(-pose.ve_mps, -pose.vn_mps) + math.pi)
                limit = min(math.atan(self.heading_accel_mps2 / G_MPS2), lim.roll_limit_rad)
                bank = max(-limit, min(limit, GUIDED_P_RAD_PER_RAD * err))
            else:
                bank = self._loiter_bank(
                    pose, self.loiter_at or (pose.north_m, pose.east_m), lim.loiter_radius_m, lim
                )
            alt, rate = (
                (self.alt_target_m, self.alt_rate_mps) if self.alt_target_m is not None else (hold, math.inf)
            )
            if t_s - self.pitch_time_s < lim.guided_timeout_s:
                climb = v * math.sin(self.pitch_rad)
                alt, rate = pose.alt_m + math.copysign(1e6, climb), abs(climb)
            if t_s - self.throttle_time_s < lim.guided_timeout_s:
                v = lim.airspeed_min_mps + self.throttle * (lim.airspeed_max_mps - lim.airspeed_min_mps)
                self.target_airspeed_mps = v
            return v, bank, alt, rate
        self.target_airspeed_mps = cruise
        if mode == "RTL":
            if math.hypot(pose.north_m - home[0], pose.east_m - home[1]) > 3 * abs(
                lim.loiter_radius_m or 60.0
            ):
                want = math.atan2(home[1] - pose.east_m, home[0] - pose.north_m)
                return cruise, self._course_bank(pose, want, lim), hold, math.inf
            return cruise, self._loiter_bank(pose, home, lim.loiter_radius_m, lim), hold, math.inf
        if mode in ("LOITER", "CIRCLE"):
            return (
                cruise,
                self._loiter_bank(pose, self.loiter_at or home, lim.loiter_radius_m, lim),
                hold,
                math.inf,
            )
        return cruise, 0.0, hold, math.inf  # MANUAL with the sticks centred: wings level

    def _airspeed(self, dt_s: float, cruise: float, lim: PlaneLimits, v_mps: float) -> float:
        """``calc_airspeed_errors``: the target slews toward the guided airspeed at its rate;
        TECS then rate-limits its speed demand to half the energy rates
        (``AP_TECS::_update_speed_demand``): ``0.5 g TECS_CLMB_MAX / V`` up and
        ``0.5 g TECS_SINK_MIN / V`` down, ``V`` the airspeed (at least ``AIRSPEED_MIN``)."""
        was = self.target_airspeed_mps if math.isfinite(self.target_airspeed_mps) else cruise
        goal = self.speed_target_mps
        if goal is None:
            now = cruise
        else:
            step = self.speed_accel_mps2 * dt_s
            now = min(goal, was + step) if goal >= was else max(goal, was - step)
        tas = max(v_mps, lim.airspeed_min_mps, 1.0)
        up, down = 0.5 * G_MPS2 * lim.climb_max_mps / tas, 0.5 * G_MPS2 * lim.sink_min_mps / tas
        now = min(max(now, was - down * dt_s), was + up * dt_s)
        now = min(max(now, lim.airspeed_min_mps), lim.airspeed_max_mps)
        self.target_airspeed_mps = now
        return now
