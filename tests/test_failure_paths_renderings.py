"""`train` and `eval` refuse the renderings that `data check` flags (issue 34, item 10), with the same one-line
message naming the file: another size than 137x137 (read from the header: an 8000x8000 file is never decoded),
a mode other than RGBA, and a rendering without a transparent pixel (its background cannot be replaced)."""

from __future__ import annotations

import shutil
import struct
import zlib
from pathlib import Path

import numpy as np
import pytest
from cli_helpers import assert_one_line, run
from PIL import Image

from lego.base.errors import DataError
from lego.data.layout import read_rendering, rendering_header_problem
from lego.data.shapenet import list_objects

CPU = ["--set", "accelerator=cpu", "--no-progress"]


def _header_only_png(path: Path, side: int) -> None:
    """An RGBA PNG header of side x side pixels with almost no data: decoding it would fail (truncated), so a
    message about its size shows that the size came from the header."""
    def chunk(kind: bytes, body: bytes) -> bytes:
        return struct.pack(">I", len(body)) + kind + body + struct.pack(">I", zlib.crc32(kind + body))

    path.write_bytes(b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", side, side, 8, 6, 0, 0, 0))
                     + chunk(b"IDAT", zlib.compress(b"\0" * 100)) + chunk(b"IEND", b""))


def _small(path: Path) -> None:
    Image.fromarray(np.zeros((20, 50, 4), np.uint8), "RGBA").save(path)  # 50 wide, 20 high, transparent


def _opaque(path: Path) -> None:
    rgba = np.asarray(Image.open(path)).copy()  # (137, 137, 4)
    rgba[..., 3] = 255
    Image.fromarray(rgba, "RGBA").save(path)


CASES = {
    "8000x8000": (lambda p: _header_only_png(p, 8000), "image is 8000x8000, expected 137x137"),
    "50x20": (_small, "image is 50x20, expected 137x137"),
    "opaque": (_opaque, "every pixel is opaque (alpha 255), expected a transparent background"),
}


@pytest.mark.parametrize("case", list(CASES))
def test_train_eval_and_data_check_refuse_the_same_renderings(capsys, data, tmp_path, ckpt, case):
    make, words = CASES[case]
    root = tmp_path / "data"
    shutil.copytree(data, root)
    bad_train = Path(list_objects(root, "train")[0].renderings[3])
    bad_test = Path(list_objects(root, "test")[0].renderings[0])  # eval's first view
    make(bad_train)
    make(bad_test)
    code, _, out = run(capsys, "data", "check", root)
    assert code == 1
    assert f"{bad_train}: {words}" in out and f"{bad_test}: {words}" in out
    code, err, _ = run(capsys, "train", "--preset", "tiny", *CPU, "--set", "max_steps=1", "--data", root,
                       "--out", tmp_path / "run")
    assert code == 1
    assert_one_line(err, str(bad_train), words)
    assert not (tmp_path / "run").exists()
    code, err, _ = run(capsys, "eval", "--ckpt", ckpt, "--data", root, "--views", "1", "--no-fscore", "--device", "cpu",
                       "--out", tmp_path / "r.json")
    assert code == 1
    assert words in err[-1] and str(bad_test) in err[-1] and "Traceback" not in "".join(err)
    assert not (tmp_path / "r.json").exists()


def test_the_size_is_read_from_the_header(tmp_path):
    """An 8000x8000 header over almost no data: refused for its size, never decoded (decoding it would fail)."""
    png = tmp_path / "huge.png"
    _header_only_png(png, 8000)
    assert rendering_header_problem(png) == f"{png}: image is 8000x8000, expected 137x137 (the renderings of the 3D-R2N2 layout)"
    with pytest.raises(DataError, match="image is 8000x8000, expected 137x137"):
        read_rendering(png)


def test_a_rendering_with_one_transparent_pixel_is_read(tmp_path):
    png = tmp_path / "r.png"
    rgba = np.full((137, 137, 4), 255, np.uint8)
    rgba[0, 0, 3] = 0
    Image.fromarray(rgba, "RGBA").save(png)
    assert read_rendering(png).shape == (4, 137, 137)
