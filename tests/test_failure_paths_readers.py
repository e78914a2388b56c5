"""Readers refuse bad files with one line naming them (issue 25, item 7): binvox headers (blank lines, negative or
huge dims, checked before decoding), renderings over the 8192x8192 cap that `predict` applies too, model ids that
would lead outside the data root, and checkpoints whose config is malformed, does not fit the weights, or whose
weights are NaN. `data check` keeps reporting after any of them.
"""

from __future__ import annotations

import json
import shutil
import struct
import zlib
from pathlib import Path

import pytest
import torch
from cli_helpers import assert_one_line, run

from lego.base.errors import DataError
from lego.data.binvox import read_binvox

CPU = ["--set", "accelerator=cpu", "--no-progress"]


def _copy(data: Path, tmp_path: Path, name: str) -> Path:
    root = tmp_path / name
    shutil.copytree(data, root)
    return root


def _train_object(root: Path) -> tuple[str, str]:
    entry = json.loads((root / "ShapeNet.json").read_text())[0]
    return entry["taxonomy_id"], entry["train"][0]


# ---------------------------------------------------------------------------- binvox
@pytest.mark.parametrize("header, words", [
    (b"#binvox 1\n\ndim 32 32 32\ntranslate 0 0 0\nscale 1\ndata\n", "blank line 2"),
    (b"#binvox 1\ndim -32 32 32\ntranslate 0 0 0\nscale 1\ndata\n", "three positive sizes"),
    (b"#binvox 1\ndim 32 32\ntranslate 0 0 0\nscale 1\ndata\n", "expected 3"),
])
def test_malformed_binvox_headers(capsys, data, tmp_path, header, words):
    path = tmp_path / "bad.binvox"
    path.write_bytes(header + bytes([0, 255]) * 10)
    with pytest.raises(DataError, match=words):
        read_binvox(path)
    # `data check` names it and goes on to report the other objects (a clean dataset otherwise)
    root = _copy(data, tmp_path, "d")
    tid, mid = _train_object(root)
    target = root / "ShapeNetVox32" / tid / mid / "model.binvox"
    shutil.copy(path, target)
    other = next(p for p in sorted(root.glob("ShapeNetRendering/*/*/rendering/00.png")) if mid not in str(p))
    other.write_bytes(b"broken")
    code, _, out = run(capsys, "data", "check", root)
    assert code == 1
    assert any(line.startswith(str(target)) and words in line for line in out.splitlines()), out
    assert any(line.startswith(str(other)) for line in out.splitlines()), out
    assert out.splitlines()[-1].endswith("object(s)") and "2 problem(s)" in out.splitlines()[-1]


def test_binvox_dims_are_checked_before_decoding(monkeypatch, tmp_path):
    """A header declaring 1024^3 is refused from the header, not after decoding 2.8 GB."""
    import lego.data.binvox as binvox

    path = tmp_path / "huge.binvox"
    path.write_bytes(b"#binvox 1\ndim 1024 1024 1024\ntranslate 0 0 0\nscale 1\ndata\n" + bytes([0, 255]) * 1000)

    def no_decode(*args, **kwargs):
        raise AssertionError("the grid was decoded before its dims were checked")

    monkeypatch.setattr(binvox.np, "repeat", no_decode)
    with pytest.raises(DataError, match="1024x1024x1024, expected 32"):
        read_binvox(path, expected_dim=32)


# ---------------------------------------------------------------------------- renderings over the pixel cap
def _header_only_png(path: Path, side: int) -> None:
    """An RGBA PNG header of side x side pixels with almost no data (so nothing large is written)."""
    def chunk(kind: bytes, body: bytes) -> bytes:
        return struct.pack(">I", len(body)) + kind + body + struct.pack(">I", zlib.crc32(kind + body))

    path.write_bytes(b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", side, side, 8, 6, 0, 0, 0))
                     + chunk(b"IDAT", zlib.compress(b"\0" * 100)) + chunk(b"IEND", b""))


