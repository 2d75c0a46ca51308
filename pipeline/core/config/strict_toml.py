"""Strict TOML configuration machinery shared by the renderer's presets and the trainer's configs.

One place for what both need: reading a TOML file with errors that name it, the
``--set SECTION.KEY=VALUE`` parser, building a tree of frozen dataclasses from
``{section: {key: value}}`` tables with one error style, checked numbers, and writing
values back as TOML that reads back exactly. Every error is a :class:`ConfigError`
whose message starts with the file or flag and names the key as ``section.key``.
The field tables themselves stay with their owners (``pipeline/core/config/config.py``,
``train/config.py``); they pass a per-field converter.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
import typing

from ..base.runner import BadInput

__all__ = ["ConfigError", "read_toml", "parse_value", "parse_set", "apply_sets", "check_number", "sections",
           "field_values", "tables_to_dataclasses", "toml_value", "dump_tables"]


class ConfigError(BadInput):
    """A bad configuration file, key, value or flag; the message names which (exit status 2)."""


def read_toml(path, what: str = "preset") -> dict:
    """Parse a TOML file; a missing, unreadable, non-UTF-8 or invalid file is a ConfigError naming it."""
    try:
        with open(path, "rb") as fh:
            raw = fh.read()
    except FileNotFoundError:
        raise ConfigError(f"{path}: {what} file not found") from None
    except IsADirectoryError:
        raise ConfigError(f"{path}: is a folder, not a {what} file") from None
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read the {what} file ({exc.strerror or exc})") from None
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ConfigError(f"{path}: not UTF-8 text (byte {exc.start}); TOML files are UTF-8") from None
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: not valid TOML: {exc}") from None


def parse_value(raw: str):
    """A ``--set`` value: TOML syntax (``16``, ``[1, 2]``, ``"a b"``), else the bare text as a string."""
    try:
        return tomllib.loads(f"v = {raw}")["v"]
    except tomllib.TOMLDecodeError:
        return raw


def parse_set(item: str) -> tuple[str, str, object]:
    """``"section.key=value"`` -> (section, key, parsed value); ConfigError naming the flag."""
    key, sep, raw = item.partition("=")
    parts = key.strip().split(".")
    if not sep or len(parts) != 2 or not all(parts):
        raise ConfigError(f"--set {item!r}: expected SECTION.KEY=VALUE, e.g. --set render.samples=16")
    return parts[0], parts[1], parse_value(raw.strip())


def apply_sets(data: dict, items, top_cls, convert_field) -> dict:
    """Apply ``--set`` items to nested tables, each checked alone so an error names its flag.

    Args:
        data: ``{section: {key: value}}``, edited in place and returned.
        items: the ``--set`` strings.
        top_cls: the root dataclass (its fields are the sections).
        convert_field: as for :func:`tables_to_dataclasses`.
    """
    for item in items:
        section, key, value = parse_set(item)
        _field_value(top_cls, section, key, value, "--set", convert_field)
        data.setdefault(section, {})[key] = value
    return data


def check_number(v, integral: bool, where: str, lo=None, hi=None):
    """A TOML number as int or float, finite and within [lo, hi]; ConfigError naming ``where``."""
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise ConfigError(f"{where}: expected a number, got {type(v).__name__} {v!r}")
    if not math.isfinite(v):
        raise ConfigError(f"{where}: expected a finite number, got {v!r}")
    if integral and not (isinstance(v, int) or float(v).is_integer()):
        raise ConfigError(f"{where}: expected an integer, got {v!r}")
    v = int(v) if integral else float(v)
    if lo is not None and v < lo:
        raise ConfigError(f"{where}: {v} is below the minimum {lo}")
    if hi is not None and v > hi:
        raise ConfigError(f"{where}: {v} is above the maximum {hi}")
    return v


def sections(cls):
    """Class decorator for a configuration's root: a frozen dataclass whose fields are its
    sections, each annotated with its section dataclass (``bin: BinConfig``) and defaulting
    to that section's defaults, so a section is named once."""
    hints = typing.get_type_hints(cls)
    for name in cls.__dict__.get("__annotations__", {}):
        setattr(cls, name, dataclasses.field(default_factory=hints[name]))
    return dataclasses.dataclass(frozen=True)(cls)


