"""The recorder's writer against malformed samples and a rotation whose folder
becomes unwritable (real MCAP files, read back with the mcap reader)."""
from __future__ import annotations

import errno
import os
import subprocess
from contextlib import contextmanager
from pathlib import Path

import msgpack
import pytest
from mcap.reader import make_reader

from protocols import topics as T
from protocols.schema import encode
from services.recorder.info import format_info, info
from services.recorder.reading import Recording, recording_files
from services.recorder.replay import replay
from services.recorder.report import load_series, report_notes
from services.recorder.writer import McapRecorder, run_metadata

V = "pirajuba"
K_STATE = T.STATE.key(V)
K_ACT = T.ACTUATOR_CMD.key(V)

T0 = 1_800_000_000_000_000_000


def _blank(topic, **kw) -> dict:
    s = {f.name: {"float": 0.0, "int": 0, "bool": False, "str": "x"}[f.kind] for f in topic.fields if not f.optional}
    s.update(kw)
    return s


def _state(k: int) -> bytes:
    return encode(T.STATE, _blank(T.STATE, t=k * 0.01, seq=k, k=k, qw=1.0))


def _act(k: int) -> bytes:
    return encode(T.ACTUATOR_CMD, _blank(T.ACTUATOR_CMD, t=k * 0.01, seq=k, k=k))


# the reviewer's garbage (/tmp/rev_data/tools/garbage.py), on declared keys
GARBAGE = [
    (K_ACT, b"\xff\x00garbage-bytes"),
    (K_ACT, msgpack.packb({"t": 1.0, "seq": 3, "delta_r": "x"})),          # readable t/seq, wrong fields
    (K_STATE, b"\x8f\xa1t\xcb@\x00\x00\x00\x00\x00\x00\x00\xa3seq\x05"),    # header ok, body truncated
    (K_STATE, msgpack.packb({"t": 2.0, "seq": 900_000, "x": 1.0})),         # seq far off, wrong fields
    (K_STATE, b""),
]


def test_malformed_samples_are_kept_marked_rejected_and_out_of_the_seq_accounting(tmp_path):
    p = tmp_path / "g.mcap"
    rec = McapRecorder(p, metadata=run_metadata(vehicle=V), flush_interval=0.05)
    ns = T0
    for k in range(3000):
        ns += 1_000_000
        rec.write(K_STATE, _state(k), ns)
        rec.write(K_ACT, _act(k), ns + 1)
        if k % 500 == 250:              # garbage in the middle of the run, 6 times
            for key, junk in GARBAGE:
                rec.write(key, junk, ns + 2)
    rec.close()
    snap = rec.snapshot()
    # before: the truncated state (seq 5) and the far seq made thousands of samples "missing by seq"
    assert snap["gaps"] == 0, snap
    assert snap["rejected"] == 6 * len(GARBAGE)
    assert snap["rejected_by_key"] == {K_ACT: 12, K_STATE: 18}
    assert snap["received"] == 6000 + 30 and snap["counts"][K_STATE] == 3018
    assert rec.last_t_ns == round(2999 * 0.01 * 1e9)        # a forged t does not move the sim time

    # every sample is in the file (never lose data): the rejected ones on a channel of their own
    with open(p, "rb") as fh:
        r = make_reader(fh)
        summ = r.get_summary()
        by_ch: dict[int, list] = {}
        for _, ch, m in r.iter_messages():
            by_ch.setdefault(ch.id, []).append(m)
    rej = {cid: c for cid, c in summ.channels.items() if c.metadata.get("rejected") == "true"}
    assert sorted(c.topic for c in rej.values()) == [K_ACT, K_STATE]
    assert all(c.schema_id == 0 for c in rej.values())
    got = {c.topic: [m.data for m in by_ch[cid]] for cid, c in rej.items()}
    assert got[K_STATE] == [j for k, j in GARBAGE if k == K_STATE] * 6
    assert got[K_ACT] == [j for k, j in GARBAGE if k == K_ACT] * 6
    valid_state = [m for cid, c in summ.channels.items() if c.topic == K_STATE and cid not in rej
                   for m in by_ch[cid]]
    assert [m.sequence for m in valid_state] == list(range(3000))

    # hil recording info: 0 gaps, 0 resets, the rejected counted per channel
    d = info(p)
    ch = {c["topic"]: c for c in d["channels"]}
    assert d["gaps"] == 0 and d["rejected"] == 30
    assert ch[K_STATE]["gaps"] == 0 and ch[K_STATE]["resets"] == 0 and ch[K_STATE]["rejected"] == 18
    assert ch[K_STATE]["count"] == 3000 and ch[K_STATE]["first_seq"] == 0 and ch[K_STATE]["last_seq"] == 2999
    assert ch[K_STATE]["t_range"] == [0.0, pytest.approx(29.99)]
    text = format_info(d)
    assert "30 rejected" in text and "do not validate against their topic's declaration" in text

    # hil report: nothing of them drawn, each counted and said
    notes: dict = {}
    series, _ = load_series(p, notes)
    assert len(series["simulator/state"]["t"]) == 3000
    assert notes["undecodable"] == {"simulator/state": 12, "controller_proxy/actuators": 6}
    assert notes["rejected"] == {"simulator/state": 18, "controller_proxy/actuators": 12}
    # hil replay: the rejected never go back on the bus
    put: list = []
    st = replay([p], lambda k, b: put.append((k, b)), speed=0)
    assert st.rejected == 30 and all(b not in {j for _, j in GARBAGE} for _, b in put)
    assert sum(1 for k, _ in put if k == K_STATE) == 3000


