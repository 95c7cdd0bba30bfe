"""Transports and the robustness layer over real sockets and a real pseudo-terminal."""
from __future__ import annotations

import math
import socket
import time

import pynmea2
import pytest
import serial

from protocols.wire import load_profile, xor8
from services.controller_proxy.wire_io import (Counters, Inbox, PtySerial, SeqTracker, StreamFramer,
                                               UdpEndpoint)

PROF = load_profile("pirajuba")


def act(seq, pwm=(1557, 1529, 1557, 1529), rpm=720, body=None):
    body = body or f"ACT,{seq},{pwm[0]},{pwm[1]},{pwm[2]},{pwm[3]},{rpm:+d}".encode()
    return b"#" + body + b"*" + f"{xor8(body):02X}".encode() + b"\r\n"


@pytest.fixture
def node():
    c = Counters()
    ep = UdpEndpoint(("127.0.0.1", 0), allow=["127.0.0.1"], max_size=128, max_rate=0, name="actuator_node",
                     counters=c)
    inbox = Inbox(PROF, "actuator_node", ep)
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    tx.bind(("127.0.0.1", 0))
    try:
        yield ep, inbox, tx, c
    finally:
        ep.close()
        tx.close()


def _drain(inbox, want=1, timeout=2.0):
    out = []
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        out += inbox.poll()
        if len(out) >= want:
            break
        time.sleep(0.001)
    return out


BAD = [
    ("truncated", act(0)[:20]),
    ("oversized", act(0) + b"x" * 200),                   # beyond max_size: dropped at the socket
    ("checksum", act(0)[:-4] + b"00\r\n"),
    ("unknown_message", b"#XYZ,1,2*00\r\n"),
    ("non_numeric", act(0, body=b"ACT,1,15a7,1529,1557,1529,+720")),
    ("out_of_range", act(0, pwm=(1557, 2600, 1557, 1529))),
]


@pytest.mark.parametrize("kind,data", BAD, ids=[b[0] for b in BAD])
def test_each_bad_datagram_is_counted_and_the_endpoint_keeps_serving(node, kind, data):
    ep, inbox, tx, c = node
    tx.sendto(data, ep.address)
    tx.sendto(act(7), ep.address)
    got = _drain(inbox, 1)
    assert c.get(kind) == 1, dict(c)
    assert c.rejected == 1
    assert len(got) == 1 and got[0].values["seq"] == 7           # the good one after it is served
    assert got[0].sample["prop_rps"] == pytest.approx(12.0)
    if kind != "oversized":
        assert kind in inbox.last_error


def test_duplicates_and_reordering_are_rejected(node):
    ep, inbox, tx, c = node
    for s in (10, 11, 11, 9, 12, 12, 13):
        tx.sendto(act(s), ep.address)
    got = _drain(inbox, 4)
    time.sleep(0.05)
    got += inbox.poll()
    assert [a.values["seq"] for a in got] == [10, 11, 12, 13]
    assert c["duplicate"] == 2 and c["reordered"] == 1


def test_sequence_wraps_and_a_restarted_sender_resyncs():
    t = SeqTracker(65536)
    assert [t.check(s) for s in (65534, 65535, 0, 1)] == [None, None, None, None]
    assert t.check(0) == "reordered"
    assert t.check(30000) is None
    assert t.check(5) == "resync"           # far back: the controller restarted
    assert t.check(6) is None


def test_sender_not_on_the_allow_list(node):
    ep, inbox, tx, c = node
    other = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        other.bind(("127.0.0.2", 0))
    except OSError:
        pytest.skip("127.0.0.2 not usable here")
    try:
        other.sendto(act(1), ep.address)
        time.sleep(0.05)
        assert inbox.poll() == []
        assert c["sender"] == 1
        tx.sendto(act(2), ep.address)
        assert len(_drain(inbox, 1)) == 1
    finally:
        other.close()


def test_flood_is_rate_limited():
    c = Counters()
    ep = UdpEndpoint(("127.0.0.1", 0), max_rate=200.0, name="flood", counters=c)
    inbox = Inbox(PROF, "actuator_node", ep)
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        t0 = time.monotonic()
        n = 3000
        for s in range(n):
            tx.sendto(act(s % 65536), ep.address)
        got = []
        while time.monotonic() - t0 < 0.5:
            got += inbox.poll()
            time.sleep(0.002)
        got += inbox.poll()
        elapsed = time.monotonic() - t0
        assert c["rate_limited"] > 0
        burst = next(iter(ep.buckets.values())).burst
        assert len(got) <= burst + 200.0 * elapsed + 1
        assert len(got) + c["rate_limited"] <= n
        assert all(a.message.name == "act_cmd" for a in got)
    finally:
        ep.close()
        tx.close()


