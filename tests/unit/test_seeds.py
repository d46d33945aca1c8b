"""One seed scheme (issue 11 item 2): every stream of a run is ``companion.seeds.stream``; the
process code and the in-process runner draw no generator of their own."""

import ast
from pathlib import Path

import numpy as np
import pytest

from companion import seeds

ROOT = Path(__file__).parents[2]
#: the mission's processes, the launcher, the in-process runner / replay and the live fuzzer
RUN_CODE = ["companion/companion_proc.py", "companion/companion_failsafes.py", "companion/companion_cycle.py",
            "companion/muav.py", "companion/mesh/proc.py", "companion/linkfaults.py",
            "companion/link.py", "sitl/world.py", "sitl/scene.py", "sitl/autopilot.py", "sitl/lockstep_companion.py",
            "sitl/mission/launcher.py", "sitl/mission/runner.py", "sitl/mission/cycle.py", "sitl/mission/replay.py",
            "sitl/mission/fuzz.py"]


def test_tags_are_distinct():
    assert len(set(seeds.TAGS.values())) == len(seeds.TAGS)


def _calls_and_seed_sums(tree):
    """Names of the functions called, and ``seed + x`` expressions (a seed derived by addition)."""
    calls, sums = set(), 0
    for node in ast.walk(tree):
        if isinstance(node, ast.Call):
            f = node.func
            calls.add(f.attr if isinstance(f, ast.Attribute) else getattr(f, "id", ""))
        if isinstance(node, ast.BinOp) and isinstance(node.op, ast.Add):
            for side in (node.left, node.right):
                name = side.attr if isinstance(side, ast.Attribute) else getattr(side, "id", "")
                sums += name == "seed"
    return calls, sums


@pytest.mark.parametrize("path", RUN_CODE)
def test_run_code_draws_only_through_companion_seeds(path):
    calls, sums = _calls_and_seed_sums(ast.parse((ROOT / path).read_text()))
    assert not calls & {"default_rng", "RandomState", "seed", "SeedSequence"}, path
    assert sums == 0, f"{path}: a seed derived by addition"


def test_the_check_sees_a_private_generator_and_a_seed_sum():
    calls, sums = _calls_and_seed_sums(ast.parse("import numpy as np\nr = np.random.default_rng(scn.seed + i)"))
    assert "default_rng" in calls and sums == 1


def test_streams_differ_by_tag_and_key_and_repeat():
    a = seeds.stream(5, "echo", 3).standard_normal(4)
    np.testing.assert_array_equal(a, seeds.stream(5, "echo", 3).standard_normal(4))
    assert not np.array_equal(a, seeds.stream(5, "echo", 4).standard_normal(4))
    assert not np.array_equal(a, seeds.stream(5, "fuzz", 3).standard_normal(4))
    assert seeds.child_seed(0, "sitl", 1) != seeds.child_seed(0, "sitl", 2)
