"""The step index k counts from 0 (declared so in protocols/topics.py): a forged sample with
k = -2**63 is refused by a role's subscriber, on its C hot path too, and a role cannot put
one (real Zenoh sessions).  Before, it went through, and the run report counted
9223372036854784922 clock steps that were never ticked."""
import msgpack
import pytest

from protocols import topics
from protocols.schema import SampleError
from tests.conftest import matched, wait_until


def _cmd(k):
    return dict(k=k, delta_r=0.0, delta_e=0.0, delta_a=0.0, prop_rps=10.0, source="reference")


@pytest.mark.parametrize("mode", ["queue", "callback"])
def test_a_forged_negative_step_index_is_rejected_and_never_delivered(pair, mode):
    sim, ctl = pair
    got = []
    sub = ctl.subscribe(topics.CLOCK, callback=got.append if mode == "callback" else None)
    pub = sim.publisher(topics.CLOCK, block=True)
    matched(pub)
    forged = {"t": 0.0, "seq": 0, "k": -2**63, "dt": 0.01, "mode": "lockstep"}
    sim.session.put(pub.key, msgpack.packb(forged))
    pub.seq = 1
    pub.put({"k": 1, "dt": 0.01, "mode": "lockstep"}, 0.01)
    if mode == "queue":
        # a role's loop, before any counter is read: get_item's hot path (the C dict path, inlined)
        it = sub.get_item(timeout=5)
        got = [it.sample] if it is not None else []
    assert wait_until(lambda: sub.received + sub.rejected == 2, 5)
    assert [s["k"] for s in got] == [1]
    assert (sub.rejected, sub.received) == (1, 1)
    assert "field 'k' = -9223372036854775808 is out of range [0, " in sub.last_error
    assert "(a step index counts from 0)" in sub.last_error and "simulator/clock" in sub.last_error


def test_a_role_cannot_put_a_negative_step_index(pair):
    sim, ctl = pair
    sub = sim.subscribe(topics.ACTUATOR_CMD)
    pub = ctl.publisher(topics.ACTUATOR_CMD, block=True)
    matched(pub)
    for k in (-1, -2**63):
        with pytest.raises(SampleError, match=r"controller_proxy/actuators: field 'k' = -\d+ is out of range \[0, "):
            pub.put(_cmd(k), 0.0)
    assert pub.seq == 0 and pub.sent == 0          # nothing sent, no seq used
    pub.put(_cmd(0), 0.0)
    assert wait_until(lambda: sub.received == 1, 5)
    s = sub.get(timeout=1)
    assert s["k"] == 0 and s["seq"] == 0 and sub.gaps == 0 and sub.rejected == 0
