"""A record-level MCAP parser that validates everything and salvages damaged files.

Why not the mcap library's readers (measured on mcap 1.6.0, docs/log-format.md §8):
``make_reader(...).iter_messages()`` yields nothing from a truncated file, CRCs are not
checked by default (a corrupted chunk silently delivers garbled values), and its
exceptions share no base class. This parser:

- scans the file's top-level records linearly (an ``mmap``; pages already parsed are
  released so memory stays bounded), using a valid summary section only as an index
  (which chunks hold which channels, for topic and time-window reads);
- decompresses each chunk (none, lz4, zstd), checks its length and CRC32 and delivers
  its messages only if both hold; a chunk that fails is reported with its log-time range
  and channels (from the MessageIndex records after it or the summary's ChunkIndex);
- after a record it cannot parse, resynchronises on the next position where a record
  parses strictly (a chunk: structure and CRC) and reports the skipped byte range;
- treats a record running past the end of the file as truncation (unless a strict
  record follows it: then its length is smashed): of a cut chunk it delivers the inner
  records complete before the cut (unverified) and never reads them as top-level ones;
- never raises anything but :class:`~aptlab.errors.LogFormatError`, and that only for
  a file that is not MCAP at all.

The output is a stream of *groups* (the messages of one channel in one chunk, as
log times and payload buffers) handed to a callback, plus a :class:`ScanResult`.
"""

from __future__ import annotations

import mmap
import os
import re
import struct
import threading
import zlib
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from aptlab.errors import LogFormatError

try:  # ISA-L's CRC32 (same polynomial as zlib's) runs at memory speed
    from isal.isal_zlib import crc32 as _crc32
except ImportError:  # pragma: no cover - isal is a dependency; zlib gives the same value
    _crc32 = zlib.crc32

MAGIC = b"\x89MCAP0\r\n"

HEADER, FOOTER, SCHEMA, CHANNEL, MESSAGE, CHUNK, MESSAGE_INDEX, CHUNK_INDEX = range(1, 9)
ATTACHMENT, ATTACHMENT_INDEX, STATISTICS, METADATA, METADATA_INDEX, SUMMARY_OFFSET, DATA_END = range(9, 16)
KNOWN_OPCODES = frozenset(range(1, 16))
OPCODE_NAMES = {1: "Header", 2: "Footer", 3: "Schema", 4: "Channel", 5: "Message", 6: "Chunk",
                7: "MessageIndex", 8: "ChunkIndex", 9: "Attachment", 10: "AttachmentIndex",
                11: "Statistics", 12: "Metadata", 13: "MetadataIndex", 14: "SummaryOffset",
                15: "DataEnd"}

MAX_CHUNK_BYTES = 1 << 32
"""Largest uncompressed chunk accepted [bytes] (4 GiB, the mcap library's record limit)."""

THREADS = int(os.environ.get("APTLAB_INFLATE_THREADS", "0") or 0)
"""Worker threads inflating chunks ahead of the parser (0, the default: none). On a
quiet multi-core machine 1-2 threads overlap decompression with parsing; on two cores
shared with other work they only add contention (``benchmarks/ingest.py``)."""

PREFETCH_CHUNKS = 3
"""Chunks decompressed ahead of the one being parsed."""

_TOPLEVEL_BATCH = 20_000
"""Messages outside chunks are delivered in groups of at most this many."""

_HDR = struct.Struct("<BQ")
_MSG = struct.Struct("<HIQQ")
_CHUNK_HEAD = struct.Struct("<QQQI")
_U16 = struct.Struct("<H")
_U32 = struct.Struct("<I")
_U64 = struct.Struct("<Q")


class _Bad(Exception):
    """A record that does not parse (internal)."""


@dataclass
class Schema:
    id: int
    name: str
    encoding: str
    data: bytes


@dataclass
class Channel:
    id: int
    schema_id: int
    topic: str
    message_encoding: str
    metadata: dict[str, str]


@dataclass
class ChunkInfo:
    """What the summary's ChunkIndex says about one chunk."""

    start_ns: int
    end_ns: int
    offset: int
    length: int
    channels: frozenset[int]


@dataclass
class Damage:
    """A byte range whose messages were not delivered.

    ``channel_times`` maps channel id -> (first, last) log time [ns] of the lost
    messages when known (MessageIndex records); otherwise ``channels`` (ids) or None
    (unknown: all channels), with ``start_ns``/``end_ns`` the best bounds known.
    """

    byte_start: int
    byte_end: int
    reason: str
    start_ns: int | None = None
    end_ns: int | None = None
    channels: frozenset[int] | None = None
    channel_times: dict[int, tuple[int, int]] = field(default_factory=dict)
    group_seq: int = -1
    """Groups delivered before the damage (orders it among the delivered data)."""
    whole: bool = False
    """The damage concerns every sample of ``channels`` (delivered but unverifiable)."""


