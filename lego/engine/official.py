"""The authors' published LegoFormer-M/-S checkpoints in `lego`: safe loading, key mapping, and the public
test-time protocol.

The public repository (faridyagubbayli/LegoFormer) distributes PyTorch Lightning checkpoints
(`legoformer_m.ckpt`, `legoformer_s.ckpt`) whose "state_dict" holds the LightningModule's weights:

    backbone.vgg.{0,2,5,7,10,12,14,17}.*      VGG16 features[:18]                 -> embedding.stem.*
    backbone.layer{1,2,3}.{0,1}.*  (-M)       conv + BN of the three conv blocks  -> embedding.neck.{0,1 | 3,4 | 7,8}.*
    backbone.channel_reducer.{0,1}.*  (-S)    the 1x1 conv block                  -> embedding.neck.{0,1}.*
    view_embedder.*  (-M)                     flattened 8x8x64 map -> token       -> embedding.proj.*
    learned_queries                           (12, 768)                           -> scheme.queries
    transformer.{encoder,decoder}.layers.i.*  nn.MultiheadAttention + pre-norm    -> {encoder,decoder}.layers.i.*
    transformer.{encoder,decoder}.last_norm.* the final LayerNorms                -> {encoder,decoder}.norm.*
    output_layer.linear_{z,y,x}.*             FC_{z,y,x}                          -> scheme.to_{z,y,x}.*

`import_official(ckpt, variant, out)` (CLI: `python -m lego import-official CKPT --variant m|s --out model.pt`)
checks that every public key is used and every one of ours filled, with the shapes of the published
widths, and writes our plain-dict checkpoint (lego.engine.checkpoint) with `official_config(variant)`, the
config that computes what the public code computes.

Loading never runs code from the file: `weights_only=True` first; a Lightning 1.2-era file that
pickles other objects (callback classes, omegaconf containers) is read with `RestrictedUnpickler`,
which rebuilds tensors and plain containers and turns every other class into an inert `Opaque`.

The public test-time protocol (its eval.py, `eval_pipeline="public"`): see `public_eval_images`,
`public_views` and `evaluate_public`.
"""

from __future__ import annotations

import dataclasses
import io
import os
import pickle
import random
import re
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import torch
import torch.nn.functional as F

from lego.base.config import LegoConfig
from lego.base.errors import DataError, UsageError
from lego.base.presets import get_preset
from lego.engine.checkpoint import CheckpointError, load_quietly

VARIANTS = ("m", "s")
CHECKPOINT_NAMES = {"m": "legoformer_m.ckpt", "s": "legoformer_s.ckpt"}
PUBLIC_REPO = "https://github.com/faridyagubbayli/LegoFormer"


# ==================================================================================== configs
def official_config(variant: str, base: LegoConfig | None = None) -> LegoConfig:
    """The config under which our model computes what the public LegoFormer-`variant` computes.

    `base` (default: preset paper-m / paper-s) supplies the widths; tests pass narrower ones.
    """
    if variant not in VARIANTS:
        raise UsageError(f"--variant {variant!r}: expected m or s")
    cfg = base if base is not None else get_preset(f"paper-{variant}")
    changes: dict[str, Any] = {"variant": variant, "query_init": "uniform", "pretrained_backbone": False,
                               "freeze_backbone": True, "scheme": "lego", "pre_norm": True, "share_layers": False,
                               "clip_output": True, "eval_pipeline": "public"}
    if variant == "s":  # public -S: raw 4x4x48 patches, no decoder mask, its own token layout
        changes.update(s_patch_projection=False, decoder_mask="none", s_token_layout="public", train_views=1,
                       val_views=1)
    else:
        changes.update(decoder_mask="no_self")
    return dataclasses.replace(cfg, **changes).validate()


# ==================================================================================== safe loading
class Opaque:
    """An inert stand-in for a pickled object of a class we do not rebuild (it never runs that class's code).

    `module` and `name` say what it stood for; the arguments and state it was given are kept as data.
    """

    module = "?"
    name = "?"

    def __new__(cls, *args, **kwargs):
        obj = object.__new__(cls)
        obj.__dict__.update(_args=args, _kwargs=kwargs, _state=None, _items=[], _entries={})
        return obj

    def __init__(self, *args, **kwargs):
        pass

    def __setstate__(self, state):
        self.__dict__["_state"] = state

    def append(self, item):
        self._items.append(item)

    def extend(self, items):
        self._items.extend(items)

    def __setitem__(self, key, value):
        self._entries[key] = value

    def __repr__(self) -> str:
        return f"<Opaque {self.module}.{self.name}>"


