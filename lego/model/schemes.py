"""Decoding schemes (§3.1 "Output" and §3.2): what the decoder is asked and how its outputs become a grid.

  lego        n learned queries -> three sigmoid vectors z, y, x each; P = min(1, sum_q z (x) y (x) x)
  naive_nar   one learned query per 3D patch of side p = vox_patch ((n/p)^3 of them: 512 at the paper's p = 4),
              all decoded in parallel -> sigmoid(Linear -> p^3)
  naive_full  a single learned query -> sigmoid(Linear -> 32^3)
  naive       the (n/p)^3 patches predicted one after another (causal mask, teacher forcing in training,
              a key/value cache at inference)

Every scheme exposes `run(decoder, memory, target=None, need_weights=False, for_loss=False)` and returns
(outputs, decoder self-attention weights, decoder-to-encoder weights); for_loss=True may leave out outputs
the training loss does not read (scheme "lego": the clipped "volume"). The decoder's output tokens
are `h` (b, q, d); the paper's letters z, y, x are kept for the three factors.
"""

from __future__ import annotations

import torch
from einops import rearrange
from torch import nn

from lego.base.config import SCHEMES, LegoConfig
from lego.base.errors import ConfigError
from lego.model.positional import sincos_1d
from lego.model.transformer import Decoder


def compose_volume(z: torch.Tensor, y: torch.Tensor, x: torch.Tensor, clip: bool = True) -> torch.Tensor:
    """Sum of rank-1 parts, (b, q, n) x 3 -> (b, n, n, n), without materialising (b, q, n, n, n)."""
    volume = torch.einsum("bqi,bqj,bqk->bijk", z, y, x)
    return volume.clamp_max(1.0) if clip else volume


