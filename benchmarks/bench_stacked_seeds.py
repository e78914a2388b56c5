"""Several seeds of one setting trained in one step (torch.func.vmap over their stacked weights) against one step per
seed: does stacking the seeds' small matrix products fill a CPU core better?

    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/bench_stacked_seeds.py [--preset small] [--seeds 3] [--steps 10]
        [--repeats 5]

One process on one torch thread builds `--seeds` models of the preset (on cached stem features, stem="pretrained";
seeds 0, 1, ...) and times, interleaved (the order alternates between repeats), on random features and grids of the
preset's batch shape (4 views):
  separate  one training step per seed, as training runs it: forward, the clipped-MSE loss (`clipped_mse_loss`),
            backward, fused AdamW;
  stacked   one step for all seeds: their trainable weights stacked (`torch.func.stack_module_state`),
            `vmap(grad_and_value(loss))` over (weights, features, grids) with per-seed dropout
            (randomness="different"), then one fused AdamW step over the stacked weights. The loss is the plain
            `mse_loss(min(1, S), G)`: the custom autograd function of `clipped_mse_loss` has no vmap rule, so the
            stacked step pays a few more passes over the grid (its gradient is the same).
It prints CPU ms per step of each, their ratio (samples per CPU-second, stacked over separate), and the self CPU
time of the matrix-product kernels in each (torch.profiler): whether the products themselves got cheaper. The weights
are not the same as training's after the first step (random data), which does not change a step's cost.
Last line: one JSON object.
"""

from __future__ import annotations

import argparse
import copy
import json
import os
import statistics
import time

import torch
from torch import nn
from torch.func import functional_call, grad_and_value, stack_module_state, vmap
from torch.nn.attention import SDPBackend, sdpa_kernel
from torch.profiler import ProfilerActivity, profile

from lego.base.presets import resolve
from lego.compute.losses import clipped_mse_loss, mse_loss
from lego.engine.lit import LitLegoFormer
from lego.engine.trainer import keep_freed_memory

PRODUCT_OPS = ("aten::mm", "aten::addmm", "aten::bmm", "aten::mkldnn_convolution", "aten::convolution_backward")
VIEWS = 4


class TrainingOutput(nn.Module):
    """Cached stem features (b, v, c, h, w) -> the unclipped sum of blocks (b, n, n, n), as a training step computes it."""

    def __init__(self, model: nn.Module):
        super().__init__()
        self.model = model

    def forward(self, features: torch.Tensor) -> torch.Tensor:
        m = self.model
        return m.decode(m.embedding.from_features(features), for_loss=True)["volume_sum"]


def adamw(params, cfg) -> torch.optim.Optimizer:
    return torch.optim.AdamW(params, lr=cfg.lr, weight_decay=cfg.weight_decay, fused=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--preset", default="small")
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--steps", type=int, default=10, help="steps per timed repeat")
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args()
    torch.set_num_threads(1)
    keep_freed_memory()
    cfg = resolve(args.preset, ["stem=pretrained"])
    nets = []
    for seed in range(args.seeds):
        torch.manual_seed(seed)
        nets.append(TrainingOutput(LitLegoFormer(cfg).model).train())
    b = cfg.batch_size
    with torch.no_grad():
        shape = nets[0].model.embedding.stem_features(torch.zeros(b, VIEWS, 3, cfg.image_size, cfg.image_size)).shape
    torch.manual_seed(0)
    features = torch.relu(torch.randn(args.seeds, *shape))  # (seeds, b, v, c, h, w)
    n = cfg.n_vox
    grids = (torch.rand(args.seeds, b, n, n, n) < 0.2).float()  # (seeds, b, n, n, n)

    optimizers = [adamw([p for p in net.parameters() if p.requires_grad], cfg) for net in nets]

    def separate() -> None:
        for k, net in enumerate(nets):
            loss = clipped_mse_loss(net(features[k]), grids[k])
            optimizers[k].zero_grad(set_to_none=True)
            loss.backward()
            optimizers[k].step()

    trainable = [name for name, p in nets[0].named_parameters() if p.requires_grad]
    params, buffers = stack_module_state(nets)  # {name: (seeds, ...)}
    weights = {name: params[name].detach().clone().requires_grad_() for name in trainable}
    fixed = {**{k: v for k, v in params.items() if k not in weights}, **buffers}
    skeleton = copy.deepcopy(nets[0]).to("meta")

    def loss_of(w, rest, f, g):
        return mse_loss(functional_call(skeleton, {**w, **rest}, (f,)).clamp_max(1.0), g)

    step_all = vmap(grad_and_value(loss_of), randomness="different")
    stacked_optimizer = adamw(list(weights.values()), cfg)

    def stacked() -> None:
        with sdpa_kernel(SDPBackend.MATH):  # the fused CPU attention's backward has no batching rule
            grads, _ = step_all(weights, fixed, features, grids)
        for name, w in weights.items():
            w.grad = grads[name]
        stacked_optimizer.step()

    def cpu_ms(fn) -> float:
        start = time.process_time()
        for _ in range(args.steps):
            fn()
        return (time.process_time() - start) * 1000 / args.steps

    kinds = {"separate": separate, "stacked": stacked}
    for fn in kinds.values():  # warm-up
        fn()
        fn()
    times = {k: [] for k in kinds}
    for r in range(args.repeats):
        for k in (kinds if r % 2 == 0 else reversed(list(kinds))):
            times[k].append(cpu_ms(kinds[k]))
    products = {}
    for k, fn in kinds.items():
        with profile(activities=[ProfilerActivity.CPU]) as prof:
            for _ in range(3):
                fn()
        events = prof.key_averages()
        products[k] = sum(e.self_cpu_time_total for e in events if e.key in PRODUCT_OPS) / 3 / 1000  # ms a step
    ms = {k: statistics.median(v) for k, v in times.items()}
    row = {"preset": args.preset, "seeds": args.seeds, "batch_size": b, "separate_ms": ms["separate"],
           "stacked_ms": ms["stacked"], "stacked_speedup": ms["separate"] / ms["stacked"],
           "products_ms": products, "times": times, "load": round(os.getloadavg()[0], 2)}
    print(f"{args.preset}, {args.seeds} seeds: {args.seeds} separate steps {ms['separate']:.1f} ms, one stacked step "
          f"{ms['stacked']:.1f} ms -> {row['stacked_speedup']:.2f}x samples per CPU-second (products "
          f"{products['separate']:.1f} vs {products['stacked']:.1f} ms; load {row['load']})")
    print(json.dumps(row))


if __name__ == "__main__":
    main()
