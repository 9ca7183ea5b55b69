"""The code's shape, guarded: the simulated vehicles implement MAVLink on their own, the pure
core (control law, gain design, planning, mission, model, the configuration boundary, the
link's estimators, the agent's law) touches no network and decides nothing by a clock, the
report reads no MAVLink, and no module outside the pure planning and formation code grows
past 600 lines."""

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
        for name in (
            "mission.py", "phases.py", "rendezvousphase.py", "model.py", "predict.py", "preflight.py",
            "errors.py", "stats.py", "addressing.py", "statefilter.py",
        )
    ),
    ROOT / "gcs" / "link" / "estimators.py",
    ROOT / "gcs" / "profiles.py",
    ROOT / "gcs" / "distributed" / "law.py",
]  # fmt: skip
NETWORK_OR_THREADS = {"socket", "selectors", "zenoh", "pymavlink", "subprocess", "threading", "asyncio"}


def _type_only(tree: ast.Module) -> set[int]:
    """ids of the import nodes under ``if TYPE_CHECKING:`` (annotations only, never run)."""
    return {
        id(n)
        for node in ast.walk(tree)
        if isinstance(node, ast.If) and isinstance(node.test, ast.Name) and node.test.id == "TYPE_CHECKING"
        for stmt in node.body
        for n in ast.walk(stmt)
    }


def _imports(path: Path) -> list[tuple[int, str]]:
    out = []
    tree = ast.parse(path.read_text(encoding="utf-8"))
    skip = _type_only(tree)
    for node in ast.walk(tree):
        if id(node) in skip:
            continue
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


def test_the_report_reads_no_mavlink() -> None:
    """The report works from a run's arrays: the tlog is read by gcs.link.tlog, which hands it
    states; gcs.report imports nothing of gcs.link and no pymavlink."""
    files = sorted((ROOT / "gcs" / "report").glob("*.py"))
    assert len(files) >= 4
    bad = [
        (f.name, n, m)
        for f in files
        for n, m in _imports(f)
        if m.split(".")[0] == "pymavlink" or m.split(".")[:2] == ["gcs", "link"]
    ]
    assert not bad, bad


def test_link_errors_come_from_the_errors_module() -> None:
    """One root of errors (gcs.errors): nobody imports LinkError from anywhere else."""
    bad = []
    for f in sorted((ROOT / "gcs").rglob("*.py")) + sorted((ROOT / "tests").glob("*.py")):
        for node in ast.walk(ast.parse(f.read_text(encoding="utf-8"))):
            if isinstance(node, ast.ImportFrom) and node.module != "gcs.errors":
                bad += [(f.name, node.lineno, node.module) for a in node.names if a.name == "LinkError"]
    assert not bad, bad


def test_the_ground_station_takes_only_the_loop_and_process_lifetimes_from_the_vehicles() -> None:
    """gcs may use sim.fixedrate (a clocked loop) and sim.procs (process lifetimes), neither with
    any protocol in it, and nothing else of sim."""
    files = sorted((ROOT / "gcs").rglob("*.py"))
    bad = [
        (str(f.relative_to(ROOT)), n, m)
        for f in files
        for n, m in _imports(f)
        if (m == "sim" or m.startswith("sim.")) and m not in ("sim.fixedrate", "sim.procs")
    ]
    assert not bad, bad


def test_the_install_names_only_gcs_and_sim_and_declares_every_import() -> None:
    """Top-level packages in the install: gcs and sim; every third-party module the code imports
    is a declared dependency."""
    import sys
    import tomllib

    project = tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))
    assert project["tool"]["setuptools"]["packages"]["find"]["include"] == ["gcs*", "sim*"]
    declared = {
        d.split(">")[0].split("=")[0].split("[")[0].strip().lower().replace("-", "_")
        for d in project["project"]["dependencies"]
    }
    module_of = {"eclipse_zenoh": "zenoh", "tomli_w": "tomli_w"}
    declared = {module_of.get(d, d) for d in declared}
    used = {
        m.split(".")[0]
        for f in sorted((ROOT / "gcs").rglob("*.py")) + sorted((ROOT / "sim").rglob("*.py"))
        if f.name != "testing.py"  # the pytest plugin: pytest comes with the tests it runs in
        for _, m in _imports(f)
    }
    third_party = {m for m in used if m not in sys.stdlib_module_names and m not in ("gcs", "sim")}
    assert third_party <= declared, sorted(third_party - declared)


def test_the_pytest_plugin_imports_the_stack_only_in_its_fixtures() -> None:
    """Loading the plugin (every pytest run of a project that installs this one does) imports
    nothing of gcs but its errors at module level."""
    tree = ast.parse((ROOT / "gcs" / "testing.py").read_text(encoding="utf-8"))
    skip = _type_only(tree)
    top = [n for n in tree.body if isinstance(n, ast.Import | ast.ImportFrom) and id(n) not in skip]
    mods = [a.name for n in top if isinstance(n, ast.Import) for a in n.names]
    mods += [n.module or "" for n in top if isinstance(n, ast.ImportFrom)]
    assert [m for m in mods if m.startswith("gcs")] == ["gcs.errors"], mods


def test_no_module_outside_the_pure_planning_and_formation_code_is_over_600_lines() -> None:
    exempt = {ROOT / "gcs" / "formation", ROOT / "gcs" / "planning"}
    big = [
        (str(f.relative_to(ROOT)), n)
        for f in sorted((ROOT / "gcs").rglob("*.py")) + sorted((ROOT / "sim").rglob("*.py"))
        if f.parent not in exempt
        for n in [len(f.read_text(encoding="utf-8").splitlines())]
        if n > 600
    ]
    assert not big, big


def test_every_bench_script_a_make_target_runs_starts_from_the_root() -> None:
    """``make sweep-wind`` and the other long targets run ``python bench/X.py`` from the
    project's root: each script imports (``--help`` answers), so a target cannot die on an
    import after the setup."""
    import re
    import subprocess
    import sys

    scripts = sorted(set(re.findall(r"\$\(BIN\)/python (bench/\w+\.py)", (ROOT / "Makefile").read_text())))
    assert len(scripts) >= 5, scripts
    for s in scripts:
        r = subprocess.run(
            [sys.executable, s, "--help"], cwd=ROOT, capture_output=True, text=True, timeout=60
        )
        assert r.returncode == 0 and "usage" in r.stdout, (s, r.stderr[-400:])
