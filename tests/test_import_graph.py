"""The package's import graph: no cycles, never ``web_panels``, and no import from a lower layer into a higher one.

Read statically from the sources (every ``import`` statement, the ones inside functions included, but not
those under ``if TYPE_CHECKING:``, which never run), so a lazy import that would close a cycle or reach upward
is found without running it.

Layers, lowest first; a module may import its own layer and those below it. Command front-ends (the modules
``afford_studio.cli`` maps subcommands to) may import anything in ``afford_studio`` (they wire the layers
together for a command); what they import them for stays in its layer.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

from afford_studio.cli import COMMANDS, GROUPS

ROOT = Path(__file__).resolve().parents[1] / "afford_studio"

LAYERS: tuple[tuple[str, ...], ...] = (
    ("errors", "io", "pathcheck", "shapes", "stats", "seeds", "_vulkan", "tasks"),  # no project dependencies
    ("robot", "perception", "assets"),  # the Panda, images and clouds, the object catalog
    ("sim", "demos"),  # scenes and task episodes, the scripted expert
    ("data",),  # demonstrations: recording, stores, export
    ("policy", "affordance"),  # the diffusion policy, affordance memory and transfer
    ("eval", "pipelines"),  # closed-loop evaluation
    ("workspace", "cli"),  # the studio workspace and the console script
)
# modules holding CLI subcommands
FRONT_ENDS = frozenset(spec.split(":")[0] for spec in [*COMMANDS.values(), *(s for g in GROUPS.values() for s in g.values())])


def _module_name(path: Path) -> str:
    rel = path.relative_to(ROOT.parent).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _resolve(node: ast.ImportFrom, module: str, is_pkg: bool) -> str | None:
    if node.level == 0:
        return node.module
    base = module.split(".")
    base = base if is_pkg else base[:-1]
    base = base[: len(base) - (node.level - 1)]
    return ".".join(base + ([node.module] if node.module else []))


def _runtime_nodes(tree: ast.AST):
    """Every node of ``tree`` except the bodies of ``if TYPE_CHECKING:`` blocks."""
    todo = [tree]
    while todo:
        node = todo.pop()
        yield node
        for child in ast.iter_child_nodes(node):
            if isinstance(child, ast.If) and "TYPE_CHECKING" in ast.unparse(child.test):
                todo.extend(child.orelse)
                continue
            todo.append(child)


def import_graph() -> dict[str, set[str]]:
    """module -> the project modules it imports (an ``from pkg import name`` of a submodule counts as that
    submodule)."""
    files = {_module_name(p): p for p in ROOT.rglob("*.py")}
    graph: dict[str, set[str]] = {m: set() for m in files}
    for mod, path in files.items():
        tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
        for node in _runtime_nodes(tree):
            targets: list[str] = []
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                base = _resolve(node, mod, path.name == "__init__.py")
                if base is None:
                    continue
                targets = [f"{base}.{a.name}" if f"{base}.{a.name}" in files else base for a in node.names]
            for t in targets:
                graph[mod].add(t)
    return graph


def _layer(module: str) -> int | None:
    top = module.split(".")[1] if "." in module else ""
    for i, names in enumerate(LAYERS):
        if top in names:
            return i
    return None


def _is_front_end(module: str) -> bool:
    return module in FRONT_ENDS


def test_every_package_has_a_layer():
    tops = {m.split(".")[1] for m in import_graph() if "." in m}
    assert tops == {n for names in LAYERS for n in names}, "a package without a layer: add it to LAYERS"


def test_afford_studio_never_imports_web_panels():
    bad = sorted((m, t) for m, ts in import_graph().items() for t in ts if t.split(".")[0] == "web_panels")
    assert bad == []


def test_no_upward_imports():
    graph = import_graph()
    bad = [f"{mod} (layer {_layer(mod)}) -> {t} (layer {_layer(t)})" for mod, targets in graph.items() if not _is_front_end(mod)
           for t in targets if t in graph and _layer(t) > _layer(mod)]
    assert bad == []


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components with more than one module (Tarjan), each sorted."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    out: list[list[str]] = []
    counter = [0]

    def visit(v: str) -> None:
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in graph.get(v, ()):
            if w not in graph:
                continue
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

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


def test_no_import_cycles():
    graph = import_graph()
    # a package's __init__ re-exporting its own submodules is not a cycle between modules
    pruned = {m: {t for t in ts if not (m.startswith(t + ".") and t in graph)} for m, ts in graph.items()}
    assert _cycles(pruned) == []


def test_the_checker_sees_a_cycle_and_an_upward_import():
    assert _cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
    assert _layer("afford_studio.tasks.spec") == 0 and _layer("afford_studio.eval.runner") > _layer("afford_studio.sim.tasks")
    with pytest.raises(AssertionError):
        assert _cycles({"x": {"y"}, "y": {"x"}}) == []
