"""`python -m lego SUBCOMMAND ...`: the one command-line entry.

Each subcommand lives in its own module, which provides `register(subparsers)`; modules keep
their heavy imports (torch, ...) inside the handler so that `--help` stays fast. Errors derived
from `lego.base.errors.LegoError` become one line on stderr and the exit status they carry
(2: usage, 1: bad data, or no room to write a file: a full disk, a quota, the file-size limit); argparse's own
usage errors exit with 2 as well.
"""

from __future__ import annotations

import argparse
import errno
import importlib
import os
import signal
import sys
import threading

from lego.base.errors import DataError, LegoError

COMMAND_MODULES = (
    "lego.commands.info",
    "lego.commands.data",
    "lego.commands.train",
    "lego.commands.evaluate",
    "lego.commands.predict",
    "lego.commands.sweep",
    "lego.commands.import_official",
    "lego.commands.stem",
    "lego.commands.job",
    "lego.commands.confirm",
)


def add_config_args(parser: argparse.ArgumentParser, *, preset_required: bool = True) -> None:
    """--preset NAME and repeatable --set key=value: the override mechanism every command shares."""
    from lego.base.presets import PRESETS

    parser.add_argument("--preset", required=preset_required, metavar="NAME",
                        help=f"configuration preset: {', '.join(PRESETS)}")
    parser.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                        help="override a config field (repeatable), e.g. --set n_queries=6")


def add_expected_config_args(parser: argparse.ArgumentParser) -> None:
    """--preset NAME [--set key=value ...] naming the config a checkpoint must match (its model fields)."""
    parser.add_argument("--preset", default=None, metavar="NAME",
                        help="fail unless the checkpoint has this preset's architecture (its model fields)")
    parser.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                        help="with --preset: overrides of the expected config (repeatable)")


def expected_config_from_args(args: argparse.Namespace) -> tuple[str | None, list[str]]:
    """(preset or None, overrides) of `add_expected_config_args`; --set without --preset is a usage error."""
    from lego.base.errors import UsageError

    if args.overrides and not args.preset:
        raise UsageError("--set: only meaningful with --preset (the expected config)")
    return args.preset, list(args.overrides)


def config_from_args(args: argparse.Namespace):
    from lego.base.presets import resolve

    return resolve(args.preset, args.overrides)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="python -m lego", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name in COMMAND_MODULES:
        importlib.import_module(name).register(sub)
    return parser


class _Stops:
    """SIGINT and SIGTERM while a command starts (its modules load: a job's imports take a second or more, torch,
    Lightning, ...) end the process with one line and 128 + the signal, not a KeyboardInterrupt traceback of whichever
    import it interrupted. Once the command runs, SIGINT is Python's KeyboardInterrupt again (`main` makes it one
    line), and a SIGTERM that no handler of the command's takes (a training installs its own) ends it with one line
    naming the command, where it used to end it in silence. A signal this process ignores (a sweep started with `&`)
    stays ignored. Only in the main thread; the handlers are restored when `main` returns."""

    def __init__(self):
        self.command: str | None = None
        self.previous: dict[int, object] = {}

    def __enter__(self) -> "_Stops":
        if threading.current_thread() is threading.main_thread():
            for signum in (signal.SIGINT, signal.SIGTERM):
                if signal.getsignal(signum) is not signal.SIG_IGN:
                    self.previous[signum] = signal.signal(signum, self.stop)
        return self

    def started(self, command: str) -> None:
        self.command = command
        if signal.SIGINT in self.previous:
            signal.signal(signal.SIGINT, self.previous.pop(signal.SIGINT))

    def stop(self, signum, frame) -> None:
        if self.command is None:
            line = f"python -m lego: stopped by signal {signum} while starting (loading its modules); nothing was done"
        else:
            line = (f"python -m lego {self.command}: stopped by signal {signum} ({signal.Signals(signum).name}); what it "
                    "was doing is not done")
        os.write(2, (line + "\n").encode())
        os._exit(128 + signum)

    def __exit__(self, *exc) -> None:
        for signum, handler in self.previous.items():
            signal.signal(signum, handler)


def main(argv: list[str] | None = None) -> int:
    with _Stops() as stops:
        parser = build_parser()
        args = parser.parse_args(argv)
        relative_to_working_directory(args)
        stops.started(args.command)
        return _run(args)


PATH_OPTIONS = ("results", "out", "data", "models", "stems", "experiment", "tutorials", "confirmation", "root", "ckpt",
                "checkpoint", "images")  # the options and arguments that name files or folders
NOT_PATHS = {"auto", ""}  # --confirmation's words


def relative_to_working_directory(args: argparse.Namespace) -> None:
    """Every path on the command line means the working directory, in every command: made absolute here where the
    command runs elsewhere than the project root (the library takes a relative path from the root, `project_path`)."""
    from lego.base.paths import cli_path

    for name in PATH_OPTIONS:
        value = getattr(args, name, None)
        if isinstance(value, str) and value not in NOT_PATHS:
            setattr(args, name, cli_path(value))
        elif isinstance(value, list) and all(isinstance(v, str) for v in value):
            setattr(args, name, [cli_path(v) for v in value])


def _run(args: argparse.Namespace) -> int:
    try:
        return int(args.func(args) or 0)
    except LegoError as err:
        print(f"python -m lego {args.command}: error: {err}", file=sys.stderr)
        return err.exit_code
    except OSError as err:  # a write that found no room outside lego.base.atomic (which names its file itself)
        from lego.base.atomic import write_failure

        failure = write_failure(err.filename or "a file", err) or permission_failure(err)
        if failure is None:
            raise
        print(f"python -m lego {args.command}: error: {failure}", file=sys.stderr)
        return failure.exit_code
    except KeyboardInterrupt:
        print(f"python -m lego {args.command}: interrupted", file=sys.stderr)
        return 130
    except (ImportError, MemoryError) as err:  # e.g. torch's libraries under `ulimit -v`: one line, not 17
        print(f"python -m lego {args.command}: error: {startup_failure(err)}", file=sys.stderr)
        return 1


def permission_failure(err: OSError) -> LegoError | None:
    """One line for a file or folder this process may not use (a read-only mount, a folder of another user), which
    a check before the work did not catch (it became read-only while the command ran); None for any other error."""
    if err.errno not in (errno.EROFS, errno.EACCES, errno.EPERM) or not err.filename:
        return None
    return DataError(f"{err.filename}: {err.strerror or err}; expected a file or folder this user may write (nothing "
                     "half-written was left in its place)")


def startup_failure(err: ImportError | MemoryError) -> str:
    """One line for a library that could not be loaded or memory that could not be had."""
    text = (str(err).strip().splitlines() or [type(err).__name__])[0][:200]
    if isinstance(err, MemoryError) or "map segment" in text or "cannot allocate memory" in text.lower():
        return (f"out of memory while loading ({text}); expected more memory or address space for this process "
                "(torch alone maps a few GB: check `ulimit -v` and the job's memory limit)")
    return f"cannot import {err.name or 'a module'} ({text}); expected the project's environment (`make test` installs it)"


if __name__ == "__main__":
    sys.exit(main())
