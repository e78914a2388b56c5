"""Evaluation view counts: the paper's list (§4.1, Table 1) and the one parser every command and notebook uses."""

from __future__ import annotations

from typing import Sequence

from lego.base.errors import UsageError

DEFAULT_VIEWS = (1, 2, 3, 4, 5, 8, 12, 16, 20)  # the paper's evaluation view counts


def parse_views(text: str | Sequence[int], *, name: str = "--views") -> list[int]:
    """"1,2,3" or [1, 2, 3] -> sorted unique positive view counts; a one-line UsageError naming `name` otherwise."""
    items = text.split(",") if isinstance(text, str) else list(text)
    try:
        views = sorted({int(str(v).strip()) for v in items if str(v).strip()})
    except ValueError:
        views = []
    if not views or views[0] < 1:
        raise UsageError(f"{name} {text!r}: expected comma-separated positive integers, e.g. 1,2,4,8")
    return views
