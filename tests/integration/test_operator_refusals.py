"""The base and the controller_proxy agree on the operator's commands.  A scenario
command the controller_proxy refuses ends the base's run at once,
with the proxy's reason, instead of a wait for an acknowledgement that never
comes; and `hil up` refuses such a scenario before any role starts.

Two ways a command the base finds good can be refused by the proxy: the proxy's
vehicle has a smaller envelope (bus transport), or the wire profile's base link
cannot carry the value (wire transport: a value beyond a field's limits is not
saturated for an operator's command, it is refused)."""
from __future__ import annotations

import re
import shutil
import subprocess
import sys
import time

import pytest

from tests.integration.conftest import ROOT, bus_config, role_argv, user_env, wait_until
from tests.conftest import run

pytestmark = pytest.mark.integration

SCENARIO = """
name = "full ahead"
duration = 5
[[commands]]
t = 0.0
mode = "auto"
heading_deg = 0.0
depth = 1.0
speed = 1.0
[[commands]]
t = 1.0
mode = "manual"
delta_r_deg = 0.0
delta_e_deg = 0.0
prop_rps = 12
"""


def _slow_profile(tmp_path):
    """The shipped profile with the base link's rpm limited to +-600 1/min (10 rev/s)."""
    d = tmp_path / "slow"
    shutil.copytree(ROOT / "protocols/profiles/pirajuba", d)
    bl = d / "base_link.toml"
    text, n = re.subn(r'(sample = "prop_rps", scale = "rps2rpm", unit = "1/min", )min = -3000, max = 3000',
                      r"\1min = -600, max = 600", bl.read_text())
    assert n == 1
    bl.write_text(text)
    return d


def _small_vehicle(tmp_path):
    """Pirajuba with a propeller that tops out at 600 rpm (10 rev/s)."""
    v = tmp_path / "small.toml"
    text, n = re.subn(r"(?m)^max_rpm = 1500\.0", "max_rpm = 600.0",
                      (ROOT / "services/simulator/vehicles/pirajuba.toml").read_text())
    assert n == 1
    v.write_text(text)
    return v


@pytest.mark.parametrize("transport", ["bus", "wire"])
def test_the_base_ends_with_the_proxys_reason_for_refusing_a_command(spawn, mesh, tmp_path, transport):
    from services.runtime.node import Node

    sc = tmp_path / "s.toml"
    sc.write_text(SCENARIO)
    extra = []
    if transport == "bus":
        cfg = bus_config(tmp_path / "c.toml")
        extra = ["--vehicle-file", _small_vehicle(tmp_path)]
        want = "outside the vehicle's envelope: prop_rps = 12 1/s: must be within [-10, 10] 1/s"
    else:
        cfg = tmp_path / "c.toml"
        cfg.write_text((ROOT / "deploy/local.toml").read_text().replace(
            'profile = "pirajuba"', f'profile = "{_slow_profile(tmp_path)}"'))
        want = "field 'rpm': sample field 'prop_rps' = 12.0 is 720 1/min on the wire, outside [-600, 600] 1/min"
    m = mesh(["controller_proxy", "base", "test"])
    proxy = spawn(role_argv("controller_proxy", "--config", cfg, "--clock", "lockstep", *extra),
                  env=m.env("controller_proxy"))
    node = Node("test", zenoh=m.options("test"))
    try:
        assert node.wait_for(["controller_proxy"], 60), proxy.log()[-2000:]
        t0 = time.monotonic()
        base = spawn(role_argv("base", "--config", cfg, "--scenario", sc, "--wait-roles", "controller_proxy",
                               "--alive-timeout", "60", "--no-status"), env=m.env("base"))
        try:
            rc = base.wait(timeout=50)
        except subprocess.TimeoutExpired:
            raise AssertionError(f"the base kept waiting:\n{base.log()[-3000:]}")
        assert rc == 2, base.log()[-3000:]
        assert time.monotonic() - t0 < 45            # not the 60 s acknowledgement timeout
        line = next((ln for ln in base.log().splitlines() if "refused the scenario" in ln), "")
        assert "its command at t=1 s (manual)" in line and want in line, base.log()[-3000:]
        cc = node.query_config("controller_proxy", timeout=2.0)
        assert cc["operator_commands"] == 1 and cc["operator_refused"] == 1, cc    # the good one taken
        (r,) = cc["operator_refusals"]
        assert r["t"] == 1.0 and r["command"]["prop_rps"] == 12.0 and want in r["why"], r
        assert proxy.poll() is None                   # the proxy goes on, holding the good command
    finally:
        node.close()


