"""The exception hierarchy shared by every Ariadne package.

`AriadneError` is the one base class; each package has its own subclass so a caller can
tell a perception problem from a planning one. The CLI prints any `AriadneError` as one
line; `InputError` (and subclasses) means bad input and exits with code 2.
"""

from __future__ import annotations


class AriadneError(Exception):
    """Base of every error Ariadne raises on purpose."""


class InputError(AriadneError):
    """Bad input from a user: a file, a flag, a configuration value. CLI exit code 2."""


class PerceptionError(AriadneError):
    """A perception algorithm could not produce a result."""


class DataError(InputError, PerceptionError):
    """A dataset (log, bag, point cloud, map) is unreadable, empty or malformed."""
