"""Turning circles and zig-zags of the default vehicle, in-process, and their CLI."""
import json
import subprocess
import sys

import pytest

import math

import numpy as np

from services.simulator.maneuvers import APPROACH, DEPTH, run_turning, run_zigzag
from services.simulator.model import VehicleModel
from services.simulator.vehicle import load_vehicle

PAPER_TABLE1 = {5: 10.0, 10: 4.2, 15: 2.8, 20: 2.8}  # turning radius, m (paper Table 1)


@pytest.fixture(scope="module")
def model():
    return VehicleModel(load_vehicle())


def test_turning_radius_falls_with_rudder_and_is_of_the_papers_order(model):
    radii, dz = {}, {}
    for d in (5, 10, 15, 20):
        m, s = run_turning(model, d)
        radii[d] = m["radius_m"]
        assert m["tactical_diameter_m"] > m["transfer_m"] > 0
        assert m["advance_m"] > 0
        assert m["speed_mps"] < 1.0  # speed loss in the turn
        assert m["max_depth_change_m"] < 0.5  # depth held
        # measured from the rudder step on (it took in the approach, the same at every angle)
        turn = s["t"] >= APPROACH
        assert m["max_depth_change_m"] == pytest.approx(float(np.max(np.abs(s["depth"][turn] - DEPTH))))
        dz[d] = m["max_depth_change_m"]
    assert len(set(dz.values())) == 4, dz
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
    from services.base.scenario import Envelope

    top = Envelope.of().top_speed
    said = f"{math.floor(top * 1e4) / 1e4:.4f}"
    assert 3.25 < top < 3.26 and said == "3.2569", top
    out = _hil("maneuver", "turning", "--rudder", "10", "--speed", "5")
    assert out.returncode == 2
    assert f"--speed 5: above what pirajuba reaches at full power (its steady speed, {said} m/s)" in out.stderr, \
        out.stderr
    out = _hil("maneuver", "zigzag", "--speed", "3.6")
    assert out.returncode == 2 and "above what pirajuba reaches at full power" in out.stderr
    # 3.3 m/s was taken (the bound was the steady speed rounded up to 0.1 m/s); the run went at 3.27
    out = _hil("maneuver", "turning", "--rudder", "20", "--speed", "3.3")
    assert out.returncode == 2 and f"--speed 3.3: above what pirajuba reaches at full power (its steady speed, " \
        f"{said} m/s)" in out.stderr, out.stderr
    out = _hil("maneuver", "turning", "--rudder", "20", "--speed", said, "--json")      # the figure said: taken
    assert out.returncode == 0, out.stderr
    (r,) = json.loads(out.stdout)
    assert r["approach_speed_mps"] == float(said) and r["speed_mps"] < float(said)


def test_turning_table_says_the_side_and_the_plot_the_steady_diameter(model):
    """--rudder -10 printed a table identical to +10's, no side said; the plot's legend
    said "D = 16.8 m" beside the table's tactical 16.96 m, not which diameter it was."""
    from services.simulator.cli import turning_run

    out = _hil("maneuver", "turning", "--rudder", "10", "-10")
    assert out.returncode == 0, out.stderr
    head, units, pos, neg = out.stdout.splitlines()[:4]
    assert head.split()[:2] == ["rudder", "side"], head
    assert pos.split()[:2] == ["10.0", "port"] and neg.split()[:2] == ["-10.0", "starboard"], out.stdout
    m, s = run_turning(model, 5)
    run = turning_run(5, m, s)
    assert run["label"] == f"rudder 5 deg, port  (steady D = {m['diameter_m']:.1f} m)"
    assert "metrics" not in run           # (the plot adds a bare "D = ..." to a run with metrics)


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


# --- the integration step follows the vehicle's stable step rate -------------------
def _stiff_servo_vehicle(tmp_path):
    """Pirajuba with 400 Hz fin servos: lowest stable rate ~1211 Hz, far above 1/0.01 s."""
    from services.simulator.vehicle import DEFAULT_VEHICLE

    text = DEFAULT_VEHICLE.read_text()
    assert "servo_frequency_hz = 4.0 " in text
    p = tmp_path / "v11.toml"
    p.write_text(text.replace("servo_frequency_hz = 4.0 ", "servo_frequency_hz = 400.0 "))
    return p


