"""Read an aptlab log (or any MCAP file) into a :class:`~aptlab.runlog.RunLog`, with salvage."""

from __future__ import annotations

import os
from dataclasses import dataclass, field

import numpy as np

from aptlab.errors import ConfigError, LogFormatError
from aptlab.runlog import (FACILITY_ATTACHMENT, KIND_FIELDS, LOG_FORMAT_VERSION, METADATA_NAME,
                           LostRange, RunLog, SalvageReport, Topic, is_safe_name, safe_run_id,
                           topic_kind)

from . import codec, foreign
from .channelmap import ChannelMap
from .mcapfile import Channel, ChunkInfo, McapScanner, ScanResult

PENDING_BYTES = 16 << 20
"""Message bytes queued before they are decoded [bytes]: bounds the memory held in
decompressed chunks while keeping decodes large."""


@dataclass
class _TopicAcc:
    """Decoded pieces of one topic, accumulated chunk by chunk."""

    kind: str
    t: list[np.ndarray] = field(default_factory=list)
    cols: list[tuple[int, dict[str, np.ndarray]]] = field(default_factory=list)
    names: list[str] = field(default_factory=list)
    dropped: int = 0
    out_of_order: int = 0
    last_t: dict[str, int] = field(default_factory=dict)    # per channel feeding it
    sources: list[str] = field(default_factory=list)
    """The channel each piece of ``t`` came from (a map may join several into one topic)."""
    dropped_times: list[int] = field(default_factory=list)
    spans: list[tuple[int, int, int]] = field(default_factory=list)
    """(group sequence number, first, last sample time [ns]) of each decoded group."""


