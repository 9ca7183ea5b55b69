"""The configuration boundary: a scenario's TOML parsed once, checked key by key (errors name
the key, what was expected and what was found) into frozen dataclasses that every other layer
takes whole. It depends on the pure core's types only, never on an adapter (``gcs.link``,
``gcs.bus``); those take their settings from here."""

from gcs.config.bus import BusConfig, RouterConfig, SecurityConfig, parse_bus
from gcs.config.estimation import FilterConfig, parse_filter
from gcs.config.links import parse_url
from gcs.config.scenario import (
    AssemblyConfig,
    GainsConfig,
    InitialConfig,
    LiveConfig,
    PathConfig,
    ReportConfig,
    ScenarioConfig,
    TrackingConfig,
    load,
    parse,
)
from gcs.config.sim import SimConfig

__all__ = [
    "AssemblyConfig",
    "BusConfig",
    "FilterConfig",
    "GainsConfig",
    "InitialConfig",
    "LiveConfig",
    "PathConfig",
    "ReportConfig",
    "RouterConfig",
    "ScenarioConfig",
    "SecurityConfig",
    "SimConfig",
    "TrackingConfig",
    "load",
    "parse",
    "parse_bus",
    "parse_filter",
    "parse_url",
]
