"""SSDS decoder (the paper's): dual-stream blocks, then single-stream blocks
(MMDiT-style, as in Stable Diffusion 3 and FLUX).

Dual-stream: trajectory and context tokens keep their own modulation, QKV (RMS-normed q, k), output
projection and MLP, but attend jointly in ONE attention over both. Single-stream: shared weights over
the concatenation, one linear to [qkv | mlp-in], attention and MLP in parallel, one gated residual.
Every shift, scale and gate is conditioned on route + time.
"""
from __future__ import annotations

import torch
from torch import nn

from .dit import FinalLayer
from .layers import MLP, RMSNorm, attention, merge_heads, modulate, split_heads


class _Stream(nn.Module):
    """One stream's private weights in a dual-stream block."""

    def __init__(self, dim: int, heads: int):
        super().__init__()
        self.norm1 = nn.LayerNorm(dim, elementwise_affine=False)
        self.qkv = nn.Linear(dim, 3 * dim)
        self.q_norm, self.k_norm = RMSNorm(dim // heads), RMSNorm(dim // heads)
        self.proj = nn.Linear(dim, dim)
        self.norm2 = nn.LayerNorm(dim, elementwise_affine=False)
        self.mlp = MLP(dim, 2 * dim, dim)
        self.ada = nn.Sequential(nn.SiLU(), nn.Linear(dim, 6 * dim))
        nn.init.zeros_(self.ada[1].weight)
        nn.init.zeros_(self.ada[1].bias)


class DualStreamBlock(nn.Module):
    def __init__(self, dim: int, heads: int):
        super().__init__()
        self.heads = heads
        self.traj, self.ctx = _Stream(dim, heads), _Stream(dim, heads)

    def forward(self, x, y, c, x_valid, y_valid):
        mods = [s.ada(c).chunk(6, dim=-1) for s in (self.traj, self.ctx)]
        qkv = []
        for s, h, (sh1, sc1, *_rest) in zip((self.traj, self.ctx), (x, y), mods):
            q, k, v = (split_heads(t, self.heads) for t in s.qkv(modulate(s.norm1(h), sh1, sc1)).chunk(3, -1))
            qkv.append((s.q_norm(q), s.k_norm(k), v))
        q, k, v = (torch.cat([a, b], dim=2) for a, b in zip(*qkv))
        out = merge_heads(attention(q, k, v, torch.cat([x_valid, y_valid], dim=1)))
        outs = out.split([x.shape[1], y.shape[1]], dim=1)
        new = []
        for s, h, o, (_sh1, _sc1, g1, sh2, sc2, g2) in zip((self.traj, self.ctx), (x, y), outs, mods):
            h = h + g1[:, None] * s.proj(o)
            new.append(h + g2[:, None] * s.mlp(modulate(s.norm2(h), sh2, sc2)))
        return new[0], new[1]


class SingleStreamBlock(nn.Module):
    def __init__(self, dim: int, heads: int):
        super().__init__()
        self.heads, self.dim = heads, dim
        self.norm = nn.LayerNorm(dim, elementwise_affine=False)
        self.lin1 = nn.Linear(dim, 3 * dim + 2 * dim)
        self.q_norm, self.k_norm = RMSNorm(dim // heads), RMSNorm(dim // heads)
        self.act = nn.GELU()
        self.lin2 = nn.Linear(dim + 2 * dim, dim)
        self.ada = nn.Sequential(nn.SiLU(), nn.Linear(dim, 3 * dim))
        nn.init.zeros_(self.ada[1].weight)
        nn.init.zeros_(self.ada[1].bias)

    def forward(self, h, c, valid):
        shift, scale, gate = self.ada(c).chunk(3, dim=-1)
        qkv, mlp_in = self.lin1(modulate(self.norm(h), shift, scale)).split([3 * self.dim, 2 * self.dim], -1)
        q, k, v = (split_heads(t, self.heads) for t in qkv.chunk(3, -1))
        att = merge_heads(attention(self.q_norm(q), self.k_norm(k), v, valid))
        return h + gate[:, None] * self.lin2(torch.cat([att, self.act(mlp_in)], dim=-1))


class SSDSDecoder(nn.Module):
    def __init__(self, dim: int, heads: int, dual: int, single: int, token_in: int, token_out: int):
        super().__init__()
        self.embed = MLP(token_in, dim, dim)
        self.agent_type = nn.Embedding(2, dim)
        self.ctx_in = nn.Linear(dim, dim)
        self.dual = nn.ModuleList([DualStreamBlock(dim, heads) for _ in range(dual)])
        self.single = nn.ModuleList([SingleStreamBlock(dim, heads) for _ in range(single)])
        self.final = FinalLayer(dim, token_out)

    def forward(self, tokens, c, agent_valid, ctx, ctx_valid):
        kind = torch.ones(tokens.shape[:2], dtype=torch.long, device=tokens.device)
        kind[:, 0] = 0
        x, y = self.embed(tokens) + self.agent_type(kind), self.ctx_in(ctx)
        for blk in self.dual:
            x, y = blk(x, y, c, agent_valid, ctx_valid)
        h = torch.cat([x, y], dim=1)
        valid = torch.cat([agent_valid, ctx_valid], dim=1)
        for blk in self.single:
            h = blk(h, c, valid)
        return self.final(h[:, : x.shape[1]], c)