_OPAQUE: dict[tuple[str, str], type] = {}


def _opaque(module: str, name: str) -> type:
    key = (module, name)
    if key not in _OPAQUE:
        safe = re.sub(r"\W", "_", name) or "Anon"
        _OPAQUE[key] = type(f"Opaque_{safe}", (Opaque,), {"module": module, "name": name})
    return _OPAQUE[key]


# What a checkpoint may rebuild: tensors (torch's own rebuild functions) and plain containers.
_ALLOWED = {
    ("collections", "OrderedDict"), ("builtins", "set"), ("builtins", "frozenset"), ("builtins", "slice"),
    ("builtins", "complex"), ("builtins", "bytearray"), ("_codecs", "encode"),
    ("torch._utils", "_rebuild_tensor"), ("torch._utils", "_rebuild_tensor_v2"),
    ("torch._utils", "_rebuild_tensor_v3"), ("torch._utils", "_rebuild_parameter"),
    ("torch._utils", "_rebuild_parameter_with_state"), ("torch", "Size"), ("torch", "device"),
}


class RestrictedUnpickler(pickle.Unpickler):
    """Rebuilds tensors and plain containers; every other global becomes an inert `Opaque` subclass.

    Nothing a pickle names is imported or called unless it is in `_ALLOWED` (or a torch dtype), so a
    file that would run code when unpickled (os.system, builtins.exec, ...) only yields placeholders.
    torch.load resolves storage types ("...Storage") itself before asking this class.
    """

    def find_class(self, module: str, name: str):
        if (module, name) in _ALLOWED:
            return super().find_class(module, name)
        if module == "torch" and isinstance(getattr(torch, name, None), torch.dtype):
            return getattr(torch, name)
        return _opaque(module, name)


class _RestrictedPickleModule:
    """The `pickle_module` torch.load is given: its Unpickler and load are the restricted ones."""

    Unpickler = RestrictedUnpickler
    UnpicklingError = pickle.UnpicklingError
    __name__ = "lego.engine.official.restricted_pickle"

    @staticmethod
    def load(file, **kwargs):
        return RestrictedUnpickler(file, **kwargs).load()

    @staticmethod
    def loads(data: bytes, **kwargs):
        return RestrictedUnpickler(io.BytesIO(data), **kwargs).load()


def safe_load(path: str | os.PathLike) -> Any:
    """torch.load without running code from the file: weights_only=True where it suffices, else the
    restricted unpickler. A missing, truncated or non-checkpoint file is a one-line DataError."""
    path = Path(path)
    if not path.is_file():
        raise DataError(f"{path}: checkpoint not found (expected the public {CHECKPOINT_NAMES['m']} or "
                        f"{CHECKPOINT_NAMES['s']}, see {PUBLIC_REPO} 'Pre-trained models')")
    try:
        return load_quietly(path, weights_only=True)  # a plain pickle's protocol warning would come first
    except CheckpointError:  # cannot be read (its permissions): no second try
        raise
    except pickle.UnpicklingError:
        pass  # a class weights_only refuses (e.g. a Lightning callback): read it restricted instead
    except Exception as err:  # noqa: BLE001 - a damaged file fails in many ways (zip, EOF, unpickling)
        raise DataError(f"{path}: cannot read the checkpoint ({_first_line(err)}); the file is truncated or "
                        "not a PyTorch checkpoint") from None
    try:
        return load_quietly(path, pickle_module=_RestrictedPickleModule, weights_only=False)
    except Exception as err:  # noqa: BLE001 - as above
        raise DataError(f"{path}: cannot read the checkpoint ({_first_line(err)}); the file is truncated or "
                        "not a PyTorch checkpoint") from None


def _first_line(err: BaseException) -> str:
    text = str(err).strip()
    return (text.splitlines()[0] if text else type(err).__name__)[:160]


# ==================================================================================== key mapping
_NECK_M = {"0": "layer1.0", "1": "layer1.1", "3": "layer2.0", "4": "layer2.1", "7": "layer3.0", "8": "layer3.1"}
_NECK_S = {"0": "channel_reducer.0", "1": "channel_reducer.1"}
_ENC = {"norm_attn": "self_attn_norm", "norm_ff": "pff_norm"}
_DEC = {"self_attn": "self_attn", "cross_attn": "ed_self_attn", "norm_self": "self_attn_norm",
        "norm_cross": "ed_self_attn_norm", "norm_ff": "pff_norm"}
