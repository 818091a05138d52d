"""Every public function, class and method has numpydoc Parameters / Returns sections.

Checked with :func:`numpydoc.validate.validate` on each callable named in a module's
``__all__`` (and the public methods of its classes): every argument documented with a type
and a description (PR01, PR02, PR04, PR07), a Returns section where the function returns
a value (RT01) and a Yields section for a generator (YD01). A class may document its
constructor arguments (dataclass fields) under Parameters or Attributes.
"""

from __future__ import annotations

import importlib
import inspect
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

numpydoc_validate = pytest.importorskip("numpydoc.validate")

REPO = Path(__file__).resolve().parent.parent

# Modules not yet held to the rule, with the reason. Every other module of pileimg and sim is checked
# (a new module is checked from the start).
NOT_YET_CHECKED: dict[str, str] = {}


def _modules(pkg: str) -> list[str]:
    """Every module of a package, by its files (``__init__`` as the package itself)."""
    names = []
    for path in sorted((REPO / pkg).rglob("*.py")):
        parts = path.relative_to(REPO).with_suffix("").parts
        names.append(".".join(parts[:-1] if parts[-1] == "__init__" else parts))
    return names


CHECKED_MODULES: tuple[str, ...] = tuple(
    m for pkg in ("pileimg", "sim") for m in _modules(pkg) if m not in NOT_YET_CHECKED
)

# GL08 no docstring; PR01 argument not documented; PR02 documented argument that does not
# exist; PR04 argument without a type; PR07 argument without a description; RT01 no Returns
# section although the function returns a value; YD01 no Yields section in a generator.
CODES = frozenset({"GL08", "PR01", "PR02", "PR04", "PR07", "RT01", "YD01"})


def _public_callables(modname: str) -> Iterator[tuple[str, Any]]:
    """``(qualified name, function)`` for each callable this module defines and exports."""
    mod = importlib.import_module(modname)
    names = getattr(mod, "__all__", None)
    assert names is not None, f"{modname} has no __all__"
    for name in names:
        # a package's __all__ may name submodules it does not import (pileimg.runs): modules are skipped
        obj = getattr(mod, name) if hasattr(mod, name) else importlib.import_module(f"{modname}.{name}")
        if not (inspect.isfunction(obj) or inspect.isclass(obj)) or obj.__module__ != modname:
            continue  # data, or a name re-exported from the module that documents it
        yield f"{modname}.{name}", obj
        if inspect.isclass(obj):
            for attr, member in vars(obj).items():
                if attr.startswith("_"):
                    continue
                if isinstance(member, (staticmethod, classmethod)):
                    member = member.__func__
                if inspect.isfunction(member) or isinstance(member, property):
                    yield f"{modname}.{name}.{attr}", member


def _first_arg_is_cls(obj: Any) -> bool:
    """A plain function whose first argument is named ``cls`` (numpydoc takes it for a classmethod's)."""
    if not inspect.isfunction(obj):
        return False
    params = list(inspect.signature(obj).parameters)
    return bool(params) and params[0] == "cls"


def _errors(obj: Any) -> list[str]:
    if isinstance(obj, property):
        return [] if (obj.__doc__ or "").strip() else ["GL08 The object does not have a docstring"]
    doc = numpydoc_validate.get_doc_object(obj)
    found = numpydoc_validate.validate(doc)["errors"]
    errs = [f"{code} {msg}" for code, msg in found if code in CODES and not (inspect.isclass(obj) and code == "PR01")
            and not (code == "PR02" and _first_arg_is_cls(obj) and "'cls'" in msg)]
    if inspect.isclass(obj):
        # constructor arguments: Parameters, Other Parameters or (dataclass fields) Attributes
        # parsed again without numpydoc's auto-filled member list (it counts every class attribute,
        # e.g. a dataclass field's default, as a documented attribute)
        own = numpydoc_validate.get_doc_object(obj, config={"show_class_members": False})
        sections = own["Parameters"] + own["Other Parameters"] + own["Attributes"]
        documented = {n.strip().lstrip("*") for p, _, _ in sections for n in p.split(":")[0].split(",")}
        try:
            sig = inspect.signature(obj)
        except (TypeError, ValueError):
            sig = None
        missing = [p for p in (sig.parameters if sig else ()) if p not in documented and p not in ("args", "kwargs")]
        if missing:
            errs.append(f"PR01 constructor arguments {missing} not documented")
    return errs


def _all_checked() -> list[tuple[str, Any]]:
    return [item for modname in CHECKED_MODULES for item in _public_callables(modname)]


@pytest.mark.parametrize("modname", CHECKED_MODULES)
def test_public_callables_have_numpydoc_sections(modname: str) -> None:
    problems = {name: errs for name, obj in _public_callables(modname) if (errs := _errors(obj))}
    assert not problems, "\n".join(f"{name}: {'; '.join(errs)}" for name, errs in problems.items())


def test_the_exemptions_name_modules_that_exist() -> None:
    assert set(NOT_YET_CHECKED) <= set(_modules("pileimg"))
    expected = {"pileimg", "pileimg.fit.api", "pileimg.io.atomic", "pileimg.runs.profiles", "sim.kernels"}
    assert expected <= set(CHECKED_MODULES)


def test_the_check_finds_a_missing_section() -> None:
    def undocumented(h, *, scale=1.0):  # noqa: ANN001, ANN202
        """Scale h."""
        return h * scale

    codes = {e.split()[0] for e in _errors(undocumented)}
    assert {"PR01", "RT01"} <= codes
