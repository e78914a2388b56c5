"""Running `python -m lego` in-process and checking its one-line errors (shared by the CLI test modules)."""

from __future__ import annotations

from lego.commands.cli import main


def run(capsys, *argv):
    """-> (exit status, non-empty stderr lines, stdout) of `python -m lego ARGV...`."""
    code = main([str(a) for a in argv])
    captured = capsys.readouterr()
    return code, [line for line in captured.err.splitlines() if line.strip()], captured.out


def assert_one_line(err, *needles):
    """The error is one line, holds every needle and is not a traceback."""
    assert len(err) == 1, err
    for needle in needles:
        assert needle in err[0], (needle, err[0])
    assert "Traceback" not in err[0]


def sigint_as_default() -> None:
    """Popen(preexec_fn=...): give the child the default Ctrl-C, even when the tests were started with SIGINT
    ignored (from a script in the background, `nohup`), which a child would otherwise inherit."""
    import signal

    signal.signal(signal.SIGINT, signal.SIG_DFL)
