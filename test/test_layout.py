"""The package's layout, checked on the source (ast; nothing is imported).

* (a) imports go one way: ``piezo_control.core`` <- ``piezo_control.tools`` <- ``piezo_control.ros``
  (a module's layer is the second component of its name; a module may import its own layer and the
  ones below it);
* (b) the ROS client packages are imported only under ``piezo_control/ros/``, and ``core/`` imports
  nothing outside the standard library but numpy, scipy, yaml, tqdm (and control / slycot for the
  H-infinity work) -- in particular no bag library (mcap, rosbags);
* (c) the import graph of the project's modules has no cycle (a package ``__init__`` and its own
  submodules included);
* (d) every console script of setup.py's ``CONSOLE_SCRIPTS`` names an existing module and function.

The graph holds every import statement of every file under ``piezo_control/`` -- module level, inside
functions, under ``if`` or ``try`` -- with relative imports resolved.  ``import a.b.c`` is an edge to
``a.b.c``; ``from a.b import c`` is an edge to the module ``a.b.c`` if there is one, else to ``a.b``
(the name ``c`` is defined in ``a/b/__init__.py``).  The parent packages that Python initialises on
the way (``a``, ``a.b``) are not edges: a submodule importing a sibling while its package's
``__init__`` is running is no cycle at run time, importing a name from that ``__init__`` is.
"""
from __future__ import annotations

import ast
import sys
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PKG = "piezo_control"
LAYERS = ("core", "tools", "ros")          # bottom to top
ROS_PACKAGES = {"rclpy", "rcl_interfaces", "std_msgs", "rosgraph_msgs", "builtin_interfaces"}
CORE_THIRD_PARTY = {"numpy", "scipy", "yaml", "tqdm", "control", "slycot"}
BAG_PACKAGES = {"mcap", "mcap_ros2", "rosbags"}
STDLIB = set(sys.stdlib_module_names) | {"__future__"}


@dataclass(frozen=True)
class Imp:
    importer: str          # module name
    path: str              # file, relative to the repository
    line: int
    target: str            # absolute module name (a project module, or a third-party / stdlib one)
    toplevel: bool         # at module level (not inside a function or class body)

    @property
    def where(self) -> str:
        return f"{self.path}:{self.line}"


def module_name(path: Path) -> tuple[str, bool]:
    rel = path.relative_to(ROOT).with_suffix("")
    parts = list(rel.parts)
    is_pkg = parts[-1] == "__init__"
    if is_pkg:
        parts = parts[:-1]
    return ".".join(parts), is_pkg


def layer_of(module: str) -> str | None:
    parts = module.split(".")
    return parts[1] if len(parts) > 1 and parts[0] == PKG and parts[1] in LAYERS else None


@lru_cache(maxsize=None)
def _scan():
    files = sorted((ROOT / PKG).rglob("*.py"))
    modules = {}
    for f in files:
        name, is_pkg = module_name(f)
        modules[name] = (f, is_pkg)
    imports: list[Imp] = []
    unresolved: list[str] = []
    for name, (f, is_pkg) in modules.items():
        rel = str(f.relative_to(ROOT))
        tree = ast.parse(f.read_text(encoding="utf-8"), filename=rel)
        toplevel_ids = {id(n) for n in tree.body}
        # statements nested in if/try/with at module level are still module level
        stack = list(tree.body)
        while stack:
            n = stack.pop()
            if isinstance(n, (ast.If, ast.Try, ast.With)) or type(n).__name__ == "TryStar":
                for field in ("body", "orelse", "finalbody", "handlers"):
                    for c in getattr(n, field, []) or []:
                        toplevel_ids.add(id(c))
                        stack.append(c)
            elif isinstance(n, ast.ExceptHandler):
                for c in n.body:
                    toplevel_ids.add(id(c))
                    stack.append(c)
        for node in ast.walk(tree):
            top = id(node) in toplevel_ids
            if isinstance(node, ast.Import):
                for a in node.names:
                    imports.append(Imp(name, rel, node.lineno, a.name, top))
            elif isinstance(node, ast.ImportFrom):
                if node.level:
                    base = name.split(".") if is_pkg else name.split(".")[:-1]
                    if node.level > 1:
                        base = base[: len(base) - (node.level - 1)]
                    if not base:
                        unresolved.append(f"{rel}:{node.lineno}: relative import beyond the top package")
                        continue
                    mod = ".".join(base + ([node.module] if node.module else []))
                else:
                    mod = node.module
                for a in node.names:
                    sub = f"{mod}.{a.name}"
                    target = sub if (a.name != "*" and sub in modules) else mod
                    imports.append(Imp(name, rel, node.lineno, target, top))
    return modules, imports, unresolved


