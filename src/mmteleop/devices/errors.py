"""Errors of the device backends."""

from __future__ import annotations

from mmteleop.errors import MMTeleopError


class DeviceUnavailableError(MMTeleopError, RuntimeError):
    """A device backend cannot start: its library or hardware is missing.

    Attributes:
        backend: Name of the backend (``"phantom_omni"``).
    """

    def __init__(self, backend: str, message: str) -> None:
        self.backend = backend
        super().__init__(f"device '{backend}' unavailable: {message}")
