"""Scenario files and deploy configs: parsing, errors that name the field,
and the pass criteria's judgement."""
from __future__ import annotations

import math
import time
import re
import tomllib
from pathlib import Path

import pytest

from services.base.deploy import ConfigError, load_deploy, parse_deploy
from services.simulator.vehicle import DEFAULT_VEHICLE
from services.base.scenario import (DEFAULT_SCENARIO, CriteriaEvaluator, ScenarioError, load_scenario,
                                    parse_scenario)


def doc(text: str) -> dict:
    return tomllib.loads(text)


BASE = """
duration = 20.0
[[commands]]
t = 0.0
mode = "auto"
depth = 5.0
heading_deg = 0.0
speed = 1.0
[[commands]]
t = 10.0
heading_deg = 90.0
"""


def test_default_scenario_dives_and_turns():
    sc = load_scenario()
    assert sc.path == str(DEFAULT_SCENARIO)
    depths = {c.setpoints.depth for c in sc.commands}
    headings = {round(math.degrees(c.setpoints.heading)) for c in sc.commands}
    assert 5.0 in depths and len(headings) >= 2
    assert sc.criteria


def test_setpoints_persist_between_commands():
    sc = parse_scenario(doc(BASE))
    sp = sc.setpoints_at(15.0)
    assert sp.mode == "auto" and sp.depth == 5.0 and sp.speed == 1.0
    assert sp.heading == pytest.approx(math.pi / 2)
    assert sc.setpoints_at(5.0).heading == 0.0


@pytest.mark.parametrize("text, match", [
    ("duration = -1", r"duration = -1: expected a number > 0"),
    ("", r"duration is missing"),
    ("duration = 10\n[[commands]]\nt = 0\nmode = 'cruise'", r"commands\[0\]\.mode = 'cruise': expected one of idle, auto, manual"),
    ("duration = 10\n[[commands]]\nt = 0\ndepth = 'deep'", r"commands\[0\]\.depth = 'deep': expected a finite number"),
    ("duration = 10\n[[commands]]\nt = 5\n[[commands]]\nt = 1", r"commands\[1\]\.t = 1: commands must be in time order"),
    ("duration = 10\n[[commands]]\nt = 50", r"commands\[0\]\.t = 50: after the end of the run"),
    ("duration = 10\n[[commands]]\nt = 0\nrudder = 3", r"commands\[0\]\.rudder: unknown key"),
    ("duration = 10\n[initial]\ndepth = -2", r"initial\.depth = -2"),
    ("duration = 10\n[initial]\nyaw = 2", r"initial\.yaw: unknown key"),
    ("duration = 10\n[[criteria]]\nquantity = 'altitude'\nbelow = 1", r"criteria\[0\]\.quantity = 'altitude'"),
    ("duration = 10\n[[criteria]]\nquantity = 'depth'\nwithin = 1", r"criteria\[0\]\.of is missing"),
    ("duration = 10\n[[criteria]]\nquantity = 'depth'", r"criteria\[0\]: expected exactly one of"),
    ("duration = 10\n[[criteria]]\nquantity = 'depth'\nbelow = 1\nafter = 30", r"criteria\[0\]\.after = 30"),
    ("duration = 10\nspeed = 3", r"unknown key 'speed'"),
])
def test_bad_scenarios_name_the_field(text, match):
    with pytest.raises(ScenarioError, match=match):
        parse_scenario(doc(text), "x.toml")


def test_bad_file_and_bad_toml(tmp_path):
    with pytest.raises(ScenarioError, match="cannot read scenario file"):
        load_scenario(tmp_path / "missing.toml")
    p = tmp_path / "bad.toml"
    p.write_text("duration = = 3")
    with pytest.raises(ScenarioError, match=r"bad.toml: not valid TOML"):
        load_scenario(p)


def state(t, z=0.0, psi=0.0, speed=1.0):
    return {"t": t, "k": int(t * 100), "z": z, "psi": psi, "speed": speed, "u": speed, "theta": 0.0,
            "phi": 0.0, "x": 0.0, "y": 0.0, "prop_rps": 7.0}


