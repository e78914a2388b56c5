"""The options a sweep passes on to Snakemake after `--`, checked with Snakemake's own parser before it runs: an
option it refuses is one line naming it, not Snakemake's 139-line usage text."""

from __future__ import annotations

import contextlib
import io
from typing import Sequence

from lego.base.errors import UsageError


def check(engine_args: Sequence[str], extra: Sequence[str]) -> None:
    """UsageError naming what Snakemake's parser refuses in `engine_args` (the whole Snakemake command line after
    `python -m snakemake`), when the user gave `extra` options; nothing to check (and no import) otherwise."""
    if not extra:
        return
    from snakemake.cli import get_argument_parser  # lazily: its import takes seconds

    refused = io.StringIO()
    try:
        with contextlib.redirect_stderr(refused), contextlib.redirect_stdout(io.StringIO()):
            get_argument_parser().parse_args(list(engine_args))
    except SystemExit as stop:
        if stop.code in (0, None):  # e.g. `-- --version` or `-- --help`: Snakemake answers it itself when run
            return
        lines = [line for line in refused.getvalue().splitlines() if line.strip()]
        reason = lines[-1].split("error:", 1)[-1].strip() if lines else f"exit status {stop.code}"
        raise UsageError(f"-- {' '.join(extra)}: Snakemake refused it ({reason}); expected options of "
                         "`python -m snakemake --help`") from None
