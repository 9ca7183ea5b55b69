"""Airframe dynamics as arrays: one :meth:`Airframes.step` advances every vehicle of a pool.

Pure: numpy arrays in and out, no sockets, no clocks; turbulence comes from a seeded
generator. Frames: ``north_m``/``east_m`` (NED), ``alt_m`` up, headings clockwise from north.

Each row is one vehicle. An autopilot writes its row's targets (``v_target_mps``, a turn as
``w_target_radps`` or ``bank_target_rad`` (NaN: unused), ``alt_target_m`` and
``climb_target_max_mps``); :meth:`Airframes.step` moves every active row.

Two models, one per pool:

* ``"unicycle"``, the paper's: speed and turn rate follow their targets at once or through
  first-order lags (``lag_v_s``, ``lag_omega_s``); the turn is an exact arc over a step; the
  air moves the vehicle by the wind; the altitude is constant.
* ``"fixed-wing"``: bank follows its command through the roll time constant ``roll_tau_s``
  inside ``±bank_limit_rad``; the turn rate is the coordinated turn's ``g·tan(bank)/V_air``;
  airspeed follows its target inside ``[v_min, v_max]`` at most ``accel_max_mps2`` (through
  ``lag_v_s`` when set); the climb rate follows the altitude error inside
  ``[-sink_max, climb_max]``; ground velocity is air velocity plus the wind and its gusts
  (a first-order Gauss-Markov process per axis, standard deviation ``gust_mps``, correlation
  time ``gust_tau_s``).
"""

from __future__ import annotations

import math

import numpy as np

G_MPS2 = 9.80665
MODELS = ("unicycle", "fixed-wing", "jsbsim")  # jsbsim: sim.jsbsim_model.JSBSimAirframes
ALT_TAU_S = 2.0  # altitude error -> climb-rate demand (a TECS-like height loop)
CLIMB_TAU_S = 1.0  # climb rate follows its demand
GUST_TAU_S = 2.0

_STATE = ("north_m", "east_m", "alt_m", "yaw_rad", "v_mps", "yaw_rate_radps", "bank_rad", "climb_mps")
_TARGETS = ("v_target_mps", "w_target_radps", "bank_target_rad", "alt_target_m", "climb_target_max_mps")
_LIMITS = (
    "v_min_mps",
    "v_max_mps",
    "omega_max_radps",
    "lag_v_s",
    "lag_omega_s",
    "roll_tau_s",
    "bank_limit_rad",
    "accel_max_mps2",
    "climb_max_mps",
    "sink_max_mps",
    "wind_n_mps",
    "wind_e_mps",
    "gust_mps",
)
_LIMIT_DEFAULTS = {
    "v_min_mps": 8.0,
    "v_max_mps": 15.0,
    "omega_max_radps": math.pi / 35.0,
    "roll_tau_s": 0.5,
    "bank_limit_rad": math.radians(45.0),
    "accel_max_mps2": 2.0,
    "climb_max_mps": 5.0,
    "sink_max_mps": 5.0,
}


ROW_FIELDS = (*_STATE, "vn_mps", "ve_mps", "air_n_mps", "air_e_mps")
ROW = {name: k for k, name in enumerate(ROW_FIELDS)}


def wrap_pi(a: np.ndarray) -> np.ndarray:
    return np.arctan2(np.sin(a), np.cos(a))


