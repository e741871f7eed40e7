"""Channel maps: how a foreign log's channels become the log format's topics and fields.

A facility's DAQ names, encodes and scales its signals its own way (a ROS 2 system's
``/daq/trolley1/wheel_FL/wrench`` in kN, a vendor's protobuf with the angle in degrees,
a CSV export). A channel map is a TOML file (docs/log-format.md, section 13) that says,
per foreign channel (or pattern of channels), which log-format topic it feeds, which
field path of its messages holds each field, in what unit, with which sign, gain and
offset, and which time stamps the samples (the record's log or publish time, or a
stamp in the message). The reader applies it while decoding
(:func:`aptlab.logs.read_run`'s ``channel_map``); ``aptlab import`` applies its
``[[column]]`` part to CSV and MDF4 columns.

Every value is converted as ``sign * factor(unit) * (gain * raw + offset)``: gain and
offset calibrate the raw value in its own unit, the units library (pint) converts it to
the field's SI unit (named by its suffix, :data:`aptlab.units.SUFFIX_UNITS`), and
the sign turns an axis into ISO 8855's (z up, y to the left).
"""

from __future__ import annotations

import hashlib
import re
from dataclasses import dataclass, field as dc_field
from pathlib import Path
from typing import Any, Mapping

from aptlab import config as cfg
from aptlab.errors import ConfigError
from aptlab.runlog import KIND_FIELDS, SIDES, topic_kind
from aptlab.units import factor_to, si_unit_of

MAP_FORMAT_VERSION = 1
"""Version of the channel-map file format."""

LOG_TIME = "log"
"""A channel's ``time`` that stamps each sample with its MCAP record's log time (the
default; otherwise ``time`` is ``PUBLISH_TIME`` or the field path of a stamp in the message)."""

PUBLISH_TIME = "publish"
"""A channel's ``time`` that stamps each sample with its MCAP record's publish time."""

_PATH = re.compile(r"[A-Za-z_][A-Za-z0-9_]*(\[[0-9]+\])*(\.[A-Za-z_][A-Za-z0-9_]*(\[[0-9]+\])*)*")
_SEGMENT = re.compile(r"\.?([A-Za-z_][A-Za-z0-9_]*)|\[([0-9]+)\]")
_PLACEHOLDER = re.compile(r"\{([a-z]+)\}")
PLACEHOLDERS = ("i", "side")
"""What a topic pattern may hold: ``{i}`` the trolley number, ``{side}`` the wheel side."""


def parse_path(text: str) -> tuple[str | int, ...]:
    """``"wrench.force.z"`` -> ``("wrench", "force", "z")``, ``"position[0]"`` ->
    ``("position", 0)``; ValueError if it is no field path."""
    if not isinstance(text, str) or not _PATH.fullmatch(text):
        raise ValueError(f"{text!r} is not a field path (names joined by '.', indices as [0])")
    return tuple(int(m.group(2)) if m.group(2) is not None else m.group(1) for m in _SEGMENT.finditer(text))


@dataclass(frozen=True)
class FieldEntry:
    """One field's source as the map file gives it."""

    path: str = cfg.text(doc="field path in the message (wrench.force.z, position[0])")
    unit: str = cfg.text("", doc="unit of the raw value (pint's spelling); empty: the field's SI unit")
    gain: float = cfg.quantity(-1e12, 1e12, doc="calibration gain on the raw value", default=1.0)
    offset: float = cfg.quantity(-1e12, 1e12, doc="calibration offset, in the raw value's unit", default=0.0)
    sign: int = cfg.choice(1, (1, -1), doc="-1 turns the axis into ISO 8855's")


