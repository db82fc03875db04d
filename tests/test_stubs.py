"""The shipped type stubs of sasse._core are what pybind11-stubgen makes of the built module.

A binding that changes without its stubs fails here.  Regenerate with ``nox -s stubs``
(or the command in STUBGEN below, then copy ``<out>/sasse/_core/*.pyi`` to
``python/sasse/_core/``).
"""
import subprocess
import sys
from pathlib import Path

import sasse

STUBGEN = [sys.executable, "-m", "pybind11_stubgen", "sasse._core", "--numpy-array-wrap-with-annotated",
           "--exit-code"]
PACKAGE = Path(sasse.__file__).parent


def test_package_is_typed():
    assert (PACKAGE / "py.typed").is_file()
    assert (PACKAGE / "_core" / "__init__.pyi").is_file()


def test_shipped_stubs_match_the_built_extension(tmp_path):
    out = subprocess.run([*STUBGEN, "-o", str(tmp_path)], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    generated = {p.relative_to(tmp_path / "sasse" / "_core"): p.read_text()
                 for p in (tmp_path / "sasse" / "_core").rglob("*.pyi")}
    shipped = {p.relative_to(PACKAGE / "_core"): p.read_text() for p in (PACKAGE / "_core").rglob("*.pyi")}
    assert generated, "pybind11-stubgen wrote no stubs"
    assert sorted(generated) == sorted(shipped), "stub files differ; regenerate with `nox -s stubs`"
    for name, text in generated.items():
        assert shipped[name] == text, f"_core/{name} is out of date; regenerate with `nox -s stubs`"
