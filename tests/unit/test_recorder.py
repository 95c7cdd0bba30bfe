"""The recorder's file parts: MCAP writing, reading back, gaps, recovery,
rotation, replay selection, Rerun export and the PNG report (synthetic
samples encoded with the real topic declarations; no bus)."""
from __future__ import annotations

import json
import math
import shutil
import subprocess
import sys
import time
from pathlib import Path

import msgpack
import numpy as np
import pytest
from hypothesis import given, settings, strategies as st
from mcap.reader import make_reader

from protocols import topics as T
from protocols.schema import encode
from services.recorder.info import info
from services.recorder.reading import Recording, recording_files
from services.recorder.recover import recover
from services.recorder.replay import replay, replay_keys, wait_matched
from services.recorder.scan import NotMcap, scan

ROOT = Path(__file__).resolve().parents[2]
from services.recorder.writer import (BODY_FRAME, POSE_TOPIC, SCHEMA_FRAME_TRANSFORM, SCHEMA_POSE_IN_FRAME,
                                      TF_TOPIC, WORLD_FRAME, McapRecorder, run_metadata, sample_header)

V = "pirajuba"
K_STATE = T.STATE.key(V)
K_CMD = T.ACTUATOR_CMD.key(V)
T0_NS = 1_800_000_000_000_000_000


def _zero(topic) -> dict:
    s = {}
    for f in topic.fields:
        s[f.name] = {"float": 0.0, "int": 0, "bool": False, "str": "x"}[f.kind]
    return s


def state_sample(k: int, dt: float = 0.01) -> dict:
    """A vehicle on a circle: speed 1.5 m/s, yaw rate 0.1 rad/s, diving to 4 m."""
    t = k * dt
    s = _zero(T.STATE)
    r, U = 0.1, 1.5
    psi = r * t
    s.update(t=t, seq=k, k=k, x=U / r * math.sin(psi), y=U / r * (1 - math.cos(psi)), z=4.0 * (1 - math.exp(-t / 5)),
             psi=math.atan2(math.sin(psi), math.cos(psi)), qw=math.cos(psi / 2), qz=math.sin(psi / 2), u=U,
             speed=U, r=r, delta_r=math.radians(-10.0), delta_e=math.radians(5.0) * math.exp(-t / 5),
             prop_rps=20.0, theta=math.radians(-3.0))
    return s


def cmd_sample(k: int, dt: float = 0.01) -> dict:
    s = _zero(T.ACTUATOR_CMD)
    s.update(t=k * dt, seq=k, k=k, delta_r=math.radians(-10.0), delta_e=math.radians(5.0), prop_rps=20.0,
             source="reference")
    return s


def health_sample(role: str, j: int, cpu: float) -> dict:
    s = _zero(T.HEALTH[role])
    s.update(t=float(j), seq=j, period=0.01, cpu=cpu, cpu_max=cpu * 1.5, steps=j * 100)
    return s


def make_run(path: Path, n: int = 3000, skip: set[int] = frozenset(), flush_interval: float = 0.1, **kw) -> dict:
    """n steps at 100 Hz (receive time 1 ms apart): state + command every step,
    health of two roles every 100 steps.  Returns what was written, per key."""
    rec = McapRecorder(path, metadata=run_metadata(vehicle=V, scenario="synthetic"),
                       vehicle_toml=b'name = "test"\n', vehicle_toml_name="test.toml",
                       flush_interval=flush_interval, **kw)
    sent: dict[str, list[tuple[int, int, bytes]]] = {}

    def put(key, payload, ns):
        rec.write(key, payload, ns)
        sent.setdefault(key, []).append((ns, payload))

    for k in range(n):
        ns = T0_NS + k * 1_000_000
        if k not in skip:
            put(K_STATE, encode(T.STATE, state_sample(k)), ns)
        put(K_CMD, encode(T.ACTUATOR_CMD, cmd_sample(k)), ns + 1000)
        if k % 100 == 0:
            j = k // 100
            put(T.HEALTH["simulator"].key(V), encode(T.HEALTH["simulator"], health_sample("simulator", j, 0.3)), ns + 2000)
            put(T.HEALTH["controller_proxy"].key(V),
                encode(T.HEALTH["controller_proxy"], health_sample("controller_proxy", j, 0.05)), ns + 3000)
    rec.close()
    return {"sent": sent, "stats": rec.snapshot(), "rec": rec}


# -- t and seq from the payload ---------------------------------------------------------
@settings(max_examples=200, deadline=None)
@given(t=st.floats(min_value=0, max_value=1e6, allow_nan=False), seq=st.integers(min_value=0, max_value=2**63),
       extra=st.integers(min_value=0, max_value=40))
