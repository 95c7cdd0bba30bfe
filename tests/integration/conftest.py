"""Helpers for the closed-loop integration tests (real processes, loopback Zenoh).

Uses the runtime's fixtures from tests/conftest.py (``spawn``, ``mesh``).
"""
from __future__ import annotations

import contextlib
import json
import os
import re
import sys
from pathlib import Path

import pytest

from tests.conftest import descendants, procs, wait_until  # noqa: F401  (re-exported for the tests)

ROOT = Path(__file__).resolve().parents[2]


def write_scenario(path: Path, text: str) -> Path:
    path.write_text(text)
    return path


SHORT_DIVE = """
name = "short dive"
duration = {duration}
[initial]
speed = 1.0
[[commands]]
t = 0.0
mode = "auto"
heading_deg = 0.0
depth = 2.0
speed = 1.0
[[criteria]]
quantity = "depth"
above = 0.3
"""


@pytest.fixture
def hil_up(spawn, tmp_path):
    """hil_up(args, timeout) -> (exit code, report dict or None, proc)."""
    n = [0]

    def run(args, timeout: float = 90.0):
        n[0] += 1
        rep = tmp_path / f"report{n[0]}.json"
        run_dir = tmp_path / f"run{n[0]}"
        p = spawn.python(["-m", "services.cli", "up", "--headless", "--report", str(rep),
                          "--run-dir", str(run_dir), *[str(a) for a in args]])
        try:
            rc = p.wait(timeout=timeout)
        except Exception:
            raise AssertionError(f"hil up did not finish within {timeout} s:\n{p.log()[-3000:]}")
        report = json.loads(rep.read_text()) if rep.exists() else None
        return rc, report, p
    return run


def user_env(tmp_path: Path) -> dict:
    """The environment of a user's shell: the repository importable, no bus wiring of
    the test's own, this test's runs directory (tools find only its hil up runs) and
    its temporary directory."""
    tmp = tmp_path / "tmp"        # hil up's default run dir (and any temporary file) stays in the test's
    tmp.mkdir(exist_ok=True)
    env = dict(os.environ, PYTHONPATH=str(ROOT), HIL_RUNS_DIR=str(tmp_path / "runs"), TMPDIR=str(tmp))
    for k in ("HIL_ZENOH", "ZENOH_CONFIG"):
        env.pop(k, None)
    return env


def bus_config(path: Path) -> Path:
    """deploy/local.toml with the reference controller on the bus (no wire protocol):
    the five roles of issue 3, each one process."""
    from services.base.deploy import DEFAULT_CONFIG

    text, n = re.subn(r'(?m)^transport = "wire"', 'transport = "bus"', DEFAULT_CONFIG.read_text())
    assert n == 1, "deploy/local.toml: expected one 'transport = \"wire\"' line"
    path.write_text(text)
    return path


def role_argv(role: str, *args) -> list[str]:
    return [sys.executable, "-m", f"services.{role}", *[str(a) for a in args]]


@contextlib.contextmanager
def simulator_beside(spawn, mesh, *args, node_role: str = "tool", others: tuple = (), announce: bool = False):
    """A simulator process stepping in realtime at 100 Hz (extra args) and a node beside it
    (``node_role``; ``announce``: alive on the bus, as that role), in a mesh with ``others``
    too, as (mesh, process, node); both ended after."""
    from services.runtime.node import Node

    m = mesh(["simulator", *others, node_role])
    sim = spawn(role_argv("simulator", "--clock", "realtime", "--rate", "100", *args), env=m.env("simulator"))
    node = Node(node_role, zenoh=m.options(node_role), announce=announce)
    try:
        assert node.wait_for(["simulator"], 60), sim.log()[-2000:]
        yield m, sim, node
    finally:
        node.close()
        spawn.kill(sim)


# --- process trees, for the orphan checks (procs, descendants: tests/conftest.py) ----------
def left_in(ids: set[int]) -> list[tuple[int, str]]:
    """Live (not zombie) processes whose session or process group is one of ``ids``."""
    return [(pid, cmd) for pid, _, pgid, sid, state, cmd, _ in procs()
            if (sid in ids or pgid in ids) and state != "Z" and pid != os.getpid()]


def recording_state(stats: Path, more_than: int = 10) -> bool:
    """A recorder's --stats file counts more than ``more_than`` simulator states: it records the run."""
    try:
        return json.loads(stats.read_text())["counts"].get("hil/pirajuba/simulator/state", 0) > more_than
    except (OSError, ValueError, KeyError):
        return False
