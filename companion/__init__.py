"""Skyweave companion: the pure cores (sensing, fusion, guidance, learning) and
the companion-computer processes that run them beside an autopilot.

Math modules in this package never import pymavlink, zenoh or jsbsim; only the
process shells (``companion.proc`` and friends) do.
"""

__version__ = "0.1.0"