def test_criteria_final_within_and_after_below():
    sc = parse_scenario(doc(BASE + """
[[criteria]]
quantity = "depth"
of = 5.0
within = 0.5
[[criteria]]
quantity = "heading_error_deg"
after = 15.0
below = 5.0
"""))
    ev = CriteriaEvaluator(sc)
    for i in range(21):
        t = float(i)
        ev.feed(state(t, z=min(5.2, t * 0.5), psi=math.radians(88.0 if t >= 15 else 0.0)))
    res = ev.finish()
    assert [r["passed"] for r in res] == [True, True]
    assert res[0]["value"] == pytest.approx(5.2)
    assert res[1]["samples"] == 6 and res[1]["value"] == pytest.approx(2.0)
    assert res[0]["criterion"] == "final depth within 0.5 m of 5"

    ev = CriteriaEvaluator(sc)
    for i in range(21):
        t = float(i)
        psi = 80.0 if t == 17 else 89.0     # one excursion of 10 deg after t = 15 fails it
        ev.feed(state(t, z=4.0, psi=math.radians(psi)))
    res = ev.finish()
    assert [r["passed"] for r in res] == [False, False]
    assert res[1]["value"] == pytest.approx(10.0)


def test_criteria_without_samples_fail():
    sc = parse_scenario(doc(BASE + "[[criteria]]\nquantity = 'depth'\nbelow = 1\n"))
    assert CriteriaEvaluator(sc).finish()[0]["passed"] is False


def test_heading_within_wraps():
    sc = parse_scenario(doc("duration = 1\n[[criteria]]\nquantity = 'heading_deg'\nof = 359\nwithin = 3\n"))
    ev = CriteriaEvaluator(sc)
    ev.feed(state(1.0, psi=math.radians(1.0)))
    assert ev.finish()[0]["passed"]


def test_shipped_deploy_configs_load():
    d = load_deploy()
    assert d.rate == 100.0 and d.clock in ("realtime", "lockstep")
    assert set(d.start) >= {"simulator", "controller_proxy", "platform", "interface", "base"}
    lab = load_deploy(load_deploy().path.replace("local.toml", "lab.toml"))
    assert lab.hosts and all(e["roles"] for e in lab.hosts.values())
    # the lab's external controller gets every node's messages, not the actuator node's alone
    from protocols.wire import load_profile
    prof = load_profile("pirajuba", overrides=lab.role("controller_proxy")["wire"]["endpoints"])
    assert {n: e.remote[0] for n, e in prof.endpoints.items()} == {n: "192.168.10.50" for n in prof.endpoints}


@pytest.mark.parametrize("text, match", [
    ("[clock]\nmode = 'fast'", r"clock\.mode = 'fast': expected one of realtime, lockstep"),
    ("[clock]\nrate = 0", r"clock\.rate = 0: expected a number > 0"),
    ("[failsafe]\npropeller = 'reverse'", r"failsafe\.propeller = 'reverse'"),
    ("[roles]\nstart = ['simulator', 'autopilot']", r"roles\.start: unknown role 'autopilot'"),
    ("[hosts.a]\naddress = 3\nroles = ['base']", r"hosts\.a\.address = 3"),
    ("colour = 'red'", r"unknown key 'colour'"),
    ("[supervisor]\nnice_followers = 40", r"supervisor\.nice_followers = 40: expected an integer 0\.\.19"),
    ("[supervisor]\nnice_followers_lockstep = -1", r"supervisor\.nice_followers_lockstep = -1: expected an integer 0\.\.19"),
    ("[clock]\nlow_latency = 'yes'", r"clock\.low_latency = 'yes': expected true or false"),
    ("[clock]\nlockstep_cpu_dma_latency = 1", r"clock\.lockstep_cpu_dma_latency = 1: expected true or false"),
    ("[clock]\nlockstep_dma = false", r"clock\.lockstep_dma: unknown key; expected mode, rate, low_latency, "
                                      r"lockstep_cpu_dma_latency, lockstep_timeout, health_interval"),
    ("[roles]\nstart = ['simulator', 'base', 'simulator']", r"roles\.start: 'simulator' more than once"),
    ("seed = -1", r"seed = -1: expected an integer >= 0"),
    # role tables: a misspelt key was ignored (transprot: the real controller bypassed; lnk:
    # the real platform dropped for the model), now named
    ("[controller_proxy]\ntransprot = 'wire'", r"controller_proxy\.transprot: unknown key; expected one of "
                                               r"transport, gains, wire, args, headless_args"),
    ("[platform]\nlnk = {}", r"platform\.lnk: unknown key; expected one of limits, washout, rate, link"),
    ("[simulator]\nclock = 'lockstep'", r"simulator\.clock: unknown key; expected one of args, headless_args"),
    ("[interface]\narg = []", r"interface\.arg: unknown key"),
    ("[simulator]\nargs = 5", r"simulator\.args = 5: expected a list of arguments"),
    ("[interface]\nargs = '--web'", r"interface\.args = '--web': expected a list of arguments"),
    ("[hosts.a]\naddress = 'h1'\nport = 65535\nroles = ['simulator', 'controller_proxy']",
     r"hosts\.a\.port = 65535: its 2th role, controller_proxy, would listen on port 65536"),
    # lab manifests: a role on two hosts (the later won), two hosts on one port
    ("[hosts.a]\naddress = 'h1'\nroles = ['platform']\n[hosts.b]\naddress = 'h2'\nroles = ['platform']",
     r"hosts\.b\.roles: platform is on hosts\.a too"),
    ("[hosts.a]\naddress = 'h1'\nport = 9000\nroles = ['base']\n[hosts.b]\naddress = 'h1'\nport = 9000\n"
     "roles = ['platform']", r"hosts\.b: platform would listen on h1:9000, where hosts\.a's base listens"),
    ("[hosts.a]\naddress = 'h1'\nport = 9000\nroles = ['simulator', 'controller_proxy']\n[hosts.b]\n"
     "address = 'h1'\nport = 9001\nroles = ['platform']", r"platform would listen on h1:9001, where hosts\.a's "
                                                         r"controller_proxy listens"),
])
def test_bad_deploy_configs_name_the_key(text, match):
    with pytest.raises(ConfigError, match=match):
        parse_deploy(doc(text), "cfg.toml")


