"""Issue 13 row 7 / item 6: a Zenoh ``delay_s`` / ``jitter_s`` in lockstep is applied in mission
time and never stalls the barrier (before: the mission failed at cycle 0 after 20 s, every time:
the MUAV, whose delayed STATEs had not arrived, published no VFTs and every companion waited for
them). Real processes: 2 JSBSim autopilots, 2 companions, world, MUAV, zenoh (the launcher has
no kinematic ``--model``). 10 s of the fixedwing scenario at dt 0.5 s (20 cycles), seed 3.
"""

import json

import numpy as np
import pytest

from sitl.mission.bench_faults import REPO_ROOT
from sitl.mission.launcher import run

pytestmark = pytest.mark.sitl

DURATION_S, DT_S = 10.0, 0.5
CYCLES = int(DURATION_S / DT_S)
MUAV_KINDS = ("vfts0", "vfts1", "obstacle", "vfts2")


def _fly(tmp_path, links_toml: str):
    scn = tmp_path / "delay.toml"
    scn.write_text((REPO_ROOT / "companion" / "scenarios" / "fixedwing.toml").read_text() + "\n" + links_toml)
    out = tmp_path / "run"
    summary = run([str(scn), "--out", str(out), "--quiet", "--no-plots", "--seed", "3", "--dt", str(DT_S),
                   "--duration", str(DURATION_S), "--uavs", "2", "--allow-unobservable"])
    parts = {n: json.loads((out / f"{n}.json").read_text()) for n in ("world", "muav", "uav1", "uav2")}
    with np.load(out / "muav.npz") as z:
        muav_t = z["time_s"].copy()
    return summary, parts, muav_t


def _check_no_stall(summary, parts, muav_t):
    assert summary["status"] == "ok", summary["status"]
    assert summary["cycles"] == CYCLES
    for name, a in summary["mesh_absent"].items():          # no wait gave up, nothing dropped by bounds
        assert a["timed_out_waits"] == 0 and a["absent_missing"] == 0 and a["inbox_dropped"] == 0, (name, a)
    # the MUAV skips exactly the cycles in which no STATE had reached it yet; each companion saw
    # each of those cycles as 'skipped' (the MUAV's DONE lists nothing), not as a stall
    skipped_cycles = CYCLES - len(muav_t)
    assert skipped_cycles >= 1 and muav_t[0] >= DT_S - 1e-9     # cycle 0's STATEs arrive in a later cycle
    for u in ("uav1", "uav2"):
        sk = parts[u]["mesh"]["lockstep"]["absent_skipped"]
        assert {k: sk.get(f"{k}:1", 0) for k in MUAV_KINDS} == {k: skipped_cycles for k in MUAV_KINDS}, sk


def test_delay_and_jitter_on_states_never_stall_the_barrier(tmp_path):
    # 0.01 .. 0.31 s: every STATE arrives in the next cycle
    summary, parts, muav_t = _fly(tmp_path, "[links.zenoh.states]\ndelay_s = 0.01\njitter_s = 0.3\n")
    _check_no_stall(summary, parts, muav_t)
    # one cycle late, then every cycle: the MUAV flies the formation on the last STATEs (failsafe path)
    np.testing.assert_allclose(muav_t, DT_S * np.arange(1, CYCLES), atol=1e-9)
    assert summary["mesh_absent"]["muav"]["absent_skipped"] == 0


def test_delay_and_jitter_on_all_flows_never_stall_the_barrier(tmp_path):
    # 0.2 .. 0.8 s on every flow: one or two cycles late, reordered; VFTs and tracks too
    summary, parts, muav_t = _fly(tmp_path, "[links.zenoh.all]\ndelay_s = 0.2\njitter_s = 0.6\n")
    _check_no_stall(summary, parts, muav_t)
    assert len(muav_t) >= CYCLES - 3        # after the first late STATEs the last values carry it
