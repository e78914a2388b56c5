"""The authors' checkpoints: import, safe loading, the public -S token layout, the public test-time pipeline.

Checkpoints are built here in the public key layout (names and shapes of the public LegoFormerM/S
modules, random values), wrapped the way Lightning saves them (with a callback class as a dict key
and an omegaconf-like hyper-parameter object, which weights_only=True refuses). The outputs of the
imported model are checked against `public_volume` below: an independent implementation of the
public computation written from its description (view-by-view VGG16, torch's nn.MultiheadAttention
in (T, B, D) layout with a float -inf mask, column-major -S patches plus a cropped 8x8 encoding),
not the public code itself. Fast tests use narrow widths in the same layout; the full-size
LegoFormer-M/-S (168M / 161M parameters) are marked slow.
"""

from __future__ import annotations

import dataclasses
import math
import os
import pickle
import random
from collections import OrderedDict
from pathlib import Path

import numpy as np
import pytest
import torch
import torch.nn.functional as F
import torchvision
from public_reference import (
    public_s_tokens,
    sincos_1d_ref,
    sincos_2d_ref,
)
from torch import nn

from lego.base.errors import ConfigError
from lego.base.presets import get_preset
from lego.commands.cli import main
from lego.engine.checkpoint import load_model
from lego.engine.official import (
    RestrictedUnpickler,
    import_official,
    load_official,
    official_config,
    public_eval_images,
    public_views,
    safe_load,
)
from lego.model.positional import patch_encoding, patch_tokens

VGG_CONVS = (0, 2, 5, 7, 10, 12, 14, 17)  # conv layers of VGG16 features[:18]


# ==================================================================================== the public layout
def narrow(variant: str) -> object:
    """Narrow widths in the public layout (tests): the VGG16 and 512-channel blocks stay, the rest shrinks."""
    if variant == "m":
        return dataclasses.replace(get_preset("paper-m"), image_size=96, m_channels=4, d_model=32, n_heads=4,
                                   d_ff=48, n_enc_layers=2, n_dec_layers=2, n_queries=5, n_vox=8)
    return dataclasses.replace(get_preset("paper-s"), image_size=64, s_channels=2, d_model=32, n_heads=4, d_ff=48,
                               n_enc_layers=2, n_dec_layers=2, n_queries=5, n_vox=8)


