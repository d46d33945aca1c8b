"""The layering rule, walked over the source (AST, no import):

* ``companion`` never imports ``sitl`` (at any level, lazily or not, nor by string through
  ``importlib``): what flies on the aircraft does not depend on the simulated world;
* no first-party import is hidden inside a function to dodge an import cycle. The only
  function-level first-party imports allowed are the lazy imports of modules that pull in an
  optional heavy dependency (torch, gymnasium, matplotlib), listed in :data:`LAZY_OK` with the reason;
* math modules never import pymavlink, zenoh or jsbsim.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
FIRST_PARTY = ("companion", "sitl")

#: module -> reason it may only be imported lazily (it imports an optional heavy dependency)
LAZY_OK: dict[str, str] = {
    "companion.awpf.policy": "torch (the companion runtime is torch-free; .npz exports fly)",
    "companion.awpf.networks": "torch",
    "companion.awpf.train": "torch",
    "companion.awpf.evaluate": "torch",
    "companion.awpf.env": "gymnasium",
    "sitl.mission.reproduce": "matplotlib + torch (figures, training curves)",
    "sitl.reproduce.cli": "matplotlib + torch (figures, training curves)",
    "sitl.mission.mesh_record": "matplotlib (plots)",
}
#: pure math packages: no I/O library may be imported there
MATH_PACKAGES = ("companion/isac", "companion/fusion", "companion/guidance", "companion/pipeline",
                 "companion/kinetics.py", "companion/frames.py", "companion/envelope.py", "companion/setpoint.py")
IO_LIBS = ("pymavlink", "zenoh", "jsbsim")


def _modules(pkg: str):
    for p in sorted((ROOT / pkg).rglob("*.py")):
        yield p, ".".join(p.relative_to(ROOT).with_suffix("").parts)


def _imports(tree: ast.AST):
    """(name imported, lineno, inside a function?) for every import statement."""
    out = []

    def visit(node, in_func):
        for ch in ast.iter_child_nodes(node):
            f = in_func or isinstance(ch, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda))
            if isinstance(ch, ast.Import):
                out.extend((a.name, ch.lineno, in_func) for a in ch.names)
            elif isinstance(ch, ast.ImportFrom) and ch.module and ch.level == 0:
                out.append((ch.module, ch.lineno, in_func))
            visit(ch, f)

    visit(tree, False)
    return out


def _strings(tree: ast.AST):
    return [n.value for n in ast.walk(tree) if isinstance(n, ast.Constant) and isinstance(n.value, str)]


def test_companion_never_imports_sitl():
    bad = []
    for path, mod in _modules("companion"):
        tree = ast.parse(path.read_text())
        bad += [f"{mod}:{ln} imports {name}" for name, ln, _ in _imports(tree) if name.split(".")[0] == "sitl"]
        bad += [f"{mod}: names module {s!r} in a string" for s in _strings(tree)
                if s.startswith("sitl.") and " " not in s and ":" in s]      # importlib "sitl.x:func" targets
    assert not bad, "companion/ must not import sitl/:\n" + "\n".join(bad)


def test_no_first_party_import_hidden_in_a_function():
    bad = []
    for pkg in FIRST_PARTY:
        for path, mod in _modules(pkg):
            for name, ln, in_func in _imports(ast.parse(path.read_text())):
                if in_func and name.split(".")[0] in FIRST_PARTY and name not in LAZY_OK:
                    bad.append(f"{mod}:{ln} imports {name} inside a function")
    assert not bad, "function-level first-party imports (hoist them, or break the cycle):\n" + "\n".join(bad)


@pytest.mark.parametrize("lib", IO_LIBS)
def test_math_never_imports_io(lib):
    bad = []
    for entry in MATH_PACKAGES:
        paths = [ROOT / entry] if entry.endswith(".py") else sorted((ROOT / entry).rglob("*.py"))
        for path in paths:
            for name, ln, _ in _imports(ast.parse(path.read_text())):
                if name.split(".")[0] == lib:
                    bad.append(f"{path.relative_to(ROOT)}:{ln} imports {name}")
    assert not bad, "\n".join(bad)


def test_the_walker_sees_hidden_imports():
    """Positive control: the walker finds a function-level import and a companion->sitl one."""
    tree = ast.parse("def f():\n    from sitl.world import World\n\nimport numpy\n")
    got = _imports(tree)
    assert ("sitl.world", 2, True) in got and ("numpy", 4, False) in got
