"""A closed-loop dive and turn through the wire protocol: `hil up` with the
controller_proxy in wire mode, its stand-in reference controller a process of
its own that sees only the ASCII/binary messages (no truth state)."""
from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from tests.conftest import end_tree, free_port, run

pytestmark = pytest.mark.integration
ROOT = Path(__file__).resolve().parents[2]

SCENARIO = """
name = "wire-dive-turn"
description = "dive to 2 m and turn to 30 deg, through the wire protocol"
duration = 20.0
[initial]
depth = 0.0
heading_deg = 0.0
speed = 1.0
[environment]
[[commands]]
t = 0.0
mode = "auto"
heading_deg = 30.0
depth = 2.0
speed = 1.0
[[criteria]]
quantity = "depth"
of = 2.0
within = 0.5
[[criteria]]
quantity = "heading_error_deg"
after = 15.0
below = 5.0
"""


def _config(tmp_path: Path) -> Path:
    text = (ROOT / "deploy" / "local.toml").read_text()
    text = re.sub(r"(?m)^start = \[.*\]$", 'start = ["simulator", "controller_proxy", "base"]', text)
    # the shipped default closes the loop through the wire with the stand-in controller
    assert re.search(r'(?m)^transport = "wire"$', text) and re.search(r'(?m)^controller = "stand_in"$', text)
    p = tmp_path / "wire.toml"
    p.write_text(text)
    return p


def _hil_up(tmp_path: Path, cfg: Path, sc: Path, clock: str, tag: str = "", env=None):
    """Run `hil up` to its end (killed after 150 s); returns (exit code, output, report path, run dir)."""
    report, run = tmp_path / f"report{tag}.json", tmp_path / f"run{tag}"
    p = subprocess.Popen([sys.executable, "-m", "services.cli", "up", "--config", str(cfg), "--scenario", str(sc),
                          "--clock", clock, "--headless", "--report", str(report), "--run-dir", str(run)],
                         cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                         start_new_session=True)
    try:
        out, _ = p.communicate(timeout=150)
    finally:
        end_tree(p)
    return p.returncode, out, report, run


@pytest.mark.parametrize("clock", ["lockstep", "realtime"])
def test_dive_and_turn_through_the_wire(tmp_path, clock):
    cfg = _config(tmp_path)
    sc = tmp_path / "scenario.toml"
    sc.write_text(SCENARIO)
    env = dict(os.environ, HIL_WIRE_TRACE=str(tmp_path / "wire-trace.txt"))
    rc, out, report, _ = _hil_up(tmp_path, cfg, sc, clock, env=env)
    assert report.exists(), out
    r = json.loads(report.read_text())
    assert r["scenario"]["passed"], (out, r["scenario"])
    assert rc == 0, out
    fs = r["final_state"]
    assert abs(fs["z"] - 2.0) < 0.5
    proxy = r["roles"]["controller_proxy"]
    assert proxy["health"]["rejected"] == 0
    # the commands really crossed the wire: the proxy's trace holds the controller's act_cmd frames
    trace = (tmp_path / "wire-trace.txt").read_text().splitlines()
    acts = [ln for ln in trace if " < actuator_node act_cmd " in ln]
    ticks = [ln for ln in trace if " > actuator_node b'#STA," in ln]
    assert len(acts) >= 1800 and len(ticks) >= 1800, (len(acts), len(ticks))
    assert any(" > compass b'$C" in ln for ln in trace) and any(" > analog_node b'#ANA," in ln for ln in trace)
    assert any(" > base_link b'#CMD," in ln for ln in trace)
    log = (tmp_path / "run" / "controller_proxy.log").read_text()
    assert "stand-in wire controller started" in log


def _lockstep_final_state(tmp_path: Path, cfg: Path, sc: Path, tag: str) -> dict:
    rc, out, report, _ = _hil_up(tmp_path, cfg, sc, "lockstep", tag=f"-{tag}")
    assert rc == 0 and report.exists(), out
    return json.loads(report.read_text())["final_state"]


def test_lockstep_through_the_wire_repeats_bit_for_bit(tmp_path):
    """Every wire message is derived from the step's samples, none is dropped
    (lockstep publishers block instead of dropping), so two runs agree exactly."""
    cfg = _config(tmp_path)
    sc = tmp_path / "scenario.toml"
    sc.write_text(SCENARIO)
    a = _lockstep_final_state(tmp_path, cfg, sc, "a")
    b = _lockstep_final_state(tmp_path, cfg, sc, "b")
    assert a["k"] == b["k"] == 2000
    diff = {k: (a[k], b[k]) for k in a if k != "seq" and a[k] != b[k]}
    assert not diff, diff


