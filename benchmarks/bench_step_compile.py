"""A `small` training step eager against torch.compile (inductor, with and without its C++ wrapper), one mode per run.

    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/bench_step_compile.py [--setting small] [--mode eager|default|cpp]
        [--data data/synthetic-small]

One process, one torch thread: the step as training runs it (`LitLegoFormer._shared_step(batch, "train")` on cached
stem features, backward, fused AdamW, the moving average), with forward and loss under `torch.compile` in modes
"default" and "cpp" (inductor's `cpp_wrapper`, which calls the generated kernels from C++ instead of Python); the
backward is AOTAutograd's compiled graph. Prints the warm-up time (the compile), then CPU ms per step of three
repeats of 50 steps after 35 more warm-up steps, and the last loss (the same to ~1e-6 in every mode). Run the modes one
after the other on the same machine: a compile is per process.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
import bench_step_utilisation as B  # noqa: E402  (the same data, features and step pieces)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--setting", default="small")
    ap.add_argument("--mode", choices=["eager", "default", "cpp"], default="eager")
    ap.add_argument("--data", default="data/synthetic-small")
    args = ap.parse_args()
    torch.set_num_threads(1)
    B.keep_freed_memory()
    cfg = B.config_of(args.setting)
    train = B.LegoDataModule(B.resolve(args.setting.partition(":")[0], ["stem=trained"]), args.data).dataset("train")
    torch.manual_seed(0)
    stem = B.LitLegoFormer(cfg).model.embedding.stem
    with tempfile.TemporaryDirectory() as tmp:
        B.extract_features(stem, train, tmp, "train", stem_hash=B.state_hash(stem.state_dict()),
                           data_fingerprint="bench", image_size=cfg.image_size)
        feats = B.FeatureDataset(tmp, "train")
        specs = B.batch_specs(cfg, len(train))
        torch.manual_seed(0)
        lit = B.LitLegoFormer(cfg)
        lit.train()
        lit._logging_step = lambda: False  # as 24 of every 25 training steps
        opt = lit.configure_optimizers()["optimizer"]

        def loss_of(features, volume):
            return lit._shared_step({"features": features, "volume": volume}, "train")[0]

        if args.mode == "cpp":
            import torch._inductor.config as inductor_config

            inductor_config.cpp_wrapper = True
        if args.mode != "eager":
            loss_of = torch.compile(loss_of)
        state = {"i": 0}

        def step():
            spec = specs[state["i"] % len(specs)]
            state["i"] += 1
            batch = feats.load_batch(spec.indices, spec.n_views, spec.seed)
            loss = loss_of(batch["features"], batch["volume"])
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            lit.update_ema(lit.model)
            return loss

        start = time.time()
        for _ in range(5):
            step()
        warm = time.time() - start
        for _ in range(30):
            step()
        times = []
        for _ in range(3):
            t = time.process_time()
            for _ in range(50):
                loss = step()
            times.append((time.process_time() - t) * 1000 / 50)
        print(f"{args.setting} {args.mode}: warm-up {warm:.1f} s, ms/step {[round(x, 1) for x in times]}, "
              f"last loss {float(loss):.6f}, load {' '.join(f'{x:.1f}' for x in os.getloadavg())}")


if __name__ == "__main__":
    main()
