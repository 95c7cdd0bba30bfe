"""Subscriber queue mode on zenoh's ring channel: timeouts by wake-up samples, lazy decode,
the per-publisher encoder / per-topic decoder of the codec (two sessions in one process)."""
import math
import threading
import time

import msgpack
import pytest

from protocols import schema, topics
from protocols.schema import SampleError
from services.runtime import codec
from services.runtime.node import Node
from tests.conftest import matched, wait_until


def cmd(k):
    return dict(k=k, delta_r=0.01 * k, delta_e=0.0, delta_a=0.0, prop_rps=10.0, source="reference")


def test_get_times_out_and_wakeups_are_never_delivered(pair):
    a, b = pair
    sub = a.subscribe(topics.ACTUATOR_CMD)
    same = a.subscribe(topics.ACTUATOR_CMD)          # same key, same session
    wild = a.subscribe("hil/pirajuba/*/actuators")   # a key expression
    raw = a.subscribe_raw("hil/pirajuba/**")
    for s, to in ((sub, 0.05), (sub, 0.2), (wild, 0.1), (same, 0.0)):
        t0 = time.perf_counter()
        assert s.get(timeout=to) is None
        dt = time.perf_counter() - t0
        assert to * 0.9 <= dt < to + 2.0, (to, dt)
    time.sleep(0.1)
    for s in (sub, same, wild):
        assert s.pending() == 0 and s.received == 0 and s.rejected == 0 and s.gaps == 0
    assert raw.drain() == [] and raw.received == 0
    # a sample arriving during the wait ends it with the sample; the (later) deadline does not
    # leave anything behind for the next get
    pub = b.publisher(topics.ACTUATOR_CMD, block=True)
    matched(pub)
    threading.Timer(0.15, lambda: pub.put(cmd(7), 0.07)).start()
    t0 = time.perf_counter()
    got = sub.get(timeout=5.0)
    assert got is not None and got["k"] == 7 and time.perf_counter() - t0 < 4.0
    assert wild.get(timeout=2.0)["k"] == 7 and same.get(timeout=2.0)["k"] == 7
    assert sub.get(timeout=0.05) is None and sub.received == 1
    assert [r.key for r in raw.drain()] == [pub.key]


def test_blocking_get_returns_none_when_the_node_closes(mesh):
    m = mesh(["base"])
    node = Node("base", zenoh=m.options("base"))
    sub = node.subscribe(topics.STATE)
    out = []
    th = threading.Thread(target=lambda: out.append(sub.get(timeout=None)), daemon=True)
    th.start()
    time.sleep(0.2)
    node.close()
    th.join(10)
    assert not th.is_alive() and out == [None]


def test_counters_are_current_without_the_loop_and_order_is_kept(pair):
    a, b = pair
    sub = a.subscribe(topics.ACTUATOR_CMD, maxlen=100)
    pub = b.publisher(topics.ACTUATOR_CMD, block=True)
    matched(pub)
    for k in range(30):
        pub.put(cmd(k), 0.01 * k)
    b.session.put(pub.key, msgpack.packb({**cmd(99), "t": 0.0, "seq": 30, "prop_rps": "fast"}))
    assert wait_until(lambda: sub.received + sub.rejected == 31, 5)   # no get: counters pump
    assert sub.rejected == 1 and "prop_rps" in sub.last_error
    first = sub.get_item(timeout=1)
    assert first.key == pub.key and first.sample["k"] == 0 and first.t_rx > 0
    assert [s["k"] for s in sub.drain()] == list(range(1, 30))
    assert sub.gaps == 0 and sub.dropped == 0


def test_ring_overflow_counts_as_dropped_not_as_gaps(pair):
    a, b = pair
    sub = a.subscribe(topics.ACTUATOR_CMD, maxlen=1024)    # ring of 1024 samples
    n_seen = [0]
    a.subscribe(topics.ACTUATOR_CMD, callback=lambda s: n_seen.__setitem__(0, n_seen[0] + 1))
    pub = b.publisher(topics.ACTUATOR_CMD, block=True)
    matched(pub)
    pub.put(cmd(0), 0.0)
    assert wait_until(lambda: sub.received == 1, 5)
    for k in range(1, 1501):
        pub.put(cmd(k), 0.0)
    assert wait_until(lambda: n_seen[0] == 1501, 10)      # all arrived; `sub` not read meanwhile
    got = sub.drain()
    assert [s["k"] for s in got] == list(range(477, 1501))  # the newest 1024
    assert sub.gaps == 0
    assert sub.dropped == 477 and sub.received == 1025     # 476 lost in the ring, 1 pushed out of the queue


def _cases():
    ok = {**cmd(3), "t": 0.5, "seq": 2}
    yield ok
    yield {**ok, "delta_r": 1}                     # int for a float: normalised by the declared path
    yield {**ok, "delta_r": math.nan}              # NaN
    yield {**ok, "delta_r": "x"}                   # wrong type
    yield {**ok, "k": True}                        # bool for an int
    yield {k: v for k, v in ok.items() if k != "prop_rps"}   # missing
    yield {**ok, "extra": 1.0}                     # extra
    yield {**ok, "source": None}


