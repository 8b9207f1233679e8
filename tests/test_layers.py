"""The house rules of the package's imports (docs/architecture.md): no import circles between
modules, and no import from a lower layer up to a higher one.

Every ``graspview`` import counts: at module level, inside functions (lazy imports) and under
``TYPE_CHECKING``, because each one is a dependency a reader must hold in their head.

Run as a script (``python tests/test_layers.py``) to print every violation.
"""

from __future__ import annotations

import ast
import sys
from collections.abc import Iterator
from pathlib import Path

SRC = Path(__file__).resolve().parents[1] / "src"

# Bottom to top. A module may import its own package and any package of a lower layer; packages
# that share a layer may not import each other. Keep docs/architecture.md in step with this list.
LAYERS: tuple[tuple[str, tuple[str, ...]], ...] = (
    ("errors", ("graspview", "errors")),
    ("foundation", ("timing", "outputs", "boundary", "registry")),
    ("maths", ("geometry",)),
    ("clouds and cell", ("pointcloud", "cell")),
    ("hardware", ("hardware",)),
    ("devices", ("cameras",)),
    ("robots", ("robots",)),
    ("perception", ("perception",)),
    ("alignment", ("alignment",)),
    ("views and grasps", ("active", "grasping")),
    ("simulator", ("sim",)),
    ("episode", ("episode",)),
    ("pipeline", ("pipeline",)),
    ("report", ("report",)),
    ("recording", ("recording",)),
    ("capture", ("capture",)),
    ("calibration", ("calibration",)),
    ("demo", ("demo",)),
    ("clear", ("clear",)),
    ("bench", ("bench", "perf")),
    ("commands", ("commands",)),
    ("cli", ("cli",)),
)
LAYER_OF = {pkg: i for i, (_, pkgs) in enumerate(LAYERS) for pkg in pkgs}


def modules() -> dict[str, Path]:
    found = {}
    for path in sorted((SRC / "graspview").rglob("*.py")):
        parts = path.relative_to(SRC).with_suffix("").parts
        if parts[-1] == "__init__":
            parts = parts[:-1]
        found[".".join(parts)] = path
    return found


def _imported(path: Path, name: str, known: dict[str, Path]) -> Iterator[tuple[str, int]]:
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        targets: list[str] = []
        if isinstance(node, ast.Import):
            targets = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[: len(package.split(".")) - node.level + 1]
                module = ".".join(base + ([node.module] if node.module else []))
            else:
                module = node.module or ""
            # "from pkg import sub" imports the submodule when there is one
            targets = [
                f"{module}.{a.name}" if f"{module}.{a.name}" in known else module
                for a in node.names
            ]
        for target in targets:
            if target == "graspview" or target.startswith("graspview."):
                while target not in known and "." in target:
                    target = target.rpartition(".")[0]
                if target != name:
                    yield target, node.lineno


def import_graph() -> dict[str, dict[str, int]]:
    """module -> {imported module: first line}."""
    known = modules()
    graph: dict[str, dict[str, int]] = {}
    for name, path in known.items():
        edges = graph.setdefault(name, {})
        for target, line in _imported(path, name, known):
            edges.setdefault(target, line)
    return graph


def package_of(module: str) -> str:
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else parts[0]


def upward_imports() -> list[str]:
    graph = import_graph()
    bad = []
    for module, edges in sorted(graph.items()):
        here = package_of(module)
        for target, line in sorted(edges.items()):
            there = package_of(target)
            if there == here:
                continue
            if here not in LAYER_OF or there not in LAYER_OF:
                bad.append(f"{module}:{line} -> {target} (package not placed in LAYERS)")
            elif LAYER_OF[there] >= LAYER_OF[here]:
                kind = "sideways" if LAYER_OF[there] == LAYER_OF[here] else "upward"
                bad.append(f"{module}:{line} -> {target} ({kind}: {here} imports {there})")
    return bad


def import_circles() -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan's algorithm)."""
    graph = import_graph()
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    circles: list[list[str]] = []
    counter = 0

    def visit(v: str) -> None:
        nonlocal counter
        index[v] = low[v] = counter
        counter += 1
        stack.append(v)
        on_stack.add(v)
        for w in graph.get(v, {}):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                circles.append(sorted(component))

    sys.setrecursionlimit(max(10_000, sys.getrecursionlimit()))
    for v in sorted(graph):
        if v not in index:
            visit(v)
    return circles


def test_every_package_has_a_layer() -> None:
    packages = {package_of(m) for m in modules()}
    assert sorted(packages - set(LAYER_OF)) == []


def test_no_import_runs_up_or_sideways_between_layers() -> None:
    assert upward_imports() == []


def test_no_import_circles() -> None:
    assert import_circles() == []


def test_the_checker_sees_an_upward_import(tmp_path: Path) -> None:
    # The rule must be able to fail: a lazy import from geometry up to the pipeline is caught.
    known = {"graspview.geometry.x": tmp_path / "x.py", "graspview.pipeline": tmp_path / "p.py"}
    known["graspview.geometry.x"].write_text(
        "def f():\n    from graspview.pipeline import GraspView\n    return GraspView\n"
    )
    found = list(_imported(known["graspview.geometry.x"], "graspview.geometry.x", known))
    assert found == [("graspview.pipeline", 2)]
    assert LAYER_OF[package_of("graspview.pipeline")] > LAYER_OF[package_of("graspview.geometry.x")]


def _defined_names(path: Path) -> set[str]:
    names: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
            names.add(node.name)
        elif isinstance(node, (ast.Assign, ast.AnnAssign)):
            targets = node.targets if isinstance(node, ast.Assign) else [node.target]
            for t in targets:
                for n in ast.walk(t):
                    if isinstance(n, ast.Name):
                        names.add(n.id)
        elif isinstance(node, ast.ImportFrom):
            names.update(a.asname or a.name for a in node.names)
        elif isinstance(node, ast.Import):
            names.update((a.asname or a.name).split(".")[0] for a in node.names)
    return names


def stale_imports() -> list[str]:
    """``from graspview.x import name`` where x defines no ``name`` (and has no submodule of that
    name): lazy imports inside functions fail only when the function runs, so check them all."""
    known = modules()
    defined = {name: _defined_names(path) for name, path in known.items()}
    bad = []
    for module, path in sorted(known.items()):
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if not isinstance(node, ast.ImportFrom) or node.level or not node.module:
                continue
            if not node.module.startswith("graspview") or node.module not in known:
                if node.module.startswith("graspview"):
                    bad.append(f"{module}:{node.lineno} imports from missing {node.module}")
                continue
            for alias in node.names:
                if alias.name not in defined[node.module] and (
                    f"{node.module}.{alias.name}" not in known
                ):
                    bad.append(f"{module}:{node.lineno} {node.module} has no {alias.name}")
    return bad


def test_every_import_names_something_that_exists() -> None:
    assert stale_imports() == []


if __name__ == "__main__":
    for line in upward_imports():
        print(line)
    for circle in import_circles():
        print("circle:", " <-> ".join(circle))
    for line in stale_imports():
        print("stale:", line)
