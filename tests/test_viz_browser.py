"""The exported scenes as a person sees them: static HTML opened in headless Chromium, screenshot checked.

Chromium comes from scripts/ensure-chromium.sh (what `make test` runs; it installs Debian's
chromium with apt-get when root). The test skips, saying why, only where that script cannot
provide one. The page is opened from a file with networking off in the browser's own flags.
"""

from __future__ import annotations

import subprocess
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from lego.viz import (
    GT_COLOR,
    PALETTE,
    aggregate,
    chair_boxes,
    factors_from_boxes,
    reconstruction_scene,
    save_aggregation_html,
    save_scene_html,
    voxel_scene,
)
from lego.viz.meshes import hex_to_rgb

pytestmark = pytest.mark.browser
WIDTH, HEIGHT = 900, 600


def screenshot(chromium: str, page: Path, out: Path, fragment: str = "") -> np.ndarray:
    """Render page (file://) headless; returns the screenshot as uint8 (H, W, 3)."""
    cmd = [chromium, "--headless", "--no-sandbox", "--disable-gpu", "--enable-unsafe-swiftshader",
           "--disable-background-networking", "--disable-component-update", "--disable-sync", "--no-first-run",
           "--disable-extensions", "--mute-audio", f"--user-data-dir={out.parent / 'chromium-profile'}",
           "--virtual-time-budget=5000", f"--window-size={WIDTH},{HEIGHT}", f"--screenshot={out}",
           page.resolve().as_uri() + fragment]
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert out.is_file(), f"chromium wrote no screenshot (exit {res.returncode}): {res.stderr[-2000:]}"
    return np.asarray(Image.open(out).convert("RGB"))


def colour_mask(img: np.ndarray, colour, min_cos: float = 0.995, min_brightness: float = 25.0) -> np.ndarray:
    """Pixels of `colour` under any shading: same direction in RGB space (shading scales it), not black."""
    px = img.reshape(-1, 3).astype(np.float64)
    ref = hex_to_rgb(colour)
    norm = np.linalg.norm(px, axis=1)
    cos = px @ ref / np.maximum(norm * np.linalg.norm(ref), 1e-9)
    return ((cos >= min_cos) & (norm >= min_brightness)).reshape(img.shape[:2])


def test_exported_chair_shows_in_the_browser(chromium, tmp_path):
    occ = aggregate(factors_from_boxes(chair_boxes())) >= 0.3
    colour = "#e0701e"
    page = save_scene_html(tmp_path / "chair.html", voxel_scene(occ, color=colour))
    img = screenshot(chromium, page, tmp_path / "chair.png")
    assert img.shape[:2] == (HEIGHT, WIDTH)
    assert img.std() > 10, "blank screenshot"
    share = colour_mask(img, colour).mean()
    assert 0.05 < share < 0.8, f"object colour covers {share:.1%} of the frame (expected 5-80%)"
    rows, cols = np.nonzero(colour_mask(img, colour))
    # framed: the object's centre is near the middle of the view and it is not cut at the edges
    assert abs(cols.mean() / WIDTH - 0.5) < 0.15 and abs(rows.mean() / HEIGHT - 0.5) < 0.15
    assert rows.min() > 0 and rows.max() < HEIGHT - 1 and cols.min() > 0 and cols.max() < WIDTH - 1


def test_ground_truth_and_coloured_parts_side_by_side(chromium, tmp_path):
    boxes = chair_boxes()
    f = factors_from_boxes(boxes)
    page = save_scene_html(tmp_path / "rec.html", reconstruction_scene(aggregate(f) >= 0.3, factors=f))
    img = screenshot(chromium, page, tmp_path / "rec.png")
    gt = colour_mask(img, GT_COLOR, min_cos=0.999)
    assert gt.mean() > 0.02, f"ground truth covers {gt.mean():.1%}"
    seen = [q for q in range(len(boxes)) if colour_mask(img, PALETTE[q]).mean() > 0.001]
    assert len(seen) >= 5, f"part colours visible: {seen} (expected at least 5 of {len(boxes)})"
    parts_x = np.nonzero(np.any([colour_mask(img, PALETTE[q]) for q in seen], axis=0))[1].mean()
    assert np.nonzero(gt)[1].mean() < WIDTH / 2 < parts_x  # ground truth left, prediction right


def test_aggregation_page_shows_the_whole_object(chromium, tmp_path):
    f = factors_from_boxes(chair_boxes())
    page = save_aggregation_html(tmp_path / "agg.html", f)
    img = screenshot(chromium, page, tmp_path / "agg.png")
    back = colour_mask(img, PALETTE[5]).mean()  # the last part (the chair's back) is shown at k = q
    assert back > 0.01, f"last part covers {back:.1%}"
    first = screenshot(chromium, page, tmp_path / "agg_k1.png", fragment="#k=1")  # the slider's JS at k = 1
    shares = [colour_mask(first, PALETTE[q]).mean() for q in range(6)]
    assert shares[0] > 0.002 and max(shares[1:]) < 0.0005, f"part colour shares at k=1: {shares}"
