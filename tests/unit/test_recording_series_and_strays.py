"""What a reader of a recording gets when parts of it are odd: a rotated series past
999 files, a part of a series that is not there, one stray sample ahead of a topic's
valid ones. Before, the 1000th file on was left out without a word, and one stray
first sample hid a whole topic from `hil report`."""
from __future__ import annotations

from pathlib import Path

import msgpack

from protocols import topics as T
from protocols.schema import encode
from services.recorder.info import format_info, info
from services.recorder.reading import missing_parts, recording_files
from services.recorder.report import load_series, report_notes
from services.recorder.writer import McapRecorder, run_metadata
from tests.unit.test_recorder import T0_NS, V, make_run, state_sample


def test_a_series_past_999_files_is_read_in_the_order_written(tmp_path):
    names = ["run.mcap", "run.001.mcap", "run.002.mcap", "run.999.mcap", "run.1000.mcap", "run.1001.mcap",
             "run.10000.mcap", "other.001.mcap", "run.x01.mcap", "run.01.mcap"]
    for n in names:
        (tmp_path / n).write_bytes(b"")
    got = [f.name for f in recording_files(tmp_path / "run.mcap")]
    assert got == ["run.mcap", "run.001.mcap", "run.002.mcap", "run.999.mcap", "run.1000.mcap", "run.1001.mcap",
                   "run.10000.mcap"]
    # a folder: each series in its order, 1000 after 999 (not between 100 and 101)
    in_dir = [f.name for f in recording_files(tmp_path)]
    assert in_dir.index("run.999.mcap") < in_dir.index("run.1000.mcap") < in_dir.index("run.10000.mcap")


def test_missing_parts_are_the_holes_in_the_numbers(tmp_path):
    files = [tmp_path / n for n in ("run.mcap", "run.001.mcap", "run.003.mcap", "run.006.mcap")]
    assert [f.name for f in missing_parts(files)] == ["run.002.mcap", "run.004.mcap", "run.005.mcap"]
    assert missing_parts(files[:2]) == [] and missing_parts([]) == []


def test_a_part_gone_from_a_rotated_series_is_said_by_info_and_report(tmp_path):
    p = tmp_path / "rot.mcap"
    make_run(p, n=3000, rotate_bytes=40_000, flush_interval=0.05)
    files = recording_files(p)
    assert len(files) >= 4
    gone = files[2]
    gone.unlink()
    d = info(p)
    assert d["missing_parts"] == [str(gone)]
    assert f"missing:   1 part(s) of the series are not there ({gone.name})" in format_info(d)
    notes: dict = {}
    series, _ = load_series(p, notes)
    assert notes["missing_files"] == [str(gone)]
    assert f"{gone} is missing from the rotated series: its samples are not in the figures" in report_notes(notes)
    assert 0 < len(series["simulator/state"]["t"]) < 3000


def test_one_stray_sample_does_not_hide_the_topic_from_the_report(tmp_path):
    p = tmp_path / "stray.mcap"
    rec = McapRecorder(p, metadata=run_metadata(vehicle=V, scenario="synthetic"), flush_interval=0.05)
    rec.write(T.STATE.key(V), msgpack.packb({"t": 0.0, "seq": 0, "x": 1.0}), T0_NS)   # forged: no k, y, z ...
    for k in range(500):
        rec.write(T.STATE.key(V), encode(T.STATE, state_sample(k)), T0_NS + (k + 1) * 1_000_000)
    rec.close()
    from services.recorder.report import make_report

    s = make_report(p, tmp_path / "rep")
    assert s["topics"]["simulator/state"] == 500                   # every valid sample drawn
    assert s["state"]["samples"] == 500
    assert s["other_format_samples"] == {"simulator/state": 1} and s["rejected_by_recorder"] == {"simulator/state": 1}
    (line,) = [n for n in report_notes(s) if n.startswith("simulator/state: 1 of its samples lack k")]
    assert line.endswith("(another format, or forged): not drawn; its other 500 are"), line


def test_samples_of_another_format_are_counted_and_the_rest_drawn(tmp_path):
    """A recording made without the recorder's checks (an older one, another tool's): the
    samples lacking declared fields are counted as another format, the others drawn."""
    from mcap.writer import Writer

    p = tmp_path / "old.mcap"
    with open(p, "wb") as fh:
        w = Writer(fh)
        w.start()
        sid = w.register_schema(name="x", encoding="jsonschema", data=b"{}")
        cid = w.register_channel(topic=T.STATE.key(V), message_encoding="msgpack", schema_id=sid)
        for k in range(3):
            w.add_message(cid, log_time=T0_NS + k, publish_time=T0_NS + k,
                          data=msgpack.packb({"t": k * 0.01, "seq": k, "x": 1.0}))
        for k in range(3, 103):
            w.add_message(cid, log_time=T0_NS + k * 1000, publish_time=T0_NS + k * 1000,
                          data=encode(T.STATE, state_sample(k)))
        w.finish()
    notes: dict = {}
    series, _ = load_series(p, notes)
    assert len(series["simulator/state"]["t"]) == 100
    assert "k" in notes["other_format"]["simulator/state"] and notes["other_format_samples"] == {"simulator/state": 3}


