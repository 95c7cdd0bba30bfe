"""Node: publish/subscribe, validation, gaps, presence, config, health (two sessions in one process)."""
import logging
import time

import msgpack
import pytest

from protocols import topics
from services.runtime.node import Node
from tests.conftest import matched, wait_until


def cmd(k):
    return dict(k=k, delta_r=0.01 * k, delta_e=0.0, delta_a=0.0, prop_rps=10.0, source="reference")


def test_samples_arrive_validated_in_order(pair):
    a, b = pair
    sub = a.subscribe(topics.ACTUATOR_CMD)
    pub = b.publisher(topics.ACTUATOR_CMD, block=True)
    matched(pub)
    for k in range(20):
        assert pub.put(cmd(k), t=k * 0.01) == k
    assert wait_until(lambda: sub.received == 20, 5)
    got = sub.drain()
    assert [s["k"] for s in got] == list(range(20))
    assert [s["seq"] for s in got] == list(range(20))
    assert got[3]["t"] == 0.03 and got[3]["delta_r"] == pytest.approx(0.03)
    assert sub.gaps == 0 and sub.rejected == 0
    assert sub.get(timeout=0.05) is None


def test_seq_gaps_counted(pair):
    a, b = pair
    sub = a.subscribe(topics.ACTUATOR_CMD)
    pub = b.publisher(topics.ACTUATOR_CMD, block=True)
    matched(pub)
    pub.put(cmd(0), 0.0)
    pub.put(cmd(1), 0.01)
    pub.seq += 5            # five samples "lost"
    pub.put(cmd(2), 0.02)
    pub.seq = 0             # publisher restarted
    pub.put(cmd(3), 0.03)
    assert wait_until(lambda: sub.received == 4, 5)
    assert sub.gaps == 5
    assert sub.resets == 1


def test_a_forged_seq_neither_overflows_the_counts_nor_the_health(pair, caplog):
    """A seq of 2**64 - 1 (msgpack carries it) is rejected; one jump of 10**7 within
    the 64 bits is another publisher, not ten million lost samples; the health
    sample is still packed and sent."""
    from services.runtime.node import MAX_GAP

    a, b = pair
    sub = a.subscribe(topics.ACTUATOR_CMD)
    hsub = b.subscribe(topics.HEALTH["simulator"])
    pub = b.publisher(topics.ACTUATOR_CMD, block=True)
    matched(pub)
    with caplog.at_level(logging.WARNING, logger="hil.runtime"):
        pub.put(cmd(0), 0.0)
        b.session.put(pub.key, msgpack.packb({**cmd(1), "t": 0.01, "seq": 2**64 - 1}))
        pub.seq = 1 + MAX_GAP * 10
        pub.put(cmd(2), 0.02)
        pub.put(cmd(3), 0.03)
        assert wait_until(lambda: sub.received + sub.rejected == 4, 5)
    assert sub.rejected == 1 and sub.received == 3
    assert sub.gaps == 0 and sub.resets == 1
    assert "seq' = 18446744073709551615 is out of range" in sub.last_error
    assert "seq jumped from 0 to 10000001: counted as a new publisher" in caplog.text
    a.health.add_rejected(2**64)               # a count past 64 bits: still a health sample
    a.health.period = 0.01
    assert a.health.publish_if_due(0.0, interval=0.0)
    h = hsub.get(timeout=5)
    assert h is not None and h["rejected"] == 2**63 - 1 and h["gaps"] == 0


