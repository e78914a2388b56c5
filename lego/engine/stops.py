"""How a training run stops on a signal: at a step boundary, with nothing half-written, and never as a success.

`lego.engine.train.fit` runs inside `StopSignals()`. SIGINT (Ctrl-C) and SIGTERM (`kill`, SLURM's time limit,
preemption, `scancel`) then act by where the run is:
  - in the training loop: Lightning is asked to stop after the current batch (its own SIGTERM path,
    `trainer.received_sigterm`, which ends in SIGTERMException), so no checkpoint is cut in half;
  - while files of the run folder are replaced (`hold()`): once they are whole;
  - before the loop (checks, data set-up): at once (KeyboardInterrupt).
A second signal stops at once wherever the run is. `fit` then raises `lego.base.errors.Interrupted` (exit status
128 + the signal: 130, 143) naming the step it stopped at and the last checkpoint; it never returns, so a
caller (`lego.jobs.model_cache.train_or_load`) cannot take a stopped run for a finished one. Once the loop has
ended (`finishing`), a signal waits for the final files: the run is then finished, and fit returns.
A signal that was ignored when fit started (SIGINT under nohup, or `cmd &` in a script) stays ignored.
Handlers can be set only in the main thread; elsewhere fit leaves signals alone.
"""

from __future__ import annotations

import contextlib
import signal
import threading
from typing import Any

SIGNALS = (signal.SIGINT, signal.SIGTERM)


class StopSignals:
    """Context manager: SIGINT and SIGTERM handled as the module docstring says; the previous handlers are
    put back on exit. `signum` is the first signal received (None: none)."""

    def __init__(self) -> None:
        self.signum: int | None = None
        self.trainer: Any = None  # set while the training loop runs (lego.engine.callbacks.SignalStop)
        self.step: int | None = None  # the optimizer steps done when the loop stopped (None: it never ran)
        self.changed = False  # the run folder has been changed (fit's checks have passed)
        self.finishing = False  # the loop has ended: the final files are being written
        self._holding = 0
        self._previous: dict[int, Any] = {}

    def __enter__(self) -> "StopSignals":
        if threading.current_thread() is threading.main_thread():
            for signum in SIGNALS:
                previous = signal.getsignal(signum)
                if previous is signal.SIG_IGN:
                    continue
                self._previous[signum] = previous
                signal.signal(signum, self._handle)
        return self

    def __exit__(self, *exc: object) -> None:
        for signum, previous in self._previous.items():
            signal.signal(signum, previous)
        self._previous = {}

    def _handle(self, signum: int, frame: object) -> None:
        first = self.signum is None
        if first:
            self.signum = signum
        if self.finishing or (first and self._holding):
            return  # acted on once the files are whole (`hold`), or not at all (the run has finished)
        if first and self.trainer is not None:
            # Lightning's own graceful stop: SIGTERMException after this batch (its handler, when it has one
            # installed for SIGTERM, has set this already)
            self.trainer._signal_connector.received_sigterm = True
            return
        raise KeyboardInterrupt

    @contextlib.contextmanager
    def hold(self):
        """A block that replaces files: a signal received inside takes effect (KeyboardInterrupt) at its end."""
        self._holding += 1
        try:
            yield
        finally:
            self._holding -= 1
        if self.signum is not None and not self._holding and not self.finishing:
            raise KeyboardInterrupt

    @property
    def name(self) -> str:
        return signal.Signals(self.signum).name if self.signum is not None else "a signal"
