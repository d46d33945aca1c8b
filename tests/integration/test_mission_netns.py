"""Several hosts: the mission with every UAV, the world and the MUAV in its own network namespace,
connected through the configured router endpoint (scripts/mission_netns). Skipped where the machine
does not allow network namespaces (needs root and `ip netns`)."""

import json
import os
import shutil
import subprocess
import uuid
from pathlib import Path

import pytest

pytestmark = pytest.mark.sitl
REPO = Path(__file__).resolve().parents[2]


def _netns_allowed() -> bool:
    if os.geteuid() != 0 or shutil.which("ip") is None:
        return False
    name = f"swprobe{uuid.uuid4().hex[:6]}"
    ok = subprocess.run(["ip", "netns", "add", name], capture_output=True).returncode == 0
    if ok:
        subprocess.run(["ip", "netns", "del", name], capture_output=True)
    return ok


@pytest.mark.skipif(not _netns_allowed(), reason="network namespaces not available (needs root and ip netns)")
def test_mission_across_network_namespaces(tmp_path):
    out = tmp_path / "netns"
    r = subprocess.run([str(REPO / "scripts" / "mission_netns"), "5", "6", "--out", str(out), "--quiet",
                        "--no-plots", "--dt", "0.2"], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
    s = json.loads((out / "summary.json").read_text())
    assert s["status"] == "ok" and s["cycles"] == 30 and not s["collision"]
    assert all(v == 0 for v in s["mesh_dropped"].values())
    # every process really ran in its own namespace: the router saw them over the bridge
    info = json.loads((out / "mission.json").read_text())["info"]
    assert "10.199.0.1" in info["router"][0]
    # issue 13: secure by default across hosts: TLS mesh with auth + ACL, signing, lockstep auth
    assert info["router"][0].startswith("tls/") and info["secure"] and info["signing"] and info["lockstep_auth"]
    assert not list(Path("/var/run/netns").glob("swns*")) if Path("/var/run/netns").exists() else True
