"""The command line under Ctrl-C: one line and exit 130 from the entry point's first
instruction, through the imports, the work and the shutdown (docs/bad-input.md).

Reference: the kernel's view of the child.  /proc/PID/status says, at the moment the
signal is sent, whether the interpreter has a SIGINT handler yet; before it has one the
default action (a silent death by SIGINT, which a shell reports as 130) is the only
possible outcome, and from then on the one line and exit status 130 are required."""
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
        assert "Traceback" not in err and out == "", (t, rc, err)
        if not handled:                  # the interpreter's own start: its default action
            assert rc == -signal.SIGINT and err == "", (t, rc, err)
        else:
            assert rc == 130 and LINE.fullmatch(err), (t, rc, err)
        seen.append((t, handled))
    assert any(h for _, h in seen), seen     # the entry point's handling was reached
    return seen


def test_ctrl_c_from_spawn_through_the_imports_gives_one_line():
    """Three points: the interpreter's start, the heavy imports (OpenCV, scikit-learn),
    the work; the console script and ``python -m sasse``."""
    check_points([str(SCRIPT), "info", str(GOLDEN)], [0.0, 1.5])
    check_points([sys.executable, "-m", "sasse", "info", str(GOLDEN)], [0.5])


@pytest.mark.slow
def test_ctrl_c_every_tenth_of_a_second_for_the_first_2_5_s():
    seen = check_points([str(SCRIPT), "info", str(GOLDEN)], [i / 10 for i in range(26)])
    # only the very start may fall before the interpreter's handler (tens of milliseconds)
    assert all(h for t, h in seen if t >= 0.3), seen
