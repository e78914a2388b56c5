"""`python -m lego data check ROOT`: report every problem of a 3D-R2N2-layout dataset at once.

One line per problem, each starting with the path it concerns, then a summary line. Checked:
the taxonomy file (readable, well-formed, no model listed twice), for every listed object its
rendering folder and voxel folder (taxonomy entries without files), the 24 PNGs (missing,
unreadable, size 137x137, mode RGBA, a transparent background: the rules training and evaluation
apply too, `lego.data.layout.read_rendering`), rendering_metadata.txt (24 lines of 5 numbers),
renderings.txt (24 lines) and model.binvox (readable, not truncated, 32^3); an empty taxonomy or
one without any train model is a problem too.
Exit status 1 if anything is wrong, 0 if clean; a root that is not a dataset is a one-line error.
"""

from __future__ import annotations

import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

from lego.base.errors import DataError
from lego.data import taxonomy as tx

SPLITS = ("train", "val", "test")


def _check_png(path: Path, size: int) -> list[str]:
    """The checks `train` and `eval` make of a rendering (`lego.data.layout.read_rendering`), each reported: the
    mode and size from the header (an image of another size is not decoded), then in full (truncated files, the
    alpha of the background)."""
    from lego.data.layout import open_image, rendering_alpha_problem, rendering_mode_problem, rendering_size_problem

    if not path.is_file():
        return [f"{path}: rendering missing"]
    try:
        with open_image(str(path)) as im:
            mode_problem, size_problem = rendering_mode_problem(path, im), rendering_size_problem(path, im, size)
            if size_problem:  # checked before decoding
                return [size_problem, *filter(None, [mode_problem])]
            im.load()  # decodes everything: catches truncated files
            alpha_problem = rendering_alpha_problem(path, im.getextrema()[3][0]) if im.mode == "RGBA" else None
    except Exception as err:  # PIL raises many kinds for corrupt files
        return [f"{path}: unreadable PNG ({type(err).__name__}: {err})"]
    return [p for p in (mode_problem, alpha_problem) if p]


def _lines(path: Path) -> list[str] | str:
    try:
        text = path.read_text(encoding="utf-8", errors="replace")
    except FileNotFoundError:
        return f"{path}: missing"
    except OSError as err:
        return f"{path}: unreadable ({err.strerror})"
    return [line for line in text.splitlines() if line.strip()]


def _check_metadata(path: Path, n: int) -> list[str]:
    lines = _lines(path)
    if isinstance(lines, str):
        return [lines]
    out = []
    if len(lines) != n:
        out.append(f"{path}: {len(lines)} lines, expected {n} (one per view)")
    for i, line in enumerate(lines, 1):
        parts = line.split()
        try:
            ok = len([float(p) for p in parts]) == 5
        except ValueError:
            ok = False
        if not ok:
            out.append(f"{path}: line {i} is {line.strip()[:40]!r}, expected 5 numbers "
                       "(azimuth elevation in-plane-rotation distance-ratio fov)")
            break
    return out


def _check_list(path: Path, n: int) -> list[str]:
    lines = _lines(path)
    if isinstance(lines, str):
        return [lines]
    return [] if len(lines) == n else [f"{path}: {len(lines)} lines, expected {n} (one file name per view)"]


def _check_binvox(path: Path, n_vox: int) -> list[str]:
    from lego.data.binvox import read_binvox

    if not path.is_file():
        return [f"{path}: binvox missing"]
    try:
        read_binvox(path, expected_dim=n_vox)
    except DataError as err:
        return [str(err)]
    except Exception as err:  # never stop the report at one file: every problem shows at once
        return [f"{path}: unreadable binvox ({type(err).__name__}: {err})"]
    return []


