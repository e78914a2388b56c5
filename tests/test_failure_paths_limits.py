"""Sizes and environments that used to end in allocation tracebacks or downloads (issue 25, item 7): config sizes
are bounded (lego.base.config.UPPER_BOUNDS) and a model whose weights would not fit in memory is refused before it is
allocated; `data synth` bounds --objects-per-category and refuses the file-system root; pretrained_backbone
offline is one line saying where the ImageNet weights go; `info` never downloads them.
"""

from __future__ import annotations

import urllib.error
from pathlib import Path

import pytest
import torch
from cli_helpers import assert_one_line, run

from lego.base.presets import resolve

CPU = ["--set", "accelerator=cpu", "--no-progress"]
VGG = ["--set", "backbone=vgg16", "--set", "image_size=64", "--set", "pretrained_backbone=true"]


@pytest.mark.parametrize("override, field", [
    ("n_queries=1000000000", "n_queries"), ("d_model=1048576", "d_model"), ("d_ff=100000000", "d_ff"),
    ("n_enc_layers=100000", "n_enc_layers"), ("image_size=1000000", "image_size"), ("n_vox=4096", "n_vox"),
    ("batch_size=1000000000", "batch_size"),
])
def test_huge_sizes_are_refused_in_one_line(capsys, override, field):
    code, err, _ = run(capsys, "info", "--preset", "tiny", "--set", override)
    assert code == 2
    assert_one_line(err, f"config field {field}=", "at most")


def test_a_model_too_large_for_memory_is_refused_before_allocating(capsys, monkeypatch, data, tmp_path):
    """Within every bound, but 4.5 GiB together: refused from the meta device's count, nothing allocated."""
    import lego.model.legoformer as legoformer

    monkeypatch.setattr(legoformer, "_available_memory", lambda: 2**30)  # a machine with 1 GiB free
    sizes = ["d_model=1024", "d_ff=16384", "n_enc_layers=16", "n_dec_layers=16"]
    with pytest.raises(Exception, match="GiB, more than the 1.0 GiB of free memory"):
        legoformer.build_model(resolve("tiny", sizes))
    code, err, _ = run(capsys, "train", "--preset", "tiny", *CPU, *[a for s in sizes for a in ("--set", s)],
                       "--data", data, "--out", tmp_path / "run")
    assert code == 2
    assert_one_line(err, "the model's weights take", "free memory", "expected smaller sizes")
    assert not (tmp_path / "run").exists()
    code, err, out = run(capsys, "info", "--preset", "tiny", *[a for s in sizes for a in ("--set", s)])
    assert code == 0  # info only counts, on the meta device


def test_synth_bounds_and_the_filesystem_root(capsys, tmp_path):
    code, err, _ = run(capsys, "data", "synth", "--out", tmp_path / "d", "--objects-per-category", "100000000000")
    assert code == 2
    assert_one_line(err, "objects per category: 100000000000", "at most")
    code, err, _ = run(capsys, "data", "synth", "--out", "/", "--objects-per-category", "1")
    assert code == 2
    assert_one_line(err, "--out /", "root of the file system")
    assert not Path("/..lock").exists() and not (tmp_path / "d").exists()


@pytest.fixture()
def offline(monkeypatch, tmp_path):
    """No ImageNet weights in the (empty) torch hub cache, and no network: every download fails."""
    calls = []

    def no_network(url, dst, *args, **kwargs):
        calls.append(url)
        raise urllib.error.URLError("[Errno -3] Temporary failure in name resolution")

    monkeypatch.setenv("TORCH_HOME", str(tmp_path / "torch-home"))
    monkeypatch.setattr(torch.hub, "download_url_to_file", no_network)
    return calls


def test_pretrained_backbone_offline_is_one_line(capsys, offline, data, tmp_path):
    code, err, _ = run(capsys, "train", "--preset", "tiny", *CPU, *VGG, "--data", data, "--out", tmp_path / "run")
    assert code == 1
    assert_one_line(err, "pretrained_backbone=True", "could not be fetched", "name resolution",
                    str(tmp_path / "torch-home" / "hub" / "checkpoints" / "vgg16-397923af.pth"),
                    "pretrained_backbone=false")
    assert offline and not (tmp_path / "run").exists()


def test_info_never_downloads(capsys, offline):
    code, err, out = run(capsys, "info", "--preset", "tiny", *VGG)
    assert code == 0, err
    assert offline == [] and '"params_total"' in out
