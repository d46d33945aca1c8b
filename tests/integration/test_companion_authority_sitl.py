"""Issue 12: an independent ground station (pymavlink, its own link on UAV 1's SITL port) on a
flying REALTIME mission (3 UAVs, kinematic SITL model; MAVLink signing on, the GCS holds UAV 1's key). For each of RTL, MANUAL, LOITER and FBWA
commanded by the GCS the companion releases in the cycle it sees the mode, sends no setpoint while
released and no DO_SET_MODE (counted in the SITL's per-sender mode-request log) until the GCS
re-engages it with MAV_CMD_USER_1 (routed by the SITL to component 191), and the MUAV reallocates
the other UAVs. A gimbal (component 154) heartbeating MANUAL throughout causes no mode request.
Disarm releases in the cycle it is seen; engaging while disarmed is refused with a reason.
Every wait is bounded; the launcher is always stopped."""

from __future__ import annotations

import json
import logging
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from companion.signing import load_key

pytestmark = [pytest.mark.sitl, pytest.mark.slow]
log = logging.getLogger(__name__)
ROOT = Path(__file__).resolve().parents[2]
MODES = ("RTL", "MANUAL", "LOITER", "FBWA")
DURATION_S = 300.0      # the test stops the mission (SIGINT) once the GCS sequence is done
STEP_TIMEOUT_S = 30.0
REALLOCATE_S = 2.0      # realtime: the MUAV reallocates within this after the companion released (s)   # bound of each wait for the companion's answer (its routed HEARTBEAT)