def test_report_counts_and_says_samples_that_do_not_decode(tmp_path):
    """An older recording (no rejected channel): garbage on a declared key was skipped silently."""
    p = tmp_path / "old.mcap"
    rec = McapRecorder(p, metadata=run_metadata(vehicle=V))
    for k in range(100):
        rec.write(K_STATE, _state(k), T0 + k * 1_000_000)
    rec.write(K_STATE, b"\xc1\xc1", T0 + 200_000_000)
    rec.write(K_STATE, msgpack.packb([1, 2]), T0 + 200_000_001)
    rec.close()
    from services.recorder.report import make_report
    s = make_report(p, tmp_path / "rep")
    assert s["undecodable"] == {"simulator/state": 2}
    assert any("simulator/state: 2 samples are not a msgpack map with a t" in n for n in report_notes(s))


@contextmanager
def unwritable(d: Path):
    """Make folder ``d`` refuse new files: chattr +i (root), else chmod 0555 (not root)."""
    if os.geteuid() == 0:
        r = subprocess.run(["chattr", "+i", str(d)], capture_output=True)
        if r.returncode != 0:
            pytest.skip(f"chattr +i: {r.stderr.decode().strip()}")
        try:
            yield
        finally:
            subprocess.run(["chattr", "-i", str(d)], check=True)
    else:
        d.chmod(0o555)
        try:
            yield
        finally:
            d.chmod(0o755)


def test_a_rotation_into_an_unwritable_folder_keeps_recording_into_the_current_file(tmp_path):
    """Before: the old file was finished, the next could not be opened, the batch went on into
    a closed file (ValueError: write to closed file in close), and the rest of the run was lost."""
    d = tmp_path / "D"
    d.mkdir()
    rec = McapRecorder(d / "run.mcap", flush_interval=0.01, rotate_bytes=60_000, compression="none")
    ns, k = T0, 0

    def run(n):
        nonlocal ns, k
        for _ in range(n):
            ns += 2_000_000
            rec.write_batch([(K_STATE, _state(k)), (K_ACT, _act(k))], ns)
            k += 1

    run(300)
    before = list(rec.snapshot()["files"])
    assert len(before) >= 2
    with unwritable(d):
        run(600)                                 # 1.2 s of receive time: several attempts, one error
        err = rec.rotate_error
        assert err is not None and err.errno in (errno.EPERM, errno.EACCES)
        assert err.filename == str(d / f"run.{len(before):03d}.mcap")
        assert rec.snapshot()["files"] == before  # no new file, the current one goes on
        assert rec.snapshot()["rotate_error"].startswith(str(d / f"run.{len(before):03d}.mcap") + ": ")
    run(3000)                                    # writable again: rotation resumes (retry after 5 s)
    rec.close()
    snap = rec.snapshot()
    assert rec.rotate_error is None and rec.rotate_failures >= 1 and rec.rotate_resumed == 1
    assert len(snap["files"]) > len(before) and snap["finished_files"] == snap["files"]
    # every file complete, every sample in them, in order
    seqs = []
    for f in recording_files(d / "run.mcap"):
        r = Recording(f)
        assert r.complete, f
        seqs += [m.sequence for m in r.messages() if m.topic == K_STATE]
    assert seqs == list(range(k)) and snap["received"] == 2 * k and snap["not_written"] == 0


def test_a_batch_cut_by_a_write_failure_counts_what_it_could_not_write(tmp_path):
    rec = McapRecorder(tmp_path / "f.mcap", flush_interval=0.01)
    rec.write_batch([(K_STATE, _state(0))], T0)

    def full(*a, **kw):
        raise OSError(errno.ENOSPC, "No space left on device", str(tmp_path / "f.mcap"))
    rec._w.flush = full
    batch = [(K_STATE, _state(k)) for k in range(1, 11)]
    with pytest.raises(OSError):
        rec.write_batch(batch, T0 + 100_000_000)
    snap = rec.snapshot()
    # before: the 9 samples after the failing one were neither written nor counted
    assert snap["received"] == 11 and snap["flushed"] == 1 and snap["not_written"] == 10
    rec.close()                  # (the mock fails only chunk flushes: the footer goes)
    rec.close()                  # a second close is quiet
    snap = rec.snapshot()
    assert snap["flushed"] == 2 and snap["not_written"] == 9 and snap["finished_files"] == [str(tmp_path / "f.mcap")]
    assert [m.sequence for m in Recording(tmp_path / "f.mcap").messages([K_STATE])] == [0, 1]


def test_a_health_sample_is_checked_for_its_shape():
    """A topic with optional fields (health) has no C path of its own: the recorder checks its
    shape in C (declared names only, the required ones present, a float t and an int seq)."""
    import msgpack

    from protocols.topics import REGISTRY
    from services.recorder.writer import _shape_ok
    from services.runtime.codec import Decoder
    from services.runtime.probe import blank

    h = REGISTRY.for_key("hil/pirajuba/simulator/health")
    assert Decoder(h).fast is None                       # (the case this is for)
    good = {**blank(h), "t": 1.5, "seq": 3}
    assert _shape_ok(h, msgpack.packb(good))
    assert not _shape_ok(h, msgpack.packb({**good, "foo": 1.0}))             # an unknown field
    req = next(f.name for f in h.fields[2:] if not f.optional)
    assert not _shape_ok(h, msgpack.packb({k: v for k, v in good.items() if k != req}))
    assert not _shape_ok(h, msgpack.packb({**good, "seq": "3"}))
    assert not _shape_ok(h, b"\x00garbage")
    opt = next(f.name for f in h.fields if f.optional)
    assert _shape_ok(h, msgpack.packb({k: v for k, v in good.items() if k != opt}))   # optional: may be left out
