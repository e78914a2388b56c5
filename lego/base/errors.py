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
    """A signal stopped the command (SIGINT: Ctrl-C; SIGTERM: `kill`, SLURM's time limit, preemption, scancel);
    the message says where it stopped, what was kept and how to go on.

    `exit_code` is 128 + the signal's number, what a shell reports for a process that signal ended (130 for
    SIGINT, 143 for SIGTERM). `lego.engine.train.fit` raises it (it never returns from a stopped training), with
    `step` (the optimizer steps done; None: stopped before the first), `checkpoint` (the last checkpoint's
    path, None before the first one), `checkpoint_step` (its step) and `changed` (False: stopped before any
    file was written) set.
    """

    exit_code = 130  # 128 + SIGINT, what a shell reports for a process ended by Ctrl-C

    def __init__(self, message: str, *, signum: int = 2, step: int | None = None, checkpoint=None,
                 checkpoint_step: int | None = None, changed: bool = True):
        super().__init__(message)
        self.signum, self.exit_code = int(signum), 128 + int(signum)
        self.step, self.checkpoint, self.checkpoint_step = step, checkpoint, checkpoint_step
        self.changed = changed  # False: stopped before anything was written



class Busy(LegoError):
    """Another process holds what this command would write (a run folder's lock); exit status 1."""

    exit_code = 1


class WriteError(LegoError):
    """A file could not be written for want of room (a full disk, a quota, the file-size limit); exit status 1.
    Nothing half-written is left in its place (`lego.base.atomic`)."""

    exit_code = 1
