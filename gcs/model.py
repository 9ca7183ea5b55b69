"""Ideal-kinematics runs: every agent an exact unicycle (paper eq. 1), no sockets, no clocks.

Fast reproduction of the paper's scenarios; deterministic for a seed. Live runs (over
MAVLink) record the same :class:`Trajectory` so the same report applies to both.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from gcs.config import InitialConfig, ScenarioConfig
from gcs.formation.gains import GainDesign
from gcs.mission import DONE, Mission
from gcs.phases import PHASES
from gcs.planning.dubins import Path
from gcs.planning.rendezvous import SEPARATION_MARGIN, TURN_HEADROOM
from gcs.planning.separation import escape_clearance


def unicycle_step(
    positions_m: NDArray[np.float64],
    psi_rad: NDArray[np.float64],
    v_mps: NDArray[np.float64],
    omega_radps: NDArray[np.float64],
    dt_s: float,
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Exact unicycle integration (eq. 1) over ``dt_s`` with constant ``v``, ``omega``.

    ``x += v * chord * cos(psi + omega dt / 2)``, ``chord = 2 sin(omega dt / 2) / omega``
    (-> ``dt`` as ``omega -> 0``, series below 1e-9 rad per step).
    """
    dpsi = omega_radps * dt_s
    small = np.abs(dpsi) < 1e-9
    safe_w = np.where(small, 1.0, omega_radps)
    chord = np.where(small, dt_s * (1.0 - dpsi**2 / 24.0), 2.0 * np.sin(dpsi / 2.0) / safe_w)
    mid = psi_rad + dpsi / 2.0
    step = np.stack([v_mps * chord * np.cos(mid), v_mps * chord * np.sin(mid)], axis=1)
    return positions_m + step, psi_rad + dpsi


def _spaced_poses(
    rng: np.random.Generator,
    n: int,
    half_width_m: float,
    spacing_m: float,
    heading_range_rad: tuple[float, float],
    r_m: float,
    need_m: float,
) -> NDArray[np.float64]:
    """``n`` poses uniform in the square ``+-half_width_m`` with headings uniform in
    ``heading_range_rad``, each at least ``spacing_m`` from the others and none on a course the
    others cannot turn away from (:func:`~gcs.planning.separation.escape_clearance` of at least
    ``need_m``); sequential rejection, a clear error if the box cannot hold them."""
    from gcs.errors import ConfigError

    out = np.empty((n, 3))
    k = tries = 0
    while k < n:
        tries += 1
        if tries > 2000 * n:
            raise ConfigError(
                f"initial.min_spacing_m: expected {n} starts {spacing_m:g} m apart (and clear to turn away) "
                f"to fit a +-{half_width_m:g} m box, got only {k} after {tries - 1} draws"
            )
        c = np.array([*rng.uniform(-half_width_m, half_width_m, 2), rng.uniform(*heading_range_rad)])
        if k > 0:
            d = np.hypot(*(out[:k, :2] - c[:2]).T)
            if d.min() < spacing_m:
                continue
            near = d < 4.0 * r_m + need_m  # farther apart, both loitering never meet
            if near.any() and escape_clearance(out[:k][near], c, r_m).min() < need_m:
                continue
        out[k] = c
        k += 1
    return out


