"""``hil recording recover FILE``: make an unfinished recording valid.

A recorder that was killed (SIGKILL, power loss, full disk) leaves an MCAP
file with no summary and no footer, perhaps with a half-written last chunk.
Recovery scans it record by record (:mod:`services.recorder.scan`), keeps
every complete chunk and record - and the complete records at the start of a
truncated last chunk - and writes them into a new, indexed MCAP file with the
same schemas, channels, metadata and attachments.

What the file holds: after a SIGKILL of the recorder, everything but the
chunk in progress (at most ``--flush-interval`` of data, plus what Zenoh had
in flight: closed chunks were handed to the OS).  After a power loss, at most
``SYNC_INTERVAL_S`` (1 s) more is missing - the recorder fdatasyncs what it
flushed that often - unless a sync failed (the recorder said so; its
``--stats`` count ``sync_failures``); a file it had finished (rotation, stop)
was synced whole before it was closed.

Without ``--out`` the file is replaced in place (atomically) and the original
is kept next to it as ``FILE.unfinished``.
"""
from __future__ import annotations

import os
import sys
import time
from dataclasses import dataclass
from pathlib import Path

from mcap.writer import CompressionType, Writer

from .scan import NotMcap, ScanResult, scan
from .writer import LIBRARY


@dataclass
class RecoverReport:
    source: str
    out: str
    was_complete: bool
    messages: int
    chunks: int
    bad_chunks: int
    partial_chunk_messages: int
    dropped_bytes: int
    problems: list
    span_s: float = 0.0          # log time from the first kept message to the last
    end_ns: int | None = None    # log time of the last kept message (ns since the epoch)

    def text(self) -> str:
        end = ""
        if self.end_ns is not None:
            end = (f", {self.span_s:.1f} s of log time up to "
                   f"{time.strftime('%Y-%m-%dT%H:%M:%S', time.gmtime(self.end_ns / 1e9))}Z")
        if self.partial_chunk_messages:
            cut = (f"  the last chunk was cut short ({self.dropped_bytes} bytes in the file): "
                   f"{self.partial_chunk_messages} messages salvaged from it")
        elif self.dropped_bytes:
            cut = f"  dropped {self.dropped_bytes} bytes of a record cut short at the end"
        else:
            cut = "  nothing cut short at the end"
        lines = [f"{self.source}: " + ("already complete (rewritten)" if self.was_complete else "unfinished"),
                 f"  kept {self.messages} messages from {self.chunks} complete chunks"
                 + (f" + {self.partial_chunk_messages} from the truncated last chunk" if self.partial_chunk_messages else "")
                 + end,
                 cut + (f"; {self.bad_chunks} damaged chunks" if self.bad_chunks else ""),
                 f"  -> {self.out}"]
        if not self.was_complete:
            lines.insert(-1, "  (what the recorder had not yet written when it stopped was never in the file: "
                             "the recording ends at the time above)")
        lines += [f"  note: {p}" for p in self.problems]
        return "\n".join(lines)


def write_scan(res: ScanResult, out: str | Path, chunk_bytes: int = 1024 * 1024) -> int:
    """Write what a scan found as a finished MCAP file; returns the message count."""
    with open(out, "wb") as fh:
        w = Writer(fh, chunk_size=chunk_bytes, compression=CompressionType.ZSTD)
        h = res.header
        w.start(profile=h.profile if h else "", library=(h.library if h else LIBRARY) or LIBRARY)
        for m in res.metadata:
            w.add_metadata(m.name, dict(m.metadata))
        for a in res.attachments:
            w.add_attachment(create_time=a.create_time, log_time=a.log_time, name=a.name,
                             media_type=a.media_type, data=a.data)
        sid_map: dict[int, int] = {0: 0}
        for sid, s in res.schemas.items():
            sid_map[sid] = w.register_schema(name=s.name, encoding=s.encoding, data=s.data)
        cid_map: dict[int, int] = {}
        for cid, c in res.channels.items():
            cid_map[cid] = w.register_channel(topic=c.topic, message_encoding=c.message_encoding,
                                              schema_id=sid_map.get(c.schema_id, 0), metadata=dict(c.metadata))
        n = 0
        for m in res.messages:
            cid = cid_map.get(m.channel_id)
            if cid is None:
                res.problems.append(f"message on unknown channel {m.channel_id}: dropped")
                continue
            w.add_message(cid, m.log_time, m.data, m.publish_time, m.sequence)
            n += 1
        w.finish()
    return n


def recover(path: str | Path, out: str | Path | None = None) -> RecoverReport:
    """Recover ``path`` into ``out`` (default: in place, original kept as ``.unfinished``)."""
    src = Path(path)
    res = scan(src)
    # --out naming the input itself is the in-place recovery (the original kept), never
    # a write over the file being recovered
    in_place = out is None or (Path(out).exists() and os.path.samefile(out, src))
    final = src if in_place else Path(out)
    # written beside its destination, then renamed: a write that fails (a full disk, a
    # size limit) leaves the destination as it was, and no partial file behind
    tmp = final.with_name(final.name + ".recovering")
    try:
        n = write_scan(res, tmp)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    if in_place:
        # the original kept beside; never over an earlier one's (FILE.unfinished, .unfinished.2, ...)
        keep, i = src.with_name(src.name + ".unfinished"), 1
        while keep.exists():
            i += 1
            keep = src.with_name(f"{src.name}.unfinished.{i}")
        os.replace(src, keep)
    os.replace(tmp, final)
    times = [m.log_time for m in res.messages]
    return RecoverReport(str(src), str(final), res.complete, n, res.chunks, res.bad_chunks,
                         res.partial_chunk_messages, res.dropped_bytes, list(res.problems),
                         span_s=(max(times) - min(times)) / 1e9 if times else 0.0,
                         end_ns=max(times) if times else None)


def cmd_recover(args) -> int:
    for f in args.files:
        try:
            if not Path(f).is_file():
                print(f"hil recording recover: {f}: no such file", file=sys.stderr)
                return 2
            if args.out and len(args.files) > 1:
                print("hil recording recover: --out takes one input file", file=sys.stderr)
                return 2
            if args.out and Path(args.out).exists() and not os.path.samefile(args.out, f):
                print(f"hil recording recover: --out {args.out}: exists already; nothing written "
                      "(remove it, or name another file)", file=sys.stderr)
                return 2
            res = scan(f)
            if res.complete and not args.force:
                print(f"{f}: complete already (footer present); nothing to do (--force rewrites it)")
                continue
            rep = recover(f, args.out)
        except NotMcap as e:
            print(f"hil recording recover: {e}", file=sys.stderr)
            return 2
        except OSError as e:
            print(f"hil recording recover: {f}: {e}", file=sys.stderr)
            return 2
        print(rep.text())
    return 0