def test_a_flood_from_one_sender_leaves_another_senders_datagrams_alone():
    """The rate limit is per sender (address and port): a flood from another port of the same
    host used to starve the real controller's commands (one bucket for the whole endpoint)."""
    c = Counters()
    ep = UdpEndpoint(("127.0.0.1", 0), max_rate=200.0, name="flood", counters=c)
    inbox = Inbox(PROF, "actuator_node", ep)
    flood = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    real = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        got = []
        for s in range(50):                       # the controller at 100 Hz, a flood of 40 per its one
            for _ in range(40):                   # (a bad checksum: refused, once through the limit)
                flood.sendto(b"#ACT,1,1500,1500,1500,1500,+600*00\r\n", ep.address)
            real.sendto(act(s), ep.address)
            time.sleep(0.01)
            got += inbox.poll()
        got += inbox.poll()
        seqs = [a.values["seq"] for a in got]
        assert seqs == list(range(50)), seqs               # every one of the real sender's
        assert c["rate_limited"] > 1000                    # the flood was limited
    finally:
        ep.close()
        flood.close()
        real.close()


def test_a_flood_from_many_ports_is_held_to_the_rate_in_all():
    """A per-sender bucket alone let a sender rotating over many ports through at full burst
    on every one; the senders that have sent no good message share one bucket (after the
    first datagram of each)."""
    c = Counters()
    ep = UdpEndpoint(("127.0.0.1", 0), max_rate=100.0, name="flood", counters=c)
    socks = [socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(80)]
    try:
        t0 = time.monotonic()
        got = []
        for _ in range(25):
            for sk in socks:
                sk.sendto(b"#ACT,1,1500,1500,1500,1500,+600*00\r\n", ep.address)
            got += ep.recv()
        time.sleep(0.01)
        got += ep.recv()
        elapsed = time.monotonic() - t0
        burst = ep.shared.burst
        # each sender's first datagram (its chance to prove itself), then the shared bucket
        assert len(got) <= len(socks) + burst + 100.0 * elapsed + 1, (len(got), elapsed)    # was all 2000
        assert c["rate_limited"] >= 2000 - len(got) - 10
    finally:
        ep.close()
        for sk in socks:
            sk.close()


def test_an_oversized_datagram_is_logged_with_its_real_length(caplog):
    """Before, a 60 kB datagram was logged as 2048 bytes (the receive buffer's size)."""
    import logging

    c = Counters()
    ep = UdpEndpoint(("127.0.0.1", 0), max_size=128, name="big", counters=c)
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        with caplog.at_level(logging.WARNING):
            tx.sendto(b"x" * 60000, ep.address)
            tx.sendto(act(1), ep.address)
            got = []
            t0 = time.monotonic()
            while not got and time.monotonic() - t0 < 2.0:
                got += ep.recv()
                time.sleep(0.005)
        assert c["oversized"] == 1 and len(got) == 1 and got[0][0] == act(1)
        assert "rejected (oversized): 60000 bytes from 127.0.0.1:" in caplog.text, caplog.text
    finally:
        ep.close()
        tx.close()


def test_pty_is_read_as_a_serial_port_at_the_baud_rate():
    m = PROF.messages["gpgga"]
    gps = dict(fix=True, lat=math.radians(-23.5), lon=math.radians(-46.6), alt=1.0, north=0.0, east=0.0,
               sog=0.5, cog=0.2, sats=9, hdop=1.1)
    dev = PtySerial(baud=9600, name="gps")
    try:
        with serial.Serial(dev.port, 9600, timeout=3.0) as port:
            lines = []
            t0 = time.perf_counter()
            for i in range(10):
                dev.write(m.encode(m.from_sample(gps, PROF.time_context(float(i)))))
            nbytes = 0
            for _ in range(10):
                ln = port.readline()
                nbytes += len(ln)
                lines.append(ln)
            elapsed = time.perf_counter() - t0
        assert len(lines) == 10 and all(ln.endswith(b"\r\n") for ln in lines)
        parsed = [pynmea2.parse(ln.decode().strip(), check=True) for ln in lines]
        assert [p.timestamp.second for p in parsed] == [(i) % 60 for i in range(10)]
        assert abs(parsed[0].latitude + 23.5) < 1e-4
        # 10 bits a byte at 9600 bit/s: the line cannot have been faster than that
        assert elapsed >= 0.9 * nbytes * 10 / 9600
        assert elapsed < 10.0
    finally:
        dev.close()


def test_pty_overflow_drops_whole_messages_when_nobody_reads():
    c = Counters()
    dev = PtySerial(baud=1200, name="slow", counters=c, max_queue_s=0.2)
    try:
        msg = b"$C100.0P1.0R2.0T20.0*00\r\n"
        accepted = sum(dev.write(msg) for _ in range(50))
        assert accepted < 50 and c["overflow"] == 50 - accepted
        assert dev.pending() <= dev.max_queue
    finally:
        dev.close()


