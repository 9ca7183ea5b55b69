"""The vehicles that stopped flying the formation, as traffic the others keep clear of (pure).

A vehicle drops out of the formation when its link goes down, its autopilot goes to a
failsafe or another mode, or its distributed agent dies. Its last measured state is carried
on as its autopilot flies without commands (``[live] lost_model``): ArduPlane keeps its last
guided course (straight on); a velocity autopilot holds its heading for ``command_ttl_s`` plus
``failsafe_hold_s`` after its last command, then loiters at ``v_min``. Both modes use it: the
centralised supervisor for its links, each distributed agent for the agents that went quiet.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from gcs.formation.law import LawParams
from gcs.formation.safety import AGE_CAP_S, SAFETY_SIGMAS, Traffic, drift_margin_m
from gcs.profiles import lookahead_s


def lost_traffic(
    q: NDArray[np.float64],
    course_rad: NDArray[np.float64],
    v_mps: NDArray[np.float64],
    omega_radps: NDArray[np.float64],
    margin_m: NDArray[np.float64],
    command_s: NDArray[np.float64],
    hold_s: NDArray[np.float64],
    law: LawParams,
    hold_mps: float | NDArray[np.float64] | None = None,
    loiter_radius_m: float = 0.0,
    wind_xy_mps: NDArray[np.float64] | None = None,
    ids: tuple[str, ...] = (),
) -> Traffic:
    """Vehicles that stopped hearing the ground station, from their last measured states: each
    flies its last command (its measured speed and turn rate) for ``command_s`` (m,), then
    holds its heading at ``hold_mps`` (None: the law's ``c``; or one each) until ``hold_s`` (m,; inf: for
    good, as ArduPlane keeps its last guided course), then loiters clockwise at ``v_min`` on
    ``loiter_radius_m`` (0: the tightest circle, ``v_min / omega_max``); after its last
    command it flies through the air, drifting with the wind."""
    m = len(q)
    r = loiter_radius_m if loiter_radius_m > 0.0 else law.v_min_mps / law.omega_max_radps
    rate = min(law.v_min_mps / r, law.omega_max_radps)
    cruise = np.broadcast_to(np.asarray(law.c_mps if hold_mps is None else hold_mps, dtype=float), (m,))
    cmd = np.asarray(command_s, dtype=float)
    hold = np.maximum(np.asarray(hold_s, dtype=float), cmd)
    return Traffic(
        np.asarray(q, dtype=float).reshape(-1, 2),
        np.asarray(course_rad, dtype=float),
        np.column_stack([np.asarray(v_mps, dtype=float), cruise, np.full(m, law.v_min_mps)]),
        np.column_stack([np.asarray(omega_radps, dtype=float), np.zeros(m), np.full(m, -rate)]),
        np.asarray(margin_m, dtype=float),
        ids,
        np.column_stack([cmd, hold, np.full(m, np.inf)]),  # clockwise: negative in the planar frame
        wind_xy_mps,
    )


def flies_straight(lost_model: str, profile: str) -> bool:
    """Whether a vehicle flown with command ``profile`` flies straight on without commands
    (``[live] lost_model``; ``auto``: the ArduPlane profiles keep their last guided course)."""
    return lost_model == "straight" or (lost_model == "auto" and profile != "velocity")


def lost_vehicles(
    law: LawParams,
    straight: bool,
    command_ttl_s: float,
    failsafe_hold_s: float,
    loiter_radius_m: float,
    q_m: NDArray[np.float64],
    course_rad: NDArray[np.float64],
    v_mps: NDArray[np.float64],
    omega_radps: NDArray[np.float64],
    age_s: NDArray[np.float64],
    since_command_s: NDArray[np.float64],
    ids: tuple[str, ...],
    wind_xy_mps: NDArray[np.float64] | None = None,
    pos_sigma_m: NDArray[np.float64] | None = None,
    hold_mps: float | None = None,
) -> Traffic:
    """Traffic for vehicles last measured at ``q_m`` (m, 2), ``course_rad``, ``v_mps``,
    ``omega_radps`` (m,) ``age_s`` ago (vehicle s), each ``since_command_s`` after its last
    command, carried to now as its autopilot flies on without commands: its last command until
    ``command_ttl_s`` after it, then straight on (``straight``: at its speed, for good; else at
    ``hold_mps``, its autopilot's cruise (None: ``c``), for ``failsafe_hold_s``, then a loiter
    on ``loiter_radius_m``); ``wind_xy_mps`` (m, 2, planar)
    the wind it drifts with, ``pos_sigma_m`` (m,) a filter's sigmas (3 of them count as
    margin, with :func:`drift_margin_m` of the age)."""
    age = np.clip(np.nan_to_num(np.asarray(age_s, dtype=float), nan=AGE_CAP_S), 0.0, None)
    margin = drift_margin_m(age)
    if pos_sigma_m is not None:
        margin = margin + SAFETY_SIGMAS * np.nan_to_num(np.asarray(pos_sigma_m, dtype=float))
    # from each one's last measured state: its last command's end, then its hold's (vehicle s).
    # ArduPlane keeps its last guided course and airspeed: it turns on for the course target's
    # look-ahead (lookahead_s), then flies that course at its speed for good
    v = np.asarray(v_mps, dtype=float)
    acts_s = lookahead_s(v) if straight else command_ttl_s
    command = np.maximum(age - np.asarray(since_command_s, dtype=float) + acts_s, 0.0)
    hold = np.full(len(age), np.inf) if straight else command + failsafe_hold_s
    tr = lost_traffic(
        q_m,
        course_rad,
        v,
        omega_radps,
        margin,
        command,
        hold,
        law,
        v if straight else hold_mps,
        loiter_radius_m,
        wind_xy_mps,
        ids,
    )
    return tr.advanced(age)
