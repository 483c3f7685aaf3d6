"""The import structure: no cycle between modules, none between packages, and the plant
physics and the CAN layer import nothing of fmu_setm.

Read from the source with `ast`, not by importing: every import statement anywhere in a
file counts (function-level ones too: they run when the function does), except those
under `if TYPE_CHECKING:`, which never run. What an import runs is modelled as Python
runs it:

* `import a.b.c` runs a/__init__, a/b/__init__ and a/b/c; the importer's own ancestor
  packages are already initialised (or initialising) when it runs, so they add no edge
  unless imported explicitly (`from . import name` of a name defined in the parent's
  __init__ does need that __init__).
* `from pkg import name` imports the module pkg.name when there is one; otherwise the
  name comes from pkg/__init__ itself, or, for a package whose __init__ loads names
  lazily (a module `__getattr__` over an `_EXPORTS` table: fmu_setm, can_bus), from the
  module the table names.
* a package whose __init__ imports its submodules (fmu_setm.scenario) has edges to them:
  importing the package runs them.
"""

from __future__ import annotations

import ast
import json
import subprocess
import sys
import textwrap
from collections import deque
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
# folder -> the package it installs as: can_bus/ and models/ sit beside fmu_setm/ and
# install inside it (pyproject.toml's package-dir)
TOP_PACKAGES = {"models": "fmu_setm.models", "can_bus": "fmu_setm.can_bus", "fmu_setm": "fmu_setm"}
# the layers that import nothing of the rest of fmu_setm
LAYERS = ("fmu_setm.models", "fmu_setm.can_bus")
# the sub-packages of fmu_setm that must exist (any other sub-package is a unit too)
FMU_SETM_SUBPACKAGES = ("scenario", "control", "nodes", "sim", "fmi", "results", "cli")


@dataclass(frozen=True)
class Import:
    importer: str
    target: str
    path: str
    lineno: int
    line: str

    def __str__(self):
        return f"{self.importer} -> {self.target}   ({self.path}:{self.lineno}: {self.line})"


# ---------------------------------------------------------------------------- the graph