def _project(target: str) -> bool:
    return target == PKG or target.startswith(PKG + ".")


def _graph():
    modules, imports, _ = _scan()
    edges: dict[str, dict[str, Imp]] = {m: {} for m in modules}
    for i in imports:
        if _project(i.target) and i.target in modules:
            edges[i.importer].setdefault(i.target, i)       # the first statement of each edge
    return edges


def _rank(layer: str) -> int:
    return LAYERS.index(layer)


# --------------------------------------------------------------------------------------------------

def test_the_scan_sees_the_package():
    modules, imports, _ = _scan()
    assert f"{PKG}.core.models.prandtl_ishlinskii" in modules
    assert f"{PKG}.tools.diagnose.engine" in modules
    assert f"{PKG}.ros.launcher" in modules
    # function-level imports are found too (rclpy is imported lazily by the launcher)
    assert any(i.target == "rclpy" and not i.toplevel for i in imports), "no function-level import found"


def test_project_imports_resolve():
    """Every import of a piezo_control module names a module (or package) that exists."""
    modules, imports, unresolved = _scan()
    bad = list(unresolved)
    for i in imports:
        if _project(i.target) and i.target not in modules:
            bad.append(f"{i.where}: {i.importer} imports {i.target}, which is no module of the package")
    assert not bad, "imports of modules that do not exist:\n  " + "\n  ".join(bad)


def test_no_upward_import():
    """(a) core <- tools <- ros: a module imports only its own layer and the layers below."""
    _, imports, _ = _scan()
    bad = []
    for i in imports:
        if not _project(i.target):
            continue
        lo, hi = layer_of(i.importer), layer_of(i.target)
        if lo is None or hi is None:
            continue
        if _rank(hi) > _rank(lo):
            kind = "module level" if i.toplevel else "inside a function"
            bad.append(f"{i.where}: {i.importer} ({lo}) imports {i.target} ({hi}) [{kind}]")
    assert not bad, f"upward imports (layer order {' < '.join(LAYERS)}):\n  " + "\n  ".join(bad)


def test_ros_packages_only_under_ros():
    """(b) rclpy and the ROS message packages only under piezo_control/ros/."""
    _, imports, _ = _scan()
    bad = [f"{i.where}: {i.importer} imports {i.target}" for i in imports
           if i.target.split(".")[0] in ROS_PACKAGES and layer_of(i.importer) != "ros"]
    assert not bad, "ROS packages imported outside piezo_control/ros/:\n  " + "\n  ".join(bad)


def test_core_third_party_imports():
    """(b) core/: the standard library, numpy, scipy, yaml, tqdm (control / slycot), nothing else."""
    _, imports, _ = _scan()
    bad = []
    for i in imports:
        if layer_of(i.importer) != "core" or _project(i.target):
            continue
        top = i.target.split(".")[0]
        if top in BAG_PACKAGES:
            bad.append(f"{i.where}: {i.importer} imports the bag library {i.target} (bags belong in tools/)")
        elif top not in STDLIB and top not in CORE_THIRD_PARTY:
            bad.append(f"{i.where}: {i.importer} imports {i.target} (core allows {', '.join(sorted(CORE_THIRD_PARTY))})")
    assert not bad, "third-party imports in piezo_control/core/:\n  " + "\n  ".join(bad)


