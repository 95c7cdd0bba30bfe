"""A vehicle file the model or the sensors cannot take is refused when it is loaded,
with one line naming the file, the field, the value and what was expected — not a
traceback in the middle of `hil up`, and never "ok" from `hil vehicle check`."""
from __future__ import annotations

import re
import subprocess
import sys

import pytest

from services.simulator.vehicle import DEFAULT_VEHICLE, VehicleError, load_vehicle
from tests.conftest import ROOT

BASE = DEFAULT_VEHICLE.read_text()


def _variant(tmp_path, name, old, new, count=1):
    assert old in BASE, old
    p = tmp_path / f"{name}.toml"
    p.write_text(BASE.replace(old, new, count))
    return p


CASES = [
    ("sensor_rate", "rate_hz = 10.0", "rate_hz = -10.0", "sensors.compass.rate_hz = -10.0: expected a number > 0"),
    ("sensor_typo", "[sensors.compass]\n", "[sensors.compass]\nheading_nose = 0.3\n",
     "sensors.compass: unknown field(s) ['heading_nose']"),
    ("fins", "count = 4", "count = 7", "fins.count] = 7: expected an integer in [2, 4]"),
    ("mass_huge", "mass = 63.9 ", "mass = 1e308 ", "[mass.mass] = 1e+308 kg: expected a mass near the 64.2 kg of water"),
    ("mass_tiny", "mass = 63.9 ", "mass = 1e-9 ", "[mass.mass] = 1e-09 kg: expected a mass near"),
    ("cg", "cg = [0.8327, 0.0, 0.012]", "cg = [5.0, 0.0, 0.012]",
     "mass.cg] = [5.0, 0.0, 0.012]: expected a centre of gravity inside the hull"),
]


@pytest.mark.parametrize("name, old, new, message", CASES, ids=[c[0] for c in CASES])
def test_a_vehicle_the_model_cannot_take_is_refused_on_load(tmp_path, name, old, new, message):
    p = _variant(tmp_path, name, old, new)
    with pytest.raises(VehicleError) as e:
        load_vehicle(p)
    assert str(e.value).startswith(str(p)) and message in str(e.value), str(e.value)
    r = subprocess.run([sys.executable, "-m", "services.cli", "vehicle", "check", str(p)], cwd=str(ROOT),
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and "Traceback" not in r.stderr and message in r.stderr, r.stderr[-2000:]
    assert "ok" not in r.stdout


def test_a_file_that_is_not_utf8_text_is_named(tmp_path):
    p = tmp_path / "bin.toml"
    p.write_bytes(b"\xff\xfe" + BASE.encode())
    with pytest.raises(VehicleError, match=re.escape(f"{p}: not a TOML text file (not UTF-8: byte 0)")):
        load_vehicle(p)


def test_a_vehicle_far_from_neutral_is_taken_with_a_note(tmp_path):
    p = _variant(tmp_path, "heavy", "mass = 63.9 ", "mass = 90.0 ")
    r = subprocess.run([sys.executable, "-m", "services.cli", "vehicle", "check", str(p)], cwd=str(ROOT),
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert "note: 40 % heavier than the 64.2 kg of water it displaces (+25.8 kg)" in r.stdout, r.stdout
    r = subprocess.run([sys.executable, "-m", "services.cli", "vehicle", "check", str(DEFAULT_VEHICLE)],
                       cwd=str(ROOT), capture_output=True, text=True, timeout=120)
    assert r.returncode == 0 and "note:" not in r.stdout        # Pirajuba: 0.4 % light


def test_a_scenario_refused_by_a_heavy_vehicles_envelope_says_why(tmp_path):
    """A vehicle 40 % heavy sinks rather than cruises: its envelope's top speed is tiny, and
    the refusal says it is that heavy (before, it read as a bare 0.1 m/s)."""
    from services.base.scenario import ScenarioError, parse_scenario

    p = _variant(tmp_path, "heavy", "mass = 63.9 ", "mass = 90.0 ")
    with pytest.raises(ScenarioError) as e:
        parse_scenario({"duration": 10.0, "vehicle": str(p), "initial": {"speed": 1.0}}, str(tmp_path / "s.toml"))
    assert "heavy's envelope" in str(e.value) and "it is 40 % heavier than the 64.2 kg of water" in str(e.value)
