"""Typed, validated loading of TOML tables into frozen dataclasses.

One small mechanism serves every configuration file of the platform (robot description, world
files): each field is declared once, with its type, its unit and its allowed range, and loading
either returns a complete object or raises one `ConfigError` naming the file, the dotted key and
what was expected. Nothing half-loaded is ever returned. Unknown keys are errors too, because a
typo silently replaced by a default is the worst kind of configuration bug.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import tomllib
import types
import typing
from collections.abc import Mapping
from pathlib import Path
from typing import Any, TypeVar

from omnilab.errors import ConfigError

T = TypeVar("T")

_MISSING = dataclasses.MISSING


class FieldProblem(Exception):
    """Raised by a dataclass's `check()` to report a cross-field problem at a relative key."""

    def __init__(self, key: str, message: str):
        super().__init__(message)
        self.key = key
        self.message = message


def spec(
    default: Any = _MISSING,
    *,
    min: float | None = None,
    max: float | None = None,
    min_exclusive: bool = False,
    unit: str = "",
    doc: str = "",
    default_factory: Any = _MISSING,
) -> Any:
    """Declare a dataclass field with its unit and range (used by `load`)."""
    metadata = {"min": min, "max": max, "min_exclusive": min_exclusive, "unit": unit, "doc": doc}
    if default_factory is not _MISSING:
        return dataclasses.field(default_factory=default_factory, metadata=metadata)
    return dataclasses.field(default=default, metadata=metadata)


def read_toml(path: str | Path) -> dict[str, Any]:
    """Read a TOML file, turning a syntax error into a ConfigError that names the file."""
    path = Path(path)
    try:
        with path.open("rb") as handle:
            return tomllib.load(handle)
    except FileNotFoundError:
        raise ConfigError("file not found", source=path) from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"not valid TOML: {exc}", source=path) from None


def load(
    cls: type[T],
    data: Mapping[str, Any],
    *,
    source: str | Path | None,
    key: str = "",
    ignore_unknown: bool = False,
) -> T:
    """Build a `cls` dataclass from a TOML (or JSON) mapping, validating every field.

    `ignore_unknown`: leave keys the dataclass does not have alone instead of raising, for a
    wire record that a newer sender may extend (configuration files never do)."""
    return _load_dataclass(cls, data, source=source, key=key, ignore=ignore_unknown)


def _join(prefix: str, name: str | int) -> str:
    if isinstance(name, int):
        return f"{prefix}[{name}]"
    return f"{prefix}.{name}" if prefix else name


def _type_name(tp: Any) -> str:
    if tp is float:
        return "a number"
    if tp is int:
        return "an integer"
    if tp is str:
        return "a string"
    if tp is bool:
        return "true or false"
    if dataclasses.is_dataclass(tp):
        return "a table"
    origin = typing.get_origin(tp)
    if origin is tuple:
        return "an array"
    if origin is typing.Literal:
        return "one of " + ", ".join(repr(v) for v in typing.get_args(tp))
    return str(tp)


@functools.cache
def _shape(cls: Any) -> tuple[dict[str, Any], dict[str, dataclasses.Field[Any]]]:
    """A dataclass's resolved type hints and init fields: resolving the hints evaluates every
    annotation string, the most of a load's time for a record read five times a second."""
    return typing.get_type_hints(cls), {f.name: f for f in dataclasses.fields(cls) if f.init}


def _load_dataclass(
    cls: Any, data: Any, *, source: str | Path | None, key: str, ignore: bool = False
) -> Any:
    if not isinstance(data, Mapping):
        raise ConfigError(
            f"expected a table, got {_describe(data)}", source=source, key=key or None
        )
    hints, fields = _shape(cls)
    unknown = sorted(set(data) - set(fields))
    if unknown and not ignore:
        expected = f"expected one of: {', '.join(sorted(fields))}" if fields else "expected none"
        raise ConfigError(
            f"unknown key '{unknown[0]}'; {expected}",
            source=source,
            key=_join(key, unknown[0]),
        )
    values: dict[str, Any] = {}
    for name, field in fields.items():
        fkey = _join(key, name)
        if name not in data:
            if field.default is _MISSING and field.default_factory is _MISSING:
                raise ConfigError(
                    f"missing; expected {_type_name(hints[name])}", source=source, key=fkey
                )
            continue
        values[name] = _convert(
            hints[name], data[name], field.metadata, source=source, key=fkey, ignore=ignore
        )
    obj = cls(**values)
    check = getattr(obj, "check", None)
    if callable(check):
        try:
            check()
        except FieldProblem as problem:
            raise ConfigError(
                problem.message, source=source, key=_join(key, problem.key) if problem.key else key
            ) from None
    return obj