def test_renderings_share_predicts_pixel_cap(capsys, monkeypatch, data, tmp_path, ckpt):
    import PIL.Image

    from lego.data.layout import read_rendering

    monkeypatch.setattr(PIL.Image, "MAX_IMAGE_PIXELS", None)  # PIL's own bomb check off: ours must hold alone
    root = _copy(data, tmp_path, "big")
    tid, mid = _train_object(root)
    png = root / "ShapeNetRendering" / tid / mid / "rendering" / "00.png"
    _header_only_png(png, 9000)
    with pytest.raises(DataError, match="9000x9000 pixels, expected at most 8192x8192"):
        read_rendering(png)
    code, _, out = run(capsys, "data", "check", root)
    assert code == 1 and f"{png}: image is 9000x9000 pixels" in out
    code, err, _ = run(capsys, "train", "--preset", "tiny", *CPU, "--data", root, "--out", tmp_path / "run")
    assert code == 1
    assert_one_line(err, str(png), "9000x9000")
    test_mid = json.loads((root / "ShapeNet.json").read_text())[0]["test"][0]
    _header_only_png(root / "ShapeNetRendering" / tid / test_mid / "rendering" / "00.png", 9000)
    code, err, _ = run(capsys, "eval", "--ckpt", ckpt, "--data", root, "--views", "1", "--no-fscore", "--device", "cpu",
                       "--out", tmp_path / "r.json")
    assert code == 1 and "9000x9000" in err[-1] and "Traceback" not in "".join(err)


# ---------------------------------------------------------------------------- model ids that are paths
@pytest.mark.parametrize("bad_id", ["../../outside", "a/b", "..", ""])
def test_model_ids_must_be_folder_names(capsys, data, tmp_path, ckpt, bad_id):
    root = _copy(data, tmp_path, "ids")
    taxonomy = json.loads((root / "ShapeNet.json").read_text())
    taxonomy[0]["train"].append(bad_id)
    taxonomy[0]["test"].append(bad_id)
    (root / "ShapeNet.json").write_text(json.dumps(taxonomy))
    for argv in (["train", "--preset", "tiny", *CPU, "--data", root, "--out", tmp_path / "run"],
                 ["eval", "--ckpt", ckpt, "--data", root, "--views", "1", "--no-fscore", "--device", "cpu",
                  "--out", tmp_path / "r.json"]):
        code, err, _ = run(capsys, *argv)
        assert code == 1, (argv[0], err)
        assert_one_line(err, str(root / "ShapeNet.json"), f"model id {bad_id!r}", "folder name")
    code, _, out = run(capsys, "data", "check", root)
    assert code == 1 and f"model id {bad_id!r}" in out
    assert not (tmp_path / "run").exists() and not (tmp_path / "r.json").exists()


# ---------------------------------------------------------------------------- checkpoints
def _edited(ckpt: Path, tmp_path: Path, edit) -> Path:
    raw = torch.load(ckpt, weights_only=True)
    edit(raw)
    path = tmp_path / "edited.pt"
    torch.save(raw, path)
    return path


@pytest.mark.parametrize("edit, words", [
    (lambda raw: raw["config"].update(n_queries="12"), ("config field n_queries='12'", "type int")),
    (lambda raw: raw["config"].update(d_model=None), ("config field d_model=None", "type int")),
    (lambda raw: raw["config"].update(lr="fast"), ("config field lr='fast'", "type float")),
    (lambda raw: raw["config"].update(n_heads=5), ("config field d_model=32", "multiple of n_heads=5")),
    (lambda raw: raw.update(config=[1, 2]), ("a list, expected a dict",)),
    (lambda raw: raw["config"].update(n_queries=6), ("do not fit its config", "size mismatch")),
    (lambda raw: raw["state_dict"][next(iter(raw["state_dict"]))].fill_(float("nan")), ("NaN or infinite",)),
])
def test_checkpoints_that_do_not_hold_together(capsys, data, tmp_path, ckpt, edit, words):
    path = _edited(Path(ckpt), tmp_path, edit)
    code, err, _ = run(capsys, "eval", "--ckpt", path, "--data", data, "--views", "1", "--no-fscore",
                       "--device", "cpu", "--out", tmp_path / "r.json")
    assert code == 1
    assert_one_line(err, str(path), *words)
    assert not (tmp_path / "r.json").exists()