def part_volumes(z: torch.Tensor, y: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
    """Each query's part on its own, (b, q, n) x 3 -> (b, q, n, n, n). For figures only: it is q times larger."""
    return torch.einsum("bqi,bqj,bqk->bqijk", z, y, x)


def patches_to_volume(patches: torch.Tensor, n_vox: int, patch: int) -> torch.Tensor:
    """(b, (n/p)^3, p^3) in raster order -> (b, n, n, n)."""
    g = n_vox // patch
    return rearrange(patches, "b (gz gy gx) (z y x) -> b (gz z) (gy y) (gx x)", gz=g, gy=g, gx=g, z=patch, y=patch)


def volume_to_patches(volume: torch.Tensor, patch: int) -> torch.Tensor:
    """(b, n, n, n) -> (b, (n/p)^3, p^3), the inverse of `patches_to_volume`."""
    return rearrange(volume, "b (gz z) (gy y) (gx x) -> b (gz gy gx) (z y x)", z=patch, y=patch, x=patch)


def no_self_mask(n: int) -> torch.Tensor:
    """(n, n) boolean, True where query i may attend to query j: everywhere except j == i (§3.1)."""
    return ~torch.eye(n, dtype=torch.bool, device="cpu")  # on the CPU under `meta_model` too (positional.sincos_1d)


def causal_mask(n: int) -> torch.Tensor:
    """(n, n) boolean, True where position i may attend to position j <= i."""
    return torch.ones(n, n, dtype=torch.bool, device="cpu").tril()  # as no_self_mask


class ParallelScheme(nn.Module):
    """Learned queries (+ 1D sin-cos encoding, §3.1), decoded in one non-autoregressive pass."""

    def __init__(self, cfg: LegoConfig, n_queries: int, masked: bool):
        super().__init__()
        self.cfg = cfg
        init = torch.randn if cfg.query_init == "normal" else torch.rand  # paper: N(0, 1); public code: U[0, 1)
        self.queries = nn.Parameter(init(n_queries, cfg.d_model))  # (q, d)
        self.register_buffer("query_pos", sincos_1d(n_queries, cfg.d_model), persistent=False)  # (q, d)
        self.register_buffer("allowed", no_self_mask(n_queries) if masked else None, persistent=False)

    def decoder_inputs(self, batch: int) -> torch.Tensor:
        return (self.queries + self.query_pos).expand(batch, -1, -1)  # (b, q, d)

    def run(self, decoder: Decoder, memory: torch.Tensor, target=None, need_weights: bool = False,
            for_loss: bool = False):
        h, w_self, w_cross = decoder(self.decoder_inputs(memory.shape[0]), memory, self.allowed, need_weights)
        return self.output(h, for_loss=for_loss), w_self, w_cross

    def output(self, h: torch.Tensor, for_loss: bool = False) -> dict:
        """Decoder output tokens h (b, q, d) -> the output dict."""
        raise NotImplementedError


class LegoScheme(ParallelScheme):
    """§3.1: each query -> FC_{z,y,x} + sigmoid -> one rank-1 part; the parts are summed and clipped."""

    def __init__(self, cfg: LegoConfig):
        if cfg.decoder_mask == "no_self" and cfg.n_queries < 2:
            raise ConfigError(f"config field n_queries={cfg.n_queries}: expected at least 2 with decoder_mask=no_self "
                              "(a single query masked from itself has nothing to attend to)")
        super().__init__(cfg, cfg.n_queries, masked=cfg.decoder_mask == "no_self")
        self.to_z, self.to_y, self.to_x = (nn.Linear(cfg.d_model, cfg.n_vox) for _ in range(3))
        for lin in (self.to_z, self.to_y, self.to_x):
            nn.init.xavier_uniform_(lin.weight)  # as the reference implementation
            if cfg.factor_bias_init:  # start with small parts, so that fewer voxels begin clipped (no gradient)
                nn.init.constant_(lin.bias, cfg.factor_bias_init)

    def output(self, h: torch.Tensor, for_loss: bool = False) -> dict:
        z, y, x = self.to_z(h).sigmoid(), self.to_y(h).sigmoid(), self.to_x(h).sigmoid()  # (b, q, n) each, §3.1
        volume_sum = compose_volume(z, y, x, clip=False)  # (b, n, n, n)
        out = {}
        if not (for_loss and self.cfg.clip_output):  # the loss reads volume_sum: a training step skips the clip's pass
            out["volume"] = volume_sum.clamp_max(1.0) if self.cfg.clip_output else volume_sum
        out["factors"] = {"z": z, "y": y, "x": x}
        if self.cfg.clip_output:  # the loss's input (lego.compute.losses.clipped_mse_loss)
            out["volume_sum"] = volume_sum
        return out


class NaiveNARScheme(ParallelScheme):
    """§3.2 Naive-nAR: one learned query per 3D patch, all patches in parallel."""

    def __init__(self, cfg: LegoConfig):
        super().__init__(cfg, cfg.n_patches_3d, masked=cfg.decoder_mask == "no_self")
        self.to_patch = nn.Linear(cfg.d_model, cfg.vox_patch**3)

    def output(self, h: torch.Tensor, for_loss: bool = False) -> dict:
        patches = self.to_patch(h).sigmoid()  # (b, (n/p)^3, p^3)
        return {"volume": patches_to_volume(patches, self.cfg.n_vox, self.cfg.vox_patch), "patches": patches}


class NaiveFullScheme(ParallelScheme):
    """§3.2 Naive-Full: one learned query predicts the whole grid (no mask: it is alone)."""

    def __init__(self, cfg: LegoConfig):
        super().__init__(cfg, 1, masked=False)
        self.to_grid = nn.Linear(cfg.d_model, cfg.n_vox**3)

    def output(self, h: torch.Tensor, for_loss: bool = False) -> dict:
        n = self.cfg.n_vox
        return {"volume": self.to_grid(h[:, 0]).sigmoid().view(-1, n, n, n)}  # (b, n, n, n)


class NaiveARScheme(nn.Module):
    """§3.2 Naive: Y_i = D(E, P_0..i-1), P_i = sigmoid(FC(Y_i)); patches in raster order."""

    def __init__(self, cfg: LegoConfig):
        super().__init__()
        self.cfg = cfg
        n, d, p3 = cfg.n_patches_3d, cfg.d_model, cfg.vox_patch**3
        self.start = nn.Parameter(torch.randn(d))  # input of the first step
        self.embed_patch = nn.Linear(p3, d)  # previous patch -> next input token
        self.to_patch = nn.Linear(d, p3)
        self.register_buffer("pos", sincos_1d(n, d), persistent=False)  # (n, d)
        self.register_buffer("allowed", causal_mask(n), persistent=False)

    def _inputs(self, previous: torch.Tensor) -> torch.Tensor:
        """previous patches (b, i, p^3) -> decoder inputs for steps 0..i (b, i+1, d)."""
        start = self.start.expand(previous.shape[0], 1, -1)
        tokens = torch.cat([start, self.embed_patch(previous)], dim=1)
        return tokens + self.pos[: tokens.shape[1]]

    def _output(self, patches: torch.Tensor) -> dict:
        return {"volume": patches_to_volume(patches, self.cfg.n_vox, self.cfg.vox_patch), "patches": patches}

    def run(self, decoder: Decoder, memory: torch.Tensor, target=None, need_weights: bool = False,
            for_loss: bool = False):
        if target is not None:  # teacher forcing: all steps in one causal pass
            truth = volume_to_patches(target.to(memory.dtype), self.cfg.vox_patch)  # (b, n, p^3)
            h, w_self, w_cross = decoder(self._inputs(truth[:, :-1]), memory, self.allowed, need_weights)
            return self._output(self.to_patch(h).sigmoid()), w_self, w_cross
        if need_weights:
            raise ConfigError("scheme=naive: attention maps are only collected with teacher forcing (pass a target)")
        return self._output(self.generate(decoder, memory)), [], []

    @torch.no_grad()
    def generate(self, decoder: Decoder, memory: torch.Tensor, use_cache: bool = True) -> torch.Tensor:
        """Decode the patches one by one -> (b, n, p^3).

        With the cache each step feeds only its new token and reuses the past keys/values;
        without it every step re-runs the whole prefix (same result, quadratic cost).
        """
        b, n = memory.shape[0], self.cfg.n_patches_3d
        patches = memory.new_zeros(b, 0, self.cfg.vox_patch**3)
        cache = decoder.new_cache() if use_cache else None
        for i in range(n):
            if use_cache:
                prev = self.start.expand(b, -1) if i == 0 else self.embed_patch(patches[:, -1])
                h, _, _ = decoder((prev + self.pos[i])[:, None], memory, None, False, cache)  # (b, 1, d)
            else:
                h, _, _ = decoder(self._inputs(patches), memory, self.allowed[: i + 1, : i + 1])
                h = h[:, -1:]
            patches = torch.cat([patches, self.to_patch(h).sigmoid()], dim=1)  # (b, i + 1, p^3)
        return patches


SCHEME_CLASSES = {"lego": LegoScheme, "naive": NaiveARScheme, "naive_nar": NaiveNARScheme,
                  "naive_full": NaiveFullScheme}
assert tuple(SCHEME_CLASSES) == SCHEMES  # the names live in lego.base.config.SCHEMES


def build_scheme(cfg: LegoConfig) -> nn.Module:
    return SCHEME_CLASSES[cfg.scheme](cfg)
