"""The GPU device check (issue 31): a `paper-m` training step in fp32 and in bf16-mixed, samples/s and the share of
the GPU's peak, in one run of a few minutes.

    .venv/bin/python benchmarks/device_check.py [--steps 10] [--batch 128] [--views 4] [--out DIR]
    .venv/bin/python benchmarks/device_check.py --tiny      # a CPU run of the `tiny` preset, 2 steps: a syntax check

A step is what Lightning's loop runs for one batch of `paper-m` (VGG16 stem frozen, 8 + 8 layers of width 768,
12 queries): forward on random 224 px images, the clipped-MSE loss, backward, the preset's optimizer (Adagrad), no
weight average (paper-m has none). bf16-mixed runs forward and loss under torch.autocast(bfloat16), as Lightning's
precision="bf16-mixed" does. The weights are random (pretrained_backbone=False): a step's cost does not depend on them.

For each precision: the step's FLOPs (torch.utils.flop_counter.FlopCounterMode over one step), the median ms of
--steps timed steps after 3 warm-up steps (CUDA synchronised), samples/s, achieved TFLOP/s, its share of the GPU's
peak for that precision (dense, no sparsity: fp32 against the non-tensor-core FP32 peak; convolutions may run in TF32,
cuDNN's default, so fp32 can exceed 100% of that peak in principle), and the peak memory. The peak comes from
--peak-fp32/--peak-bf16 (TFLOP/s) or, for known GPUs, from PEAK_TFLOPS (vendor datasheets). Prints a table and
one JSON line, also written to DIR/device_check.json with --out (or $OUT when set).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import statistics
import time
from pathlib import Path

import torch
from torch.utils.flop_counter import FlopCounterMode

from lego.base.presets import resolve
from lego.compute.losses import clipped_mse_loss, mse_loss
from lego.engine.lit import LitLegoFormer

# dense TFLOP/s from the vendors' datasheets: (name fragment, {precision: peak}); the first fragment found wins
PEAK_TFLOPS = (
    ("H200", {"fp32": 67.0, "bf16": 989.4}),
    ("H100 PCIe", {"fp32": 51.2, "bf16": 756.0}),
    ("H100", {"fp32": 67.0, "bf16": 989.4}),  # SXM
    ("A100", {"fp32": 19.5, "bf16": 312.0}),
)
PRECISIONS = ("fp32", "bf16")


def peak_of(device_name: str, precision: str, override: float | None) -> float | None:
    if override is not None:
        return override
    for fragment, peaks in PEAK_TFLOPS:
        if fragment in device_name:
            return peaks[precision]
    return None


def make_step(cfg, device: torch.device, precision: str, batch: int, views: int):
    torch.manual_seed(0)
    lit = LitLegoFormer(cfg).to(device)
    lit.train()
    opt = lit.configure_optimizers()["optimizer"]
    model = lit.model
    g = torch.Generator(device=device).manual_seed(0)
    images = torch.rand(batch, views, 3, cfg.image_size, cfg.image_size, device=device, generator=g)
    n = cfg.n_vox
    volume = (torch.rand(batch, n, n, n, device=device, generator=g) > 0.8).float()
    autocast = (lambda: torch.autocast(device.type, dtype=torch.bfloat16)) if precision == "bf16" \
        else contextlib.nullcontext

    def step() -> None:
        with autocast():
            out = model.decode(model.embed_views(images), target=volume if cfg.scheme == "naive" else None,
                               for_loss=True)
            loss = clipped_mse_loss(out["volume_sum"].float(), volume) if "volume_sum" in out \
                else mse_loss(out["volume"].float(), volume)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()

    return step


def sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def measure(step, device: torch.device, steps: int) -> tuple[float, list[float]]:
    counter = FlopCounterMode(display=False)
    with counter:
        step()
    for _ in range(2):
        step()
    sync(device)
    times = []
    for _ in range(steps):
        start = time.perf_counter()
        step()
        sync(device)
        times.append((time.perf_counter() - start) * 1000)
    return counter.get_total_flops(), times


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tiny", action="store_true", help="the tiny preset on the CPU, 2 steps (a syntax check)")
    ap.add_argument("--steps", type=int, default=10)
    ap.add_argument("--batch", type=int, default=None, help="default: the preset's batch_size")
    ap.add_argument("--views", type=int, default=4)
    ap.add_argument("--peak-fp32", type=float, default=None, help="the GPU's FP32 peak, TFLOP/s")
    ap.add_argument("--peak-bf16", type=float, default=None, help="the GPU's dense BF16 peak, TFLOP/s")
    ap.add_argument("--out", default=os.environ.get("OUT"), help="folder for device_check.json (default: $OUT)")
    args = ap.parse_args()

    if args.tiny:
        cfg, device, steps = resolve("tiny"), torch.device("cpu"), 2
    else:
        if not torch.cuda.is_available():
            raise SystemExit("device_check: no CUDA device here (expected a GPU; --tiny checks the script on a CPU)")
        cfg, device, steps = resolve("paper-m", ["pretrained_backbone=false"]), torch.device("cuda"), args.steps
    batch = args.batch or cfg.batch_size
    name = torch.cuda.get_device_name(device) if device.type == "cuda" else "cpu"
    overrides = {"fp32": args.peak_fp32, "bf16": args.peak_bf16}
    rows = {}
    for precision in PRECISIONS:
        if device.type == "cuda":
            torch.cuda.empty_cache()
            torch.cuda.reset_peak_memory_stats(device)
        flops, times = measure(make_step(cfg, device, precision, batch, args.views), device, steps)
        ms = statistics.median(times)
        achieved = flops / (ms / 1000) / 1e12  # TFLOP/s
        peak = peak_of(name, precision, overrides[precision])
        rows[precision] = {"gflop_per_step": flops / 1e9, "ms_per_step": ms, "repeats_ms": times,
                           "samples_per_s": batch * 1000 / ms, "tflops": achieved, "peak_tflops": peak,
                           "share_of_peak": achieved / peak if peak else None,
                           "peak_memory_gib": torch.cuda.max_memory_allocated(device) / 2**30
                           if device.type == "cuda" else None}
    print(f"{'tiny' if args.tiny else 'paper-m'} on {name}, batch {batch}, {args.views} views, {steps} timed steps")
    print(f"{'precision':<9} {'GFLOP':>8} {'ms/step':>8} {'samples/s':>9} {'TFLOP/s':>8} {'of peak':>8} {'GiB':>6}")
    for precision, r in rows.items():
        share = f"{r['share_of_peak']:.1%}" if r["share_of_peak"] is not None else "?"
        gib = f"{r['peak_memory_gib']:.1f}" if r["peak_memory_gib"] is not None else "-"
        print(f"{precision:<9} {r['gflop_per_step']:>8.1f} {r['ms_per_step']:>8.1f} {r['samples_per_s']:>9.1f} "
              f"{r['tflops']:>8.2f} {share:>8} {gib:>6}")
    record = {"preset": "tiny" if args.tiny else "paper-m", "device": name, "batch": batch, "views": args.views,
              "steps": steps, "torch": torch.__version__, "rows": rows}
    print(json.dumps(record))
    if args.out:
        Path(args.out).mkdir(parents=True, exist_ok=True)
        (Path(args.out) / "device_check.json").write_text(json.dumps(record, indent=1) + "\n")


if __name__ == "__main__":
    main()
