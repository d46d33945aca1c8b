"""Skyweave companion: the pure cores (sensing, fusion, guidance, learning) and
the companion-computer processes that run them beside an autopilot.

Math modules in this package never import pymavlink, zenoh or jsbsim: only the
MAVLink link (``companion.link``) imports pymavlink, only the mesh
(``companion.mesh``) imports zenoh, and nothing here imports jsbsim. The process
shells (``companion.companion_proc``, ``companion.muav``, ``companion.mesh.proc``)
move data between them and the pure cores. ``companion`` never imports ``sitl``.
"""

__version__ = "0.1.0"
