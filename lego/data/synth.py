"""A synthetic ShapeNet-like dataset in the exact 3D-R2N2 layout (`python -m lego data synth`).

Each of the 13 R2N2 categories is a parametric generator (`lego.data.shapes`) of convex parts (boxes, prisms,
frusta, hulls: swept wings, tilted backrests, angled lamp arms, wheels, hulls) whose
proportions, part counts, optional parts and colours vary from object to object. Objects are
built in ShapeNet's canonical frame as ShapeNetVox32 stores it (y up, front towards +x, z
across; the real chair and airplane fixtures stand this way) and normalised like ShapeNet
(bounding box centred, diagonal 1). Each object gives

    ShapeNetRendering/<taxonomy_id>/<model_id>/rendering/00.png ... 23.png   137x137 RGBA
    ShapeNetRendering/<taxonomy_id>/<model_id>/rendering/rendering_metadata.txt, renderings.txt
    ShapeNetVox32/<taxonomy_id>/<model_id>/model.binvox                       32^3

and the root gets a Pix2Vox-style ShapeNet.json (written last) plus lego_synth.json (the
generation parameters, so that an identical request is recognised as already done).

Deterministic: every object's random stream is derived from (seed, taxonomy id, index) only,
so the dataset is byte-identical for a seed whatever the number of worker processes.

Two draws of one generator. The dataset every model is trained on is seed 0 (DEVELOPMENT_SEED); its test split
has been read while the recipe was chosen (results/TUNING.md), so it is the *development* split. The
*confirmation* test set (`confirmation_excerpt`, `data synth --confirmation`) is the test split of the same
generator, categories and size drawn with CONFIRMATION_SEED: objects no choice has seen (other model ids, other
shapes), its own dataset and fingerprint (its stamp records the seed and the excerpt), evaluated only.
"""

from __future__ import annotations

import hashlib
import json
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from lego.base import atomic
from lego.base.errors import UsageError
from lego.data import camera, render, taxonomy
from lego.data.binvox import encode_binvox
from lego.data.shapes import GENERATORS, Palette
from lego.data.taxonomy import STAMP_FILE  # the generation parameters, written beside ShapeNet.json

# objects per category of each dataset preset
PRESETS = {
    "tiny": 3,  # tests and notebook CI: seconds
    "small": 160,  # CPU sweeps: 2,080 objects (1,456 train / 208 val / 416 test)
}
SPLIT_FRACTIONS = (0.7, 0.1, 0.2)  # train / val / test, per category
DEVELOPMENT_SEED = 0  # the dataset seed of the data every model is trained on (its test split: the development split)
CONFIRMATION_SEED = 1  # the dataset seed of the confirmation test set (module docstring)
FORMAT_VERSION = 1  # bump when the generators change, so old folders are not taken as current

# Pix2Vox's taxonomy names (it says "aeroplane") and 3D-R2N2's per-category IoU baselines.
# 1- and 5-view values are 3D-R2N2's published ones; 2-4 views are only known to us for
# airplane and chair (the real fixture's ShapeNet.json) and are interpolated for the others.
_PIX2VOX_NAMES = {"airplane": "aeroplane"}
_BASELINE_1_5 = {
    "airplane": (0.513, 0.561), "bench": (0.421, 0.527), "cabinet": (0.716, 0.772),
    "car": (0.798, 0.836), "chair": (0.466, 0.550), "display": (0.468, 0.565),
    "lamp": (0.381, 0.421), "speaker": (0.662, 0.717), "rifle": (0.544, 0.600),
    "sofa": (0.628, 0.706), "table": (0.513, 0.580), "telephone": (0.661, 0.754),
    "watercraft": (0.513, 0.610),
}
_BASELINE_KNOWN = {
    "airplane": (0.513, 0.536, 0.549, 0.556, 0.561),
    "chair": (0.466, 0.515, 0.533, 0.541, 0.55),
}


