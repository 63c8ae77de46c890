"""The package's layers (``maples_drake.LAYERS``): no upward import, no cycle.

``maples_drake/__init__.py`` names the layer order, one package per layer (``base`` …
``apps``). This test reads that tuple from the source (without importing the package), walks every
``import`` and ``from … import`` of every module with ``ast`` — those inside functions and under
``if TYPE_CHECKING:`` too: a type-only import still ties the importer to the imported module's
layer — and fails on

- a module outside the layer packages (the package root holds only its ``__init__``);
- an upward import: a module importing a module of a later package;
- a cycle: modules that import each other, directly or through others (within a package too).

A ``from maples_drake.a import b`` is an import of ``a`` and, when ``b`` is a module, of ``a.b``;
importing ``a.b`` also runs the package ``a``'s ``__init__``, which must then import nothing. The
checks themselves are tried on made-up graphs, so that they are known to fail when they should.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
PACKAGE = REPO / "maples_drake"


def package_layers(init: Path = PACKAGE / "__init__.py") -> tuple[str, ...]:
    """The ``LAYERS`` tuple of ``maples_drake/__init__.py``, read with ``ast``."""
    for node in ast.parse(init.read_text()).body:
        if isinstance(node, ast.Assign) and any(
            isinstance(t, ast.Name) and t.id == "LAYERS" for t in node.targets
        ):
            return tuple(ast.literal_eval(node.value))
    raise AssertionError(f"{init} defines no LAYERS tuple")


def layer_of(module: str, layers: tuple[str, ...]) -> int | None:
    """The rank of a module's top-level package (``systems/controllers/mpc`` -> rank of
    ``systems``); None for the package root and modules outside every layer."""
    top = module.split("/")[0]
    return layers.index(top) if top in layers else None


def module_name(path: Path, root: Path = PACKAGE) -> str:
    """``maples_drake/systems/controllers/base.py`` -> ``systems/controllers``; a package's
    ``__init__.py`` -> the package (``examples``); ``maples_drake/__init__.py`` -> ``""``."""
    parts = list(path.relative_to(root).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return "/".join(parts)


LAYER_NAMES = package_layers()


def package_modules() -> dict[str, Path]:
    return {module_name(p): p for p in sorted(PACKAGE.rglob("*.py"))}


def imports(path: Path, modules: set[str], root: Path = PACKAGE) -> list[tuple[str, int]]:
    """The package modules ``path`` (a file under ``root``) imports, each with its first line:
    every import statement anywhere in the file, ``if TYPE_CHECKING:`` blocks included."""
    here = module_name(path, root)
    package = here.split("/") if path.name == "__init__.py" else here.split("/")[:-1]
    package = [p for p in package if p]
    found: list[tuple[str, int]] = []

    def add(dotted: str, line: int) -> None:
        parts = dotted.split(".")
        if parts[0] != "maples_drake":
            return
        parts = parts[1:]
        for k in range(1, len(parts) + 1):  # a.b.c runs a, a.b and a.b.c
            name = "/".join(parts[:k])
            if name in modules:
                found.append((name, line))

    def visit(node: ast.AST) -> None:
        for child in ast.iter_child_nodes(node):
            if isinstance(child, ast.Import):
                for alias in child.names:
                    add(alias.name, child.lineno)
            elif isinstance(child, ast.ImportFrom):
                if child.level:
                    base = ["maples_drake", *package][: len(package) + 2 - child.level]
                    module = ".".join(base + ([child.module] if child.module else []))
                else:
                    module = child.module or ""
                add(module, child.lineno)
                for alias in child.names:  # from a import b, with b a module
                    add(f"{module}.{alias.name}", child.lineno)
            visit(child)

    visit(ast.parse(path.read_text(), filename=str(path)))
    first: dict[str, int] = {}
    for name, line in found:
        if name and name != here:
            first[name] = min(line, first.get(name, line))
    return sorted(first.items(), key=lambda item: (item[1], item[0]))


def upward_imports(
    graph: dict[str, list[tuple[str, int]]], rank: dict[str, int]
) -> list[tuple[str, str, int]]:
    """``(importer, imported, line)`` for every import of a higher layer."""
    return [
        (module, target, line)
        for module, targets in graph.items()
        for target, line in targets
        if rank[target] > rank[module]
    ]


def cycles(graph: dict[str, list[tuple[str, int]]]) -> list[list[str]]:
    """The strongly connected components with more than one module (Tarjan's algorithm)."""
    edges = {m: sorted({t for t, _ in targets}) for m, targets in graph.items()}
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []

    def connect(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in edges.get(v, []):
            if w not in index:
                connect(w)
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
                found.append(sorted(component))

    for v in sorted(edges):
        if v not in index:
            connect(v)
    return found


@pytest.fixture(scope="module")
def modules() -> dict[str, Path]:
    return package_modules()


@pytest.fixture(scope="module")
def layers() -> tuple[str, ...]:
    return package_layers()


@pytest.fixture(scope="module")
def graph(modules) -> dict[str, list[tuple[str, int]]]:
    return {name: imports(path, set(modules)) for name, path in modules.items()}


def test_every_module_lives_in_a_layer_package_and_every_layer_is_a_package(modules, layers):
    outside = sorted(m for m in modules if m and layer_of(m, layers) is None)
    assert not outside, f"modules outside the layer packages {layers}: {outside}"
    missing = [layer for layer in layers if layer not in modules]
    assert not missing, f"LAYERS names packages that do not exist: {missing}"
    assert len(set(layers)) == len(layers), f"a layer is listed twice: {layers}"


def test_package_inits_import_nothing(modules, graph):
    inits = ["", *LAYER_NAMES, "systems/controllers"]  # the folders that only say what is there
    for name in inits:
        assert graph[name] == [], f"maples_drake/{name}/__init__.py imports {graph[name]}"


def test_no_module_imports_a_later_layer(modules, layers, graph):
    rank = {m: layer_of(m, layers) or 0 for m in modules}
    upward = upward_imports(graph, rank)
    lines = [
        f"{m} (layer {rank[m]} {layers[rank[m]]}) imports {t} (layer {rank[t]} {layers[rank[t]]})"
        f" at line {line}"
        for m, t, line in upward
    ]
    assert not upward, "upward imports:\n" + "\n".join(lines)


def test_no_import_cycle(graph):
    found = cycles(graph)
    assert not found, f"import cycles: {found}"


def test_the_checks_catch_an_upward_import_a_cycle_and_type_only_imports(tmp_path):
    """The walker and the two checks on made-up modules and graphs."""
    source = tmp_path / "maples_drake" / "systems" / "block.py"
    source.parent.mkdir(parents=True)
    source.write_text(
        "from typing import TYPE_CHECKING\n"
        "from maples_drake.solver.ocp import select_goals\n"
        "from maples_drake.assembly import scenario\n"
        "from ..base import files\n"
        "if TYPE_CHECKING:\n"
        "    from maples_drake.assembly.diagram import MaplesDiagram\n"
        "def later():\n"
        "    import maples_drake.learning.train\n"
    )
    known = {"solver/ocp", "assembly", "assembly/scenario", "base/files", "assembly/diagram"}
    known |= {"learning", "learning/train"}
    found = imports(source, known, root=tmp_path / "maples_drake")
    assert sorted(found) == [
        ("assembly", 3),
        ("assembly/diagram", 6),
        ("assembly/scenario", 3),
        ("base/files", 4),
        ("learning", 8),
        ("learning/train", 8),
        ("solver/ocp", 2),
    ]
    layers = ("base", "solver", "systems", "assembly", "learning")
    rank = {m: layer_of(m, layers) for m in known | {"systems/block"}}
    assert rank["systems/block"] == 2 and rank["assembly/diagram"] == 3
    graph = {"systems/block": found}
    graph.update({m: [] for m in known})
    assert upward_imports(graph, rank) == [
        ("systems/block", "assembly", 3),
        ("systems/block", "assembly/scenario", 3),
        ("systems/block", "assembly/diagram", 6),
        ("systems/block", "learning", 8),
        ("systems/block", "learning/train", 8),
    ]
    assert cycles({"a": [("b", 1)], "b": [("c", 1)], "c": [("a", 1)], "d": [("a", 1)]}) == [
        ["a", "b", "c"]
    ]
    assert cycles({"a": [("b", 1)], "b": []}) == []
    init = tmp_path / "init.py"
    init.write_text('"""doc"""\nLAYERS = ("base", "solver")\n')
    assert package_layers(init) == ("base", "solver")
    assert layer_of("cli", layers) is None


# ---------------------------------------------------------------------------------------------
# Tests and bench keep to the public API
# ---------------------------------------------------------------------------------------------

#: Drake's own hooks for testing Meshcat (pydrake has no public way to read a scene back).
DRAKE_TEST_HOOKS = {"_GetPackedObject", "_GetPackedProperty", "_GetPackedTransform"}
DRAKE_TEST_HOOKS |= {"_InjectWebsocketMessage"}
#: Private names still used by tests that other work owns (the solver's and the safety stage's
#: restructuring); listed so that no new one appears unnoticed.
KNOWN = {
    ("test_al_ilqr_properties.py", "_PARALLEL_BATCH"),
    ("test_safety.py", "_safe_command_kernel"),
}


def private_uses(path: Path) -> list[tuple[int, str]]:
    """``(line, name)`` of every private name of another object used in ``path``: an attribute
    ``x._name`` of anything but ``self``/``cls``, or ``from maples_drake… import _name``."""
    found = []
    for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
        if isinstance(node, ast.ImportFrom) and (node.module or "").startswith("maples_drake"):
            found += [(node.lineno, a.name) for a in node.names if a.name.startswith("_")]
        elif isinstance(node, ast.Attribute) and node.attr.startswith("_"):
            if node.attr.startswith("__") or node.attr in DRAKE_TEST_HOOKS:
                continue
            if isinstance(node.value, ast.Name) and node.value.id in ("self", "cls"):
                continue
            found.append((node.lineno, node.attr))
    return sorted(found)


def test_no_test_and_not_bench_uses_a_private_name_of_the_package(tmp_path):
    files = sorted((REPO / "tests").rglob("*.py")) + [PACKAGE / "apps" / "bench.py"]
    uses = [
        f"{path.relative_to(REPO)}:{line}: {name}"
        for path in files
        for line, name in private_uses(path)
        if (path.name, name) not in KNOWN
    ]
    assert not uses, "private names used (drive the block through its ports):\n" + "\n".join(uses)
    probe = tmp_path / "probe.py"
    probe.write_text(
        "from maples_drake.learning.demonstrations import _hidden\n"
        "dut._update(context, state)\nself._x = 1\nmeshcat._GetPackedProperty('a', 'b')\n"
    )
    assert private_uses(probe) == [(1, "_hidden"), (2, "_update")]