@dataclass
class ScanResult:
    size: int = 0
    profile: str = ""
    library: str = ""
    schemas: dict[int, Schema] = field(default_factory=dict)
    channels: dict[int, Channel] = field(default_factory=dict)
    metadata: list[tuple[str, dict[str, str]]] = field(default_factory=list)
    attachments: list[tuple[str, str, int, bytes]] = field(default_factory=list)
    damage: list[Damage] = field(default_factory=list)
    events: list[str] = field(default_factory=list)
    chunks_total: int = 0
    chunks_ok: int = 0
    chunks_skipped: int = 0
    chunks_unverified: int = 0
    messages: int = 0
    unverified_messages: int = 0
    summary_used: bool = False
    truncated: bool = False
    footer_seen: bool = False
    last_log_ns: int | None = None
    max_log_ns: int | None = None
    groups: int = 0
    """Groups handed to the callback so far."""
    toplevel_messages: int = 0
    toplevel_channels: set[int] = field(default_factory=set)
    channel_counts: dict[int, int] = field(default_factory=dict)
    """Messages per channel from the summary's Statistics record (if valid)."""


GroupCallback = Callable[..., None]
"""``(channel, log_times_ns, payloads, verified)`` for the messages of one channel, and
their ``publish_times_ns`` after them when the scanner is made ``with_publish``."""

ChunkFilter = Callable[[ChunkInfo], bool]


def _str(buf, pos: int, end: int) -> tuple[str, int]:
    if pos + 4 > end:
        raise _Bad("string length past record end")
    (n,) = _U32.unpack_from(buf, pos)
    pos += 4
    if pos + n > end:
        raise _Bad("string past record end")
    try:
        return bytes(buf[pos:pos + n]).decode("utf-8"), pos + n
    except UnicodeDecodeError:
        raise _Bad("string is not UTF-8") from None


def _bytes32(buf, pos: int, end: int) -> tuple[bytes, int]:
    if pos + 4 > end:
        raise _Bad("bytes length past record end")
    (n,) = _U32.unpack_from(buf, pos)
    pos += 4
    if pos + n > end:
        raise _Bad("bytes past record end")
    return bytes(buf[pos:pos + n]), pos + n


def _str_map(buf, pos: int, end: int) -> tuple[dict[str, str], int]:
    if pos + 4 > end:
        raise _Bad("map length past record end")
    (n,) = _U32.unpack_from(buf, pos)
    pos += 4
    stop = pos + n
    if stop > end:
        raise _Bad("map past record end")
    out = {}
    while pos < stop:
        k, pos = _str(buf, pos, stop)
        v, pos = _str(buf, pos, stop)
        out[k] = v
    if pos != stop:
        raise _Bad("map length does not match its entries")
    return out, stop


def parse_schema(buf, pos: int, end: int) -> Schema:
    if pos + 2 > end:
        raise _Bad("short schema")
    (sid,) = _U16.unpack_from(buf, pos)
    name, p = _str(buf, pos + 2, end)
    enc, p = _str(buf, p, end)
    data, p = _bytes32(buf, p, end)
    return Schema(sid, name, enc, data)


def parse_channel(buf, pos: int, end: int) -> Channel:
    if pos + 4 > end:
        raise _Bad("short channel")
    cid, sid = struct.unpack_from("<HH", buf, pos)
    topic, p = _str(buf, pos + 4, end)
    enc, p = _str(buf, p, end)
    md, p = _str_map(buf, p, end)
    return Channel(cid, sid, topic, enc, md)


def _crc_range(mm, start: int, stop: int) -> int:
    """CRC32 of ``mm[start:stop]`` without copying it."""
    with memoryview(mm) as whole, whole[start:stop] as part:
        return _crc32(part)


_ZSTD = threading.local()


def _zstd():
    """One zstd decompression context per thread (creating one per chunk costs time)."""
    d = getattr(_ZSTD, "d", None)
    if d is None:
        import zstandard

        d = _ZSTD.d = zstandard.ZstdDecompressor()
    return d


def _inflate(compression: str, data: bytes, size: int, crc: int) -> tuple[bytes, int]:
    """Decompress a chunk's records and compute their CRC32 (runs in a worker thread)."""
    out = _decompress(compression, data, size)
    return out, (_crc32(out) if crc else 0)


def _decompress(compression: str, data, size: int) -> bytes:
    if compression == "":
        return bytes(data)
    if compression == "zstd":
        out = _zstd().decompress(data, max_output_size=size)
    elif compression == "lz4":
        import lz4.frame

        out = lz4.frame.decompress(data)
    else:
        raise _Bad(f"unsupported chunk compression {compression!r}")
    return out


