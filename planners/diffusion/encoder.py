"""Scene encoder: per-modality Mixers / MLP, token-type positional embedding, self-attention fusion.

The route is encoded separately (a Mixer over route-lane points, mean over valid lanes): it joins
the diffusion-time embedding as the decoders' conditioning vector.
"""
from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn

from .layers import MLP, MixerEncoder

AGENT, STATIC, LANE, SCENE = 0, 1, 2, 3


@dataclass(frozen=True)
class ModelConfig:
    dim: int = 96
    heads: int = 4
    mixer_depth: int = 2
    fusion_depth: int = 2
    decoder_depth: int = 3
    ssds_dual: int = 2  # SSDS: dual-stream blocks, then decoder_depth - ssds_dual single-stream ones
    decoder: str = "dit"  # dit | ssds
    past_frames: int = 21
    lane_points: int = 20
    agents: int = 11  # ego + predicted neighbours
    future: int = 80
    agent_features: int = 11
    lane_features: int = 12
    static_features: int = 10
    current_features: int = 6  # x, y, cos, sin, vx, vy: unlike Diffusion Planner, the ego's speed is an input


class SceneEncoder(nn.Module):
    def __init__(self, cfg: ModelConfig):
        super().__init__()
        d = cfg.dim
        self.agents = MixerEncoder(cfg.past_frames, cfg.agent_features, d, cfg.mixer_depth)
        self.lanes = MixerEncoder(cfg.lane_points, cfg.lane_features, d, cfg.mixer_depth)
        self.lane_speed = nn.Linear(2, d)
        self.statics = MLP(cfg.static_features, d, d)
        self.pos = MLP(4, d, d)
        self.token_type = nn.Embedding(4, d)
        self.scene_token = nn.Parameter(torch.zeros(1, 1, d))  # always valid: no row is all padding
        layer = nn.TransformerEncoderLayer(d, cfg.heads, 2 * d, dropout=0.0, batch_first=True, norm_first=True)
        self.fusion = nn.TransformerEncoder(layer, cfg.fusion_depth, enable_nested_tensor=False)
        self.norm = nn.LayerNorm(d)
        self.route = MixerEncoder(cfg.lane_points, 4, d, 1)

    def forward(self, b: dict[str, torch.Tensor]) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """-> context tokens [B, K, D], their validity [B, K], route embedding [B, D]."""
        agents, lanes, statics = b["neighbor_agents_past"], b["lanes"], b["static_objects"]
        tok_a = self.agents(agents)
        tok_l = self.lanes(lanes) + self.lane_speed(torch.cat([b["lanes_speed_limit"], b["lanes_has_speed_limit"]], -1))
        tok_s = self.statics(statics)
        # positional embedding from each token's pose (raw ego-frame values kept by the normaliser)
        pos_a = b["agent_pose"]
        pos_l = b["lane_pose"]
        pos_s = b["static_pose"]
        B = agents.shape[0]
        tokens = torch.cat([
            self.scene_token.expand(B, 1, -1) + self.token_type.weight[SCENE],
            tok_a + self.pos(pos_a) + self.token_type.weight[AGENT],
            tok_s + self.pos(pos_s) + self.token_type.weight[STATIC],
            tok_l + self.pos(pos_l) + self.token_type.weight[LANE],
        ], dim=1)
        valid = torch.cat([torch.ones(B, 1, dtype=torch.bool, device=agents.device), b["neighbor_mask"],
                           b["static_mask"], b["lane_mask"]], dim=1)
        tokens = tokens * valid[..., None]
        ctx = self.norm(self.fusion(tokens, src_key_padding_mask=~valid))
        route_tok = self.route(b["route_lanes"][..., :4])
        rmask = b["route_mask"].float()[..., None]
        route = (route_tok * rmask).sum(1) / rmask.sum(1).clamp(min=1.0)
        return ctx, valid, route