class _Gcs:
    """A ground station (sysid 255 / comp 190) and a gimbal (sysid 1 / comp 154) on the SITL's port."""

    def __init__(self, port: int, key: bytes | None = None) -> None:
        self.gcs = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=255, source_component=190)
        if key is not None:         # the pilot's GCS holds the UAV's signing key (docs/security.md)
            self.gcs.setup_signing(key, sign_outgoing=True)
        self.gimbal = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=1,
                                                 source_component=154)
        self.boot_s = 0.0           # the SITL's time (GLOBAL_POSITION_INT.time_boot_ms)
        self.texts: list[str] = []
        self.acks: list = []
        self.companion_status: int | None = None    # HEARTBEAT.system_status of component 191 (routed)
        self._hb = 0.0
        self._gpi_rx = -1e9

    def pump(self, seconds: float) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            if time.monotonic() >= self._hb:
                self._hb = time.monotonic() + 0.5
                self.gcs.mav.heartbeat_send(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
                self.gimbal.mav.heartbeat_send(mavlink.MAV_TYPE_GIMBAL, mavlink.MAV_AUTOPILOT_INVALID, 0, 0,
                                               mavlink.MAV_STATE_ACTIVE)   # custom_mode 0 = MANUAL
                if time.monotonic() - self._gpi_rx > 1.0:  # this link's own stream (time_boot_ms: SITL clock)
                    self.gcs.mav.command_long_send(1, 1, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                                                   mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, 100_000, 0, 0, 0, 0, 0)
            m = self.gcs.recv_match(blocking=True, timeout=0.05)
            while m is not None:
                t = m.get_type()
                if t == "GLOBAL_POSITION_INT" and m.get_srcComponent() == 1:
                    self.boot_s = m.time_boot_ms / 1000.0
                    self._gpi_rx = time.monotonic()
                elif t == "STATUSTEXT":
                    self.texts.append(f"{m.get_srcComponent()}:{m.text}")
                elif t == "HEARTBEAT" and m.get_srcComponent() == 191:
                    self.companion_status = m.system_status
                elif t == "COMMAND_ACK":
                    self.acks.append(m)
                m = self.gcs.recv_match(blocking=False)
            self.gimbal.recv_match(blocking=False)

    def until(self, cond, timeout_s: float = STEP_TIMEOUT_S) -> bool:
        """Pump until ``cond()`` (bounded); paced by the companion, not by the wall clock (a loaded
        machine runs the mission slower than real time)."""
        end = time.monotonic() + timeout_s
        while not cond() and time.monotonic() < end:
            self.pump(0.2)
        return bool(cond())

    def set_mode(self, name: str) -> float:
        t = self.boot_s
        self.gcs.mav.command_long_send(1, 1, mavlink.MAV_CMD_DO_SET_MODE, 0, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                                       _mode_number(name), 0, 0, 0, 0, 0)
        return t

    def engage(self) -> float:
        t = self.boot_s
        self.gcs.mav.command_long_send(1, 191, mavlink.MAV_CMD_USER_1, 0, 1, 0, 0, 0, 0, 0, 0)
        return t

    def disarm(self) -> float:
        t = self.boot_s
        self.gcs.mav.command_long_send(1, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0, 21196, 0, 0, 0, 0, 0)
        return t

    def close(self) -> None:
        self.gcs.close()
        self.gimbal.close()


def _mode_number(name: str) -> int:
    """ArduPlane custom_mode of ``name`` (pymavlink's mode_mapping_apm: number -> name)."""
    return {v: k for k, v in mavutil.mode_mapping_apm.items()}[name]


@pytest.mark.parametrize("clock", ["realtime", "lockstep"])
def test_gcs_mode_changes_release_the_companion_and_reengage_resumes(tmp_path, clock):
    """realtime: what the issue asks; lockstep: the same GCS sequence, deterministic. Both check the
    companion, the autopilot's log and the MUAV's reallocation (a realtime MUAV that falls behind
    skips to the present TICK, companion.mesh.proc.MeshProcess.wait_tick, so it stays in step)."""
    run = tmp_path / "run"
    env = {**os.environ, "PYTHONPATH": str(ROOT), "MAVLINK20": "1"}
    # signed (the default): the GCS signs with UAV 1's key from the run folder (RUN/keys/uav0.key), as
    # a pilot's MAVProxy does with `signing key $(cat RUN/keys/uav0.passphrase)`; the gimbal is unsigned
    # (its HEARTBEATs are read-only, accepted unsigned)
    cmd = [sys.executable, "-m", "sitl.cli", "mission", "run", "fixedwing", "--clock", clock, "--uavs", "3",
           "--allow-unobservable", "--duration", str(DURATION_S), "--model", "kinematic", "--out", str(run), "--no-plots", "--quiet"]
    proc = subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            start_new_session=True)
    gcs = None
    sent: list[tuple[str, float]] = []
    try:
        end = time.monotonic() + 90.0
        while not (run / "gcs.json").exists() and time.monotonic() < end and proc.poll() is None:
            time.sleep(0.2)
        ep = json.loads((run / "gcs.json").read_text())[0]
        gcs = _Gcs(int(ep["gcs_connect"].rsplit(":", 1)[1]), load_key(run / "keys" / "uav0.key"))
        # the mission is flying when UAV 1's companion heartbeats ACTIVE (engaged; routed by the SITL)
        end = time.monotonic() + 120.0
        while gcs.companion_status != mavlink.MAV_STATE_ACTIVE and time.monotonic() < end:
            gcs.pump(0.5)
        assert gcs.companion_status == mavlink.MAV_STATE_ACTIVE, gcs.texts[-10:]
        gcs.pump(3.0)
        assert gcs.boot_s > 0.0, "no GLOBAL_POSITION_INT on the GCS link"
        active = lambda: gcs.companion_status == mavlink.MAV_STATE_ACTIVE  # noqa: E731
        standby = lambda: gcs.companion_status == mavlink.MAV_STATE_STANDBY  # noqa: E731
        for name in MODES:
            sent.append((name, gcs.set_mode(name)))
            assert gcs.until(standby), f"no release after {name}"
            gcs.pump(1.0)
            sent.append(("engage", gcs.engage()))
            assert gcs.until(active), f"no re-engage after {name}"
            gcs.pump(2.0)
        sent.append(("disarm", gcs.disarm()))
        assert gcs.until(standby), "no release after the disarm"
        gcs.pump(1.0)
        sent.append(("engage-disarmed", gcs.engage()))
        gcs.until(lambda: any("not armed" in s for s in gcs.texts), 10.0)
        gcs.pump(1.0)
        proc.send_signal(signal.SIGINT)             # stop the mission (the launcher saves every record)
        out, _ = proc.communicate(timeout=120.0)
    finally:
        if gcs is not None:
            gcs.close()
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(timeout=30)
    log.info("GCS sent (SITL time): %s", sent)
    summary = json.loads((run / "summary.json").read_text())
    assert summary["status"] == "interrupted", out.decode(errors="replace")[-1500:]
    assert any("191:" in s and "not armed" in s for s in gcs.texts), gcs.texts[-10:]  # the GCS was told
    u1 = json.loads((run / "uav1.json").read_text())
    ev = u1["events"]
    auth = [e for e in ev if e["kind"] == "authority"]
    log.info("authority transitions: %s", [(round(e["time_s"], 2), e["to"], e["cause"]) for e in auth])
    # released once per GCS mode, then by the disarm; engaged at start and after each re-engage
    rel = [e for e in auth if e["to"] == "released"]
    assert len(rel) == len(MODES) + 1, auth
    for name, e in zip(MODES, rel):
        assert name in e["cause"], (name, e)
        seen = [m for m in ev if m["kind"] == "autopilot-mode" and m["mode"] == name]
        assert seen and abs(seen[0]["time_s"] - e["time_s"]) < 1e-6     # the cycle it was seen
    assert "disarm" in rel[-1]["cause"].lower()
    disarm_seen = [m for m in ev if m["kind"] == "autopilot-armed" and not m["armed"]]
    assert disarm_seen and abs(disarm_seen[0]["time_s"] - rel[-1]["time_s"]) < 1e-6
    assert [e["to"] for e in auth].count("engaged") == 1 + len(MODES)
    refused = [e for e in ev if e["kind"] == "engage-refused"]
    assert refused and "not armed" in refused[-1]["reason"], refused
    # no setpoint in any released cycle
    a = np.load(run / "uav1.npz")
    tt, sent_sp = a["time_s"], a["setpoint_sent"].astype(bool)
    bounds = [(e["time_s"], e["to"]) for e in auth]
    for (t0, st), nxt in zip(bounds, bounds[1:] + [(np.inf, None)]):
        win = (tt >= t0 - 1e-9) & (tt < nxt[0] - 1e-9)
        if st == "released":
            assert not sent_sp[win].any(), (t0, st)
    assert sent_sp[-1] == False  # noqa: E712  (released by the disarm at the end)
    # the SITL's log: the companion's mode requests only after a GCS engage, never after a GCS mode
    sitl = json.loads((run / "logs" / "sitl1.json").read_text())
    reqs = sitl["mode_requests"]
    comp = [t for t, who in reqs if who == "1/191"]
    gcs_modes = [t for t, who in reqs if who == "255/190"]
    assert len(gcs_modes) == len(MODES)
    engages = [t for n, t in sent if n == "engage"]
    for i, (t_mode, t_eng) in enumerate(zip(gcs_modes, engages)):
        between = [t for t in comp if t_mode <= t < t_eng - 0.3]
        assert not between, (MODES[i], t_mode, t_eng, between)
    assert len(comp) >= len(MODES)                 # each re-engage requested GUIDED
    assert not [t for t in comp if t >= sent[-2][1] - 0.3]   # none after the disarm
    # the gimbal's heartbeats were seen and ignored
    # (signed mission: the gimbal's unsigned HEARTBEATs, routed by the autopilot, are dropped before the
    # authority would ignore them: by the signed-link pre-filter, not_signed, or the signature check, bad_data)
    assert (u1["authority"]["heartbeats_ignored"] > 0 or u1["mavlink_rejected"]["bad_data"] > 0
            or u1["mavlink_rejected"].get("not_signed", 0) > 0)
    # the MUAV reallocated UAV 1 out of the formation at each release and back after each engage
    # (realtime: within REALLOCATE_S of the companion's release; a realtime MUAV may miss one
    # cycle's STATE, which shows as one more engaged/released pair, so counted as "at least")
    muav = json.loads((run / "muav.json").read_text())["events"]
    m_rel = [e["time_s"] for e in muav if e["kind"] == "uav-released" and e["uav_id"] == 1]
    m_lost = [e["time_s"] for e in muav if e["kind"] == "reallocate" and 1 in e["lost"]]
    for e in rel:
        assert any(e["time_s"] - 1e-6 <= t <= e["time_s"] + REALLOCATE_S for t in m_rel), (e, m_rel)
        assert any(e["time_s"] - 1e-6 <= t <= e["time_s"] + REALLOCATE_S for t in m_lost), (e, m_lost)
    if clock == "lockstep":
        assert len(m_rel) == len(MODES) + 1
    assert sum(e["kind"] == "uav-engaged" and e["uav_id"] == 1 for e in muav) >= len(MODES)
    log.info("MUAV: released at %s, reallocated without UAV 1 at %s (record mesh counters: %s skipped ticks)",
             m_rel, m_lost, json.loads((run / "muav.json").read_text())["mesh"].get("ticks_skipped"))
    # resumed formation flight: setpoints sent again after each re-engage
    for (t0, st), nxt in zip(bounds, bounds[1:] + [(np.inf, None)]):
        win = (tt >= t0 + 1.0) & (tt < nxt[0] - 1e-9)
        if st == "engaged" and win.sum() >= 2:
            assert sent_sp[win].all(), (t0, st)