class _Decoders:
    """Per-channel decoding state for one read."""

    def __init__(self, source: str, topics: set[str] | None, start_ns: int | None,
                 end_ns: int | None, channel_map: ChannelMap | None = None) -> None:
        self.source = source
        self.map = channel_map
        self.fed: dict[tuple[str, str], str] = {}    # (topic, field) -> the foreign channel a map feeds it from
        self.mapped: dict[str, list[str]] = {}   # foreign channel -> the log-format topics it feeds
        self.want = topics
        self.start_ns = start_ns
        self.end_ns = end_ns
        self.decoders: dict[int, object] = {}
        self.acc: dict[str, _TopicAcc] = {}
        self.skipped: dict[str, str] = {}
        self.skipped_counts: dict[str, int] = {}
        self.events: list[str] = []
        self.res: ScanResult | None = None
        self.json_checked: set[str] = set()
        self.layouts: dict[tuple[str, bytes], codec.PbLayout] = {}
        self.pending: dict[int, tuple[Channel, list, list]] = {}
        self.pending_bytes = 0

    def _decoder(self, ch: Channel):
        dec = self.decoders.get(ch.id)
        if dec is not None:
            return dec
        res = self.res
        kind = topic_kind(ch.topic)
        schema = res.schemas.get(ch.schema_id) if ch.schema_id else None
        desc = (f"message encoding {ch.message_encoding!r}, schema "
                f"{(schema.name if schema else '') or 'none'!r}")
        dec = None
        reason = None
        bindings = self.map.bind(ch.topic) if self.map is not None else []
        if bindings:
            dec, reason = self._mapped(ch, schema, bindings)
        elif kind is None:
            reason = f"foreign topic ({desc})" if self.map is None else f"not in the channel map ({desc})"
        elif self.want is not None and ch.topic not in self.want:
            reason = "not requested"
        elif ch.schema_id and schema is None:
            reason = f"schema {ch.schema_id} is not defined in the file"
        elif ch.message_encoding == "protobuf":
            if schema is None or schema.encoding != "protobuf":
                reason = f"protobuf messages need a protobuf schema ({desc})"
            else:
                try:
                    key = (schema.name, schema.data)
                    layout = self.layouts.get(key)
                    if layout is None:
                        layout = self.layouts[key] = codec.PbLayout(schema.name, schema.data,
                                                                    f"{self.source}: ")
                    dec = ("pb", layout, kind)
                except LogFormatError as exc:
                    reason = str(exc)
        elif ch.message_encoding == "json":
            if schema is not None and schema.encoding not in ("jsonschema", ""):
                reason = f"json messages with a {schema.encoding!r} schema"
            else:
                dec = ("json", None, kind)
        else:
            reason = f"unsupported message encoding ({desc}); the log format uses protobuf or json"
        if dec is None:
            dec = ("skip", reason, kind)
            self.skipped.setdefault(ch.topic, reason)
        self.decoders[ch.id] = dec
        return dec

    def targets(self, topic: str) -> list[str]:
        """The log-format topics a channel feeds: itself if it is one, else what the map binds it to."""
        bindings = self.map.bind(topic) if self.map is not None else []
        if bindings:
            return [b.topic for b in bindings]
        return [topic] if topic_kind(topic) is not None else []

    def _mapped(self, ch: Channel, schema, bindings) -> tuple[tuple | None, str | None]:
        """The decoder of a channel the map names, or why it is not read."""
        keep, reasons = [], []
        for b in bindings:
            taken = [(c.field, self.fed[b.topic, c.field]) for c in b.conversions
                     if self.fed.get((b.topic, c.field), ch.topic) != ch.topic]
            if self.want is not None and b.topic not in self.want:
                reasons.append(f"{b.topic} not requested")
            elif taken:
                reasons.append(f"{b.key} maps it onto {b.topic} {taken[0][0]}, which {taken[0][1]} feeds already")
            else:
                keep.append(b)
        if not keep:
            return None, "; ".join(reasons)
        decode = foreign.message_decoder(ch, schema)
        if isinstance(decode, str):
            return None, decode
        for b in keep:
            self.fed.update({(b.topic, c.field): ch.topic for c in b.conversions})
        self.mapped[ch.topic] = [b.topic for b in keep]
        return ("map", [decode, keep, None], None), None

    def on_group(self, ch: Channel, log_times: np.ndarray, payloads: list, verified: bool,
                 publish_times: np.ndarray | None = None) -> None:
        """Queue a group; groups are decoded in batches per channel (fewer, larger
        vectorized decodes) once :data:`PENDING_BYTES` are queued, at damage and at the end."""
        entry = self.pending.get(ch.id)
        if entry is None:
            entry = self.pending[ch.id] = (ch, [], [], [])
        entry[1].append(log_times)
        entry[2].extend(payloads)
        if publish_times is not None:
            entry[3].append(publish_times)
        size = sum(map(len, payloads))
        # decoded JSON objects take ~10x their text: queue less of it
        self.pending_bytes += size * 4 if ch.message_encoding == "json" else size
        if self.pending_bytes > PENDING_BYTES:
            self.flush()

    def flush(self) -> None:
        pending, self.pending, self.pending_bytes = self.pending, {}, 0
        for ch, times, payloads, published in pending.values():
            lt = times[0] if len(times) == 1 else np.concatenate(times)
            self._decode(ch, lt, payloads, np.concatenate(published) if published else None)

    def _decode(self, ch: Channel, log_times: np.ndarray, payloads: list,
                publish_times: np.ndarray | None = None) -> None:
        try:
            self._on_group(ch, log_times, payloads, publish_times)
        except ConfigError:       # the channel map does not fit the file: the user's to fix
            raise
        except Exception as exc:  # a decoder bug must not stop the salvage of the rest
            self.events.append(f"{ch.topic}: {len(payloads)} messages not decoded "
                               f"({type(exc).__name__}: {exc})")
            acc = self.acc.get(ch.topic)
            if acc is not None:
                acc.dropped += len(payloads)
                acc.dropped_times.extend([int(log_times.min()), int(log_times.max())])

    def _on_group(self, ch: Channel, log_times: np.ndarray, payloads: list,
                  publish_times: np.ndarray | None = None) -> None:
        how, layout, kind = self._decoder(ch)
        if how == "skip":
            self.skipped_counts[ch.topic] = self.skipped_counts.get(ch.topic, 0) + len(payloads)
            return
        if how == "map":
            self._on_mapped(ch, log_times, payloads, layout, publish_times)
            return
        known = KIND_FIELDS[kind]
        if how == "pb":
            t, fields, bad = codec.decode_pb_group(payloads, log_times, layout)
        else:
            t, fields, bad = codec.decode_json_group(payloads, log_times, known)
        keep = {k: v for k, v in fields.items() if k in known}
        extra = set(fields) - set(keep)
        if how == "json" and ch.topic not in self.json_checked:
            self.json_checked.add(ch.topic)
            extra |= codec.json_extra_keys(payloads, known)
        if extra:
            self.skipped.setdefault(f"{ch.topic}:{','.join(sorted(extra))}",
                                    "fields not in the log format ignored")
        self._accumulate(ch.topic, kind, t, keep, log_times[bad] if bad else None, ch.topic)

    def _on_mapped(self, ch: Channel, log_times: np.ndarray, payloads: list, state: list,
                   publish_times: np.ndarray | None = None) -> None:
        """Decode a mapped channel's messages and feed each topic it is bound to."""
        decode, bindings, extractors = state
        msgs, bad = foreign.decode_all(decode, payloads)
        undecoded = log_times[bad]
        if bad:
            log_times = np.delete(log_times, bad)
            publish_times = None if publish_times is None else np.delete(publish_times, bad)
        if not msgs:
            for b in bindings:
                self._accumulate(b.topic, b.kind, log_times[:0], {}, undecoded, ch.topic)
            return
        if extractors is None:
            extractors = state[2] = [foreign.Extractor(b, msgs[0], ch.topic, self.map.source) for b in bindings]
        for ex in extractors:
            t, fields, missing = ex.columns(msgs, log_times, publish_times)
            lost = np.concatenate([undecoded, log_times[missing]]) if missing else undecoded
            self._accumulate(ex.binding.topic, ex.binding.kind, t, fields, lost, ch.topic)

    def _accumulate(self, topic: str, kind: str, t: np.ndarray, keep: dict[str, np.ndarray],
                    dropped_times: np.ndarray | None, source: str) -> None:
        """One decoded group's samples from the channel ``source`` into their topic
        (``dropped_times``: log times of the messages that were malformed)."""
        acc = self.acc.get(topic)
        if acc is None:
            acc = self.acc[topic] = _TopicAcc(kind)
        if dropped_times is not None and len(dropped_times):
            acc.dropped += len(dropped_times)
            acc.dropped_times.extend(int(x) for x in dropped_times)
            self.events.append(f"{topic}: {len(dropped_times)} malformed messages dropped "
                               f"(log times {int(dropped_times.min())}..{int(dropped_times.max())} ns)")
        if t.size == 0:
            return
        disorder = int(np.count_nonzero(t[1:] < t[:-1])) if t.size > 1 else 0
        if disorder:
            acc.out_of_order += disorder
            acc.spans.append((self.res.groups, int(t.min()), int(t.max())))
        else:
            acc.spans.append((self.res.groups, int(t[0]), int(t[-1])))
        if source in acc.last_t and t[0] < acc.last_t[source]:
            acc.out_of_order += 1
        acc.last_t[source] = int(t[-1])
        if self.start_ns is not None or self.end_ns is not None:
            mask = np.ones(t.size, bool)
            if self.start_ns is not None:
                mask &= t >= self.start_ns
            if self.end_ns is not None:
                mask &= t < self.end_ns
            if not mask.all():
                t = t[mask]
                keep = {k: v.reshape(-1)[mask] for k, v in keep.items()}
        for k in keep:
            if k not in acc.names:
                acc.names.append(k)
        # decoders return arrays over their own buffers (never over the chunk's), so
        # keeping them does not keep decompressed chunks alive
        acc.t.append(t)
        acc.cols.append((t.size, keep))
        acc.sources.append(source)