def test_export_says_an_unfinished_file_and_a_missing_part(tmp_path):
    from services.recorder.export import export_rrd

    p = tmp_path / "rot.mcap"
    make_run(p, n=1500, rotate_bytes=40_000, flush_interval=0.05)
    files = recording_files(p)
    files[1].unlink()
    last = files[-1]
    last.write_bytes(last.read_bytes()[:-200])            # its footer gone: as a killed recorder leaves it
    r = export_rrd(p, tmp_path / "out.rrd")
    assert r["missing_parts"] == [str(files[1])]
    assert r["unfinished"] == [str(last)]
    assert Path(r["out"]).stat().st_size > 0


def _damage_first_chunk(src: Path, dst: Path) -> None:
    """A copy of an unfinished file with one byte of its first chunk's records flipped
    (bit rot, a bad sector): the chunk that holds the channel records too."""
    import struct

    data = bytearray(src.read_bytes())
    pos = 8
    while pos + 9 <= len(data):
        op, ln = struct.unpack_from("<BQ", data, pos)
        if op == 0x06:                                   # a Chunk record
            data[pos + 9 + 60] ^= 0xFF
            break
        pos += 9 + ln
    else:
        raise AssertionError("no chunk")
    dst.write_bytes(bytes(data))


def test_what_a_damaged_chunk_cost_is_said_by_every_reader(tmp_path):
    """Before, only `hil recording recover` named a chunk the scan dropped: info, report and
    export left it (and the messages of the channels it defined) out without a word."""
    from services.recorder.export import export_rrd
    from services.recorder.reading import Recording
    from services.recorder.report import make_report

    whole = tmp_path / "whole.mcap"
    rec = McapRecorder(whole, metadata=run_metadata(vehicle=V), flush_interval=0.05, compression="none")
    for k in range(300):
        rec.write(T.STATE.key(V), encode(T.STATE, state_sample(k)), T0_NS + k * 1_000_000)
    rec.flush()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(whole.read_bytes())                   # before close: no footer, as after a SIGKILL
    rec.close()
    bad = tmp_path / "bad.mcap"
    _damage_first_chunk(cut, bad)
    assert Recording(cut).problems == []                  # unfinished but whole: nothing left out
    probs = Recording(bad).problems
    assert any("dropped" in w for w in probs) and any("definition was lost" in w for w in probs), probs
    assert any(line.startswith("damaged:   chunk at offset") for line in format_info(info(bad)).splitlines())
    s = make_report(bad, tmp_path / "rep")
    assert s["problems"] and all(w.startswith(f"{bad}: ") for w in s["problems"])
    assert any("(the figures show the rest)" in n for n in report_notes(s))
    assert export_rrd(bad, tmp_path / "bad.rrd")["problems"] == s["problems"]


def test_replay_can_keep_the_recorded_hil_fault_commands_off_the_bus(tmp_path):
    """hil fault's commands are on tools/fault, which no role answers for: --replace tools
    withholds them (as --replace base does the operator's); --wait-for tools is refused."""
    import subprocess
    import sys

    from services.recorder.replay import replay_keys
    from services.runtime.probe import blank

    p = tmp_path / "faults.mcap"
    rec = McapRecorder(p, metadata=run_metadata(vehicle=V), flush_interval=0.05)
    for i, topic in enumerate((T.FAULT, T.TOOL_FAULT)):
        rec.write(topic.key(V), encode(topic, {**blank(topic), "t": 0.0, "seq": 0}), T0_NS + i)
    rec.write(T.STATE.key(V), encode(T.STATE, state_sample(0)), T0_NS + 5)
    rec.close()
    keys = replay_keys([p], vehicle=V)
    assert T.TOOL_FAULT.key(V) in keys and T.FAULT.key(V) in keys
    assert replay_keys([p], replace=["tools"], vehicle=V) == sorted([T.FAULT.key(V), T.STATE.key(V)])
    base = [sys.executable, "-m", "services.cli", "replay", str(p), "--connect", "tcp/127.0.0.1:9"]
    r = subprocess.run(base + ["--wait-for", "tools"], capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "--wait-for 'tools': unknown role" in r.stderr, r.stderr
    r = subprocess.run(base + ["--replace", "tool"], capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "expected one of" in r.stderr and "tools" in r.stderr, r.stderr