def test_bad_sample_is_rejected_counted_and_never_delivered(pair, caplog):
    a, b = pair
    sub = a.subscribe(topics.ACTUATOR_CMD)
    pub = b.publisher(topics.ACTUATOR_CMD, block=True)
    matched(pub)
    key = pub.key
    bad = {**cmd(1), "t": 0.0, "seq": 0, "delta_r": "hard port"}
    with caplog.at_level(logging.WARNING, logger="hil.runtime"):
        b.session.put(key, msgpack.packb(bad))
        b.session.put(key, b"\xc1not msgpack")
        pub.put(cmd(2), 0.02)
        assert wait_until(lambda: sub.received + sub.rejected == 3, 5)
    assert sub.rejected == 2 and sub.received == 1
    assert [s["k"] for s in sub.drain()] == [2]
    assert key in sub.last_error and "msgpack" in sub.last_error
    logged = " ".join(r.getMessage() for r in caplog.records)
    assert "'delta_r'" in logged and "expected float" in logged  # first one logged in full
    assert a.health.snapshot()["rejected"] == 2


def test_publisher_refuses_a_bad_sample_and_sends_nothing(pair):
    a, b = pair
    sub = a.subscribe(topics.ACTUATOR_CMD)
    pub = b.publisher(topics.ACTUATOR_CMD, block=True)
    matched(pub)
    from protocols.schema import SampleError
    with pytest.raises(SampleError, match="prop_rps"):
        pub.put({**cmd(0), "prop_rps": None}, 0.0)
    assert pub.seq == 0
    pub.put(cmd(1), 0.0)
    assert wait_until(lambda: sub.received == 1, 5)
    assert sub.get()["seq"] == 0 and sub.gaps == 0


def test_wildcard_subscription_decodes_by_registry(pair):
    a, b = pair
    sub = a.subscribe("hil/pirajuba/*/health")
    _ = b.publisher(topics.HEALTH["controller_proxy"])
    b.health.period = 0.01
    b.health.record(0.002)
    assert wait_until(lambda: (b.health.publish_if_due(1.0, interval=0.0), sub.received > 0)[1], 5)
    it = sub.get_item(timeout=1)
    assert it.key == "hil/pirajuba/controller_proxy/health"
    assert it.sample["tet_max"] == pytest.approx(0.002) and it.sample["cpu"] == pytest.approx(0.2)


def test_bounded_queue_drops_oldest(pair):
    a, b = pair
    sub = a.subscribe(topics.ACTUATOR_CMD, maxlen=5)
    pub = b.publisher(topics.ACTUATOR_CMD, block=True)
    matched(pub)
    for k in range(12):
        pub.put(cmd(k), 0.0)
    assert wait_until(lambda: sub.received == 12, 5)
    assert [s["k"] for s in sub.drain()] == list(range(7, 12))
    assert sub.dropped == 7


def test_callback_mode(pair):
    a, b = pair
    got = []
    sub = a.subscribe(topics.ACTUATOR_CMD, callback=got.append)
    pub = b.publisher(topics.ACTUATOR_CMD, block=True)
    matched(pub)
    pub.put(cmd(4), 0.0)
    assert wait_until(lambda: got, 5)
    assert got[0]["k"] == 4 and sub.pending() == 0


def test_raw_subscription_sees_bytes(pair):
    a, b = pair
    raw = a.subscribe_raw("hil/pirajuba/**")
    pub = b.publisher(topics.ACTUATOR_CMD, block=True)
    matched(pub)
    pub.put(cmd(9), 0.5)
    item = raw.get(timeout=5)
    assert item.key == pub.key and msgpack.unpackb(item.payload)["k"] == 9
    assert abs(item.t_rx - time.time()) < 60


def test_config_queryable(pair):
    a, b = pair
    assert a.query_config("controller_proxy") == {"gains": {"kp": 1.5}}
    assert b.query_config("simulator") == {"dt": 0.01, "vehicle_file": None}
    assert a.query_config("platform", timeout=0.3) is None


def test_presence_and_callbacks(mesh):
    m = mesh(["base", "platform"])
    events = []
    with Node("base", zenoh=m.options("base")) as base:
        base.on_presence(lambda role, up: events.append((role, up)))
        assert base.alive() == {"base"}
        p = Node("platform", zenoh=m.options("platform"))
        assert base.wait_for(["platform"], 10)
        p.close()
        assert base.wait_gone(["platform"], 5)
        assert ("platform", True) in events and events[-1] == ("platform", False)


