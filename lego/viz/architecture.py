"""The architecture as a figure: one box per stage of the forward pass, the tensor shape of each preset beside it,
traced from the configs (`lego.experiments.recipe.architecture_stages`), so the figure cannot drift from the code."""

from __future__ import annotations

from lego.base.presets import resolve
from lego.experiments.recipe import architecture_stages


def plot_architecture(presets=("small", "paper-m"), *, size: float = 1.0):
    """A flow chart of the stages (images -> stem -> neck -> tokens -> encoder -> decoder -> factors -> grid) with
    the shape of each tensor and the stage's details for every preset in `presets` (one column each). -> Figure."""
    import matplotlib.pyplot as plt
    from matplotlib.patches import FancyBboxPatch

    traced = {name: architecture_stages(resolve(name)) for name in presets}
    n = max(len(s) for s in traced.values())
    boxes = [st.box for st in traced[presets[0]]]
    fig_w, row_h = (3.2 + 4.3 * len(presets)) * size, 0.72 * size
    fig, ax = plt.subplots(figsize=(fig_w + 1.6 * size, row_h * n + 0.6 * size))
    ax.set(xlim=(-0.95, 1.4 + 2.2 * len(presets)), ylim=(-n + 0.3, 1.1))
    ax.axis("off")
    for i, label in enumerate(boxes):
        y = -i
        ax.add_patch(FancyBboxPatch((0.05, y - 0.28), 1.2, 0.56, boxstyle="round,pad=0.02", fc="#dde8f5", ec="#4a6fa5"))
        ax.text(0.65, y, label, ha="center", va="center", fontsize=8.5, weight="bold")
        if i < n - 1:
            ax.annotate("", xy=(0.65, y - 0.62), xytext=(0.65, y - 0.3),
                        arrowprops=dict(arrowstyle="->", color="#4a6fa5", lw=1.2))
    if "encoder" in boxes and "decoder" in boxes:  # what flows between the two, and what else enters the decoder
        enc, dec = -boxes.index("encoder"), -boxes.index("decoder")
        ax.text(0.7, (enc + dec) / 2, "memory (cross-attention)", fontsize=6.5, color="0.35",
                va="center")
        ax.add_patch(FancyBboxPatch((-0.88, dec - 0.22), 0.72, 0.44, boxstyle="round,pad=0.02", fc="#f5e6d3",
                                    ec="#a5744a"))
        ax.text(-0.52, dec, "learned\nqueries (q)", ha="center", va="center", fontsize=7.5)
        ax.annotate("", xy=(0.05, dec), xytext=(-0.14, dec), arrowprops=dict(arrowstyle="->", color="#a5744a", lw=1.2))
    if "factors z, y, x" in boxes and "grid" in boxes:
        fac, grid = -boxes.index("factors z, y, x"), -boxes.index("grid")
        ax.text(0.7, (fac + grid) / 2, "z \u2297 y \u2297 x per query, summed", fontsize=6.5, color="0.35",
                va="center")
    for j, name in enumerate(presets):
        x = 1.45 + 2.2 * j
        ax.text(x, 0.75, f"preset {name!r}", fontsize=9.5, weight="bold", color=f"C{j}")
        for i, st in enumerate(traced[name]):
            ax.text(x, -i + 0.1, st.letters, fontsize=8.5, family="monospace", color=f"C{j}", va="center")
            ax.text(x, -i - 0.17, st.detail, fontsize=7.5, color="0.3", va="center")
    ax.set_title("One forward pass: tensor shapes (b objects, v views, q queries)", fontsize=10)
    fig.tight_layout()
    return fig
