"""Errors a user can read (issue 11 item 6) and bounded scenarios (issue 13 item 5): every bad
input gives exactly one line ``error: <field>: <problem>`` on stderr and exit status 2, before any
process starts; pre-flight refusals; the mission status and exit-code mapping (issue 13 item 3)."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from companion import events as ev
from companion.envelope import load_envelope
from companion.scenario import MAX_UAVS, SCENARIO_DIR, load_scenario, loads_scenario, physics_steps
from companion.usage import EXIT_USAGE, UsageError
from sitl import cli
from sitl.mission.preflight import check_clear_start, check_flyable, check_observable
from sitl.mission.status import exit_code, final_status
from sitl.world import GROUND_IMPACT_AGL_M, ground_impacts

REPO = Path(__file__).resolve().parents[2]
FIXEDWING = (SCENARIO_DIR / "fixedwing.toml").read_text()
FW = load_scenario("fixedwing")
ALT = ("use a fixed-wing scenario (`skyweave mission run fixedwing`) or the kinematic in-process reproduction "
       "(`skyweave reproduce`)")


def _fw(old: str, new: str) -> str:
    assert FIXEDWING.count(old) >= 1, old
    return FIXEDWING.replace(old, new, 1)


def _many_uavs(n: int) -> str:
    head, _, tail = FIXEDWING.partition("[[uav]]")
    head = re.sub(r"(?m)^altitude_offsets_m = .*$", "", head)
    rest = tail[tail.index("[leader]"):]
    uavs = "".join(f"[[uav]]\nid = {i + 1}\nstart_enu_m = [{-10.0 * i}, 0.0, 100.0]\n"
                   f"start_vel_enu_mps = [25.0, 0.0, 0.0]\n" for i in range(n))
    return head + uavs + rest


def _obstacle_at(p, appear_s=0.0) -> str:
    return (FIXEDWING + f"\n[[obstacle]]\nname = \"x\"\nposition_enu_m = [{p[0]}, {p[1]}, {p[2]}]\n"
            f"velocity_enu_mps = [0.0, 0.0, 0.0]\nappear_s = {appear_s}\nradius_m = 1.0\n")


LEADER = np.asarray(FW.leader.start_enu_m)
FAR = max(FW.uavs, key=lambda u: np.linalg.norm(np.asarray(u.start_enu_m) - LEADER))

#: (argv after `skyweave`, scenario text written to SCN or None, the exact stderr line)
CASES = [
    (["mission", "run", "nosuchscenario"], None,
     "error: scenario: 'nosuchscenario' not found (shipped: fixedwing, fixedwing_clutter, fixedwing_wind, paper, paper_vfeo, paper_vfeo_avoid, regress_7uav_receding; or a TOML file path; "
     "`skyweave scenarios` lists them)"),
    (["mission", "run", "--duration", "-5"], None, "error: --duration: must be a finite number > 0 s, got -5.0"),
    (["mission", "run", "--duration", "1e12"], None,
     "error: --duration: must be <= 100000 s (MAX_DURATION_S), got 1000000000000.0"),
    (["mission", "run", "--uavs", "0"], None, "error: --uavs: must be in [1, 64] (MAX_UAVS), got 0"),
    (["mission", "run", "--uavs", "65"], None, "error: --uavs: must be in [1, 64] (MAX_UAVS), got 65"),
    (["mission", "run", "--uavs", "x"], None, "error: --uavs: invalid int value: 'x'"),
    (["mission", "run", "--seed", "-1"], None, "error: --seed: must be >= 0, got -1"),
    (["mission", "run", "--bogus"], None, "error: --bogus: unrecognized argument"),
    (["mission", "run", "--clock", "fast"], None,
     "error: --clock: invalid choice: 'fast' (choose from ..."),      # quoting differs between Pythons
    (["mission", "run", "--dt", "0.04"], None,
     "error: --dt: 0.04 s is not a whole number of physics steps (1/120 s); nearest valid: 0.0333333 s (4 steps) "
     "or 0.0416667 s (5 steps)"),
    (["mission", "run", "--dt", "0.01"], None,
     "error: --dt: 0.01 s is not a whole number of physics steps (1/120 s); nearest valid: 0.00833333 s (1 step) "
     "or 0.0166667 s (2 steps)"),
    (["mission", "run", "--kill-companion", "3"], None,
     "error: --kill-companion: expected UID@T (e.g. 3@4.5), got '3'"),
    (["mission", "run", "--kill-companion", "9@4"], None,
     "error: --kill-companion: UID must be one of [1, 2, 3, 4, 5] and T >= 0 s, got '9@4'"),
    (["mission", "run", "--no-router"], None, "error: --no-router: needs --connect ENDPOINT"),
    (["mission", "run", "--companion-python", "/nonexistent/python"], None,
     "error: --companion-python: not an executable: /nonexistent/python"),
    (["mission", "run", "paper"], None,
     "error: uav[0].start_vel_enu_mps: start speed 0 m/s is outside the skyweave_uav airspeed band 21.4-34.7 m/s: "
     f"the JSBSim aircraft starts airborne and cannot fly this scenario; {ALT}"),
    (["mission", "run", "fixedwing", "--uavs", "3"], None,
     "error: --uavs: 3 UAVs cannot fuse an obstacle fix (fusion needs 4 reports) and the scenario has 2 "
     "obstacle(s): they will never be tracked or avoided; fly >= 4 UAVs or pass --allow-unobservable"),
    (["sitl", "--instance", "-1"], None, "error: --instance: must be in [0, 254], got -1"),
    (["sitl", "--instance", "255"], None, "error: --instance: must be in [0, 254], got 255"),
    (["sitl", "--speed", "0"], None, "error: --speed: must be a finite number > 0, got 0.0"),
    (["nosuchcommand"], None,
     "error: command: unknown command 'nosuchcommand'; one of: bench-autopilot, bench-fusion, bench-sensing, bench-weather, "
     "campaign, envelope, keygen, mission, reproduce, scenarios, sitl"),
    (["scenarios", "extra"], None, "error: extra: unrecognized argument (`skyweave scenarios` takes none)"),
    # scenario files
    (["mission", "run", "SCN"], "name = ", None),        # bad TOML: the line names the file and the parse error
    (["mission", "run", "SCN"], _fw('name = "fixedwing"', 'name = "../../../escaped"'),
     "error: name: '../../../escaped' is not a valid scenario name (1-64 characters of A-Z a-z 0-9 . _ -, "
     "starting with a letter or digit, no '..' or path separators)"),
    (["mission", "run", "SCN"], _fw('name = "fixedwing"', 'name = "a/b"'), None),
    (["mission", "run", "SCN"], _many_uavs(1000), "error: uav: 1000 UAVs exceed the cap of 64 (MAX_UAVS)"),
    (["mission", "run", "SCN"], _fw("[[uav]]\nid = 1\n", "[[uav]]\nid = 0\n"), "error: uav[0].id: must be >= 1, got 0"),
    (["mission", "run", "SCN"], _fw("[[uav]]\nid = 1\n", "[[uav]]\nid = 256\n"),
     "error: uav[0].id: must be <= 255 (a MAVLink system id), got 256"),
    (["mission", "run", "SCN"], _fw("[[uav]]\nid = 2\n", "[[uav]]\nid = 1\n"),
     "error: uav.id: ids must be unique, got duplicate(s) in [1, 1, 3, 4, 5]"),
    (["mission", "run", "SCN"], _fw("duration_s = 400.0", "duration_s = 1e12"),
     "error: duration_s: must be <= 100000.0, got 1000000000000.0"),
    (["mission", "run", "SCN"], _fw("dt_s = 0.5", "dt_s = 0.04"),
     "error: dt_s: 0.04 s is not a whole number of physics steps (1/120 s); nearest valid: 0.0333333 s (4 steps) "
     "or 0.0416667 s (5 steps)"),
    (["mission", "run", "SCN"], _fw("zeta_m = 0.5", "zeta_m = -1.0"), "error: formation.zeta_m: must be > 0.0, got -1.0"),
    (["mission", "run", "SCN"], _fw("seed = 0", "seed = 0\nbogus = 1"), None),
    (["mission", "run", "SCN"], _fw("seed = 0", 'seed = 0\ndescription = 3'), None),
    (["mission", "run", "SCN"], _obstacle_at(LEADER),
     "error: obstacle[2].position_enu_m: obstacle 'x' is inside the formation at t = 0 (0 m from the leader < "
     "radius_m + r_s_m = 25 m)"),
    (["mission", "run", "SCN"], _obstacle_at(np.asarray(FAR.start_enu_m) + [0.0, 0.0, 3.0]),
     f"error: obstacle[2].position_enu_m: obstacle 'x' is within r_s_m = 5 m of UAV {FAR.uav_id} at t = 0 (3 m)"),
]


@pytest.mark.parametrize("argv, text, line", CASES, ids=[f"{i}-{' '.join(c[0])}" for i, c in enumerate(CASES)])
def test_bad_input_is_one_line_error_and_exit_2(argv, text, line, tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    if text is not None:
        scn = tmp_path / "s.toml"
        scn.write_text(text)
        argv = [str(scn) if a == "SCN" else a for a in argv]
    assert cli.main(argv + ["--out", str(tmp_path / "run")] if argv[:2] == ["mission", "run"] else argv) == EXIT_USAGE
    err = capsys.readouterr().err
    assert err.endswith("\n") and err.count("\n") == 1, err
    assert re.match(r"^error: [^:\s]+: \S", err), err
    if line is not None and line.endswith("..."):
        assert err.startswith(line[:-3]), err
    elif line is not None:
        assert err.rstrip("\n") == line
    assert not (tmp_path / "run").exists()              # refused before anything was written or started


@pytest.mark.parametrize("argv, line", [
    (["-m", "sitl.cli", "mission", "run", "--uavs", "0"], "error: --uavs: must be in [1, 64] (MAX_UAVS), got 0"),
    (["-m", "companion.companion_proc", "--scenario", "nosuch", "--uav-id", "1", "--mavlink", "udpout:127.0.0.1:9"],
     "error: scenario: 'nosuch' not found (shipped: fixedwing, fixedwing_clutter, fixedwing_wind, paper, paper_vfeo, paper_vfeo_avoid, regress_7uav_receding; or a TOML file path; "
     "`skyweave scenarios` lists them)"),
])
def test_real_subprocess_prints_one_line_and_no_traceback(argv, line, tmp_path):
    env = dict(os.environ, PYTHONPATH=str(REPO))
    p = subprocess.run([sys.executable, *argv], cwd=str(tmp_path), env=env, capture_output=True, text=True,
                       timeout=120)
    assert p.returncode == EXIT_USAGE, p.stderr
    assert "Traceback" not in p.stderr and p.stderr == line + "\n"


@pytest.mark.parametrize("module, argv, field", [
    ("companion.companion_proc", [], "--uav-id, --mavlink"),
    ("companion.companion_proc", ["--uav-id", "1", "--mavlink", "x"], "--connect"),
    ("companion.muav", ["--dt", "0.04"], "--dt"),
    ("companion.muav", ["--uav-id", "1"], "--uav-id"),
    ("sitl.world", ["--scenario", "nosuch"], "scenario"),
    ("sitl.world", ["--duration", "nan"], "--duration"),
    ("sitl.lockstep_companion", ["--lockstep-port", "0"], "--lockstep-port"),
])
def test_process_entry_points(module, argv, field, capsys):
    mod = __import__(module, fromlist=["main"])
    assert mod.main(argv) == EXIT_USAGE
    err = capsys.readouterr().err
    assert err.startswith(f"error: {field}: ") and err.count("\n") == 1, err


def test_version_and_scenarios(capsys):
    assert cli.main(["--version"]) == 0
    assert capsys.readouterr().out == "skyweave 0.1.0\n"
    assert cli.main(["scenarios"]) == 0
    out = capsys.readouterr().out.splitlines()
    names = sorted(p.stem for p in SCENARIO_DIR.glob("*.toml"))
    assert [ln.split()[0] for ln in out] == names
    for ln in out:                                     # every shipped scenario has a description
        assert len(ln.split(None, 1)) == 2 and "(no description)" not in ln and "does not load" not in ln


def test_usage_error_format():
    assert str(UsageError("a.b", "bad\n  value")) == "a.b: bad value"
    assert str(UsageError.from_value_error(ValueError("uav[1].id: must be >= 1, got 0"))) == \
        "uav[1].id: must be >= 1, got 0"
    assert str(UsageError.from_value_error(ValueError("something odd"), "links")) == "links: something odd"
    assert str(UsageError.from_value_error(ValueError("failsafe.muav_timeout_s must be > 0, got -1"))) == \
        "failsafe.muav_timeout_s: must be > 0, got -1"
    with pytest.raises(UsageError, match=r"^failsafe\.muav_timeout_s: must be finite"):
        loads_scenario(FIXEDWING + "\n[failsafe]\nmuav_timeout_s = -1\n")


def test_bounds():
    assert MAX_UAVS == 64
    assert physics_steps(0.5) == 60 and physics_steps(0.1) == 12 and physics_steps(1 / 120) == 1
    with pytest.raises(ValueError, match=r"^dt_s: 0\.304167 s is not .* nearest valid: 0\.3 s \(36 steps\)"):
        physics_steps(0.3 + 1 / 240)
    assert loads_scenario(_fw('name = "fixedwing"', 'name = "fixed-wing_2.a"')).name == "fixed-wing_2.a"
    assert len(loads_scenario(_many_uavs(64).replace("radius_m = 20.0", "radius_m = 60.0", 1)).uavs) == 64


# ------------------------------------------------------------------ pre-flight (pure)
def test_preflight_flyable_and_observable():
    env = load_envelope()
    check_flyable(FW, env)
    with pytest.raises(UsageError, match=r"^uav\[0\]\.start_vel_enu_mps: start speed 0 m/s"):
        check_flyable(load_scenario("paper"), env)
    slow = loads_scenario(_fw("speed_mps = 25.0", "speed_mps = 16.0"))
    with pytest.raises(UsageError, match=r"^leader\.segment\[0\]\.speed_mps: 16 m/s is outside"):
        check_flyable(slow, env)
    three = FW.replace(uavs=FW.uavs[:3], altitude_offsets_m=FW.altitude_offsets_m[:3])
    with pytest.raises(UsageError, match="^--uavs: 3 UAVs cannot fuse"):
        check_observable(three)
    (w,) = check_observable(three, allow_unobservable=True)
    assert w.startswith("--allow-unobservable: 3 UAVs cannot fuse")
    assert check_observable(three.replace(obstacles=())) == [] and check_observable(FW) == []
    check_clear_start(FW)
    # an obstacle that appears later (here at 1 s) is not refused at load
    check_clear_start(loads_scenario(_obstacle_at(LEADER, appear_s=1.0)))


# ------------------------------------------------------------------ status and exit codes
@pytest.mark.parametrize("launcher, events, lost, status, code", [
    ("ok", [], [], "ok", 0),
    ("ok", [{"kind": "vfeo"}], [], "ok", 0),
    ("ok", [{"kind": "collision"}], [], "collision", 3),
    ("ok", [{"kind": "ground-impact"}], [], "ground-impact", 5),
    ("ok", [], [3], "uav-lost", 4),
    ("uav-lost", [], [3], "uav-lost", 4),              # --stop-on-uav-loss
    ("ok", [{"kind": "ground-impact"}, {"kind": "collision"}], [2], "collision", 3),
    ("ok", [{"kind": "ground-impact"}], [2], "ground-impact", 5),
    ("interrupted", [{"kind": "collision"}], [], "interrupted", 130),
    ("failed: world exited with 1", [{"kind": "collision"}], [1], "failed: world exited with 1", 1),
    (None, [], [], "failed: no status recorded", 1),
    ("weird", [], [], "failed: unknown launcher status 'weird'", 1),
])
def test_status_mapping(launcher, events, lost, status, code):
    s = final_status(launcher, events, lost)
    assert s == status and exit_code(s) == code


def test_typed_events_keep_the_json_format():
    assert ev.Collision(3.5, "s1", 2, 1.25).as_dict() == {"kind": "collision", "time_s": 3.5, "obstacle": "s1",
                                                          "uav_id": 2, "distance_m": 1.25}
    assert ev.Reallocate(1.0, (1, 2), (3,), ()).as_dict() == {"kind": "reallocate", "time_s": 1.0,
                                                              "uav_ids": [1, 2], "lost": [3], "joined": []}
    assert ev.VfeoRejected(2.0, "s2", 0.9, 1.1).as_dict()["kind"] == "vfeo-rejected"
    assert ev.GroundImpact(9.0, 4, 0.2).as_dict() == {"kind": "ground-impact", "time_s": 9.0, "uav_id": 4,
                                                      "altitude_m": 0.2}


def test_ground_impacts():
    pos = np.array([[0.0, 0.0, 100.0], [1.0, 2.0, GROUND_IMPACT_AGL_M - 0.01], [np.nan] * 3,
                    [0.0, 0.0, GROUND_IMPACT_AGL_M]])
    assert ground_impacts(pos, GROUND_IMPACT_AGL_M).tolist() == [1]
