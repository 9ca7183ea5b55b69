"""One root exception for the project; each subclass also derives from the built-in it refines.

Messages follow one pattern: which field, what was expected, what was received.
"""

from __future__ import annotations


class GcsError(Exception):
    """Root of every error raised on purpose by ``gcs``."""


class ConfigError(GcsError, ValueError):
    """A configuration value is missing, of the wrong type, or out of range."""


class InputError(GcsError, ValueError):
    """An argument to a public function has the wrong shape, type or value."""


class DesignError(GcsError, ValueError):
    """A gain design could not be made or failed verification."""


class PlanningError(GcsError, ValueError):
    """No feasible (or no safe) path exists for the query."""


class LinkError(GcsError, ConnectionError):
    """A vehicle refused or did not answer a command; names the vehicle and the reason."""


class WaitTimeoutError(GcsError, TimeoutError):
    """Something the bridge waits for (a vehicle, an agent, a reply) did not come in time."""


class ProcessError(GcsError, ChildProcessError):
    """A child process the bridge starts (the vehicle pool, agents, a worker) did not start or died."""


class Shown(str):
    """A description of the received value that is printed as is (not quoted)."""


def describe(value: object) -> str:
    """Short, quoted description of a received value for error messages."""
    if isinstance(value, Shown):
        return str(value)
    text = repr(value)
    if len(text) > 60:
        text = text[:57] + "..."
    return f"{text} ({type(value).__name__})"


def expected(field: str, what: str, got: object) -> str:
    """Format the standard ``field: expected X, got Y`` message."""
    return f"{field}: expected {what}, got {describe(got)}"
