"""The scenario's ``[sim]`` table: the conditions a simulated fleet flies in (airframe model,
autopilot interface, wind and turbulence, sensor noise, lags and airframe limits), checked key
by key here and handed whole to the pool launcher, in every mode. Real vehicles ignore it."""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, fields
from typing import Any

from gcs.errors import ConfigError

VEHICLES = ("unicycle", "fixed-wing", "jsbsim")
AUTOPILOTS = ("velocity", "arduplane")


@dataclass(frozen=True)
class SimConfig:
    """``[sim]``; ``None`` leaves the pool's own default."""

    vehicle: str = "unicycle"  # unicycle: the paper's model (its results reproduce)
    autopilot: str = "velocity"  # velocity: SET_POSITION_TARGET body velocity + yaw rate
    wind_n_mps: float = 0.0  # the air's velocity (towards north, east)
    wind_e_mps: float = 0.0
    gust_mps: float = 0.0  # fixed wing: turbulence standard deviation per axis
    pos_noise_m: float = 0.0  # telemetry position noise (standard deviation)
    yaw_noise_rad: float = 0.0
    lag_v_s: float | None = None  # speed lag (unicycle) or speed-loop time constant (fixed wing)
    lag_omega_s: float | None = None  # unicycle: turn-rate lag
    roll_tau_s: float | None = None  # fixed wing: roll time constant
    roll_limit_deg: float | None = None
    accel_max_mps2: float | None = None
    climb_max_mps: float | None = None
    sink_max_mps: float | None = None
    guided_timeout_s: float | None = None
    cruise_mps: float | None = None
    loiter_radius_m: float | None = None
    fs_hold_s: float | None = None
    gcs_timeout_s: float | None = None
    altitude_m: float | None = None
    seed: int | None = None  # turbulence
    aircraft: str | None = None  # jsbsim: an aircraft the jsbsim package ships, or a folder
    fdm_hz: float | None = None  # jsbsim: the flight model's rate

    def table(self) -> dict[str, Any]:
        """The keys the pool reads (``gcs-sim --config``'s ``[sim]``), unset ones left out."""
        return {f.name: getattr(self, f.name) for f in fields(self) if getattr(self, f.name) is not None}

    def said(self) -> str:
        """One line for the start of a run."""
        wind = math.hypot(self.wind_n_mps, self.wind_e_mps)
        kind = f"jsbsim {self.aircraft or 'J3Cub'}" if self.vehicle == "jsbsim" else self.vehicle
        text = f"{kind} vehicles, {self.autopilot} autopilot"
        if wind > 0:
            frm = math.degrees(math.atan2(-self.wind_e_mps, -self.wind_n_mps)) % 360
            text += f", wind {wind:g} m/s from {frm:.0f} deg"
        if self.gust_mps:
            text += f", gusts {self.gust_mps:g} m/s"
        if self.pos_noise_m or self.yaw_noise_rad:
            text += f", noise {self.pos_noise_m:g} m / {math.degrees(self.yaw_noise_rad):g} deg"
        return text


# key -> (low, high): each optional number's range (what the pool also enforces)
_RANGES: dict[str, tuple[float, float]] = {
    "gust_mps": (0.0, 20.0),
    "pos_noise_m": (0.0, 100.0),
    "yaw_noise_rad": (0.0, 1.0),
    "lag_v_s": (0.0, 100.0),
    "lag_omega_s": (0.0, 100.0),
    "roll_tau_s": (0.05, 10.0),
    "roll_limit_deg": (5.0, 89.0),
    "accel_max_mps2": (0.1, 50.0),
    "climb_max_mps": (0.1, 50.0),
    "sink_max_mps": (0.1, 50.0),
    "guided_timeout_s": (0.0, 10.0),
    "cruise_mps": (0.0, 100.0),
    "loiter_radius_m": (0.0, 10000.0),
    "fs_hold_s": (0.0, 3600.0),
    "gcs_timeout_s": (0.5, 3600.0),
    "altitude_m": (1.0, 10000.0),
    "fdm_hz": (10.0, 1000.0),
}


def parse_sim(
    data: Mapping[str, Any],
    number: Callable[..., float],
    v_min_mps: float,
    v_max_mps: float,
) -> SimConfig:
    """``[sim]`` from its table; ``number(name, default, lo=, hi=)`` is the scenario reader's
    (it names the key, the expectation and the value in its errors)."""
    kw: dict[str, Any] = {}
    for key, choices in (("vehicle", VEHICLES), ("autopilot", AUTOPILOTS)):
        if key in data:
            v = data[key]
            if v not in choices:
                raise ConfigError(f"sim.{key}: expected one of {', '.join(map(repr, choices))}, got {v!r}")
            kw[key] = v
    has_ne = "wind_n_mps" in data or "wind_e_mps" in data
    has_from = "wind_speed_mps" in data or "wind_from_deg" in data
    if has_ne and has_from:
        raise ConfigError(
            "sim.wind_speed_mps: expected the wind either as wind_n_mps/wind_e_mps or as "
            "wind_speed_mps/wind_from_deg, got both"
        )
    if has_from:
        speed = number("wind_speed_mps", lo=0.0, hi=50.0)
        frm = math.radians(number("wind_from_deg", 0.0, lo=0.0, hi=360.0))
        kw["wind_n_mps"], kw["wind_e_mps"] = -speed * math.cos(frm), -speed * math.sin(frm)
    else:
        kw["wind_n_mps"] = number("wind_n_mps", 0.0, lo=-50.0, hi=50.0)
        kw["wind_e_mps"] = number("wind_e_mps", 0.0, lo=-50.0, hi=50.0)
    for key, (lo, hi) in _RANGES.items():
        if key in data:
            kw[key] = number(key, lo=lo, hi=hi)
    kw.setdefault("gust_mps", 0.0)
    kw.setdefault("pos_noise_m", 0.0)
    kw.setdefault("yaw_noise_rad", 0.0)
    if "cruise_mps" in kw and not v_min_mps <= kw["cruise_mps"] <= v_max_mps:
        raise ConfigError(
            f"sim.cruise_mps: expected a speed within limits [{v_min_mps:g}, {v_max_mps:g}] m/s, "
            f"got {kw['cruise_mps']:g}"
        )
    if "aircraft" in data:
        a = data["aircraft"]
        if not isinstance(a, str) or not a.strip():
            raise ConfigError(
                f"sim.aircraft: expected an aircraft name (J3Cub, c172p, ...) or a folder, got {a!r}"
            )
        if kw.get("vehicle") != "jsbsim":
            raise ConfigError(
                f"sim.aircraft: expected vehicle = 'jsbsim' with an aircraft, got {a!r} without it"
            )
        kw["aircraft"] = a
    if "seed" in data:
        s = data["seed"]
        if isinstance(s, bool) or not isinstance(s, int) or s < 0:
            raise ConfigError(f"sim.seed: expected an integer >= 0, got {s!r}")
        kw["seed"] = s
    known = {f.name for f in fields(SimConfig)} | {"wind_speed_mps", "wind_from_deg"}
    extra = sorted(set(data) - known)
    if extra:
        raise ConfigError(
            f"sim.{extra[0]}: expected one of the known keys ({', '.join(sorted(known))}), got an unknown key"
        )
    return SimConfig(**kw)
