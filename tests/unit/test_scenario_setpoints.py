"""A scenario's set-points are what its author wrote, never a silent 0: the first command
in a mode gives every set-point of that mode no earlier command set; a heading is within
one turn either way; and a --duration too short for the scenario says the one it needs,
whichever of its checks finds the first time past the new end."""
from __future__ import annotations

import math
import tomllib
from pathlib import Path

import pytest

from services.base.scenario import DEFAULT_SCENARIO, Envelope, ScenarioError, load_scenario, parse_scenario

ROOT = Path(__file__).resolve().parents[2]


def sc(text: str):
    return parse_scenario(tomllib.loads(text), "x.toml")


# --- 1: the first command in a mode gives its set-points --------------------------------
def test_an_auto_command_without_its_speed_is_refused_naming_it():
    """Before: taken, speed 0: 'hil up: OK (exit 0) ... final: depth 0.30 m, speed 0.12 m/s'."""
    with pytest.raises(ScenarioError) as e:
        sc("duration = 60\n[[commands]]\nt = 0\nmode = 'auto'\nheading_deg = 0\ndepth = 3.0\n")
    assert str(e.value) == ("x.toml: commands[0]: mode 'auto' uses heading_deg, depth and speed; "
                            "speed is not given (no earlier command set it)")
    with pytest.raises(ScenarioError) as e:
        sc("duration = 60\n[[commands]]\nt = 0\nmode = 'auto'\ndepth = 3.0\n")
    assert str(e.value) == ("x.toml: commands[0]: mode 'auto' uses heading_deg, depth and speed; "
                            "heading_deg and speed are not given (no earlier command set them)")


def test_a_manual_command_without_its_fins_is_refused_naming_them():
    with pytest.raises(ScenarioError) as e:
        sc("duration = 60\n[[commands]]\nt = 0\nmode = 'idle'\n[[commands]]\nt = 2\nmode = 'manual'\nprop_rps = 5\n")
    assert str(e.value) == ("x.toml: commands[1]: mode 'manual' uses delta_r_deg, delta_e_deg and prop_rps; "
                            "delta_r_deg and delta_e_deg are not given (no earlier command set them)")


def test_set_points_set_earlier_in_the_mode_carry_over_into_a_return_to_it():
    s = sc("duration = 60\n"
           "[[commands]]\nt = 0\nmode = 'auto'\nheading_deg = 10\ndepth = 3\nspeed = 1\n"
           "[[commands]]\nt = 10\ndepth = 4\n"                            # the mode in force: carried over
           "[[commands]]\nt = 20\nmode = 'manual'\ndelta_r_deg = 5\ndelta_e_deg = 0\nprop_rps = 10\n"
           "[[commands]]\nt = 30\nmode = 'idle'\n"
           "[[commands]]\nt = 40\nmode = 'auto'\n"                        # back in auto: its last set-points
           "[[commands]]\nt = 50\nmode = 'manual'\nprop_rps = 0\n")       # back in manual: the fins carry over
    auto = s.setpoints_at(45.0)
    assert (auto.mode, auto.depth, auto.speed) == ("auto", 4.0, 1.0)
    assert auto.heading == pytest.approx(math.radians(10))
    man = s.setpoints_at(55.0)
    assert (man.mode, man.prop_rps, man.delta_e) == ("manual", 0.0, 0.0)
    assert man.delta_r == pytest.approx(math.radians(5))


def test_an_explicit_zero_is_taken_and_idle_needs_nothing():
    s = sc("duration = 10\n[[commands]]\nt = 0\nmode = 'auto'\nheading_deg = 0\ndepth = 0\nspeed = 0\n"
           "[[commands]]\nt = 5\nmode = 'idle'\n")
    assert s.commands[0].setpoints.speed == 0.0 and s.commands[1].setpoints.mode == "idle"


def test_a_missing_initial_state_is_a_start_at_rest():
    """[initial] left out: at rest at the surface (depth None: afloat at its waterline, which
    the simulator finds), heading north, at the origin (a legitimate start)."""
    s = sc("duration = 10\n")
    assert s.initial == {"depth": None, "heading": 0.0, "speed": 0.0, "north": 0.0, "east": 0.0}


def _shipped_scenarios():
    files = [DEFAULT_SCENARIO, *sorted((ROOT / "deploy").rglob("*.toml")), *sorted((ROOT / "docs").rglob("*.toml")),
             *sorted((ROOT / "tests").rglob("*.toml"))]
    return [f for f in files if "[[commands]]" in f.read_text() or f == DEFAULT_SCENARIO]


@pytest.mark.parametrize("path", _shipped_scenarios(), ids=lambda p: str(p.relative_to(ROOT)))
def test_every_shipped_scenario_file_still_loads(path):
    assert load_scenario(path).duration > 0


