"""Frozen dataclasses built from TOML tables, with errors that name the field.

:func:`build` walks a dataclass's fields: unknown keys, missing keys, wrong
types and values outside the bounds in a field's metadata (``gt``, ``ge``,
``le``, ``lt``) each raise :class:`ScenarioError` naming the dotted path.
Per-field checks beyond types live in the dataclasses' ``__post_init__`` and
raise ``ValueError``, which is rewrapped with the table's path.
"""

from __future__ import annotations

import dataclasses
import math
import types
import typing
from typing import Any, Literal, get_args, get_origin

from wbloc.errors import ScenarioError

_BOUNDS = {"gt": (lambda v, b: v > b, ">"), "ge": (lambda v, b: v >= b, ">="),
           "lt": (lambda v, b: v < b, "<"), "le": (lambda v, b: v <= b, "<=")}


def bounded(default: Any = dataclasses.MISSING, **bounds: float) -> Any:
    """A dataclass field with numeric bounds, e.g. ``bounded(0.5, gt=0, le=1)``."""
    return dataclasses.field(default=default, metadata=bounds)


def build(cls: type, data: Any, where: str) -> Any:
    """Build dataclass ``cls`` from a TOML table found at dotted path ``where``."""
    if not isinstance(data, dict):
        raise ScenarioError(f"{where}: expected a table, got {_kind(data)}")
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    unknown = sorted(set(data) - set(fields))
    if unknown:
        raise ScenarioError(f"{where}.{unknown[0]}: unknown key (allowed: {', '.join(fields)})")
    hints = typing.get_type_hints(cls)
    kwargs = {}
    for name, f in fields.items():
        path = f"{where}.{name}"
        if name not in data:
            if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
                raise ScenarioError(f"{path}: missing (required)")
            continue
        value = _convert(hints[name], data[name], path)
        for key, bound in f.metadata.items():
            ok, sym = _BOUNDS[key]
            if value is not None and not ok(value, bound):
                raise ScenarioError(f"{path}: must be {sym} {bound}, got {value}")
        kwargs[name] = value
    try:
        return cls(**kwargs)
    except ValueError as exc:
        if isinstance(exc, ScenarioError):
            raise
        raise ScenarioError(f"{where}: {exc}") from None


def _kind(value: Any) -> str:
    return {bool: "a boolean", int: "an integer", float: "a number", str: "a string",
            list: "an array", dict: "a table"}.get(type(value), type(value).__name__)


def _convert(hint: Any, value: Any, path: str) -> Any:
    origin = get_origin(hint)
    if origin in (typing.Union, types.UnionType):
        options = get_args(hint)
        if value is None and type(None) in options:
            return None
        (inner,) = [o for o in options if o is not type(None)]
        return _convert(inner, value, path)
    if origin is Literal:
        allowed = get_args(hint)
        if value not in allowed:
            raise ScenarioError(f"{path}: must be one of {', '.join(map(repr, allowed))}, got {value!r}")
        return value
    if origin is tuple:
        args = get_args(hint)
        if not isinstance(value, list):
            raise ScenarioError(f"{path}: expected an array, got {_kind(value)}")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_convert(args[0], v, f"{path}[{i}]") for i, v in enumerate(value))
        if len(value) != len(args):
            raise ScenarioError(f"{path}: expected {len(args)} values, got {len(value)}")
        return tuple(_convert(a, v, f"{path}[{i}]") for i, (a, v) in enumerate(zip(args, value)))
    if dataclasses.is_dataclass(hint):
        return build(hint, value, path)
    if hint is bool:
        if not isinstance(value, bool):
            raise ScenarioError(f"{path}: expected true or false, got {_kind(value)}")
        return value
    if hint is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ScenarioError(f"{path}: expected an integer, got {_kind(value)}")
        return value
    if hint is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ScenarioError(f"{path}: expected a number, got {_kind(value)}")
        if not math.isfinite(value):
            raise ScenarioError(f"{path}: must be a finite number, got {value}")
        return float(value)
    if hint is str:
        if not isinstance(value, str):
            raise ScenarioError(f"{path}: expected a string, got {_kind(value)}")
        return value
    raise TypeError(f"unsupported field type {hint!r} at {path}")