def test_hil_up_refuses_a_scenario_the_wire_profile_cannot_carry(tmp_path):
    sc = tmp_path / "s.toml"
    sc.write_text(SCENARIO)
    cfg = tmp_path / "c.toml"
    cfg.write_text((ROOT / "deploy/local.toml").read_text().replace(
        'profile = "pirajuba"', f'profile = "{_slow_profile(tmp_path)}"'))
    t0 = time.monotonic()
    r = run([sys.executable, "-m", "services.cli", "up", "--headless", "--config", cfg,
             "--scenario", sc, "--run-dir", tmp_path / "rd"], 60, env=user_env(tmp_path))
    assert r.returncode == 2, r.stderr[-2000:]
    assert (f"{sc}: commands[1] (t = 1 s, manual): the wire profile 'pirajuba' ({cfg}) cannot carry it: "
            "out_of_range: message 'cmd', field 'rpm'") in r.stderr, r.stderr[-2000:]
    assert "started simulator" not in r.stderr and time.monotonic() - t0 < 30


PLAN_A = """
name = "manual"
duration = 5
[[commands]]
t = 0.0
mode = "manual"
delta_r_deg = 0.0
delta_e_deg = 0.0
prop_rps = 5
"""
PLAN_B = """
name = "auto"
duration = 5
[[commands]]
t = 0.0
mode = "auto"
heading_deg = 0.0
depth = 2.0
speed = 1.0
"""


def test_a_restarted_base_gets_its_own_plan_taken_by_a_proxy_that_stayed_up(spawn, mesh, tmp_path):
    """As on a lab bench: the controller_proxy stays up, the base is started again with
    another scenario.  Its commands carry the same t as the last one's, so without the
    session rule they were taken for the old plan re-sent: acknowledged at once and
    never applied.  Here the second plan replaces the first (the controller answers a
    state with the reference loops, not the first plan's manual propeller)."""
    from protocols import topics
    from services.runtime.node import Node
    from services.runtime.probe import blank

    cfg = bus_config(tmp_path / "c.toml")
    m = mesh(["controller_proxy", "base", "simulator"])
    proxy = spawn(role_argv("controller_proxy", "--config", cfg, "--clock", "realtime"), env=m.env("controller_proxy"))
    node = Node("simulator", zenoh=m.options("simulator"))
    try:
        assert node.wait_for(["controller_proxy"], 60), proxy.log()[-2000:]
        cmds = node.subscribe(topics.ACTUATOR_CMD, maxlen=100)
        states = node.publisher(topics.STATE)
        for name, text in (("a", PLAN_A), ("b", PLAN_B)):
            (tmp_path / f"{name}.toml").write_text(text)
            base = spawn(role_argv("base", "--config", cfg, "--scenario", tmp_path / f"{name}.toml",
                                   "--wait-roles", "controller_proxy", "--stall-timeout", "1", "--no-status"),
                         env=m.env("base"))
            assert wait_until(lambda: "plan delivered" in base.log() or base.poll() is not None, 40), base.log()
            assert "plan delivered" in base.log(), base.log()[-2000:]
            base.wait(timeout=30)                        # silent simulator: it ends by itself
        cc = node.query_config("controller_proxy", timeout=2.0)
        assert cc["operator_commands"] == 1 and cc["operator_seq"] is not None, cc
        assert "new session" in proxy.log(), proxy.log()[-2000:]
        s = blank(topics.STATE)
        s.update(qw=1.0, z=2.0, u=1.0, speed=1.0, k=50)
        got: list[dict] = []

        def answered():
            states.put(s, 0.5)
            got.extend(cmds.drain())
            return bool(got)
        assert wait_until(answered, 10, 0.1), proxy.log()[-2000:]
        assert got[-1]["source"] == "reference", got[-1]    # plan b's auto, not plan a's manual
    finally:
        node.close()


