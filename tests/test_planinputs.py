"""The distributed supervisor's plan inputs: the rendezvous waits for every agent's wind."""

from __future__ import annotations

import tomllib
from pathlib import Path

import numpy as np

from gcs import config, model
from gcs.distributed.planinputs import PLAN_INPUTS_WAIT_REAL_S, PlanInputs
from gcs.formation.gains import design
from gcs.mission import RENDEZVOUS, Mission

BASE = Path(__file__).resolve().parent.parent / "configs" / "sweeps" / "lattice-chaotic.toml"


def _fleet() -> tuple[Mission, np.ndarray, np.ndarray, np.ndarray, PlanInputs]:
    """A live mission about to plan its rendezvous, its vehicles' states (all active) and an
    empty record of the agents' reports."""
    m = _mission()
    q, psi = model.initial_states(m.cfg)
    return m, q, psi, np.ones(len(q), dtype=bool), PlanInputs(len(q))


def _mission() -> Mission:
    doc = tomllib.loads(BASE.read_text())
    doc["initial"]["seed"] = 3
    cfg = config.parse(doc, "t")
    m = Mission(cfg, design(cfg.formation, "closed-form", 1.0))
    m.plan_lead_s = 2.0  # live: the plan is requested, made off the loop
    return m


def _report(wind_ne: tuple[float, float] | None, measured: bool = True, ready: bool = True) -> dict:
    wind = None
    if wind_ne is not None:
        wind = {"n_mps": wind_ne[0], "e_mps": wind_ne[1], "measured": measured}
        wind |= {"envelope_mps": [9.0, 22.0], "banks": True}
    return {"plan_ready": ready, "wind": wind, "filter": None}


def test_the_plan_waits_for_every_agents_wind_then_times_the_legs_for_it() -> None:
    m, q, psi, active, inputs = _fleet()
    n = len(q)
    assert m.phase == RENDEZVOUS

    # nobody has reported: every vehicle is held, the plan is not requested
    assert inputs.apply(m, active, 100.0) is None
    assert m.plan_hold == list(range(1, n + 1))
    m.step(0.0, q, psi, active)
    assert m.pending_rendezvous is None and m.rendezvous_waiting_for == list(range(1, n + 1))

    # all but the last report a measured 2 m/s wind; the last reports a wind not yet measured
    for k in range(1, n):
        inputs.take(k, _report((-2.0, 0.0)))
    inputs.take(n, _report((0.0, 0.0), measured=False, ready=False))
    inputs.apply(m, active, 101.0)
    assert m.plan_hold == [n]
    m.step(0.05, q, psi, active)
    assert m.pending_rendezvous is None

    # the last one measures 3 m/s: the plan goes, timed for the strongest wind
    inputs.take(n, _report((0.0, 3.0)))
    inputs.apply(m, active, 102.0)
    assert m.plan_hold == [] and m.wind_mps == 3.0
    m.step(0.1, q, psi, active)
    assert m.pending_rendezvous is not None and m.rendezvous_waiting_for == []


def test_an_agent_that_never_says_is_waited_for_a_bounded_time_and_named() -> None:
    m, q, _, active, inputs = _fleet()
    n = len(q)
    for k in range(2, n + 1):  # unicycles: no wind to report, ready at once
        inputs.take(k, _report(None))
    assert inputs.apply(m, active, 10.0) is None and m.plan_hold == [1]
    assert inputs.apply(m, active, 10.0 + PLAN_INPUTS_WAIT_REAL_S) is None and m.plan_hold == [1]
    said = inputs.apply(m, active, 10.1 + PLAN_INPUTS_WAIT_REAL_S)
    assert m.plan_hold == [] and said is not None and "agents [1]" in said
    assert inputs.apply(m, active, 20.0 + PLAN_INPUTS_WAIT_REAL_S) is None  # said once
    assert m.wind_mps == 0.0  # still air: nobody measured a wind
    # an inactive vehicle is not waited for by this hold (the mission waits for its state)
    inputs2 = PlanInputs(n)
    m2 = _mission()
    inputs2.apply(m2, np.zeros(n, dtype=bool), 0.0)
    assert m2.plan_hold == []


def test_a_report_that_is_not_numbers_is_dropped() -> None:
    inputs = PlanInputs(3)
    inputs.take(1, _report((float("nan"), 1.0)))
    inputs.take(
        2, {"plan_ready": "yes", "wind": {"n_mps": "2", "e_mps": 0.0}, "filter": {"pos_sigma_m": "x"}}
    )
    inputs.take(9, _report((1.0, 1.0)))  # no such agent
    assert inputs.winds == {}
    assert inputs.ready.tolist() == [True, False, False]  # only a literal true counts
    assert np.isnan(inputs.pos_sigma_m).all()
