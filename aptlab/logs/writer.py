"""Write a :class:`~aptlab.runlog.RunLog` as an aptlab log (MCAP), the way a DAQ must."""

from __future__ import annotations

import heapq
import os
from pathlib import Path

import numpy as np
from mcap.writer import CompressionType, IndexType, Writer

from aptlab import __version__
from aptlab.errors import InputError
from aptlab.runlog import (FACILITY_ATTACHMENT, KIND_FIELDS, LOG_FORMAT_VERSION, METADATA_NAME,
                           RunLog, topic_kind)

from . import codec
from .schema import field_number, file_descriptor_set, json_schema_bytes, message_name

LAYOUTS = ("block", "sample")
ENCODINGS = ("protobuf", "json")
COMPRESSIONS = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4,
                "none": CompressionType.NONE}

DEFAULT_BLOCK_SIZE = 500
"""Samples per block message (0.5 s at 1 kHz)."""


def _choice(name: str, value: str, allowed) -> None:
    if value not in allowed:
        raise InputError(f"{name} = {value!r}: expected one of {', '.join(allowed)}")


def write_run(path: str | os.PathLike, runlog: RunLog, layout: str = "block",
              encoding: str = "protobuf", compression: str = "zstd", *,
              block_size: int = DEFAULT_BLOCK_SIZE, chunk_size: int = 4 << 20,
              summary: bool = True, chunked: bool = True) -> Path:
    """Write ``runlog`` to ``path`` in the aptlab log format v1.

    The metadata and attachments come first in the data section, before any message
    (docs/log-format.md §2, record order), so a file cut short still names its run.

    Parameters
    ----------
    path : path-like
        Output file. Written to ``<path>.partial`` and renamed, so a crash never leaves
        a half-written file under the final name.
    runlog : RunLog
        Topics must be log-format topics with exactly their kind's fields.
    layout : {"block", "sample"}
        ``block``: one message per ``block_size`` samples (``t_ns`` plus one array per
        field; log_time = first sample, publish_time = last). ``sample``: one message
        per sample, its time the log_time.
    encoding : {"protobuf", "json"}
        Message encoding (schema: FileDescriptorSet, or JSON Schema).
    compression : {"zstd", "lz4", "none"}
        Chunk compression.
    block_size : int
        Samples per block message [-].
    chunk_size : int
        Target chunk size [bytes] before compression.
    summary : bool
        Write the summary section (chunk, attachment and metadata indexes, statistics,
        repeated schemas and channels).
    chunked : bool
        Put messages into chunks (False: top-level messages, no compression).

    Returns
    -------
    pathlib.Path
        The file written.
    """
    _choice("layout", layout, LAYOUTS)
    _choice("encoding", encoding, ENCODINGS)
    _choice("compression", compression, tuple(COMPRESSIONS))
    if isinstance(block_size, bool) or not isinstance(block_size, int) or block_size < 1:
        raise InputError(f"block_size = {block_size!r}: expected a positive integer")
    topics = []
    for name, top in runlog.topics.items():
        kind = topic_kind(name)
        if kind is None:
            raise InputError(f"topic {name!r} is not a topic of the aptlab log format")
        want = KIND_FIELDS[kind]
        if list(top.fields) != list(want):
            missing = [f for f in want if f not in top.fields]
            extra = [f for f in top.fields if f not in want]
            if missing or extra:
                raise InputError(f"topic {name}: fields must be {', '.join(want)}"
                                 + (f"; missing {', '.join(missing)}" if missing else "")
                                 + (f"; unknown {', '.join(extra)}" if extra else "")
                                 + " (write NaN for a signal that is not measured)")
        if len(top) and top.t_ns[0] < 0:
            raise InputError(f"topic {name}: negative timestamp {int(top.t_ns[0])} ns; "
                             "MCAP log times are unsigned epoch nanoseconds")
        topics.append((name, kind, top))

    path = Path(path)
    partial = path.with_name(path.name + ".partial")
    md = dict(runlog.metadata)
    md.setdefault("format_version", str(LOG_FORMAT_VERSION))
    attachments = dict(runlog.attachments)
    if runlog.facility is not None and FACILITY_ATTACHMENT not in attachments:
        from aptlab.facility import facility_to_toml

        attachments[FACILITY_ATTACHMENT] = facility_to_toml(runlog.facility).encode()
    try:
        t_att = int(md.get("start_time_ns", "0"))
    except ValueError:
        raise InputError(f"metadata start_time_ns = {md['start_time_ns']!r} is not an integer [ns]") from None

    try:
        _write(partial, runlog, topics, layout, encoding, compression, block_size, chunk_size,
               summary, chunked, md, attachments, t_att)
    except BaseException:
        partial.unlink(missing_ok=True)
        raise
    os.replace(partial, path)
    return path


