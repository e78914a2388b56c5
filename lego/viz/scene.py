"""meshcat scenes of voxel grids, and their export to one self-contained HTML file.

Scenes are built on a meshcat `Visualizer`. `offline_scene()` gives one whose window only
records the commands (no server, no sockets); `lego.viz.server.get_visualizer()` gives a live
one. `scene_html` turns the recorded commands into a page that inlines meshcat's bundled
viewer (main.min.js from the installed package) and replays them: it opens from a file with no
network and no server.
"""

from __future__ import annotations

import base64
import html as html_lib
import json
import warnings
from pathlib import Path

import numpy as np
import umsgpack

with warnings.catch_warnings():  # meshcat's server module imports pyzmq's deprecated ioloop shim
    warnings.simplefilter("ignore", DeprecationWarning)
    import meshcat
    import meshcat.geometry as g
    import meshcat.transformations as tf
    from meshcat.servers.tree import SceneTree, find_node, walk

from lego.base.atomic import write_text
from lego.viz.meshes import (
    GT_COLOR,
    PRED_COLOR,
    UP_AXIS,
    hex_to_rgb,
    occupancy,
    part_color,
    smooth_mesh,
    to_world,
    voxel_faces,
)
from lego.viz.parts import n_parts, part_labels

VIEWER_JS = Path(meshcat.__file__).parent / "viewer" / "dist" / "main.min.js"
CAMERA_FOV = 40.0  # degrees, vertical (meshcat's default 75 distorts a close object too much)
AZIMUTH, ELEVATION = 35.0, 25.0  # default view direction, degrees (as matplotlib's view_init(elev, azim))
GAP = 0.25  # display units between objects shown side by side (each grid is one unit wide)


class RecordingWindow:
    """A stand-in for meshcat's ViewerWindow that keeps the scene tree instead of sending it.

    Like meshcat's server it stores, per path, the last object, transform and the properties set
    since, so `Visualizer(window=RecordingWindow())` builds exactly the scene a server would hold.
    """

    def __init__(self):
        self.tree = SceneTree()
        self.web_url = None

    def send(self, command) -> None:
        data = command.lower()
        packed = umsgpack.packb(data)
        path = [p for p in data["path"].split("/") if p]
        kind = data["type"]
        if kind == "delete":
            if path:
                parent = find_node(self.tree, path[:-1])
                parent.pop(path[-1], None)
            else:
                self.tree = SceneTree()
            return
        node = find_node(self.tree, path)
        if kind == "set_object":
            node.object, node.properties = packed, []
        elif kind == "set_transform":
            node.transform = packed
        elif kind == "set_property":
            node.properties.append(packed)
        elif kind == "set_animation":
            node.animation = packed

    def commands(self) -> list[bytes]:
        """The recorded msgpack commands in replay order (the order meshcat's server uses)."""
        out = []
        for node in walk(self.tree):
            if node.object is not None:
                out.append(node.object)
            out.extend(node.properties)
            for extra in (node.transform, node.animation):
                if extra is not None:
                    out.append(extra)
        return out

    def get_scene(self) -> str:
        return scene_html_from_commands(self.commands())

    def close(self) -> None:
        pass


def offline_scene() -> meshcat.Visualizer:
    """A Visualizer that only records: build a scene with the functions below, then `save_scene_html`."""
    return meshcat.Visualizer(window=RecordingWindow())


_PAGE = """<!DOCTYPE html>
<html>
<head><meta charset="utf-8"><title>{title}</title>
<style>
  body {{ margin: 0; overflow: hidden; }}
  #meshcat-pane {{ width: 100vw; height: 100vh; overflow: hidden; }}
  .lego-caption {{ position: absolute; left: 12px; top: 10px; font: 15px sans-serif; color: #333;
                  background: rgba(255,255,255,0.7); padding: 4px 8px; border-radius: 4px; }}
  .lego-controls {{ position: absolute; left: 12px; bottom: 12px; font: 14px sans-serif; color: #333;
                   background: rgba(255,255,255,0.8); padding: 6px 10px; border-radius: 4px; }}
</style>
</head>
<body>
<div id="meshcat-pane"></div>
{caption}
<script>
{viewer_js}
</script>
<script>
var viewer = new MeshCat.Viewer(document.getElementById("meshcat-pane"));
function legoReplay(b64) {{
  var s = atob(b64), a = new Uint8Array(s.length);
  for (var i = 0; i < s.length; i++) a[i] = s.charCodeAt(i);
  viewer.handle_command_bytearray(a);
}}
var legoCommands = {commands};
for (var i = 0; i < legoCommands.length; i++) legoReplay(legoCommands[i]);
{extra_js}
</script>
</body>
</html>
"""


