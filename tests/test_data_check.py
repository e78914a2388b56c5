"""`python -m lego data check ROOT`: one test per kind of breakage, on broken copies of a fixture."""

import json
import shutil

import numpy as np
import pytest
from data_fixtures import make_r2n2_dataset
from PIL import Image

from lego.commands.cli import main
from lego.data.binvox import encode_binvox

TID = "03001627"


@pytest.fixture(scope="module")
def clean(tmp_path_factory):
    return make_r2n2_dataset(tmp_path_factory.mktemp("clean"), categories=[TID], n_train=1, n_val=0, n_test=1)


@pytest.fixture
def root(clean, tmp_path):
    dst = tmp_path / "copy"
    shutil.copytree(clean, dst)
    return dst


def model(root, split="train"):
    return json.loads((root / "ShapeNet.json").read_text())[0][split][0]


def rdir(root, split="train"):
    return root / "ShapeNetRendering" / TID / model(root, split) / "rendering"


def vox(root, split="train"):
    return root / "ShapeNetVox32" / TID / model(root, split) / "model.binvox"


def check(root, capsys):
    rc = main(["data", "check", str(root)])
    out = capsys.readouterr()
    return rc, out.out, out.err


def assert_reported(root, capsys, path, words):
    rc, out, _ = check(root, capsys)
    assert rc == 1
    lines = [line for line in out.splitlines() if line.startswith(str(path))]
    assert lines, out
    assert words in lines[0]
    assert "problem" in out.splitlines()[-1]


def test_clean_dataset_exits_0(clean, capsys):
    rc, out, _ = check(clean, capsys)
    assert rc == 0 and "OK" in out and "2 object" in out


def _truncated_png(p):
    Image.fromarray(np.random.default_rng(0).integers(0, 256, (137, 137, 4), dtype=np.uint8)).save(p)
    p.write_bytes(p.read_bytes()[:2000])


@pytest.mark.parametrize("name, spoil, words", [
    ("05.png", lambda p: p.unlink(), "missing"),
    ("06.png", lambda p: p.write_bytes(b"not a png at all"), "unreadable"),
    ("07.png", _truncated_png, "unreadable"),
    ("08.png", lambda p: Image.new("RGBA", (128, 137)).save(p), "128x137, expected 137x137"),
    ("09.png", lambda p: Image.new("RGB", (137, 137)).save(p), "mode RGB, expected RGBA"),
], ids=["missing", "not-a-png", "truncated", "wrong-size", "wrong-mode"])
def test_bad_rendering_is_reported(root, capsys, name, spoil, words):
    p = rdir(root) / name
    spoil(p)
    assert_reported(root, capsys, p, words)


def test_truncated_binvox(root, capsys):
    p = vox(root)
    p.write_bytes(p.read_bytes()[:-10])
    assert_reported(root, capsys, p, "truncated")


def test_binvox_not_32(root, capsys):
    p = vox(root)
    p.write_bytes(encode_binvox(np.ones((16, 16, 16), bool), (0, 0, 0), 1.0))
    assert_reported(root, capsys, p, "expected 32^3")


def test_metadata_wrong_line_count(root, capsys):
    p = rdir(root) / "rendering_metadata.txt"
    p.write_text("".join(p.read_text().splitlines(keepends=True)[:23]))
    assert_reported(root, capsys, p, "23 lines, expected 24")


def test_metadata_bad_line(root, capsys):
    p = rdir(root) / "rendering_metadata.txt"
    lines = p.read_text().splitlines()
    lines[3] = "12.0 oops 0 0.8 25"
    p.write_text("\n".join(lines) + "\n")
    assert_reported(root, capsys, p, "line 4")


def test_renderings_list_wrong_line_count(root, capsys):
    p = rdir(root) / "renderings.txt"
    p.write_text("00.png\n")
    assert_reported(root, capsys, p, "1 lines, expected 24")


def test_taxonomy_entry_without_files(root, capsys):
    shutil.rmtree(rdir(root).parent)
    shutil.rmtree(vox(root).parent)
    rc, out, _ = check(root, capsys)
    assert rc == 1
    assert f"{rdir(root).parent}: rendering folder missing" in out
    assert f"{vox(root).parent}: voxel folder missing" in out


def test_broken_taxonomy_still_checks_files(root, capsys):
    first = rdir(root) / "00.png"
    (root / "ShapeNet.json").write_text("[{")
    first.unlink()
    rc, out, _ = check(root, capsys)
    assert rc == 1 and "ShapeNet.json: unreadable taxonomy JSON" in out and f"{first}: rendering missing" in out


def test_every_problem_reported_at_once(root, capsys):
    a, b = rdir(root) / "01.png", rdir(root, "test") / "02.png"
    a.unlink()
    Image.new("L", (137, 137)).save(b)
    v = vox(root, "test")
    v.write_bytes(v.read_bytes()[:40])
    rc, out, _ = check(root, capsys)
    assert rc == 1
    for path in (a, b, v):
        assert str(path) in out
    assert "3 problem(s)" in out.splitlines()[-1]


def test_not_a_dataset_is_one_line(tmp_path, capsys):
    rc, out, err = check(tmp_path, capsys)
    assert rc == 1 and out == ""
    assert err.count("\n") == 1 and "not a dataset" in err and str(tmp_path) in err
