"""Where things live: the project root, and the data and runs folders relative to it.

Environment variables (optional):
    LEGO_DATA_DIR   where datasets live (default <project>/data)
    LEGO_RUNS_DIR   where trained runs live (default <project>/runs)
"""

from __future__ import annotations

import os
from pathlib import Path


def project_root() -> Path:
    """The checkout holding this package (editable install), else the working directory."""
    here = Path(__file__).resolve().parents[2]
    return here if (here / "pyproject.toml").is_file() else Path.cwd()


def project_path(path: str | os.PathLike) -> Path:
    """A relative path is taken from the project root, so a notebook finds data/ from any folder."""
    path = Path(os.path.expanduser(str(path)))
    return path if path.is_absolute() else project_root() / path


def data_dir() -> Path:
    return Path(os.environ.get("LEGO_DATA_DIR") or project_root() / "data")


def runs_dir() -> Path:
    return Path(os.environ.get("LEGO_RUNS_DIR") or project_root() / "runs")


def cli_path(text: str) -> str:
    """A path given on a command line: a relative one means the working directory, as in every command. From the
    project root it is left as given (the strings the project's own files use, `results/...`); from anywhere else it
    is made absolute (else `project_path` would take it from the root)."""
    text = os.path.expanduser(text) if text else text
    if not text or os.path.isabs(text) or Path.cwd().resolve() == project_root().resolve():
        return text
    return str(Path.cwd() / text)