def scene_html_from_commands(commands: list[bytes], title: str = "lego", caption: str | None = None,
                             extra_html: str = "", extra_js: str = "") -> str:
    """A self-contained page: meshcat's viewer JS inlined, the commands base64-inlined, replayed on load."""
    if not VIEWER_JS.is_file():
        raise FileNotFoundError(f"{VIEWER_JS}: meshcat's bundled viewer is missing; reinstall meshcat")
    viewer_js = VIEWER_JS.read_text(encoding="utf-8").replace("</script", "<\\/script")
    b64 = [base64.b64encode(c).decode("ascii") for c in commands]
    cap = f'<div class="lego-caption">{html_lib.escape(caption)}</div>' if caption else ""
    return _PAGE.format(title=html_lib.escape(title), caption=cap + extra_html, viewer_js=viewer_js,
                        commands=json.dumps(b64), extra_js=extra_js)


def scene_html(vis: meshcat.Visualizer, title: str = "lego", caption: str | None = None, **extra) -> str:
    """The page for a scene: recorded scenes are packed here; a live one asks its server."""
    window = vis.window
    if isinstance(window, RecordingWindow):
        return scene_html_from_commands(window.commands(), title=title, caption=caption, **extra)
    return vis.static_html()


def save_scene_html(path, vis: meshcat.Visualizer, title: str | None = None, caption: str | None = None) -> Path:
    """Write the scene as one self-contained HTML file (atomically); returns the path."""
    path = Path(path)
    return write_text(path, scene_html(vis, title=title or path.stem, caption=caption))


# ------------------------------------------------------------------------------------------ drawing
def _rgb_int(color) -> int:
    r, gg, b = (np.round(hex_to_rgb(color) * 255)).astype(int)
    return (int(r) << 16) | (int(gg) << 8) | int(b)


def style_scene(vis: meshcat.Visualizer, background=(1.0, 1.0, 1.0), grid: bool = False) -> None:
    """White background (figures read better), no axes triad; the ground grid off unless asked for."""
    vis["/Background"].set_property("top_color", list(map(float, background)))
    vis["/Background"].set_property("bottom_color", list(map(float, background)))
    vis["/Axes"].set_property("visible", False)
    vis["/Grid"].set_property("visible", bool(grid))


def _add_mesh(vis, path: str, vertices: np.ndarray, triangles: np.ndarray, color) -> None:
    if len(triangles) == 0:
        vis[path].delete()
        return
    geometry = g.TriangularMeshGeometry(vertices, triangles)
    vis[path].set_object(geometry, g.MeshLambertMaterial(color=_rgb_int(color)))


def draw_voxels(vis: meshcat.Visualizer, volume, path: str = "object", color=PRED_COLOR, labels=None,
                threshold: float = 0.5, smooth: bool = False, offset=(0.0, 0.0, 0.0),
                up_axis: int = UP_AXIS) -> tuple[np.ndarray, np.ndarray]:
    """Draw one (n, n, n) grid under `path`; returns its display-frame bounds (lo (3,), hi (3,)).

    labels: optional int (n, n, n) part index per voxel (-1 empty); each label becomes its own child
    `path/part_QQ` in the palette colour of that part (toggle them in the viewer's controls). Without
    labels the grid is one mesh of `color`. smooth=True draws a marching-cubes surface instead of faces.
    """
    occ = occupancy(volume, threshold) if labels is None else np.asarray(labels) >= 0
    n = occ.shape[0]
    vis[path].delete()
    empty = (np.zeros(3, np.float32), np.zeros(3, np.float32))
    if not occ.any():
        return empty
    if labels is None:
        groups = [(path, occ, color)]
    else:
        labels = np.asarray(labels)
        groups = [(f"{path}/part_{q:02d}", labels == q, part_color(q)) for q in np.unique(labels[labels >= 0])]
    points = []
    if smooth:
        for sub, mask, col in groups:
            verts, tris = smooth_mesh(mask, 0.5)
            verts = to_world(verts, n, up_axis, offset)
            _add_mesh(vis, sub, verts, tris, col)
            points.append(verts)
    else:
        mesh = voxel_faces(occ)  # faces of the union: no hidden faces between touching parts
        for sub, mask, col in groups:
            pick = mask[tuple(mesh.voxels.T)]
            part = mesh.select(pick)
            verts = to_world(part.vertices, n, up_axis, offset)
            _add_mesh(vis, sub, verts, part.triangles, col)
            points.append(verts)
    points = np.concatenate(points)
    return points.min(axis=0), points.max(axis=0)


