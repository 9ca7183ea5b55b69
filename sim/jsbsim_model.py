"""JSBSim airframes: one ``FGFDMExec`` per vehicle at its own rate, flown by an inner loop.

The same interface as :class:`sim.dynamics.Airframes` (the autopilot writes each row's
airspeed, bank or turn-rate, and altitude targets; :meth:`JSBSimAirframes.step` moves every
active row; the rows are read back into the same arrays), so every autopilot flies it.

The inner loop, run at the flight model's rate (``fdm_hz``, default 120 Hz):

* roll: a roll-rate demand ``(bank_cmd - phi) / roll_tau_s`` (clipped to ``ROLL_RATE_MAX``),
  aileron ``K_P_AIL · (p_cmd - p)``; the bank command is the target bank, or the coordinated
  bank ``atan(V·omega/g)`` of a turn-rate target, inside the bank limit;
* pitch: the altitude error asks a climb rate inside the climb and sink limits (and the
  target's rate limit); pitch demand ``theta_trim + asin(climb/V)`` plus a PI on the climb
  error; elevator ``-(K_THETA · (theta_cmd - theta) - K_Q · q)`` (JSBSim's positive elevator is
  nose down);
* yaw: rudder ``K_BETA · beta`` keeps the turn coordinated;
* throttle: a PI on the airspeed error around the trimmed throttle.

Each row starts trimmed (JSBSim's ``simulation/do_simple_trim``) in still air at its pose and
airspeed the first time it flies after a reset; the wind blows from its first step, so in a
crosswind it weathervanes to its crab angle in the first seconds. The wind
(``atmosphere/wind-*-fps``) is the row's steady wind plus the gusts of
:class:`~sim.dynamics.Airframes`. Positions are local north/east of the pool's home through the
WGS-84 radii of curvature at home, so they agree with JSBSim's own ground velocity, which the
rows report.
"""

from __future__ import annotations

import math
import os
from pathlib import Path

import numpy as np

from sim.dynamics import G_MPS2, Airframes

FT = 0.3048
KT = 0.514444
WGS84_A_M = 6378137.0
WGS84_E2 = 6.69437999014e-3

# inner-loop gains, tuned once on the J3Cub (docs/sim.md): per unit of normalised surface
K_P_AIL = 5.0  # aileron per rad/s of roll-rate error
K_ROLL_I = 0.5  # roll-rate demand per rad s of integrated bank error
ROLL_RATE_MAX = 1.5  # rad/s
K_THETA = 2.0  # elevator per rad of pitch error
K_Q = 0.6  # elevator per rad/s of pitch rate
K_CLIMB_P = 0.04  # rad of pitch per m/s of climb error
K_CLIMB_I = 0.02  # rad of pitch per m of integrated climb error
K_BETA = -3.0  # rudder per rad of sideslip (JSBSim's positive rudder yaws left)
K_THR_P = 0.15  # throttle per m/s of airspeed error
K_THR_I = 0.01  # throttle per m of integrated airspeed error
PITCH_LIMIT_RAD = math.radians(20.0)
K_TRADE = 2.0  # m/s of climb demand per m/s of airspeed excess (a deficit dives)
ALT_BAND_M = 10.0  # the altitude the energy trade may spend or store


def aircraft_names(root: str | None = None) -> list[str]:
    """The aircraft the ``jsbsim`` package ships (folders of its ``aircraft`` directory)."""
    import jsbsim

    base = Path(root or jsbsim.get_default_root_dir()) / "aircraft"
    return sorted(p.name for p in base.iterdir() if (p / f"{p.name}.xml").is_file())


