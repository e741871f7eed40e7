"""Tables into run logs: a facility's CSV export or ASAM MDF4 file, read by a channel map.

The map's ``[[column]]`` entries name a column (MDF4: a channel), exactly or as a pattern
with ``{i}`` and ``{side}``, and the log-format topic and field it feeds, in what unit;
``[time]`` names the time column (docs/log-format.md, "Tables: CSV and MDF4"). Columns
that feed one topic share their rows' times; a CSV row whose cells of a topic are all
empty is no sample of that topic (a slower topic leaves its cells empty between
samples). Times become int64 ns exactly where the file holds them exactly: integers
and decimal text are scaled in integer arithmetic, never through a float.
"""

from __future__ import annotations

import hashlib
import math
from contextlib import contextmanager
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, Callable

import numpy as np
import pandas as pd

from aptlab.errors import ConfigError, InputError
from aptlab.facility import facility_to_toml, load_facility
from aptlab.runlog import FACILITY_ATTACHMENT, KIND_FIELDS, RunLog, Topic, new_metadata, safe_run_id, topic_kind
from aptlab.units import NS_PER_S, factor_to, si_unit_of

from .channelmap import ChannelMap, ColumnEntry, TimeColumn, column_conversion, load_channel_map, name_pattern
from .writer import write_run

CSV_SUFFIXES = (".csv",)
MDF_SUFFIXES = (".mf4", ".mdf")
"""The file suffixes ``read_table`` reads (any case)."""

IMPORT_METADATA = "aptlab.import"
"""The metadata record naming the imported file and the map that read it."""

IMPORT_SCENARIO = "import"
"""The ``scenario`` of an imported run's ``aptlab.run`` record."""

RELATIVE_BELOW_NS = 365 * 86_400 * NS_PER_S
"""A numeric time column whose first time is below this [ns] (a year: as epoch time,
before 1971) holds times relative to the run's start."""

CSV_CHUNK_ROWS = 200_000
"""CSV rows parsed at once [-] (the progress bar's step)."""

LISTED_NAMES = 20
"""Column names an error lists at the most."""

Progress = Callable[..., Any]
"""A tqdm-like factory: ``progress(total=, desc=, unit=)`` returns a bar with
``update(n)`` and ``close()``."""


@dataclass(frozen=True)
class _Column:
    """One column of the file, feeding one field of one topic."""

    key: str                     # column[3]: the map entry, for errors
    name: str                    # the column's (channel's) name in the file
    topic: str
    field: str
    entry: ColumnEntry


def read_table(path: str | Path, channel_map: ChannelMap | str | Path, *, start: int | str | None = None,
               progress: Progress | None = None) -> RunLog:
    """A CSV or MDF4 file as a run log, by the map's ``[[column]]`` and ``[time]`` entries.

    Parameters
    ----------
    path : path-like
        ``.csv``, ``.mf4`` or ``.mdf`` file.
    channel_map : ChannelMap or path-like
        The map (or its TOML file).
    start : int or str, optional
        The run's start, epoch [ns] or ISO 8601 text: where relative times are placed
        (default: an MDF4 file's header start time; a CSV with relative times needs it).
    progress : callable, optional
        A progress bar factory (:data:`Progress`).

    Returns
    -------
    RunLog
        The mapped topics (every field of each, NaN where no column feeds it), the
        ``start_time_ns`` metadata and the :data:`IMPORT_METADATA` record.
    """
    path = Path(path)
    cmap = channel_map if isinstance(channel_map, ChannelMap) else load_channel_map(channel_map)
    suffix = path.suffix.lower()
    if suffix not in CSV_SUFFIXES + MDF_SUFFIXES:
        raise InputError(f"{path}: unknown suffix {path.suffix!r}; expected a CSV (.csv) or MDF4 "
                         f"(.mf4, .mdf) file")
    if not path.is_file():
        raise InputError(f"{path}: no such file")
    if not cmap.columns:
        raise ConfigError(f"{cmap.source}: no [[column]] entries; a table is read by them")
    start_ns = iso_time_ns(start, "start time") if isinstance(start, str) else start
    fmt = "csv" if suffix in CSV_SUFFIXES else "mdf4"
    sha256, rows = _digest(path, count_rows=progress is not None and fmt == "csv")
    if fmt == "csv":
        series, start_ns = _read_csv(path, cmap, start_ns, _bar(progress, rows, path.name, "row"))
    else:
        series, start_ns = _read_mdf(path, cmap, start_ns, progress)
    topics = _topics(series, cmap, drop_empty=fmt == "csv")
    record = {"file": path.name, "file_sha256": sha256, "file_format": fmt, **cmap.describe()}
    return RunLog(topics=topics, metadata={"start_time_ns": str(int(start_ns))},
                  other_metadata={IMPORT_METADATA: record}, source=str(path), channel_map=cmap.describe())


