"""DiT decoder: agent tokens with adaLN-Zero self-attention, cross-attention to the scene, MLPs."""
from __future__ import annotations

import torch
from torch import nn

from .layers import MLP, attention, merge_heads, modulate, split_heads


class DiTBlock(nn.Module):
    def __init__(self, dim: int, heads: int):
        super().__init__()
        self.heads = heads
        self.norm1 = nn.LayerNorm(dim, elementwise_affine=False)
        self.qkv = nn.Linear(dim, 3 * dim)
        self.proj = nn.Linear(dim, dim)
        self.norm_c = nn.LayerNorm(dim)
        self.cross = nn.MultiheadAttention(dim, heads, batch_first=True)
        self.norm2 = nn.LayerNorm(dim, elementwise_affine=False)
        self.mlp = MLP(dim, 2 * dim, dim)
        self.ada = nn.Sequential(nn.SiLU(), nn.Linear(dim, 6 * dim))
        nn.init.zeros_(self.ada[1].weight)
        nn.init.zeros_(self.ada[1].bias)

    def forward(self, x, c, agent_valid, ctx, ctx_valid):
        sh1, sc1, g1, sh2, sc2, g2 = self.ada(c).chunk(6, dim=-1)
        q, k, v = (split_heads(t, self.heads) for t in self.qkv(modulate(self.norm1(x), sh1, sc1)).chunk(3, -1))
        x = x + g1[:, None] * self.proj(merge_heads(attention(q, k, v, agent_valid)))
        x = x + self.cross(self.norm_c(x), ctx, ctx, key_padding_mask=~ctx_valid, need_weights=False)[0]
        return x + g2[:, None] * self.mlp(modulate(self.norm2(x), sh2, sc2))


class FinalLayer(nn.Module):
    def __init__(self, dim: int, out: int):
        super().__init__()
        self.norm = nn.LayerNorm(dim, elementwise_affine=False)
        self.ada = nn.Sequential(nn.SiLU(), nn.Linear(dim, 2 * dim))
        self.out = nn.Linear(dim, out)
        for m in (self.ada[1], self.out):
            nn.init.zeros_(m.weight)
            nn.init.zeros_(m.bias)

    def forward(self, x, c):
        shift, scale = self.ada(c).chunk(2, dim=-1)
        return self.out(modulate(self.norm(x), shift, scale))


class DiTDecoder(nn.Module):
    def __init__(self, dim: int, heads: int, depth: int, token_in: int, token_out: int):
        super().__init__()
        self.embed = MLP(token_in, dim, dim)
        self.agent_type = nn.Embedding(2, dim)  # ego / neighbour
        self.blocks = nn.ModuleList([DiTBlock(dim, heads) for _ in range(depth)])
        self.final = FinalLayer(dim, token_out)

    def forward(self, tokens, c, agent_valid, ctx, ctx_valid):
        kind = torch.ones(tokens.shape[:2], dtype=torch.long, device=tokens.device)
        kind[:, 0] = 0
        x = self.embed(tokens) + self.agent_type(kind)
        for blk in self.blocks:
            x = blk(x, c, agent_valid, ctx, ctx_valid)
        return self.final(x, c)
