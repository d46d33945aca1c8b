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
