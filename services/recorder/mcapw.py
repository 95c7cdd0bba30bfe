"""A lean MCAP writer for the recorder's hot path.

Same file format and the same call pattern as ``mcap.writer.Writer`` (chunked,
indexed, with summary, statistics and summary offsets), but a message is one
``struct.pack`` into the chunk buffer and the message indexes are packed as
arrays at the end of a chunk: about a fifth of the CPU per message of the
reference writer (0.6 vs 2.9 us per 300-byte message with zstd, measured here),
which matters at 20 000 samples per second.  Every record
other than Message / MessageIndex is serialised by the ``mcap`` package's own
record classes.  Files are read back by the ``mcap`` reader in the tests
(with CRC validation).

Layout written (https://mcap.dev/spec): magic, Header, Metadata /
Attachment records, Chunks (schemas and channels inside the chunk where they
first appear, then messages) each followed by its MessageIndex records;
then DataEnd, the summary (Schemas, Channels, Statistics, ChunkIndexes,
AttachmentIndexes, MetadataIndexes), SummaryOffsets, Footer, magic.
"""
from __future__ import annotations

import struct
import zlib
from array import array
from typing import IO

from mcap.data_stream import RecordBuilder
from mcap.opcode import Opcode
from mcap.records import (Attachment, AttachmentIndex, Channel, Chunk, ChunkIndex, DataEnd, Footer, Header,
                          Metadata, MetadataIndex, Schema, Statistics, SummaryOffset)

MAGIC = b"\x89MCAP0\r\n"
_MSG = struct.Struct("<BQHIQQ")          # opcode, record length, channel id, sequence, log time, publish time
_MI_HEAD = struct.Struct("<BQHI")        # opcode, record length, channel id, byte length of the entries
_LE = struct.pack("<H", 1) == b"\x01\x00"


def _compressor(name: str):
    if name == "zstd":
        import zstandard

        c = zstandard.ZstdCompressor(level=3)
        return c.compress
    if name == "lz4":
        import lz4.frame

        return lz4.frame.compress
    if name in ("", "none"):
        return None
    raise ValueError(f"compression {name!r}: expected zstd, lz4 or none")


