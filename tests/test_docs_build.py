"""The API reference (docs/, Sphinx autosummary + numpydoc) builds without a warning.

The build runs with ``-W --keep-going`` and ``nitpicky = True`` (docs/conf.py), so a
docstring that numpydoc cannot parse, a reference to a function that does not exist, a
module that no longer imports, or a cell of the executed tutorial (docs/tutorial) that fails
fails this test. Sphinx runs in a subprocess: its own
deprecation warnings must not meet pytest's ``filterwarnings = error``.
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent
DOCS = REPO / "docs"

# Public modules left out of the reference on purpose, with the reason. Every other public
# module of pileimg and sim (no "_" in its path, not the CLI) must be listed in docs/api/*.rst.
NOT_IN_REFERENCE: dict[str, str] = {}


def _sphinx_build(src: Path, out: Path) -> subprocess.CompletedProcess[str]:
    env = dict(os.environ, PYTHONPATH=str(REPO), PYTHONWARNINGS="ignore")
    cmd = [sys.executable, "-m", "sphinx", "-b", "dummy", "-W", "--keep-going", "-q", "-j", "1", str(src), str(out)]
    return subprocess.run(cmd, cwd=src, env=env, capture_output=True, text=True, timeout=300)


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_docs_build_without_warnings(tmp_path: Path) -> None:
    pytest.importorskip("sphinx")
    pytest.importorskip("numpydoc")
    src = tmp_path / "docs"
    # built from a copy: autosummary writes its stubs into the source tree
    shutil.copytree(DOCS, src, ignore=shutil.ignore_patterns("_build", "generated"))
    proc = _sphinx_build(src, tmp_path / "out")
    assert proc.returncode == 0, f"sphinx-build failed:\n{proc.stderr[-6000:]}"
    generated = {p.stem for p in (src / "api" / "generated").glob("*.rst")}
    assert {"pileimg.fit.api", "pileimg.io.frames", "sim.params"} <= generated
    # docs/tutorial ran (myst-nb, every cell; an error fails the build): its outputs are in the doctree
    import pickle

    with (tmp_path / "out" / ".doctrees" / "tutorial" / "index.doctree").open("rb") as fh:
        text = pickle.load(fh).astext()
    for seen in ("px/cm = 40.00", "max distortion", "frame(s) analysed", "Analysis(dry; gamma = ",
                 "gamma: 0.979", "against 0.98"):
        assert seen in text, seen


@pytest.mark.slow
@pytest.mark.timeout(120)
def test_docs_build_fails_on_a_broken_reference(tmp_path: Path) -> None:
    """The same configuration (docs/conf.py) on a one-page project: an object documented under
    its public name is found under its defining module's name and the other way round; a name
    that does not exist is an error."""
    pytest.importorskip("sphinx")
    pytest.importorskip("numpydoc")
    src = tmp_path / "src"
    src.mkdir()
    (src / "conf.py").write_text(f"import runpy\nglobals().update(runpy.run_path({str(DOCS / 'conf.py')!r}))\n")
    (src / "index.rst").write_text(
        "Check\n=====\n\n"
        ".. autoexception:: pileimg.fit.FitWarning\n\n"  # public name (re-exported by pileimg.fit)
        ".. autoexception:: pileimg.fit.result.UncertaintyWarning\n\n"  # defining module
        "Resolve: :class:`pileimg.fit.UncertaintyWarning`, :class:`pileimg.fit.result.FitWarning`.\n\n"
        "Missing: :func:`pileimg.fit.no_such_function`.\n"
    )
    proc = _sphinx_build(src, tmp_path / "out")
    warnings = [line for line in proc.stderr.splitlines() if "WARNING" in line or "ERROR" in line]
    assert proc.returncode != 0
    assert len(warnings) == 1 and "no_such_function" in warnings[0], proc.stderr[-3000:]


def _public_modules() -> set[str]:
    names = set()
    for pkg in ("pileimg", "sim"):
        for path in (REPO / pkg).rglob("*.py"):
            parts = path.relative_to(REPO).with_suffix("").parts
            if parts[-1] == "__init__":
                parts = parts[:-1]
            if any(p.startswith("_") for p in parts) or parts[:2] == ("pileimg", "cli"):
                continue
            names.add(".".join(parts))
    return names


def _listed_modules() -> set[str]:
    """Modules named in docs/api/*.rst: the page's package plus each autosummary entry."""
    listed = set()
    for page in (DOCS / "api").glob("*.rst"):
        pkg = page.stem
        listed.add(pkg)
        text = page.read_text(encoding="utf-8")
        for block in re.findall(r"\.\. autosummary::\n((?:   .*\n|\n)+)", text):
            for line in block.splitlines():
                entry = line.strip()
                if entry and not entry.startswith(":"):
                    listed.add(entry if entry.startswith(pkg + ".") else f"{pkg}.{entry}")
    return listed


def test_every_public_module_is_in_the_reference() -> None:
    public, listed = _public_modules(), _listed_modules()
    missing = sorted(public - listed - set(NOT_IN_REFERENCE))
    assert not missing, f"public modules missing from docs/api/*.rst: {missing} (or add them to NOT_IN_REFERENCE with a reason)"
    stale = sorted((listed | set(NOT_IN_REFERENCE)) - public)
    assert not stale, f"docs/api/*.rst or NOT_IN_REFERENCE name modules that do not exist: {stale}"
    assert not (listed & set(NOT_IN_REFERENCE)), "a module is both listed and excluded"
