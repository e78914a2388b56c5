"""One sweep per results folder, and a refusal that says who holds it.

Snakemake refuses a second scheduler on the same outputs with a four-line LockException that advises `--unlock`,
the same whether the other sweep is alive or was killed (following it while one is alive puts two schedulers on
one folder). So the front takes a lock of its own first (`take`: fcntl.flock, released by the kernel when its
holder dies, holding the holder's pid): a second sweep of the same results folder is one line naming the
running one's pid, refused before Snakemake starts or the run record is written. Holding it, the front knows that
no sweep of this folder is alive, so the Snakemake locks that name files in the folder were left by a killed
one and are removed (Snakemake's own `--unlock` removes every lock, those of sweeps of other folders too).
"""

from __future__ import annotations

import contextlib
import hashlib
import os
from pathlib import Path
from typing import IO, Iterator

from lego.base import atomic
from lego.base.errors import Busy
from lego.base.paths import project_path, project_root

LOCKS = Path(".snakemake") / "lego-locks"  # ours, beside Snakemake's .snakemake/locks
ENGINE_LOCKS = Path(".snakemake") / "locks"


def lock_path(results: str | os.PathLike) -> Path:
    """The lock file of a results folder (named by its absolute path)."""
    target = str(project_path(results).resolve())
    return project_root() / LOCKS / f"{hashlib.sha256(target.encode()).hexdigest()[:16]}.lock"


def take(results: str | os.PathLike, option: str = "--results") -> IO:
    """The lock of the sweep of `results` (the open file: closing it, or this process's death, releases it), after
    removing the engine locks a killed sweep of `results` left; Busy (one line: the holder's pid, what to do)
    when a running sweep holds it. `option`: how the folder was given (--models for a models folder)."""
    path = lock_path(results)
    path.parent.mkdir(parents=True, exist_ok=True)
    handle = atomic.try_lock(path)
    if handle is None:
        holder = atomic.lock_holder(path)
        stop = f"kill -INT {holder.split()[-1]}" if holder.startswith("pid ") else "stop it"
        raise Busy(f"{option} {results}: another sweep ({holder}, running) writes this folder (lock {path}); "
                   f"expected one sweep per folder: wait for it to end, or stop it ({stop}), then run the "
                   "command again")
    for stale in stale_engine_locks(results):
        stale.unlink(missing_ok=True)
        print(f"{option} {results}: removed {stale}, a lock that a stopped sweep of this folder left "
              "(no sweep of it is running)")
    return handle


@contextlib.contextmanager
def take_all(settings) -> Iterator[list[IO]]:
    """The locks of every folder a sweep writes that another sweep could write too: its results, models and stems
    folders (two sweeps into two results folders over one models folder would train the same model twice)."""
    held: list[IO] = []
    try:
        seen: set[Path] = set()
        for option, folder in (("--results", settings.results), ("--models", settings.models),
                               ("--stems", settings.stems)):
            if project_path(folder).resolve() not in seen:
                seen.add(project_path(folder).resolve())
                held.append(take(folder, option))
        yield held
    finally:
        for handle in held:
            handle.close()


def stale_engine_locks(results: str | os.PathLike) -> list[Path]:
    """Snakemake's lock files that name a file in `results` (call it holding `take`'s lock: then their sweep is
    gone)."""
    root = project_root()
    target = project_path(results).resolve()
    found = []
    for lock in sorted((root / ENGINE_LOCKS).glob("*.lock")):
        try:
            names = lock.read_text().splitlines()
        except OSError:
            continue
        if any(_inside(project_path(name).resolve(), target) for name in names if name.strip()):
            found.append(lock)
    return found


def _inside(path: Path, folder: Path) -> bool:
    return path == folder or folder in path.parents