def _chunk_filter(dec: _Decoders):
    """Build the summary-based chunk filter once the summary is known."""
    state: dict[str, object] = {}

    def on_summary(res: ScanResult, chunks: list[ChunkInfo]) -> None:
        wanted = {cid for cid, ch in res.channels.items()
                  if any(dec.want is None or t in dec.want for t in dec.targets(ch.topic))}
        extra: set[int] = set()
        if dec.start_ns is not None:
            # per channel, the last chunk ending before the window: its last block may
            # reach into the window
            best: dict[int, ChunkInfo] = {}
            for c in chunks:
                if c.end_ns < dec.start_ns:
                    for cid in c.channels:
                        if cid not in best or c.end_ns > best[cid].end_ns:
                            best[cid] = c
            extra = {c.offset for cid, c in best.items() if cid in wanted}
        state["wanted"] = wanted
        state["extra"] = extra

    def want(info: ChunkInfo, res: ScanResult) -> bool:
        if "wanted" not in state:
            return True
        # an empty channel set means the writer wrote no message indexes: unknown
        if info.channels and not (info.channels & state["wanted"]):  # type: ignore[operator]
            return False
        if dec.end_ns is not None and info.start_ns >= dec.end_ns:
            return False
        if dec.start_ns is not None and info.end_ns < dec.start_ns:
            return info.offset in state["extra"]  # type: ignore[operator]
        return True

    return on_summary, want


