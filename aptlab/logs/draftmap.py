"""Draft channel maps: a first channel map of a foreign MCAP file, for its user to edit.

``aptlab map --init run.mcap`` decodes the first message of each channel that is no
topic of the log format (with the MCAP ecosystem's decoders, :mod:`aptlab.logs.foreign`),
lists its numeric field paths, collapses the channels that differ only by a trolley
number and a wheel side into one ``{i}``/``{side}`` pattern and guesses what names make
sure: a wrench on a per-wheel topic is the hub transducer, a JointState of the shaft is
``/shaft/state``, ``stroke``, ``tie_rod`` and ``setpoint`` in a name are those topics, a
stamp that matches the record's log time is the sample time, a unit suffix (``_kN``,
``_deg``, ``_rpm``) is the raw value's unit. A comment explains each guess; what is not
guessed is written as commented-out lines listing the paths. The draft loads as it is
(:func:`~aptlab.logs.channelmap.channel_map_from_toml`).
"""

from __future__ import annotations

import json
import os
import re
from dataclasses import dataclass, field
from pathlib import Path
from collections.abc import Sequence
from typing import Any

from aptlab.errors import InputError
from aptlab.runlog import KIND_FIELDS, topic_kind
from aptlab.units import factor_to, si_unit_of

from . import foreign
from .channelmap import MAP_FORMAT_VERSION, parse_path
from .mcapfile import McapScanner

SIDE_SPELLINGS = {"l": "left", "left": "left", "fl": "left", "inner": "left",
                  "r": "right", "right": "right", "fr": "right", "outer": "right"}
"""How a topic name spells a wheel side (in lower case) -> the log format's side (left is
the inner wheel)."""

UNIT_SUFFIXES = {
    "N": "N", "n": "N", "kN": "kN", "kn": "kN", "Nm": "N*m", "kNm": "kN*m", "knm": "kN*m",
    "lbf": "lbf", "kip": "kip", "rad": "rad", "deg": "deg", "rpm": "rpm", "radps": "rad/s",
    "degps": "deg/s", "m": "m", "mm": "mm", "cm": "cm", "um": "um", "in": "inch",
    "mps": "m/s", "kmh": "km/h", "kph": "km/h", "mph": "mph", "mps2": "m/s**2", "g": "g0",
    "s": "s", "ms": "ms", "us": "us", "ns": "ns",
}
"""A field name's unit suffix (``load_kN``) -> the unit as the units library spells it."""

TROLLEY_WORDS = ("", "t", "tr", "trolley", "trolly", "cart", "bogie", "arm")
"""What may precede a trolley number in a topic name (``trolley1``, ``t0``, ``/2/``)."""

STAMP_TOLERANCE_NS = 86_400 * 1_000_000_000
"""A time stamp field is the sample time when its first value is this close to the
record's log time [ns] (a stamp since boot is not)."""

_TARGETS = {"shaft": "/shaft/state", "setpoint": "/control/setpoint", "hub": "/trolley/{i}/hub/{side}",
            "tie_rod": "/trolley/{i}/tie_rod", "suspension": "/trolley/{i}/suspension/{side}"}
_SYNONYMS = {
    "shaft": {"angle_rad": ("angle", "position", "theta"), "speed_radps": ("speed", "velocity", "omega"),
              "torque_Nm": ("torque", "effort")},
    "tie_rod": {"displacement_m": ("displacement", "disp", "position", "x"), "force_N": ("force", "f", "tension")},
    "suspension": {"stroke_m": ("stroke", "travel", "displacement")},
    "setpoint": {"speed_mps": ("speed", "velocity"), "sideslip_rad": ("sideslip", "slip", "slip_angle"),
                 "load_N": ("load",)},
}
_STAMPS = (("sec", "nanosec"), ("secs", "nsecs"), ("seconds", "nanos"), ("sec", "nsec"))
_TIME_WORDS = ("t", "time", "timestamp", "stamp", "ts")
_TOKEN = re.compile(r"[A-Za-z0-9]+")
_NUMBERED = re.compile(r"([A-Za-z]*)([0-9]{1,2})")
_AXIS_FIELD = re.compile(r"([fm])([xyz])")
_ACCEL_Z = re.compile(r"(a|acc|accel|acceleration)_?z")


