"""Worker processes forked by lego's pools start from a clean slate (used by the F-score pool).

A forked worker inherits its parent's signal handlers. Inside a sweep, or in a kernel or test
process that has run one, SIGTERM may be routed to a handler that raises KeyboardInterrupt; a
pool's `terminate()` (which sends SIGTERM) then interrupts its workers at random points, e.g. in
their exit handlers, instead of ending them, and the pool can wait for them forever.
"""

from __future__ import annotations

import signal


def init_worker() -> None:
    """Pool initializer: SIGTERM ends the worker (the default action), whatever the parent installed."""
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
