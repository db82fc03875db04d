"""README.md's Python snippets run as written, as scripts, on small synthetic data.

Each snippet is extracted from README.md, preceded by a few lines that define the
names it leaves to the reader (X, poses, train_images, ...), written to a file and run
with a fresh interpreter.  The Localizer snippet runs on a tiny rendered scene with its
n_jobs=2 process pool; with its ``if __name__ == "__main__":`` guard removed it must
stop with sasse's one clear error, not a page of BrokenProcessPool tracebacks.
"""
import re
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

README = Path(__file__).resolve().parents[1] / "README.md"
GUARD = 'if __name__ == "__main__":'


def _blocks():
    return re.findall(r"^```python\n(.*?)^```", README.read_text(), flags=re.S | re.M)


def _block(marker):
    found = [b for b in _blocks() if marker in b]
    assert len(found) == 1, f"README.md must have one python block with {marker!r}, found {len(found)}"
    return found[0]


def _run(script: str, cwd: Path, timeout=600):
    path = cwd / "snippet.py"
    path.write_text(script)
    return subprocess.run([sys.executable, str(path)], cwd=cwd, capture_output=True, text=True,
                          timeout=timeout)


USE_PRELUDE = """\
import numpy as np
import sasse
from sasse.synthetic import make_scene

_s = make_scene(400, 50, d=64, seed=0)
X, poses, X_query, poses_query = _s.X_train, _s.poses_train, _s.X_test, _s.poses_test
T = sasse.pose_to_matrix(poses)
"""

USE_CHECKS = """
assert isinstance(loaded, sasse.Localizer) and isinstance(loaded.model, sasse.Model)
_p = loaded.model.predict(X_query)
assert _p.shape == (len(X_query), 7) and np.isfinite(_p).all()
assert loaded.model.predict(X_query[0]).shape == (7,)
np.testing.assert_allclose(loaded.localize(X_query[0]).pose, _p[0], atol=1e-6)
print("README use: ok")
"""


def test_use_snippet_runs(tmp_path):
    block = _block("sasse.SASSE(**sasse.RECOMMENDED)")
    out = _run(USE_PRELUDE + block + USE_CHECKS, tmp_path)
    assert out.returncode == 0, out.stderr
    assert "README use: ok" in out.stdout
    assert (tmp_path / "scene.sasse").is_file()


@pytest.fixture(scope="module")
def tiny_scene(tmp_path_factory):
    from sasse.datasets.render import render_dataset

    root = tmp_path_factory.mktemp("scene")
    render_dataset(root / "room", n_sequences=2, frames_per_sequence=80, size=(320, 240), n_jobs=1, depth=False)
    return root / "room"


def _localizer_prelude(scene: Path) -> str:
    return textwrap.dedent(f"""\
        import sasse
        _ds = sasse.datasets.load_7scenes({str(scene)!r})
        train_images, train_poses = _ds.image_paths, _ds.poses
        """)


LOCALIZER_CHECKS = """
if __name__ == "__main__":
    import numpy as np
    _q = Localizer.load("scene.sasse").localize("query.png").pose
    assert _q.shape == (7,) and np.isfinite(_q).all()
    print("README localizer: ok")
"""


@pytest.mark.slow
def test_localizer_snippet_runs_with_two_processes(tiny_scene, tmp_path):
    block = _block("Localizer.fit")
    assert GUARD in block and "n_jobs=2" in block
    shutil.copy(sorted(tiny_scene.glob("seq-01/*.color.png"))[5], tmp_path / "query.png")
    out = _run(_localizer_prelude(tiny_scene) + block + LOCALIZER_CHECKS, tmp_path)
    assert out.returncode == 0, out.stderr
    assert "README localizer: ok" in out.stdout
    assert (tmp_path / "scene.sasse").is_file() and any((tmp_path / "features-cache").iterdir())


def _unguarded(block: str) -> str:
    """The snippet as a newcomer pastes it: the guarded body at module level."""
    head, body = block.split(GUARD)
    body = body.split("\n", 1)[1]
    return head + textwrap.dedent(body)


@pytest.mark.slow
def test_localizer_snippet_without_guard_fails_with_one_clear_error(tiny_scene, tmp_path):
    script = _localizer_prelude(tiny_scene) + _unguarded(_block("Localizer.fit"))
    assert GUARD not in script
    out = _run(script, tmp_path)
    assert out.returncode != 0
    assert "sasse._pool.ProcessPoolError: a worker process died" in out.stderr
    assert GUARD in out.stderr and "n_jobs=1" in out.stderr
    assert "BrokenProcessPool" not in out.stderr
    # the parent's traceback plus one line per worker: far from the 155 lines of Python's
    assert len(out.stderr.splitlines()) < 40, out.stderr
    assert not (tmp_path / "scene.sasse").exists()


def test_the_demo_paragraph_names_the_refined_row_and_the_first_block_is_unchanged():
    """CI runs the first code block's two commands as written; the demo paragraph names
    the row the demo prints for the model file with its landmark map."""
    from sasse.demo import REFINED

    text = README.read_text()
    first = re.search(r"^```bash\n(.*?)^```", text, flags=re.S | re.M).group(1)
    assert first == 'python -m pip install . && sasse demo\npython -m pip install ".[test]" && python -m pytest -n auto\n'
    demo = text[text.index("The first line builds the C++ core"):text.index("The second line runs the")]
    assert f"`{REFINED}`" in demo and "sasse.load(file).localize(image)" in demo
    assert "`--no-depth`" in text
