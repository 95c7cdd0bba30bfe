"""Steps that ran on a stale command, in realtime, with real processes.

A wire proxy that falls behind (stopped for 0.3 s here, as a loaded machine would) ticks
only the newest of the clock samples waiting: the steps between got no command at all,
and neither the simulator's late commands nor the proxy's unanswered ticks said so. The
simulator counts them (``stale_steps``, ``stale_none``), the proxy counts the clock steps
it skipped (``ticks_skipped``). And the closing numbers are the run's end also when a
signal stops it: the simulator holds its closing config for a ``hil up`` supervisor."""
from __future__ import annotations

import json
import os
import re
import signal
import time

import pytest

from protocols import topics
from tests.conftest import wait_until
from tests.integration.conftest import role_argv, simulator_beside

pytestmark = pytest.mark.integration


def test_a_proxy_that_falls_behind_skips_steps_and_both_count_them(spawn, mesh):
    from services.runtime.node import Node

    m = mesh(["simulator", "controller_proxy", "tool"])
    sim = spawn(role_argv("simulator", "--clock", "realtime", "--rate", "100", "--duration", "5"),
                env=m.env("simulator"))
    px = spawn(role_argv("controller_proxy", "--clock", "realtime"), env=m.env("controller_proxy"))
    node = Node("tool", zenoh=m.options("tool"), announce=False)
    try:
        cmds = node.subscribe(topics.ACTUATOR_CMD, maxlen=10000)
        assert node.wait_for(["simulator", "controller_proxy"], 60), sim.log()[-2000:] + px.log()[-2000:]
        assert wait_until(lambda: len(cmds.drain()) > 0, 30), px.log()[-2000:]
        time.sleep(0.5)                       # answering each step
        os.kill(px.pid, signal.SIGSTOP)       # the proxy's process only (its stand-in controller keeps on)
        time.sleep(0.3)
        os.kill(px.pid, signal.SIGCONT)
        assert wait_until(lambda: "ended_at" in (node.query_config("simulator", 0.5) or {}), 30), sim.log()[-2000:]
        cl = node.query_config("simulator")["command_lateness"]
        assert cl["steps"] == 500, cl
        assert cl["stale_steps"] == cl["stale_late"] + cl["stale_none"] and cl["stale_steps"] <= cl["steps"] - 1, cl

        def wire():                           # its counters up to the run's last step (refreshed once idle)
            c = node.query_config("controller_proxy", 0.5) or {}
            return c["wire"] if (c.get("last_tick_k") or 0) >= cl["steps"] else None
        assert wait_until(wire, 5), node.query_config("controller_proxy")
        w = wire()
        # ~30 clock samples piled up while it was stopped; it ticked the newest of each batch
        assert w["ticks_skipped"] >= 5, w
        # a step the proxy never ticked never got a command: the simulator counted each of them
        assert cl["stale_none"] >= w["ticks_skipped"], (cl, w)
    finally:
        node.close()
        spawn.kill(px)
        spawn.kill(sim)


def test_a_run_stopped_by_a_signal_holds_its_closing_config_for_the_supervisor(spawn, mesh):
    with simulator_beside(spawn, mesh, "--duration", "60", node_role="supervisor", announce=True) as (_, sim, node):
        assert wait_until(lambda: "command_lateness" in (node.query_config("simulator", 0.5) or {}), 30)
        time.sleep(1.0)                       # mid-run: the config's counts are of the last health sample
        os.kill(sim.pid, signal.SIGTERM)
        got = {}

        def ended():
            c = node.query_config("simulator", 0.3) or {}
            got.update(c)
            return c.get("run") == "ended"
        assert wait_until(ended, 3, interval=0.02), (got, sim.log()[-2000:])
        cl = got["command_lateness"]
        assert cl["steps"] == round(got["ended_at"] / 0.01) and cl["steps"] >= 100, got
        assert (cl["commands"], cl["stale_steps"]) == (0, cl["steps"] - 1), cl     # no controller here
        time.sleep(0.2)
        assert sim.poll() is None             # held for the supervisor...
        t0 = time.monotonic()
        os.kill(sim.pid, signal.SIGTERM)      # ...until its second signal
        assert sim.wait(timeout=5) == 0, sim.log()[-2000:]
        assert time.monotonic() - t0 < 1.5
        assert "stopped by a signal" in sim.log()


def test_hil_up_stopped_by_sigint_reports_the_runs_end(spawn, tmp_path):
    """Ctrl-C at about t = 3 s: the summary and the report's simulator config are the end of the
    run (before, the counts of the last health sample, and run = "running")."""
    from services.base.deploy import DEFAULT_CONFIG

    cfg = tmp_path / "c.toml"
    text, n = re.subn(r"(?m)^start = .*$", 'start = ["simulator", "controller_proxy", "base"]',
                      DEFAULT_CONFIG.read_text())
    assert n == 1
    cfg.write_text(text)
    rep, rd = tmp_path / "r.json", tmp_path / "rd"
    p = spawn.python(["-m", "services.cli", "up", "--headless", "--clock", "realtime", "--config", cfg,
                      "--report", rep, "--run-dir", rd])
    log = rd / "simulator.log"
    assert wait_until(lambda: log.exists() and "started" in log.read_text(), 60), p.log()[-3000:]
    time.sleep(3.0)
    p.send_signal(signal.SIGINT)
    assert p.wait(timeout=30) == 128 + signal.SIGINT, p.log()[-3000:]
    r = json.loads(rep.read_text())
    sc = r["roles"]["simulator"]["config"]
    assert sc["run"] == "ended" and r["health_ignored"]["samples"] == 0, sc
    cl = sc["command_lateness"]
    assert cl["steps"] == round(sc["ended_at"] / 0.01) and cl["steps"] >= 250, sc
    assert r["final_state"]["t"] == pytest.approx(sc["ended_at"], abs=0.05), (r["final_state"], sc)
    assert r["roles"]["controller_proxy"]["config"]["last_tick_k"] >= cl["steps"]
    err = p.log()
    line = next(ln for ln in err.splitlines() if ln.startswith("  controller: "))
    assert f" {cl['steps']} steps" in line, line
    assert r["roles"]["simulator"]["exit_code"] == 0