def read_run(path: str | os.PathLike, topics: list[str] | None = None,
             start_ns: int | None = None, end_ns: int | None = None, *,
             quality: bool = True, channel_map: ChannelMap | None = None) -> RunLog:
    """Read an MCAP log into a RunLog, recovering whatever a damaged file still holds.

    Parameters
    ----------
    path : path-like
        The MCAP file.
    topics : list of str, optional
        Read only these topics (default: every log-format topic). With a valid summary
        section, chunks holding none of them are not even decompressed.
    start_ns, end_ns : int, optional
        Keep samples with ``start_ns <= t < end_ns`` [ns]. With a valid summary, chunks
        outside the window are not decompressed.
    quality : bool
        Compute the data-quality report (:mod:`aptlab.logs.quality`).
    channel_map : ChannelMap, optional
        Read the foreign channels it names into the log-format topics it maps them onto
        (:mod:`aptlab.logs.channelmap`); ConfigError, naming the map's key, where a
        field path it gives is not in the channel's messages.

    Returns
    -------
    RunLog
        With ``salvage`` saying what was lost (``salvage.clean`` is True for an intact
        file) and ``skipped_topics`` listing foreign or unreadable topics.

    Raises
    ------
    LogFormatError
        The file is empty, is not MCAP, or declares a format_version this aptlab does
        not read. Damage never raises: it is reported in ``salvage``.
    """
    source = os.fspath(path)
    if start_ns is not None and end_ns is not None and end_ns <= start_ns:
        raise LogFormatError(f"{source}: empty time window {start_ns}..{end_ns} ns")
    dec = _Decoders(source, set(topics) if topics is not None else None, start_ns, end_ns, channel_map)
    on_summary, want = _chunk_filter(dec)
    scanner = McapScanner(source, dec.on_group, want_chunk=want, on_summary=on_summary,
                          on_damage=dec.flush,
                          with_publish=channel_map is not None and channel_map.uses_publish_time)
    dec.res = scanner.res
    res = scanner.scan()       # damage is salvaged inside; anything raised here is a bug
    dec.flush()
    log = _assemble(source, res, dec).share_clocks()     # a DAQ clock once, not per topic
    if quality:
        from .quality import quality_report

        log.quality = quality_report(log, out_of_order={n: a.out_of_order
                                                         for n, a in dec.acc.items()})
    return log


def decoded_size_bytes(path: str | os.PathLike) -> int:
    """Bytes the log in ``path`` decodes to, from its MCAP summary without reading the
    data: the chunk index's uncompressed sizes (the log format's blocks decode to about
    as many). 0 for a file without a usable summary (a damaged or truncated one)."""
    from mcap.reader import make_reader

    try:
        with open(path, "rb") as f:
            summary = make_reader(f).get_summary()
    except Exception:      # the mcap library raises its own, unrelated types on damage
        return 0
    return sum(c.uncompressed_size for c in summary.chunk_indexes) if summary else 0


def _trim_heap() -> None:
    """Give freed decode buffers back to the OS (glibc keeps them otherwise).

    Decoded batches are ~1 MB buffers, which glibc serves from its heap; once a topic
    has been copied into its final arrays they are free but still resident, and the
    peak memory of a big read would be about 2x its decoded size plus that. A no-op
    where ``malloc_trim`` does not exist.
    """
    trim = _MALLOC_TRIM[0]
    if trim is None:
        try:
            import ctypes

            trim = ctypes.CDLL("libc.so.6").malloc_trim
        except (OSError, AttributeError):
            trim = False
        _MALLOC_TRIM[0] = trim
    if trim:
        trim(0)


_MALLOC_TRIM: list = [None]

TRIM_EVERY_BYTES = 256 << 20
"""Heap trimming during assembly happens after this many bytes of topics [bytes]."""


