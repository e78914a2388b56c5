"""The files of the 3D-R2N2 layout: reading and checking renderings, the taxonomy JSON and the split lists.

Every check returns or raises a one-line message naming the file and what was expected; `lego.data.check`
runs them over a whole dataset, `lego.data.shapenet.ShapeNetDataset` on the files it reads.
"""

from __future__ import annotations

import contextlib
import json
import os
from pathlib import Path

import numpy as np
import torch
from PIL import Image

from lego.base.errors import DataError
from lego.data import taxonomy as tx
from lego.data import transforms as T

SPLITS = ("train", "val", "test")


def rendering_mode_problem(path: str | os.PathLike, im: Image.Image) -> str | None:
    """The one rule for renderings, shared by `read_rendering` (train, eval) and `data check`: RGBA only.

    The alpha channel is what marks the background (alpha 0 gets the train/test background colour), so an
    image without one (RGB, e.g. a JPEG saved as .png; grey; palette) is refused rather than read as opaque,
    which would train and test on the rendering's own backdrop instead.
    """
    if im.mode == "RGBA":
        return None
    what = " (a JPEG file named .png)" if im.format == "JPEG" and str(path).lower().endswith(".png") else ""
    return (f"{path}: image mode {im.mode}{what}, expected RGBA (renderings mark the background with alpha 0; "
            "save them as RGBA PNGs)")


def rendering_size_problem(path: str | os.PathLike, im: Image.Image, size: int | None = tx.RENDERING_SIZE) -> str | None:
    """Renderings are `size` x `size` pixels (137, the 3D-R2N2 renderings'; None: any size), never over
    `lego.data.transforms.MAX_PIXELS` pixels (the cap `predict` applies to its images too); read from the header,
    before anything is decoded (an 8000x8000 file would take gigabytes)."""
    w, h = im.size
    if w * h > T.MAX_PIXELS:
        return f"{path}: image is {w}x{h} pixels, expected at most {T.MAX_SIDE_TEXT} ({T.MAX_PIXELS} pixels)"
    if size is not None and (w, h) != (size, size):
        return f"{path}: image is {w}x{h}, expected {size}x{size} (the renderings of the 3D-R2N2 layout)"
    return None


def rendering_alpha_problem(path: str | os.PathLike, alpha_min: int) -> str | None:
    """A rendering whose every pixel is opaque has no background to replace (alpha 0 marks it): refused, since it
    would train and test on its own backdrop. `alpha_min`: the smallest alpha value of the decoded image."""
    if alpha_min < 255:
        return None
    return (f"{path}: every pixel is opaque (alpha 255), expected a transparent background (alpha 0 marks it; "
            "save the renderings with their alpha channel)")


@contextlib.contextmanager
def open_image(path: str):
    """PIL's open with its decompression-bomb warning as an error (our own cap, above, is lower anyway)."""
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("error", Image.DecompressionBombWarning)
        with Image.open(path) as im:
            yield im


def rendering_header_problem(path: str | os.PathLike, size: int | None = tx.RENDERING_SIZE) -> str | None:
    """What is wrong with a rendering that its header shows (missing, unreadable, not RGBA, not `size` x `size`
    pixels, too many pixels), or None; reads the header only (`read_rendering` decodes, and checks the alpha)."""
    path = str(path)
    try:
        with open_image(path) as im:
            return rendering_mode_problem(path, im) or rendering_size_problem(path, im, size)
    except FileNotFoundError:
        return f"{path}: rendering missing"
    except (OSError, ValueError, SyntaxError, Image.DecompressionBombError, Image.DecompressionBombWarning) as err:
        return f"{path}: unreadable PNG ({err})"


def read_rendering(path: str | os.PathLike, size: int | None = tx.RENDERING_SIZE) -> torch.Tensor:
    """A rendering as uint8 (4, H, W) RGBA: the checks of `data check` (`rendering_mode_problem`,
    `rendering_size_problem` from the header, before decoding; then `rendering_alpha_problem`) each refuse it
    with a DataError naming the file."""
    path = str(path)
    try:
        with open_image(path) as im:
            problem = rendering_mode_problem(path, im) or rendering_size_problem(path, im, size)
            if problem:
                raise DataError(problem)
            im.load()
            arr = np.asarray(im)  # (H, W, 4)
    except DataError:
        raise
    except FileNotFoundError:
        raise DataError(f"{path}: rendering missing") from None
    except (OSError, ValueError, SyntaxError, Image.DecompressionBombError, Image.DecompressionBombWarning) as err:
        raise DataError(f"{path}: unreadable PNG ({err})") from None
    alpha = arr[..., 3]  # (H, W)
    top = int(alpha[0].min())  # the top row is background in a rendering: a microsecond, where the whole takes 40
    problem = rendering_alpha_problem(path, top if top < 255 else int(alpha.min()))
    if problem:
        raise DataError(problem)
    return torch.from_numpy(arr.copy()).permute(2, 0, 1)  # (4, H, W)


