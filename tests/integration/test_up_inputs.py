"""`hil up` as a user runs it from their own directory: relative paths mean
what they meant there, inputs that cannot work are refused before any role
starts, and the tools on the same machine find the run's bus by themselves."""
from __future__ import annotations

import json
import subprocess
import sys
import time

import pytest

from tests.integration.conftest import ROOT, SHORT_DIVE, user_env, wait_until
from tests.conftest import end_tree, run

pytestmark = pytest.mark.integration


def hil_in(cwd, tmp_path, *args, timeout=60):
    # -P: as the `hil` script, the user's directory is not on the supervisor's sys.path
    return run([sys.executable, "-P", "-m", "services.cli", *args], timeout, cwd=str(cwd), env=user_env(tmp_path))


def test_relative_paths_are_the_users_directorys(tmp_path):
    """Scenario, config, run dir and report given relative to the user's directory
    (not the repository's): the roles read and write the same files hil up checked."""
    work = tmp_path / "work"
    work.mkdir()
    (work / "dive.toml").write_text(SHORT_DIVE.format(duration=6.0))
    (work / "lab.toml").write_text((ROOT / "deploy/local.toml").read_text())
    # what a user's directory may hold: a module named like the standard library's, and
    # a folder named like the wire profile; the roles use neither
    (work / "queue.py").write_text("raise ImportError('the user directory is on sys.path')\n")
    (work / "pirajuba").mkdir()
    r = hil_in(work, tmp_path, "up", "--headless", "--clock", "lockstep", "--scenario", "dive.toml",
               "--config", "lab.toml", "--run-dir", "rd", "--report", "out/report.json", timeout=120)
    assert r.returncode == 0, r.stderr[-3000:]
    rep = json.loads((work / "out/report.json").read_text())
    assert rep["ok"] and rep["final_state"] is not None and rep["scenario"]["criteria"][0]["passed"]
    assert rep["run_dir"] == str(work / "rd")
    assert (work / "rd/base-result.json").exists() and (work / "rd/simulator.log").exists()
    assert not (ROOT / "rd").exists() and not (ROOT / "out").exists()
    assert list((tmp_path / "runs").glob("up-*.json")) == []      # the run file went with the run


@pytest.mark.parametrize("case", ["duration", "placeholder", "platform", "report", "report_unwritable",
                                  "report_folder", "record_file", "rate", "platform_link", "platform_remote",
                                  "platform_stand_in_remote", "role_args"])
def test_inputs_that_cannot_work_are_refused_before_any_role_starts(tmp_path, case):
    work = tmp_path / "work"
    work.mkdir()
    cfg = (ROOT / "deploy/local.toml").read_text()
    args = ["up", "--headless"]
    if case == "duration":        # the shipped scenario's criteria start at t = 55 s
        args += ["--duration", "30"]
        want = ("with --duration 30: criteria[1].after = 55: after the end of the run (duration = 30 s); "
                "this scenario needs --duration 55 or more (or no --duration: its own is 70 s)")
    elif case == "placeholder":
        (work / "c.toml").write_text(cfg.replace('"{run_dir}/interface.rrd"', '"{rundir}/i.rrd"'))
        args += ["--config", "c.toml"]
        want = "interface.headless_args[2] = '{rundir}/i.rrd': unknown placeholder {rundir}"
    elif case == "platform":
        text = cfg.replace("roll_deg = 25.0", "roll_deg = -25.0")
        assert text != cfg
        (work / "c.toml").write_text(text)
        args += ["--config", "c.toml"]
        want = "platform.limits.roll_deg = -25.0: expected a positive number"
    elif case == "rate":          # the simulator's fixed-step RK4 would not resolve the fin servos
        args += ["--rate", "5"]
        want = "step rate 5 Hz is below pirajuba's lowest stable rate of 12.1 Hz"
    elif case == "platform_link":       # (was found only when the platform role started: exit 3)
        (work / "c.toml").write_text(cfg + '\n[platform.link]\nstand_in = false\nremote = "bad"\n')
        args += ["--config", "c.toml"]
        want = "platform.link: override: endpoint 'platform', remote: address 'bad' is not 'host:port'"
    elif case == "platform_remote":     # (was a run that passed, the platform's set-points going nowhere)
        (work / "c.toml").write_text(cfg + '\n[platform.link]\nstand_in = false\nremote = "999.0.0.1:5000"\n')
        args += ["--config", "c.toml"]
        want = "platform.link.remote = '999.0.0.1:5000': not an address of this network"
    elif case == "platform_stand_in_remote":   # (a remote the stand-in would silently ignore)
        (work / "c.toml").write_text(cfg + '\n[platform.link]\nremote = "127.0.0.1:5000"\n')
        args += ["--config", "c.toml"]
        want = "platform.link.remote = '127.0.0.1:5000': the real platform computer's address, used with stand_in"
    elif case == "role_args":           # (was the role's usage text, naming no file or key)
        text = cfg.replace('args = []                   # extra arguments for the interface role',
                           'args = ["--nonsense"]')
        assert text != cfg
        (work / "c.toml").write_text(text)
        args += ["--config", "c.toml"]
        want = "c.toml: interface.args = ['--nonsense']: unrecognized arguments: --nonsense"
    elif case == "report_unwritable":   # (root may write in /proc itself, but not create a file there)
        args += ["--report", "/proc/report.json"]
        want = "--report /proc/report.json: cannot write it"
    elif case == "report_folder":
        (work / "out").mkdir()
        args += ["--report", "out"]
        want = f"--report {work / 'out'}: is a folder; give a file, e.g. {work / 'out' / 'run.json'}"
    elif case == "record_file":
        (work / "run.json").write_text("{}")
        args += ["--record", "run.json"]
        want = f"--record {work / 'run.json'}: is a file, not a folder"
    else:
        (work / "afile").write_text("")
        args += ["--report", "afile/report.json"]
        want = f"--report: the directory {work / 'afile'}: is a file, not a folder"
    t0 = time.monotonic()
    r = hil_in(work, tmp_path, *args)
    assert r.returncode == 2, r.stderr[-2000:]
    assert want in r.stderr
    assert "started simulator" not in r.stderr and time.monotonic() - t0 < 30


