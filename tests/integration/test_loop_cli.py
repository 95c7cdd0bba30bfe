"""`hil up` / `hil run`: bad configuration and scenario files are refused with
a message naming the field, before any process starts; `hil up` with a
supervisor killed by SIGKILL still leaves no role behind."""
from __future__ import annotations

import os
import signal
import subprocess
import sys

import pytest

from tests.integration.conftest import ROOT, descendants, left_in, procs, wait_until
from tests.conftest import end_tree, run

pytestmark = pytest.mark.integration


def hil(*args, timeout=60):
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    return run([sys.executable, "-m", "services.cli", *args], timeout, cwd=str(ROOT), env=env)


def test_up_refuses_a_bad_scenario_naming_the_field(tmp_path):
    sc = tmp_path / "bad.toml"
    sc.write_text("duration = 10\n[[commands]]\nt = 0\nmode = 'hover'\n")
    r = hil("up", "--scenario", sc, "--headless")
    assert r.returncode == 2
    assert "commands[0].mode = 'hover': expected one of idle, auto, manual" in r.stderr


def test_up_refuses_a_bad_config_naming_the_key(tmp_path):
    cfg = tmp_path / "cfg.toml"
    cfg.write_text("[clock]\nrate = 'fast'\n")
    r = hil("up", "--config", cfg, "--headless")
    assert r.returncode == 2
    assert "clock.rate = 'fast': expected a finite number" in r.stderr


def test_run_role_with_a_bad_config_exits_with_the_reason(tmp_path):
    cfg = tmp_path / "cfg.toml"
    cfg.write_text("[failsafe]\nfins = 'flap'\n")
    r = hil("run", "simulator", "--config", cfg)
    assert r.returncode == 2
    assert "failsafe.fins = 'flap': expected one of neutral, hold" in r.stderr


def test_supervisor_killed_takes_its_roles_with_it(tmp_path):
    run_dir = tmp_path / "run"
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    p = subprocess.Popen([sys.executable, "-m", "services.cli", "up", "--clock", "realtime", "--headless",
                          "--run-dir", str(run_dir)], cwd=str(ROOT), env=env, start_new_session=True,
                         stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        assert wait_until(lambda: (run_dir / "simulator.log").exists()
                          and "started" in (run_dir / "simulator.log").read_text(), 40)
        # the roles' pids, from their own process tables: children of the supervisor
        kids = subprocess.run(["pgrep", "-P", str(p.pid)], capture_output=True, text=True).stdout.split()
        assert len(kids) == 5, kids
        # and their children: the wire stand-in controller is a grandchild (the default
        # deploy/local.toml has the controller on the wire protocol)
        assert wait_until(lambda: any("wire_controller" in e[5] for e in descendants(p.pid)), 30), \
            descendants(p.pid)
        tree = descendants(p.pid)
        # every session and process group under the supervisor (each role leads its own)
        ids = {p.pid} | {e[3] for e in tree} | {e[2] for e in tree}
        os.kill(p.pid, signal.SIGKILL)
        p.wait(timeout=10)
        # nothing left running in any of them: roles, grandchildren, whatever they started later
        assert wait_until(lambda: not left_in(ids), 10), left_in(ids)
        for pid, *_ in tree:
            alive = [e for e in procs() if e[0] == pid and e[4] != "Z"]
            assert not alive, alive
    finally:
        end_tree(p)


def test_a_role_stops_on_repeated_signals(spawn, mesh):
    """Two SIGTERMs in a row (a supervisor's and the parent-death one) end a
    role cleanly: its signal handler takes no lock."""
    from tests.integration.conftest import role_argv

    from services.runtime.node import Node

    m = mesh(["platform", "simulator"])
    p = spawn(role_argv("platform"), env=m.env("platform"))
    # up, in its loop: the role logs a peer's arrival from its loop, and its signal
    # handlers are installed before its Zenoh session opens
    with Node("simulator", zenoh=m.options("simulator")):
        assert wait_until(lambda: "presence: simulator up" in p.log() or p.poll() is not None, 30, 0.05), \
            p.log()[-2000:]
        assert p.poll() is None, p.log()[-2000:]
        for _ in range(3):
            os.kill(p.pid, signal.SIGTERM)
        assert p.wait(timeout=10) == 0, p.log()[-2000:]