class Airframes:
    """``n`` airframes of one model; every state, target and limit is an array of length ``n``."""

    def __init__(self, n: int, model: str = "unicycle", seed: int = 0) -> None:
        if model not in MODELS or (model == "jsbsim" and type(self) is Airframes):
            raise ValueError(f"vehicle: expected one of {', '.join(MODELS)}, got {model!r}")
        self.n = n
        self.model = model
        for name in _STATE + ("gust_n_mps", "gust_e_mps"):
            setattr(self, name, np.zeros(n))
        for name in _TARGETS:
            setattr(self, name, np.zeros(n))
        self.w_target_radps[:] = math.nan
        self.bank_target_rad[:] = math.nan
        self.climb_target_max_mps[:] = math.inf
        for name in _LIMITS:
            setattr(self, name, np.full(n, _LIMIT_DEFAULTS.get(name, 0.0)))
        self.rng = np.random.default_rng(seed)
        self._rows: list[list[float]] | None = None

    # ------------------------------------------------------------------ reading

    def rows(self) -> list[list[float]]:
        """Every row's state as Python floats, in :data:`ROW_FIELDS` order, computed once per
        change (a vehicle's telemetry reads a dozen values: one array pass for all of them)."""
        if self._rows is None:
            wn = self.wind_n_mps + self.gust_n_mps
            we = self.wind_e_mps + self.gust_e_mps
            cols = [getattr(self, k) for k in _STATE]
            cols += [*self._ground_velocities(wn, we), wn, we]
            self._rows = np.stack(cols, axis=1).tolist()
        return self._rows

    def _ground_velocities(self, wn: np.ndarray, we: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Velocity over the ground: air velocity along the heading plus the air's."""
        v_h = np.sqrt(np.maximum(self.v_mps * self.v_mps - self.climb_mps * self.climb_mps, 0.0))
        return v_h * np.cos(self.yaw_rad) + wn, v_h * np.sin(self.yaw_rad) + we

    def changed(self, row: int | None = None) -> None:
        """Say that a state (of ``row``) or the wind was written outside :meth:`step`."""
        self._rows = None

    # ------------------------------------------------------------------ rows

    def reset(self, i: int, north_m: float, east_m: float, alt_m: float, yaw_rad: float) -> None:
        """Row ``i`` at rest at a pose; its targets hold that pose."""
        for name in _STATE:
            getattr(self, name)[i] = 0.0
        self.north_m[i], self.east_m[i], self.alt_m[i], self.yaw_rad[i] = north_m, east_m, alt_m, yaw_rad
        self.gust_n_mps[i] = self.gust_e_mps[i] = 0.0
        self.v_target_mps[i] = 0.0
        self.w_target_radps[i] = self.bank_target_rad[i] = math.nan
        self.alt_target_m[i] = alt_m
        self.climb_target_max_mps[i] = math.inf
        self._rows = None

    def wind(self, i: int) -> tuple[float, float]:
        """The air's velocity (north, east) at row ``i`` now: steady wind plus gust."""
        r = self.rows()[i]
        return r[10], r[11]

    def ground_velocity(self, i: int) -> tuple[float, float]:
        """Row ``i``'s velocity over the ground (north, east), air velocity plus wind."""
        r = self.rows()[i]
        return r[8], r[9]

    # ------------------------------------------------------------------ dynamics

    def step(self, dt_s: float, active: np.ndarray) -> None:
        """Advance the rows where ``active`` (a bool array) by ``dt_s`` seconds."""
        if not active.any():
            return
        self._rows = None
        if self.model == "unicycle":
            self._step_unicycle(dt_s, active)
        else:
            self._step_fixed_wing(dt_s, active)

    @staticmethod
    def _lag(dt_s: float, tau_s: np.ndarray) -> np.ndarray:
        """First-order lag gain over a step: 1 where the lag is off."""
        with np.errstate(divide="ignore"):
            return np.where(tau_s > 0, -np.expm1(-dt_s / np.where(tau_s > 0, tau_s, 1.0)), 1.0)

    def _step_unicycle(self, dt_s: float, a: np.ndarray) -> None:
        v, w = self.v_mps, self.yaw_rate_radps
        w_t = np.where(
            np.isfinite(self.w_target_radps),
            self.w_target_radps,
            G_MPS2 * np.tan(np.nan_to_num(self.bank_target_rad)) / np.maximum(self.v_target_mps, 0.1),
        )
        w_t = np.clip(w_t, -self.omega_max_radps, self.omega_max_radps)
        v_new = v + self._lag(dt_s, self.lag_v_s) * (self.v_target_mps - v)
        w_new = w + self._lag(dt_s, self.lag_omega_s) * (w_t - w)
        dyaw = w_new * dt_s
        small = np.abs(dyaw) < 1e-9
        with np.errstate(divide="ignore", invalid="ignore"):
            chord = np.where(small, dt_s * (1.0 - dyaw * dyaw / 24.0), 2.0 * np.sin(dyaw / 2.0) / w_new)
        mid = self.yaw_rad + dyaw / 2.0
        north = self.north_m + v_new * chord * np.cos(mid) + self.wind_n_mps * dt_s
        east = self.east_m + v_new * chord * np.sin(mid) + self.wind_e_mps * dt_s
        self.v_mps[a], self.yaw_rate_radps[a] = v_new[a], w_new[a]
        self.north_m[a], self.east_m[a] = north[a], east[a]
        self.yaw_rad[a] = wrap_pi(self.yaw_rad + dyaw)[a]
        self.bank_rad[a] = np.arctan(v_new * w_new / G_MPS2)[a]

    def _gusts(self, dt_s: float, a: np.ndarray) -> None:
        """The air: steady wind plus a first-order Gauss-Markov gust per axis."""
        g = self.gust_mps
        if np.any(g[a] > 0):
            phi = math.exp(-dt_s / GUST_TAU_S)
            kick = np.sqrt(1.0 - phi * phi) * g
            self.gust_n_mps[a] = (phi * self.gust_n_mps + kick * self.rng.standard_normal(self.n))[a]
            self.gust_e_mps[a] = (phi * self.gust_e_mps + kick * self.rng.standard_normal(self.n))[a]

    def _step_fixed_wing(self, dt_s: float, a: np.ndarray) -> None:
        v = self.v_mps
        # airspeed: toward its target inside the envelope, at most the acceleration limit
        v_t = np.clip(self.v_target_mps, self.v_min_mps, self.v_max_mps)
        rate = np.where(self.lag_v_s > 0, (v_t - v) / np.where(self.lag_v_s > 0, self.lag_v_s, 1.0), math.inf)
        dv_max = self.accel_max_mps2 * dt_s
        dv = np.clip(np.where(np.isinf(rate), v_t - v, rate * dt_s), -dv_max, dv_max)
        dv = np.where(np.abs(dv) > np.abs(v_t - v), v_t - v, dv)
        v_new = np.maximum(v + dv, 0.1)
        # bank: the command (a bank, or the coordinated bank of a turn rate) through the roll loop
        bank_cmd = np.where(
            np.isfinite(self.bank_target_rad),
            self.bank_target_rad,
            np.arctan(v_new * np.nan_to_num(self.w_target_radps) / G_MPS2),
        )
        bank_cmd = np.clip(bank_cmd, -self.bank_limit_rad, self.bank_limit_rad)
        bank = self.bank_rad + self._lag(dt_s, self.roll_tau_s) * (bank_cmd - self.bank_rad)
        w = G_MPS2 * np.tan(bank) / v_new
        # height: the altitude error asks a climb rate inside the climb and sink limits
        up = np.minimum(self.climb_max_mps, self.climb_target_max_mps)
        down = np.minimum(self.sink_max_mps, self.climb_target_max_mps)
        demand = np.clip((self.alt_target_m - self.alt_m) / ALT_TAU_S, -down, up)
        climb = self.climb_mps + self._lag(dt_s, np.full(self.n, CLIMB_TAU_S)) * (demand - self.climb_mps)
        climb = np.clip(climb, -0.9 * v_new, 0.9 * v_new)
        self._gusts(dt_s, a)
        # position: the air path at the mid-step heading, plus the air's motion
        dyaw = w * dt_s
        mid = self.yaw_rad + dyaw / 2.0
        v_h = np.sqrt(np.maximum(v_new * v_new - climb * climb, 0.0))
        north = self.north_m + (v_h * np.cos(mid) + self.wind_n_mps + self.gust_n_mps) * dt_s
        east = self.east_m + (v_h * np.sin(mid) + self.wind_e_mps + self.gust_e_mps) * dt_s
        self.v_mps[a], self.bank_rad[a], self.yaw_rate_radps[a] = v_new[a], bank[a], w[a]
        self.climb_mps[a] = climb[a]
        self.alt_m[a] = (self.alt_m + climb * dt_s)[a]
        self.north_m[a], self.east_m[a] = north[a], east[a]
        self.yaw_rad[a] = wrap_pi(self.yaw_rad + dyaw)[a]
