#!/usr/bin/env python
"""In-process SITL step loop (issue 16): CPU us per 1/120 s physics step of ``AutopilotProcess.run_steps``
(JSBSim + inner loops + MAVLink surface, signed 10 Hz ATTITUDE / LOCAL_POSITION_NED to one peer, a
GUIDED attitude setpoint every 60 steps), against back-to-back raw JSBSim steps, and two
fingerprints (SHA-256 of the state every 60 steps and of every datagram sent): equal fingerprints
between two trees = the same trajectory and the same bytes on the wire.

    PYTHONPATH=<tree> .venv/bin/python scripts/bench_sitl_step.py [steps]

CPU time (``time.thread_time``), so other processes' load slows it less than wall time would;
compare trees interleaved, several rounds (take the minimum).
"""
import gc, hashlib, logging, math, os, socket, struct, sys, time
os.environ.setdefault("MAVLINK20", "1"); os.environ.setdefault("JSBSIM_DEBUG", "0")
from sitl.autopilot import AutopilotProcess, make_flight
from sitl.mavlink_surface import AutopilotSurface, SurfaceConfig, MODE_BY_NAME
from pymavlink.dialects.v20 import ardupilotmega as mavlink
logging.basicConfig(level=logging.INFO, format="%(message)s")
N = int(sys.argv[1]) if len(sys.argv) > 1 else 12000
key = bytes(range(32))
cfg = SurfaceConfig(sysid=2, origin_lat_deg=47.397742, origin_lon_deg=8.545594, origin_alt_m=0.0, armed=True,
                    initial_mode=MODE_BY_NAME["GUIDED"], signing_key=key, signing_timestamp=1000,
                    ekf_origin=(47.398965679, 8.548372434, 0.265))
surface = AutopilotSurface(cfg)
surface.params.force("SIM_RATE_HZ", 120.0)
for k, v in (("SR_LOCAL_POS", 10), ("SR_ATTITUDE", 10), ("SR_GLOBAL_POS", 0), ("SR_VFR_HUD", 0), ("SR_GPS_RAW", 0),
             ("SR_SYS_STATUS", 0), ("SR_SYSTEM_TIME", 0)):
    surface.params.set(k, float(v))
flight = make_flight("jsbsim", (150.0, -15.0, 100.0), math.radians(90.0), 25.0, 1 / 120.0, 1, params=surface.params,
                     origin=(47.397742, 8.545594, 0.0))
proc = AutopilotProcess(flight, surface, mav_port=0, lockstep_port=0)
peer = socket.socket(socket.AF_INET, socket.SOCK_DGRAM); peer.bind(("127.0.0.1", 0)); peer.setblocking(False)
paddr = peer.getsockname(); proc.peers[paddr] = 0.0
surface.links.touch(paddr)
gc.freeze(); gc.set_threshold(100_000, 50, 50)
cmav = mavlink.MAVLink(None, srcSystem=2, srcComponent=191)
cmav.signing.secret_key = key; cmav.signing.sign_outgoing = True; cmav.signing.timestamp = 2000
h = hashlib.sha256(); hs = hashlib.sha256()
def drain_peer():
    while True:
        try: d = peer.recv(65535)
        except BlockingIOError: return
        # signing timestamps start from the fixed SurfaceConfig value: the frames are deterministic
        h.update(d)
t_run = 0.0
k = 0
while k < N:
    # one "cycle": a setpoint then 60 steps
    roll = 0.3 * math.sin(k / 2000.0); pitch = 0.05 * math.cos(k / 3000.0)
    cr, sr = math.cos(roll / 2), math.sin(roll / 2); cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    q = [cr * cp, sr * cp, cr * sp, -sr * sp]
    m = cmav.set_attitude_target_encode(k // 120, 2, 1, 7, q, 0, 0, 0, 0.55)
    surface.handle_datagram(m.pack(cmav), proc.now_us, link=paddr)
    t0 = time.thread_time()
    proc.run_steps(60)
    t_run += time.thread_time() - t0
    k += 60
    st = flight.state()
    hs.update(struct.pack("<14d", *st.position_enu_m, *st.velocity_enu_mps, st.roll_rad, st.pitch_rad, st.yaw_rad,
                          st.rollspeed_rps, st.pitchspeed_rps, st.yawspeed_rps, st.airspeed_mps, st.throttle))
    drain_peer()
t0 = time.thread_time(); flight.sim.step_raw(N); t_raw = time.thread_time() - t0
logging.info(f"steps {N}: {1e6 * t_run / N:.1f} us/step loop, raw JSBSim {1e6 * t_raw / N:.1f} us/step; "
             f"sent {proc.sent}")
logging.info(f"state fp {hs.hexdigest()[:16]} frames fp {h.hexdigest()[:16]}")
