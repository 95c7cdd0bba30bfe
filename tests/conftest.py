"""Shared test fixtures (owned by the runtime area; see docs/runtime-api.md).

- ``free_port()`` / ``free_ports(n)``: TCP (or UDP) ports on 127.0.0.1 that were
  free a moment ago, below the ephemeral range and never repeated within the
  session, importable: ``from tests.conftest import free_port``.
- ``port_factory``: fixture returning ``free_port``-like callable that never
  repeats a port within the session.
- ``spawn``: ``spawn(argv, env=None, **popen_kwargs) -> Popen``; every process
  runs in its own process group with stdout/stderr in files under tmp_path
  (``proc.log()`` returns both as text); at teardown the group gets SIGTERM,
  3 s grace, then SIGKILL.  ``spawn.python(args, ...)`` runs the venv's python.
- ``mesh``: ``mesh(members) -> services.runtime.session.Mesh`` on free ports.

Before the first test, the session compiles the vehicle model as a simulator role
does at its start (numba, cached beside the sources): on a fresh clone that takes
20 s to over a minute, which a role started by a test with a 60 s "alive" wait
must not pay (the first tests of a fresh clone failed on a slow machine).
"""
from __future__ import annotations

import atexit
import itertools
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
# the tests' own `hil up` run files (services/runtime/runs.py): a tool in a test never
# joins a run of the developer's, nor a developer's tool a test's; removed at the end
os.environ["HIL_RUNS_DIR"] = _RUNS_DIR = tempfile.mkdtemp(prefix="hil-test-runs-")
atexit.register(shutil.rmtree, _RUNS_DIR, ignore_errors=True)
_used_ports: set[int] = set()


def free_port(kind: int = socket.SOCK_STREAM) -> int:
    """A port on 127.0.0.1 (TCP; UDP with kind=socket.SOCK_DGRAM), not handed out
    before in this test session, below the ephemeral range (the runtime's
    free_port: no outgoing connection takes it before the listener binds it)."""
    from services.runtime.session import free_port as pick

    p = pick(kind, exclude=_used_ports)
    _used_ports.add(p)
    return p


def free_ports(n: int) -> list[int]:
    return [free_port() for _ in range(n)]


@pytest.fixture
def port_factory():
    return free_port


