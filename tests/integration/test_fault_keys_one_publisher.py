"""One publisher per fault key: the interactive base puts its fault commands on ``base/fault``,
``hil fault`` on ``tools/fault`` (protocols/topics.py TOOL_FAULT).  Before, both put on
``base/fault``, each counting its own seq from 0, and the per-key seq check made phantom gaps
of their interleaving (``hil up``: "data: 4 samples missed by seq (recorder 2, simulator 2 ...)"
with every command arrived).

Real processes: a simulator stepping in realtime, a recorder, the interactive base typed to, and
two ``hil fault`` runs between the base's commands.  Every command is applied; the simulator's
health, the recorder's file and a subscriber beside them count 0 gaps on both fault keys, and
the second ``hil fault`` run (a new process, from seq 0 again) is a reset, not a gap."""
from __future__ import annotations

import json
import signal
import subprocess
import sys

import pytest

from tests.conftest import wait_until
from tests.integration.conftest import ROOT, recording_state, role_argv

pytestmark = pytest.mark.integration

BASE_KEY, TOOL_KEY = "hil/pirajuba/base/fault", "hil/pirajuba/tools/fault"


def test_the_operators_faults_and_hil_faults_between_them_make_no_seq_gap(spawn, mesh, tmp_path):
    from protocols import topics
    from services.recorder.info import info
    from services.runtime.node import Node

    m = mesh(["simulator", "recorder", "base", "test"])
    sim = spawn(role_argv("simulator", "--clock", "realtime", "--rate", "100"), env=m.env("simulator"))
    out, stats = tmp_path / "faults.mcap", tmp_path / "stats.json"
    rec = spawn.python(["-m", "services.recorder", "--out", str(out), "--stats", str(stats), *m.args("recorder")])
    node = Node("test", zenoh=m.options("test"), announce=False)
    base = None
    try:
        subs = {t.suffix: node.subscribe(t, maxlen=100) for t in (topics.FAULT, topics.TOOL_FAULT)}
        health = node.subscribe(topics.HEALTH["simulator"], maxlen=1000)
        assert node.wait_for(["simulator", "recorder"], 60), sim.log()[-2000:] + rec.log()[-2000:]

        assert wait_until(lambda: recording_state(stats), 60, interval=0.05), rec.log()[-2000:]
        base = spawn(role_argv("base", "--no-status"), env=m.env("base"), stdin=subprocess.PIPE)
        assert node.wait_for(["base"], 60), base.log()[-3000:]

        def operator(line: str) -> None:
            base.stdin.write((line + "\n").encode())
            base.stdin.flush()
            assert wait_until(lambda: f"the simulator applied {line!r}" in base.log(), 20), base.log()[-3000:]

        def hil_fault(*words: str) -> None:
            # linked to the simulator, the recorder and the test's node (a peer relays nothing between two others)
            connect = [a for r in ("simulator", "recorder", "test") for a in ("--connect", m.endpoint(r))]
            r = subprocess.run([sys.executable, "-m", "services.cli", "fault", *words, "--timeout", "10", *connect],
                               cwd=str(ROOT), capture_output=True, text=True, timeout=90)
            assert r.returncode == 0 and "hil fault: applied: " in r.stdout, r.stdout + r.stderr

        for line in ("fault gps dropout duration=60", "fault compass stick duration=60", "fault depth stick duration=60"):
            operator(line)
        hil_fault("dvl", "dropout", "duration=60")
        for line in ("fault imu bias field=gz value=0.01 duration=60", "fault rudder jam angle=5 duration=60"):
            operator(line)
        hil_fault("prop", "power_loss", "duration=60")
        operator("clear all")
        base.stdin.write(b"quit\n")
        base.stdin.close()
        assert base.wait(timeout=20) == 0, base.log()[-3000:]

        # every command applied
        cfg = node.query_config("simulator")
        bus = [e for e in cfg["fault_log"] if e.get("source") == "bus"]
        assert cfg["fault_commands"] == 8 and [e["result"] for e in bus] == ["applied"] * 8, bus
        # the simulator's health after the last of them: no gap, nothing rejected
        t_last = bus[-1]["t"]
        later: list = []

        def health_after() -> bool:
            later.extend(h for h in health.drain() if h["t"] > t_last)
            return bool(later)
        assert wait_until(health_after, 20), sim.log()[-2000:]
        assert later[-1]["gaps"] == 0 and later[-1]["rejected"] == 0, later[-1]
        # a subscriber beside them: one publisher a key, the second hil fault a reset
        b, tl = subs["base/fault"], subs["tools/fault"]
        assert (b.received, b.gaps, b.resets) == (6, 0, 0)
        assert (tl.received, tl.gaps, tl.resets) == (2, 0, 1)
        # each filed under the key it came on, with its publisher's seq
        assert [(e.get("topic"), e["seq"]) for e in bus] == [
            ("base/fault", 0), ("base/fault", 1), ("base/fault", 2), ("tools/fault", 0),
            ("base/fault", 3), ("base/fault", 4), ("tools/fault", 0), ("base/fault", 5)], bus

        def recorded():
            try:
                counts = json.loads(stats.read_text())["counts"]
            except (OSError, ValueError, KeyError):
                return False
            return counts.get(BASE_KEY, 0) == 6 and counts.get(TOOL_KEY, 0) == 2
        assert wait_until(recorded, 30, interval=0.05), stats.read_text()
        spawn.kill(rec, signal.SIGTERM)
        assert rec.wait(timeout=30) == 0, rec.log()[-2000:]
    finally:
        node.close()
        for p in (base, rec, sim):
            if p is not None and p.poll() is None:
                spawn.kill(p)
                p.wait(timeout=10)
    # the recorder's file: both keys, every command, no gap on either
    ch = {c["topic"]: c for c in info(out)["channels"]}
    assert (ch[BASE_KEY]["count"], ch[BASE_KEY]["gaps"], ch[BASE_KEY]["resets"]) == (6, 0, 0), ch[BASE_KEY]
    assert (ch[TOOL_KEY]["count"], ch[TOOL_KEY]["gaps"], ch[TOOL_KEY]["resets"]) == (2, 0, 1), ch[TOOL_KEY]
    assert (ch[BASE_KEY]["first_seq"], ch[BASE_KEY]["last_seq"]) == (0, 5)