def _describe(value: Any) -> str:
    if isinstance(value, bool):
        return f"boolean {str(value).lower()}"
    if isinstance(value, str):
        return f"string {value!r}"
    if isinstance(value, Mapping):
        return "a table"
    if isinstance(value, list):
        return "an array"
    return f"{type(value).__name__} {value!r}"


def _convert(
    tp: Any, value: Any, meta: Mapping[str, Any], *, source: Any, key: str, ignore: bool = False
) -> Any:
    origin = typing.get_origin(tp)
    args = typing.get_args(tp)
    if origin in (typing.Union, types.UnionType):
        if value is None and type(None) in args:  # JSON's null (TOML has none)
            return None
        inner = [a for a in args if a is not type(None)]
        if len(inner) == 1:
            return _convert(inner[0], value, meta, source=source, key=key, ignore=ignore)
        raise TypeError(f"unsupported union at {key}")
    if dataclasses.is_dataclass(tp):
        return _load_dataclass(tp, value, source=source, key=key, ignore=ignore)
    if origin is tuple:
        if not isinstance(value, list):
            raise ConfigError(f"expected an array, got {_describe(value)}", source=source, key=key)
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(
                _convert(args[0], item, meta, source=source, key=_join(key, i), ignore=ignore)
                for i, item in enumerate(value)
            )
        if len(value) != len(args):
            raise ConfigError(
                f"expected an array of {len(args)} values, got {len(value)}",
                source=source,
                key=key,
            )
        return tuple(
            _convert(a, item, meta, source=source, key=_join(key, i))
            for i, (a, item) in enumerate(zip(args, value, strict=True))
        )
    if origin is typing.Literal:
        if value not in args:
            raise ConfigError(
                f"expected {_type_name(tp)}, got {_describe(value)}", source=source, key=key
            )
        return value
    if tp is bool:
        if not isinstance(value, bool):
            raise ConfigError(
                f"expected true or false, got {_describe(value)}", source=source, key=key
            )
        return value
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError(f"expected a string, got {_describe(value)}", source=source, key=key)
        return value
    if tp in (int, float):
        ok = isinstance(value, int) if tp is int else isinstance(value, (int, float))
        if isinstance(value, bool) or not ok:
            raise ConfigError(
                f"expected {_type_name(tp)}, got {_describe(value)}", source=source, key=key
            )
        number = tp(value)
        if tp is float and not math.isfinite(number):
            raise ConfigError(f"expected a finite number, got {value!r}", source=source, key=key)
        _check_range(number, meta, source=source, key=key)
        return number
    if tp is dict or origin is dict:
        if not isinstance(value, Mapping):
            raise ConfigError(f"expected a table, got {_describe(value)}", source=source, key=key)
        return dict(value)
    raise TypeError(f"unsupported field type {tp!r} at {key}")


def _check_range(number: float, meta: Mapping[str, Any], *, source: Any, key: str) -> None:
    lo, hi = meta.get("min"), meta.get("max")
    unit = f" {meta['unit']}" if meta.get("unit") else ""
    if lo is not None:
        if meta.get("min_exclusive") and not number > lo:
            raise ConfigError(
                f"must be greater than {lo}{unit}, got {number}", source=source, key=key
            )
        if number < lo:
            raise ConfigError(f"must be at least {lo}{unit}, got {number}", source=source, key=key)
    if hi is not None and number > hi:
        raise ConfigError(f"must be at most {hi}{unit}, got {number}", source=source, key=key)
