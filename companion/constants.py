"""Physical constants and project-wide defaults, with units in the names.

Every module takes its constants from here so that a value has exactly one home.
"""

from __future__ import annotations

#: Speed of light in vacuum, m/s.
SPEED_OF_LIGHT_MPS: float = 299_792_458.0

#: Standard gravity, m/s^2.
GRAVITY_MPS2: float = 9.80665

#: Look-ahead of the VFT in the AWPF observation by follower dynamics ("paper" | "fixedwing"), s
#: (``companion.awpf.env`` module doc, "VFT look-ahead"). Here, not in the gymnasium env, so that
#: the companion's runtime never imports gymnasium / torch (issue 12 item 7).
DEFAULT_LOOKAHEAD_S: dict[str, float] = {"paper": 1.0, "fixedwing": 2.0}

#: Boltzmann constant, J/K.
BOLTZMANN_J_PER_K: float = 1.380649e-23

#: Reference noise temperature, K (IEEE standard 290 K).
NOISE_TEMPERATURE_K: float = 290.0

#: Monostatic radar cross-section of a formation airframe (2.9 m span fixed wing) at
#: 24 GHz, m^2: a stated default for the friend echoes of the scene model (sitl.echo);
#: small UAVs measure 0.01-1 m^2 at K band depending on aspect.
AIRFRAME_RCS_M2: float = 0.5

#: Sea-level air density (ISA), kg/m^3.
AIR_DENSITY_SEA_LEVEL_KGPM3: float = 1.225

#: WGS-84 semi-major axis, m.
WGS84_A_M: float = 6_378_137.0

#: WGS-84 flattening.
WGS84_F: float = 1.0 / 298.257223563

#: Feet to metres.
FT_TO_M: float = 0.3048

#: Knots to m/s.
KT_TO_MPS: float = 0.514444

#: Physics (JSBSim) and autopilot step rate of the SITL, Hz: a guidance period ``dt_s`` must be a
#: whole number of 1/120 s steps (companion.scenario.physics_steps).
PHYSICS_RATE_HZ: float = 120.0
#: A mission process asked to stop (SIGTERM / SIGINT) while its loop is blocked: after this many
#: wall seconds the blocking call is interrupted and the process saves its record and exits, s.
PROCESS_STOP_GRACE_S: float = 3.0

#: Time constant of the companion's velocity loop that turns the commanded velocity into an
#: acceleration, s (companion.awpf.fixedwing.velocity_loop_accel; the scenario's
#: ``[follower] velocity_loop_tau_s`` default).
VEL_LOOP_TAU_S: float = 1.0

#: Companion-side wind estimate (issue 15, companion/guidance/wind.py): first-order low-pass time
#: constant of the air-data wind triangle (s; averages out turbulence, tracks a steady wind), and the
#: hysteresis gate on its horizontal magnitude (m/s): used from WIND_ESTIMATE_ON_MPS, dropped below
#: WIND_ESTIMATE_OFF_MPS (calm air: the sideslip / airspeed-error residual stays below it and the
#: companion flies exactly as without the estimate).
WIND_ESTIMATE_TAU_S: float = 5.0
WIND_ESTIMATE_ON_MPS: float = 1.5
WIND_ESTIMATE_OFF_MPS: float = 1.0

#: Largest UDP datagram the companion's autopilot link decodes, bytes (14 max-size signed MAVLink 2
#: frames of 280 bytes = 3920; autopilots batch below a 1500-byte MTU). A bigger one is dropped
#: undecoded and counted (``AutopilotLink.rx_rejected["oversize"]``): pymavlink took 66 ms on
#: average (up to 0.5 s on a loaded machine) per 64 kB fuzz datagram, and a 1 % share of them at
#: 1000 datagrams/s stalled the companion's loop for seconds (issue 13 realtime fuzz). Same
#: bound as the SITL's (``sitl.autopilot.MAX_DECODE_BYTES``).
MAVLINK_MAX_DECODE_BYTES: int = 4096
