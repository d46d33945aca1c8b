"""Mesh security on loopback with real zenoh sessions: TLS (mTLS) + user/password + the ACL of
companion.mesh.security. A session without the MUAV's credentials cannot inject VFTs or obstacle
estimates, a UAV's credentials cannot publish under another UAV's keys, a correctly credentialed
session still works; the same injection against an unsecured router does arrive (positive control)."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest

from companion.mesh import codec
from companion.mesh.keys import Keys
from companion.mesh.security import MeshSecurity, tls_endpoint, write_mission_security
from companion.mesh.session import (
    MeshNode,
    PresenceTracker,
    free_tcp_port,
    open_session,
    router_endpoint,
)
from companion.records import FormationTargets, ObstacleEstimate

MISSION = "sec1"
K = Keys(MISSION)
UAVS = (1, 2, 3)
INJECTED_CYCLE = 666          #: cycle number of every injected message (the receiver must never see it)
FENCE_CYCLE = 667


def _vfts(cycle: int, rng) -> codec.VftsMsg:
    ft = FormationTargets(time_s=1.0, uav_ids=UAVS, targets_enu_m=rng.normal(size=(3, 3)) * 1e3,
                          angles_rad=np.zeros(3), leader_position_enu_m=np.zeros(3),
                          leader_velocity_enu_mps=np.array([25.0, 0, 0]), radius_m=20.0)
    return codec.VftsMsg(1, cycle, ft, slot=codec.SLOT_NOW)


def _obstacles(cycle: int) -> codec.ObstaclesMsg:
    est = ObstacleEstimate(time_s=1.0, position_enu_m=np.array([10.0, 0, 100]), velocity_enu_mps=np.zeros(3),
                           covariance=np.eye(6))
    return codec.ObstaclesMsg(1, cycle, 1.0, (codec.TrackMsg(0, est, 1.0),))


def _state(uav: int, cycle: int) -> codec.StateMsg:
    return codec.StateMsg(uav, cycle, 1.0, np.array([0.0, 0, 100]), np.array([25.0, 0, 0]))


class Receiver:
    """A legitimate companion's view: every valid VFTS / OBSTACLES / STATE it receives."""

    def __init__(self, node: MeshNode) -> None:
        self.node = node
        self.got: list[tuple[str, int, int]] = []          # (kind, sender, cycle)
        self.cond = threading.Condition()
        for key in (K.vfts, K.obstacle, K.state("*")):
            node.subscribe(key, self._on)
        self.presence = PresenceTracker(K, node.session)

    def _on(self, msg, key) -> None:
        kind, _ = K.parse(key)
        sender = msg.uav_id if isinstance(msg, codec.StateMsg) else msg.sender_id
        with self.cond:
            self.got.append((kind, sender, msg.cycle))
            self.cond.notify_all()

    def seen(self, kind: str, sender: int | None, cycle: int) -> bool:
        with self.cond:
            return any(k == kind and (sender is None or s == sender) and c == cycle for k, s, c in self.got)

    def wait(self, kind, sender, cycle, timeout_s: float = 10.0) -> bool:
        end = time.monotonic() + timeout_s
        with self.cond:
            while not any(k == kind and (sender is None or s == sender) and c == cycle for k, s, c in self.got):
                left = end - time.monotonic()
                if left <= 0:
                    return False
                self.cond.wait(left)
        return True


def _until(publish, arrived, timeout_s: float = 15.0) -> bool:
    """Publish a probe every 0.1 s until ``arrived()`` (subscription routing takes a load-dependent time)."""
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        publish()
        t = time.monotonic() + 0.1
        while time.monotonic() < t:
            if arrived():
                return True
            time.sleep(0.01)
    return False


def _inject(attacker: MeshNode, rng) -> None:
    """Codec-valid messages a receiver would accept: VFTs and obstacles as 'the MUAV', UAV 2's state,
    and a liveliness token of a UAV 7 that does not exist."""
    for _ in range(5):
        attacker.publish(K.vfts, _vfts(INJECTED_CYCLE, rng))
        attacker.publish(K.obstacle, _obstacles(INJECTED_CYCLE))
        attacker.publish(K.state(2), _state(2, INJECTED_CYCLE))
    attacker.declare_alive("companion", 7)


