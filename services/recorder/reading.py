"""Reading recordings back: finished files through the mcap reader (indexed,
streaming), unfinished ones through the tolerant scan (in memory)."""
from __future__ import annotations

import glob
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Iterable, Iterator

import msgpack
from mcap.reader import make_reader

from .scan import MAGIC, NotMcap, scan

REJECTED_META = "rejected"      # (services.recorder.writer.REJECTED_META)


@dataclass(frozen=True)
class Msg:
    topic: str          # the channel's topic = the Zenoh key (or /tf, /vehicle/pose)
    encoding: str       # msgpack | json
    schema: str         # schema name ("" without schema)
    log_time: int       # receive wall time, ns
    publish_time: int   # simulation time t, ns
    sequence: int       # seq (mod 2^32)
    data: bytes
    rejected: bool = False  # on a channel of samples the recorder found not to validate (metadata rejected=true)

    def decode(self) -> dict:
        if self.encoding == "msgpack":
            return msgpack.unpackb(self.data, raw=False)
        if self.encoding == "json":
            import json

            return json.loads(self.data)
        raise ValueError(f"{self.topic}: unknown message encoding {self.encoding!r}")


class Recording:
    """One MCAP file of a run."""

    def __init__(self, path: str | Path):
        self.path = Path(path)
        if not self.path.is_file():
            raise FileNotFoundError(f"{self.path}: no such file")
        with open(self.path, "rb") as fh:
            head = fh.read(8)
            if head != MAGIC:
                raise NotMcap(f"{self.path}: not an MCAP file (starts with {head!r})")
            tail = b""
            if self.path.stat().st_size >= 16:
                fh.seek(-8, 2)
                tail = fh.read(8)
        self.complete = tail == MAGIC
        self._scan = None
        self._summary = None
        if self.complete:
            try:
                with open(self.path, "rb") as fh:
                    self._summary = make_reader(fh).get_summary()
            except Exception:
                self.complete = False
        if not self.complete:
            self._scan = scan(self.path)

    @property
    def problems(self) -> list[str]:
        """What reading an unfinished file left out, each in a line (empty for a finished
        file): chunks the scan dropped (CRC or decoding errors), a truncated tail, and
        messages of a channel whose record was lost (they cannot be told apart)."""
        if self._scan is None:
            return []
        r = self._scan
        out = list(r.problems)
        orphans = sum(1 for m in r.messages if m.channel_id not in r.channels)
        if orphans:
            out.append(f"{orphans} messages of channels whose definition was lost: left out")
        return out

    # -- contents --------------------------------------------------------------
    def metadata(self) -> dict[str, dict[str, str]]:
        if self._scan is not None:
            return {m.name: dict(m.metadata) for m in self._scan.metadata}
        with open(self.path, "rb") as fh:
            return {m.name: dict(m.metadata) for m in make_reader(fh).iter_metadata()}

    def attachments(self) -> list[tuple[str, str, bytes]]:
        if self._scan is not None:
            return [(a.name, a.media_type, a.data) for a in self._scan.attachments]
        with open(self.path, "rb") as fh:
            return [(a.name, a.media_type, a.data) for a in make_reader(fh).iter_attachments()]

    def channels(self) -> dict[int, tuple[str, str, str]]:
        """channel id -> (topic, message encoding, schema name)."""
        if self._scan is not None:
            sch, chs = self._scan.schemas, self._scan.channels
        else:
            sch, chs = self._summary.schemas, self._summary.channels
        return {cid: (c.topic, c.message_encoding, sch[c.schema_id].name if c.schema_id in sch else "")
                for cid, c in chs.items()}

    def rejected_channels(self) -> set[int]:
        """Ids of the channels of rejected samples (channel metadata ``rejected`` = ``"true"``):
        samples of a declared topic that did not validate, kept as received."""
        chs = self._scan.channels if self._scan is not None else self._summary.channels
        return {cid for cid, c in chs.items() if (c.metadata or {}).get(REJECTED_META) == "true"}

    def messages(self, topics: Iterable[str] | None = None) -> Iterator[Msg]:
        """Every message, in log-time order (ties: file order)."""
        want = None if topics is None else set(topics)
        chans = self.channels()
        rej = self.rejected_channels()
        if self._scan is not None:
            ms = sorted(self._scan.messages, key=lambda m: m.log_time)
            for m in ms:
                c = chans.get(m.channel_id)
                if c is None or (want is not None and c[0] not in want):
                    continue
                yield Msg(c[0], c[1], c[2], m.log_time, m.publish_time, m.sequence, m.data, m.channel_id in rej)
            return
        with open(self.path, "rb") as fh:
            r = make_reader(fh)
            for schema, ch, m in r.iter_messages(topics=list(want) if want is not None else None,
                                                 log_time_order=True):
                yield Msg(ch.topic, ch.message_encoding, schema.name if schema else "",
                          m.log_time, m.publish_time, m.sequence, m.data, ch.id in rej)


_PART = re.compile(r"^(.*)\.(\d{3,})\.mcap$")     # STEM.001.mcap ... STEM.999.mcap, STEM.1000.mcap ...


def _part(p: Path) -> tuple[str, int]:
    """(stem, index) of a file of a rotated series: run.mcap is ("run", 0), run.012.mcap ("run", 12)."""
    m = _PART.match(p.name)
    if m:
        return m.group(1), int(m.group(2))
    return (p.name[:-5] if p.name.endswith(".mcap") else p.name), 0


def recording_files(path: str | Path) -> list[Path]:
    """A file, or the rotated series ``STEM.mcap, STEM.001.mcap, ..., STEM.1000.mcap, ...``
    of it in the order written (by number: 1000 after 999), or every ``*.mcap`` of a
    directory (each series in its order)."""
    p = Path(path)
    if p.is_dir():
        return sorted(p.glob("*.mcap"), key=lambda f: (*_part(f), f.name))
    stem = p.name[:-5] if p.name.endswith(".mcap") else p.name
    more = [f for f in p.parent.glob(f"{glob.escape(stem)}.*.mcap") if _PART.match(f.name)
            and _part(f)[0] == stem]
    return [p, *sorted(more, key=lambda f: _part(f)[1])]


def missing_parts(files: list[Path]) -> list[Path]:
    """The files of a rotated series that are not there (run.004.mcap between run.003
    and run.005): their samples are not in what is read.  ``files`` as recording_files
    gives them for one file; a part missing after the last one cannot be known."""
    out: list[Path] = []
    if not files:
        return out
    stem, _ = _part(files[0])
    have = sorted({_part(f)[1] for f in files if _part(f)[0] == stem})
    if not have:
        return out
    for i in range(1, have[-1]):
        if i not in have:
            out.append(files[0].with_name(f"{stem}.{i:03d}.mcap"))
    return out
