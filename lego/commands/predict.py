"""`python -m lego predict --ckpt CKPT IMAGES... --out DIR [--background R,G,B]`: reconstruct from your own images.

Images of any size and shape: each is padded to a square with transparent pixels (the object is
kept whole), resized like the renderings, then sent through the test pipeline (centre crop,
composited on the test background, normalised; `lego.data.transforms.eval_pipeline`).
  - RGBA images: the alpha channel marks the object (transparent = background), as in ShapeNet.
  - RGB images: opaque; with `--background R,G,B`, pixels within `--tolerance` of that colour
    (e.g. a white or green-screen backdrop) count as background and get the test background.
  - 16-bit images (e.g. 16-bit grayscale PNGs, mode I;16): scaled from their 0..65535 range to 8 bits
    (values above 65535 or floating-point images are refused, as are images over
    lego.data.transforms.MAX_PIXELS pixels, 8192x8192).
All images are views of one object: -M attends over all of them; -S is meant for one.

Writes into DIR:
    prediction.binvox   the occupancy grid at tau (cfg.threshold; lego.data.binvox, R2N2 axis order)
    prediction.obj/.glb the mesh of that grid (lego.compute.mesh)
    volume.npy          the occupancy probabilities (32, 32, 32) float32
    parts/part_XX.binvox  each query's rank-1 part at tau (scheme "lego"), and
    parts/factors.npz   the factors z, y, x, each (q, 32): part q = z[q] (x) y[q] (x) x[q]
    summary.json        inputs, checkpoint, occupied voxels
"""

from __future__ import annotations

import os
from pathlib import Path

from lego.commands.cli import add_expected_config_args, expected_config_from_args


def register(sub) -> None:
    p = sub.add_parser("predict", help="reconstruct a voxel grid and a mesh from your own images")
    p.add_argument("images", nargs="+", metavar="IMAGE", help="views of one object (PNG/JPEG, any size)")
    p.add_argument("--ckpt", required=True, metavar="CKPT", help="model.pt or a Lightning .ckpt written by `train`")
    p.add_argument("--out", required=True, metavar="DIR", help="output folder")
    p.add_argument("--background", default=None, metavar="R,G,B",
                   help="RGB images: the backdrop colour to treat as background (0-255 each)")
    p.add_argument("--tolerance", type=int, default=12, help="with --background: max per-channel difference")
    p.add_argument("--threshold", type=float, default=None, help="occupancy threshold (default: the checkpoint's)")
    add_expected_config_args(p)
    p.add_argument("--device", default="cpu")
    p.set_defaults(func=run)


def parse_background(text: str | None) -> tuple[int, int, int] | None:
    from lego.base.errors import UsageError

    if text is None:
        return None
    try:
        values = tuple(int(v) for v in text.split(","))
    except ValueError:
        values = ()
    if len(values) != 3 or not all(0 <= v <= 255 for v in values):
        raise UsageError(f"--background {text!r}: expected R,G,B with three integers in 0..255, e.g. 255,255,255")
    return values  # type: ignore[return-value]


def _to_rgba(im, path: str):
    """A PIL image -> uint8 (H, W, 4). 16-bit and 32-bit integer grey levels are scaled from 0..65535
    (PIL's own convert would clip them at 255, turning most pixels white); other high-bit images are refused."""
    import numpy as np

    from lego.base.errors import DataError

    if im.mode.startswith("I;16") or (im.mode == "I" and im.format == "PNG"):  # a 16-bit PNG is "I" in older PIL
        grey = np.asarray(im).astype(np.int64)
        if grey.size and (grey.min() < 0 or grey.max() > 65535):
            raise DataError(f"{path}: image mode {im.mode} with values {grey.min()}..{grey.max()}, expected 8-bit or "
                            "16-bit (0..65535) pixel values")
        grey = np.round(grey * (255 / 65535)).astype(np.uint8)
        return np.stack([grey, grey, grey, np.full_like(grey, 255)], -1)
    if im.mode in ("I", "F"):
        raise DataError(f"{path}: image mode {im.mode} (32-bit pixels of unknown range), expected an 8-bit or 16-bit "
                        "PNG or a JPEG")
    return np.asarray(im.convert("RGBA")).copy()


