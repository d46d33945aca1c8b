"""Torch-free inference of the shipped AWPF actors (numpy only), for companion computers.

Why: a companion process (one per UAV) only evaluates a 2-layer MLP once per guidance cycle, yet
``import torch`` costs ~2.4 s of CPU and ~200 MB per process. On a 2-core laptop flying five
companions that is ~12 s of start-up CPU (measured: the 400 s, 5-UAV lockstep mission took
51.6 s wall with torch inference vs 35.6 s with the analytic follower), and on a Raspberry-Pi
class companion torch may not be installable at all. The trained actor is therefore also
exported as plain arrays (``awpf_<name>.npz`` next to ``awpf_<name>.pt``) and evaluated here
with the same arithmetic as :class:`companion.awpf.networks.Actor` (float32 matrix products,
ReLU, tanh, the residual base and the action clip); :func:`tests.unit.test_awpf_numpy_actor`
checks equality with the torch actor to 1e-5 m/s.

The export records the SHA-256 of the ``.pt`` it came from. :func:`load_numpy_policy` refuses an
export whose source digest differs from the manifest's (a re-shipped ``.pt`` without a fresh
export) with a :class:`PolicyError` that names the command to re-export::

    python -m companion.awpf.numpy_actor --export            # all shipped policies (needs torch)

The observation and the features are the training ones
(:func:`companion.awpf.observation.training_observation`, :func:`companion.awpf.networks.features`).
"""

from __future__ import annotations

import argparse
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from companion.awpf.observation import (OBS_CHI, OBS_DIM, OBS_ED, OBS_EV, OBS_POS, OBS_VEL, OBS_VFT, POS_SCALE_M,
                                        VEL_SCALE_MPS, training_observation)

POLICY_DIR = Path(__file__).resolve().parent / "policies"
MANIFEST_PATH = POLICY_DIR / "manifest.json"
NUMPY_FORMAT = "skyweave-awpf-numpy-actor-v1"
#: Scale of the relative VFT offset feature, m (= companion.awpf.networks.REL_SCALE_M; checked by a test).
REL_SCALE_M: float = 20.0
FEATURES_PER_UAV: int = 10


class PolicyError(ValueError):
    """A shipped policy file, its export or its manifest entry is missing, corrupt, stale or
    mismatched (also raised by :mod:`companion.awpf.policy`, which re-exports it)."""


def _manifest(path: Path) -> dict:
    try:
        data = json.loads(Path(path).read_text())
    except (FileNotFoundError, json.JSONDecodeError) as exc:
        raise PolicyError(f"policy manifest {path} missing or not JSON: {exc}") from exc
    if not isinstance(data.get("policies"), dict):
        raise PolicyError(f"policy manifest {path}: no 'policies' table")
    return data


def features(obs: np.ndarray) -> np.ndarray:
    """``[B, 13 P]`` normalised observations -> ``[B, 10 P]`` features, exactly
    :func:`companion.awpf.networks.features` (chi, gamma, velocity (3), e_d, e_v, VFT offset / 20 m)."""
    blocks = obs.reshape(obs.shape[0], -1, OBS_DIM)
    rel = (blocks[..., OBS_VFT] - blocks[..., OBS_POS]) * np.float32(POS_SCALE_M / REL_SCALE_M)
    return np.concatenate([blocks[..., OBS_CHI:OBS_VEL.stop], blocks[..., OBS_ED:OBS_EV + 1], rel],
                          axis=-1).reshape(obs.shape[0], -1)


@dataclass(frozen=True)
class NumpyActor:
    """The actor's arrays. ``weights[i]`` ``[out, in]`` float32, ``biases[i]`` ``[out]``; ReLU between
    layers, none after the last. ``act_mid``/``act_half`` ``[act_dim]`` m/s (action bounds).
    ``residual_mps > 0``: ``a = clip(b + residual_mps * tanh(z), low, high)`` with the base ``b``
    (``base`` = "velocity": own velocity; "reach": ``(u_ie(t+L) - u) / L``, ``L = base_horizon_s``);
    else ``a = act_mid + act_half * tanh(z)``. ``shared``: one per-UAV net over every 13-block."""

    obs_dim: int
    act_dim: int
    weights: tuple[np.ndarray, ...]
    biases: tuple[np.ndarray, ...]
    act_mid: np.ndarray
    act_half: np.ndarray
    residual_mps: float
    shared: bool
    base: str
    base_horizon_s: float

    def _net(self, x: np.ndarray) -> np.ndarray:
        last = len(self.weights) - 1
        for i, (w, b) in enumerate(zip(self.weights, self.biases)):
            x = x @ w.T + b
            if i < last:
                x = np.maximum(x, np.float32(0.0))
        return x

    def _base(self, obs: np.ndarray) -> np.ndarray:
        blocks = obs.reshape(obs.shape[0], -1, OBS_DIM)
        if self.base == "velocity":
            out = blocks[..., OBS_VEL] * np.float32(VEL_SCALE_MPS)
        elif self.base == "reach":
            out = (blocks[..., OBS_VFT] - blocks[..., OBS_POS]) * np.float32(POS_SCALE_M / self.base_horizon_s)
        else:
            raise PolicyError(f"numpy actor: unknown residual base {self.base!r}")
        return out.reshape(obs.shape[0], -1)

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        """``[B, obs_dim]`` float32 -> ``[B, act_dim]`` float32 commanded velocity, m/s ENU."""
        obs = np.asarray(obs, dtype=np.float32)
        f = features(obs)
        if self.shared:
            z = self._net(f.reshape(-1, FEATURES_PER_UAV)).reshape(obs.shape[0], self.act_dim)
        else:
            z = self._net(f)
        if self.residual_mps > 0:
            a = self._base(obs) + np.float32(self.residual_mps) * np.tanh(z)
            return np.clip(a, self.act_mid - self.act_half, self.act_mid + self.act_half)
        return self.act_mid + self.act_half * np.tanh(z)


