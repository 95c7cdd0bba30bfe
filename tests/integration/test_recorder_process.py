"""The recorder role as a process over real Zenoh: a recorded run read back,
a SIGKILLed recorder recovered, and a replay recorded again."""
from __future__ import annotations

import json
import re
import signal
import time
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

from services.recorder.info import info
from services.recorder.reading import Recording
from services.recorder.recover import recover
from services.recorder.role import read_count_file
from tests.conftest import wait_until

pytestmark = pytest.mark.integration
V = "pirajuba"


def _publisher(spawn, mesh, topics: int, rate: float, seconds: float, *extra):
    return spawn.python(["-m", "benchmarks.bench_record", "--publisher", "--topics", str(topics), "--rate", str(rate),
                         "--seconds", str(seconds), *extra, *mesh.args("benchpub")])


def _sent(proc) -> dict:
    assert proc.wait(timeout=120) == 0, proc.log()
    return json.loads(Path(proc.out_path).read_text().strip().splitlines()[-1])["sent"]


def _recorder(spawn, mesh, out: Path, *extra):
    return spawn.python(["-m", "services.recorder", "--out", str(out), "--log-level", "INFO", *extra,
                         *mesh.args("recorder")])


def _recorded(stats: Path, sent: dict[str, int], timeout: float = 30.0) -> None:
    """Wait until the recorder (run with --stats) has written every sample sent, per key."""
    def done():
        try:
            counts = json.loads(stats.read_text())["counts"]
        except (OSError, ValueError, KeyError):
            return False
        return all(counts.get(k, 0) >= n for k, n in sent.items())
    assert wait_until(done, timeout), (stats.read_text() if stats.exists() else "no stats", sent)


def _stop(spawn, proc):
    spawn.kill(proc, signal.SIGTERM)
    assert proc.wait(timeout=30) == 0, proc.log()


def _by_key(path: Path) -> dict[str, list]:
    out: dict[str, list] = {}
    for m in Recording(path).messages():
        out.setdefault(m.topic, []).append(m)
    return out


def test_recorded_run_has_every_sample_in_order_and_reports_gaps(spawn, mesh, tmp_path):
    m = mesh(["recorder", "benchpub"])
    out = tmp_path / "run.mcap"
    rec = _recorder(spawn, m, out, "--stats", str(tmp_path / "stats.json"))
    pub = _publisher(spawn, m, 6, 500.0, 2.0, "--block", "--gap-at", "100,101,500")
    sent = _sent(pub)
    _recorded(tmp_path / "stats.json", sent)
    _stop(spawn, rec)
    with open(out, "rb") as fh:        # a finished, valid file
        r = make_reader(fh, validate_crcs=True)
        assert r.get_summary().statistics.message_count > 0
    got = _by_key(out)
    first = next(iter(sent))          # the topic with the gaps
    for key, n in sent.items():
        msgs = got[key]
        assert len(msgs) == n, key
        seqs = [x.sequence for x in msgs]
        want = [k for k in range(1000) if not (key == first and k in (100, 101, 500))]
        assert seqs == want, key                         # every sample, in order
        lt = [x.log_time for x in msgs]
        assert lt == sorted(lt)
        assert [x.publish_time for x in msgs] == [round(k * 0.002 * 1e9) for k in want]
    d = info(out)
    ch = {c["topic"]: c for c in d["channels"]}
    assert ch[first]["gaps"] == 3 and ch[first]["gap_list"] == [(99, 2), (499, 1)]
    assert all(ch[k]["gaps"] == 0 for k in sent if k != first)
    assert f"hil/{V}/recorder/health" in ch     # the recorder's own health is on the bus, and recorded
    assert d["metadata"]["hil"]["vehicle"] == V and d["attachments"]


