"""The paper's image pipeline on tensors: crop geometry, background, jitter, noise, flip, permutation."""

import pytest
import torch

from lego.data import transforms as T


def rgba(b, v, side, rgb=(0, 0, 0), alpha=0):
    x = torch.empty(b, v, 4, side, side, dtype=torch.uint8)
    x[:, :, :3] = torch.tensor(rgb, dtype=torch.uint8)[:, None, None]
    x[:, :, 3] = alpha
    return x


def test_cache_side_keeps_the_128_of_137_crop():
    assert T.cache_side(128) == 137
    assert T.cache_side(224) == 240  # 137 * 224 / 128 = 239.75
    assert T.cache_side(64) == 68
    for s in (32, 64, 128, 224):
        assert abs(T.cache_side(s) / s - 137 / 128) < 0.02


def test_eval_of_transparent_image_is_normalised_240():
    x = T.eval_pipeline(rgba(2, 3, 68), 64)
    assert x.shape == (2, 3, 3, 64, 64) and x.dtype == torch.float32
    torch.testing.assert_close(x, torch.full_like(x, (240 / 255 - 0.5) / 0.5))


def test_eval_pipeline_is_deterministic_and_centre_crops():
    g = torch.Generator().manual_seed(0)
    raw = torch.randint(0, 256, (2, 2, 4, 68, 68), dtype=torch.uint8, generator=g)
    raw[:, :, 3] = 255
    a, b = T.eval_pipeline(raw, 64), T.eval_pipeline(raw, 64)
    assert torch.equal(a, b)
    expected = T.normalise(raw[:, :, :3, 2:66, 2:66].float() / 255)  # (68 - 64) // 2 = 2
    torch.testing.assert_close(a, expected)


def test_crop_takes_each_images_own_offset():
    img = torch.arange(10 * 10).reshape(1, 1, 10, 10).repeat(3, 2, 1, 1)  # (3, 2, 10, 10)
    offsets = torch.tensor([[0, 0], [1, 3], [4, 2]])
    out = T.crop(img, 6, offsets)
    assert out.shape == (3, 2, 6, 6)
    for i, (t, l) in enumerate(offsets.tolist()):
        assert torch.equal(out[i], img[i, :, t:t + 6, l:l + 6])


def test_random_offsets_cover_the_range():
    g = torch.Generator().manual_seed(1)
    off = T.random_offsets(2000, 68, 64, g)
    assert off.min() == 0 and off.max() == 4
    assert set(T.centre_offsets(3, 240, 224).flatten().tolist()) == {8}


def test_train_background_is_one_colour_per_sample_in_range():
    g = torch.Generator().manual_seed(2)
    x = T.train_pipeline(rgba(64, 3, 68), 64, g, augment=False)
    colour = x * 0.5 + 0.5  # back to [0, 1]
    per_sample = colour[:, 0, :, 0, 0]  # (b, 3)
    assert torch.allclose(colour, per_sample[:, None, :, None, None].expand_as(colour))
    values = (per_sample * 255).round()
    assert values.min() >= 225 and values.max() <= 255
    assert values.unique().numel() > 10  # drawn, not fixed


def test_only_fully_transparent_pixels_take_the_background():
    raw = rgba(1, 1, 4, rgb=(10, 20, 30), alpha=0)
    raw[0, 0, 3, 0, 0] = 1  # barely visible pixel keeps its colour (the reference's alpha == 0 rule)
    out = T.composite(raw, torch.tensor([[1.0, 1.0, 1.0]]))
    torch.testing.assert_close(out[0, 0, :, 0, 0], torch.tensor([10, 20, 30]) / 255)
    torch.testing.assert_close(out[0, 0, :, 1, 1], torch.ones(3))


def test_resize_does_not_darken_edges():
    raw = torch.zeros(1, 4, 137, 137, dtype=torch.uint8)
    raw[0, :3, 30:100, 30:100] = torch.tensor([200, 100, 50], dtype=torch.uint8)[:, None, None]
    raw[0, 3, 30:100, 30:100] = 255
    out = T.resize_rgba(raw, 68)
    seen = out[0, 3] > 0
    assert (out[0, 3] < 255).any() and seen.any()  # partial alpha on the rim
    assert (out[0, 0][seen].int() - 200).abs().max() <= 1  # colour kept, no black fringe
    assert (out[0, 3] == 0).sum() > 0