@dataclass
class _Channel:
    """A foreign channel and its first message."""

    topic: str
    encoding: str
    schema: str
    log_time: int = 0
    msg: Any = None
    why: str = ""                      # why it has no decoded message
    paths: tuple[str, ...] = ()
    odd: tuple[str, ...] = ()          # numeric fields no map path can name (JSON keys with spaces ...)


@dataclass
class _Entry:
    """Channels that differ only by a trolley number and a wheel side: one map entry."""

    pattern: str
    channels: list[_Channel]
    values: dict[str, list[str]]       # placeholder -> the spellings it stands for
    trolley: str | None                # the `to`'s trolley: "{i}", a number as spelled, or None
    side: str | None                   # the `to`'s side: "{side}", left, right, or None


@dataclass
class _Guess:
    """What the draft says an entry feeds."""

    kind: str = ""
    to: str = ""
    why: str = ""
    fields: dict[str, tuple[str, str, str]] = field(default_factory=dict)   # field -> (path, unit, why)
    time: tuple[str, str, str] | None = None                              # (path, unit, why)
    notes: list[str] = field(default_factory=list)


def draft_map(path: str | os.PathLike) -> str:
    """The TOML text of a draft channel map for the foreign channels of ``path``.

    InputError when the file does not exist or has no foreign channel; LogFormatError
    when it is no MCAP file.
    """
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: no such file")
    channels, native = _first_messages(path)
    if not channels:
        raise InputError(f"{path}: no foreign channel to map (" + (
            f"its {len(native)} channels are topics of the log format already)" if native else "no channel at all)"))
    entries = _entries(channels)
    trolleys = _trolley_numbers(entries)
    guesses = [_guess(e, trolleys, native) for e in entries]
    _drop_taken(entries, guesses)
    return _text(path, entries, guesses, trolleys)


# -- the file's channels and first messages ------------------------------------------------


def _first_messages(path: Path) -> tuple[list[_Channel], set[str]]:
    """The foreign channels with their decoded first messages, and the log-format topics."""
    first: dict[int, tuple[int, bytes]] = {}

    def on_group(ch, log_times, payloads, verified) -> None:
        if ch.id not in first and payloads and topic_kind(ch.topic) is None:
            first[ch.id] = (int(log_times[0]), bytes(payloads[0]))

    def want(info, res) -> bool:        # a chunk whose channels are all known already is not read
        return not info.channels or not all(
            c in first or (c in res.channels and topic_kind(res.channels[c].topic)) for c in info.channels)

    res = McapScanner(str(path), on_group, want_chunk=want).scan()
    channels, native = [], set()
    for cid, ch in sorted(res.channels.items()):
        if topic_kind(ch.topic) is not None:
            native.add(ch.topic)
            continue
        schema = res.schemas.get(ch.schema_id) if ch.schema_id else None
        c = _Channel(ch.topic, ch.message_encoding, schema.name if schema else "")
        channels.append(c)
        decode = foreign.message_decoder(ch, schema)
        if isinstance(decode, str):
            c.why = decode
        elif cid not in first:
            c.why = "no message in the file"
        else:
            c.log_time, payload = first[cid]
            try:
                c.msg = decode(payload)
            except Exception as exc:    # each decoder library raises its own types
                c.why = f"its first message does not decode ({type(exc).__name__}: {exc})"
            else:
                paths = foreign.leaf_paths(c.msg)
                c.paths = tuple(p for p in paths if _addressable(p))
                c.odd = tuple(p for p in paths if not _addressable(p))
    return channels, native


def _addressable(path: str) -> bool:
    try:
        parse_path(path)
    except ValueError:
        return False
    return True


