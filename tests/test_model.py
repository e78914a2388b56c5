"""Invariants of the model: shapes, parameter counts, rank-1 parts, masks, caching, sharing, errors."""

import pytest
import torch

from lego.base.config import SCHEMES, LegoConfig
from lego.base.errors import ConfigError
from lego.base.presets import PRESETS, resolve
from lego.model import build_model, compose_volume, count_parameters, part_volumes
from lego.model.schemes import causal_mask, no_self_mask, patches_to_volume, volume_to_patches

SMALL_PRESETS = ["tiny", "tiny-s", "small", "small-s"]


def _images(cfg, b=2, v=None):
    v = v or (1 if cfg.variant == "s" else 3)
    return torch.randn(b, v, 3, cfg.image_size, cfg.image_size, generator=torch.Generator().manual_seed(0))


def _model(preset="tiny", seed=0, **overrides):
    torch.manual_seed(seed)
    return build_model(resolve(preset, overrides)).eval()


@pytest.mark.parametrize("scheme", SCHEMES)
@pytest.mark.parametrize("preset", SMALL_PRESETS)
def test_output_shapes_every_small_preset_and_scheme(preset, scheme):
    model = _model(preset, scheme=scheme)
    cfg = model.cfg
    with torch.no_grad():
        out = model(_images(cfg))
    n = cfg.n_vox
    assert out["volume"].shape == (2, n, n, n)
    assert 0.0 <= out["volume"].min() and out["volume"].max() <= 1.0
    if scheme == "lego":
        assert set(out["factors"]) == {"z", "y", "x"}
        assert all(f.shape == (2, cfg.n_queries, n) for f in out["factors"].values())
    else:
        assert "factors" not in out
    if scheme in ("naive", "naive_nar"):
        assert out["patches"].shape == (2, cfg.n_patches_3d, cfg.vox_patch**3)


@pytest.mark.parametrize("preset", ["paper-m", "paper-s"])
def test_paper_presets_forward_at_224(preset):
    model = _model(preset)
    with torch.no_grad():
        out = model(_images(model.cfg, b=1))
    assert out["volume"].shape == (1, 32, 32, 32)
    assert out["factors"]["z"].shape == (1, 12, 32)


@pytest.mark.slow
@pytest.mark.parametrize("scheme", ["naive", "naive_nar", "naive_full"])
@pytest.mark.parametrize("preset", ["paper-m", "paper-s"])
def test_paper_presets_alternative_schemes(preset, scheme):
    model = _model(preset, scheme=scheme)
    with torch.no_grad():
        assert model(_images(model.cfg, b=1))["volume"].shape == (1, 32, 32, 32)


def test_paper_m_parameter_counts_match_reference():
    # the public reference implementation: 168,402,272 (paper: 168M); ALBERT sharing: 30,604,640 (paper: 30.6M)
    total, trainable = count_parameters(build_model(resolve("paper-m")))
    assert total == 168_402_272
    vgg16_features_18 = 2_915_648  # conv1_1 ... conv4_1, frozen
    assert trainable == total - vgg16_features_18
    shared, _ = count_parameters(build_model(resolve("paper-m", {"share_layers": True})))
    assert abs(shared - 30_604_640) / 30_604_640 < 1e-3
    assert 5.4 < total / shared < 5.6  # "5.5x fewer"


def test_paper_s_parameter_counts_public_code_and_paper():
    public = resolve("paper-s", {"s_patch_projection": False, "decoder_mask": "none", "query_init": "uniform"})
    total_public, _ = count_parameters(build_model(public))
    assert total_public == 160_525_872
    total_paper, _ = count_parameters(build_model(resolve("paper-s")))
    assert total_paper - total_public == 768 * 768 + 768  # the paper's patch projection: 590,592


