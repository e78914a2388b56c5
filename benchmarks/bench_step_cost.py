"""What one `small` training step on cached stem features costs, and what a cheaper step would buy.

    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/bench_step_cost.py [--preset small] [--data data/synthetic-small]
        [--variant "KEY=VALUE,KEY=VALUE" ...] [--compile] [--steps 30] [--repeats 5]

`make tables` is training for three quarters of its CPU time, so its length follows the cost of this
step. Every variant (default: the preset itself, larger batches, a narrower model, two decoder layers, the naive schemes)
is built in this one process on one torch thread and timed interleaved (variant 1, 2, ..., 1, 2, ...),
--repeats times --steps steps each, on the same batches: what `benchmarks/bench_train_speed.py`'s
feature path times (building the batch from the feature cache, forward, loss, backward, fused AdamW,
the moving average's update). CPU time is `time.process_time()`. The features come from the preset's
own untrained stem (a step's cost does not depend on the stem's weights).

Prints ms per step, ms per training sample and, from the batch-size variants of the preset, a
straight-line fit cost(b) = fixed + b * per_sample (what a step costs whatever its batch, and what
each sample adds). --compile adds the preset's step under `torch.compile` (its compile time is
printed apart). Last line: the figures as one JSON object.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_train_speed import interleaved_ms, make_step  # noqa: E402

from lego.base.presets import resolve  # noqa: E402
from lego.compute.losses import clipped_mse_loss, mse_loss  # noqa: E402
from lego.data.datamodule import ViewCountBatchSampler  # noqa: E402
from lego.engine.datamodules import LegoDataModule  # noqa: E402
from lego.engine.lit import LitLegoFormer
from lego.engine.stem import FeatureDataset, extract_features, state_hash  # noqa: E402

DEFAULT_VARIANTS = ["", "batch_size=24", "batch_size=32", "batch_size=48", "d_ff=128", "m_channels=32",
                    "d_ff=128,m_channels=32", "n_dec_layers=2", "scheme=naive", "scheme=naive_nar",
                    "scheme=naive_full"]


def batch_specs(cfg, n_objects: int):
    views = cfg.train_views if cfg.train_views else (cfg.train_views_low, cfg.train_views_high)
    return ViewCountBatchSampler(n_objects, cfg.batch_size, 1 if cfg.variant == "s" else views, seed=0,
                                 world_size=1).specs(0)


def compiled_step(lit: LitLegoFormer, dataset, specs):
    """`make_step` with the model's forward and loss under torch.compile."""
    model, cfg = lit.model, lit.cfg

    def loss_of(features, volume):
        out = model.decode(model.embedding.from_features(features), target=volume if cfg.scheme == "naive" else None)
        return clipped_mse_loss(out["volume_sum"], volume) if "volume_sum" in out else mse_loss(out["volume"], volume)

    compiled = torch.compile(loss_of)
    return make_step(lit, dataset, specs, loss_of=lambda batch: compiled(batch["features"], batch["volume"]))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--preset", default="small")
    ap.add_argument("--data", default="data/synthetic-small")
    ap.add_argument("--variant", action="append", default=None,
                    help='comma-separated KEY=VALUE overrides of the preset ("" = the preset); repeatable')
    ap.add_argument("--compile", action="store_true", help="also time the preset's step under torch.compile")
    ap.add_argument("--steps", type=int, default=30, help="training steps per timed repeat")
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args()
    torch.set_num_threads(1)
    variants = args.variant if args.variant is not None else DEFAULT_VARIANTS

    base = resolve(args.preset, ["stem=pretrained"])
    train = LegoDataModule(resolve(args.preset, ["stem=trained"]), args.data).dataset("train")
    torch.manual_seed(0)
    stem = LitLegoFormer(base).model.embedding.stem
    steps, configs, overrides_of, compile_s = {}, {}, {}, None
    with tempfile.TemporaryDirectory() as tmp:
        extract_features(stem, train, tmp, "train", stem_hash=state_hash(stem.state_dict()), data_fingerprint="bench",
                         image_size=base.image_size)
        feats = FeatureDataset(tmp, "train")
        for variant in variants:
            overrides = [kv for kv in variant.split(",") if kv]
            cfg = resolve(args.preset, ["stem=pretrained", *overrides])
            torch.manual_seed(0)
            name = variant or args.preset
            steps[name], configs[name] = make_step(LitLegoFormer(cfg), feats, batch_specs(cfg, len(train))), cfg
            overrides_of[name] = overrides
        if args.compile:
            torch.manual_seed(0)
            start = time.perf_counter()
            step = compiled_step(LitLegoFormer(base), feats, batch_specs(base, len(train)))
            step()  # compiles (in worker processes too: wall time)
            compile_s = time.perf_counter() - start
            steps["torch.compile"], configs["torch.compile"] = step, base
        times = interleaved_ms(steps, args.steps, args.repeats)
        del feats

    med = {k: statistics.median(v) for k, v in times.items()}
    reference = med[variants[0] or args.preset] if variants else None
    print(f"preset {args.preset}, data {args.data}, one thread, {args.repeats} x {args.steps} steps each, "
          "interleaved, CPU time")
    print(f"{'variant':<26} {'batch':>5} {'ms/step':>8} {'ms/sample':>9} {'vs first':>8}   repeats (ms/step)")
    rows = {}
    for name, cfg in configs.items():
        per_sample = med[name] / cfg.batch_size
        rel = med[name] / reference if reference else float("nan")
        rows[name] = {"batch_size": cfg.batch_size, "ms_per_step": med[name], "ms_per_sample": per_sample,
                      "vs_first": rel, "repeats_ms": times[name]}
        print(f"{name:<26} {cfg.batch_size:>5} {med[name]:>8.1f} {per_sample:>9.2f} {rel:>8.2f}   "
              f"{', '.join(f'{t:.1f}' for t in times[name])}")
    # cost(b) = fixed + b * per_sample, least squares over the preset's batch-size variants
    fit = None
    points = [(configs[n].batch_size, med[n]) for n in overrides_of
              if all(kv.startswith("batch_size=") for kv in overrides_of[n])]
    if len({b for b, _ in points}) >= 2:
        mb = statistics.mean(b for b, _ in points)
        mt = statistics.mean(t for _, t in points)
        slope = sum((b - mb) * (t - mt) for b, t in points) / sum((b - mb) ** 2 for b, _ in points)
        fit = {"fixed_ms": mt - slope * mb, "per_sample_ms": slope, "batch_sizes": sorted(b for b, _ in points)}
        print(f"fit over batch sizes {fit['batch_sizes']}: a step costs {fit['fixed_ms']:.1f} ms + "
              f"{fit['per_sample_ms']:.2f} ms per sample")
    if compile_s is not None:
        print(f"torch.compile: {compile_s:.1f} s wall to compile (once per model and input shape)")
    print(json.dumps({"preset": args.preset, "rows": rows, "fit": fit, "compile_wall_s": compile_s}))


if __name__ == "__main__":
    main()
