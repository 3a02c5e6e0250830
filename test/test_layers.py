"""The package's layers (docs/architecture.md): who may import whom, read from the code itself.

Layers, bottom to top: interfaces < model < estimation < sim < ros < diagnosis < tools < cli.
A module may import its own layer and the layers below it, never one above; ``interfaces``
imports nothing of the package; only ``ros/node.py`` imports rclpy; reading a bag loads no numba;
there is no import circle; a user's plugin written against the documented import path
(``vertex_suspension.elements.ForceElement``) keeps working.
"""
from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
PKG = ROOT / "vertex_suspension"
LAYERS = ["interfaces", "model", "estimation", "sim", "ros", "diagnosis", "tools", "cli"]
#: top-level modules that belong to a layer: the stable plugin paths are the model's
TOP_LEVEL = {"interfaces": "interfaces", "elements": "model", "plugins": "model", "cli": "cli",
             "__main__": "cli", "__init__": "interfaces"}


def _module_name(path: Path) -> str:
    rel = path.relative_to(ROOT).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def _layer(module: str) -> str:
    parts = module.split(".")
    if len(parts) == 1:
        return "interfaces"          # the package's own __init__
    head = parts[1]
    return TOP_LEVEL.get(head, head)


def _imports(path: Path) -> list[tuple[str, int]]:
    """Every package module imported by ``path`` (top level and inside functions), with the line."""
    tree = ast.parse(path.read_text())
    me = _module_name(path).split(".")
    pkg = me if path.name == "__init__.py" else me[:-1]
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom):
            if node.level:
                base = pkg[: len(pkg) - (node.level - 1)]
                mod = ".".join([*base, *([node.module] if node.module else [])])
            else:
                mod = node.module or ""
            if mod.split(".")[0] != "vertex_suspension":
                continue
            if node.module is None or mod.count(".") == 0:      # from . import x / from .. import x
                out += [(f"{mod}.{a.name}", node.lineno) for a in node.names]
            else:
                out.append((mod, node.lineno))
        elif isinstance(node, ast.Import):
            out += [(a.name, node.lineno) for a in node.names if a.name.split(".")[0] == "vertex_suspension"]
    return out


SOURCES = sorted(PKG.rglob("*.py"))


def test_every_module_sits_in_a_known_layer():
    unknown = sorted({_module_name(p) for p in SOURCES if _layer(_module_name(p)) not in LAYERS})
    assert unknown == []


def test_imports_only_run_downwards():
    bad = []
    for path in SOURCES:
        mine = LAYERS.index(_layer(_module_name(path)))
        for mod, line in _imports(path):
            theirs = LAYERS.index(_layer(mod))
            if theirs > mine:
                bad.append(f"{path.relative_to(ROOT)}:{line} imports {mod} ({LAYERS[mine]} -> {LAYERS[theirs]})")
    assert bad == []


def test_interfaces_import_nothing_of_the_package():
    assert _imports(PKG / "interfaces.py") == []


def _top_level_deps(path: Path, names: set[str]) -> set[str]:
    """Package modules imported at module level by ``path`` (TYPE_CHECKING blocks left out)."""
    body = [n for n in ast.parse(path.read_text()).body if isinstance(n, (ast.Import, ast.ImportFrom))]
    me = _module_name(path).split(".")
    pkg = me if path.name == "__init__.py" else me[:-1]
    deps = set()
    for node in body:
        if isinstance(node, ast.ImportFrom):
            if node.level:
                mod = ".".join([*pkg[: len(pkg) - (node.level - 1)], *([node.module] if node.module else [])])
            else:
                mod = node.module or ""
            cands = [f"{mod}.{a.name}" for a in node.names] + [mod]
        else:
            cands = [a.name for a in node.names]
        for m in cands:
            while m not in names and "." in m:
                m = m.rsplit(".", 1)[0]
            if m in names and m != _module_name(path):
                deps.add(m)
    return deps


