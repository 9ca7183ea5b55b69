"""What the bridge knows of each vehicle: the latest telemetry of one link
(:class:`Telemetry`), all links' as arrays (:class:`FleetTelemetry`), a health row
(:class:`LinkHealth`)."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Protocol

import numpy as np
from numpy.typing import NDArray

from gcs.link.frames import ned_to_planar, yaw_rate_to_omega
from gcs.link.ids import GUIDED

if TYPE_CHECKING:
    from gcs.link.estimators import LoopDelay, VehicleClock

AIR_PAIR_S = 0.3  # an airspeed this near a position (vehicle s) is fused with it


class _Link(Protocol):
    """What :meth:`FleetTelemetry.of` reads of a link (a :class:`gcs.link.vehicle.VehicleLink`)."""

    tel: Telemetry
    vclock: VehicleClock
    loop_delay: LoopDelay
    last_heard_s: float
    down_after_s: float


@dataclass
class Telemetry:
    """The latest of each message that matters, with the local receive time (``clock`` seconds)."""

    north_m: float = math.nan
    east_m: float = math.nan
    vn_mps: float = math.nan
    ve_mps: float = math.nan
    yaw_rad: float = math.nan
    yaw_rate_radps: float = math.nan
    t_pos_s: float = -math.inf  # when the position arrived (local clock)
    t_att_s: float = -math.inf
    t_pos_meas_s: float = -math.inf  # when the vehicle measured it, on the local clock (VehicleClock)
    t_att_meas_s: float = -math.inf
    boot_ms: int = 0  # time_boot_ms of the position sample
    att_boot_ms: int = 0  # time_boot_ms of the attitude sample
    mode: int | None = None
    armed: bool = False
    mav_type: int | None = None
    autopilot: int | None = None
    t_heartbeat_s: float = -math.inf
    lat_deg: float = math.nan
    lon_deg: float = math.nan
    # the lat/lon of the planar frame's origin (LOCAL_POSITION_NED's), from a GLOBAL_POSITION_INT
    # and a LOCAL_POSITION_NED of the same time_boot_ms: where ADSB_VEHICLE traffic is placed
    origin_lat_deg: float = math.nan
    origin_lon_deg: float = math.nan
    airspeed_mps: float = math.nan  # VFR_HUD
    t_air_s: float = -math.inf  # when the airspeed arrived (local clock)
    alt_m: float = math.nan  # above home (GLOBAL_POSITION_INT relative_alt)
    wind_n_mps: float = math.nan  # the air's velocity (ardupilotmega WIND, or estimated)
    wind_e_mps: float = math.nan
    t_wind_s: float = -math.inf
    wind_est_n_mps: float = math.nan  # estimated: ground velocity minus air velocity, smoothed
    wind_est_e_mps: float = math.nan
    t_wind_est_s: float = -math.inf
    capabilities: int | None = None  # AUTOPILOT_VERSION

    @property
    def valid(self) -> bool:
        return math.isfinite(self.north_m) and math.isfinite(self.yaw_rad)


@dataclass(frozen=True)
class FleetTelemetry:
    """Every link's latest telemetry as arrays (one row a link, in the order given), read in
    one pass: what a control tick needs of hundreds of vehicles without a call a vehicle.
    Stamps are mapped as :meth:`gcs.link.vehicle.VehicleLink.stamps` maps them; NaN where a link has none."""

    north_m: NDArray[np.float64]
    east_m: NDArray[np.float64]
    yaw_rad: NDArray[np.float64]
    vn_mps: NDArray[np.float64]
    ve_mps: NDArray[np.float64]
    yaw_rate_radps: NDArray[np.float64]
    t_pos_s: NDArray[np.float64]  # when the position arrived (local clock)
    t_pos_meas_s: NDArray[np.float64]  # when the vehicle measured it (the clock mapping as it is now)
    t_att_meas_s: NDArray[np.float64]
    last_heard_s: NDArray[np.float64]
    down_after_s: NDArray[np.float64]
    offset_s: NDArray[np.float64]  # the clock mapping's offset (NaN: none yet)
    clock_speedup: NDArray[np.float64]
    loop_least_s: NDArray[np.float64]  # the least TIMESYNC answer kept (NaN: none)
    armed: NDArray[np.bool_]
    guided: NDArray[np.bool_]
    pos_boot_s: NDArray[np.float64]  # the position sample's time_boot_ms, in seconds (NaN: none)
    att_boot_s: NDArray[np.float64]
    airspeed_mps: NDArray[np.float64]  # VFR_HUD (NaN: none)
    t_air_s: NDArray[np.float64]  # when it arrived (local clock)

    @classmethod
    def of(cls, links: Sequence[_Link]) -> FleetTelemetry:
        rows = [
            (
                t.north_m, t.east_m, t.yaw_rad, t.vn_mps, t.ve_mps, t.yaw_rate_radps, t.t_pos_s,
                t.t_pos_meas_s, t.t_att_meas_s, t.boot_ms, t.att_boot_ms, lk.last_heard_s,
                lk.down_after_s, math.nan if c.offset_s is None else c.offset_s, c.speedup,
                lk.loop_delay.least_s, t.armed, t.mode == GUIDED, t.airspeed_mps, t.t_air_s,
            )
            for lk in links
            for t, c in ((lk.tel, lk.vclock),)
        ]  # fmt: skip
        (north, east, yaw, vn, ve, yaw_rate, t_pos, pos_raw, att_raw, boot_ms, att_boot_ms, heard, down,
         off, sp, least, armed, guided, air, t_air) = np.array(rows, float).reshape(-1, 20).T  # fmt: skip
        mapped = np.isfinite(off) & np.isfinite(pos_raw)
        with np.errstate(invalid="ignore"):
            pos = np.where(mapped, off + (boot_ms / 1e3) / sp, pos_raw)
            att = np.where(mapped & np.isfinite(att_raw), off + (att_boot_ms / 1e3) / sp, att_raw)
        heard_pos = np.isfinite(pos_raw)
        return cls(
            north, east, yaw, vn, ve, yaw_rate, t_pos, pos, att, heard, down, off, sp, least,
            armed != 0.0, guided != 0.0, np.where(heard_pos, boot_ms / 1e3, np.nan),
            np.where(np.isfinite(att_raw), att_boot_ms / 1e3, np.nan), air, t_air,
        )  # fmt: skip

    def planar(self, speedup: float) -> tuple[NDArray[np.float64], ...]:
        """Each row's sample in the planar frame, as the state filter takes it: ``(x, y, vx,
        vy, heading, omega)``, the heading carried to the position's stamp by the yaw rate
        (``speedup``: vehicle seconds per local second; at most 1 s), omega 0 where none came."""
        x, y, psi_att = ned_to_planar(self.north_m, self.east_m, self.yaw_rad)
        vx, vy, _ = ned_to_planar(self.vn_mps, self.ve_mps, 0.0)
        omega = np.nan_to_num(yaw_rate_to_omega(self.yaw_rate_radps))
        skew = (self.t_pos_meas_s - self.t_att_meas_s) * speedup
        skew = np.clip(np.nan_to_num(skew, posinf=0.0, neginf=0.0), -1.0, 1.0)
        return x, y, vx, vy, psi_att + omega * skew, omega

    def airspeed_at_position(self, speedup: float) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Each row's airspeed where it arrived within ``AIR_PAIR_S`` vehicle seconds of the
        position (NaN elsewhere: too old or too new to be of that sample), and its arrival time,
        the stamp that lets the filter fuse each ``VFR_HUD`` once."""
        with np.errstate(invalid="ignore"):
            near = np.abs(self.t_air_s - self.t_pos_s) * speedup <= AIR_PAIR_S
        return np.where(near & np.isfinite(self.airspeed_mps), self.airspeed_mps, np.nan), self.t_air_s

    @property
    def valid(self) -> NDArray[np.bool_]:
        """A position and an attitude heard (as :attr:`Telemetry.valid`)."""
        return np.isfinite(self.north_m) & np.isfinite(self.yaw_rad)

    def up(self, now: float) -> NDArray[np.bool_]:
        """Heard within each link's ``down_after_s`` (as :meth:`gcs.link.vehicle.VehicleLink.is_up`)."""
        return now - self.last_heard_s <= self.down_after_s


@dataclass(frozen=True)
class LinkHealth:
    sysid: int
    up: bool
    last_heard_age_s: float
    telemetry_hz: float
    loss: float
    command_age_s: float
    mode: str
    armed: bool