def test_a_deploy_files_vehicle_file_is_named_as_the_deploy_files(tmp_path):
    f = tmp_path / "d.toml"
    f.write_text('vehicle_file = "nope.toml"\n')
    with pytest.raises(ConfigError, match=r"d\.toml: vehicle_file = 'nope.toml': no such file"):
        load_deploy(f)
    # a vehicle file that is there but wrong: blamed on the deploy file's key, not on a scenario
    bad = tmp_path / "v.toml"
    bad.write_text(Path(DEFAULT_VEHICLE).read_text().replace("\nmass = ", "\nmass = -3 #", 1))
    f.write_text(f'vehicle_file = "{bad}"\n')
    d = load_deploy(f)
    with pytest.raises(ScenarioError, match=r"^the deploy file's vehicle_file: .*v\.toml: \[mass\.mass\] = -3"):
        load_scenario(DEFAULT_SCENARIO, vehicle_file=d.vehicle_file)


def test_a_deploy_file_not_in_utf8_is_named(tmp_path):
    f = tmp_path / "c.toml"
    f.write_bytes(b"\xff\xfe\x00")
    with pytest.raises(ConfigError, match=r"c\.toml: not a text file in UTF-8"):
        load_deploy(f)


def test_the_interface_keys_a_deploy_file_takes_are_those_it_reads():
    from services.base.deploy import ROLE_KEYS
    from services.interface.role import _DEFAULTS

    assert set(ROLE_KEYS["interface"]) == set(_DEFAULTS)


def test_lab_manifest_gives_each_role_its_endpoint():
    from services.base.common import lab_options

    lab = load_deploy(load_deploy().path.replace("local.toml", "lab.toml"))
    a = lab_options(lab, "simulator")
    b = lab_options(lab, "controller_proxy")
    assert a.listen == ["tcp/192.168.10.10:7447"] and b.listen == ["tcp/192.168.10.10:7448"]
    assert "tcp/192.168.10.10:7448" in a.connect and a.listen[0] not in a.connect
    assert "tcp/192.168.10.20:7447" in a.connect


