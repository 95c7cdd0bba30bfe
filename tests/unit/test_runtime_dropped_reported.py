"""Samples a subscriber's own buffer throws away (it fell behind) are counted, also before its
first take, and reach the role's health (``dropped``, ``dropped_on``), the report and the
summary of hil up; ``hil topic hz`` says undecodable samples and leaves them out of the rate;
the wire line says what the wire proxy lost on its side.  Real Zenoh sessions on 127.0.0.1."""
from __future__ import annotations

import time
from types import SimpleNamespace

import pytest

from protocols import topics
from services.base.deploy import load_deploy
from services.base.supervisor import Supervisor, dropped_counts, dropped_line, wire_line
from services.cli import main
from services.runtime import codec, node as node_mod
from services.runtime.cli import RateMeter
from services.runtime.node import Node
from tests.conftest import matched, wait_until

KEY = "hil/pirajuba/controller_proxy/actuators"


def cmd(k):
    return dict(k=k, delta_r=0.0, delta_e=0.0, delta_a=0.0, prop_rps=10.0, source="reference")


@pytest.fixture
def pair(mesh):
    m = mesh(["simulator", "controller_proxy"])
    a = Node("simulator", zenoh=m.options("simulator"), announce=False)
    b = Node("controller_proxy", zenoh=m.options("controller_proxy"), announce=False)
    try:
        yield a, b
    finally:
        b.close()
        a.close()


def test_a_ring_overflow_before_the_first_take_is_counted_and_reaches_the_health(pair):
    a, b = pair
    sub = a.subscribe(topics.ACTUATOR_CMD, maxlen=1024)          # ring of 1024, never taken from
    seen = [0]
    a.subscribe(topics.ACTUATOR_CMD, callback=lambda s: seen.__setitem__(0, seen[0] + 1))
    pub = b.publisher(topics.ACTUATOR_CMD, block=True)
    matched(pub)
    for k in range(3000):
        pub.put(cmd(k), 0.001 * k)
    assert wait_until(lambda: seen[0] == 3000, 20)
    got = sub.drain()
    assert len(got) == 1024 and got[-1]["k"] == 2999
    assert sub.dropped == 3000 - 1024 and sub.gaps == 0
    snap = a.health.snapshot()
    assert snap["dropped"] == 1976 and snap["dropped_on"] == "controller_proxy/actuators 1976"
    assert snap["gaps"] == 0
    assert topics.HEALTH["simulator"].validate({**snap, "t": 0.0, "seq": 0})["dropped"] == 1976


def test_without_the_probe_an_overflow_before_the_first_take_counts_from_seq_0(pair, monkeypatch):
    monkeypatch.setattr(node_mod, "PROBE_INTERVAL", 3600.0)     # the probe looks once, at the subscribe
    a, b = pair
    sub = a.subscribe(topics.ACTUATOR_CMD, maxlen=1024)
    time.sleep(0.1)                                              # (its one look: nothing yet)
    seen = [0]
    a.subscribe(topics.ACTUATOR_CMD, callback=lambda s: seen.__setitem__(0, seen[0] + 1))
    pub = b.publisher(topics.ACTUATOR_CMD, block=True)
    matched(pub)
    for k in range(2500):
        pub.put(cmd(k), 0.001 * k)
    assert wait_until(lambda: seen[0] == 2500, 20)
    assert sub.received == 1024 and sub.dropped == 2500 - 1024 and sub.gaps == 0


def test_a_late_subscriber_counts_only_what_its_buffer_threw_away(pair):
    """A subscriber that joins a publisher already running: its samples before are not drops."""
    a, b = pair
    pub = b.publisher(topics.ACTUATOR_CMD, block=True)
    for k in range(500):                       # nobody subscribed: gone, not dropped by anyone here
        pub.put(cmd(k), 0.0)
    time.sleep(0.5)     # (puts still in flight when the subscriber is declared reach it: 1 run in 4)
    sub = a.subscribe(topics.ACTUATOR_CMD, maxlen=8)
    seen = [0]
    a.subscribe(topics.ACTUATOR_CMD, callback=lambda s: seen.__setitem__(0, seen[0] + 1))
    matched(pub)
    time.sleep(0.3)
    pub.put(cmd(500), 0.0)                     # seq 500: its first; taken by the probe, not by the loop
    assert wait_until(lambda: seen[0] == 1, 5)
    time.sleep(0.2)
    for k in range(501, 3001):
        pub.put(cmd(k), 0.0)
    assert wait_until(lambda: seen[0] == 2501, 20)
    got = sub.drain()
    assert [s["k"] for s in got] == list(range(2993, 3001))      # the newest maxlen=8
    assert sub.dropped == 2501 - 8 and sub.gaps == 0
    assert a.health.snapshot()["dropped"] == 2493