def test_tool_node_is_invisible(mesh):
    m = mesh(["base", "echo-1"])
    with Node("base", zenoh=m.options("base")) as base, \
            Node("echo-1", zenoh=m.options("echo-1"), announce=False) as tool:
        assert tool.wait_for(["base"], 10)
        assert not base.wait_for(["echo-1"], 1.0)          # a second for its token to arrive, were there one
        assert base.alive() == {"base"}


def test_a_role_announced_later_is_subscribed_when_it_is_seen_alive(mesh):
    m = mesh(["simulator", "controller_proxy"])
    with Node("simulator", zenoh=m.options("simulator")) as sim, \
            Node("controller_proxy", zenoh=m.options("controller_proxy"), config={"a": 1}, announce="later") as ctl:
        sub = ctl.subscribe(topics.STATE)
        time.sleep(0.3)
        assert "controller_proxy" not in sim.alive() | ctl.alive()
        assert sim.query_config("controller_proxy", timeout=0.3) is None
        ctl.announce()
        ctl.announce()                                    # once
        assert sim.wait_for(["controller_proxy"], 10) and "controller_proxy" in ctl.alive()
        assert sim.query_config("controller_proxy") == {"a": 1}
        # its subscription was declared before its token: whoever sees it alive is matched at once
        pub = sim.publisher(topics.STATE)
        assert pub.matching
        fields = {f.name: (0.0 if f.kind == "float" else 0 if f.kind == "int" else False if f.kind == "bool" else "")
                  for f in topics.STATE.fields if f.name not in ("t", "seq")}
        pub.put(fields, 1.5)
        got = sub.get(timeout=10)
        assert got is not None and got["t"] == 1.5 and got["seq"] == 0


def test_bad_role_and_config_are_refused():
    with pytest.raises(ValueError, match="role name"):
        Node("a/b")
    with pytest.raises(ValueError, match="JSON"):
        Node("x", config={"f": object()}, zenoh={"listen": []})
    with pytest.raises(ValueError, match="announce='soon'"):
        Node("x", zenoh={"listen": []}, announce="soon")


def test_health_of_a_role_outside_roles_decodes_on_a_wildcard(mesh):
    m = mesh(["supervisor", "replay"])
    with Node("supervisor", zenoh=m.options("supervisor")) as sup, \
            Node("replay", zenoh=m.options("replay")) as rep:
        sub = sup.subscribe("hil/pirajuba/*/health")
        assert sup.wait_for(["replay"], 10)
        rep.health.record(0.001)
        assert wait_until(lambda: (rep.health.publish_if_due(0.0, interval=0.0), sub.received > 0)[1], 5)
        it = sub.get_item(timeout=1)
        assert it.key == "hil/pirajuba/replay/health" and it.sample["steps"] == 1
        assert sub.rejected == 0


def test_a_second_process_in_a_role_is_warned_of(mesh, caplog):
    m = mesh(["base", "base2", "simulator", "tool"])
    a = Node("base", zenoh=m.options("base"))
    s = Node("simulator", zenoh=m.options("simulator"))
    b = Node("base", zenoh=m.options("base2"), announce="later")
    try:
        assert wait_until(lambda: "base" in b.alive(), 10)
        with caplog.at_level(logging.WARNING, logger="hil.runtime"):
            b.announce()
        assert "role base: another process on this bus holds it already (hil/pirajuba/alive/base)" in caplog.text
        caplog.clear()
        with caplog.at_level(logging.WARNING, logger="hil.runtime"):
            s2 = Node("controller_proxy", zenoh=m.options("tool"))   # a role nobody holds
            s2.close()
        assert "another process" not in caplog.text
    finally:
        b.close()
        s.close()
        a.close()


