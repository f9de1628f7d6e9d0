"""Per-plan denoiser for the DiT decoder: the same kernels as DiffusionModel.denoise, fewer of them.

A plan calls the denoiser 11-21 times on one scene. The model's own forward rebuilds, every call, what
is fixed for the plan: the cross-attention keys and values of the scene tokens (the largest matmul of a
call), the float key-padding mask, the agent-type embedding, the time embedding of each solver time; and
each nn.Module / nn.MultiheadAttention call adds tens of microseconds of Python checks. Here those are
computed once per plan and the rest calls the same aten ops in the same order on the same shapes, so
the output is bit-identical to the model's (tests/test_guidance_fast.py checks torch.equal) - which is
what the closed-loop pins (tests/test_refactor_pin.py) need: a 1e-7 relative change in one plan moves a
15 s run's score by 2e-5.

SSDS models (and anything else) fall back to DiffusionModel.denoise on torch. Where ONNX Runtime runs the
model (runtime.py: the same numbers to float rounding, 2-2.5x faster again; both decoders), encode and
plan_denoiser hand over to it; this torch path is then the fallback and, with SUMO_BRIDGE_RUNTIME=torch, the
pinned reference.
"""
from __future__ import annotations

from contextlib import contextmanager
from dataclasses import dataclass
from typing import Callable

import torch
import torch.nn.functional as F

from . import runtime
from .dit import DiTBlock, DiTDecoder
from .layers import merge_heads, modulate, split_heads, timestep_embedding
from .model import DiffusionModel

Denoiser = Callable[[torch.Tensor, float], torch.Tensor]


@dataclass
class _Cross:
    """One block's cross-attention inputs fixed for the plan: keys, values [B, H, S, Dh], float mask."""

    k: torch.Tensor
    v: torch.Tensor
    mask: torch.Tensor  # [B, H, 1, S]: 0 where valid, -inf where padding (as nn.MultiheadAttention builds it)


