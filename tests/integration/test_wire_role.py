"""The controller_proxy role process in wire mode (deploy/local.toml's default:
transport = "wire", the stand-in wire controller started by the role), on a
test mesh: the stand-in is part of the role, and operator commands the base
link cannot carry are refused whole."""
from __future__ import annotations

import os
import re
import signal
import time

import pytest

from protocols import topics
from tests.conftest import matched, wait_until
from tests.integration.conftest import descendants, role_argv

pytestmark = pytest.mark.integration


def _stand_in_pid(role_proc) -> int:
    """The pid of the stand-in wire controller the role started (its child)."""
    found: list[int] = []

    def look():
        found[:] = [e[0] for e in descendants(role_proc.pid) if "services.controller_proxy.wire_controller" in e[5]]
        return bool(found) or role_proc.poll() is not None
    assert wait_until(look, 30, 0.05) and found, role_proc.log()[-2000:]
    assert len(found) == 1, found
    # the role says which one it started
    assert wait_until(lambda: f"stand-in wire controller started (pid {found[0]})" in role_proc.log(), 10), \
        role_proc.log()[-2000:]
    return found[0]


@pytest.fixture
def wire_role(spawn, mesh):
    from services.runtime.node import Node

    m = mesh(["controller_proxy", "test"])
    p = spawn(role_argv("controller_proxy", "--clock", "realtime"), env=m.env("controller_proxy"))
    node = Node("test", zenoh=m.options("test"))
    try:
        assert node.wait_for(["controller_proxy"], 30), p.log()[-2000:]
        yield p, node
    finally:
        node.close()


def test_the_role_dies_with_its_stand_in_controller(wire_role):
    p, _ = wire_role
    pid = _stand_in_pid(p)
    assert p.poll() is None
    t0 = time.monotonic()
    os.kill(pid, signal.SIGKILL)
    try:
        rc = p.wait(timeout=5)
    except Exception:
        raise AssertionError(f"the role kept running after its stand-in died:\n{p.log()[-2000:]}")
    took = time.monotonic() - t0
    assert rc == 3, p.log()[-2000:]              # non-zero: EXIT_STAND_IN
    assert took < 5.0, took                      # (p.wait's own bound: it did not hang)
    err = p.err_path.read_text()
    line = next((ln for ln in err.splitlines() if "stand-in wire controller" in ln and " error: " in ln), None)
    assert line is not None, err[-2000:]
    assert f"pid {pid}" in line and re.search(r"status -9\b", line) and "SIGKILL" in line, line


def test_a_stop_of_the_role_is_not_a_stand_in_death(wire_role):
    """SIGTERM to the role's process group (what `hil up` sends) reaches the
    stand-in too: the role ends cleanly, exit 0, no error about it."""
    p, _ = wire_role
    pid = _stand_in_pid(p)
    os.killpg(p.pid, signal.SIGTERM)
    assert p.wait(timeout=10) == 0, p.log()[-2000:]
    assert "error" not in p.err_path.read_text().split("stand-in wire controller started", 1)[1], p.log()[-2000:]
    assert wait_until(lambda: not os.path.exists(f"/proc/{pid}") or _zombie(pid), 5)


def _zombie(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as fh:
            return fh.read().rsplit(")", 1)[1].split()[0] == "Z"
    except OSError:
        return True


def test_a_command_the_base_link_cannot_carry_is_refused_by_the_role(wire_role):
    """mode 'warp' passes the bus's validation (mode is a free string) but the
    base link's enumeration has no such mode: refused whole, counted, logged with
    the key, the field, the value and the allowed values; never acknowledged."""
    p, node = wire_role
    pub = node.publisher(topics.COMMAND, block=True)
    matched(pub, 10)
    good = {"mode": "auto", "heading": 0.5, "depth": 2.0, "speed": 1.0, "delta_r": 0.0, "delta_e": 0.0,
            "prop_rps": 0.0}

    def cfg():
        return node.query_config("controller_proxy", timeout=0.5) or {}
    pub.put(good, 0.0)
    assert wait_until(lambda: cfg().get("operator_commands") == 1, 10), cfg()
    pub.put(dict(good, mode="warp"), 1.0)
    assert wait_until(lambda: cfg().get("wire", {}).get("command") == 1, 10), cfg()
    time.sleep(0.2)
    c = cfg()
    assert c["operator_commands"] == 1, c          # the refused one is not acknowledged
    assert c["operator_refused"] == 1 and c["operator_refusals"][0]["t"] == 1.0, c   # the base reads why
    assert "field 'mode'" in c["operator_refusals"][0]["why"], c
    assert "encode_error" not in c["wire"], c
    key = topics.COMMAND.key(node.vehicle)
    assert wait_until(lambda: "operator command refused" in p.log(), 5), p.log()[-2000:]
    line = next(ln for ln in p.log().splitlines() if "operator command refused" in ln)
    assert key in line and "field 'mode'" in line and "'warp' is none of ['auto', 'idle', 'manual']" in line, line
    # re-sent as the base does until acknowledged: counted once, not again
    for _ in range(3):
        pub.put(dict(good, mode="warp"), 1.0)
    time.sleep(0.5)
    assert cfg()["wire"]["command"] == 1
    assert p.poll() is None
