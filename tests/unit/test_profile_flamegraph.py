"""The profiler's pure parts: collapsed stacks, top functions, the SVG flame graph, process names."""

from __future__ import annotations

import xml.etree.ElementTree as ET

import pytest

from sitl.mission.flamegraph import flame_svg, function_name, parse_collapsed, top_self
from sitl.mission.profile import process_name
from sitl.mission.tree_run import mission_env

RAW = """main (a.py:1);run (a.py:5);step (sitl/jsbsim_sim.py:120) 60
main (a.py:1);run (a.py:5);step (sitl/jsbsim_sim.py:121) 20
main (a.py:1);parse (b.py:9) 20
not a line
"""


def test_parse_collapsed_sums_samples_and_skips_bad_lines():
    s = parse_collapsed(RAW)
    assert sum(s.values()) == 100 and len(s) == 3
    assert s[("main (a.py:1)", "parse (b.py:9)")] == 20


def test_top_self_merges_lines_of_one_function():
    top = top_self(parse_collapsed(RAW), n=5)
    assert top[0] == ("step (sitl/jsbsim_sim.py)", pytest.approx(0.8))
    assert top[1] == ("parse (b.py)", pytest.approx(0.2))
    assert top_self(parse_collapsed("")) == []


def test_function_name_shortens_library_paths():
    assert function_name("wait (/usr/lib/python3.11/threading.py:320)") == "wait (python3.11/threading.py)"
    assert function_name("f (/x/.venv/lib/python3.11/site-packages/numpy/core.py:3)") == "f (numpy/core.py)"


def test_flame_svg_is_xml_with_widths_proportional_to_samples():
    svg = flame_svg(parse_collapsed(RAW), "t", width_px=1000)
    root = ET.fromstring(svg)
    rects = {g.find("{http://www.w3.org/2000/svg}title").text.split(":")[0]: float(
        g.find("{http://www.w3.org/2000/svg}rect").get("width")) for g in root.iter("{http://www.w3.org/2000/svg}g")}
    assert rects["all"] == pytest.approx(1000.0)
    assert rects["run (a.py"] == pytest.approx(800.0)       # title "run (a.py:5): 80 samples, ..."
    assert rects["parse (b.py"] == pytest.approx(200.0)


@pytest.mark.parametrize("argv, want", [
    (["python", "-m", "sitl.autopilot", "--instance", "3", "--port", "1"], ("sitl3", "sitl")),
    (["python", "-m", "sitl.lockstep_companion", "--lockstep-port", "9", "--uav-id", "2"], ("companion2", "companion")),
    (["python", "-m", "sitl.world", "--mission", "m"], ("world", "world")),
    (["python", "-m", "companion.muav"], ("muav", "muav")),
    (["py-spy", "record"], ("other", "other")),
])
def test_process_name(argv, want):
    assert process_name(argv) == want


def test_mission_env_caches_bytecode_outside_the_tree(tmp_path):
    env = mission_env(tmp_path, {"PYTHONDONTWRITEBYTECODE": "1", "PATH": "/bin"})
    assert "PYTHONDONTWRITEBYTECODE" not in env and env["PYTHONPATH"] == str(tmp_path)
    assert not env["PYTHONPYCACHEPREFIX"].startswith(str(tmp_path))


def test_top_self_leaves_out_blocked_threads():
    s = parse_collapsed("main (a.py:1);wait (/usr/lib/python3.11/threading.py:331) 70\nmain (a.py:1);f (a.py:3) 30\n")
    assert top_self(s) == [("f (a.py)", pytest.approx(0.3))]
    assert top_self(s, exclude=frozenset())[0] == ("wait (python3.11/threading.py)", pytest.approx(0.7))