def _cycles(edges):
    """Strongly connected components with more than one module (or a module importing itself)."""
    index, low, on, stack, out = {}, {}, set(), [], []
    counter = [0]
    sys.setrecursionlimit(max(10000, sys.getrecursionlimit()))

    def visit(v):
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in edges[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1 or v in edges[v]:
                out.append(sorted(comp))

    for v in sorted(edges):
        if v not in index:
            visit(v)
    return out


def _one_cycle(edges, comp):
    """A shortest cycle through the component's first module, as a list of edges (Imp)."""
    comp = set(comp)
    start = min(comp)
    prev = {start: None}
    frontier = [start]
    while frontier:
        nxt = []
        for v in frontier:
            for w, imp in sorted(edges[v].items()):
                if w not in comp:
                    continue
                if w == start:
                    path = [imp]
                    while prev[v] is not None:
                        u, e = prev[v]
                        path.append(e)
                        v = u
                    return path[::-1]
                if w not in prev:
                    prev[w] = (v, imp)
                    nxt.append(w)
        frontier = nxt
    return []


def test_no_import_cycle():
    """(c) the project's import graph (every import, function-level ones too) is acyclic."""
    edges = _graph()
    msgs = []
    for comp in _cycles(edges):
        path = _one_cycle(edges, comp)
        steps = "\n      ".join(f"{e.importer} -> {e.target}  ({e.where}"
                                 f"{'' if e.toplevel else ', inside a function'})" for e in path)
        inner = [f"{e.where}: {a} -> {b}" for a in comp for b, e in sorted(edges[a].items()) if b in comp]
        msgs.append(f"cycle among {', '.join(comp)}:\n      {steps}\n    all imports within it:\n      "
                    + "\n      ".join(inner))
    assert not msgs, "import cycles:\n  " + "\n  ".join(msgs)


def _console_scripts():
    path = ROOT / "setup.py"
    tree = ast.parse(path.read_text(encoding="utf-8"), filename="setup.py")
    for node in tree.body:
        if isinstance(node, ast.Assign) and any(isinstance(t, ast.Name) and t.id == "CONSOLE_SCRIPTS" for t in node.targets):
            assert isinstance(node.value, (ast.List, ast.Tuple)), "setup.py: CONSOLE_SCRIPTS is not a literal list"
            return [(el.lineno, ast.literal_eval(el)) for el in node.value.elts]
    raise AssertionError("setup.py defines no module-level CONSOLE_SCRIPTS")


def _defined_names(tree: ast.Module) -> set[str]:
    names = set()
    for n in tree.body:
        if isinstance(n, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
            names.add(n.name)
        elif isinstance(n, ast.Assign):
            names |= {t.id for t in n.targets if isinstance(t, ast.Name)}
        elif isinstance(n, (ast.Import, ast.ImportFrom)):
            names |= {(a.asname or a.name).split(".")[0] for a in n.names}
    return names


def test_console_scripts_exist():
    """(d) every console script names an existing module and a function defined in it."""
    modules, _, _ = _scan()
    scripts = _console_scripts()
    assert scripts, "setup.py: CONSOLE_SCRIPTS is empty"
    bad = []
    for line, entry in scripts:
        try:
            name, ref = (s.strip() for s in entry.split("=", 1))
            mod, func = (s.strip() for s in ref.split(":", 1))
        except ValueError:
            bad.append(f"setup.py:{line}: {entry!r} is not 'name = module:function'")
            continue
        if mod not in modules:
            bad.append(f"setup.py:{line}: console script {name!r}: no module {mod}")
            continue
        f, _ = modules[mod]
        tree = ast.parse(f.read_text(encoding="utf-8"))
        fn = next((n for n in tree.body if isinstance(n, (ast.FunctionDef, ast.AsyncFunctionDef)) and n.name == func), None)
        if fn is None:
            other = " (a name, not a function)" if func in _defined_names(tree) else ""
            bad.append(f"setup.py:{line}: console script {name!r}: {mod} ({f.relative_to(ROOT)}) "
                       f"defines no function {func}{other}")
    assert not bad, "console scripts:\n  " + "\n  ".join(bad)