def _assemble(source: str, res: ScanResult, dec: _Decoders) -> RunLog:
    log = RunLog(source=source)
    events = list(res.events) + dec.events
    # metadata
    for name, md in res.metadata:
        if name == METADATA_NAME:
            if log.metadata:
                events.append(f"more than one {METADATA_NAME} metadata record; the last one kept")
            log.metadata = dict(md)
        else:
            log.other_metadata[name] = dict(md)
    version = log.metadata.get("format_version")
    if version is not None and version != str(LOG_FORMAT_VERSION):
        raise LogFormatError(f"{source}: {METADATA_NAME} format_version = {version!r}; this aptlab "
                             f"reads version {LOG_FORMAT_VERSION}")
    if not log.metadata:
        events.append(f"no {METADATA_NAME} metadata record (not written by an aptlab-format writer)")
    elif "run_id" in log.metadata and not is_safe_name(log.metadata["run_id"]):
        events.append(f"run_id {log.metadata['run_id']!r} is not a safe file name: paths must be "
                      "built with aptlab.runlog.safe_run_id / run_path (sanitised to "
                      f"{safe_run_id(log.metadata['run_id'], sanitise=True)!r})")
    for name, _media, _t, data in res.attachments:
        if name in log.attachments:
            events.append(f"attachment {name!r} appears twice; the last one kept")
        log.attachments[name] = data
    if FACILITY_ATTACHMENT in log.attachments:
        from aptlab.facility import parse_facility

        try:
            text = log.attachments[FACILITY_ATTACHMENT].decode("utf-8")
            log.facility = parse_facility(text, source=f"{source}:{FACILITY_ATTACHMENT}")
        except (ConfigError, UnicodeDecodeError) as exc:
            events.append(f"attachment {FACILITY_ATTACHMENT} is not a valid facility file: {exc}")
    # channels that carried no message still give (empty) topics, and list foreign ones
    for ch in res.channels.values():
        how, layout, kind = dec._decoder(ch)
        if how == "map":
            for b in layout[1]:
                dec.acc.setdefault(b.topic, _TopicAcc(b.kind, names=[c.field for c in b.conversions]))
        elif how != "skip" and ch.topic not in dec.acc:
            names = ([f.name for f in layout.value_fields] if how == "pb" else KIND_FIELDS[kind])
            dec.acc[ch.topic] = _TopicAcc(kind, names=[n for n in names if n in KIND_FIELDS[kind]])
    # topics
    assembled = 0
    for name, acc in dec.acc.items():
        if len(set(acc.sources)) > 1:
            log.topics[name] = _joined(name, acc)
            continue
        t = np.concatenate(acc.t) if acc.t else np.zeros(0, np.int64)
        acc.t.clear()
        fields = {}
        for k in [n for n in KIND_FIELDS[acc.kind] if n in acc.names]:
            # one copy per field: every decoded piece (possibly a strided 2-D view over
            # a batch's buffer) goes straight into the final array
            out = np.empty(t.size, dtype=np.float64)
            pos = 0
            for n, c in acc.cols:
                piece = c.pop(k, None)
                if piece is None:
                    out[pos:pos + n] = np.nan
                else:
                    out[pos:pos + n].reshape(piece.shape)[...] = piece
                pos += n
            fields[k] = out
        acc.cols.clear()
        assembled += t.nbytes * (1 + len(fields))
        if assembled > TRIM_EVERY_BYTES:
            _trim_heap()
            assembled = 0
        if t.size > 1 and np.any(t[1:] < t[:-1]):
            order = np.argsort(t, kind="stable")
            t = t[order]
            fields = {k: v[order] for k, v in fields.items()}
            events.append(f"{name}: {acc.out_of_order} out-of-order timestamps; samples sorted")
        log.topics[name] = Topic(name, t, fields)
    stats_counts: dict[str, int] = {}
    for cid, cnt in res.channel_counts.items():
        ch = res.channels.get(cid)
        if ch is not None:
            stats_counts[ch.topic] = stats_counts.get(ch.topic, 0) + cnt
    for topic, reason in dec.skipped.items():
        n = max(dec.skipped_counts.get(topic, 0), stats_counts.get(topic, 0)) or None
        log.skipped_topics[topic] = reason if n is None else f"{reason}; {n} messages"
    log.salvage = _salvage(res, dec, log, events)
    log.mapped_topics = dict(dec.mapped)
    if dec.map is not None and dec.mapped:
        log.channel_map = dec.map.describe()
    return log


