"""Fuzz with a liveness probe (issue 13 must-show): malformed, UNAUTHENTICATED input into a live,
authenticated SITL autopilot, while an independent probe thread keeps asking it valid,
authenticated questions and times the answers.

Two targets, each a real ``sitl.autopilot`` process:

* :func:`fuzz_sitl_live` - the MAVLink port, realtime clock, MAVLink 2 signing on (a fresh key).
  The fuzzer sends :func:`sitl.fuzz.mavlink_frames` (none signed with the key) from
  :data:`FUZZ_SOURCES` source ports, paced to ``rate_hz`` in all; the probe
  (:class:`LivenessProbe` + :class:`TimesyncAsker`) sends a SIGNED ``TIMESYNC`` request every
  ``period_s`` from its own port and waits for the reply carrying its token, re-sending after
  ``retry_s``.
* :func:`fuzz_lockstep_live` - the lockstep port, lockstep clock, HMAC-authenticated protocol (a
  fresh key). The fuzzer sends :func:`lockstep_frames` (random bytes, version-1 GRANTs, forged
  tags, a wrong key, bit flips of valid GRANTs, captured GRANTs replayed, DONEs, truncated and
  oversize datagrams); the probe is an authenticated :class:`sitl.clock.LockstepCoordinator`
  granting one physics step every ``period_s`` (it re-sends every ``retry_s``).

Per target: ``crashes`` (process dead, exit code != 0, a traceback in its log, ``handler_ex``),
``unauth_accepted`` (MAVLink: correctly signed messages beyond the probe's own, ``sig_ok - probe``;
unsigned messages pass only if read-only (``UNSIGNED_ALLOWED``: ``unsig_ok``, reported apart);
lockstep: physics steps run beyond those the probe granted), and the probe's latency: every
answer's time from the first send of the question, ``stalls`` = answers slower than
:data:`STALL_S` or never answered. Pure part: :func:`lockstep_frames`, :func:`probe_summary`.
"""

from __future__ import annotations

import math
import os
import socket
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from companion.signing import generate_key, signing_timestamp, write_key
from sitl import clock as lsclock
from sitl.client import SitlProcess
from sitl.fuzz import mavlink, mavlink_frames

#: A probe answer slower than this (s, from the first send of the question) is a stall (issue 13).
STALL_S: float = 0.100
#: Fuzzer source ports (the SITL rate-limits each source: 200 burst, 500 datagrams/s; the fuzzer
#: stays under it so that every datagram is decoded, not dropped by the limiter).
FUZZ_SOURCES: int = 4
#: ArduPlane's GUIDED custom mode (the SITL's stats report the number).
GUIDED_MODE: int = 15
PROBE_SYSID, PROBE_COMPID = 250, 191
LOCKSTEP_CLASSES: tuple[str, ...] = ("random", "v1_grant", "forged_tag", "wrong_key", "bit_flip", "replay",
                                     "done", "truncated", "oversize")


@dataclass
class LiveFuzzResult:
    """One target's row (:func:`format_live_table`)."""

    target: str
    sent: int
    wall_s: float
    crashes: int
    unauth_accepted: int
    probe: dict
    detail: dict = field(default_factory=dict)
    #: the same probe on the same process for ``baseline_s`` before the fuzz started (control)
    baseline: dict = field(default_factory=dict)


def probe_summary(latencies_s, unanswered: int, stall_s: float = STALL_S) -> dict:
    """``{"asked", "answered", "unanswered", "max_ms", "p99_ms", "median_ms", "stalls"}`` of the
    probe's answer latencies (s); ``stalls`` = answers slower than ``stall_s`` + unanswered (pure)."""
    lat = np.asarray(list(latencies_s), dtype=np.float64)
    q = (lambda p: float(np.quantile(lat, p)) * 1e3) if lat.size else (lambda p: float("nan"))
    return {"asked": int(lat.size + unanswered), "answered": int(lat.size), "unanswered": int(unanswered),
            "max_ms": float(lat.max()) * 1e3 if lat.size else float("nan"), "p99_ms": q(0.99),
            "median_ms": q(0.5), "stalls": int((lat > stall_s).sum()) + int(unanswered)}


