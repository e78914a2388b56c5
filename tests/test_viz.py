"""lego.viz: meshes, parts, scenes, HTML export, figures, and the loopback meshcat server."""

from __future__ import annotations

import itertools
import os
import signal
import subprocess
import sys
import textwrap
import time

import matplotlib

matplotlib.use("Agg")

import numpy as np
import pytest
import torch
import umsgpack
from matplotlib.figure import Figure

from lego.model import part_volumes
from lego.viz import (
    GRID_AXES,
    PALETTE,
    aggregate,
    chair_boxes,
    denormalize,
    draw_voxels,
    factors_from_boxes,
    offline_scene,
    part_labels,
    part_summary,
    part_values,
    plot_aggregation,
    plot_gallery,
    plot_parts,
    plot_patch_attention,
    plot_query_attention,
    plot_reconstruction,
    plot_training,
    plot_view_attention,
    plot_views,
    plot_voxels,
    reconstruction_scene,
    save_aggregation_html,
    save_figure,
    save_scene_html,
    scene_html,
    smooth_mesh,
    to_world,
    voxel_faces,
    voxel_scene,
)
from lego.viz.scene import CAMERA_FOV, _view_axes


@pytest.fixture(autouse=True)
def close_figures():
    """The figure functions return pyplot figures (as a notebook wants them); close each test's."""
    yield
    import matplotlib.pyplot as plt

    plt.close("all")


def grid(n, *cells):
    g = np.zeros((n, n, n), dtype=bool)
    for c in cells:
        g[c] = True
    return g


def brute_force_faces(occ: np.ndarray) -> int:
    pad = np.pad(occ, 1)
    count = 0
    for i, j, k in np.argwhere(occ):
        for d in itertools.product([-1, 0, 1], repeat=3):
            if sum(map(abs, d)) == 1 and not pad[i + 1 + d[0], j + 1 + d[1], k + 1 + d[2]]:
                count += 1
    return count


# ------------------------------------------------------------------------------------------ meshes
@pytest.mark.parametrize("occ, faces", [
    (grid(3, (1, 1, 1)), 6),
    (grid(3, (0, 0, 0), (0, 0, 1)), 10),
    (np.ones((2, 2, 2), bool), 24),
    (grid(4, (0, 0, 0), (3, 3, 3)), 12),
])
def test_exposed_face_counts(occ, faces):
    mesh = voxel_faces(occ)
    assert mesh.n_faces == faces
    assert mesh.triangles.shape == (2 * faces, 3)
    assert mesh.vertices.shape == (4 * faces, 3)


def test_face_count_matches_brute_force_on_random_grid():
    occ = np.random.default_rng(0).random((9, 9, 9)) < 0.4
    assert voxel_faces(occ).n_faces == brute_force_faces(occ)


def test_single_voxel_vertices_normals_and_winding():
    mesh = voxel_faces(grid(5, (2, 3, 4)))
    assert mesh.vertices.min(0).tolist() == [2, 3, 4] and mesh.vertices.max(0).tolist() == [3, 4, 5]
    assert sorted(map(tuple, mesh.normals.tolist())) == sorted(
        [(1, 0, 0), (-1, 0, 0), (0, 1, 0), (0, -1, 0), (0, 0, 1), (0, 0, -1)])
    assert (mesh.voxels == [2, 3, 4]).all()
    quads = mesh.quads()  # (6, 4, 3)
    centre = np.array([2.5, 3.5, 4.5])
    np.testing.assert_allclose(quads.mean(1) - centre, 0.5 * mesh.normals)  # each quad on its outward side
    v = mesh.vertices[mesh.triangles]  # (12, 3, 3)
    cross = np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0])
    assert (np.einsum("ti,ti->t", cross, np.repeat(mesh.normals, 2, axis=0)) > 0).all()  # counter-clockwise outside


def test_threshold_and_empty_grid():
    vol = np.zeros((4, 4, 4))
    vol[1, 1, 1] = 0.31
    vol[2, 2, 2] = 0.29
    assert voxel_faces(vol, threshold=0.3).n_faces == 6
    assert voxel_faces(np.zeros((4, 4, 4))).n_faces == 0


