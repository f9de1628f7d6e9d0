"""The diffusion model: scene encoder + a decoder (DiT or SSDS) predicting x0 of the joint future.

x is [B, agents, future, 4] (x, y, cos, sin per step, normalised); the current state of every agent
is given clean beside it (pinned), never noised.
"""
from __future__ import annotations

from dataclasses import asdict

import torch
from torch import nn

from .dit import DiTDecoder
from .encoder import ModelConfig, SceneEncoder
from .layers import MLP, timestep_embedding
from .ssds import SSDSDecoder


class DiffusionModel(nn.Module):
    def __init__(self, cfg: ModelConfig):
        super().__init__()
        self.cfg = cfg
        d = cfg.dim
        self.encoder = SceneEncoder(cfg)
        self.time = MLP(d, d, d)
        token_in, token_out = cfg.current_features + 4 * cfg.future, 4 * cfg.future
        if cfg.decoder == "dit":
            self.decoder = DiTDecoder(d, cfg.heads, cfg.decoder_depth, token_in, token_out)
        elif cfg.decoder == "ssds":
            self.decoder = SSDSDecoder(d, cfg.heads, cfg.ssds_dual, cfg.decoder_depth - cfg.ssds_dual, token_in,
                                       token_out)
        else:
            raise ValueError(f"unknown decoder {cfg.decoder!r}: dit or ssds")

    def config_dict(self) -> dict:
        return asdict(self.cfg)

    def encode(self, batch: dict[str, torch.Tensor]):
        """Scene context, computed once per plan and reused by every solver step."""
        return self.encoder(batch)

    def denoise(self, context, current: torch.Tensor, agent_valid: torch.Tensor, x_t: torch.Tensor,
                t: torch.Tensor) -> torch.Tensor:
        ctx, ctx_valid, route = context
        B, A = x_t.shape[:2]
        c = self.time(timestep_embedding(t, self.cfg.dim)) + route
        tokens = torch.cat([current, x_t.reshape(B, A, -1)], dim=-1)
        out = self.decoder(tokens, c, agent_valid, ctx, ctx_valid)
        return out.view(B, A, self.cfg.future, 4)

    def forward(self, batch, x_t, t):
        return self.denoise(self.encode(batch), batch["current_n"], batch["agent_mask"].bool(), x_t, t)