def import_file(path: str | Path, channel_map: ChannelMap | str | Path, out: str | Path,
                facility: str | Path | None = None, run_id: str | None = None,
                start: int | str | None = None, *, progress: Progress | None = None) -> RunLog:
    """Read ``path`` with :func:`read_table` and write it to ``out`` as an aptlab log.

    The log carries the facility (``facility``'s file, default the reference facility),
    the ``aptlab.run`` record (``run_id``, default the file's name without its suffix;
    the start time; scenario :data:`IMPORT_SCENARIO`) and the :data:`IMPORT_METADATA`
    record (the file's name and sha256, the map's path, name and sha256).

    Returns
    -------
    RunLog
        The run log written.
    """
    fac = load_facility(facility)
    name = safe_run_id(run_id) if run_id is not None else safe_run_id(Path(path).stem, sanitise=True)
    log = read_table(path, channel_map, start=start, progress=progress)
    log.metadata = new_metadata(name, fac.facility_id, int(log.metadata["start_time_ns"]),
                                scenario=IMPORT_SCENARIO)
    log.facility = fac
    log.attachments = {FACILITY_ATTACHMENT: facility_to_toml(fac).encode()}
    write_run(out, log.share_clocks())
    return log


def iso_time_ns(text: str, what: str) -> int:
    """An ISO 8601 time (UTC when it names no zone) as epoch [ns]; InputError naming
    ``what`` otherwise."""
    ns, bad = _parse_times(np.array([text], dtype=object), "")
    if bad[0]:
        raise InputError(f"{what} {text!r}: expected an ISO 8601 time (2026-12-11T00:00:00Z)")
    return int(ns[0])


# --- times ---------------------------------------------------------------------------------

def _time_factor(cmap: ChannelMap) -> float:
    """ns per unit of a numeric time column."""
    try:
        return factor_to(cmap.time_column.unit, "nanosecond")
    except ValueError as exc:
        raise ConfigError(f"{cmap.source}: [time].unit: {exc}") from None


def _parse_times(values: np.ndarray, fmt: str) -> tuple[np.ndarray, np.ndarray]:
    """Text times (``fmt``: strptime; empty: ISO 8601) as epoch [ns], and where they fail."""
    text = pd.Series(values, dtype=object)
    parsed = pd.to_datetime(text.where(text.isna(), text.astype(str)), format=fmt or "ISO8601",
                            utc=True, errors="coerce")
    bad = parsed.isna().to_numpy()
    try:
        ns = pd.DatetimeIndex(parsed).as_unit("ns").asi8
    except ValueError:                                   # beyond datetime64[ns]: 1677..2262
        return np.zeros(len(text), np.int64), np.ones(len(text), bool)
    return ns, bad


def _number_ns(values: np.ndarray, factor: float, where: str, row0: int) -> np.ndarray:
    """Numeric times in a unit of ``factor`` ns as int64 [ns], exact for integers."""
    v = np.asarray(values)
    integral = float(factor).is_integer()
    limit = np.iinfo(np.int64).max // max(int(factor), 1)
    if v.dtype.kind in "iu" and integral:
        if v.size and (v.max() > limit or v.min() < -limit):
            raise InputError(f"{where}: times beyond the int64 ns range (+-292 years from 1970)")
        return v.astype(np.int64) * int(factor)
    v = v.astype(np.float64)
    bad = np.flatnonzero(~np.isfinite(v))
    if bad.size:
        raise InputError(f"{where} row {row0 + bad[0] + 1}: time {v[bad[0]]!r}; expected a time on every row")
    whole = np.floor(v)
    if v.size and np.abs(whole).max() >= limit:
        raise InputError(f"{where}: times beyond the int64 ns range (+-292 years from 1970)")
    if not integral:
        return np.rint(v * factor).astype(np.int64)
    return whole.astype(np.int64) * int(factor) + np.rint((v - whole) * factor).astype(np.int64)


