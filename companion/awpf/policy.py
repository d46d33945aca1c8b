"""Loader of the shipped AWPF actors (inference only: numpy + torch, no trainer, no gymnasium).

The shipped actors live in ``companion/awpf/policies/`` with ``manifest.json``::

    {"format": "skyweave-awpf-manifest-v1",
     "policies": {"paper": {"file": "awpf_paper.pt", "sha256": "...", "variant": "awpf",
                            "dynamics": "paper", "seed": 0, "episodes": 200, "commit": "...",
                            "obs_dim": 13, "act_dim": 3, "hidden": [256, 256],
                            "evaluation": {"following_error_m": ..., "eval_seeds": [...], ...}},
                  "fixedwing": {...}}}

:func:`load_policy` checks, in order: the manifest entry exists, the file exists, its
SHA-256 equals the manifest's, it loads with ``torch.load(weights_only=True)``, its format
tag and its metadata (variant, dynamics, dimensions) match the manifest, and the state
dict fits the actor. Any failure raises :class:`PolicyError` (a ``ValueError``) naming the
file and the problem.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from companion.awpf.networks import Actor
from companion.awpf.numpy_actor import PolicyApi, PolicyError  # noqa: F401  (re-exported)

POLICY_DIR = Path(__file__).resolve().parent / "policies"
MANIFEST_PATH = POLICY_DIR / "manifest.json"
ACTOR_FORMAT = "skyweave-awpf-actor-v1"
MANIFEST_FORMAT = "skyweave-awpf-manifest-v1"


def sha256_file(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def read_manifest(path: Path = MANIFEST_PATH) -> dict:
    """The manifest as a dict (raises PolicyError if missing or malformed)."""
    try:
        data = json.loads(Path(path).read_text())
    except FileNotFoundError as exc:
        raise PolicyError(f"policy manifest {path} not found") from exc
    except json.JSONDecodeError as exc:
        raise PolicyError(f"policy manifest {path} is not valid JSON: {exc}") from exc
    if data.get("format") != MANIFEST_FORMAT or not isinstance(data.get("policies"), dict):
        raise PolicyError(f"policy manifest {path}: expected format {MANIFEST_FORMAT!r} with a 'policies' table")
    return data


@dataclass
class Policy(PolicyApi):
    """A loaded actor with its manifest entry (``act``, ``command``, ``lookahead_s``,
    ``control_period_s``, ``dynamics``: :class:`companion.awpf.numpy_actor.PolicyApi`)."""

    name: str
    actor: Actor
    entry: dict

    def _forward(self, obs: np.ndarray) -> np.ndarray:
        with torch.no_grad():
            return self.actor(torch.as_tensor(obs)).numpy()


def load_actor_file(path: Path, expect: dict | None = None) -> Actor:
    """Load an actor file (``train.save_actor`` format); ``expect`` keys must match its metadata."""
    path = Path(path)
    if not path.is_file():
        raise PolicyError(f"policy file {path} not found")
    try:
        blob = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # torch raises several types on corrupt files
        raise PolicyError(f"policy file {path} is corrupt or not a torch file: {exc}") from exc
    if not isinstance(blob, dict) or blob.get("format") != ACTOR_FORMAT:
        raise PolicyError(f"policy file {path}: not a {ACTOR_FORMAT!r} actor file")
    meta = blob.get("meta", {})
    for k, v in (expect or {}).items():
        if k in meta and meta[k] != v:
            raise PolicyError(f"policy file {path}: {k} is {meta[k]!r}, the manifest says {v!r}")
    sd = blob["state_dict"]
    try:
        actor = Actor(meta["obs_dim"], meta["act_dim"], sd["act_mid"] - sd["act_half"],
                      sd["act_mid"] + sd["act_half"], tuple(meta["hidden"]),
                      residual_mps=float(meta.get("residual_mps", 0.0)), shared=bool(meta.get("shared", False)),
                      base=str(meta.get("base", "velocity")), base_horizon_s=float(meta.get("base_horizon_s", 1.0)))
        actor.load_state_dict(sd)
    except (KeyError, RuntimeError, ValueError) as exc:
        raise PolicyError(f"policy file {path}: weights do not fit the actor: {exc}") from exc
    actor.eval()
    return actor


def load_policy(name: str = "paper", manifest_path: Path = MANIFEST_PATH) -> Policy:
    """Load shipped policy ``name`` (``paper`` or ``fixedwing``) after validating it (see module doc)."""
    man = read_manifest(manifest_path)
    if name not in man["policies"]:
        raise PolicyError(f"no policy {name!r} in {manifest_path}; available: {sorted(man['policies'])}")
    entry = man["policies"][name]
    path = Path(manifest_path).parent / entry["file"]
    if not path.is_file():
        raise PolicyError(f"policy file {path} (manifest entry {name!r}) not found")
    digest = sha256_file(path)
    if digest != entry["sha256"]:
        raise PolicyError(f"policy file {path}: SHA-256 {digest} does not match the manifest's {entry['sha256']} "
                          "(corrupt or replaced file)")
    expect = {k: entry[k] for k in ("variant", "dynamics", "obs_dim", "act_dim") if k in entry}
    if "hidden" in entry:
        expect["hidden"] = list(entry["hidden"])
    actor = load_actor_file(path, expect)
    return Policy(name=name, actor=actor, entry=entry)
