"""The recorder as a process over real Zenoh (127.0.0.1, free ports): a rotation
whose folder becomes unwritable, malformed samples on the bus, and the recorder's
own health publisher."""
from __future__ import annotations

import json
import os
import signal
import subprocess
import time
from pathlib import Path

import msgpack
import pytest

from protocols import topics as T
from services.recorder.info import info
from services.recorder.reading import Recording, recording_files
from tests.conftest import free_port, wait_until

pytestmark = pytest.mark.integration
V = "pirajuba"


def _blank(topic, **kw) -> dict:
    s = {f.name: {"float": 0.0, "int": 0, "bool": False, "str": "x"}[f.kind] for f in topic.fields if not f.optional}
    s.update(kw)
    return s


def _immutable(d: Path, on: bool) -> None:
    if os.geteuid() == 0:
        r = subprocess.run(["chattr", "+i" if on else "-i", str(d)], capture_output=True)
        if r.returncode != 0:
            pytest.skip(f"chattr: {r.stderr.decode().strip()}")
    else:
        d.chmod(0o555 if on else 0o755)


def test_rotating_recorder_whose_folder_becomes_unwritable_keeps_the_whole_run(spawn, mesh, tmp_path):
    """Before: `ValueError: write to closed file` (traceback, exit 1), the rest of the run lost."""
    from services.runtime.node import Node

    m = mesh(["recorder", "simulator"])
    d = tmp_path / "D"
    d.mkdir()
    stats = tmp_path / "stats.json"
    rec = spawn.python(["-m", "services.recorder", "--dir", str(d), "--rotate-mb", "0.05", "--compression", "none",
                        "--flush-interval", "0.02", "--stats", str(stats), "--log-level", "INFO",
                        *m.args("recorder")])
    node = Node("simulator", vehicle=V, zenoh=m.options("simulator"))
    sent = 0
    try:
        assert node.wait_for(["recorder"], 30.0), rec.log()[-2000:]
        pub = node.publisher(T.STATE, block=True)

        def burst(n):
            nonlocal sent
            for _ in range(n):
                pub.put(_blank(T.STATE, k=sent, qw=1.0), t=sent * 0.01)
                sent += 1
                if sent % 50 == 0:
                    time.sleep(0.01)
        burst(400)                                   # ~180 kB: a few files
        assert wait_until(lambda: stats.exists() and json.loads(stats.read_text())["received"] >= sent, 20)
        files_before = json.loads(stats.read_text())["files"]
        assert len(files_before) >= 2, files_before
        _immutable(d, True)
        try:
            burst(600)
            assert wait_until(lambda: json.loads(stats.read_text())["received"] >= sent, 20)
            assert wait_until(lambda: json.loads(stats.read_text())["rotate_error"] is not None, 10)
            assert rec.poll() is None, rec.log()[-3000:]        # still recording
        finally:
            _immutable(d, False)
    finally:
        node.close()
    spawn.kill(rec, signal.SIGTERM)
    rc = rec.wait(timeout=30)
    log = rec.log()
    assert rc == 0 and "Traceback" not in log, log[-3000:]
    (warn,) = [ln for ln in log.splitlines() if "cannot start the next file" in ln]
    assert str(d) in warn and ("Operation not permitted" in warn or "Permission denied" in warn), warn
    assert f"recording goes on into {files_before[-1]}" in warn, warn
    assert any("rotation failed" in ln for ln in log.splitlines()), log[-2000:]
    files = recording_files(Path(files_before[0]))
    assert [str(f) for f in files] == files_before, (files, files_before)
    seqs = []
    for f in files:
        r = Recording(f)
        assert r.complete, f
        seqs += [x.sequence for x in r.messages([T.STATE.key(V)])]
    assert seqs == list(range(sent))                 # the whole run, in the files named