def test_a_wire_profile_path_is_the_deploy_files_neighbour(tmp_path, monkeypatch):
    """As vehicle_file: 'profdir/myprof' in lab/c.toml is lab/profdir/myprof from any directory."""
    import shutil

    from protocols.wire import load_profile
    from protocols.wire.profile import PROFILES_DIR

    lab = tmp_path / "lab"
    shutil.copytree(PROFILES_DIR / "pirajuba", lab / "profdir" / "myprof")
    cfg = lab / "c.toml"
    cfg.write_text("[controller_proxy]\ntransport = 'wire'\n[controller_proxy.wire]\nprofile = 'profdir/myprof'\n")
    monkeypatch.chdir(tmp_path)                      # not the deploy file's directory
    d = load_deploy(cfg)
    assert d.role("controller_proxy")["wire"]["profile"] == str(lab / "profdir" / "myprof")
    assert load_profile(d.role("controller_proxy")["wire"]["profile"]).name == "pirajuba"
    cfg.write_text("[controller_proxy.wire]\nprofile = 'pirajuba'\n")     # a shipped name stays a name
    assert load_deploy(cfg).role("controller_proxy")["wire"]["profile"] == "pirajuba"


def test_a_role_on_no_host_of_a_lab_manifest_is_an_error_not_the_well_known_ports():
    import argparse

    from services.base.common import zenoh_options

    lab = parse_deploy(doc("[hosts.a]\naddress = '192.168.10.10'\nroles = ['simulator', 'controller_proxy']"),
                       "lab.toml")
    args = argparse.Namespace(zenoh=None, listen=None, connect=None)
    assert zenoh_options(args, lab, "simulator").listen == ["tcp/192.168.10.10:7447"]
    with pytest.raises(ValueError, match=r"lab\.toml: hosts: no host runs base"):
        zenoh_options(args, lab, "base")
    rec = zenoh_options(args, lab, "recorder")          # hil record in the lab: it visits every role
    # it listens on a port of its own too, on this machine's address towards the lab, where the lab's
    # other tools link to it (session.tool_listen_towards)
    from services.runtime.session import tool_listen_towards
    assert rec.listen == [tool_listen_towards("192.168.10.10")] and rec.listen[0].endswith(":0")
    assert rec.connect == ["tcp/192.168.10.10:7447", "tcp/192.168.10.10:7448"]


def test_operator_line_sets_points_in_degrees_and_refuses_bad_words():
    from services.base.role import parse_operator_line
    from services.controller_proxy.reference import Setpoints

    sp = parse_operator_line("auto depth=5 heading=90 speed=1.2", Setpoints())
    assert (sp.mode, sp.depth, sp.speed) == ("auto", 5.0, 1.2)
    assert sp.heading == pytest.approx(math.pi / 2)
    sp2 = parse_operator_line("heading=45", sp)           # the rest carries over
    assert sp2.depth == 5.0 and sp2.heading == pytest.approx(math.pi / 4)
    m = parse_operator_line("manual rudder=5 rps=12", sp2)
    assert m.mode == "manual" and m.delta_r == pytest.approx(math.radians(5)) and m.prop_rps == 12.0
    for bad, match in (("auto depth=deep", r"depth='deep': expected a number"),
                       ("auto altitude=3", r"'altitude': unknown key"),
                       ("hover", r"'hover': expected key=value"),
                       ("auto speed=nan", r"expected a finite number")):
        with pytest.raises(ValueError, match=match):
            parse_operator_line(bad, sp)


def test_status_line_shows_depth_heading_speed_and_roles():
    from services.base.role import status_line

    s = {"t": 12.34, "z": 3.21, "psi": math.radians(-90), "speed": 1.0, "failsafe": False}
    line = status_line(s, {"simulator", "base"})
    assert "depth   3.21 m" in line and "heading  270.0 deg" in line and "speed  1.00 m/s" in line
    assert "sim" in line and "ctl" not in line and "---" in line
    assert "FAILSAFE" in status_line(dict(s, failsafe=True), set())
    assert "heading    0.0 deg" in status_line(dict(s, psi=-1e-9), set())     # not 360.0
    # a realtime simulator's missed deadlines so far, from its health; none said in lockstep
    assert status_line(s, set(), {"pace": "wall", "overruns": 3}).endswith("overruns 3")
    assert "overruns" not in status_line(s, set(), {"pace": "steps", "overruns": 3})
    assert "overruns" not in line


def test_a_roles_presence_log_is_silent_about_its_own_token(mesh, caplog):
    import logging

    from services.base.common import PresenceLog
    from services.runtime.node import Node

    m = mesh(["base", "simulator"])
    log = logging.getLogger("test.presence")
    with Node("base", zenoh=m.options("base"), announce="later") as a:
        pl = PresenceLog(a, log)
        a.announce()
        with Node("simulator", zenoh=m.options("simulator")):
            assert a.wait_for(["simulator"], 10)
            with caplog.at_level(logging.INFO, logger="test.presence"):
                time.sleep(0.1)
                pl.poll()
    assert "presence: simulator up" in caplog.text and "presence: base up" not in caplog.text