def _times_ns(values: np.ndarray, spec: TimeColumn, factor: float, where: str,
              row0: int) -> tuple[np.ndarray, bool]:
    """A time column's values as int64 [ns], relative or epoch as the file holds them, and
    whether they were numbers (text times are always epoch times). Text is numbers when
    its first value is one; decimal text is scaled exactly."""
    values = np.asarray(values)
    if values.dtype.kind == "S":                        # MDF4 text channels are bytes
        values = np.char.decode(values, "utf-8", "replace").astype(object)
    if not spec.format and values.dtype.kind in "biuf":
        return _number_ns(values, factor, where, row0), True
    nums = pd.to_numeric(pd.Series(values, dtype=object), errors="coerce")
    if spec.format or not values.size or pd.isna(nums.iloc[0]):
        return _text_ns(values, spec.format, where, row0), False
    missing = np.flatnonzero(nums.isna().to_numpy())
    if missing.size:
        k = int(missing[0])
        got = "no time" if pd.isna(values[k]) else repr(values[k])
        raise InputError(f"{where} row {row0 + k + 1}: {got}; expected a number on every row")
    exact = _decimal_ns(values, factor) if nums.dtype.kind == "f" else None
    return (exact if exact is not None else _number_ns(nums.to_numpy(), factor, where, row0)), True


_DECIMAL = r"^\s*([+-]?)([0-9]+)(?:\.([0-9]*))?\s*$"


def _decimal_ns(values: np.ndarray, factor: float) -> np.ndarray | None:
    """Decimal text (``1796947200.123456``) in a unit of ``factor`` ns as int64 [ns], digit
    by digit; None unless every value is one and ``factor`` is 1, 10, ... 10^9."""
    k = round(math.log10(factor)) if factor >= 1 else -1
    if not 0 <= k <= 9 or 10 ** k != factor:
        return None
    parts = pd.Series(values, dtype=object).str.extract(_DECIMAL)
    whole = pd.to_numeric(parts[1], errors="coerce")
    if whole.isna().any() or whole.dtype.kind != "i" or whole.max() > np.iinfo(np.int64).max // 10 ** k - 1:
        return None
    digits = parts[2].fillna("").str.ljust(k + 1, "0")
    frac = digits.str[:k].astype(np.int64).to_numpy() if k else 0
    ns = whole.to_numpy(np.int64) * 10 ** k + frac + (digits.str[k] >= "5").to_numpy()
    return np.where((parts[0] == "-").to_numpy(), -ns, ns)


def _text_ns(values: np.ndarray, fmt: str, where: str, row0: int) -> np.ndarray:
    """Text times (``fmt``: strptime; empty: ISO 8601) as epoch [ns]."""
    ns, bad = _parse_times(values, fmt)
    if bad.any():
        k = int(np.flatnonzero(bad)[0])
        expected = f"a time of format {fmt!r}" if fmt else "an ISO 8601 time"
        raise InputError(f"{where} row {row0 + k + 1}: {values[k]!r}; expected {expected}")
    return ns


def _placed(t: np.ndarray, start_ns: int | None, where: str, numeric: bool) -> tuple[np.ndarray, int | None]:
    """Relative times moved to ``start_ns``, and the run's start [ns]: ``start_ns``, else
    the first absolute time. None when the times are relative and no start is known."""
    if t.size == 0:
        return t, start_ns
    if numeric and t[0] < RELATIVE_BELOW_NS:
        return (t if start_ns is None else t + start_ns), start_ns
    if t.min() < 0:
        raise InputError(f"{where}: times before 1970 ({int(t.min())} ns); expected UTC epoch times")
    return t, (int(t[0]) if start_ns is None else start_ns)


def _check_order(t: np.ndarray, where: str) -> None:
    back = np.flatnonzero(t[1:] < t[:-1])
    if back.size:
        k = int(back[0])
        raise InputError(f"{where}: time goes back at row {k + 2} ({int(t[k])} -> {int(t[k + 1])} ns); "
                         "expected times in order")


# --- columns -------------------------------------------------------------------------------

