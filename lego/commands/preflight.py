"""Checks a command makes before any work: that its output can be written, that it replaces none of the
command's own inputs, and that its --device exists.

A command that computes for an hour and then cannot write its result loses the hour; so every
command checks its --out first (a temporary file is created and removed in the nearest folder that
exists, which works as root, on read-only mounts and under a path that is a file), and names the
path and the problem in one line (UsageError, exit status 2). An output that is an input of the same
command (`eval --out DATA/ShapeNet.json`, the checkpoint, a file inside the dataset's folders) is refused
the same way (`not_an_input`).
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

from lego.base.errors import UsageError


def _nearest_existing(path: Path) -> Path:
    path = Path(os.path.abspath(path))
    while not path.exists() and path != path.parent:
        path = path.parent
    return path


def writable_folder(path: str | os.PathLike, option: str = "--out") -> Path:
    """UsageError unless `path` is a folder that can be written, or one that can be created. Creates nothing."""
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise UsageError(f"{option} {path}: is a file, expected a folder (to create, or to write into)")
    _check_can_write(path, path, option)
    return path


def writable_file(path: str | os.PathLike, option: str = "--out", *, suffix: str | None = None,
                  what: str = "file") -> Path:
    """UsageError unless `path` names a file (with `suffix`, if given) whose folder is writable or creatable."""
    path = Path(path)
    if suffix is not None and path.suffix.lower() != suffix:
        raise UsageError(f"{option} {path}: expected a {suffix} file name ({what})")
    if path.is_dir():
        raise UsageError(f"{option} {path}: is a folder, expected a file name" + (f" ending in {suffix}" if suffix else ""))
    _check_can_write(path, path.parent, option)
    return path


def _check_can_write(named: Path, folder: Path, option: str) -> None:
    """`folder` (where `named` goes) exists and takes a new file, or can be created under its nearest existing folder."""
    base = _nearest_existing(folder)
    if not base.is_dir():
        raise UsageError(f"{option} {named}: {base} is a file, so no folder can be made under it; expected a "
                         "path in a folder")
    try:
        with tempfile.TemporaryFile(dir=base):
            pass
    except OSError as err:
        raise UsageError(f"{option} {named}: cannot write in {base} ({err.strerror or err}); expected a writable "
                         "folder") from None


def dataset_inputs(root: str | os.PathLike) -> list[Path]:
    """What a command reading a dataset in the 3D-R2N2 layout reads: its taxonomy file and its two folders."""
    from lego.data.taxonomy import TAXONOMY_FILE

    root = Path(root)
    return [root / TAXONOMY_FILE, root / "ShapeNetRendering", root / "ShapeNetVox32"]


def not_an_input(outputs, inputs, option: str = "--out") -> None:
    """UsageError when one of `outputs` (paths the command will write) is one of `inputs` (files or folders it
    reads) or lies inside an input folder: the command would replace what it reads. Symbolic and hard links
    count as the same file."""
    for out in map(Path, outputs):
        real_out = Path(os.path.realpath(out))
        for inp in map(Path, inputs):
            real_in = Path(os.path.realpath(inp))
            same = real_out == real_in
            if not same and out.exists() and inp.exists():
                try:
                    same = os.path.samefile(out, inp)
                except OSError:
                    pass
            if same or (inp.is_dir() and real_in in real_out.parents):
                what = "is" if same else "lies inside"
                raise UsageError(f"{option}: {out} {what} {inp}, an input of this command, which writing it would "
                                 "replace; expected an output path outside the command's inputs")


def check_device(text: str | None, option: str = "--device") -> str | None:
    """`text` unchanged if torch can use that device here; UsageError (exit 2) otherwise. None passes."""
    if text is None:
        return None
    import torch

    try:
        device = torch.device(text)
    except (RuntimeError, ValueError):
        raise UsageError(f"{option} {text!r}: expected cpu, cuda or cuda:N") from None
    if device.type == "cpu":
        return text
    if device.type == "cuda":
        if not torch.cuda.is_available():
            raise UsageError(f"{option} {text}: no CUDA GPU is usable on this machine "
                             "(torch.cuda.is_available() is False); expected --device cpu")
        if device.index is not None and device.index >= torch.cuda.device_count():
            raise UsageError(f"{option} {text}: this machine has {torch.cuda.device_count()} CUDA GPU(s), "
                             f"expected an index below {torch.cuda.device_count()}")
        return text
    if device.type == "mps" and torch.backends.mps.is_available():
        return text
    raise UsageError(f"{option} {text}: not usable here; expected cpu or cuda")