def public_shapes(variant: str, w) -> dict[str, tuple[int, ...]]:
    """Key -> shape of the public LegoFormerM/S state_dict, written from the public module tree."""
    d, ff = w.d_model, w.d_ff
    shapes: dict[str, tuple[int, ...]] = {}
    c_in = 3
    for i, c in zip(VGG_CONVS, (64, 64, 128, 128, 256, 256, 256, 512)):
        shapes[f"backbone.vgg.{i}.weight"], shapes[f"backbone.vgg.{i}.bias"] = (c, c_in, 3, 3), (c,)
        c_in = c

    def conv_bn(prefix, c_out, c_in, k):
        shapes[f"{prefix}.0.weight"], shapes[f"{prefix}.0.bias"] = (c_out, c_in, k, k), (c_out,)
        for name in ("weight", "bias", "running_mean", "running_var"):
            shapes[f"{prefix}.1.{name}"] = (c_out,)
        shapes[f"{prefix}.1.num_batches_tracked"] = ()

    if variant == "m":
        conv_bn("backbone.layer1", 512, 512, 3)
        conv_bn("backbone.layer2", 512, 512, 3)
        conv_bn("backbone.layer3", w.m_channels, 512, 1)
        side = (w.image_size // 8 - 4) // 3
        shapes["view_embedder.weight"], shapes["view_embedder.bias"] = (d, w.m_channels * side * side), (d,)
    else:
        conv_bn("backbone.channel_reducer", w.s_channels, 512, 1)
    shapes["learned_queries"] = (w.n_queries, d)

    def attn(prefix):
        shapes[f"{prefix}.in_proj_weight"], shapes[f"{prefix}.in_proj_bias"] = (3 * d, d), (3 * d,)
        shapes[f"{prefix}.out_proj.weight"], shapes[f"{prefix}.out_proj.bias"] = (d, d), (d,)

    def norm(prefix):
        shapes[f"{prefix}.weight"], shapes[f"{prefix}.bias"] = (d,), (d,)

    def pff(prefix):
        shapes[f"{prefix}.pff.0.weight"], shapes[f"{prefix}.pff.0.bias"] = (ff, d), (ff,)
        shapes[f"{prefix}.pff.3.weight"], shapes[f"{prefix}.pff.3.bias"] = (d, ff), (d,)

    for i in range(w.n_enc_layers):
        p = f"transformer.encoder.layers.{i}"
        attn(f"{p}.self_attn"), norm(f"{p}.self_attn_norm"), pff(f"{p}.pff"), norm(f"{p}.pff_norm")
    norm("transformer.encoder.last_norm")
    for i in range(w.n_dec_layers):
        p = f"transformer.decoder.layers.{i}"
        attn(f"{p}.self_attn"), norm(f"{p}.self_attn_norm"), attn(f"{p}.ed_self_attn")
        norm(f"{p}.ed_self_attn_norm"), pff(f"{p}.pff"), norm(f"{p}.pff_norm")
    norm("transformer.decoder.last_norm")
    for axis in "zyx":
        shapes[f"output_layer.linear_{axis}.weight"] = (w.n_vox, d)
        shapes[f"output_layer.linear_{axis}.bias"] = (w.n_vox,)
    return shapes


def random_public_state(variant: str, w, seed: int = 0) -> OrderedDict[str, torch.Tensor]:
    """Random values of moderate size (so the volume is neither all 0 nor all clipped)."""
    g = torch.Generator().manual_seed(seed)
    state = OrderedDict()
    for key, shape in public_shapes(variant, w).items():
        if key.endswith("num_batches_tracked"):
            state[key] = torch.tensor(1000, dtype=torch.long)
        elif key.endswith("running_var"):
            state[key] = torch.rand(shape, generator=g) + 0.5
        elif key == "learned_queries":
            state[key] = torch.rand(shape, generator=g)
        elif key.endswith("norm.weight") or (".1.weight" in key and "backbone" in key):
            state[key] = 1 + 0.1 * torch.randn(shape, generator=g)
        elif len(shape) >= 2:
            fan_in = math.prod(shape[1:])
            state[key] = torch.randn(shape, generator=g) * (1.5 / fan_in) ** 0.5
        else:
            state[key] = 0.1 * torch.randn(shape, generator=g)
    return state


class ModelCheckpoint:  # stands for pytorch_lightning.callbacks.ModelCheckpoint: a class weights_only refuses
    pass


class DictConfig:  # stands for omegaconf's container in "hyper_parameters"
    def __init__(self, content):
        self._content = content


def lightning_wrap(state) -> dict:
    """A checkpoint dict as Lightning 1.2 writes it around a LightningModule's state_dict."""
    return {"epoch": 41, "global_step": 80_000, "pytorch-lightning_version": "1.2.6", "state_dict": state,
            "callbacks": {ModelCheckpoint: {"best_model_score": torch.tensor(0.7), "best_model_path": "x.ckpt"}},
            "optimizer_states": [{"state": {}, "param_groups": [{"lr": 0.01, "params": [0, 1]}]}],
            "lr_schedulers": [{"last_epoch": 80_000, "_step_count": 80_001}],
            "hparams_name": "config", "hyper_parameters": DictConfig({"network": {"n_queries": 12}})}


def write_public(path: Path, variant: str, w, seed: int = 0, state=None) -> Path:
    torch.save(lightning_wrap(state if state is not None else random_public_state(variant, w, seed)), path)
    return path


# ==================================================================================== the public computation
def _conv_bn_relu(x, s, prefix, pool=False):
    x = F.conv2d(x, s[f"{prefix}.0.weight"], s[f"{prefix}.0.bias"])
    x = F.batch_norm(x, s[f"{prefix}.1.running_mean"], s[f"{prefix}.1.running_var"], s[f"{prefix}.1.weight"],
                     s[f"{prefix}.1.bias"], training=False, eps=1e-5)
    x = F.relu(x)
    return F.max_pool2d(x, 3) if pool else x


def _mha(s, prefix, d, heads) -> nn.MultiheadAttention:
    m = nn.MultiheadAttention(d, heads, dropout=0.1)
    m.load_state_dict({k: s[f"{prefix}.{k}"] for k in ("in_proj_weight", "in_proj_bias", "out_proj.weight",
                                                       "out_proj.bias")})
    return m.eval()


@torch.no_grad()
def public_volume(s, images: torch.Tensor, variant: str, w) -> torch.Tensor:
    """The public LegoFormer's forward pass + aggregate, from its description. images (b, n, 3, H, W)."""
    d, heads = w.d_model, w.n_heads
    vgg = torchvision.models.vgg16(weights=None).features[:18].eval()
    vgg.load_state_dict({k[len("backbone.vgg."):]: v for k, v in s.items() if k.startswith("backbone.vgg.")})
    if variant == "m":
        views = []
        for img in images.permute(1, 0, 2, 3, 4):  # one view at a time
            x = _conv_bn_relu(vgg(img), s, "backbone.layer1")
            x = _conv_bn_relu(x, s, "backbone.layer2", pool=True)
            views.append(_conv_bn_relu(x, s, "backbone.layer3"))
        feats = torch.stack(views, 1)  # (b, n, c, h, w)
        tokens = F.linear(feats.flatten(2), s["view_embedder.weight"], s["view_embedder.bias"])  # (b, n, d)
        nq = s["learned_queries"].shape[0]
        mask = torch.zeros(nq, nq).fill_diagonal_(float("-inf"))
    else:
        assert images.shape[1] == 1
        feats = _conv_bn_relu(vgg(images[:, 0]), s, "backbone.channel_reducer")
        tokens = public_s_tokens(feats, d)
        mask = None
    src = tokens.permute(1, 0, 2)  # (T, B, D)
    b = images.shape[0]
    q = s["learned_queries"] + sincos_1d_ref(d, s["learned_queries"].shape[0])
    trg = q[:, None, :].repeat(1, b, 1)

    def ln(x, prefix):
        return F.layer_norm(x, (d,), s[f"{prefix}.weight"], s[f"{prefix}.bias"])

    def pff(x, prefix):
        h = F.relu(F.linear(x, s[f"{prefix}.pff.0.weight"], s[f"{prefix}.pff.0.bias"]))
        return F.linear(h, s[f"{prefix}.pff.3.weight"], s[f"{prefix}.pff.3.bias"])

    for i in range(w.n_enc_layers):
        p = f"transformer.encoder.layers.{i}"
        pre = ln(src, f"{p}.self_attn_norm")
        src = src + _mha(s, f"{p}.self_attn", d, heads)(pre, pre, pre)[0]
        src = src + pff(ln(src, f"{p}.pff_norm"), f"{p}.pff")
    enc = ln(src, "transformer.encoder.last_norm")
    for i in range(w.n_dec_layers):
        p = f"transformer.decoder.layers.{i}"
        r = ln(trg, f"{p}.self_attn_norm")
        trg = trg + _mha(s, f"{p}.self_attn", d, heads)(r, r, r, attn_mask=mask)[0]
        r = ln(trg, f"{p}.ed_self_attn_norm")
        trg = trg + _mha(s, f"{p}.ed_self_attn", d, heads)(r, enc, enc)[0]
        trg = trg + pff(ln(trg, f"{p}.pff_norm"), f"{p}.pff")
    out = ln(trg, "transformer.decoder.last_norm").permute(1, 0, 2)  # (B, Q, D)
    z, y, x = (F.linear(out, s[f"output_layer.linear_{a}.weight"], s[f"output_layer.linear_{a}.bias"]).sigmoid()
               for a in "zyx")
    return torch.einsum("bni,bnj,bnk->bijk", z, y, x).clamp_max(1)


def _images(b, n, side, seed=1):
    return torch.randn(b, n, 3, side, side, generator=torch.Generator().manual_seed(seed))


def _check_exact(tmp_path, variant, w, views):
    state = random_public_state(variant, w)
    ckpt = write_public(tmp_path / f"legoformer_{variant}.ckpt", variant, w, state=state)
    out = import_official(ckpt, variant, tmp_path / "model.pt", base=w)
    model, cfg = load_model(out)
    assert cfg.eval_pipeline == "public" and cfg.query_init == "uniform"
    images = _images(2, views, w.image_size)
    with torch.no_grad():
        ours = model(images)["volume"]
    ref = public_volume(state, images, variant, w)
    assert 0.01 < ref.mean() < 0.99  # the check is not vacuous: neither empty nor all clipped
    assert (ours - ref).abs().max().item() <= 1e-5


# ==================================================================================== output-exact
def test_imported_m_matches_public_computation(tmp_path):
    _check_exact(tmp_path, "m", narrow("m"), views=3)


def test_imported_s_matches_public_computation(tmp_path):
    _check_exact(tmp_path, "s", narrow("s"), views=1)


@pytest.mark.slow
@pytest.mark.parametrize("variant", ["m", "s"])
def test_full_size_matches_public_computation(tmp_path, variant):
    """The published widths: 168,402,272 (-M) / 160,525,872 (-S) parameters, 224 px."""
    _check_exact(tmp_path, variant, get_preset(f"paper-{variant}"), views=2 if variant == "m" else 1)


def test_every_key_mapped_at_published_widths(tmp_path):
    """Paper widths, every public key used and every one of ours filled (values are stride-0 views: cheap)."""
    for variant in "ms":
        shapes = public_shapes(variant, get_preset(f"paper-{variant}"))
        state = OrderedDict((k, torch.zeros(()).expand(s)) for k, s in shapes.items())
        ckpt = write_public(tmp_path / f"{variant}.ckpt", variant, None, state=state)
        from lego.engine.official import map_state_dict, public_state_dict

        mapped = map_state_dict(public_state_dict(safe_load(ckpt), ckpt), variant, official_config(variant), ckpt)
        assert len(mapped) == len(shapes)
        buffers = ("num_batches_tracked", "running_mean", "running_var")
        n = sum(math.prod(s) for k, s in shapes.items() if not k.endswith(buffers))
        assert n == {"m": 168_402_272, "s": 160_525_872}[variant]


# ==================================================================================== the -S token layout
def test_public_s_layout_on_a_hand_built_feature_map():
    """Values encode (channel, row, column): f[c, y, x] = 10000 c + 100 y + x, the paper's 28x28x48 map."""
    c, side, p, d = 48, 28, 4, 768
    cc, yy, xx = torch.meshgrid(torch.arange(c), torch.arange(side), torch.arange(side), indexing="ij")
    fmap = (10000 * cc + 100 * yy + xx).double()[None]  # (1, 48, 28, 28)
    tokens = patch_tokens(fmap, p, "public")[0]  # (49, 768), row-major patches
    n = side // p
    for h, w in [(0, 0), (0, 1), (1, 0), (2, 5), (6, 3), (6, 6)]:
        tok = tokens[h * n + w].view(c, p, p)  # flattened channel-first (c, h, w)
        assert torch.equal(tok[:, :, 0] // 10000, torch.arange(c, dtype=tok.dtype)[:, None].expand(c, p))
        assert torch.equal((tok[0] // 100) % 100, (p * h + torch.arange(p, dtype=tok.dtype))[:, None].expand(p, p))
        assert torch.equal(tok[0] % 100, (p * w + torch.arange(p, dtype=tok.dtype))[None, :].expand(p, p))
    enc = patch_encoding(n, d, "public")
    ref2d = sincos_2d_ref(d, n, n)  # (d, row, column)
    for h, w in [(0, 1), (2, 5), (6, 3)]:
        torch.testing.assert_close(enc[h * n + w], ref2d[:, w, h], rtol=0, atol=0)  # patch (h, w) gets (w, h)
    # the public code's sequence: patch (h, w) at index w*7 + h, encoding of row-major index w*7 + h
    public = public_s_tokens(fmap.float(), d)[0]
    ours = (patch_tokens(fmap.float(), p, "public") + patch_encoding(n, d, "public"))[0]
    order = torch.tensor([w * n + h for h in range(n) for w in range(n)])
    torch.testing.assert_close(ours, public[order], rtol=0, atol=0)
    paper = (patch_tokens(fmap.float(), p, "paper") + patch_encoding(n, d, "paper"))[0]
    assert not torch.allclose(paper, ours)  # the two layouts differ


def test_s_layout_inside_the_model():
    """The embedding uses the configured layout: with identity stem and neck, tokens are patches + encoding."""
    cfg = dataclasses.replace(official_config("s"), image_size=64, s_channels=2, d_model=32, n_heads=4, d_ff=48,
                              n_enc_layers=1, n_dec_layers=1, n_queries=3, n_vox=8)
    from lego.model import build_model

    model = build_model(cfg).eval()
    model.embedding.stem, model.embedding.neck = nn.Identity(), nn.Identity()
    cc, yy, xx = torch.meshgrid(torch.arange(2), torch.arange(8), torch.arange(8), indexing="ij")
    fmap = (10000 * cc + 100 * yy + xx).float()[None, None]  # (b, v, 2, 8, 8)
    tokens = model.embed_views(fmap)[0, 0]  # (4, 32)
    torch.testing.assert_close(tokens, public_s_tokens(fmap[0], 32)[0][torch.tensor([0, 2, 1, 3])], rtol=0, atol=0)


def test_config_fields_validate():
    with pytest.raises(ConfigError, match="s_token_layout"):
        dataclasses.replace(get_preset("paper-s"), s_token_layout="columns").validate()
    with pytest.raises(ConfigError, match="eval_pipeline"):
        dataclasses.replace(get_preset("paper-m"), eval_pipeline="theirs").validate()
    assert get_preset("paper-s").s_token_layout == "paper" and get_preset("paper-m").eval_pipeline == "lego"
    s = official_config("s")
    assert (s.s_token_layout, s.decoder_mask, s.s_patch_projection) == ("public", "none", False)


# ==================================================================================== safe loading
class WritesAFile:
    """Unpickling this with plain pickle runs builtins.exec, which writes `path`."""

    def __init__(self, path):
        self.path = str(path)

    def __reduce__(self):
        return exec, (f"open({self.path!r}, 'w').write('ran')",)


class RunsAShell:
    def __init__(self, path):
        self.path = str(path)

    def __reduce__(self):
        return os.system, (f"touch {self.path}",)


def test_restricted_unpickler_never_runs_code(tmp_path):
    proof = tmp_path / "proof.txt"
    pickle.loads(pickle.dumps(WritesAFile(proof)))  # plain pickle does run it: the payload is real
    assert proof.read_text() == "ran"
    marker, shell = tmp_path / "marker.txt", tmp_path / "shell.txt"
    data = pickle.dumps({"a": WritesAFile(marker), "b": [RunsAShell(shell)], "n": OrderedDict(x=[1, 2.5, "s"])})
    import io

    obj = RestrictedUnpickler(io.BytesIO(data)).load()
    assert not marker.exists() and not shell.exists()
    assert type(obj["a"]).__name__.startswith("Opaque") and obj["n"] == OrderedDict(x=[1, 2.5, "s"])
    # the same objects beside tensors in a torch.save file, read by safe_load
    torch.save({"state_dict": {"w": torch.ones(2)}, "evil": WritesAFile(marker), "sh": RunsAShell(shell)},
               tmp_path / "evil.pt")
    raw = safe_load(tmp_path / "evil.pt")
    assert not marker.exists() and not shell.exists()
    assert torch.equal(raw["state_dict"]["w"], torch.ones(2))
    assert type(raw["evil"]).__name__.startswith("Opaque")


def test_import_with_a_malicious_object_in_the_checkpoint(tmp_path):
    w = narrow("s")
    marker = tmp_path / "marker.txt"
    wrapped = lightning_wrap(random_public_state("s", w))
    wrapped["hyper_parameters"] = WritesAFile(marker)
    wrapped["callbacks"][RunsAShell] = RunsAShell(tmp_path / "shell.txt")
    torch.save(wrapped, tmp_path / "evil.ckpt")
    _, _, meta = load_official(tmp_path / "evil.ckpt", "s", base=w)
    assert not marker.exists() and not (tmp_path / "shell.txt").exists()
    assert meta["global_step"] == 80_000 and meta["pytorch_lightning_version"] == "1.2.6"


# ==================================================================================== errors
def run_cli(capsys, *argv):
    code = main([str(a) for a in argv])
    err = [line for line in capsys.readouterr().err.splitlines() if line.strip()]
    return code, err


def _cheap_paper_state(variant, **widths):
    """Public layout at the paper widths (or others), all values stride-0 views of one zero: no memory."""
    w = dataclasses.replace(get_preset(f"paper-{variant}"), **widths)
    return OrderedDict((k, torch.zeros(()).expand(s)) for k, s in public_shapes(variant, w).items())


@pytest.mark.parametrize("case", ["wrong_variant", "truncated", "missing", "extra", "width", "not_a_checkpoint"])
def test_import_errors_are_one_line_and_write_nothing(capsys, tmp_path, case):
    ckpt, variant = tmp_path / "legoformer.ckpt", "m"
    state = _cheap_paper_state("m")
    needles = [str(ckpt)]
    if case == "wrong_variant":
        variant, needles = "s", needles + ["LegoFormer-M", "--variant m"]
    elif case == "missing":
        del state["transformer.decoder.layers.3.ed_self_attn.in_proj_weight"]
        needles.append("transformer.decoder.layers.3.ed_self_attn.in_proj_weight")
    elif case == "extra":
        state["transformer.decoder.layers.8.pff_norm.weight"] = torch.zeros(768)
        needles.append("transformer.decoder.layers.8.pff_norm.weight")
    elif case == "width":
        state = _cheap_paper_state("m", d_model=512, d_ff=2048)
        needles += ["another width", "learned_queries (12, 512) (expected (12, 768))"]
    write_public(ckpt, "m", None, state=state)
    if case == "truncated":
        ckpt.write_bytes(ckpt.read_bytes()[: ckpt.stat().st_size // 2])
        needles.append("truncated")
    elif case == "not_a_checkpoint":
        ckpt.write_text("hello")
        needles.append("not a PyTorch checkpoint")
    out = tmp_path / "model.pt"
    code, err = run_cli(capsys, "import-official", ckpt, "--variant", variant, "--out", out)
    assert code == 1
    assert len(err) == 1, err
    for needle in needles:
        assert needle in err[0], (needle, err[0])
    assert not out.exists() and not [p for p in tmp_path.iterdir() if p.name.startswith(".model")]


def test_missing_checkpoint(capsys, tmp_path):
    code, err = run_cli(capsys, "import-official", tmp_path / "nope.ckpt", "--variant", "m", "--out",
                        tmp_path / "m.pt")
    assert code == 1 and len(err) == 1 and "not found" in err[0] and "Pre-trained models" in err[0]


# ==================================================================================== public test-time pipeline
def _cv2_linear_resize(img: np.ndarray, size: int) -> np.ndarray:
    """cv2.resize(INTER_LINEAR) of a float (H, W, C) image, written from OpenCV's definition:
    source x = (dst + 0.5) * W / size - 0.5, clamped to the border."""
    h, w = img.shape[:2]

    def taps(n_src):
        x = (np.arange(size) + 0.5) * n_src / size - 0.5
        x0 = np.floor(x).astype(int)
        f = x - x0
        f[x0 < 0], x0[x0 < 0] = 0, 0
        x1 = np.minimum(x0 + 1, n_src - 1)
        f[x0 >= n_src - 1] = 0
        return x0, x1, f

    y0, y1, fy = taps(h)
    x0, x1, fx = taps(w)
    rows = img[y0] * (1 - fy)[:, None, None] + img[y1] * fy[:, None, None]
    return rows[:, x0] * (1 - fx)[None, :, None] + rows[:, x1] * fx[None, :, None]


def test_public_eval_images_follow_eval_py():
    rng = np.random.default_rng(0)
    rgba = rng.integers(0, 256, (137, 137, 4)).astype(np.uint8)
    rgba[..., 3] = 0
    rgba[30:100, 40:90, 3] = 255  # an opaque object on a transparent background
    rgba[30:100, 40:41, 3] = 128  # a half-transparent rim
    ours = public_eval_images(torch.from_numpy(rgba).permute(2, 0, 1)[None], 224)[0]  # (3, 224, 224)
    bgra = rgba[..., [2, 1, 0, 3]].astype(np.float32) / 255.0  # cv2.imread: B, G, R, A
    crop = bgra[4:132, 4:132]  # (137 - 128) // 2 = 4
    big = _cv2_linear_resize(crop, 224)
    alpha = big[..., 3:] == 0
    ref = np.where(alpha, 240 / 255.0, big[..., :3])
    ref = (ref - 0.5) / 0.5
    np.testing.assert_allclose(ours.permute(1, 2, 0).numpy(), ref, atol=1e-4)  # float32 interpolation weights
    assert (ours[:, 0, 0] == (240 / 255.0 - 0.5) / 0.5).all()


def test_public_views_are_eval_py_random_samples():
    rng = random.Random(0)
    first = [rng.sample(range(24), 3) for _ in range(5)]
    assert public_views(5, 3) == first
    assert public_views(5, 1)[0] == first[0][:1]  # the first object's 1 view is its 3 views' first


def test_evaluate_public_on_a_tiny_dataset(tmp_path):
    from data_fixtures import make_r2n2_dataset
    from rounding import rounding_problems, truth_sizes

    from lego.base.presets import resolve
    from lego.engine.official import evaluate_public
    from lego.model import build_model

    root = make_r2n2_dataset(tmp_path / "r2n2", n_train=1, n_val=1, n_test=2)
    cfg = dataclasses.replace(resolve("tiny"), eval_pipeline="public")
    model = build_model(cfg)
    res = evaluate_public(model, cfg, root, [1, 2], with_fscore=False, per_object=True)
    one = evaluate_public(model, cfg, root, [1], with_fscore=False, per_category=1, per_object=True)
    assert one["overall"]["1"]["n"] == 3
    # the same object in batches of other objects: the same IoU to float rounding (tests/rounding.py), not bit for bit
    first = {**res["per_object"][0], "iou": {"1": res["per_object"][0]["iou"]["1"]}}  # its 1-view score only
    assert rounding_problems(one["per_object"][:1], [first], truth_sizes(root)) == []
    assert res["overall"]["1"]["n"] == 6 and set(res["views"]) == {1, 2}
    assert all(set(r["iou"]) == {"1", "2"} for r in res["per_object"])
    from lego.engine.evaluate import evaluate

    via_eval = evaluate(model, cfg, root, [1, 2], with_fscore=False, per_object=True)  # eval dispatches on the config
    assert [r["iou"] for r in via_eval["per_object"]] == [r["iou"] for r in res["per_object"]]


def test_legacy_serialization_format(tmp_path):
    """torch.save's pre-1.6 (non-zip) format, as older PyTorch wrote Lightning checkpoints, through the same path."""
    w = narrow("s")
    state = random_public_state("s", w)
    torch.save(lightning_wrap(state), tmp_path / "legacy.ckpt", _use_new_zipfile_serialization=False)
    model, _, meta = load_official(tmp_path / "legacy.ckpt", "s", base=w)
    assert meta["epoch"] == 41
    torch.testing.assert_close(model.scheme.queries.detach(), state["learned_queries"], rtol=0, atol=0)


def test_bare_state_dict_loads_with_weights_only(tmp_path):
    """A file holding only tensors needs no restricted unpickler (weights_only=True suffices)."""
    w = narrow("m")
    state = random_public_state("m", w)
    torch.save({"state_dict": state, "epoch": 3}, tmp_path / "bare.ckpt")
    torch.load(tmp_path / "bare.ckpt", weights_only=True)  # no error: the plain path is the one taken
    _, cfg, meta = load_official(tmp_path / "bare.ckpt", "m", base=w)
    assert meta["epoch"] == 3 and cfg.variant == "m"
