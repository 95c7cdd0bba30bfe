"""The base role, a real process, interactive: a typed command with a value out
of its range is refused whole with the key, value and range, and nothing of it
reaches the bus; a good one is sent; one the controller refuses is reported
with the controller's reason."""
from __future__ import annotations

import math
import subprocess
import time

import pytest

from protocols import topics
from tests.integration.conftest import ROOT, SHORT_DIVE, bus_config, role_argv, wait_until, write_scenario

pytestmark = pytest.mark.integration


def test_typed_commands_out_of_range_are_refused_and_not_sent(spawn, mesh):
    from services.runtime.node import Node

    m = mesh(["base", "test"])
    node = Node("test", zenoh=m.options("test"))
    try:
        cmds = node.subscribe(topics.COMMAND, maxlen=100)
        base = spawn(role_argv("base", "--no-status"), env=m.env("base"), stdin=subprocess.PIPE)
        assert wait_until(lambda: "base" in node.alive(), 60), base.log()[-3000:]
        time.sleep(0.5)                                   # its publisher matched to our subscriber
        for line in ("manual rudder=500 rps=-900", "auto depth=-50 speed=99 heading=720",
                     "auto depth=5 speed=1 heading=360"):     # (720: beyond one turn, refused)
            base.stdin.write((line + "\n").encode())
            base.stdin.flush()
        got: list[dict] = []
        assert wait_until(lambda: got.extend(cmds.drain()) or got, 10), base.log()[-3000:]
        base.stdin.write(b"quit\n")
        base.stdin.close()
        assert base.wait(timeout=20) == 0, base.log()[-3000:]
        got.extend(cmds.drain())
        assert len(got) == 1, got                         # only the good command was sent
        c = got[0]
        assert (c["mode"], c["depth"], c["speed"], c["heading"]) == ("auto", 5.0, 1.0, 0.0)
        assert c["delta_r"] == 0.0 and c["prop_rps"] == 0.0  # nothing of the refused manual command
        log = base.log()
        assert "command refused: rudder = 500: must be within [-30, 30] deg" in log, log[-3000:]
        assert "rps = -900: must be within [-25, 25] 1/s" in log
        assert "command refused: depth = -50: must be within [0, 99] m" in log
        assert "speed = 99: must be within [0, 3.3] m/s" in log
        assert "heading = 720: must be within [-360, 360] deg" in log
        assert math.isfinite(c["t"])
    finally:
        node.close()


def test_a_typed_command_the_controller_refuses_is_reported_with_its_reason(spawn, mesh, tmp_path):
    """The proxy's vehicle tops out at 10 rev/s; the base's (Pirajuba) at 25: the
    base sends 'manual rudder=0 elevator=0 rps=12', the proxy refuses it, and the operator reads why."""
    from services.runtime.node import Node

    small = tmp_path / "small.toml"
    small.write_text((ROOT / "services/simulator/vehicles/pirajuba.toml").read_text().replace(
        "max_rpm = 1500.0", "max_rpm = 600.0"))
    cfg = bus_config(tmp_path / "c.toml")
    m = mesh(["controller_proxy", "base", "test"])
    proxy = spawn(role_argv("controller_proxy", "--config", cfg, "--vehicle-file", small),
                  env=m.env("controller_proxy"))
    node = Node("test", zenoh=m.options("test"))
    try:
        assert node.wait_for(["controller_proxy"], 60), proxy.log()[-2000:]
        base = spawn(role_argv("base", "--config", cfg, "--no-status"), env=m.env("base"), stdin=subprocess.PIPE)
        assert wait_until(lambda: "base" in node.alive(), 60), base.log()[-3000:]
        time.sleep(0.5)
        base.stdin.write(b"manual rps=12\n")            # refused by the base: rudder, elevator never typed
        base.stdin.flush()
        assert wait_until(lambda: "rudder, elevator not typed yet" in base.log(), 15), base.log()[-3000:]
        base.stdin.write(b"manual rudder=0 elevator=0 rps=12\n")
        base.stdin.flush()
        assert wait_until(lambda: "refused the command" in base.log(), 15), base.log()[-3000:]
        base.stdin.write(b"manual rps=8\n")       # within both: taken (the fins given), and no word of refusal
        base.stdin.flush()
        assert wait_until(lambda: (node.query_config("controller_proxy", 0.5) or {}).get("operator_commands") == 1,
                          15)
        time.sleep(1.0)
        base.stdin.write(b"quit\n")
        base.stdin.close()
        assert base.wait(timeout=20) == 0, base.log()[-3000:]
        lines = [ln for ln in base.log().splitlines() if "refused the command" in ln]
        assert len(lines) == 1, lines
        assert ("the controller_proxy refused the command 'manual rudder=0 elevator=0 rps=12': outside the "
                "vehicle's envelope: "
                "prop_rps = 12 1/s: must be within [-10, 10] 1/s") in lines[0]
    finally:
        node.close()