# --- bounds on the initial state and on the commands (timed and typed) ----------
@pytest.mark.parametrize("key, value, rng", [
    ("speed", "1000", r"\[-1.1, 3.3\] m/s"),
    ("speed", "1e9", r"\[-1.1, 3.3\] m/s"),
    ("speed", "-5", r"\[-1.1, 3.3\] m/s"),
    ("depth", "150", r"\[0, 99\] m"),
    ("depth", "-2", r"\[0, 99\] m"),
    ("north", "1e6", r"\[-10000, 10000\] m"),
    ("east", "-2e4", r"\[-10000, 10000\] m"),
])
def test_initial_state_outside_the_vehicle_envelope_is_refused_with_the_range(key, value, rng):
    shown = f"{float(value):g}"
    with pytest.raises(ScenarioError, match=rf"^x\.toml: initial\.{key} = {re.escape(shown)}: must be within {rng}"):
        parse_scenario(doc(f"duration = 10\n[initial]\n{key} = {value}\n"), "x.toml")


def test_initial_state_at_the_envelope_edges_is_taken_and_heading_wrapped():
    # (a heading beyond one turn is refused since headings are bounded to +-360 deg: 270, not 450)
    sc = parse_scenario(doc("duration = 10\n[initial]\nspeed = 3.0\ndepth = 99\nheading_deg = 270\n"))
    assert sc.initial["speed"] == 3.0 and sc.initial["depth"] == 99.0
    assert sc.initial["heading"] == pytest.approx(-math.pi / 2)
    assert parse_scenario(doc("duration = 10\n[initial]\nspeed = -1.0\n")).initial["speed"] == -1.0


@pytest.mark.parametrize("depth", [5.0, 2.0])
def test_initial_depth_at_or_below_the_seabed_is_refused_naming_both(depth):
    text = f"duration = 10\n[environment]\nseabed_depth_m = 2\n[initial]\ndepth = {depth}\n"
    with pytest.raises(ScenarioError, match=rf"x\.toml: initial\.depth = {depth:g}: at or below the seabed "
                                            r"\(environment\.seabed_depth_m = 2\)"):
        parse_scenario(doc(text), "x.toml")
    ok = parse_scenario(doc("duration = 10\n[environment]\nseabed_depth_m = 2\n[initial]\ndepth = 1.5\n"))
    assert ok.initial["depth"] == 1.5 and ok.environment == {"seabed_depth_m": 2}


def test_commanded_depth_below_the_seabed_and_a_bad_seabed_are_refused():
    with pytest.raises(ScenarioError, match=r"commands\[1\]\.depth = 25: at or below the seabed "
                                            r"\(environment\.seabed_depth_m = 20\)"):
        parse_scenario(doc("duration = 10\n[environment]\nseabed_depth_m = 20\n"
                           "[[commands]]\nt = 0\nmode = 'auto'\ndepth = 5\nheading_deg = 0\nspeed = 1\n"
                           "[[commands]]\nt = 1\ndepth = 25\n"), "x.toml")
    with pytest.raises(ScenarioError, match=r"environment\.seabed_depth_m = 'deep': expected a finite number"):
        parse_scenario(doc("duration = 10\n[environment]\nseabed_depth_m = 'deep'\n"), "x.toml")


@pytest.mark.parametrize("key, value, rng", [
    ("delta_r_deg", 500, r"\[-30, 30\] deg"),
    ("delta_e_deg", -31, r"\[-30, 30\] deg"),
    ("prop_rps", -900, r"\[-25, 25\] 1/s"),
    ("depth", -50, r"\[0, 99\] m"),
    ("speed", 99, r"\[0, 3.3\] m/s"),
    ("speed", -0.5, r"\[0, 3.3\] m/s"),
])
def test_timed_command_outside_its_bound_is_refused_with_the_range(key, value, rng):
    with pytest.raises(ScenarioError, match=rf"x\.toml: commands\[0\]\.{key} = {value:g}: must be within {rng}"):
        parse_scenario(doc(f"duration = 10\n[[commands]]\nt = 0\nmode = 'manual'\n{key} = {value}\n"), "x.toml")