def test_stream_framer_cuts_serial_bytes_into_messages():
    msgs = [PROF.messages[n] for n in ("gpgga", "gprmc", "gpvtg")]
    gps = dict(fix=True, lat=0.1, lon=0.2, alt=1.0, north=0.0, east=0.0, sog=0.5, cog=0.2, sats=9, hdop=1.1)
    ctx = PROF.time_context(5.0)
    stream = b"garbage" + b"".join(m.encode(m.from_sample(gps, ctx)) for m in msgs)
    imu = PROF.messages["imu"]
    fr = StreamFramer(msgs)
    out = []
    for i in range(0, len(stream), 7):          # arrives in pieces
        out += fr.feed(stream[i:i + 7])
    assert [o[:6] for o in out] == [b"$GPGGA", b"$GPRMC", b"$GPVTG"]
    assert fr.counters["unknown_message"] == 1
    for o, m in zip(out, msgs):
        m.decode(o)
    fb = StreamFramer([imu])
    frame = imu.encode(imu.from_sample(dict(ax=0, ay=0, az=-9.8, gx=0, gy=0, gz=0, valid=True),
                                       {"seq": 1, "temperature": 20.0}))
    got = fb.feed(b"\x00\x01" + frame[:10]) + fb.feed(frame[10:] + frame)
    assert got == [frame, frame]


from hypothesis import given, settings
from hypothesis import strategies as st

SERIAL_MSGS = [PROF.messages[n] for n in ("gpgga", "gprmc", "gpvtg", "tcm2", "imu")]


@settings(max_examples=300, deadline=None)
@given(st.lists(st.binary(max_size=64), max_size=20))
def test_fuzz_stream_framer_never_raises_and_frames_start_with_a_head(chunks):
    fr = StreamFramer(SERIAL_MSGS)
    heads = [m.ident for m in SERIAL_MSGS]
    for c in chunks:
        for frame in fr.feed(c):
            assert any(frame.startswith(h) for h in heads)
    assert len(fr.buf) <= fr.max_buffer


def test_what_the_proxy_itself_dropped_is_not_a_rejection():
    # simulator samples dropped for want of a clock step, a failed send, an overflowing line:
    # events said on the wire line by name, not bad input counted in the health's rejected
    c = Counters()
    for kind in ("dropped", "send_error", "overflow", "ticks_skipped"):
        c.add(kind, 5)
    assert c.rejected == 0
    c.add("checksum")
    assert c.rejected == 1


def test_a_datagram_come_late_is_not_a_restart():
    """A seq far behind that is not near 0 is an old datagram come late, refused, unless the
    next message follows it (a sender restarted from there); one near 0 is a restart at once,
    also when the sender had sent fewer than the restart window (before: 30 commands after
    such a restart were refused as reordered, and a datagram a second old was applied)."""
    t = SeqTracker(65536)
    for s in range(2190, 2299):
        assert t.check(s) is None
    assert t.check(2199) == "reordered"         # 99 behind, a second old at 100 Hz: late, refused
    assert t.check(2299) is None                 # the sender goes on
    assert t.check(2292) == "reordered"          # a few behind: reordered
    assert t.check(1000) == "reordered"          # far behind, not near 0: late ...
    assert t.check(1001) == "resync"             # ... unless the next follows it: a restart from there
    assert t.check(1002) is None
    r = SeqTracker(65536)
    for s in range(30):
        r.check(s)
    assert r.check(0) == "resync"                # a controller restarted after 30 messages: from 0 again
    assert [r.check(s) for s in (1, 2, 3)] == [None, None, None]


def test_the_same_seq_from_a_second_port_of_one_host_is_a_duplicate(node):
    ep, inbox, tx, c = node
    other = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    other.bind(("127.0.0.1", 0))
    try:
        tx.sendto(act(40), ep.address)
        other.sendto(act(40), ep.address)
        tx.sendto(act(41), ep.address)
        got = _drain(inbox, 2)
        time.sleep(0.05)
        got += inbox.poll()
    finally:
        other.close()
    assert [a.values["seq"] for a in got] == [40, 41]
    assert c["duplicate"] == 1


def test_fins_set_in_no_rudder_elevator_or_roll_are_taken_nearest_and_said(node):
    """Four fins carry one degree of freedom more than rudder, elevator and roll: a command
    with a part the three cannot express (fin 1 alone) is applied as the nearest by least
    squares, counted (mix_residual, an event: not a rejection) and said; one the mix can
    give, to the PWM's microsecond, is not."""
    ep, inbox, tx, c = node
    tx.sendto(act(50, pwm=(1600, 1500, 1600, 1500), rpm=600), ep.address)     # 10 deg of rudder
    tx.sendto(act(51, pwm=(1600, 1500, 1500, 1500), rpm=600), ep.address)     # fin 1 alone
    got = _drain(inbox, 2)
    assert [a.values["seq"] for a in got] == [50, 51]                 # both taken
    assert c["mix_residual"] == 1 and c.rejected == 0
    assert abs(got[1].sample["delta_r"] - math.radians(5.0)) < 1e-3   # fin 1 at +10: half of it a rudder