def test_a_dead_stand_in_controller_is_a_dead_controller_proxy(tmp_path):
    """Realtime: the stand-in wire controller process is killed mid-run.  It is
    part of the controller_proxy role, so the role ends naming it and its exit
    status, and `hil up` reports a dead role (exit 3) instead of a passed run."""
    import time

    cfg = _config(tmp_path)
    sc = tmp_path / "scenario.toml"
    sc.write_text(SCENARIO.replace("duration = 20.0", "duration = 30.0"))
    report = tmp_path / "report.json"
    run = tmp_path / "run"
    p = subprocess.Popen([sys.executable, "-m", "services.cli", "up", "--config", str(cfg), "--scenario", str(sc),
                          "--clock", "realtime", "--headless", "--report", str(report), "--run-dir", str(run)],
                         cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                         start_new_session=True)
    try:
        pid = None
        t0 = time.monotonic()
        while pid is None and time.monotonic() - t0 < 60:
            log = run / "controller_proxy.log"
            if log.exists():
                m = re.search(r"stand-in wire controller started \(pid (\d+)\)", log.read_text())
                if m:
                    pid = int(m.group(1))
            time.sleep(0.1)
        assert pid is not None, "the stand-in never started"
        sim = run / "simulator.log"
        while time.monotonic() - t0 < 60 and not (sim.exists() and "started" in sim.read_text()):
            time.sleep(0.1)
        time.sleep(2.0)
        t_kill = time.monotonic()
        os.kill(pid, signal.SIGKILL)
        out, _ = p.communicate(timeout=120)
        took = time.monotonic() - t_kill
    finally:
        end_tree(p)
    assert p.returncode == 3, out                     # a role died
    assert took < 20.0, took                          # the run ended then, not at the scenario's 30 s
    r = json.loads(report.read_text())
    assert r["roles"]["controller_proxy"]["died"] and r["roles"]["controller_proxy"]["exit_code"] != 0, out
    assert not r["roles"]["simulator"]["died"], out
    log = (run / "controller_proxy.log").read_text()
    assert re.search(rf"the stand-in wire controller \(pid {pid}\) exited with status -9 \(SIGKILL\)", log), log[-2000:]
    assert "role controller_proxy died" in out, out[-3000:]


def test_a_sensor_taken_from_the_platform_reaches_the_controller(tmp_path):
    """[platform.link] on (the platform computer stand-in on loopback) and
    [controller_proxy.wire] sources.imu = "platform": the IMU frames on the
    wire are the platform-mounted IMU's (a stationary IMU reads no rate)."""
    cfg = _config(tmp_path)
    text = cfg.read_text()
    text = re.sub(r"(?m)^start = \[.*\]$", 'start = ["simulator", "controller_proxy", "platform", "base"]', text)
    text, n = re.subn(r'(?m)^controller = "stand_in"$', 'controller = "stand_in"\nsources = { imu = "platform" }', text)
    assert n == 1
    text = re.sub(r"(?m)^\[platform\]$", "[platform]\nlink = { stand_in = true }", text)
    assert "link = { stand_in = true }" in text
    cfg.write_text(text)
    sc = tmp_path / "scenario.toml"
    sc.write_text(SCENARIO.replace("duration = 20.0", "duration = 5.0").replace("after = 15.0", "after = 3.0"))
    env = dict(os.environ, HIL_WIRE_TRACE=str(tmp_path / "wire-trace.txt"))
    _, out, report, _ = _hil_up(tmp_path, cfg, sc, "lockstep", env=env)
    assert report.exists(), out
    r = json.loads(report.read_text())
    for role in ("simulator", "controller_proxy", "platform"):
        assert not r["roles"][role]["died"], (role, out)
    import ast
    from protocols.wire import load_profile
    imu = load_profile("pirajuba").messages["imu"]
    frames = [ast.literal_eval(ln.split(" > imu ", 1)[1]) for ln in
              (tmp_path / "wire-trace.txt").read_text().splitlines() if " > imu " in ln]
    assert len(frames) > 50, out
    vals = [imu.decode(f) for f in frames]
    assert all(v["gx"] == v["gy"] == v["gz"] == 0 for v in vals)       # the platform's stationary IMU
    assert all(abs(v["ax"] ** 2 + v["ay"] ** 2 + v["az"] ** 2 - 1000 ** 2) < 5000 for v in vals)   # 1 g, in mg
    assert r["roles"]["platform"]["health"]["rejected"] == 0


def _free_udp_port() -> int:
    import socket
    return free_port(socket.SOCK_DGRAM)     # never one handed out before in this session


def _external_config(tmp_path: Path, local: dict | None = None, remote: dict | None = None) -> Path:
    """_config with controller = "external" and each endpoint's local / remote port (None: a
    free port each; a free remote port is one nobody answers on)."""
    from protocols.wire import load_profile

    cfg = _config(tmp_path)
    text = cfg.read_text().replace('controller = "stand_in"', 'controller = "external"')
    for n in load_profile("pirajuba").endpoints:
        lp = local[n] if local else _free_udp_port()
        rp = remote[n] if remote else _free_udp_port()
        text += f'\n[controller_proxy.wire.endpoints.{n}]\nlocal = "127.0.0.1:{lp}"\nremote = "127.0.0.1:{rp}"\n'
    cfg.write_text(text)
    return cfg


