"""Validated TOML configuration: tables into frozen dataclasses, checked once at load.

A config dataclass declares each key as a field: :func:`quantity` for a number with
its range and unit, :func:`array` for numbers, :func:`number_map` for a table of
numbers by name, :func:`choice` for one of a few values, :func:`flag` for a boolean,
:func:`text` for a string, :func:`texts` for strings, :func:`section` for a nested table (its own dataclass),
:func:`sections` for an array of tables, :func:`table` for a table handed as it is to
another validator. :func:`build` turns one TOML table into the dataclass,
:func:`build_variant` one whose dataclass a tag key names (``kind = "..."``); both
raise :class:`ConfigError` naming the file, the key, the value and what was expected
for unknown keys, missing keys, wrong types, NaN and out-of-range values.
:func:`check` holds a dataclass built in code to the same declarations.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
from dataclasses import field
from pathlib import Path
from typing import Any, Callable, Mapping

from aptlab.errors import ConfigError, InputError

REQUIRED: Any = dataclasses.MISSING
"""The ``default`` of a key that must be given."""


def quantity(lo: float, hi: float, unit: str = "-", doc: str = "", default: Any = REQUIRED,
             integer: bool = False) -> Any:
    """A number, range-checked to ``lo <= x <= hi`` [unit] (a bound may be infinite);
    required unless a default is given. ``integer``: a whole number (implied by an
    ``int`` annotation)."""
    return field(default=default, metadata={"kind": "number", "range": (lo, hi), "unit": unit,
                                            "integer": integer, "doc": doc})


def array(lo: float, hi: float, unit: str = "-", doc: str = "", default: Any = REQUIRED,
          integer: bool = False, scalar: bool = False) -> Any:
    """An array of numbers, each in ``[lo, hi]`` [unit], as a tuple; ``scalar``: one
    number stands for an array of one."""
    return field(default=default, metadata={"kind": "array", "range": (lo, hi), "unit": unit,
                                            "integer": integer, "scalar": scalar, "doc": doc})


def number_map(lo: float, hi: float, unit: str = "-", doc: str = "") -> Any:
    """A table of numbers by name (``{ fz_N = 300.0 }``), each in ``[lo, hi]`` [unit];
    empty by default."""
    return field(default_factory=dict, metadata={"kind": "map", "range": (lo, hi), "unit": unit,
                                                 "doc": doc})


def choice(default: Any, choices: tuple[Any, ...], doc: str = "") -> Any:
    """One of ``choices`` (of their type: ``true`` is not ``1``)."""
    return field(default=default, metadata={"kind": "choice", "choices": choices, "doc": doc})


def flag(default: bool, doc: str = "") -> Any:
    """A boolean (TOML true/false)."""
    return field(default=default, metadata={"kind": "bool", "doc": doc})


def text(default: Any = REQUIRED, doc: str = "", *, key: str | None = None,
         valid: Callable[[str], bool] | None = None, expected: str = "a string") -> Any:
    """A string (may be empty unless ``valid`` says otherwise). ``key``: its TOML key
    where that is no Python name (``class``); ``valid``/``expected``: a test of the
    string and what it asks for."""
    return field(default=default, metadata={"kind": "str", "key": key, "valid": valid,
                                            "expected": expected, "doc": doc})


def texts(default: tuple[str, ...] = (), doc: str = "", *, valid: Callable[[str], bool] | None = None,
          expected: str = "an array of strings", nonempty: bool = False) -> Any:
    """An array of strings, as a tuple; ``valid``/``expected``: a test of each string and
    what it asks for; ``nonempty``: at least one string."""
    return field(default=default, metadata={"kind": "texts", "valid": valid, "expected": expected,
                                            "nonempty": nonempty, "doc": doc})


def section(cls: type, doc: str = "", *, required: bool = False, switch: bool | None = None) -> Any:
    """A nested table, built into ``cls``; absent, ``cls()`` unless ``required``.
    ``switch``: also ``true``/``false``, the default (a table then means on)."""
    meta = {"kind": "section", "cls": cls, "switch": switch, "doc": doc}
    if required:
        return field(metadata=meta)
    if switch is not None:
        return field(default=switch, metadata=meta)
    return field(default_factory=cls, metadata=meta)


def sections(cls: type, doc: str = "") -> Any:
    """An array of tables (``[[name]]``), each built into ``cls``; empty by default."""
    return field(default_factory=tuple, metadata={"kind": "sections", "cls": cls, "doc": doc})


def table(doc: str = "", *, keys: tuple[str, ...] | None = None, default: Any = REQUIRED) -> Any:
    """A table kept as a dict for another validator; ``keys``: the names it may hold,
    each a table itself. Absent: ``default``, else an empty dict."""
    meta = {"kind": "table", "keys": keys, "doc": doc}
    if default is REQUIRED:
        return field(default_factory=dict, metadata=meta)
    return field(default=default, metadata=meta)


def read_toml(path: str | Path, what: str) -> dict[str, Any]:
    """Parse a TOML file; errors name the file and say what kind of file was expected."""
    path = Path(path)
    try:
        return tomllib.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ConfigError(f"{path}: no such {what} file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{path}: cannot read {what} file ({exc})") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: not valid TOML ({exc})") from None


def _label(section: str) -> str:
    return f"[{section}]" if section else ""


def _in(label: str) -> str:
    return f"{label} " if label else ""


def _child(section: str, key: str) -> str:
    return f"{section}.{key}" if section else key


def reject_unknown(data: Mapping[str, Any], known: set[str], source: str, section: str) -> None:
    """Raise for the first key of ``data`` not in ``known``."""
    _reject_unknown(data, known, source, _label(section))


def require(data: Mapping[str, Any], required: set[str], source: str, section: str) -> None:
    """Raise for the first key of ``required`` (sorted) missing from ``data``."""
    _require(data, required, source, _label(section))


def _reject_unknown(data: Mapping[str, Any], known: set[str], source: str, label: str,
                    context: str = "") -> None:
    for key in data:
        if key not in known:
            raise ConfigError(f"{source}: unknown key {_in(label)}{key!r}{context}; expected one "
                              f"of {', '.join(sorted(known))}")


def _require(data: Mapping[str, Any], required: set[str], source: str, label: str,
             context: str = "") -> None:
    for key in sorted(required):
        if key not in data:
            raise ConfigError(f"{source}: missing key {_in(label)}{key!r}{context}")


def _not_a_table(source: str, label: str, value: Any) -> str:
    if label:
        return f"{source}: {label} must be a table, got {value!r}"
    return f"{source}: expected a table, got {value!r}"


def _key(f: dataclasses.Field) -> str:
    return f.metadata.get("key") or f.name


def build(cls: type, table: Any, source: str, section: str) -> Any:
    """One TOML table into the dataclass ``cls``, every key checked.

    ``section`` is the table's dotted name (``"sensors.hub"``, ``""`` for the file's top
    level), named in every error as ``[sensors.hub]``.
    """
    return _build(cls, table, source, section, _label(section))


def build_variant(variants: Mapping[str, type], table: Any, source: str, section: str = "",
                  tag: str = "kind") -> Any:
    """A table whose ``tag`` key names its dataclass in ``variants``; the others built
    into it as by :func:`build`."""
    label = _label(section)
    if not isinstance(table, Mapping):
        raise ConfigError(_not_a_table(source, label, table))
    name = table.get(tag)
    if not isinstance(name, str) or name not in variants:
        raise ConfigError(f"{source}: {_in(label)}{tag} = {name!r}; expected one of "
                          f"{', '.join(map(repr, variants))}")
    body = {k: v for k, v in table.items() if k != tag}
    return _build(variants[name], body, source, section, label, context=f" for {tag} = {name!r}",
                  also=tag)


def _build(cls: type, table: Any, source: str, section: str, label: str, context: str = "",
           also: str | None = None) -> Any:
    if not isinstance(table, Mapping):
        raise ConfigError(_not_a_table(source, label, table))
    fields = {_key(f): f for f in dataclasses.fields(cls) if f.init}
    _reject_unknown(table, set(fields) | ({also} if also else set()), source, label, context)
    required = {key for key, f in fields.items()
                if f.default is REQUIRED and f.default_factory is REQUIRED}
    for key in sorted(required):
        if key not in table and fields[key].metadata.get("kind") == "section":
            raise ConfigError(f"{source}: missing {_label(_child(section, key))} table")
    _require(table, required, source, label, context)
    values = {f.name: _value(f, key, table[key], source, section, label)
              for key, f in fields.items() if key in table}
    return cls(**values)


def _value(f: dataclasses.Field, key: str, value: Any, source: str, section: str,
           label: str) -> Any:
    """One value against its field's declaration."""
    where = f"{source}: {_in(label)}{key} = {value!r}"
    meta = f.metadata
    kind = meta.get("kind", "number")
    if kind == "section":
        if meta["switch"] is not None and isinstance(value, bool):
            return value
        if meta["switch"] is not None and not isinstance(value, Mapping):
            raise ConfigError(f"{where}; expected true, false or a table")
        return build(meta["cls"], value, source, _child(section, key))
    if kind == "sections":
        return _sections(meta["cls"], value, source, _child(section, key))
    if kind == "table":
        return _table(meta["keys"], value, source, section, key, where)
    if kind == "choice":
        choices = meta["choices"]
        if not any(value == c and type(value) is type(c) for c in choices):
            wanted = ", ".join(map(repr, choices))
            raise ConfigError(f"{where}; expected {'' if len(choices) == 1 else 'one of '}{wanted}")
        return value
    if kind == "bool":
        if not isinstance(value, bool):
            raise ConfigError(f"{where}; expected true or false")
        return value
    if kind == "str":
        if not isinstance(value, str) or (meta["valid"] is not None and not meta["valid"](value)):
            raise ConfigError(f"{where}; expected {meta['expected']}")
        return value
    if kind == "texts":
        if (not isinstance(value, (list, tuple)) or (meta["nonempty"] and not value)
                or not all(isinstance(x, str) and (meta["valid"] is None or meta["valid"](x)) for x in value)):
            raise ConfigError(f"{where}; expected {meta['expected']}")
        return tuple(value)
    integer = _is_integer(f)
    if kind == "array":
        return _array(value, key, meta, integer, where)
    if kind == "map":
        if not isinstance(value, Mapping):
            raise ConfigError(f"{where}; expected a table of name = number")
        return {name: _number(x, f"{key}.{name}", meta, False,
                              f"{source}: {_in(label)}{key}.{name} = {x!r}")
                for name, x in value.items()}
    return _number(value, key, meta, integer, where)


