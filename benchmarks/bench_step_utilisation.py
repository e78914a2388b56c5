"""How close a training step on cached stem features is to the core's arithmetic limit, old step beside new.

    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/bench_step_utilisation.py [--data data/synthetic-small]
        [--setting small --setting small-s --setting small:scheme=naive ...] [--steps 20] [--repeats 5]
        [--profile-steps 10]

For every setting (default: `small`, `small-s` and `small` with each naive scheme) one process on one torch thread
builds two copies of the same model (same seed) and times them interleaved on the same batches (the order
alternates between repeats: old then new, new then old):
  old  the step as it was at 45980ff: the full output dict (the clipped grid included), AveragedModel's
       update_parameters for the weights' moving average;
  new  `LitLegoFormer._shared_step(batch, "train")` as training runs it today (no clipped grid in a training step)
       and `LitLegoFormer.update_ema` (one foreach lerp over tensor lists made once).
Both run the same fused AdamW. A step is: the batch from the memory-mapped feature cache, forward, loss, backward,
the optimizer, the moving average (everything a step costs outside Lightning's loop).

For each step it reports:
  gflop     the step's floating-point operations (torch.utils.flop_counter.FlopCounterMode over one step: the
            matrix products and convolutions of forward and backward; element-wise ops are not counted)
  ms        CPU ms per step (time.process_time, median of the repeats)
  sgemm     the same thread's rate on 1024 x 1024 float32 matrix products, GFLOP/s, measured in this process
            between the repeats (median)
  util      gflop / ms against sgemm: the share of the core's matrix-product rate the step reaches
  parts     ms per step of batch assembly, forward, backward, optimizer, moving average: each part's share in
            torch.profiler (record_function around each part) times the timed ms
  products  ms per step inside the matrix-product kernels (aten::mm, addmm, bmm, convolutions: their self time's share
            of all self time in torch.profiler, times the timed ms) and the GFLOP/s they reach: how fast the arithmetic
            itself runs, against everything else a step does (the other ops, autograd, Python)
and the load average (os.getloadavg) at every figure, since the machine is shared. The features come from the
preset's untrained stem (a step's cost does not depend on the stem's weights). Last line: one JSON object.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import statistics
import tempfile
import time

import torch
from torch.profiler import ProfilerActivity, profile, record_function
from torch.utils.flop_counter import FlopCounterMode

from lego.base.presets import resolve
from lego.compute.losses import clipped_mse_loss, mse_loss
from lego.data.datamodule import ViewCountBatchSampler
from lego.engine.datamodules import LegoDataModule
from lego.engine.lit import LitLegoFormer
from lego.engine.stem import FeatureDataset, extract_features, state_hash
from lego.engine.trainer import keep_freed_memory

DEFAULT_SETTINGS = ["small", "small-s", "small:scheme=naive", "small:scheme=naive_nar", "small:scheme=naive_full"]
PARTS = ("batch", "forward", "backward", "optimizer", "average")
PRODUCT_OPS = ("aten::mm", "aten::addmm", "aten::bmm", "aten::mkldnn_convolution", "aten::convolution_backward")


def config_of(setting: str):
    """"small-s" or "small:key=value,key=value" -> the config (on cached features)."""
    preset, _, rest = setting.partition(":")
    return resolve(preset, ["stem=pretrained", *[kv for kv in rest.split(",") if kv]])


def batch_specs(cfg, n_objects: int):
    views = cfg.train_views if cfg.train_views else (cfg.train_views_low, cfg.train_views_high)
    return ViewCountBatchSampler(n_objects, cfg.batch_size, views, seed=0, world_size=1).specs(0)


def old_loss(lit: LitLegoFormer, batch: dict) -> torch.Tensor:
    """The training loss as `_shared_step` computed it at 45980ff (the full output dict, its clipped grid unused)."""
    model, cfg = lit.model, lit.cfg
    volume = batch["volume"]
    out = model.decode(model.embedding.from_features(batch["features"]), target=volume if cfg.scheme == "naive" else None)
    return clipped_mse_loss(out["volume_sum"], volume) if "volume_sum" in out else mse_loss(out["volume"], volume)


def make_step(lit: LitLegoFormer, dataset, specs, kind: str):
    """One training step ("old" or "new", see the module docstring) on the next batch of `specs`; step(parts=True)
    wraps each part in a torch.profiler record_function."""
    opt = lit.configure_optimizers()["optimizer"]  # fused AdamW for the small presets
    lit.train()
    lit._logging_step = lambda: False  # as 24 of every 25 training steps: no train IoU (logged every 25)
    state = {"i": 0}

    def step(parts: bool = False) -> None:
        part = record_function if parts else (lambda name: contextlib.nullcontext())
        spec = specs[state["i"] % len(specs)]
        state["i"] += 1
        with part("batch"):
            batch = dataset.load_batch(spec.indices, spec.n_views, spec.seed)
        with part("forward"):
            loss = old_loss(lit, batch) if kind == "old" else lit._shared_step(batch, "train")[0]
        with part("backward"):
            opt.zero_grad(set_to_none=True)
            loss.backward()
        with part("optimizer"):
            opt.step()
        with part("average"):
            if lit.ema is not None:
                lit.ema.update_parameters(lit.model) if kind == "old" else lit.update_ema(lit.model)

    return step


def sgemm_gflops(n: int = 1024, reps: int = 8) -> float:
    """This thread's float32 rate on n x n matrix products, GFLOP/s (CPU time)."""
    a, b = torch.randn(n, n), torch.randn(n, n)
    out = torch.empty(n, n)
    torch.mm(a, b, out=out)
    start = time.process_time()
    for _ in range(reps):
        torch.mm(a, b, out=out)
    return 2 * n**3 * reps / (time.process_time() - start) / 1e9