# -- collapsing channels into patterns ------------------------------------------------------


def _spots(topic: str) -> list[tuple[int, int, str, str, str]]:
    """Where a topic name holds a number or a wheel side: (start, end, placeholder,
    spelling, the letters before a number)."""
    out = []
    for m in _TOKEN.finditer(topic):
        word = m.group()
        n = _NUMBERED.fullmatch(word)
        if word.lower() in SIDE_SPELLINGS:
            out.append((m.start(), m.end(), "side", word, ""))
        elif n is not None:
            out.append((m.start() + n.start(2), m.end(), "i", n.group(2), n.group(1).lower()))
    return out


def _entries(channels: list[_Channel]) -> list[_Entry]:
    """The channels as map entries, in the file's order: those of one name shape, encoding,
    schema and fields collapsed where only one trolley number and one wheel side vary."""
    groups: dict[tuple, list[tuple[_Channel, list]]] = {}
    for c in channels:
        spots = _spots(c.topic)
        shape, last = [], 0
        for a, b, *_ in spots:
            shape += [c.topic[last:a], "\0"]
            last = b
        key = ("".join(shape) + c.topic[last:], tuple(s[2] for s in spots), c.encoding, c.schema, c.paths)
        groups.setdefault(key, []).append((c, spots))
    out = []
    for members in groups.values():
        spots = members[0][1]
        varying = [k for k in range(len(spots)) if len({m[1][k][3] for m in members}) > 1]
        kinds = [spots[k][2] for k in varying]
        sides = [{m[1][k][3] for m in members} for k in varying if spots[k][2] == "side"]
        distinct = all(len({SIDE_SPELLINGS[s.lower()] for s in v}) == len(v) for v in sides)
        if kinds.count("i") > 1 or kinds.count("side") > 1 or not distinct or any("{" in m[0].topic for m in members):
            out += [_entry([m], []) for m in members]
        else:
            out.append(_entry(members, varying))
    order = {id(c): k for k, c in enumerate(channels)}
    return sorted(out, key=lambda e: order[id(e.channels[0])])


def _entry(members: list[tuple[_Channel, list]], varying: list[int]) -> _Entry:
    """One entry of ``members``, the ``varying`` spots of their names as placeholders."""
    c, spots = members[0]
    pieces, last, values = [], 0, {}
    for k, (a, b, kind, _word, _prefix) in enumerate(spots):
        if k in varying:
            pieces += [c.topic[last:a], "{" + kind + "}"]
            last = b
            found = {m[1][k][3] for m in members}
            values[kind] = sorted(found, key=int) if kind == "i" else sorted(found, key=lambda s: (
                SIDE_SPELLINGS[s.lower()], s))
    pieces.append(c.topic[last:])
    fixed = [s for k, s in enumerate(spots) if k not in varying]
    sides = [SIDE_SPELLINGS[s[3].lower()] for s in fixed if s[2] == "side"]
    numbers = [s[3] for s in fixed if s[2] == "i" and s[4] in TROLLEY_WORDS]
    trolley = "{i}" if "i" in values else (numbers[0] if len(numbers) == 1 else None)
    side = "{side}" if "side" in values else (sides[0] if len(sides) == 1 else None)
    return _Entry("".join(pieces), [m[0] for m in members], values, trolley, side)


def _trolley_numbers(entries: list[_Entry]) -> dict[str, int]:
    """``[trolleys]``: how the file spells each trolley number -> its number, when the
    numbers start at 0 or are written with a leading zero (else empty)."""
    spelled = {s for e in entries for s in e.values.get("i", [])}
    spelled |= {e.trolley for e in entries if e.trolley not in (None, "{i}")}
    if not spelled:
        return {}
    shift = 1 if min(int(s) for s in spelled) == 0 else 0
    table = {s: int(s) + shift for s in sorted(spelled, key=int)}
    return table if shift or any(s != str(n) for s, n in table.items()) else {}


