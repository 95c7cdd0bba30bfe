"""A role process that falls behind its input: what its subscriber's buffer threw away shows in
its health sample (``dropped``, ``dropped_on``), not as seq gaps (real processes, loopback Zenoh)."""
import pytest

from protocols import topics
from services.runtime.node import Node
from tests.conftest import matched, wait_until

pytestmark = pytest.mark.integration

# a "platform" that subscribes with a buffer of 8 and does not take while the commands come
# (it sleeps: a loop that fell behind), then takes what is left and publishes its health
SLOW_ROLE = r"""
import sys, time
from protocols import topics
from services.runtime.node import Node
node = Node("platform")
sub = node.subscribe(topics.ACTUATOR_CMD, maxlen=8)
print("subscribed", flush=True)
while not sys.stdin.readline().startswith("go"):
    pass
kept = len(sub.drain())
node.health.record(0.001)
node.health.publish_if_due(0.0, interval=0.0)
print(f"kept {kept}", flush=True)
sys.stdin.readline()          # until the test has read the health
node.close()
"""


def cmd(k):
    return dict(k=k, delta_r=0.0, delta_e=0.0, delta_a=0.0, prop_rps=10.0, source="reference")


def test_a_role_that_fell_behind_says_its_dropped_samples_in_its_health(spawn, mesh):
    import subprocess

    m = mesh(["platform", "controller_proxy"])
    proc = spawn.python(["-c", SLOW_ROLE], env=m.env("platform"), stdin=subprocess.PIPE)
    assert wait_until(lambda: "subscribed" in proc.log(), 30), proc.log()
    with Node("controller_proxy", zenoh=m.options("controller_proxy"), announce=False) as node:
        hsub = node.subscribe(topics.HEALTH["platform"])
        pub = node.publisher(topics.ACTUATOR_CMD, block=True)
        matched(pub, 20)
        n = 3000
        for k in range(n):
            pub.put(cmd(k), 0.001 * k)
        # every sample reached the process: the sender's session blocks (block=True) rather than drop
        import time
        time.sleep(1.0)
        proc.stdin.write(b"go\n")
        proc.stdin.flush()
        assert wait_until(lambda: "kept " in proc.log(), 20), proc.log()
        kept = int(proc.log().split("kept ")[1].split()[0])
        assert kept == 8, proc.log()
        h = hsub.get(timeout=10)
        assert h is not None, proc.log()
        assert h["dropped"] == n - kept and h["gaps"] == 0, h
        assert h["dropped_on"] == f"controller_proxy/actuators {n - kept}", h
        proc.stdin.write(b"done\n")
        proc.stdin.flush()
        proc.wait(timeout=20)
