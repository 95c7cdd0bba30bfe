"""The platform link over real UDP, the platform computer stand-in in its own process."""
from __future__ import annotations

import json
import math
import os
import select
import signal
import socket
import struct
import subprocess
import sys
import time

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from protocols.wire import WireError, checksums, identify
from services.platform.link import G, PlatformLink, PlatformStandIn, decode_reading, encode_setpoint, platform_profile

pytestmark = pytest.mark.integration


@pytest.fixture
def stand_in_process():
    prof = platform_profile(overrides={"platform": {"local": "127.0.0.1:0"}})
    link = PlatformLink(prof)
    host, port = link.address
    p = subprocess.Popen([sys.executable, "-m", "services.platform.link", "--peer", f"{host}:{port}"],
                         stdout=subprocess.PIPE, text=True, start_new_session=True)
    try:
        r, _, _ = select.select([p.stdout], [], [], 30.0)
        line = p.stdout.readline() if r else ""
        assert line.startswith("PLATFORM-READY "), line
        link.udp.remote = tuple(json.loads(line.split(" ", 1)[1])["udp"])
        yield link, p
    finally:
        try:
            os.killpg(p.pid, signal.SIGTERM)
            p.wait(3)
        except (ProcessLookupError, subprocess.TimeoutExpired):
            os.killpg(p.pid, signal.SIGKILL)
        p.stdout.close()
        link.close()


def test_setpoints_out_pose_and_platform_sensors_back(stand_in_process):
    link, proc = stand_in_process
    for i in range(20):
        roll, pitch, yaw = 0.01 * i, -0.02 * i, 0.1 * i - 1.0
        assert link.send_setpoint({"roll": roll, "pitch": pitch, "yaw": yaw, "heave": 0.001 * i}, 0.02 * i)
        got = {}
        t0 = time.monotonic()
        while len(got) < 2 and time.monotonic() - t0 < 2.0:
            for name, s, v in link.wait(0.5):
                got[name] = s
        assert set(got) == {"pose_fb", "sensors"}, (i, dict(link.counters))
        pose, sens = got["pose_fb"], got["sensors"]
        assert pose["pitch"] == pytest.approx(pitch, abs=1e-6) and pose["yaw"] == pytest.approx(yaw, abs=1e-6)
        assert sens["t"] == pytest.approx(0.02 * i)
        # a stationary IMU reads gravity rotated into the tilted platform
        assert math.sqrt(sens["ax"] ** 2 + sens["ay"] ** 2 + sens["az"] ** 2) == pytest.approx(G, rel=1e-9)
        assert sens["ax"] == pytest.approx(G * math.sin(pitch), abs=1e-5)
        assert sens["heading"] == pytest.approx(yaw % (2 * math.pi), abs=1e-5)
    assert link.counters.rejected == 0
    assert proc.poll() is None


def test_setpoint_frame_layout():
    prof = platform_profile()
    data = encode_setpoint(prof, {"roll": 0.1, "pitch": -0.2, "yaw": 0.3, "heave": 0.05}, 12.5, 7)
    assert len(data) == 31 and data[:3] == b"\x55\xaa\x10"
    seq, r, p, y, h, t = struct.unpack(">Hffffd", data[3:29])
    assert seq == 7 and t == 12.5 and r == pytest.approx(0.1) and h == pytest.approx(0.05)
    assert struct.unpack(">H", data[29:])[0] == checksums.crc16_xmodem(data[2:29])
    # beyond the frame's limits the set-point saturates (the workspace is the role's job)
    d2 = encode_setpoint(prof, {"roll": 5.0, "pitch": 0.0, "yaw": 0.0, "heave": 0.0}, 0.0, 0)
    assert struct.unpack(">f", d2[5:9])[0] == pytest.approx(1.0)