_ATTN = {"in_proj.weight": "in_proj_weight", "in_proj.bias": "in_proj_bias", "out_proj.weight": "out_proj.weight",
         "out_proj.bias": "out_proj.bias"}


def public_key(ours: str, variant: str) -> str:
    """Our state-dict key -> the public checkpoint's key holding the same tensor."""
    parts = ours.split(".")
    head = parts[0]
    if ours.startswith("embedding.stem."):
        return "backbone.vgg." + ".".join(parts[2:])
    if ours.startswith("embedding.neck."):
        table = _NECK_M if variant == "m" else _NECK_S
        return f"backbone.{table[parts[2]]}." + ".".join(parts[3:])
    if ours.startswith("embedding.proj."):
        return "view_embedder." + parts[2]
    if ours == "scheme.queries":
        return "learned_queries"
    if head == "scheme":  # scheme.to_z.weight -> output_layer.linear_z.weight
        return f"output_layer.linear_{parts[1][-1]}.{parts[2]}"
    if head in ("encoder", "decoder"):
        if parts[1] == "norm":
            return f"transformer.{head}.last_norm.{parts[2]}"
        i, block, rest = parts[2], parts[3], ".".join(parts[4:])
        prefix = f"transformer.{head}.layers.{i}"
        if block == "ff":  # ff.0 / ff.3 -> pff.pff.0 / pff.pff.3
            return f"{prefix}.pff.pff.{rest}"
        if block in ("self_attn", "cross_attn"):
            return f"{prefix}.{_DEC[block]}.{_ATTN[rest]}"
        return f"{prefix}.{(_ENC if head == 'encoder' else _DEC)[block]}.{rest}"
    raise KeyError(ours)


def _few(keys: Sequence[str], n: int = 4) -> str:
    keys = sorted(keys)
    more = f" (+{len(keys) - n} more)" if len(keys) > n else ""
    return ", ".join(keys[:n]) + more


def detect_variant(state: dict[str, Any]) -> str | None:
    """"m", "s" or None from the public keys that only one variant has."""
    if any(k.startswith("backbone.channel_reducer.") for k in state):
        return "s"
    if any(k.startswith(("view_embedder.", "backbone.layer1.")) for k in state):
        return "m"
    return None


def public_state_dict(raw: Any, path: str | os.PathLike) -> dict[str, torch.Tensor]:
    """The public weights of a loaded file: a Lightning checkpoint's "state_dict" (or a bare state dict)."""
    if isinstance(raw, dict) and isinstance(raw.get("state_dict"), dict):
        state = raw["state_dict"]
    elif isinstance(raw, dict) and raw and all(isinstance(v, torch.Tensor) for v in raw.values()):
        state = raw
    else:
        have = sorted(map(str, raw))[:6] if isinstance(raw, dict) else type(raw).__name__
        raise DataError(f"{path}: no 'state_dict' in the checkpoint (it has {have}); expected the public "
                        "Lightning checkpoint of LegoFormer-M or -S")
    bad = [str(k) for k, v in state.items() if not isinstance(k, str) or not isinstance(v, torch.Tensor)]
    if bad:
        raise DataError(f"{path}: state_dict entries that are not tensors: {_few(bad)}")
    return dict(state)


def map_state_dict(state: dict[str, torch.Tensor], variant: str, cfg: LegoConfig, path: str | os.PathLike
                   ) -> dict[str, torch.Tensor]:
    """Public weights -> our state dict for `cfg`; every public key used, every one of ours filled, shapes equal.

    Anything else is a one-line DataError naming the file and the keys.
    """
    from lego.model import build_model

    found = detect_variant(state)
    if found is not None and found != variant:
        raise DataError(f"{path}: --variant {variant}, but this is a LegoFormer-{found.upper()} checkpoint "
                        f"(it has {'backbone.channel_reducer.*' if found == 's' else 'view_embedder.*'}); "
                        f"use --variant {found}")
    with torch.device("meta"):  # names, shapes and dtypes only: no memory, no initialisation cost
        ours = build_model(cfg).state_dict()
    wanted = {public_key(k, variant): k for k in ours}
    missing = [k for k in wanted if k not in state]
    extra = [k for k in state if k not in wanted]
    if missing or extra:
        what = "; ".join(s for s in (f"missing {len(missing)} key(s): {_few(missing)}" if missing else "",
                                     f"unexpected {len(extra)} key(s): {_few(extra)}" if extra else "") if s)
        raise DataError(f"{path}: not the public LegoFormer-{variant.upper()} layout ({what})")
    wrong = [f"{k} {tuple(state[k].shape)} (expected {tuple(ours[o].shape)})"
             for k, o in wanted.items() if tuple(state[k].shape) != tuple(ours[o].shape)]
    if wrong:
        raise DataError(f"{path}: {len(wrong)} tensor(s) of another width than the published "
                        f"LegoFormer-{variant.upper()} (d_model={cfg.d_model}, d_ff={cfg.d_ff}): {_few(wrong, 2)}")
    return {o: state[k].detach().to(ours[o].dtype) for k, o in wanted.items()}


