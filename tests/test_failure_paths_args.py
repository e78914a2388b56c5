"""Arguments and outputs (issue 25, items 2 and 7): an output that would replace an input of the same command is
refused; eval's and predict's numbers are range-checked; eval names the object whose renderings are missing;
a model listed twice (or in train and test) is refused by train and eval; undefined results are null in the
JSON, with a warning line.
"""

from __future__ import annotations

import json
import math
import shutil
from pathlib import Path

import numpy as np
import pytest
from cli_helpers import assert_one_line, run
from PIL import Image

CPU = ["--set", "accelerator=cpu", "--no-progress"]


def _copy(data: Path, tmp_path: Path, name: str) -> Path:
    root = tmp_path / name
    shutil.copytree(data, root)
    return root


# ---------------------------------------------------------------------------- item 2: outputs are not inputs
@pytest.mark.parametrize("extra", [[], ["--baseline"]])
def test_eval_out_that_is_the_split_file_is_refused(capsys, data, tmp_path, ckpt, extra):
    root = _copy(data, tmp_path, "d")
    taxonomy = root / "ShapeNet.json"
    before = taxonomy.read_bytes()
    argv = ["eval", *(["--ckpt", ckpt] if not extra else extra), "--data", root, "--views", "1", "--no-fscore",
            "--device", "cpu"]
    code, err, _ = run(capsys, *argv, "--out", taxonomy)
    assert code == 2
    assert_one_line(err, f"{taxonomy} is {taxonomy}", "an input of this command")
    assert taxonomy.read_bytes() == before
    # a link to it is the same file; a results file inside the dataset's folders would land among its inputs
    (tmp_path / "link.json").symlink_to(taxonomy)
    for out, words in ((tmp_path / "link.json", "is"), (root / "ShapeNetVox32" / "r.json", "lies inside")):
        code, err, _ = run(capsys, *argv, "--out", out)
        assert code == 2
        assert_one_line(err, f"{out} {words}", "an input of this command")
    assert taxonomy.read_bytes() == before
    code, err, _ = run(capsys, *argv, "--out", root / "results.json")  # beside the inputs is fine
    assert code == 0, err


def test_eval_out_that_is_the_checkpoint_is_refused(capsys, data, tmp_path, ckpt):
    model = tmp_path / "model.md"  # a checkpoint under a name one of the outputs (FILE.md) takes
    shutil.copy(ckpt, model)
    before = model.read_bytes()
    code, err, _ = run(capsys, "eval", "--ckpt", model, "--data", data, "--views", "1", "--no-fscore", "--device", "cpu",
                       "--out", tmp_path / "model.json")
    assert code == 2
    assert_one_line(err, str(model), "an input of this command")
    assert model.read_bytes() == before


def test_import_official_checks_out_before_converting(capsys, tmp_path):
    junk = tmp_path / "legoformer_m.ckpt"
    junk.write_bytes(b"not a checkpoint")  # the conversion would fail on it: --out must be refused first
    (tmp_path / "folder").mkdir()
    code, err, _ = run(capsys, "import-official", junk, "--variant", "m", "--out", tmp_path / "folder")
    assert code == 2
    assert_one_line(err, f"--out {tmp_path / 'folder'}", "is a folder")
    code, err, _ = run(capsys, "import-official", junk, "--variant", "m", "--out", junk)
    assert code == 2
    assert_one_line(err, "an input of this command")
    assert junk.read_bytes() == b"not a checkpoint"


# ---------------------------------------------------------------------------- item 7: numbers in range
@pytest.mark.parametrize("argv, words", [
    (["--batch-size", "-5"], "--batch-size -5"), (["--batch-size", "0"], "--batch-size 0"),
    (["--max-objects", "0"], "--max-objects 0"),
    (["--baseline", "--threshold", "1.5"], "--threshold 1.5"), (["--baseline", "--threshold", "0"], "--threshold 0"),
    (["--baseline", "--batch-size", "0"], "--batch-size 0"),
])
def test_eval_numbers_out_of_range(capsys, data, tmp_path, ckpt, argv, words):
    ckpt_args = [] if "--baseline" in argv else ["--ckpt", ckpt]
    code, err, _ = run(capsys, "eval", *ckpt_args, *argv, "--data", data, "--views", "1", "--no-fscore",
                       "--device", "cpu", "--out", tmp_path / "r.json")
    assert code == 2
    assert_one_line(err, words, "expected")
    assert not (tmp_path / "r.json").exists()