def export_actor(actor, path: Path, source_sha256: str) -> Path:
    """Write a torch :class:`companion.awpf.networks.Actor` as ``.npz`` (needs torch only here)."""
    linears = [m for m in actor.net if hasattr(m, "weight")]
    arrays = {f"w{i}": m.weight.detach().cpu().numpy().astype(np.float32) for i, m in enumerate(linears)}
    arrays.update({f"b{i}": m.bias.detach().cpu().numpy().astype(np.float32) for i, m in enumerate(linears)})
    meta = {"format": NUMPY_FORMAT, "source_sha256": source_sha256, "obs_dim": actor.obs_dim,
            "act_dim": actor.act_dim, "n_layers": len(linears), "residual_mps": actor.residual_mps,
            "shared": actor.shared, "base": actor.base, "base_horizon_s": actor.base_horizon_s}
    np.savez(path, meta=np.array(json.dumps(meta)), act_mid=actor.act_mid.numpy().astype(np.float32),
             act_half=actor.act_half.numpy().astype(np.float32), **arrays)
    return Path(path)


def load_actor_npz(path: Path, expect_source_sha256: str | None = None) -> NumpyActor:
    """Load an ``.npz`` export; refuse a wrong format, a stale source digest or inconsistent shapes."""
    path = Path(path)
    if not path.is_file():
        raise PolicyError(f"numpy policy export {path} not found (make it: python -m companion.awpf.numpy_actor "
                          "--export)")
    try:
        with np.load(path, allow_pickle=False) as z:
            meta = json.loads(str(z["meta"]))
            n = int(meta["n_layers"])
            ws = tuple(np.asarray(z[f"w{i}"], dtype=np.float32) for i in range(n))
            bs = tuple(np.asarray(z[f"b{i}"], dtype=np.float32) for i in range(n))
            mid, half = np.asarray(z["act_mid"], np.float32), np.asarray(z["act_half"], np.float32)
    except Exception as exc:  # zip / key / json errors of a corrupt file
        raise PolicyError(f"numpy policy export {path} is corrupt: {exc}") from exc
    if meta.get("format") != NUMPY_FORMAT:
        raise PolicyError(f"numpy policy export {path}: not a {NUMPY_FORMAT!r} file")
    if expect_source_sha256 is not None and meta.get("source_sha256") != expect_source_sha256:
        raise PolicyError(f"numpy policy export {path} was made from another actor file "
                          f"(source SHA-256 {meta.get('source_sha256')}, the manifest's is {expect_source_sha256}): "
                          "re-export with `python -m companion.awpf.numpy_actor --export`")
    obs_dim, act_dim, shared = int(meta["obs_dim"]), int(meta["act_dim"]), bool(meta["shared"])
    d_in = FEATURES_PER_UAV if shared else obs_dim // OBS_DIM * FEATURES_PER_UAV
    for i, (w, b) in enumerate(zip(ws, bs)):
        if w.ndim != 2 or w.shape[1] != d_in or b.shape != (w.shape[0],) or not np.all(np.isfinite(w)):
            raise PolicyError(f"numpy policy export {path}: layer {i} has shape {w.shape}/{b.shape}, "
                              f"expected [*, {d_in}] with finite weights")
        d_in = w.shape[0]
    if d_in != (3 if shared else act_dim) or mid.shape != (act_dim,) or half.shape != (act_dim,):
        raise PolicyError(f"numpy policy export {path}: output {d_in} / bounds {mid.shape} do not fit act_dim {act_dim}")
    return NumpyActor(obs_dim, act_dim, ws, bs, mid, half, float(meta["residual_mps"]), shared,
                      str(meta["base"]), float(meta["base_horizon_s"]))