def baseline(name: str) -> dict[str, float]:
    if name in _BASELINE_KNOWN:
        values = _BASELINE_KNOWN[name]
    else:
        a, b = _BASELINE_1_5[name]
        values = tuple(round(a + (b - a) * i / 4, 3) for i in range(5))
    return {f"{i + 1}-view": v for i, v in enumerate(values)}


# ------------------------------------------------------------------ one object


@dataclass
class SynthObject:
    taxonomy_id: str
    model_id: str
    parts: list  # normalised Parts
    grid: np.ndarray  # (32, 32, 32) bool, indexed [x, y, z]
    translate: tuple  # binvox header: bounding-box minimum (-extent / 2)
    scale: float  # binvox header: side of the grid's cube (largest extent)
    views: list  # 24 camera.View


def _stream(seed: int, taxonomy_id: str, index: int, purpose: int) -> np.random.Generator:
    return np.random.default_rng([int(seed) & 0xFFFFFFFF, int(taxonomy_id), int(index), purpose])


def model_id(seed: int, taxonomy_id: str, index: int) -> str:
    """A ShapeNet-looking id (32 hex digits) fixed by (seed, taxonomy id, index)."""
    return hashlib.md5(f"lego-synth:{seed}:{taxonomy_id}:{index}".encode()).hexdigest()


def make_object(taxonomy_id: str, index: int, seed: int = 0, n_views: int = taxonomy.N_RENDERINGS) -> SynthObject:
    """Build object `index` of a category: parts, 32^3 grid, binvox header and cameras."""
    name = taxonomy.CATEGORIES[taxonomy_id]
    rng = _stream(seed, taxonomy_id, index, 0)
    parts = GENERATORS[name](rng, Palette(rng))
    parts, extent = render.normalise(parts)
    scale = float(extent.max())
    grid = render.voxelize(parts, taxonomy.N_VOX, scale)
    views = camera.sample_views(_stream(seed, taxonomy_id, index, 1), n_views)
    translate = tuple(float(-e / 2) for e in extent)
    return SynthObject(taxonomy_id, model_id(seed, taxonomy_id, index), parts, grid, translate, scale, views)


def write_object(root: Path, obj: SynthObject) -> None:
    """Write one object's renderings, metadata and binvox under root, in the R2N2 layout."""
    ids = {"taxonomy_id": obj.taxonomy_id, "model_id": obj.model_id}
    rdir = root / taxonomy.METADATA_TEMPLATE.format(**ids)
    rdir = rdir.parent
    rdir.mkdir(parents=True, exist_ok=True)
    images = render.render(obj.parts, obj.views)  # (24, 137, 137, 4)
    names = []
    for i, img in enumerate(images):
        path = root / taxonomy.RENDERING_TEMPLATE.format(view=i, **ids)
        atomic.write_bytes(path, render.encode_png(img))
        names.append(path.name)
    atomic.write_bytes(root / taxonomy.METADATA_TEMPLATE.format(**ids), camera.format_metadata(obj.views).encode("ascii"))
    atomic.write_bytes(root / taxonomy.RENDERINGS_LIST_TEMPLATE.format(**ids), "".join(n + "\n" for n in names).encode("ascii"))
    write_voxels(root, obj)


def write_voxels(root: Path, obj: SynthObject) -> None:
    """Write one object's model.binvox only (what the baselines read of the training split)."""
    vox = root / taxonomy.VOXEL_TEMPLATE.format(taxonomy_id=obj.taxonomy_id, model_id=obj.model_id)
    vox.parent.mkdir(parents=True, exist_ok=True)
    atomic.write_bytes(vox, encode_binvox(obj.grid, obj.translate, obj.scale))


def _job(args) -> str:
    root, taxonomy_id, index, seed, *what = args
    obj = make_object(taxonomy_id, index, seed)
    (write_voxels if what == ["voxels"] else write_object)(Path(root), obj)
    return obj.model_id


# ------------------------------------------------------------------ the dataset


