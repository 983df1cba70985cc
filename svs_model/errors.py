"""The one exception type users see: a single line that names what is wrong."""

from __future__ import annotations


class SVSError(Exception):
    """A user-facing error. The CLI prints ``error: <message>`` and exits with code 2.

    Messages name the offending file (or tensor, or option) and say what was expected,
    e.g. ``SVSError(f"{path}: PFM header must be 'PF' or 'Pf', got {header!r}")``.
    """
