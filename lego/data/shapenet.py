"""ShapeNet in the 3D-R2N2 layout (renderings + ShapeNetVox32 + a Pix2Vox taxonomy JSON).

    root/ShapeNet.json                                            taxonomy and train/val/test lists
    root/ShapeNetRendering/<taxonomy_id>/<model_id>/rendering/NN.png   24 views, 137x137 RGBA
    root/ShapeNetVox32/<taxonomy_id>/<model_id>/model.binvox           32^3 occupancy

Roots, the taxonomy file and the path templates are arguments, so the public archives unpacked
anywhere read unchanged. `ShapeNetDataset.load_batch` returns a whole batch (the contract of
`lego.data`: "images" (b, v, 3, S, S) normalised, "volume" (b, 32, 32, 32) in {0, 1}, ids and
category names); `__getitem__` returns one sample of the same form without the batch axis.

View selection: "random" draws `n_views` distinct views per sample from a generator (train);
"fixed" takes the first `n_views` of a deterministic per-object order, so the views used at
k views are always a subset of those used at k + 1 (nested, for the 1..20 view evaluation).
"""

from __future__ import annotations

import contextlib
import os
import zlib
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Iterable, Sequence

import numpy as np
import torch

from lego.base.errors import DataError, UsageError
from lego.data import taxonomy as tx
from lego.data import transforms as T
from lego.data.binvox import read_binvox
from lego.data.layout import (
    SPLITS,
    category_name,
    read_rendering,
    read_taxonomy,
    rendering_header_problem,
    taxonomy_path,
)


def seeded_generator(*keys: int) -> torch.Generator:
    """A torch.Generator seeded from integer keys (e.g. seed, epoch, batch) via numpy SeedSequence.

    Never touches global RNG state, so results do not depend on workers, processes or call order.
    """
    state = np.random.SeedSequence([int(k) & 0xFFFFFFFF for k in keys]).generate_state(2, dtype=np.uint32)
    g = torch.Generator()
    g.manual_seed(int(state[0]) << 31 ^ int(state[1]))
    return g


@contextlib.contextmanager
def torch_threads(n: int | None):
    """Run a block with `n` intra-op threads (None: unchanged), restoring the setting after.

    The pipeline is many small element-wise ops: one thread is faster, and much faster when the
    cores are busy (OpenMP threads then wait on each other), so batches are built with n=1.
    """
    old = torch.get_num_threads()
    if n is not None and n != old:
        torch.set_num_threads(n)
    try:
        yield
    finally:
        if n is not None and n != old:
            torch.set_num_threads(old)


def stable_hash(*parts: str) -> int:
    """A process-independent 32-bit hash (Python's hash() is salted per process)."""
    return zlib.crc32("\x1f".join(parts).encode())


# -------------------------------------------------------------------- files
@dataclass(frozen=True)
class ObjectRecord:
    """One object of a split: its ids, category name and files."""

    taxonomy_id: str
    model_id: str
    category: str
    renderings: tuple[str, ...]  # n_renderings paths
    voxel: str


def list_objects(root: str | os.PathLike, split: str, *, categories: Iterable[str] | None = None,
                 taxonomy_file: str | os.PathLike | None = None,
                 rendering_template: str = tx.RENDERING_TEMPLATE, voxel_template: str = tx.VOXEL_TEMPLATE,
                 n_renderings: int = tx.N_RENDERINGS) -> list[ObjectRecord]:
    """Objects of `split` in taxonomy order; `categories` filters by taxonomy id or name.

    Templates are relative to `root` (or absolute) with fields {taxonomy_id}, {model_id}, {view}.
    """
    if split not in SPLITS:
        raise UsageError(f"split {split!r}: expected one of {', '.join(SPLITS)}")
    root = Path(root)
    tax_path = taxonomy_path(root, taxonomy_file)
    entries = read_taxonomy(tax_path)
    wanted = None
    if categories is not None:
        categories = list(categories)
        wanted = {tx.NAME_TO_ID.get(c, c) for c in categories}
        known = {str(e["taxonomy_id"]) for e in entries}
        missing = [c for c in categories if tx.NAME_TO_ID.get(c, c) not in known]
        if missing:
            raise UsageError(f"categories {', '.join(map(str, missing))}: not in {tax_path} "
                             f"(it has {', '.join(sorted(known))})")
    out = []
    for entry in entries:
        tid = str(entry["taxonomy_id"])
        if wanted is not None and tid not in wanted:
            continue
        name = category_name(tid, entry)
        for model_id in entry.get(split, []):
            fields = {"taxonomy_id": tid, "model_id": model_id}
            views = tuple(str(root / rendering_template.format(view=i, **fields)) for i in range(n_renderings))
            out.append(ObjectRecord(tid, str(model_id), name, views, str(root / voxel_template.format(**fields))))
    return out