@dataclass(frozen=True)
class ChannelEntry:
    """One ``[[channel]]`` table of the map file."""

    topic: str = cfg.text(doc="foreign topic, exact or a pattern with {i} and {side}")
    to: str = cfg.text(doc="log-format topic it feeds, with the same placeholders")
    fields: dict = cfg.table(doc="log-format field = path, or = { path, unit, gain, offset, sign }")
    time: str = cfg.text(LOG_TIME, doc="'log' or 'publish' (the record's times) or the field path of a time stamp")
    time_unit: str = cfg.text("s", doc="unit of a numeric time stamp field")


@dataclass(frozen=True)
class ColumnEntry:
    """One ``[[column]]`` table of the map file: a column of a CSV or MDF4 file."""

    name: str = cfg.text(doc="column (or MDF4 channel) name, exact or a pattern with {i} and {side}")
    to: str = cfg.text(doc="log-format topic it feeds, with the same placeholders")
    field: str = cfg.text(doc="log-format field of that topic")
    unit: str = cfg.text("", doc="unit of the raw value; empty: the field's SI unit")
    gain: float = cfg.quantity(-1e12, 1e12, default=1.0)
    offset: float = cfg.quantity(-1e12, 1e12, default=0.0)
    sign: int = cfg.choice(1, (1, -1))


@dataclass(frozen=True)
class TimeColumn:
    """``[time]``: the time column of a CSV or MDF4 file."""

    column: str = cfg.text("", doc="its name (MDF4: the master channel when empty)")
    unit: str = cfg.text("s", doc="unit of a numeric time")
    format: str = cfg.text("", doc="strptime format of a text time; empty: numbers or ISO 8601")


@dataclass(frozen=True)
class MapFile:
    """A channel-map file as written."""

    format_version: int = cfg.choice(MAP_FORMAT_VERSION, (MAP_FORMAT_VERSION,))
    name: str = cfg.text("", doc="what the map is for")
    description: str = cfg.text("")
    sides: dict = cfg.table(doc="how the logs spell a side -> left | right (default: left, right)")
    trolleys: dict = cfg.table(doc="how the logs number a trolley -> its number 1..n (default: the same)")
    channel: tuple = cfg.sections(ChannelEntry, doc="message channels")
    column: tuple = cfg.sections(ColumnEntry, doc="CSV and MDF4 columns")
    time: TimeColumn = cfg.section(TimeColumn, doc="the time column of CSV and MDF4 files")


@dataclass(frozen=True)
class Conversion:
    """``value = scale * raw + shift`` into a field's SI unit, and where it came from."""

    field: str
    path: tuple[str | int, ...]
    scale: float
    shift: float
    key: str                     # the map key it came from, for errors: channel[2].fields.fz_N

    def apply(self, raw):
        return raw * self.scale + self.shift if (self.scale != 1.0 or self.shift != 0.0) else raw


@dataclass(frozen=True)
class Binding:
    """One foreign channel feeding one log-format topic."""

    topic: str                   # the log-format topic
    kind: str
    conversions: tuple[Conversion, ...]
    time: str | tuple[str | int, ...]    # LOG_TIME, PUBLISH_TIME or a field path
    time_scale_ns: float          # ns per unit of a numeric time field
    key: str                     # channel[2]


@dataclass(frozen=True)
class _Rule:
    pattern: re.Pattern[str]
    target: str
    names: tuple[str, ...]
    conversions: tuple[Conversion, ...]
    time: str | tuple[str | int, ...]
    time_scale_ns: float
    key: str


