"""A C++ user's view: install the library, find_package(sasse) from a fresh project,
link sasse::sasse, run examples/cpp/sasse_localize, and compare with Python."""
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import sasse
from sasse import cmake as sasse_cmake
from sasse.synthetic import make_scene

# every test builds or runs a C++ program (CMake); one worker builds the install once
pytestmark = [pytest.mark.slow, pytest.mark.xdist_group("cpp_consumer")]

ROOT = Path(__file__).resolve().parents[1]
EXAMPLE = ROOT / "examples" / "cpp"


def _cmake() -> str:
    exe = shutil.which("cmake")
    assert exe, "cmake is needed (it is in the test extra: pip install '.[test]')"
    return exe


def _run(cmd, **kw):
    res = subprocess.run([str(c) for c in cmd], capture_output=True, text=True, timeout=900, **kw)
    assert res.returncode == 0, f"{' '.join(map(str, cmd))} failed:\n{res.stdout[-3000:]}\n{res.stderr[-3000:]}"
    return res


def _generator():
    return ["-G", "Ninja"] if shutil.which("ninja") else []


def _eigen_prefix() -> str:
    out = subprocess.run([sys.executable, "-m", "cmeel", "cmake"], capture_output=True, text=True, check=True)
    return out.stdout.strip()


def _build_consumer(build_dir: Path, prefix_path: str) -> Path:
    _run([_cmake(), "-S", EXAMPLE, "-B", build_dir, *_generator(), "-DCMAKE_BUILD_TYPE=Release",
          f"-DCMAKE_PREFIX_PATH={prefix_path}"])
    _run([_cmake(), "--build", build_dir])
    exe = build_dir / "sasse_localize"
    assert exe.is_file()
    return exe


@pytest.fixture(scope="module")
def installed_prefix(tmp_path_factory):
    """`cmake --install` of the C++ library alone (no Python) into a fresh prefix."""
    tmp = tmp_path_factory.mktemp("install")
    build, prefix = tmp / "build", tmp / "prefix"
    _run([_cmake(), "-S", ROOT, "-B", build, *_generator(), "-DCMAKE_BUILD_TYPE=Release",
          "-DSASSE_BUILD_PYTHON=OFF", f"-DCMAKE_INSTALL_PREFIX={prefix}",
          f"-DCMAKE_PREFIX_PATH={_eigen_prefix()}"])
    _run([_cmake(), "--build", build])
    _run([_cmake(), "--install", build])
    return prefix


