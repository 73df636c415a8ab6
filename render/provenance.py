"""What renders, as records to compare: the renderer of a sample, and the identity of a cached reference image.

A *renderer record* (:func:`renderer_record`) says what made a rendered image: the Mitsuba variant that ran
(``llvm_ad_mono``, or the ``scalar_rgb`` fallback of :mod:`render.libllvm`), the denoiser that ran (``oidn``, or
``nlmeans`` where :func:`render.scene.denoise.resolve_method` falls back, or what the preset asked where it asked
no OIDN) and the installed versions of :data:`RENDERER_PACKAGES`. Each sample's ``meta.json`` carries the record
of its own render; a dataset's ``manifest.json`` carries the one record all its samples share
(:mod:`render.dataset.renderer`). pyoidn's version counts only where OIDN ran (else :data:`UNUSED`): a package
that did not touch the images must not split a dataset.

A *reference identity* (:func:`reference_identity`) is what a converged reference cached on disk depends on
beyond its own settings: the variant, the versions of the packages that build and render the scene, and
:func:`code_digest` of the code that does it. The code is identified by a digest of its syntax trees rather
than by a version constant: a constant bumped by hand is forgotten (and then a changed renderer keeps serving
old references, the failure this guards against), while a digest of the source text would throw away hours of
references for a reworded comment. The syntax tree without docstrings changes exactly when the code does.

Nothing here imports Mitsuba or Dr.Jit: versions come from the installed metadata, the variant from
:func:`render.libllvm.choose_variant`, which :func:`render.variant.set_variant` also sets.
"""

from __future__ import annotations

import ast
import hashlib
import importlib.util
import inspect
import textwrap
from collections.abc import Callable, Mapping
from functools import cache
from importlib import metadata
from pathlib import Path
from typing import Any

RENDERER_PACKAGES = ("mitsuba", "drjit", "pyoidn", "numpy", "trimesh")
RENDERER_KEYS = ("variant", "denoiser", *RENDERER_PACKAGES)
# The packages a reference image depends on (no denoiser runs on a reference, so not pyoidn).
REFERENCE_PACKAGES = ("mitsuba", "drjit", "numpy", "trimesh")
# The code every cached reference depends on: the phantom's geometry, the rig, the Mitsuba scene built from them.
REFERENCE_CODE = ("phantom", "render.rig", "render.scene.build", "render.scene.materials")
UNUSED = "unused"


def installed_version(package: str) -> str:
    """The installed version of a distribution, ``"not installed"`` where it is not (read, never imported)."""
    try:
        return metadata.version(package)
    except metadata.PackageNotFoundError:
        return "not installed"


def renderer_record(variant: str, denoiser: str, versions: Mapping[str, str] | None = None) -> dict[str, str]:
    """The record of a render by ``variant`` and ``denoiser`` (keys :data:`RENDERER_KEYS`, in that order).

    Args:
        variant: the Mitsuba variant that ran.
        denoiser: the denoising method that ran (``oidn``, ``nlmeans`` or ``none``).
        versions: package versions (default: this process's installed ones); pyoidn's is :data:`UNUSED` unless
            ``denoiser`` is ``oidn``.
    """
    found = versions if versions is not None else {p: installed_version(p) for p in RENDERER_PACKAGES}
    record = {"variant": variant, "denoiser": denoiser}
    for package in RENDERER_PACKAGES:
        unused = package == "pyoidn" and denoiser != "oidn"
        record[package] = UNUSED if unused else str(found.get(package, "unknown"))
    return record


def current_renderer(denoise: str) -> dict[str, str]:
    """What this process renders with for a preset that asks ``denoise``: its variant, the denoiser that runs.

    Imports neither Mitsuba nor Dr.Jit, and logs nothing; for ``oidn`` it tries pyoidn once
    (:func:`render.scene.denoise.oidn_available`).
    """
    from render import libllvm
    from render.scene.denoise import running_method

    return renderer_record(libllvm.choose_variant().variant, running_method(denoise))


