"""A pre-norm encoder-decoder transformer (Nguyen & Salazar 2019), as LegoFormer uses it (§3.1).

Written out rather than taken from `nn.Transformer` for three reasons the paper needs:
attention weights on request (analysis figures), a key/value cache for the autoregressive
"naive" scheme, and ALBERT-style sharing (one layer instance applied n times). Each attention
block has the same parameters as `nn.MultiheadAttention` (a fused in-projection and an
out-projection), so parameter counts match the reference implementation.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from einops import rearrange
from torch import nn


@dataclass
class KVCache:
    """Keys and values of one attention block, (b, h, t, e) each; grows along t for self-attention."""

    k: torch.Tensor | None = None
    v: torch.Tensor | None = None


class MultiHeadAttention(nn.Module):
    def __init__(self, d_model: int, n_heads: int, dropout: float):
        super().__init__()
        self.d_model, self.n_heads, self.dropout = d_model, n_heads, dropout
        self.in_proj = nn.Linear(d_model, 3 * d_model)  # q, k, v fused, as in nn.MultiheadAttention
        self.out_proj = nn.Linear(d_model, d_model)

    def forward(
        self,
        x: torch.Tensor,
        memory: torch.Tensor | None = None,
        allowed: torch.Tensor | None = None,
        need_weights: bool = False,
        cache: KVCache | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor | None]:
        """Attend from x (b, t, d) to itself, or to `memory` (b, s, d) when given.

        allowed: boolean (t, s), True where a query may attend to a key.
        cache: for self-attention the new keys/values are appended to it; for cross-attention
            (memory given) it holds the memory's keys/values once computed.
        Returns the output (b, t, d) and, if asked, the head-wise weights (b, h, t, s).
        """
        d = self.d_model
        w, b = self.in_proj.weight, self.in_proj.bias
        # one product for self-attention and a split (not slices) of the weight for cross-attention: the
        # backward of a slice fills a zero (3d, d) gradient per slice and adds them (~20% of a CPU training step)
        if memory is None:
            q, k, v = F.linear(x, w, b).chunk(3, dim=-1)  # (b, t, d) each
            k, v = (rearrange(t, "b t (h e) -> b h t e", h=self.n_heads) for t in (k, v))
            if cache is not None:
                if cache.k is not None:
                    k, v = torch.cat([cache.k, k], dim=2), torch.cat([cache.v, v], dim=2)
                cache.k, cache.v = k, v
        else:
            w_q, w_kv = w.split([d, 2 * d])
            b_q, b_kv = b.split([d, 2 * d])
            q = F.linear(x, w_q, b_q)  # (b, t, d)
            if cache is not None and cache.k is not None:
                k, v = cache.k, cache.v  # memory keys/values, computed at the first decoding step
            else:
                k, v = F.linear(memory, w_kv, b_kv).chunk(2, dim=-1)
                k, v = (rearrange(t, "b s (h e) -> b h s e", h=self.n_heads) for t in (k, v))
                if cache is not None:
                    cache.k, cache.v = k, v
        q = rearrange(q, "b t (h e) -> b h t e", h=self.n_heads)
        p = self.dropout if self.training else 0.0
        if need_weights:
            scores = q @ k.transpose(-2, -1) / q.shape[-1] ** 0.5  # (b, h, t, s)
            if allowed is not None:
                scores = scores.masked_fill(~allowed, float("-inf"))
            weights = scores.softmax(dim=-1)
            out = F.dropout(weights, p, self.training) @ v  # (b, h, t, e)
        else:
            weights = None
            out = F.scaled_dot_product_attention(q, k, v, attn_mask=allowed, dropout_p=p)
        out = rearrange(out, "b h t e -> b t (h e)")
        return self.out_proj(out), weights


class FeedForward(nn.Sequential):
    def __init__(self, d_model: int, d_ff: int, dropout: float):
        super().__init__(nn.Linear(d_model, d_ff), nn.ReLU(), nn.Dropout(dropout), nn.Linear(d_ff, d_model),
                         nn.Dropout(dropout))


class EncoderLayer(nn.Module):
    def __init__(self, d_model: int, n_heads: int, d_ff: int, dropout: float, pre_norm: bool = True):
        super().__init__()
        self.self_attn = MultiHeadAttention(d_model, n_heads, dropout)
        self.ff = FeedForward(d_model, d_ff, dropout)
        self.norm_attn, self.norm_ff = nn.LayerNorm(d_model), nn.LayerNorm(d_model)
        self.pre_norm = pre_norm

    def forward(self, x: torch.Tensor, need_weights: bool = False):
        """x: (b, t, d) -> (b, t, d), weights (b, h, t, t) or None. No mask: every token sees every token."""
        if self.pre_norm:
            a, w = self.self_attn(self.norm_attn(x), need_weights=need_weights)
            x = x + a
            return x + self.ff(self.norm_ff(x)), w
        a, w = self.self_attn(x, need_weights=need_weights)
        x = self.norm_attn(x + a)
        return self.norm_ff(x + self.ff(x)), w


class DecoderLayer(nn.Module):
    def __init__(self, d_model: int, n_heads: int, d_ff: int, dropout: float, pre_norm: bool = True):
        super().__init__()
        self.self_attn = MultiHeadAttention(d_model, n_heads, dropout)
        self.cross_attn = MultiHeadAttention(d_model, n_heads, dropout)
        self.ff = FeedForward(d_model, d_ff, dropout)
        self.norm_self, self.norm_cross, self.norm_ff = (nn.LayerNorm(d_model) for _ in range(3))
        self.pre_norm = pre_norm

    def forward(self, x, memory, allowed=None, need_weights=False, cache: tuple[KVCache, KVCache] | None = None):
        """x: (b, t, d) queries, memory: (b, s, d) encoder output -> (b, t, d), (self weights, cross weights)."""
        c_self, c_cross = cache if cache is not None else (None, None)
        if self.pre_norm:
            a, w_self = self.self_attn(self.norm_self(x), allowed=allowed, need_weights=need_weights, cache=c_self)
            x = x + a
            a, w_cross = self.cross_attn(self.norm_cross(x), memory, need_weights=need_weights, cache=c_cross)
            x = x + a
            return x + self.ff(self.norm_ff(x)), (w_self, w_cross)
        a, w_self = self.self_attn(x, allowed=allowed, need_weights=need_weights, cache=c_self)
        x = self.norm_self(x + a)
        a, w_cross = self.cross_attn(x, memory, need_weights=need_weights, cache=c_cross)
        x = self.norm_cross(x + a)
        return self.norm_ff(x + self.ff(x)), (w_self, w_cross)


class _Stack(nn.Module):
    """n applications of a layer: n distinct layers, or one shared layer applied n times (ALBERT)."""

    def __init__(self, make_layer, n_layers: int, shared: bool):
        super().__init__()
        self.n_layers, self.shared = n_layers, shared
        self.layers = nn.ModuleList([make_layer() for _ in range(1 if shared else n_layers)])

    def layer(self, i: int) -> nn.Module:
        return self.layers[0 if self.shared else i]


class Encoder(_Stack):
    def __init__(self, *, d_model: int, n_heads: int, d_ff: int, dropout: float, n_layers: int, shared: bool = False,
                 pre_norm: bool = True):
        super().__init__(lambda: EncoderLayer(d_model, n_heads, d_ff, dropout, pre_norm), n_layers, shared)
        # DETR/reference: the final LayerNorm exists only in pre-norm mode
        self.norm = nn.LayerNorm(d_model) if pre_norm else nn.Identity()

    def forward(self, x: torch.Tensor, need_weights: bool = False):
        """x: (b, t, d) -> (b, t, d) and a list of per-layer weights (b, h, t, t) (empty unless asked)."""
        weights = []
        for i in range(self.n_layers):
            x, w = self.layer(i)(x, need_weights)
            if need_weights:
                weights.append(w)
        return self.norm(x), weights


class Decoder(_Stack):
    def __init__(self, *, d_model: int, n_heads: int, d_ff: int, dropout: float, n_layers: int, shared: bool = False,
                 pre_norm: bool = True):
        super().__init__(lambda: DecoderLayer(d_model, n_heads, d_ff, dropout, pre_norm), n_layers, shared)
        self.norm = nn.LayerNorm(d_model) if pre_norm else nn.Identity()

    def new_cache(self) -> list[tuple[KVCache, KVCache]]:
        """One (self, cross) cache per layer application (shared layers still see distinct inputs)."""
        return [(KVCache(), KVCache()) for _ in range(self.n_layers)]

    def forward(self, x, memory, allowed=None, need_weights=False, cache=None):
        """x: (b, t, d) queries, memory: (b, s, d) -> (b, t, d), self weights [(b, h, t, t)], cross weights [(b, h, t, s)]."""
        w_self, w_cross = [], []
        for i in range(self.n_layers):
            x, (ws, wc) = self.layer(i)(x, memory, allowed, need_weights, None if cache is None else cache[i])
            if need_weights:
                w_self.append(ws)
                w_cross.append(wc)
        return self.norm(x), w_self, w_cross
