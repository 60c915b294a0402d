"""Errors a user can cause: the CLI prints them as one line and exits non-zero."""
from __future__ import annotations


class AmotError(Exception):
    """A user-facing error (bad input, missing file, bad config): printed without a traceback."""

    exit_code = 2


class InputFormatError(AmotError, ValueError):
    """A malformed input file; the message names the file and, where known, the line."""


class ConfigError(AmotError, ValueError):
    """A bad configuration value (tracker config key, size option ...), naming the key."""
