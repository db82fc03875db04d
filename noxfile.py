"""Developer sessions: ``pip install nox``, then ``nox -s <name>``.

- ``tests``: install ``.[test]`` (newest dependencies) and run the suite.
- ``minimum_versions``: install exactly the floors declared in pyproject.toml
  (``numpy>=1.23.5`` -> ``numpy==1.23.5``, ...) as binary wheels, then ``.[test]``
  under those constraints, and run the suite: the floors are what was tested.
- ``portable_kernel``: the suite with ``SASSE_KERNEL=portable`` (the Eigen kernel that
  ARM, Apple silicon and Windows run) on a machine that has AVX2.
- ``stubs``: regenerate ``python/sasse/_core/*.pyi`` from the built extension
  (tests/test_stubs.py fails when they drift).

Extra arguments go to pytest: ``nox -s minimum_versions -- -x -q tests/test_core.py``.
"""
from __future__ import annotations

import re
import shutil
import tomllib
from pathlib import Path

import nox

ROOT = Path(__file__).parent
PYTHON = "3.11"
nox.options.sessions = ["tests"]


def _floors() -> list[str]:
    """``name==version`` for every ``name>=version`` runtime dependency of pyproject.toml."""
    deps = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["dependencies"]
    pins = []
    for dep in deps:
        m = re.fullmatch(r"\s*([A-Za-z0-9_.\-]+)\s*>=\s*([0-9][0-9A-Za-z.]*)\s*", dep.split(";")[0])
        if not m:
            raise ValueError(f"dependency {dep!r} has no '>=' floor to test")
        pins.append(f"{m[1]}=={m[2]}")
    return pins


def _pytest(session, *extra_env):
    args = session.posargs or ["-q", "-x", "-p", "no:cacheprovider"]
    # Run from a temporary directory so that `import sasse` is the installed package.
    with session.chdir(session.create_tmp()):
        session.run("python", "-m", "pytest", str(ROOT / "tests"), *args, env=dict(extra_env))


@nox.session(python=PYTHON)
def tests(session):
    session.install(f"{ROOT}[test]")
    _pytest(session)


@nox.session(python=PYTHON)
def minimum_versions(session):
    pins = _floors()
    constraints = Path(session.create_tmp()) / "floors.txt"
    constraints.write_text("\n".join(pins) + "\n")
    session.log("floors: " + " ".join(pins))
    names = ",".join(p.split("==")[0] for p in pins)
    # Floors must be installable as wheels on this Python: no source builds of numpy & co.
    session.install("--only-binary", names, *pins)
    session.install("--only-binary", names, "-c", str(constraints), f"{ROOT}[test]")
    session.run("python", "-m", "pip", "list", "--format=freeze")
    _pytest(session)


@nox.session(python=PYTHON)
def portable_kernel(session):
    session.install(f"{ROOT}[test]")
    _pytest(session, ("SASSE_KERNEL", "portable"))


@nox.session(python=PYTHON)
def stubs(session):
    session.install(f"{ROOT}[test]")
    out = Path(session.create_tmp()) / "stubs"
    shutil.rmtree(out, ignore_errors=True)
    session.run("python", "-m", "pybind11_stubgen", "sasse._core", "--numpy-array-wrap-with-annotated",
                "--exit-code", "-o", str(out))
    dest = ROOT / "python" / "sasse" / "_core"
    for old in dest.glob("*.pyi"):
        old.unlink()
    for f in (out / "sasse" / "_core").glob("*.pyi"):
        shutil.copy(f, dest / f.name)
        session.log(f"wrote {dest / f.name}")