def test_sample_header_fast_path_matches_msgpack(t, seq, extra):
    s = {"t": t, "seq": seq, **{f"f{i}": float(i) for i in range(extra)}}
    payload = msgpack.packb(s, use_bin_type=True)
    assert sample_header(payload) == (int(round(t * 1e9)), seq)


def test_sample_header_other_orders_and_bad_payloads():
    assert sample_header(msgpack.packb({"a": 1, "seq": 7, "t": 2.5})) == (2_500_000_000, 7)
    assert sample_header(msgpack.packb({"t": 1, "seq": 3})) == (1_000_000_000, 3)   # int t: slow path
    assert sample_header(b"") is None
    assert sample_header(b"\x81\xa1t") is None                    # truncated
    assert sample_header(msgpack.packb([1, 2])) is None           # not a map
    assert sample_header(msgpack.packb({"t": "x", "seq": 1})) is None
    assert sample_header(msgpack.packb({"t": 1.0, "seq": -1})) is None
    assert sample_header(msgpack.packb({"t": float("nan"), "seq": 1})) == (0, 1)


# -- a run read back -----------------------------------------------------------------------
def test_recorded_run_reads_back_in_order_with_schemas_metadata_and_gaps(tmp_path):
    p = tmp_path / "run.mcap"
    run = make_run(p, n=3000, skip={1000, 2000, 2001})
    with open(p, "rb") as fh:
        r = make_reader(fh, validate_crcs=True)
        summary = r.get_summary()
        got: dict[str, list] = {}
        for schema, ch, m in r.iter_messages(log_time_order=True):
            got.setdefault(ch.topic, []).append((schema, ch, m))
        md = {m.name: m.metadata for m in r.iter_metadata()}
        att = list(make_reader(open(p, "rb")).iter_attachments())
    for key, sent in run["sent"].items():
        msgs = got[key]
        assert [m.data for _, _, m in msgs] == [pl for _, pl in sent], key
        assert [m.log_time for _, _, m in msgs] == [ns for ns, _ in sent]
        dec = [msgpack.unpackb(m.data) for _, _, m in msgs]
        assert [m.sequence for _, _, m in msgs] == [d["seq"] for d in dec]
        assert [m.publish_time for _, _, m in msgs] == [round(d["t"] * 1e9) for d in dec]
        schema, ch, _ = msgs[0]
        topic = T.REGISTRY.for_key(key)
        assert ch.message_encoding == "msgpack" and schema.encoding == "jsonschema"
        assert json.loads(schema.data) == topic.json_schema()
        assert ch.metadata["topic"] == topic.suffix
    assert summary.statistics.message_count == sum(len(v) for v in got.values())
    assert md["hil"]["vehicle"] == V and md["hil"]["scenario"] == "synthetic"
    assert md["hil"]["project_version"] and md["hil"]["host"]
    assert [(a.name, a.media_type, a.data) for a in att] == [("test.toml", "application/toml", b'name = "test"\n')]

    d = info(p)
    chans = {c["topic"]: c for c in d["channels"]}
    assert chans[K_STATE]["count"] == 2997 and chans[K_STATE]["gaps"] == 3
    assert chans[K_STATE]["gap_list"] == [(999, 1), (1999, 2)]
    assert chans[K_CMD]["gaps"] == 0 and chans[K_CMD]["count"] == 3000
    assert d["complete"] and abs(d["duration_s"] - 2.999001) < 1e-6   # last: the command of step 2999
    assert run["stats"]["gaps"] == 3


def test_foxglove_channels_follow_the_state(tmp_path):
    p = tmp_path / "run.mcap"
    make_run(p, n=1000, foxglove_rate=20.0)   # receive time 1 s in total -> ~20 transforms
    rec = Recording(p)
    tf = [m for m in rec.messages([TF_TOPIC])]
    pose = [m for m in rec.messages([POSE_TOPIC])]
    assert 18 <= len(tf) <= 21 and len(pose) == len(tf)
    assert tf[0].schema == SCHEMA_FRAME_TRANSFORM and pose[0].schema == SCHEMA_POSE_IN_FRAME
    assert tf[0].encoding == "json"
    states = {m.log_time: msgpack.unpackb(m.data) for m in rec.messages([K_STATE])}
    for m in tf:
        j = json.loads(m.data)
        s = states[m.log_time]
        assert j["parent_frame_id"] == WORLD_FRAME and j["child_frame_id"] == BODY_FRAME
        assert j["translation"] == {"x": s["x"], "y": s["y"], "z": s["z"]}
        assert j["rotation"] == {"x": s["qx"], "y": s["qy"], "z": s["qz"], "w": s["qw"]}
        assert j["timestamp"]["sec"] * 10**9 + j["timestamp"]["nsec"] == round(s["t"] * 1e9)
    p0 = json.loads(pose[-1].data)
    assert p0["frame_id"] == WORLD_FRAME and set(p0["pose"]) == {"position", "orientation"}


