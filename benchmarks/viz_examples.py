"""Write example lego.viz outputs (HTML scenes, PNG figures) to a folder and time each one.

    .venv/bin/python benchmarks/viz_examples.py [OUT_DIR]     # default /tmp/lego-viz-examples

Uses a six-box chair (exact rank-1 parts) and an untrained tiny model's outputs, so it needs no
data and no checkpoint. Open the .html files in a browser: they work offline.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import matplotlib

matplotlib.use("Agg")

import torch  # noqa: E402

from lego import viz  # noqa: E402
from lego.base.presets import resolve  # noqa: E402
from lego.model import build_model  # noqa: E402


def timed(name: str, fn):
    t = time.perf_counter()
    out = fn()
    print(f"{name:28s} {time.perf_counter() - t:6.2f} s")
    return out


def main(out: Path) -> None:
    out.mkdir(parents=True, exist_ok=True)
    f = viz.factors_from_boxes(viz.chair_boxes())
    gt = viz.aggregate(f) >= 0.3
    timed("scene html (faces)", lambda: viz.save_scene_html(out / "chair.html", viz.reconstruction_scene(gt, factors=f)))
    timed("scene html (smooth)", lambda: viz.save_scene_html(
        out / "chair_smooth.html", viz.reconstruction_scene(gt, factors=f, smooth=True)))
    timed("aggregation html", lambda: viz.save_aggregation_html(out / "chair_aggregation.html", f))
    timed("png reconstruction", lambda: viz.save_figure(viz.plot_reconstruction(gt, factors=f), out / "chair.png"))
    timed("png parts", lambda: viz.save_figure(viz.plot_parts(f), out / "chair_parts.png"))
    timed("png aggregation strip", lambda: viz.save_figure(viz.plot_aggregation(f), out / "chair_aggregation.png"))
    for preset in ("tiny", "tiny-s"):
        cfg = resolve(preset, {})
        torch.manual_seed(cfg.seed)
        model = build_model(cfg).eval()
        v = 3 if cfg.variant == "m" else 1
        images = torch.rand(1, v, 3, cfg.image_size, cfg.image_size) * 2 - 1
        with torch.no_grad():
            o = model(images, return_attention=True)
        timed(f"{preset}: views", lambda: viz.save_figure(viz.plot_views(images), out / f"{preset}_views.png"))
        timed(f"{preset}: aggregation strip", lambda: viz.save_figure(
            viz.plot_aggregation(o["factors"], cfg.threshold), out / f"{preset}_aggregation.png"))
        timed(f"{preset}: decoder self-attn", lambda: viz.save_figure(
            viz.plot_query_attention(o["attention"]), out / f"{preset}_query_attention.png"))
        if cfg.variant == "m":
            timed(f"{preset}: view attention", lambda: viz.save_figure(
                viz.plot_view_attention(o["attention"], layer="all"), out / f"{preset}_view_attention.png"))
        else:
            timed(f"{preset}: patch attention", lambda: viz.save_figure(
                viz.plot_patch_attention(o["attention"], images), out / f"{preset}_patch_attention.png"))
    print(f"wrote {out}")


if __name__ == "__main__":
    main(Path(sys.argv[1] if len(sys.argv) > 1 else "/tmp/lego-viz-examples"))
