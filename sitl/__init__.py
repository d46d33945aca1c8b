"""Skyweave SITL: JSBSim fixed-wing autopilot processes, the world (obstacles,
ISAC echoes, referee) and the simulation clock. Stands in for the aircraft and
the radio front end; the companion talks to it exactly as to real hardware."""