def test_a_raw_subscribers_queue_drops_reach_the_health(pair):
    a, b = pair
    raw = a.subscribe_raw(KEY, maxlen=5)
    pub = b.publisher(topics.ACTUATOR_CMD, block=True)
    matched(pub)
    for k in range(12):
        pub.put(cmd(k), 0.0)
    assert wait_until(lambda: raw.received == 12, 5)
    assert len(raw.drain()) == 5 and raw.dropped == 7
    snap = a.health.snapshot()
    assert snap["dropped"] == 7 and snap["dropped_on"] == "controller_proxy/actuators 7"


def test_a_health_sample_without_the_new_fields_stays_readable():
    """Older recordings and the recorder's own health have no dropped / dropped_on."""
    tp = topics.HEALTH["platform"]
    new = {f.name: (0.0 if f.kind == "float" else 0 if f.kind == "int" else False if f.kind == "bool" else "")
           for f in tp.fields}
    new.update(t=1.0, seq=3, dropped=5, dropped_on="simulator/state 5")
    old = {k: v for k, v in new.items() if k not in ("dropped", "dropped_on")}
    for s in (new, old):
        assert codec.Decoder(tp)(codec.Encoder(tp)(dict(s))) == tp.validate(s)
    assert "dropped" not in codec.Decoder(tp)(codec.Encoder(tp)(dict(old)))


# -- the report and the summary (constructed data) ---------------------------------------------
def _sup(tmp_path, health):
    sup = Supervisor(load_deploy(), scenario=None, duration=None, clock="realtime", headless=True, report=None,
                     run_dir=str(tmp_path / "rd"), quiet=False)
    sup.procs = {r: SimpleNamespace(exit_code=0, died=False, popen=SimpleNamespace(pid=1), log_path=f"{r}.log")
                 for r in health}
    sup.health = dict(health)
    return sup


def test_the_report_and_summary_say_samples_dropped_by_the_receivers_buffer(tmp_path, capsys):
    base = {"tet_p99": 1e-4, "overruns": 0, "cpu": 0.1, "period": 0.01, "samples_in": 10, "samples_out": 1}
    sup = _sup(tmp_path, {
        "platform": {**base, "gaps": 2, "dropped": 3976, "dropped_on": "simulator/state 3976"},
        "interface": {**base, "dropped": 7, "dropped_on": "simulator/state 5, simulator/clock 2"},
        "base": {**base, "gaps": 0},                                       # an older role: no such field
        "recorder": {**base, "dropped": True, "dropped_on": 3},           # forged: not counts
    })
    rep = sup.report(None, set(), 0, 1.0)
    assert rep["samples_dropped"] == {"platform": 3976, "interface": 7}
    assert rep["samples_dropped_on"]["interface"] == {"simulator/state": 5, "simulator/clock": 2}
    assert rep["samples_missed"] == {"platform": 2}
    assert rep["roles"]["platform"]["samples_dropped"] == 3976 and rep["roles"]["base"]["samples_dropped"] == 0
    sup.summary(rep)
    err = capsys.readouterr().err
    line = next(ln for ln in err.splitlines() if "dropped by the receiver's buffer" in ln)
    assert line.startswith("  data: 3983 samples dropped by the receiver's buffer (interface: simulator/state 5, "
                           "simulator/clock 2; platform: simulator/state 3976)"), line
    assert "fell behind" in line and "not lost on the bus" in line
    missed = next(ln for ln in err.splitlines() if "missed by seq" in ln)
    assert "2 samples missed by seq (platform 2; samples lost on the bus (seq gaps)" in missed
    assert "dropped" not in missed


def test_dropped_counts_and_line_of_odd_data():
    assert dropped_counts(None) == (0, {}) and dropped_counts({"dropped": -1}) == (0, {})
    assert dropped_counts({"dropped": 4, "dropped_on": "a/b 3, +2 more"}) == (4, {"a/b": 3})
    assert dropped_line({}) is None and dropped_line("x") is None and dropped_line({"r": 0}) is None
    assert dropped_line({"r": 4}, {"r": {"a/b": 3}}).startswith(
        "data: 4 samples dropped by the receiver's buffer (r: a/b 3 of 4)")
    assert dropped_line({"r": 1}).startswith("data: 1 sample dropped by the receiver's buffer (r: 1)")


