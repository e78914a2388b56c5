"""Matplotlib figures, each one call from a notebook returning the Figure.

Voxel renders draw the exposed faces (`voxel_faces`) as one shaded Poly3DCollection: a 32^3
object takes a fraction of a second, unlike `Axes3D.voxels`. Every render shows the whole fixed n^3
grid (a small object looks small) with its three axes labelled by `GRID_AXES`: the array index, the
paper's name of the factor along it and the world direction, one convention for every tutorial. Attention figures take the model's
output["attention"] dict (lists per layer of (b, heads, q, t) / (b, heads, q, q) tensors).
"""

from __future__ import annotations

import math
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.figure import Figure
from mpl_toolkits.mplot3d.art3d import Poly3DCollection

from lego.base.atomic import atomic_path
from lego.viz.meshes import (
    GRID_AXES,
    GT_COLOR,
    PRED_COLOR,
    UP_AXIS,
    hex_to_rgb,
    occupancy,
    part_color,
    to_world,
    voxel_faces,
)
from lego.viz.parts import aggregate, n_parts, part_labels, part_values

# Flat shading: a light from above, front-left in the display frame (Z up), plus ambient.
_LIGHT = np.array([0.45, 0.25, 0.86]) / np.linalg.norm([0.45, 0.25, 0.86])
_AMBIENT = 0.45


def _np(x) -> np.ndarray:
    if hasattr(x, "detach"):
        x = x.detach().float().cpu().numpy()
    return np.asarray(x)


def _grid(nrows: int, ncols: int, size: float, projection=None) -> tuple[Figure, list]:
    fig = plt.figure(figsize=(size * ncols, size * nrows))
    axes = [fig.add_subplot(nrows, ncols, i + 1, projection=projection) for i in range(nrows * ncols)]
    return fig, axes


def denormalize(images) -> np.ndarray:
    """Normalised images (..., 3, H, W) (mean 0.5, std 0.5) -> (..., H, W, 3) in [0, 1]."""
    x = _np(images)
    return np.clip(np.moveaxis(x, -3, -1) * 0.5 + 0.5, 0.0, 1.0)


def plot_views(images, index: int = 0, ncols: int | None = None, size: float = 2.0, titles=None) -> Figure:
    """The input views of one sample in a grid. images: (b, v, 3, H, W) (sample `index`) or (v, 3, H, W)."""
    x = _np(images)
    if x.ndim == 5:
        x = x[index]
    if x.ndim != 4 or x.shape[1] != 3:
        raise ValueError(f"images of shape {tuple(x.shape)}: expected (b, v, 3, H, W) or (v, 3, H, W)")
    v = x.shape[0]
    ncols = ncols or min(v, 6)
    nrows = math.ceil(v / ncols)
    fig, axes = _grid(nrows, ncols, size)
    rgb = denormalize(x)  # (v, H, W, 3)
    for i, ax in enumerate(axes):
        ax.axis("off")
        if i < v:
            ax.imshow(rgb[i])
            ax.set_title(titles[i] if titles else f"view {i + 1}", fontsize=9)
    fig.tight_layout()
    return fig


