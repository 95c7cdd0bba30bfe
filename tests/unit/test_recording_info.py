"""``hil recording info``: the sim time range comes from the simulator's clock and
state (not from commands sent ahead of the clock with a future t), and a closed
stdout ends the command quietly.  Real MCAP files from the project's writer."""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import msgpack
import pytest

from protocols import topics as T
from protocols.schema import encode
from services.recorder.info import format_info, info
from services.recorder.writer import McapRecorder, run_metadata
from tests.conftest import ROOT

V = "pirajuba"
T0_NS = 1_800_000_000_000_000_000
K_STATE, K_CLOCK, K_CMD = T.STATE.key(V), T.CLOCK.key(V), T.COMMAND.key(V)


def _blank(topic, **kw) -> dict:
    s = {f.name: {"float": 0.0, "int": 0, "bool": False, "str": "x"}[f.kind] for f in topic.fields}
    s.update(kw)
    return s


def realtime_run(path: Path, seconds: float = 7.2, dt: float = 0.01, simulator: bool = True) -> McapRecorder:
    """A realtime run as the recorder sees it: the base sends its scenario's timed
    commands (t = 0, 10, 30 s) at once, before the simulator's first step; then
    state + clock every step, t = 0 .. `seconds`, received in real time."""
    rec = McapRecorder(path, metadata=run_metadata(vehicle=V, scenario="timed commands"))
    for j, t in enumerate((0.0, 10.0, 30.0)):
        rec.write(K_CMD, encode(T.COMMAND, _blank(T.COMMAND, t=t, seq=j, mode="auto", depth=2.0)), T0_NS + j * 1000)
    n = int(round(seconds / dt))
    for k in range(n + 1):
        ns = T0_NS + 1_000_000 + int(k * dt * 1e9)
        if simulator:
            rec.write(K_STATE, encode(T.STATE, _blank(T.STATE, t=k * dt, seq=k, k=k, qw=1.0)), ns)
            rec.write(K_CLOCK, encode(T.CLOCK, {"t": k * dt, "seq": k, "k": k, "dt": dt, "mode": "realtime"}),
                      ns + 1000)
        if k % 100 == 0:
            h = T.HEALTH["base"]
            rec.write(h.key(V), encode(h, _blank(h, t=min(k * dt, 30.0), seq=k // 100)), ns + 2000)
    rec.close()
    return rec


def test_sim_time_comes_from_the_simulator_clock_not_commands_sent_ahead(tmp_path):
    p = tmp_path / "rt.mcap"
    rec = realtime_run(p)
    d = info(p)
    # the old range was min/max of every sample's t, skipping t = 0: 0.010 .. 30.000 s
    assert d["sim_time_s"] == pytest.approx([0.0, 7.2])
    assert d["sim_time_from"] == [K_CLOCK, K_STATE]
    assert d["ahead"] == [(K_CMD, pytest.approx(30.0))]
    chans = {c["topic"]: c for c in d["channels"]}
    assert chans[K_CMD]["t_range"] == pytest.approx([0.0, 30.0])
    assert chans[K_STATE]["t_range"] == pytest.approx([0.0, 7.2])
    # the recorder's own idea of the sim time (its health t) is not moved by them either
    assert rec.last_t_ns == pytest.approx(7.2e9)
    text = format_info(d)
    assert f"sim time:  0.000 .. 7.200 s (t of {K_CLOCK}, {K_STATE})" in text
    assert f"{K_CMD}: t up to 30.000 s (sent ahead of the clock)" in text

    # the same through the command, in JSON too
    r = subprocess.run([sys.executable, "-m", "services.cli", "recording", "info", str(p)],
                       capture_output=True, text=True, timeout=60, cwd=ROOT)
    assert r.returncode == 0, r.stderr
    assert f"sim time:  0.000 .. 7.200 s (t of {K_CLOCK}, {K_STATE})" in r.stdout
    r = subprocess.run([sys.executable, "-m", "services.cli", "recording", "info", "--json", str(p)],
                       capture_output=True, text=True, timeout=60, cwd=ROOT)
    j = json.loads(r.stdout)
    assert j["sim_time_s"] == pytest.approx([0.0, 7.2]) and j["sim_time_from"] == [K_CLOCK, K_STATE]


def test_without_a_simulator_the_range_is_every_samples_t_and_says_so(tmp_path):
    p = tmp_path / "nosim.mcap"
    rec = realtime_run(p, simulator=False)
    d = info(p)
    assert d["sim_time_s"] == pytest.approx([0.0, 30.0])
    assert d["sim_time_from"] == ["all samples"] and d["ahead"] == []
    assert "sim time:  0.000 .. 30.000 s (t of all samples: no simulator clock/state recorded)" in format_info(d)
    assert rec.last_t_ns == pytest.approx(30e9)


def test_an_invalid_sample_does_not_pull_the_range_to_zero(tmp_path):
    """The writer marks a sample without a readable t with publish time 0; that is not t = 0."""
    p = tmp_path / "bad.mcap"
    rec = McapRecorder(p, metadata=run_metadata(vehicle=V))
    for k in range(100, 201):
        rec.write(K_STATE, encode(T.STATE, _blank(T.STATE, t=k * 0.01, seq=k - 100, k=k, qw=1.0)), T0_NS + k * 10**7)
        if k == 150:
            rec.write(K_STATE, msgpack.packb({"t": "later", "seq": 1}), T0_NS + k * 10**7 + 1)
    rec.close()
    d = info(p)
    assert d["sim_time_s"] == pytest.approx([1.0, 2.0])
    assert rec.stats.invalid == 1


def test_closed_stdout_ends_quietly(tmp_path):
    """`hil recording info F ... | head -c 10`: no BrokenPipeError traceback, exit 141."""
    p = tmp_path / "rt.mcap"
    realtime_run(p, seconds=1.0)
    one = subprocess.run([sys.executable, "-m", "services.cli", "recording", "info", "--json", str(p)],
                         capture_output=True, timeout=60, cwd=ROOT).stdout
    files = [str(p)] * (1 + (1 << 20) // len(one))           # > 1 MiB of output: more than a pipe holds
    proc = subprocess.Popen([sys.executable, "-m", "services.cli", "recording", "info", "--json", *files],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, cwd=ROOT)
    try:
        head = proc.stdout.read(10)
        proc.stdout.close()                                  # the reader goes away, as head does
        err = proc.stderr.read().decode(errors="replace")
        rc = proc.wait(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=10)
        proc.stderr.close()
    assert head == one[:10]
    assert rc == 141, (rc, err[-2000:])
    assert err == "", err[-2000:]


def test_a_channel_that_starts_after_seq_0_is_named_with_what_is_not_in_the_file(tmp_path):
    """A recorder started after its publishers: what was published before it began
    is not in the file; the info and the writer's own counters say how much, per
    channel (a seq gap is only ever seen between two recorded samples)."""
    path = tmp_path / "late.mcap"
    rec = McapRecorder(path, metadata=run_metadata(vehicle=V))
    for j, seq in enumerate((53, 54, 55)):           # the controller's commands from seq 53
        cmd = T.ACTUATOR_CMD
        rec.write(cmd.key(V), encode(cmd, _blank(cmd, t=j * 0.01, seq=seq, source="wire")), T0_NS + j)
    for k in range(3):                                # the state from seq 0
        rec.write(K_STATE, encode(T.STATE, _blank(T.STATE, t=k * 0.01, seq=k, k=k, qw=1.0)), T0_NS + 10 + k)
    assert rec.snapshot()["late_start"] == [(T.ACTUATOR_CMD.key(V), 53)]
    rec.close()
    d = info(path)
    assert d["late_start"] == [(T.ACTUATOR_CMD.key(V), 53)] and d["gaps"] == 0
    text = format_info(d)
    assert "1 channels start after seq 0: 53 samples were published before the recording began" in text
    assert "starts at seq 53: 53 earlier not recorded" in text
