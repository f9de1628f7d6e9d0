"""Building blocks shared by the encoder and both decoders."""
from __future__ import annotations

import math

import torch
from torch import nn


class MLP(nn.Sequential):
    def __init__(self, d_in: int, d_hidden: int, d_out: int):
        super().__init__(nn.Linear(d_in, d_hidden), nn.GELU(), nn.Linear(d_hidden, d_out))


class MixerBlock(nn.Module):
    """MLP-Mixer: an MLP across the token axis (time steps or points), then one across channels."""

    def __init__(self, tokens: int, dim: int, expansion: int = 2):
        super().__init__()
        self.norm1, self.norm2 = nn.LayerNorm(dim), nn.LayerNorm(dim)
        self.token_mlp = MLP(tokens, tokens * expansion, tokens)
        self.channel_mlp = MLP(dim, dim * expansion, dim)

    def forward(self, x: torch.Tensor) -> torch.Tensor:  # [..., tokens, dim]
        x = x + self.token_mlp(self.norm1(x).transpose(-1, -2)).transpose(-1, -2)
        return x + self.channel_mlp(self.norm2(x))


class MixerEncoder(nn.Module):
    """[B, N, P, F] sequences -> [B, N, D] by a linear lift, Mixer blocks and a mean over P.

    The Mixer runs at a narrower width than the model (per-point work dominates the CPU cost) and
    is projected up after pooling.
    """

    def __init__(self, points: int, features: int, dim: int, depth: int, inner: int | None = None):
        super().__init__()
        inner = inner or max(32, dim // 2)
        self.lift = nn.Linear(features, inner)
        self.blocks = nn.Sequential(*[MixerBlock(points, inner) for _ in range(depth)])
        self.out = nn.Sequential(nn.LayerNorm(inner), nn.Linear(inner, dim))
        self.norm = nn.LayerNorm(dim)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.norm(self.out(self.blocks(self.lift(x)).mean(dim=-2)))


def timestep_embedding(t: torch.Tensor, dim: int) -> torch.Tensor:
    """Sinusoidal embedding of diffusion time t in [0, 1] (scaled so small t still differ)."""
    half = dim // 2
    freqs = torch.exp(-math.log(10000.0) * torch.arange(half, device=t.device, dtype=torch.float32) / half)
    args = (1000.0 * t.float())[:, None] * freqs[None]
    return torch.cat([torch.cos(args), torch.sin(args)], dim=-1)


def modulate(x: torch.Tensor, shift: torch.Tensor, scale: torch.Tensor) -> torch.Tensor:
    return x * (1.0 + scale[:, None]) + shift[:, None]


class RMSNorm(nn.Module):
    def __init__(self, dim: int, eps: float = 1e-6):
        super().__init__()
        self.weight = nn.Parameter(torch.ones(dim))
        self.eps = eps

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x * torch.rsqrt(x.pow(2).mean(-1, keepdim=True) + self.eps) * self.weight


def attention(q, k, v, key_valid: torch.Tensor | None) -> torch.Tensor:
    """q, k, v: [B, H, N, Dh]; key_valid: [B, Nk] bool (True = attend)."""
    mask = None if key_valid is None else key_valid[:, None, None, :]
    return nn.functional.scaled_dot_product_attention(q, k, v, attn_mask=mask)


def split_heads(x: torch.Tensor, heads: int) -> torch.Tensor:
    b, n, d = x.shape
    return x.view(b, n, heads, d // heads).transpose(1, 2)


def merge_heads(x: torch.Tensor) -> torch.Tensor:
    b, h, n, dh = x.shape
    return x.transpose(1, 2).reshape(b, n, h * dh)