class FastWriter:
    def __init__(self, stream: IO[bytes], chunk_size: int = 512 * 1024, compression: str = "zstd"):
        self._s = stream
        self._chunk_size = int(chunk_size)
        self._compress = _compressor(compression)
        self._compression = "" if self._compress is None else compression
        self._rb = RecordBuilder()
        self._schemas: dict[int, Schema] = {}
        self._channels: dict[int, Channel] = {}
        self._chunk_indexes: list[ChunkIndex] = []
        self._att_indexes: list[AttachmentIndex] = []
        self._md_indexes: list[MetadataIndex] = []
        self._msg_count = 0
        self._ch_counts: dict[int, int] = {}
        self._t_start: int | None = None
        self._t_end = 0
        self._pos = 0            # bytes written to the stream so far
        self._reset_chunk()

    # -- plumbing ------------------------------------------------------------------
    def _out(self, data) -> None:
        self._s.write(data)
        self._pos += len(data)

    def _records_out(self) -> None:
        data = self._rb.end()
        if data:
            self._out(data)

    def tell(self) -> int:
        return self._pos + len(self._buf)

    @property
    def written(self) -> int:
        """Bytes handed to the stream so far (the chunk in progress not included)."""
        return self._pos

    def _reset_chunk(self) -> None:
        self._buf = bytearray()
        self._idx: dict[int, array] = {}
        self._n = 0
        self._c_start = 0
        self._c_end = 0

    # -- API -------------------------------------------------------------------------
    def start(self, profile: str = "", library: str = "") -> None:
        self._out(MAGIC)
        Header(profile, library).write(self._rb)
        self._records_out()

    def register_schema(self, name: str, encoding: str, data: bytes) -> int:
        sid = len(self._schemas) + 1
        s = Schema(id=sid, name=name, encoding=encoding, data=data)
        self._schemas[sid] = s
        rb = RecordBuilder()
        s.write(rb)
        self._buf += rb.end()
        return sid

    def register_channel(self, topic: str, message_encoding: str, schema_id: int, metadata: dict | None = None) -> int:
        cid = len(self._channels) + 1
        c = Channel(id=cid, topic=topic, message_encoding=message_encoding, schema_id=schema_id,
                    metadata=dict(metadata or {}))
        self._channels[cid] = c
        self._ch_counts[cid] = 0
        rb = RecordBuilder()
        c.write(rb)
        self._buf += rb.end()
        return cid

    def add_message(self, channel_id: int, log_time: int, data: bytes, publish_time: int, sequence: int = 0) -> None:
        buf = self._buf
        off = len(buf)
        buf += _MSG.pack(5, 22 + len(data), channel_id, sequence, log_time, publish_time)
        buf += data
        ix = self._idx.get(channel_id)
        if ix is None:
            ix = self._idx[channel_id] = array("Q")
        ix.append(log_time)
        ix.append(off)
        if self._n == 0:
            self._c_start = self._c_end = log_time
        elif log_time < self._c_start:
            self._c_start = log_time
        if log_time > self._c_end:
            self._c_end = log_time
        self._n += 1
        if len(buf) > self._chunk_size:
            self._finalize_chunk()

    def add_metadata(self, name: str, data: dict) -> None:
        self._records_out()
        off = self._pos
        Metadata(name=name, metadata=dict(data)).write(self._rb)
        length = self._rb.count
        self._records_out()
        self._md_indexes.append(MetadataIndex(offset=off, length=length, name=name))

    def add_attachment(self, create_time: int, log_time: int, name: str, media_type: str, data: bytes) -> None:
        self._records_out()
        off = self._pos
        Attachment(create_time=create_time, log_time=log_time, name=name, media_type=media_type,
                   data=data).write(self._rb)
        length = self._rb.count
        self._records_out()
        self._att_indexes.append(AttachmentIndex(offset=off, length=length, create_time=create_time,
                                                 log_time=log_time, data_size=len(data), name=name,
                                                 media_type=media_type))

    def _finalize_chunk(self) -> None:
        if self._n == 0:
            return
        raw = bytes(self._buf)
        comp = self._compress(raw) if self._compress is not None else raw
        chunk = Chunk(compression=self._compression, data=comp, message_start_time=self._c_start,
                      message_end_time=self._c_end, uncompressed_crc=zlib.crc32(raw), uncompressed_size=len(raw))
        self._records_out()
        chunk_start = self._pos
        chunk.write(self._rb)
        chunk_len = self._rb.count
        self._records_out()
        mi_start = self._pos
        offsets = {}
        parts = []
        pos = mi_start
        for cid, ix in self._idx.items():
            if not _LE:
                ix.byteswap()
            body = ix.tobytes()
            head = _MI_HEAD.pack(Opcode.MESSAGE_INDEX, 2 + 4 + len(body), cid, len(body))
            offsets[cid] = pos
            parts.append(head)
            parts.append(body)
            pos += len(head) + len(body)
            self._ch_counts[cid] = self._ch_counts.get(cid, 0) + len(ix) // 2
        mi = b"".join(parts)
        self._out(mi)
        self._chunk_indexes.append(ChunkIndex(
            message_start_time=self._c_start, message_end_time=self._c_end, chunk_start_offset=chunk_start,
            chunk_length=chunk_len, message_index_offsets=offsets, message_index_length=len(mi),
            compression=self._compression, compressed_size=len(comp), uncompressed_size=len(raw)))
        self._msg_count += self._n
        if self._t_start is None or self._c_start < self._t_start:
            self._t_start = self._c_start
        self._t_end = max(self._t_end, self._c_end)
        # schemas and channels stay valid for the chunks that follow (readers keep them)
        self._reset_chunk()

    @property
    def chunk_start_time(self) -> int | None:
        """Earliest log time in the chunk in progress (None when it has no message)."""
        return self._c_start if self._n else None

    @property
    def chunk_count(self) -> int:
        return len(self._chunk_indexes)

    def flush(self) -> None:
        """Close the chunk in progress and hand everything to the OS."""
        self._finalize_chunk()
        self._records_out()
        self._s.flush()

    def finish(self) -> None:
        self._finalize_chunk()
        if self._buf:
            # schemas/channels registered after the last message: a chunk would need a message; write them plain
            self._out(bytes(self._buf))
            self._buf = bytearray()
        DataEnd(0).write(self._rb)
        self._records_out()
        summary_start = self._pos
        sb = RecordBuilder()
        offsets: list[SummaryOffset] = []

        def group(opcode, records):
            g0 = sb.count
            for r in records:
                r.write(sb)
            if sb.count > g0:
                offsets.append(SummaryOffset(group_opcode=opcode, group_start=summary_start + g0,
                                             group_length=sb.count - g0))

        group(Opcode.SCHEMA, self._schemas.values())
        group(Opcode.CHANNEL, self._channels.values())
        stats = Statistics(message_count=self._msg_count, schema_count=len(self._schemas),
                           channel_count=len(self._channels), attachment_count=len(self._att_indexes),
                           metadata_count=len(self._md_indexes), chunk_count=len(self._chunk_indexes),
                           message_start_time=self._t_start or 0, message_end_time=self._t_end,
                           channel_message_counts={k: v for k, v in self._ch_counts.items() if v})
        group(Opcode.STATISTICS, [stats])
        group(Opcode.CHUNK_INDEX, self._chunk_indexes)
        group(Opcode.ATTACHMENT_INDEX, self._att_indexes)
        group(Opcode.METADATA_INDEX, self._md_indexes)
        summary_offset_start = summary_start + sb.count
        for o in offsets:
            o.write(sb)
        summary = sb.end()
        crc = zlib.crc32(summary)
        crc = zlib.crc32(struct.pack("<BQQQ", Opcode.FOOTER, 8 + 8 + 4, summary_start, summary_offset_start), crc)
        self._out(summary)
        Footer(summary_start=summary_start, summary_offset_start=summary_offset_start, summary_crc=crc).write(self._rb)
        self._records_out()
        self._out(MAGIC)
        self._s.flush()