# -- guesses --------------------------------------------------------------------------------


def _leaf(path: str) -> tuple[list[str], str, str]:
    """The lower-case names before a path's last one, its stem and the unit of its suffix
    (``"wrench.force.x"`` -> ``(["wrench", "force"], "x", "")``, ``"load_kN"`` ->
    ``([], "load", "kN")``)."""
    names = [s for s in parse_path(path) if isinstance(s, str)]
    stem, _, suffix = names[-1].rpartition("_")
    unit = UNIT_SUFFIXES.get(suffix, "") if stem else ""
    return [n.lower() for n in names[:-1]], (stem if unit else names[-1]).lower(), unit


def _fits(unit: str, name: str) -> bool:
    """Whether a raw value in ``unit`` can be the field ``name`` (True for no unit)."""
    if not unit:
        return True
    try:
        factor_to(unit, si_unit_of(name))
    except ValueError:
        return False
    return True


def _length(msg: Any, path: str) -> int:
    """How many elements the array at a path's first ``[0]`` holds (1 for no array)."""
    if "[0]" not in path:
        return 1
    try:
        return len(foreign.getter(parse_path(path[:path.index("[0]")]), isinstance(msg, dict))(msg))
    except (AttributeError, KeyError, IndexError, TypeError, ValueError):
        return 1


def _time(c: _Channel) -> tuple[str, str, str] | None:
    """The time stamp field of a channel's messages, if its first value is the record's log time."""
    found = []
    for p in c.paths:
        head, _, last = p.rpartition(".")
        found += [(head, "", f"the message's stamp ({s}, {n})") for s, n in _STAMPS
                  if head and last == s and f"{head}.{n}" in c.paths]
        _parents, stem, unit = _leaf(p)
        if stem in _TIME_WORDS and "[" not in p and unit in ("", "s", "ms", "us", "ns"):
            found += [(p, u, f"a time stamp in {u}") for u in ([unit] if unit else ["s", "ms", "us", "ns"])]
    for p, unit, why in found:
        try:
            ns = foreign.stamp_ns(foreign.getter(parse_path(p), isinstance(c.msg, dict))(c.msg),
                                  factor_to(unit or "s", "nanosecond"))
        except (AttributeError, KeyError, IndexError, TypeError, ValueError, OverflowError):
            continue
        if abs(ns - c.log_time) <= STAMP_TOLERANCE_NS:
            off = abs(ns - c.log_time) * 1e-9
            return p, unit, why + (", equal to the record's log time" if not off
                                   else f", {off:.3g} s off the record's log time")
    return None


def _kind(e: _Entry, paths: list[str]) -> tuple[str, str]:
    """The log-format kind an entry feeds and why, by its names ("" if none)."""
    c = e.channels[0]
    name = re.sub(r"[^a-z0-9]", "", f"{c.topic} {c.schema}".lower())
    for kind, words in (("setpoint", ("setpoint",)), ("tie_rod", ("tierod",)),
                        ("suspension", ("stroke", "suspension")), ("shaft", ("shaft",))):
        word = next((w for w in words if w in name), None)
        if word is not None:
            return kind, f"{'tie_rod' if word == 'tierod' else word!r} in its name"
    hub = _hub_fields(paths, c.encoding) if e.side is not None else {}
    if set(hub) - {"az_mps2"}:
        return "hub", "forces on a per-wheel topic: the wheel hub's transducer"
    if hub:
        return "hub", "a vertical acceleration on a per-wheel topic: the wheel hub's accelerometer"
    if _joint_fields(c):
        return "shaft", "a JointState with a joint named after the shaft"
    return "", ""


def _unit_why(unit: str, name: str, encoding: str) -> tuple[str, str]:
    """The unit to write for a raw value of field ``name`` and what the comment says of it."""
    if unit:
        return ("" if factor_to(unit, si_unit_of(name)) == 1.0 else unit), f"{unit} by its name"
    if encoding in ("cdr", "ros1"):
        return "", "SI, as ROS messages are (REP 103)"
    return "", f"no unit in its name: taken as {UNIT_SUFFIXES[name.rsplit('_', 1)[1]]}, check"