@pytest.fixture()
def secured(tmp_path):
    ms = write_mission_security(tmp_path / "security", MISSION, UAVS)
    ep = tls_endpoint(free_tcp_port())
    router = open_session("router", listen=[ep], security=ms.router)
    nodes = []

    def client(sec: MeshSecurity, endpoint: str = ep) -> MeshNode:
        n = MeshNode(K, open_session("client", connect=[endpoint], security=sec))
        nodes.append(n)
        return n

    yield ms, ep, client
    for n in nodes:
        n.close()
    router.close()


def test_acl_blocks_injection_and_impersonation_credentialed_sessions_work(secured, rng):
    ms, ep, client = secured
    rx = Receiver(client(ms.client("uav2")))          # companion 2: the receiver
    muav = client(ms.client("muav"))
    # positive control: the MUAV's VFTs and obstacles reach companion 2
    assert _until(lambda: muav.publish(K.vfts, _vfts(1, rng)), lambda: rx.seen("vfts", 1, 1))
    muav.publish(K.obstacle, _obstacles(1))
    assert rx.wait("obstacle", 1, 1)

    # an insider: UAV 3's valid credentials and certificate
    uav3 = client(ms.client("uav3"))
    uav3.declare_alive("companion", 3)
    assert _until(lambda: uav3.publish(K.state(3), _state(3, 1)), lambda: rx.seen("state", 3, 1))
    assert rx.presence.wait_for("companion", [3], timeout_s=10.0)        # its own token is allowed
    _inject(uav3, rng)
    uav3.publish(K.state(3), _state(3, FENCE_CYCLE))     # same session, same link: after the injections
    assert rx.wait("state", 3, FENCE_CYCLE)
    # a stolen password without the MUAV's key: UAV 3's certificate with the MUAV's user/password
    m, c3 = ms.client("muav"), ms.client("uav3")
    thief = client(MeshSecurity(root_ca=c3.root_ca, cert=c3.cert, key=c3.key, user="muav", password=m.password))
    _inject(thief, rng)
    # no ordering across sessions: the MUAV's fence comes after the thief's puts were sent; then 1 s more
    assert _until(lambda: muav.publish(K.vfts, _vfts(FENCE_CYCLE, rng)), lambda: rx.seen("vfts", 1, FENCE_CYCLE))
    time.sleep(1.0)
    for kind in ("vfts", "obstacle", "state"):
        assert not rx.seen(kind, None, INJECTED_CYCLE), f"injected {kind} arrived: {rx.got}"
    assert 7 not in rx.presence.present("companion")
    assert rx.node.counter.dropped == 0                  # never delivered at all (not even to be dropped)
    # and UAV 3 still works on its own keys after the attempt
    uav3.publish(K.state(3), _state(3, FENCE_CYCLE + 1))
    assert rx.wait("state", 3, FENCE_CYCLE + 1)


def test_sessions_without_valid_credentials_cannot_even_connect(secured):
    ms, ep, client = secured
    c2 = ms.client("uav2")
    port = int(ep.rsplit(":", 1)[1])
    attempts = {
        "plain tcp, no TLS, no password": lambda: MeshNode(K, open_session(
            "client", connect=[router_endpoint(port)])),
        "TLS without client certificate or password": lambda: client(MeshSecurity(root_ca=c2.root_ca, mtls=False)),
        "UAV 2's certificate, wrong password": lambda: client(MeshSecurity(
            root_ca=c2.root_ca, cert=c2.cert, key=c2.key, user="uav2", password="not-" + c2.password)),
        "UAV 2's certificate, no password": lambda: client(MeshSecurity(root_ca=c2.root_ca, cert=c2.cert,
                                                                        key=c2.key)),
    }
    for what, attempt in attempts.items():
        with pytest.raises(Exception, match="(?i)unable to connect"):
            attempt()
            pytest.fail(f"{what}: the session opened")
    # control: the right ones connect
    client(c2)


