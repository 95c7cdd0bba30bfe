"""Batches (lockstep's followers): a publisher with ``batch`` also sends its samples many to
a message on KEY/@batch; a subscriber with ``batched=True`` takes each of them as if it came
alone (decoded, validated, its seq followed), woken once per batch.  Real Zenoh sessions
(the ``pair`` fixture: two Nodes over loopback TCP)."""
import logging
import time

import msgpack
import pytest

from protocols import topics
from services.runtime import codec
from services.runtime.node import BATCH_MAX_ITEMS, batch_key
from tests.conftest import matched, wait_until


def cmd(k):
    return dict(k=k, delta_r=0.01 * k, delta_e=0.0, delta_a=0.0, prop_rps=10.0, source="reference")


def _batch_matched(a, pub, timeout=5.0):
    """Wait until a subscriber matches the publisher's batch key (Zenoh's matching status)."""
    assert wait_until(lambda: pub._bpub.matching_status.matching, timeout), "no subscriber of the batches"


def test_batched_subscriber_takes_every_sample_from_few_messages(pair):
    a, b = pair
    batched = a.subscribe(topics.ACTUATOR_CMD, maxlen=10000, batched=True)
    single = a.subscribe(topics.ACTUATOR_CMD, maxlen=10000)
    wide = a.subscribe_raw("hil/pirajuba/**")                    # the recorder's and hil topic's view
    pub = b.publisher(topics.ACTUATOR_CMD, block=True, batch=0.05)
    matched(pub)
    _batch_matched(a, pub)
    n = 600
    for k in range(n):
        pub.put(cmd(k), t=k * 0.01)
    pub.flush()
    assert wait_until(lambda: batched.received == n and single.received == n, 10), (batched.received, single.received)
    got = batched.drain()
    assert [s["k"] for s in got] == list(range(n)) and [s["seq"] for s in got] == list(range(n))
    assert got[7]["t"] == 0.07 and got[7]["delta_r"] == pytest.approx(0.07)
    assert batched.gaps == 0 and batched.rejected == 0
    assert 1 <= pub.batches <= n // 50          # many samples a message: BATCH_MAX_ITEMS, or 50 ms apart
    assert pub.batches >= n // BATCH_MAX_ITEMS
    assert [s["k"] for s in single.drain()] == list(range(n))     # the key itself: one sample a message, as ever
    time.sleep(0.2)
    keys = {r.key for r in wide.drain()}
    assert keys == {pub.key}, keys                                 # a wildcard never sees KEY/@batch
    assert batched.get(timeout=0.05) is None                       # a wait times out (its wake-up key is the batch's)


def test_a_pending_batch_goes_out_on_flush_and_on_close(pair):
    a, b = pair
    sub = a.subscribe(topics.ACTUATOR_CMD, maxlen=100, batched=True)
    pub = b.publisher(topics.ACTUATOR_CMD, block=True, batch=3600.0)   # never due by time
    _batch_matched(a, pub)
    pub.put(cmd(0), 0.0)          # the first goes at once (nothing sent yet: due)
    pub.put(cmd(1), 0.01)
    pub.put(cmd(2), 0.02)         # these two wait for the next hour
    assert wait_until(lambda: sub.received == 1, 5)
    time.sleep(0.2)
    assert sub.received == 1
    b.flush_batches()
    assert wait_until(lambda: sub.received == 3, 5)
    pub.put(cmd(3), 0.03)
    pub.close()
    assert wait_until(lambda: sub.received == 4, 5)
    assert [s["k"] for s in sub.drain()] == [0, 1, 2, 3]


