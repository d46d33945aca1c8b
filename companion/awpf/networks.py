"""Actor and critic of the DDPG path follower (importable without the trainer; torch only).

Architecture (the paper gives none; Skyweave's documented choice):

* input features: a fixed (not trained) map of each UAV's normalised 13-vector
  (:mod:`companion.awpf.observation`) to 10 translation-invariant numbers: chi, gamma, the
  velocity (3), e_d, e_v and the VFT offset ``(u_ie - u_i) / REL_SCALE_M`` (3). The observation
  stays the paper's 13-vector; the map only re-expresses its position parts as their
  difference and drops the absolute position, on which a path-following law must not depend.
  Measured reason: with the raw 13 inputs (absolute positions scaled by 1000 m) DDPG did not
  reach metre accuracy in the 200-episode budget - a 1 m error is a 0.001 change of an input,
  and the absolute positions drift over an episode as nuisance inputs;
* two hidden layers of 256 ReLU units (``hidden=(256, 256)``);
* actor: ``tanh`` output scaled to the action bounds ``[act_low, act_high]`` (stored as
  buffers so a saved state dict is self-contained); critic: ``Q(s, a)`` with the action
  divided by the action half-range.
"""

from __future__ import annotations

import torch
from torch import nn

from companion.awpf.observation import OBS_CHI, OBS_DIM, OBS_ED, OBS_EV, OBS_POS, OBS_VEL, OBS_VFT, POS_SCALE_M

#: Scale of the relative VFT offset feature, m.
REL_SCALE_M: float = 20.0


def features(obs: torch.Tensor) -> torch.Tensor:
    """``[B, 13 P]`` observations -> ``[B, 10 P]`` translation-invariant features (see module doc)."""
    if obs.shape[-1] % OBS_DIM:
        raise ValueError(f"features: last axis {obs.shape[-1]} is not a multiple of {OBS_DIM}")
    blocks = obs.reshape(*obs.shape[:-1], -1, OBS_DIM)
    rel = (blocks[..., OBS_VFT] - blocks[..., OBS_POS]) * (POS_SCALE_M / REL_SCALE_M)
    return torch.cat([blocks[..., OBS_CHI:OBS_VEL.stop], blocks[..., OBS_ED:OBS_EV + 1], rel],
                     dim=-1).reshape(*obs.shape[:-1], -1)


#: Features per UAV block.
FEATURES_PER_UAV: int = 10


def feature_dim(obs_dim: int) -> int:
    return obs_dim // OBS_DIM * FEATURES_PER_UAV


def mlp(n_in: int, n_out: int, hidden: tuple[int, ...]) -> nn.Sequential:
    layers: list[nn.Module] = []
    d = n_in
    for h in hidden:
        layers += [nn.Linear(d, h), nn.ReLU()]
        d = h
    layers.append(nn.Linear(d, n_out))
    return nn.Sequential(*layers)


class Actor(nn.Module):
    """Deterministic policy ``a = mu(s)``: ``[B, obs_dim] -> [B, act_dim]`` in action units (m/s)."""

    def __init__(self, obs_dim: int, act_dim: int, act_low, act_high, hidden=(256, 256)) -> None:
        super().__init__()
        self.obs_dim, self.act_dim, self.hidden = int(obs_dim), int(act_dim), tuple(int(h) for h in hidden)
        self.net = mlp(feature_dim(obs_dim), act_dim, self.hidden)
        low = torch.as_tensor(act_low, dtype=torch.float32).reshape(act_dim)
        high = torch.as_tensor(act_high, dtype=torch.float32).reshape(act_dim)
        self.register_buffer("act_mid", (high + low) / 2)
        self.register_buffer("act_half", (high - low) / 2)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return self.act_mid + self.act_half * torch.tanh(self.net(features(obs)))


class Critic(nn.Module):
    """Action value ``Q(s, a)``: ``[B, obs_dim], [B, act_dim] -> [B, 1]``."""

    def __init__(self, obs_dim: int, act_dim: int, act_low, act_high, hidden=(256, 256)) -> None:
        super().__init__()
        self.net = mlp(feature_dim(obs_dim) + act_dim, 1, tuple(hidden))
        low = torch.as_tensor(act_low, dtype=torch.float32).reshape(act_dim)
        high = torch.as_tensor(act_high, dtype=torch.float32).reshape(act_dim)
        self.register_buffer("act_mid", (high + low) / 2)
        self.register_buffer("act_half", (high - low) / 2)

    def forward(self, obs: torch.Tensor, act: torch.Tensor) -> torch.Tensor:
        a = (act - self.act_mid) / self.act_half
        return self.net(torch.cat([features(obs), a], dim=-1))