def load_official(path: str | os.PathLike, variant: str, *, base: LegoConfig | None = None):
    """-> (our model in eval mode with the public weights, its config, metadata of the public file)."""
    from lego.model import build_model

    cfg = official_config(variant, base)
    raw = safe_load(path)
    state = map_state_dict(public_state_dict(raw, path), variant, cfg, path)
    model = build_model(cfg)
    model.load_state_dict(state, strict=True)
    meta = {"source": str(path), "variant": variant}
    if isinstance(raw, dict):
        for key in ("epoch", "global_step", "pytorch-lightning_version"):
            if isinstance(raw.get(key), (int, str)):
                meta[key.replace("-", "_")] = raw[key]
    return model.eval(), cfg, meta


def import_official(path: str | os.PathLike, variant: str, out: str | os.PathLike, *,
                    base: LegoConfig | None = None) -> Path:
    """Read a public checkpoint and write our plain-dict checkpoint (atomically; nothing on error)."""
    from lego.engine.checkpoint import save_model

    out = Path(out)
    if out.resolve() == Path(path).resolve():
        raise UsageError(f"--out {out}: would overwrite the public checkpoint; choose another file")
    model, cfg, meta = load_official(path, variant, base=base)
    return save_model(out, model, cfg, preset=f"official-{variant}", official=meta,
                      global_step=meta.get("global_step"))


# ==================================================================================== public test-time protocol
PUBLIC_CROP = 128  # eval.py: CenterCrop((224, 224), (128, 128)) of the 137 px rendering
PUBLIC_BACKGROUND = 240  # test_rand_bg_color_range [[240, 240]] * 3
PUBLIC_SEED = 0  # base_config.yaml seed, pl.seed_everything(0) in eval.py
PUBLIC_RENDERINGS = 24


def public_eval_images(rgba: torch.Tensor, image_size: int = 224) -> torch.Tensor:
    """uint8 RGBA renderings (..., 4, H, W) at their stored size -> model input (..., 3, S, S), as eval.py makes it.

    The public pipeline (cv2 + Pix2Vox transforms): read BGRA as float in [0, 1]; crop the centre
    128 x 128 (offset (W - 128) // 2; no crop if the image is not larger); cv2.resize to S, bilinear
    with half-pixel centres and no antialiasing, on all four channels un-premultiplied; pixels whose
    *resized* alpha is exactly 0 take the background 240/255, the others keep their RGB; normalise
    with mean 0.5 / std 0.5; channels stay in cv2's B, G, R order.
    """
    lead, (c, h, w) = rgba.shape[:-3], rgba.shape[-3:]
    if c != 4:
        raise ValueError(f"rgba: expected 4 channels, got {c}")
    x = rgba.reshape(-1, 4, h, w).float() / 255.0
    if h > PUBLIC_CROP and w > PUBLIC_CROP:
        top, left = (h - PUBLIC_CROP) // 2, (w - PUBLIC_CROP) // 2
        x = x[:, :, top:top + PUBLIC_CROP, left:left + PUBLIC_CROP]
    x = F.interpolate(x, size=(image_size, image_size), mode="bilinear", align_corners=False, antialias=False)
    rgb, alpha = x[:, :3], x[:, 3:]
    rgb = torch.where(alpha == 0, torch.full_like(rgb, PUBLIC_BACKGROUND / 255.0), rgb)
    out = (rgb.flip(1) - 0.5) / 0.5  # RGB -> BGR, as cv2.imread delivers
    return out.reshape(*lead, 3, image_size, image_size)


