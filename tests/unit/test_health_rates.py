"""HealthMeter rates: the closing HEALTH sample (the one `hil up --report` keeps)
carries the rate over the last full window, not over the few ms since the
end-of-run sample a role publishes just before it closes.

Real Zenoh: two Nodes on a loopback mesh, one publishes ACTUATOR_CMD at a known
rate, the other subscribes; each one's final HEALTH sample is read off the bus.
"""
import time

import pytest

from protocols import topics
from services.runtime.node import Node
from tests.conftest import matched, wait_until

RATE = 100.0          # samples/s sent


def cmd(k):
    return dict(k=k, delta_r=0.0, delta_e=0.0, delta_a=0.0, prop_rps=10.0, source="reference")


@pytest.fixture
def pair(mesh):
    m = mesh(["simulator", "controller_proxy", "recorder"])
    sim = Node("simulator", zenoh=m.options("simulator"))
    ctl = Node("controller_proxy", zenoh=m.options("controller_proxy"))
    watch = Node("recorder", zenoh=m.options("recorder"))
    try:
        assert wait_until(lambda: {"simulator", "controller_proxy"} <= watch.alive(), 10)
        yield sim, ctl, watch
    finally:
        watch.close()
        ctl.close()
        sim.close()


def _run(sim, ctl, watch, seconds: float):
    """ctl sends RATE samples/s for `seconds` (both publishing health every 1 s), then,
    as base/simulator do, a forced end-of-run health sample, then closes.
    Returns the last HEALTH sample of each (as the supervisor sees it), and n sent."""
    health = watch.subscribe("hil/pirajuba/*/health", maxlen=1000)
    sub = sim.subscribe(topics.ACTUATOR_CMD, maxlen=10000)
    pub = ctl.publisher(topics.ACTUATOR_CMD, block=True)
    matched(pub)
    hpub_ok = [ctl.health.publish_if_due(0.0, 1.0), sim.health.publish_if_due(0.0, 1.0)]
    assert all(hpub_ok)                       # the first call publishes at once
    t0 = time.perf_counter()
    n = 0
    while True:
        due = t0 + n / RATE
        now = time.perf_counter()
        if due - t0 >= seconds:
            break
        if due > now:
            time.sleep(due - now)
        pub.put(cmd(n), n / RATE)
        n += 1
        ctl.health.publish_if_due(n / RATE, 1.0)
        sim.health.publish_if_due(n / RATE, 1.0)
    assert wait_until(lambda: sub.received == n, 5)
    # end of run: the forced sample, then the closing one (Node.close -> publish_final)
    ctl.health.publish_if_due(n / RATE, 0.0)
    sim.health.publish_if_due(n / RATE, 0.0)
    ctl.close()
    sim.close()
    last, seen = {}, {}
    sent = {"controller_proxy": ctl.health._pub.seq, "simulator": sim.health._pub.seq}

    def got_both():          # each one's closing sample: the last seq its health publisher sent
        for it in health.drain_items():
            role = it.key.split("/")[2]
            last[role] = it.sample
            seen[role] = it.sample["seq"]
        return all(seen.get(r) == sent[r] - 1 for r in sent)
    assert wait_until(got_both, 5), (seen, sent)
    assert last["simulator"]["samples_in"] == n
    assert last["controller_proxy"]["samples_out"] == n + sent["controller_proxy"] - 1  # + its health
    return last, n


def test_final_health_rates_cover_the_last_full_window(pair):
    sim, ctl, watch = pair
    last, n = _run(sim, ctl, watch, 2.5)
    # the old meter measured the ~0 s between the forced and the closing sample: 0/s (wide
    # bounds around the rate sent: a loaded machine's loop is uneven, 0 is what they catch)
    assert last["controller_proxy"]["rate_out"] == pytest.approx(RATE, rel=0.5)
    assert last["simulator"]["rate_in"] == pytest.approx(RATE, rel=0.5)
    assert last["simulator"]["rate_out"] == pytest.approx(0.0, abs=5)   # only its health samples
    assert last["controller_proxy"]["rate_in"] == 0.0


def test_final_health_rates_of_a_run_shorter_than_the_window(pair):
    """Shorter than one window: the rate since the first health sample."""
    sim, ctl, watch = pair
    last, n = _run(sim, ctl, watch, 0.6)
    assert last["controller_proxy"]["rate_out"] == pytest.approx(RATE, rel=0.5)
    assert last["simulator"]["rate_in"] == pytest.approx(RATE, rel=0.5)