@pytest.mark.parametrize("flush", [0.002, None])
def test_killed_recorder_recovered_keeps_what_it_had_received(spawn, mesh, tmp_path, flush):
    """Loss is bounded by the flush interval: with the default (0.25 s) a
    killed recorder loses less than the last second; 99.9 % of a run needs a
    flush interval well under a thousandth of the run (here 2 ms over ~7 s)."""
    m = mesh(["recorder", "benchpub"])
    out = tmp_path / "killed.mcap"
    cnt = tmp_path / "count.bin"
    extra = ["--flush-interval", str(flush)] if flush else []
    rec = _recorder(spawn, m, out, *extra, "--count-file", str(cnt))
    pub = _publisher(spawn, m, 4, 500.0, 10.0, "--block")
    assert wait_until(lambda: cnt.exists() and read_count_file(cnt) >= 14000, timeout=60), rec.log()
    spawn.kill(rec, signal.SIGKILL)
    rec.wait(timeout=10)
    received = read_count_file(cnt)
    pub.wait(timeout=60)
    assert Recording(out).complete is False
    rep = recover(out)
    assert not rep.was_complete and rep.bad_chunks == 0
    with open(out, "rb") as fh:
        r = make_reader(fh, validate_crcs=True)
        kept = [(ch.topic, msg.sequence) for _, ch, msg in r.iter_messages(log_time_order=True)
                if ch.message_encoding == "msgpack"]
    print(f"recorder had received {received}, recovered file keeps {len(kept)} ({100 * len(kept) / received:.3f} %)")
    assert len(kept) <= received
    if flush:
        assert len(kept) >= 0.999 * received, (len(kept), received)
    else:
        assert received - len(kept) < 2000, (len(kept), received)    # < 1 s of the 2000 samples/s stream
    # what was kept has no hole: per key, seq runs 0, 1, 2, ...
    per: dict[str, list[int]] = {}
    for k, s in kept:
        per.setdefault(k, []).append(s)
    for k, seqs in per.items():
        assert seqs == list(range(len(seqs))), k


def _recorded_run(spawn, mesh, tmp_path, seconds: float) -> tuple[Path, dict]:
    """A recording a.mcap of 10 topics at 100 Hz for ``seconds``, every sample in it: (path, sent)."""
    m = mesh(["recorder", "benchpub"])
    a = tmp_path / "a.mcap"
    rec = _recorder(spawn, m, a, "--stats", str(tmp_path / "a.json"))
    sent = _sent(_publisher(spawn, m, 10, 100.0, seconds, "--block"))
    _recorded(tmp_path / "a.json", sent)
    _stop(spawn, rec)
    return a, sent


def test_replay_recorded_again_gives_the_same_samples(spawn, mesh, tmp_path):
    a, sent = _recorded_run(spawn, mesh, tmp_path, 1.5)
    assert f"hil/{V}/controller_proxy/actuators" in sent

    m2 = mesh(["recorder", "replay"])
    b = tmp_path / "b.mcap"
    rec2 = _recorder(spawn, m2, b, "--stats", str(tmp_path / "b.json"))
    rp = spawn.python(["-m", "services.cli", "replay", str(a), "--replace", "controller_proxy",
                       "--wait-for", "recorder", *m2.args("replay")])
    assert rp.wait(timeout=60) == 0, rp.log()
    assert "replayed" in rp.log()
    want = {k for k in sent if "/controller_proxy/" not in k}
    _recorded(tmp_path / "b.json", {k: sent[k] for k in want})
    _stop(spawn, rec2)

    ga, gb = _by_key(a), _by_key(b)
    got = {k for k in gb if k.startswith("hil/") and "/recorder/" not in k}
    assert got == want                 # the replaced role's output stayed off the bus
    for k in want:
        assert [x.data for x in gb[k]] == [x.data for x in ga[k]], k          # byte for byte
        assert [x.sequence for x in gb[k]] == [x.sequence for x in ga[k]]
        assert [x.publish_time for x in gb[k]] == [x.publish_time for x in ga[k]]
    # original timing: per key, the median interval between samples as replayed matches the
    # recorded one (100 Hz: 10 ms; a median is not moved by the odd scheduling hiccup of a
    # shared machine, a replay as fast as possible or at another speed is)
    for k in want:
        ia = np.median(np.diff([x.log_time for x in ga[k]]))
        ib = np.median(np.diff([x.log_time for x in gb[k]]))
        assert abs(ib - ia) / ia < 0.25, (k, ia, ib)
    # and the whole span, with a "did not hang" margin
    sa = max(x.log_time for k in want for x in ga[k]) - min(x.log_time for k in want for x in ga[k])
    sb = max(x.log_time for k in want for x in gb[k]) - min(x.log_time for k in want for x in gb[k])
    assert abs(sb - sa) / sa < 0.5, (sa, sb)


