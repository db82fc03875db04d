"""Where the C++ package (headers, libsasse, sasseConfig.cmake) of this install lives.

    cmake -S app -B build -DCMAKE_PREFIX_PATH="$(python -m sasse --cmake-prefix-path)"

and in the app's CMakeLists.txt: ``find_package(sasse CONFIG REQUIRED)`` and
``target_link_libraries(app PRIVATE sasse::sasse)``.
"""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

__all__ = ["prefix", "cmake_dir", "cmake_prefix_path"]


def prefix() -> Path:
    """The install prefix of the C++ package inside the Python package."""
    return Path(__file__).resolve().parent


def cmake_dir() -> Path:
    """The folder holding ``sasseConfig.cmake`` (pass as ``-Dsasse_DIR=``)."""
    d = prefix() / "lib" / "cmake" / "sasse"
    if not (d / "sasseConfig.cmake").is_file():
        raise FileNotFoundError(f"{d / 'sasseConfig.cmake'} not found: this sasse install has no C++ package")
    return d


def cmake_prefix_path() -> str:
    """``;``-separated prefixes for CMAKE_PREFIX_PATH: sasse's, and cmeel-eigen's if installed.

    The installed config calls ``find_dependency(Eigen3)``; the PyPI package
    cmeel-eigen (``pip install cmeel-eigen``, in the ``cpp`` and ``test`` extras) or a
    system Eigen satisfies it.
    """
    paths = [str(prefix())]
    try:
        out = subprocess.run([sys.executable, "-m", "cmeel", "cmake"], capture_output=True,
                             text=True, check=True, timeout=60)
        p = out.stdout.strip()
        if p and Path(p).is_dir():
            paths.append(p)
    except (subprocess.SubprocessError, OSError):
        pass
    return ";".join(paths)
