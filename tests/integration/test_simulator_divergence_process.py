"""The simulator role, a real process, when its model diverges: one error line
naming the simulation time and the state field, exit status 6, no traceback,
and no diverged state on the bus."""
from __future__ import annotations

import re

import pytest

from protocols import topics
from tests.integration.conftest import role_argv, wait_until, write_scenario

pytestmark = pytest.mark.integration


def test_a_diverging_model_ends_the_run_with_one_clear_line(spawn, mesh, tmp_path):
    """A 1 Hz step is far too long for the fixed-step RK4 at 3 m/s: the state blows
    up within a few steps (the scenario itself is within every bound; --any-rate
    passes the start-up check that would refuse the rate).  The test
    node is the operator (role ``base``): it gives the start once it sees the
    simulator's initial state, so every state of the run reaches it."""
    from services.runtime.node import Node
    from services.simulator.role import EXIT_DIVERGED

    sc = write_scenario(tmp_path / "fast.toml", "duration = 30.0\n[initial]\ndepth = 5.0\nspeed = 3.0\n")
    m = mesh(["simulator", "base"])
    node = Node("base", zenoh=m.options("base"), config={"plan": "none"})
    try:
        states = node.subscribe(topics.STATE, maxlen=1000)
        sim = spawn(role_argv("simulator", "--clock", "realtime", "--rate", "1", "--any-rate", "--scenario", sc,
                              "--wait-operator"), env=m.env("simulator"))
        assert wait_until(lambda: states.latest() is not None, 60), sim.log()[-3000:]
        states.drain()
        node.set_config({"plan": "delivered"})           # the start signal
        got: list[dict] = []
        assert wait_until(lambda: got.extend(states.drain()) or sim.poll() is not None, 30), sim.log()[-3000:]
        log = sim.log()
        assert sim.returncode == EXIT_DIVERGED, log[-3000:]
        assert "Traceback" not in log and "SampleError" not in log, log[-3000:]
        errors = [ln for ln in log.splitlines() if " error: " in ln]
        assert len(errors) == 1, log[-3000:]
        found = re.search(r"the model diverged at t=\d+\.000 s \(step (\d+)\): state field '\w+' = ", errors[0])
        assert found, errors
        k_bad = int(found.group(1))
        # the run reached the bus up to the last sane step; the diverged state was not published
        assert wait_until(lambda: got.extend(states.drain()) or any(s["k"] == k_bad - 1 for s in got), 5), got
        assert max(s["k"] for s in got) == k_bad - 1
        for s in got:
            assert all(abs(s[f]) <= 100.0 for f in ("u", "v", "w", "p", "q", "r")), s
    finally:
        node.close()


def test_a_diverging_model_ends_a_lockstep_run_too(spawn, mesh, tmp_path):
    """The same in lockstep, with the controller_proxy answering every step."""
    from services.simulator.role import EXIT_DIVERGED

    sc = write_scenario(tmp_path / "fast.toml", "duration = 30.0\n[initial]\ndepth = 5.0\nspeed = 3.0\n")
    m = mesh(["simulator", "controller_proxy"])
    ctl = spawn(role_argv("controller_proxy", "--clock", "lockstep", "--rate", "1"), env=m.env("controller_proxy"))
    sim = spawn(role_argv("simulator", "--clock", "lockstep", "--rate", "1", "--any-rate", "--scenario", sc),
                env=m.env("simulator"))
    assert wait_until(lambda: sim.poll() is not None, 60), sim.log()[-3000:] + ctl.log()[-2000:]
    log = sim.log()
    assert sim.returncode == EXIT_DIVERGED, log[-3000:]
    assert "Traceback" not in log, log[-3000:]
    errors = [ln for ln in log.splitlines() if " error: " in ln]
    assert len(errors) == 1 and re.search(r"the model diverged at t=\d+\.000 s \(step \d+\): state field '\w+' = ",
                                          errors[0]), log[-3000:]
    assert ctl.poll() is None, ctl.log()[-3000:]      # the controller is not taken down with it