def _listing(names: list[str]) -> str:
    """The first :data:`LISTED_NAMES` names, and how many there are when more."""
    if len(names) <= LISTED_NAMES:
        return ", ".join(names) or "none"
    return ", ".join(names[:LISTED_NAMES]) + f", ... ({len(names)} in all)"


def _bind(cmap: ChannelMap, names: list[str], file_name: str, what: str) -> list[_Column]:
    """The file's columns ``names`` that the map's ``[[column]]`` entries name."""
    out: list[_Column] = []
    fed: dict[tuple[str, str], _Column] = {}
    for k, entry in enumerate(cmap.columns, start=1):
        key = f"column[{k}]"
        pattern, placeholders = name_pattern(entry.name, cmap.sides)
        matches = [(n, m) for n in names if (m := pattern.fullmatch(n)) is not None]
        if not matches:
            raise ConfigError(f"{cmap.source}: {key}.name = {entry.name!r} matches no {what} of {file_name} "
                              f"(its {what}s: {_listing(names)})")
        for name, m in matches:
            topic = cmap.target(entry.to, dict(zip(placeholders, m.groups())))
            if topic_kind(topic) is None:
                raise ConfigError(f"{cmap.source}: {key}.name = {entry.name!r} matches {name!r}, which would feed "
                                  f"{topic}: not a topic of the log format (trolleys are 1..99; renumber them "
                                  "in [trolleys])")
            col = _Column(key, name, topic, entry.field, entry)
            other = fed.setdefault((topic, entry.field), col)
            if other is not col:
                raise ConfigError(f"{cmap.source}: {key} ({name!r}) and {other.key} ({other.name!r}) both feed "
                                  f"{topic} {entry.field}; expected one column per field")
            out.append(col)
    return out


def _values(col: _Column, raw: np.ndarray, cmap: ChannelMap, where: str, row0: int) -> np.ndarray:
    """A column's raw numbers converted into its field's SI unit (float64)."""
    if raw.dtype.kind not in "biuf":
        nums = pd.to_numeric(pd.Series(raw, dtype=object), errors="coerce").to_numpy(np.float64)
        bad = np.flatnonzero(np.isnan(nums) & ~pd.isna(raw))
        if bad.size:
            raise InputError(f"{where} {col.name!r} ({col.key}) row {row0 + bad[0] + 1}: {raw[bad[0]]!r}; "
                             "expected a number")
        raw = nums
    return column_conversion(col.entry, cmap.source, col.key).apply(raw.astype(np.float64))


def _topics(series: list[tuple[_Column, np.ndarray, np.ndarray]], cmap: ChannelMap,
            drop_empty: bool) -> dict[str, Topic]:
    """``(column, t_ns, values)`` gathered into topics; every field of a topic, NaN where
    no column feeds it. ``drop_empty``: a row where all of a topic's values are NaN is no
    sample of it."""
    by_topic: dict[str, list[tuple[_Column, np.ndarray, np.ndarray]]] = {}
    for item in series:
        by_topic.setdefault(item[0].topic, []).append(item)
    topics = {}
    for name, items in by_topic.items():
        first, t, _ = items[0]
        for col, tc, _ in items[1:]:
            if tc is not t and not np.array_equal(tc, t):
                raise ConfigError(f"{cmap.source}: {first.key} ({first.name!r}, {t.size} samples) and {col.key} "
                                  f"({col.name!r}, {tc.size} samples) feed {name} on different times; expected "
                                  "the columns of one topic on one time base")
        keep = np.ones(t.size, bool)
        if drop_empty:
            keep = np.logical_or.reduce([~np.isnan(v) for _, _, v in items])
        given = {col.field: v for col, _, v in items}
        fields = {f: (given[f][keep] if f in given else np.full(int(keep.sum()), np.nan))
                  for f in KIND_FIELDS[topic_kind(name)]}
        topics[name] = Topic(name, t[keep], fields)
    return topics


# --- files ---------------------------------------------------------------------------------

def _digest(path: Path, count_rows: bool) -> tuple[str, int | None]:
    """The file's sha256, and its line count less the header (for a progress bar)."""
    h = hashlib.sha256()
    lines = 0
    with open(path, "rb") as f:
        while block := f.read(1 << 20):
            h.update(block)
            lines += block.count(b"\n") if count_rows else 0
    return h.hexdigest(), (max(lines - 1, 0) if count_rows else None)