def test_the_test_suites_scenario_texts_still_load():
    """The scenarios the integration tests write (their first commands give every set-point)."""
    from tests.integration import conftest
    from tests.integration import test_operator_refusals as refusals

    for text in (conftest.SHORT_DIVE.format(duration=30.0), refusals.SCENARIO, refusals.PLAN_A, refusals.PLAN_B):
        assert parse_scenario(tomllib.loads(text), "t.toml").commands


# --- 2: headings within one turn --------------------------------------------------------
@pytest.mark.parametrize("value", ["1e300", "720", "-360.5"])
def test_a_heading_beyond_one_turn_is_refused_in_initial_and_in_a_command(value):
    shown = f"{float(value):g}"
    want = "must be within [-360, 360] deg (a heading: at most one turn either way)"
    with pytest.raises(ScenarioError) as e:
        sc(f"duration = 10\n[initial]\nheading_deg = {value}\n")
    assert str(e.value) == f"x.toml: initial.heading_deg = {shown}: {want}"
    with pytest.raises(ScenarioError) as e:
        sc(f"duration = 10\n[[commands]]\nt = 0\nmode = 'auto'\nheading_deg = {value}\ndepth = 1\nspeed = 1\n")
    assert str(e.value) == f"x.toml: commands[0].heading_deg = {shown}: {want}"


def test_headings_within_one_turn_are_taken_and_wrapped():
    s = sc("duration = 10\n[initial]\nheading_deg = -360\n"
           "[[commands]]\nt = 0\nmode = 'auto'\nheading_deg = 360\ndepth = 1\nspeed = 1\n"
           "[[commands]]\nt = 1\nheading_deg = 270\n")
    assert s.initial["heading"] == pytest.approx(0.0, abs=1e-12)
    assert s.commands[0].setpoints.heading == pytest.approx(0.0, abs=1e-12)
    assert s.commands[1].setpoints.heading == pytest.approx(-math.pi / 2)


def test_a_typed_and_a_bus_heading_beyond_one_turn_are_refused_too():
    from services.base.role import parse_operator_line
    from services.controller_proxy.reference import Setpoints

    with pytest.raises(ValueError, match=r"heading = 1e\+300: must be within \[-360, 360\] deg"):
        parse_operator_line("auto heading=1e300 depth=1 speed=1", Setpoints())
    e = Envelope.of()
    assert e.command_fault({"heading": math.radians(359.0)}) is None
    assert e.command_fault({"heading": math.radians(400.0)}).startswith(
        "heading = 400 deg: must be within [-360, 360] deg")


# --- 3: a --duration too short names the one the scenario needs ------------------------------
@pytest.mark.parametrize("duration, first", [
    (20.0, "commands[1].t = 30: after the end of the run (duration = 20 s)"),      # a command first
    (40.0, "criteria[1].after = 55: after the end of the run (duration = 40 s)"),  # a criterion first
])
def test_a_short_duration_says_what_the_default_scenario_needs_whichever_check_fails(duration, first):
    s = load_scenario()
    with pytest.raises(ScenarioError) as e:
        s.with_duration(duration, f"the default scenario with --duration {duration:g}")
    assert str(e.value) == (f"the default scenario with --duration {duration:g}: {first}; this scenario needs "
                            "--duration 55 or more (or no --duration: its own is 70 s)")


def test_a_short_duration_found_at_a_fault_says_it_too():
    s = sc("duration = 100\n[[commands]]\nt = 0\nmode = 'auto'\nheading_deg = 0\ndepth = 1\nspeed = 1\n"
           "[[faults]]\nt_s = 80\ntarget = 'gps'\nkind = 'dropout'\n"
           "[[criteria]]\nquantity = 'depth'\nafter = 20\nbelow = 5\n")
    with pytest.raises(ScenarioError) as e:
        s.with_duration(50.0, "s.toml with --duration 50")
    assert str(e.value) == ("s.toml with --duration 50: faults[0].t_s = 80: after the end of the run (duration = 50 s); "
                            "this scenario needs --duration 80 or more (or no --duration: its own is 100 s)")
    assert s.with_duration(80.0, "s.toml").duration == 80.0 and s.with_duration(500.0, "s.toml").duration == 500.0


def test_hil_up_says_it_for_every_too_short_duration(capsys, tmp_path, monkeypatch):
    """hil up, before any role starts: the hint whichever check fails first."""
    import logging

    from services import cli

    monkeypatch.setenv("HIL_RUNS_DIR", str(tmp_path))
    root = logging.getLogger()
    handlers, level = root.handlers[:], root.level
    try:
        for duration, first in ((20.0, "commands[1].t = 30"), (40.0, "criteria[1].after = 55")):
            assert cli.main(["up", "--headless", "--duration", f"{duration:g}", "--run-dir", str(tmp_path / "rd")]) == 2
            err = capsys.readouterr().err
            assert f"with --duration {duration:g}: {first}: after the end of the run" in err, err
            assert "this scenario needs --duration 55 or more (or no --duration: its own is 70 s)" in err, err
    finally:
        root.handlers[:] = handlers
        root.setLevel(level)