def test_invalid_payloads_are_recorded_and_counted(tmp_path):
    p = tmp_path / "bad.mcap"
    rec = McapRecorder(p)
    rec.write("hil/pirajuba/simulator/state", b"\xc1garbage", T0_NS)
    rec.write("hil/pirajuba/unknown/topic", msgpack.packb({"t": 1.0, "seq": 0}), T0_NS + 1)
    rec.write("hil/pirajuba/simulator/state", encode(T.STATE, state_sample(0)), T0_NS + 2)
    rec.close()
    assert rec.stats.invalid == 1 and rec.stats.received == 3
    msgs = list(Recording(p).messages())
    assert [m.data[:2] for m in msgs if m.topic == K_STATE][0] == b"\xc1g"
    unk = [m for m in msgs if m.topic == "hil/pirajuba/unknown/topic"]
    assert unk[0].schema == "" and unk[0].publish_time == 1_000_000_000


# -- recovery -----------------------------------------------------------------------------
def test_recover_keeps_every_complete_chunk_at_any_cut(tmp_path):
    p = tmp_path / "full.mcap"
    make_run(p, n=2000, flush_interval=0.05, foxglove_rate=0)
    data = p.read_bytes()
    all_msgs = list(Recording(p).messages())
    with open(p, "rb") as fh:
        s = make_reader(fh).get_summary()
    chunks = sorted(s.chunk_indexes, key=lambda c: c.chunk_start_offset)
    assert len(chunks) >= 30
    rng = np.random.default_rng(1)
    cuts = sorted(set(rng.integers(200, len(data) - 100, 25).tolist()) | {c.chunk_start_offset + 3 for c in chunks[5:8]})
    for cut in cuts:
        bad = tmp_path / f"cut{cut}.mcap"
        bad.write_bytes(data[:cut])
        out = tmp_path / f"rec{cut}.mcap"
        rep = recover(bad, out)
        complete = [ci for ci in chunks if ci.chunk_start_offset + ci.chunk_length <= cut]
        expect_t = max((ci.message_end_time for ci in complete), default=None)
        with open(out, "rb") as fh:
            r = make_reader(fh, validate_crcs=True)
            got = list(r.iter_messages(log_time_order=True))
        expected = [m for m in all_msgs if expect_t is not None and m.log_time <= expect_t]
        assert len(got) >= len(expected), cut
        assert [m.data for _, _, m in got][:len(expected)] == [m.data for m in expected]
        assert rep.chunks == len(complete) and not rep.was_complete
        md = {m.name: m.metadata for m in make_reader(open(out, "rb")).iter_metadata()}
        assert md["hil"]["vehicle"] == V


def test_recover_salvages_records_of_a_truncated_uncompressed_chunk(tmp_path):
    p = tmp_path / "u.mcap"
    make_run(p, n=600, flush_interval=10.0, compression="none", chunk_bytes=10**9, foxglove_rate=0)
    data = p.read_bytes()
    with open(p, "rb") as fh:
        s = make_reader(fh).get_summary()
    *first, ci = sorted(s.chunk_indexes, key=lambda c: c.chunk_start_offset)   # the last, big chunk
    assert ci.uncompressed_size > 100_000
    cut = ci.chunk_start_offset + ci.chunk_length // 2
    bad = tmp_path / "u_cut.mcap"
    bad.write_bytes(data[:cut])
    res = scan(bad)
    assert res.chunks == len(first) and res.partial_chunk_messages > 500     # about half of the ~1200 messages
    rep = recover(bad)          # in place
    assert (tmp_path / "u_cut.mcap.unfinished").read_bytes() == data[:cut]
    got = list(Recording(bad).messages())
    assert Recording(bad).complete and len(got) == rep.messages == res.partial_chunk_messages + len(first)
    seqs = [m.sequence for m in got if m.topic == K_STATE]
    assert seqs == list(range(len(seqs)))
    # the report says where the recording now ends, and what was salvaged from the cut chunk
    assert rep.end_ns == max(m.log_time for m in got)
    assert rep.span_s == pytest.approx((rep.end_ns - min(m.log_time for m in got)) / 1e9)
    text = rep.text()
    assert f"s of log time up to {time.strftime('%Y-%m-%dT%H:%M:%S', time.gmtime(rep.end_ns / 1e9))}Z" in text
    assert f"the last chunk was cut short ({res.dropped_bytes} bytes in the file): " \
           f"{res.partial_chunk_messages} messages salvaged from it" in text