def initial_states(
    cfg: ScenarioConfig, initial: InitialConfig | None = None, seed: int | None = None
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Start positions (n, 2) and headings (n,): a chaotic box or the nominal shape plus noise."""
    ini = initial or cfg.initial
    rng = np.random.default_rng(ini.seed if seed is None else seed)
    n = cfg.formation.n
    centre = np.asarray(ini.centre_m)
    spacing = 2.0 * cfg.report.safety_distance_m if ini.min_spacing_m is None else ini.min_spacing_m
    psi0 = cfg.path.start[2] if cfg.path is not None else cfg.heading_rad
    spread = math.radians(ini.heading_spread_deg)
    if ini.mode == "chaotic" and spacing > 0.0:
        law = cfg.law
        r_m = law.v_max_mps / (TURN_HEADROOM * law.omega_max_radps)
        need_m = cfg.report.safety_distance_m * (1.0 + SEPARATION_MARGIN)
        poses = _spaced_poses(rng, n, ini.spread_m, spacing, (psi0 - spread, psi0 + spread), r_m, need_m)
        return centre + poses[:, :2], poses[:, 2]
    if ini.mode == "chaotic":
        q = centre + rng.uniform(-ini.spread_m, ini.spread_m, (n, 2))
    else:
        nominal = cfg.formation.positions_m - cfg.formation.positions_m.mean(axis=0)
        q = centre + nominal + rng.uniform(-ini.spread_m, ini.spread_m, (n, 2))
    psi = psi0 + rng.uniform(-spread, spread, n)
    return q, psi


@dataclass
class Trajectory:
    """Recorded states and commands; phases as indices into :data:`gcs.phases.PHASES`."""

    t_s: list[float] = field(default_factory=list)
    q_m: list[NDArray[np.float64]] = field(default_factory=list)
    psi_rad: list[NDArray[np.float64]] = field(default_factory=list)
    v_mps: list[NDArray[np.float64]] = field(default_factory=list)
    omega_radps: list[NDArray[np.float64]] = field(default_factory=list)
    phase: list[int] = field(default_factory=list)
    ref: list[NDArray[np.float64]] = field(default_factory=list)  # (x, y, psi) or NaN

    def append(
        self,
        t: float,
        q: NDArray[np.float64],
        psi: NDArray[np.float64],
        v: NDArray[np.float64],
        w: NDArray[np.float64],
        phase: str,
        ref: NDArray[np.float64] | None,
    ) -> None:
        self.t_s.append(t)
        self.q_m.append(q.copy())
        self.psi_rad.append(psi.copy())
        self.v_mps.append(v.copy())
        self.omega_radps.append(w.copy())
        self.phase.append(PHASES.index(phase))
        self.ref.append(np.full(3, np.nan) if ref is None else ref.copy())

    def arrays(self) -> dict[str, NDArray[np.float64]]:
        """Stacked arrays: t (T,), q (T, n, 2), psi/v/omega (T, n), phase (T,), ref (T, 3)."""
        return {
            "t_s": np.asarray(self.t_s),
            "q_m": np.stack(self.q_m),
            "psi_rad": np.stack(self.psi_rad),
            "v_mps": np.stack(self.v_mps),
            "omega_radps": np.stack(self.omega_radps),
            "phase": np.asarray(self.phase),
            "ref": np.stack(self.ref),
        }


@dataclass(frozen=True, eq=False)
class RunResult:
    """What a run produced: the trajectory, the mission's events and the flown path."""

    cfg: ScenarioConfig
    design: GainDesign
    data: dict[str, NDArray[np.float64]]
    assembly_time_s: float | None
    path: Path | None
    offsets_m: NDArray[np.float64] | None
    plan_method: str | None
    plan_time_s: float | None
    anchor_offset_m: float | None
    completed: bool  # done, and arrived in formation (gcs.mission.Mission.arrived_in_shape)
    seed: int
    arrival_error_m: float | None = None  # the largest vehicle's distance from its slot on arrival


RENDEZVOUS_FIELDS = ("start_s", "planned_t_s", "planned_closest_m", "stage_stretch", "plan_time_s")


def mission_arrays(mission: Mission) -> dict[str, NDArray[np.float64]]:
    """What a run's arrays need from the mission besides the trajectory: each vehicle's slot
    (the nominal position it flies; the identity unless a rendezvous assigned them) and, after
    a rendezvous, each vehicle's planned leg sampled along its length (``legs_m``, (n, 64, 2))."""
    out = {"slot_of": mission.role_of.astype(float)}
    plan = mission.rendezvous
    if plan is not None:
        u = np.linspace(0.0, 1.0, 64)
        out["legs_m"] = np.stack([vp.path.pose_at(u * vp.path.length_m)[:, :2] for vp in plan.vehicles])
        t_plan = mission.rendezvous_plan_time_s
        out["rendezvous"] = np.array(  # RENDEZVOUS_FIELDS
            [
                mission.rendezvous_t0_s or 0.0,
                plan.t_s,
                plan.min_separation_m,
                plan.stage_stretch,
                math.nan if t_plan is None else t_plan,
            ]
        )
    return out


def slot_ordered(result: RunResult) -> RunResult:
    """The run with its per-vehicle arrays in slot order (slot ``j`` = nominal position ``j``),
    as the shape's edges, the report's agents and the paper's tables count them."""
    slot_of = result.data.get("slot_of")
    if slot_of is None:
        return result
    order = np.argsort(np.asarray(slot_of).astype(int))
    if np.array_equal(order, np.arange(len(order))):
        return result
    data = dict(result.data)
    for k in ("q_m", "psi_rad", "v_mps", "omega_radps"):
        if k in data:
            data[k] = data[k][:, order]
    if "legs_m" in data:
        data["legs_m"] = data["legs_m"][order]
    data["slot_of"] = np.arange(len(order), dtype=float)
    offsets = None if result.offsets_m is None else result.offsets_m[order]
    import dataclasses

    return dataclasses.replace(result, data=data, offsets_m=offsets)


def run(
    cfg: ScenarioConfig,
    design: GainDesign,
    seed: int | None = None,
    initial: InitialConfig | None = None,
    record_every: int = 1,
) -> RunResult:
    """Fly the scenario with ideal kinematics until the mission is done or time runs out."""
    q, psi = initial_states(cfg, initial, seed)
    mission = Mission(cfg, design)
    traj = Trajectory()
    dt = cfg.dt_s
    steps = math.ceil(cfg.max_time_s / dt)
    completed = False
    for k in range(steps + 1):
        t = k * dt
        cmd = mission.step(t, q, psi)
        if k % record_every == 0 or cmd.phase == DONE:
            traj.append(t, q, psi, cmd.v_mps, cmd.omega_radps, cmd.phase, cmd.ref_pose)
        if cmd.phase == DONE:
            completed = mission.arrived_in_shape
            break
        if mission.unreachable is not None:
            break
        q, psi = unicycle_step(q, psi, cmd.v_mps, cmd.omega_radps, dt)
    ref = mission.reference
    return RunResult(
        cfg=cfg,
        design=design,
        data=traj.arrays() | mission_arrays(mission),
        assembly_time_s=mission.assembly_time_s,
        path=ref.path if ref is not None else None,
        offsets_m=mission.offsets_m,
        plan_method=mission.plan.method if mission.plan is not None else None,
        plan_time_s=mission.plan_time_s,
        anchor_offset_m=mission.anchor_offset_m,
        completed=completed,
        seed=(initial or cfg.initial).seed if seed is None else seed,
        arrival_error_m=mission.arrival_error_m,
    )