def step_gflop(step) -> float:
    counter = FlopCounterMode(display=False)
    with counter:
        step()
    return counter.get_total_flops() / 1e9


def cpu_ms(step, n: int) -> float:
    start = time.process_time()
    for _ in range(n):
        step()
    return (time.process_time() - start) * 1000 / n


def part_ms(step, n: int, step_ms: float) -> dict[str, float]:
    """ms per step of each part: its share of the parts' total in torch.profiler over `n` steps, times the timed
    CPU ms of a step (the profiler's ranges are wall time, which on a loaded machine holds the time the thread
    waited for a core; the shares are what it tells reliably)."""
    with profile(activities=[ProfilerActivity.CPU]) as prof:
        for _ in range(n):
            step(parts=True)
    events = prof.key_averages()
    totals = {e.key: e.cpu_time_total for e in events if e.key in PARTS}  # microseconds
    whole = sum(totals.values()) or 1.0
    parts = {name: totals.get(name, 0.0) / whole * step_ms for name in PARTS}
    self_all = sum(e.self_cpu_time_total for e in events) or 1.0
    parts["products"] = sum(e.self_cpu_time_total for e in events if e.key in PRODUCT_OPS) / self_all * step_ms
    return parts


def load() -> float:
    return round(os.getloadavg()[0], 2)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default="data/synthetic-small")
    ap.add_argument("--setting", action="append", default=None,
                    help='a preset, or "preset:key=value,key=value" (repeatable; default: ' + ", ".join(DEFAULT_SETTINGS) + ")")
    ap.add_argument("--steps", type=int, default=20, help="training steps per timed repeat")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--profile-steps", type=int, default=10)
    ap.add_argument("--malloc", choices=["keep", "default"], default="keep",
                    help="keep: glibc keeps freed blocks for reuse, as training does (lego.engine.trainer); default: "
                         "glibc's defaults, as training ran before (a process-wide setting: compare two runs)")
    args = ap.parse_args()
    torch.set_num_threads(1)
    malloc_kept = keep_freed_memory() if args.malloc == "keep" else False
    settings = args.setting or DEFAULT_SETTINGS

    base = config_of(settings[0])
    train = LegoDataModule(resolve(settings[0].partition(":")[0], ["stem=trained"]), args.data).dataset("train")
    torch.manual_seed(0)
    stem = LitLegoFormer(base).model.embedding.stem
    rows = {}
    with tempfile.TemporaryDirectory() as tmp:
        extract_features(stem, train, tmp, "train", stem_hash=state_hash(stem.state_dict()), data_fingerprint="bench",
                         image_size=base.image_size)
        feats = FeatureDataset(tmp, "train")
        for setting in settings:
            cfg = config_of(setting)
            specs = batch_specs(cfg, len(train))
            steps = {}
            for kind in ("old", "new"):
                torch.manual_seed(0)
                steps[kind] = make_step(LitLegoFormer(cfg), feats, specs, kind)
                for _ in range(3):  # warm-up
                    steps[kind]()
            gflop = {kind: step_gflop(step) for kind, step in steps.items()}
            times = {kind: [] for kind in steps}
            loads = {kind: [] for kind in steps}
            rates, rate_loads = [], []
            for r in range(args.repeats):  # sgemm, old, new, sgemm, new, old, ...: drift and order are shared
                rates.append(sgemm_gflops())
                rate_loads.append(load())
                for kind in (("old", "new") if r % 2 == 0 else ("new", "old")):
                    step = steps[kind]
                    times[kind].append(cpu_ms(step, args.steps))
                    loads[kind].append(load())
            parts = {kind: part_ms(step, args.profile_steps, statistics.median(times[kind]))
                     for kind, step in steps.items()}
            sgemm = statistics.median(rates)
            row = {"batch_size": cfg.batch_size, "sgemm_gflops": sgemm, "sgemm_repeats": rates,
                   "sgemm_load": rate_loads}
            for kind in steps:
                ms = statistics.median(times[kind])
                row[kind] = {"gflop": gflop[kind], "ms": ms, "repeats_ms": times[kind], "load": loads[kind],
                             "gflops": gflop[kind] / ms * 1000, "utilisation": gflop[kind] / ms * 1000 / sgemm,
                             "samples_per_cpu_s": cfg.batch_size * 1000 / ms, "parts_ms": parts[kind],
                             "products_gflops": gflop[kind] / parts[kind]["products"] * 1000}
            row["speedup"] = row["old"]["ms"] / row["new"]["ms"]
            rows[setting] = row
        del feats

    print(f"data {args.data}, one thread, {args.repeats} x {args.steps} steps each, old/new interleaved, CPU time, "
          f"malloc {args.malloc}" + (" (took)" if malloc_kept else ""))
    print(f"{'setting':<24} {'step':>4} {'GFLOP':>6} {'ms':>7} {'GFLOP/s':>8} {'sgemm':>6} {'util':>5}  "
          + " ".join(f"{p:>9}" for p in PARTS) + " products  GFLOP/s  load")
    for setting, row in rows.items():
        for kind in ("old", "new"):
            r = row[kind]
            print(f"{setting:<24} {kind:>4} {r['gflop']:>6.3f} {r['ms']:>7.1f} {r['gflops']:>8.1f} "
                  f"{row['sgemm_gflops']:>6.1f} {r['utilisation']:>5.0%}  "
                  + " ".join(f"{r['parts_ms'][p]:>9.2f}" for p in PARTS)
                  + f" {r['parts_ms']['products']:>8.2f} {r['products_gflops']:>8.1f}"
                  + f"  {min(r['load']):.1f}-{max(r['load']):.1f}")
        print(f"{setting:<24} new/old speed {row['speedup']:.2f}x")
    print(json.dumps({"data": args.data, "steps": args.steps, "repeats": args.repeats, "malloc": args.malloc,
                      "malloc_kept": malloc_kept, "rows": rows}))


if __name__ == "__main__":
    main()