@dataclass
class ChannelMap:
    """A loaded, checked channel map; :meth:`bind` gives a foreign channel's bindings."""

    source: str
    sha256: str
    name: str
    sides: dict[str, str]
    trolleys: dict[str, int]
    rules: list[_Rule]
    columns: tuple[ColumnEntry, ...] = ()
    time_column: TimeColumn = dc_field(default_factory=TimeColumn)

    def bind(self, topic: str) -> list[Binding]:
        """What the foreign channel ``topic`` feeds (empty: the map does not name it)."""
        out = []
        for rule in self.rules:
            m = rule.pattern.fullmatch(topic)
            if m is None:
                continue
            target = self.target(rule.target, dict(zip(rule.names, m.groups())))
            kind = topic_kind(target)
            if kind is None:                 # {i} gave a trolley number the log format has not
                continue
            out.append(Binding(target, kind, rule.conversions, rule.time, rule.time_scale_ns, rule.key))
        return out

    def target(self, pattern: str, values: Mapping[str, str]) -> str:
        """A ``to`` pattern with the placeholders a foreign name matched filled in: the side
        by ``[sides]``, the trolley by ``[trolleys]`` (its own number where that is silent)."""
        if "side" in values:
            pattern = pattern.replace("{side}", self.sides[values["side"]])
        if "i" in values:
            pattern = pattern.replace("{i}", str(self.trolleys.get(values["i"], values["i"])))
        return pattern

    @property
    def uses_publish_time(self) -> bool:
        """Whether a channel takes its records' publish times (the scanner then keeps them)."""
        return any(rule.time == PUBLISH_TIME for rule in self.rules)

    def describe(self) -> dict[str, str]:
        """What the store records of the map a run was read with."""
        return {"channel_map": self.source, "channel_map_name": self.name, "channel_map_sha256": self.sha256}


def load_channel_map(path: str | Path) -> ChannelMap:
    """Read and check a channel-map file; ConfigError naming the file and key otherwise."""
    path = Path(path)
    try:
        raw = path.read_bytes()
    except FileNotFoundError:
        raise ConfigError(f"{path}: no such channel map file") from None
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read channel map file ({exc.strerror or exc})") from None
    return channel_map_from_toml(raw, str(path))