def test_each_part_is_rank_one_and_volume_is_clipped_sum_of_parts():
    model = _model("tiny")
    with torch.no_grad():
        out = model(_images(model.cfg))
    z, y, x = (out["factors"][k] for k in "zyx")
    parts = part_volumes(z, y, x)  # (b, q, n, n, n)
    for b in range(parts.shape[0]):
        for q in range(parts.shape[1]):
            for mode in range(3):  # every unfolding of a rank-1 tensor has matrix rank 1
                unfolded = parts[b, q].movedim(mode, 0).reshape(32, -1).double()
                assert torch.linalg.matrix_rank(unfolded, rtol=1e-5).item() == 1
            torch.testing.assert_close(parts[b, q], torch.einsum("i,j,k->ijk", z[b, q], y[b, q], x[b, q]))
    loop = torch.zeros_like(out["volume"])
    for q in range(z.shape[1]):
        loop = loop + z[:, q, :, None, None] * y[:, q, None, :, None] * x[:, q, None, None, :]
    torch.testing.assert_close(out["volume"], loop.clamp(max=1.0))
    torch.testing.assert_close(compose_volume(z, y, x, clip=False), loop)


def test_clipping_acts_as_boolean_or():
    ones = torch.ones(1, 2, 4)
    assert compose_volume(ones, ones, ones).max() == 1.0  # 1 + 1 = 1
    assert compose_volume(ones, ones, ones, clip=False).max() == 2.0


@pytest.mark.parametrize("scheme", SCHEMES)
def test_multi_view_output_is_invariant_to_view_order(scheme):
    model = _model("tiny", scheme=scheme)
    images = _images(model.cfg, v=4)
    target = (torch.rand(2, 32, 32, 32) > 0.5).float() if scheme == "naive" else None  # teacher forcing: fast
    with torch.no_grad():
        a = model(images, target=target)["volume"]
        b = model(images[:, [2, 0, 3, 1]], target=target)["volume"]
    torch.testing.assert_close(a, b, atol=1e-5, rtol=1e-5)


def test_s_variant_is_not_invariant_to_patch_order():
    # the 2D positional encoding makes -S depend on where a patch is: the check above can fail
    model = _model("tiny-s")
    images = _images(model.cfg, v=1)
    with torch.no_grad():
        a = model(images)["volume"]
        b = model(images.flip(-1))["volume"]
    assert not torch.allclose(a, b, atol=1e-4)


def test_decoder_self_attention_mask_has_the_published_pattern():
    mask = no_self_mask(4)
    assert mask.dtype == torch.bool
    assert not mask.diagonal().any() and mask.sum() == 4 * 3  # everything but the query itself
    model = _model("tiny")
    torch.testing.assert_close(model.scheme.allowed, no_self_mask(model.cfg.n_queries))
    with torch.no_grad():
        att = model(_images(model.cfg), return_attention=True)["attention"]
    for w in att["decoder_self"]:  # (b, h, q, q): no weight on the diagonal, rows sum to one
        assert w.diagonal(dim1=-2, dim2=-1).abs().max() == 0
        torch.testing.assert_close(w.sum(-1), torch.ones_like(w.sum(-1)))
    public_s = _model("tiny-s", decoder_mask="none")
    assert public_s.scheme.allowed is None
    assert causal_mask(3).tolist() == [[True, False, False], [True, True, False], [True, True, True]]


def test_attention_weights_on_request_do_not_change_the_output():
    model = _model("tiny")
    images = _images(model.cfg, v=3)
    with torch.no_grad():
        plain = model(images)
        traced = model(images, return_attention=True)
    torch.testing.assert_close(plain["volume"], traced["volume"], atol=1e-5, rtol=1e-5)
    att = traced["attention"]
    cfg = model.cfg
    assert len(att["encoder"]) == cfg.n_enc_layers and len(att["decoder_cross"]) == cfg.n_dec_layers
    assert att["encoder"][0].shape == (2, cfg.n_heads, 3, 3)
    assert att["decoder_cross"][0].shape == (2, cfg.n_heads, cfg.n_queries, 3)
    assert "attention" not in plain