def _is_integer(f: dataclasses.Field) -> bool:
    return bool(f.metadata.get("integer")) or f.type in (int, "int")


def _span(lo: float, hi: float) -> str:
    if math.isfinite(lo) and math.isfinite(hi):
        return f" in [{lo:g}, {hi:g}]"
    if math.isfinite(lo):
        return f" >= {lo:g}"
    return f" <= {hi:g}" if math.isfinite(hi) else ""


def _number(value: Any, key: str, meta: Mapping[str, Any], integer: bool, where: str,
            error: type = ConfigError) -> Any:
    lo, hi = meta["range"]
    span = _span(lo, hi)
    unit = f" {meta['unit']}" if meta["unit"] and span else ""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise error(f"{where}; expected {'an integer' if integer else 'a number'}{span}{unit}")
    if integer and not isinstance(value, int):
        raise error(f"{where}; expected an integer{span}")
    if not math.isfinite(value):
        raise error(f"{where}; expected a finite number{span}{unit}")
    if not lo <= value <= hi:
        if math.isfinite(lo) and math.isfinite(hi):
            bounds = f"{lo:g} <= {key} <= {hi:g}"
        else:
            bounds = f"{key} >= {lo:g}" if math.isfinite(lo) else f"{key} <= {hi:g}"
        raise error(f"{where} is out of range; expected {bounds}{unit}")
    return int(value) if integer else float(value)