def test_bad_frames_from_the_platform_are_rejected_and_the_link_keeps_serving():
    prof = platform_profile(overrides={"platform": {"local": "127.0.0.1:0"}})
    link = PlatformLink(prof)
    st = PlatformStandIn(prof, peer=link.address)
    link.udp.remote = st.address
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        good = prof.messages["sensors"].encode({f: 0.0 for f in ("t", "ax", "ay", "az", "gx", "gy", "gz",
                                                                 "heading", "pitch", "roll")})
        nan = struct.pack("<10d", *([0.0] * 3 + [float("nan")] + [0.0] * 6))
        pf = prof.messages["pose_fb"]
        fb = pf.encode({"seq": 1, "roll": 0.0, "pitch": 0.0, "yaw": 0.0, "heave": 0.0, "status": 0})
        for bad in (good[:-8], good + b"\0" * 8, nan, fb[:-1] + bytes([fb[-1] ^ 0xFF]), b"\x55\xaa\x99" + fb[3:]):
            tx.sendto(bad, link.address)
        time.sleep(0.05)
        assert link.poll() == []
        c = link.counters
        assert c["non_numeric"] == 1 and c["checksum"] == 1 and c.rejected == 5, dict(c)
        # no frame head and not the doubles' length: named as such, not as a 'sensors' cut short
        assert c["unknown_message"] == 3, dict(c)
        with pytest.raises(WireError, match=r"24 bytes: no message of \['pose_fb'\] starts with .*; not the 80 "
                                            r"bytes of 'sensors'"):
            identify([prof.messages[n] for n in prof.endpoints["platform"].receive], b"\x55\xab" + b"\0" * 22)
        assert link.send_setpoint({"roll": 0.0, "pitch": 0.1, "yaw": 0.0, "heave": 0.0}, 1.0)
        t0 = time.monotonic()
        while st.service() == 0 and time.monotonic() - t0 < 2:
            time.sleep(0.001)
        got = []
        while len(got) < 2 and time.monotonic() - t0 < 2:
            got += link.wait(0.2)
        assert sorted(n for n, _, _ in got) == ["pose_fb", "sensors"]
    finally:
        tx.close()
        st.close()
        link.close()


_PROF = platform_profile()
_POSE_FB = _PROF.messages["pose_fb"].encode({"seq": 1, "roll": 0.0, "pitch": 0.0, "yaw": 0.0, "heave": 0.0,
                                             "status": 0})
_SENSORS = _PROF.messages["sensors"].encode({f: 0.0 for f in ("t", "ax", "ay", "az", "gx", "gy", "gz",
                                                             "heading", "pitch", "roll")})


def _mutated(good: bytes):
    """``good`` with one byte replaced (a frame that is nearly right)."""
    return st.tuples(st.integers(0, len(good) - 1), st.integers(0, 255)).map(
        lambda ib: good[:ib[0]] + bytes([ib[1]]) + good[ib[0] + 1:])


# reproducible fuzz (hypothesis, as tests/unit/test_wire_codec.py): any bytes; frames of the
# sensors' length (80 B of doubles, NaN/inf included); the pose feedback's header with any body;
# single-byte mutations of both good frames
_FRAMES = st.one_of(
    st.sampled_from([b"", b"\x55", b"\x55\xaa\x11"]),
    st.binary(max_size=120),
    st.binary(min_size=len(_SENSORS), max_size=len(_SENSORS)),
    st.lists(st.floats(allow_nan=True, allow_infinity=True), min_size=10, max_size=10).map(
        lambda v: struct.pack("<10d", *v)),
    st.binary(min_size=len(_POSE_FB) - 3, max_size=len(_POSE_FB) - 3).map(lambda b: _POSE_FB[:3] + b),
    _mutated(_POSE_FB),
    _mutated(_SENSORS),
)


@settings(max_examples=400, deadline=None)
@given(_FRAMES)
def test_decode_reading_raises_only_wire_errors(data):
    try:
        name, sample, values = decode_reading(_PROF, data)
    except WireError:
        return
    assert name in _PROF.messages and isinstance(sample, dict)