def _sections(top_cls) -> dict:
    return typing.get_type_hints(top_cls)


def _field_value(top_cls, section: str, key: str, value, source: str, convert_field):
    """One value checked against its field; errors read ``{source}: section.key: ...``
    (``--set section.key: ...`` for a flag)."""
    sections = _sections(top_cls)
    sep = " " if source.startswith("--") else ": "
    if section not in sections:
        raise ConfigError(f"{source}{sep}{section}.{key}: unknown section [{section}] "
                          f"(expected one of {', '.join(sections)})")
    where = f"{source}{sep}{section}.{key}"
    return field_values({key: value}, sections[section], lambda _: where, convert_field, section)[key]


def field_values(values: dict, cls, where_key, convert_field, section: str = "") -> dict:
    """``{key: typed value}`` of one table for dataclass ``cls`` (a preset's section, a flat file
    such as a depth-sensor profile): every key must be a field of ``cls`` and every value pass
    ``convert_field`` (as for :func:`tables_to_dataclasses`); ``where_key(key)`` names a key in
    the errors, which read ``{where_key(key)}: ...``."""
    fields = {f.name: f for f in dataclasses.fields(cls)}
    hints = typing.get_type_hints(cls)
    out = {}
    for key, value in values.items():
        where = where_key(key)
        if key not in fields:
            raise ConfigError(f"{where}: unknown key (expected one of {', '.join(fields)})")
        out[key] = convert_field(value, hints[key], fields[key], where, section, key)
    return out


def tables_to_dataclasses(data, top_cls, source: str, convert_field):
    """Build ``top_cls`` (a dataclass of section dataclasses, :func:`sections`) from
    ``{section: {key: value}}``.

    Missing sections and keys keep their defaults; anything unknown or of the wrong kind is
    a ConfigError naming ``source`` and ``section.key``.

    Args:
        convert_field: ``(value, type hint, dataclasses.Field, where, section, key) -> value``,
            raising ConfigError(f"{where}: ...") for a bad value.
    """
    sections = _sections(top_cls)
    if not isinstance(data, dict):
        raise ConfigError(f"{source}: expected a table of sections, got {type(data).__name__}")
    built = {}
    for name, values in data.items():
        if name not in sections:
            if isinstance(values, dict):
                raise ConfigError(f"{source}: unknown section [{name}] (expected one of {', '.join(sections)})")
            raise ConfigError(f"{source}: unknown top-level key '{name}'; every setting belongs in a section "
                              f"({', '.join(f'[{s}]' for s in sections)})")
        if not isinstance(values, dict):
            raise ConfigError(f"{source}: {name} must be a table [{name}], got {type(values).__name__}")
        kwargs = {key: _field_value(top_cls, name, key, value, source, convert_field)
                  for key, value in values.items()}
        built[name] = sections[name](**kwargs)
    return top_cls(**built)


def toml_value(v) -> str:
    """One value as TOML text that ``tomllib`` reads back equal (strings escaped, floats exact)."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, str):
        out = []
        for ch in v:
            if ch == "\\":
                out.append("\\\\")
            elif ch == '"':
                out.append('\\"')
            elif ord(ch) < 0x20 or ord(ch) == 0x7F:  # newlines, tabs, control characters
                out.append(f"\\u{ord(ch):04x}")
            else:
                out.append(ch)
        return '"' + "".join(out) + '"'
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(toml_value(x) for x in v) + "]"
    raise TypeError(f"cannot write {type(v).__name__} to TOML")


def dump_tables(data: dict, docs: dict | None = None, header: str = "") -> str:
    """TOML text of ``{section: {key: value}}``; ``docs[(section, key)]`` becomes a trailing comment."""
    lines = [f"# {line}" for line in header.splitlines()]
    for section, values in data.items():
        lines.append(f"\n[{section}]")
        for key, value in values.items():
            doc = (docs or {}).get((section, key))
            lines.append(f"{key} = {toml_value(value)}" + (f"  # {doc}" if doc else ""))
    return "\n".join(lines).lstrip("\n") + "\n"
