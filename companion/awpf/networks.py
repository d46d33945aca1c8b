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
* ReLU hidden layers (``hidden``; the trainer uses 128-128);
* actor: ``tanh`` output scaled to the action bounds ``[act_low, act_high]`` (stored as
  buffers so a saved state dict is self-contained); critic: ``Q(s, a)`` with the action
  divided by the action half-range.
"""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

from companion.awpf.observation import (OBS_CHI, OBS_DIM, OBS_ED, OBS_EV, OBS_POS, OBS_VEL, OBS_VFT, POS_SCALE_M,
                                        VEL_SCALE_MPS)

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


def _block_velocity(obs: torch.Tensor) -> torch.Tensor:
    """``[B, 13 P]`` observations -> ``[B, 3 P]`` each UAV's own velocity, m/s (observation velocity slot)."""
    blocks = obs.reshape(*obs.shape[:-1], -1, OBS_DIM)
    return (blocks[..., OBS_VEL] * VEL_SCALE_MPS).reshape(*obs.shape[:-1], -1)


def _block_reach(obs: torch.Tensor, horizon_s: float) -> torch.Tensor:
    """``[B, 13 P]`` -> ``[B, 3 P]``: the velocity that reaches the observed VFT slot in ``horizon_s``,
    ``(u_ie(t + L) - u) / horizon_s``, m/s."""
    blocks = obs.reshape(*obs.shape[:-1], -1, OBS_DIM)
    return ((blocks[..., OBS_VFT] - blocks[..., OBS_POS]) * (POS_SCALE_M / horizon_s)).reshape(*obs.shape[:-1], -1)


#: Bases of a residual actor (see :class:`Actor`).
RESIDUAL_BASES: tuple[str, ...] = ("velocity", "reach")


def residual_base(obs: torch.Tensor, base: str, horizon_s: float) -> torch.Tensor:
    """The command a residual actor adds its residual to, ``[B, 3 P]`` m/s (see :class:`Actor`)."""
    if base == "velocity":
        return _block_velocity(obs)
    if base == "reach":
        return _block_reach(obs, horizon_s)
    raise ValueError(f"residual base must be one of {RESIDUAL_BASES}, got {base!r}")