@contextmanager
def _bar(progress: Progress | None, total: int | None, desc: str, unit: str):
    """``update(n)`` of a progress bar (nothing without ``progress``), closed on exit."""
    bar = progress(total=total, desc=desc, unit=unit) if progress is not None else None
    try:
        yield bar.update if bar is not None else (lambda n: None)
    finally:
        if bar is not None:
            bar.close()


_CSV_ERRORS = (pd.errors.ParserError, pd.errors.EmptyDataError, UnicodeDecodeError)


def _unreadable(path: Path, exc: Exception) -> InputError:
    first = (str(exc).strip().splitlines() or [type(exc).__name__])[0]
    return InputError(f"{path}: not a readable CSV file ({first})")


def _read_csv(path: Path, cmap: ChannelMap, start_ns: int | None, bar) -> tuple[list, int]:
    """The bound columns of a CSV file on its time column, and the run's start [ns]."""
    spec = cmap.time_column
    factor = _time_factor(cmap)
    try:
        names = [str(c) for c in pd.read_csv(path, nrows=0).columns]
    except _CSV_ERRORS as exc:
        raise _unreadable(path, exc) from None
    if not spec.column:
        raise ConfigError(f"{cmap.source}: [time].column is empty; a CSV needs its time column named "
                          f"(columns of {path.name}: {_listing(names)})")
    if spec.column not in names:
        raise ConfigError(f"{cmap.source}: [time].column = {spec.column!r} is not a column of {path.name} "
                          f"(its columns: {_listing(names)})")
    columns = _bind(cmap, names, path.name, "column")
    where = f"{path.name}: time column {spec.column!r}"
    times, parts, row = [], [[] for _ in columns], 0
    try:
        reader = pd.read_csv(path, usecols=[spec.column, *dict.fromkeys(c.name for c in columns)],
                             chunksize=CSV_CHUNK_ROWS, dtype={spec.column: str})
        with bar as update:
            for chunk in reader:
                times.append(_times_ns(chunk[spec.column].to_numpy(), spec, factor, where, row))
                for part, col in zip(parts, columns):
                    part.append(_values(col, chunk[col.name].to_numpy(), cmap, f"{path.name}: column", row))
                row += len(chunk)
                update(len(chunk))
    except _CSV_ERRORS as exc:
        raise _unreadable(path, exc) from None
    if not row:
        raise InputError(f"{path}: no rows under its header")
    t = np.concatenate([ns for ns, _ in times])
    if len({numeric for _, numeric in times}) > 1:
        raise InputError(f"{where} mixes numbers and text; expected one or the other")
    _check_order(t, where)
    t, start_ns = _placed(t, start_ns, where, numeric=times[0][1])
    if start_ns is None:
        raise InputError(f"{path}: its times are relative (time column {spec.column!r} starts at "
                         f"{int(t[0]) / factor:g} {spec.unit}); give the run's start time "
                         "(--start, ISO 8601: 2026-12-11T00:00:00Z)")
    return [(col, t, np.concatenate(part)) for col, part in zip(columns, parts)], start_ns


def _read_mdf(path: Path, cmap: ChannelMap, start_ns: int | None,
              progress: Progress | None) -> tuple[list, int]:
    """The bound channels of an MDF file on their groups' times, and the run's start [ns]."""
    from asammdf import MDF

    try:
        mdf = MDF(path)
    except Exception as exc:         # asammdf raises its own and the standard library's types
        raise InputError(f"{path}: not a readable MDF file ({type(exc).__name__}: {exc})") from None
    try:
        return _mdf_series(mdf, path, cmap, start_ns, progress)
    finally:
        mdf.close()