# ------------------------------------------------------------------------------------------ voxels
def _label_axes(ax, n: int, up_axis: int, labels: bool) -> None:
    """Ticks at grid indices 0, n/2, n on the three display axes, each named after its grid axis (`GRID_AXES`)."""
    origin = to_world(np.zeros(3), n, up_axis)  # (3,) display position of grid corner (0, 0, 0)
    setters = ((ax.set_xticks, ax.set_xticklabels, ax.set_xlabel), (ax.set_yticks, ax.set_yticklabels, ax.set_ylabel),
               (ax.set_zticks, ax.set_zticklabels, ax.set_zlabel))
    for grid_axis in range(3):
        step = to_world(np.eye(3)[grid_axis] * n, n, up_axis) - origin  # (3,) where this grid axis runs on display
        shown = int(np.argmax(np.abs(step)))
        ticks = [0, n // 2, n]
        positions = [origin[shown] + step[shown] * t / n for t in ticks]
        set_ticks, set_labels, set_label = setters[shown]
        set_ticks(positions)
        set_labels([str(t) for t in ticks], fontsize=5)
        set_label(GRID_AXES[grid_axis] if labels else "", fontsize=5, labelpad=-9)
    ax.tick_params(axis="both", pad=-4, length=0)
    ax.grid(False)


def draw_voxels_mpl(ax, volume=None, color=PRED_COLOR, labels=None, threshold: float = 0.5, elev: float = 20.0,
                    azim: float = 35.0, up_axis: int = UP_AXIS, title: str | None = None, zoom: float = 0.9,
                    axis_labels: bool = True, alpha: float = 1.0) -> None:
    """Render one grid into a 3D Axes, in the fixed frame of the whole n^3 grid with its axes labelled (ticks at
    0, n/2, n; `axis_labels=False` keeps the ticks and drops the names, for small multiples): exposed faces,
    flat-shaded; `labels` (n, n, n) colours by part (-1 = empty); `alpha` < 1 draws the faces translucent."""
    if title:
        ax.set_title(title, fontsize=9)
    occ = occupancy(volume, threshold) if labels is None else np.asarray(labels) >= 0
    n = occ.shape[0]
    ax.view_init(elev=elev, azim=azim)
    ax.set_box_aspect((1, 1, 1), zoom=zoom)
    ax.set_xlim(-0.5, 0.5), ax.set_ylim(-0.5, 0.5), ax.set_zlim(0, 1)  # the whole grid (`to_world`'s frame)
    _label_axes(ax, n, up_axis, axis_labels)
    if not occ.any():
        ax.text2D(0.5, 0.5, "empty", transform=ax.transAxes, ha="center", color="0.5")
        return
    mesh = voxel_faces(occ)
    quads = to_world(mesh.quads(), n, up_axis)  # (F, 4, 3)
    # face normals in the display frame: rotate the grid-axis normals like the vertices
    normals = to_world(mesh.normals.astype(np.float32) * n, n, up_axis) - to_world(np.zeros(3), n, up_axis)
    el, az = np.radians(elev), np.radians(azim)
    towards_camera = np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
    front = normals @ towards_camera > 1e-6  # a closed surface: faces turned away are never seen
    quads, normals, voxels = quads[front], normals[front], mesh.voxels[front]
    shade = normals @ _LIGHT  # (F,) Lambert term for a fixed light, plus ambient
    shade = _AMBIENT + (1 - _AMBIENT) * np.clip(shade, 0, 1)
    if labels is None:
        base = np.tile(hex_to_rgb(color), (len(quads), 1))
    else:
        lab = np.asarray(labels)[tuple(voxels.T)]
        palette = np.array([hex_to_rgb(part_color(q)) for q in range(max(int(lab.max()) + 1, 1))])
        base = palette[lab]
    colors = np.clip(base * shade[:, None], 0, 1)
    rgba = np.concatenate([colors, np.full((len(colors), 1), alpha)], axis=1)  # (F, 4)
    edges = np.concatenate([colors * 0.85, np.full((len(colors), 1), alpha)], axis=1)
    ax.add_collection3d(Poly3DCollection(quads, facecolors=rgba, edgecolors=edges, linewidths=0.2))


def world_bounds(*volumes, threshold: float = 0.5, up_axis: int = UP_AXIS):
    """Display-frame box (lo (3,), hi (3,)) around the occupied voxels of all given (n, n, n) grids."""
    pts = []
    for vol in volumes:
        occ = occupancy(_np(vol), threshold)
        if occ.any():
            idx = np.argwhere(occ)
            pts.append(to_world(np.concatenate([idx, idx + 1]), occ.shape[0], up_axis))
    if not pts:
        return np.array([-0.5, -0.5, 0.0]), np.array([0.5, 0.5, 1.0])
    pts = np.concatenate(pts)
    return pts.min(0), pts.max(0)


def plot_voxels(volumes, titles=None, threshold: float = 0.5, colors=None, size: float = 3.0, elev: float = 20.0,
                azim: float = 35.0, up_axis: int = UP_AXIS) -> Figure:
    """One or several (n, n, n) grids side by side (PNG-ready: `fig.savefig(...)` or `save_figure`)."""
    vols = [volumes] if _np(volumes).ndim == 3 else list(volumes)
    fig, axes = _grid(1, len(vols), size, projection="3d")
    for i, (ax, vol) in enumerate(zip(axes, vols)):
        col = colors[i] if colors else PRED_COLOR
        draw_voxels_mpl(ax, _np(vol), col, threshold=threshold, elev=elev, azim=azim, up_axis=up_axis,
                        title=titles[i] if titles else None)
    fig.subplots_adjust(left=0, right=1, bottom=0, top=0.92 if titles else 1, wspace=0)
    return fig


def plot_reconstruction(gt=None, pred=None, factors: dict | None = None, threshold: float = 0.3, index: int = 0,
                        size: float = 3.0, **view) -> Figure:
    """Ground truth and prediction side by side; with `factors`, the prediction coloured by part."""
    panels = []
    if gt is not None:
        g = _np(gt)
        panels.append(("ground truth", dict(volume=g[index] if g.ndim == 4 else g, color=GT_COLOR, threshold=0.5)))
    if factors is not None:
        panels.append(("prediction (parts)", dict(labels=part_labels(factors, None, threshold, index))))
    elif pred is not None:
        p = _np(pred)
        panels.append(("prediction", dict(volume=p[index] if p.ndim == 4 else p, threshold=threshold)))
    if not panels:
        raise ValueError("plot_reconstruction: give at least one of gt, pred, factors")
    fig, axes = _grid(1, len(panels), size, projection="3d")
    for ax, (title, kw) in zip(axes, panels):
        draw_voxels_mpl(ax, title=title, **kw, **view)
    fig.subplots_adjust(left=0, right=1, bottom=0, top=0.92, wspace=0)
    return fig


def plot_gallery(gts, factors: dict | None = None, preds=None, categories=None, threshold: float = 0.3,
                 indices=None, size: float = 2.2, **view) -> Figure:
    """Several objects at once, one column each: the ground truth above, the prediction below (coloured by
    part with `factors`, else the thresholded `preds`). A static image of the 3D views, for ablation notebooks
    and reports, so a run is not judged on one object.

    gts: (b, n, n, n); factors: the model's output["factors"] (b, q, n) each, or preds: (b, n, n, n)
    probabilities; categories: b names for the titles; indices: which samples (default all).
    """
    g = _np(gts)
    if g.ndim != 4:
        raise ValueError(f"gts of shape {g.shape}: expected (b, n, n, n)")
    if (factors is None) == (preds is None):
        raise ValueError("plot_gallery: give exactly one of factors (coloured by part) or preds")
    indices = list(range(len(g))) if indices is None else list(indices)
    p = None if preds is None else _np(preds)
    fig = plt.figure(figsize=(size * len(indices), size * 2 + 0.3))
    for col, i in enumerate(indices):
        pred_kw = dict(labels=part_labels(factors, None, threshold, i)) if factors is not None else \
            dict(volume=p[i], threshold=threshold)
        name = categories[i] if categories is not None else f"sample {i}"
        ax = fig.add_subplot(2, len(indices), col + 1, projection="3d")
        draw_voxels_mpl(ax, g[i], GT_COLOR, threshold=0.5, title=f"{name}: ground truth", axis_labels=col == 0, **view)
        ax = fig.add_subplot(2, len(indices), len(indices) + col + 1, projection="3d")
        draw_voxels_mpl(ax, title=f"prediction at \u03c4 = {threshold:g}", axis_labels=False, **pred_kw, **view)
    for ax in fig.axes:
        ax.title.set_fontsize(8)
    fig.subplots_adjust(left=0, right=1, bottom=0, top=1 - 0.3 / fig.get_figheight(), wspace=0, hspace=0.1)
    return fig


def part_summary(factors: dict, threshold: float = 0.3, index: int = 0) -> dict:
    """Numbers behind `plot_parts`: each part's maximum, its voxels at tau, and the sum's voxels at tau.

    Returns {"max": (q,) array, "voxels_at_tau": (q,) int array, "n_parts": q, "n_faint": parts with no voxel
    >= threshold on their own, "sum_voxels": voxels of min(1, sum of all parts) >= threshold}.
    """
    values = part_values(factors, index)  # (q, n, n, n)
    flat = values.reshape(len(values), -1)
    at_tau = (flat >= threshold).sum(1)
    return {"max": flat.max(1), "voxels_at_tau": at_tau, "n_parts": len(values), "n_faint": int((at_tau == 0).sum()),
            "sum_voxels": int((aggregate(factors, None, index) >= threshold).sum())}


def plot_parts(factors: dict, threshold: float = 0.3, index: int = 0, ncols: int = 6, size: float = 2.2,
               relative: float | None = 0.5, gt=None, category: str | None = None, **view) -> Figure:
    """One thumbnail per query (its rank-1 part on its own), after the sum of all parts at `threshold`.

    relative: draw part q where it reaches `relative` x its own maximum (default half of it), so a faint
        part is still seen; None draws every part at the absolute `threshold`, like the sum. With trained
        models most parts never reach tau = 0.3 on their own: only their sum does. Each title gives the
        part's maximum and its voxels at tau; the figure's title says which rule drew the parts. A part with
        no voxel >= tau on its own is drawn translucent and titled "faint", so it does not pass for a solid block.
    gt: the ground truth (n, n, n) or (b, n, n, n) (sample `index`), drawn first in grey; category: its name.
    """
    values = part_values(factors, index)  # (q, n, n, n)
    summary = part_summary(factors, threshold, index)
    q = summary["n_parts"]
    if relative is None:
        cuts = np.full(q, float(threshold))
        rule = f"each part drawn at \u03c4 = {threshold:g}, like the sum"
    else:
        if not 0 < relative <= 1:
            raise ValueError(f"relative={relative}: expected a fraction of each part's maximum in (0, 1], or None")
        cuts = np.maximum(relative * summary["max"], 1e-6)
        rule = (f"each part drawn where it reaches {relative:.0%} of its own maximum; "
                f"the sum at \u03c4 = {threshold:g}")
    parts = values >= cuts[:, None, None, None]  # (q, n, n, n)
    labels = part_labels(factors, None, threshold, index)
    panels = []  # (title, draw_voxels_mpl keywords)
    if gt is not None:
        g = _np(gt)
        panels.append(("ground truth", dict(volume=g[index] if g.ndim == 4 else g, color=GT_COLOR, threshold=0.5)))
    panels.append((f"sum of {q} parts \u2265 \u03c4 ({summary['sum_voxels']} vox)", dict(labels=labels)))
    n_lead = len(panels)
    for i in range(q):
        faint = summary["voxels_at_tau"][i] == 0  # never >= tau on its own: drawn translucent, named faint
        title = (f"part {i + 1}: max {summary['max'][i]:.2f}\n" + ("faint: 0 vox \u2265 \u03c4" if faint else
                 f"{int(summary['voxels_at_tau'][i])} vox \u2265 \u03c4"))
        panels.append((title, dict(volume=parts[i], color=part_color(i), threshold=0.5, alpha=0.2 if faint else 1.0)))
    ncols = max(1, min(ncols, q))
    width, rows = max(ncols, n_lead), 1 + math.ceil(q / ncols)  # row 1: ground truth and sum; then the parts
    fig = plt.figure(figsize=(size * width, size * rows * 1.08 + 0.5))
    for j, (title, kw) in enumerate(panels):
        p = j - n_lead  # part number, < 0 for the lead panels
        slot = j + 1 if p < 0 else width * (1 + p // ncols) + p % ncols + 1
        ax = fig.add_subplot(rows, width, slot, projection="3d")
        draw_voxels_mpl(ax, title=title, axis_labels=j == 0, **kw, **view)
        ax.title.set_fontsize(8)
    head = f"{category}: " if category else ""
    fig.suptitle(f"{head}{rule}", fontsize=9)
    fig.subplots_adjust(left=0, right=1, bottom=0, top=1 - 0.6 / fig.get_figheight(), wspace=0, hspace=0.25)
    return fig


def plot_aggregation(factors: dict, threshold: float = 0.3, index: int = 0, ks=None, size: float = 1.8,
                     ncols: int = 8, **view) -> Figure:
    """The progressive aggregation strip: parts 1..k accumulated, min(1, sum), for each k in ks (default 1..q),
    wrapped into rows of at most `ncols` panels (balanced: 12 panels make 2 rows of 6, 16 make 2 of 8)."""
    ks = list(ks) if ks is not None else list(range(1, n_parts(factors) + 1))
    nrows = math.ceil(len(ks) / max(1, ncols))
    ncols = math.ceil(len(ks) / nrows)
    fig = plt.figure(figsize=(size * ncols, size * nrows))
    for i, k in enumerate(ks):
        ax = fig.add_subplot(nrows, ncols, i + 1, projection="3d")
        draw_voxels_mpl(ax, labels=part_labels(factors, k, threshold, index), title=f"k = {k}", axis_labels=i == 0,
                        **view)
    fig.subplots_adjust(left=0, right=1, bottom=0, top=1 - 0.3 / fig.get_figheight(), wspace=0, hspace=0.15)
    return fig


# ------------------------------------------------------------------------------------------ training
def _ema(y: np.ndarray, span: float) -> np.ndarray:
    """Exponential moving average with the usual span (alpha = 2 / (span + 1)), bias-corrected at the start."""
    alpha, out, s, w = 2.0 / (span + 1.0), np.empty(len(y)), 0.0, 0.0
    for i, v in enumerate(y):
        s, w = (1 - alpha) * s + alpha * v, (1 - alpha) * w + alpha
        out[i] = s / w
    return out


def plot_training(log, metrics=("loss", "iou"), span: float | None = None, size: float = 3.2) -> Figure:
    """Training curves from a run's metrics.csv (a path or a pandas DataFrame with `step` and
    `train_<metric>` / `val_<metric>` columns): the raw training values faint, their exponential moving
    average (span: default a tenth of the points) drawn over them, the validation values as dots."""
    if not hasattr(log, "columns"):
        import pandas as pd

        log = pd.read_csv(log)
    metrics = [m for m in metrics if f"train_{m}" in log.columns or f"val_{m}" in log.columns]
    if not metrics:
        raise ValueError(f"training log: no train_/val_ columns for the metrics asked; it has {list(log.columns)}")
    fig, axes = plt.subplots(1, len(metrics), figsize=(size * 1.55 * len(metrics), size), squeeze=False)
    for ax, metric in zip(axes[0], metrics):
        if f"train_{metric}" in log.columns:
            rows = log.dropna(subset=[f"train_{metric}"])
            x, y = rows["step"].to_numpy(), rows[f"train_{metric}"].to_numpy(dtype=float)
            s = span or max(2.0, len(y) / 10)
            line, = ax.plot(x, y, lw=0.8, alpha=0.3, label="train (raw)")
            ax.plot(x, _ema(y, s), color=line.get_color(), lw=2, label=f"train (moving average, span {s:.0f})")
        if f"val_{metric}" in log.columns:
            rows = log.dropna(subset=[f"val_{metric}"])
            ax.plot(rows["step"], rows[f"val_{metric}"], "o-", color="C1", label="validation")
        ax.set(xlabel="step", ylabel={"loss": "MSE", "iou": "IoU at \u03c4"}.get(metric, metric))
        ax.legend(fontsize=8)
    fig.tight_layout()
    return fig


# ------------------------------------------------------------------------------------------ attention
def _layers(maps: list, layer) -> list[tuple[int, np.ndarray]]:
    if not maps:
        raise ValueError("attention: empty list; call the model with return_attention=True")
    if layer == "all":
        return list(enumerate(_np(m) for m in maps))
    i = range(len(maps))[layer]
    return [(i, _np(maps[layer]))]


def _head_mean(a: np.ndarray, index: int) -> np.ndarray:
    if a.ndim != 4:
        raise ValueError(f"attention map of shape {a.shape}: expected (b, heads, q, t)")
    return a[index].mean(axis=0)  # (q, t)


def _heatmaps(mats: list[tuple[str, np.ndarray]], xlabel: str, ylabel: str, size: float) -> Figure:
    fig, axes = _grid(1, len(mats), size)
    for ax, (title, m) in zip(axes, mats):
        im = ax.imshow(m, cmap="viridis", aspect="auto", vmin=0)
        ax.set_title(title, fontsize=9)
        ax.set_xlabel(xlabel)
        ax.set_ylabel(ylabel)
        ax.set_yticks(range(m.shape[0]), [str(i + 1) for i in range(m.shape[0])], fontsize=7)
        if m.shape[1] <= 24:
            ax.set_xticks(range(m.shape[1]), [str(i + 1) for i in range(m.shape[1])], fontsize=7)
        fig.colorbar(im, ax=ax, fraction=0.046, pad=0.04)
    fig.tight_layout()
    return fig


def plot_view_attention(attention: dict, index: int = 0, layer=-1, n_views: int | None = None,
                        size: float = 3.5) -> Figure:
    """Decoder-to-encoder attention, queries x views, averaged over heads (-M: one token per view).

    layer: an index (default the last) or "all" (one panel per layer). For -S give n_views to sum
    each view's patch tokens into one column.
    """
    mats = []
    for i, a in _layers(attention["decoder_cross"], layer):
        m = _head_mean(a, index)  # (q, t)
        if n_views is not None and m.shape[1] != n_views:
            if m.shape[1] % n_views:
                raise ValueError(f"n_views={n_views}: does not divide the {m.shape[1]} memory tokens")
            m = m.reshape(m.shape[0], n_views, -1).sum(-1)  # (q, v)
        mats.append((f"decoder layer {i + 1}", m))
    return _heatmaps(mats, "view", "query", size)


def plot_query_attention(attention: dict, index: int = 0, layer=-1, size: float = 3.5) -> Figure:
    """Decoder-to-decoder (self) attention, queries x queries, averaged over heads."""
    mats = [(f"decoder layer {i + 1}", _head_mean(a, index)) for i, a in _layers(attention["decoder_self"], layer)]
    return _heatmaps(mats, "attended query", "query", size)


def plot_patch_attention(attention: dict, images, queries=None, index: int = 0, layer=-1, view: int = 0,
                         ncols: int = 6, size: float = 2.0, alpha: float = 0.55, colorbar: bool = False) -> Figure:
    """-S: each query's cross-attention over the patch grid of one view, overlaid on that view.

    The memory has v * p tokens (views major, patches row-major, as lego.model embeds them); the
    p = s*s weights of `view` are reshaped to the s x s patch grid (7x7 in the paper). Every panel shares one
    colour scale, from 0 to the largest weight shown, so panels compare; `colorbar` draws it (and marks the
    uniform weight 1/p).
    """
    (i, a), = _layers(attention["decoder_cross"], layer)
    m = _head_mean(a, index)  # (q, v*p)
    x = _np(images)
    x = x[index] if x.ndim == 5 else x  # (v, 3, H, W)
    v = x.shape[0]
    if m.shape[1] % v:
        raise ValueError(f"{m.shape[1]} memory tokens are not {v} views x patches")
    p = m.shape[1] // v
    s = math.isqrt(p)
    if s * s != p:
        raise ValueError(f"{p} tokens per view: expected a square patch grid")
    grids = m.reshape(m.shape[0], v, s, s)[:, view]  # (q, s, s)
    img = denormalize(x[view])  # (H, W, 3)
    queries = list(range(m.shape[0])) if queries is None else list(queries)
    ncols = min(ncols, len(queries))
    fig, axes = _grid(math.ceil(len(queries) / ncols), ncols, size)
    h, w = img.shape[:2]
    vmax = float(grids[queries].max()) if queries else 1.0  # one scale for every panel
    shown = None
    for ax, qi in zip(axes, queries + [None] * (len(axes) - len(queries))):
        ax.axis("off")
        if qi is None:
            continue
        ax.imshow(img)
        shown = ax.imshow(grids[qi], cmap="inferno", alpha=alpha, extent=(0, w, h, 0), interpolation="nearest",
                          vmin=0.0, vmax=vmax)
        ax.set_title(f"query {qi + 1}", fontsize=9)
    fig.suptitle(f"decoder layer {i + 1}: cross-attention over the {s}x{s} patches of view {view + 1}", fontsize=9)
    fig.tight_layout()
    if colorbar and shown is not None:
        bar = fig.colorbar(shown, ax=list(axes), fraction=0.025, pad=0.02)
        bar.set_label(f"attention weight (white line: uniform, 1/{m.shape[1]})", fontsize=8)
        bar.ax.axhline(1 / m.shape[1], color="w", lw=1.5)  # the uniform weight
    return fig


def save_figure(fig: Figure, path, dpi: int = 150) -> Path:
    """Save atomically (temporary file, then rename); the format follows the suffix (.png, .pdf, .svg)."""
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=dpi, bbox_inches="tight")
    return Path(path)