class LivenessProbe(threading.Thread):
    """Every ``period_s`` asks one question through ``ask(timeout_s) -> bool`` (True: answered;
    ``ask`` re-sends on its own every ``retry_s``) and records the latency; a question not answered
    within ``give_up_s`` is counted unanswered. Runs until :meth:`stop`."""

    def __init__(self, ask, *, period_s: float = 0.02, give_up_s: float = 2.0) -> None:
        super().__init__(daemon=True)
        self.ask, self.period_s, self.give_up_s = ask, float(period_s), float(give_up_s)
        #: (monotonic time asked, latency s or None: unanswered) per question
        self.log: list[tuple[float, float | None]] = []
        self.error: BaseException | None = None
        self._stop_ev = threading.Event()

    def stop(self) -> None:
        """Stop after the question in flight (answered or given up: at most ``give_up_s``)."""
        self._stop_ev.set()
        self.join(self.give_up_s + 5.0)

    def run(self) -> None:
        try:
            nxt = time.monotonic()
            while not self._stop_ev.is_set():
                t0 = time.monotonic()
                ok = self.ask(self.give_up_s)
                self.log.append((t0, time.monotonic() - t0 if ok else None))
                nxt += self.period_s
                self._stop_ev.wait(max(0.0, nxt - time.monotonic()))
        except BaseException as exc:        # reported by the caller
            self.error = exc

    def summary(self, t_from: float = -math.inf, t_to: float = math.inf) -> dict:
        """:func:`probe_summary` of the questions asked in ``[t_from, t_to)`` (monotonic s)."""
        sel = [lat for t, lat in list(self.log) if t_from <= t < t_to]
        return probe_summary([x for x in sel if x is not None], sum(x is None for x in sel))


class TimesyncAsker:
    """``ask``: a signed TIMESYNC request (``ts1`` = a fresh token) to ``addr``; answered when the
    autopilot's TIMESYNC reply echoes the token. Re-sends every ``retry_s``."""

    def __init__(self, addr, key: bytes, *, retry_s: float = 0.03) -> None:
        self.addr, self.retry_s = addr, float(retry_s)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.mav = mavlink.MAVLink(None, srcSystem=PROBE_SYSID, srcComponent=PROBE_COMPID)
        self.mav.signing.secret_key = key
        self.mav.signing.sign_outgoing = True
        self.mav.signing.link_id = 1
        self.mav.signing.timestamp = signing_timestamp(time.time())
        self.token = 1000
        self.signed_sent = 0
        #: one question at a time: the probe thread and the post-flood question share the socket
        #: (two readers would each swallow the other's answers)
        self._lock = threading.Lock()

    def ask(self, timeout_s: float) -> bool:
        end = time.monotonic() + timeout_s
        if not self._lock.acquire(timeout=timeout_s):
            return False
        try:
            return self._ask(end)
        finally:
            self._lock.release()

    def _ask(self, end: float) -> bool:
        self.token += 1
        want = self.token
        next_send = 0.0
        while True:
            now = time.monotonic()
            if now >= end:
                return False
            if now >= next_send:
                # a signer with a clock: never older than now (a new stream more than a minute older
                # than the receiver's clock is refused as stale, e.g. after a slow start-up)
                self.mav.signing.timestamp = max(self.mav.signing.timestamp + 1, signing_timestamp(time.time()))
                self.sock.sendto(bytes(self.mav.timesync_encode(0, want).pack(self.mav)), self.addr)
                self.signed_sent += 1
                next_send = now + self.retry_s
            self.sock.settimeout(max(1e-4, min(next_send, end) - now))
            try:
                data = self.sock.recv(65535)
            except (socket.timeout, BlockingIOError):
                continue
            # a fresh parser per datagram: the SITL routes other peers' frames to us (issue 12), the
            # fuzz's among them; a frame with a lying length byte must not swallow the next datagram
            # (the answer) into a long-lived parser's buffer
            try:
                msgs = mavlink.MAVLink(None).parse_buffer(data) or []
            except Exception:
                continue
            if any(m.get_type() == "TIMESYNC" and m.tc1 != 0 and m.ts1 == want for m in msgs):
                return True

    def close(self) -> None:
        self.sock.close()


