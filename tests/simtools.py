"""Test helpers: the project's tests use the ``gcs.testing`` plugin's (a pymavlink ground
station, the ``gcs-sim`` subprocess, ports, polling); only the in-process pool, which reaches
into ``sim``'s own classes for the simulator's tests, lives here."""

from __future__ import annotations

import threading
from contextlib import contextmanager
from typing import Any

from gcs.testing import GroundStation as Gcs
from gcs.testing import arm_guided as _arm_guided
from gcs.testing import pool_process, wait_for
from sim.control import PoolControl
from sim.pool import Pool, PoolConfig, VehicleSpec

__all__ = ["Gcs", "arm_guided", "pool_process", "running_pool", "wait_for"]


@contextmanager
def running_pool(specs: list[VehicleSpec], **cfg: Any):
    """A pool serving in a background thread on ephemeral loopback ports; always torn down."""
    cfg.setdefault("base_port", 0)
    cfg.setdefault("control_port", 0)
    pool = Pool(PoolConfig(**cfg), specs)
    pool.open()
    th = threading.Thread(target=pool.serve, daemon=True)
    th.start()
    ctl = PoolControl("127.0.0.1", pool.control_port)
    try:
        yield pool, ctl
    finally:
        pool.stop()
        th.join(5)
        pool.close()
        ctl.close()


def arm_guided(gcs: Gcs, ctl: PoolControl) -> None:
    """Heartbeat, arm, GUIDED on an in-process pool; checks both ACKs."""
    _arm_guided(gcs, ctl.step)


def fly_lockstep_report(cfg: Any, out: Any) -> dict:
    """Fly scenario ``cfg`` (a path) over the pool on its clock, arm to the end, and return its
    report's metrics (no model comparison, no figures)."""
    from gcs.fleet import Fleet

    with Fleet.connect(cfg, sim=True, lockstep=True, out_dir=out) as fleet:
        fleet.arm()
        fleet.fly()
        return fleet.write_report(compare_model=False, figures_png=False)
