"""The tree's rules, read statically from the source (nothing is imported or run).

- imports flow one way: ``gateway`` never imports ``replay``, ``models`` or torch (not even
  inside a function); ``models`` imports ``replay`` only inside functions;
- no import circle between modules, counting imports inside functions too;
- ``gateway/`` has at most 12 modules at its top level and ``replay/`` at most 8;
- every package says in its docstring what it owns and what it may import;
- every entry point in ``pyproject.toml`` names a module of the tree.
"""

from __future__ import annotations

import ast
import tomllib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("gateway", "replay", "models")


def _modules() -> dict[str, Path]:
    out: dict[str, Path] = {}
    for pkg in PACKAGES:
        for f in (ROOT / pkg).rglob("*.py"):
            parts = list(f.relative_to(ROOT).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts = parts[:-1]
            out[".".join(parts)] = f
    return out


MODULES = _modules()


def _imports(name: str, path: Path) -> list[tuple[str, bool]]:
    """(imported module or its nearest known parent, at module level?) for every import."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    top = {id(n) for n in tree.body}
    for n in tree.body:  # imports guarded at module level still run at import time
        if isinstance(n, ast.If | ast.Try):
            top |= {id(c) for c in ast.walk(n)}
    found: list[tuple[str, bool]] = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                up = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join([*up, base] if base else up)
            targets = [f"{base}.{a.name}" for a in node.names] or [base]
        else:
            continue
        for t in targets:
            found.append((t, id(node) in top))
    return found


def _known(target: str) -> str | None:
    while target and target not in MODULES:
        target = target.rpartition(".")[0]
    return target or None


def _graph() -> dict[str, set[str]]:
    g: dict[str, set[str]] = {m: set() for m in MODULES}
    for m, f in MODULES.items():
        for t, _ in _imports(m, f):
            k = _known(t)
            # a package and its own modules (``from gateway.j1939 import pgns``) are one unit
            if k and k != m and not k.startswith(m + ".") and not m.startswith(k + "."):
                g[m].add(k)
    return g


def _circles(g: dict[str, set[str]]) -> list[list[str]]:
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    out: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in g[v]:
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
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in sorted(g):
        if v not in index:
            visit(v)
    return out


def test_the_scanner_sees_the_tree():
    assert {"gateway.service.core", "replay.mcap.recorder", "models.train"} <= set(MODULES)
    g = _graph()
    assert "gateway.j1939.decode" in g["gateway.service.core"]
    assert "replay.truck.fleet" in g["models.dataset"]  # an import inside a function


def test_the_circle_finder_finds_a_circle():
    assert _circles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]


def test_no_import_circles():
    assert _circles(_graph()) == []


@pytest.mark.parametrize("name", sorted(m for m in MODULES if m.startswith("gateway")))
def test_gateway_imports_neither_replay_nor_models_nor_torch(name):
    bad = [t for t, _ in _imports(name, MODULES[name])
           if t.split(".")[0] in ("replay", "models", "torch")]
    assert bad == [], f"{name} imports {bad}: the gateway runs on the truck alone"


@pytest.mark.parametrize("name", sorted(m for m in MODULES if m.startswith("models")))
def test_models_imports_replay_only_inside_functions(name):
    bad = [t for t, at_top in _imports(name, MODULES[name])
           if at_top and t.split(".")[0] == "replay"]
    assert bad == [], f"{name} imports {bad} at import time"


@pytest.mark.parametrize(("package", "most"), [("gateway", 12), ("replay", 8)])
def test_top_level_stays_small(package, most):
    top = sorted(p.name for p in (ROOT / package).glob("*.py"))
    assert len(top) <= most, f"{package}/ has {len(top)} modules at its top level: {top}"


@pytest.mark.parametrize("name", sorted(m for m, f in MODULES.items() if f.name == "__init__.py"))
def test_every_package_says_what_it_owns(name):
    doc = ast.get_docstring(ast.parse(MODULES[name].read_text(encoding="utf-8"))) or ""
    assert len(doc) > 40, f"{name} has no docstring saying what it owns"
    if name != "replay.truck.scenarios":  # a data package: the roads and their loader
        assert "import" in doc, f"{name}'s docstring does not say what it may import"


def test_every_entry_point_names_a_module_of_the_tree():
    project = tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))["project"]
    groups = dict(project["entry-points"])
    groups["console_scripts"] = project["scripts"]
    assert {"npc.commands", "npc.benchmarks", "npc.recorders"} <= set(groups)
    for group, entries in groups.items():
        for name, value in entries.items():
            module, _, attr = value.partition(":")
            assert module in MODULES, f"[{group}] {name} = {value}: no module {module}"
            if attr:
                tree = ast.parse(MODULES[module].read_text(encoding="utf-8"))
                defined = {n.name for n in tree.body
                           if isinstance(n, ast.FunctionDef | ast.ClassDef)}
                assert attr in defined, f"[{group}] {name} = {value}: {module} has no {attr}"
