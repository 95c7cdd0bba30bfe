"""The recorder's writer makes what it flushed durable: fdatasync at most once per
SYNC_INTERVAL_S of receive time, and always when a file is finished, before it is
closed; a sync that fails is counted and recording goes on.  Real files, read back
with the mcap reader; ``os.fdatasync`` is wrapped by a spy that calls the real one
(or, once, raises as a failing disk would)."""
from __future__ import annotations

import errno
import os
import stat
from pathlib import Path

import pytest
from mcap.reader import make_reader

from protocols import topics as T
from protocols.schema import encode
from services.recorder.reading import recording_files
from services.recorder.writer import SYNC_INTERVAL_S, McapRecorder, run_metadata
from tests.unit.test_recorder_rejects_and_rotation_faults import _blank

V = "pirajuba"
K_STATE = T.STATE.key(V)
K_ACT = T.ACTUATOR_CMD.key(V)
T0 = 1_800_000_000_000_000_000
MS = 1_000_000


def _state(k: int) -> bytes:
    return encode(T.STATE, _blank(T.STATE, t=k * 0.001, seq=k, k=k, qw=1.0))


def _act(k: int) -> bytes:
    return encode(T.ACTUATOR_CMD, _blank(T.ACTUATOR_CMD, t=k * 0.001, seq=k, k=k))


@pytest.fixture
def syncs(monkeypatch):
    """The fdatasyncs of the test: (inode, size of the file at the sync) each; the real
    fdatasync runs.  ``syncs.fail`` = n: the next n calls raise EIO instead."""
    real = os.fdatasync
    calls: list[tuple[int, int]] = []

    def spy(fd):
        st = os.fstat(fd)
        if spy.fail:
            spy.fail -= 1
            raise OSError(errno.EIO, os.strerror(errno.EIO))
        real(fd)
        calls.append((st.st_ino, st.st_size))
    spy.fail = 0
    spy.calls = calls
    monkeypatch.setattr(os, "fdatasync", spy)
    return spy


def _record(rec: McapRecorder, k0: int, n: int, ns0: int = T0) -> int:
    """n steps of 1 ms receive time from step k0 (state + command each); the last ns."""
    ns = ns0
    for k in range(k0, k0 + n):
        ns = ns0 + k * MS
        rec.write_batch([(K_STATE, _state(k)), (K_ACT, _act(k))], ns)
    return ns


def _read_back(p: Path) -> dict[str, list[int]]:
    out: dict[str, list[int]] = {}
    with open(p, "rb") as fh:
        for _, ch, m in make_reader(fh, validate_crcs=True).iter_messages(log_time_order=True):
            out.setdefault(ch.topic, []).append(m.sequence)
    return out


def test_flushed_data_is_synced_at_most_once_a_second_and_a_finished_file_before_it_is_closed(tmp_path, syncs):
    """Before: never a fdatasync (a power loss could cost the kernel's 30 s of dirty pages)."""
    p = tmp_path / "run.mcap"
    rec = McapRecorder(p, metadata=run_metadata(vehicle=V), flush_interval=0.002, compression="none")
    _record(rec, 0, 2500)                       # 2.5 s of receive time, a flush every 2 ms
    during = list(syncs.calls)
    snap = rec.snapshot()
    assert snap["chunks"] >= 1000               # flushed 500 times a second ...
    # ... synced once at the first flush, then once a second (0, 1, 2 s): not 500 times a second
    assert 2 <= len(during) <= 1 + 2.5 / SYNC_INTERVAL_S, during
    assert all(ino == os.stat(p).st_ino for ino, _ in during)
    assert snap["syncs"] == len(during) and snap["sync_failures"] == 0 and snap["sync_error"] is None
    rec.close()
    assert len(syncs.calls) == len(during) + 1                  # one at finish ...
    assert syncs.calls[-1] == (os.stat(p).st_ino, p.stat().st_size)   # ... of the whole file, footer included
    got = _read_back(p)
    assert got[K_STATE] == list(range(2500)) and got[K_ACT] == list(range(2500))