def _kill_group(proc: subprocess.Popen, grace: float = 3.0) -> None:
    if proc.poll() is not None:
        return
    try:
        os.killpg(proc.pid, signal.SIGTERM)
    except ProcessLookupError:
        return
    try:
        proc.wait(timeout=grace)
    except subprocess.TimeoutExpired:
        try:
            os.killpg(proc.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
        proc.wait(timeout=5)


class _Spawner:
    def __init__(self, tmp_path: Path):
        self.tmp_path = tmp_path
        self.procs: list[subprocess.Popen] = []
        self._n = itertools.count()

    def __call__(self, argv, env=None, **popen_kwargs) -> subprocess.Popen:
        i = next(self._n)
        name = Path(str(argv[0])).name if argv else "proc"
        out_path = self.tmp_path / f"proc{i}-{name}.out"
        err_path = self.tmp_path / f"proc{i}-{name}.err"
        full_env = dict(os.environ)
        full_env["PYTHONPATH"] = str(ROOT) + os.pathsep + full_env.get("PYTHONPATH", "")
        full_env.setdefault("PYTHONUNBUFFERED", "1")
        if env:
            full_env.update(env)
        out = open(out_path, "wb")
        err = open(err_path, "wb")
        popen_kwargs.setdefault("stdout", out)
        popen_kwargs.setdefault("stderr", err)
        popen_kwargs.setdefault("cwd", str(ROOT))
        proc = subprocess.Popen([str(a) for a in argv], env=full_env, start_new_session=True, **popen_kwargs)
        out.close()
        err.close()

        def log() -> str:
            return out_path.read_text(errors="replace") + err_path.read_text(errors="replace")

        proc.log = log  # type: ignore[attr-defined]
        proc.out_path, proc.err_path = out_path, err_path  # type: ignore[attr-defined]
        self.procs.append(proc)
        return proc

    def python(self, args, env=None, **popen_kwargs) -> subprocess.Popen:
        return self([sys.executable, *args], env=env, **popen_kwargs)

    def kill(self, proc: subprocess.Popen, sig: int = signal.SIGKILL) -> None:
        """Signal a spawned process's whole group (e.g. to test a crash)."""
        try:
            os.killpg(proc.pid, sig)
        except ProcessLookupError:
            pass

    def close(self) -> None:
        for p in reversed(self.procs):
            _kill_group(p)


@pytest.fixture
def spawn(tmp_path):
    sp = _Spawner(tmp_path)
    try:
        yield sp
    finally:
        sp.close()


@pytest.fixture
def mesh():
    from services.runtime.session import Mesh

    def make(members):
        members = list(members)
        return Mesh.local(members, ports=free_ports(len(members)))
    return make


@pytest.fixture
def pair(mesh):
    """Two roles' Nodes on loopback, each seeing the other: (simulator, controller_proxy),
    with a config each for the config queryable (a test module may have a pair of its own)."""
    from services.runtime.node import Node

    m = mesh(["simulator", "controller_proxy"])
    a = Node("simulator", zenoh=m.options("simulator"), config={"dt": 0.01, "vehicle_file": None})
    b = Node("controller_proxy", zenoh=m.options("controller_proxy"), config={"gains": {"kp": 1.5}})
    try:
        assert a.wait_for(["controller_proxy"], 10) and b.wait_for(["simulator"], 10)
        yield a, b
    finally:
        b.close()
        a.close()


def _stat(pid) -> list[str] | None:
    """/proc/PID/stat's fields after the command name (state first), or None once it is gone."""
    try:
        with open(f"/proc/{pid}/stat") as fh:
            return fh.read().rsplit(")", 1)[1].split()
    except OSError:
        return None


def _start_time(pid: int) -> int | None:
    """A process's start time (clock ticks since boot, /proc/PID/stat field 22), or None."""
    f = _stat(pid)
    return int(f[19]) if f else None


def procs() -> list[tuple[int, int, int, int, str, str, int]]:
    """(pid, ppid, pgid, sid, state, cmdline, start time) of every process, from /proc."""
    out = []
    for d in os.listdir("/proc"):
        if not d.isdigit():
            continue
        f = _stat(d)
        try:
            with open(f"/proc/{d}/cmdline", "rb") as fh:
                cmd = fh.read().replace(b"\0", b" ").decode(errors="replace")
        except OSError:
            continue                                   # gone meanwhile
        if f:
            out.append((int(d), int(f[1]), int(f[2]), int(f[3]), f[0], cmd, int(f[19])))
    return out


def descendants(root: int) -> list[tuple[int, int, int, int, str, str, int]]:
    """The procs() entries of every descendant of ``root``."""
    ps = procs()
    kids, todo = [], [root]
    while todo:
        parent = todo.pop()
        for e in ps:
            if e[1] == parent:
                kids.append(e)
                todo.append(e[0])
    return kids


def _tree(root: int) -> dict[int, int]:
    """Every live descendant of ``root``: pid -> its start time."""
    return {e[0]: e[6] for e in descendants(root)}


def end_tree(p: subprocess.Popen, grace: float = 10.0) -> None:
    """End a process that starts others (hil up and its roles, a role and its stand-in):
    SIGTERM (it stops its own), ``grace`` s, then SIGKILL to it and to whatever of its
    tree is left; nothing depends on the product's own clean-up working.  A pid is
    killed only if it is still the process seen (same start time: never a reused pid)."""
    if p.poll() is not None:
        return
    tree = _tree(p.pid)
    p.terminate()
    try:
        p.wait(timeout=grace)
    except subprocess.TimeoutExpired:
        tree.update(_tree(p.pid))
    for pid, started in tree.items():
        if _start_time(pid) != started:
            continue                                    # gone (or another process by now)
        try:
            os.kill(pid, signal.SIGKILL)
        except (ProcessLookupError, PermissionError):
            pass
    if p.poll() is None:
        p.kill()
    p.wait()


def run(argv, timeout: float, **kw) -> subprocess.CompletedProcess:
    """subprocess.run(argv, capture_output=True, text=True, ...) for a command that starts
    others: on the timeout its whole tree is ended (end_tree) and the test fails with
    what it printed."""
    p = subprocess.Popen([str(a) for a in argv], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, **kw)
    try:
        out, err = p.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        end_tree(p)
        try:
            out, err = p.communicate(timeout=5)
        except subprocess.TimeoutExpired:              # a grandchild outside the tree holds the pipe
            out, err = "", ""
        raise AssertionError(f"{' '.join(map(str, argv))} did not end within {timeout} s:\n{(err or '')[-3000:]}")
    finally:
        if p.poll() is None:
            end_tree(p)
    return subprocess.CompletedProcess(p.args, p.returncode, out, err)


def matched(pub, timeout: float = 5.0) -> None:
    """Wait until a runtime Publisher has a matching subscriber (else fail)."""
    assert wait_until(lambda: pub.matching, timeout), f"no subscriber matched {pub.key} within {timeout} s"


def wait_until(pred, timeout: float, interval: float = 0.01) -> bool:
    """Poll `pred` until true or `timeout` s passed (a "did not hang" helper)."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if pred():
            return True
        time.sleep(interval)
    return bool(pred())


def pytest_sessionstart(session) -> None:
    """Compile (or load from numba's cache) what a simulator role compiles at its start,
    and the waves' hull sums, once, before any test starts a role (see the module's text)."""
    import logging

    t0 = time.monotonic()
    from services.base.deploy import load_deploy
    from services.base.scenario import load_scenario
    from services.simulator.environment import Environment
    from services.simulator.model import ENV
    from services.simulator.role import Simulation

    Simulation(load_deploy(), load_scenario(), 0.01, logging.getLogger("tests.warm_up"))
    import numpy as np
    waves = Environment.from_config({"waves": {"spectrum": "pm", "hs_m": 1.0, "tp_s": 6.0}}, 1)
    waves.fill(np.zeros(ENV.SIZE), 0.0, (0.0, 0.0, 1.0))
    took = time.monotonic() - t0
    if took > 5.0:
        print(f"\n(the vehicle model compiled for this clone in {took:.0f} s: numba's cache, once)", file=sys.stderr)
