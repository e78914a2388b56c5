"""Worker processes forked by lego's pools (the F-score pool, `data synth`'s): a clean slate, and never orphans.

A forked worker inherits its parent's signal handlers. Inside a sweep, or in a kernel or test process that
has run one, SIGTERM may be routed to a handler that raises KeyboardInterrupt; a pool's `terminate()`
(which sends SIGTERM) then interrupts its workers at random points, e.g. in their exit handlers, instead of
ending them, and the pool can wait for them forever. So a worker gets the default SIGTERM back.

A worker must also end with its parent: when `eval` is killed (SIGTERM, SIGKILL, a SLURM time limit), its
workers would otherwise live on with PPID 1, blocked on a queue nobody writes, holding the parent's stdout
(`eval ... | cat` would never end). On Linux each worker asks the kernel for SIGKILL when its parent dies
(prctl PR_SET_PDEATHSIG), then checks that the parent is still there (it may have died before the request).
Ctrl-C in a terminal reaches every process of the foreground group: workers ignore SIGINT, so only the parent
reacts (and stops them), and no worker prints a KeyboardInterrupt traceback.
"""

from __future__ import annotations

import os
import signal
import sys

PR_SET_PDEATHSIG = 1  # <linux/prctl.h>


def die_with_parent(parent_pid: int | None, signum: int = signal.SIGKILL) -> None:
    """`signum` (default SIGKILL) to this process when its parent dies (Linux; elsewhere nothing), and exit now if
    it already has. `parent_pid`: the parent's pid as the parent saw it (os.getpid() there), None to skip the check."""
    if sys.platform.startswith("linux"):
        try:
            import ctypes

            libc = ctypes.CDLL(None, use_errno=True)
            libc.prctl(PR_SET_PDEATHSIG, int(signum), 0, 0, 0)
        except (OSError, AttributeError):  # no libc prctl (a static or unusual build): best effort
            pass
    if parent_pid is not None and os.getppid() != parent_pid:  # the parent died before prctl took effect
        os._exit(1)


def init_worker(parent_pid: int | None = None) -> None:
    """Pool initializer (initargs=(os.getpid(),)): SIGTERM ends the worker (the default action), whatever the
    parent installed; SIGINT is ignored (the parent handles Ctrl-C); the worker dies with its parent."""
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    die_with_parent(parent_pid)
