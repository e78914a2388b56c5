"""The project's error types: each maps to one command-line exit status.

A message is always one line that names the file, field or value and says what was expected.
"""


class LegoError(Exception):
    """Base class; `exit_code` is what `python -m lego` exits with."""

    exit_code = 1


class UsageError(LegoError, ValueError):
    """Bad arguments or configuration (exit status 2)."""

    exit_code = 2


class ConfigError(UsageError):
    """A configuration field has a value the model cannot be built with (exit status 2)."""


class DataError(LegoError):
    """A data file or folder is missing, unreadable or malformed (exit status 1)."""

    exit_code = 1


class Interrupted(LegoError):
    """The user stopped the command (SIGINT, Ctrl-C); the message says what was kept and how to go on."""

    exit_code = 130  # 128 + SIGINT, what a shell reports for a process ended by Ctrl-C