def test_a_scenario_against_a_simulator_already_running_is_refused(spawn, mesh, tmp_path):
    """On a lab bench the simulator was started without --wait-operator: it runs from
    the moment it is up, so a scenario's commands at t = 0 would land mid-run.  The
    base says how to start it instead of running a scenario that cannot pass."""
    sc = write_scenario(tmp_path / "dive.toml", SHORT_DIVE.format(duration=6.0))
    m = mesh(["simulator", "base"])
    sim = spawn(role_argv("simulator", "--clock", "realtime"), env=m.env("simulator"))
    base = spawn(role_argv("base", "--scenario", sc, "--wait-roles", "simulator", "--no-status"), env=m.env("base"))
    assert base.wait(timeout=60) == 2, base.log()[-3000:]
    line = next((ln for ln in base.log().splitlines() if " error: " in ln), "")
    assert "the simulator is already running" in line and f"--scenario {sc} --wait-operator" in line, line
    assert sim.poll() is None


def test_a_scenario_against_a_simulator_past_its_run_is_refused(spawn, mesh, tmp_path):
    """A simulator whose run has ended (its config's run: "ended") holds its final state:
    a base's scenario would wait for states that never come.  Refused, saying so."""
    from services.runtime.node import Node

    sc = write_scenario(tmp_path / "dive.toml", SHORT_DIVE.format(duration=6.0))
    m = mesh(["simulator", "base", "test"])
    sim = spawn(role_argv("simulator", "--clock", "realtime", "--duration", "0.5"), env=m.env("simulator"))
    node = Node("test", zenoh=m.options("test"), announce=False)
    try:
        assert wait_until(lambda: (node.query_config("simulator", 0.5) or {}).get("run") == "ended", 60), sim.log()
    finally:
        node.close()
    base = spawn(role_argv("base", "--scenario", sc, "--wait-roles", "simulator", "--no-status"), env=m.env("base"))
    assert base.wait(timeout=60) == 2, base.log()[-3000:]
    line = next((ln for ln in base.log().splitlines() if " error: " in ln), "")
    assert "the simulator is already past its run" in line, line


def test_the_base_refuses_a_duration_its_scenario_does_not_fit(spawn, tmp_path):
    """`hil run base --duration` as `hil up --duration`: a command or criterion after
    the new end is refused before anything starts (it used to run and report
    'no samples')."""
    from services.base.scenario import DEFAULT_SCENARIO

    base = spawn(role_argv("base", "--scenario", DEFAULT_SCENARIO, "--duration", "20", "--no-status"))
    assert base.wait(timeout=60) == 2, base.log()[-2000:]
    assert ("with --duration 20: commands[1].t = 30: after the end of the run (duration = 20 s); "
            "this scenario needs --duration 55 or more (or no --duration: its own is 70 s)") in base.log()


def test_a_simulator_that_restarts_mid_run_ends_the_run_with_that_reason(spawn, mesh, tmp_path):
    """The base follows the state by step; a simulator started again counts from k = 0,
    which the base took for stale samples and then called the simulator silent."""
    from protocols import topics
    from services.runtime.node import Node
    from services.runtime.probe import blank

    sc = write_scenario(tmp_path / "dive.toml", SHORT_DIVE.format(duration=30.0))
    m = mesh(["simulator", "base"])
    node = Node("simulator", zenoh=m.options("simulator"), config={"run": "waiting"})
    try:
        states = node.publisher(topics.STATE)
        base = spawn(role_argv("base", "--scenario", sc, "--wait-roles", "simulator", "--no-status"),
                     env=m.env("base"))
        assert wait_until(lambda: "plan delivered" in base.log(), 60), base.log()[-2000:]
        s = blank(topics.STATE)
        s.update(qw=1.0)
        for k in list(range(200)) + list(range(50)):      # the second run from k = 0
            s["k"] = k
            states.put(s, k * 0.01)
            time.sleep(0.005)
        assert base.wait(timeout=30) == 3, base.log()[-2000:]
        line = next((ln for ln in base.log().splitlines() if " error: " in ln), "")
        assert "the simulator restarted during the run (its time went back from 1.99 to 0.00 s)" in line, line
    finally:
        node.close()


def test_a_lone_state_at_k_0_mid_run_is_not_a_restart(spawn, mesh, tmp_path):
    """One stray (or forged) state sample at k = 0 in the middle of the run used to end it
    as 'the simulator restarted'; a restart is a new run's steps, k = 0, 1, 2, ..."""
    from protocols import topics
    from services.runtime.node import Node
    from services.runtime.probe import blank

    sc = write_scenario(tmp_path / "dive.toml", SHORT_DIVE.format(duration=3.0))
    m = mesh(["simulator", "base"])
    node = Node("simulator", zenoh=m.options("simulator"), config={"run": "waiting"})
    try:
        states = node.publisher(topics.STATE)
        base = spawn(role_argv("base", "--scenario", sc, "--wait-roles", "simulator", "--no-status",
                               "--result", tmp_path / "r.json"), env=m.env("base"))
        assert wait_until(lambda: "plan delivered" in base.log(), 60), base.log()[-2000:]
        s = blank(topics.STATE)
        s.update(qw=1.0, z=2.0)
        for k in range(301):
            if k == 150:
                stray = dict(s, k=0)
                states.put(stray, 0.0)
            s["k"] = k
            states.put(s, k * 0.01)
            time.sleep(0.003)
        assert base.wait(timeout=30) == 0, base.log()[-2000:]
        assert "the simulator restarted" not in base.log()
        assert "a state at k = 0 (t = 0 s) in the middle of the run, and then the run went on: ignored" in base.log()
    finally:
        node.close()
