"""Sphinx configuration: an API reference built from the numpydoc docstrings.

Built by ``tests/test_docs_build.py`` (``sphinx-build -W --keep-going``), so a broken
cross-reference, a malformed docstring or a tutorial cell that fails (``docs/tutorial``, executed
by myst-nb) fails the test suite.
"""

from __future__ import annotations

import functools
import importlib
import os
import sys
import types
from pathlib import Path

from sphinx.util.nodes import make_refnode

sys.path.insert(0, os.path.abspath(".."))  # import pileimg and sim from this checkout

import pileimg  # noqa: E402

project = "pileimg"
author = "pileimg developers"
release = version = pileimg.__version__

extensions = [
    "sphinx.ext.autodoc",
    "sphinx.ext.autosummary",
    "numpydoc",
    "myst_nb",  # MyST Markdown (it brings myst_parser) and executed notebooks: docs/tutorial
]
source_suffix = {".rst": "restructuredtext", ".md": "myst-nb"}
templates_path = ["_templates"]
exclude_patterns = ["_build"]
root_doc = "index"

# Every docstring reference must resolve: nitpicky turns an unresolved one into a warning
# (an error under -W). Only names of other packages are exempt (no intersphinx: the build is offline).
nitpicky = True
_external = (
    r"(numpy|np|numpy\.typing|pandas|pd|scipy|matplotlib|pathlib|collections|typing|typing_extensions"
    r"|types|os|io|json|logging|enum|dataclasses|contextlib|concurrent|multiprocessing|subprocess"
    r"|fcntl|numba|joblib|dask|distributed|cv2|av|pyarrow|skimage|lmfit|tqdm|tomllib|datetime)(\..+)?"
)
nitpick_ignore_regex = [
    (r"py:.*", _external),
    (r"py:.*", r"(int|float|str|bool|bytes|dict|list|tuple|set|frozenset|object|type|None|callable|iterable"
               r"|Exception|ValueError|TypeError|RuntimeError|OSError|UserWarning|RuntimeWarning|Warning"
               r"|ArrayLike|NDArray|Any|Path|DataFrame|Series|Axes|Figure|Generator|Iterator|Iterable"
               r"|Sequence|Mapping|Callable|Self|PathLike|TracebackType|ndarray)"),
]

autosummary_generate = True
# Every module of pileimg and sim: the module template leaves them out of a package's data
# (pileimg.runs names its submodules in __all__ without importing them; each has its own page).
_REPO = Path(pileimg.__file__).resolve().parent.parent  # the checkout imported (docs may be built from a copy)
autosummary_context = {
    "submodules": sorted(".".join(p.relative_to(_REPO).with_suffix("").parts)
                         for pkg in ("pileimg", "sim") for p in (_REPO / pkg).rglob("*.py")),
}
autosummary_ignore_module_all = False  # a module page documents exactly its __all__
autodoc_typehints = "none"  # the numpydoc sections carry types with shapes and units
autodoc_member_order = "bysource"
autodoc_default_options = {"show-inheritance": True}

numpydoc_show_class_members = False  # members are documented by the class template
numpydoc_class_members_toctree = False
numpydoc_xref_param_type = False

myst_heading_anchors = 3
# docs/tutorial runs on every build (the tests build the docs): an error in a cell fails the build
nb_execution_mode = "force"
nb_execution_timeout = 300
nb_execution_raise_on_error = True
nb_execution_show_tb = True
nb_merge_streams = True
# The narrative pages are Markdown written for GitHub: their links to source files outside docs/
# (scripts, tests) are not Sphinx documents.
suppress_warnings = ["myst.xref_missing"]

html_theme = "alabaster"
html_static_path: list[str] = []


_MISSING = object()
# Objects that can be told apart by identity (a function, class, module or property is one object
# wherever it is re-exported); constants are found by name instead (small ints and strings are shared).
_BY_IDENTITY = (types.FunctionType, type, types.ModuleType, property, functools.cached_property)


