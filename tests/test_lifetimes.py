"""A run's processes and folder when the run is cut short, over real processes: ``gcs run``
killed with SIGKILL leaves none of its children behind (the pool, the agents: each dies with
its parent, sim/procs.py), and SIGINT or SIGTERM ends the flight with every vehicle sent RTL
and the run folder written, marked interrupted, readable by ``gcs report``."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from gcs.link.tlog import read, read_states
from gcs.runfolder import METRICS, RunFolder

ROOT = Path(__file__).resolve().parents[1]
CONFIG = str(ROOT / "configs" / "paper-assembly-6.toml")


def _stat(pid: int) -> tuple[str, int] | None:
    """(state, parent pid) of a process, None once it is gone."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return None
    return fields[0], int(fields[1])


def _descendants(pid: int) -> dict[int, str]:
    """Every live process below ``pid``, with its command line."""
    children: dict[int, list[int]] = {}
    for d in Path("/proc").iterdir():
        if d.name.isdigit() and (st := _stat(int(d.name))) is not None:
            children.setdefault(st[1], []).append(int(d.name))
    out, todo = {}, [pid]
    while todo:
        for c in children.get(todo.pop(), []):
            try:
                out[c] = Path(f"/proc/{c}/cmdline").read_bytes().replace(b"\0", b" ").decode()
            except OSError:
                continue
            todo.append(c)
    return out


def _running(pids: dict[int, str]) -> dict[int, str]:
    """The processes of ``pids`` that still run (a zombie waiting for its reaper does not),
    and are still the same program (its pid not reused)."""
    alive = {}
    for pid, cmd in pids.items():
        st = _stat(pid)
        if st is None or st[0] == "Z":
            continue
        try:
            now = Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode()
        except OSError:
            continue
        if now == cmd:
            alive[pid] = cmd
    return alive


def _gcs(*args: str, log: Path) -> subprocess.Popen[bytes]:
    with log.open("wb") as f:
        return subprocess.Popen(
            [sys.executable, "-m", "gcs.cli", *args],
            cwd=ROOT,
            stdout=f,
            stderr=subprocess.STDOUT,
            start_new_session=True,  # the test's own signals never reach it; its group is its own
        )


def _wait_for_children(p: subprocess.Popen[bytes], agents: int, timeout_s: float) -> dict[int, str]:
    t_end = time.monotonic() + timeout_s
    while time.monotonic() < t_end:
        kids = _descendants(p.pid)
        n_agents = sum(" agent " in c for c in kids.values())
        if n_agents >= agents and any("sim.cli" in c for c in kids.values()):
            return kids
        assert p.poll() is None, f"gcs run ended early, exit {p.returncode}"
        time.sleep(0.1)
    raise AssertionError(f"gcs run: expected {agents} agent processes and a pool, got {_descendants(p.pid)}")


def test_a_run_killed_hard_leaves_no_process_of_it_2_s_later(tmp_path: Path) -> None:
    """SIGKILL of a distributed ``gcs run --sim`` (one agent process per vehicle): its pool and
    agent processes get the kernel's death signal and are gone 2 s later."""
    p = _gcs(
        "run", CONFIG, "--sim", "--distributed", "--agents-per-process", "1",
        "--out", str(tmp_path / "run"), "--json", "--no-compare",
        log=tmp_path / "gcs.log",
    )  # fmt: skip
    try:
        kids = _wait_for_children(p, 6, 120.0)
        time.sleep(2.0)  # flying
        kids = _descendants(p.pid) | kids
        os.kill(p.pid, signal.SIGKILL)
        p.wait(10)
        time.sleep(2.0)
        left = _running(kids)
        assert not left, f"still running 2 s after the kill: {left}"
    finally:
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGKILL)
        for pid in _running(_descendants(p.pid)):
            os.kill(pid, signal.SIGKILL)


def test_sigint_mid_run_writes_the_run_folder_marked_interrupted(tmp_path: Path) -> None:
    """Ctrl-C 10 s into a real-time run (assembling): exit 130, every vehicle sent RTL, metrics.json says
    ``interrupted``, the tlog is whole, and ``gcs report`` rebuilds the run, from its arrays and
    from its tlog."""
    run = tmp_path / "run"
    p = _gcs("run", CONFIG, "--sim", "--speedup", "1", "--out", str(run), "--json", log=tmp_path / "gcs.log")
    try:
        kids = _wait_for_children(p, 0, 120.0)
        time.sleep(10.0)  # 200 ticks at 20 Hz
        assert p.poll() is None, (tmp_path / "gcs.log").read_text()[-2000:]
        os.kill(p.pid, signal.SIGINT)
        assert p.wait(120) == 130, (tmp_path / "gcs.log").read_text()[-2000:]
    finally:
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGKILL)
    assert not _running(kids)
    m = json.loads((run / METRICS).read_text(encoding="utf-8"))
    assert m["interrupted"] is True and m["interrupted_by"] == "SIGINT"
    assert m["final_state"] == "aborted" and m["ticks"] > 100
    assert "Interrupted by SIGINT" in (run / "report.md").read_text(encoding="utf-8")
    tlogs = RunFolder(run).tlogs()
    assert tlogs == [run / "flight.tlog"] and len(read(tlogs[0])) > 1000
    positions, _ = read_states(tlogs, 6)
    assert all(len(positions[k]) > 100 for k in range(1, 7))
    for extra in ((), ("--from-tlog",)):
        out = tmp_path / f"rebuilt{len(extra)}"
        res = subprocess.run(
            [sys.executable, "-m", "gcs.cli", "report", str(run), *extra, "--out", str(out), "--json"],
            cwd=ROOT, capture_output=True, text=True, timeout=300,
        )  # fmt: skip
        assert res.returncode == 0, res.stderr[-2000:]
        rebuilt = json.loads(res.stdout)
        assert rebuilt["interrupted"] is True
        arrays = np.load(out / "run.npz")
        assert np.isfinite(arrays["q_m"][-1]).all()


def test_sigterm_ends_a_distributed_run_with_its_folder_and_exit_143(tmp_path: Path) -> None:
    """SIGTERM (systemd, a CI timeout) does what Ctrl-C does, in the distributed mode too."""
    run = tmp_path / "run"
    p = _gcs(
        "run", CONFIG, "--sim", "--distributed", "--speedup", "1", "--out", str(run), "--json",
        "--no-compare", log=tmp_path / "gcs.log",
    )  # fmt: skip
    try:
        kids = _wait_for_children(p, 1, 120.0)
        t_end = time.monotonic() + 60.0  # until the agents fly: their tlogs grow
        while time.monotonic() < t_end and sum(f.stat().st_size for f in run.glob("agents/*.tlog")) < 50_000:
            time.sleep(0.2)
        time.sleep(3.0)
        os.kill(p.pid, signal.SIGTERM)
        assert p.wait(120) == 143, (tmp_path / "gcs.log").read_text()[-2000:]
    finally:
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGKILL)
    time.sleep(0.5)
    assert not _running(kids)
    m = json.loads((run / METRICS).read_text(encoding="utf-8"))
    assert m["interrupted"] is True and m["interrupted_by"] == "SIGTERM" and m["mode"] == "live-distributed"
    assert RunFolder(run).tlogs() and all(len(read(t)) > 0 for t in RunFolder(run).tlogs())


pytestmark = pytest.mark.slow
