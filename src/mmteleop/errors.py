"""The exception tree of mmteleop.

Every error the package raises on purpose derives from :class:`MMTeleopError`, so a
caller can catch the package's errors without catching programming bugs. Messages name
the bad field or argument, the value, and the expected form; the templates are module
constants so tests can match them word for word.
"""

from __future__ import annotations

from typing import Any


class MMTeleopError(Exception):
    """Root of every error mmteleop raises on purpose."""


class ModelError(MMTeleopError, ValueError):
    """A robot description (TOML) is missing a field or holds a bad value.

    Attributes:
        field: Dotted path of the offending field, e.g. ``"arm.link_mass[2]"``.
        value: The value found (``None`` when missing).
    """

    def __init__(self, field: str, message: str, value: Any = None) -> None:
        self.field = field
        self.value = value
        self._args = (field, message, value)
        super().__init__(f"robot model field '{field}': {message}")

    def __reduce__(self):  # type: ignore[no-untyped-def]
        # picklable, so an error in a worker process reaches the parent intact
        return (type(self), self._args)


class InvalidInputError(MMTeleopError, ValueError):
    """An argument has the wrong shape, a non-finite entry, or is out of range.

    Attributes:
        argument: Name of the argument.
        expected: The expected form, in words.
    """

    def __init__(self, argument: str, expected: str, got: str) -> None:
        self.argument = argument
        self.expected = expected
        self._args = (argument, expected, got)
        super().__init__(f"argument '{argument}': expected {expected}; got {got}")

    def __reduce__(self):  # type: ignore[no-untyped-def]
        return (type(self), self._args)


class ConfigError(MMTeleopError, ValueError):
    """A run configuration has an unknown key, a wrong type or an out-of-range value.

    Attributes:
        key: Dotted key of the offending entry, e.g. ``"master.k3"``.
    """

    def __init__(self, key: str, message: str) -> None:
        self.key = key
        self._args = (key, message)
        super().__init__(f"configuration '{key}': {message}")

    def __reduce__(self):  # type: ignore[no-untyped-def]
        return (type(self), self._args)