def test_recover_onto_its_own_input_keeps_it_when_the_write_fails(tmp_path):
    """--out naming the input was a write over the file being recovered: under a size
    limit (a full disk alike) the recording was cut to what fitted.  Now it is the
    in-place recovery, written beside and renamed; a failed write leaves the input
    whole and no partial file behind."""
    p = tmp_path / "run.mcap"
    make_run(p, n=2000, flush_interval=0.05, foxglove_rate=0)
    data = p.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) * 3 // 4])
    limit = len(data) // 4
    code = ("import resource, sys; resource.setrlimit(resource.RLIMIT_FSIZE, (%d, %d)); "
            "from services.cli import main; sys.exit(main())" % (limit, limit))
    r = subprocess.run([sys.executable, "-c", code, "recording", "recover", str(cut), "--out", str(cut)],
                       capture_output=True, text=True, timeout=60, cwd=ROOT)
    assert r.returncode == 2 and "File too large" in r.stderr, r.stderr
    assert cut.read_bytes() == data[: len(data) * 3 // 4]            # untouched
    assert sorted(x.name for x in tmp_path.iterdir()) == ["cut.mcap", "run.mcap"]
    # without the limit it is the in-place recovery: the original kept beside
    r = subprocess.run([sys.executable, "-m", "services.cli", "recording", "recover", str(cut), "--out", str(cut)],
                       capture_output=True, text=True, timeout=60, cwd=ROOT)
    assert r.returncode == 0, r.stderr
    assert (tmp_path / "cut.mcap.unfinished").read_bytes() == data[: len(data) * 3 // 4]
    assert Recording(cut).complete
    # again in place (--force): the first original stays, this one beside it
    first = (tmp_path / "cut.mcap.unfinished").read_bytes()
    now = cut.read_bytes()
    r = subprocess.run([sys.executable, "-m", "services.cli", "recording", "recover", str(cut), "--force"],
                       capture_output=True, text=True, timeout=60, cwd=ROOT)
    assert r.returncode == 0, r.stderr
    assert (tmp_path / "cut.mcap.unfinished").read_bytes() == first
    assert (tmp_path / "cut.mcap.unfinished.2").read_bytes() == now
    (tmp_path / "cut.mcap.unfinished.2").unlink()
    # and another existing file is not overwritten
    other = tmp_path / "other.mcap"
    other.write_bytes(b"keep me")
    r = subprocess.run([sys.executable, "-m", "services.cli", "recording", "recover", str(tmp_path / "cut.mcap.unfinished"),
                        "--out", str(other)], capture_output=True, text=True, timeout=60, cwd=ROOT)
    assert r.returncode == 2 and f"--out {other}: exists already" in r.stderr, r.stderr
    assert other.read_bytes() == b"keep me"


def test_recover_cli_errors_name_the_file(tmp_path):
    f = tmp_path / "not.mcap"
    f.write_bytes(b"hello world, not mcap at all")
    r = subprocess.run([sys.executable, "-m", "services.cli", "recording", "recover", str(f)],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "not an MCAP file" in r.stderr and str(f) in r.stderr
    r = subprocess.run([sys.executable, "-m", "services.cli", "recording", "info", str(tmp_path / "nope.mcap")],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "no such file" in r.stderr
    with pytest.raises(NotMcap):
        scan(f)


def test_export_and_report_name_an_output_they_cannot_write(tmp_path):
    """Before, a missing folder, a folder for a file or an unwritable place ended in a traceback."""
    p = tmp_path / "run.mcap"
    make_run(p, n=50, flush_interval=0.05, foxglove_rate=0)

    def hil(*a):
        return subprocess.run([sys.executable, "-m", "services.cli", *map(str, a)], cwd=str(tmp_path),
                              capture_output=True, text=True, timeout=120)
    r = hil("export", p, "--rrd", "new/dir/x.rrd")             # its folder is made, as hil report does
    assert r.returncode == 0 and (tmp_path / "new/dir/x.rrd").stat().st_size > 0, r.stderr
    r = hil("export", p, "--rrd", "new")
    assert r.returncode == 2 and "hil export: --rrd new: is a folder; give a file, e.g. new/run.rrd" in r.stderr
    r = hil("export", p, "--rrd", "/proc/nope/x.rrd")
    assert r.returncode == 2 and "--rrd /proc/nope/x.rrd: cannot make its folder" in r.stderr, r.stderr
    (tmp_path / "afile").write_text("x")
    r = hil("report", p, "--out", "afile")
    assert r.returncode == 2 and "--out afile: is a file; --out takes a folder" in r.stderr
    r = hil("report", p, "--out", "/proc/nope")
    assert r.returncode == 2 and "--out /proc/nope: cannot make the folder" in r.stderr
    assert "Traceback" not in r.stderr


def test_replay_refuses_a_selection_of_nothing_and_an_unknown_role(tmp_path):
    """Before, a typo in --only replayed 0 samples with exit 0, and one in --wait-for waited its timeout."""
    p = tmp_path / "run.mcap"
    make_run(p, n=20, flush_interval=0.05, foxglove_rate=0)
    base = [sys.executable, "-m", "services.cli", "replay", str(p), "--connect", "tcp/127.0.0.1:9"]
    r = subprocess.run(base + ["--only", "simulator/stat"], capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and f"{p}: --only simulator/stat leaves none of its keys" in r.stderr, r.stderr
    r = subprocess.run(base + ["--wait-for", "simulatr"], capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "--wait-for 'simulatr': unknown role" in r.stderr, r.stderr


# -- rotation -------------------------------------------------------------------------------
def test_rotation_by_size_splits_into_valid_files_that_add_up(tmp_path):
    p = tmp_path / "rot.mcap"
    run = make_run(p, n=3000, rotate_bytes=40_000, flush_interval=0.05)
    files = recording_files(p)
    assert len(files) >= 3 and files == [Path(f) for f in run["stats"]["files"]]
    total = {}
    for f in files:
        assert Recording(f).complete
        assert Recording(f).metadata()["hil"]["vehicle"] == V          # every file is self-describing
        for m in Recording(f).messages():
            total.setdefault(m.topic, []).append(m.data)
    for key, sent in run["sent"].items():
        assert total[key] == [pl for _, pl in sent]
    # info on the first file says it begins a series (it read as the whole run)
    from services.recorder.info import format_info
    d = info(p)
    assert d["series"] == [str(f) for f in files]
    assert f"series:    part 1 of {len(files)} files ({files[1].name}" in format_info(d)
    assert "series:" not in format_info(info(files[1]))


def test_rotation_by_duration(tmp_path):
    p = tmp_path / "dur.mcap"
    make_run(p, n=3000, rotate_seconds=1.0, flush_interval=0.05)   # 3 s of receive time
    files = recording_files(p)
    assert 3 <= len(files) <= 4
    spans = [info(f)["duration_s"] for f in files]
    assert max(spans) <= 1.06


# -- replay selection (no bus) ---------------------------------------------------------------
def test_replay_keeps_timing_and_withholds_replaced_role(tmp_path):
    p = tmp_path / "run.mcap"
    make_run(p, n=300)
    got = []
    import time

    t0 = time.perf_counter()
    st = replay([p], lambda k, d: got.append((time.perf_counter() - t0, k, d)), speed=1.0,
                replace=["controller_proxy"])
    keys = {k for _, k, _ in got}
    assert K_CMD not in keys and T.HEALTH["controller_proxy"].key(V) not in keys
    assert K_STATE in keys and st.published == len(got)
    # 300 steps, 1 ms apart in receive time -> ~0.3 s of replay
    assert 0.25 <= got[-1][0] - got[0][0] <= 2.0
    fast = []
    replay([p], lambda k, d: fast.append(k), speed=0, only=["simulator/state"])
    assert set(fast) == {K_STATE} and len(fast) == 300


def test_replay_loop_starts_again_until_stopped(tmp_path):
    import threading

    p = tmp_path / "run.mcap"
    make_run(p, n=50)
    n_per_pass = sum(1 for m in Recording(p).messages() if m.topic.startswith("hil/"))
    stop = threading.Event()
    got = []

    def put(k, d):
        got.append(k)
        if len(got) >= 2.5 * n_per_pass:
            stop.set()

    st = replay([p], put, speed=0, loop=True, stop=stop)
    assert st.loops == 2 and len(got) == int(2.5 * n_per_pass) + (0 if (2.5 * n_per_pass).is_integer() else 1)


def test_replay_keys_are_the_keys_a_replay_puts_on(tmp_path):
    p = tmp_path / "run.mcap"
    make_run(p, n=200)
    every = []
    replay([p], lambda k, d: every.append(k), speed=0, replace=["controller_proxy"])
    assert replay_keys([p], replace=["controller_proxy"]) == sorted(set(every))
    assert replay_keys([p], only=["simulator/state"]) == [K_STATE]
    assert replay_keys([p], replace=["simulator", "controller_proxy"]) == []


def test_wait_matched_returns_at_once_when_matched_and_names_the_rest(tmp_path):
    import threading
    import time

    from services.runtime.node import Node
    from services.runtime.session import Mesh
    from tests.conftest import free_port

    m = Mesh.local(["a"], ports=[free_port()])
    with Node("a", zenoh=m.options("a"), announce=False) as node:
        node.session.declare_subscriber("hil/test/replay/heard", lambda s: None)
        pubs = {k: node.session.declare_publisher(k) for k in ("hil/test/replay/heard", "hil/test/replay/nobody")}
        stop = threading.Event()
        t0 = time.monotonic()
        assert wait_matched(pubs, 0.3, stop) == ["hil/test/replay/nobody"]
        assert time.monotonic() - t0 >= 0.3
        del pubs["hil/test/replay/nobody"]
        assert wait_matched(pubs, 30.0, stop) == []        # matched: no wait for the settle time
        assert time.monotonic() - t0 < 10.0


# -- Rerun export ---------------------------------------------------------------------------
def test_export_rrd_is_accepted_by_rerun(tmp_path):
    from services.recorder.export import export_rrd

    p = tmp_path / "run.mcap"
    make_run(p, n=1500)
    out = tmp_path / "run.rrd"
    r = export_rrd(p, out, all_fields=True)
    assert r["drawn"] >= 1500 and r["rejected"] == 0
    rerun = shutil.which("rerun") or str(Path(sys.executable).parent / "rerun")
    v = subprocess.run([rerun, "rrd", "verify", str(out)], capture_output=True, text=True, timeout=120)
    assert v.returncode == 0, v.stderr
    pr = subprocess.run([rerun, "rrd", "print", str(out)], capture_output=True, text=True, timeout=120)
    assert pr.returncode == 0
    text = pr.stdout + pr.stderr
    for path in ("/world/vehicle ", "/plots/heading/truth ", "/plots/depth/truth ", "/health/cpu/simulator ",
                 "/recording/simulator/state/x "):
        assert f" - {path}" in text, path


# -- report -----------------------------------------------------------------------------------
def test_report_pngs_exist_and_show_the_run(tmp_path):
    import matplotlib.image as mpimg

    from services.recorder.report import make_report

    p = tmp_path / "run.mcap"
    make_run(p, n=3000)
    s = make_report(p, tmp_path / "rep")
    assert set(s["figures"]) == {"trajectory", "heading_rudder", "depth_elevator", "speed_rpm", "cpu", "tet"}
    for name, f in s["figures"].items():
        img = mpimg.imread(f)
        assert img.shape[0] > 400 and img.shape[1] > 600, name
        # a figure with lines on it: a good share of pixels is neither white nor background
        ink = np.mean(np.any(img[:, :, :3] < 0.9, axis=2))
        assert ink > 0.02, name
    st_ = s["state"]
    assert st_["samples"] == 3000
    # 30 s at 0.1 rad/s: heading 0 .. ~172 deg (unwrapped, degrees), rudder -10 deg, 1200 rpm
    assert st_["heading_deg"][0] == pytest.approx(0.0, abs=1e-9)
    assert st_["heading_deg"][1] == pytest.approx(math.degrees(0.1 * 29.99), rel=1e-6)
    assert st_["rudder_deg"] == pytest.approx([-10.0, -10.0])
    assert st_["rpm"] == pytest.approx([1200.0, 1200.0])
    assert s["cpu_pct"]["simulator"]["mean"] == pytest.approx(30.0)
    assert s["cpu_pct"]["controller_proxy"]["mean"] == pytest.approx(5.0)
    assert json.loads((tmp_path / "rep" / "summary.json").read_text())["state"]["samples"] == 3000


def test_a_report_leaves_gaps_blank_and_says_what_it_could_not_draw(tmp_path):
    """Samples missing by seq were joined by a straight line (a made-up 20 s ramp of
    heading), an unfinished file and an older format were not mentioned, and a state
    topic lacking 'speed' ended the report with a KeyError."""
    from dashboards import report_plots as rp
    from services.recorder.report import load_series, make_report, report_notes

    p = tmp_path / "gap.mcap"
    make_run(p, n=3000, skip=set(range(1000, 2000)))
    notes: dict = {}
    series, _ = load_series(p, notes)
    assert notes["gaps"] == {"simulator/state": {"missing": 1000, "spans_t": [[pytest.approx(9.99), pytest.approx(20.0)]]}}
    assert notes["complete"] is True and notes["other_format"] == {}
    fig = rp.heading_rudder(series)
    x, y = fig.axes[0].lines[0].get_data()
    i = int(np.flatnonzero(np.isnan(y))[0])                  # the heading line breaks at the gap ...
    assert np.isnan(y).sum() == 1 and x[i - 1] == pytest.approx(9.99) and x[i + 1] == pytest.approx(20.0)
    xc, yc = fig.axes[1].lines[1].get_data()                  # ... the rudder command (no gap) does not
    assert not np.isnan(yc).any() and len(xc) == 3000
    rp.plt.close(fig)
    s = make_report(p, tmp_path / "rep")
    assert s["gaps"]["simulator/state"]["missing"] == 1000
    (line,) = report_notes(s)
    assert "simulator/state: 1000 samples missing by seq (t=9.99-20.00 s): left blank" in line, line

    # an older state format (no 'speed'), in an unfinished file
    old = tmp_path / "old.mcap"
    rec = McapRecorder(old, metadata=run_metadata(vehicle=V))
    for k in range(200):
        s_old = state_sample(k)
        del s_old["speed"], s_old["u_r"]
        rec.write(K_STATE, msgpack.packb(s_old), T0_NS + k * 1_000_000)
        rec.write(K_CMD, encode(T.ACTUATOR_CMD, cmd_sample(k)), T0_NS + k * 1_000_000 + 1000)
        if k % 50 == 0:              # health of before proc_cpu and tet_max_run: still drawn
            h = health_sample("simulator", k // 50, 0.3)
            del h["proc_cpu"], h["tet_max_run"]
            rec.write(T.HEALTH["simulator"].key(V), msgpack.packb(h), T0_NS + k * 1_000_000 + 2000)
    rec.flush()
    cut = tmp_path / "old_cut.mcap"
    cut.write_bytes(old.read_bytes())                         # before close: no footer
    rec.close()
    r = subprocess.run([sys.executable, "-m", "services.cli", "report", str(cut), "--out", str(tmp_path / "rep2")],
                       capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert r.returncode == 0, r.stderr
    assert "Traceback" not in r.stderr
    assert f"{cut} is unfinished" in r.stderr, r.stderr
    assert "simulator/state: its samples lack u_r, speed (a recording of another format): not drawn" in r.stderr
    summ = json.loads((tmp_path / "rep2" / "summary.json").read_text())
    assert summ["complete"] is False and "simulator/state" not in summ["topics"]
    assert summ["topics"]["controller_proxy/actuators"] == 200
    assert summ["topics"]["simulator/health"] == 4 and summ["cpu_pct"]["simulator"]["process_mean"] is None


def test_info_counts_missing_seq_on_a_topic_without_a_schema(tmp_path):
    """A topic outside the registry (no JSON schema in the file) read '0 missing by seq'
    though every sample carries our header."""
    p = tmp_path / "noschema.mcap"
    rec = McapRecorder(p, metadata=run_metadata(vehicle=V))
    key = "hil/pirajuba/lab/thing"
    for k in [*range(0, 50), *range(60, 100)]:
        rec.write(key, msgpack.packb({"t": k * 0.01, "seq": k, "v": 1.0}), T0_NS + k * 1_000_000)
    rec.write("hil/pirajuba/lab/raw", b"\x01\x02", T0_NS)        # not msgpack of ours: no seq to count
    rec.close()
    ch = {c["topic"]: c for c in info(p)["channels"]}
    assert ch[key]["schema"] == "" and ch[key]["gaps"] == 10 and ch[key]["gap_list"] == [(49, 10)]
    assert ch[key]["first_seq"] == 0 and ch[key]["last_seq"] == 99
    assert ch["hil/pirajuba/lab/raw"]["gaps"] == 0 and ch["hil/pirajuba/lab/raw"]["last_seq"] is None


def test_info_gives_rates_per_second_of_simulation_time_too(tmp_path):
    """A lockstep run is recorded faster than real time: its rate per wall second
    (here 1000 Hz) is not the topic's 100 Hz, which info now gives beside it."""
    from services.recorder.info import format_info

    p = tmp_path / "fast.mcap"
    make_run(p, n=2000)                       # 100 Hz of sim time, received 1 ms apart
    d = info(p)
    st_ = {c["topic"]: c for c in d["channels"]}[K_STATE]
    assert st_["rate_hz"] == pytest.approx(1000.0, rel=0.01)
    assert st_["sim_rate_hz"] == pytest.approx(100.0, rel=0.01)
    (line,) = [ln for ln in format_info(d).splitlines() if ln.strip().startswith(K_STATE)]
    assert line.split()[2:4] == ["1000.0", "100.0"], line


def test_a_report_of_health_with_no_process_cpu_value_stays_valid_json(tmp_path):
    """proc_cpu is optional: NaN means 'no value'; the report's mean skips it, not NaN in JSON."""
    from services.recorder.report import make_report

    p = tmp_path / "nan.mcap"
    rec = McapRecorder(p, metadata=run_metadata(vehicle=V))
    for j in range(5):
        h = health_sample("simulator", j, 0.3)
        h["proc_cpu"] = float("nan") if j % 2 else 0.4
        rec.write(T.HEALTH["simulator"].key(V), encode(T.HEALTH["simulator"], h), T0_NS + j * 10**9)
    rec.close()
    s = make_report(p, tmp_path / "rep")
    text = (tmp_path / "rep" / "summary.json").read_text()
    assert "NaN" not in text
    assert s["cpu_pct"]["simulator"]["process_mean"] == pytest.approx(40.0)


def test_a_report_leaves_out_the_hold_and_names_eq_10_after_the_clock(tmp_path):
    """Health published while holding after the run (idle) is not in the summary's means, and a
    lockstep recording's cpu.png is titled a share of the real-time budget, not CPU use."""
    from services.recorder.report import make_report

    p = tmp_path / "hold.mcap"
    rec = McapRecorder(p, metadata=run_metadata(vehicle=V, extra={"clock": "lockstep"}))
    for j in range(6):
        h = health_sample("simulator", j, 0.3 if j < 4 else 0.001)
        h["proc_cpu"] = 0.5 if j < 4 else 0.005
        if j >= 4:
            h["holding"] = True
        rec.write(T.HEALTH["simulator"].key(V), encode(T.HEALTH["simulator"], h), T0_NS + j * 10**9)
    rec.close()
    titles = []
    import matplotlib.figure
    real = matplotlib.figure.Figure.savefig

    def spy(fig, *a, **kw):
        titles.extend(ax.get_title() for ax in fig.axes)
        titles.append(fig._suptitle.get_text() if fig._suptitle is not None else "")
        return real(fig, *a, **kw)
    matplotlib.figure.Figure.savefig = spy
    try:
        s = make_report(p, tmp_path / "rep")
    finally:
        matplotlib.figure.Figure.savefig = real
    c = s["cpu_pct"]["simulator"]
    assert c["mean"] == pytest.approx(30.0) and c["process_mean"] == pytest.approx(50.0)
    assert c["samples"] == 4 and c["holding"] == 2
    assert any("real-time budget" in t for t in titles) and not any("CPU use" in t for t in titles)


def test_a_forged_sample_in_a_recording_is_not_drawn_nor_fatal(tmp_path):
    """The recorder keeps what the roles refuse: a state with an extra field first made the
    report draw one sample of 200; a health with proc_cpu 'abc' ended it with a ValueError."""
    from services.recorder.report import make_report, report_notes

    p = tmp_path / "forged.mcap"
    rec = McapRecorder(p, metadata=run_metadata(vehicle=V))
    rec.write(K_STATE, msgpack.packb({**state_sample(0), "extra": 1}), T0_NS)
    for k in range(1, 200):
        rec.write(K_STATE, encode(T.STATE, state_sample(k)), T0_NS + k * 1_000_000)
    h = health_sample("simulator", 0, 0.3)
    rec.write(T.HEALTH["simulator"].key(V), msgpack.packb({**h, "proc_cpu": "abc"}), T0_NS + 5)
    rec.write(T.HEALTH["simulator"].key(V), encode(T.HEALTH["simulator"], health_sample("simulator", 1, 0.3)),
              T0_NS + 10**9)
    rec.close()
    s = make_report(p, tmp_path / "rep")
    assert s["topics"]["simulator/state"] == 199 and s["topics"]["simulator/health"] == 1
    assert s["refused"] == {"simulator/state": 1, "simulator/health": 1}
    assert any("simulator/state: 1 samples its declaration refuses" in x for x in report_notes(s))


def test_a_report_keeps_samples_that_leave_out_different_optional_fields(tmp_path):
    """Two faults, an IMU bias (with field and value) and a rudder jam (neither): the second
    was 'refused' as a sample with other fields than the first, and not drawn."""
    from services.recorder.report import load_series, make_report

    p = tmp_path / "faults.mcap"
    rec = McapRecorder(p, metadata=run_metadata(vehicle=V))
    for k in range(20):
        rec.write(K_STATE, encode(T.STATE, state_sample(k)), T0_NS + k * 1_000_000)
    key = T.FAULT.key(V)
    rec.write(key, encode(T.FAULT, {"t": 0.005, "seq": 0, "target": "imu", "kind": "bias", "field": "gz",
                                    "value": 0.01}), T0_NS + 5_000_000)
    rec.write(key, encode(T.FAULT, {"t": 0.010, "seq": 0, "target": "rudder", "kind": "jam",
                                    "duration_s": 4.0}), T0_NS + 10_000_000)
    rec.close()
    s = make_report(p, tmp_path / "rep")
    assert s["topics"]["base/fault"] == 2 and "base/fault" not in s.get("refused", {}), s
    series, _ = load_series(p)
    f = series["base/fault"]
    assert list(f["target"]) == ["imu", "rudder"] and f["value"][0] == 0.01 and np.isnan(f["value"][1])