def test_typed_commands_obey_the_scenario_rules_whole_or_not_at_all():
    from services.base.role import parse_operator_line
    from services.controller_proxy.reference import Setpoints

    sp = parse_operator_line("auto depth=5 heading=90 speed=1", Setpoints())
    for line, parts in (
            ("manual rudder=500 rps=-900", [r"rudder = 500: must be within \[-30, 30\] deg",
                                            r"rps = -900: must be within \[-25, 25\] 1/s"]),
            ("auto depth=-50 speed=99 heading=720", [r"depth = -50: must be within \[0, 99\] m",
                                                     r"speed = 99: must be within \[0, 3.3\] m/s",
                                                     # (a heading beyond one turn is refused, as in a
                                                     # scenario: before, 720 was wrapped to 0)
                                                     r"heading = 720: must be within \[-360, 360\] deg"])):
        with pytest.raises(ValueError) as e:
            parse_operator_line(line, sp)
        for part in parts:
            assert re.search(part, str(e.value)), (line, str(e.value))
    # the same message as a scenario's timed command with the same value (shared code)
    with pytest.raises(ScenarioError) as sc_err:
        parse_scenario(doc("duration = 10\n[[commands]]\nt = 0\nmode = 'manual'\ndelta_r_deg = 500\n"), "x.toml")
    with pytest.raises(ValueError) as typed_err:
        parse_operator_line("manual rudder=500", sp)
    assert str(sc_err.value).split(" = ", 1)[1] == str(typed_err.value).split(" = ", 1)[1]
    # heading normalised exactly as a scenario normalises it; the rest carries over
    h = parse_operator_line("heading=270", sp)
    sc = parse_scenario(doc("duration = 10\n[[commands]]\nt = 0\nmode = 'auto'\nheading_deg = 270\n"
                            "depth = 2\nspeed = 1\n"))
    assert h.heading == sc.commands[0].setpoints.heading == pytest.approx(-math.pi / 2) and h.depth == 5.0
    # the edges of the ranges are taken
    m = parse_operator_line("manual rudder=-30 elevator=30 rps=-25", sp)
    assert m.delta_r == pytest.approx(math.radians(-30)) and m.prop_rps == -25.0
    # with the scenario's seabed known, a typed depth below it is refused too
    with pytest.raises(ValueError, match=r"depth = 30: at or below the seabed"):
        parse_operator_line("auto depth=30", sp, seabed=20.0)


def test_the_envelope_comes_from_the_vehicle_file(tmp_path):
    """Scenario bounds are the vehicle's data: Pirajuba's numbers from its TOML and its
    model, and another vehicle file gives other bounds (a scenario naming it, or the
    deploy file's vehicle_file)."""
    import numpy as np

    from services.base import scenario as S
    from services.simulator.vehicle import DEFAULT_VEHICLE

    e = S.Envelope.of()
    assert e.fin_max_deg == pytest.approx(30.0) and e.prop_rps_max == pytest.approx(25.0)
    assert 99.0 <= e.depth_max < 100.0                  # 11 bar absolute of sea water
    assert 3.2 < e.speed_ahead < 3.4 and 0.95 < e.speed_astern < 1.15
    assert np.isfinite(e.speed_ahead) and S.Envelope.of(DEFAULT_VEHICLE) is e    # cached
    # a vehicle with a 40 deg fin stop and a slower motor
    text = DEFAULT_VEHICLE.read_text()
    other = text.replace("max_angle_deg = 30.0", "max_angle_deg = 40.0")
    other = re.sub(r"(?m)^max_rpm = [0-9.]+", "max_rpm = 900.0", other)
    assert other != text and "max_rpm = 900.0" in other
    (tmp_path / "other.toml").write_text(other)
    o = S.Envelope.of(tmp_path / "other.toml")
    assert o.fin_max_deg == pytest.approx(40.0) and o.prop_rps_max == pytest.approx(15.0)
    assert o.speed_ahead < e.speed_ahead
    cmd = "duration = 10\n[[commands]]\nt = 0\nmode = 'manual'\ndelta_r_deg = 35\ndelta_e_deg = 0\nprop_rps = 0\n"
    (tmp_path / "sc.toml").write_text(cmd)
    with pytest.raises(S.ScenarioError, match=r"delta_r_deg = 35: must be within \[-30, 30\] deg"):
        S.load_scenario(tmp_path / "sc.toml")
    assert S.load_scenario(tmp_path / "sc.toml", vehicle_file=str(tmp_path / "other.toml")).commands
    (tmp_path / "sc2.toml").write_text('vehicle = "other.toml"\n' + cmd)
    assert S.load_scenario(tmp_path / "sc2.toml").commands     # the vehicle beside the scenario