def test_garbage_on_the_bus_is_kept_rejected_and_not_counted_as_missing(spawn, mesh, tmp_path):
    """Before: a truncated state with a readable seq 5 counted thousands "missing by seq"."""
    from services.runtime.node import Node

    m = mesh(["recorder", "simulator", "test"])
    out = tmp_path / "g.mcap"
    stats = tmp_path / "stats.json"
    rec = spawn.python(["-m", "services.recorder", "--out", str(out), "--stats", str(stats), "--health-interval", "5",
                        "--log-level", "INFO", *m.args("recorder")])
    sim = Node("simulator", vehicle=V, zenoh=m.options("simulator"))
    tst = Node("test", vehicle=V, zenoh=m.options("test"))
    junk = [(T.ACTUATOR_CMD.key(V), b"\xff\x00garbage-bytes"),
            (T.ACTUATOR_CMD.key(V), msgpack.packb({"t": 1.0, "seq": 3, "delta_r": "x"})),
            (T.IMU.key(V), msgpack.packb({"t": 1.0, "seq": 2, "foo": 1})),
            (T.IMU.key(V), b""),
            (T.STATE.key(V), b"\x8f\xa1t\xcb@\x00\x00\x00\x00\x00\x00\x00\xa3seq\x05")]
    try:
        assert sim.wait_for(["recorder"], 30.0) and tst.wait_for(["recorder"], 30.0)
        health = tst.subscribe(T.HEALTH["recorder"])
        state = sim.publisher(T.STATE, block=True)
        raw = {k: tst.session.declare_publisher(k) for k, _ in junk}
        time.sleep(0.3)
        for k in range(3000):
            state.put(_blank(T.STATE, k=k, qw=1.0), t=k * 0.01)
            if k % 600 == 300:
                for key, b in junk:
                    raw[key].put(b)
                time.sleep(0.02)
            elif k % 100 == 0:
                time.sleep(0.005)
        assert wait_until(lambda: stats.exists() and json.loads(stats.read_text())["received"] >= 3025, 20), \
            stats.read_text() if stats.exists() else rec.log()[-2000:]
        spawn.kill(rec, signal.SIGTERM)
        assert rec.wait(timeout=30) == 0, rec.log()[-3000:]
        # the closing health sample (blocking publisher) holds the final counters
        last = None
        while (h := health.get(timeout=2)) is not None:
            last = h
        assert last is not None and last["samples_in"] >= 3025 and last["rejected"] == 25 and last["gaps"] == 0, last
    finally:
        sim.close()
        tst.close()
    log = rec.log()
    (summary,) = [ln for ln in log.splitlines() if " recorded 302" in ln]   # (+ its own health)
    assert "25 rejected" in summary and "0 missing by seq" in summary, summary
    assert any("25 samples do not validate" in ln for ln in log.splitlines()), log[-2000:]
    d = info(out)
    ch = {c["topic"]: c for c in d["channels"]}
    assert d["gaps"] == 0 and d["rejected"] == 25
    assert ch[T.STATE.key(V)]["count"] == 3000 and ch[T.STATE.key(V)]["rejected"] == 5
    assert ch[T.STATE.key(V)]["resets"] == 0 and ch[T.IMU.key(V)]["rejected"] == 10
    kept = [x.data for x in Recording(out).messages() if x.rejected]
    assert sorted(kept) == sorted(b for _, b in junk for _ in range(5))   # every byte kept


def test_the_recorders_health_publisher_is_a_blocking_one(monkeypatch, tmp_path):
    """Its closing counters must not be dropped before the supervisor's report reads them."""
    from services.recorder import role
    from services.runtime import node as node_mod

    made = []
    orig = node_mod.Node.publisher

    def publisher(self, topic, block=False, express=True):
        made.append((topic.suffix, block))
        return orig(self, topic, block=block, express=express)
    monkeypatch.setattr(node_mod.Node, "publisher", publisher)
    rc = role.main(["--out", str(tmp_path / "h.mcap"), "--duration", "0.6", "--health-interval", "0.2",
                    "--listen", f"tcp/127.0.0.1:{free_port()}", "--log-level", "WARNING"])
    assert rc == 0
    assert ("recorder/health", True) in made, made
