"""The code's shape, guarded: the simulated vehicles implement MAVLink on their own, and the
pure core (control law, gain design, planning, mission, model, the configuration boundary)
touches no network and decides nothing by a clock."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

pytestmark = pytest.mark.deterministic  # no wall clock: make test runs these on every core

ROOT = Path(__file__).resolve().parents[1]
CORE = [
    *sorted((ROOT / "gcs" / "formation").glob("*.py")),
    *sorted((ROOT / "gcs" / "planning").glob("*.py")),
    *sorted((ROOT / "gcs" / "config").glob("*.py")),
    *(
        ROOT / "gcs" / name
        for name in ("mission.py", "model.py", "predict.py", "preflight.py", "errors.py", "stats.py")
    ),
]
NETWORK_OR_THREADS = {"socket", "selectors", "zenoh", "pymavlink", "subprocess", "threading", "asyncio"}


def _imports(path: Path) -> list[tuple[int, str]]:
    out = []
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            out += [(node.lineno, a.name) for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            out.append((node.lineno, node.module))
    return out


def test_the_vehicles_never_import_the_ground_station() -> None:
    files = sorted((ROOT / "sim").rglob("*.py"))
    assert len(files) >= 5
    bad = [(f.name, n, m) for f in files for n, m in _imports(f) if m == "gcs" or m.startswith("gcs.")]
    assert not bad, bad


def test_the_configuration_boundary_depends_on_no_adapter() -> None:
    bad = [
        (f.name, n, m)
        for f in sorted((ROOT / "gcs" / "config").glob("*.py"))
        for n, m in _imports(f)
        if m.split(".")[:2] in (["gcs", "bus"], ["gcs", "link"], ["gcs", "live"], ["gcs", "distributed"])
    ]
    assert not bad, bad


def test_the_pure_core_opens_no_socket_and_reads_no_clock() -> None:
    """No network, process or thread module; ``time`` only as an injected timer's default (it
    measures how long planning took, and is reported, never decided on)."""
    assert len(CORE) > 12 and all(f.exists() for f in CORE)
    bad = []
    for f in CORE:
        tree = ast.parse(f.read_text(encoding="utf-8"))
        bad += [(f.name, n, m) for n, m in _imports(f) if m.split(".")[0] in NETWORK_OR_THREADS]
        bad += [
            (f.name, n, m)
            for n, m in _imports(f)
            if m.startswith("gcs.") and m.split(".")[1] in ("live", "distributed", "bus", "link", "report")
        ]
        defaults = {
            id(d)
            for node in ast.walk(tree)
            if isinstance(node, ast.FunctionDef)
            for d in (*node.args.defaults, *node.args.kw_defaults)
            if d is not None
        }
        for node in ast.walk(tree):
            clock = (
                isinstance(node, ast.Attribute)
                and isinstance(node.value, ast.Name)
                and node.value.id == "time"
            )
            if clock and (id(node) not in defaults or node.attr != "perf_counter"):
                bad.append((f.name, node.lineno, f"time.{node.attr}"))
    assert not bad, bad
