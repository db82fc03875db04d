"""The command line under Ctrl-C: one line and exit 130 from the entry point's first
instruction, through the imports, the work and the shutdown (docs/bad-input.md).

Reference: the kernel's view of the child.  /proc/PID/status says, at the moment the
signal is sent, whether the interpreter has a SIGINT handler yet; before it has one the
default action (a silent death by SIGINT, which a shell reports as 130) is the only
possible outcome.  Between that and the entry point's first instruction Python's own
handler runs site's .pth files (100-200 ms on a loaded machine) and prints its traceback:
allowed in the first 0.3 s only, and recognized by having no frame of sasse beyond the
entry module's import.  From then on the one line and exit status 130 are required."""
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

GOLDEN = Path(__file__).parent / "data" / "golden_v1.sasse"
SCRIPT = Path(sys.executable).parent / "sasse"
LINE = re.compile(r"sasse( info)?: interrupted\n")

pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc/PID/status")


def _default_sigint():
    # A test run in the background of a non-interactive shell inherits SIGINT ignored;
    # the child must see Ctrl-C as a terminal user's process does.
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def _sigint_handled(pid) -> bool:
    """Whether the process catches or ignores SIGINT now (SigCgt / SigIgn bit 2)."""
    fields = dict(line.split(":", 1) for line in Path(f"/proc/{pid}/status").read_text().splitlines()
                  if ":" in line)
    bit = 1 << (signal.SIGINT - 1)
    return bool((int(fields["SigCgt"], 16) | int(fields["SigIgn"], 16)) & bit)


def _before_the_entry_point(err) -> bool:
    """A traceback of the interpreter's start: site and its .pth files, or the console
    script's own first lines, and no frame of sasse past ``sasse._entry``'s import."""
    return "Traceback" in err and re.search(r"[/\\]sasse[/\\](?!__init__\.py|_entry\.py)", err) is None


def interrupt_at(argv, t):
    """Spawn ``argv``, send SIGINT ``t`` seconds later; (handled, running, rc, out, err)."""
    p = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                         preexec_fn=_default_sigint)
    try:
        time.sleep(t)
        running = p.poll() is None
        handled = running and _sigint_handled(p.pid)
        if running:
            p.send_signal(signal.SIGINT)
        out, err = p.communicate(timeout=120)
    finally:
        if p.poll() is None:
            p.kill()
    return handled, running, p.returncode, out, err


def check_points(argv, times):
    seen = []
    for t in times:
        handled, running, rc, out, err = interrupt_at(argv, t)
        if not running:                  # finished before t: nothing left to interrupt
            assert rc == 0, (t, err)
            continue
        if out:                          # the result was printed: the signal came as the interpreter ended
            assert rc in (0, 130, -signal.SIGINT) and "Traceback" not in err, (t, rc, err)
            continue
        before_entry = handled and rc != 130 and _before_the_entry_point(err)
        if not handled:                  # the interpreter's own start: its default action
            assert rc == -signal.SIGINT and err == "", (t, rc, err)
        elif before_entry:               # Python's handler, but site (.pth files) still importing
            assert t < 0.3, (t, rc, err)
        else:
            assert rc == 130 and LINE.fullmatch(err), (t, rc, err)
        seen.append((t, handled and not before_entry))
    assert any(h for _, h in seen), seen     # the entry point's handling was reached
    return seen


def test_ctrl_c_from_spawn_through_the_imports_gives_one_line():
    """Three points: the interpreter's start, the heavy imports (OpenCV, scikit-learn),
    the work; the console script and ``python -m sasse``."""
    # 0.5 s falls in the imports, 1.5 s in the work (or after it, on a fast machine)
    check_points([str(SCRIPT), "info", str(GOLDEN)], [0.0, 0.5, 1.5])
    check_points([sys.executable, "-m", "sasse", "info", str(GOLDEN)], [0.5])


@pytest.mark.slow
def test_ctrl_c_every_tenth_of_a_second_for_the_first_2_5_s():
    seen = check_points([str(SCRIPT), "info", str(GOLDEN)], [i / 10 for i in range(26)])
    # only the very start may fall before the interpreter's handler (tens of milliseconds)
    assert all(h for t, h in seen if t >= 0.3), seen


# ------------------------------------------------------------------ worker processes
def _group(pgid):
    """PIDs still in the process group ``pgid`` (ps, the kernel's list)."""
    res = subprocess.run(["ps", "-o", "pid=", "-g", str(pgid)], capture_output=True, text=True)
    return [int(p) for p in res.stdout.split()]


def _spawned_workers(pgid):
    # -ww: a long venv path must not cut "spawn_main" off at 80 columns
    res = subprocess.run(["ps", "-ww", "-o", "args=", "-g", str(pgid)], capture_output=True, text=True)
    return sum("spawn_main" in line for line in res.stdout.splitlines())


def ctrl_c_of_a_terminal(argv, t, cwd, workers=0):
    """Run ``argv`` in its own session, send SIGINT to its whole process group (what a
    terminal's Ctrl-C does) ``t`` s after spawn, or with ``workers``, ``t`` s after that many
    worker processes appeared (their own start, when an unprotected worker prints a
    traceback); (rc, out, err, seconds until the group is empty or None)."""
    p = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=cwd,
                         start_new_session=True, preexec_fn=_default_sigint)
    try:
        deadline = time.monotonic() + 60
        while workers and _spawned_workers(p.pid) < workers and time.monotonic() < deadline and p.poll() is None:
            time.sleep(0.02)
        time.sleep(t)
        assert p.poll() is None, p.communicate()
        os.killpg(p.pid, signal.SIGINT)
        out, err = p.communicate(timeout=120)
        t0 = time.monotonic()
        while _group(p.pid) and time.monotonic() - t0 < 15:
            time.sleep(0.1)
        return p.returncode, out, err, (time.monotonic() - t0) if not _group(p.pid) else None
    finally:
        if _group(p.pid):
            os.killpg(p.pid, signal.SIGKILL)


