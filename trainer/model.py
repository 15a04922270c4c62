"""The trainer's navigation agent, written the way the trainer writes it (unfolded).

This is the PyTorch reference for `weights/README.md` (sections 1 and 2): the module tree below
produces exactly the `state_dict()` names of the contract. Nothing here is folded or quantised;
`policy-tools quantize` does that from a checkpoint of this module.

    F (P x E) --projector--> f (V)
    x = [f, act(odom_encoder(odom)), action_embedding(prev), act(goal_encoder(goal))]
    h = GRU(x, h);  logits = policy_head(h[-1]);  aux = aux_head(h[-1]);  value = value_head(h[-1])
"""

from __future__ import annotations

import math
from typing import Optional, Tuple

import torch
import torch.nn as nn
import torch.nn.functional as F

# The cosine score's norm floor, `cos(x, y) = x.y / (max(|x|, eps) max(|y|, eps))`.
COSINE_EPS = 1e-8

PAPER_ACTIONS = [[v, float(w)] for v in (0.0, 0.2, 0.4, 0.7) for w in range(-3, 4)]
STOP_ACTION = 3


def activation(name: str) -> nn.Module:
    if name == "relu":
        return nn.ReLU()
    if name == "tanh":
        return nn.Tanh()
    if name == "gelu":
        return nn.GELU()  # erf form (approximate="none")
    if name == "identity":
        return nn.Identity()
    raise ValueError(f"config.activation: unknown activation {name!r}")


# --------------------------------------------------------------------------------------------
# Projectors: (B, P, E) features -> (B, V) visual vector.
# --------------------------------------------------------------------------------------------


class CrossAttentionPooling(nn.Module):
    """CAP: K learned queries cross-attend into the tokens with nn.MultiheadAttention."""

    def __init__(self, embed_dim: int, tokens: int, visual_dim: int, queries: int, heads: int):
        super().__init__()
        if embed_dim % heads != 0:
            raise ValueError(f"projector.heads: {heads} does not divide embed_dim {embed_dim}")
        self.num_queries = queries
        self.queries = nn.Parameter(torch.randn(queries, embed_dim) / math.sqrt(embed_dim))
        self.attention = nn.MultiheadAttention(embed_dim, heads, batch_first=True)
        self.fc = nn.Linear(queries * embed_dim, visual_dim)

    def forward(self, features: torch.Tensor) -> torch.Tensor:
        b = features.shape[0]
        q = self.queries.unsqueeze(0).expand(b, -1, -1)
        pooled, _ = self.attention(q, features, features, need_weights=False)  # (B, K, E)
        return self.fc(pooled.reshape(b, -1))  # query-major


class PureAttentionProjection(nn.Module):
    """PAP: the K attention maps over the P tokens are the representation (no value path)."""

    def __init__(self, embed_dim: int, tokens: int, visual_dim: int, queries: int,
                 score: str = "dot"):
        super().__init__()
        if score not in ("dot", "cosine"):
            raise ValueError(f"projector.score: unknown score {score!r}")
        self.score = score
        self.embed_dim = embed_dim
        self.queries = nn.Parameter(torch.randn(queries, embed_dim) / math.sqrt(embed_dim))
        if score == "dot":
            self.query_proj = nn.Linear(embed_dim, embed_dim)
            self.key_proj = nn.Linear(embed_dim, embed_dim)
        else:
            self.logit_scale = nn.Parameter(torch.tensor(10.0))
        self.fc = nn.Linear(queries * tokens, visual_dim)

    def attention_maps(self, features: torch.Tensor) -> torch.Tensor:
        """(B, P, E) -> (B, K, P), each map a softmax over the tokens."""
        if self.score == "dot":
            q = self.query_proj(self.queries)  # (K, E)
            k = self.key_proj(features)  # (B, P, E)
            scores = torch.matmul(k, q.t()).transpose(1, 2) / math.sqrt(self.embed_dim)
        else:
            q = self.queries / self.queries.norm(dim=-1, keepdim=True).clamp_min(COSINE_EPS)
            k = features / features.norm(dim=-1, keepdim=True).clamp_min(COSINE_EPS)
            scores = self.logit_scale * torch.matmul(k, q.t()).transpose(1, 2)
        return torch.softmax(scores, dim=-1)

    def forward(self, features: torch.Tensor) -> torch.Tensor:
        maps = self.attention_maps(features)
        return self.fc(maps.reshape(maps.shape[0], -1))  # query-major: [a_1 .. a_K]