def _cross_cache(blk: DiTBlock, ctx: torch.Tensor, ctx_valid: torch.Tensor) -> _Cross:
    """Keys, values and mask of nn.MultiheadAttention(x, ctx, ctx) that do not depend on x (its packed path)."""
    mha = blk.cross
    E, H = mha.embed_dim, mha.num_heads
    B, S = ctx.shape[:2]
    key = ctx.transpose(1, 0)  # [S, B, E]: batch_first inputs are transposed first
    _, w_kv = mha.in_proj_weight.split([E, 2 * E])
    _, b_kv = mha.in_proj_bias.split([E, 2 * E])
    kv = F.linear(key, w_kv, b_kv).unflatten(-1, (2, E)).unsqueeze(0).transpose(0, -2).squeeze(-2).contiguous()
    k = kv[0].view(S, B * H, E // H).transpose(0, 1).view(B, H, S, E // H)
    v = kv[1].view(S, B * H, E // H).transpose(0, 1).view(B, H, S, E // H)
    pad = torch.zeros_like(ctx_valid, dtype=ctx.dtype).masked_fill_(~ctx_valid, float("-inf"))
    mask = pad.view(B, 1, 1, S).expand(-1, H, -1, -1).reshape(B * H, 1, S).view(B, H, -1, S)
    return _Cross(k, v, mask)


def _cross(blk: DiTBlock, x: torch.Tensor, cache: _Cross) -> torch.Tensor:
    """nn.MultiheadAttention(x, ctx, ctx, key_padding_mask)[0] for batch_first x [B, L, E], from the cache."""
    mha = blk.cross
    E, H = mha.embed_dim, mha.num_heads
    B, L = x.shape[:2]
    q = F.linear(x.transpose(1, 0), mha.in_proj_weight[:E], mha.in_proj_bias[:E])  # [L, B, E]
    q = q.view(L, B * H, E // H).transpose(0, 1).view(B, H, L, E // H)
    out = F.scaled_dot_product_attention(q, cache.k, cache.v, cache.mask, 0.0, False)
    out = out.permute(2, 0, 1, 3).reshape(B * L, E)
    out = F.linear(out, mha.out_proj.weight, mha.out_proj.bias).view(L, B, E)
    return out.transpose(1, 0)


def _block(blk: DiTBlock, x, c, agent_valid, cache: _Cross) -> torch.Tensor:
    """DiTBlock.forward with the cross-attention from the cache and the module calls unrolled."""
    sh1, sc1, g1, sh2, sc2, g2 = F.linear(F.silu(c), blk.ada[1].weight, blk.ada[1].bias).chunk(6, dim=-1)
    h = modulate(F.layer_norm(x, blk.norm1.normalized_shape, None, None, blk.norm1.eps), sh1, sc1)
    q, k, v = (split_heads(t, blk.heads) for t in F.linear(h, blk.qkv.weight, blk.qkv.bias).chunk(3, -1))
    mask = agent_valid[:, None, None, :]
    att = merge_heads(F.scaled_dot_product_attention(q, k, v, attn_mask=mask))
    x = x + g1[:, None] * F.linear(att, blk.proj.weight, blk.proj.bias)
    nc = blk.norm_c
    x = x + _cross(blk, F.layer_norm(x, nc.normalized_shape, nc.weight, nc.bias, nc.eps), cache)
    h = modulate(F.layer_norm(x, blk.norm2.normalized_shape, None, None, blk.norm2.eps), sh2, sc2)
    return x + g2[:, None] * _mlp(blk.mlp, h)


def _mlp(mlp, x: torch.Tensor) -> torch.Tensor:
    """layers.MLP (Linear, GELU, Linear) without three module calls."""
    return F.linear(F.gelu(F.linear(x, mlp[0].weight, mlp[0].bias)), mlp[2].weight, mlp[2].bias)


class PlanDenoiser:
    """denoise(x_t, t) -> x0 for one encoded scene of a DiT model; call it like the model's denoise."""

    def __init__(self, model: DiffusionModel, context, current: torch.Tensor, agent_valid: torch.Tensor):
        self.model, self.dec = model, model.decoder
        ctx, ctx_valid, self.route = context
        self.current, self.agent_valid = current, agent_valid
        self.cross = [_cross_cache(blk, ctx, ctx_valid) for blk in self.dec.blocks]
        kind = torch.ones(current.shape[:2], dtype=torch.long, device=current.device)
        kind[:, 0] = 0
        self.type_emb = self.dec.agent_type(kind)
        self._time: dict[tuple[float, int], torch.Tensor] = {}

    def time_embedding(self, t: float, B: int) -> torch.Tensor:
        """model.time(timestep_embedding(t)): the same few solver times every plan, so computed once each."""
        key = (float(t), B)
        if key not in self._time:
            self._time[key] = _mlp(self.model.time, timestep_embedding(torch.full((B,), float(t)), self.model.cfg.dim))
        return self._time[key]

    def __call__(self, x_t: torch.Tensor, t: float) -> torch.Tensor:
        B, A = x_t.shape[:2]
        cfg, dec = self.model.cfg, self.dec
        c = self.time_embedding(t, B) + self.route
        tokens = torch.cat([self.current, x_t.reshape(B, A, -1)], dim=-1)
        x = _mlp(dec.embed, tokens) + self.type_emb
        for blk, cache in zip(dec.blocks, self.cross):
            x = _block(blk, x, c, self.agent_valid, cache)
        fin = dec.final
        shift, scale = F.linear(F.silu(c), fin.ada[1].weight, fin.ada[1].bias).chunk(2, dim=-1)
        x = modulate(F.layer_norm(x, fin.norm.normalized_shape, None, None, fin.norm.eps), shift, scale)
        return F.linear(x, fin.out.weight, fin.out.bias).view(B, A, cfg.future, 4)


@contextmanager
def _unfused_attention():
    """Encoder layers on their unfused path (the one they take under autograd), without autograd's cost."""
    was = torch.backends.mha.get_fastpath_enabled()
    torch.backends.mha.set_fastpath_enabled(False)
    try:
        yield
    finally:
        torch.backends.mha.set_fastpath_enabled(was)


def encode(model: DiffusionModel, batch: dict, fused: bool = True):
    """model.encode without autograd: on ONNX Runtime where it runs (runtime.py), else torch. On torch,
    fused=False gives the numbers of an encode under autograd (the guided samplers encoded that way: the
    fused attention kernel differs from the unfused one by ~1e-6)."""
    if runtime.enabled(model):
        ctx = runtime.encode(model, batch)
        if ctx is not None:
            return ctx
    with torch.no_grad():
        if fused:
            return model.encode(batch)
        with _unfused_attention():
            return model.encode(batch)


def plan_denoiser(model: DiffusionModel, context, current: torch.Tensor, agent_valid: torch.Tensor,
                  exact: bool = False) -> Denoiser:
    """The fastest denoiser: ONNX Runtime where it runs (runtime.py: the model's numbers to float rounding),
    else PlanDenoiser (DiT: the model's numbers bit for bit); `exact`: the model's own forward.

    `current`, `agent_valid` are the batch's, already expanded to the sample batch size.
    """
    if not exact and runtime.enabled(model):
        fast = runtime.denoiser(model, context, current, agent_valid)
        if fast is not None:
            return fast
    if exact or not isinstance(model.decoder, DiTDecoder) or model.training:
        return lambda x, t: model.denoise(context, current, agent_valid, x, torch.full((x.shape[0],), float(t)))
    return PlanDenoiser(model, context, current, agent_valid)