def check_train_batches(root: str | os.PathLike, batch_size: int, processes: int = 1, **list_kwargs) -> int:
    """The number of train objects; DataError when an epoch would hold no batch for some process.

    Training drops the last short batch (a split smaller than one batch still gives one) and shares the
    batches among `processes` (DDP ranks), so each process needs one: at least 1 object for one process,
    `batch_size * processes` for several. Training on none would write an untrained model.
    """
    objects = list_objects(root, "train", **list_kwargs)
    n = len(objects)
    need = 1 if processes <= 1 else batch_size * processes
    where = Path(list_kwargs.get("taxonomy_file") or Path(root) / tx.TAXONOMY_FILE)
    if n == 0:
        raise DataError(f"{where}: the train split lists no objects; expected at least one model id in a "
                        '"train" list')
    if n < need:
        raise DataError(f"{where}: the train split has {n} object(s), but batch_size={batch_size} on {processes} "
                        f"processes (the last short batch dropped) needs at least {need} for one batch each; "
                        "expected more train objects, a smaller batch_size or fewer devices")
    return n


# -------------------------------------------------------------------- dataset
class ShapeNetDataset(torch.utils.data.Dataset):
    """Objects of one split with the paper's image pipeline.

    Args:
        root: dataset root (see module docstring); taxonomy_file/templates override the layout.
        split: "train", "val" or "test".
        image_size: side S of the model input.
        n_views: views per sample for `__getitem__` (batches choose their own count).
        views: "random" (a fresh draw per sample, seeded) or "fixed" (first n of `view_order`).
        train: use the train pipeline (random crop/background, augmentation); default split == "train".
        augment: with `train`, the colour/flip/permutation augmentation (cfg.augment).
        seed: base seed of every random draw.
        view_seed: None -> the fixed order is 0, 1, ..., 23 (Pix2Vox/LegoFormer's "first n");
            an int -> a per-object permutation derived from (view_seed, taxonomy_id, model_id).
        cache: decode every PNG once into memory (uint8 at cache_side(S)); see `build_cache`.
        threads: torch intra-op threads while a batch is built (see `torch_threads`).
    """

    def __init__(self, root: str | os.PathLike, split: str = "train", *, image_size: int = 224, n_views: int = 1,
                 views: str | None = None, train: bool | None = None, augment: bool = True, seed: int = 0,
                 categories: Iterable[str] | None = None, taxonomy_file: str | os.PathLike | None = None,
                 rendering_template: str = tx.RENDERING_TEMPLATE, voxel_template: str = tx.VOXEL_TEMPLATE,
                 n_renderings: int = tx.N_RENDERINGS, view_seed: int | None = None, cache: bool = False,
                 random_crop: bool = True, n_vox: int = tx.N_VOX, cache_threads: int = 2,
                 threads: int | None = 1):
        self.root = Path(root)
        self.split = split
        self.train = (split == "train") if train is None else train
        self.views = views or ("random" if self.train else "fixed")
        if self.views not in ("random", "fixed"):
            raise UsageError(f"views={self.views!r}: expected random or fixed")
        if not 1 <= n_views <= n_renderings:
            raise UsageError(f"n_views={n_views}: expected 1..{n_renderings} (renderings per object)")
        self.image_size, self.n_views, self.augment, self.seed = image_size, n_views, augment, seed
        self.n_renderings, self.view_seed, self.random_crop, self.n_vox = n_renderings, view_seed, random_crop, n_vox
        self.side = T.cache_side(image_size)
        self.objects = list_objects(root, split, categories=categories, taxonomy_file=taxonomy_file,
                                    rendering_template=rendering_template, voxel_template=voxel_template,
                                    n_renderings=n_renderings)
        self._raw: torch.Tensor | None = None  # (n, 24, 4, C, C) uint8 when cached
        self._vox: torch.Tensor | None = None  # (n, 32, 32, 32) bool when cached
        self.cache_threads, self.threads = cache_threads, threads
        if cache:
            self.build_cache()

    def __len__(self) -> int:
        return len(self.objects)

    # ---------------------------------------------------------------- views
    def view_order(self, index: int) -> list[int]:
        """The fixed order of object `index`'s views; the first k are its k-view input."""
        if self.view_seed is None:
            return list(range(self.n_renderings))
        o = self.objects[index]
        g = seeded_generator(self.view_seed, stable_hash(o.taxonomy_id, o.model_id))
        return torch.randperm(self.n_renderings, generator=g).tolist()

    def select_views(self, index: int, n_views: int, generator: torch.Generator | None = None) -> list[int]:
        if not 1 <= n_views <= self.n_renderings:
            raise UsageError(f"n_views={n_views}: expected 1..{self.n_renderings} (renderings per object)")
        if self.views == "fixed":
            return self.view_order(index)[:n_views]
        return torch.randperm(self.n_renderings, generator=generator)[:n_views].tolist()

    # ---------------------------------------------------------------- checks before any work
    def check_files(self, workers: int = 8) -> None:
        """DataError naming the first unusable file of the split, in object order: a rendering missing,
        unreadable, not RGBA or over MAX_PIXELS pixels, or a voxel file missing, malformed or not n_vox^3.
        Reads headers only (seconds for tens of thousands of files); `build_cache` decodes everything."""
        from lego.data.binvox import read_binvox_header

        def problem(o: ObjectRecord) -> str | None:
            for path in o.renderings:
                found = rendering_header_problem(path)
                if found:
                    return found
            try:
                read_binvox_header(o.voxel, expected_dim=self.n_vox)
            except DataError as err:
                return str(err)
            return None

        with ThreadPoolExecutor(max(1, workers)) as pool:
            for found in pool.map(problem, self.objects):
                if found:
                    raise DataError(found)

    def views_present(self, n_views: int) -> list[tuple[int, str | None]]:
        """Per object: (how many of its first `n_views` views are there before the first missing one, the path of
        that missing one or None)."""
        out = []
        for index, o in enumerate(self.objects):
            count, missing = 0, None
            for v in self.view_order(index)[:n_views]:
                if not os.path.isfile(o.renderings[v]):
                    missing = o.renderings[v]
                    break
                count += 1
            out.append((count, missing))
        return out

    # ---------------------------------------------------------------- raw data
    def cache_bytes(self) -> int:
        """Memory the in-memory cache takes (images + voxels)."""
        return len(self) * (self.n_renderings * 4 * self.side**2 + self.n_vox**3)

    def _decode_object(self, index: int) -> tuple[torch.Tensor, torch.Tensor]:
        o = self.objects[index]
        raw = self._resize([read_rendering(p) for p in o.renderings])
        return raw, self._read_volume(index)

    def build_cache(self) -> None:
        """Decode every rendering once (uint8 RGBA at cache_side(S)) and every voxel grid."""
        if self._raw is not None:
            return
        n = len(self)
        raw = torch.empty((n, self.n_renderings, 4, self.side, self.side), dtype=torch.uint8)
        vox = torch.empty((n, self.n_vox, self.n_vox, self.n_vox), dtype=torch.bool)

        def work(i: int) -> None:
            raw[i], vox[i] = self._decode_object(i)

        from tqdm import tqdm

        with torch_threads(self.threads), ThreadPoolExecutor(max(1, self.cache_threads)) as pool:
            jobs = pool.map(work, range(n))  # PIL decodes without the GIL
            list(tqdm(jobs, total=n, desc=f"caching {self.split}", unit="obj", disable=None, leave=False))
        self._raw, self._vox = raw, vox

    def _resize(self, images: list[torch.Tensor]) -> torch.Tensor:
        """uint8 (4, H, W) images (all one size) -> (n, 4, C, C)."""
        sizes = {tuple(im.shape[1:]) for im in images}
        if len(sizes) > 1:  # mixed sizes: resize one by one
            return torch.cat([T.resize_rgba(im[None], self.side) for im in images])
        return T.resize_rgba(torch.stack(images), self.side)

    def _read_volume(self, index: int) -> torch.Tensor:
        return torch.from_numpy(read_binvox(self.objects[index].voxel, expected_dim=self.n_vox))

    def load_raw(self, index: int, views: Sequence[int]) -> torch.Tensor:
        """uint8 RGBA (v, 4, C, C) of the chosen views of object `index`."""
        if self._raw is not None:
            return self._raw[index, list(views)]
        o = self.objects[index]
        return self._resize([read_rendering(o.renderings[v]) for v in views])

    def load_volume(self, index: int) -> torch.Tensor:
        """float32 (32, 32, 32) occupancy in {0, 1}, indexed as binvox_rw read_as_3d_array."""
        grid = self._vox[index] if self._vox is not None else self._read_volume(index)
        return grid.float()

    # ---------------------------------------------------------------- samples and batches
    def load_batch(self, indices: Sequence[int], n_views: int, seed: int | None = None) -> dict:
        """A batch of `indices`, each with `n_views` views; all randomness from `seed`.

        Returns {"images": float32 (b, v, 3, S, S), "volume": float32 (b, 32, 32, 32),
        "views": int64 (b, v) rendering indices, "taxonomy_id"/"model_id"/"category": list[str]}.
        """
        with torch_threads(self.threads):
            g = seeded_generator(self.seed if seed is None else seed)
            views = [self.select_views(i, n_views, g) for i in indices]
            raw = torch.stack([self.load_raw(i, vs) for i, vs in zip(indices, views)])  # (b, v, 4, C, C)
            if self.train:
                images = T.train_pipeline(raw, self.image_size, g, augment=self.augment,
                                          random_crop=self.random_crop)
            else:
                images = T.eval_pipeline(raw, self.image_size)
            volume = torch.stack([self.load_volume(i) for i in indices])
        objs = [self.objects[i] for i in indices]
        return {
            "images": images.float().contiguous(),
            "volume": volume,
            "views": torch.tensor(views, dtype=torch.long),
            "taxonomy_id": [o.taxonomy_id for o in objs],
            "model_id": [o.model_id for o in objs],
            "category": [o.category for o in objs],
        }

    def __getitem__(self, index: int) -> dict:
        """One sample: "images" (v, 3, S, S), "volume" (32, 32, 32), "views" (v,), ids as str.

        Random draws come from (seed, index), so the same index gives the same sample.
        """
        if not 0 <= index < len(self):
            raise IndexError(index)
        batch = self.load_batch([index], self.n_views, seed=stable_hash(str(self.seed), str(index)))
        return {k: (v[0] if isinstance(v, (torch.Tensor, list)) else v) for k, v in batch.items()}


def eval_dataset(root: str | os.PathLike, image_size: int, n_views: int, split: str = "test", *,
                 categories: Iterable[str] | None = None, taxonomy_file: str | os.PathLike | None = None,
                 view_seed: int | None = None, cache: bool = False, **layout) -> ShapeNetDataset:
    """The evaluation dataset: each object with its first `n_views` fixed views, test pipeline.

    Views are nested: images[:, :k] of an `n_views` dataset are exactly the k-view inputs, so the
    1..20 view evaluation loads n_views=20 once and slices. Items collate with the default
    collate into the batch contract.
    """
    return ShapeNetDataset(root, split, image_size=image_size, n_views=n_views, views="fixed", train=False,
                           categories=categories, taxonomy_file=taxonomy_file, view_seed=view_seed,
                           cache=cache, **layout)


test_dataset = eval_dataset  # the name the eval helper asked for
test_dataset.__test__ = False  # pytest must not collect it when a test module imports it