@pytest.fixture(scope="module")
def small_scene(tmp_path_factory):
    from sasse.datasets.render import render_dataset

    out = tmp_path_factory.mktemp("sig") / "scene"
    render_dataset(out, n_sequences=2, frames_per_sequence=60, seed=2, depth=False)
    return out


@pytest.mark.slow
@pytest.mark.parametrize("t, workers", [(2.0, 0), (0.0, 1), (1.0, 2), (7.0, 0)])
def test_ctrl_c_while_a_local_dask_cluster_runs_prints_one_line(small_scene, tmp_path, t, workers):
    """`sasse train --scheduler local`: Ctrl-C while the cluster starts or extracts (was 36+
    lines with the workers' tracebacks): one line, 130, no process of the group left
    (the resource tracker exits within about a second of the parent)."""
    rc, out, err, gone = ctrl_c_of_a_terminal(
        [str(SCRIPT), "train", "--landmarks", "none", str(small_scene), "-o", str(tmp_path / "m.sasse"), "--scheduler", "local",
         "--descriptor", "vlad-orb", "--clusters", "1", "-q"], t, tmp_path, workers=workers)
    assert rc == 130 and out == "" and err == "sasse train: interrupted\n", err
    assert gone is not None and gone < 10, gone
    assert not (tmp_path / "m.sasse").exists()


@pytest.mark.slow
@pytest.mark.parametrize("t", [0.0, 0.3, 1.0])
def test_ctrl_c_while_a_process_pool_renders_prints_one_line(tmp_path, t):
    """`sasse render --jobs 2`, Ctrl-C t s after its two workers appeared (without
    sasse._pool's blocked SIGINT: 12-58 lines of the workers' tracebacks at such points):
    one line, 130, the partial scene removed, no worker left."""
    rc, out, err, gone = ctrl_c_of_a_terminal(
        [str(SCRIPT), "render", str(tmp_path / "scene"), "--frames", "400", "--jobs", "2", "-q"], t, tmp_path,
        workers=2)
    assert rc == 130 and out == "" and err == "sasse render: interrupted\n", err
    assert gone is not None and gone < 10, gone
    assert not (tmp_path / "scene").exists()


def test_an_error_raised_by_a_ctrl_c_is_the_interrupted_line(monkeypatch, capsys):
    """Python 3.11 wraps a KeyboardInterrupt inside __set_name__ (a class created while a
    module imports) in a RuntimeError; a cleanup failing during the unwinding chains to
    it: both are the interrupted line and 130, not an internal error."""
    from sasse import model_io
    from sasse.cli import main

    def wrapped(path):
        try:
            raise KeyboardInterrupt
        except KeyboardInterrupt as e:
            raise RuntimeError("Error calling __set_name__ on '_Implementation' instance") from e

    def cleanup_failed(path):
        try:
            raise KeyboardInterrupt
        except KeyboardInterrupt:
            raise OSError(5, "Input/output error", "x.tmp")

    for fn in (wrapped, cleanup_failed):
        monkeypatch.setattr(model_io, "describe", fn)
        assert main(["info", str(GOLDEN)]) == 130
        out, err = capsys.readouterr()
        assert out == "" and err == "sasse info: interrupted\n", err
    with pytest.raises(RuntimeError, match="__set_name__"):
        monkeypatch.setattr(model_io, "describe", wrapped)
        main(["--debug", "info", str(GOLDEN)])


_WEAKREF_CB = """
import sys, weakref
from sasse import _entry
if sys.argv[1] == "hook":
    sys.unraisablehook = _entry._unraisable
class A:
    pass
a = A()
def cb(ref):
    raise KeyboardInterrupt          # as the SIGINT handler does inside the import lock's callback
r = weakref.ref(a, cb)
del a
class B:
    def __del__(self):
        raise ValueError("other unraisable")
b = B()
del b
print("alive")
"""


@pytest.mark.parametrize("hook", ["hook", "default"])
def test_a_keyboard_interrupt_python_cannot_raise_is_recorded_not_printed(hook):
    """A KeyboardInterrupt raised in a weakref callback (the import machinery's module-lock
    callback, seen under load) is not printed as 'Exception ignored'; other unraisable
    errors still are, as with Python's own hook."""
    p = subprocess.run([sys.executable, "-c", _WEAKREF_CB, hook], capture_output=True, text=True, timeout=60)
    assert p.returncode == 0 and p.stdout == "alive\n", p
    assert "ValueError: other unraisable" in p.stderr
    assert ("KeyboardInterrupt" in p.stderr) == (hook == "default"), p.stderr


def test_any_error_after_a_sigint_reached_the_handler_counts_as_the_interrupt(monkeypatch):
    """numpy's C import turns a KeyboardInterrupt into an ImportError with no cause
    ('PyCapsule_Import could not import module "datetime"', seen at 0.1 s in CI): once the
    handler has seen a SIGINT, the error is the interrupt, not an internal error."""
    from sasse import _entry

    err = ImportError('PyCapsule_Import could not import module "datetime"')
    monkeypatch.setattr(_entry, "_pending", False)
    assert not _entry.caused_by_interrupt(err)
    monkeypatch.setattr(_entry, "_pending", True)
    assert _entry.caused_by_interrupt(err)