def _write(partial: Path, runlog: RunLog, topics, layout: str, encoding: str, compression: str,
           block_size: int, chunk_size: int, summary: bool, chunked: bool, md: dict,
           attachments: dict, t_att: int) -> None:
    if chunked and not summary and not any(len(top) for _, _, top in topics):
        # the mcap library drops a chunk without messages, and with it the channel
        # records it holds: with no summary to repeat them, write them unchunked
        chunked = False
    with open(partial, "wb") as stream:
        kw = {}
        if not summary:
            kw = dict(index_types=IndexType.NONE, repeat_channels=False, repeat_schemas=False,
                      use_statistics=False, use_summary_offsets=False)
        # data-section CRC on: it is what verifies messages written outside chunks
        w = Writer(stream, chunk_size=chunk_size, compression=COMPRESSIONS[compression]
                   if chunked else CompressionType.NONE, use_chunking=chunked,
                   enable_data_crcs=True, **kw)
        w.start(profile="", library=f"aptlab {__version__}")
        schema_ids: dict[str, int] = {}
        streams = []
        for name, kind, top in topics:
            sname = message_name(kind, layout)
            if sname not in schema_ids:
                if encoding == "protobuf":
                    schema_ids[sname] = w.register_schema(sname, "protobuf", file_descriptor_set())
                else:
                    schema_ids[sname] = w.register_schema(sname, "jsonschema",
                                                          json_schema_bytes(kind, layout))
            cid = w.register_channel(name, encoding, schema_ids[sname],
                                     metadata={"aptlab.layout": layout,
                                               "aptlab.format_version": str(LOG_FORMAT_VERSION)})
            streams.append(_encode_topic(cid, kind, top, layout, encoding, block_size))
        # metadata and attachments lead the data section (MCAP spec: they may appear
        # anywhere in it, outside chunks; the summary still indexes them): a file cut
        # short keeps its run_id, facility and scenario
        w.add_metadata(METADATA_NAME, md)
        for name, extra in runlog.other_metadata.items():
            if name != METADATA_NAME:
                w.add_metadata(name, dict(extra))
        for name, data in attachments.items():
            media = "application/toml" if name.endswith(".toml") else "application/octet-stream"
            w.add_attachment(create_time=t_att, log_time=t_att, name=name, media_type=media,
                             data=bytes(data))
        # merge the topics' time-ordered message streams: chunks hold contiguous time,
        # and no more than one message per topic is encoded ahead of the writer
        seq: dict[int, int] = {}
        for log_time, cid, data, pub in heapq.merge(*streams, key=lambda m: (m[0], m[1])):
            s = seq.get(cid, 0)
            seq[cid] = s + 1
            w.add_message(cid, log_time=log_time, data=data, publish_time=pub, sequence=s)
        w.finish()


def _encode_topic(cid: int, kind: str, top, layout: str, encoding: str, block_size: int):
    """Yield ``(log_time, channel, payload, publish_time)`` of one topic, in time order."""
    names = KIND_FIELDS[kind]
    numbers = [field_number(kind, n) for n in names]
    t = top.t_ns
    cols = [top.fields[n] for n in names]
    if layout == "block":
        for i in range(0, len(t), block_size):
            tb = t[i:i + block_size]
            cb = [c[i:i + block_size] for c in cols]
            if encoding == "protobuf":
                data = codec.encode_pb_block(tb, cb, numbers)
            else:
                data = codec.encode_json_block(tb, cb, names)
            yield int(tb[0]), cid, data, int(tb[-1])
        return
    step = 65_536  # per-sample messages are encoded in slabs
    for i in range(0, len(t), step):
        sl = slice(i, i + step)
        matrix = np.column_stack([c[sl] for c in cols]) if cols else np.zeros((len(t[sl]), 0))
        if encoding == "protobuf":
            payloads = codec.encode_pb_samples(matrix, numbers)
        else:
            payloads = codec.encode_json_samples(matrix, names)
        for ti, p in zip(t[sl].tolist(), payloads):
            yield ti, cid, p, ti