def test_a_bus_command_outside_the_envelope_names_every_bad_field():
    """Envelope.command_fault: the controller_proxy's check of a COMMAND sample (SI,
    radians) from whoever published it; the fins' stop given in degrees holds in
    radians too."""
    from services.base.scenario import Envelope

    e = Envelope.of()
    ok = {"mode": "manual", "heading": 3.0, "depth": 5.0, "speed": 1.0, "delta_r": math.radians(30),
          "delta_e": math.radians(-30), "prop_rps": -25.0}
    assert e.command_fault(ok) is None
    why = e.command_fault(dict(ok, depth=150.0, delta_e=math.radians(31), speed=-0.5))
    assert why == "; ".join([
        "depth = 150 m: must be within [0, 99] m (depth positive down, to the depth sensor's full scale)",
        "speed = -0.5 m/s: must be within [0, 3.3] m/s (pirajuba's envelope: 3.3 m/s at full power ahead; "
        "auto steers ahead only)",
        "delta_e = 31 deg: must be within [-30, 30] deg (the fins' mechanical stop)"])
    assert "prop_rps = 26 1/s" in e.command_fault(dict(ok, prop_rps=26.0))


def test_the_ledger_lists_each_refusal_once_with_its_reason():
    from services.controller_proxy.operator import KEEP, OperatorLedger, refusal_of

    led = OperatorLedger()
    good = {"mode": "auto", "depth": 5.0, "t": 0.0, "seq": 0}
    bad = {"mode": "auto", "depth": 500.0, "t": 2.0, "seq": 1}
    assert not led.known(good)
    led.take(good)
    led.refuse(bad, "depth too deep")
    assert led.known(dict(good, seq=7)) and led.known(dict(bad, seq=8))     # a re-sent plan: seen
    assert not led.known(dict(bad, t=3.0))
    cfg = led.config()
    assert (cfg["operator_commands"], cfg["operator_refused"]) == (1, 1)
    assert refusal_of(cfg, 2.0, {"mode": "auto", "depth": 500.0}) == "depth too deep"
    assert refusal_of(cfg, 2.0, {"mode": "auto", "depth": 5.0}) is None       # another command at that t
    assert refusal_of(cfg, 0.0, {"mode": "auto", "depth": 5.0}) is None       # the taken one
    assert refusal_of(None, 2.0, {}) is None and refusal_of({"operator_refusals": ["x", {"t": "?"}]}, 2.0, {}) is None
    for i in range(KEEP + 5):
        led.refuse({"mode": "auto", "t": 10.0 + i}, f"r{i}")
    assert len(led.config()["operator_refusals"]) == KEEP and led.refused == KEEP + 6
    assert led.config()["operator_refusals"][-1]["why"] == f"r{KEEP + 4}"


def test_a_refused_command_with_a_lower_seq_starts_no_session():
    """A command the proxy refuses (a forged or broken one, seq 0) used to start a new
    operator session first, dropping the plan in force: refused, yet half-applied."""
    from services.controller_proxy.operator import OperatorLedger

    led = OperatorLedger()
    plan = [{"mode": "auto", "depth": 5.0, "t": 0.0, "seq": 0}, {"mode": "auto", "heading": 1.0, "t": 30.0, "seq": 1}]
    for c in plan:
        assert not led.new_session(c)
        led.take(c)
    forged = {"mode": "warp", "t": 0.0, "seq": 0}
    assert not led.new_session(forged, valid=False)          # refused: no session change ...
    led.refuse(forged, "mode 'warp'")
    cfg = led.config()
    assert cfg["operator_commands"] == 2 and cfg["operator_refused"] == 1   # ... the plan stays
    assert cfg["operator_seq"] == 0                         # (but it was read: the base's ack counts it)
    assert led.new_session({**plan[0], "seq": 1})           # a valid one going back: a restarted base
    assert led.config()["operator_commands"] == 0


