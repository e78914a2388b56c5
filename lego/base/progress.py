"""Progress that a log file can hold.

On a terminal, `progress(...)` is a tqdm bar redrawn in place. Where stderr is not a terminal (a log file, a
pipe, `sbatch`'s output, a notebook's captured stream) a redrawn bar becomes thousands of carriage-return
updates on one line; there it is `Lines`: one plain line at every LINE_PERCENT percent of the total (and at the
end), e.g. "synth: 40% (208/520 obj, 12 s)"; with no known total, none.
"""

from __future__ import annotations

import sys
import time
from typing import Iterable, Iterator, TextIO

LINE_PERCENT = 10


def is_terminal(stream: TextIO | None = None) -> bool:
    stream = sys.stderr if stream is None else stream
    try:
        return bool(stream.isatty())
    except (AttributeError, ValueError):  # closed, or a stand-in without isatty
        return False


class Lines:
    """A tqdm-like counter (iterate, update, close, `with`) that prints one line per LINE_PERCENT percent."""

    def __init__(self, iterable: Iterable | None = None, *, total: int | None = None, desc: str = "", unit: str = "it",
                 file: TextIO | None = None, initial: int = 0, postfix=None):
        if total is None and iterable is not None and hasattr(iterable, "__len__"):
            total = len(iterable)
        self.iterable, self.total, self.desc, self.unit = iterable, total, desc, unit
        self.file, self.postfix = file, postfix  # postfix: a callable giving text to add to each line (e.g. a loss)
        self.n, self._start = initial, time.monotonic()
        self._last = (min(100, initial * 100 // total) // LINE_PERCENT) if total and initial else -1

    def __iter__(self) -> Iterator:
        for item in self.iterable:
            yield item
            self.update()
        self.close()

    def __enter__(self) -> "Lines":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def update(self, n: int = 1) -> None:
        self.n += n
        if not self.total:
            return
        step = min(100, self.n * 100 // self.total) // LINE_PERCENT
        if step > self._last and (step > 0 or self.n >= self.total):
            self._last = step
            self._print()

    def close(self) -> None:
        if self.total and self.n < self.total and self._last >= 0:
            self._print()  # ended early: say where

    def _print(self) -> None:
        pct = self.n * 100 // self.total if self.total else 0
        out = self.file if self.file is not None else sys.stderr
        extra = self.postfix() if self.postfix is not None else ""
        print(f"{self.desc}: {pct}% ({self.n}/{self.total} {self.unit}, {time.monotonic() - self._start:.0f} s)"
              + (f" {extra}" if extra else ""), file=out, flush=True)


def progress(iterable: Iterable | None = None, *, total: int | None = None, desc: str = "", unit: str = "it",
             enabled: bool = True):
    """A tqdm bar on a terminal, `Lines` elsewhere, or a silent pass-through when not `enabled`."""
    if not enabled:
        from tqdm import tqdm

        return tqdm(iterable, total=total, disable=True)
    if is_terminal():
        from tqdm import tqdm

        return tqdm(iterable, total=total, desc=desc, unit=unit)
    return Lines(iterable, total=total, desc=desc, unit=unit)