def test_a_tool_beside_hil_up_joins_its_bus(tmp_path):
    """hil up wires its roles on free ports; hil record, given no wiring, finds the
    run's file and records the simulator's state from it."""
    work = tmp_path / "work"
    work.mkdir()
    (work / "dive.toml").write_text(SHORT_DIVE.format(duration=25.0))
    env = user_env(tmp_path)
    up = subprocess.Popen([sys.executable, "-m", "services.cli", "up", "--headless", "--scenario", "dive.toml",
                           "--run-dir", "rd", "--report", "rep.json"], cwd=str(work), env=env, start_new_session=True,
                          stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        assert wait_until(lambda: list((tmp_path / "runs").glob("up-*.json")), 40), "no run file"
        run = json.loads(next((tmp_path / "runs").glob("up-*.json")).read_text())
        assert run["pid"] == up.pid and run["endpoints"] and run["run_dir"] == str(work / "rd")
        rec = subprocess.run([sys.executable, "-m", "services.cli", "record", "--dir", "rec", "--duration", "3"],
                             cwd=str(work), env=env, capture_output=True, text=True, timeout=60)
        assert rec.returncode == 0, rec.stderr[-2000:]
        assert f"connects to the hil up run of pid {up.pid}" in rec.stderr
        echo = subprocess.run([sys.executable, "-m", "services.cli", "topic", "echo", "simulator/state", "-n", "2",
                               "--timeout", "10"], cwd=str(work), env=env, capture_output=True, text=True, timeout=60)
        assert echo.returncode == 0, echo.stderr[-2000:]
        assert echo.stdout.count("hil/pirajuba/simulator/state") == 2, echo.stdout
        from mcap.reader import make_reader

        files = list((work / "rec").glob("*.mcap"))
        assert len(files) == 1
        with open(files[0], "rb") as f:
            topics = {ch.topic for ch in make_reader(f).get_summary().channels.values()}
        assert "hil/pirajuba/simulator/state" in topics, topics
    finally:
        end_tree(up)
    assert list((tmp_path / "runs").glob("up-*.json")) == []
    # the report of the interrupted run: whole-run rates, the controller's commands at ~100 Hz
    rep = json.loads((work / "rep.json").read_text())
    assert rep["interrupted"] and rep["exit"] == 143
    assert rep["outages"] == [], rep["outages"]       # the roles stopped at the end are not outages
    cp = rep["roles"]["controller_proxy"]
    assert 20 <= cp["rate_out_run"] <= 250, cp        # ~100 Hz: wide, a loaded machine's rate
    assert rep["roles"]["simulator"]["rate_in_run"] >= 50, rep["roles"]["simulator"]


@pytest.mark.parametrize("edit, want", [
    (('transport = "wire"', 'transport = "wireless"'), "controller_proxy.transport = 'wireless': expected"),
    (('controller = "stand_in"\n', 'controller = "standin"\n'), "controller_proxy.wire.controller = 'standin'"),
    (('profile = "pirajuba"', 'profile = "nosuch"'), "controller_proxy.wire: profile file"),
    (("[controller_proxy.wire]\n", "[controller_proxy.gains]\nheading_kp = 2.0\n[controller_proxy.wire]\n"),
     "controller_proxy.gains: unknown gain 'heading_kp'"),
    (('controller = "stand_in"\n', 'controller = "external"\n[controller_proxy.wire.endpoints.actuator_node]\n'
                                   'remote = "notanaddress.invalid:5000"\n'),
     "endpoint 'actuator_node', remote notanaddress.invalid:5000: not an address"),
    (('controller = "stand_in"\n', 'controller = "stand_in"\nanswer_wait = -1.0\n'),
     "controller_proxy.wire.answer_wait = -1.0: expected a number of seconds in [0, 10]"),
    (('controller = "stand_in"\n', 'controller = "stand_in"\n[controller_proxy.wire.endpoints.actuator_node]\n'
                                   'allow = ["999.1.1.1"]\n'),
     "endpoint 'actuator_node': allow entry '999.1.1.1' is not an IP address, a network"),
    (('controller = "stand_in"\n', 'controller = "stand_in"\n[controller_proxy.wire.endpoints.actuator_node]\n'
                                   'allow = ["nosuchhost.invalid"]\n'),
     "endpoint 'actuator_node': allow entry 'nosuchhost.invalid': the host name does not resolve"),
    (('controller = "stand_in"\n', 'controller = "stand_in"\n[controller_proxy.wire.endpoints.actuator_node]\n'
                                   'max_size = 0\n'),
     "endpoint 'actuator_node': max_size = 0 is not a positive integer"),
])
def test_a_controller_proxy_table_that_cannot_work_is_refused_naming_the_file(tmp_path, edit, want):
    cfg = (ROOT / "deploy/local.toml").read_text()
    old, new = edit
    assert cfg.count(old) == 1, old
    (tmp_path / "c.toml").write_text(cfg.replace(old, new))
    r = hil_in(tmp_path, tmp_path, "up", "--headless", "--config", "c.toml")
    assert r.returncode == 2, r.stderr[-2000:]
    assert f"{tmp_path / 'c.toml'}: " in r.stderr and want in r.stderr, r.stderr
    assert "started simulator" not in r.stderr


def test_a_vehicle_named_in_a_scenario_is_found_beside_it(tmp_path):
    """vehicle = "myveh.toml" in a scenario file: the file next to the scenario, for
    hil up's check and for the simulator alike, wherever hil up is started."""
    sc_dir = tmp_path / "scenarios"
    sc_dir.mkdir()
    veh = (ROOT / "services/simulator/vehicles/pirajuba.toml").read_text()
    (sc_dir / "myveh.toml").write_text(veh)
    (sc_dir / "dive.toml").write_text('vehicle = "myveh.toml"\n' + SHORT_DIVE.format(duration=8.0))
    r = hil_in(tmp_path, tmp_path, "up", "--headless", "--clock", "lockstep", "--scenario", "scenarios/dive.toml",
               "--report", "rep.json", "--run-dir", "rd", timeout=120)
    assert r.returncode == 0, r.stderr[-3000:]
    rep = json.loads((tmp_path / "rep.json").read_text())
    assert rep["ok"] and rep["final_state"]["t"] >= 7.9
    # every role was given that vehicle (the controller's feed-forward, the dashboard's hull, ...)
    for role in ("simulator", "controller_proxy", "platform", "interface", "base"):
        assert f"--vehicle-file {sc_dir / 'myveh.toml'}" in r.stderr.split(f"started {role} (pid", 1)[1].split("\n")[0]
    # and a broken one there is reported with the scenario, not the deploy file, before any role starts
    (sc_dir / "myveh.toml").write_text(veh.replace("[fins]", "[fins]\nbogus_key = 1", 1))
    r = hil_in(tmp_path, tmp_path, "up", "--headless", "--scenario", "scenarios/dive.toml")
    assert r.returncode == 2 and "bogus_key" in r.stderr, r.stderr
    assert f"{sc_dir / 'dive.toml'}: vehicle: {sc_dir / 'myveh.toml'}" in r.stderr, r.stderr


def test_hil_run_applies_the_deploy_files_role_args(tmp_path):
    """`hil run ROLE` gives the role its [ROLE] args as `hil up` does (before the
    command line's): here a step rate the simulator then refuses, which shows
    they arrived."""
    work = tmp_path / "work"
    work.mkdir()
    (work / "c.toml").write_text((ROOT / "deploy/local.toml").read_text() + '\n[simulator]\nargs = ["--rate", "5"]\n')
    r = hil_in(work, tmp_path, "run", "simulator", "--config", "c.toml")
    assert r.returncode == 2, r.stderr[-2000:]
    assert "hil run: simulator with c.toml's simulator.args: --rate 5" in r.stderr
    assert "step rate 5 Hz is below pirajuba's lowest stable rate" in r.stderr
    # and the command line's args after `--` follow them (and win), with --config before or after the role
    for args in (("run", "simulator", "--config", "c.toml", "--", "--rate", "7"),
                 ("run", "--config", "c.toml", "simulator", "--", "--rate", "7")):
        r = hil_in(work, tmp_path, *args)
        assert r.returncode == 2, r.stderr[-2000:]
        assert "unrecognized arguments" not in r.stderr
        assert "step rate 7 Hz is below pirajuba's lowest stable rate" in r.stderr, r.stderr[-2000:]
