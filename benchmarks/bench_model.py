"""Time the model on CPU: forward (inference) and one training step, for paper-m and tiny.

    .venv/bin/python benchmarks/bench_model.py [--repeats 5] [--presets paper-m,tiny]

Prints one JSON line per preset: median seconds for inference (eval, no grad) and for a
training step (forward + MSE backward + Adagrad step), the FLOP count of one inference
(torch.utils.flop_counter) and the achieved GFLOP/s. paper-m uses batch 2, 4 views, 224x224,
random (weights=None) VGG16: timing does not depend on the weights.
Reference on this 2-core machine (the public implementation): ~1.3 s inference, 1.6-1.9 s a step.
"""

import argparse
import json
import os
import statistics
import time

import torch
from torch.utils.flop_counter import FlopCounterMode

from lego.base.presets import resolve
from lego.model import build_model, count_parameters


def median_time(fn, repeats: int) -> float:
    fn()  # warm-up
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def bench(preset: str, batch: int, views: int, repeats: int) -> dict:
    torch.manual_seed(0)
    cfg = resolve(preset, {"train_views": views})
    model = build_model(cfg)
    images = torch.randn(batch, views, 3, cfg.image_size, cfg.image_size)
    target = (torch.rand(batch, cfg.n_vox, cfg.n_vox, cfg.n_vox) > 0.8).float()
    optimizer = torch.optim.Adagrad([p for p in model.parameters() if p.requires_grad], lr=cfg.lr)

    def infer():
        model.eval()
        with torch.inference_mode():
            model(images)

    def train_step():
        model.train()
        optimizer.zero_grad(set_to_none=True)
        loss = torch.nn.functional.mse_loss(model(images, target=target)["volume"], target)
        loss.backward()
        optimizer.step()

    model.eval()
    with torch.inference_mode(), FlopCounterMode(display=False) as counter:
        model(images)
    flops = counter.get_total_flops()
    t_infer = median_time(infer, repeats)
    t_train = median_time(train_step, repeats)
    total, trainable = count_parameters(model)
    return {
        "preset": preset, "batch": batch, "views": views, "image_size": cfg.image_size,
        "params_total": total, "params_trainable": trainable,
        "inference_s": round(t_infer, 4), "train_step_s": round(t_train, 4),
        "inference_gflop": round(flops / 1e9, 2), "inference_gflop_per_s": round(flops / 1e9 / t_infer, 1),
        "torch_threads": torch.get_num_threads(), "cpu_count": os.cpu_count(), "torch": torch.__version__,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--presets", default="paper-m,tiny")
    args = parser.parse_args()
    for preset in args.presets.split(","):
        batch, views = (2, 4) if preset.startswith("paper") else (8, 4)
        print(json.dumps(bench(preset, batch, views, args.repeats)), flush=True)


if __name__ == "__main__":
    main()
