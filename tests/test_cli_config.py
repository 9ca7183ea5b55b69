"""The console's contracts and its handling of bad input (one line, exit 2, no traceback)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from gcs import config
from gcs.errors import ConfigError

pytestmark = pytest.mark.deterministic  # no wall clock: make test runs these on every core

ROOT = Path(__file__).resolve().parents[1]


def _gcs(*args: str, timeout: float = 300) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "gcs.cli", *args], capture_output=True, text=True, timeout=timeout, cwd=ROOT
    )


def test_gains_json_contract() -> None:
    out = _gcs("gains", "configs/paper-example1-16.toml", "--json", "--no-cache")
    assert out.returncode == 0, out.stderr
    obj = json.loads(out.stdout)
    for key in ("method", "eps", "kernel_residual_max", "symmetric", "max_real_nonzero_eig", "design_time_s"):
        assert key in obj
    assert obj["method"] == "sdp" and obj["symmetric"] is True
    assert obj["kernel_residual_max"] < 1e-9 and obj["max_real_nonzero_eig"] == pytest.approx(-obj["eps"])
    cf = json.loads(
        _gcs("gains", "configs/paper-example1-16.toml", "--method", "closed-form", "--json").stdout
    )
    assert cf["method"] == "closed-form" and cf["eps"] <= obj["eps"]


def test_model_json_contract(tmp_path: Path) -> None:
    out = _gcs(
        "model", "configs/paper-assembly-6.toml", "--out", str(tmp_path / "run"), "--seed", "3", "--json"
    )
    assert out.returncode == 0, out.stderr
    m = json.loads(out.stdout)
    for key in (
        "final_distance_error_max_m",
        "final_heading_error_max_deg",
        "assembly_time_s",
        "waypoint_error_max_m",
        "min_interagent_distance_m",
        "min_obstacle_clearance_m",
        "out_dir",
    ):
        assert key in m
    assert m["waypoint_error_max_m"] is None and m["min_obstacle_clearance_m"] is None
    assert m["seed"] == 3 and Path(m["out_dir"]) == tmp_path / "run"
    assert json.loads((tmp_path / "run" / "metrics.json").read_text()) == m


BAD = [
    ('formation.spacing_m = "ten"', "formation.spacing_m: expected a number, got 'ten'"),
    ("DELETE limits.v_max_mps", "limits.v_max_mps: expected a value, got nothing"),
    ("path.radius_m = -90.0", "path.radius_m: expected a number > 0, got -90"),
    ("limits.v_min_mps = 20.0", "limits.v_min_mps: expected a number <= limits.v_max_mps (15), got 20"),
    ("law.c_mps = nan", "law.c_mps: expected a finite number, got nan"),
    ("formation.rows = 2.5", "formation.rows: expected an integer, got 2.5"),
    ('path.word = "XYZ"', "path.word: expected one of LSL, LSR, RSR, RSL, RLR, LRL, got 'XYZ'"),
    ("limits.speed = 3.0", "limits.speed: expected one of the known keys"),
]


def _mutate(text: str, change: str) -> str:
    lines = text.splitlines()
    if change.startswith("DELETE "):
        sec, key = change[7:].split(".")
        out, cur = [], ""
        for ln in lines:
            if ln.startswith("["):
                cur = ln.split("]")[0].strip("[ ")
            if not (cur == sec and ln.split("=")[0].strip() == key):
                out.append(ln)
        return "\n".join(out)
    dotted, value = (s.strip() for s in change.split("=", 1))
    sec, key = dotted.split(".")
    out, cur, done = [], "", False
    for ln in lines:
        if ln.startswith("["):
            if cur == sec and not done:
                out.append(f"{key} = {value}")
                done = True
            cur = ln.split("]")[0].strip("[ ")
        if cur == sec and ln.split("=")[0].strip() == key:
            out.append(f"{key} = {value}")
            done = True
            continue
        out.append(ln)
    if not done:
        out.append(f"{key} = {value}")
    return "\n".join(out)


@pytest.mark.parametrize(("change", "message"), BAD)
def test_bad_config_is_one_clear_line(tmp_path: Path, change: str, message: str) -> None:
    src = (ROOT / "configs" / "paper-example1-16.toml").read_text()
    bad = tmp_path / "bad.toml"
    bad.write_text(_mutate(src, change))
    out = _gcs("gains", str(bad), "--json", timeout=60)
    assert out.returncode == 2
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in out.stderr
    assert message in lines[0]
    with pytest.raises(ConfigError) as exc:
        config.load(bad)
    assert isinstance(exc.value, ValueError) and message in str(exc.value)


def test_disconnected_graph_is_refused(tmp_path: Path) -> None:
    bad = tmp_path / "split.toml"
    src = (ROOT / "configs" / "paper-assembly-6.toml").read_text()
    explicit = (
        '[formation]\nshape = "explicit"\npositions_m = [[0,0],[10,0],[5,8],[50,0],[60,0],[55,8]]\n'
        "edges = [[1,2],[2,3],[1,3],[4,5],[5,6],[4,6]]\n"
    )
    text = src.split("[formation]")[0] + explicit + "\n[gains]" + src.split("[gains]")[1]
    bad.write_text(text)
    out = _gcs("model", str(bad), "--json", timeout=60)
    assert out.returncode == 2
    assert "formation.edges: expected a connected neighbour graph, got 2 components" in out.stderr


def test_plan_rejects_malformed_pose() -> None:
    out = _gcs("plan", "--start=0,0", "--goal=1,1,0", "--radius", "10", timeout=60)
    assert out.returncode == 2 and "--start: expected 3 finite comma-separated numbers" in out.stderr


def test_unreadable_and_invalid_toml(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="expected a readable TOML file"):
        config.load(tmp_path / "missing.toml")
    broken = tmp_path / "broken.toml"
    broken.write_text("name = \n")
    with pytest.raises(ConfigError, match="expected valid TOML"):
        config.load(broken)


def test_every_assembly_key_reaches_its_own_field(tmp_path: Path) -> None:
    """Each [assembly] key lands in the field of its name (the table is built in order)."""
    import tomllib

    import tomli_w

    doc = tomllib.loads((ROOT / "configs" / "paper-example1-16.toml").read_text())
    p = tmp_path / "a.toml"
    p.write_text(tomli_w.dumps(doc))
    a = config.load(p).assembly
    assert a.turn_fraction is None and a.guidance_after_push is True
    doc["assembly"].update(turn_fraction=0.6, guidance_after_push=False, repel=False, objective="sum")
    p.write_text(tomli_w.dumps(doc))
    a = config.load(p).assembly
    assert (a.turn_fraction, a.guidance_after_push, a.repel, a.objective) == (0.6, False, False, "sum")


def test_the_failsafe_hold_speed_is_the_vehicles_cruise(tmp_path: Path) -> None:
    """``[live] failsafe_hold_mps``: the speed a velocity autopilot holds its heading at after
    its commands time out. Unset, it is ``[sim] cruise_mps``, else the pool's own default
    ``(v_min + v_max) / 2``; the law's ``c`` (which the prediction took before) put a lost
    vehicle of the 16-vehicle chaotic rendezvous 7 m from where it loitered, and a neighbour
    13.5 m from it (safety 15 m)."""
    import tomllib

    import tomli_w

    doc = tomllib.loads((ROOT / "configs" / "rendezvous-16-chaotic.toml").read_text())
    p = tmp_path / "a.toml"

    def hold(d: dict) -> float | None:
        p.write_text(tomli_w.dumps(d))
        return config.load(p).live.failsafe_hold_mps

    lim = doc["limits"]
    assert hold(doc) == pytest.approx((lim["v_min_mps"] + lim["v_max_mps"]) / 2.0)
    doc["sim"] = {"cruise_mps": 9.0}
    assert hold(doc) == 9.0
    doc["live"]["failsafe_hold_mps"] = 12.0
    assert hold(doc) == 12.0
    doc["live"]["failsafe_hold_mps"] = 40.0
    with pytest.raises(ConfigError, match=r"live\.failsafe_hold_mps"):
        hold(doc)