def _proc_crashes(proc: SitlProcess, rc, st: dict) -> int:
    return int(rc != 0) + int("Traceback" in proc.log()) + int(st.get("counters", {}).get("handler_ex", 0))


def fuzz_sitl_live(n: int, seed: int = 0, *, model: str = "kinematic", rate_hz: float = 250.0,
                   period_s: float = 0.02, key_dir: Path | None = None, baseline_s: float = 5.0,
                   give_up_s: float = 2.0) -> LiveFuzzResult:
    """Fuzz the MAVLink port of a signed, realtime SITL with ``n`` datagrams (module docstring)."""
    import tempfile

    rng = np.random.default_rng(seed)
    tmp = tempfile.TemporaryDirectory(prefix="skyweave_fuzzlive_")
    kd = Path(key_dir) if key_dir is not None else Path(tmp.name)
    key = generate_key()
    kfile = write_key(kd / "fuzz_uav0.key", key, overwrite=True)
    frames = mavlink_frames(rng, n, 1)                    # for sysid 1 (instance 0), made before the start
    proc = SitlProcess(clock="realtime", model=model,
                       extra_args=["--armed", "--mode", "GUIDED", "--signing-key", str(kfile)]).start()
    socks = []
    asker = probe = None
    sent, t_send, answered_after, answered_after_s = 0, 0.0, False, None
    try:
        asker = TimesyncAsker(("127.0.0.1", proc.port), key)
        if not asker.ask(120.0):                           # up and answering before the fuzz starts
            raise TimeoutError("the autopilot never answered the probe")
        probe = LivenessProbe(asker.ask, period_s=period_s, give_up_s=give_up_s)
        probe.start()
        t_base = time.monotonic()
        time.sleep(baseline_s)                            # the control: the probe alone
        for _ in range(FUZZ_SOURCES):
            s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            s.bind(("127.0.0.1", 0))
            s.setblocking(False)
            socks.append(s)
        t0 = time.monotonic()
        for i, (_, data) in enumerate(frames):
            wait = t0 + i / rate_hz - time.monotonic()
            if wait > 0:
                time.sleep(wait)
            try:
                socks[i % len(socks)].sendto(data, ("127.0.0.1", proc.port))
            except (BlockingIOError, OSError):
                pass                                      # not sent (our own buffer): not counted as sent
            else:
                sent += 1
            if i % 5000 == 0 and not proc.alive():
                break
        t_send = time.monotonic() - t0
        time.sleep(1.0)                                   # the last datagrams drained, probes answered
        probe.stop()
        t_after = time.monotonic()
        answered_after = asker.ask(120.0)                 # still answering after the flood (liveness)
        answered_after_s = time.monotonic() - t_after
    finally:
        if probe is not None and probe.is_alive():
            probe.stop()
        alive = proc.alive()
        rc = proc.stop()
        for s in socks:
            s.close()
        if asker is not None:
            asker.close()
    st = proc.stats() if proc.stats_path.exists() else {}
    c = st.get("counters", {})
    crashes = int(not alive) + _proc_crashes(proc, rc, st)
    signed_probe = asker.signed_sent if asker is not None else 0
    detail = {"exit_code": rc, "rx_dgrams": st.get("rx_dgrams"), "rx_rate_dropped": st.get("rx_rate_dropped"),
              "rx_dgrams_no_msg": st.get("rx_dgrams_no_msg"), "probe_signed_sent": signed_probe,
              "signing": {k: c.get(k) for k in ("sig_ok", "sig_bad", "sig_replay", "unsig_rej", "unsig_ok")},
              "mode": st.get("mode"), "armed": st.get("armed"), "drain_budget_hits": st.get("drain_budget_hits"),
              "realtime_lagged_steps": st.get("realtime_lagged_steps"), "answered_after": answered_after,
              "answered_after_s": answered_after_s,
              "probe_error": repr(probe.error)
              if probe is not None and probe.error else None, "send_wall_s": t_send}
    proc.cleanup()
    tmp.cleanup()
    # a correctly signed message the probe did not send = an unauthenticated frame accepted; the
    # mode / arming must be what it was (GUIDED, armed): nothing unsigned changed the vehicle
    unauth = max(0, int(c.get("sig_ok", 0)) - signed_probe) + int(st.get("mode") not in (GUIDED_MODE, "GUIDED")) + \
        int(st.get("armed") is not True)
    return LiveFuzzResult("sitl autopilot MAVLink (UDP, signed, realtime)", sent, t_send, crashes, unauth,
                          probe.summary(t_base + baseline_s) if probe is not None else probe_summary([], 0), detail,
                          probe.summary(t_base, t_base + baseline_s) if probe is not None else {})