@pytest.fixture(scope="module")
def model_and_queries(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("model")
    sc = make_scene(800, 50, d=48, seed=4)
    est = sasse.SASSE(r=20, n_clusters=3, random_state=0).fit(sc.X_train, sc.poses_train)
    path = est.save(tmp / "model.sasse")
    X = np.ascontiguousarray(sc.X_test, dtype="<f4")
    desc = tmp / "descriptors.bin"
    X.tofile(desc)
    model = sasse.Model.load(path)
    expected = np.array([model.predict(x) for x in X])
    return path, desc, expected


def _poses(stdout: str) -> np.ndarray:
    return np.array([[float(v) for v in line.split()] for line in stdout.strip().splitlines()])


def test_install_tree_has_headers_library_and_config(installed_prefix):
    assert (installed_prefix / "include" / "sasse" / "sasse.hpp").is_file()
    assert (installed_prefix / "include" / "sasse" / "version.hpp").is_file()
    assert not (installed_prefix / "include" / "sasse" / "kernels.hpp").exists()   # private
    cfg = next(installed_prefix.glob("lib*/cmake/sasse/sasseConfig.cmake"))
    assert "find_dependency(Eigen3" in cfg.read_text()
    assert (cfg.parent / "sasseConfigVersion.cmake").is_file()


def test_consumer_of_installed_prefix_matches_python(installed_prefix, model_and_queries, tmp_path):
    model, desc, expected = model_and_queries
    exe = _build_consumer(tmp_path / "consumer", f"{installed_prefix};{_eigen_prefix()}")
    out = _run([exe, model, desc]).stdout
    np.testing.assert_array_equal(_poses(out), expected)


def test_consumer_of_pip_installed_package_matches_python(model_and_queries, tmp_path):
    model, desc, expected = model_and_queries
    assert (sasse_cmake.cmake_dir() / "sasseConfig.cmake").is_file()
    exe = _build_consumer(tmp_path / "consumer_pip", sasse_cmake.cmake_prefix_path())
    out = _run([exe, model, desc, "--threads", "4"]).stdout   # also checks 4 concurrent threads
    np.testing.assert_array_equal(_poses(out), expected)


def test_consumer_with_only_sasse_dir_finds_eigen_by_itself(model_and_queries, tmp_path):
    """The route `--cmake-dir`'s help suggests: -Dsasse_DIR and no prefix path at all.

    The installed config finds Eigen next to the wheel (site-packages/cmeel.prefix) or
    through the `python` on PATH (`python -m cmeel cmake`), as in an activated venv."""
    model, desc, expected = model_and_queries
    sasse_dir = _run([sys.executable, "-m", "sasse", "--cmake-dir"]).stdout.strip()
    env = {k: v for k, v in os.environ.items() if k not in ("CMAKE_PREFIX_PATH", "Eigen3_DIR")}
    env["PATH"] = os.pathsep.join([str(Path(sys.executable).parent), env.get("PATH", "")])
    build = tmp_path / "consumer_dir"
    _run([_cmake(), "-S", EXAMPLE, "-B", build, *_generator(), "-DCMAKE_BUILD_TYPE=Release",
          f"-Dsasse_DIR={sasse_dir}"], env=env)
    _run([_cmake(), "--build", build], env=env)
    out = _run([build / "sasse_localize", model, desc]).stdout
    np.testing.assert_array_equal(_poses(out), expected)


def test_python_m_sasse_prints_cmake_locations():
    out = _run([sys.executable, "-m", "sasse", "--cmake-dir"]).stdout.strip()
    assert Path(out) == sasse_cmake.cmake_dir()
    out = _run([sys.executable, "-m", "sasse", "--cmake-prefix-path"]).stdout.strip()
    assert out.split(";")[0] == str(sasse_cmake.prefix())


def test_consumer_reports_a_corrupt_model(installed_prefix, model_and_queries, tmp_path):
    model, desc, _ = model_and_queries
    exe = _build_consumer(tmp_path / "consumer_bad", f"{installed_prefix};{_eigen_prefix()}")
    bad = tmp_path / "bad.sasse"
    data = bytearray(Path(model).read_bytes())
    data[200] ^= 0xFF
    bad.write_bytes(bytes(data))
    res = subprocess.run([str(exe), str(bad), str(desc)], capture_output=True, text=True, timeout=60)
    assert res.returncode == 1
    assert "model file error" in res.stderr and "payload checksum mismatch" in res.stderr


@pytest.fixture(scope="module")
def scene_model_and_features(tmp_path_factory):
    """A model with a landmark map trained on a small built-in scene (rendered with
    depth), and the local features of one test image written by Python."""
    from sasse.cli import main
    from sasse.datasets import load_7scenes
    from sasse.datasets import render as rd

    tmp = tmp_path_factory.mktemp("scene")
    rd.render_dataset(tmp / "room", n_sequences=2, frames_per_sequence=16, seed=2, depth=True)
    model = tmp / "room.sasse"
    assert main(["train", str(tmp / "room"), "-o", str(model), "--landmarks", "depth", "--r", "8",
                 "--clusters", "1", "--jobs", "1"]) == 0
    loc = sasse.load(model)
    assert loc.shared_extraction
    image = load_7scenes(tmp / "room").split("test").image_paths[3]
    kp, desc = loc.extractor.keypoints_and_descriptors(image)
    feats = tmp / "features.bin"
    with open(feats, "wb") as f:
        f.write(np.array([len(kp), desc.shape[1]], "<u4").tobytes())
        f.write(np.ascontiguousarray(kp, "<f8").tobytes())
        f.write(np.ascontiguousarray(desc, "<f4").tobytes())
    h, w = __import__("cv2").imread(str(image)).shape[:2]
    want = loc.localize(sasse.Features(kp, desc, (w, h)))
    return model, feats, want


def test_consumer_localizes_python_features_of_a_scene_image(scene_model_and_features, tmp_path):
    """sasse::Localizer in a C++ program (linked against the pip-installed package):
    keypoints and descriptors of a test image (written by Python) to the pose that
    Python's Localizer.localize(Features) gives."""
    model, feats, want = scene_model_and_features
    exe = _build_consumer(tmp_path / "consumer_features", sasse_cmake.cmake_prefix_path())
    lines = _run([exe, model, "--features", feats]).stdout.strip().splitlines()
    np.testing.assert_allclose([float(v) for v in lines[0].split()], want.pose, atol=1e-6)
    refined, inliers = map(int, lines[1].split())
    assert bool(refined) == want.refined and inliers == want.num_inliers