@pytest.mark.parametrize("cmd, message", [
    ("t = 1\ndepth = 2.0", "commands[0]: depth = 2.0: no effect in mode 'idle' (the mode in force: give mode = ...), "
                           "which uses no set-point"),
    ("t = 1\nmode = 'auto'\ndelta_r_deg = 5", "commands[0]: delta_r_deg = 5: no effect in mode 'auto', which uses "
                                               "heading_deg, depth, speed"),
    ("t = 1\nmode = 'manual'\nheading_deg = 5", "no effect in mode 'manual', which uses delta_r_deg, delta_e_deg, "
                                                 "prop_rps"),
])
def test_a_set_point_the_mode_ignores_is_refused(cmd, message):
    """Before, the run went on and the value had no effect: a dive that never dived, exit 0."""
    with pytest.raises(ScenarioError) as e:
        parse_scenario(doc(f"duration = 10\n[[commands]]\n{cmd}\n"), "x.toml")
    assert message in str(e.value)
    # a later command in the mode in force, without mode =, is fine
    sc = parse_scenario(doc("duration = 10\n[[commands]]\nt = 0\nmode = 'auto'\ndepth = 2\nheading_deg = 0\nspeed = 1\n"
                            "[[commands]]\nt = 5\nheading_deg = 90\n"))
    assert sc.commands[1].setpoints.mode == "auto"


def test_a_typed_set_point_the_mode_ignores_is_refused():
    from services.base.role import parse_operator_line
    from services.controller_proxy.reference import Setpoints

    with pytest.raises(ValueError, match=r"rudder=5: no effect in mode 'auto', which uses heading, depth, speed"):
        parse_operator_line("auto depth=5 rudder=5", Setpoints())
    with pytest.raises(ValueError, match=r"depth=5: no effect in mode .idle., which uses no set-point \(type .auto depth=5.\)"):
        parse_operator_line("depth=5", Setpoints())


def test_a_fault_after_the_end_of_the_run_is_refused():
    with pytest.raises(ScenarioError, match=r"x\.toml: faults\[1\]\.t_s = 100: after the end of the run \(duration = 40 s\)"):
        parse_scenario(doc("duration = 40\n[[faults]]\nt_s = 5\ntarget = 'gps'\nkind = 'dropout'\n"
                           "[[faults]]\nt_s = 100\ntarget = 'gps'\nkind = 'dropout'\n"), "x.toml")


def test_latest_time_is_the_last_command_criterion_window_or_fault_start():
    from services.base.scenario import parse_scenario
    sc = parse_scenario({"duration": 100.0,
                         "commands": [{"t": 0.0, "mode": "auto", "depth": 2.0, "heading_deg": 0.0, "speed": 1.0},
                                      {"t": 40.0, "depth": 3.0}],
                         "criteria": [{"quantity": "depth", "after": 60.0, "below": 5.0}],
                         "faults": [{"t_s": 75.0, "target": "gps", "kind": "dropout"}]}, "test")
    assert sc.latest_time() == 75.0
    sc = parse_scenario({"duration": 100.0, "commands": [{"t": 0.0, "mode": "auto", "depth": 2.0, "heading_deg": 0.0,
                                                          "speed": 1.0},
                                                         {"t": 40.0, "depth": 3.0}]}, "test")
    assert sc.latest_time() == 40.0


def test_a_first_typed_command_in_a_mode_gives_every_set_point_it_uses():
    """As in a scenario: a first 'auto depth=3' would run at speed 0 and heading north."""
    from services.base.role import operator_keys, parse_operator_line
    from services.controller_proxy.reference import Setpoints

    given: set[str] = set()
    with pytest.raises(ValueError, match=r"mode 'auto' uses heading, depth, speed; heading, speed not typed yet"):
        parse_operator_line("auto depth=3", Setpoints(), given=given)
    line = "auto depth=3 heading=90 speed=1"
    sp = parse_operator_line(line, Setpoints(), given=given)
    given |= operator_keys(line)
    assert parse_operator_line("depth=5", sp, given=given).depth == 5.0      # the rest in force
    with pytest.raises(ValueError, match=r"mode 'manual' uses rudder, elevator, rps; elevator, rps not typed"):
        parse_operator_line("manual rudder=5", sp, given=given)
    assert parse_operator_line("idle", sp, given=given).mode == "idle"