def test_replay_reaches_a_lockstep_follower_through_the_batch_keys(spawn, mesh, tmp_path):
    """A platform, dashboard or base in lockstep takes the state from its batches
    (KEY/@batch): a replay sends those too, so such a follower gets every replayed state,
    once, in order, as one subscribed to the key does; the recorder (a wildcard) never
    sees a batch key."""
    from protocols import topics as T
    from services.runtime.node import Node

    a, sent = _recorded_run(spawn, mesh, tmp_path, 1.0)
    key = T.STATE.key(V)
    assert sent.get(key, 0) > 50, sent

    m2 = mesh(["platform", "replay"])
    node = Node("platform", vehicle=V, zenoh=m2.options("platform"))
    try:
        batched = node.subscribe(T.STATE, maxlen=100000, batched=True)
        single = node.subscribe(T.STATE, maxlen=100000)
        wide = node.subscribe_raw(f"hil/{V}/**")
        rp = spawn.python(["-m", "services.cli", "replay", str(a), "--wait-for", "platform", *m2.args("replay")])
        assert rp.wait(timeout=60) == 0, rp.log()
        assert wait_until(lambda: batched.received >= sent[key] and single.received >= sent[key], 10), \
            (batched.received, single.received, sent[key])
        want = [x.sequence for x in _by_key(a)[key]]
        assert [s["seq"] for s in batched.drain()] == want
        assert [s["seq"] for s in single.drain()] == want
        assert batched.gaps == batched.rejected == 0
        assert not [r.key for r in wide.drain() if "@batch" in r.key]
    finally:
        node.close()


def test_bad_samples_on_the_bus_are_recorded_counted_and_do_not_stop_the_recorder(spawn, mesh, tmp_path):
    from protocols import topics as T
    from services.runtime.node import Node

    m = mesh(["recorder", "test"])
    out = tmp_path / "bad.mcap"
    stats = tmp_path / "stats.json"
    rec = _recorder(spawn, m, out, "--stats", str(stats), "--health-interval", "0.3")
    node = Node("test", vehicle=V, zenoh=m.options("test"))
    try:
        assert node.wait_for(["recorder"], 30.0)
        time.sleep(0.5)
        key = T.STATE.key(V)
        pub = node.session.declare_publisher(key)
        for junk in (b"\xc1\xc1", b"", b"not msgpack", b"\x93\x01\x02\x03"):
            pub.put(junk)
        good = node.publisher(T.CLOCK)
        for k in range(5):
            good.put({"k": k, "dt": 0.01, "mode": "realtime"}, t=k * 0.01)
        health = node.subscribe(T.HEALTH["recorder"])
        assert wait_until(lambda: stats.exists() and json.loads(stats.read_text())["received"] >= 8, timeout=20)
        h = health.get(timeout=5)
        while h is not None and h["rejected"] < 4:
            h = health.get(timeout=5)
        assert h is not None and h["rejected"] == 4, h       # the empty put too: kept and counted, as the
        # runtime's subscribers count it (only a DELETE, which has no payload, is not a sample)
        assert rec.poll() is None                             # still running
    finally:
        node.close()
    _stop(spawn, rec)
    got = _by_key(out)
    assert [x.data for x in got[T.STATE.key(V)]] == [b"\xc1\xc1", b"", b"not msgpack", b"\x93\x01\x02\x03"]
    assert all(x.sequence == 0 and x.publish_time == 0 for x in got[T.STATE.key(V)])
    assert [x.sequence for x in got[T.CLOCK.key(V)]] == [0, 1, 2, 3, 4]