def splits(n: int, seed: int, taxonomy_id: str) -> dict[str, list[int]]:
    """Object indices of each split (~70/10/20, at least one per split once n >= 3)."""
    order = np.random.default_rng([int(seed) & 0xFFFFFFFF, int(taxonomy_id), 2]).permutation(n)
    n_test = max(1, round(n * SPLIT_FRACTIONS[2])) if n >= 3 else 0
    n_val = max(1, round(n * SPLIT_FRACTIONS[1])) if n >= 3 else 0
    test, val, train = order[:n_test], order[n_test:n_test + n_val], order[n_test + n_val:]
    return {k: sorted(int(i) for i in v) for k, v in (("train", train), ("val", val), ("test", test))}


def taxonomy_json(n: int, seed: int) -> list[dict]:
    """Pix2Vox-style ShapeNet.json content for n objects per category."""
    entries = []
    for tid, name in taxonomy.CATEGORIES.items():
        s = splits(n, seed, tid)
        entries.append({"taxonomy_id": tid, "taxonomy_name": _PIX2VOX_NAMES.get(name, name),
                        "baseline": baseline(name),
                        **{k: [model_id(seed, tid, i) for i in s[k]] for k in ("train", "val", "test")}})
    return entries




def _stamp(n: int, seed: int) -> dict:
    return {"generator": "lego.data.synth", "format_version": FORMAT_VERSION,
            "objects_per_category": int(n), "seed": int(seed)}


def is_current(out: str | os.PathLike, objects_per_category: int, seed: int = 0) -> bool:
    """Whether `out` holds a finished synthetic dataset made with exactly these parameters."""
    root = Path(out)
    try:
        stamp = json.loads((root / STAMP_FILE).read_text())
    except (OSError, json.JSONDecodeError):
        return False
    return stamp == _stamp(objects_per_category, seed) and (root / taxonomy.TAXONOMY_FILE).is_file()


MAX_OBJECTS_PER_CATEGORY = 50_000


def partial_dir(out: str | os.PathLike) -> Path:
    """The folder a dataset is built in before it is renamed to `out`."""
    out = Path(out)
    return out.with_name(out.name + ".partial")


def generate(out: str | os.PathLike, objects_per_category: int, seed: int = 0, workers: int | None = None,
             progress: bool = True) -> Path:
    """Write the dataset under `out` (created); returns its root. Skips the work when `out`
    already holds the same request; refuses any other non-empty folder. Runs under a lock beside it
    (.<name>.lock): processes asking at the same time (two tutorials, or `lego data synth` beside a
    tutorial) wait for the first instead of generating into the same folder, then find it made."""
    from lego.base.atomic import file_lock

    root = Path(out)
    n = int(objects_per_category)
    if n < 1:
        raise UsageError(f"objects per category: {n}, expected at least 1")
    if n > MAX_OBJECTS_PER_CATEGORY:
        raise UsageError(f"objects per category: {n}, expected at most {MAX_OBJECTS_PER_CATEGORY} (ShapeNet's largest "
                         "category has about 8,500; each object is 24 renderings on disk)")
    absolute = Path(os.path.abspath(root))  # "." and "x/.." have a name only once made absolute
    if absolute == absolute.parent:  # "/": no folder beside it to build in, and its lock would be "/..lock"
        raise UsageError(f"--out {out}: the root of the file system; expected a folder to create the dataset in")
    absolute.parent.mkdir(parents=True, exist_ok=True)
    with file_lock(absolute.parent / f".{absolute.name}.lock"):
        return _generate(root if root.name not in ("", ".", "..") else absolute, n, seed, workers, progress)