def read_image(path: str | os.PathLike, background: tuple[int, int, int] | None = None, tolerance: int = 12):
    """An image file -> uint8 RGBA (4, H, W) square (padded with transparent pixels). DataError if unreadable."""
    import warnings

    import numpy as np
    import torch
    from PIL import Image, UnidentifiedImageError

    from lego.base.errors import DataError
    from lego.data.transforms import MAX_PIXELS  # the cap every image reader shares

    path = str(path)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("error", Image.DecompressionBombWarning)
            with Image.open(path) as im:
                w, h = im.size
                if w * h > MAX_PIXELS:
                    raise DataError(f"{path}: image is {w}x{h} pixels, expected at most 8192x8192 ({MAX_PIXELS} "
                                    "pixels); resize it first")
                im.load()
                has_alpha = im.mode in ("RGBA", "LA", "PA") or (im.mode == "P" and "transparency" in im.info)
                arr = _to_rgba(im, path)  # (H, W, 4)
    except DataError:
        raise
    except FileNotFoundError:
        raise DataError(f"{path}: image not found (expected a PNG or JPEG file)") from None
    except (Image.DecompressionBombError, Image.DecompressionBombWarning) as err:
        raise DataError(f"{path}: image too large to decode safely ({err}); expected at most 8192x8192 "
                        f"({MAX_PIXELS} pixels)") from None
    except (UnidentifiedImageError, OSError, ValueError, SyntaxError) as err:
        raise DataError(f"{path}: cannot read image ({type(err).__name__}); expected a PNG or JPEG file") from None
    if background is not None and not has_alpha:
        diff = np.abs(arr[..., :3].astype(np.int16) - np.array(background, np.int16)).max(-1)
        arr[..., 3] = np.where(diff <= tolerance, 0, 255)
    h, w = arr.shape[:2]
    side = max(h, w)
    square = np.zeros((side, side, 4), np.uint8)  # transparent: becomes the test background
    top, left = (side - h) // 2, (side - w) // 2
    square[top:top + h, left:left + w] = arr
    return torch.from_numpy(square).permute(2, 0, 1).contiguous()  # (4, side, side)


def images_to_input(paths, image_size: int, background=None, tolerance: int = 12):
    """Image files -> model input (1, v, 3, S, S), exactly as the test pipeline prepares renderings."""
    import torch

    from lego.data import transforms as T

    raw = [T.resize_rgba(read_image(p, background, tolerance)[None], T.cache_side(image_size)) for p in paths]
    return T.eval_pipeline(torch.cat(raw)[None], image_size)  # (1, v, 3, S, S)


def write_prediction(out: dict, cfg, out_dir: str | os.PathLike, threshold: float) -> dict[str, str]:
    """The model's output dict (batch of one) -> the files listed in the module docstring."""
    import numpy as np

    from lego.base.atomic import atomic_path
    from lego.compute.mesh import export_mesh, voxels_to_mesh
    from lego.data.binvox import write_binvox

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    volume = out["volume"][0].detach().cpu().float()  # (n, n, n)
    grid = (volume >= threshold).numpy()
    n = grid.shape[0]
    write_binvox(out_dir / "prediction.binvox", grid, (0.0, 0.0, 0.0), 1.0)
    files = {"binvox": str(out_dir / "prediction.binvox")}
    mesh = voxels_to_mesh(grid)
    for ext in ("obj", "glb"):
        files[ext] = str(export_mesh(mesh, out_dir / f"prediction.{ext}"))
    with atomic_path(out_dir / "volume.npy") as tmp:  # the temporary name keeps .npy, so np.save adds nothing
        np.save(tmp, volume.numpy().astype(np.float32))
    files["volume"] = str(out_dir / "volume.npy")
    if "factors" in out:
        from lego.model import part_volumes

        z, y, x = (out["factors"][k][:1].detach().cpu().float() for k in ("z", "y", "x"))  # (1, q, n)
        parts = part_volumes(z, y, x)[0]  # (q, n, n, n)
        part_dir = out_dir / "parts"
        part_dir.mkdir(exist_ok=True)
        for q in range(parts.shape[0]):
            write_binvox(part_dir / f"part_{q:02d}.binvox", (parts[q] >= threshold).numpy(), (0.0, 0.0, 0.0), 1.0)
        with atomic_path(part_dir / "factors.npz") as tmp:
            np.savez(tmp, z=z[0].numpy(), y=y[0].numpy(), x=x[0].numpy())
        files["parts"] = str(part_dir)
    files["occupied_voxels"] = int(grid.sum())
    files["n_vox"] = n
    return files


def run(args) -> int:
    import json

    import torch

    from lego.base.atomic import write_json
    from lego.base.errors import UsageError
    from lego.commands.preflight import check_device, not_an_input, writable_folder
    from lego.engine.checkpoint import load_model

    background = parse_background(args.background)
    if args.threshold is not None and not 0 < args.threshold < 1:
        raise UsageError(f"--threshold {args.threshold}: expected a value in (0, 1)")
    writable_folder(args.out)  # before any work: also refuses an --out that is an existing file
    out = Path(args.out)
    written = [out / name for name in ("prediction.binvox", "prediction.obj", "prediction.glb", "volume.npy",
                                       "summary.json", "parts/factors.npz")]
    not_an_input(written, [*args.images, args.ckpt])
    if not 0 <= args.tolerance <= 255:
        raise UsageError(f"--tolerance {args.tolerance}: expected a per-channel difference in 0..255")
    check_device(args.device)
    preset, overrides = expected_config_from_args(args)
    model, cfg = load_model(args.ckpt, preset, overrides=overrides, map_location=args.device)
    images = images_to_input(args.images, cfg.image_size, background, args.tolerance).to(args.device)
    with torch.no_grad():
        out = model(images)
    tau = cfg.threshold if args.threshold is None else args.threshold
    files = write_prediction(out, cfg, args.out, tau)
    summary = {"images": [str(p) for p in args.images], "checkpoint": str(args.ckpt), "threshold": tau, **files}
    write_json(Path(args.out) / "summary.json", summary)
    print(json.dumps(summary))
    return 0