def test_lost_batches_count_as_gaps_and_bad_batches_are_refused_by_name(pair, caplog):
    a, b = pair
    sub = a.subscribe(topics.ACTUATOR_CMD, maxlen=100, batched=True)
    key = batch_key(topics.ACTUATOR_CMD.key("pirajuba"))
    pub = b.publisher(topics.ACTUATOR_CMD, batch=0.01)
    _batch_matched(a, pub)

    def sample(k, seq):
        return codec.encode(topics.ACTUATOR_CMD, {**cmd(k), "t": k * 0.01, "seq": seq})

    b.session.put(key, msgpack.packb([sample(0, 0), sample(1, 1)]))
    b.session.put(key, msgpack.packb([sample(5, 5), sample(6, 6)]))           # seq 2..4 never came
    assert wait_until(lambda: sub.received == 4, 5)
    assert sub.gaps == 3
    with caplog.at_level(logging.WARNING):
        b.session.put(key, b"\xc1not msgpack")
        b.session.put(key, msgpack.packb({"k": 1}))                             # a map, not a batch
        b.session.put(key, msgpack.packb([sample(7, 7), b"\x93\x01\x02\x03", sample(8, 8)]))  # one bad inside
        assert wait_until(lambda: sub.rejected == 3 and sub.received == 6, 5), (sub.rejected, sub.received)
    assert [s["k"] for s in sub.drain()] == [0, 1, 5, 6, 7, 8]    # the good ones of the last batch kept
    assert "@batch: not a batch of samples" in caplog.text


def test_batched_needs_a_declared_topic_in_queue_mode(pair):
    a, _ = pair
    with pytest.raises(ValueError, match="batched takes a declared topic"):
        a.subscribe("hil/pirajuba/simulator/*", batched=True)
    with pytest.raises(ValueError, match="batched takes a declared topic"):
        a.subscribe(topics.STATE, batched=True, callback=lambda s: None)



def test_a_publisher_batches_only_while_a_batched_subscriber_listens_unless_always(pair):
    """batch_always=False (a realtime simulator): nothing is batched with per-sample
    subscribers only; a follower in lockstep that subscribes batched gets batches from then
    on (a clock mismatch no longer leaves it with nothing).  batch_always=True (lockstep):
    batched from the first sample."""
    a, b = pair
    single = a.subscribe(topics.ACTUATOR_CMD, maxlen=10000)
    pub = b.publisher(topics.ACTUATOR_CMD, block=True, batch=0.001)
    matched(pub)
    for k in range(50):
        pub.put(cmd(k), k * 0.01)
    pub.flush()
    assert pub.batches == 0 and not len(pub._buf)         # nobody takes batches: none made
    late = a.subscribe(topics.ACTUATOR_CMD, maxlen=10000, batched=True)
    assert wait_until(lambda: pub._batching, 5)
    for k in range(50, 100):
        pub.put(cmd(k), k * 0.01)
        time.sleep(0.0005)
    pub.flush()
    assert wait_until(lambda: late.received == 50, 5), late.received
    assert [s["k"] for s in late.drain()] == list(range(50, 100)) and pub.batches >= 1
    assert wait_until(lambda: single.received == 100, 5)
    pub._buf._due = time.perf_counter() + 3600.0          # the next batch not due for an hour:
    pub.put(cmd(100), 1.0)                                 # this one stays pending
    late.close()
    assert wait_until(lambda: not pub._batching, 5)        # the follower went: batching stops,
    assert not len(pub._buf)                               # and what was pending for it is dropped
    again = a.subscribe(topics.ACTUATOR_CMD, maxlen=10000, batched=True)
    assert wait_until(lambda: pub._batching, 5)
    for k in range(101, 110):
        pub.put(cmd(k), k * 0.01)
    pub.flush()
    assert wait_until(lambda: again.received == 9, 5), again.received
    assert again.gaps == 0 and [s["k"] for s in again.drain()] == list(range(101, 110))   # from its first batch

    always = b.publisher(topics.ACTUATOR_CMD, block=True, batch=3600.0, batch_always=True)
    always.put(cmd(0), 0.0)
    always.put(cmd(1), 0.01)
    assert always._batching and always.batches == 1 and len(always._buf) == 1