def test_recorder_rejects_bad_arguments_with_a_clear_message(spawn, tmp_path):
    p = spawn.python(["-m", "services.recorder", "--out", str(tmp_path / "x.mcap"), "--flush-interval", "-1"])
    assert p.wait(timeout=60) == 2
    assert "--flush-interval = -1.0: expected a number > 0" in p.log()
    p = spawn.python(["-m", "services.recorder", "--out", str(tmp_path / "y.mcap"),
                      "--vehicle-file", str(tmp_path / "missing.toml")])
    assert p.wait(timeout=60) == 2
    assert "missing.toml" in p.log()
    old = tmp_path / "earlier.mcap"                  # an earlier recording is not replaced unasked
    old.write_bytes(b"an earlier run")
    p = spawn.python(["-m", "services.recorder", "--out", str(old), "--duration", "0.5"])
    assert p.wait(timeout=60) == 2
    assert f"--out {old}: {old} exist already; nothing recorded (--overwrite replaces them" in p.log()
    assert old.read_bytes() == b"an earlier run"
    part = tmp_path / "series.001.mcap"              # a part of an earlier rotated series, alone
    part.write_bytes(b"part of an earlier series")
    p = spawn.python(["-m", "services.recorder", "--out", str(tmp_path / "series.mcap"), "--duration", "0.5"])
    assert p.wait(timeout=60) == 2
    assert f"{part} exist already" in p.log() and part.exists()
    from tests.conftest import free_port
    p = spawn.python(["-m", "services.recorder", "--out", str(tmp_path / "series.mcap"), "--duration", "0.5",
                      "--overwrite", "--listen", f"tcp/127.0.0.1:{free_port()}"])
    assert p.wait(timeout=60) == 0, p.log()
    assert not part.exists() and (tmp_path / "series.mcap").exists()    # the new file, alone
    import socket
    with socket.socket() as taken:                   # a listen port another process holds
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        p = spawn.python(["-m", "services.recorder", "--out", str(tmp_path / "z.mcap"),
                          "--listen", f"tcp/127.0.0.1:{port}", "--duration", "1"])
        assert p.wait(timeout=60) == 2
    assert "cannot open the Zenoh session" in p.log() and "Address already in use" in p.log(), p.log()
    assert "Traceback" not in p.log() and not (tmp_path / "z.mcap").exists()


