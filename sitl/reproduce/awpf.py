"""AWPF against its references (Section VI-A, Fig. 8 / 9): shipped training curves and a paired
evaluation over seeded leader paths.

* Training curves: ``companion/awpf/policies/training/<variant>_paper_s<seed>/{log,eval}.csv`` (the
  trainer's own per-episode logs, ``companion.awpf.train``); :func:`ship_training_logs` copies them
  from training run folders (``skyweave reproduce --retrain`` writes those folders and ships them).
* Paired evaluation (:func:`compare_policies`): every policy of a set flies the same ``seeds``
  (a seeded random leader path of :func:`companion.awpf.paths.random_path` per seed, 5 UAVs from
  the paper's starts at rest, eq. 10-12 VFTs), and the following error (mean e_d over the following
  phase, :func:`companion.awpf.evaluate.following_phase_error`) of AWPF is compared with each
  reference's on the same seeds (Wilcoxon signed-rank). The set is an argument, so a retrained set
  (e.g. with disturbances) is compared the same way.
"""

from __future__ import annotations

import csv
import multiprocessing as mp
import shutil
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from companion.awpf import evaluate as E
from companion.awpf import paths as P
from companion.awpf.env import DEFAULT_LOOKAHEAD_S, AwpfEnv
from companion.awpf.networks import Actor
from companion.awpf.policy import MANIFEST_PATH, load_actor_file, read_manifest, sha256_file
from sitl.reproduce import stats

#: Shipped training logs of the shipped policies and their references.
TRAINING_DIR = MANIFEST_PATH.parent / "training"
#: Paper labels of the variants.
LABEL = {"awpf": "AWPF", "fwpf-d": "FWPF-d-S", "fwpf-dv": "FWPF-dv-S", "fwpf-d-f": "FWPF-d-F", "reach": "reach law (no DDPG)"}
#: The paper's figures (Section VI-A): following error (m) and episodes to convergence.
PAPER_ERROR_M = {"awpf": 1.7, "fwpf-d": 2.0, "fwpf-dv": 2.8, "fwpf-d-f": float("nan")}
PAPER_CONVERGENCE = {"awpf": 160, "fwpf-d": 85, "fwpf-dv": 265, "fwpf-d-f": float("nan")}
#: The reference variants (trained with the shipped recipe, seed 0; their actors ship beside the logs).
REFERENCES = ("fwpf-d", "fwpf-dv", "fwpf-d-f")
#: Evaluation path seeds: disjoint from the trainer's evaluation seed (12345) and its training seeds.
EVAL_SEED_BASE = 5000


def _read_csv(path: Path) -> dict[str, np.ndarray]:
    with open(path) as f:
        rows = list(csv.DictReader(f))
    if not rows:
        return {}
    return {k: np.array([float(r[k]) if r[k] not in ("", "nan") else np.nan for r in rows]) for k in rows[0]}


def load_training_logs(root: Path = TRAINING_DIR) -> dict[str, dict]:
    """variant -> {"log": columns of log.csv, "eval": columns of eval.csv, "run": folder name} of every
    ``<variant>_paper_s<seed>`` folder under ``root`` (first seed per variant)."""
    out = {}
    for d in sorted(Path(root).glob("*_paper_s*")):
        v = d.name.rsplit("_paper_s", 1)[0]
        if v in out or not (d / "log.csv").is_file():
            continue
        out[v] = {"log": _read_csv(d / "log.csv"),
                  "eval": _read_csv(d / "eval.csv") if (d / "eval.csv").is_file() else {}, "run": d.name}
    return out


def ship_training_logs(run_root: Path, dest: Path = TRAINING_DIR) -> list[Path]:
    """Copy ``log.csv`` / ``eval.csv`` of every ``<variant>_paper_s<seed>`` run under ``run_root`` to
    ``dest``, and ``actor.pt`` of the references (:data:`REFERENCES`; AWPF's actor is the shipped policy)."""
    done = []
    for d in sorted(Path(run_root).glob("*_paper_s*")):
        if not (d / "log.csv").is_file():
            continue
        (dest / d.name).mkdir(parents=True, exist_ok=True)
        names = ["log.csv", "eval.csv"] + (["actor.pt"] if d.name.rsplit("_paper_s", 1)[0] in REFERENCES else [])
        for n in names:
            if (d / n).is_file():
                shutil.copyfile(d / n, dest / d.name / n)
                done.append(dest / d.name / n)
    return done


def compare_to_shipped(actor_file: Path, shipped: Path | None = None) -> dict:
    """Is a retrained actor the shipped one? ``{"file_sha256_equal", "weights_equal", "max_abs_diff",
    "meta_diff"}``: the file digest differs whenever the metadata does (it holds the run's wall time),
    so determinism is judged on the weights (bitwise equal tensors) and the rest of the metadata."""
    shipped = Path(shipped) if shipped is not None else MANIFEST_PATH.parent / read_manifest()["policies"]["paper"]["file"]
    a = torch.load(actor_file, map_location="cpu", weights_only=True)
    b = torch.load(shipped, map_location="cpu", weights_only=True)
    sa, sb = a["state_dict"], b["state_dict"]
    same_keys = set(sa) == set(sb)
    eq = same_keys and all(sa[k].shape == sb[k].shape and torch.equal(sa[k], sb[k]) for k in sa)
    diff = max((float((sa[k].double() - sb[k].double()).abs().max()) for k in sa
                if k in sb and sa[k].shape == sb[k].shape and sa[k].numel()), default=float("nan"))
    ma, mb = a.get("meta", {}), b.get("meta", {})
    meta_diff = {k: (ma.get(k), mb.get(k)) for k in set(ma) | set(mb) if k != "wall_s" and ma.get(k) != mb.get(k)}
    return {"file_sha256_equal": sha256_file(Path(actor_file)) == sha256_file(shipped), "weights_equal": bool(eq),
            "max_abs_diff": diff, "meta_diff": meta_diff, "shipped": str(shipped)}