def _hub_fields(paths: list[str], encoding: str) -> dict[str, tuple[str, str, str]]:
    """Hub fields by their paths: force.x or Fx, torque.x, moment.x or Mx, accel.linear.z or acc_z."""
    found: dict[str, list[tuple[str, str, str]]] = {}
    for p in paths:
        parents, stem, unit = _leaf(p)
        up = parents[-1] if parents else ""
        m = _AXIS_FIELD.fullmatch(stem)
        if m is not None:
            name, what = (f"f{m[2]}_N", "force") if m[1] == "f" else (f"m{m[2]}_Nm", "moment")
        elif stem in ("x", "y", "z") and "force" in up:
            name, what = f"f{stem}_N", "force"
        elif stem in ("x", "y", "z") and ("torque" in up or "moment" in up):
            name, what = f"m{stem}_Nm", "moment"
        elif _ACCEL_Z.fullmatch(stem) or (stem == "z" and any("acc" in n for n in parents)
                                            and "angular" not in parents):
            name, what = "az_mps2", "vertical acceleration"
        else:
            continue
        if _fits(unit, name):
            written, unit_why = _unit_why(unit, name, encoding)
            what = f"{what} {name[1]}" if name != "az_mps2" else what
            found.setdefault(name, []).append((p, written, f"{what}; {unit_why}"))
    return {n: v[0] for n, v in found.items() if len(v) == 1}


def _joint_fields(c: _Channel) -> dict[str, tuple[str, str, str]]:
    """A JointState's shaft joint: position, velocity, effort -> angle, speed, torque."""
    msg = c.msg
    get = msg.get if isinstance(msg, dict) else (lambda k: getattr(msg, k, None))
    names, arrays = get("name"), [get(k) for k in ("position", "velocity", "effort")]
    if not all(isinstance(a, Sequence) and not isinstance(a, (str, bytes)) for a in arrays):
        return {}
    joints = [str(n) for n in names] if isinstance(names, (list, tuple)) else []
    k = next((j for j, n in enumerate(joints) if "shaft" in n.lower()), None)
    if k is None and len(arrays[0]) == 1 and "shaft" in c.topic.lower():
        k = 0
    if k is None:
        return {}
    joint = f"joint {joints[k]!r}" if joints else "its one joint"
    out = {}
    for name, key in (("angle_rad", "position"), ("speed_radps", "velocity"), ("torque_Nm", "effort")):
        if f"{key}[0]" in c.paths and _length(msg, f"{key}[0]") > k:
            out[name] = (f"{key}[{k}]", "", f"JointState {key} of the {joint}; {_unit_why('', name, c.encoding)[1]}")
    return out


def _generic_fields(kind: str, c: _Channel, paths: list[str],
                    found: dict[str, tuple[str, str, str]]) -> dict[str, tuple[str, str, str]]:
    """Fields by the words of their names, then by the dimension of their units."""
    found = dict(found)
    free = [p for p in paths if _length(c.msg, p) == 1 and p not in {v[0] for v in found.values()}]
    leaves = {p: _leaf(p) for p in free}
    for name, words in _SYNONYMS.get(kind, {}).items():
        hits = [p for p in free if leaves[p][1] in words and _fits(leaves[p][2], name)]
        if name not in found and len(hits) == 1:
            unit, why = _unit_why(leaves[hits[0]][2], name, c.encoding)
            found[name] = (hits[0], unit, f"{leaves[hits[0]][1]!r} in its name; {why}")
    free = [p for p in free if p not in {v[0] for v in found.values()} and leaves[p][2]]
    open_fields = [f for f in KIND_FIELDS[kind] if f not in found]
    for p in free:
        unit = leaves[p][2]
        fits = [f for f in open_fields if _fits(unit, f)]
        if len(fits) == 1 and sum(_fits(leaves[q][2], fits[0]) for q in free) == 1:
            found[fits[0]] = (p, _unit_why(unit, fits[0], c.encoding)[0],
                              f"{unit} by its name: the only field of that dimension")
    return found


