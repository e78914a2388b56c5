"""Snakemake for a SLURM sweep: `python -m lego.commands.slurm_engine SNAKEMAKE-ARGS...` is `python -m snakemake
SNAKEMAKE-ARGS...` whose wait between two status checks of the SLURM jobs is bounded and ends at a stop.

Why: snakemake-executor-plugin-slurm (2.8.0) lengthens that wait by 10 s after every status check that finds no job
finished, up to 180 s, hard-coded (`--seconds-between-status-checks` counts only until its first check; its
`--slurm-init-seconds-before-status-checks` is where each lengthening starts again). So a job that ended while the
sweep was at a long wait was noticed minutes later, and a Ctrl-C hung for as long: Snakemake cancels the jobs
(scancel), then joins the executor's thread, which first sleeps out the rest of its wait (70 s seen, up to 180 s).
No option of the plugin changes either; both live in one method of the executor interface,
`RemoteExecutor.sleep`, which the status loop alone calls. Here it waits at most `--seconds-between-status-checks`
(the profile's, workflow/profiles/slurm/config.yaml) and returns within `WAKE_S` of the executor's shutdown.
The front (`lego.commands.workflow`) ends the engine anyway if a stop takes longer (`ENGINE_STOP_GRACE_S`).
"""

from __future__ import annotations

import asyncio
import sys
import time

WAKE_S = 1.0  # how often the wait looks whether the executor shuts down


async def bounded_sleep(executor) -> None:
    """RemoteExecutor.sleep, bounded: the plugin's wait, at most Snakemake's --seconds-between-status-checks, cut
    short within WAKE_S once `executor.wait` is False (Snakemake stops: Ctrl-C, an error, the end)."""
    longest = executor.workflow.remote_execution_settings.seconds_between_status_checks
    deadline = time.monotonic() + min(executor.next_seconds_between_status_checks, longest)
    while executor.wait and (left := deadline - time.monotonic()) > 0:
        await asyncio.sleep(min(left, WAKE_S))


def patch() -> None:
    """Every remote executor of this process waits by `bounded_sleep`."""
    from snakemake_interface_executor_plugins.executors.remote import RemoteExecutor

    RemoteExecutor.sleep = bounded_sleep


def main(argv: list[str]) -> None:
    """Snakemake's own command line (it exits with Snakemake's status)."""
    patch()
    from snakemake.cli import main as snakemake_main

    snakemake_main(argv)


if __name__ == "__main__":
    main(sys.argv[1:])
