"""Fault-injection benchmark of the multi-process lockstep mission (issue 8; ``scripts/bench_faults.py``).

Rows (each a ``skyweave mission run`` of the same scenario, seed and window; only ``[links]`` differs,
every row shares the ``[failsafe]`` table :data:`FAILSAFE_TOML`):

* ``nominal`` - no impairment (the baseline of the ratios);
* ``loss`` - 30 % random loss on every Zenoh flow (``[links.zenoh.all]``) and 20 % on every MAVLink
  link, both directions (``[links.mavlink]``), for the whole window;
* ``partition`` - the MUAV partitioned for 10 s (``[links.node.muav]`` blackout: every Zenoh link into
  and out of the MUAV) during the following phase;
* ``mavlink-blackout`` - every companion <-> autopilot link down for 2 s (``[links.mavlink]`` blackout);
* ``partition-turn-entry`` - the same 10 s partition, but across the leader's change of motion (in the
  ``fixedwing`` scenario the turn starts at 60 s): the held VFTs fly straight on while the leader
  turns, the harder case for "back to nominal";
* ``partition-turn-entry-planned`` - the same with ``failsafe.vft_hold_reference = "planned"``: the
  held VFTs move with the virtual leader's planned path (the scenario's, which every node loads).

Metrics: injected faults (from the mission record), collisions (the world's referee), mean following
error in the following phase (``|VFT - truth|``, ``summary.json``) and its ratio to the nominal row,
and the recovery time after the fault window: :func:`recovery_time_s` (the formation error back to
nominal) and, for the MAVLink blackout, the time until every companion has its autopilot back in
GUIDED (events ``guided-restored``).
"""

from __future__ import annotations

import argparse
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from sitl.mission.launcher import run
from sitl.docs_page import add_docs_flag, bench_page_path, command_line, write_bench_page

REPO_ROOT = Path(__file__).resolve().parents[2]
#: Failsafe settings of every row: a guided timeout below the 2 s blackout (ArduPlane's default is
#: 3 s) and the setpoint repeated 8 times a cycle, so 20 % loss does not trip the timeout.
FAILSAFE_TOML = """
[failsafe]
guided_timeout_s = 1.5
setpoint_repeat_s = 0.125
"""
#: Formation error "back to nominal": within this factor of the nominal row's error at the same
#: cycle, plus :data:`RECOVERY_MARGIN_M`, for :data:`RECOVERY_HOLD_S` in a row.
RECOVERY_FACTOR: float = 2.0
RECOVERY_MARGIN_M: float = 0.1
RECOVERY_HOLD_S: float = 5.0


@dataclass(frozen=True)
class Row:
    name: str
    links_toml: str
    window_s: tuple[float, float] | None = None     #: the fault window (recovery is measured after it)
    failsafe_toml: str = ""                          #: extra lines of the row's [failsafe] table


def rows(partition_start_s: float = 100.0, blackout_start_s: float = 120.0,
         turn_entry_partition_s: float | None = 55.0) -> list[Row]:
    p0, b0 = float(partition_start_s), float(blackout_start_s)
    extra = []
    if turn_entry_partition_s is not None:
        q0 = float(turn_entry_partition_s)
        blk = f"[links.node.muav]\nblackout_windows_s = [[{q0!r}, {q0 + 10.0!r}]]\n"
        extra.append(Row("partition-turn-entry", blk, (q0, q0 + 10.0)))
        extra.append(Row("partition-turn-entry-planned", blk, (q0, q0 + 10.0), 'vft_hold_reference = "planned"\n'))
    return [
        Row("nominal", ""),
        Row("loss", "[links.mavlink]\nloss_prob = 0.2\n\n[links.zenoh.all]\nloss_prob = 0.3\n"),
        Row("partition", f"[links.node.muav]\nblackout_windows_s = [[{p0!r}, {p0 + 10.0!r}]]\n", (p0, p0 + 10.0)),
        Row("mavlink-blackout", f"[links.mavlink]\nblackout_windows_s = [[{b0!r}, {b0 + 2.0!r}]]\n", (b0, b0 + 2.0)),
    ] + extra


def scenario_text(base: str | Path, row: Row) -> str:
    """The base scenario file's TOML with the row's ``[links]`` tables and :data:`FAILSAFE_TOML` appended."""
    p = Path(base)
    if not p.suffix and not p.exists():
        p = REPO_ROOT / "companion" / "scenarios" / f"{base}.toml"
    return p.read_text() + "\n" + row.links_toml + FAILSAFE_TOML + row.failsafe_toml


def formation_error(run) -> np.ndarray:
    """``[T]`` m: the largest following error (``|VFT - truth|``) of the present UAVs per cycle."""
    fe = np.where(run["present"], run["following_error_m"], np.nan)
    with np.errstate(invalid="ignore"):
        return np.nanmax(np.where(np.isfinite(fe), fe, -np.inf), axis=1)


