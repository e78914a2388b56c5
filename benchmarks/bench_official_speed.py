"""Our LegoFormer against the public code's computation on CPU, side by side in one process.

    OMP_NUM_THREADS=2 .venv/bin/python benchmarks/bench_official_speed.py [--variant m] [--repeats 5] [--threads 2]

Both models hold the same random weights (the reference gets ours through lego.engine.official's key map)
and run the same batch (2 x 4 views at 224 px for -M, 2 x 1 for -S). Rounds alternate which model
goes first; each figure is the median over `--repeats` rounds after one warm-up. Inference runs
under torch.inference_mode in eval mode; a training step is forward + MSE backward + Adagrad step on
the trainable parameters (VGG16 frozen in both).

The public code cannot run here (it needs pytorch_lightning 1.2, omegaconf, numba and cv2 and
downloads ImageNet weights), so the reference is `PublicLegoFormer` below: an independent
re-implementation of the public forward pass written from its description, with the same module
types and the same order of work (the VGG16 stem and conv blocks run view by view on (b, 3, H, W)
batches; nn.MultiheadAttention on (T, B, D) tensors; a float -inf decoder mask for -M). The script
first checks that it gives our volume to 1e-5, then times.

Prints one JSON line: wall-clock seconds for each (median and all rounds), the ratio ours / reference
(< 1: ours is faster), the same ratio of process CPU time (steadier than wall-clock when other work
shares the cores), the load average at the end and the torch thread count.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time
from pathlib import Path

import torch
import torch.nn.functional as F
import torchvision
from torch import nn

from lego.engine.official import official_config, public_key
from lego.model import build_model

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from public_reference import public_s_tokens, sincos_1d_ref


# ------------------------------------------------------------------------------------ the reference
def _conv_block(c_in, c_out, k, pool=False):
    layers = [nn.Conv2d(c_in, c_out, kernel_size=k), nn.BatchNorm2d(c_out), nn.ReLU()]
    return nn.Sequential(*(layers + ([nn.MaxPool2d(kernel_size=3)] if pool else [])))


class _FF(nn.Module):
    def __init__(self, d, ff, p):
        super().__init__()
        self.pff = nn.Sequential(nn.Linear(d, ff), nn.ReLU(inplace=True), nn.Dropout(p), nn.Linear(ff, d),
                                 nn.Dropout(p))

    def forward(self, x):
        return self.pff(x)


class _EncLayer(nn.Module):
    def __init__(self, d, ff, h, p):
        super().__init__()
        self.self_attn, self.self_attn_norm = nn.MultiheadAttention(d, h, dropout=p), nn.LayerNorm(d)
        self.pff, self.pff_norm = _FF(d, ff, p), nn.LayerNorm(d)

    def forward(self, src):
        pre = self.self_attn_norm(src)
        src = src + self.self_attn(pre, pre, pre)[0]
        return src + self.pff(self.pff_norm(src))


class _DecLayer(nn.Module):
    def __init__(self, d, ff, h, p):
        super().__init__()
        self.self_attn, self.self_attn_norm = nn.MultiheadAttention(d, h, dropout=p), nn.LayerNorm(d)
        self.ed_self_attn, self.ed_self_attn_norm = nn.MultiheadAttention(d, h, dropout=p), nn.LayerNorm(d)
        self.pff, self.pff_norm = _FF(d, ff, p), nn.LayerNorm(d)

    def forward(self, enc, trg, mask):
        r = self.self_attn_norm(trg)
        trg = trg + self.self_attn(r, r, r, attn_mask=mask)[0]
        r = self.ed_self_attn_norm(trg)
        trg = trg + self.ed_self_attn(r, enc, enc)[0]
        return trg + self.pff(self.pff_norm(trg))


class _Stack(nn.Module):
    def __init__(self, layers, d):
        super().__init__()
        self.layers, self.last_norm = nn.ModuleList(layers), nn.LayerNorm(d)


class _Transformer(nn.Module):
    def __init__(self, cfg):
        super().__init__()
        a = (cfg.d_model, cfg.d_ff, cfg.n_heads, cfg.dropout)
        self.encoder = _Stack([_EncLayer(*a) for _ in range(cfg.n_enc_layers)], cfg.d_model)
        self.decoder = _Stack([_DecLayer(*a) for _ in range(cfg.n_dec_layers)], cfg.d_model)

    def forward(self, src, trg, mask):
        for layer in self.encoder.layers:
            src = layer(src)
        enc = self.encoder.last_norm(src)
        for layer in self.decoder.layers:
            trg = layer(enc, trg, mask)
        return self.decoder.last_norm(trg)


class _Backbone(nn.Module):
    def __init__(self, variant, cfg):
        super().__init__()
        self.vgg = torchvision.models.vgg16(weights=None).features[:18]
        self.vgg.requires_grad_(False)
        if variant == "m":
            self.layer1, self.layer2 = _conv_block(512, 512, 3), _conv_block(512, 512, 3, pool=True)
            self.layer3 = _conv_block(512, cfg.m_channels, 1)
        else:
            self.channel_reducer = _conv_block(512, cfg.s_channels, 1)


class PublicLegoFormer(nn.Module):
    """The public LegoFormerM / LegoFormerS forward + aggregate, re-implemented from its description."""

    def __init__(self, variant, cfg):
        super().__init__()
        self.variant, self.d, self.nq = variant, cfg.d_model, cfg.n_queries
        self.backbone = _Backbone(variant, cfg)
        if variant == "m":
            side = cfg.m_feature_side
            self.view_embedder = nn.Linear(cfg.m_channels * side * side, cfg.d_model)
        self.learned_queries = nn.Parameter(torch.rand(cfg.n_queries, cfg.d_model))
        self.transformer = _Transformer(cfg)
        self.output_layer = nn.Module()
        for a in "zyx":
            setattr(self.output_layer, f"linear_{a}", nn.Linear(cfg.d_model, cfg.n_vox))

    def tokens(self, images):
        if self.variant == "m":
            feats = []
            for img in torch.split(images.permute(1, 0, 2, 3, 4).contiguous(), 1, dim=0):  # view by view
                x = self.backbone.vgg(img.squeeze(0))
                feats.append(self.backbone.layer3(self.backbone.layer2(self.backbone.layer1(x))))
            feats = torch.stack(feats).permute(1, 0, 2, 3, 4).contiguous()
            return self.view_embedder(feats.flatten(2))
        x = self.backbone.channel_reducer(self.backbone.vgg(images[:, 0]))  # (b, c, 28, 28)
        return public_s_tokens(x, self.d)  # (b, 49, d): column-major 4x4 patches + the cropped 8x8 encoding

    def forward(self, images):
        b = images.shape[0]
        src = self.tokens(images).permute(1, 0, 2)
        trg = (self.learned_queries + sincos_1d_ref(self.d, self.nq))[:, None].repeat(1, b, 1)
        mask = None
        if self.variant == "m":
            mask = torch.zeros(self.nq, self.nq).fill_diagonal_(float("-inf"))
        y = self.transformer(src, trg, mask).permute(1, 0, 2)
        z, yy, x = (getattr(self.output_layer, f"linear_{a}")(y).sigmoid() for a in "zyx")
        return torch.einsum("bni,bnj,bnk->bijk", z, yy, x).clamp_max(1)


# ------------------------------------------------------------------------------------ timing
def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--variant", default="m", choices=("m", "s"))
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--batch", type=int, default=2)
    parser.add_argument("--no-train", action="store_true", help="time inference only")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    cfg = official_config(args.variant)
    views = 4 if args.variant == "m" else 1
    ours = build_model(cfg)
    ref = PublicLegoFormer(args.variant, cfg)
    ref.load_state_dict({public_key(k, args.variant): v for k, v in ours.state_dict().items()})
    images = torch.randn(args.batch, views, 3, cfg.image_size, cfg.image_size)
    target = (torch.rand(args.batch, cfg.n_vox, cfg.n_vox, cfg.n_vox) > 0.8).float()

    ours.eval(), ref.eval()
    with torch.inference_mode():
        diff = (ours(images)["volume"] - ref(images)).abs().max().item()
    assert diff <= 1e-5, f"reference and ours differ by {diff}"

    def infer(model, volume):
        model.eval()
        with torch.inference_mode():
            volume(model, images)

    def step(model, volume, opt):
        model.train()
        opt.zero_grad(set_to_none=True)
        F.mse_loss(volume(model, images), target).backward()
        opt.step()

    ours_volume = lambda m, x: m(x)["volume"]
    ref_volume = lambda m, x: m(x)
    opts = {name: torch.optim.Adagrad([p for p in m.parameters() if p.requires_grad], lr=0.01)
            for name, m in (("ours", ours), ("reference", ref))}
    jobs = {"inference": {"ours": lambda: infer(ours, ours_volume), "reference": lambda: infer(ref, ref_volume)}}
    if not args.no_train:
        jobs["train_step"] = {"ours": lambda: step(ours, ours_volume, opts["ours"]),
                              "reference": lambda: step(ref, ref_volume, opts["reference"])}
    result = {"variant": args.variant, "batch": args.batch, "views": views, "image_size": cfg.image_size,
              "max_abs_diff": diff, "threads": torch.get_num_threads(), "cpu_count": os.cpu_count(),
              "torch": torch.__version__}
    for kind, fns in jobs.items():
        times, cpu = {"ours": [], "reference": []}, {"ours": [], "reference": []}
        for fn in fns.values():
            fn()  # warm-up
        for r in range(args.repeats):
            order = ("ours", "reference") if r % 2 == 0 else ("reference", "ours")
            for name in order:
                t0, c0 = time.perf_counter(), time.process_time()
                fns[name]()
                times[name].append(time.perf_counter() - t0)
                cpu[name].append(time.process_time() - c0)
        med = {k: statistics.median(v) for k, v in times.items()}
        med_cpu = {k: statistics.median(v) for k, v in cpu.items()}
        result[kind] = {"ours_s": round(med["ours"], 4), "reference_s": round(med["reference"], 4),
                        "ratio": round(med["ours"] / med["reference"], 3),
                        "cpu_ratio": round(med_cpu["ours"] / med_cpu["reference"], 3),
                        "rounds": {k: [round(t, 3) for t in v] for k, v in times.items()}}
    result["loadavg_1min"] = round(os.getloadavg()[0], 2)
    print(json.dumps(result), flush=True)


if __name__ == "__main__":
    main()