def test_replay_sensors_into_a_new_controller(spawn, mesh, tmp_path):
    """The issue's use case: the truth state of a recorded run goes into a new,
    live controller while the recorded controller's output stays off the bus;
    the new controller answers every replayed step."""
    from protocols import topics as T

    m = mesh(["recorder", "simulator", "controller_proxy"])
    a = tmp_path / "a.mcap"
    stats = tmp_path / "a.json"
    rec = _recorder(spawn, m, a, "--stats", str(stats))
    sim = spawn.python(["-m", "services.simulator", *m.args("simulator")])
    ctl = spawn.python(["-m", "services.controller_proxy", *m.args("controller_proxy")])
    assert wait_until(lambda: stats.exists() and json.loads(stats.read_text())["received"] >= 2500, timeout=90), \
        sim.log() + ctl.log()
    _stop(spawn, rec)
    for p in (sim, ctl):
        spawn.kill(p, signal.SIGTERM)
        p.wait(timeout=30)
    ga = _by_key(a)
    ks, kc = T.STATE.key(V), T.ACTUATOR_CMD.key(V)
    assert len(ga[ks]) >= 200 and len(ga[kc]) >= 100

    m2 = mesh(["recorder", "controller_proxy", "replay"])
    b = tmp_path / "b.mcap"
    rec2 = _recorder(spawn, m2, b, "--stats", str(tmp_path / "b.json"))
    spawn.python(["-m", "services.controller_proxy", *m2.args("controller_proxy")])
    rp = spawn.python(["-m", "services.cli", "replay", str(a), "--replace", "controller_proxy",
                       "--only", "simulator/**", "--wait-for", "recorder", "controller_proxy",
                       *m2.args("replay")])
    assert rp.wait(timeout=90) == 0, rp.log()
    _recorded(tmp_path / "b.json", {ks: len(ga[ks])})       # every replayed state
    time.sleep(0.5)                                          # (the controller's last answers: at least 80 %)
    _stop(spawn, rec2)
    gb = _by_key(b)
    assert [x.data for x in gb[ks]] == [x.data for x in ga[ks]]          # the recorded truth, byte for byte
    # the controller's output in b is the new controller's: its seq starts at 0 and answers replayed steps
    new = [msgpack_decode(x.data) for x in gb[kc]]
    assert new and new[0]["seq"] == 0
    # a replayed step is one whose state or clock was replayed: the recording may begin
    # between a step's state and its clock, and the wire proxy ticks on the clock
    replayed_k = {msgpack_decode(x.data)["k"] for x in gb[ks] + gb.get(T.CLOCK.key(V), [])}
    answered = {s["k"] for s in new}
    assert answered <= replayed_k
    assert len(answered) >= 0.8 * len(replayed_k), (len(answered), len(replayed_k))
    assert not [k for k in gb if "/controller_proxy/" in k and k != kc and "/health" not in k]


def msgpack_decode(b: bytes) -> dict:
    import msgpack

    return msgpack.unpackb(b, raw=False)


def test_a_write_failure_names_the_file_and_how_to_recover_it(spawn, mesh, tmp_path):
    """The recorder may write at most 300 kB (RLIMIT_FSIZE, as a full disk would
    stop it): it ends with exit 1 and one error line naming the file, what is on
    disk and the command that makes the file valid, not a traceback."""
    import resource

    from services.recorder.recover import recover
    from services.runtime.node import Node

    def small_files():
        resource.setrlimit(resource.RLIMIT_FSIZE, (300_000, 300_000))
    m = mesh(["recorder", "simulator"])
    out = tmp_path / "full.mcap"
    rec = spawn.python(["-m", "services.recorder", "--out", str(out), "--compression", "none",
                        *m.args("recorder")], preexec_fn=small_files)
    node = Node("simulator", vehicle=V, zenoh=m.options("simulator"))
    try:
        assert node.wait_for(["recorder"], 30.0), rec.log()[-2000:]
        from protocols import topics as T
        from services.runtime.probe import blank

        pub = node.publisher(T.STATE, block=True)
        s = blank(T.STATE)
        k = 0
        while rec.poll() is None and k < 200_000:     # ~460 B a sample: the limit within ~1000
            s["k"] = k
            pub.put(s, t=k * 0.01)
            k += 1
            if k % 200 == 0:
                time.sleep(0.01)
        assert rec.wait(timeout=30) == 1, rec.log()[-3000:]
    finally:
        node.close()
    log = rec.log()
    assert "Traceback" not in log, log[-3000:]
    (line,) = [ln for ln in log.splitlines() if " error: " in ln]
    assert f"cannot write {out}: File too large" in line, line
    assert f"`hil recording recover {out}` keeps its complete chunks" in line, line
    m_on = re.search(r"(\d+) of \d+ samples are in closed chunks on disk \(sim time up to ([0-9.]+) s\)", line)
    assert m_on, line
    fixed = recover(out, tmp_path / "fixed.mcap")
    assert fixed.messages > 100 and not fixed.was_complete, fixed
    # what it said is on disk, the recovery finds (before, the samples of the chunk being
    # written when the disk filled were counted, and the sim time was the last received)
    got = _by_key(tmp_path / "fixed.mcap")
    bus = sum(len(v) for k, v in got.items() if k.startswith("hil/"))
    assert int(m_on.group(1)) <= bus, (line, bus)
    assert float(m_on.group(2)) <= max(x.publish_time for x in got[T.STATE.key(V)]) / 1e9 + 1e-6, line