def test_positive_control_the_same_injection_arrives_without_security(rng):
    """Without security the very same messages are accepted: the test above can fail."""
    ep = router_endpoint(free_tcp_port())
    router = open_session("router", listen=[ep])
    rx = Receiver(MeshNode(K, open_session("client", connect=[ep])))
    attacker = MeshNode(K, open_session("client", connect=[ep]))
    try:
        assert _until(lambda: attacker.publish(K.state(3), _state(3, 1)), lambda: rx.seen("state", 3, 1))
        _inject(attacker, rng)
        attacker.publish(K.state(3), _state(3, FENCE_CYCLE))
        assert rx.wait("state", 3, FENCE_CYCLE)
        for kind, sender in (("vfts", 1), ("obstacle", 1), ("state", 2)):
            assert rx.seen(kind, sender, INJECTED_CYCLE), kind
        assert rx.presence.wait_for("companion", [7], timeout_s=10.0)
    finally:
        attacker.close()
        rx.node.close()
        router.close()


# ============================================================================ a running mission
class MissionAttacker(threading.Thread):
    """From the mission's start-up to its end: an insider with UAV 2's credentials (``--secure``: its
    settings file from the run folder; else plain TCP) floods codec-valid VFTs and obstacles as 'the
    MUAV' and states as UAV 1 (cycle 999 999: never consumed, only counted by the receivers). Also
    tries to connect without credentials. Publishes only after it has seen the mission's first TICK."""

    def __init__(self, endpoint: str, sec_file=None, rng=None) -> None:
        super().__init__(daemon=True)
        self.endpoint, self.sec_file, self.rng = endpoint, sec_file, rng
        self.stop = threading.Event()
        self.ticks = 0
        self.injected = 0
        self.unauthenticated_refused: list[str] = []
        self.error = None

    def _open(self):
        end = time.monotonic() + 60.0
        while not self.stop.is_set() and time.monotonic() < end:
            try:
                sec = MeshSecurity.from_file(self.sec_file) if self.sec_file is not None else None
                return MeshNode(MK, open_session("client", connect=[self.endpoint], security=sec))
            except Exception:           # the run folder / router is not there yet
                time.sleep(0.05)
        raise TimeoutError("attacker could not connect")

    def run(self) -> None:
        try:
            node = self._open()
            if self.sec_file is not None:
                port = int(self.endpoint.rsplit(":", 1)[1])
                ca = MeshSecurity.from_file(self.sec_file).root_ca
                for what, sec, ep in (("plain tcp", None, router_endpoint(port)),
                                      ("tls, no certificate, no password", MeshSecurity(root_ca=ca, mtls=False),
                                       self.endpoint)):
                    try:
                        open_session("client", connect=[ep], security=sec).close()
                    except Exception:
                        self.unauthenticated_refused.append(what)

            def on_tick(msg, key):
                self.ticks += 1

            node.subscribe(MK.tick, on_tick)
            ft = FormationTargets(time_s=1.0, uav_ids=(1, 2), targets_enu_m=np.full((2, 3), 5e3),
                                  angles_rad=np.zeros(2), leader_position_enu_m=np.zeros(3),
                                  leader_velocity_enu_mps=np.zeros(3), radius_m=20.0)
            cyc = 999_999
            while not self.stop.is_set():
                if self.ticks:
                    node.publish(MK.vfts, codec.VftsMsg(1, cyc, ft, slot=codec.SLOT_NOW))
                    node.publish(MK.obstacle, _obstacles(cyc))
                    node.publish(MK.state(1), _state(1, cyc))
                    self.injected += 3
                time.sleep(0.005)
            node.close()
        except Exception as exc:        # reported by the test
            self.error = exc


MK = Keys("secm")


def _companion_expected_received(n_cycles: int, n_uavs: int, sense_every: int) -> int:
    """Valid messages a companion receives in a lockstep mission: TICK per cycle + the stop tick,
    every STATE, VFTS now + ahead per cycle (+ plan on sensing cycles), OBSTACLES, its ECHO, and
    the DONE of the world and of the MUAV per cycle (they end its waits: companion.mesh.lockstep)."""
    n_sense = len(range(0, n_cycles, sense_every))
    return (n_cycles + 1) + n_uavs * n_cycles + 2 * n_cycles + n_sense + n_cycles + n_sense + 2 * n_cycles