def test_to_world_is_a_rotation_with_the_up_axis_on_z():
    n = 8
    origin = to_world(np.zeros(3), n)
    axes = np.stack([to_world(np.eye(3)[i] * n, n) - origin for i in range(3)])  # images of the grid axes
    assert np.isclose(np.linalg.det(axes), 1.0)  # proper: no mirroring, so windings stay outward
    np.testing.assert_allclose(axes[1], [0, 0, 1])  # data axis 1 (ShapeNet's y) is up
    corners = to_world(np.array([[0, 0, 0], [n, n, n]]), n)
    np.testing.assert_allclose(np.sort(corners[:, 2]), [0, 1])  # standing on z = 0, one unit tall


def test_smooth_mesh_of_a_block_lies_around_it():
    occ = np.zeros((12, 12, 12), bool)
    occ[3:9, 2:10, 4:8] = True
    verts, tris = smooth_mesh(occ)
    assert len(tris) > 20 and tris.max() < len(verts)
    assert verts.min(0).tolist() >= [2, 1, 3] and verts.max(0).tolist() <= [10, 11, 9]


# ------------------------------------------------------------------------------------------ parts
def random_factors(b=2, q=5, n=10, seed=0):
    g = torch.Generator().manual_seed(seed)
    return {k: torch.rand(b, q, n, generator=g) for k in ("z", "y", "x")}


