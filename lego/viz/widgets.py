"""Notebook helpers: show a scene inline, and a slider over k for the progressive aggregation."""

from __future__ import annotations

from lego.viz.parts import n_parts
from lego.viz.scene import RecordingWindow, aggregation_scene, scene_html


def show(vis, height: int = 420):
    """Display a scene in a notebook cell: recorded scenes inline (srcdoc, works offline and in
    exported notebooks), live ones as an iframe on the loopback server."""
    import warnings

    from IPython.display import HTML

    with warnings.catch_warnings():  # IPython suggests IFrame, which cannot carry a srcdoc page
        warnings.simplefilter("ignore", UserWarning)
        if not isinstance(vis.window, RecordingWindow):
            return vis.jupyter_cell(height=height)
        doc = scene_html(vis).replace("&", "&amp;").replace('"', "&quot;")
        return HTML(f'<iframe srcdoc="{doc}" style="width: 100%; height: {height}px; border: none"></iframe>')


def aggregation_slider(factors: dict, threshold: float = 0.3, index: int = 0, vis=None, smooth: bool = False,
                       height: int = 420):
    """An ipywidgets slider over k = 1..q redrawing the first-k aggregate in a live meshcat viewer.

    vis: a live Visualizer (default `lego.viz.get_visualizer()`, the kernel's loopback server).
    Returns the widget (a VBox: slider above the viewer) to display as a cell's last value.
    """
    import ipywidgets as widgets

    if vis is None:
        from lego.viz.server import get_visualizer

        vis = get_visualizer()
    q = n_parts(factors)
    slider = widgets.IntSlider(value=q, min=1, max=q, step=1, description="parts k", continuous_update=False)

    def redraw(change=None):
        aggregation_scene(factors, slider.value, threshold=threshold, vis=vis, smooth=smooth, index=index)

    slider.observe(redraw, names="value")
    redraw()
    frame = widgets.HTML(f'<iframe src="{vis.url()}" style="width: 100%; height: {height}px; border: none"></iframe>')
    return widgets.VBox([slider, frame])
