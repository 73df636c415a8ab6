"""The packages' one-way imports and an acyclic module graph, read from the sources with ``ast`` (nothing imported).

Every ``import`` counts, also those inside functions: a lazy import still ties the modules together.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("phantom", "render", "sdmnet")
FORBIDDEN = {
    "phantom": ("render", "sdmnet"),
    "render": ("torch", "sdmnet"),
    "sdmnet": ("mitsuba", "drjit"),
}


def module_name(path: Path) -> str:
    """``render/formats/sample.py`` -> ``render.formats.sample``; a package's ``__init__.py`` is the package."""
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def imported_names(path: Path, modules: set[str]) -> set[str]:
    """Every module ``path`` imports: absolute dotted names; ``from P import m`` gives ``P.m`` when that is a module."""
    tree = ast.parse(path.read_text(), filename=str(path))
    found: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            assert node.level == 0, f"{path}:{node.lineno}: relative import"
            base = node.module or ""
            for alias in node.names:
                sub = f"{base}.{alias.name}"
                found.add(sub if sub in modules else base)
    return found


def source_files() -> dict[str, Path]:
    files = {}
    for package in PACKAGES:
        for path in sorted((ROOT / package).rglob("*.py")):
            files[module_name(path)] = path
    return files


def project_graph() -> dict[str, set[str]]:
    """Module -> the project modules it imports (names outside the three packages dropped)."""
    files = source_files()
    modules = set(files)
    return {
        name: {m for m in imported_names(path, modules) if m in modules and m != name} for name, path in files.items()
    }


def find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """One cycle of ``graph`` as a list of modules (first repeated at the end), or None."""
    state: dict[str, int] = {}  # 1 on the stack, 2 finished
    stack: list[str] = []

    def visit(node: str) -> list[str] | None:
        state[node] = 1
        stack.append(node)
        for nxt in sorted(graph[node]):
            if state.get(nxt) == 1:
                return [*stack[stack.index(nxt) :], nxt]
            if nxt not in state:
                found = visit(nxt)
                if found:
                    return found
        stack.pop()
        state[node] = 2
        return None

    for node in sorted(graph):
        if node not in state:
            found = visit(node)
            if found:
                return found
    return None


def test_the_sources_are_found():
    files = source_files()
    assert {"phantom.generate", "render.formats", "render.formats.sample", "sdmnet.training.train"} <= set(files)
    # the reader sees a lazy import inside a function too
    graph = project_graph()
    assert "render.sample_worker" in graph["render.dataset.job"]


@pytest.mark.parametrize("package", PACKAGES)
def test_packages_import_only_downwards(package):
    files = source_files()
    modules = set(files)
    bad = []
    for name, path in files.items():
        if name.split(".")[0] != package:
            continue
        for imported in imported_names(path, modules):
            if imported.split(".")[0] in FORBIDDEN[package]:
                bad.append(f"{name} imports {imported}")
    assert bad == []


def within(name: str, package: str) -> bool:
    """``name`` is ``package`` or one of its modules."""
    return name == package or name.startswith(package + ".")


# Inside sdmnet: the network knows nothing of data, training or scoring; scoring knows nothing of training; the
# data readers know nothing of scoring. CLI modules (``*.cli`` and the shared CLI plumbing) are imported by CLI
# modules only.
LAYERS = {
    "sdmnet.nn": (
        "sdmnet.data",
        "sdmnet.training",
        "sdmnet.evaluation",
        "sdmnet.experiments",
        "sdmnet.bench",
        "sdmnet.reconstruction",
        "sdmnet.api",
    ),
    "sdmnet.data": (
        "sdmnet.training",
        "sdmnet.evaluation",
        "sdmnet.experiments",
        "sdmnet.bench",
        "sdmnet.reconstruction",
        "sdmnet.api",
    ),
    "sdmnet.evaluation": ("sdmnet.training", "sdmnet.experiments", "sdmnet.bench", "sdmnet.reconstruction"),
    "sdmnet.training": ("sdmnet.evaluation", "sdmnet.experiments", "sdmnet.bench", "sdmnet.reconstruction"),
}
CLI_MODULES = ("phantom.cli", "phantom.common.cli", "render.cli", "sdmnet.cli")


def is_cli(name: str) -> bool:
    return any(within(name, cli) for cli in CLI_MODULES)


def layer_violations(graph: dict[str, set[str]]) -> list[str]:
    """Every import that crosses a rule of ``LAYERS`` or reaches a CLI module from a library module."""
    bad = []
    for name, imported in sorted(graph.items()):
        for other in sorted(imported):
            for layer, banned in LAYERS.items():
                if within(name, layer) and any(within(other, b) for b in banned):
                    bad.append(f"{name} imports {other}")
            if is_cli(other) and not is_cli(name):
                bad.append(f"library module {name} imports CLI module {other}")
    return bad


def test_the_layer_check_finds_a_crossing():
    graph = {"sdmnet.nn.model": {"sdmnet.training.train"}, "sdmnet.evaluation.compare": {"sdmnet.cli.eval"}}
    assert layer_violations(graph) == [
        "library module sdmnet.evaluation.compare imports CLI module sdmnet.cli.eval",
        "sdmnet.nn.model imports sdmnet.training.train",
    ]
    assert layer_violations({"sdmnet.cli.train": {"phantom.common.cli", "sdmnet.training.train"}}) == []


def test_subpackages_keep_their_layers():
    assert layer_violations(project_graph()) == []


MAX_MODULE_LINES = 400


def test_no_module_is_over_400_lines():
    long = {
        name: n for name, path in source_files().items() if (n := len(path.read_text().splitlines())) > MAX_MODULE_LINES
    }
    assert long == {}


def test_the_cycle_finder_finds_a_cycle():
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert find_cycle({"a": {"b"}, "b": set()}) is None


def test_no_import_cycles_between_modules():
    assert find_cycle(project_graph()) is None


def test_the_dataset_format_needs_no_renderer():
    """render/__init__ and render.formats (and what they import) reach neither Mitsuba nor Dr.Jit nor torch."""
    files = source_files()
    modules = set(files)
    seen, todo = set(), ["render", "render.formats"]
    heavy = []
    while todo:
        name = todo.pop()
        if name in seen:
            continue
        seen.add(name)
        for imported in imported_names(files[name], modules):
            if imported.split(".")[0] in ("mitsuba", "drjit", "torch", "trimesh"):
                heavy.append(f"{name} imports {imported}")
            if imported in modules:
                todo.append(imported)
    assert "render.formats.sample" in seen
    assert heavy == []
