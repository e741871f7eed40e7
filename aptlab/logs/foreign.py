"""Foreign messages: decoded by the MCAP ecosystem's own libraries, read by a channel map.

A channel the log format does not define is decoded one message at a time by the
maintained decoder of its encoding (``mcap-ros2-support`` for ROS 2 CDR,
``mcap-ros1-support`` for ROS 1, ``mcap-protobuf-support`` for protobuf from the file's
own descriptor set, the standard library for JSON), and the field paths of its
:class:`~aptlab.logs.channelmap.Binding` are read from each decoded message into
columns. Foxglove's schemas are protobuf, JSON or ROS messages and decode the same way.
"""

from __future__ import annotations

import json
import operator
from typing import Any, Callable, Sequence

import numpy as np

from aptlab.errors import ConfigError

from .channelmap import LOG_TIME, PUBLISH_TIME, Binding
from .mcapfile import Channel, Schema

Decode = Callable[[Any], Any]

_FACTORIES: dict[str, Any] = {}


def _factory(module: str):
    """The decoder factory of an mcap support package, made once."""
    if module not in _FACTORIES:
        import importlib

        _FACTORIES[module] = importlib.import_module(f"{module}.decoder").DecoderFactory()
    return _FACTORIES[module]


_LIBRARIES = {"cdr": "mcap_ros2", "ros1": "mcap_ros1", "protobuf": "mcap_protobuf"}


def _json(payload) -> Any:
    return json.loads(bytes(payload))


def message_decoder(ch: Channel, schema: Schema | None) -> Decode | str:
    """The decoder of ``ch``'s messages, or the reason there is none."""
    if ch.message_encoding == "json":
        return _json
    library = _LIBRARIES.get(ch.message_encoding)
    if library is None:
        return f"message encoding {ch.message_encoding!r} has no decoder (cdr, ros1, protobuf, json)"
    if schema is None:
        return f"{ch.message_encoding} messages need a schema"
    from mcap.records import Schema as McapSchema

    try:
        decode = _factory(library).decoder_for(ch.message_encoding, McapSchema(
            id=schema.id, name=schema.name, encoding=schema.encoding, data=bytes(schema.data)))
    except Exception as exc:       # each library raises its own types for a schema it cannot parse
        return f"schema {schema.name!r} ({schema.encoding}) not readable: {type(exc).__name__}: {exc}"
    if decode is None:
        return f"no decoder for {ch.message_encoding} messages with a {schema.encoding!r} schema"
    return lambda payload: decode(bytes(payload))      # the libraries take bytes, not views of a chunk


def getter(path: Sequence[str | int], mapping: bool) -> Callable[[Any], Any]:
    """Reads ``path`` (names and indices) from a decoded message: attributes of an object,
    keys of a dict (``mapping``: JSON)."""
    steps: list[Callable[[Any], Any]] = []
    names: list[str] = []
    for seg in path:
        if isinstance(seg, str) and not mapping:
            names.append(seg)
            continue
        if names:
            steps.append(operator.attrgetter(".".join(names)))
            names = []
        steps.append(operator.itemgetter(seg))
    if names:
        steps.append(operator.attrgetter(".".join(names)))
    if len(steps) == 1:
        return steps[0]

    def get(msg):
        for step in steps:
            msg = step(msg)
        return msg

    return get


def stamp_ns(value: Any, scale_ns: float) -> int:
    """A time stamp in ns: a ROS 2 (sec, nanosec), ROS 1 (secs, nsecs), protobuf
    (seconds, nanos) or Foxglove JSON (sec, nsec) stamp, or a number of units of
    ``scale_ns`` ns."""
    if isinstance(value, int) and not isinstance(value, bool) and float(scale_ns).is_integer():
        return value * int(scale_ns)                 # exact: 2026 in ns is past a double's 2^53
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        return int(round(value * scale_ns))
    get = value.get if isinstance(value, dict) else (lambda k, d=None: getattr(value, k, d))
    for s, n in (("sec", "nanosec"), ("secs", "nsecs"), ("seconds", "nanos"), ("sec", "nsec")):
        sec, ns = get(s), get(n)
        if sec is not None and ns is not None:
            return int(sec) * 1_000_000_000 + int(ns)
    raise TypeError(f"{type(value).__name__} is not a time stamp")


