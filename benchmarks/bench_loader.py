"""Loader throughput vs. what training on a preset consumes, as one JSON line.

    .venv/bin/python benchmarks/bench_loader.py [--preset small] [--root DATASET] [--batches 20]

Without --root a dataset in the 3D-R2N2 layout is generated in a temporary folder by
tests/data_fixtures.py (13 categories x --objects train objects, random 137x137 RGBA PNGs).
Loader: the preset's train dataloader (LegoDataModule, cache "auto" and, for reference, no cache),
samples per second after one warm-up batch. Training: forward + backward + Adagrad step of
build_model(preset) on a batch of the preset's batch_size and train_views (4 when drawn per
batch). The issue asks for ratio = loader / train >= 3.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import tempfile
import time
from pathlib import Path

import torch
import torch.nn.functional as F

from lego.base.presets import resolve
from lego.data.taxonomy import CATEGORIES
from lego.engine.datamodules import LegoDataModule
from lego.model import build_model

REPO = Path(__file__).resolve().parents[1]


def make_dataset(root: Path, objects: int) -> Path:
    spec = importlib.util.spec_from_file_location("data_fixtures", REPO / "tests" / "data_fixtures.py")
    fixtures = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(fixtures)
    return fixtures.make_r2n2_dataset(root, categories=list(CATEGORIES), n_train=objects, n_val=0, n_test=0)


def loader_rate(cfg, root: Path, batches: int, cache) -> float:
    dm = LegoDataModule(cfg, root, cache=cache)
    dm.setup("fit")
    n, t0 = 0, None
    while n < batches:
        for batch in dm.train_dataloader():
            if t0 is None:  # the first batch pays for worker start-up
                t0, n = time.perf_counter(), 0
                continue
            n += 1
            if n >= batches:
                break
    return n * cfg.batch_size / (time.perf_counter() - t0)


def train_rate(cfg, steps: int) -> float:
    torch.manual_seed(0)
    model = build_model(cfg).train()
    opt = torch.optim.Adagrad([p for p in model.parameters() if p.requires_grad], lr=cfg.lr)
    views = cfg.train_views or 4
    images = torch.randn(cfg.batch_size, views, 3, cfg.image_size, cfg.image_size)
    target = (torch.rand(cfg.batch_size, cfg.n_vox, cfg.n_vox, cfg.n_vox) < 0.2).float()

    def step():
        kwargs = {"target": target} if cfg.scheme == "naive" else {}
        volume = model(images, **kwargs)["volume"]
        loss = F.binary_cross_entropy(volume.clamp(1e-6, 1 - 1e-6), target)
        opt.zero_grad()
        loss.backward()
        opt.step()

    step()  # warm-up
    t0 = time.perf_counter()
    for _ in range(steps):
        step()
    return steps * cfg.batch_size / (time.perf_counter() - t0)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--preset", default="small")
    p.add_argument("--root", default=None, help="an existing dataset (default: generate one)")
    p.add_argument("--objects", type=int, default=8, help="train objects per category when generating")
    p.add_argument("--batches", type=int, default=20)
    p.add_argument("--steps", type=int, default=5)
    args = p.parse_args()
    cfg = resolve(args.preset)
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(args.root) if args.root else make_dataset(Path(tmp) / "r2n2", args.objects)
        cached = loader_rate(cfg, root, args.batches, "auto")
        uncached = loader_rate(cfg, root, args.batches, False)
    training = train_rate(cfg, args.steps)
    print(json.dumps({
        "preset": args.preset, "batch_size": cfg.batch_size, "train_views": cfg.train_views or "drawn",
        "image_size": cfg.image_size, "num_workers": cfg.num_workers, "torch_threads": torch.get_num_threads(),
        "loader_samples_per_s": round(cached, 1), "loader_uncached_samples_per_s": round(uncached, 1),
        "train_samples_per_s": round(training, 1), "ratio": round(cached / training, 2),
        "ratio_uncached": round(uncached / training, 2),
    }))


if __name__ == "__main__":
    main()
