"""Skyweave SITL: everything that stands in for the world. JSBSim fixed-wing
autopilot processes, ISAC echo synthesis, the world (obstacles, echoes, referee),
the lockstep clock, the mission launcher, the in-process runner, the paper
reproduction, the benchmarks and their docs pages (``sitl.docs_page``). The
companion talks to it exactly as to real hardware; ``companion`` never imports
``sitl``."""