def convergence_episode(log: dict) -> float:
    """Episodes to convergence on the evaluation return (:func:`companion.awpf.evaluate.episodes_to_convergence_eval`);
    NaN with fewer than 20 evaluated episodes."""
    ev = log.get("eval", {})
    if "return" not in ev or ev["return"].size < 20:
        return float("nan")
    return float(E.episodes_to_convergence_eval(ev["episode"].astype(int), ev["return"]))


def shipped_policy_set(run_root: Path | None = None) -> dict[str, Path]:
    """label -> actor file: the shipped AWPF ``paper`` policy and every reference
    ``<variant>_paper_s0/actor.pt`` that exists under ``run_root`` (default: the shipped training folder)."""
    man = read_manifest()["policies"]["paper"]
    out = {"awpf": MANIFEST_PATH.parent / man["file"]}
    root = Path(run_root) if run_root is not None else TRAINING_DIR
    for v in REFERENCES:
        f = root / f"{v}_paper_s0" / "actor.pt"
        if f.is_file():
            out[v] = f
    return out


def _reach_law():
    """The residual actors' base alone, ``(u_ie(t+L) - u)/L`` (a zero residual): what DDPG adds is the difference."""
    v = AwpfEnv("awpf", "paper", 10.0).action_space.high.astype(np.float64)
    return Actor(13, 3, -v, v, (8,), residual_mps=1.0, final_init=0.0, base="reach",
                 base_horizon_s=DEFAULT_LOOKAHEAD_S["paper"])


def eval_path(seed: int, duration_s: float):
    """The seeded evaluation leader path of ``seed`` (paper leader start, heading away from the UAVs)."""
    return P.random_path(np.random.default_rng(EVAL_SEED_BASE + int(seed)), duration_s + 5.0)


def policy_errors(actor_file, seeds, duration_s: float = 100.0, joint: bool = False) -> np.ndarray:
    """``[S]`` following error (m) of the actor in ``actor_file`` (``"reach"``: the base law) on the
    evaluation paths of ``seeds`` (``joint``: an FWPF-d-F formation policy)."""
    if str(actor_file) == "reach":
        actor, look = _reach_law(), None
    else:
        actor = load_actor_file(Path(actor_file))
        look = None
    f = E.actor_fn(actor)
    out = []
    for s in seeds:
        path = eval_path(int(s), duration_s)
        if joint:
            res = E.rollout_formation_joint(f, 5, duration_s, path=path, lookahead_s=look)
        else:
            res = E.rollout_formation(f, "paper", 5, duration_s, path=path, lookahead_s=look)
        out.append(E.following_phase_error(res["e_d_m"]))
    return np.asarray(out, dtype=np.float64)


@dataclass
class PolicyComparison:
    """Per-seed following errors of each policy and AWPF's paired tests against each of the others."""

    seeds: tuple
    duration_s: float
    errors_m: dict = field(default_factory=dict)       #: label -> [S]
    paired: dict = field(default_factory=dict)         #: label -> stats.PairedResult (reference - AWPF)


def _errors_job(job):
    lab, f, seeds, duration_s = job
    return policy_errors(f, seeds, duration_s, joint=(lab == "fwpf-d-f"))


def compare_policies(policies: dict, seeds=range(10), duration_s: float = 100.0,
                     with_reach_law: bool = True, jobs: int = 1) -> PolicyComparison:
    """Fly every policy of ``policies`` (label -> actor file; ``"awpf"`` is the one compared) on the same
    seeded paths (``jobs`` worker processes, one policy each; the result does not depend on ``jobs``);
    ``paired[label]`` tests ``errors[label] - errors["awpf"]`` (positive: AWPF better)."""
    seeds = tuple(int(s) for s in seeds)
    cmp_ = PolicyComparison(seeds, float(duration_s))
    items = dict(policies)
    if with_reach_law:
        items["reach"] = "reach"
    work = [(lab, str(f), seeds, float(duration_s)) for lab, f in items.items()]
    if jobs <= 1 or len(work) <= 1:
        res = [_errors_job(w) for w in work]
    else:
        with ProcessPoolExecutor(max_workers=jobs, mp_context=mp.get_context("spawn")) as ex:
            res = list(ex.map(_errors_job, work))
    for (lab, *_), e in zip(work, res):
        cmp_.errors_m[lab] = e
    a = cmp_.errors_m.get("awpf")
    if a is not None:
        for lab, e in cmp_.errors_m.items():
            if lab != "awpf":
                cmp_.paired[lab] = stats.paired_test(e, a)
    return cmp_