def _array(value: Any, key: str, meta: Mapping[str, Any], integer: bool, where: str) -> tuple:
    lo, hi = meta["range"]
    if meta["scalar"] and not isinstance(value, list):
        value = [value]
    if not isinstance(value, list):
        raise ConfigError(f"{where}; expected an array of {'integers' if integer else 'numbers'}"
                          f"{_span(lo, hi)}{' ' + meta['unit'] if meta['unit'] else ''}")
    return tuple(_number(x, key, meta, integer, where) for x in value)


def _sections(cls: type, value: Any, source: str, section: str) -> tuple:
    if not isinstance(value, list):
        raise ConfigError(f"{source}: [[{section}]] must be an array of tables, got {value!r}")
    return tuple(_build(cls, t, source, section, f"[[{section}]] #{k + 1}")
                 for k, t in enumerate(value))


def _table(keys: tuple[str, ...] | None, value: Any, source: str, section: str, key: str,
           where: str) -> dict[str, Any]:
    if not isinstance(value, Mapping):
        raise ConfigError(f"{where}; expected a table")
    if keys is None:
        return dict(value)
    child = _child(section, key)
    _reject_unknown(value, set(keys), source, _label(child))
    for name, sub in value.items():
        if not isinstance(sub, Mapping):
            raise ConfigError(f"{source}: [{child}] {name} = {sub!r}; expected a table")
    return {name: dict(sub) for name, sub in value.items()}


def check(obj: Any) -> None:
    """Raise :class:`InputError` if a dataclass built in code holds a number outside its
    declaration (the range :func:`build` checks at load), naming the class and the field."""
    for f in dataclasses.fields(obj):
        if f.metadata.get("kind") == "number":
            value = getattr(obj, f.name)
            _number(value, f.name, f.metadata, _is_integer(f),
                    f"{type(obj).__name__}.{f.name} = {value!r}", InputError)


def to_toml(data: Mapping[str, Any]) -> str:
    """TOML text of a dict of scalars and one level of tables (what these configs hold)."""
    lines = []
    for key, value in data.items():
        if isinstance(value, Mapping):
            lines.append(f"\n[{key}]")
            lines.extend(f"{k} = {toml_value(v)}" for k, v in value.items())
        else:
            lines.append(f"{key} = {toml_value(value)}")
    return "\n".join(lines).lstrip() + "\n"


def toml_value(value: Any) -> str:
    """One value as TOML writes it (strings quoted and escaped)."""
    if isinstance(value, str):
        return '"' + value.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(toml_value(v) for v in value) + "]"
    return repr(value)
