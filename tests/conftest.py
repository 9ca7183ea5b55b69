"""Shared fixtures: configs, designs (cached per session in a temporary folder)."""

from __future__ import annotations

import os

# pymavlink's mavutil picks its dialect from this variable when first imported: MAVLink 2
# everywhere in the tests (the project's own modules import the v2.0 dialect directly).
os.environ["MAVLINK20"] = "1"
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
CONFIGS = ROOT / "configs"


@pytest.fixture(scope="session", autouse=True)
def _isolated_cache(tmp_path_factory: pytest.TempPathFactory) -> None:
    os.environ["GCS_CACHE_DIR"] = str(tmp_path_factory.mktemp("gains-cache"))


@pytest.fixture(scope="session")
def load_cfg():
    from gcs import config

    return lambda name: config.load(CONFIGS / f"{name}.toml")


@pytest.fixture(scope="session")
def designs(load_cfg):
    from gcs.formation.gains import design

    cache: dict[tuple[str, str], object] = {}

    def get(name: str, method: str | None = None):
        cfg = load_cfg(name)
        key = (name, method or cfg.gains.method)
        if key not in cache:
            cache[key] = design(cfg.formation, key[1], cfg.gains.gain_max_per_s)
        return cfg, cache[key]

    return get


@pytest.fixture()
def one():
    """One lockstep vehicle of the pool with pymavlink as its ground station:
    ``(pool, control client, ground station)``."""
    from simtools import Gcs, running_pool

    from sim.pool import VehicleSpec
    from sim.vehicle import VehicleParams

    with running_pool([VehicleSpec(1, 0.0, 0.0, 0.0, VehicleParams(), seed=1)], lockstep=True) as (pool, ctl):
        gcs = Gcs(pool.ports[1])
        try:
            yield pool, ctl, gcs
        finally:
            gcs.close()