def test_a_file_that_cannot_be_synced_is_said_once_and_recording_goes_on(spawn, mesh, tmp_path):
    """--out a character device of the test's own (a /dev/null): its fdatasync fails with
    EINVAL, as on a file system without it.  The recorder says so once while recording and
    in its closing lines, counts it in --stats, records every sample and ends with exit 0."""
    import os
    import stat as st_

    from protocols import topics as T
    from services.runtime.node import Node

    out = tmp_path / "null.mcap"
    try:
        os.mknod(out, 0o666 | st_.S_IFCHR, os.makedev(1, 3))
    except PermissionError:
        pytest.skip("mknod needs CAP_MKNOD")
    m = mesh(["recorder", "test"])
    stats = tmp_path / "stats.json"
    rec = _recorder(spawn, m, out, "--overwrite", "--stats", str(stats))
    node = Node("test", vehicle=V, zenoh=m.options("test"))
    try:
        assert node.wait_for(["recorder"], 30.0), rec.log()[-2000:]
        pub = node.publisher(T.CLOCK, block=True)
        for k in range(300):            # 1.5 s: a sync at the first flush, then once a second
            pub.put({"k": k, "dt": 0.005, "mode": "realtime"}, t=k * 0.005)
            time.sleep(0.005)

        def counted():
            try:
                s = json.loads(stats.read_text())
            except (OSError, ValueError):
                return False
            return s["counts"].get(T.CLOCK.key(V), 0) >= 300 and s["sync_failures"] >= 2
        assert wait_until(counted, 20), (stats.read_text() if stats.exists() else "no stats")
    finally:
        node.close()
    _stop(spawn, rec)
    s = json.loads(stats.read_text())
    assert s["closed"] and s["sync_error"] == f"{out}: Invalid argument" and s["syncs"] == 0, s
    assert s["not_written"] == 0 and s["finished_files"] == [str(out)]
    log = rec.log()
    assert "Traceback" not in log, log[-3000:]
    said = [ln for ln in log.splitlines() if "fdatasync failed" in ln]
    assert len(said) == 2, said                  # once while recording, once closing
    assert f"fdatasync failed ({out}: Invalid argument)" in said[0] and "recording goes on" in said[0]
    assert re.search(r"fdatasync failed \d+ times \(first: " + re.escape(f"{out}: Invalid argument"), said[1])
    assert st_.S_ISCHR(out.stat().st_mode)      # (the device stays as it was)


def test_a_second_recorder_records_beside_the_first_without_a_health_of_its_own(spawn, mesh, tmp_path):
    """hil record beside hil up --record: both were role 'recorder' and published
    recorder/health with their own seq counters, which read as gaps in both files."""
    from services.recorder.info import info

    m = mesh(["recorder", "rec2"])
    a, b = tmp_path / "a.mcap", tmp_path / "b.mcap"
    ra = _recorder(spawn, m, a, "--health-interval", "0.2")
    assert wait_until(lambda: "recording hil/pirajuba/**" in ra.log(), 60), ra.log()
    rb = spawn.python(["-m", "services.recorder", "--out", str(b), "--health-interval", "0.2",
                       *m.args("rec2")])
    assert wait_until(lambda: "recording hil/pirajuba/**" in rb.log(), 60), rb.log()
    time.sleep(2.0)
    _stop(spawn, rb)
    _stop(spawn, ra)
    assert "another recorder is alive on this bus" in rb.log()
    ch = {c["topic"]: c for c in info(b)["channels"]}["hil/pirajuba/recorder/health"]
    assert ch["count"] >= 5 and ch["gaps"] == 0 and ch["resets"] == 0, ch     # the first one's health only
    assert info(a)["gaps"] == 0


