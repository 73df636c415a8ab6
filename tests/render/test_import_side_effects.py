"""Importing ``render`` runs nothing; the libLLVM choice happens where Mitsuba is first imported.

``sdmnet`` reads datasets through ``render.formats``, so importing it must stay cheap and silent: no Mitsuba, no
Dr.Jit, no torch, no child process, no glob over system folders. Dr.Jit reads ``DRJIT_LIBLLVM_PATH`` once, when it
is imported, so every module of ``render`` sets the variant (which exports the chosen libLLVM) before it imports
Mitsuba or Dr.Jit. Each import check runs in a fresh interpreter, where nothing is imported yet.
"""

from __future__ import annotations

import ast
import json
import os
import subprocess
import sys
from pathlib import Path

from render.libllvm import choose_variant

ROOT = Path(__file__).resolve().parents[2]
# Audit events of a started process or a glob over folders (Python's audit table names them so).
WATCHED = ("subprocess.Popen", "os.posix_spawn", "os.fork", "os.forkpty", "os.system", "os.exec", "glob.glob")
HEAVY = ("mitsuba", "drjit", "torch")

_CHILD = """
import json, os, sys
watched, events = set(json.loads(sys.argv[1])), []
sys.addaudithook(lambda event, args: events.append([event, repr(args)[:200]]) if event in watched else None)
before = os.environ.get("DRJIT_LIBLLVM_PATH")
import importlib
for name in json.loads(sys.argv[2]):
    importlib.import_module(name)
result = {
    "events": list(events),
    "modules": sorted(m for m in sys.modules if m.split(".")[0] in json.loads(sys.argv[3])),
    "env_changed": os.environ.get("DRJIT_LIBLLVM_PATH") != before,
}
# The control: the libLLVM search itself globs, so the hook must see it.
from render.libllvm import candidate_libraries
candidate_libraries()
result["control"] = [e for e, _ in events[len(result["events"]):]]
print(json.dumps(result))
"""


def _fresh_import(modules: list[str]) -> dict:
    """Import ``modules`` in a fresh interpreter with an audit hook; what it saw (see ``_CHILD``). Without
    ``DRJIT_LIBLLVM_PATH``, so that a libLLVM search would have to glob."""
    env = {k: v for k, v in os.environ.items() if k != "DRJIT_LIBLLVM_PATH"}
    run = subprocess.run(
        [sys.executable, "-c", _CHILD, json.dumps(WATCHED), json.dumps(modules), json.dumps(HEAVY)],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert run.returncode == 0, run.stderr
    return json.loads(run.stdout)


def test_importing_render_formats_loads_no_renderer_and_touches_nothing():
    """``render``, ``render.formats`` and each of its modules: no heavy module, no process, no glob, no export."""
    names = ["render", "render.formats"] + [
        f"render.formats.{p.stem}" for p in sorted((ROOT / "render/formats").glob("*.py")) if p.stem != "__init__"
    ]
    assert "render.formats.sample" in names and "render.formats.kitti" in names
    seen = _fresh_import(names)
    assert seen["events"] == []
    assert seen["modules"] == []
    assert seen["env_changed"] is False
    assert "glob.glob" in seen["control"]  # the hook does see a glob when one happens


def test_set_variant_exports_the_chosen_libllvm_before_drjit_is_imported():
    """In a fresh process: importing ``render.variant`` exports nothing; ``set_variant`` exports the choice, and
    Dr.Jit, when it is imported, finds ``DRJIT_LIBLLVM_PATH`` at the chosen library already."""
    code = """
import json, os, sys
at_import = []


def hook(event, args):
    if event == "import" and args[0] == "drjit" and not at_import:
        at_import.append(os.environ.get("DRJIT_LIBLLVM_PATH"))


sys.addaudithook(hook)
import render.variant
exported_on_import = os.environ.get("DRJIT_LIBLLVM_PATH")
choice = render.variant.set_variant()
print(json.dumps([exported_on_import, at_import, choice.libllvm, "drjit" in sys.modules]))
"""
    env = {k: v for k, v in os.environ.items() if k != "DRJIT_LIBLLVM_PATH"}
    run = subprocess.run([sys.executable, "-c", code], cwd=ROOT, env=env, capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stderr
    exported_on_import, at_import, chosen, drjit_loaded = json.loads(run.stdout.splitlines()[-1])
    assert exported_on_import is None
    assert drjit_loaded is True and len(at_import) == 1
    assert chosen == choose_variant().libllvm
    assert at_import[0] == chosen  # None on the fallback, where nothing is exported


def _unguarded_imports(tree: ast.AST) -> list[int]:
    """Lines of ``import mitsuba`` / ``import drjit`` (or ``from`` them) not preceded by a ``set_variant()`` call in
    the same function; a module-level import of either is always unguarded."""
    bad = []

    def heavy(node: ast.AST) -> bool:
        if isinstance(node, ast.Import):
            return any(a.name.split(".")[0] in ("mitsuba", "drjit") for a in node.names)
        return isinstance(node, ast.ImportFrom) and (node.module or "").split(".")[0] in ("mitsuba", "drjit")

    def calls_set_variant(node: ast.AST) -> bool:
        return any(
            isinstance(n, ast.Call) and getattr(n.func, "id", getattr(n.func, "attr", None)) == "set_variant"
            for n in ast.walk(node)
        )

    functions = [n for n in ast.walk(tree) if isinstance(n, ast.FunctionDef | ast.AsyncFunctionDef)]
    inside = {id(n) for f in functions for n in ast.walk(f) if n is not f}
    bad += [n.lineno for n in ast.walk(tree) if heavy(n) and id(n) not in inside]
    for function in functions:
        guarded = [n.lineno for n in ast.walk(function) if isinstance(n, ast.Call) and calls_set_variant(n)]
        for node in ast.walk(function):
            if heavy(node) and not any(line <= node.lineno for line in guarded):
                bad.append(node.lineno)
    return sorted(set(bad))


def test_the_unguarded_import_finder_finds_one():
    source = "def f():\n    import mitsuba as mi\n\ndef g():\n    set_variant()\n    import drjit\nimport drjit\n"
    assert _unguarded_imports(ast.parse(source)) == [2, 7]


def test_every_mitsuba_import_of_render_sets_the_variant_first():
    """The libLLVM choice happens where Mitsuba is first imported: no module of ``render`` imports Mitsuba or
    Dr.Jit before it has called ``set_variant`` in the same function (``render.variant`` itself does the export)."""
    bad = []
    for path in sorted((ROOT / "render").rglob("*.py")):
        if path == ROOT / "render/variant.py":
            continue
        bad += [f"{path.relative_to(ROOT)}:{line}" for line in _unguarded_imports(ast.parse(path.read_text()))]
    assert bad == []