def _lookup(path: str) -> object:
    """The object a dotted ``path`` names, importing its module; ``_MISSING`` if there is none."""
    parts = path.split(".")
    for i in range(len(parts), 0, -1):
        try:
            obj: object = importlib.import_module(".".join(parts[:i]))
        except ImportError:
            continue
        break
    else:
        return _MISSING
    for part in parts[i:]:
        obj = getattr(obj, part, _MISSING)
        if obj is _MISSING:
            return _MISSING
    return obj.__func__ if isinstance(obj, types.MethodType) else obj  # a classmethod: one function


def _defined_name(path: str) -> str:
    """``path`` with its longest importable prefix replaced by the defining module and qualname."""
    parts = path.split(".")
    name = ""
    obj: object = None
    for k, part in enumerate(parts):
        obj = _lookup(".".join(parts[: k + 1]))
        mod, qual = getattr(obj, "__module__", None), getattr(obj, "__qualname__", None)
        if isinstance(obj, types.ModuleType):
            name = obj.__name__
        elif isinstance(mod, str) and isinstance(qual, str) and "<" not in qual and qual.endswith(part):
            name = f"{mod}.{qual}"
        else:
            name = f"{name}.{part}" if name else part
    return name


_documented: dict[tuple[int, int], dict[int, str]] = {}


def _documented_by_identity(env) -> dict[int, str]:
    """``id(object) -> documented name`` for every documented function, class, module and property."""
    objects = env.get_domain("py").objects
    key = (id(env), len(objects))
    if key not in _documented:
        by_id: dict[int, str] = {}
        for name in objects:
            obj = _lookup(name)
            if isinstance(obj, _BY_IDENTITY):
                by_id.setdefault(id(obj), name)
        _documented[key] = by_id
    return _documented[key]


def _resolve_reexport(app, env, node, contnode):
    """Resolve a reference to an object documented under another name.

    ``pileimg.fit.fit_tail`` (the public, re-exported name) finds ``pileimg.fit.api.fit_tail``
    (where it is documented), and the other way round; so does a name imported into the module
    that refers to it. A name that exists nowhere, or an object documented nowhere, stays
    unresolved (a warning).
    """
    if node.get("refdomain") != "py":
        return None
    target = node["reftarget"].lstrip(".~")
    mod, cls = node.get("py:module"), node.get("py:class")
    candidates = [target]
    if mod:
        candidates[:0] = [f"{mod}.{cls}.{target}"] * bool(cls) + [f"{mod}.{target}"]
    objects = env.get_domain("py").objects
    for cand in candidates:
        obj = _lookup(cand)
        if obj is _MISSING:
            continue
        name = _documented_by_identity(env).get(id(obj)) if isinstance(obj, _BY_IDENTITY) else None
        if name is None:
            name = _defined_name(cand)
        if name in objects:
            entry = objects[name]
            return make_refnode(app.builder, node["refdoc"], entry.docname, entry.node_id, contnode, name)
    return None


# Pages whose docstrings, owned by other branches of the current redesign (issue 11), still hold
# references that do not resolve. Their unresolved references are not reported until the merge;
# every other page is held to nitpicky. Empty this set after the merge.
WAIVED_REFERENCE_PAGES: set[str] = set()


def _waive(app, domain, node):
    return True if node.get("refdoc") in WAIVED_REFERENCE_PAGES else None


def _drop_type_docstring(app, what, name, obj, options, lines):
    """A constant without a ``#:`` comment would show its type's docstring ("int([x]) -> integer")."""
    doc = type(obj).__doc__
    if what in ("data", "attribute") and isinstance(doc, str):
        if [ln.strip() for ln in lines if ln.strip()] == [ln.strip() for ln in doc.splitlines() if ln.strip()]:
            lines.clear()


def setup(app):
    app.connect("autodoc-process-docstring", _drop_type_docstring, priority=100)  # before numpydoc
    app.connect("missing-reference", _resolve_reexport)
    app.connect("warn-missing-reference", _waive)