def test_subsets_of_embedded_views_equal_fresh_forward():
    model = _model("tiny")
    images = _images(model.cfg, v=5)
    with torch.no_grad():
        tokens = model.embed_views(images)  # (b, v, 1, d)
        for k in (1, 3, 5):
            torch.testing.assert_close(model.decode(tokens[:, :k])["volume"], model(images[:, :k])["volume"])


def test_naive_cached_inference_equals_uncached():
    model = _model("tiny", scheme="naive", n_vox=16)  # 64 patches: the uncached decoding is quadratic
    with torch.no_grad():
        memory, _ = model.encoder(model.embed_views(_images(model.cfg)).flatten(1, 2))
        cached = model.scheme.generate(model.decoder, memory, use_cache=True)
        uncached = model.scheme.generate(model.decoder, memory, use_cache=False)
    assert cached.shape == (2, 64, 64)
    torch.testing.assert_close(cached, uncached, atol=1e-5, rtol=1e-4)


def test_naive_teacher_forcing_uses_the_target_and_is_causal():
    model = _model("tiny", scheme="naive")
    target = (torch.rand(2, 32, 32, 32) > 0.5).float()
    changed = target.clone()
    changed[:, 28:, 28:, 28:] = 1 - changed[:, 28:, 28:, 28:]  # only the last patch in raster order
    images = _images(model.cfg)
    with torch.no_grad():
        a = model(images, target=target)["patches"]
        b = model(images, target=changed)["patches"]
    torch.testing.assert_close(a, b)  # the last patch is never an input: nothing changes
    changed[:, :4, :4, :4] = 1 - changed[:, :4, :4, :4]  # the first patch feeds every later step
    with torch.no_grad():
        c = model(images, target=changed)["patches"]
    torch.testing.assert_close(a[:, 0], c[:, 0])  # step 0 sees only the start token
    assert not torch.allclose(a[:, 1:], c[:, 1:])


def test_patch_reshape_round_trip():
    volume = torch.rand(2, 32, 32, 32)
    patches = volume_to_patches(volume, 4)
    assert patches.shape == (2, 512, 64)
    torch.testing.assert_close(patches_to_volume(patches, 32, 4), volume)
    torch.testing.assert_close(patches[0, 1], volume[0, :4, :4, 4:8].reshape(-1))  # raster order, x fastest


def test_shared_layers_really_share():
    model = _model("tiny", share_layers=True)
    cfg = model.cfg
    assert len(model.encoder.layers) == 1 and len(model.decoder.layers) == 1
    calls = []
    model.encoder.layers[0].register_forward_hook(lambda *a: calls.append("enc"))
    model.decoder.layers[0].register_forward_hook(lambda *a: calls.append("dec"))
    images = _images(cfg)
    with torch.no_grad():
        before = model(images)["factors"]["z"]  # factors, not the clipped volume, which may saturate at 1
    assert calls.count("enc") == cfg.n_enc_layers and calls.count("dec") == cfg.n_dec_layers
    with torch.no_grad():
        model.encoder.layers[0].ff[0].weight.mul_(-1.0)  # change the one layer ...
        after = model(images)["factors"]["z"]
    assert not torch.allclose(before, after)  # ... and every application changes
    vanilla, _ = count_parameters(_model("tiny"))
    shared, _ = count_parameters(model)
    assert shared < vanilla


def test_frozen_vgg_is_not_trained_and_stays_in_eval_mode():
    model = build_model(resolve("paper-m"))
    model.train()
    assert not any(p.requires_grad for p in model.embedding.stem.parameters())
    assert not model.embedding.stem.training
    assert all(p.requires_grad for p in model.embedding.neck.parameters())


def test_gradients_reach_every_trainable_parameter():
    for scheme in SCHEMES:
        model = _model("tiny", scheme=scheme).train()
        target = (torch.rand(2, 32, 32, 32) > 0.7).float()
        out = model(_images(model.cfg), target=target)
        torch.nn.functional.mse_loss(out["volume"], target).backward()
        missing = [n for n, p in model.named_parameters() if p.requires_grad and p.grad is None]
        assert not missing, f"{scheme}: no gradient for {missing}"