def recovery_time_s(run, nominal, window_s: tuple[float, float], hold_s: float = RECOVERY_HOLD_S) -> float | None:
    """Seconds after ``window_s[1]`` until the formation error (:func:`formation_error`) is back to
    nominal: ``e(t) <= RECOVERY_FACTOR * e_nom(t) + RECOVERY_MARGIN_M`` at every cycle for ``hold_s``
    (``e_nom``: the nominal run's error at the same cycle). 0 if it never left; None if not within
    the run."""
    t = run["time_s"]
    e, en = formation_error(run), formation_error(nominal)
    n = min(len(e), len(en))
    ok = e[:n] <= RECOVERY_FACTOR * en[:n] + RECOVERY_MARGIN_M
    dt = float(t[1] - t[0]) if len(t) > 1 else 1.0
    need = max(int(round(hold_s / dt)), 1)
    k0 = int(np.searchsorted(t[:n], window_s[1] - 1e-9))
    for k in range(k0, n - need + 1):
        if ok[k:k + need].all():
            return max(float(t[k]) - window_s[1], 0.0)
    return None


def window_max_error(run, window_s: tuple[float, float], after_s: float = 10.0) -> float | None:
    """Largest formation error (m) from the window's start to ``after_s`` after its end."""
    t = run["time_s"]
    sel = (t >= window_s[0]) & (t <= window_s[1] + after_s)
    e = formation_error(run)[sel]
    return float(np.max(e)) if e.size else None


def guided_recovery_s(run, window_s: tuple[float, float]) -> float | None:
    """Seconds after ``window_s[1]`` until every companion that lost GUIDED has it back (None: never)."""
    lost = {e["uav_id"] for e in run.events if e["kind"] == "guided-lost" and e["time_s"] >= window_s[0]}
    back = {}
    for e in run.events:
        if e["kind"] == "guided-restored" and e["time_s"] >= window_s[0]:
            back.setdefault(e["uav_id"], e["time_s"])
    if not lost or not lost <= set(back):
        return None
    return max(back[u] for u in lost) - window_s[1]


def run_rows(scenario: str, out: Path, *, duration_s: float | None, seed: int, dt_s: float | None,
             uavs: int | None, partition_start_s: float, blackout_start_s: float, only: list[str] | None = None,
             quiet: bool = False, turn_entry_partition_s: float | None = 55.0) -> list[dict]:
    from sitl.mission.mesh_record import load_faults, load_run

    if duration_s is not None:
        for r in rows(partition_start_s, blackout_start_s, turn_entry_partition_s):
            if r.window_s is not None and (only is None or r.name in only) and r.window_s[1] >= duration_s:
                raise ValueError(f"row {r.name!r}: its fault window {r.window_s} s does not end before "
                                 f"--duration {duration_s} s (move it with --partition-start / --blackout-start / "
                                 f"--turn-entry-partition)")
    out.mkdir(parents=True, exist_ok=True)
    results = []
    runs = {}
    todo = [r for r in rows(partition_start_s, blackout_start_s, turn_entry_partition_s)
            if only is None or r.name in only or r.name == "nominal"]
    try:
        from tqdm import tqdm
        it = tqdm(todo, desc="bench_faults", unit="run", disable=quiet)
    except ImportError:         # pragma: no cover
        it = todo
    for r in it:
        scn_file = out / f"{r.name}.toml"
        scn_file.write_text(scenario_text(scenario, r))
        argv = [str(scn_file), "--out", str(out / r.name), "--quiet", "--seed", str(seed)]
        for flag, v in (("--duration", duration_s), ("--dt", dt_s), ("--uavs", uavs)):
            if v is not None:
                argv += [flag, str(v)]
        s = run(argv)
        mr = load_run(out / r.name)
        runs[r.name] = mr
        faults = load_faults(out / r.name)
        kinds: dict[str, int] = {}
        for f in faults:
            kinds[f.kind.value] = kinds.get(f.kind.value, 0) + 1
        res = {"row": r.name, "status": s["status"], "faults": len(faults), "fault_kinds": kinds,
               "collisions": len(s["collisions"]), "following_error_mean_m": s["following_error_mean_m"],
               "following_error_p95_m": s["following_error_p95_m"],
               "min_obstacle_distance_m": s["min_obstacle_distance_m"], "window_s": r.window_s,
               "failsafe_event_counts": _counts(e["kind"] for e in s["failsafe_events"]), "run_dir": str(out / r.name)}
        results.append(res)
    nom = next((x for x in results if x["row"] == "nominal"), None)
    for res in results:
        fe, fn = res["following_error_mean_m"], (nom or {}).get("following_error_mean_m")
        res["following_error_ratio"] = fe / fn if fe is not None and fn else None
        w = res["window_s"]
        if w is not None and "nominal" in runs:
            res["recovery_s"] = recovery_time_s(runs[res["row"]], runs["nominal"], w)
            res["window_max_error_m"] = window_max_error(runs[res["row"]], w)
            res["window_max_error_nominal_m"] = window_max_error(runs["nominal"], w)
            if res["row"] == "mavlink-blackout":
                res["guided_back_s"] = guided_recovery_s(runs[res["row"]], w)
                res["loiter"] = _loiters(runs[res["row"]], w)
    (out / "results.json").write_text(json.dumps(results, indent=1, default=float))
    return results