def test_no_import_circle_between_modules():
    """Module-level imports only: a deferred import inside a function cannot loop at import time.
    Packages' ``__init__`` modules are left out (importing a child loads its parent first)."""
    paths = {_module_name(p): p for p in SOURCES if p.name != "__init__.py"}
    graph = {m: _top_level_deps(p, set(paths)) for m, p in paths.items()}
    state: dict[str, int] = {}
    cycles: list[str] = []

    def visit(n: str, stack: list[str]) -> None:
        state[n] = 1
        for d in sorted(graph[n]):
            if state.get(d) == 1:
                cycles.append(" -> ".join([*stack[stack.index(d):], d]))
            elif d not in state:
                visit(d, [*stack, d])
        state[n] = 2

    for n in sorted(graph):
        if n not in state:
            visit(n, [n])
    assert cycles == []
    assert sum(len(v) for v in graph.values()) > 50       # the graph was really read


def test_only_ros_node_imports_rclpy_and_every_other_module_imports_without_it():
    users = sorted(str(p.relative_to(ROOT)) for p in SOURCES
                   if any((isinstance(n, ast.Import) and any(a.name.split(".")[0] == "rclpy" for a in n.names))
                          or (isinstance(n, ast.ImportFrom) and (n.module or "").split(".")[0] == "rclpy")
                          for n in ast.walk(ast.parse(p.read_text()))))
    assert users == ["vertex_suspension/ros/node.py"]
    mods = [_module_name(p) for p in SOURCES
            if _module_name(p) not in ("vertex_suspension.ros.node", "vertex_suspension.__main__")]
    code = ("import importlib, sys\n"
            f"for m in {mods!r}:\n    importlib.import_module(m)\n"
            "import vertex_suspension.cli as c; c.build_parser()\n"
            "assert 'rclpy' not in sys.modules, 'rclpy was imported'\n"
            "print(len(" + repr(mods) + "))")
    r = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert int(r.stdout.strip()) == len(mods) > 40


def test_reading_a_bag_loads_no_numba():
    bag = ROOT / "bags" / "impulse_00"
    code = ("import sys\nfrom vertex_suspension.ros import bags\n"
            f"n = sum(1 for m in bags.iter_bag({str(bag)!r}) if m.msg is not None)\n"
            "assert n > 1000, n\n"
            "assert 'numba' not in sys.modules, 'numba was imported'\n")
    r = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True)
    assert r.returncode == 0, r.stderr


PLUGIN = '''
import numpy as np
from vertex_suspension.elements import ForceElement

class ExtraPivotStiffness(ForceElement):
    """A torsion spring at the pivot, relaxed at 10 deg."""
    name = "extra_pivot_stiffness"
    parameters = {"k": (0.0, -5000.0, 20000.0)}
    units = {"k": "N m/rad"}

    def __init__(self, corner_params, k=0.0):
        self.k = k

    def generalized_force(self, s):
        return -self.k * (s.theta - np.radians(10.0))
'''


def test_a_plugin_written_against_the_documented_import_path_still_works(tmp_path, fr):
    """The README's worked example, verbatim in its imports, loaded and summed by the model."""
    (tmp_path / "my_effects_doc.py").write_text(PLUGIN)
    sys.path.insert(0, str(tmp_path))
    try:
        from vertex_suspension.model.dynamics import CornerModel
        from vertex_suspension.model.elements import ForceElement
        from vertex_suspension.plugins import fit_parameters, load_class

        cls = load_class("my_effects_doc:ExtraPivotStiffness")
        assert issubclass(cls, ForceElement)
        assert fit_parameters(cls)["k"] == (0.0, -5000.0, 20000.0)
        base, extra = CornerModel(fr), CornerModel(fr, extra=[cls(fr, k=8000.0)])
        theta, phi = np.radians(25.0), 0.3
        dq = float(extra.generalized_force(extra.snapshot_at_phi(theta, phi))
                   - base.generalized_force(base.snapshot_at_phi(theta, phi)))
        assert dq == pytest.approx(-8000.0 * np.radians(15.0), rel=1e-9)
    finally:
        sys.path.remove(str(tmp_path))
        sys.modules.pop("my_effects_doc", None)