@pytest.mark.parametrize("tolerance", ["-5", "256"])
def test_predict_tolerance_out_of_range(capsys, tmp_path, ckpt, tolerance):
    image = tmp_path / "view.png"
    Image.fromarray(np.full((40, 40, 3), 100, np.uint8)).save(image)
    code, err, _ = run(capsys, "predict", "--ckpt", ckpt, image, "--background", "255,255,255", "--tolerance", tolerance,
                       "--out", tmp_path / "p")
    assert code == 2
    assert_one_line(err, f"--tolerance {tolerance}", "0..255")
    assert not (tmp_path / "p").exists()


# ---------------------------------------------------------------------------- item 7: views, duplicates
def test_eval_names_the_object_whose_renderings_are_missing(capsys, data, tmp_path, ckpt):
    root = _copy(data, tmp_path, "d")
    entry = json.loads((root / "ShapeNet.json").read_text())[0]
    tid, mid = entry["taxonomy_id"], entry["test"][0]
    shutil.rmtree(root / "ShapeNetRendering" / tid / mid / "rendering")  # the first test object's renderings
    base = ["eval", "--ckpt", ckpt, "--data", root, "--no-fscore", "--device", "cpu", "--out", tmp_path / "r.json"]
    code, err, _ = run(capsys, *base, "--views", "2")
    assert code == 1
    assert_one_line(err, f"object {tid}/{mid}", "00.png: missing", "first 2 renderings")
    code, err, _ = run(capsys, *base, "--views", "30")
    assert code == 2
    assert_one_line(err, "--views 30", "more than the 24 views per object")


@pytest.mark.parametrize("how", ["twice-in-train", "train-and-test"])
def test_models_listed_twice_are_refused_by_train_and_eval(capsys, data, tmp_path, ckpt, how):
    root = _copy(data, tmp_path, "d")
    taxonomy = json.loads((root / "ShapeNet.json").read_text())
    mid = taxonomy[0]["train"][0]
    (taxonomy[0]["train"] if how == "twice-in-train" else taxonomy[0]["test"]).append(mid)
    (root / "ShapeNet.json").write_text(json.dumps(taxonomy))
    words = "twice in train" if how == "twice-in-train" else "in both train and test"
    for argv in (["train", "--preset", "tiny", *CPU, "--data", root, "--out", tmp_path / "run"],
                 ["eval", "--ckpt", ckpt, "--data", root, "--views", "1", "--no-fscore", "--device", "cpu",
                  "--out", tmp_path / "r.json"],
                 ["eval", "--baseline", "--data", root, "--no-fscore", "--out", tmp_path / "b.json"]):
        code, err, _ = run(capsys, *argv)
        assert code == 1, (argv[:2], err)
        assert_one_line(err, str(root / "ShapeNet.json"), f"model {mid}", words)
    assert not (tmp_path / "run").exists() and not (tmp_path / "r.json").exists()


# ---------------------------------------------------------------------------- item 7: undefined results
def test_undefined_results_are_null_with_a_warning(capsys, monkeypatch, data, tmp_path, ckpt):
    import lego.engine.evaluate

    real = lego.engine.evaluate.evaluate

    def with_nan(*args, **kwargs):
        results = real(*args, **kwargs)
        results["overall"]["1"]["block_coverage"] = float("nan")
        return results

    monkeypatch.setattr(lego.engine.evaluate, "evaluate", with_nan)
    out = tmp_path / "r.json"
    code, err, stdout = run(capsys, "eval", "--ckpt", ckpt, "--data", data, "--views", "1", "--no-fscore",
                            "--device", "cpu", "--out", out)
    assert code == 0
    err = [line for line in err if not line.startswith("eval: ")]  # progress lines (stderr is no terminal here)
    assert_one_line(err, "warning", "undefined", "written as null", "overall/1/block_coverage")
    text = out.read_text()
    assert "NaN" not in text
    results = json.loads(text)  # strict JSON
    assert results["overall"]["1"]["block_coverage"] is None
    assert json.loads(stdout)["overall"]["1"]["block_coverage"] is None
    assert not math.isnan(results["overall"]["1"]["iou"])