@pytest.mark.parametrize("k", [1, 3, 5])
def test_aggregate_is_clipped_sum_of_the_first_k_parts(k):
    f = random_factors()
    parts = part_volumes(f["z"], f["y"], f["x"])[1]  # sample 1: (q, n, n, n)
    expected = np.minimum(1.0, parts[:k].sum(0).numpy())
    np.testing.assert_allclose(aggregate(f, k, index=1), expected, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(part_values(f, index=1), parts.numpy(), rtol=1e-6)


def test_aggregate_rejects_k_out_of_range():
    with pytest.raises(ValueError, match="1 <= k <= 5"):
        aggregate(random_factors(), 6)


def test_part_labels_partition_the_thresholded_aggregate():
    f = random_factors(q=4)
    for k in (1, 2, 4):
        lab = part_labels(f, k, threshold=0.3)
        assert ((lab >= 0) == (aggregate(f, k) >= 0.3)).all()
        assert lab.max() < k
    boxes = chair_boxes(16)
    lab = part_labels(factors_from_boxes(boxes, 16), None, 0.3)
    for q, ((a0, a1), (b0, b1), (c0, c1)) in enumerate(boxes):
        assert (lab[a0:a1, b0:b1, c0:c1] == q).all()  # disjoint boxes: each voxel keeps its own part
    assert (lab >= 0).sum() == sum((a1 - a0) * (b1 - b0) * (c1 - c0) for (a0, a1), (b0, b1), (c0, c1) in boxes)


# ------------------------------------------------------------------------------------------ scenes
def recorded(vis) -> dict:
    """path -> list of unpacked commands, from an offline scene."""
    out: dict = {}
    for raw in vis.window.commands():
        cmd = umsgpack.unpackb(raw)
        out.setdefault(cmd["path"], []).append(cmd)
    return out


def test_parts_get_their_palette_colours():
    boxes = chair_boxes()
    f = factors_from_boxes(boxes)
    vis = reconstruction_scene(aggregate(f) >= 0.3, factors=f)
    cmds = recorded(vis)
    for q in range(len(boxes)):
        (obj,) = [c for c in cmds[f"/meshcat/prediction/part_{q:02d}"] if c["type"] == "set_object"]
        colour = obj["object"]["materials"][0]["color"]
        assert colour == int(PALETTE[q].lstrip("#"), 16)
    gt = [c for c in cmds["/meshcat/ground_truth"] if c["type"] == "set_object"]
    assert len(gt) == 1


def test_ground_truth_left_of_prediction_and_camera_frames_the_pair():
    g = np.zeros((16, 16, 16), bool)
    g[4:12, 0:10, 5:11] = True
    vis = offline_scene()
    from lego.viz.scene import _side_by_side
    boxes = []
    orig = draw_voxels

    def spy(*a, **k):
        boxes.append(orig(*a, **k))
        return boxes[-1]

    import lego.viz.scene as scene_mod
    scene_mod.draw_voxels, saved = spy, scene_mod.draw_voxels
    try:
        _side_by_side([("a", g, None, "#ff0000"), ("b", g, None, "#00ff00")], vis, 0.5, False, 1)
    finally:
        scene_mod.draw_voxels = saved
    back, right, up = _view_axes(35.0, 25.0)
    (lo_a, hi_a), (lo_b, hi_b) = boxes
    assert ((lo_a + hi_a) / 2) @ right < ((lo_b + hi_b) / 2) @ right  # the first item is on the left
    cmds = recorded(vis)
    shift = np.array(cmds["/meshcat"][0]["matrix"][12:15])
    pos = [c for c in cmds["/Cameras/default/rotated/<object>"] if c["property"] == "position"][0]["value"]
    cam = np.array([pos[0], -pos[2], pos[1]])  # back from meshcat's Y-up frame to Z up
    lo, hi = np.minimum(lo_a, lo_b) + shift, np.maximum(hi_a, hi_b) + shift
    corners = np.array(list(itertools.product(*zip(lo, hi))))
    rel = corners - cam
    depth = rel @ -back
    tan_v = np.tan(np.radians(CAMERA_FOV) / 2)
    vert, horiz = np.abs(rel @ up) / depth / tan_v, np.abs(rel @ right) / depth / (tan_v * 4 / 3)
    assert max(vert.max(), horiz.max()) <= 0.9 + 1e-6  # everything inside the view
    assert max(vert.max(), horiz.max()) > 0.85  # and as large as the margin allows


def test_static_html_is_self_contained_and_atomic(tmp_path):
    f = factors_from_boxes(chair_boxes(16), 16)
    path = save_scene_html(tmp_path / "scene.html", reconstruction_scene(aggregate(f) >= 0.3, factors=f),
                           caption="ground truth | prediction")
    text = path.read_text()
    assert "MeshCat.Viewer" in text and "legoReplay" in text and "ground truth | prediction" in text
    lowered = text.lower()
    for remote in ('<script src="http', "<script src='http", '<link href="http', 'src="//', "url(http", "fetch(\"http"):
        assert remote not in lowered
    assert "<script src=" not in lowered  # everything inline
    assert [p.name for p in tmp_path.iterdir()] == ["scene.html"]  # no temporary file left
    agg = save_aggregation_html(tmp_path / "agg.html", f).read_text()
    assert 'id="lego-slider"' in agg and agg.count("/meshcat/aggregate/") >= 1


def test_voxel_scene_round_trips_through_html_commands():
    vis = voxel_scene(grid(4, (1, 1, 1)), color="#123456")
    text = scene_html(vis)
    assert str(int("123456", 16)) in str([umsgpack.unpackb(c) for c in vis.window.commands()])
    assert text.count("legoReplay(") >= 2


# ------------------------------------------------------------------------------------------ figures
def fake_attention(b=1, heads=2, q=6, t=3, layers=2):
    g = torch.Generator().manual_seed(1)
    soft = lambda *s: torch.softmax(torch.randn(*s, generator=g), -1)  # noqa: E731
    return {"decoder_cross": [soft(b, heads, q, t) for _ in range(layers)],
            "decoder_self": [soft(b, heads, q, q) for _ in range(layers)]}


def test_figures_return_figures_with_expected_axes(tmp_path):
    f = factors_from_boxes(chair_boxes(16), 16)
    images = torch.rand(2, 5, 3, 24, 24) * 2 - 1
    cases = {
        "views": (plot_views(images, ncols=3), 6),
        "voxels": (plot_voxels([aggregate(f), aggregate(f, 2)], threshold=0.3), 2),
        "reconstruction": (plot_reconstruction(aggregate(f) >= 0.3, factors=f), 2),
        "parts": (plot_parts(f, ncols=3), 1 + 6),  # the sum, then the 6 parts
        "parts_with_gt": (plot_parts(f, gt=aggregate(f) >= 0.3, category="chair"), 2 + 6),
        "aggregation": (plot_aggregation(f, ks=[1, 3, 6]), 3),
        "view_attention_last": (plot_view_attention(fake_attention()), 2),  # heat map + colour bar
        "view_attention_all": (plot_view_attention(fake_attention(), layer="all"), 4),
        "query_attention": (plot_query_attention(fake_attention()), 2),
        "patch_attention": (plot_patch_attention(fake_attention(t=2 * 49), images[:, :2], queries=[0, 2, 4]), 3),
    }
    for name, (fig, n_axes) in cases.items():
        assert isinstance(fig, Figure), name
        assert len(fig.axes) == n_axes, name
        fig.canvas.draw()
        pixels = np.asarray(fig.canvas.buffer_rgba())[..., :3]
        assert (pixels < 200).any(axis=-1).mean() > 0.01, f"{name}: the figure is (almost) blank"
    out = save_figure(cases["reconstruction"][0], tmp_path / "rec.png")
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_faint_parts_are_drawn_relative_to_their_own_maximum():
    """Trained models make parts that never reach tau alone (only their sum does): the figure must still
    show each of them, and say by which rule."""
    f = {k: v * 0.6 for k, v in factors_from_boxes(chair_boxes(16), 16).items()}  # each part peaks at 0.216
    summary = part_summary(f, threshold=0.3)
    assert summary["n_faint"] == 6 and summary["sum_voxels"] == 0
    np.testing.assert_allclose(summary["max"], 0.216, rtol=1e-5)
    fig = plot_parts(f, threshold=0.3, gt=aggregate(factors_from_boxes(chair_boxes(16), 16)), category="chair")
    assert "chair" in fig._suptitle.get_text() and "of its own maximum" in fig._suptitle.get_text()
    part_axes = fig.axes[2:]
    assert all(len(ax.collections) == 1 for ax in part_axes), "every faint part is drawn"
    assert all("0 vox" in ax.get_title() and "max 0.22" in ax.get_title() for ax in part_axes)
    absolute = plot_parts(f, threshold=0.3, relative=None)
    assert all(len(ax.collections) == 0 for ax in absolute.axes[1:]), "at tau the faint parts are empty"
    assert "like the sum" in absolute._suptitle.get_text()
    with pytest.raises(ValueError, match="relative"):
        plot_parts(f, relative=1.5)


def test_voxel_figures_share_the_fixed_grid_frame_with_named_axes():
    """A 1-voxel object and a full grid are drawn in the same n^3 frame (a small object looks small), with each
    display axis named after its array axis: the paper's factor name and the world direction (GRID_AXES)."""
    n = 8
    small, full = np.zeros((n, n, n), bool), np.ones((n, n, n), bool)
    small[3, 0, 5] = True
    fig = plot_voxels([small, full])
    limits = [(ax.get_xlim(), ax.get_ylim(), ax.get_zlim()) for ax in fig.axes]
    assert limits[0] == limits[1]
    np.testing.assert_allclose(np.array(limits[0]), [[-0.5, 0.5], [-0.5, 0.5], [0.0, 1.0]])
    ax = fig.axes[0]
    assert (ax.get_xlabel(), ax.get_zlabel(), ax.get_ylabel()) == GRID_AXES  # display x, z (up), y: array axes 0, 1, 2
    assert "paper z" in GRID_AXES[0] and "world x" in GRID_AXES[0] and "up" in GRID_AXES[1]
    # display y runs against array axis 2 (a rotation, no mirror): its index 0 sits at +0.5, index n at -0.5
    assert [t.get_text() for t in ax.get_yticklabels()] == ["0", str(n // 2), str(n)]
    np.testing.assert_allclose(ax.get_yticks(), [0.5, 0.0, -0.5])
    np.testing.assert_allclose(ax.get_zticks(), [0.0, 0.5, 1.0])


def test_faint_parts_are_translucent_and_named_faint():
    """A part that never reaches tau alone is drawn see-through, so it does not pass for a solid block."""
    f = factors_from_boxes(chair_boxes(16), 16)
    f = {k: torch.cat([v[:, :1], v[:, 1:] * 0.6], dim=1) for k, v in f.items()}  # part 1 solid, parts 2-6 peak at 0.216
    fig = plot_parts(f, threshold=0.3)
    part_axes = fig.axes[1:]
    alphas = [ax.collections[0].get_facecolor()[:, 3].max() for ax in part_axes]
    assert alphas[0] == 1.0 and all(a < 0.5 for a in alphas[1:])
    assert "faint" not in part_axes[0].get_title() and all("faint" in ax.get_title() for ax in part_axes[1:])


def test_aggregation_strip_wraps_into_balanced_rows():
    f = factors_from_boxes(chair_boxes(16), 16)
    ks = [1, 2, 3, 4, 5, 6] * 2 + [1, 2, 3, 4]  # 16 panels
    fig = plot_aggregation(f, ks=ks)
    rows = {round(ax.get_position().y0, 3) for ax in fig.axes}
    cols = {round(ax.get_position().x0, 3) for ax in fig.axes}
    assert len(fig.axes) == 16 and len(rows) == 2 and len(cols) == 8
    assert len({round(ax.get_position().y0, 3) for ax in plot_aggregation(f, ks=range(1, 7)).axes}) == 1


def test_gallery_shows_several_objects_ground_truth_over_prediction():
    f = factors_from_boxes(chair_boxes(16), 16)
    batch = {k: v.expand(3, -1, -1) for k, v in f.items()}  # three samples
    gts = torch.from_numpy(np.stack([aggregate(f) >= 0.3] * 3))
    fig = plot_gallery(gts, factors=batch, categories=["chair", "table", "lamp"], indices=[0, 2])
    titles = [ax.get_title() for ax in fig.axes]  # per object: its ground truth, then its prediction
    assert titles == ["chair: ground truth", "prediction at \u03c4 = 0.3", "lamp: ground truth", "prediction at \u03c4 = 0.3"]
    above, below = fig.axes[0].get_position(), fig.axes[1].get_position()
    assert above.y0 > below.y0 and abs(above.x0 - below.x0) < 1e-6  # ground truth above its prediction
    assert len(plot_gallery(gts, preds=gts.float()).axes) == 6
    with pytest.raises(ValueError, match="exactly one"):
        plot_gallery(gts)


def test_training_curves_raw_faint_and_smoothed():
    import pandas as pd

    rng = np.random.default_rng(0)
    steps = np.arange(0, 200, 2)
    log = pd.DataFrame({"step": steps, "train_loss": 1 / (1 + steps / 20) + 0.1 * rng.random(len(steps)),
                        "val_loss": np.where(steps % 50 == 0, 1 / (1 + steps / 20), np.nan)})
    fig = plot_training(log, metrics=("loss", "iou"))  # no iou columns: that panel is left out
    (ax,) = fig.axes
    raw, smooth, val = ax.lines
    assert raw.get_alpha() < 0.5 and smooth.get_alpha() in (None, 1.0)
    assert np.abs(np.diff(smooth.get_ydata())).sum() < np.abs(np.diff(raw.get_ydata())).sum() / 2
    assert len(val.get_xdata()) == 4
    with pytest.raises(ValueError, match="no train_/val_ columns"):
        plot_training(log, metrics=("fscore",))


def test_view_attention_sums_patches_per_view():
    att = fake_attention(t=2 * 4)
    fig = plot_view_attention(att, n_views=2)
    m = fig.axes[0].images[0].get_array()
    assert m.shape == (6, 2)
    np.testing.assert_allclose(np.asarray(m).sum(1), 1.0, rtol=1e-5)  # each query's attention still sums to 1


def test_patch_attention_rejects_non_square_grid():
    with pytest.raises(ValueError, match="square"):
        plot_patch_attention(fake_attention(t=6), torch.zeros(1, 1, 3, 8, 8))


def test_denormalize_inverts_mean_half_std_half():
    x = torch.tensor([-1.0, 0.0, 1.0]).view(3, 1, 1).expand(3, 2, 2)
    np.testing.assert_allclose(denormalize(x)[0, 0], [0.0, 0.5, 1.0])


def test_voxel_figure_draws_only_the_faces_the_camera_sees():
    """A solid 4^3 block: of its 6 x 16 exposed faces, the 3 x 16 turned towards the camera are drawn, and no
    inner face (the speed of the 32^3 render follows from this; it is timed in benchmarks/viz_examples.py)."""
    g = np.zeros((8, 8, 8), bool)
    g[2:6, 2:6, 2:6] = True
    fig = plot_voxels(g)
    fig.canvas.draw()  # a 3D collection's 2D paths exist once it is projected
    (collection,) = fig.axes[0].collections
    assert len(collection.get_paths()) == 3 * 16


def test_model_outputs_feed_the_figures():
    from lego.base.presets import resolve
    from lego.model import build_model

    cfg = resolve("tiny-s", {})
    torch.manual_seed(0)
    model = build_model(cfg).eval()
    images = torch.rand(1, 1, 3, cfg.image_size, cfg.image_size) * 2 - 1
    with torch.no_grad():
        out = model(images, return_attention=True)
    assert len(plot_patch_attention(out["attention"], images, queries=[0, 1]).axes) == 2
    assert len(plot_query_attention(out["attention"], layer="all").axes) == 2 * cfg.n_dec_layers
    assert len(plot_aggregation(out["factors"], cfg.threshold, ks=[1, cfg.n_queries]).axes) == 2


# ------------------------------------------------------------------------------------------ server
CHILD = textwrap.dedent("""
    import os, sys
    import numpy as np
    from lego.viz import get_visualizer, server_process, reconstruction_scene
    vis = get_visualizer()
    assert get_visualizer() is vis  # one per interpreter, reused
    g = np.zeros((8, 8, 8), bool); g[2:6, 0:5, 2:6] = True
    reconstruction_scene(g, pred=g, vis=vis)  # the scene code drives a live server too
    assert "MeshCat.Viewer" in vis.static_html()
    ports = [int(vis.window.zmq_url.rsplit(":", 1)[1]), int(vis.url().split(":")[2].split("/")[0])]
    print("SERVER", server_process().pid, *ports, flush=True)
    sys.stdin.readline()
""")


def listening(port: int) -> set[str]:
    """Local addresses (hex, as in /proc/net/tcp*) listening on port."""
    found = set()
    for name in ("/proc/net/tcp", "/proc/net/tcp6"):
        if not os.path.exists(name):
            continue
        with open(name) as fh:
            next(fh)
            for line in fh:
                local, state = line.split()[1], line.split()[3]
                addr, p = local.split(":")
                if state == "0A" and int(p, 16) == port:
                    found.add(addr)
    return found


def alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as fh:
            return fh.read().split(") ")[1][0] != "Z"
    except FileNotFoundError:
        return False


def start_child():
    proc = subprocess.Popen([sys.executable, "-c", CHILD], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    line = ""
    while not line.startswith("SERVER"):  # meshcat prints its URL first
        line = proc.stdout.readline()
        assert line, proc.stderr.read()
    server_pid, *ports = map(int, line.split()[1:])
    return proc, server_pid, ports


def wait_gone(pid: int, ports: list[int], seconds: float = 8.0) -> None:
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline and (alive(pid) or any(listening(p) for p in ports)):
        time.sleep(0.1)
    assert not alive(pid), f"meshcat server {pid} left behind"
    assert not any(listening(p) for p in ports), f"ports {ports} still listening"


@pytest.mark.skipif(not os.path.exists("/proc/net/tcp"), reason="needs Linux /proc to inspect sockets")
def test_server_binds_loopback_only_and_exits_with_the_interpreter():
    proc, server_pid, ports = start_child()
    try:
        assert alive(server_pid)
        for port in ports:
            assert listening(port) == {"0100007F"}, f"port {port}: {listening(port)} (expected 127.0.0.1 only)"
    finally:
        proc.stdin.close()  # the child returns, atexit stops its server
        proc.wait(timeout=20)
    assert proc.returncode == 0, proc.stderr.read()
    wait_gone(server_pid, ports)


@pytest.mark.skipif(not os.path.exists("/proc/net/tcp"), reason="needs Linux /proc to inspect sockets")
def test_server_exits_when_its_kernel_is_killed():
    proc, server_pid, ports = start_child()
    proc.send_signal(signal.SIGKILL)  # no atexit: the server must notice on its own
    proc.wait(timeout=10)
    wait_gone(server_pid, ports)