class JSBSimAirframes(Airframes):
    """``n`` JSBSim aircraft of one type; ``aircraft`` is a name the package ships or a
    folder holding ``NAME/NAME.xml``."""

    def __init__(
        self,
        n: int,
        aircraft: str = "J3Cub",
        seed: int = 0,
        fdm_hz: float = 120.0,
        home: tuple[float, float, float] = (-35.363261, 149.165230, 584.0),
    ) -> None:
        # JSBSim's banner would go to stdout, after the pool's ready line (JSBSIM_DEBUG=0 keeps
        # it quiet; a user's own JSBSIM_DEBUG is left as set)
        os.environ.setdefault("JSBSIM_DEBUG", "0")
        import jsbsim

        super().__init__(n, "jsbsim", seed)
        self.jsbsim = jsbsim
        folder = Path(aircraft)
        if folder.is_dir() and (folder / f"{folder.name}.xml").is_file():
            self.aircraft_path: str | None = str(folder.parent)
            self.aircraft = folder.name
        elif aircraft in aircraft_names():
            self.aircraft_path, self.aircraft = None, aircraft
        else:
            raise ValueError(
                f"aircraft: expected one of the jsbsim package's ({', '.join(aircraft_names())}) or a "
                f"folder NAME holding NAME.xml, got {aircraft!r}"
            )
        if not (math.isfinite(fdm_hz) and 10.0 <= fdm_hz <= 1000.0):
            raise ValueError(f"fdm_hz: expected a flight-model rate in [10, 1000] Hz, got {fdm_hz!r}")
        self.fdm_hz = fdm_hz
        self.home = home
        lat0 = math.radians(home[0])
        w = math.sqrt(1.0 - WGS84_E2 * math.sin(lat0) ** 2)
        self.m_per_rad_lat = WGS84_A_M * (1.0 - WGS84_E2) / w**3
        self.m_per_rad_lon = WGS84_A_M / w * math.cos(lat0)
        self.fdms: list = [None] * n
        self.fresh = np.ones(n, dtype=bool)  # to be trimmed at its pose before it flies
        self.trim_theta = np.zeros(n)
        self.trim_throttle = np.full(n, 0.5)
        self.ground_n_mps = np.zeros(n)  # JSBSim's own (a slipping aircraft's differs from the heading's)
        self.ground_e_mps = np.zeros(n)
        self.climb_i = np.zeros(n)
        self.roll_i = np.zeros(n)
        self.speed_i = np.zeros(n)
        self.trims = 0
        self.trim_failures = 0

    # ------------------------------------------------------------------ rows

    def reset(self, i: int, north_m: float, east_m: float, alt_m: float, yaw_rad: float) -> None:
        super().reset(i, north_m, east_m, alt_m, yaw_rad)
        self.fresh[i] = True

    def changed(self, row: int | None = None) -> None:
        super().changed(row)
        if row is not None:  # a pose or speed set from outside (arming): the flight starts there
            self.fresh[row] = True

    def _new_fdm(self):
        fdm = self.jsbsim.FGFDMExec(None)
        fdm.set_debug_level(0)
        if self.aircraft_path is not None:
            fdm.set_aircraft_path(self.aircraft_path)
        if not fdm.load_model(self.aircraft):
            raise ValueError(f"aircraft: JSBSim could not load {self.aircraft!r}")
        fdm.set_dt(1.0 / self.fdm_hz)
        return fdm

    def _start(self, i: int) -> None:
        """Row ``i`` trimmed in level flight at its pose and airspeed."""
        fdm = self.fdms[i] or self._new_fdm()
        self.fdms[i] = fdm
        lat0, lon0, alt0 = self.home
        fdm["ic/lat-geod-deg"] = lat0 + math.degrees(self.north_m[i] / self.m_per_rad_lat)
        fdm["ic/long-gc-deg"] = lon0 + math.degrees(self.east_m[i] / self.m_per_rad_lon)
        fdm["ic/h-sl-ft"] = (alt0 + self.alt_m[i]) / FT
        fdm["ic/psi-true-deg"] = math.degrees(self.yaw_rad[i]) % 360.0
        fdm["ic/vt-fps"] = max(float(self.v_mps[i]), float(self.v_min_mps[i])) / FT
        fdm["ic/gamma-deg"] = 0.0
        fdm["atmosphere/wind-north-fps"] = fdm["atmosphere/wind-east-fps"] = 0.0
        fdm.run_ic()  # trimmed in still air; the wind blows from the first step
        fdm["propulsion/set-running"] = -1
        fdm["fcs/mixture-cmd-norm"] = 1.0
        self.trims += 1
        try:
            fdm["simulation/do_simple_trim"] = 1
        except Exception:  # JSBSim raises when the trim does not converge: fly from the IC
            self.trim_failures += 1
        self._wind_into(fdm, i)
        self.trim_theta[i] = fdm["attitude/theta-rad"]
        self.trim_throttle[i] = fdm["fcs/throttle-cmd-norm[0]"]
        self.climb_i[i] = self.speed_i[i] = self.roll_i[i] = 0.0
        self.fresh[i] = False
        self._read(i)

    def _wind_into(self, fdm, i: int) -> None:
        fdm["atmosphere/wind-north-fps"] = (self.wind_n_mps[i] + self.gust_n_mps[i]) / FT
        fdm["atmosphere/wind-east-fps"] = (self.wind_e_mps[i] + self.gust_e_mps[i]) / FT
        fdm["atmosphere/wind-down-fps"] = 0.0

    def _read(self, i: int) -> None:
        fdm = self.fdms[i]
        lat0, lon0, alt0 = self.home
        self.north_m[i] = math.radians(fdm["position/lat-geod-deg"] - lat0) * self.m_per_rad_lat
        self.east_m[i] = math.radians(fdm["position/long-gc-deg"] - lon0) * self.m_per_rad_lon
        self.alt_m[i] = fdm["position/h-sl-ft"] * FT - alt0
        self.yaw_rad[i] = math.atan2(math.sin(fdm["attitude/psi-rad"]), math.cos(fdm["attitude/psi-rad"]))
        self.v_mps[i] = fdm["velocities/vt-fps"] * FT
        self.bank_rad[i] = fdm["attitude/phi-rad"]
        self.yaw_rate_radps[i] = fdm["velocities/psidot-rad_sec"]
        self.climb_mps[i] = fdm["velocities/h-dot-fps"] * FT
        self.ground_n_mps[i] = fdm["velocities/v-north-fps"] * FT
        self.ground_e_mps[i] = fdm["velocities/v-east-fps"] * FT

    def _ground_velocities(self, wn: np.ndarray, we: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        started = np.array(
            [f is not None and not fresh for f, fresh in zip(self.fdms, self.fresh, strict=True)]
        )
        n, e = super()._ground_velocities(wn, we)
        return np.where(started, self.ground_n_mps, n), np.where(started, self.ground_e_mps, e)

    # ------------------------------------------------------------------ dynamics

    def step(self, dt_s: float, active: np.ndarray) -> None:
        if not active.any():
            return
        self._rows = None
        self._gusts(dt_s, active)
        k = max(1, round(dt_s * self.fdm_hz))
        for i in np.flatnonzero(active):
            if self.fresh[i] or self.fdms[i] is None:
                self._start(int(i))
            fdm = self.fdms[i]
            self._wind_into(fdm, int(i))
            sub = dt_s / k
            fdm.set_dt(sub)
            for _ in range(k):
                self._inner(fdm, int(i), sub)
                fdm.run()
            self._read(int(i))

    def _inner(self, fdm, i: int, dt_s: float) -> None:
        v = max(fdm["velocities/vt-fps"] * FT, 1.0)
        phi, theta = fdm["attitude/phi-rad"], fdm["attitude/theta-rad"]
        p, q = fdm["velocities/p-rad_sec"], fdm["velocities/q-rad_sec"]
        # roll
        bank_t = self.bank_target_rad[i]
        if not math.isfinite(bank_t):
            w = self.w_target_radps[i]
            bank_t = math.atan(v * (w if math.isfinite(w) else 0.0) / G_MPS2)
        lim = self.bank_limit_rad[i]
        bank_t = min(max(bank_t, -lim), lim)
        e_phi = bank_t - phi
        self.roll_i[i] = min(max(self.roll_i[i] + e_phi * dt_s, -0.5), 0.5)
        p_cmd = e_phi / max(self.roll_tau_s[i], 0.05) + K_ROLL_I * self.roll_i[i]
        p_cmd = min(max(p_cmd, -ROLL_RATE_MAX), ROLL_RATE_MAX)
        fdm["fcs/aileron-cmd-norm"] = min(max(K_P_AIL * (p_cmd - p), -1.0), 1.0)
        # pitch, for the climb the altitude error asks
        h = fdm["position/h-sl-ft"] * FT - self.home[2]
        up = min(self.climb_max_mps[i], self.climb_target_max_mps[i])
        down = min(self.sink_max_mps[i], self.climb_target_max_mps[i])
        v_t = min(max(self.v_target_mps[i], self.v_min_mps[i]), self.v_max_mps[i])
        e_v = v_t - v
        h_err = self.alt_target_m[i] - h
        # energy trade (TECS-like): dive to gain airspeed and climb to shed it, inside a band
        # of altitude, since the engine alone changes this aircraft's speed slowly
        trade = -K_TRADE * e_v
        if (trade < 0 and h_err > ALT_BAND_M) or (trade > 0 and h_err < -ALT_BAND_M):
            trade = 0.0
        climb_t = min(max(h_err / 2.0 + trade, -down), up)
        climb = fdm["velocities/h-dot-fps"] * FT
        err = climb_t - climb
        self.climb_i[i] = min(max(self.climb_i[i] + err * dt_s, -10.0), 10.0)
        load = 1.0 / max(math.cos(phi), 0.3)  # a banked wing needs more lift: more pitch
        theta_t = (
            self.trim_theta[i] * load
            + math.asin(min(max(climb_t / v, -0.5), 0.5))
            + K_CLIMB_P * err
            + K_CLIMB_I * self.climb_i[i]
        )
        theta_t = min(max(theta_t, -PITCH_LIMIT_RAD), PITCH_LIMIT_RAD)
        fdm["fcs/elevator-cmd-norm"] = min(max(-(K_THETA * (theta_t - theta) - K_Q * q), -1.0), 1.0)
        # coordination
        fdm["fcs/rudder-cmd-norm"] = min(max(K_BETA * fdm["aero/beta-rad"], -1.0), 1.0)
        # airspeed
        thr = self.trim_throttle[i] + K_THR_P * e_v + K_THR_I * self.speed_i[i]
        if (thr < 1.0 or e_v < 0) and (thr > 0.0 or e_v > 0):  # no wind-up against a stop
            self.speed_i[i] = min(max(self.speed_i[i] + e_v * dt_s, -5.0), 5.0)
        fdm["fcs/throttle-cmd-norm"] = min(max(thr, 0.0), 1.0)
