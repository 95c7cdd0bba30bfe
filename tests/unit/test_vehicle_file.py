"""The vehicle file: Pirajuba loads; bad files get errors naming field, value, expectation."""
import copy
import math

import pytest

from services.simulator.vehicle import VehicleError, load_vehicle, parse_vehicle

from vehicle_util import pirajuba_dict


def test_pirajuba_loads_with_the_paper_numbers():
    v = load_vehicle()
    assert v.name == "pirajuba"
    assert v.hull.length == pytest.approx(1.78)
    assert v.hull.diameter == pytest.approx(0.234)
    assert v.motor.max_power == pytest.approx(150.0)
    assert v.fins.count == 4 and v.fins.layout == "+"
    assert v.fins.max_angle == pytest.approx(math.radians(30))


def bad(mutate):
    d = copy.deepcopy(pirajuba_dict())
    mutate(d)
    with pytest.raises(VehicleError) as e:
        parse_vehicle(d, "bad.toml")
    return str(e.value)


def test_missing_field_named():
    msg = bad(lambda d: d["hull"].pop("diameter"))
    assert "bad.toml" in msg and "hull" in msg and "'diameter'" in msg


def test_a_misspelt_field_is_named_with_the_one_it_should_be():
    # a required key misspelt is missing first; the message names the spelling the file has
    msg = bad(lambda d: d["fins"].__setitem__("max_angel_deg", d["fins"].pop("max_angle_deg")))
    assert "missing field 'max_angle_deg'" in msg and "'max_angel_deg'" in msg
    # a key merely alike (another field) is not taken for a typo
    msg = bad(lambda d: d["mass"].pop("Iyy"))
    assert "missing field 'Iyy'" in msg and "typo" not in msg


def test_a_length_past_any_vehicles_is_named_not_an_overflow():
    # 1e160 m overflowed the hull's geometry (a traceback); every length has a bound
    for table, key in (("hull", "diameter"), ("hull", "tail_length"), ("fins", "span"), ("propeller", "diameter")):
        msg = bad(lambda d: d[table].__setitem__(key, 1e160))
        assert f"[{table}.{key}] = 1e+160" in msg and "<= 1000.0 m" in msg, msg


def test_wrong_type_named_with_value():
    msg = bad(lambda d: d["fins"].__setitem__("span", "wide"))
    assert "fins.span" in msg and "'wide'" in msg and "number" in msg


def test_out_of_range_named():
    msg = bad(lambda d: d["fins"].__setitem__("max_angle_deg", 120))
    assert "fins.max_angle_deg" in msg and "120" in msg and "<= 90" in msg
    msg = bad(lambda d: d["mass"].__setitem__("mass", -3))
    assert "mass.mass" in msg and "-3" in msg


def test_bad_choice_named():
    msg = bad(lambda d: d["fins"].__setitem__("layout", "y"))
    assert "fins.layout" in msg and "'+'" in msg and "'x'" in msg


def test_unknown_field_named():
    msg = bad(lambda d: d["propeller"].__setitem__("diametre", 0.1))
    assert "unknown field 'diametre'" in msg and "propeller" in msg


def test_geometry_consistency_checked():
    msg = bad(lambda d: d["fins"].__setitem__("x_le", 1.75))
    assert "fins.x_le" in msg and "hull length" in msg
    msg = bad(lambda d: d["hull"].__setitem__("tail_angle_deg", 50))
    assert "tail_angle_deg" in msg


def test_inertia_must_be_positive_definite():
    def m(d):
        d["mass"].pop("Ixx"), d["mass"].pop("Iyy"), d["mass"].pop("Izz")
        for k in ("Ixy", "Ixz", "Iyz"):
            d["mass"].pop(k)
        d["mass"]["inertia"] = [[1, 0, 0], [0, -1, 0], [0, 0, 1]]
    assert "positive-definite" in bad(m)


