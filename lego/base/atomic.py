"""Files that several processes share: atomic writes, tolerant JSON reads, and an advisory lock.

Atomic writes put a temporary file beside the target, then rename it into place: a reader (or a
run killed midway) sees either the old file or the new one, never half of one.
"""

from __future__ import annotations

import contextlib
import errno
import json
import os
import threading
from contextlib import contextmanager
from pathlib import Path
from typing import Any, Iterator

from lego.base.errors import WriteError

# errors that mean "no room for this file", and how a message says them
NO_ROOM = {errno.ENOSPC: "no space left on the device", errno.EFBIG: "larger than the file-size limit (ulimit -f)",
           errno.EDQUOT: "the disk quota is exceeded"}
REFUSED = (errno.EROFS, errno.EACCES, errno.EPERM)  # a folder that refuses the write: read-only, or another user's
# torch.save reports a failed write of its zip container as a RuntimeError without an errno
TORCH_WRITE_FAILED = ("PytorchStreamWriter failed", "inline_container", "file write failed", "unexpected pos")


def _room_problem() -> str | None:
    """A guess at why a write failed without an errno: a file-size limit in force."""
    try:
        import resource
    except ImportError:
        return None
    soft, _ = resource.getrlimit(resource.RLIMIT_FSIZE)
    return None if soft == resource.RLIM_INFINITY else f"the file-size limit (ulimit -f) is {soft} bytes"


def write_failure(path: str | os.PathLike, err: BaseException) -> WriteError | None:
    """The one-line WriteError for a write of `path` that failed with `err` for want of room, else None."""
    if isinstance(err, OSError) and err.errno in NO_ROOM:
        why = NO_ROOM[err.errno]
    elif isinstance(err, RuntimeError) and any(text in str(err) for text in TORCH_WRITE_FAILED):
        why = _room_problem() or "the disk is full, or a quota or file-size limit was reached"
    else:
        return None
    return WriteError(f"{path}: cannot be written ({why}); expected room for it: free disk space, or raise the "
                      "quota or `ulimit -f`, then run the command again (nothing half-written was left)")


def refused_failure(path: str | os.PathLike, err: BaseException) -> WriteError | None:
    """The one-line WriteError for a write of `path` that its folder refused (read-only, another user's), else None."""
    if not (isinstance(err, OSError) and err.errno in REFUSED):
        return None
    return WriteError(f"{path}: cannot be written ({err.strerror or os.strerror(err.errno)}); expected a folder this "
                      "user may write (nothing half-written was left)")


@contextmanager
def atomic_path(path: str | os.PathLike) -> Iterator[Path]:
    """Yield a temporary path to write to; it replaces `path` when the block succeeds, else is removed.

    The temporary name keeps the suffix (so e.g. matplotlib infers the format) and is unique per
    process and thread, so concurrent writers never share one. A write that fails for want of room (a full
    disk, a quota, the file-size limit) or that its folder refuses (read-only) becomes one WriteError line naming
    `path`.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.stem}.{os.getpid()}.{threading.get_ident()}.tmp{path.suffix}")
    try:
        yield tmp
        os.replace(tmp, path)
    except (OSError, RuntimeError) as err:
        failure = write_failure(path, err) or refused_failure(path, err)
        if failure is None:
            raise
        raise failure from None
    finally:
        with contextlib.suppress(OSError):  # a read-only folder refuses the unlink too: keep the write's own error
            tmp.unlink(missing_ok=True)


def torch_save(obj: Any, path: str | os.PathLike) -> Path:
    """torch.save, atomically (a reader, or a run killed midway, sees the old file or the new one)."""
    import torch

    with atomic_path(path) as tmp:
        torch.save(obj, tmp)
    return Path(path)


def write_bytes(path: str | os.PathLike, data: bytes) -> Path:
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)
    return Path(path)


def write_text(path: str | os.PathLike, text: str) -> Path:
    with atomic_path(path) as tmp:
        tmp.write_text(text, encoding="utf-8")
    return Path(path)


def write_json(path: str | os.PathLike, data: Any) -> Path:
    """Indented, key-sorted JSON with a final newline."""
    return write_text(path, json.dumps(data, indent=2, sort_keys=True) + "\n")


def read_json(path: str | os.PathLike) -> dict[str, Any] | None:
    """The JSON object in `path`, or None when it is missing or unreadable (e.g. a run in progress)."""
    try:
        data = json.loads(Path(path).read_text())
    except (OSError, ValueError):
        return None
    return data if isinstance(data, dict) else None


@contextlib.contextmanager
def file_lock(path: str | os.PathLike):
    """An exclusive advisory lock (fcntl.flock) held for the block; other processes wait for it.
    The kernel releases it when its holder dies, so a killed process never leaves a stale lock."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "a+") as handle:
        try:
            import fcntl
        except ImportError:  # not POSIX: no cross-process lock, runs may train a shared model twice
            yield
            return
        fcntl.flock(handle, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(handle, fcntl.LOCK_UN)


def try_lock(path: str | os.PathLike):
    """An exclusive advisory lock (fcntl.flock) on `path` (created), taken without waiting: the open file, whose
    closing releases the lock (as does its holder's death, so a killed process never leaves a stale lock), or
    None when another process holds it. The holder's pid is written into the file (see `lock_holder`)."""
    path = Path(path)
    handle = open(path, "a+")
    try:
        import fcntl
    except ImportError:  # not POSIX: no cross-process lock
        return handle
    try:
        fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        handle.close()
        return None
    handle.seek(0)
    handle.truncate()
    handle.write(f"{os.getpid()}\n")
    handle.flush()
    return handle


def is_locked(path: str | os.PathLike) -> bool:
    """Whether another process holds `try_lock(path)` now; creates nothing."""
    try:
        handle = open(path)
    except OSError:
        return False
    with handle:
        try:
            import fcntl
        except ImportError:
            return False
        try:
            fcntl.flock(handle, fcntl.LOCK_SH | fcntl.LOCK_NB)
        except OSError:
            return True
        fcntl.flock(handle, fcntl.LOCK_UN)
        return False


def lock_holder(path: str | os.PathLike) -> str:
    """"pid N" of the process that last took `try_lock(path)`, or "another process"."""
    try:
        pid = Path(path).read_text().split()[0]
    except (OSError, IndexError):
        return "another process"
    return f"pid {pid}" if pid.isdigit() else "another process"