def _generate(root: Path, n: int, seed: int, workers: int | None, progress: bool) -> Path:
    """`generate` once its lock is held."""
    stamp = _stamp(n, seed)
    if root.exists() and any(root.iterdir()):
        if is_current(root, n, seed):
            return root
        try:
            other = json.loads((root / STAMP_FILE).read_text())
            made = f"holds a synthetic dataset of {other['objects_per_category']} objects per category, seed {other['seed']}"
        except (OSError, ValueError, KeyError, TypeError):
            made = "is not empty and not a finished synthetic dataset"
        raise UsageError(f"{root}: {made}; expected a new or empty folder for {n} objects per category, "
                         f"seed {seed} (delete it, or choose another --out)")
    return _build(root, stamp, taxonomy_json(n, seed),
                  [(tid, i, "full") for tid in taxonomy.CATEGORIES for i in range(n)], seed, workers, progress)


# ------------------------------------------------------------------ an excerpt: the objects a tutorial shows


def excerpt_indices(objects_per_category: int, seed: int, split: str, per_category: int) -> dict[str, list[int]]:
    """Per taxonomy id, the object indices an excerpt holds: the first `per_category` of `split` (all of them when
    the split is smaller)."""
    if split not in ("train", "val", "test"):
        raise UsageError(f"split {split!r}: expected one of train, val, test")
    if per_category < 1:
        raise UsageError(f"objects per category of the excerpt: {per_category}, expected at least 1")
    return {tid: splits(objects_per_category, seed, tid)[split][:per_category] for tid in taxonomy.CATEGORIES}


def confirmation_excerpt(out: str | os.PathLike, objects_per_category: int, *, workers: int | None = None,
                         progress: bool = True) -> Path:
    """The confirmation test set under `out`: every test object of the dataset `generate(..., objects_per_category,
    CONFIRMATION_SEED)` would make (renderings and voxels; 416 at the `small` preset, as many as the development
    split) and its training voxels (what the category-prior baseline is fitted on), made once (`generate_excerpt`)."""
    n = int(objects_per_category)
    if n < 3:
        raise UsageError(f"objects per category: {n}, expected at least 3 for a confirmation test set (smaller "
                         "datasets have no test split)")
    per_category = max(len(splits(n, CONFIRMATION_SEED, tid)["test"]) for tid in taxonomy.CATEGORIES)
    return generate_excerpt(out, n, CONFIRMATION_SEED, split="test", per_category=per_category, workers=workers,
                            progress=progress)


def _excerpt_stamp(n: int, seed: int, split: str, per_category: int, voxels_only: tuple[str, ...]) -> dict:
    return {**_stamp(n, seed), "excerpt": {"split": split, "per_category": int(per_category),
                                           "voxels_only": sorted(voxels_only)}}


def excerpt_taxonomy_json(n: int, seed: int, split: str, per_category: int,
                          voxels_only: tuple[str, ...] = ("train",)) -> list[dict]:
    """ShapeNet.json of an excerpt: `split` lists the chosen objects (renderings and voxels), each split of
    `voxels_only` lists all its objects (voxels only), every other split is empty."""
    chosen = excerpt_indices(n, seed, split, per_category)
    entries = []
    for entry in taxonomy_json(n, seed):
        tid = entry["taxonomy_id"]
        keep = {split: [model_id(seed, tid, i) for i in chosen[tid]]}
        keep.update({k: entry[k] for k in voxels_only if k != split})
        entries.append({**entry, **{k: keep.get(k, []) for k in ("train", "val", "test")}})
    return entries


def is_current_excerpt(out: str | os.PathLike, objects_per_category: int, seed: int, split: str,
                       per_category: int, voxels_only: tuple[str, ...] = ("train",)) -> bool:
    root = Path(out)
    try:
        stamp = json.loads((root / STAMP_FILE).read_text())
    except (OSError, json.JSONDecodeError):
        return False
    return (stamp == _excerpt_stamp(objects_per_category, seed, split, per_category, voxels_only)
            and (root / taxonomy.TAXONOMY_FILE).is_file())