class Actor(nn.Module):
    """Deterministic policy ``a = mu(s)``: ``[B, obs_dim] -> [B, act_dim]`` in action units (m/s).

    Options (documented additions, off by default = the first session's actor):

    * ``residual_mps > 0``: the output is a residual around a base command ``b``,
      ``a = clip(b + residual_mps * tanh(net), low, high)``; still the commanded velocity.
      ``base="velocity"``: ``b = v``, the UAV's own velocity (observation velocity slot; in the
      following phase the leader's velocity within ``e_v``): an untrained actor keeps flying as it
      flies. ``base="reach"``: ``b = (u_ie(t + L) - u) / L`` with ``L = base_horizon_s``, the
      velocity that reaches the observed VFT slot in ``L`` (= the leader velocity plus e/L: the
      leader velocity the observation implies, with a proportional correction; it is the hand law of
      docs/awpf.md, so the DDPG part is a learned correction - residual policy learning).
    * ``shared = True``: one per-UAV network applied to every 13-block of a formation observation
      ``[B, 13 P] -> [B, 3 P]`` (FWPF-d-F: parameter sharing over the UAVs).
    * ``final_init``: the last layer's weights and bias uniform in ``+-final_init`` (DDPG paper's
      3e-3 init of the output layer), so the untrained residual is ~0.
    """

    def __init__(self, obs_dim: int, act_dim: int, act_low, act_high, hidden=(256, 256),
                 residual_mps: float = 0.0, shared: bool = False, final_init: float | None = None,
                 base: str = "velocity", base_horizon_s: float = 1.0) -> None:
        super().__init__()
        self.obs_dim, self.act_dim, self.hidden = int(obs_dim), int(act_dim), tuple(int(h) for h in hidden)
        self.residual_mps, self.shared = float(residual_mps), bool(shared)
        if base not in RESIDUAL_BASES or not (np.isfinite(base_horizon_s) and base_horizon_s > 0):
            raise ValueError(f"Actor: base must be one of {RESIDUAL_BASES} with base_horizon_s > 0, "
                             f"got {base!r}, {base_horizon_s}")
        self.base, self.base_horizon_s = base, float(base_horizon_s)
        if not (np.isfinite(self.residual_mps) and self.residual_mps >= 0):
            raise ValueError(f"Actor: residual_mps must be >= 0, got {residual_mps}")
        n_blocks = self.obs_dim // OBS_DIM
        if self.residual_mps > 0 or self.shared:
            if self.obs_dim % OBS_DIM or self.act_dim != 3 * n_blocks:
                raise ValueError(f"Actor: residual/shared need obs_dim 13 P and act_dim 3 P, got {obs_dim}, {act_dim}")
        if self.shared:
            self.net = mlp(FEATURES_PER_UAV, 3, self.hidden)
        else:
            self.net = mlp(feature_dim(obs_dim), act_dim, self.hidden)
        if final_init is not None:
            with torch.no_grad():
                self.net[-1].weight.uniform_(-final_init, final_init)
                self.net[-1].bias.uniform_(-final_init, final_init)
        low = torch.as_tensor(act_low, dtype=torch.float32).reshape(act_dim)
        high = torch.as_tensor(act_high, dtype=torch.float32).reshape(act_dim)
        self.register_buffer("act_mid", (high + low) / 2)
        self.register_buffer("act_half", (high - low) / 2)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        f = features(obs)
        if self.shared:
            z = self.net(f.reshape(*f.shape[:-1], -1, FEATURES_PER_UAV)).reshape(*f.shape[:-1], self.act_dim)
        else:
            z = self.net(f)
        if self.residual_mps > 0:
            a = residual_base(obs, self.base, self.base_horizon_s) + self.residual_mps * torch.tanh(z)
            return torch.maximum(torch.minimum(a, self.act_mid + self.act_half), self.act_mid - self.act_half)
        return self.act_mid + self.act_half * torch.tanh(z)


class Critic(nn.Module):
    """Action value ``Q(s, a)``: ``[B, obs_dim], [B, act_dim] -> [B, 1]``.

    The action enters divided by the action half-range, or (``residual_mps > 0``, with a residual
    actor) as ``(a - b) / residual_mps``, the residual it encodes. ``miss_feature`` (documented
    addition) appends the predicted miss ``(u + a L - u_ie(t + L)) / REL_SCALE_M`` of the VFT slot
    if the command were flown for the look-ahead ``L = base_horizon_s`` (a fixed map of (s, a), like
    :func:`features`): the critic then sees where the action leads without having to learn the
    kinematics."""

    def __init__(self, obs_dim: int, act_dim: int, act_low, act_high, hidden=(256, 256),
                 residual_mps: float = 0.0, base: str = "velocity", base_horizon_s: float = 1.0,
                 miss_feature: bool = False) -> None:
        super().__init__()
        self.residual_mps = float(residual_mps)
        self.base, self.base_horizon_s = base, float(base_horizon_s)
        self.miss_feature = bool(miss_feature)
        self.net = mlp(feature_dim(obs_dim) + act_dim * (2 if self.miss_feature else 1), 1, tuple(hidden))
        low = torch.as_tensor(act_low, dtype=torch.float32).reshape(act_dim)
        high = torch.as_tensor(act_high, dtype=torch.float32).reshape(act_dim)
        self.register_buffer("act_mid", (high + low) / 2)
        self.register_buffer("act_half", (high - low) / 2)

    def forward(self, obs: torch.Tensor, act: torch.Tensor) -> torch.Tensor:
        if self.residual_mps > 0:
            a = (act - residual_base(obs, self.base, self.base_horizon_s)) / self.residual_mps
        else:
            a = (act - self.act_mid) / self.act_half
        parts = [features(obs), a]
        if self.miss_feature:
            parts.append((act - _block_reach(obs, self.base_horizon_s)) * (self.base_horizon_s / REL_SCALE_M))
        return self.net(torch.cat(parts, dim=-1))
