"""Errors raised by the core for bad user input."""

from __future__ import annotations

from pathlib import Path
from typing import TypeAlias

ConfigPath: TypeAlias = str | Path | None
"""The file a configuration came from, as ConfigError names it (None: not from a file)."""


class ConfigError(ValueError):
    """A configuration file is invalid: names the file, the field and the reason."""

    def __init__(self, path: ConfigPath, field: str, reason: str) -> None:
        self.path = str(path) if path is not None else "<config>"
        self.field = field
        self.reason = reason
        super().__init__(f"{self.path}: field '{field}': {reason}")