def public_views(n_objects: int, n_views: int, seed: int = PUBLIC_SEED,
                 n_renderings: int = PUBLIC_RENDERINGS) -> list[list[int]]:
    """The views eval.py gives each test object: `random.sample(range(24), k)` per object in file-list
    order, from Python's `random` seeded once (pl.seed_everything) per run of eval.py, one run per k.
    So the k-view and (k+1)-view inputs of an object are not nested, unlike our protocol."""
    rng = random.Random(seed)
    return [rng.sample(range(n_renderings), n_views) for _ in range(n_objects)]


@torch.no_grad()
def evaluate_public(model, cfg: LegoConfig, data_root: str | os.PathLike, views: Sequence[int], *,
                    split: str = "test", max_objects: int | None = None, per_category: int | None = None,
                    with_fscore: bool = True,
                    threshold: float | None = None, device: str | torch.device = "cpu", progress: bool = False,
                    batch_size: int = 4, seed: int = PUBLIC_SEED, per_object: bool = False,
                    meta: dict | None = None) -> dict[str, Any]:
    """`lego.engine.evaluate.evaluate`'s results, measured the way the public eval.py measures them.

    One pass per view count k (eval.py runs once per k): objects in taxonomy file order, the views of
    `public_views`, images through `public_eval_images` from the stored PNGs, IoU at tau with `>=`;
    the sample-weighted mean over objects is the public number (Lightning averages its batch-1 logs).
    `max_objects` keeps the first objects of that order, `per_category` the first of each category;
    either way every object keeps the views the full public run gives it.
    """
    import time

    from lego.base.progress import progress as progress_bar
    from lego.base.views import parse_views
    from lego.compute.scoring import FSCORE_THRESHOLD, results_dict, score
    from lego.data.layout import read_rendering
    from lego.data.shapenet import list_objects

    views = parse_views(views)
    tau = cfg.threshold if threshold is None else threshold
    objects = list_objects(data_root, split)
    if not objects:
        raise DataError(f"{data_root}: no objects in split {split!r}")
    keep = list(range(len(objects) if max_objects is None else min(max_objects, len(objects))))
    if per_category is not None:
        counts: dict[str, int] = {}
        kept = []
        for i in keep:
            tid = objects[i].taxonomy_id
            counts[tid] = counts.get(tid, 0) + 1
            if counts[tid] <= per_category:
                kept.append(i)
        keep = kept
    model = model.to(device).eval()
    t0 = time.perf_counter()
    by_object: dict[int, dict[str, Any]] = {}
    for k in views:
        if k > len(objects[0].renderings):
            raise UsageError(f"--views {k}: more than the {len(objects[0].renderings)} renderings per object")
        chosen = public_views(len(objects), k, seed, len(objects[0].renderings))
        for start in progress_bar(range(0, len(keep), batch_size), enabled=progress, desc=f"eval k={k}",
                                  unit="batch"):
            idx = keep[start:start + batch_size]
            raw = torch.stack([torch.stack([read_rendering(objects[i].renderings[v]) for v in chosen[i]])
                               for i in idx])  # (b, k, 4, 137, 137)
            images = public_eval_images(raw, cfg.image_size).to(device)
            gt = torch.stack([_read_volume(objects[i].voxel, cfg.n_vox) for i in idx])
            iou, fs = score(model(images)["volume"], gt, tau, with_fscore=with_fscore)
            for j, i in enumerate(idx):
                o = objects[i]
                rec = by_object.setdefault(i, {"taxonomy_id": o.taxonomy_id, "model_id": o.model_id,
                                               "category": o.category, "iou": {},
                                               "fscore": {} if with_fscore else None})
                rec["iou"][str(k)] = float(iou[j])
                if with_fscore:
                    rec["fscore"][str(k)] = float(fs[j])
    records = [by_object[i] for i in sorted(by_object)]
    return results_dict({"data_root": str(data_root), "split": split, "n_objects": len(records), "views": list(views),
                         "threshold": tau, "fscore_threshold": FSCORE_THRESHOLD, "variant": cfg.variant,
                         "scheme": cfg.scheme, "reuse_features": False,
                         "protocol": "public eval.py (random views per object, seed "
                         f"{seed}; 128 px centre crop, bilinear resize, BGR, background {PUBLIC_BACKGROUND})",
                         "seconds": round(time.perf_counter() - t0, 2), **(meta or {})}, records, views, per_object)


def _read_volume(path: str, n_vox: int) -> torch.Tensor:
    from lego.data.binvox import read_binvox

    return torch.from_numpy(read_binvox(path, expected_dim=n_vox)).float()
