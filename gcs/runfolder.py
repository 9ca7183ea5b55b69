"""A run folder, named in one place: every file a run writes, where it goes, and how a later
reader (``gcs report``, the tlog replay) finds it again.

::

    RUN/
      metrics.json  report.md  mission.json  run.npz  scenario.toml  *.png
      flight.tlog  flight-2.tlog ...      centralised: one tlog per network of 250 vehicles
      pool.log  pool-2.log ...            the simulated pools' logs
      agents/agents-1-3.tlog, agent-7.tlog, and a .log beside each   distributed: one per process

Text files are written whole through a temporary file and a rename, so a run that is killed
while writing leaves the previous file or the new one, never half of one.
"""

from __future__ import annotations

import os
import re
from dataclasses import dataclass
from pathlib import Path

from gcs.addressing import POOL_MAX_VEHICLES
from gcs.errors import ConfigError

METRICS = "metrics.json"
REPORT = "report.md"
MISSION = "mission.json"
RUN_DATA = "run.npz"
SCENARIO = "scenario.toml"
FIGURES = ("trajectories.png", "errors.png", "commands.png")
AGENTS = "agents"

_FLIGHT = re.compile(r"flight(?:-(\d+))?\.tlog")
_AGENTS = re.compile(r"agents?-(\d+)(?:-(\d+))?\.tlog")


@dataclass(frozen=True)
class RunFolder:
    """The files of the run folder at ``path``."""

    path: Path

    def __post_init__(self) -> None:
        object.__setattr__(self, "path", Path(self.path))

    def file(self, name: str) -> Path:
        """``path / name`` for one of this module's names (``METRICS``, ``REPORT``, ...)."""
        return self.path / name

    @property
    def agents_dir(self) -> Path:
        return self.path / AGENTS

    def flight_tlog(self, network: int = 1) -> Path:
        """The centralised bridge's tlog of network ``network`` (1-based, 250 vehicles each)."""
        return self.path / ("flight.tlog" if network == 1 else f"flight-{network}.tlog")

    def pool_log(self, index: int = 0) -> Path:
        """The log of the run's ``index``-th simulated pool (0-based)."""
        return self.path / ("pool.log" if index == 0 else f"pool-{index + 1}.log")

    def agent_stem(self, first: int, last: int) -> str:
        """The name a distributed process of agents ``first..last`` gives its files."""
        return f"agents-{first}-{last}" if last > first else f"agent-{first}"

    def agent_tlog(self, first: int, last: int) -> Path:
        return self.agents_dir / f"{self.agent_stem(first, last)}.tlog"

    def agent_log(self, first: int, last: int) -> Path:
        return self.agents_dir / f"{self.agent_stem(first, last)}.log"

    def agent_restart_log(self, first: int, last: int) -> Path:
        """The log of a restarted process of agents ``first..last``."""
        return self.agents_dir / f"{self.agent_stem(first, last)}-restart.log"

    def tlogs(self) -> list[Path]:
        """The run's tlogs: the centralised bridge's, else the agent processes', in order.
        Raises :class:`ConfigError` naming both places when there are none."""
        flight = sorted(
            (p for p in self.path.glob("flight*.tlog") if _FLIGHT.fullmatch(p.name)),
            key=lambda p: _network(p.name),
        )
        if flight:
            return flight
        agents = sorted(
            (p for p in self.agents_dir.glob("agent*.tlog") if _AGENTS.fullmatch(p.name)),
            key=lambda p: agents_in(p, 10**9).start,
        )
        if not agents:
            raise ConfigError(
                f"run folder: expected {self.flight_tlog()} (centralised) or {self.agents_dir}/agent*.tlog "
                f"(distributed), got neither in {str(self.path)!r}"
            )
        return agents

    def write_text(self, name: str, text: str) -> Path:
        """Write ``name`` whole (a temporary file renamed over it); returns its path."""
        dest = self.path / name
        dest.parent.mkdir(parents=True, exist_ok=True)
        tmp = dest.with_name(f".{dest.name}.tmp")
        tmp.write_text(text, encoding="utf-8")
        os.replace(tmp, dest)
        return dest

    def read_text(self, name: str) -> str:
        """The text of ``name``; :class:`ConfigError` naming the file when it is missing."""
        p = self.path / name
        if not p.is_file():
            raise ConfigError(f"run folder: expected {name} in {str(self.path)!r}, got no such file")
        return p.read_text(encoding="utf-8")


def _network(name: str) -> int:
    m = _FLIGHT.fullmatch(name)
    return 1 if m is None or m.group(1) is None else int(m.group(1))


def agents_in(tlog: Path, n: int) -> range:
    """The fleet's agents (1-based) whose links wrote ``tlog``, as its name says: ``flight.tlog``
    network 1 (agents 1-250), ``flight-G.tlog`` network G, ``agents-A-B.tlog`` / ``agent-A.tlog``
    a distributed process's agents; clipped to a fleet of ``n``."""
    name = Path(tlog).name
    if (m := _AGENTS.fullmatch(name)) is not None:
        first = int(m.group(1))
        last = int(m.group(2)) if m.group(2) is not None else first
        return range(first, min(n, last) + 1)
    if _FLIGHT.fullmatch(name) is None:
        raise ConfigError(f"tlog: expected a run folder's tlog (flight*.tlog, agent*.tlog), got {name!r}")
    first = (_network(name) - 1) * POOL_MAX_VEHICLES + 1
    return range(first, min(n, first + POOL_MAX_VEHICLES - 1) + 1)