def sample_renderer(meta: Any) -> dict[str, str] | None:
    """The renderer record of a sample's ``meta.json`` (as read), or None where it holds no Mitsuba render.

    A sample written before the record existed has the same facts elsewhere in its ``meta.json``: the variant and
    the denoiser its worker ran (``render.variant``, ``render.denoise``, resolved in that process) and the versions
    its worker had (``software``); the record is rebuilt from them.
    """
    if not isinstance(meta, dict):
        return None
    record = meta.get("renderer")
    if isinstance(record, dict):
        return {str(k): str(v) for k, v in record.items()}
    render, software = meta.get("render"), meta.get("software")
    if not isinstance(render, dict) or not isinstance(software, dict):
        return None
    variant, denoiser = render.get("variant"), render.get("denoise")
    if not isinstance(variant, str) or not isinstance(denoiser, str):
        return None
    return renderer_record(variant, denoiser, {p: software.get(p, "unknown") for p in RENDERER_PACKAGES})


def _strip_docstrings(tree: ast.AST) -> ast.AST:
    for node in ast.walk(tree):
        if isinstance(node, ast.Module | ast.ClassDef | ast.FunctionDef | ast.AsyncFunctionDef):
            first = node.body[0] if node.body else None
            if (
                isinstance(first, ast.Expr)
                and isinstance(first.value, ast.Constant)
                and isinstance(first.value.value, str)
            ):
                node.body = node.body[1:] or [ast.Pass()]
    return tree


def source_digest(sources: Mapping[str, str]) -> str:
    """sha256 of Python sources as their syntax trees without docstrings (comments and layout do not count).

    Args:
        sources: name -> source text; the names count too (a module moved is other code).
    """
    digest = hashlib.sha256()
    for name in sorted(sources):
        tree = _strip_docstrings(ast.parse(textwrap.dedent(sources[name])))
        digest.update(f"{name}\0{ast.dump(tree)}\0".encode())
    return digest.hexdigest()


def _module_sources(name: str) -> dict[str, str]:
    """The source of a module, or of every module of a package, by file path relative to the package's parent."""
    spec = importlib.util.find_spec(name)
    if spec is None or spec.origin is None:
        raise ModuleNotFoundError(f"no module named {name!r}")
    origin = Path(spec.origin)
    if spec.submodule_search_locations:
        files = sorted(origin.parent.rglob("*.py"))
        base = origin.parent.parent
    else:
        files, base = [origin], origin.parent.parent if "." in name else origin.parent
    return {f.relative_to(base).as_posix(): f.read_text() for f in files}


@cache
def _digest_of(names: tuple[str, ...]) -> str:
    sources: dict[str, str] = {}
    for name in names:
        sources.update({f"{name}:{k}": v for k, v in _module_sources(name).items()})
    return source_digest(sources)


def code_digest(*parts: str | Callable[..., Any]) -> str:
    """Digest (:func:`source_digest`) of the code of modules or packages (dotted names) and functions (objects).

    The sources are read, not imported; a function's own source stands for it, so a module's other functions
    (the lines a benchmark prints, say) do not count.
    """
    names = tuple(p for p in parts if isinstance(p, str))
    functions = {f"{p.__module__}.{p.__qualname__}": inspect.getsource(p) for p in parts if not isinstance(p, str)}
    return hashlib.sha256(f"{_digest_of(names)}\0{source_digest(functions)}".encode()).hexdigest()


def reference_identity(variant: str, *code: str | Callable[..., Any]) -> dict[str, str]:
    """What a cached reference depends on beyond its settings: variant, package versions, render code digest.

    Args:
        variant: the Mitsuba variant that renders it.
        code: the reference's own code (its rendering function), besides :data:`REFERENCE_CODE`.
    """
    return {
        "variant": variant,
        **{p: installed_version(p) for p in REFERENCE_PACKAGES},
        "render_code": code_digest(*REFERENCE_CODE, *code),
    }


__all__ = [
    "REFERENCE_CODE",
    "REFERENCE_PACKAGES",
    "RENDERER_KEYS",
    "RENDERER_PACKAGES",
    "UNUSED",
    "code_digest",
    "current_renderer",
    "installed_version",
    "reference_identity",
    "renderer_record",
    "sample_renderer",
    "source_digest",
]