class PolicyApi:
    """What every loaded policy offers (torch-free; :class:`companion.awpf.policy.Policy` and
    :class:`NumpyPolicy` derive from it and only supply ``_forward``). Needs attributes ``name``,
    ``actor`` (with ``obs_dim``, ``act_dim``) and ``entry`` (the manifest entry)."""

    @property
    def dynamics(self) -> str:
        return self.entry["dynamics"]

    @property
    def lookahead_s(self) -> float:
        """How far ahead (s) the VFT passed to :meth:`command` must be: ``u_ie(t + lookahead_s)``."""
        return float(self.entry.get("vft_lookahead_s", 0.0))

    @property
    def control_period_s(self) -> float:
        """The control cycle the policy was trained at, s."""
        return float(self.entry.get("control_period_s", 1.0))

    def _forward(self, obs: np.ndarray) -> np.ndarray:     # [B, obs_dim] float32 -> [B, act_dim]
        raise NotImplementedError

    def act(self, obs: np.ndarray) -> np.ndarray:
        """Normalised 13-vector(s) ``[13]`` or ``[B, 13]`` -> commanded velocity ``[3]`` / ``[B, 3]`` ENU m/s."""
        o = np.asarray(obs, dtype=np.float32)
        if o.shape[-1] != self.actor.obs_dim or not np.all(np.isfinite(o)):
            raise ValueError(f"{type(self).__name__}.act: need finite observations with last axis "
                             f"{self.actor.obs_dim}, got {o.shape}")
        a = np.asarray(self._forward(o.reshape(-1, self.actor.obs_dim)), dtype=np.float64)
        return a.reshape(o.shape[:-1] + (self.actor.act_dim,))

    def command(self, pos_enu_m, vel_enu_mps, vft_enu_m, leader_vel_enu_mps, vft_now_enu_m=None) -> np.ndarray:
        """Commanded velocity ``[3]`` (or ``[P, 3]``) ENU m/s from the UAV state(s), the VFT at
        ``t + lookahead_s`` (``vft_enu_m``) and the leader's velocity (all ENU), built by
        :func:`companion.awpf.observation.training_observation` exactly as in training.
        ``vft_now_enu_m``: the VFT at ``t`` for the e_d slot (eq. 13 at the current time, as in training);
        ``None`` uses ``vft_enu_m`` (identical when ``lookahead_s`` is 0, a small difference otherwise)."""
        single = np.ndim(pos_enu_m) == 1
        now = vft_enu_m if vft_now_enu_m is None else vft_now_enu_m
        a = self.act(training_observation(pos_enu_m, vel_enu_mps, now, vft_enu_m, leader_vel_enu_mps))
        return a[0] if single else a


@dataclass
class NumpyPolicy(PolicyApi):
    """A shipped policy evaluated without torch: same API as :class:`companion.awpf.policy.Policy`."""

    name: str
    actor: NumpyActor
    entry: dict

    def _forward(self, obs: np.ndarray) -> np.ndarray:
        return self.actor(obs)


def npz_path(entry: dict, manifest_path: Path = MANIFEST_PATH) -> Path:
    return Path(manifest_path).parent / (Path(entry["file"]).stem + ".npz")


def load_numpy_policy(name: str = "paper", manifest_path: Path = MANIFEST_PATH) -> NumpyPolicy:
    """Shipped policy ``name`` from its ``.npz`` export, checked against the manifest's SHA-256 of the
    ``.pt`` it was exported from (no torch import)."""
    man = _manifest(manifest_path)
    if name not in man["policies"]:
        raise PolicyError(f"no policy {name!r} in {manifest_path}; available: {sorted(man['policies'])}")
    entry = man["policies"][name]
    actor = load_actor_npz(npz_path(entry, manifest_path), expect_source_sha256=entry["sha256"])
    if actor.obs_dim != int(entry.get("obs_dim", actor.obs_dim)) or actor.act_dim != int(entry.get("act_dim", 3)):
        raise PolicyError(f"numpy policy {name!r}: dimensions {actor.obs_dim}/{actor.act_dim} differ from the manifest")
    return NumpyPolicy(name, actor, entry)


def export_shipped(manifest_path: Path = MANIFEST_PATH) -> list[Path]:
    """Re-export every shipped policy of the manifest (loads them with torch)."""
    from companion.awpf.policy import load_policy

    out = []
    for name, entry in _manifest(manifest_path)["policies"].items():
        pol = load_policy(name, manifest_path)
        out.append(export_actor(pol.actor, npz_path(entry, manifest_path), entry["sha256"]))
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--export", action="store_true", help="re-export every shipped policy to .npz (needs torch)")
    ap.add_argument("--check", action="store_true", help="load every export without torch and report")
    args = ap.parse_args(argv)
    if args.export:
        for p in export_shipped():
            print(f"wrote {p} ({p.stat().st_size} bytes)")
    if args.check or not args.export:
        for name in _manifest(MANIFEST_PATH)["policies"]:
            pol = load_numpy_policy(name)
            print(f"{name}: ok ({len(pol.actor.weights)} layers, residual {pol.actor.residual_mps} m/s, "
                  f"base {pol.actor.base})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