def test_the_wire_line_says_what_the_proxy_lost_on_its_side():
    line = wire_line({"ticks": 10, "overflow": 3, "send_error": 1, "dropped": 40})
    assert line.startswith("controller (wire): 3 writes to a serial port were lost")
    assert "; 1 datagram send failed" in line and "; 40 simulator samples were dropped by the proxy" in line
    both = wire_line({"ticks": 10, "ticks_skipped": 2, "send_error": 2})
    assert both.startswith("controller (wire): 2 clock steps were never ticked") and "2 datagram sends failed" in both
    assert wire_line({"ticks": 10, "overflow": 0, "send_error": 0, "dropped": 0, "sent": 9}) is None
    assert wire_line({"overflow": "many", "dropped": True}) is None


# -- hil topic hz -----------------------------------------------------------------------------
def test_rate_meter_leaves_undecodable_samples_out_of_the_rate():
    m = RateMeter()
    for i in range(5):
        m.add("k", 0.1 * i, i)
    for _ in range(3):
        m.add_undecodable("k")
    m.add_undecodable("other")
    r = m.report(0.5)
    assert r["k"]["n"] == 5 and r["k"]["rate_hz"] == pytest.approx(10.0) and r["k"]["undecodable"] == 3
    assert r["other"]["n"] == 0 and r["other"]["undecodable"] == 1 and m.rejected == 4
    assert m.report(0.5)["k"]["undecodable"] == 0                 # per window


def test_hz_prints_undecodable_samples(mesh, capsys):
    import threading

    m = mesh(["hz", "simulator"])
    stop = threading.Event()
    with Node("simulator", zenoh=m.options("simulator"), announce=False) as sim:
        pub = sim.publisher(topics.CLOCK)

        def put():
            k = 0
            while not stop.wait(0.02):
                pub.put({"k": k, "dt": 0.01, "mode": "realtime"}, 0.01 * k)
                sim.session.put("hil/pirajuba/simulator/clock", b"\xc1")     # not msgpack
                k += 1
        th = threading.Thread(target=put, daemon=True)
        th.start()
        try:
            rc = main(["topic", "hz", "simulator/clock", "--window", "1", "--count", "2", *m.args("hz")])
        finally:
            stop.set()
            th.join(5)
    assert rc == 0
    out = capsys.readouterr().out
    lines = [ln for ln in out.splitlines() if ln.startswith("hil/pirajuba/simulator/clock:")]
    assert lines and all("undecodable" in ln for ln in lines), out
    hz = float(lines[-1].split(":")[1].split("Hz")[0])
    assert 25 < hz < 60, out                                      # ~50 Hz of clock, not ~100 with the bad ones


@pytest.mark.parametrize("second_seen_first", [True, False])
def test_an_overflow_of_a_subscription_over_two_keys_counts_each_keys_loss_as_dropped(pair, second_seen_first):
    """One ring over two keys (a wildcard, as the wire proxy's platform/sensors/**) that
    overflows: what it threw away of each key is dropped here, not lost on the bus (before:
    the second key's loss was counted as bus gaps or, for a key first seen in the batch, not
    at all)."""
    a, b = pair
    sub = a.subscribe("hil/pirajuba/platform/sensors/**", maxlen=1024)
    seen = [0]
    a.subscribe("hil/pirajuba/platform/sensors/**", callback=lambda s: seen.__setitem__(0, seen[0] + 1))
    imu, comp = b.publisher(topics.PLATFORM_IMU, block=True), b.publisher(topics.PLATFORM_COMPASS, block=True)
    matched(imu)
    matched(comp)
    from services.runtime.probe import blank
    f_imu = {k: v for k, v in blank(topics.PLATFORM_IMU).items() if k not in ("t", "seq")}
    f_comp = {k: v for k, v in blank(topics.PLATFORM_COMPASS).items() if k not in ("t", "seq")}
    imu.put(f_imu, 0.0)
    if second_seen_first:
        comp.put(f_comp, 0.0)
    assert wait_until(lambda: seen[0] == (2 if second_seen_first else 1), 10)
    assert len(sub.drain()) == (2 if second_seen_first else 1)        # both keys (or one) followed
    for k in range(1, 3001):                                            # the loop stalls meanwhile
        imu.put(f_imu, 0.01 * k)
        comp.put(f_comp, 0.01 * k)
    sent = 6002 if second_seen_first else 6001
    assert wait_until(lambda: seen[0] == sent, 20)
    got = sub.drain()
    assert len(got) == 1024
    assert sub.received + sub.dropped == sent and sub.gaps == 0, (sub.received, sub.dropped, sub.gaps)