def test_jitter_identity_and_factor_effects():
    g = torch.Generator().manual_seed(3)
    x = torch.rand(4, 2, 3, 8, 8, generator=g)
    orders = torch.tensor([[0, 1, 2], [2, 1, 0], [1, 0, 2], [0, 2, 1]])
    torch.testing.assert_close(T.colour_jitter(x, torch.ones(4, 3), orders), x)
    bright = T.colour_jitter(x, torch.tensor([[1.3, 1, 1]] * 4), orders)
    torch.testing.assert_close(bright, 1.3 * x)
    grey = T.colour_jitter(x, torch.tensor([[1, 1, 0.0]] * 4), orders)  # saturation 0 -> grey image
    torch.testing.assert_close(grey, T.grey(x).expand_as(x))
    flat = T.colour_jitter(x, torch.tensor([[1, 0.0, 1]] * 4), orders)  # contrast 0 -> mean grey
    torch.testing.assert_close(flat, T.grey(x).mean(dim=(-3, -2, -1), keepdim=True).expand_as(x))


def test_drawn_jitter_changes_statistics_within_range():
    g = torch.Generator().manual_seed(4)
    p = T.draw_params(4000, 2, 68, 64, g)
    assert p.jitter.min() >= 0.6 and p.jitter.max() <= 1.4
    assert abs(p.jitter.mean().item() - 1) < 0.02
    # a constant mid-grey opaque image: brightness changes its mean by the drawn factor only
    x = torch.full((4000, 1, 3, 4, 4), 0.5)
    y = T.colour_jitter(x, p.jitter, p.orders)
    ratio = y.mean(dim=(1, 2, 3, 4)) / 0.5
    torch.testing.assert_close(ratio, p.jitter[:, 0])


def test_lighting_noise_is_the_pca_offset_shared_by_views():
    g = torch.Generator().manual_seed(5)
    x = torch.rand(3, 4, 3, 5, 5, generator=g)
    alpha = torch.randn(3, 3, generator=g) * 0.4
    y = T.lighting_noise(x, alpha)
    diff = y - x
    for i in range(3):
        expected = T.EIGVECS @ (alpha[i] * T.EIGVALS)
        torch.testing.assert_close(diff[i], expected[None, :, None, None].expand(4, 3, 5, 5))
    drawn = T.draw_params(20000, 1, 68, 64, torch.Generator().manual_seed(6)).noise
    assert abs(drawn.std().item() - 0.4) < 0.01


def test_flip_and_permutation_do_what_they_say():
    g = torch.Generator().manual_seed(7)
    x = torch.rand(2, 3, 3, 4, 5, generator=g)
    mask = torch.tensor([[True, False, True], [False, False, True]])
    y = T.flip(x, mask)
    for i in range(2):
        for j in range(3):
            assert torch.equal(y[i, j], x[i, j].flip(-1) if mask[i, j] else x[i, j])
    perms = torch.tensor([[2, 0, 1], [0, 1, 2]])
    z = T.permute_channels(x, perms)
    assert torch.equal(z[0, :, 0], x[0, :, 2]) and torch.equal(z[0, :, 1], x[0, :, 0])
    assert torch.equal(z[1], x[1])
    p = T.draw_params(500, 4, 68, 64, torch.Generator().manual_seed(8))
    assert torch.equal(p.perms.sort(dim=1).values, torch.arange(3).expand(500, 3))
    assert 0.45 < p.flips.float().mean() < 0.55


def test_train_pipeline_deterministic_given_seed():
    raw = torch.randint(0, 256, (3, 2, 4, 68, 68), dtype=torch.uint8, generator=torch.Generator().manual_seed(9))
    a = T.train_pipeline(raw, 64, torch.Generator().manual_seed(1))
    b = T.train_pipeline(raw, 64, torch.Generator().manual_seed(1))
    c = T.train_pipeline(raw, 64, torch.Generator().manual_seed(2))
    assert a.shape == (3, 2, 3, 64, 64)
    assert torch.equal(a, b) and not torch.equal(a, c)


@pytest.mark.parametrize("size", [32, 224])
def test_train_without_augment_on_opaque_image_equals_eval(size):
    side = T.cache_side(size)
    raw = torch.randint(0, 256, (2, 2, 4, side, side), dtype=torch.uint8, generator=torch.Generator().manual_seed(0))
    raw[:, :, 3] = 255
    a = T.train_pipeline(raw, size, torch.Generator().manual_seed(3), augment=False)
    torch.testing.assert_close(a, T.eval_pipeline(raw, size))