class LinearPatchwiseReduction(nn.Module):
    """LPR: every token reduced to D values by one shared linear layer."""

    def __init__(self, embed_dim: int, tokens: int, visual_dim: int, dim: int):
        super().__init__()
        self.reduce = nn.Linear(embed_dim, dim)
        self.fc = nn.Linear(tokens * dim, visual_dim)

    def forward(self, features: torch.Tensor) -> torch.Tensor:
        reduced = self.reduce(features)  # (B, P, D)
        return self.fc(reduced.reshape(reduced.shape[0], -1))  # token-major


class PCAProjection(nn.Module):
    """PCA: every token projected on C fixed principal components (buffers, not trained)."""

    def __init__(self, embed_dim: int, tokens: int, visual_dim: int, components: int):
        super().__init__()
        self.register_buffer("mean", torch.zeros(embed_dim))
        self.register_buffer("components", torch.eye(components, embed_dim))
        self.fc = nn.Linear(tokens * components, visual_dim)

    def forward(self, features: torch.Tensor) -> torch.Tensor:
        projected = torch.matmul(features - self.mean, self.components.t())  # (B, P, C)
        return self.fc(projected.reshape(projected.shape[0], -1))  # token-major


class SelfAttentionPooling(nn.Module):
    """SAP: single-head self-attention over the tokens with a narrow value path.

    Every output token attends to every input token, so this projector needs the whole frame.
    """

    def __init__(self, embed_dim: int, tokens: int, visual_dim: int, qk_dim: int,
                 value_dim: int):
        super().__init__()
        self.qk_dim = qk_dim
        self.query = nn.Linear(embed_dim, qk_dim)
        self.key = nn.Linear(embed_dim, qk_dim)
        self.value = nn.Linear(embed_dim, value_dim)
        self.fc = nn.Linear(tokens * value_dim, visual_dim)

    def forward(self, features: torch.Tensor) -> torch.Tensor:
        q = self.query(features)
        k = self.key(features)
        v = self.value(features)
        weights = torch.softmax(torch.matmul(q, k.transpose(1, 2)) / math.sqrt(self.qk_dim), -1)
        pooled = torch.matmul(weights, v)  # (B, P, value_dim)
        return self.fc(pooled.reshape(pooled.shape[0], -1))  # token-major


class LidarCnn(nn.Module):
    """Lidar: a 1D CNN over the 360-degree scan, circular padding (the scan wraps around).

    Input (B, beams, 1) ranges in metres, beam i at angle -pi + (i + 0.5) 2pi / beams in the
    robot frame (x forward, y left), no return = the max range, at the link's precision
    (`link_ranges`). The (B, C, L) output of the last conv is flattened channel-major.
    """

    def __init__(self, embed_dim: int, tokens: int, visual_dim: int, channels: list,
                 kernels: list, strides: list, act: str = "relu"):
        super().__init__()
        if embed_dim != 1:
            raise ValueError(f"embed_dim: a lidar scan has 1 value per beam, not {embed_dim}")
        if not (len(channels) == len(kernels) == len(strides)) or not channels:
            raise ValueError("projector.channels/kernels/strides: equal, non-zero lengths")
        self.convs = nn.ModuleList()
        c_in, length = 1, tokens
        for i, (c_out, k, s) in enumerate(zip(channels, kernels, strides)):
            if k % 2 != 1 or s < 1 or c_out < 1:
                raise ValueError(f"projector layer {i}: kernel {k} must be odd, stride {s} "
                                 f"and channels {c_out} positive")
            if k // 2 > length:
                raise ValueError(f"projector layer {i}: kernel {k} pads more than the "
                                 f"length {length} it wraps (circular padding)")
            self.convs.append(nn.Conv1d(c_in, c_out, k, stride=s, padding=k // 2,
                                        padding_mode="circular"))
            c_in, length = c_out, conv_length(length, k, s)
        self.act = activation(act)
        self.out_length = length
        self.fc = nn.Linear(c_in * length, visual_dim)

    def forward(self, features: torch.Tensor) -> torch.Tensor:
        x = features.transpose(1, 2)  # (B, 1, beams)
        for conv in self.convs:
            x = self.act(conv(x))
        return self.fc(x.flatten(1))  # channel-major