def discover(root: Path, tops=TOP_PACKAGES) -> dict[str, Path]:
    """Module name -> file, for every .py file under the top folders (tops: folder names,
    or folder -> the package name it installs as)."""
    names = tops if isinstance(tops, dict) else {t: t for t in tops}
    modules = {}
    for top, package in names.items():
        for path in sorted((root / top).rglob("*.py")):
            if "__pycache__" in path.parts:
                continue
            parts = list(path.relative_to(root / top).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts.pop()
            modules[".".join([package, *parts])] = path
    return modules


def _is_package(modules, name):
    path = modules.get(name)
    return path is not None and path.name == "__init__.py"


def _is_type_checking(test: ast.expr) -> bool:
    return ((isinstance(test, ast.Name) and test.id == "TYPE_CHECKING")
            or (isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING"))


def _import_nodes(tree: ast.AST):
    """Every Import/ImportFrom node that can run: all of them but the bodies of
    `if TYPE_CHECKING:` (their `else:` does run)."""
    stack = [tree]
    while stack:
        node = stack.pop()
        if isinstance(node, (ast.Import, ast.ImportFrom)):
            yield node
            continue
        if isinstance(node, ast.If) and _is_type_checking(node.test):
            stack.extend(node.orelse)
            continue
        stack.extend(ast.iter_child_nodes(node))


def lazy_exports(tree: ast.Module, package: str) -> dict[str, str] | None:
    """name -> module for a package __init__ that defines a module-level __getattr__
    loading names from an `_EXPORTS` table ({name: ".mod"/"mod"} or {name: (mod, attr)})."""
    has_getattr = any(isinstance(n, ast.FunctionDef) and n.name == "__getattr__" for n in tree.body)
    if not has_getattr:
        return None
    for node in tree.body:
        targets = (node.targets if isinstance(node, ast.Assign)
                   else [node.target] if isinstance(node, ast.AnnAssign) else [])
        if any(isinstance(t, ast.Name) and t.id == "_EXPORTS" for t in targets) and node.value is not None:
            table = ast.literal_eval(node.value)
            out = {}
            for name, value in table.items():
                module = value[0] if isinstance(value, (tuple, list)) else value
                out[name] = f"{package}.{module.lstrip('.')}"
            return out
    return {}


def _resolve_relative(importer: str, is_package: bool, level: int, module: str | None) -> str:
    package = importer if is_package else importer.rpartition(".")[0]
    parts = package.split(".")
    if level - 1 > len(parts) - 1:
        raise ValueError(f"{importer}: relative import beyond the top package")
    base = ".".join(parts[: len(parts) - (level - 1)])
    return f"{base}.{module}" if module else base


def _known(modules, name):
    """The longest prefix of a dotted name that is a module of ours (None if none is)."""
    parts = name.split(".")
    while parts:
        candidate = ".".join(parts)
        if candidate in modules:
            return candidate
        parts.pop()
    return None


def build_graph(root: Path, tops=TOP_PACKAGES):
    """(modules, edges): edges[a][b] = the first import line by which a runs b."""
    modules = discover(root, tops)
    trees = {name: ast.parse(path.read_text(encoding="utf-8"), str(path)) for name, path in modules.items()}
    lazy = {name: lazy_exports(tree, name) for name, tree in trees.items() if _is_package(modules, name)}
    edges: dict[str, dict[str, Import]] = {name: {} for name in modules}

    for importer, tree in trees.items():
        path = modules[importer]
        lines = path.read_text(encoding="utf-8").splitlines()
        shown = path.relative_to(root).as_posix()
        ancestors = {".".join(importer.split(".")[:i]) for i in range(1, importer.count(".") + 1)}
        is_pkg = _is_package(modules, importer)

        def add(target, node, explicit):
            if target is None or target == importer:
                return
            if not explicit and target in ancestors:
                return
            # every package above the target runs first
            parts = target.split(".")
            for i in range(1, len(parts)):
                add(".".join(parts[:i]), node, explicit=False)
            if target not in edges[importer]:
                edges[importer][target] = Import(importer, target, shown, node.lineno,
                                                  lines[node.lineno - 1].strip())

        for node in _import_nodes(tree):
            if isinstance(node, ast.Import):
                for alias in node.names:
                    add(_known(modules, alias.name), node, explicit=True)
                continue
            base = (_resolve_relative(importer, is_pkg, node.level, node.module) if node.level
                    else node.module)
            known_base = _known(modules, base)
            if known_base is None:
                continue  # not ours
            if known_base != base:  # `from ours.missing import x`: count what does exist
                add(known_base, node, explicit=True)
                continue
            for alias in node.names:
                sub = f"{base}.{alias.name}"
                if alias.name != "*" and sub in modules:
                    add(base, node, explicit=False)
                    add(sub, node, explicit=True)
                elif alias.name != "*" and (lazy.get(base) or {}).get(alias.name) in modules:
                    add(base, node, explicit=False)
                    add(lazy[base][alias.name], node, explicit=True)
                else:
                    add(base, node, explicit=True)
    return modules, edges


def unit_of(module: str, modules) -> str:
    """The package-level unit of a module: each sub-package of fmu_setm (models and can_bus among them),
    and each top-level module of fmu_setm (fmu_setm itself, fmu_setm.api, ...)."""
    parts = module.split(".")
    if parts[0] != "fmu_setm":
        return parts[0]
    if len(parts) >= 2 and _is_package(modules, f"fmu_setm.{parts[1]}"):
        return f"fmu_setm.{parts[1]}"
    return module


def unit_graph(modules, edges):
    units: dict[str, dict[str, Import]] = {}
    for a, targets in edges.items():
        ua = unit_of(a, modules)
        units.setdefault(ua, {})
        for b, why in targets.items():
            ub = unit_of(b, modules)
            if ua != ub and ub not in units[ua]:
                units[ua][ub] = why
    return units


# ---------------------------------------------------------------------------- cycles


def strongly_connected(graph: dict[str, dict]) -> list[list[str]]:
    """Tarjan's components (iterative), only those with a cycle."""
    index, low, on_stack, stack, out = {}, {}, set(), [], []
    counter = 0
    for start in sorted(graph):
        if start in index:
            continue
        work = [(start, iter(sorted(graph.get(start, ()))))]
        index[start] = low[start] = counter
        counter += 1
        stack.append(start)
        on_stack.add(start)
        while work:
            node, children = work[-1]
            for child in children:
                if child not in index:
                    index[child] = low[child] = counter
                    counter += 1
                    stack.append(child)
                    on_stack.add(child)
                    work.append((child, iter(sorted(graph.get(child, ())))))
                    break
                if child in on_stack:
                    low[node] = min(low[node], index[child])
            else:
                work.pop()
                if work:
                    low[work[-1][0]] = min(low[work[-1][0]], low[node])
                if low[node] == index[node]:
                    component = []
                    while True:
                        member = stack.pop()
                        on_stack.discard(member)
                        component.append(member)
                        if member == node:
                            break
                    if len(component) > 1 or node in graph.get(node, ()):
                        out.append(sorted(component))
    return out


def _shortest_cycle_through(graph, start, allowed):
    """[start, ..., start], the shortest cycle through start inside allowed (BFS)."""
    parent = {start: None}
    queue = deque([start])
    while queue:
        node = queue.popleft()
        for child in sorted(graph.get(node, ())):
            if child == start:
                path = [node]
                while parent[path[-1]] is not None:
                    path.append(parent[path[-1]])
                return path[::-1] + [start]
            if child in allowed and child not in parent:
                parent[child] = node
                queue.append(child)
    return None


def cycles(graph: dict[str, dict]) -> list[list[str]]:
    """For every cyclic component, the shortest cycle through each of its members
    (deduplicated): enough to name every import that closes a loop."""
    found = []
    seen = set()
    for component in strongly_connected(graph):
        allowed = set(component)
        for member in component:
            cycle = _shortest_cycle_through(graph, member, allowed)
            if cycle is None:
                continue
            ring = cycle[:-1]
            pivot = ring.index(min(ring))
            key = tuple(ring[pivot:] + ring[:pivot])
            if key not in seen:
                seen.add(key)
                found.append(list(key) + [key[0]])
    return found


def describe(cycle, graph) -> str:
    lines = [" -> ".join(cycle)]
    for a, b in zip(cycle, cycle[1:]):
        lines.append(f"    {graph[a][b]}")
    return "\n".join(lines)


# ---------------------------------------------------------------------------- the tests


def test_the_analysis_sees_what_python_runs(tmp_path):
    """The graph builder on a small tree with every case it models."""
    files = {
        "pkg/__init__.py": "from .sub import thing\n",
        "pkg/sub/__init__.py": "from .a import thing\n",
        "pkg/sub/a.py": textwrap.dedent("""\
            from typing import TYPE_CHECKING
            if TYPE_CHECKING:
                from pkg.b import Never
            else:
                import pkg.c
            thing = 1
            def later():
                from .. import b
                from . import thing
        """),
        "pkg/b.py": "from pkg import lazy_name\nimport os\n",
        "pkg/c.py": "",
        "pkg/d.py": "",
        "other/__init__.py": "",
        "other/e.py": "import pkg.d\n",
    }
    for name, text in files.items():
        (tmp_path / name).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / name).write_text(text)
    _, edges = build_graph(tmp_path, tops=("pkg", "other"))
    got = {a: set(b) for a, b in edges.items()}
    assert got["pkg"] == {"pkg.sub"}
    assert got["pkg.sub"] == {"pkg.sub.a"}
    # the TYPE_CHECKING body is skipped, its else kept; function-level imports count;
    # `from .. import b` is the module pkg.b; `from . import thing` needs pkg.sub's __init__
    assert got["pkg.sub.a"] == {"pkg.c", "pkg.b", "pkg.sub"}
    assert got["pkg.b"] == {"pkg"}
    assert got["pkg.c"] == got["pkg.d"] == set()
    # from outside, `import pkg.d` runs pkg/__init__ first
    assert got["other.e"] == {"pkg", "pkg.d"}
    assert sorted(map(tuple, cycles(edges))) == [("pkg", "pkg.sub", "pkg.sub.a", "pkg.b", "pkg"),
                                                 ("pkg.sub", "pkg.sub.a", "pkg.sub")]
    assert unit_of("fmu_setm.nodes.ecu", {"fmu_setm.nodes": Path("fmu_setm/nodes/__init__.py")}) == "fmu_setm.nodes"
    assert unit_of("fmu_setm.api", {}) == "fmu_setm.api"


def test_lazy_names_resolve_to_their_module(tmp_path):
    (tmp_path / "top").mkdir()
    (tmp_path / "top/__init__.py").write_text(
        '_EXPORTS = {"f": ("d", "f"), "g": ".e"}\n'
        "def __getattr__(name):\n    raise AttributeError(name)\n")
    (tmp_path / "top/d.py").write_text("")
    (tmp_path / "top/e.py").write_text("")
    (tmp_path / "top/user.py").write_text("from top import f, g\nfrom top import d\n")
    _, edges = build_graph(tmp_path, tops=("top",))
    assert set(edges["top.user"]) == {"top.d", "top.e"}
    assert cycles(edges) == []


def test_the_real_graph_is_read():
    """Spot checks, so that an empty graph cannot pass the tests below."""
    modules, edges = build_graph(ROOT)
    for sub in FMU_SETM_SUBPACKAGES:
        assert _is_package(modules, f"fmu_setm.{sub}"), sub
    assert "fmu_setm.can_bus.e2e" in edges["fmu_setm.nodes.ecu"]
    assert "fmu_setm.sim.rig" in edges["fmu_setm.api"]          # a function-level import
    assert "fmu_setm.scenario.model" in edges["fmu_setm.scenario"]  # the package runs its modules
    assert "fmu_setm.control.constraint_map" in edges["fmu_setm.control.law"]  # from pkg import module


def test_no_cycle_between_modules():
    _, edges = build_graph(ROOT)
    found = cycles(edges)
    assert not found, "import cycles between modules:\n" + "\n".join(describe(c, edges) for c in found)


def test_no_cycle_between_packages():
    modules, edges = build_graph(ROOT)
    units = unit_graph(modules, edges)
    assert {f"fmu_setm.{s}" for s in FMU_SETM_SUBPACKAGES} | set(LAYERS) | {"fmu_setm"} <= set(units)
    found = cycles(units)
    assert not found, "import cycles between packages:\n" + "\n".join(describe(c, units) for c in found)


def _layer(name: str) -> str | None:
    return next((top for top in LAYERS if name == top or name.startswith(top + ".")), None)


def test_models_and_can_bus_import_nothing_of_fmu_setm():
    """models/ and can_bus/ (fmu_setm.models, fmu_setm.can_bus) import only themselves:
    nothing else of fmu_setm, its __init__ included, and not each other."""
    _, edges = build_graph(ROOT)
    assert any(_layer(m) == "fmu_setm.can_bus" for m in edges) and any(_layer(m) == "fmu_setm.models" for m in edges)
    bad = [str(why) for importer, targets in sorted(edges.items()) if _layer(importer)
           for target, why in targets.items()
           if target.split(".")[0] == "fmu_setm" and _layer(target) != _layer(importer)]
    assert not bad, "models/ and can_bus/ must not import fmu_setm:\n" + "\n".join(bad)


def test_the_control_method_loads_no_bus_and_no_fmi():
    code = textwrap.dedent("""\
        import json, sys
        import fmu_setm.control.law, fmu_setm.control.trigger, fmu_setm.control.rbf
        import fmu_setm.control.constraint_map, fmu_setm.scenario
        print(json.dumps(sorted(m for m in sys.modules if m.split(".")[0] in ("fmpy", "can", "cantools"))))
    """)
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert out.returncode == 0, out.stderr
    assert json.loads(out.stdout.strip().splitlines()[-1]) == []
