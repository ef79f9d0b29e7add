"""The import graph of lunarviz/: no circles, and the core stays headless.

Every module under ``lunarviz/`` is parsed with :mod:`ast` (nothing is imported) and every
``import`` statement in it counts, wherever it stands: at module level, inside a function, under
``if TYPE_CHECKING:`` or in a ``try``. A function-level import is how a circle is usually hidden
(it runs late enough not to fail), so it closes a circle as surely as a module-level one.

How a statement becomes edges of the module graph:

* ``import a.b.c`` is an edge to ``a.b.c``; ``from a.b import c`` is an edge to ``a.b.c`` when
  ``c`` is a module (a file or a package folder), else to ``a.b`` (a name defined in, or
  re-exported by, ``a/b.py`` or ``a/b/__init__.py``). Relative imports are resolved against the
  importing module's package first.
* A package is one node, its ``__init__.py``. Importing ``lunarviz.soil.model`` also runs
  ``lunarviz/__init__.py`` and ``lunarviz/soil/__init__.py``, but that is the import system's
  doing, not the importing module's: no edge is drawn to the parent packages. So a package
  ``__init__`` that re-exports its submodules (``soil/__init__.py`` re-exports ``soil/model.py``)
  is not a circle by itself; it becomes one only when a module below it imports the package
  itself (``from lunarviz import soil`` inside ``soil/model.py``), which does run the
  half-initialised ``__init__`` and is a real circle.
* The flat names of earlier releases (``lunarviz.rutfind``, ...: ``lunarviz.MOVED``) resolve to
  their new homes; a module that still uses one is reported too.
* Dynamic imports (``importlib.import_module``) are not seen; only the two known users may
  have one (the command loader in ``cli.py``, the old-name finder in ``__init__.py``).

The headless rule: no core module (everything but ``viewer/``, ``batch/``, ``commands/``,
``cli.py`` and ``__main__.py``) imports the viewer, the batch runner, the CLI or the commands,
nor viser or Dask; viser is imported only by ``viewer/app.py``, Dask only by
``batch/runner.py``. (``tests/test_viewer.py`` checks the same at run time: importing the core
does not load viser.)
"""

from __future__ import annotations

import ast
from dataclasses import dataclass
from pathlib import Path

import networkx as nx
import pytest

import lunarviz

ROOT = Path(__file__).resolve().parents[1]
PKG = ROOT / "lunarviz"


@dataclass(frozen=True)
class Edge:
    """One import: ``src`` imports ``dst`` at ``line`` of ``src``'s file."""

    src: str
    dst: str
    line: int
    nested: bool  # inside a function (or class) body: runs when that code runs

    def __str__(self) -> str:
        where = "function-level" if self.nested else "module-level"
        return f"{self.src} -> {self.dst} ({_path(self.src)}:{self.line}, {where})"


def _modules() -> dict[str, Path]:
    """Dotted name -> file of every module under lunarviz/ (a package: its __init__.py)."""
    out = {}
    for p in sorted(PKG.rglob("*.py")):
        rel = p.relative_to(ROOT).with_suffix("")
        parts = rel.parts[:-1] if rel.name == "__init__" else rel.parts
        out[".".join(parts)] = p
    return out


MODULES = _modules()


def _path(name: str) -> str:
    p = MODULES.get(name)
    return str(p.relative_to(ROOT)) if p else name.replace(".", "/") + ".py"


def _is_package(name: str) -> bool:
    return MODULES[name].name == "__init__.py"


def _new_name(name: str) -> str:
    """``name`` with an old flat module name (lunarviz.MOVED) replaced by its new home."""
    head, _, rest = name.partition(".")
    first, _, tail = rest.partition(".")
    if head == "lunarviz" and first in lunarviz.MOVED and name not in MODULES:
        new = f"lunarviz.{lunarviz.MOVED[first]}"
        return f"{new}.{tail}" if tail else new
    return name


def _owner(name: str) -> str | None:
    """The lunarviz module an absolute import name lands in (its longest known prefix)."""
    parts = name.split(".")
    for k in range(len(parts), 0, -1):
        cand = ".".join(parts[:k])
        if cand in MODULES:
            return cand
    return None