def _counts(kinds) -> dict[str, int]:
    out: dict[str, int] = {}
    for k in kinds:
        out[k] = out.get(k, 0) + 1
    return out


def _loiters(run, window_s) -> int:
    """Autopilots that switched to LOITER on their guided timeout inside the window (their own log)."""
    n = 0
    for ap in run.meta.get("autopilots", {}).values():
        if any(m == "LOITER" and "timeout" in why and window_s[0] <= t <= window_s[1] + 1.0
               for t, m, why in ap.get("mode_changes", [])):
            n += 1
    return n


def table(results: list[dict]) -> str:
    def f(x, fmt="{:.3f}"):
        return "-" if x is None else fmt.format(x)

    lines = ["| scenario | injected faults | collisions | following error m (mean / p95) | vs nominal | recovery time |",
             "|---|---|---:|---|---:|---|"]
    for r in results:
        kinds = ", ".join(f"{k} {v}" for k, v in sorted(r["fault_kinds"].items())) or "none"
        rec = "-"
        peak = (f"; max formation error {f(r.get('window_max_error_m'), '{:.2f}')} m "
                f"(nominal {f(r.get('window_max_error_nominal_m'), '{:.2f}')} m) from the start to 10 s after")
        if r["row"].startswith("partition"):
            rec = f"formation back to nominal {f(r.get('recovery_s'), '{:.1f}')} s after the partition{peak}"
        elif r["row"] == "mavlink-blackout":
            rec = (f"{r.get('loiter', 0)} autopilots loitered; GUIDED back {f(r.get('guided_back_s'), '{:.1f}')} s, "
                   f"formation back to nominal {f(r.get('recovery_s'), '{:.1f}')} s after the link returned{peak}")
        lines.append(f"| {r['row']} | {r['faults']} ({kinds}) | {r['collisions']} | "
                     f"{f(r['following_error_mean_m'])} / {f(r['following_error_p95_m'])} | "
                     f"{f(r['following_error_ratio'], '{:.2f}x')} | {rec} |")
    return "\n".join(lines)


def plot(results: list[dict], out: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from sitl.mission.mesh_record import load_run

    fig, ax = plt.subplots(figsize=(10, 4))
    for r in results:
        mr = load_run(r["run_dir"])
        ax.plot(mr["time_s"], formation_error(mr), lw=0.9, label=r["row"])
        if r["window_s"]:
            ax.axvspan(*r["window_s"], alpha=0.12)
    ax.set_yscale("log"), ax.set_xlabel("t s"), ax.set_ylabel("formation error (max |VFT - truth|) m")
    ax.grid(alpha=0.3), ax.legend(fontsize=8)
    p = out / "bench_faults.png"
    fig.savefig(p, dpi=110)
    plt.close(fig)
    return p


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="bench_faults.py", description="Fault-injection benchmark of the lockstep "
                                 "mission: nominal, 30/20 %% loss, a 10 s MUAV partition, a 2 s MAVLink blackout.")
    ap.add_argument("--scenario", default="fixedwing", help="scenario name or TOML (default %(default)s)")
    ap.add_argument("--out", type=Path, default=REPO_ROOT / "out" / "bench_faults", help="output folder")
    ap.add_argument("--duration", type=float, default=None, help="fly this much of the scenario (default: all)")
    ap.add_argument("--seed", type=int, default=3)
    ap.add_argument("--dt", type=float, default=None, help="guidance period override (s)")
    ap.add_argument("--uavs", type=int, default=None)
    ap.add_argument("--partition-start", type=float, default=100.0, help="MUAV partition start (s; 10 s long)")
    ap.add_argument("--blackout-start", type=float, default=120.0, help="MAVLink blackout start (s; 2 s long)")
    ap.add_argument("--turn-entry-partition", type=float, default=55.0,
                    help="start of the extra partition across the leader's turn entry (s; negative: no such row)")
    ap.add_argument("--only", action="append", default=None, help="run only this row (and nominal); repeatable")
    ap.add_argument("--quiet", action="store_true")
    add_docs_flag(ap)
    a = ap.parse_args(argv)
    res = run_rows(a.scenario, a.out, duration_s=a.duration, seed=a.seed, dt_s=a.dt, uavs=a.uavs,
                   partition_start_s=a.partition_start, blackout_start_s=a.blackout_start, only=a.only, quiet=a.quiet,
                   turn_entry_partition_s=a.turn_entry_partition if a.turn_entry_partition >= 0 else None)
    text = table(res)
    print(text)
    png = plot(res, a.out)
    print(f"plot: {png}; results: {a.out / 'results.json'}")
    if a.docs:
        write_bench_page(bench_page_path("faults"), "Fault benchmark: the lockstep mission under link faults",
                         command_line(".venv/bin/python scripts/bench_faults.py", argv), text, plots=[png])
    return 0 if all(r["status"] == "ok" for r in res) else 1
