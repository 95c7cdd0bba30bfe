"""The interface role as a process: real samples over Zenoh from a publisher
process, drawn and saved to an .rrd that Rerun's tooling accepts; the web
viewer; the fallback when no viewer can be spawned."""
from __future__ import annotations

import signal
import socket
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import numpy as np
import pytest

from services.interface.readback import read_rrd
from tests.conftest import free_port, wait_until

pytestmark = pytest.mark.integration

RERUN = str(Path(sys.executable).with_name("rerun"))

# The publisher: a "simulator" that sends N states at 100 Hz (z = 0.01 k), a
# health sample, and one malformed payload on the state key half-way.
PUBLISHER = r"""
import sys, time, math
from protocols import topics
from services.runtime.node import Node
N = int(sys.argv[1])
def blank(topic, **kw):
    s = {f.name: {"float": 0.0, "int": 0, "bool": False, "str": ""}[f.kind] for f in topic.fields
         if f.name not in ("t", "seq")}
    s.update(kw)
    return s
with Node("simulator") as node:
    assert node.wait_for(["interface"], 30), "interface never came up"
    st = node.publisher(topics.STATE, block=True)
    hp = node.publisher(topics.HEALTH["simulator"], block=True)
    # its subscriptions have reached us: both publishers have a matching subscriber
    end = time.monotonic() + 30
    while not (st.matching and hp.matching):
        assert time.monotonic() < end, "the interface's subscriptions never reached the publisher"
        time.sleep(0.01)
    t0 = time.perf_counter()
    for k in range(N):
        st.put(blank(topics.STATE, k=k, x=0.02 * k, z=0.01 * k, qw=1.0, psi=0.001 * k, prop_rps=10.0), t=0.01 * k)
        if k == N // 2:
            node.session.put(topics.STATE.key("pirajuba"), b"\x82\xa1t\xcb?\xf0\x00\x00\x00\x00\x00\x00\xa1z\xa4deep")
        if k % 50 == 0:
            hp.put(blank(topics.HEALTH["simulator"], period=0.01, tet_p50=1e-4, tet_p99=3e-4, tet_max=6e-4,
                         cpu=0.03, steps=k), t=0.01 * k)
        time.sleep(max(0.0, t0 + 0.01 * (k + 1) - time.perf_counter()))
    time.sleep(0.5)
    print("published", N, flush=True)
"""


def _stop(proc, timeout=20.0) -> int:
    proc.send_signal(signal.SIGTERM)
    return proc.wait(timeout=timeout)


def test_interface_saves_what_it_receives(spawn, mesh, tmp_path):
    m = mesh(["interface", "simulator"])
    rrd = tmp_path / "live.rrd"
    intf = spawn.python(["-m", "services.interface", "--save", str(rrd), "--max-rate", "0"],
                        env=m.env("interface"))
    pub = spawn.python(["-c", PUBLISHER, "300"], env=m.env("simulator"))
    assert pub.wait(timeout=60) == 0, pub.log()
    assert "published 300" in pub.log()
    time.sleep(0.5)                               # the last display tick
    assert intf.poll() is None, intf.log()        # the malformed payload did not end it
    assert _stop(intf) == 0, intf.log()
    log = intf.log()
    assert "saving the recording to" in log
    assert "rejected sample" in log and "simulator/state" in log    # said what was wrong, and where

    p = subprocess.run([RERUN, "rrd", "verify", str(rrd)], capture_output=True, text=True, timeout=60)
    assert p.returncode == 0, p.stderr

    rb = read_rrd(rrd)
    assert rb.blueprints == 1
    t, z = rb.scalars("plots/depth/truth")
    # every state arrived and was drawn with its own time and value
    assert len(t) == 300, (len(t), log[-2000:])
    assert np.allclose(t, 0.01 * np.arange(300))
    assert np.allclose(z, 0.01 * np.arange(300))
    tt, tr, _ = rb.transforms("world/vehicle")
    assert np.allclose(tr[:, 0], 0.02 * np.arange(300), atol=1e-5)
    _, p99 = rb.scalars("health/tet/simulator/p99")
    assert len(p99) == 6 and np.allclose(p99, 0.3)            # ms
    # the interface's own health, through the bus like every role's
    _, own = rb.scalars("health/tet/interface/p50")
    assert len(own) >= 1 and np.all(own >= 0)
    assert {"world/vehicle/hull", "world/trajectory", "plots/rpm/achieved"} <= rb.entity_paths
    ev = [text for _, text in rb.texts("events")]
    assert "simulator up" in ev


def _wait_log(proc, needle, timeout=30.0) -> str:
    ok = wait_until(lambda: needle in proc.log() or proc.poll() is not None, timeout, interval=0.1)
    log = proc.log()
    assert ok and needle in log, log[-3000:]
    return log


def _port_open(port: int) -> bool:
    with socket.socket() as s:
        s.settimeout(0.5)
        return s.connect_ex(("127.0.0.1", port)) == 0


