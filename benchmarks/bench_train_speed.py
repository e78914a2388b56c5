"""Training samples per CPU-second: today's full step (stem="trained") vs the feature step (stem="pretrained").

    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/bench_train_speed.py [--preset small] [--data data/synthetic-small]
        [--steps 40] [--repeats 5]

Both paths run in this one process on one torch thread, alternating (full, features, full, ...),
--repeats times --steps training steps each; a step is everything a training step costs outside
Lightning's loop: building the batch (the full path from the in-memory decoded images, with the
preset's image pipeline; the feature path from the memory-mapped feature cache, with the same
batch specs and views), forward, loss, backward, the optimizer step and, with ema_decay > 0, the
update of the weights' moving average. CPU time is
`time.process_time()` (this process's CPU, all threads). Prints a table, the median ms/step and
samples per CPU-second of each, and their ratio (issue 11 asks for >= 2.5x).

One-off costs, measured once: decoding the PNGs of the train split (the full path pays it per
run), extracting the stem features of the train split. The features here come from the model's
own (untrained) stem, written to a temporary folder: the cost of a step does not depend on the
stem's weights. Pretraining the stem costs stem_steps full steps (printed as an estimate, and
as measured if --stem-cache holds this dataset's stem: stem.json's train_seconds).
Last line: the figures as one JSON object.
"""

from __future__ import annotations

import argparse
import json
import statistics
import tempfile
import time
from pathlib import Path

import torch

from lego.base.presets import resolve
from lego.data.datamodule import ViewCountBatchSampler
from lego.engine.datamodules import LegoDataModule
from lego.engine.lit import LitLegoFormer
from lego.engine.stem import FeatureDataset, extract_features, state_hash


def make_step(lit: LitLegoFormer, dataset, specs, loss_of=None):
    """One training step on the next batch of `specs`; `loss_of(batch)` replaces the training step's loss
    (`LitLegoFormer._shared_step`), e.g. a compiled one."""
    opt = lit.configure_optimizers()["optimizer"]  # the optimizer training uses (fused AdamW for small)
    lit.train()
    lit._logging_step = lambda: False  # as 24 of every 25 training steps: no train IoU (it is logged every 25)
    state = {"i": 0}

    def step() -> None:
        spec = specs[state["i"] % len(specs)]
        state["i"] += 1
        batch = dataset.load_batch(spec.indices, spec.n_views, spec.seed)
        loss = lit._shared_step(batch, "train")[0] if loss_of is None else loss_of(batch)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        if lit.ema is not None:  # ema_decay > 0: the moving average's update (LitLegoFormer.optimizer_step)
            lit.ema.update_parameters(lit.model)

    return step


def cpu_ms(step, n: int) -> float:
    start = time.process_time()
    for _ in range(n):
        step()
    return (time.process_time() - start) * 1000 / n


def interleaved_ms(steps: dict, n: int, repeats: int) -> dict[str, list[float]]:
    """CPU ms per step of each of `steps` ({name: step()}), after 3 warm-up steps each: `repeats` rounds of `n`
    steps of every one in turn (a, b, ..., a, b, ...), so that the machine's drift is shared."""
    for step in steps.values():
        cpu_ms(step, 3)
    times: dict[str, list[float]] = {k: [] for k in steps}
    for _ in range(repeats):
        for name, step in steps.items():
            times[name].append(cpu_ms(step, n))
    return times


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--preset", default="small")
    ap.add_argument("--data", default="data/synthetic-small")
    ap.add_argument("--steps", type=int, default=40, help="training steps per timed repeat")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--stem-cache", default="runs/stems", help="where ensure_stem keeps stems (for the measured pretraining)")
    args = ap.parse_args()
    torch.set_num_threads(1)

    cfg_full = resolve(args.preset, ["stem=trained"])
    cfg_feat = resolve(args.preset, ["stem=pretrained"])

    start = time.process_time()
    dm = LegoDataModule(cfg_full, args.data)
    train = dm.dataset("train")
    decode_s = time.process_time() - start

    torch.manual_seed(0)
    lit_full = LitLegoFormer(cfg_full)
    lit_feat = LitLegoFormer(cfg_feat)
    with tempfile.TemporaryDirectory() as tmp:
        stem = lit_feat.model.embedding.stem
        start = time.process_time()
        extract_features(stem, train, tmp, "train", stem_hash=state_hash(stem.state_dict()), data_fingerprint="bench",
                         image_size=cfg_feat.image_size)
        extract_s = time.process_time() - start
        feats = FeatureDataset(tmp, "train")
        views = cfg_full.train_views if cfg_full.train_views else (cfg_full.train_views_low, cfg_full.train_views_high)
        if cfg_full.variant == "s":
            views = 1
        specs = ViewCountBatchSampler(len(train), cfg_full.batch_size, views, seed=0, world_size=1).specs(0)
        steps = {"full": make_step(lit_full, train, specs), "features": make_step(lit_feat, feats, specs)}
        times = interleaved_ms(steps, args.steps, args.repeats)
        del feats

    b = cfg_full.batch_size
    med = {k: statistics.median(v) for k, v in times.items()}
    rate = {k: b * 1000 / v for k, v in med.items()}
    ratio = rate["features"] / rate["full"]
    print(f"preset {args.preset}, data {args.data}, batch {b}, one thread, {args.repeats} x {args.steps} steps, CPU time")
    print(f"{'path':<10} {'median ms/step':>15} {'samples/CPU-s':>14}   repeats (ms/step)")
    for k in steps:
        print(f"{k:<10} {med[k]:>15.1f} {rate[k]:>14.1f}   {', '.join(f'{t:.1f}' for t in times[k])}")
    print(f"ratio (features / full): {ratio:.2f}x")
    measured = None
    record_files = sorted(Path(args.stem_cache).glob("stem-*/stem.json"))
    for path in record_files:
        rec = json.loads(path.read_text())
        if Path(rec.get("data_root", "")).resolve() == Path(args.data).resolve():
            measured = rec.get("train_seconds")
    estimate = cfg_feat.stem_steps * med["full"] / 1000
    print(f"one-off: decoding the train PNGs {decode_s:.1f} CPU-s (the full path, every run); stem features of "
          f"{len(train)} train objects x 24 views {extract_s:.1f} CPU-s; stem pretraining ~{estimate:.0f} CPU-s "
          f"({cfg_feat.stem_steps} full steps)" + (f", measured {measured} s wall (stem.json)" if measured else ""))
    print(json.dumps({"preset": args.preset, "batch_size": b, "ms_per_step": med, "samples_per_cpu_s": rate,
                      "ratio": ratio, "repeats_ms": times, "decode_cpu_s": decode_s, "extract_train_cpu_s": extract_s,
                      "pretrain_estimate_cpu_s": estimate, "pretrain_measured_wall_s": measured}))


if __name__ == "__main__":
    main()
