"""Turning circles and zig-zags of the default vehicle, in-process, and their CLI."""
import json
import subprocess
import sys

import pytest

from services.simulator.maneuvers import run_turning, run_zigzag
from services.simulator.model import VehicleModel
from services.simulator.vehicle import load_vehicle

PAPER_TABLE1 = {5: 10.0, 10: 4.2, 15: 2.8, 20: 2.8}  # turning radius, m (paper Table 1)


@pytest.fixture(scope="module")
def model():
    return VehicleModel(load_vehicle())


def test_turning_radius_falls_with_rudder_and_is_of_the_papers_order(model):
    radii = {}
    for d in (5, 10, 15, 20):
        m, s = run_turning(model, d)
        radii[d] = m["radius_m"]
        assert m["tactical_diameter_m"] > m["transfer_m"] > 0
        assert m["advance_m"] > 0
        assert m["speed_mps"] < 1.0  # speed loss in the turn
        assert m["max_depth_change_m"] < 0.5  # depth held
    assert radii[5] > radii[10] > radii[15] > radii[20]
    # the model is not fitted to Table 1; it must land in its neighbourhood (factor 1.6)
    for d, r in PAPER_TABLE1.items():
        assert r / 1.6 < radii[d] < r * 1.6, (d, radii[d], r)


def test_zigzag_overshoots(model):
    m10, _ = run_zigzag(model, 10.0)
    m20, _ = run_zigzag(model, 20.0)
    assert len(m10["overshoot_deg"]) >= 3
    assert all(o > 0 for o in m10["overshoot_deg"])
    assert m20["overshoot_deg"][0] > m10["overshoot_deg"][0]  # larger rudder, larger overshoot
    assert m20["period_s"] > m10["period_s"]


def _hil(*args, timeout=300):
    return subprocess.run([sys.executable, "-m", "services.cli", *args], capture_output=True, text=True,
                          timeout=timeout)


def test_turning_cli_json_and_plot(tmp_path):
    png = tmp_path / "turn.png"
    out = _hil("maneuver", "turning", "--rudder", "10", "20", "--json", "--plot", str(png))
    assert out.returncode == 0, out.stderr
    runs = json.loads(out.stdout)
    assert [r["rudder_deg"] for r in runs] == [10.0, 20.0]
    for r in runs:
        for k in ("rudder_deg", "radius_m", "diameter_m", "tactical_diameter_m", "advance_m", "transfer_m",
                  "speed_mps"):
            assert isinstance(r[k], float)
        assert r["diameter_m"] == pytest.approx(2 * r["radius_m"])
    assert png.stat().st_size > 10_000 and png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_zigzag_cli_json(tmp_path):
    out = _hil("maneuver", "zigzag", "--angle", "10", "--switch", "5", "--json", "--plot", str(tmp_path / "z.png"))
    assert out.returncode == 0, out.stderr
    (r,) = json.loads(out.stdout)
    assert r["angle_deg"] == 10.0 and r["switch_deg"] == 5.0
    assert isinstance(r["overshoot_deg"], list) and len(r["overshoot_deg"]) >= 2
    assert r["period_s"] > 0
    assert r["approach_speed_mps"] == 1.0 and 0.5 < r["min_speed_mps"] < 1.0     # it slows in the zig-zag


def test_maneuver_cli_rejects_bad_input():
    out = _hil("maneuver", "turning", "--rudder", "70")
    assert out.returncode == 2 and "--rudder 70" in out.stderr
    out = _hil("maneuver", "zigzag", "--angle", "0")
    assert out.returncode == 2 and "--angle 0" in out.stderr


def test_maneuver_cli_refuses_a_speed_the_vehicle_cannot_reach():
    """5 m/s was taken: the propeller saturated, the run went at 3 m/s and the output
    said 5 m/s (a 47 % speed loss that was not there)."""
    out = _hil("maneuver", "turning", "--rudder", "10", "--speed", "5")
    assert out.returncode == 2
    assert "--speed 5: above what pirajuba reaches at full power (3.30 m/s)" in out.stderr, out.stderr
    out = _hil("maneuver", "zigzag", "--speed", "3.6")
    assert out.returncode == 2 and "above what pirajuba reaches at full power" in out.stderr


def test_plot_paths_name_the_file_written(tmp_path):
    from services.simulator.cli import plot_path

    d = tmp_path / "plots"
    d.mkdir()
    assert plot_path(str(d), "turning") == str(d / "turning.png")              # a folder: a file inside
    assert plot_path(str(tmp_path / "new") + "/", "zigzag") == str(tmp_path / "new" / "zigzag.png")
    assert plot_path(str(tmp_path / "noext"), "turning") == str(tmp_path / "noext.png")
    assert plot_path(str(tmp_path / "a.svg"), "turning") == str(tmp_path / "a.svg")
    out = _hil("maneuver", "zigzag", "--angle", "10", "--plot", str(d))
    assert out.returncode == 0, out.stderr
    assert f"plot: {d / 'zigzag.png'}" in out.stdout and (d / "zigzag.png").read_bytes()[:4] == b"\x89PNG"
