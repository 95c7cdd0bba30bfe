"""`hil up --interactive`: every role, no scenario; the operator's typed lines reach the
base (its own process group cannot read the terminal: the supervisor passes them on),
the base's words come back, and `quit` ends the run with exit 0 and no orphans."""
from __future__ import annotations

import json
import subprocess
import sys
import time

import pytest

from tests.integration.conftest import descendants, left_in, user_env, wait_until
from tests.conftest import end_tree, run

pytestmark = pytest.mark.integration


def _up_interactive(tmp_path, clock: str) -> subprocess.Popen:
    """`hil up --interactive --headless` in tmp_path (run dir rd, report r.json), stdin a pipe."""
    return subprocess.Popen([sys.executable, "-m", "services.cli", "up", "--interactive", "--headless",
                             "--clock", clock, "--run-dir", "rd", "--report", "r.json"],
                            cwd=str(tmp_path), env=user_env(tmp_path), stdin=subprocess.PIPE,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)


def test_typed_commands_and_faults_reach_the_roles_and_quit_ends_the_run(tmp_path):
    p = _up_interactive(tmp_path, "lockstep")
    try:
        def say(line):
            p.stdin.write(line + "\n")
            p.stdin.flush()
        say("auto depth=3 heading=45 speed=1")         # typed before the roles are up: it waits for them
        say("manual rudder=900")                       # refused whole, nothing sent
        p.stdin.buffer.write(b"auto depth=5\xff heading=0 speed=1\n")   # a byte that is not UTF-8:
        p.stdin.buffer.flush()                          # refused, named, and the input goes on
        # the roles' process groups while they run (each role leads its own)
        assert wait_until(lambda: any("wire_controller" in e[5] for e in descendants(p.pid)), 60)
        tree = descendants(p.pid)
        ids = {p.pid} | {e[3] for e in tree} | {e[2] for e in tree}
        time.sleep(4)
        say("fault gps dropout duration=5")
        time.sleep(2)
        say("quit")
        out, err = p.communicate(timeout=90)
    finally:
        end_tree(p)
    assert p.returncode == 0, err[-3000:]
    assert "operator: type e.g." in out                 # the base's prompt, on the operator's terminal
    assert "base info: command sent: auto depth=3 heading=45 speed=1" in err, err[-3000:]
    assert "command refused: rudder = 900: must be within [-30, 30] deg" in err
    assert "depth='5\\udcff'" in err, err[-3000:]
    assert "the simulator applied 'fault gps dropout duration=5': dropout on gps from t=" in err
    log = (tmp_path / "rd" / "base.log").read_text()      # ... and in the run's log too
    assert "command sent: auto depth=3" in log and "the simulator applied" in log
    rep = json.loads((tmp_path / "r.json").read_text())
    assert rep["ok"] and rep["scenario"] is None
    assert rep["final_state"] is not None and rep["final_state"]["t"] > 1.0, rep["final_state"]
    h = rep["roles"]["simulator"]["health"]
    assert h["t"] > 1.0, h                              # the time reached, not 0 or the planned end
    cfg = rep["roles"]["controller_proxy"]["config"]
    assert cfg["operator_commands"] == 1 and cfg["operator_refused"] == 0, cfg   # the good one, taken
    assert rep["roles"]["simulator"]["config"]["fault_commands"] == 1
    assert wait_until(lambda: not left_in(ids), 10), left_in(ids)


def test_interactive_takes_no_scenario(tmp_path):
    r = run([sys.executable, "-m", "services.cli", "up", "--interactive", "--duration", "10"], 60,
            cwd=str(tmp_path), env=user_env(tmp_path))
    assert r.returncode == 2
    assert "hil up: --interactive runs until you type quit, without a scenario: drop --duration" in r.stderr


def test_an_interactive_realtime_run_starts_without_a_failsafe(tmp_path):
    """In realtime the simulator is held at step 0 (as in a scenario run, --wait-operator)
    until the interactive base says every role it waits for is up: it never steps free
    before the controller answers, so no failsafe episode at the start of the run."""
    p = _up_interactive(tmp_path, "realtime")
    try:
        log = tmp_path / "rd" / "simulator.log"
        assert wait_until(lambda: log.exists() and " simulator info: started" in log.read_text(), 90), \
            (log.read_text() if log.exists() else "no simulator log")
        time.sleep(3)                       # the loop closed, running in realtime
        p.stdin.write("quit\n")
        p.stdin.flush()
        out, err = p.communicate(timeout=90)
    finally:
        end_tree(p)
    assert p.returncode == 0, err[-3000:]
    rep = json.loads((tmp_path / "r.json").read_text())
    cfg = rep["roles"]["simulator"]["config"]
    assert not cfg.get("failsafe_count"), cfg.get("failsafe_episodes")
    assert "failsafe" not in err, err[-3000:]               # neither the summary nor a role's line
    assert rep["final_state"]["t"] > 2.0 and not rep["final_state"]["failsafe"], rep["final_state"]
    sim_log = (tmp_path / "rd" / "simulator.log").read_text()
    assert "failsafe engaged" not in sim_log, sim_log[-2000:]
