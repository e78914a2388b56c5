"""The image pipeline of the public LegoFormer code (taken from Pix2Vox), on batches of tensors.

The paper itself (§4.1) only says that the 128 px crop is resized to 224 and composited on a uniform
background; the train-time augmentations below (colour jitter, lighting noise, flip, RGB permutation)
come from the public code / Pix2Vox. The CPU presets (`small`) train without them (`augment=False`).

The reference (Pix2Vox `utils/data_transforms.py`, copied by LegoFormer) works image by image in
numpy; here every step takes a whole batch `(b, v, ...)` and draws its randomness from a
`torch.Generator`, so a batch is a pure function of its seed.

Order of the train pipeline, as in the reference:
    crop 128 of 137 (random offset) -> resize to S -> background -> colour jitter -> lighting
    noise -> normalise (mean 0.5, std 0.5) -> random horizontal flip -> random RGB permutation.
Eval (test-time) pipeline: centre crop -> resize -> background 240 -> normalise.

Faithful details (and where we differ):
- Background: a pixel takes the background colour where its alpha is exactly 0 and keeps its
  RGB otherwise (the reference's `alpha == 0` rule). Train colour U{225..255} per channel, one
  colour per sample; test 240.
- Colour jitter: one factor per attribute per *sample* (shared by its views), 1 + U(-0.4, 0.4),
  applied in a random order per sample; contrast blends with the image's mean grey level,
  saturation with its grey image, brightness with black. No clipping (as in the reference).
- Noise: AlexNet-style PCA lighting noise: alpha ~ N(0, 0.4) (3 values per sample), the
  offset eigvecs @ (alpha * eigvals) is added to R, G, B of every view of the sample.
- Flip: each view independently with p = 0.5. RGB permutation: one per sample.
- Channels are RGB (the reference reads BGR with cv2; the grey weights are applied to the right
  channels here, and training permutes channels anyway).
- Crop + resize are done as one resize of the 137px rendering to `cache_side(S)` followed by an
  S crop, which is the 128-of-137 crop at the target scale; this lets the in-memory cache store
  images once at the small size. The public LegoFormer code passes no bounding box, so its
  "RandomCrop" is in fact a centre crop; `random_crop=False` reproduces that.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F

SOURCE_SIDE = 137  # R2N2 renderings
# Images over this many pixels are refused before they are decoded, by every reader (renderings in train, eval and
# `data check`; `predict`'s own images): a 30000^2 header is a decompression bomb, and a rendering that large is no
# rendering. 8192^2 takes 256 MB as RGBA.
MAX_PIXELS = 8192 * 8192
MAX_SIDE_TEXT = "8192x8192"
CROP_SIDE = 128  # the reference crops 128 of the 137 pixels before resizing
TRAIN_BACKGROUND = (225, 255)  # inclusive range per channel, uint8 units
TEST_BACKGROUND = 240
JITTER = 0.4  # brightness, contrast, saturation
NOISE_STD = 0.4
MEAN, STD = 0.5, 0.5
# PCA of ImageNet RGB pixels (AlexNet lighting noise), as in the reference
EIGVALS = torch.tensor([0.2175, 0.0188, 0.0045])
EIGVECS = torch.tensor([[-0.5675, 0.7192, 0.4009], [-0.5808, -0.0045, -0.8140], [-0.5836, -0.6948, 0.4203]])
GREY_WEIGHTS = torch.tensor([0.299, 0.587, 0.114])  # R, G, B


def cache_side(image_size: int) -> int:
    """Side to which a 137px rendering is resized so that an `image_size` crop = the 128px crop."""
    return max(image_size, round(SOURCE_SIDE * image_size / CROP_SIDE))


# -------------------------------------------------------------------- geometry
def resize_rgba(images: torch.Tensor, side: int) -> torch.Tensor:
    """uint8 (n, 4, H, W) -> uint8 (n, 4, side, side), antialiased bilinear on premultiplied colour.

    Premultiplying keeps the black RGB of transparent pixels from bleeding into the object's
    edges; colour is un-premultiplied afterwards so the background rule stays the reference's.
    """
    if images.shape[-2:] == (side, side):
        return images
    x = images.float()  # (n, 4, H, W)
    alpha = x[:, 3:4] / 255.0
    rgb = x[:, :3] * alpha
    out = F.interpolate(torch.cat([rgb, x[:, 3:4]], 1), size=(side, side), mode="bilinear",
                        antialias=True, align_corners=False)
    a = out[:, 3:4] / 255.0
    rgb = torch.where(a > 0, out[:, :3] / a.clamp_min(1e-6), torch.zeros_like(out[:, :3]))
    return torch.cat([rgb, out[:, 3:4]], 1).round_().clamp_(0, 255).to(torch.uint8)


def crop(images: torch.Tensor, size: int, offsets: torch.Tensor) -> torch.Tensor:
    """(n, c, C, C) -> (n, c, size, size), image i cropped at offsets[i] = (top, left)."""
    rows = offsets[:, 0, None] + torch.arange(size)  # (n, size)
    cols = offsets[:, 1, None] + torch.arange(size)
    n = torch.arange(images.shape[0])[:, None, None]
    out = images.permute(0, 2, 3, 1)[n, rows[:, :, None], cols[:, None, :]]  # (n, size, size, c)
    return out.permute(0, 3, 1, 2).contiguous()


def centre_offsets(n: int, side: int, size: int) -> torch.Tensor:
    """(n, 2) offsets of the centred crop (the reference's `(W - crop) // 2`)."""
    return torch.full((n, 2), (side - size) // 2, dtype=torch.long)


def random_offsets(n: int, side: int, size: int, generator: torch.Generator) -> torch.Tensor:
    """(n, 2) crop offsets uniform in [0, side - size]."""
    return torch.randint(0, side - size + 1, (n, 2), generator=generator)


# -------------------------------------------------------------------- colour
def composite(rgba: torch.Tensor, background: torch.Tensor) -> torch.Tensor:
    """uint8 (b, v, 4, S, S) + background (b, 3) in [0, 1] -> float (b, v, 3, S, S) in [0, 1].

    Pixels with alpha == 0 take the sample's background colour; all others keep their RGB.
    """
    rgb = rgba[:, :, :3].float() / 255.0
    clear = rgba[:, :, 3:4] == 0  # (b, v, 1, S, S)
    return torch.where(clear, background[:, None, :, None, None].to(rgb.dtype), rgb)


def grey(x: torch.Tensor) -> torch.Tensor:
    """(..., 3, H, W) -> (..., 1, H, W) luma with the reference's weights."""
    return torch.einsum("...chw,c->...hw", x, GREY_WEIGHTS.to(x))[..., None, :, :]


def _blend(x: torch.Tensor, other: torch.Tensor | float, f: torch.Tensor) -> torch.Tensor:
    return f * x + (1 - f) * other


def _apply_attribute(x: torch.Tensor, attribute: int, f: torch.Tensor) -> torch.Tensor:
    """x (b, v, 3, S, S); f (b,) factors; attribute 0 brightness, 1 contrast, 2 saturation."""
    f = f[:, None, None, None, None]
    if attribute == 0:
        return _blend(x, 0.0, f)
    if attribute == 1:
        return _blend(x, grey(x).mean(dim=(-3, -2, -1), keepdim=True), f)  # per-image mean grey
    return _blend(x, grey(x), f)


def colour_jitter(x: torch.Tensor, factors: torch.Tensor, orders: torch.Tensor) -> torch.Tensor:
    """x (b, v, 3, S, S); factors (b, 3) for brightness, contrast, saturation; orders (b, 3) perms.

    Samples are grouped by their order (at most 6 groups) so each step is one batched op.
    """
    out = torch.empty_like(x)
    keys = orders[:, 0] * 9 + orders[:, 1] * 3 + orders[:, 2]
    for key in keys.unique().tolist():
        sel = (keys == key).nonzero().squeeze(1)
        y = x[sel]
        for attribute in orders[sel[0]].tolist():
            y = _apply_attribute(y, attribute, factors[sel, attribute])
        out[sel] = y
    return out


def lighting_noise(x: torch.Tensor, alpha: torch.Tensor) -> torch.Tensor:
    """x (b, v, 3, S, S) + alpha (b, 3) ~ N(0, std) -> x + eigvecs @ (alpha * eigvals) per channel."""
    offset = (alpha * EIGVALS) @ EIGVECS.T  # (b, 3): offset[c] = sum_j eigvecs[c, j] alpha_j eigvals_j
    return x + offset[:, None, :, None, None].to(x)


def normalise(x: torch.Tensor) -> torch.Tensor:
    """[0, 1] -> mean 0.5 / std 0.5 normalised values ([-1, 1] for in-range pixels)."""
    return (x - MEAN) / STD


def flip(x: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """x (b, v, 3, S, S); mask (b, v) bool -> those images mirrored left-right."""
    return torch.where(mask[:, :, None, None, None], x.flip(-1), x)


def permute_channels(x: torch.Tensor, perms: torch.Tensor) -> torch.Tensor:
    """x (b, v, 3, S, S); perms (b, 3): output channel c of sample i is input channel perms[i, c]."""
    index = perms[:, None, :, None, None].expand(-1, x.shape[1], -1, x.shape[3], x.shape[4])
    return torch.gather(x, 2, index)


# -------------------------------------------------------------------- pipelines
@dataclass
class AugmentParams:
    """Every random draw of one batch: (b, ...) tensors; see `draw_params`."""

    offsets: torch.Tensor  # (b*v, 2) crop offsets
    background: torch.Tensor  # (b, 3) in [0, 1]
    jitter: torch.Tensor  # (b, 3) factors
    orders: torch.Tensor  # (b, 3) order of the jitter attributes
    noise: torch.Tensor  # (b, 3) lighting alpha
    flips: torch.Tensor  # (b, v) bool
    perms: torch.Tensor  # (b, 3) channel permutations


def draw_params(b: int, v: int, side: int, size: int, generator: torch.Generator, *,
                augment: bool = True, random_crop: bool = True) -> AugmentParams:
    """Draw the random parameters of the train pipeline for a (b, v) batch of `side` px images."""
    g = generator
    lo, hi = TRAIN_BACKGROUND
    background = torch.randint(lo, hi + 1, (b, 3), generator=g).float() / 255.0
    if augment and random_crop:
        offsets = random_offsets(b * v, side, size, g)
    else:
        offsets = centre_offsets(b * v, side, size)
    if not augment:
        ident = torch.arange(3).expand(b, 3)
        return AugmentParams(offsets, background, torch.ones(b, 3), ident, torch.zeros(b, 3),
                             torch.zeros(b, v, dtype=torch.bool), ident)
    jitter = 1 + (torch.rand(b, 3, generator=g) * 2 - 1) * JITTER
    orders = torch.argsort(torch.rand(b, 3, generator=g), dim=1)
    noise = torch.randn(b, 3, generator=g) * NOISE_STD
    flips = torch.rand(b, v, generator=g) < 0.5
    perms = torch.argsort(torch.rand(b, 3, generator=g), dim=1)
    return AugmentParams(offsets, background, jitter, orders, noise, flips, perms)


def _crop_batch(raw: torch.Tensor, size: int, offsets: torch.Tensor) -> torch.Tensor:
    b, v = raw.shape[:2]
    return crop(raw.flatten(0, 1), size, offsets).unflatten(0, (b, v))  # (b, v, 4, S, S)


def train_pipeline(raw: torch.Tensor, image_size: int, generator: torch.Generator, *,
                   augment: bool = True, random_crop: bool = True) -> torch.Tensor:
    """uint8 RGBA (b, v, 4, C, C) with C = cache_side(image_size) -> float (b, v, 3, S, S) normalised.

    `augment=False` keeps what the reference keeps without augmentation: the (centre) crop,
    the random background and the normalisation.
    """
    b, v, _, side, _ = raw.shape
    p = draw_params(b, v, side, image_size, generator, augment=augment, random_crop=random_crop)
    x = composite(_crop_batch(raw, image_size, p.offsets), p.background)
    if augment:
        x = colour_jitter(x, p.jitter, p.orders)
        x = lighting_noise(x, p.noise)
    x = normalise(x)
    if augment:
        x = permute_channels(flip(x, p.flips), p.perms)
    return x


def eval_pipeline(raw: torch.Tensor, image_size: int, background: int = TEST_BACKGROUND) -> torch.Tensor:
    """uint8 RGBA (b, v, 4, C, C) -> float (b, v, 3, S, S): centre crop, fixed background, normalise."""
    b, v, _, side, _ = raw.shape
    bg = torch.full((b, 3), background / 255.0)
    x = composite(_crop_batch(raw, image_size, centre_offsets(b * v, side, image_size)), bg)
    return normalise(x)


def denormalise(images: torch.Tensor) -> torch.Tensor:
    """Model input (..., 3, H, W) -> displayable [0, 1] (clipped)."""
    return (images * STD + MEAN).clamp(0, 1)
