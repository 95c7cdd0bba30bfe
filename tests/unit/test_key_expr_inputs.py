"""A key, a role or a --vehicle Zenoh refuses as a key expression: one line naming the
option and the value, exit status 2, no traceback (before: zenoh.ZError tracebacks, and
`hil topic hz simulator/state/` could exit 0 with one)."""
import subprocess
import sys

import pytest

from services.runtime.node import KeyExprError, Node
from tests.conftest import ROOT


@pytest.mark.parametrize("argv, words", [
    (["topic", "echo", ""], ["hil topic echo: KEY ''", "(hil/pirajuba/)", "empty chunks are forbidden"]),
    (["topic", "echo", "simulator//state"], ["KEY 'simulator//state'", "not a valid key expression"]),
    (["topic", "echo", "simulator/state/"], ["KEY 'simulator/state/'", "trailing slashes"]),
    (["topic", "echo", "hil/**/**"], ["KEY 'hil/**/**' is not a valid key expression", "canon-form"]),
    (["topic", "echo", "simulator/state#"], ["KEY 'simulator/state#'", "forbidden characters"]),
    (["topic", "hz", "simulator/state/", "-n", "1"], ["hil topic hz: KEY 'simulator/state/'", "trailing slashes"]),
    (["topic", "config", "sim/"], ["hil topic config: ROLE 'sim/' is not a role name"]),
    (["topic", "config", "si?m"], ["hil topic config: ROLE 'si?m'", "forbidden characters"]),
    (["topic", "echo", "simulator/state", "--vehicle", "x/"], ["hil topic echo: --vehicle 'x/' is not a vehicle name"]),
    (["topic", "list", "--vehicle", "a#"], ["hil topic list: --vehicle 'a#'", "forbidden characters"]),
    (["topic", "config", "simulator", "--vehicle", ""], ["--vehicle '' is not a vehicle name (it is empty)"]),
    (["fault", "--vehicle", "x/", "imu", "dropout"], ["hil fault: --vehicle 'x/' is not a vehicle name",
                                                     "nothing sent"]),
    (["fault", "--vehicle", "*", "imu", "dropout"], ["hil fault: --vehicle '*'", "without a wildcard"]),
])
def test_a_bad_key_or_vehicle_is_one_line_and_exit_2(mesh, argv, words):
    m = mesh(["tool"])
    limit = {"echo": ["--timeout", "1"], "hz": ["--window", "0.5"], "list": ["--seconds", "0.5"],
             "config": ["--timeout", "1"]}.get(argv[1], ["--timeout", "1"])    # (fault: its --timeout)
    r = subprocess.run([sys.executable, "-m", "services.cli", *argv, *limit, *m.args("tool")],
                       capture_output=True, text=True, timeout=60, cwd=ROOT)
    assert r.returncode == 2, (r.returncode, r.stderr)
    assert "Traceback" not in r.stderr and "ZError" not in r.stderr and ".rs:" not in r.stderr, r.stderr
    assert r.stdout == "" and len(r.stderr.strip().splitlines()) == 1, r.stderr
    for w in words:
        assert w in r.stderr, (w, r.stderr)


def test_node_refuses_a_bad_key_expression_with_a_value_error(mesh):
    m = mesh(["tool"])
    with Node("tool", zenoh=m.options("tool"), announce=False) as node:
        for key, call in (("hil/pirajuba/simulator//state", node.subscribe_raw),
                          ("hil/pirajuba/simulator/state/", node.subscribe),
                          ("hil/**/**", node.subscribe_raw)):
            with pytest.raises(KeyExprError) as e:
                call(key)
            assert isinstance(e.value, ValueError)
            msg = str(e.value)
            assert msg.startswith(f"{key!r} is not a valid key expression: ") and ".rs:" not in msg, msg
        assert node.subscribe_raw("hil/pirajuba/**") is not None     # a good one still is