def test_an_external_controller_is_a_change_of_addresses(tmp_path):
    """controller = "external": the proxy starts nothing and talks to whatever
    embedded computer listens at the configured addresses - here the wire
    controller started by hand, as a lab would start its own."""
    import select

    from protocols.wire import load_profile
    from services.controller_proxy.wire_proxy import stop_process

    names = list(load_profile("pirajuba").endpoints)
    local = {n: _free_udp_port() for n in names}
    peer = {n: {"udp": ["127.0.0.1", local[n]]} for n in names}
    ctl = subprocess.Popen([sys.executable, "-m", "services.controller_proxy.wire_controller", "--peer", json.dumps(peer)],
                           cwd=ROOT, stdout=subprocess.PIPE, text=True, start_new_session=True)
    p = None
    try:
        r, _, _ = select.select([ctl.stdout], [], [], 60)
        line = ctl.stdout.readline() if r else ""
        assert line.startswith("WIRE-READY "), line
        remote = json.loads(line.split(" ", 1)[1])
        cfg = _external_config(tmp_path, local, {n: remote[n]["udp"][1] for n in names})
        sc = tmp_path / "scenario.toml"
        sc.write_text(SCENARIO)
        report = tmp_path / "report.json"
        p = subprocess.Popen([sys.executable, "-m", "services.cli", "up", "--config", str(cfg), "--scenario", str(sc),
                              "--clock", "lockstep", "--headless", "--report", str(report),
                              "--run-dir", str(tmp_path / "run")],
                             cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                             start_new_session=True)
        out, _ = p.communicate(timeout=150)
        assert report.exists(), out
        rep = json.loads(report.read_text())
        assert rep["scenario"]["passed"], (out, rep["scenario"])
        log = (tmp_path / "run" / "controller_proxy.log").read_text()
        assert "stand-in wire controller started" not in log
        assert f"-> ('127.0.0.1', {remote['actuator_node']['udp'][1]})" in log
        assert ctl.poll() is None            # the lab's controller outlives the run
    finally:
        if p is not None:
            end_tree(p)
        stop_process(ctl)


def test_a_silent_external_controller_is_named_behind_the_live_proxy(tmp_path):
    """controller = "external" and no embedded computer at the addresses: the lockstep
    run stops (the simulator's lockstep timeout, 2 s) with a message that says the
    proxy is alive and the controller behind it is the silent one."""
    cfg = _external_config(tmp_path)     # our sockets on free ports; the remote ones, free ports nobody answers on
    sc = tmp_path / "scenario.toml"
    sc.write_text(SCENARIO)
    r = run([sys.executable, "-m", "services.cli", "up", "--config", cfg, "--scenario", sc,
             "--clock", "lockstep", "--headless", "--run-dir", tmp_path / "run"], 120, cwd=ROOT)
    assert r.returncode == 3, r.stderr[-3000:]
    log = (tmp_path / "run" / "simulator.log").read_text()
    assert "lockstep: the controller_proxy is silent" in log, log[-2000:]
    assert "alive: the external controller behind it sent no answer over the wire" in log, log[-2000:]
    plog = (tmp_path / "run" / "controller_proxy.log").read_text()
    assert "the controller has not answered for 1." in plog, plog[-2000:]      # the proxy says so too


def test_a_realtime_run_no_command_reached_fails_though_its_criteria_pass(tmp_path):
    """controller = "external" and nobody at the addresses, in realtime: the simulator runs
    on the failsafe from the command timeout on. A scenario whose criteria the failsafe
    happens to meet (here: none that a drifting vehicle misses) used to end "OK (exit 0)"; a
    run in which no command reached the simulator tested no controller: it fails, and says
    where to look."""
    cfg = _external_config(tmp_path)     # nobody at the remote ports
    sc = tmp_path / "hold.toml"
    sc.write_text('name = "hold"\nduration = 3.0\n[initial]\ndepth = 3.0\nspeed = 1.0\n'
                  '[[commands]]\nt = 0.0\nmode = "auto"\nheading_deg = 0.0\ndepth = 3.0\nspeed = 1.0\n'
                  '[[criteria]]\nquantity = "depth"\nof = 3.0\nwithin = 2.0\n')
    rc, out, report, run_dir = _hil_up(tmp_path, cfg, sc, "realtime")
    assert rc == 1, out[-3000:]
    rep = json.loads(report.read_text())
    assert rep["scenario"]["passed"] is True and rep["ok"] is False, rep["scenario"]
    assert "no actuator command reached the simulator in the run's" in out, out[-3000:]
    assert f"see {run_dir / 'controller_proxy.log'}" in out
    assert "failsafe: ENGAGED at the end of the run" in out