def test_a_controller_proxy_restarted_mid_run_gets_the_plan_again(spawn, mesh, tmp_path):
    """SIGKILL the proxy mid-run and start it again: the base sends it the command in
    force and the ones to come, and its result lists the outage."""
    import json
    import signal
    import time

    from protocols import topics
    from services.runtime.node import Node
    from services.runtime.probe import blank

    cfg = bus_config(tmp_path / "c.toml")
    (tmp_path / "b.toml").write_text(PLAN_B.replace("duration = 5", "duration = 12"))
    m = mesh(["controller_proxy", "base", "simulator"])
    argv = role_argv("controller_proxy", "--config", cfg, "--clock", "realtime")
    proxy = spawn(argv, env=m.env("controller_proxy"))
    node = Node("simulator", zenoh=m.options("simulator"))
    try:
        assert node.wait_for(["controller_proxy"], 60), proxy.log()[-2000:]
        states = node.publisher(topics.STATE)
        res = tmp_path / "res.json"
        base = spawn(role_argv("base", "--config", cfg, "--scenario", tmp_path / "b.toml", "--result", res,
                               "--wait-roles", "controller_proxy", "--no-status"), env=m.env("base"))
        assert wait_until(lambda: "plan delivered" in base.log(), 40), base.log()[-2000:]
        s = blank(topics.STATE)
        s.update(qw=1.0, z=2.0, u=1.0, speed=1.0)
        k = 0
        time.sleep(0.5)
        assert "is back" not in base.log()              # the proxy that was up at the start is not "back"

        def run_for(seconds):
            nonlocal k
            end = time.monotonic() + seconds
            while time.monotonic() < end:
                s["k"] = k
                states.put(s, k * 0.02)
                k += 1
                time.sleep(0.02)
        run_for(1.0)
        spawn.kill(proxy, signal.SIGKILL)
        proxy.wait(timeout=10)
        run_for(0.5)
        proxy2 = spawn(argv, env=m.env("controller_proxy"))
        assert node.wait_for(["controller_proxy"], 60), proxy2.log()[-2000:]
        got = {}

        def taken():
            run_for(0.1)
            got.update(node.query_config("controller_proxy", timeout=0.5) or {})
            return got.get("operator_commands", 0) >= 1
        assert wait_until(taken, 20), (got, base.log()[-2000:])
        while base.poll() is None and k < 2000:
            run_for(0.2)
        assert base.wait(timeout=30) in (0, 1), base.log()[-2000:]
        out = json.loads(res.read_text())
        (o,) = [o for o in out["outages"] if o["role"] == "controller_proxy"]
        assert o["back"] is not None and o["back"] > o["lost"], out["outages"]
        assert "the controller_proxy is back" in base.log()
    finally:
        node.close()


def test_a_base_given_another_scenario_than_the_simulators_is_refused(spawn, mesh, tmp_path):
    """Simulator and base on two machines, each given a scenario file: the base judged its
    25 s criteria at the simulator's 15 s end, and passed."""
    from tests.integration.conftest import SHORT_DIVE

    a, b = tmp_path / "a.toml", tmp_path / "b.toml"
    a.write_text(SHORT_DIVE.format(duration=15.0))
    b.write_text(SHORT_DIVE.format(duration=25.0))
    m = mesh(["simulator", "controller_proxy", "base"])
    spawn(role_argv("simulator", "--clock", "lockstep", "--scenario", a, "--wait-operator"), env=m.env("simulator"))
    spawn(role_argv("controller_proxy", "--clock", "lockstep"), env=m.env("controller_proxy"))
    base = spawn(role_argv("base", "--scenario", b, "--no-status", "--alive-timeout", "60"), env=m.env("base"))
    assert base.wait(timeout=90) == 2, base.log()[-3000:]
    assert f"the simulator runs another scenario file ({a}) than this base's ({b})" in base.log(), base.log()[-2000:]


def test_a_simulator_restarted_mid_run_neither_takes_the_old_plan_nor_goes_unnoticed(spawn, mesh, tmp_path):
    """The restarted simulator took the base's 'plan delivered' of the run before and ran
    unsupervised from t = 0; the base, seeing it hold at k = 0, said 'the simulator is silent'."""
    import signal

    from tests.integration.conftest import SHORT_DIVE

    sc = tmp_path / "a.toml"
    sc.write_text(SHORT_DIVE.format(duration=30.0))
    m = mesh(["simulator", "controller_proxy", "base"])
    sim_args = role_argv("simulator", "--clock", "realtime", "--scenario", sc, "--wait-operator")
    sim = spawn(sim_args, env=m.env("simulator"))
    spawn(role_argv("controller_proxy"), env=m.env("controller_proxy"))
    base = spawn(role_argv("base", "--scenario", sc, "--no-status", "--alive-timeout", "60"), env=m.env("base"))
    assert wait_until(lambda: "plan delivered" in base.log(), 60), base.log()[-2000:]
    time.sleep(1.0)
    spawn.kill(sim, signal.SIGKILL)
    sim.wait(timeout=10)
    again = spawn(sim_args, env=m.env("simulator"))
    assert base.wait(timeout=60) == 3, base.log()[-3000:]
    assert "the simulator restarted during the run" in base.log(), base.log()[-2000:]
    assert wait_until(lambda: "delivered its plan to an earlier simulator run" in again.log(), 20), again.log()[-2000:]
    assert not [ln for ln in again.log().splitlines() if ln.endswith(" started")], again.log()[-2000:]  # it holds