def test_a_platform_role_whose_link_cannot_bind_says_where_and_never_looks_alive(spawn, mesh, tmp_path):
    """A second platform role on the same link address: exit 2 naming the table and the
    address, before its liveliness token is declared (the first one is not reported
    lost by anyone)."""
    from services.runtime.node import Node
    from tests.integration.conftest import ROOT, role_argv

    taken = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    taken.bind(("127.0.0.1", 0))
    port = taken.getsockname()[1]
    try:
        cfg = tmp_path / "c.toml"
        cfg.write_text((ROOT / "deploy/local.toml").read_text()
                       + f'\n[platform.link]\nstand_in = false\nlocal = "127.0.0.1:{port}"\nremote = "127.0.0.1:9"\n')
        m = mesh(["platform", "base"])
        node = Node("base", zenoh=m.options("base"))
        seen = []
        node.on_presence(lambda role, up: seen.append((role, up)))
        try:
            p = spawn(role_argv("platform", "--config", cfg), env=m.env("platform"))
            assert p.wait(timeout=60) == 2, p.log()[-2000:]
            line = next((ln for ln in p.log().splitlines() if " error: " in ln), "")
            assert f"platform.link: cannot open the platform link: local 127.0.0.1:{port}: Address already in use" \
                in line, line
            time.sleep(0.5)
            assert ("platform", True) not in seen, seen
        finally:
            node.close()
    finally:
        taken.close()


def test_a_reading_with_a_time_no_run_has_is_refused_not_fatal(mesh):
    """A sensors packet is raw doubles: its t (say a clock in ms, 1.7e12) is whatever the
    sender wrote.  The samples would be refused by the topics, so the reading is refused
    whole, counted, and the platform role goes on (it died with exit 70)."""
    from services.platform.link import PlatformBridge
    from services.runtime.node import Node

    m = mesh(["platform"])
    node = Node("platform", zenoh=m.options("platform"))
    bridge = PlatformBridge(node, {"stand_in": True}, "platform.link")
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        prof = bridge.link.profile if hasattr(bridge.link, "profile") else platform_profile()
        bad = prof.messages["sensors"].encode({f: 0.0 for f in ("ax", "ay", "az", "gx", "gy", "gz", "heading",
                                                                 "pitch", "roll")} | {"t": 1.7e12})
        tx.sendto(bad, bridge.link.address)
        time.sleep(0.05)
        bridge.exchange({"roll": 0.0, "pitch": 0.0, "yaw": 0.0, "heave": 0.0}, 1.0)
        assert bridge.link.counters["out_of_range"] == 1, dict(bridge.link.counters)
        assert node.health.snapshot()["rejected"] >= 1
    finally:
        tx.close()
        bridge.close()
        node.close()


def test_a_silent_or_wrongly_stamped_platform_computer_is_said(mesh, caplog, monkeypatch):
    """With no platform computer at the link's remote, the role said nothing and the
    controller got no IMU; one that stamped its readings t=0 gave it one IMU frame a run."""
    import logging

    from services.platform import link as L
    from services.runtime.node import Node

    monkeypatch.setattr(L, "SILENT_AFTER", 0.3)
    m = mesh(["platform"])
    node = Node("platform", zenoh=m.options("platform"))
    quiet = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)     # a remote that never answers
    quiet.bind(("127.0.0.1", 0))
    far = f"127.0.0.1:{quiet.getsockname()[1]}"
    bridge = L.PlatformBridge(node, {"stand_in": False, "remote": far, "local": "127.0.0.1:0"}, "platform.link",
                              logging.getLogger("hil.test.platform"))
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    pose = {"roll": 0.0, "pitch": 0.0, "yaw": 0.0, "heave": 0.0}
    try:
        with caplog.at_level(logging.INFO, logger="hil.test.platform"):
            for i in range(8):
                bridge.exchange(pose, 0.02 * i)
                time.sleep(0.06)
            said = [r.getMessage() for r in caplog.records]
            assert sum("has sent no reading since the run began" in x for x in said) == 1, said
            assert f"the platform computer at {far}" in said[0]
            # now it answers, stamped with another clock (t = 0 at t = 5 s)
            zero = platform_profile().messages["sensors"].encode(
                {f: 0.0 for f in ("t", "ax", "ay", "az", "gx", "gy", "heading", "pitch", "roll")} | {"gz": 0.0})
            tx.sendto(zero, bridge.link.address)
            time.sleep(0.05)
            assert bridge.exchange(pose, 5.0) == 1
            said = [r.getMessage() for r in caplog.records]
            assert "the platform computer answers again" in said
            assert any("stamps its readings t=0.000 s while the run is at t=5.000 s" in x for x in said), said
    finally:
        tx.close()
        quiet.close()
        bridge.close()
        node.close()