def generate_excerpt(out: str | os.PathLike, objects_per_category: int, seed: int = 0, *, split: str = "test",
                     per_category: int = 4, voxels_only: tuple[str, ...] = ("train",), workers: int | None = None,
                     progress: bool = True) -> Path:
    """Write an excerpt of the dataset `generate(..., objects_per_category, seed)` would make: the first
    `per_category` objects of `split` in each category, every file byte-identical to the same object of the full
    dataset, plus the voxels (no renderings) of every object of the splits in `voxels_only` (the training split's,
    so the category-prior baseline can be fitted). Its ShapeNet.json lists exactly what is there (other splits
    empty) and its stamp records the excerpt, so it is never taken for the full dataset (nor trained on: the
    training split has no renderings). Made once, under the same lock and rename as `generate`."""
    from lego.base.atomic import file_lock

    root, n = Path(out), int(objects_per_category)
    if n < 1 or n > MAX_OBJECTS_PER_CATEGORY:
        raise UsageError(f"objects per category: {n}, expected 1 to {MAX_OBJECTS_PER_CATEGORY}")
    bad = [v for v in voxels_only if v not in ("train", "val", "test")]
    if bad:
        raise UsageError(f"voxels_only {bad[0]!r}: expected splits among train, val, test")
    chosen = excerpt_indices(n, seed, split, per_category)
    voxels_only = tuple(sorted(v for v in voxels_only if v != split))
    absolute = Path(os.path.abspath(root))
    if absolute == absolute.parent:
        raise UsageError(f"--out {out}: the root of the file system; expected a folder to create the excerpt in")
    absolute.parent.mkdir(parents=True, exist_ok=True)
    with file_lock(absolute.parent / f".{absolute.name}.lock"):
        stamp = _excerpt_stamp(n, seed, split, per_category, voxels_only)
        if root.exists() and any(root.iterdir()):
            if is_current_excerpt(root, n, seed, split, per_category, voxels_only):
                return root
            raise UsageError(f"{root}: is not empty and not this excerpt ({per_category} {split} objects per category "
                             f"of {n} per category, seed {seed}); delete it, or choose another folder")
        return _build(root, stamp, excerpt_taxonomy_json(n, seed, split, per_category, voxels_only),
                      [(tid, i, "full") for tid, idx in chosen.items() for i in idx]
                      + [(tid, i, "voxels") for tid in taxonomy.CATEGORIES for v in voxels_only
                         for i in splits(n, seed, tid)[v]], seed, workers, progress)


def _build(root: Path, stamp: dict, tax: list[dict], objects: list[tuple[str, int, str]], seed: int,
           workers: int | None, progress: bool) -> Path:
    """Write `objects` ((taxonomy id, index, "full" | "voxels")) into <root>.partial, then the stamp and the
    taxonomy file, and rename it to `root`: an interrupted run leaves only `<root>.partial`, which the next
    run deletes and starts again."""
    import shutil
    from multiprocessing import get_context

    from lego.base.progress import progress as progress_bar

    work = partial_dir(root)
    if work.exists():
        shutil.rmtree(work)
    work.mkdir(parents=True)
    jobs = [(str(work), tid, i, int(seed), what) for tid, i, what in objects]
    workers = max(1, min(workers or os.cpu_count() or 1, len(jobs)))
    bar = progress_bar(total=len(jobs), desc="synth", unit="obj", enabled=progress)
    if workers == 1:
        for j in jobs:
            _job(j)
            bar.update()
    else:
        from lego.base.workers import init_worker

        with get_context("spawn" if os.name == "nt" else "fork").Pool(workers, initializer=init_worker,
                                                                      initargs=(os.getpid(),)) as pool:
            for _ in pool.imap_unordered(_job, jobs, chunksize=4):
                bar.update()
    bar.close()
    (work / STAMP_FILE).write_text(json.dumps(stamp, indent=2) + "\n")
    (work / taxonomy.TAXONOMY_FILE).write_text(json.dumps(tax, indent=2))
    if root.exists():
        root.rmdir()  # empty (the callers checked); os.replace needs the name free or an empty folder
    os.replace(work, root)
    return root