def test_not_toml(tmp_path):
    p = tmp_path / "v.toml"
    p.write_text("[hull\nlength = ")
    with pytest.raises(VehicleError, match="not valid TOML"):
        load_vehicle(p)
    with pytest.raises(VehicleError, match="cannot read"):
        load_vehicle(tmp_path / "missing.toml")


def test_mass_layout_derives_mass_cg_inertia():
    d = copy.deepcopy(pirajuba_dict())
    for k in ("mass", "cg", "Ixx", "Iyy", "Izz", "Ixy", "Ixz", "Iyz"):
        d["mass"].pop(k)
    # two equal point masses 1 m apart along x, and a cylinder on the axis
    d["mass"]["layout"] = [
        {"name": "a", "mass": 10.0, "x": 0.4},
        {"name": "b", "mass": 10.0, "x": 1.4},
        {"name": "c", "mass": 20.0, "x": 0.9, "length": 1.0, "radius": 0.1},
    ]
    v = parse_vehicle(d, "layout.toml")
    assert v.mass.mass == pytest.approx(40.0)
    assert v.mass.cg == pytest.approx((0.9, 0.0, 0.0))
    I = v.mass.inertia
    assert I[0][0] == pytest.approx(0.5 * 20 * 0.01)  # only the cylinder has an x radius
    assert I[1][1] == pytest.approx(2 * 10 * 0.5**2 + 20 * (3 * 0.01 + 1.0) / 12)


def test_polynomial_propeller_needs_coefficients():
    def m(d):
        d["propeller"] = {"kind": "polynomial", "diameter": 0.16, "x": 1.78, "kt": [], "kq": [0.05]}
    assert "propeller.kt" in bad(m)


def test_vehicle_check_cli(tmp_path):
    import subprocess
    import sys

    p = tmp_path / "v.toml"
    p.write_text("[vehicle]\nname = 'x'\n")
    out = subprocess.run([sys.executable, "-m", "services.cli", "vehicle", "check", str(p)],
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 2
    assert "missing" in out.stderr and "hull" in out.stderr


def _buoyancy(volume, mass=None):
    def m(d):
        d.setdefault("buoyancy", {})["volume"] = volume
        if mass is not None:
            d["mass"]["mass"] = mass
    return m


def test_a_buoyancy_volume_far_from_the_hulls_is_named_not_the_mass():
    """[buoyancy] volume = 0.5 (8x the hull's 0.0626 m^3) was reported as
    "[mass.mass] = 63.9 kg: expected a mass near the 512.5 kg of water the hull displaces"."""
    msg = bad(_buoyancy(0.5))
    assert "bad.toml: [buoyancy.volume] = 0.5 m^3: expected a displaced volume near the hull's own 0.0626 m^3" in msg
    assert "8 times that" in msg and "mass.mass" not in msg
    # within the volume band but the mass fits the hull's volume, not this one: still the volume
    msg = bad(_buoyancy(0.035))
    assert "[buoyancy.volume] = 0.035 m^3" in msg and "mass.mass" not in msg
    assert "the mass of 63.9 kg is near the 64.2 kg of water the hull displaces" in msg
    # a consistent pair (500 kg, 0.5 m^3) is still a volume the hull cannot displace
    assert "[buoyancy.volume] = 0.5 m^3" in bad(_buoyancy(0.5, mass=500.0))


def test_a_wrong_mass_is_still_the_mass_with_or_without_a_buoyancy_volume():
    msg = bad(lambda d: d["mass"].__setitem__("mass", 200.0))
    assert "[mass.mass] = 200 kg: expected a mass near the 64.2 kg of water the hull displaces" in msg
    msg = bad(_buoyancy(0.07, mass=200.0))
    assert "[mass.mass] = 200 kg: expected a mass near the 71.8 kg of water buoyancy.volume = 0.07 m^3" in msg
    d = copy.deepcopy(pirajuba_dict())
    _buoyancy(0.064)(d)
    assert parse_vehicle(d, "ok.toml").buoyancy.volume == 0.064       # a plausible volume loads
