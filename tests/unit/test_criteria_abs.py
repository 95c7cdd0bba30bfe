"""A signed quantity with `below` is judged signed (roll_deg below 30 passes at -89 deg, as
the README says); `abs = true` judges its magnitude, so a capsize fails."""
from __future__ import annotations

import math

import pytest

from services.base.scenario import QUANTITIES, SIGNED, CriteriaEvaluator, ScenarioError, parse_scenario


def state(**kw):
    s = dict(t=1.0, k=100, z=2.0, psi=0.0, speed=1.0, u=1.0, theta=0.0, phi=0.0, x=0.0, y=0.0, prop_rps=10.0)
    s.update(kw)
    return s


def judge(criteria, states):
    sc = parse_scenario({"duration": 10.0, "criteria": criteria}, "x.toml")
    ev = CriteriaEvaluator(sc)
    for s in states:
        ev.feed(s)
    return ev.finish()


@pytest.mark.parametrize("quantity, field", [("roll_deg", "phi"), ("pitch_deg", "theta")])
def test_a_capsize_fails_a_magnitude_criterion_and_passes_a_signed_one(quantity, field):
    capsized = [state(**{field: math.radians(-89.0)})]
    signed, magnitude = judge([{"quantity": quantity, "below": 30.0},
                               {"quantity": quantity, "below": 30.0, "abs": True}], capsized)
    assert signed["passed"] and signed["value"] == pytest.approx(-89.0)      # signed, as documented
    assert not magnitude["passed"] and magnitude["value"] == pytest.approx(89.0)
    assert magnitude["criterion"] == f"final |{quantity}| < 30 deg" and magnitude["abs"] is True
    assert signed["criterion"] == f"final {quantity} < 30 deg" and signed["abs"] is False


def test_abs_after_t_takes_the_worst_magnitude_of_either_sign():
    states = [state(t=t, phi=math.radians(r)) for t, r in ((1.0, 5.0), (2.0, -40.0), (3.0, 20.0))]
    (r,) = judge([{"quantity": "roll_deg", "after": 0.0, "below": 30.0, "abs": True}], states)
    assert not r["passed"] and r["value"] == pytest.approx(40.0) and r["samples"] == 3
    (r,) = judge([{"quantity": "roll_deg", "after": 0.0, "above": 3.0, "abs": True}], states)
    assert r["passed"] and r["value"] == pytest.approx(5.0)      # the smallest magnitude
    (r,) = judge([{"quantity": "prop_rps", "above": 5.0, "abs": True}], [state(prop_rps=-12.0)])
    assert r["passed"]                                            # astern at 12 1/s


def test_the_signed_quantities_are_those_that_take_either_sign():
    assert set(SIGNED) <= set(QUANTITIES)
    assert {"roll_deg", "pitch_deg", "u", "north", "east", "prop_rps", "depth"} == set(SIGNED)


@pytest.mark.parametrize("quantity", ["heading_deg", "speed", "depth_error", "heading_error_deg", "speed_error"])
def test_abs_on_a_quantity_never_negative_is_refused_naming_the_signed_ones(quantity):
    with pytest.raises(ScenarioError, match=rf"x\.toml: criteria\[0\]\.abs = true: {quantity} is never negative.*"
                                            r"roll_deg"):
        parse_scenario({"duration": 10.0, "criteria": [{"quantity": quantity, "below": 1.0, "abs": True}]}, "x.toml")


def test_abs_must_be_true_or_false():
    with pytest.raises(ScenarioError, match=r"criteria\[0\]\.abs = 1: expected true"):
        parse_scenario({"duration": 10.0, "criteria": [{"quantity": "roll_deg", "below": 1.0, "abs": 1}]}, "x.toml")
    (r,) = judge([{"quantity": "roll_deg", "below": 30.0, "abs": False}], [state(phi=math.radians(-89.0))])
    assert r["passed"]                                            # abs = false: signed, as without it


def test_a_toml_criterion_with_abs_reads_and_is_documented():
    import tomllib
    from pathlib import Path

    sc = parse_scenario(tomllib.loads('duration = 10\n[[criteria]]\nquantity = "roll_deg"\nabs = true\nbelow = 30\n'),
                        "x.toml")
    assert sc.criteria[0].abs and sc.criteria[0].describe() == "final |roll_deg| < 30 deg"
    readme = (Path(__file__).resolve().parents[2] / "README.md").read_text()
    assert "abs = true" in readme and "signed" in readme
