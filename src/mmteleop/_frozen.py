"""Fast construction of frozen dataclasses in the 1 kHz loop.

A frozen dataclass' ``__init__`` sets each field through ``object.__setattr__`` (to get
round its own ``__setattr__``), about 0.1 us a field: the ten messages and results a loop
tick builds cost several microseconds that way. :func:`maker` returns a function that
builds the same object (same class, same fields, defaults and default factories applied,
equal and hashing as one built by ``cls(...)``) by writing the instance ``__dict__``
directly, in field order. Only for plain dataclasses without ``__post_init__``,
``__slots__`` or keyword-only fields; :func:`maker` refuses others.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any, TypeVar

C = TypeVar("C")


def maker(cls: type[C]) -> Callable[..., C]:
    """Return a constructor of ``cls`` with the signature of its ``__init__``.

    Raises:
        TypeError: ``cls`` is not a dataclass this shortcut is exact for.
    """
    if not dataclasses.is_dataclass(cls) or hasattr(cls, "__post_init__") or "__slots__" in vars(cls):
        raise TypeError(f"{cls!r}: expected a plain dataclass (no __post_init__, no __slots__)")
    fields = [f for f in dataclasses.fields(cls) if f.init]
    if len(fields) != len(dataclasses.fields(cls)) or any(f.kw_only for f in fields):
        raise TypeError(f"{cls!r}: every field must be a positional __init__ argument")
    env: dict[str, Any] = {"_new": object.__new__, "_cls": cls}
    params, items = [], []
    for f in fields:
        if f.default is not dataclasses.MISSING:
            env[f"_d_{f.name}"] = f.default
            params.append(f"{f.name}=_d_{f.name}")
        elif f.default_factory is not dataclasses.MISSING:
            env[f"_f_{f.name}"] = f.default_factory
            env["_MISSING"] = dataclasses.MISSING
            params.append(f"{f.name}=_MISSING")
            items.append(f"    if {f.name} is _MISSING:\n        {f.name} = _f_{f.name}()\n")
        else:
            params.append(f.name)
    body = "".join(items)
    fill = "".join(f"    d[{f.name!r}] = {f.name}\n" for f in fields)
    head = f"def make({', '.join(params)}):\n"
    src = f"{head}{body}    o = _new(_cls)\n    d = o.__dict__\n{fill}    return o\n"
    exec(src, env)  # noqa: S102 - the same technique dataclasses uses for __init__
    fn = env["make"]
    fn.__doc__ = f"Build a {cls.__name__} (same result as {cls.__name__}(...))."
    return fn  # type: ignore[no-any-return]
