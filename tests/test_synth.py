"""The synthetic dataset (lego.data.synth, lego.data.render) and `data silhouette-check`."""

import dataclasses
import json
import time

import numpy as np
import pytest
from PIL import Image

from lego.base.errors import UsageError
from lego.commands.cli import main
from lego.data import camera, render, silhouette, synth, taxonomy
from lego.data.binvox import read_binvox_with_header

N = 1  # objects per category in the generated fixture dataset (13 objects)


def files(root):
    return {p.relative_to(root).as_posix(): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    return synth.generate(tmp_path_factory.mktemp("synth") / "ds", N, seed=0, workers=2, progress=False)


def test_same_seed_gives_identical_bytes_whatever_the_workers(dataset, tmp_path):
    again = synth.generate(tmp_path / "again", N, seed=0, workers=1, progress=False)
    assert files(dataset) == files(again)


def test_different_seed_gives_different_objects():
    a = synth.make_object("03001627", 0, seed=0)
    b = synth.make_object("03001627", 0, seed=1)
    assert a.model_id != b.model_id
    assert not np.array_equal(a.grid, b.grid)
    assert render.encode_png(render.render(a.parts, a.views[:1])[0]) != render.encode_png(
        render.render(b.parts, b.views[:1])[0])


def test_layout_and_file_formats(dataset):
    entries = json.loads((dataset / taxonomy.TAXONOMY_FILE).read_text())
    assert [e["taxonomy_id"] for e in entries] == list(taxonomy.CATEGORIES)
    for e in entries:
        assert list(e) == ["taxonomy_id", "taxonomy_name", "baseline", "train", "val", "test"]
        assert list(e["baseline"]) == [f"{i}-view" for i in range(1, 6)]
        (mid,) = e["train"] + e["val"] + e["test"]
        ids = {"taxonomy_id": e["taxonomy_id"], "model_id": mid}
        for i in range(24):
            with Image.open(dataset / taxonomy.RENDERING_TEMPLATE.format(view=i, **ids)) as im:
                assert im.format == "PNG" and im.mode == "RGBA" and im.size == (137, 137)
                a = np.asarray(im)
                assert a[0, 0].tolist() == [0, 0, 0, 0]  # transparent background
                assert 0.01 < (a[..., 3] > 0).mean() < 0.9
        lines = (dataset / taxonomy.METADATA_TEMPLATE.format(**ids)).read_text().splitlines()
        assert len(lines) == 24 and all(len(line.split()) == 5 for line in lines)
        names = (dataset / taxonomy.RENDERINGS_LIST_TEMPLATE.format(**ids)).read_text()
        assert names == "".join(f"{i:02d}.png\n" for i in range(24))
        grid, header = read_binvox_with_header(dataset / taxonomy.VOXEL_TEMPLATE.format(**ids), 32)
        assert grid.any()
        # ShapeNetVox32 header: translate = -extent/2, scale = largest extent, diagonal 1
        extent = -2 * np.array(header.translate)
        assert header.scale == pytest.approx(extent.max(), abs=1e-5)
        assert np.linalg.norm(extent) == pytest.approx(1.0, abs=1e-4)


def test_cameras_in_metadata_lie_in_the_r2n2_ranges(dataset):
    for meta in dataset.glob("ShapeNetRendering/*/*/rendering/rendering_metadata.txt"):
        for v in camera.read_metadata(meta):
            assert 0 <= v.azimuth < 360 and 25 <= v.elevation <= 30
            assert 0.65 <= v.distance_ratio <= 0.95 and v.in_plane == 0 and v.fov == 25


@pytest.mark.parametrize("n", [1, 3, 10, 80])
def test_splits_are_disjoint_covering_and_about_70_10_20(n):
    s = synth.splits(n, 0, "03001627")
    together = s["train"] + s["val"] + s["test"]
    assert sorted(together) == list(range(n))
    if n >= 3:
        assert all(s[k] for k in s)
    if n >= 10:
        assert abs(len(s["train"]) / n - 0.7) <= 0.1 and abs(len(s["test"]) / n - 0.2) <= 0.1
    assert synth.splits(n, 0, "03001627") == s


def test_synthetic_renderings_match_their_voxels(dataset):
    objects = silhouette.find_objects(dataset)
    ious = [iou for tid, mid in objects for iou in silhouette.check_object(dataset, tid, mid)]
    assert len(ious) == 13 * 24
    assert np.mean(ious) >= 0.85


def test_a_wrong_camera_convention_scores_clearly_worse():
    obj = synth.make_object("03001627", 3, seed=0)
    views = obj.views[:8]
    alphas = [img[..., 3] > 0 for img in render.render(obj.parts, views)]
    good = np.mean(silhouette.view_ious(obj.grid, obj.scale, views, alphas))
    shifted = [dataclasses.replace(v, azimuth=(v.azimuth + 90) % 360) for v in views]
    bad = np.mean(silhouette.view_ious(obj.grid, obj.scale, shifted, alphas))
    assert good >= 0.85 and bad < good - 0.2


def test_every_category_generates_varied_non_empty_grids():
    for tid in taxonomy.CATEGORIES:
        a, b = synth.make_object(tid, 0, 0), synth.make_object(tid, 1, 0)
        assert a.grid.sum() > 30 and b.grid.sum() > 30, taxonomy.CATEGORIES[tid]
        assert not np.array_equal(a.grid, b.grid), taxonomy.CATEGORIES[tid]
        # normalised like ShapeNetVox32: the grid is filled along the largest extent
        long_axis = int(np.argmax(-np.array(a.translate)))
        occupied = np.nonzero(a.grid.any(axis=tuple(i for i in range(3) if i != long_axis)))[0]
        assert occupied.min() <= 1 and occupied.max() >= 30


def test_chairs_stand_like_shapenet_chairs():
    # y (axis 1) up, front towards +x: the backrest (above the seat) is at the back, low x
    for i in range(4):
        g = synth.make_object("03001627", i, 0).grid
        ys = np.nonzero(g.any(axis=(0, 2)))[0]
        top = g[:, ys.max() - 3:ys.max() + 1, :]
        assert ys.min() == 0 or ys.max() == 31
        assert np.nonzero(top.any(axis=(1, 2)))[0].mean() < np.nonzero(g.any(axis=(1, 2)))[0].mean()


def test_generate_refuses_a_foreign_folder_and_skips_a_finished_one(dataset, tmp_path):
    (tmp_path / "stuff.txt").write_text("x")
    with pytest.raises(UsageError, match="not empty and not a finished"):
        synth.generate(tmp_path, 1, progress=False)
    before = files(dataset)
    assert synth.generate(dataset, N, seed=0, progress=False) == dataset  # same request: nothing to do
    assert files(dataset) == before


def test_an_interrupted_generation_leaves_no_dataset_and_the_next_run_finishes(dataset, tmp_path, monkeypatch):
    out = tmp_path / "ds"
    calls = []

    def dies_on_the_third_object(job):
        calls.append(job)
        if len(calls) == 3:
            raise KeyboardInterrupt
        real_job(job)

    real_job = synth._job
    monkeypatch.setattr(synth, "_job", dies_on_the_third_object)
    with pytest.raises(KeyboardInterrupt):
        synth.generate(out, N, seed=0, workers=1, progress=False)
    assert not out.exists() and synth.partial_dir(out).is_dir()  # nothing half-made under the real name
    monkeypatch.setattr(synth, "_job", real_job)
    assert synth.generate(out, N, seed=0, workers=1, progress=False) == out  # no "not empty" refusal
    assert not synth.partial_dir(out).exists()
    assert files(out) == files(dataset)
    empty = tmp_path / "empty"
    empty.mkdir()
    assert files(synth.generate(empty, N, seed=0, workers=1, progress=False)) == files(dataset)


def test_silhouette_check_command(dataset, tmp_path, capsys):
    assert main(["data", "silhouette-check", str(dataset)]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    assert len(lines) == 14 and lines[-1].startswith("mean IoU ")
    assert float(lines[-1].split()[2]) >= 0.85
    # not a dataset, and a missing metadata file: one-line errors, exit 1
    assert main(["data", "silhouette-check", str(tmp_path)]) == 1
    assert "not a dataset" in capsys.readouterr().err
    broken = tmp_path / "broken"
    (broken / "ShapeNetRendering/03001627/m/rendering").mkdir(parents=True)
    (broken / "ShapeNetVox32/03001627/m").mkdir(parents=True)
    (broken / "ShapeNetVox32/03001627/m/model.binvox").write_bytes(
        next(dataset.glob("ShapeNetVox32/*/*/model.binvox")).read_bytes())
    assert main(["data", "silhouette-check", str(broken)]) == 1
    err = capsys.readouterr().err.strip()
    assert "rendering_metadata.txt" in err and "\n" not in err


def test_synth_command_rejects_an_unknown_preset(tmp_path, capsys):
    assert main(["data", "synth", "--out", str(tmp_path / "d"), "--preset", "huge"]) == 2
    assert "tiny" in capsys.readouterr().err



def _make_tiny(root: str) -> None:
    synth.generate(root, synth.PRESETS["tiny"], seed=0, progress=False)


def test_concurrent_requests_for_a_dataset_wait_for_the_first(tmp_path):
    # two tutorials executed at once (or `lego data synth` beside one) both ask for data/synthetic-tiny: without
    # the lock both generated into the same .partial folder and one of them read a half-made dataset.
    # Once, run_sweep left its SIGTERM handler (raise KeyboardInterrupt) in this test process: the two
    # requests' pool workers inherited it, the pools' terminate() interrupted them instead of ending them,
    # and everything hung, CI with it. Their children are killed on timeout, so a hang fails here.
    import multiprocessing

    root = tmp_path / "synthetic-tiny"
    procs = [multiprocessing.get_context("fork").Process(target=_make_tiny, args=(str(root),)) for _ in range(2)]
    for p in procs:
        p.start()
    deadline = time.monotonic() + 240
    for p in procs:
        p.join(timeout=max(0.0, deadline - time.monotonic()))
    hung = [p.pid for p in procs if p.exitcode is None]
    for p in procs:
        if p.exitcode is None:  # never leave them behind: a hung child kept the CI job waiting at exit
            p.kill()
            p.join()
    assert not hung, f"processes {hung} still generating after 240 s (deadlock)"
    assert [p.exitcode for p in procs] == [0, 0]
    reference = synth.generate(tmp_path / "reference", synth.PRESETS["tiny"], seed=0, progress=False)
    assert files(root) == files(reference)  # complete, and byte for byte what one request makes
    assert not (tmp_path / "synthetic-tiny.partial").exists()


def test_an_excerpt_holds_the_full_datasets_bytes_of_its_objects(tmp_path):
    """generate_excerpt: the chosen test objects (renderings, metadata, voxels) and the training voxels are the
    files of the full dataset, byte for byte; its ShapeNet.json lists what is there; its stamp names the excerpt."""
    full = synth.generate(tmp_path / "full", 3, seed=0, workers=2, progress=False)
    part = synth.generate_excerpt(tmp_path / "part", 3, seed=0, split="test", per_category=1, workers=2,
                                  progress=False)
    have, want = files(part), files(full)
    objects = {k: v for k, v in have.items() if k not in (taxonomy.TAXONOMY_FILE, taxonomy.STAMP_FILE)}
    assert objects and all(want[k] == v for k, v in objects.items())
    entries = json.loads((part / taxonomy.TAXONOMY_FILE).read_text())
    full_entries = {e["taxonomy_id"]: e for e in json.loads((full / taxonomy.TAXONOMY_FILE).read_text())}
    for e in entries:
        tid, whole = e["taxonomy_id"], full_entries[e["taxonomy_id"]]
        assert e["test"] == whole["test"][:1] and e["train"] == whole["train"] and e["val"] == []
        for mid in e["test"]:  # every view of a chosen object
            assert f"ShapeNetRendering/{tid}/{mid}/rendering/23.png" in objects
        for mid in e["train"]:  # voxels only
            assert f"ShapeNetVox32/{tid}/{mid}/model.binvox" in objects
            assert not any(k.startswith(f"ShapeNetRendering/{tid}/{mid}/") for k in objects)
    stamp = json.loads((part / taxonomy.STAMP_FILE).read_text())
    assert stamp["excerpt"] == {"split": "test", "per_category": 1, "voxels_only": ["train"]}
    assert not synth.is_current(part, 3, 0)  # never taken for the full dataset
    assert synth.generate_excerpt(part, 3, seed=0, per_category=1, progress=False) == part  # found, not remade
    with pytest.raises(UsageError, match="not this excerpt"):
        synth.generate_excerpt(part, 3, seed=0, per_category=2, progress=False)
    with pytest.raises(UsageError, match="split 'tst'"):
        synth.generate_excerpt(tmp_path / "x", 3, split="tst")


def test_synth_command_rejects_a_bad_excerpt(tmp_path, capsys):
    for bad in ("test", "test:0", "test:x"):
        assert main(["data", "synth", "--out", str(tmp_path / "e"), "--preset", "tiny", "--excerpt", bad]) == 2
        err = capsys.readouterr().err
        assert f"--excerpt {bad!r}: expected SPLIT:K" in err and "Traceback" not in err
    assert main(["data", "synth", "--out", str(tmp_path / "e"), "--preset", "tiny", "--excerpt", "tset:1"]) == 2
    assert "split 'tset': expected one of train, val, test" in capsys.readouterr().err