def _view_axes(azimuth: float, elevation: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Unit vectors (towards the camera, screen right, screen up) in the display frame (Z up)."""
    az, el = np.radians(azimuth), np.radians(elevation)
    back = np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
    right = np.array([-np.sin(az), np.cos(az), 0.0])
    return back, right, np.cross(back, right)


def frame_camera(vis: meshcat.Visualizer, lo, hi, azimuth: float = AZIMUTH, elevation: float = ELEVATION,
                 fill: float = 0.9, fov: float = CAMERA_FOV, aspect: float = 4 / 3) -> None:
    """Point the camera so that the box [lo, hi] (display frame) spans about `fill` of the view.

    Each box corner must fit the vertical fov and the horizontal one of a view `aspect` wide, so
    the distance is the largest one any corner needs. The viewer's orbit controls always look at
    the world origin, so rather than moving the camera's target we shift our objects (everything
    under /meshcat) so the box centre is the origin, and lower the ground grid to the box bottom.
    azimuth is measured from +X towards +Y, elevation above the ground, in degrees.
    """
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    centre = (lo + hi) / 2
    back, right, up = _view_axes(azimuth, elevation)
    corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])]) - centre
    tan_v = np.tan(np.radians(fov) / 2) * fill
    tan_h = tan_v * aspect
    need = corners @ back + np.maximum(np.abs(corners @ right) / tan_h, np.abs(corners @ up) / tan_v)
    d = max(float(need.max()), 1e-2) * back
    vis["/meshcat"].set_transform(tf.translation_matrix(-centre))
    vis["/Grid"].set_transform(tf.translation_matrix([0.0, 0.0, lo[2] - centre[2]]))
    camera = vis["/Cameras/default/rotated/<object>"]
    camera.set_property("fov", float(fov))
    # The camera's own position lives in meshcat's rotated, Y-up frame: (x, y, z)_rot = (X, Z, -Y)_world.
    camera.set_property("position", [float(d[0]), float(d[2]), float(-d[1])])


def _side_by_side(items: list, vis, threshold, smooth, up_axis, azimuth: float = AZIMUTH,
                  elevation: float = ELEVATION, **camera) -> meshcat.Visualizer:
    """items: (path, volume, labels, color), laid out left to right on screen (along the view's right)."""
    style_scene(vis)
    _, right, _ = _view_axes(azimuth, elevation)
    los, his = [], []
    for i, (path, volume, labels, color) in enumerate(items):
        offset = (i - (len(items) - 1) / 2) * (1 + GAP) * right
        lo, hi = draw_voxels(vis, volume, path, color=color, labels=labels, threshold=threshold,
                             smooth=smooth, offset=offset, up_axis=up_axis)
        if np.any(hi > lo):
            los.append(lo)
            his.append(hi)
    if los:
        frame_camera(vis, np.min(los, axis=0), np.max(his, axis=0), azimuth=azimuth, elevation=elevation, **camera)
    return vis


def voxel_scene(volume, vis: meshcat.Visualizer | None = None, color=PRED_COLOR, threshold: float = 0.5,
                smooth: bool = False, up_axis: int = UP_AXIS, **camera) -> meshcat.Visualizer:
    """One grid, framed. vis=None records offline (see `offline_scene`)."""
    vis = offline_scene() if vis is None else vis
    return _side_by_side([("object", volume, None, color)], vis, threshold, smooth, up_axis, **camera)


def reconstruction_scene(gt=None, pred=None, factors: dict | None = None, threshold: float = 0.3,
                         vis: meshcat.Visualizer | None = None, smooth: bool = False, index: int = 0,
                         up_axis: int = UP_AXIS, **camera) -> meshcat.Visualizer:
    """Ground truth (left, grey) and prediction (right) side by side, framed.

    gt (n, n, n) in {0, 1}; pred (n, n, n) in [0, 1] thresholded at `threshold` (cfg.threshold);
    with `factors` (model output["factors"]) the prediction is the parts' aggregate, each voxel in
    the colour of the part contributing most. Batched inputs: sample `index`.
    """
    vis = offline_scene() if vis is None else vis
    items = []
    if gt is not None:
        items.append(("ground_truth", _sample(gt, index), None, GT_COLOR))
    if factors is not None:
        items.append(("prediction", None, part_labels(factors, None, threshold, index), PRED_COLOR))
    elif pred is not None:
        items.append(("prediction", _sample(pred, index), None, PRED_COLOR))
    if not items:
        raise ValueError("reconstruction_scene: give at least one of gt, pred, factors")
    vis["/meshcat"].delete()
    return _side_by_side(items, vis, threshold, smooth, up_axis, **camera)


def aggregation_scene(factors: dict, k: int, threshold: float = 0.3, vis: meshcat.Visualizer | None = None,
                      smooth: bool = False, index: int = 0, up_axis: int = UP_AXIS, **camera) -> meshcat.Visualizer:
    """The first k parts aggregated (min(1, sum)), thresholded, each voxel in its part's colour."""
    vis = offline_scene() if vis is None else vis
    vis["/meshcat"].delete()
    labels = part_labels(factors, k, threshold, index)
    return _side_by_side([("aggregate", None, labels, PRED_COLOR)], vis, threshold, smooth, up_axis, **camera)


def save_aggregation_html(path, factors: dict, threshold: float = 0.3, index: int = 0, smooth: bool = False,
                          title: str | None = None, up_axis: int = UP_AXIS) -> Path:
    """One page holding the aggregates k = 1..q with a slider over k (plain JS, still offline).

    Opening `page.html#k=3` starts at k = 3; without a hash it shows all q parts.
    """
    vis = offline_scene()
    style_scene(vis)
    q = n_parts(factors)
    los, his = [], []
    for k in range(1, q + 1):
        lo, hi = draw_voxels(vis, None, f"aggregate/k{k:02d}", labels=part_labels(factors, k, threshold, index),
                             smooth=smooth, up_axis=up_axis)
        if np.any(hi > lo):
            los.append(lo)
            his.append(hi)
        vis[f"aggregate/k{k:02d}"].set_property("visible", k == q)
    if los:
        frame_camera(vis, np.min(los, axis=0), np.max(his, axis=0))
    controls = (f'<div class="lego-controls">parts 1..<span id="lego-k">{q}</span> '
                f'<input id="lego-slider" type="range" min="1" max="{q}" value="{q}"></div>')
    js = """
var legoSlider = document.getElementById("lego-slider");
legoSlider.oninput = function () {
  var k = parseInt(legoSlider.value);
  document.getElementById("lego-k").textContent = k;
  for (var j = 1; j <= %d; j++) {
    var name = "k" + (j < 10 ? "0" : "") + j;
    viewer.handle_command({type: "set_property", path: "/meshcat/aggregate/" + name, property: "visible", value: j == k});
  }
  viewer.set_dirty();
};
var legoHash = /k=([0-9]+)/.exec(window.location.hash);  // e.g. page.html#k=3 opens at k = 3
if (legoHash) { legoSlider.value = legoHash[1]; legoSlider.oninput(); }
""" % q
    path = Path(path)
    text = scene_html_from_commands(vis.window.commands(), title=title or path.stem,
                                    caption="progressive aggregation of the parts", extra_html=controls, extra_js=js)
    return write_text(path, text)


def _sample(volume, index: int):
    if hasattr(volume, "detach"):
        volume = volume.detach().cpu().numpy()
    volume = np.asarray(volume)
    return volume[index] if volume.ndim == 4 else volume