def test_replay_refuses_to_put_a_live_roles_topics(spawn, mesh, tmp_path):
    """Replayed into a hil up run, a recording's simulator/state mixed with the live one's and
    the run's base judged its criteria on the replayed states."""
    from protocols import topics as T
    from protocols.schema import encode
    from services.recorder.writer import McapRecorder, run_metadata
    from services.runtime.node import Node
    from services.runtime.probe import blank

    f = tmp_path / "r.mcap"
    rec = McapRecorder(f, metadata=run_metadata(vehicle=V))
    for k in range(20):
        rec.write(T.STATE.key(V), encode(T.STATE, {**blank(T.STATE), "t": 0.01 * k, "seq": k}), 10**18 + k * 10**7)
    rec.close()
    m = mesh(["simulator", "replay"])
    with Node("simulator", vehicle=V, zenoh=m.options("simulator")):
        rp = spawn.python(["-m", "services.cli", "replay", str(f), *m.args("replay")])
        assert rp.wait(timeout=60) == 2, rp.log()
        assert "hil replay: simulator is alive on this bus and the recording holds its topics" in rp.log()
        ok = spawn.python(["-m", "services.cli", "replay", str(f), "--beside-live", *m.args("replay")])
        assert ok.wait(timeout=60) == 0, ok.log()


def test_hil_record_beside_a_run_of_another_vehicle_records_that_vehicles_keys(spawn, mesh, tmp_path, monkeypatch):
    """hil record with no wiring joins the newest hil up run (its run file) and takes that
    run's vehicle as the key prefix, and its vehicle file: a run of 'remus' is recorded under
    hil/remus/... with remus.toml, not under the default deploy file's pirajuba."""
    from protocols import topics
    from services.runtime import runs
    from services.runtime.node import Node
    from services.runtime.probe import blank

    m = mesh(["remus_sim"])
    node = Node("simulator", vehicle="remus", zenoh=m.options("remus_sim"))
    monkeypatch.setenv("HIL_RUNS_DIR", str(tmp_path / "runs"))
    vfile = tmp_path / "remus.toml"
    vfile.write_text((Path(__file__).parents[2] / "services/simulator/vehicles/pirajuba.toml").read_text()
                     .replace('name = "pirajuba"', 'name = "remus"'))
    run_file = runs.publish([m.endpoint("remus_sim")], "remus", str(tmp_path), str(vfile))   # a "hil up" run: this process
    out, stats = tmp_path / "remus.mcap", tmp_path / "stats.json"
    rec = spawn.python(["-m", "services.recorder", "--out", str(out), "--stats", str(stats)],
                       env={"HIL_RUNS_DIR": str(tmp_path / "runs"), "HIL_ZENOH": "", "ZENOH_CONFIG": ""})
    try:
        pub = node.publisher(topics.STATE, block=True)
        assert wait_until(lambda: pub.matching, 60), rec.log()[-2000:]
        s = {**blank(topics.STATE), "qw": 1.0}
        key = topics.STATE.key("remus")

        def recorded():
            pub.put(s, 0.01 * pub.seq)
            try:
                return json.loads(stats.read_text())["counts"].get(key, 0) >= 20
            except (OSError, ValueError, KeyError):
                return False
        assert wait_until(recorded, 60, interval=0.02), rec.log()[-2000:]
        _stop(spawn, rec)
    finally:
        runs.withdraw(run_file)
        node.close()
    got = _by_key(out)
    assert len(got[key]) >= 20 and not any(k.startswith("hil/pirajuba/") for k in got), sorted(got)
    md = info(out)["metadata"]["hil"]
    assert md["vehicle"] == "remus" and md["vehicle_file"] == str(vfile), md     # and the run's vehicle file
    assert "vehicle 'remus'" in rec.log()          # it says which run it joined