def lockstep_frames(rng, n: int, key: bytes, seq_hint: int = 1) -> list[tuple[str, bytes]]:
    """``n`` datagrams for an authenticated lockstep port, none of which may step it (pure, seeded):
    see :data:`LOCKSTEP_CLASSES`. ``replay`` re-sends valid authenticated GRANTs of seq
    ``<= seq_hint`` (captured earlier: refused as replays, or re-acknowledged without stepping)."""
    wrong = bytes(rng.integers(0, 256, 32, dtype=np.uint8))
    out = []
    for _ in range(n):
        kind = LOCKSTEP_CLASSES[int(rng.integers(len(LOCKSTEP_CLASSES)))]
        seq, steps = int(rng.integers(0, 2**32)), int(rng.integers(1, lsclock.MAX_STEPS_PER_GRANT + 1))
        if kind == "random":
            d = bytes(rng.integers(0, 256, int(rng.integers(0, 64)), dtype=np.uint8))
        elif kind == "v1_grant":
            d = lsclock.encode_grant(seq, steps)
        elif kind == "forged_tag":
            d = lsclock.encode_grant(seq, steps, key)[:-lsclock.TAG_LEN_BYTES] + \
                bytes(rng.integers(0, 256, lsclock.TAG_LEN_BYTES, dtype=np.uint8))
        elif kind == "wrong_key":
            d = lsclock.encode_grant(seq, steps, wrong)
        elif kind == "bit_flip":
            b = bytearray(lsclock.encode_grant(seq, steps, key))
            j = int(rng.integers(len(b)))
            b[j] ^= 1 << int(rng.integers(8))
            d = bytes(b)
        elif kind == "replay":
            d = lsclock.encode_grant(int(rng.integers(0, max(seq_hint, 1) + 1)), steps, key)
        elif kind == "done":
            d = lsclock.encode_done(seq, steps, steps * 8333, key if rng.random() < 0.5 else None)
        elif kind == "truncated":
            g = lsclock.encode_grant(seq, steps, key)
            d = g[:int(rng.integers(0, len(g)))]
        else:
            d = lsclock.encode_grant(seq, steps, key) + bytes(int(rng.integers(1, 1500)))
        out.append((kind, d))
    return out