def test_maneuver_cli_integrates_a_stiff_vehicle_at_a_step_it_is_stable_at(tmp_path):
    """At the fixed dt = 0.01 s RK4 diverged on this vehicle: the turning circle printed
    '-' for every metric ("the depth changed by up to 65.5 m") and the zig-zag crashed."""
    v = _stiff_servo_vehicle(tmp_path)
    out = _hil("maneuver", "turning", "--rudder", "10", "--vehicle", str(v), "--json")
    assert out.returncode == 0, out.stderr
    (r,) = json.loads(out.stdout)
    assert 4.0 < r["radius_m"] < 6.0 and r["max_depth_change_m"] < 0.5, r
    note = [ln for ln in out.stderr.splitlines() if "integrating at dt" in ln]
    assert len(note) == 1 and str(v) in note[0] and "28 RK4 steps per 0.01 s" in note[0], out.stderr
    out = _hil("maneuver", "zigzag", "--angle", "10", "--vehicle", str(v), "--json")
    assert out.returncode == 0, out.stderr
    (z,) = json.loads(out.stdout)
    assert len(z["overshoot_deg"]) >= 3 and z["period_s"] > 0
    # the default vehicle keeps dt = 0.01 s and says nothing about it
    out = _hil("maneuver", "zigzag", "--angle", "10")
    assert out.returncode == 0 and "integrating at" not in out.stderr, out.stderr


def test_maneuver_results_do_not_depend_on_the_step_chosen(model, tmp_path):
    from services.simulator.maneuvers import substeps_for

    assert substeps_for(model) == 1
    stiff = VehicleModel(load_vehicle(_stiff_servo_vehicle(tmp_path)))
    n = substeps_for(stiff)
    assert n == 28
    for mod, sub in ((model, 1), (stiff, n)):
        a, sa = run_turning(mod, 10, substeps=sub)
        b, sb = run_turning(mod, 10, substeps=2 * sub)
        assert sa["t"].shape == sb["t"].shape and (sa["t"] == sb["t"]).all()     # same record times
        for k in ("radius_m", "tactical_diameter_m", "advance_m", "transfer_m", "speed_mps"):
            assert a[k] == pytest.approx(b[k], rel=2e-3), (k, a[k], b[k])
        za, _ = run_zigzag(mod, 10, substeps=sub)
        zb, _ = run_zigzag(mod, 10, substeps=2 * sub)
        assert za["overshoot_deg"] == pytest.approx(zb["overshoot_deg"], abs=0.02)
        assert za["period_s"] == pytest.approx(zb["period_s"], rel=1e-3)
    # the servo's stiffness is not the maneuver's: the stiff vehicle turns as Pirajuba does
    assert run_turning(stiff, 10)[0]["radius_m"] == pytest.approx(run_turning(model, 10)[0]["radius_m"], rel=1e-3)


def test_a_diverging_model_is_a_maneuver_error(model):
    from services.simulator.maneuver_metrics import ManeuverError

    with pytest.raises(ManeuverError, match=r"the model diverged by t = .* s, integrating at dt = 1 s: state field"):
        run_turning(model, 20, substeps=1, tick=1.0)


def test_maneuver_cli_says_a_metric_it_cannot_measure_in_one_line():
    """ManeuverError from maneuver_metrics left the CLI as a traceback."""
    out = _hil("maneuver", "zigzag", "--angle", "0.01", "--switch", "89")
    assert out.returncode == 1 and "Traceback" not in out.stderr, out.stderr
    (line,) = out.stderr.strip().splitlines()
    assert line.startswith("hil maneuver zigzag: ") and "pirajuba.toml: --angle 0.01: no result: " in line
    assert "heading never deviates 89 deg" in line


def test_full_rudder_is_allowed():
    """math.degrees(math.radians(30)) = 29.999999999999996 refused --rudder 30 with
    "expected a non-zero angle within the fins' +-30 deg"."""
    out = _hil("maneuver", "turning", "--rudder", "30", "-30", "--json")
    assert out.returncode == 0, out.stderr
    assert [r["direction"] for r in json.loads(out.stdout)] == ["port", "starboard"]
    out = _hil("maneuver", "zigzag", "--angle", "30", "--json")
    assert out.returncode == 0, out.stderr
    assert json.loads(out.stdout)[0]["angle_deg"] == 30.0
    out = _hil("maneuver", "turning", "--rudder", "30.001")
    assert out.returncode == 2 and "--rudder 30.001: expected a non-zero angle within the fins' +-30 deg" in out.stderr