def check_object(root: Path, taxonomy_id: str, model_id: str, *, n_renderings: int = tx.N_RENDERINGS,
                 size: int = tx.RENDERING_SIZE, n_vox: int = tx.N_VOX) -> list[str]:
    """Every problem of one object, in a fixed order."""
    f = {"taxonomy_id": taxonomy_id, "model_id": model_id}
    out = []
    rdir = root / Path(tx.METADATA_TEMPLATE.format(**f)).parent
    if not rdir.is_dir():
        missing = rdir.parent if not rdir.parent.is_dir() else rdir  # name the top-most missing folder
        out.append(f"{missing}: rendering folder missing (model {model_id} is listed in {tx.TAXONOMY_FILE})")
    else:
        for v in range(n_renderings):
            out += _check_png(root / tx.RENDERING_TEMPLATE.format(view=v, **f), size)
        out += _check_metadata(root / tx.METADATA_TEMPLATE.format(**f), n_renderings)
        out += _check_list(root / tx.RENDERINGS_LIST_TEMPLATE.format(**f), n_renderings)
    vox = root / tx.VOXEL_TEMPLATE.format(**f)
    if not vox.parent.is_dir():
        out.append(f"{vox.parent}: voxel folder missing (model {model_id} is listed in {tx.TAXONOMY_FILE})")
    else:
        out += _check_binvox(vox, n_vox)
    return out


def _objects_on_disk(root: Path) -> list[tuple[str, str]]:
    base = root / "ShapeNetRendering"
    return sorted((t.name, m.name) for t in base.glob("*") if t.is_dir() for m in t.glob("*") if m.is_dir())


def _taxonomy_objects(root: Path, problems: list[str]) -> list[tuple[str, str]] | None:
    """Listed (taxonomy_id, model_id) pairs, or None when the taxonomy file cannot be used."""
    from lego.data.layout import read_taxonomy

    path = root / tx.TAXONOMY_FILE
    try:
        entries = read_taxonomy(path)
    except DataError as err:
        problems.append(str(err))
        return None
    if not entries:
        problems.append(f"{path}: lists no taxonomy entries; expected a JSON list of categories with their "
                        "train, val and test model ids")
        return []
    seen: dict[tuple[str, str], str] = {}
    out = []
    for entry in entries:
        tid = str(entry["taxonomy_id"])
        listed = sum(len(entry.get(s, [])) for s in SPLITS)
        if listed == 0:
            problems.append(f"{path}: taxonomy {tid} lists no models in train, val or test")
        for split in SPLITS:
            for mid in entry.get(split, []):
                key = (tid, str(mid))
                if key in seen:
                    problems.append(f"{path}: model {mid} of {tid} is listed in both {seen[key]} and {split}")
                    continue
                seen[key] = split
                out.append(key)
    if entries and "train" not in seen.values():
        problems.append(f"{path}: no category lists any train model; expected at least one (training needs them, "
                        "an empty split would train nothing)")
    return out


def scan(root: str | Path, *, workers: int = 4) -> tuple[list[str], int]:
    """(problems, number of objects checked). DataError if `root` is not a dataset at all."""
    root = Path(root)
    markers = [root / tx.TAXONOMY_FILE, root / "ShapeNetRendering", root / "ShapeNetVox32"]
    if not root.is_dir() or not any(p.exists() for p in markers):
        raise DataError(f"{root}: not a dataset in the 3D-R2N2 layout (expected {tx.TAXONOMY_FILE}, "
                        "ShapeNetRendering/ and ShapeNetVox32/)")
    problems: list[str] = []
    objects = _taxonomy_objects(root, problems)
    if objects is None:  # still check what is on disk, so every problem shows at once
        objects = _objects_on_disk(root)
    from tqdm import tqdm

    with ThreadPoolExecutor(max(1, workers)) as pool:
        results = pool.map(lambda o: check_object(root, *o), objects)
        for found in tqdm(results, total=len(objects), desc="data check", unit="obj", disable=None, file=sys.stderr):
            problems += found
    return problems, len(objects)


def run(args) -> int:
    problems, n = scan(args.root)
    for line in problems:
        print(line)
    if problems:
        print(f"{args.root}: {len(problems)} problem(s) in {n} object(s)")
        return 1
    print(f"{args.root}: OK, {n} object(s) checked ({n * tx.N_RENDERINGS} renderings, {n} voxel grids)")
    return 0