def fuzz_lockstep_live(n: int, seed: int = 0, *, model: str = "kinematic", rate_hz: float = 500.0,
                       period_s: float = 0.02, baseline_s: float = 5.0,
                       give_up_s: float = 2.0) -> LiveFuzzResult:
    """Fuzz the authenticated lockstep port with ``n`` datagrams while the probe steps it (module doc)."""
    import tempfile

    rng = np.random.default_rng(seed)
    tmp = tempfile.TemporaryDirectory(prefix="skyweave_fuzzls_")
    key = os.urandom(lsclock.LOCKSTEP_KEY_LEN_BYTES)
    kfile = Path(tmp.name) / "lockstep.key"
    kfile.write_text(key.hex())
    kfile.chmod(0o600)
    frames = lockstep_frames(rng, n, key, seq_hint=1)   # before the start: making them outlasted the idle timeout
    proc = SitlProcess(clock="lockstep", model=model, idle_timeout_s=600.0,
                       extra_args=["--armed", "--mode", "GUIDED", "--lockstep-key", str(kfile)]).start()
    coord = probe = None
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    sock.setblocking(False)
    granted = {"steps": 0}
    sent, t_send, done = 0, 0.0, None
    lock = threading.Lock()
    try:
        coord = lsclock.LockstepCoordinator([("127.0.0.1", proc.lockstep_port)], timeout_s=120.0, resend_s=0.03,
                                            key=key)
        coord.step(1)                                     # up and stepping
        granted["steps"] = 1
        coord.timeout_s = 2.0

        def ask(timeout_s: float) -> bool:
            with lock:
                coord.timeout_s = timeout_s
                granted["steps"] += 1                   # granted (it may run late even if unanswered)
                try:
                    coord.step(1)
                except lsclock.LockstepTimeout:
                    return False
                return True

        probe = LivenessProbe(ask, period_s=period_s, give_up_s=give_up_s)
        probe.start()
        t_base = time.monotonic()
        time.sleep(baseline_s)                            # the control: the probe alone
        t0 = time.monotonic()
        for i, (_, data) in enumerate(frames):
            wait = t0 + i / rate_hz - time.monotonic()
            if wait > 0:
                time.sleep(wait)
            try:
                sock.sendto(data, ("127.0.0.1", proc.lockstep_port))
            except (BlockingIOError, OSError):
                pass
            else:
                sent += 1
            if i % 5000 == 0 and not proc.alive():
                break
        t_send = time.monotonic() - t0
        time.sleep(0.5)
        probe.stop()
        with lock:
            coord.timeout_s = 5.0
            granted["steps"] += 1
            done = coord.step(1)[("127.0.0.1", proc.lockstep_port)]
    finally:
        if probe is not None and probe.is_alive():
            probe.stop()
        alive = proc.alive()
        if coord is not None:
            coord.close()
        sock.close()
        rc = proc.stop()
    st = proc.stats() if proc.stats_path.exists() else {}
    crashes = int(not alive) + _proc_crashes(proc, rc, st)
    steps = int(st.get("steps", -1))
    detail = {"exit_code": rc, "steps_run": steps, "steps_granted": granted["steps"],
              "done_step_count": done.step_count if done is not None else None,
              "lockstep_unauth": st.get("lockstep_unauth"), "lockstep_replays": st.get("lockstep_replays"),
              "lockstep_duplicates": st.get("lockstep_duplicates"), "lockstep_grants": st.get("lockstep_grants"),
              "ls_bad": st.get("counters", {}).get("ls_bad"), "send_wall_s": t_send,
              "probe_error": repr(probe.error) if probe is not None and probe.error else None}
    proc.cleanup()
    tmp.cleanup()
    # physics steps or grants beyond what the probe granted = an unauthenticated GRANT acted on
    unauth = max(0, steps - granted["steps"]) + max(0, int(st.get("lockstep_grants", 0)) - granted["steps"])
    return LiveFuzzResult("sitl lockstep port (UDP, HMAC)", sent, t_send, crashes, unauth,
                          probe.summary(t_base + baseline_s) if probe is not None else probe_summary([], 0), detail,
                          probe.summary(t_base, t_base + baseline_s) if probe is not None else {})


def _lat(p: dict) -> str:
    if not p:
        return "-"
    return f"{p['median_ms']:.1f} / {p['p99_ms']:.1f} / {p['max_ms']:.1f} ({p['stalls']} stalls of {p['asked']})"


def format_live_table(rows: list[LiveFuzzResult]) -> str:
    """Markdown: target, frames sent, send wall, crashes, unauthenticated accepted, the probe's answers
    and latency during the fuzz, stalls > 100 ms, and the same probe before the fuzz (the control)."""
    head = ("| target | frames sent | send wall s | crashes | unauthenticated accepted | probe answers | "
            "probe latency ms during the fuzz (median / p99 / max) | stalls > 100 ms | "
            "control: probe alone before the fuzz |\n|---|---:|---:|---:|---:|---:|---|---:|---|\n")
    return head + "".join(
        f"| {r.target} | {r.sent} | {r.wall_s:.1f} | {r.crashes} | {r.unauth_accepted} | {r.probe['answered']} | "
        f"{r.probe['median_ms']:.1f} / {r.probe['p99_ms']:.1f} / {r.probe['max_ms']:.1f} | {r.probe['stalls']} | "
        f"{_lat(r.baseline)} |\n" for r in rows)