def test_a_publisher_refuses_a_time_no_run_has(pair):
    from protocols.schema import SampleError

    a, b = pair
    pub = b.publisher(topics.ACTUATOR_CMD, block=True)
    for t in (1e300, float("inf"), float("nan")):
        with pytest.raises(SampleError, match="field 't'"):
            pub.put(cmd(1), t)
    assert pub.seq == 0 and pub.sent == 0            # nothing sent, the seq not spent
    assert pub.put(cmd(1), 1.0e9) == 0               # an epoch time in s is fine


def test_health_of_many_role_names_keeps_bounded_state(pair, monkeypatch):
    """Anybody can put on hil/V/ANY/health: a key-expression subscriber decodes
    every role's health with one declaration and follows the seq of a bounded
    number of keys, so forged names cannot grow its memory."""
    from services.runtime import codec, node as node_mod
    from services.runtime.probe import blank

    monkeypatch.setattr(node_mod, "MAX_SEQ_KEYS", 50)
    a, b = pair
    sub = a.subscribe("hil/pirajuba/*/health")
    time.sleep(0.3)                               # the subscription reaches b
    ht = topics.health_topic("x")                 # (the sender's: encoding names no key)
    fields = blank(ht)
    payload = codec.encode(ht, {**fields, "t": 0.0, "seq": 3})
    sim_key = "hil/pirajuba/simulator/health"       # a declared topic's key: followed whatever comes
    b.session.put(sim_key, codec.encode(topics.HEALTH["simulator"], {**fields, "t": 0.0, "seq": 0}))
    assert wait_until(lambda: sub.received == 1, 10)
    plans, structs = len(codec._PLANS), len(codec._STRUCTS)
    n = 400
    for i in range(n):
        b.session.put(f"hil/pirajuba/forged{i}/health", payload)
    assert wait_until(lambda: sub.received >= n + 1, 10), sub.received
    assert sub.rejected == 0 and sub.gaps == 0 and sub.resets == 0
    assert len(sub._decoders) == 2 and len(sub._last_seq) <= 51 and sim_key in sub._last_seq
    assert len(codec._PLANS) <= plans + 1 and len(codec._STRUCTS) <= structs + 1   # the one declaration
    got = sub.drain_items()
    assert {it.key for it in got} == {f"hil/pirajuba/forged{i}/health" for i in range(n)} | {sim_key}
    # a followed key still has its gaps counted; a bad sample of a new name is named by its key
    b.session.put("hil/pirajuba/forged399/health",
                  codec.encode(ht, {**fields, "t": 0.0, "seq": 6}))
    b.session.put("hil/pirajuba/bad_one/health", msgpack.packb({**fields, "t": 0.0, "seq": 0, "cpu": "x"}))
    b.session.put(sim_key, codec.encode(topics.HEALTH["simulator"], {**fields, "t": 0.0, "seq": 5}))
    assert wait_until(lambda: sub.rejected == 1 and sub.received == n + 3, 5)
    assert sub.gaps == 2 + 4                       # forged399's 2, and the simulator's 4 after the flood
    assert sub.last_error.startswith("hil/pirajuba/bad_one/health: ") and "cpu" in sub.last_error


def test_presence_callback_given_late_is_told_who_is_up_already(mesh):
    """on_presence(current=True): the roles up before the callback was given come first, as
    up (the interface's PresenceLog, made after its session opened, missed a simulator that
    came up in between: its dashboard had no 'simulator up' event, only 'lost')."""
    m = mesh(["base", "platform"])
    with Node("base", zenoh=m.options("base")) as base:
        p = Node("platform", zenoh=m.options("platform"))
        try:
            assert base.wait_for(["platform"], 10)
            late, old = [], []
            base.on_presence(lambda role, up: old.append((role, up)))            # as before: changes only
            base.on_presence(lambda role, up: late.append((role, up)), current=True)
            assert ("platform", True) in late and ("base", True) in late and old == []
        finally:
            p.close()
        assert base.wait_gone(["platform"], 5)
        assert late[-1] == ("platform", False) and old == [("platform", False)]
