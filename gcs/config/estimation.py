"""The scenario's ``[filter]`` table: the state filter between the links and the law (kind and
noise settings, checked key by key) and how many of its standard deviations the phase criteria
allow for. Angles in degrees in the file, radians in :class:`gcs.statefilter.FilterNoise`."""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

from gcs.errors import ConfigError
from gcs.statefilter import FilterNoise

KINDS = ("ctrv", "none")
# file key -> (FilterNoise field, degrees in the file, upper bound in the file's unit)
_NOISE: dict[str, tuple[str, bool, float]] = {
    "pos_sigma_m": ("pos_m", False, 100.0),
    "vel_sigma_mps": ("vel_mps", False, 20.0),
    "yaw_sigma_deg": ("yaw_rad", True, 45.0),
    "yaw_rate_sigma_degps": ("yaw_rate_radps", True, 45.0),
    "accel_sigma_mps2": ("accel_mps2", False, 50.0),
    "turn_accel_sigma_degps2": ("turn_accel_radps2", True, 90.0),
    "airspeed_sigma_mps": ("airspeed_mps", False, 20.0),
    "wind_drift_sigma_mps": ("wind_mps", False, 5.0),
}


@dataclass(frozen=True)
class FilterConfig:
    """``[filter]``: ``ctrv`` (the default) fuses each vehicle's telemetry in
    :class:`gcs.statefilter.CtrvFilter`; ``none`` hands the law the latest sample as it came
    (the paper's exact states). ``sigmas``: the phase criteria's tolerances are at least this
    many standard deviations of the estimates they judge. ``agents``: distributed agents filter
    their own vehicles too (off by default: on noise-free telemetry it widened the distributed
    Example 1's waypoint error from 1.69-1.74 m to 1.62-3.06 m, docs/results.md)."""

    kind: str = "ctrv"
    noise: FilterNoise = field(default_factory=FilterNoise)
    sigmas: float = 3.0
    agents: bool = False


def parse_filter(data: Mapping[str, Any], number: Callable[..., float]) -> FilterConfig:
    """``[filter]`` from its table; ``number(name, default, lo=, hi=)`` is the scenario reader's."""
    kind = data.get("kind", "ctrv")
    if kind not in KINDS:
        raise ConfigError(f"filter.kind: expected one of {', '.join(map(repr, KINDS))}, got {kind!r}")
    kw: dict[str, float] = {}
    for key, (name, degrees, hi) in _NOISE.items():
        if key in data:
            x = number(key, lo=0.0, lo_open=True, hi=hi)
            kw[name] = math.radians(x) if degrees else x
    sigmas = number("sigmas", 3.0, lo=0.0, hi=10.0) if "sigmas" in data else 3.0
    agents = data.get("agents", False)
    if not isinstance(agents, bool):
        raise ConfigError(f"filter.agents: expected true or false, got {agents!r}")
    known = {"kind", "sigmas", "agents", *_NOISE}
    extra = sorted(set(data) - known)
    if extra:
        raise ConfigError(
            f"filter.{extra[0]}: expected one of the known keys ({', '.join(sorted(known))}), "
            "got an unknown key"
        )
    return FilterConfig(kind, FilterNoise(**kw), sigmas, agents)