def conv_length(length: int, kernel: int, stride: int) -> int:
    """Output length of a conv with padding kernel // 2 on both sides."""
    return (length + 2 * (kernel // 2) - kernel) // stride + 1


# The link carries ranges as u16 millimetres (firmware-bridge's scan message).
LINK_MAX_RANGE_M = 65.535


def link_ranges(ranges_m: torch.Tensor) -> torch.Tensor:
    """Ranges as the deployed policy sees them: rounded to whole mm, clipped to u16 mm."""
    return (torch.round(ranges_m * 1000.0) / 1000.0).clamp(0.0, LINK_MAX_RANGE_M)


def downsample_scan(ranges_m: torch.Tensor, beams: int) -> torch.Tensor:
    """A sim scan (..., N) to the agent's `beams` (N a multiple of beams): beam i is the
    nearest return of sim beams [f i, f i + f), f = N / beams, whose sector is centred on
    beam i's angle under the same convention. f = 1 is the identity."""
    n = ranges_m.shape[-1]
    if beams < 1 or n % beams != 0:
        raise ValueError(f"scan of {n} beams does not reduce to {beams}")
    return ranges_m.reshape(*ranges_m.shape[:-1], beams, n // beams).amin(dim=-1)


def build_projector(cfg: dict) -> nn.Module:
    p = cfg["projector"]
    kind = p["kind"]
    e, t, v = cfg["embed_dim"], cfg["tokens"], cfg["visual_dim"]
    if kind == "cap":
        return CrossAttentionPooling(e, t, v, p["queries"], p["heads"])
    if kind == "pap":
        return PureAttentionProjection(e, t, v, p["queries"], p.get("score", "dot"))
    if kind == "lpr":
        return LinearPatchwiseReduction(e, t, v, p["dim"])
    if kind == "pca":
        return PCAProjection(e, t, v, p["components"])
    if kind == "sap":
        return SelfAttentionPooling(e, t, v, p["qk_dim"], p["value_dim"])
    if kind == "lidar":
        return LidarCnn(e, t, v, list(p["channels"]), list(p["kernels"]), list(p["strides"]),
                        cfg.get("activation", "relu"))
    raise ValueError(f"projector.kind: unknown kind {kind!r}")


# --------------------------------------------------------------------------------------------
# The agent.
# --------------------------------------------------------------------------------------------


class NavigationAgent(nn.Module):
    def __init__(self, cfg: dict):
        super().__init__()
        self.config = cfg
        self.num_actions = len(cfg["actions"])
        self.hidden_size = cfg["hidden_size"]
        self.num_layers = cfg["num_layers"]
        act = cfg.get("activation", "relu")
        memory_in = cfg["visual_dim"] + cfg["odom_dim"] + cfg["action_embed_dim"] + cfg["goal_dim"]

        self.projector = build_projector(cfg)
        self.odom_encoder = nn.Sequential(nn.Linear(5, cfg["odom_dim"]), activation(act))
        # The last row means "no previous action": episode start and after a reset.
        self.action_embedding = nn.Embedding(self.num_actions + 1, cfg["action_embed_dim"])
        self.goal_encoder = nn.Sequential(nn.Linear(3, cfg["goal_dim"]), activation(act))
        self.memory = nn.GRU(memory_in, self.hidden_size, num_layers=self.num_layers)
        self.policy_head = nn.Linear(self.hidden_size, self.num_actions)
        self.aux_head = nn.Linear(self.hidden_size, 2)
        self.value_head = (nn.Linear(self.hidden_size, 1)
                           if cfg.get("has_value_head", False) else None)

    @property
    def no_action(self) -> int:
        return self.num_actions

    def initial_hidden(self, batch: Optional[int] = None) -> torch.Tensor:
        if batch is None:
            return torch.zeros(self.num_layers, self.hidden_size)
        return torch.zeros(self.num_layers, batch, self.hidden_size)

    def forward(self, features: torch.Tensor, odom: torch.Tensor, prev_action: torch.Tensor,
                goal: torch.Tensor, hidden: torch.Tensor
                ) -> Tuple[torch.Tensor, torch.Tensor, Optional[torch.Tensor], torch.Tensor]:
        """One time step for a batch.

        features (B, P, E) f32, odom (B, 5), prev_action (B,) int64, goal (B, 3),
        hidden (L, B, H) -> logits (B, A), aux (B, 2), value (B, 1) or None, hidden (L, B, H).
        """
        x = torch.cat([
            self.projector(features),
            self.odom_encoder(odom),
            self.action_embedding(prev_action),
            self.goal_encoder(goal),
        ], dim=-1)
        out, new_hidden = self.memory(x.unsqueeze(0), hidden)  # sequence length 1
        top = new_hidden[-1]
        value = self.value_head(top) if self.value_head is not None else None
        return self.policy_head(top), self.aux_head(top), value, new_hidden

    @torch.no_grad()
    def step(self, features: torch.Tensor, odom_input: torch.Tensor, prev_action: int,
             goal_input: torch.Tensor, hidden: torch.Tensor
             ) -> Tuple[torch.Tensor, torch.Tensor, Optional[torch.Tensor], torch.Tensor]:
        """Unbatched step: features (P, E), odom_input (5), goal_input (3), hidden (L, H)
        -> logits (A), aux (2), value (1) or None, new hidden (L, H)."""
        logits, aux, value, new_hidden = self.forward(
            features.unsqueeze(0),
            odom_input.reshape(1, 5),
            torch.tensor([int(prev_action)], dtype=torch.int64),
            goal_input.reshape(1, 3),
            hidden.unsqueeze(1),
        )
        return (logits[0], aux[0], None if value is None else value[0], new_hidden[:, 0])


def build_agent(cfg: dict) -> NavigationAgent:
    return NavigationAgent(cfg).eval()


def make_config(kind: str = "cap", *, tokens: Optional[int] = None,
                embed_dim: Optional[int] = None,
                visual_dim: int = 1024, odom_dim: int = 64, action_embed_dim: int = 32,
                goal_dim: int = 64, hidden_size: int = 1024, num_layers: int = 2,
                activation: str = "relu", has_value_head: bool = True,
                reset_radius: float = 2.0, **projector) -> dict:
    """A config.json dict (weights/README.md section 1). Projector parameters by keyword:
    cap: queries, heads; pap: queries, score; lpr: dim; pca: components; sap: qk_dim, value_dim;
    lidar: channels, kernels, strides (tokens = beams, default 72; embed_dim = 1)."""
    defaults = {
        "cap": {"queries": 4, "heads": 4},
        "pap": {"queries": 4, "score": "dot"},
        "lpr": {"dim": 4},
        "pca": {"components": 8},
        "sap": {"qk_dim": 64, "value_dim": 4},
        "lidar": {"channels": [8, 16, 16], "kernels": [5, 5, 3], "strides": [2, 2, 2]},
    }
    if kind not in defaults:
        raise ValueError(f"projector.kind: unknown kind {kind!r}")
    p = {"kind": kind}
    for key, default in defaults[kind].items():
        p[key] = projector.pop(key, default)
    if projector:
        raise ValueError(f"unknown projector parameters for {kind}: {sorted(projector)}")
    if kind == "lidar":
        p = {k: list(v) if isinstance(v, (list, tuple)) else v for k, v in p.items()}
    if tokens is None:
        tokens = 72 if kind == "lidar" else 256
    if embed_dim is None:
        embed_dim = 1 if kind == "lidar" else 768
    return {
        "projector": p,
        "tokens": tokens, "embed_dim": embed_dim, "visual_dim": visual_dim,
        "odom_dim": odom_dim, "action_embed_dim": action_embed_dim, "goal_dim": goal_dim,
        "hidden_size": hidden_size, "num_layers": num_layers,
        "activation": activation, "has_value_head": has_value_head,
        "reset_radius": reset_radius,
        "actions": [list(a) for a in PAPER_ACTIONS],
    }