def _to(kind: str, e: _Entry, trolleys: dict[str, int]) -> tuple[str, str]:
    """The ``to`` pattern of a kind for an entry, or "" and what its name lacks."""
    to = _TARGETS[kind]
    lacks = [what for what, key, have in (("a trolley number", "{i}", e.trolley), ("a wheel side", "{side}", e.side))
             if key in to and have is None]
    if lacks:
        return "", f"its name holds no {' and no '.join(w[2:] for w in lacks)}"
    if e.trolley not in (None, "{i}"):
        to = to.replace("{i}", str(trolleys.get(e.trolley, int(e.trolley))))
    if e.side not in (None, "{side}"):
        to = to.replace("{side}", e.side)
    return (to, "") if topic_kind(to.replace("{i}", "1").replace("{side}", "left")) else ("", f"{to} is no topic")


def _guess(e: _Entry, trolleys: dict[str, int], native: set[str]) -> _Guess:
    """What an entry feeds, from its first channel's first message and names."""
    c = e.channels[0]
    g = _Guess()
    if c.why or "{" in c.topic or "}" in c.topic:
        return g
    g.time = _time(c)
    skip = g.time[0] if g.time else None
    paths = [p for p in c.paths if skip is None or not (p == skip or p.startswith(skip + "."))]
    g.kind, g.why = _kind(e, paths)
    if not g.kind:
        return g
    to, lacks = _to(g.kind, e, trolleys)
    if not to:
        g.why += f", but {lacks}: one entry per wheel or trolley"
        return g
    if to in native:
        g.why += f", but the file holds {to} itself"
        return g
    g.to = to
    found = _hub_fields(paths, c.encoding) if g.kind == "hub" else (
        _joint_fields(c) if g.kind == "shaft" else {})
    g.fields = found if g.kind == "hub" else _generic_fields(g.kind, c, paths, found)
    g.fields = {f: g.fields[f] for f in KIND_FIELDS[g.kind] if f in g.fields}
    return g


def _drop_taken(entries: list[_Entry], guesses: list[_Guess]) -> None:
    """A field two entries would feed is left to the first (the reader would refuse the second)."""
    fed: dict[tuple[str, str], str] = {}
    for e, g in zip(entries, guesses):
        for name in list(g.fields):
            if (g.to, name) in fed:
                del g.fields[name]
                g.notes.append(f"{name}: {fed[g.to, name]} feeds it")
            else:
                fed[g.to, name] = e.pattern


# -- the text -------------------------------------------------------------------------------


def _q(text: str) -> str:
    """A TOML basic string."""
    return json.dumps(text, ensure_ascii=False).replace("\x7f", "\\u007f")


def _c(text: str) -> str:
    """Text for a TOML comment (no control characters)."""
    return re.sub(r"[\x00-\x08\x0a-\x1f\x7f]", "?", text)


def _wrap(first: str, items: list[str], width: int = 96) -> list[str]:
    """``# first a, b, c`` as comment lines of about ``width`` characters."""
    lines, line = [], "# " + first
    for k, item in enumerate(items):
        piece = item + ("," if k < len(items) - 1 else "")
        if len(line) + 1 + len(piece) > width and line not in ("#  ", "# " + first):
            lines.append(line)
            line = "#  "
        line += " " + piece
    return lines + [line]


def _listing(c: _Channel) -> list[str]:
    """The numeric paths, an array as its first and last element."""
    out = []
    for p in c.paths:
        n = _length(c.msg, p)
        out.append(p if n == 1 else f"{p} .. {p.replace('[0]', f'[{n - 1}]', 1)}")
    return out