def read_json_list(path: str | os.PathLike, what: str, expected: str) -> list:
    """The JSON list in `path` (a taxonomy or an annotation file); a one-line DataError naming the file otherwise."""
    try:
        data = json.loads(Path(path).read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise DataError(f"{path}: {what} file missing (expected {expected})") from None
    except (OSError, ValueError) as err:
        raise DataError(f"{path}: unreadable {what} JSON ({err})") from None
    if not isinstance(data, list):
        raise DataError(f"{path}: expected a JSON list of {what} entries, got {type(data).__name__}")
    return data


def _folder_name_problem(value) -> str | None:
    """Why `value` cannot be the name of one folder under the data root (ids become paths), or None."""
    if not isinstance(value, (str, int)) or isinstance(value, bool):
        return f"a {type(value).__name__}"
    text = str(value)
    if not text.strip() or text in (".", "..") or "/" in text or "\\" in text or "\0" in text:
        return "not a single folder name"
    return None


def read_taxonomy(path: str | os.PathLike) -> list[dict]:
    """The Pix2Vox taxonomy JSON as a list of entries; DataError names the file and the problem.

    Ids name folders (ShapeNetRendering/<taxonomy_id>/<model_id>/...), so each must be one folder name: an id
    such as "../x" would make the readers follow a path outside the data root."""
    path = str(path)
    data = read_json_list(path, "taxonomy", f"a Pix2Vox-style {tx.TAXONOMY_FILE}")
    for i, entry in enumerate(data):
        if not isinstance(entry, dict) or "taxonomy_id" not in entry:
            raise DataError(f"{path}: entry {i} has no taxonomy_id")
        why = _folder_name_problem(entry["taxonomy_id"])
        if why:
            raise DataError(f"{path}: entry {i} has taxonomy_id {entry['taxonomy_id']!r} ({why}); expected a folder "
                            "name such as 03001627")
        for split in SPLITS:
            if not isinstance(entry.get(split, []), list):
                raise DataError(f"{path}: entry {entry['taxonomy_id']} field {split!r} is not a list of model ids")
            for mid in entry.get(split, []):
                why = _folder_name_problem(mid)
                if why:
                    raise DataError(f"{path}: entry {entry['taxonomy_id']} lists model id {mid!r} in {split} ({why}); "
                                    "expected a folder name of ShapeNetRendering/ and ShapeNetVox32/, with no '/' or '..'")
    return data


def check_data_root(root: str | os.PathLike) -> Path:
    """DataError unless `root` looks like a dataset in the 3D-R2N2 layout."""
    root = Path(root)
    if not root.is_dir():
        raise DataError(f"{root}: data root is not a folder (expected a dataset in the 3D-R2N2 layout, "
                        "e.g. made by `python -m lego data synth`)")
    for need in (tx.TAXONOMY_FILE, "ShapeNetRendering", "ShapeNetVox32"):
        if not (root / need).exists():
            raise DataError(f"{root}: not a dataset, {need} is missing (expected {tx.TAXONOMY_FILE}, "
                            "ShapeNetRendering/ and ShapeNetVox32/)")
    return root


def check_split_lists(root: str | os.PathLike, taxonomy_file: str | os.PathLike | None = None) -> None:
    """DataError naming the first model listed twice: twice in one split, or in two splits (a train object in
    the val or test split would be scored on what it was trained on). `data check` reports every such case."""
    path = taxonomy_path(root, taxonomy_file)
    seen: dict[tuple[str, str], str] = {}
    for entry in read_taxonomy(path):
        tid = str(entry["taxonomy_id"])
        for split in SPLITS:
            for mid in entry.get(split, []):
                key = (tid, str(mid))
                if key in seen:
                    where = f"twice in {split}" if seen[key] == split else f"in both {seen[key]} and {split}"
                    raise DataError(f"{path}: model {mid} of {tid} is listed {where}; expected every model once, in "
                                    "one split (`python -m lego data check` lists every such case)")
                seen[key] = split


def taxonomy_path(root: str | os.PathLike, taxonomy_file: str | os.PathLike | None) -> Path:
    root = Path(root)
    tax_path = Path(taxonomy_file) if taxonomy_file is not None else root / tx.TAXONOMY_FILE
    if not tax_path.is_absolute() and taxonomy_file is not None and not tax_path.exists():
        tax_path = root / tax_path
    return tax_path


def category_name(taxonomy_id: str, entry: dict | None = None) -> str:
    """Canonical name of a category (the R2N2 names of taxonomy.CATEGORIES; else the JSON's name)."""
    if taxonomy_id in tx.CATEGORIES:
        return tx.CATEGORIES[taxonomy_id]
    return str((entry or {}).get("taxonomy_name", taxonomy_id))