def _paths(msg: Any, prefix: str = "", depth: int = 0) -> list[str]:
    """The numeric leaf paths of a decoded message (for an error naming what it has)."""
    if depth > 6:
        return []
    if isinstance(msg, bool):
        return []
    if isinstance(msg, (int, float)):
        return [prefix]
    if isinstance(msg, dict):
        items = list(msg.items())
    elif (isinstance(msg, Sequence) and not isinstance(msg, (str, bytes))) or type(msg).__name__.startswith("Repeated"):
        # lists, tuples, and protobuf's repeated fields (not registered as a Sequence)
        return _paths(msg[0], f"{prefix}[0]", depth + 1) if len(msg) else []
    elif hasattr(msg, "DESCRIPTOR"):
        items = [(f.name, getattr(msg, f.name)) for f in msg.DESCRIPTOR.fields]
    elif hasattr(msg, "__slots__") or hasattr(msg, "__dict__"):
        names = getattr(msg, "__slots__", None) or list(vars(msg))
        items = [(n, getattr(msg, n, None)) for n in names if not n.startswith("_")]
    else:
        return []
    out = []
    for name, value in items:
        out += _paths(value, f"{prefix}.{name}" if prefix else name, depth + 1)
    return out


def leaf_paths(msg: Any) -> list[str]:
    """Every numeric field path of a decoded message, as a channel map spells them."""
    return _paths(msg)


class Extractor:
    """The columns of one binding from a list of decoded messages."""

    def __init__(self, binding: Binding, sample: Any, topic: str, source: str) -> None:
        mapping = isinstance(sample, dict)
        self.binding = binding
        self.getters = [getter(c.path, mapping) for c in binding.conversions]
        self.time = None if binding.time in (LOG_TIME, PUBLISH_TIME) else getter(binding.time, mapping)
        for conv, get in zip(binding.conversions, self.getters):
            try:
                float(get(sample))
            except (AttributeError, KeyError, IndexError, TypeError, ValueError):
                have = ", ".join(leaf_paths(sample)[:40]) or "none"
                raise ConfigError(f"{source}: {conv.key}: path {'.'.join(map(str, conv.path))!r} is not a "
                                  f"number in the messages of {topic} (their numeric fields: {have})") from None
        if self.time is not None:
            try:
                stamp_ns(self.time(sample), binding.time_scale_ns)
            except (AttributeError, KeyError, IndexError, TypeError, ValueError):
                raise ConfigError(f"{source}: {binding.key}.time: {'.'.join(map(str, binding.time))!r} is not "
                                  f"a time stamp in the messages of {topic}") from None

    def columns(self, msgs: list, log_times: np.ndarray, publish_times: np.ndarray | None = None
                ) -> tuple[np.ndarray, dict[str, np.ndarray], list[int]]:
        """Sample times [ns], the converted fields and the indices of messages that lack one
        (``publish_times``: the records' publish times [ns], for a ``time = "publish"``)."""
        n = len(msgs)
        if self.binding.time == PUBLISH_TIME:
            log_times = publish_times
        try:
            raw = [np.fromiter(map(get, msgs), dtype=float, count=n) for get in self.getters]
            t = log_times if self.time is None else np.fromiter(
                (stamp_ns(self.time(m), self.binding.time_scale_ns) for m in msgs), dtype=np.int64, count=n)
            bad: list[int] = []
        except (AttributeError, KeyError, IndexError, TypeError, ValueError):
            return self._one_by_one(msgs, log_times)
        return t, {c.field: c.apply(x) for c, x in zip(self.binding.conversions, raw)}, bad

    def _one_by_one(self, msgs: list, log_times: np.ndarray):
        rows, times, bad = [], [], []
        for k, m in enumerate(msgs):
            try:
                rows.append([float(get(m)) for get in self.getters])
                times.append(int(log_times[k]) if self.time is None
                             else stamp_ns(self.time(m), self.binding.time_scale_ns))
            except (AttributeError, KeyError, IndexError, TypeError, ValueError):
                bad.append(k)
        raw = np.array(rows, dtype=float).reshape(len(rows), len(self.getters))
        return (np.array(times, dtype=np.int64),
                {c.field: c.apply(raw[:, j]) for j, c in enumerate(self.binding.conversions)}, bad)


def decode_all(decode: Decode, payloads: list) -> tuple[list, list[int]]:
    """Every payload decoded, and the indices of those that would not decode."""
    try:
        return [decode(p) for p in payloads], []
    except Exception:                  # the libraries raise their own types for a bad message
        msgs, bad = [], []
        for k, p in enumerate(payloads):
            try:
                msgs.append(decode(p))
            except Exception:
                bad.append(k)
        return msgs, bad
