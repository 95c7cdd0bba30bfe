"""``hil fault ... at=T`` against the end of the running simulator's run: a start at or past
the end (its --duration) is refused with both times and nothing is sent; the simulator
itself refuses one put on the bus by hand, and every fault once its run has ended; a
simulator with no set end takes any start."""
from __future__ import annotations

import subprocess
import sys
import time

import pytest

from tests.conftest import wait_until
from tests.integration.conftest import ROOT, role_argv, simulator_beside

pytestmark = pytest.mark.integration


def _hil_fault(m, *words) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "services.cli", "fault", *words, "--timeout", "10",
                           "--connect", m.endpoint("simulator")],
                          cwd=str(ROOT), capture_output=True, text=True, timeout=60)


def test_a_fault_starting_past_the_runs_end_is_refused_and_nothing_sent(spawn, mesh):
    from protocols import topics

    with simulator_beside(spawn, mesh, "--duration", "30") as (m, sim, node):
        faults = node.subscribe(topics.TOOL_FAULT, maxlen=100)     # hil fault's key
        r = _hil_fault(m, "gps", "dropout", "at=40")
        assert r.returncode == 2, r.stdout + r.stderr
        assert "hil fault: at=40: the run ends at t = 30 s" in r.stderr, r.stderr
        assert "nothing sent" in r.stderr
        assert faults.drain() == []
        assert not (node.query_config("simulator") or {}).get("fault_commands")
        # one put on the bus by hand: the simulator refuses it, naming both times
        pub = node.publisher(topics.FAULT, block=True)
        assert wait_until(lambda: pub.matching, 10)
        pub.put({"target": "gps", "kind": "dropout", "t_s": 45.0}, 0.0)
        assert wait_until(lambda: (node.query_config("simulator", 0.5) or {}).get("fault_commands") == 1, 10)
        e = node.query_config("simulator")["fault_log"][0]
        assert e["result"] == "refused" and "at=45" in e["why"] and "t = 30 s" in e["why"], e
        # within the run: applied
        r = _hil_fault(m, "gps", "dropout", "at=20", "duration=5")
        assert r.returncode == 0, r.stdout + r.stderr
        assert "applied: dropout on gps from t=20" in r.stdout, r.stdout
        assert sim.poll() is None


def test_after_the_runs_end_a_fault_is_refused_with_the_reason(spawn, mesh):
    with simulator_beside(spawn, mesh, "--duration", "1") as (m, sim, node):
        assert wait_until(lambda: "ended_at" in (node.query_config("simulator", 0.5) or {}), 30), sim.log()[-2000:]
        r = _hil_fault(m, "gps", "dropout")
        assert r.returncode == 2, r.stdout + r.stderr
        assert "hil fault: the simulator's run has ended (at t = 1 s)" in r.stderr, r.stderr


def test_a_simulator_without_a_set_end_takes_any_start(spawn, mesh):
    with simulator_beside(spawn, mesh) as (m, sim, node):
        r = _hil_fault(m, "gps", "dropout", "at=100000")
        assert r.returncode == 0, r.stdout + r.stderr
        assert "applied: dropout on gps from t=100000" in r.stdout, r.stdout


def test_the_operator_typing_a_start_past_the_end_is_told_and_nothing_sent(spawn, mesh):
    """The interactive base beside a simulator with a set end: the same refusal, before sending."""
    from protocols import topics

    m = mesh(["simulator", "base", "tool"])
    sim = spawn(role_argv("simulator", "--clock", "realtime", "--rate", "100", "--duration", "30"),
                env=m.env("simulator"))
    from services.runtime.node import Node
    node = Node("tool", zenoh=m.options("tool"), announce=False)
    try:
        faults = node.subscribe(topics.FAULT, maxlen=100)
        assert node.wait_for(["simulator"], 60), sim.log()[-2000:]
        base = spawn(role_argv("base", "--no-status"), env=m.env("base"), stdin=subprocess.PIPE)
        assert node.wait_for(["base"], 60), base.log()[-3000:]
        for line in ("fault gps dropout at=40", "fault compass stick at=5 duration=3"):
            base.stdin.write((line + "\n").encode())
            base.stdin.flush()
            time.sleep(0.3)
        assert wait_until(lambda: "the simulator applied 'fault compass stick" in base.log(), 20), base.log()[-3000:]
        base.stdin.write(b"quit\n")
        base.stdin.close()
        assert base.wait(timeout=20) == 0, base.log()[-3000:]
        assert ("fault refused: at=40: the run ends at t = 30 s (the simulator's duration)" in base.log()
                and "(nothing sent)" in base.log()), base.log()[-3000:]
        assert [(f["target"], f["kind"]) for f in faults.drain()] == [("compass", "stick")]
    finally:
        node.close()
        spawn.kill(sim)