def _value(path: str, unit: str) -> str:
    """A field's TOML value: its path, or an inline table with its unit."""
    return _q(path) if not unit else f"{{ path = {_q(path)}, unit = {_q(unit)} }}"


def _entry_text(e: _Entry, g: _Guess, fed: dict[str, set[str]]) -> list[str]:
    """One entry: what its channels are, then the entry, commented out unless guessed."""
    c = e.channels[0]
    what = "; ".join(f"{k}: {', '.join(v)}" for k, v in e.values.items())
    lines = [f"# {_c(e.pattern)}: " + (f"{len(e.channels)} channels ({_c(what)}), " if len(e.channels) > 1 else "")
             + f"{_c(c.encoding)}, {_c(c.schema) or 'no schema'}"]
    if "{" in c.topic or "}" in c.topic:
        return lines + ["# not mapped: a map's topic cannot hold '{' or '}'"]
    if c.why:
        return lines + [f"# not read: {_c(c.why)}"]
    if c.odd:
        lines += _wrap("numeric fields no map path can name:", [_c(repr(p)) for p in c.odd])
    if not c.paths:
        return lines + ["# no numeric field: nothing to map"]
    lines += _wrap("numeric fields:", [_c(p) for p in _listing(c)])
    body = ["[[channel]]", f"topic = {_q(e.pattern)}",
            f"to = {_q(g.to)}  # " + (_c(g.why) if g.why else "not guessed: "
                                       + ", ".join(t for t in _TARGETS.values()))]
    if g.time is not None:
        path, unit, why = g.time
        body.append(f"time = {_q(path)}  # {_c(why)}")
        if unit and unit != "s":
            body.append(f"time_unit = {_q(unit)}")
    body.append("[channel.fields]")
    body += [f"{name} = {_value(path, unit)}  # {_c(why)}" for name, (path, unit, why) in g.fields.items()]
    body += [f"# {_c(note)}" for note in g.notes]
    if g.to and g.fields:
        rest = [f for f in KIND_FIELDS[g.kind] if f not in fed.get(g.to, set())]
        return lines + body + ([f"# not guessed, for {g.to}: {', '.join(rest)} (FIELD = \"PATH\")"] if rest else [])
    rest = [f for f in KIND_FIELDS.get(g.kind, ()) if f not in fed.get(g.to, set())]
    body += [f'{f} = ""' for f in rest] if g.kind else ['FIELD = "PATH"']
    return lines + ["# " + line for line in body]


def _text(path: Path, entries: list[_Entry], guesses: list[_Guess], trolleys: dict[str, int]) -> str:
    """The whole draft: what it is, ``[sides]``, ``[trolleys]`` and the entries."""
    lines = [f"# Draft channel map of {_c(path.name)}, written by aptlab map --init (docs/log-format.md).",
             "# Check every entry: the guesses come from names. Entries still commented out were not",
             "# guessed: fill in their fields (FIELD = \"PATH\" or { path, unit, gain, offset, sign })",
             "# and uncomment them. The log format's axes are ISO 8855 (z up, y left): add sign = -1",
             "# where the DAQ's differ. Then read the run with it: aptlab inspect RUN.mcap --map MAP.toml",
             f"format_version = {MAP_FORMAT_VERSION}", f"name = {_q('draft for ' + path.name)}", ""]
    sides = {s: SIDE_SPELLINGS[s.lower()] for e in entries for s in e.values.get("side", [])}
    if sides:
        lines += ["[sides]"] + [f"{k} = {_q(v)}" for k, v in sides.items()] + [""]
    if trolleys:
        lines += ["[trolleys]  # the file numbers its trolleys its own way"]
        lines += [f"{k} = {v}" for k, v in trolleys.items()] + [""]
    fed: dict[str, set[str]] = {}
    for g in guesses:
        if g.to and g.fields:
            fed.setdefault(g.to, set()).update(g.fields)
    for e, g in zip(entries, guesses):
        lines += _entry_text(e, g, fed) + [""]
    return "\n".join(lines)