@pytest.mark.sitl
def test_running_secure_mission_ignores_an_insider_and_flies_as_without_security(tmp_path, rng):
    import json

    from sitl.mission.launcher import run
    from sitl.mission.mesh_record import load_run

    runs = {}
    for secure in (True, False):
        port = free_tcp_port()
        out = tmp_path / ("secure" if secure else "open")
        ep = tls_endpoint(port) if secure else router_endpoint(port)
        att = MissionAttacker(ep, out / "security" / "uav2.json" if secure else None, rng)
        att.start()
        try:
            s = run(["fixedwing", "--out", str(out), "--quiet", "--no-plots", "--seed", "3", "--uavs", "2",
                     "--allow-unobservable", "--duration", "4", "--mission", "secm", "--port", str(port)] + (["--secure"] if secure else []))
        finally:
            att.stop.set()
            att.join(30.0)
        assert att.error is None, att.error
        assert s["status"] == "ok", s["status"]
        assert att.ticks >= 1 and att.injected > 0       # it was attacking while the mission flew
        runs[secure] = (out, s, att)
    out, s, att = runs[True]
    assert (out / "security" / "router.json").is_file() and att.unauthenticated_refused == ["plain tcp", "tls, no certificate, no password"]
    want = _companion_expected_received(s["cycles"], 2, 2)
    for u in (1, 2):
        mesh = json.loads((out / f"uav{u}.json").read_text())["mesh"]
        got = {k: mesh[k] for k in ("received", "dropped", "reasons")}
        assert got == {"received": want, "dropped": 0, "reasons": {}}, (u, mesh)    # not one injected message
        assert mesh["inbox"]["future_dropped"] == 0 and mesh["lockstep"]["timed_out"] == 0, (u, mesh)
    # positive control: without security the same attacker's messages reach the companions
    out_o, s_o, _ = runs[False]
    for u in (1, 2):
        mesh = json.loads((out_o / f"uav{u}.json").read_text())["mesh"]
        assert mesh["received"] > want, (u, mesh)
    # and the secured mission flew exactly the same trajectories as the open one
    ra, rb = load_run(out), load_run(out_o)
    assert set(ra.arrays) == set(rb.arrays) and "vft_enu_m" in ra.arrays
    for k in ra.arrays:
        np.testing.assert_array_equal(ra[k], rb[k], err_msg=k)


def test_generated_json5_files_open_real_sessions(tmp_path):
    """The JSON5 files of `python -m companion.mesh.security --out` (what `zenohd -c` and zenoh's own
    tools read) work: a router from router.json5, the MUAV and UAV 2 from their client files; the
    ACL in the file holds (UAV 2 cannot publish VFTs)."""
    import json

    import zenoh

    from companion.mesh.security import main

    port = free_tcp_port()
    assert main(["--out", str(tmp_path / "m"), "--mission", MISSION, "--uavs", "1", "2", "3", "--port", str(port)]) == 0

    def cfg(name, endpoint_key, endpoint):
        c = zenoh.Config.from_file(str(tmp_path / "m" / name))
        c.insert_json5(endpoint_key, json.dumps([endpoint]))
        return c

    router = zenoh.open(cfg("router.json5", "listen/endpoints", f"tls/127.0.0.1:{port}"))
    muav = MeshNode(K, zenoh.open(cfg("client-muav.json5", "connect/endpoints", f"tls/localhost:{port}")))
    uav2 = MeshNode(K, zenoh.open(cfg("client-uav2.json5", "connect/endpoints", f"tls/localhost:{port}")))
    rx = Receiver(MeshNode(K, zenoh.open(cfg("client-uav1.json5", "connect/endpoints", f"tls/localhost:{port}"))))
    try:
        rng = np.random.default_rng(0)
        assert _until(lambda: muav.publish(K.vfts, _vfts(1, rng)), lambda: rx.seen("vfts", 1, 1))
        uav2.publish(K.vfts, _vfts(INJECTED_CYCLE, rng))
        uav2.publish(K.state(2), _state(2, FENCE_CYCLE))
        assert rx.wait("state", 2, FENCE_CYCLE)
        assert not rx.seen("vfts", None, INJECTED_CYCLE)
    finally:
        for n in (muav, uav2, rx.node):
            n.close()
        router.close()