@dataclass
class _Imports:
    edges: list[Edge]
    external: list[tuple[str, str, int]]  # (src, top-level package, line)
    old_names: list[tuple[str, str, int]]  # (src, old name used, line)
    dynamic: list[tuple[str, int]]  # (src, line) of importlib.import_module / __import__


def _scan(name: str, path: Path) -> _Imports:
    tree = ast.parse(path.read_text(encoding="utf-8"), str(path))
    package = name if _is_package(name) else name.rpartition(".")[0]
    found = _Imports([], [], [], [])
    nested_lines: set[int] = set()
    for node in ast.walk(tree):
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef, ast.Lambda)):
            for sub in ast.walk(node):
                if sub is not node and isinstance(sub, (ast.Import, ast.ImportFrom)):
                    nested_lines.add(id(sub))

    def add(target: str, line: int, node) -> None:
        new = _new_name(target)
        if new != target:
            found.old_names.append((name, target, line))
        dst = _owner(new)
        if dst is not None and dst != name:
            found.edges.append(Edge(name, dst, line, id(node) in nested_lines))

    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                if alias.name.split(".")[0] == "lunarviz":
                    add(alias.name, node.lineno, node)
                else:
                    found.external.append((name, alias.name.split(".")[0], node.lineno))
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[: len(base) - (node.level - 1)]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            if mod.split(".")[0] != "lunarviz":
                if mod.split(".")[0] != "__future__":
                    found.external.append((name, mod.split(".")[0], node.lineno))
                continue
            mod = _new_name(mod)
            for alias in node.names:
                sub = _new_name(f"{mod}.{alias.name}")
                if sub in MODULES:  # from pkg import module
                    add(f"{mod}.{alias.name}", node.lineno, node)
                else:  # from module import name
                    add(mod, node.lineno, node)
        elif isinstance(node, ast.Call):
            f = node.func
            called = f.attr if isinstance(f, ast.Attribute) else getattr(f, "id", "")
            if called in ("import_module", "__import__"):
                found.dynamic.append((name, node.lineno))
    return found


def _all_imports() -> _Imports:
    total = _Imports([], [], [], [])
    for name, path in MODULES.items():
        one = _scan(name, path)
        total.edges += one.edges
        total.external += one.external
        total.old_names += one.old_names
        total.dynamic += one.dynamic
    return total


@pytest.fixture(scope="module")
def imports() -> _Imports:
    return _all_imports()


def _graph(edges: list[Edge]) -> nx.DiGraph:
    g = nx.DiGraph()
    g.add_nodes_from(MODULES)
    for e in edges:
        g.add_edge(e.src, e.dst, edges=g.get_edge_data(e.src, e.dst, {}).get("edges", []) + [e])
    return g


def circles(edges: list[Edge]) -> list[list[Edge]]:
    """One shortest circle through each strongly connected group of modules (modules that all
    reach each other), as its edges (each with the file and line of the import), sorted by the
    group's first module. Breaking that circle may leave a longer one in the same group: the
    test names what is left on its next run."""
    g = _graph(edges)
    out = []
    for group in nx.strongly_connected_components(g):
        if len(group) < 2:
            continue
        sub = g.subgraph(group)
        start = min(group)
        back = min((nx.shortest_path(sub, succ, start) for succ in sub.successors(start)),
                   key=len)
        cycle = [start] + back
        out.append([g.edges[a, b]["edges"][0] for a, b in zip(cycle, cycle[1:])])
    return sorted(out, key=lambda c: c[0].src)


def _describe(found: list[list[Edge]], edges: list[Edge]) -> str:
    groups = {frozenset(g) for g in nx.strongly_connected_components(_graph(edges))}
    lines = []
    for c in found:
        lines.append(" -> ".join([e.src for e in c] + [c[0].src]))
        group = next(g for g in groups if c[0].src in g)
        if len(group) > len(c):
            rest = sorted(group - {e.src for e in c})
            lines.append(f"    (the group also holds {', '.join(rest)})")
        lines += [f"    {e}" for e in c]
    return "\n".join(lines)


