"""Issue 13 must-show, automated: "after SIGKILL of any one process at 50 % of a 400 s mission,
every other part is complete and the killed part keeps at least everything up to its last chunk".

One lockstep mission per process kind (the world, the MUAV, one SITL, one companion): the whole
400 s ``fixedwing`` scenario (``SKYWEAVE_KILL_TEST_DURATION_S`` to shorten it), 5 UAVs, dt 0.5 s (800 cycles), the kinematic stand-in vehicle,
records in chunks of 20 cycles, ``--kill NAME@200`` (cycle 400, 50 %). The launcher's own teardown
merges the parts; ``skyweave mission merge`` of the same folder gives the same parts.

Documented outcomes (docs/mission.md): a killed world or MUAV stops the lockstep mission
(``failed: <name> exited with -9 in flight: killed by SIGKILL``, exit 1), every other part
complete up to the stop; a killed SITL or companion loses that UAV (the launcher takes its
companion / autopilot down too), the mission flies on (``uav-lost``, exit 4) and every other
part is complete to the end."""

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from companion.recorder import load_part
from sitl.mission.mesh_record import load_run
from sitl.mission.status import EXIT_CODES

pytestmark = [pytest.mark.sitl, pytest.mark.slow]
REPO = Path(__file__).resolve().parents[2]
CHUNK = 20
DT_S = 0.5
#: the must-show's 400 s; SKYWEAVE_KILL_TEST_DURATION_S shortens it (the checks are the same at any
#: duration that is a multiple of 2 chunks: 40 s here on a loaded 2-core host)
DURATION_S = float(os.environ.get("SKYWEAVE_KILL_TEST_DURATION_S", "400"))
KILL_S = DURATION_S / 2.0
CYCLES = int(DURATION_S / DT_S)
KILL_CYCLE = int(KILL_S / DT_S)
UAVS = 5
PARTS = ["world", "muav", *(f"uav{u}" for u in range(1, UAVS + 1))]


@pytest.mark.parametrize("name, part, status", [
    ("world", "world", "failed: world exited with -9 in flight: killed by SIGKILL"),
    ("muav", "muav", "failed: muav exited with -9 in flight: killed by SIGKILL"),
    ("sitl2", "uav2", "uav-lost"),
    ("companion2", "uav2", "uav-lost"),
])
def test_sigkill_of_one_process_at_half_of_a_400_s_mission(tmp_path, name, part, status):
    out = tmp_path / "run"
    env = dict(os.environ, JSBSIM_DEBUG="0", MAVLINK20="1", PYTHONPATH=str(REPO))
    p = subprocess.run([sys.executable, "-m", "sitl.mission.launcher", "run", "fixedwing", "--out", str(out),
                        "--quiet", "--no-plots", "--model", "kinematic", "--uavs", str(UAVS), "--duration",
                        str(DURATION_S), "--record-chunk", str(CHUNK), "--kill", f"{name}@{KILL_S:g}"],
                       cwd=str(REPO), env=env, capture_output=True, text=True, timeout=1500)
    s = json.loads((out / "summary.json").read_text())
    assert s["status"] == status, (s["status"], p.stderr[-3000:])
    assert p.returncode == EXIT_CODES["failed" if status.startswith("failed") else status]
    kills = {k["name"]: k["cycle"] for k in json.loads((out / "mission.json").read_text())["info"]["kills"]}
    assert kills == {name: KILL_CYCLE}
    stops = name in ("world", "muav")
    # the killed part: every chunk before the kill (at least up to the last chunk boundary)
    killed = load_part(out, part)
    assert s["parts"][part] == "partial"
    assert killed.rows >= (KILL_CYCLE // CHUNK) * CHUNK, (part, killed.rows)
    np.testing.assert_allclose(killed.arrays["time_s"], DT_S * np.arange(killed.rows))
    # every other part complete: to the end, or up to the stop when the lockstep mission stopped
    for other in PARTS:
        if other == part:
            continue
        assert s["parts"][other] == "complete", (other, s["parts"])
        rows = load_part(out, other).rows
        assert rows >= (KILL_CYCLE if stops else CYCLES), (other, rows)
    run = load_run(out)
    T = len(run["time_s"])
    if part == "world":
        assert T == killed.rows            # the merged record is the referee's time line
    else:
        assert T >= (KILL_CYCLE if stops else CYCLES), T
    i = PARTS.index(part) - 2 if part.startswith("uav") else None
    if i is not None:       # the killed UAV's commands are in the merged record up to its last chunk
        assert np.isfinite(run["v_cmd_enu_mps"][: (KILL_CYCLE // CHUNK) * CHUNK, i, :2]).all()
    # the merge of the same folder afterwards (`skyweave mission merge RUN`) gives the same parts
    m = subprocess.run([sys.executable, "-m", "sitl.cli", "mission", "merge", str(out)], cwd=str(REPO), env=env,
                       capture_output=True, text=True, timeout=300)
    assert json.loads((out / "summary.json").read_text())["parts"] == s["parts"], m.stderr[-2000:]
    print(f"{name}: status {s['status']!r}, exit {p.returncode}, killed part {part} {killed.rows} rows "
          f"(kill at cycle {KILL_CYCLE}), merged {T} rows, wall {s.get('wall_s')}")