def _joined(name: str, acc: _TopicAcc) -> Topic:
    """A topic whose fields come from several channels (a channel map's join): its
    samples at every time any of them stamped, each field NaN where its channel has none."""
    pieces: dict[str, list[tuple[np.ndarray, dict[str, np.ndarray]]]] = {}
    for t, (_n, cols), src in zip(acc.t, acc.cols, acc.sources):
        pieces.setdefault(src, []).append((t, cols))
    per_source = []
    for parts in pieces.values():
        t = np.concatenate([p[0] for p in parts])
        order = np.argsort(t, kind="stable")
        names = {k for _t, cols in parts for k in cols}
        cols = {k: np.concatenate([c.get(k, np.full(len(tt), np.nan)).reshape(-1) for tt, c in parts])[order]
                for k in names}
        per_source.append((t[order], cols))
    times = np.unique(np.concatenate([t for t, _c in per_source]))
    fields = {}
    for t, cols in per_source:
        at = np.searchsorted(times, t)
        for k, v in cols.items():
            out = fields.setdefault(k, np.full(times.size, np.nan))
            out[at] = v
    order = [k for k in KIND_FIELDS[acc.kind] if k in fields]
    acc.t.clear()
    acc.cols.clear()
    return Topic(name, times, {k: fields[k] for k in order})


def _salvage(res: ScanResult, dec: _Decoders, log: RunLog, events: list[str]) -> SalvageReport:
    rep = SalvageReport(file_size=res.size, summary_used=res.summary_used,
                        chunks_total=res.chunks_total, chunks_ok=res.chunks_ok,
                        chunks_skipped=res.chunks_skipped,
                        messages_ok=res.messages, unverified_messages=res.unverified_messages,
                        events=events, truncated=res.truncated,
                        library=res.library, profile=res.profile)
    topics_of = {cid: dec.targets(ch.topic) for cid, ch in res.channels.items()}
    all_topics = sorted({t for names in topics_of.values() for t in names})
    if dec.want is not None:
        all_topics = [n for n in all_topics if n in dec.want]
    for d in res.damage:
        if d.channels is not None and not d.channels and not d.channel_times:
            continue  # damage outside the messages (an attachment, an index): an event only
        if d.whole:
            for name in sorted({t for c in d.channels or () for t in topics_of.get(c, ())}):
                if dec.want is None or name in dec.want:
                    rep.lost.append(LostRange(name, None, None, d.reason, d.byte_start, d.byte_end))
            continue
        if d.channel_times:
            per = {t: tr for c, tr in d.channel_times.items() for t in topics_of.get(c, ())}
        elif d.channels is None and not res.summary_used and not any(
                seq <= d.group_seq for a in dec.acc.values() for seq, _f, _l in a.spans):
            per = {}  # nothing read before it and no summary: its channels may be unknown yet
        else:
            names = (all_topics if d.channels is None
                     else sorted({t for c in d.channels for t in topics_of.get(c, ())}))
            per = {n: (d.start_ns, None) for n in names}
        if not per and d.channels is None:  # nothing known about what was there
            rep.lost.append(LostRange(None, d.start_ns, None, d.reason, d.byte_start, d.byte_end))
        for name, (s, _e) in per.items():
            if dec.want is not None and name not in dec.want:
                continue
            acc = dec.acc.get(name)
            spans = acc.spans if acc is not None else []
            before = [last for seq, _first, last in spans if seq <= d.group_seq]
            after = [first for seq, first, _last in spans if seq > d.group_seq]
            start = max(before) + 1 if before else None
            if s is not None and (start is None or s > start):
                start = s
            end = min(after) if after else None
            rep.lost.append(LostRange(name, start, end, d.reason, d.byte_start, d.byte_end))
    for name, acc in dec.acc.items():
        if not acc.dropped:
            continue
        # each dropped message loses [its log time, the next delivered sample)
        top = log.topics.get(name)
        t = top.t_ns if top is not None else np.zeros(0, np.int64)
        merged: list[list[int | None]] = []
        for b in sorted(set(acc.dropped_times)):
            i = int(np.searchsorted(t, b, "right"))
            end = int(t[i]) if i < t.size else None
            if merged and (merged[-1][1] is None or b < merged[-1][1]):
                continue
            merged.append([b, end])
        for lo, hi in merged:
            rep.lost.append(LostRange(name, lo, hi, "malformed messages dropped", -1, -1))
    rep.clean = not (res.damage or res.truncated or any(a.dropped for a in dec.acc.values()))
    return rep
