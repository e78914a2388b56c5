"""Which data folders are the synthetic datasets the workflow makes itself, and with which seed (by their names)."""

from __future__ import annotations

import os
import re

from lego.base.paths import project_path
from lego.data.synth import DEVELOPMENT_SEED

SYNTHETIC_NAME = re.compile(r"synthetic-(tiny|small)(?:-draw([0-9]+))?")  # a dataset folder the workflow makes


def synthetic_size(data: str | os.PathLike) -> str | None:
    """"tiny" or "small" when the data folder is one of the synthetic datasets the workflow makes itself
    (data/synthetic-tiny, data/synthetic-small, another draw of one such as data/synthetic-small-draw2, or a folder
    of such a name elsewhere)."""
    match = SYNTHETIC_NAME.fullmatch(project_path(data).name)
    return match.group(1) if match else None


def synthetic_seed(data: str | os.PathLike) -> int:
    """The dataset seed of a synthetic data folder: N for synthetic-SIZE-drawN (another draw of the same generator,
    categories and size), else the development data's (lego.data.synth.DEVELOPMENT_SEED)."""
    match = SYNTHETIC_NAME.fullmatch(project_path(data).name)
    return int(match.group(2)) if match and match.group(2) is not None else DEVELOPMENT_SEED


def confirmation_size(confirmation: str | os.PathLike | None) -> str | None:
    """"tiny" or "small" when the confirmation set is one the workflow makes itself (a folder named
    synthetic-tiny-confirm or synthetic-small-confirm: `data synth --confirmation`); None for a user's dataset."""
    name = project_path(confirmation).name if confirmation else ""
    size = name[len("synthetic-"):-len("-confirm")] if name.startswith("synthetic-") and name.endswith("-confirm") else None
    return size if size in ("tiny", "small") else None
