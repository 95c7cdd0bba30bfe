"""The base role, a real process, interactive: a typed command with a value out
of its range is refused whole with the key, value and range, and nothing of it
reaches the bus; a good one is sent."""
from __future__ import annotations

import math
import subprocess
import time

import pytest

from protocols import topics
from tests.integration.conftest import role_argv, wait_until

pytestmark = pytest.mark.integration


def test_typed_commands_out_of_range_are_refused_and_not_sent(spawn, mesh):
    from services.runtime.node import Node

    m = mesh(["base", "test"])
    node = Node("test", zenoh=m.options("test"))
    try:
        cmds = node.subscribe(topics.COMMAND, maxlen=100)
        base = spawn(role_argv("base", "--no-status"), env=m.env("base"), stdin=subprocess.PIPE)
        assert wait_until(lambda: "base" in node.alive(), 60), base.log()[-3000:]
        time.sleep(0.5)                                   # its publisher matched to our subscriber
        for line in ("manual rudder=500 rps=-900", "auto depth=-50 speed=99 heading=720",
                     "auto depth=5 speed=1 heading=720"):
            base.stdin.write((line + "\n").encode())
            base.stdin.flush()
        got: list[dict] = []
        assert wait_until(lambda: got.extend(cmds.drain()) or got, 10), base.log()[-3000:]
        base.stdin.write(b"quit\n")
        base.stdin.close()
        assert base.wait(timeout=20) == 0, base.log()[-3000:]
        got.extend(cmds.drain())
        assert len(got) == 1, got                         # only the good command was sent
        c = got[0]
        assert (c["mode"], c["depth"], c["speed"], c["heading"]) == ("auto", 5.0, 1.0, 0.0)
        assert c["delta_r"] == 0.0 and c["prop_rps"] == 0.0  # nothing of the refused manual command
        log = base.log()
        assert "command refused: rudder = 500: must be within [-30, 30] deg" in log, log[-3000:]
        assert "rps = -900: must be within [-25, 25] 1/s" in log
        assert "command refused: depth = -50: must be within [0, 99] m" in log
        assert "speed = 99: must be within [0, 3] m/s" in log
        assert math.isfinite(c["t"])
    finally:
        node.close()