def test_the_scan_sees_the_package(imports):
    """The scan finds the modules and the imports it must (so an empty graph cannot pass)."""
    assert {"lunarviz.reconstruct", "lunarviz.soil", "lunarviz.soil.model",
            "lunarviz.viewer.app", "lunarviz.stereo.dense"} <= set(MODULES)
    pairs = {(e.src, e.dst) for e in imports.edges}
    assert len(pairs) > 150
    # a package re-exporting its submodule: an edge to the module, not a circle
    assert ("lunarviz.soil", "lunarviz.soil.model") in pairs
    # `from .. import atomic` (a module) and `from ..errors import InputError` (a name)
    assert ("lunarviz.batch.table", "lunarviz.atomic") in pairs
    assert ("lunarviz.batch.table", "lunarviz.errors") in pairs
    # function-level imports count, and are marked as such
    nested = {(e.src, e.dst) for e in imports.edges if e.nested}
    assert ("lunarviz.batch.runner", "lunarviz.reconstruct") in nested


def test_circles_are_found_and_named():
    """A made-up circle closed by a function-level import is found, with the closing line;
    a package re-exporting its submodule is not one."""
    a, b, c, pkg, mod = ("lunarviz.a", "lunarviz.b", "lunarviz.c", "lunarviz.p",
                         "lunarviz.p.m")
    edges = [Edge(a, b, 3, False), Edge(b, c, 5, False), Edge(c, a, 40, True),
             Edge(a, c, 7, False), Edge(pkg, mod, 1, False),
             Edge(mod, "lunarviz.errors", 2, False)]
    found = circles(edges)
    assert [[(e.src, e.dst) for e in cyc] for cyc in found] == [[(a, c), (c, a)]]  # shortest
    assert found[0][1].line == 40 and found[0][1].nested
    text = _describe(found, edges)
    assert "also holds lunarviz.b" in text and "function-level" in text
    assert circles([Edge(pkg, mod, 1, False), Edge(mod, pkg, 9, True)])  # m imports its package


def test_no_import_circles(imports):
    found = circles(imports.edges)
    assert not found, (f"{len(found)} import circle(s) in lunarviz/ (function-level imports "
                       f"count):\n{_describe(found, imports.edges)}")


def test_no_module_uses_an_old_flat_name(imports):
    assert not imports.old_names, "old flat module names (use the new homes): " + ", ".join(
        f"{_path(src)}:{line} {old}" for src, old, line in imports.old_names)


def test_only_the_known_dynamic_imports(imports):
    where = {src for src, _ in imports.dynamic}
    assert where <= {"lunarviz", "lunarviz.cli"}, f"dynamic imports the graph cannot see: {where}"


FRONTS = ("lunarviz.viewer", "lunarviz.batch", "lunarviz.commands", "lunarviz.cli",
          "lunarviz.__main__")


def _in(name: str, prefixes) -> bool:
    return any(name == p or name.startswith(p + ".") for p in prefixes)


def test_the_core_imports_no_viewer_batch_or_cli(imports):
    bad = [str(e) for e in imports.edges if not _in(e.src, FRONTS) and _in(e.dst, FRONTS)]
    assert not bad, "core modules importing a front end:\n" + "\n".join(bad)


@pytest.mark.parametrize("package, allowed", [
    ("viser", {"lunarviz.viewer.app"}),
    ("dask", {"lunarviz.batch.runner"}),
    # the batch command imports it only to quieten its loggers
    ("distributed", {"lunarviz.batch.runner", "lunarviz.commands.batch"}),
])
def test_heavy_front_end_libraries_stay_in_their_module(imports, package, allowed):
    users = {src for src, top, _ in imports.external if top == package}
    assert users, f"nothing imports {package} (the scan lost it?)"
    assert users <= allowed, f"{package} imported outside {sorted(allowed)}: " \
        f"{sorted(users - allowed)}"