def test_web_viewer_and_no_display_fallback(spawn, mesh):
    m = mesh(["interface", "other"])
    web, grpc1, grpc2 = free_port(), free_port(), free_port()
    w = spawn.python(["-m", "services.interface", "--web", "--web-port", str(web), "--grpc-port", str(grpc1),
                      "--bind", "127.0.0.1"], env={**m.env("interface"), "DISPLAY": ""})
    # the default (spawn a native viewer) where there is no display: says why, serves gRPC instead
    f = spawn.python(["-m", "services.interface", "--grpc-port", str(grpc2), "--bind", "127.0.0.1"],
                     env={**m.env("other"), "DISPLAY": "", "WAYLAND_DISPLAY": ""})
    log = _wait_log(w, f"web viewer: http://127.0.0.1:{web}/?url=rerun%2Bhttp%3A%2F%2F127.0.0.1%3A{grpc1}")
    body = urllib.request.urlopen(f"http://127.0.0.1:{web}/", timeout=10).read().decode(errors="replace")
    assert "rerun" in body.lower()
    assert _port_open(grpc1)
    log = _wait_log(f, f"connect a viewer with: rerun --connect rerun+http://127.0.0.1:{grpc2}/proxy")
    assert "cannot spawn a Rerun viewer: no display" in log
    assert _port_open(grpc2)
    assert w.poll() is None and f.poll() is None
    assert _stop(w) == 0, w.log()
    assert _stop(f) == 0, f.log()


def test_hil_up_headless_recording_ends_on_the_final_state(hil_up, tmp_path):
    """The whole loop (`hil up --headless`, lockstep): the interface's .rrd
    holds the run up to the report's final state, and every role's health."""
    from tests.integration.conftest import SHORT_DIVE, write_scenario

    sc = write_scenario(tmp_path / "dive.toml", SHORT_DIVE.format(duration=8.0))
    rc, rep, p = hil_up(["--clock", "lockstep", "--scenario", sc], timeout=120)
    assert rep is not None, p.log()[-3000:]
    assert rep["roles"]["interface"]["alive"], rep["roles"]["interface"]
    rrd = tmp_path / "run1" / "interface.rrd"
    assert rrd.exists(), p.log()[-3000:]
    v = subprocess.run([RERUN, "rrd", "verify", str(rrd)], capture_output=True, text=True, timeout=60)
    assert v.returncode == 0, v.stderr
    rb = read_rrd(rrd)
    fs = rep["final_state"]
    t, z = rb.scalars("plots/depth/truth")
    assert t[-1] == pytest.approx(fs["t"]) and z[-1] == pytest.approx(fs["z"])
    assert z.max() > 0.3                                     # it dived
    _, tr, _ = rb.transforms("world/vehicle")
    assert tr[-1] == pytest.approx([fs["x"], fs["y"], fs["z"]], abs=1e-4)
    for role in ("simulator", "controller_proxy", "platform", "interface", "base"):
        _, p99 = rb.scalars(f"health/tet/{role}/p99")
        assert len(p99) >= 1, role
    assert len(rb.strips("world/trajectory")) >= 5


def test_closing_line_counts_every_subscriptions_rejections(spawn, mesh, tmp_path):
    """Malformed payloads on four of the keys the interface subscribes to: its closing
    line counts all five (they are rejected by the bus subscriptions, before the
    dashboard sees them, and used to be missing from the count), and its health agrees."""
    import msgpack

    from protocols import topics
    from services.runtime.node import Node

    m = mesh(["interface", "simulator"])
    intf = spawn.python(["-m", "services.interface", "--save", str(tmp_path / "bad.rrd"), "--headless"],
                        env=m.env("interface"))
    bad = [
        (topics.STATE, msgpack.packb({"t": 1.0, "seq": 0, "z": "deep"})),       # wrong type, missing fields
        (topics.STATE, b"\xc1not msgpack"),
        (topics.DEPTH, msgpack.packb([1, 2, 3])),                               # not a map
        (topics.HEALTH["simulator"], msgpack.packb({"t": 0.0, "seq": 0})),      # missing fields
        (topics.COMMAND, msgpack.packb({"t": "soon", "seq": 0, "mode": "auto"})),
    ]
    with Node("simulator", zenoh=m.options("simulator")) as node:
        assert node.wait_for(["interface"], 30), intf.log()[-3000:]
        health = node.subscribe(topics.HEALTH["interface"])
        pubs = {tp.suffix: node.publisher(tp, block=True) for tp, _ in bad}
        assert wait_until(lambda: all(p.matching for p in pubs.values()), 30), intf.log()[-3000:]
        for tp, payload in bad:
            node.session.put(pubs[tp.suffix].key, payload)
        # the interface's own health counts them too (they all arrived before it stops)
        last = {}

        def counted():
            s = health.latest()
            if s is not None:
                last.update(s)
            return last.get("rejected") == len(bad)
        assert wait_until(counted, 20), (last, intf.log()[-3000:])
    assert _stop(intf) == 0, intf.log()
    log = intf.log()
    closing = [ln for ln in log.splitlines() if "stopping:" in ln]
    assert len(closing) == 1, log[-3000:]
    assert f"{len(bad)} rejected" in closing[0], closing[0]
    # and it says what the last rejected sample of each key was
    for key in ("simulator/state", "simulator/sensors/depth", "simulator/health", "base/command"):
        assert any("last rejected sample:" in ln and key in ln for ln in log.splitlines()), (key, log[-3000:])