def test_what_an_idle_recorder_flushed_last_is_synced_by_tick(tmp_path, syncs):
    p = tmp_path / "idle.mcap"
    rec = McapRecorder(p, metadata=run_metadata(vehicle=V), flush_interval=0.01, compression="none")
    last = _record(rec, 0, 500)                 # 0.5 s: one sync (the first flush), the rest flushed only
    rec.tick(last + 20 * MS)                    # closes the last chunk: not due for a sync yet
    assert len(syncs.calls) == 1
    flushed = p.stat().st_size
    assert syncs.calls[0][1] < flushed
    rec.tick(T0 + int(SYNC_INTERVAL_S * 1e9) + 5 * MS)     # no sample since: tick syncs what was flushed
    assert syncs.calls[1:] == [(os.stat(p).st_ino, flushed)]
    rec.tick(T0 + int(3 * SYNC_INTERVAL_S * 1e9))          # nothing new: no sync
    assert len(syncs.calls) == 2
    rec.close()


def test_rotation_syncs_every_file_it_finishes_before_closing_it(tmp_path, syncs):
    p = tmp_path / "rot.mcap"
    rec = McapRecorder(p, metadata=run_metadata(vehicle=V), flush_interval=0.01, rotate_bytes=60_000,
                       compression="none")
    _record(rec, 0, 1500)
    rec.close()
    files = recording_files(p)
    assert len(files) >= 3 and [str(f) for f in files] == rec.finished_files
    synced = set(syncs.calls)
    for f in files:                             # each finished file synced whole: footer included
        assert (os.stat(f).st_ino, f.stat().st_size) in synced, f
    # the timed syncs stay within once a second (1.5 s of receive time) besides one per finished file
    assert len(syncs.calls) <= len(files) + 1 + 1.5 / SYNC_INTERVAL_S, syncs.calls
    total: dict[str, list[int]] = {}
    for f in files:
        for k, v in _read_back(f).items():
            total.setdefault(k, []).extend(v)
    assert total[K_STATE] == list(range(1500)) and total[K_ACT] == list(range(1500))


def test_a_failing_sync_is_counted_and_recording_goes_on_with_every_sample_readable(tmp_path, syncs):
    p = tmp_path / "eio.mcap"
    rec = McapRecorder(p, metadata=run_metadata(vehicle=V), flush_interval=0.002, compression="zstd")
    syncs.fail = 1                              # the first sync: EIO
    _record(rec, 0, 2500)
    snap = rec.snapshot()
    assert snap["sync_failures"] == 1 and snap["syncs"] >= 1 and len(syncs.calls) == snap["syncs"]
    assert snap["sync_error"] == f"{p}: Input/output error"
    assert rec.sync_error.errno == errno.EIO
    syncs.fail = 1                              # and the one at finish: the file is finished all the same
    rec.close()
    snap = rec.snapshot()
    assert snap["sync_failures"] == 2 and snap["sync_error"] == f"{p}: Input/output error"   # (the first kept)
    assert snap["finished_files"] == [str(p)] and snap["not_written"] == 0 and snap["received"] == 5000
    got = _read_back(p)
    assert got[K_STATE] == list(range(2500)) and got[K_ACT] == list(range(2500))


def test_a_file_that_cannot_be_synced_is_recorded_all_the_same(tmp_path):
    """A real EINVAL (no spy): fdatasync of a character device, as of a file system without it."""
    p = tmp_path / "null.mcap"
    try:
        os.mknod(p, 0o666 | stat.S_IFCHR, os.makedev(1, 3))     # a /dev/null of the test's own
    except PermissionError:
        pytest.skip("mknod needs CAP_MKNOD")
    rec = McapRecorder(p, metadata=run_metadata(vehicle=V), flush_interval=0.002)
    _record(rec, 0, 2500)
    rec.close()
    snap = rec.snapshot()
    # once at the first flush, once a second, once at finish: each failed, counted, nothing stopped
    assert 3 <= snap["sync_failures"] <= 4 and snap["syncs"] == 0, snap
    assert snap["sync_error"] == f"{p}: Invalid argument"
    assert snap["received"] == 5000 and snap["not_written"] == 0 and snap["finished_files"] == [str(p)]