def test_clipped_mse_from_the_sum_equals_mse_of_the_clipped_volume():
    from lego.compute.losses import clipped_mse_loss, mse_loss

    torch.manual_seed(0)
    z, y, x = (torch.rand(3, 8, 8, dtype=torch.float64, requires_grad=True) for _ in range(3))
    target = (torch.rand(3, 8, 8, 8) > 0.6).double()
    volume_sum = compose_volume(z, y, x, clip=False)
    assert (volume_sum > 1).float().mean() > 0.2 and (volume_sum < 1).float().mean() > 0.2  # both sides of the clip
    want = mse_loss(volume_sum.clamp_max(1.0), target)
    got = clipped_mse_loss(volume_sum, target)
    assert torch.allclose(got, want, rtol=1e-12, atol=0)
    grads_want = torch.autograd.grad(want, (z, y, x), retain_graph=True)
    grads_got = torch.autograd.grad(got, (z, y, x))
    for a, b in zip(grads_want, grads_got):
        assert torch.allclose(a, b, rtol=1e-10, atol=1e-14)
    torch.autograd.gradcheck(clipped_mse_loss, (torch.rand(2, 4, 4, 4, dtype=torch.float64, requires_grad=True) * 2,
                                                 target[:2, :4, :4, :4]))
    out = _model("tiny").eval()(_images(resolve("tiny")))  # the model hands the loss its unclipped sum
    assert torch.equal(out["volume"], out["volume_sum"].clamp_max(1.0))
    with pytest.raises(ValueError, match="shape"):
        clipped_mse_loss(volume_sum, target[:, :4])


@pytest.mark.parametrize("overrides, field", [
    ({"scheme": "voxelwise"}, "scheme"),
    ({"n_vox": 30}, "n_vox"),  # not divisible into 4^3 patches
    ({"d_model": 30, "n_heads": 4}, "d_model"),
    ({"n_queries": 0}, "n_queries"),
    ({"variant": "x"}, "variant"),
    ({"backbone": "resnet"}, "backbone"),
    ({"image_size": 30}, "image_size"),
    ({"dropout": 1.5}, "dropout"),
])
def test_bad_configurations_are_clear_errors(overrides, field):
    with pytest.raises(ConfigError, match=f"config field {field}="):
        resolve("tiny", overrides)


def test_one_query_masked_from_itself_is_an_error():
    with pytest.raises(ConfigError, match="n_queries=1"):
        build_model(resolve("tiny", {"n_queries": 1}))
    build_model(resolve("tiny", {"n_queries": 1, "decoder_mask": "none"}))  # fine without the mask


def test_a_preset_is_not_shared_state():
    """Changing a resolved config must not leak into the next `resolve` of the same preset."""
    first = resolve("tiny")
    first.n_queries = 3
    assert resolve("tiny").n_queries == 12
    for name in PRESETS:  # and every preset round-trips through its saved form
        cfg = resolve(name)
        assert LegoConfig.from_dict(cfg.to_dict()) == cfg


def test_overrides_parse_by_field_type_and_reject_bad_values():
    from lego.base.errors import UsageError
    from lego.base.presets import apply_overrides, get_preset

    cfg = apply_overrides(get_preset("tiny"), ["n_queries=6", "lr=1", "share_layers=true", "scheme=naive_nar"])
    assert (cfg.n_queries, cfg.lr, cfg.share_layers, cfg.scheme) == (6, 1.0, True, "naive_nar")
    assert isinstance(cfg.lr, float)
    for bad, message in [(["n_queries=six"], "n_queries='six'"), (["share_layers=maybe"], "share_layers"),
                         (["nonsense=1"], "unknown config field"), (["n_queries"], "expected key=value")]:
        with pytest.raises(UsageError, match=message):
            apply_overrides(get_preset("tiny"), bad)
