"""Faults on demand from a person (services/base/faultcmd.py): ``hil fault``, a real
process, against a real simulator process stepping in realtime.  The fault takes
effect on the bus (the IMU goes silent while the state goes on), ``clear`` ends it,
a bad command is refused before anything is sent, and one the simulator refuses
(put on the bus by hand) is listed in its config with the reason, the simulator
stepping on."""
from __future__ import annotations

import re
import subprocess
import sys
import time

import pytest

from tests.conftest import wait_until
from tests.integration.conftest import ROOT, role_argv, simulator_beside

pytestmark = pytest.mark.integration


def _hil_fault(m, *words, timeout: float = 60.0) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "services.cli", "fault", *words, "--timeout", "10",
                           "--connect", m.endpoint("simulator")],
                          cwd=str(ROOT), capture_output=True, text=True, timeout=timeout)


def _count(sub, seconds: float) -> int:
    sub.drain()
    time.sleep(seconds)
    return len(sub.drain())


@pytest.fixture
def stepping(spawn, mesh):
    """A simulator process stepping in realtime at 100 Hz and a tool node beside it."""
    with simulator_beside(spawn, mesh) as beside:
        yield beside


def test_a_fault_typed_with_hil_fault_acts_on_the_bus_and_clears(stepping):
    from protocols import topics

    m, sim, node = stepping
    imu = node.subscribe(topics.IMU, maxlen=100000)
    state = node.subscribe(topics.STATE, maxlen=100000)
    assert wait_until(lambda: imu.pending() > 10, 30), sim.log()[-2000:]
    assert _count(imu, 0.5) > 10                       # 100 Hz IMU before the fault

    r = _hil_fault(m, "imu", "dropout")
    assert r.returncode == 0, r.stdout + r.stderr
    m_from = re.search(r"applied: dropout on imu from t=([0-9.]+)", r.stdout)
    assert m_from, r.stdout
    t_from = float(m_from.group(1))
    imu.drain()
    time.sleep(1.0)
    late = [x["t"] for x in imu.drain() if x["t"] >= t_from]
    assert late == []                                  # the IMU is silent from then on ...
    assert _count(state, 0.3) > 10                     # ... the simulation is not

    r = _hil_fault(m, "clear", "imu")
    assert r.returncode == 0, r.stdout + r.stderr
    assert "applied: cleared imu" in r.stdout, r.stdout
    assert wait_until(lambda: imu.pending() > 10, 10)  # back
    cfg = node.query_config("simulator")
    assert cfg["fault_commands"] == 2
    assert [e["result"] for e in cfg["fault_log"]] == ["applied", "applied"]
    assert cfg["fault_log"][0]["command"] == {"target": "imu", "kind": "dropout"}
    # on hil fault's own key, each run a new publisher from seq 0 (the base's key is base/fault)
    assert [(e["topic"], e["seq"]) for e in cfg["fault_log"]] == [("tools/fault", 0), ("tools/fault", 0)]


def test_bad_fault_commands_are_refused_whole_and_the_simulator_steps_on(stepping):
    from protocols import topics

    m, sim, node = stepping
    # refused by hil fault itself: nothing reaches the simulator
    r = _hil_fault(m, "rudder", "jam", "angle=5", "duration=0")
    assert r.returncode == 2, r.stdout + r.stderr
    assert "hil fault: duration = 0: expected a duration > 0" in r.stderr, r.stderr
    r = _hil_fault(m, "imu", "bias", "field=gq", "value=0.1")
    assert r.returncode == 2
    assert "field = 'gq': expected one of imu's float fields" in r.stderr, r.stderr
    # put on the bus by hand (a well-formed sample, a fault the simulator cannot apply)
    pub = node.publisher(topics.FAULT, block=True)
    assert wait_until(lambda: pub.matching, 10)
    pub.put({"target": "sonar", "kind": "dropout"}, 0.0)
    assert wait_until(lambda: (node.query_config("simulator", 0.5) or {}).get("fault_commands") == 1, 10)
    cfg = node.query_config("simulator")
    e = cfg["fault_log"][0]
    assert e["result"] == "refused" and "target = 'sonar'" in e["why"], e
    assert e["topic"] == "base/fault"
    assert "fault" not in e
    # the simulator steps on and still takes a good one
    r = _hil_fault(m, "rudder", "jam", "angle=5", "duration=2")
    assert r.returncode == 0, r.stdout + r.stderr
    assert "applied: jam on rudder at 5 deg from t=" in r.stdout and "for 2 s" in r.stdout, r.stdout
    assert sim.poll() is None
    assert "fault command refused: fault command.target = 'sonar'" in sim.log()


def test_hil_fault_without_a_simulator_says_so_and_sends_nothing(port_factory):
    r = subprocess.run([sys.executable, "-m", "services.cli", "fault", "gps", "dropout", "--timeout", "1",
                        "--connect", f"tcp/127.0.0.1:{port_factory()}"],
                       cwd=str(ROOT), capture_output=True, text=True, timeout=60)
    assert r.returncode == 1
    assert "hil fault: no simulator on the bus within 1 s: nothing sent" in r.stderr, r.stderr


def test_the_operator_types_a_fault_and_reads_the_simulators_word(spawn, mesh):
    """The interactive base: a bad fault is refused with its reason and not sent; a good
    one is sent and the simulator's 'applied: ...' is printed; 'clear all' ends it."""
    from protocols import topics
    from services.runtime.node import Node

    m = mesh(["simulator", "base", "test"])
    sim = spawn(role_argv("simulator", "--clock", "realtime", "--rate", "100"), env=m.env("simulator"))
    node = Node("test", zenoh=m.options("test"), announce=False)
    try:
        faults = node.subscribe(topics.FAULT, maxlen=100)
        tool_faults = node.subscribe(topics.TOOL_FAULT, maxlen=100)
        assert node.wait_for(["simulator"], 60), sim.log()[-2000:]
        base = spawn(role_argv("base", "--no-status"), env=m.env("base"), stdin=subprocess.PIPE)
        assert node.wait_for(["base"], 60), base.log()[-3000:]
        for line in ("fault gps melt", "fault compass stick duration=3", "clear all"):
            base.stdin.write((line + "\n").encode())
            base.stdin.flush()
            time.sleep(0.3)
        assert wait_until(lambda: "applied 'clear all'" in base.log(), 20), base.log()[-3000:]
        base.stdin.write(b"quit\n")
        base.stdin.close()
        assert base.wait(timeout=20) == 0, base.log()[-3000:]
        log = base.log()
        assert ("fault refused: kind = 'melt': expected one of ['stick', 'dropout', 'bias', 'noisy'] "
                "for target 'gps' (nothing sent)") in log, log[-3000:]
        assert "the simulator applied 'fault compass stick duration=3': stick on compass from t=" in log
        sent = faults.drain()
        assert [(f["target"], f["kind"]) for f in sent] == [("compass", "stick"), ("all", "clear")], sent
        assert sent[0]["duration_s"] == 3.0
        assert tool_faults.drain() == []          # the operator's key is base/fault, not hil fault's
    finally:
        node.close()
        spawn.kill(sim)
