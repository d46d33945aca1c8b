"""Issue 12 item 7: the companion's runtime imports neither torch nor gymnasium (those are the
``skyweave[train]`` extra), checked in a fresh interpreter (a subprocess: this test process may
already hold them)."""

from __future__ import annotations

import os
import subprocess
import sys
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]

_PROBE = """
import sys
import companion.companion_proc, companion.muav, companion.pipeline.followers
import dataclasses
from companion.scenario import load_scenario
scn = load_scenario('fixedwing')
scn = scn.replace(follower=dataclasses.replace(scn.follower, kind='policy'))   # the default is deadbeat (issue 15)
companion.pipeline.followers.make_follower(scn)        # the policy follower: numpy export
bad = sorted(m for m in sys.modules if m.split('.')[0] in ('torch', 'gymnasium'))
print('BAD', bad)
"""


def test_companion_runtime_imports_no_torch_or_gymnasium():
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    r = subprocess.run([sys.executable, "-c", _PROBE], capture_output=True, text=True, env=env, cwd=ROOT,
                       timeout=120)
    assert r.returncode == 0, r.stderr[-2000:]
    assert "BAD []" in r.stdout, r.stdout


def test_torch_and_gymnasium_are_the_train_extra():
    meta = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    names = lambda reqs: {q.split("==")[0].strip().lower() for q in reqs}  # noqa: E731
    assert not {"torch", "gymnasium"} & names(meta["dependencies"])
    assert {"torch", "gymnasium"} <= names(meta["optional-dependencies"]["train"])
    assert '".[test,train]"' in (ROOT / "scripts" / "_bootstrap.sh").read_text()