_PREFIX_STEP = 1 << 16
"""Compressed bytes fed at a time when inflating a cut chunk [bytes]."""


def _decompress_prefix(compression: str, data, size: int) -> bytes:
    """What the stream decompressor yields from the first bytes of a cut chunk, at most
    ``size`` bytes (its header's ``uncompressed_size``)."""
    if compression == "":
        return bytes(data[:size])
    if compression == "lz4":
        import lz4.frame

        return lz4.frame.LZ4FrameDecompressor().decompress(bytes(data), max_length=size)
    if compression != "zstd":
        raise _Bad(f"unsupported chunk compression {compression!r}")
    import zstandard

    d = zstandard.ZstdDecompressor().decompressobj()  # not the shared context: left mid-frame
    out = bytearray()
    for i in range(0, len(data), _PREFIX_STEP):
        out += d.decompress(bytes(data[i:i + _PREFIX_STEP]))
        if len(out) >= size:
            break
    return bytes(out[:size])


class McapScanner:
    """Scan one MCAP file; see the module docstring.

    Parameters
    ----------
    path : str
        The file.
    on_group : GroupCallback
        Receives the messages of each channel of each verified chunk (and batches of
        messages outside chunks).
    want_chunk : ChunkFilter, optional
        Given the summary's ChunkIndex entry of a chunk, False skips it (only called
        when the summary is valid).
    on_channel : callable, optional
        Called with each new Channel as soon as it is known.
    """

    def __init__(self, path: str, on_group: GroupCallback,
                 want_chunk: Callable[[ChunkInfo, "ScanResult"], bool] | None = None,
                 on_summary: Callable[["ScanResult", list[ChunkInfo]], None] | None = None,
                 on_damage: Callable[[], None] | None = None, with_publish: bool = False) -> None:
        self.path = str(path)
        self.with_publish = with_publish
        self.on_group = on_group
        self.want_chunk = want_chunk
        self.on_summary = on_summary
        self.on_damage = on_damage
        self.res = ScanResult()
        self.chunk_index: dict[int, ChunkInfo] = {}
        self._from_summary: set[tuple[str, int]] = set()

    # -- entry point ----------------------------------------------------------------

    def scan(self) -> ScanResult:
        with open(self.path, "rb") as f:
            size = os.fstat(f.fileno()).st_size
            self.res.size = size
            if size == 0:
                raise LogFormatError(f"{self.path}: empty file (0 bytes), not an MCAP log")
            head = f.read(8)
            if head != MAGIC:
                raise LogFormatError(f"{self.path}: not an MCAP file (starts with {head[:8]!r}, "
                                     f"expected the MCAP magic {MAGIC!r})")
            mm = mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ)
            try:
                self.mm = mm
                self.size = size
                self._released = 0
                self.data_end_seen = False
                self._pending = {}
                self._done = set()
                self._pool = (ThreadPoolExecutor(max_workers=THREADS, thread_name_prefix="mcap-inflate")
                              if THREADS > 0 and size > (4 << 20) else None)
                self._read_summary()
                self._scan_records(8)
            finally:
                if self._pool is not None:
                    self._pool.shutdown(wait=True, cancel_futures=True)
                self._pending.clear()
                self.mm = None  # type: ignore[assignment]
                mm.close()
        return self.res

    def _release(self, upto: int) -> None:
        """Drop parsed pages from memory (keeps RSS bounded on big files)."""
        if upto - self._released >= (64 << 20) and hasattr(self.mm, "madvise"):
            start = self._released - self._released % mmap.PAGESIZE
            stop = upto - upto % mmap.PAGESIZE
            if stop > start:
                try:
                    self.mm.madvise(mmap.MADV_DONTNEED, start, stop - start)
                except (OSError, ValueError):
                    pass
            self._released = stop

    def _add_damage(self, d: Damage) -> None:
        if self.on_damage is not None:
            self.on_damage()
        d.group_seq = self.res.groups
        self.res.damage.append(d)

    def _event(self, text: str) -> None:
        if len(self.res.events) < 1000:
            self.res.events.append(text)
        elif len(self.res.events) == 1000:
            self.res.events.append("... further events not listed")

    # -- summary ------------------------------------------------------------------

    def _read_summary(self) -> None:
        mm, size = self.mm, self.size
        if size < 8 + 37 or mm[size - 8:size] != MAGIC:
            return
        fpos = size - 8 - 29
        op, length = _HDR.unpack_from(mm, fpos)
        if op != FOOTER or length != 20:
            return
        summary_start, _summary_offset_start, crc = struct.unpack_from("<QQI", mm, fpos + 9)
        if summary_start == 0:
            return
        if not 8 <= summary_start <= fpos:
            self._event(f"footer at byte {fpos}: summary_start {summary_start} out of range; "
                        "summary ignored")
            return
        if crc and _crc_range(mm, summary_start, fpos + 9 + 16) != crc:
            self._event(f"summary section at byte {summary_start}: CRC mismatch; summary ignored")
            return
        schemas, channels, chunks = {}, {}, []
        stats_counts: dict[int, int] = {}
        pos = summary_start
        try:
            while pos < fpos:
                op, length = _HDR.unpack_from(mm, pos)
                bs, be = pos + 9, pos + 9 + length
                if be > fpos:
                    raise _Bad("summary record runs into the footer")
                if op == SCHEMA:
                    s = parse_schema(mm, bs, be)
                    schemas[s.id] = s
                elif op == CHANNEL:
                    c = parse_channel(mm, bs, be)
                    channels[c.id] = c
                elif op == CHUNK_INDEX:
                    st, en, off, clen = struct.unpack_from("<QQQQ", mm, bs)
                    (n,) = _U32.unpack_from(mm, bs + 32)
                    if bs + 36 + n > be or n % 10:
                        raise _Bad("chunk index map")
                    ids = frozenset(_U16.unpack_from(mm, bs + 36 + 10 * k)[0] for k in range(n // 10))
                    if off + clen > size:
                        raise _Bad("chunk index points past the end of the file")
                    chunks.append(ChunkInfo(st, en, off, clen, ids))
                elif op == STATISTICS:
                    (n,) = _U32.unpack_from(mm, bs + 42)
                    if bs + 46 + n > be or n % 10:
                        raise _Bad("statistics map")
                    counts = {}
                    for k in range(n // 10):
                        cid, cnt = struct.unpack_from("<HQ", mm, bs + 46 + 10 * k)
                        counts[cid] = cnt
                    stats_counts = counts
                pos = be
        except (_Bad, struct.error) as exc:
            self._event(f"summary section at byte {summary_start}: {exc}; summary ignored")
            return
        for s in schemas.values():
            self.res.schemas.setdefault(s.id, s)
            self._from_summary.add(("s", s.id))
        for c in channels.values():
            self.res.channels.setdefault(c.id, c)
            self._from_summary.add(("c", c.id))
        self.chunk_index = {c.offset: c for c in chunks}
        self.res.channel_counts = stats_counts
        # the index is usable for skipping only if every indexed channel is defined
        self.res.summary_used = all(i in self.res.channels for c in chunks for i in c.channels)
        if self.on_summary is not None and self.res.summary_used:
            self.on_summary(self.res, chunks)

    # -- the linear scan -------------------------------------------------------------

    def _header_plausible(self, pos: int) -> bool:
        """Could a record (or the end of the data) start at ``pos``?"""
        if pos == self.size:
            return True
        if self.size - pos >= 8 and self.mm[pos:pos + 8] == MAGIC:
            return True
        if self.size - pos < 9:
            return False
        op, length = _HDR.unpack_from(self.mm, pos)
        return (op in KNOWN_OPCODES or op >= 0x80) and pos + 9 + length <= self.size

    def _scan_records(self, pos: int) -> None:
        mm, size, res = self.mm, self.size, self.res
        batch: dict[int, tuple[list[int], list[bytes], list[int]]] = {}
        batch_n = 0

        def flush() -> None:
            nonlocal batch, batch_n
            for cid, (times, payloads, published) in batch.items():
                ch = res.channels.get(cid)
                if ch is None:
                    self._event(f"{len(times)} messages on undefined channel {cid} dropped")
                    continue
                res.unverified_messages += len(times)
                res.toplevel_messages += len(times)
                res.toplevel_channels.add(cid)
                res.messages += len(times)
                res.groups += 1
                self.on_group(ch, np.array(times, dtype=np.uint64).astype(np.int64), payloads, False,
                              *self._publish(published))
            batch, batch_n = {}, 0

        while pos < size:
            if size - pos < 9:
                if not res.footer_seen:
                    self._truncated(pos, "file ends inside a record header")
                break
            op, length = _HDR.unpack_from(mm, pos)
            bs, be = pos + 9, pos + 9 + length
            if be > size:
                flush()
                if op == CHUNK and self._cut_chunk(pos, bs, be):
                    break
                # a length that runs past the end but is not a cut chunk: truncation if no
                # strict record follows, else a smashed length (damage)
                nxt = self._resync(pos + 1, chunked=op == CHUNK)
                if nxt is None:
                    self._truncated(pos, self._cut_text(op, pos, be), op=op, bs=bs)
                    break
                self._damaged(pos, nxt, f"record at byte {pos} has an impossible length {length}")
                pos = nxt
                continue
            try:
                if op == MESSAGE:
                    if length < 22:
                        raise _Bad("short message")
                    cid, _seq, log_time, published = _MSG.unpack_from(mm, bs)
                    if cid not in res.channels:
                        raise _Bad(f"message on undefined channel {cid}")
                    entry = batch.get(cid)
                    if entry is None:
                        entry = batch[cid] = ([], [], [])
                    entry[0].append(log_time)
                    entry[1].append(bytes(mm[bs + 22:be]))
                    entry[2].append(published)
                    batch_n += 1
                    self._note_time(log_time)
                    if batch_n >= _TOPLEVEL_BATCH:
                        flush()
                    pos = be
                    continue
                flush()
                if op == CHUNK:
                    self._chunk(pos, bs, be)
                elif op == SCHEMA:
                    self._add_schema(parse_schema(mm, bs, be))
                elif op == CHANNEL:
                    self._add_channel(parse_channel(mm, bs, be))
                elif op == HEADER:
                    res.profile, p = _str(mm, bs, be)
                    res.library, _ = _str(mm, p, be)
                elif op == METADATA:
                    name, p = _str(mm, bs, be)
                    md, _ = _str_map(mm, p, be)
                    res.metadata.append((name, md))
                elif op == ATTACHMENT:
                    self._attachment(pos, bs, be)
                elif op == FOOTER:
                    res.footer_seen = True
                    pos = be
                    if size - pos >= 8 and mm[pos:pos + 8] == MAGIC:
                        pos += 8
                    else:
                        res.truncated = True
                        self._event("the closing magic after the footer is missing or cut")
                    if pos < size:
                        self._event(f"{size - pos} bytes after the footer ignored")
                    break
                elif op == DATA_END:
                    self.data_end_seen = True
                    (crc,) = _U32.unpack_from(mm, bs)
                    if crc and _crc_range(mm, 0, pos) != crc:
                        if res.toplevel_messages:
                            # the messages outside chunks have no other check: flag them all
                            self._add_damage(Damage(0, pos, "data section CRC mismatch: messages "
                                                    "outside chunks may be corrupted", whole=True,
                                                    channels=frozenset(res.toplevel_channels)))
                        else:  # chunks carry their own CRCs: only indexes can be affected
                            self._add_damage(Damage(0, pos, "data section CRC mismatch "
                                                    "(outside the verified chunks)",
                                                    channels=frozenset()))
                        self._event(f"data section CRC mismatch (DataEnd at byte {pos})")
                    elif crc:
                        res.unverified_messages = 0  # the whole data section checks out
                elif op in KNOWN_OPCODES or op >= 0x80:
                    pass  # indexes, statistics, data end, private records: not needed
                else:
                    if not self._header_plausible(be):
                        raise _Bad(f"unknown opcode {op:#x}")
                    self._event(f"record with unknown opcode {op:#x} at byte {pos} skipped")
            except (_Bad, struct.error, ValueError, IndexError) as exc:
                flush()
                nxt = self._resync(pos + 1, chunked=op == CHUNK)
                if nxt is None:
                    self._truncated(pos, f"unparsable {OPCODE_NAMES.get(op, 'record')} at byte {pos} "
                                         f"({exc}) and no valid record after it", op=op, bs=bs)
                    break
                self._damaged(pos, nxt, f"unparsable {OPCODE_NAMES.get(op, f'opcode {op:#x}')} "
                                        f"record at byte {pos} ({exc})")
                pos = nxt
                continue
            pos = be
            self._release(pos)
        else:
            if not res.footer_seen:
                self._truncated(pos, "file ends without a footer")
        flush()

    def _note_time(self, t: int) -> None:
        self.res.last_log_ns = t
        if self.res.max_log_ns is None or t > self.res.max_log_ns:
            self.res.max_log_ns = t

    def _add_schema(self, s: Schema) -> None:
        old = self.res.schemas.get(s.id)
        if old is not None and (old.name, old.encoding, old.data) != (s.name, s.encoding, s.data):
            if ("s", s.id) in self._from_summary:
                self._from_summary.discard(("s", s.id))
                self._event(f"schema {s.id} differs from the summary's copy; the data section's kept")
            else:
                self._event(f"schema {s.id} redefined differently; first definition kept")
                return
        self.res.schemas[s.id] = s

    def _add_channel(self, c: Channel) -> None:
        old = self.res.channels.get(c.id)
        if old is not None and (old.topic, old.schema_id, old.message_encoding) != (
                c.topic, c.schema_id, c.message_encoding):
            if ("c", c.id) in self._from_summary:
                self._from_summary.discard(("c", c.id))
                self._event(f"channel {c.id} differs from the summary's copy; the data section's kept")
            else:
                self._event(f"channel {c.id} redefined differently; first definition kept")
                return
        self.res.channels[c.id] = c

    def _attachment(self, pos: int, bs: int, be: int) -> None:
        mm = self.mm
        log_time, _create = struct.unpack_from("<QQ", mm, bs)
        name, p = _str(mm, bs + 16, be)
        media, p = _str(mm, p, be)
        if p + 8 > be:
            raise _Bad("short attachment")
        (n,) = _U64.unpack_from(mm, p)
        p += 8
        if p + n + 4 > be:
            raise _Bad("attachment data past record end")
        data = bytes(mm[p:p + n])
        (crc,) = _U32.unpack_from(mm, p + n)
        if crc and _crc_range(mm, bs, p + n) != crc:
            self._event(f"attachment {name!r} at byte {pos}: CRC mismatch; attachment dropped")
            self._add_damage(Damage(pos, be, f"attachment {name!r} CRC mismatch", channels=frozenset()))
            return
        self.res.attachments.append((name, media, log_time, data))

    # -- chunks ---------------------------------------------------------------------

    def _chunk_header(self, bs: int, be: int):
        mm = self.mm
        if be - bs < 40:
            raise _Bad("short chunk")
        start, end, usize, ucrc = _CHUNK_HEAD.unpack_from(mm, bs)
        comp, p = _str(mm, bs + 28, be)
        if p + 8 > be:
            raise _Bad("short chunk")
        (rlen,) = _U64.unpack_from(mm, p)
        p += 8
        if p + rlen > be:
            raise _Bad("chunk records run past the record end")
        if start > end:
            raise _Bad("chunk message_start_time after message_end_time")
        if usize > MAX_CHUNK_BYTES:
            raise _Bad(f"chunk uncompressed_size {usize} too large")
        if comp not in ("", "zstd", "lz4"):
            raise _Bad(f"unsupported chunk compression {comp!r}")
        return start, end, usize, ucrc, comp, p, rlen

    def _chunk(self, pos: int, bs: int, be: int) -> None:
        res = self.res
        start, end, usize, ucrc, comp, p, rlen = self._chunk_header(bs, be)
        res.chunks_total += 1
        info = self.chunk_index.get(pos)
        if res.summary_used and info is not None and self.want_chunk is not None \
                and not self.want_chunk(info, res):
            res.chunks_skipped += 1
            return
        try:
            fut = self._pending.pop(pos, None)
            self._prefetch(be)
            if fut is None:
                with memoryview(self.mm) as whole, whole[p:p + rlen] as raw:
                    data, crc = _inflate(comp, raw, usize, ucrc)
            else:
                data, crc = fut.result()
            if len(data) != usize:
                raise _Bad(f"decompressed to {len(data)} bytes, header says {usize}")
            if ucrc and crc != ucrc:
                raise _Bad("CRC mismatch")
            groups = self._chunk_records(data)
        except Exception as exc:  # decompressors raise their own types (ZstdError, RuntimeError ...)
            reason = str(exc) if isinstance(exc, _Bad) else f"{type(exc).__name__}: {exc}"
            self._lost_chunk(pos, be, start, end, f"chunk at byte {pos}: {reason}")
            return
        res.chunks_ok += 1
        verified = ucrc != 0
        if not verified:
            res.chunks_unverified += 1
        self._deliver(groups, verified)

    def _publish(self, published: list[int]) -> tuple[np.ndarray, ...]:
        """The publish times [ns] of a group, as the callback takes them (none unless ``with_publish``)."""
        return (np.array(published, dtype=np.uint64).astype(np.int64),) if self.with_publish else ()

    def _deliver(self, groups: dict[int, tuple[list[int], list, list[int]]], verified: bool) -> int:
        """Hand a chunk's message groups to the callback; return the number of messages."""
        res = self.res
        total = 0
        for cid, (times, payloads, published) in groups.items():
            ch = res.channels[cid]
            res.messages += len(times)
            if not verified:
                res.unverified_messages += len(times)
            t = np.array(times, dtype=np.uint64).astype(np.int64)
            res.groups += 1
            self.on_group(ch, t, payloads, verified, *self._publish(published))
            total += len(times)
            if len(times):
                self._note_time(int(t.max()))
        return total

    def _cut_chunk(self, pos: int, bs: int, be: int) -> bool:
        """Salvage a chunk that the end of the file cuts (MCAP spec, "Chunk").

        True when the chunk's own framing agrees that it runs past the end: its
        ``records`` (by ``records_length``) end inside the record and after the end of
        the file. The file is then truncated inside the chunk: the inner records complete
        before the cut (uncompressed; for lz4/zstd the prefix the stream decompresses)
        are delivered, unverified (the chunk CRC covers all of them), and the rest is
        reported lost. Inner records are never read as top-level ones. False when the
        records end before the end of the file: the record length is smashed (damage).
        """
        mm, size, res = self.mm, self.size, self.res
        try:
            start, end, usize, ucrc = _CHUNK_HEAD.unpack_from(mm, bs)
            comp, p = _str(mm, bs + 28, size)
            (rlen,) = _U64.unpack_from(mm, p)
        except (_Bad, struct.error):
            return False
        p += 8
        if not (size < p + rlen <= be and start <= end and usize <= MAX_CHUNK_BYTES):
            return False
        res.chunks_total += 1
        delivered, note = 0, ""
        try:
            data = _decompress_prefix(comp, mm[p:size], usize)
            delivered = self._deliver(self._chunk_records(data, partial=True), verified=False)
        except Exception as exc:  # decompressors raise their own types
            note = f"; its records do not parse ({exc})"
        self._truncated(pos, self._cut_text(CHUNK, pos, be) + f"; {delivered} messages complete "
                             f"before the cut delivered without CRC check{note}", op=CHUNK, bs=bs)
        return True

    def _cut_text(self, op: int, pos: int, be: int) -> str:
        """How much of the record at ``pos`` (ending at ``be``) the end of the file cuts."""
        return (f"{OPCODE_NAMES.get(op, f'opcode {op:#x}')} record at byte {pos} cut after "
                f"{self.size - pos} of its {be - pos} bytes ({be - self.size} bytes missing)")

    def _prefetch(self, pos: int) -> None:
        """Start decompressing (and CRC-checking) the next chunks in worker threads.

        zstd, lz4 and zlib release the GIL, so the next chunks inflate on the other
        cores while this thread parses the current one. Only a cheap opcode/length walk
        is done here; every result is checked again when its chunk is reached.
        """
        if self._pool is None:
            return
        mm, size = self.mm, self.size
        ahead = 0
        while ahead < PREFETCH_CHUNKS and size - pos >= 9:
            op, length = _HDR.unpack_from(mm, pos)
            be = pos + 9 + length
            if be > size or not (op in KNOWN_OPCODES or op >= 0x80) or op in (FOOTER, DATA_END):
                return
            if op == CHUNK:
                ahead += 1
                if pos not in self._pending and pos not in self._done:
                    try:
                        _s, _e, usize, ucrc, comp, p, rlen = self._chunk_header(pos + 9, be)
                    except (_Bad, struct.error):
                        return
                    info = self.chunk_index.get(pos)
                    if self.res.summary_used and info is not None and self.want_chunk is not None \
                            and not self.want_chunk(info, self.res):
                        self._done.add(pos)
                    else:
                        self._pending[pos] = self._pool.submit(_inflate, comp, bytes(mm[p:p + rlen]),
                                                               usize, ucrc)
            pos = be

    def _chunk_records(self, data: bytes, partial: bool = False) -> dict[int, tuple[list[int], list, list[int]]]:
        """Schemas, channels and messages of one decompressed, verified chunk.

        ``partial``: ``data`` is the prefix of a cut chunk; a record running past its end
        ends the parse instead of failing it.
        """
        view = memoryview(data)
        n = len(data)
        pos = 0
        groups: dict[int, tuple[list[int], list, list[int]]] = {}
        channels = self.res.channels
        hdr, msg = _HDR.unpack_from, _MSG.unpack_from
        new_schemas, new_channels = [], []
        while pos < n:
            if n - pos < 9:
                if partial:
                    break
                raise _Bad("chunk ends inside a record header")
            op, length = hdr(data, pos)
            bs, be = pos + 9, pos + 9 + length
            if be > n:
                if partial:
                    break
                raise _Bad("record runs past the chunk end")
            if op == MESSAGE:
                if length < 22:
                    raise _Bad("short message")
                cid, _seq, log_time, published = msg(data, bs)
                g = groups.get(cid)
                if g is None:
                    if cid not in channels and cid not in {c.id for c in new_channels}:
                        raise _Bad(f"message on undefined channel {cid}")
                    g = groups[cid] = ([], [], [])
                g[0].append(log_time)
                g[1].append(view[bs + 22:be])
                g[2].append(published)
            elif op == SCHEMA:
                new_schemas.append(parse_schema(data, bs, be))
            elif op == CHANNEL:
                new_channels.append(parse_channel(data, bs, be))
            elif op in KNOWN_OPCODES:
                raise _Bad(f"{OPCODE_NAMES[op]} record inside a chunk")
            pos = be
        for s in new_schemas:
            self._add_schema(s)
        for c in new_channels:
            self._add_channel(c)
        return groups

    def _following_indexes(self, pos: int) -> dict[int, tuple[int, int]]:
        """Channel -> (first, last) log time from the MessageIndex records at ``pos``."""
        out: dict[int, tuple[int, int]] = {}
        mm, size = self.mm, self.size
        try:
            while size - pos >= 9:
                op, length = _HDR.unpack_from(mm, pos)
                be = pos + 9 + length
                if op != MESSAGE_INDEX or be > size or length < 6:
                    break
                (cid,) = _U16.unpack_from(mm, pos + 9)
                (n,) = _U32.unpack_from(mm, pos + 11)
                if pos + 15 + n > be or n % 16:
                    break
                times = np.frombuffer(mm[pos + 15:pos + 15 + n], dtype="<u8")[0::2]
                if times.size:
                    out[cid] = (int(times.min()), int(times.max()))
                pos = be
        except (struct.error, ValueError):
            pass
        return out

    def _lost_chunk(self, pos: int, be: int, start: int, end: int, reason: str) -> None:
        times = self._following_indexes(be)
        info = self.chunk_index.get(pos)
        channels = frozenset(times) if times else (info.channels if info else None)
        self._add_damage(Damage(pos, be, reason, start, end, channels, times))
        self._event(reason + f"; log times {start}..{end} ns lost")

    def _damaged(self, pos: int, nxt: int, reason: str) -> None:
        last = self.res.last_log_ns
        self._add_damage(Damage(pos, nxt, reason + f"; resynchronised at byte {nxt}",
                                      start_ns=None if last is None else last))
        self._event(reason + f"; bytes {pos}..{nxt} skipped, resynchronised at byte {nxt}")

    def _truncated(self, pos: int, reason: str, op: int | None = None, bs: int | None = None) -> None:
        res = self.res
        res.truncated = True
        start = end = None
        if op == CHUNK and bs is not None and self.size - bs >= 28:
            s, e = struct.unpack_from("<QQ", self.mm, bs)
            if s <= e:
                start, end = s, e
        if start is None and res.last_log_ns is not None:
            start = res.last_log_ns
        if not self.data_end_seen:
            self._add_damage(Damage(pos, self.size, "truncated: " + reason, start, end))
        self._event("truncated: " + reason)

    # -- resynchronisation -------------------------------------------------------------

    _CANDIDATE = re.compile(rb"[\x01-\x0f]")

    def _resync(self, start: int, chunked: bool = False) -> int | None:
        """The first offset >= start where a record parses strictly, or None.

        ``chunked``: the file is known to hold chunks (the damaged record is one).
        """
        mm, size = self.mm, self.size
        for m in self._CANDIDATE.finditer(mm, start):
            p = m.start()
            if size - p < 9:
                return None
            op, length = _HDR.unpack_from(mm, p)
            bs, be = p + 9, p + 9 + length
            if be > size:
                continue
            # in a chunked file, unverifiable records (messages, channels, schemas) are
            # never resynchronised on: they may be the inner records of a damaged chunk
            if (chunked or self.res.chunks_total > 0 or self.chunk_index) and op in (MESSAGE, CHANNEL, SCHEMA):
                continue
            try:
                if op == CHUNK:
                    _s, _e, usize, ucrc, comp, rp, rlen = self._chunk_header(bs, be)
                    if rp + rlen != be or ucrc == 0:
                        continue
                    data = _decompress(comp, mm[rp:rp + rlen], usize)
                    if len(data) == usize and _crc32(data) == ucrc:
                        return p
                elif op == MESSAGE:
                    if length >= 22 and _U16.unpack_from(mm, bs)[0] in self.res.channels \
                            and self._header_plausible(be) and be < size:
                        return p
                elif op == CHANNEL:
                    parse_channel(mm, bs, be)
                    if self._header_plausible(be) and be < size:
                        return p
                elif op == SCHEMA:
                    parse_schema(mm, bs, be)
                    if self._header_plausible(be) and be < size:
                        return p
                elif op == ATTACHMENT:
                    # only with a valid CRC
                    log_time, _c = struct.unpack_from("<QQ", mm, bs)
                    _n, q = _str(mm, bs + 16, be)
                    _m, q = _str(mm, q, be)
                    (n,) = _U64.unpack_from(mm, q)
                    q += 8
                    if q + n + 4 == be:
                        (crc,) = _U32.unpack_from(mm, q + n)
                        if crc and _crc32(mm[bs:q + n]) == crc:
                            return p
                elif op == DATA_END and length == 4 and self._header_plausible(be):
                    return p
                elif op == FOOTER and length == 20 and be + 8 == size and mm[be:size] == MAGIC:
                    return p
            except Exception:  # a candidate that does not parse is simply not a record
                continue
        return None
