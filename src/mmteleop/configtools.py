"""Validated configuration dataclasses: one small mechanism every layer shares.

Each layer declares its options as a frozen dataclass with defaults (and a docstring
that says what each means and why the default). :func:`from_dict` builds one from a
parsed TOML table, refusing unknown keys, wrong types and (through the dataclass'
``validate`` method, if any) out-of-range values, with a :class:`ConfigError` naming the
dotted key. :func:`to_dict` is the inverse, for writing the exact configuration a run
used. :func:`apply_override` applies a ``key=value`` string from the command line.
"""

from __future__ import annotations

import dataclasses
import math
import types
import typing
from typing import Any, Literal, TypeVar, get_args, get_origin, get_type_hints

from mmteleop.errors import ConfigError

T = TypeVar("T")

MSG_UNKNOWN = "unknown key; valid keys here: {valid}"
MSG_TYPE = "expected {expected}, got {value!r}"
MSG_CHOICE = "expected one of {choices}, got {value!r}"


def _describe(tp: Any) -> str:
    origin = get_origin(tp)
    if origin is Literal:
        return "one of " + ", ".join(repr(a) for a in get_args(tp))
    if origin in (tuple,):
        args = get_args(tp)
        if len(args) == 2 and args[1] is Ellipsis:
            return f"a list of {_describe(args[0])}"
        return f"a list of {len(args)} values"
    if origin in (typing.Union, types.UnionType):
        return " or ".join(_describe(a) for a in get_args(tp))
    if tp is type(None):
        return "nothing (omit the key)"
    if dataclasses.is_dataclass(tp):
        return "a table"
    return {float: "a finite number", int: "an integer", bool: "true or false", str: "a string"}.get(
        tp, str(tp)
    )


def _convert(tp: Any, value: Any, key: str) -> Any:
    origin = get_origin(tp)
    if dataclasses.is_dataclass(tp):
        if dataclasses.is_dataclass(value) and isinstance(value, tp):  # type: ignore[arg-type]
            return value
        if not isinstance(value, dict):
            raise ConfigError(key, MSG_TYPE.format(expected="a table", value=value))
        return from_dict(tp, value, prefix=key)  # type: ignore[arg-type]
    if origin is Literal:
        choices = get_args(tp)
        if value not in choices:
            raise ConfigError(key, MSG_CHOICE.format(choices=list(choices), value=value))
        return value
    if origin in (typing.Union, types.UnionType):
        args = get_args(tp)
        if value is None and type(None) in args:
            return None
        for a in (a for a in args if a is not type(None)):
            try:
                return _convert(a, value, key)
            except ConfigError:
                pass
        raise ConfigError(key, MSG_TYPE.format(expected=_describe(tp), value=value))
    if origin is tuple:
        args = get_args(tp)
        if len(args) == 2 and args[1] is Ellipsis and isinstance(value, list | tuple):
            args = (args[0],) * len(value)
        if not isinstance(value, list | tuple) or len(value) != len(args):
            raise ConfigError(key, MSG_TYPE.format(expected=_describe(tp), value=value))
        return tuple(_convert(a, v, f"{key}[{i}]") for i, (a, v) in enumerate(zip(args, value, strict=True)))
    if tp in (bool, int, float, str):
        # bool is an int to Python, never to a configuration; a float must be finite
        ok = isinstance(value, (int, float) if tp is float else tp) and (
            tp is bool or not isinstance(value, bool)
        )
        if not ok or (tp is float and not math.isfinite(value)):
            raise ConfigError(key, MSG_TYPE.format(expected=_describe(tp), value=value))
        return float(value) if tp is float else value
    return value


def from_dict(cls: type[T], data: dict[str, Any], prefix: str = "") -> T:
    """Build the dataclass ``cls`` from a table, checking every key and type.

    Missing keys take the dataclass default. After construction, ``obj.validate()`` is
    called if the class defines it (range checks that raise :class:`ConfigError`).

    Raises:
        ConfigError: Unknown key, wrong type, bad choice, or a failed range check.
    """
    if not isinstance(data, dict):
        raise ConfigError(prefix or "<root>", MSG_TYPE.format(expected="a table", value=data))
    hints = get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}  # type: ignore[arg-type]
    kwargs: dict[str, Any] = {}
    for k, v in data.items():
        key = f"{prefix}.{k}" if prefix else k
        if k not in fields:
            raise ConfigError(key, MSG_UNKNOWN.format(valid=sorted(fields)))
        kwargs[k] = _convert(hints[k], v, key)
    obj = cls(**kwargs)
    validate = getattr(obj, "validate", None)
    if callable(validate):
        try:
            validate()
        except ConfigError as e:
            if prefix and not e.key.startswith(prefix):
                raise ConfigError(f"{prefix}.{e.key}", str(e).split(": ", 1)[1]) from None
            raise
    return obj


def to_dict(obj: Any) -> dict[str, Any]:
    """A dataclass as plain tables (tuples as lists, ``None`` fields dropped) for TOML."""
    out: dict[str, Any] = {}
    for f in dataclasses.fields(obj):
        v = getattr(obj, f.name)
        if v is None:
            continue
        if dataclasses.is_dataclass(v):
            out[f.name] = to_dict(v)
        elif isinstance(v, tuple):
            out[f.name] = [to_dict(x) if dataclasses.is_dataclass(x) else x for x in v]
        else:
            out[f.name] = v
    return out


def parse_value(text: str) -> Any:
    """Parse a command-line value as TOML would (``1.5``, ``true``, ``"x"``, ``[1, 2]``).

    A bare word that is not valid TOML is taken as a string (``policy=ordered``).
    """
    import tomllib

    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text


def apply_override(data: dict[str, Any], assignment: str) -> None:
    """Apply ``"a.b.c=value"`` to nested tables ``data`` in place.

    Raises:
        ConfigError: The text has no ``=`` or an empty key.
    """
    if "=" not in assignment:
        raise ConfigError(assignment, "expected KEY=VALUE, e.g. master.k3=0.5")
    key, _, text = assignment.partition("=")
    key = key.strip()
    if not key:
        raise ConfigError(assignment, "expected KEY=VALUE with a non-empty key")
    parts = key.split(".")
    node = data
    for p in parts[:-1]:
        nxt = node.setdefault(p, {})
        if not isinstance(nxt, dict):
            raise ConfigError(key, f"'{p}' is a value, not a table")
        node = nxt
    node[parts[-1]] = parse_value(text.strip())


def require(cond: bool, key: str, message: str) -> None:
    """Raise :class:`ConfigError` for ``key`` unless ``cond``; for ``validate`` methods."""
    if not cond:
        raise ConfigError(key, message)
