"""The one exception every protocol failure raises."""

from __future__ import annotations


class ProtocolError(ValueError):
    """A payload, key or message that fails validation; the message says why."""
