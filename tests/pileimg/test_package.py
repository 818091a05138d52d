"""The top-level package: its public names are imported lazily, on first use."""

from __future__ import annotations

import ast
import json
import subprocess
import sys
from pathlib import Path

import pileimg


def _stub_names() -> list[str]:
    tree = ast.parse((Path(pileimg.__file__).with_suffix(".pyi")).read_text())
    node = next(n for n in tree.body if isinstance(n, ast.Assign) and n.targets[0].id == "__all__")  # type: ignore[attr-defined]
    return list(ast.literal_eval(node.value))


def test_every_public_name_resolves_to_its_module_object() -> None:
    assert set(pileimg.__all__) == set(_stub_names()) and len(pileimg.__all__) == len(set(pileimg.__all__))
    from pileimg.fit import fit_tail
    from pileimg.profiles import ProfileTable

    assert pileimg.fit_tail is fit_tail and pileimg.ProfileTable is ProfileTable
    for name in pileimg.__all__:
        assert getattr(pileimg, name) is not None, name


def test_import_pileimg_is_light_until_a_name_is_used() -> None:
    code = ("import json, sys, pileimg; a = 'pandas' in sys.modules; pileimg.make_profile_table; "
            "print(json.dumps([a, 'pandas' in sys.modules]))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert json.loads(out.stdout) == [False, True]