@pytest.mark.parametrize("sample", list(_cases()))
def test_encoder_and_decoder_match_the_declared_codec(sample):
    tp = topics.ACTUATOR_CMD
    enc, dec = codec.Encoder(tp), codec.Decoder(tp)
    try:
        want = schema.encode(tp, sample) if hasattr(schema, "encode") else codec.encode(tp, sample)
    except SampleError as e:
        with pytest.raises(SampleError) as got:
            enc(dict(sample))
        assert str(got.value) == str(e)
        with pytest.raises(SampleError) as got:
            dec(msgpack.packb(sample))
        assert str(got.value) == str(e)
    else:
        b = enc(dict(sample))
        assert msgpack.unpackb(b) == msgpack.unpackb(want)
        assert dec(b) == codec.decode(tp, b)
    with pytest.raises(SampleError, match="msgpack"):
        dec(b"\xc1")


def test_waits_that_end_early_arm_the_waker_once_and_every_deadline_still_holds(pair):
    a, b = pair
    sub = a.subscribe(topics.ACTUATOR_CMD, maxlen=100)
    pub = b.publisher(topics.ACTUATOR_CMD, block=True)
    matched(pub)
    waker = a._waker
    # 60 waits of 0.5 s, each ended by a sample well before its deadline
    n0 = waker._n
    for k in range(60):
        threading.Timer(0.002, pub.put, (cmd(k), 0.01 * k)).start()
        got = sub.get(timeout=0.5)
        assert got is not None and got["k"] == k
    armed = waker._n - n0
    assert 1 <= armed <= 3, armed            # one entry, moved along, not one per wait
    # a shorter timeout than the entry pending for the last wait: its own deadline
    t0 = time.perf_counter()
    assert sub.get(timeout=0.1) is None
    assert 0.09 <= time.perf_counter() - t0 < 2.0          # not before its deadline; it did not hang
    # the same timeout again after the entry moved: ends at its deadline, not before
    for k in range(60, 65):
        threading.Timer(0.002, pub.put, (cmd(k), 0.01 * k)).start()
        assert sub.get(timeout=0.3)["k"] == k
    t0 = time.perf_counter()
    assert sub.get(timeout=0.3) is None
    assert 0.27 <= time.perf_counter() - t0 < 2.0
    # a wait without a timeout is never ended by an entry left from a timed one
    threading.Timer(0.002, pub.put, (cmd(65), 0.65)).start()
    assert sub.get(timeout=0.2)["k"] == 65
    out = []
    th = threading.Thread(target=lambda: out.append(sub.get(timeout=None)), daemon=True)
    th.start()
    time.sleep(0.5)                          # past the 0.2 s entry's due time
    assert th.is_alive() and out == []
    pub.put(cmd(66), 0.66)
    th.join(5)
    assert not th.is_alive() and out[0]["k"] == 66
    assert sub.received == 67 and sub.gaps == 0


def test_samples_taken_by_a_blocking_wait_are_counted_and_seq_checked(pair):
    """get_item's hot path returns a sample before counting it: the count and the
    seq check must still be there for the next call, a counter read, or a pump."""
    a, b = pair
    sub = a.subscribe(topics.ACTUATOR_CMD)
    pub = b.publisher(topics.ACTUATOR_CMD, block=True)
    matched(pub)
    seen = []
    def put(seq):                       # seq set in the putting thread (put advances it)
        pub.seq = seq
        pub.put(cmd(seq), 0.01 * seq)

    for seq in (0, 1, 4, 5, 2):        # 2 and 3 lost after 1; then an older one: a reset
        timer = threading.Timer(0.05, put, args=(seq,))
        timer.start()
        it = sub.get_item(timeout=5.0)  # waiting in recv() when the sample comes
        timer.join()
        assert it is not None
        seen.append(it.sample["seq"])
        if seq == 4:
            assert sub.gaps == 2 and sub.received == 3     # a counter read settles the last one
    assert seen == [0, 1, 4, 5, 2]
    assert sub.received == 5 and sub.gaps == 2 and sub.resets == 1 and sub.rejected == 0
    # a refused payload during a wait takes the declared path: rejected, named, not delivered
    threading.Timer(0.05, lambda: b.session.put(pub.key, msgpack.packb({"t": 0.0, "seq": 6}))).start()
    assert sub.get_item(timeout=0.5) is None
    assert sub.rejected == 1 and "actuators" in sub.last_error and sub.received == 5


def test_a_flood_faster_than_the_loop_cannot_hold_a_drain(pair):
    """A channel that refills as fast as it is read (a flood): one drain takes at
    most a ring's worth, then returns to the loop (which draws, publishes health)."""
    a, _ = pair
    sub = a.subscribe(topics.ACTUATOR_CMD)
    payload = codec.encode(topics.ACTUATOR_CMD, {**cmd(1), "t": 0.0, "seq": 0})

    class Sample:
        kind = None
        attachment = None

        def __init__(self):
            self.payload = self

        def to_bytes(self):
            return payload

    taken = []

    def endless():
        taken.append(1)
        if len(taken) > 100_000:          # the unbounded drain would never have ended
            raise RuntimeError("still draining")
        return Sample()

    sub._try_recv = endless
    items = sub.drain_items()
    assert len(taken) == sub._cap and len(items) == min(sub._cap, sub._maxlen)
