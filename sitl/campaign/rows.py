"""Run -> mission arguments; finished run folder -> one table row; resume decisions (pure but for
reading a run folder's JSON / NPZ files).

Campaign folder::

    campaign.json               the spec, its points, every run's seed and command line
    scenarios/<point_id>.toml   each point's scenario (base + params)
    runs/<run_id>/              each mission's run folder (the launcher's), plus campaign_run.json
                                (command, exit code, wall time), written after the mission ends
    logs/<run_id>.log           the launcher's own output
    missions.parquet            one row per finished mission (ROW_FIELDS + param.<path> columns)
    points.parquet              one row per point (sitl.campaign.stats.aggregate)
    plots/*.png
"""

from __future__ import annotations

import hashlib
import json
import math
import shlex
from pathlib import Path

import numpy as np

from sitl.campaign.spec import Campaign, MissionOptions, Run
from sitl.mission.status import COLLISION, GROUND_IMPACT, INTERRUPTED, exit_code

CAMPAIGN_RUN_FILE = "campaign_run.json"
#: a row's fixed fields, in table order (then one ``param.<path>`` column per swept param)
ROW_FIELDS = ("run_id", "point_id", "point_index", "sweep", "seed", "status", "exit_code", "collision", "collisions",
              "uav_lost", "lost_uavs", "ground_impact", "min_obstacle_distance_m", "min_inter_uav_distance_m",
              "following_start_s", "following_error_mean_m", "following_error_p95_m", "faults", "cycles",
              "duration_s", "wall_s", "mission_wall_s", "startup_s", "real_time_factor", "late_cycles",
              "record_sha256", "command", "params_json")


def run_dir(campaign_dir: Path, run: Run) -> Path:
    return Path(campaign_dir) / "runs" / run.run_id


def scenario_path(campaign_dir: Path, run: Run) -> Path:
    return Path(campaign_dir) / "scenarios" / f"{run.point.point_id}.toml"


def mission_args(run: Run, scenario_file: Path, out_dir: Path, m: MissionOptions) -> list[str]:
    """The ``skyweave`` arguments of one mission (after ``python -m sitl.cli``): lockstep, the run's seed,
    the campaign's mission options, no plots or progress bar."""
    a = ["mission", "run", str(scenario_file), "--out", str(out_dir), "--overwrite", "--seed", str(run.seed),
         "--clock", "lockstep", "--model", m.model, "--quiet", "--no-plots", "--log-level", "warning"]
    if m.duration_s is not None:
        a += ["--duration", repr(m.duration_s)]
    if m.uavs is not None:
        a += ["--uavs", str(m.uavs)]
    if m.dt_s is not None:
        a += ["--dt", repr(m.dt_s)]
    if m.allow_unobservable:
        a.append("--allow-unobservable")
    if m.stop_on_uav_loss:
        a.append("--stop-on-uav-loss")
    return a


def read_summary(d: Path) -> dict | None:
    """``summary.json`` of a run folder, or ``None`` when missing or unreadable."""
    try:
        s = json.loads((Path(d) / "summary.json").read_text())
    except (OSError, ValueError):
        return None
    return s if isinstance(s, dict) else None


def is_complete(summary: dict | None) -> bool:
    """A run is complete (skipped on resume) when its summary has a status other than ``interrupted``.
    A ``failed: ...`` mission is complete too (its failure is a result; ``--retry-failed`` reruns it)."""
    return bool(summary) and isinstance(summary.get("status"), str) and summary["status"] != INTERRUPTED


def needs_run(summary: dict | None, retry_failed: bool = False) -> bool:
    if not is_complete(summary):
        return True
    return retry_failed and str(summary["status"]).startswith("failed")


def record_sha256(d: Path) -> str | None:
    """SHA-256 over the merged record's arrays (``mission.npz``: name, dtype, shape, bytes, in name
    order): equal for equal records, whatever the compression or the host."""
    p = Path(d) / "mission.npz"
    if not p.is_file():
        return None
    h = hashlib.sha256()
    try:
        with np.load(p, allow_pickle=False) as z:
            for k in sorted(z.files):
                v = np.ascontiguousarray(z[k])
                h.update(f"{k}|{v.dtype.str}|{v.shape}|".encode())
                h.update(v.tobytes())
    except (OSError, ValueError):
        return None
    return h.hexdigest()


def _f(v) -> float:
    return float(v) if isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) else math.nan


def summary_row(run: Run, summary: dict | None, info: dict | None, sha: str | None, campaign: Campaign) -> dict:
    """One table row of a finished mission (NaN where the summary has no value, e.g. never following)."""
    s = summary or {}
    info = info or {}
    status = s.get("status") or f"failed: no summary (exit {info.get('exit_code')})"
    lost = s.get("lost_uavs") or []
    obs = [v for v in (s.get("min_obstacle_distance_m") or {}).values() if v is not None]
    row = {
        "run_id": run.run_id, "point_id": run.point.point_id, "point_index": run.point.index,
        "sweep": run.point.sweep or "", "seed": int(run.seed), "status": status,
        "exit_code": int(info["exit_code"]) if info.get("exit_code") is not None else exit_code(status),
        "collision": bool(s.get("collision")) or status == COLLISION, "collisions": len(s.get("collisions") or []),
        "uav_lost": bool(lost) or status == GROUND_IMPACT, "lost_uavs": len(lost),
        "ground_impact": status == GROUND_IMPACT,
        "min_obstacle_distance_m": min(obs) if obs else math.nan,
        "min_inter_uav_distance_m": _f(s.get("min_inter_uav_distance_m")),
        "following_start_s": _f(s.get("following_start_s")),
        "following_error_mean_m": _f(s.get("following_error_mean_m")),
        "following_error_p95_m": _f(s.get("following_error_p95_m")),
        "faults": int(sum((s.get("faults") or {}).values())), "cycles": int(s.get("cycles") or 0),
        "duration_s": _f(s.get("duration_s")), "wall_s": _f(info.get("wall_s")), "mission_wall_s": _f(s.get("wall_s")),
        "startup_s": _f(s.get("startup_s")), "real_time_factor": _f(s.get("real_time_factor")),
        "late_cycles": int(s.get("late_cycles") or 0), "record_sha256": sha or "",
        "command": shlex.join(info.get("command") or []), "params_json": json.dumps(run.point.params, sort_keys=True),
    }
    for p in campaign.params:
        row[f"param.{p.path}"] = run.point.params.get(p.path, p.baseline)
    return row


def read_row(campaign_dir: Path, run: Run, campaign: Campaign) -> dict | None:
    """The row of a complete run folder (``None`` if it is not complete)."""
    d = run_dir(campaign_dir, run)
    s = read_summary(d)
    if not is_complete(s):
        return None
    try:
        info = json.loads((d / CAMPAIGN_RUN_FILE).read_text())
    except (OSError, ValueError):
        info = {}
    return summary_row(run, s, info, record_sha256(d), campaign)


def verdict(row: dict) -> bool:
    """A mission counts as a trial of the collision / loss probabilities when it ran to a verdict: not
    ``failed: ...`` (a software failure) and not interrupted."""
    st = str(row.get("status", ""))
    return not st.startswith("failed") and st != INTERRUPTED