def _mdf_series(mdf, path: Path, cmap: ChannelMap, start_ns: int | None,
                progress: Progress | None) -> tuple[list, int]:
    masters = set(mdf.masters_db.items())
    places = {str(n): [tuple(p) for p in ps if tuple(p) not in masters] for n, ps in mdf.channels_db.items()}
    names = [n for n, ps in places.items() if ps]
    by_group: dict[int, list[tuple[_Column, int]]] = {}
    for col in _bind(cmap, names, path.name, "channel"):
        if len(places[col.name]) > 1:
            raise ConfigError(f"{cmap.source}: {col.key}.name = {col.entry.name!r} matches {col.name!r}, a channel "
                              f"of {len(places[col.name])} groups of {path.name}; expected a channel of one group")
        group, index = places[col.name][0]
        by_group.setdefault(group, []).append((col, index))
    start_ns = _header_start_ns(mdf) if start_ns is None else start_ns
    series = []
    with _bar(progress, sum(map(len, by_group.values())), path.name, "channel") as update:
        for group, cols in by_group.items():
            signals = mdf.select([(col.name, group, index) for col, index in cols])
            t = _group_times(mdf, group, signals[0], path, cmap, cols[0][0], start_ns)
            for (col, _), sig in zip(cols, signals):
                col = replace(col, entry=_file_unit(col, str(sig.unit or ""), cmap, path.name))
                values = _values(col, np.asarray(sig.samples), cmap, f"{path.name}: channel", 0)
                if sig.invalidation_bits is not None:    # MDF4: a sample marked invalid is NaN
                    values[np.asarray(sig.invalidation_bits, dtype=bool)] = np.nan
                series.append((col, t, values))
                update(1)
    return series, start_ns


def _group_times(mdf, group: int, first, path: Path, cmap: ChannelMap, col: _Column, start_ns: int) -> np.ndarray:
    """The times of a channel group [ns]: its master channel (seconds since the header's
    start) or the ``[time]`` column of the group, relative times placed at ``start_ns``."""
    spec = cmap.time_column
    where = f"{path.name}: group {group}"
    if not spec.column:
        if group not in mdf.masters_db:
            raise InputError(f"{where} (of {col.key} {col.name!r}) has no master channel; name its time "
                             "channel in [time].column")
        t, numeric = _number_ns(np.asarray(first.timestamps), NS_PER_S, f"{where} master channel", 0), True
    else:
        index = next((i for g, i in mdf.channels_db.get(spec.column, ()) if g == group), None)
        if index is None:
            raise ConfigError(f"{cmap.source}: [time].column = {spec.column!r} is not a channel of group {group} "
                              f"of {path.name}, which holds {col.key} {col.name!r}")
        where = f"{where} time channel {spec.column!r}"
        t, numeric = _times_ns(np.asarray(mdf.get(spec.column, group=group, index=index).samples), spec,
                               _time_factor(cmap), where, 0)
    _check_order(t, where)
    return _placed(t, start_ns, where, numeric)[0]


def _header_start_ns(mdf) -> int:
    """The file's start time [ns] (MDF4's header, ns since the epoch; a local time without
    its zone is read as UTC)."""
    abs_ns = getattr(mdf.header, "abs_time", None)
    if abs_ns is not None:
        return int(abs_ns)
    import datetime as dt

    start = mdf.header.start_time
    delta = (start if start.tzinfo else start.replace(tzinfo=dt.timezone.utc)) - \
        dt.datetime(1970, 1, 1, tzinfo=dt.timezone.utc)
    return (delta.days * 86_400 + delta.seconds) * NS_PER_S + delta.microseconds * 1000


def _file_unit(col: _Column, unit: str, cmap: ChannelMap, file_name: str) -> ColumnEntry:
    """The column's entry with the channel's own unit when the map gives none; ConfigError
    when the map's unit and the channel's differ."""
    unit = unit.strip()
    if not unit:
        return col.entry
    si = si_unit_of(col.field) or ""
    try:
        factor = factor_to(unit, si)
    except ValueError as exc:
        if col.entry.unit:               # the map's unit stands over one pint cannot relate
            return col.entry
        raise ConfigError(f"{cmap.source}: {col.key}.unit is empty and channel {col.name!r} of {file_name} is "
                          f"in {unit!r} ({exc}); give the column's unit (and gain) in the map") from None
    if not col.entry.unit:
        return replace(col.entry, unit=unit)
    if not math.isclose(factor_to(col.entry.unit, si), factor, rel_tol=1e-12):
        raise ConfigError(f"{cmap.source}: {col.key}.unit = {col.entry.unit!r}, but channel {col.name!r} of "
                          f"{file_name} is in {unit!r}; expected the channel's unit (or no unit: the channel's)")
    return col.entry
