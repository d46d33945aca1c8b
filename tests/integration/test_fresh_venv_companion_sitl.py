"""Issue 12 item 7 in a REAL fresh venv: the companion runtime installs and flies without torch.

A venv is made in ``tmp_path`` (``python -m venv --without-pip``, no system site packages: ensurepip
took over 10 min on this loaded machine; the main venv's pip installs into it with ``pip --python``)
and gets the project itself (a wheel built from this checkout, installed ``--no-deps``: no extras, so
neither torch nor gymnasium) plus the companion's runtime dependencies at the pins of
``pyproject.toml`` (:data:`RUNTIME`; pip resolves theirs, from its cache or the configured index). In it ``import torch`` and ``import gymnasium`` fail, and
``companion`` is imported from the venv's own site-packages, where the shipped policy's numpy export
(``awpf_fixedwing.npz``, package data) loads. Then a short lockstep SITL mission runs its world, MUAV
and autopilots from this checkout (the main venv) and its companions from the fresh venv
(``skyweave mission run --companion-python``: no PYTHONPATH, not in the checkout's folder): every
companion passes its start-up checks and commands its aircraft every cycle.

Skipped (with pip's words) only when pip cannot reach an index; the time it takes is logged.
"""

from __future__ import annotations

import json
import logging
import os
import re
import subprocess
import sys
import time
import tomllib
from pathlib import Path

import numpy as np
import pytest

pytestmark = [pytest.mark.sitl, pytest.mark.slow]
log = logging.getLogger(__name__)
ROOT = Path(__file__).resolve().parents[2]
#: what the companion processes import (companion + sitl.lockstep_companion; pymavlink brings lxml,
#: fastcrc): not jsbsim, matplotlib, tqdm, torch or gymnasium
RUNTIME = ("numpy", "scipy", "pymavlink", "eclipse-zenoh", "cryptography", "threadpoolctl", "pyserial")
NETWORK_ERRORS = re.compile(r"Could not find a version|No matching distribution|Connection|Network is unreachable|"
                            r"Temporary failure in name resolution|Max retries exceeded", re.I)


def _pins() -> list[str]:
    deps = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["dependencies"]
    by_name = {re.split(r"[=<>!~ ]", d, 1)[0].lower(): d for d in deps}
    return [by_name[n] for n in RUNTIME]


def _pip(py: Path, *args: str, timeout: float = 2400, verb: str = "install") -> subprocess.CompletedProcess:
    """The main venv's pip acting on the fresh venv's interpreter ``py`` (``pip --python``);
    ``--no-compile``: no byte-compiling of scipy's thousands of files (minutes on a loaded machine)."""
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}
    extra = ["--no-compile"] if verb == "install" else []
    return subprocess.run([sys.executable, "-m", "pip", "--python", str(py), verb, "--disable-pip-version-check",
                           "-q", *extra, *args], capture_output=True, text=True, timeout=timeout, env=env,
                          cwd=str(py.parents[1]))


def test_a_fresh_torch_free_venv_runs_a_companion_against_a_sitl(tmp_path):
    t0 = time.monotonic()
    venv = tmp_path / "venv"
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(venv)], check=True, timeout=300)
    py = venv / "bin" / "python"
    t_venv = time.monotonic() - t0
    r = _pip(py, *_pins())
    if r.returncode != 0 and NETWORK_ERRORS.search(r.stderr + r.stdout):
        pytest.skip(f"pip cannot reach an index: {(r.stderr or r.stdout).strip().splitlines()[-1]}")
    assert r.returncode == 0, r.stderr[-2000:]
    wheels = tmp_path / "wheels"            # the project's wheel, built by the main venv (its setuptools)
    w = subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q", "-w",
                        str(wheels), str(ROOT)], capture_output=True, text=True, timeout=900,
                       env={k: v for k, v in os.environ.items() if k != "PYTHONPATH"})
    assert w.returncode == 0, w.stderr[-2000:]
    r = _pip(py, "--no-deps", *map(str, wheels.glob("skyweave-*.whl")))
    assert r.returncode == 0, r.stderr[-2000:]
    t_install = time.monotonic() - t0
    clean = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH",)}
    # the default follower is the analytic law (issue 15 item 4): select the shipped actor, which is
    # what must run without torch
    probe = subprocess.run([str(py), "-c", "import dataclasses, importlib.util as u, json, companion\n"
                            "from companion.pipeline.followers import make_follower\n"
                            "from companion.scenario import load_scenario\n"
                            "scn = load_scenario('fixedwing')\n"
                            "scn = scn.replace(follower=dataclasses.replace(scn.follower, kind='policy'))\n"
                            "f = make_follower(scn)\n"
                            "print(json.dumps({'torch': u.find_spec('torch') is not None,\n"
                            "  'gymnasium': u.find_spec('gymnasium') is not None, 'file': companion.__file__,\n"
                            "  'follower': getattr(f, 'name', type(f).__name__)}))"],
                           capture_output=True, text=True, env=clean, cwd=str(tmp_path), timeout=300)
    assert probe.returncode == 0, probe.stderr[-2000:]
    info = json.loads(probe.stdout.strip().splitlines()[-1])
    assert not info["torch"] and not info["gymnasium"], info
    assert Path(info["file"]).resolve().is_relative_to(venv.resolve()), info     # the installed copy
    assert "shipped:fixedwing" in str(info["follower"]), info
    torch = subprocess.run([str(py), "-c", "import torch"], capture_output=True, text=True, env=clean,
                           cwd=str(tmp_path), timeout=120)
    assert torch.returncode != 0 and "No module named 'torch'" in torch.stderr
    # the mission: world, MUAV, autopilots from this checkout; companions from the fresh venv
    run = tmp_path / "run"
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    m = subprocess.run([sys.executable, "-m", "sitl.cli", "mission", "run", "fixedwing", "--uavs", "2",
                        "--allow-unobservable", "--duration", "6", "--model", "kinematic", "--out", str(run),
                        "--no-plots", "--quiet", "--companion-python", str(py), "--follower", "policy"],
                       cwd=ROOT, env=env, capture_output=True, text=True, timeout=400)
    t_all = time.monotonic() - t0
    log.info("fresh venv: venv %.0f s, installs done at %.0f s, mission done at %.0f s (load %s)",
             t_venv, t_install, t_all, os.getloadavg())
    assert m.returncode == 0, m.stdout[-1500:] + m.stderr[-1500:]
    assert json.loads((run / "summary.json").read_text())["status"] == "ok"
    launch = (run / "logs" / "companion1.log").read_text(errors="replace")
    assert "Traceback" not in launch, launch[-2000:]
    for u in (1, 2):
        rows = np.load(run / f"uav{u}.npz")
        assert len(rows["time_s"]) == 12 and rows["setpoint_sent"].all()
        chk = [e for e in json.loads((run / f"uav{u}.json").read_text())["events"] if e["kind"] == "startup-checks"][0]
        assert chk["autopilot_found"] and chk["armed"] and chk["mode"] == "GUIDED" and chk["gps_fix_type"] >= 3
        sitl = json.loads((run / "logs" / f"sitl{u}.json").read_text())     # the autopilot's side
        assert sitl["counters"]["setpoints"] >= 12 and sitl["counters"]["guid_tmo"] == 0, sitl["counters"]
        assert sitl["mode"] == 15 and sitl["armed"]             # ArduPlane GUIDED, still armed