def channel_map_from_toml(raw: bytes, source: str) -> ChannelMap:
    """A channel map from the bytes of its TOML file (``source`` names it in errors)."""
    import tomllib

    try:
        data = tomllib.loads(raw.decode("utf-8"))
    except (UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
        raise ConfigError(f"{source}: not valid TOML ({exc})") from None
    spec = cfg.build(MapFile, data, source, "")
    sides = _names(spec.sides, source, "sides", lambda v: v in SIDES, "left or right") or {s: s for s in SIDES}
    trolleys = _names(spec.trolleys, source, "trolleys", lambda v: isinstance(v, int) and not isinstance(v, bool)
                      and 1 <= v <= 99, "a trolley number 1..99")
    rules = [_rule(entry, k, sides, source) for k, entry in enumerate(spec.channel, start=1)]
    for k, col in enumerate(spec.column, start=1):
        _target_kind(col.to, _pattern_names(col.name, source, f"column[{k}].name"), source, f"column[{k}]")
        column_conversion(col, source, f"column[{k}]")
    return ChannelMap(source, hashlib.sha256(raw).hexdigest(), spec.name, sides, trolleys, rules,
                      spec.column, spec.time)


def column_conversion(col: ColumnEntry, source: str, key: str) -> Conversion:
    """The conversion of one ``[[column]]`` entry's values (``aptlab import``)."""
    kind = topic_kind(col.to.replace("{i}", "1").replace("{side}", SIDES[0]))
    return _conversion(col.field, {"path": "value", "unit": col.unit, "gain": col.gain, "offset": col.offset,
                                   "sign": col.sign}, kind or "", source, key)


def name_pattern(pattern: str, sides: Mapping[str, str]) -> tuple[re.Pattern[str], tuple[str, ...]]:
    """A name pattern with ``{i}`` and ``{side}`` as a regular expression (``sides``: how the
    names spell a side), and its placeholders in the order they appear."""
    names = tuple(_PLACEHOLDER.findall(pattern))
    return _compile(pattern, names, sides), names


def _names(table: Mapping[str, Any], source: str, section: str, valid, expected: str) -> dict[str, Any]:
    for k, v in table.items():
        if not valid(v):
            raise ConfigError(f"{source}: [{section}] {k} = {v!r}; expected {expected}")
    return dict(table)


def _pattern_names(pattern: str, source: str, key: str) -> tuple[str, ...]:
    names = tuple(_PLACEHOLDER.findall(pattern))
    for n in names:
        if n not in PLACEHOLDERS:
            raise ConfigError(f"{source}: {key} = {pattern!r}: unknown placeholder {{{n}}}; "
                              f"expected {{i}} (trolley) or {{side}}")
    if len(set(names)) != len(names):
        raise ConfigError(f"{source}: {key} = {pattern!r}: a placeholder appears twice")
    return names


def _target_kind(target: str, names: tuple[str, ...], source: str, key: str) -> str:
    """The log-format kind of a ``to`` pattern; its placeholders must be the topic's."""
    used = set(_PLACEHOLDER.findall(target))
    if not used <= set(names):
        raise ConfigError(f"{source}: {key}.to = {target!r} uses {{{sorted(used - set(names))[0]}}}, "
                          f"which the foreign name does not hold")
    kind = topic_kind(target.replace("{i}", "1").replace("{side}", SIDES[0]))
    if kind is None or kind == "contact":
        raise ConfigError(f"{source}: {key}.to = {target!r}; expected a topic of the log format "
                          "(/shaft/state, /control/setpoint, /trolley/{i}/hub/{side}, /trolley/{i}/tie_rod, "
                          "/trolley/{i}/suspension/{side})")
    return kind


def _compile(pattern: str, names: tuple[str, ...], sides: Mapping[str, str]) -> re.Pattern[str]:
    parts = _PLACEHOLDER.split(pattern)
    regex = []
    for j, part in enumerate(parts):
        if j % 2 == 0:
            regex.append(re.escape(part))
        elif part == "i":
            regex.append("([0-9]{1,2})")
        else:
            regex.append("(" + "|".join(re.escape(s) for s in sorted(sides, key=len, reverse=True)) + ")")
    return re.compile("".join(regex))


def _rule(entry: ChannelEntry, k: int, sides: Mapping[str, str], source: str) -> _Rule:
    key = f"channel[{k}]"
    names = _pattern_names(entry.topic, source, f"{key}.topic")
    kind = _target_kind(entry.to, names, source, key)
    if not entry.fields:
        raise ConfigError(f"{source}: {key}.fields is empty; expected field = path entries")
    conversions = tuple(_conversion(name, spec, kind, source, f"{key}.fields.{name}")
                        for name, spec in entry.fields.items())
    if entry.time in (LOG_TIME, PUBLISH_TIME):
        time: str | tuple[str | int, ...] = entry.time
    else:
        try:
            time = parse_path(entry.time)
        except ValueError as exc:
            raise ConfigError(f"{source}: {key}.time = {entry.time!r}; expected 'log', 'publish' or a "
                              f"field path ({exc})") from None
    try:
        time_scale = factor_to(entry.time_unit, "nanosecond")
    except ValueError as exc:
        raise ConfigError(f"{source}: {key}.time_unit: {exc}") from None
    return _Rule(_compile(entry.topic, names, sides), entry.to, names, conversions, time, time_scale, key)


def _conversion(name: str, spec: Any, kind: str, source: str, key: str) -> Conversion:
    fields = KIND_FIELDS.get(kind, ())
    if name not in fields:
        raise ConfigError(f"{source}: {key}: {name!r} is not a field of that topic; expected one of "
                          f"{', '.join(fields)}")
    if isinstance(spec, str):
        spec = {"path": spec}
    entry = cfg.build(FieldEntry, spec, source, key)
    try:
        path = parse_path(entry.path)
    except ValueError as exc:
        raise ConfigError(f"{source}: {key}.path: {exc}") from None
    try:
        factor = factor_to(entry.unit, si_unit_of(name)) if entry.unit else 1.0
    except ValueError as exc:
        raise ConfigError(f"{source}: {key}.unit: {exc}") from None
    scale = entry.sign * factor * entry.gain
    return Conversion(name, path, scale, entry.sign * factor * entry.offset, key)
