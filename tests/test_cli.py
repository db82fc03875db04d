import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from sasse.cli import main

GOLDEN = Path(__file__).parent / "data" / "golden_v1.sasse"


def test_info_on_golden_file(capsys):
    assert main(["info", str(GOLDEN)]) == 0
    out = capsys.readouterr().out
    assert "d = 16, k = 2, encoding = ieee, b = 16, decoder sign, rotation quaternion, L = 112" in out
    # paper formula at float64 for k=2, r=6, d=16, b=16: 8 (2*6*(16+112) + 1*17) = 12,424
    assert "= 12,424 bytes at float64" in out
    assert f"file {GOLDEN.stat().st_size:,}" in out
    assert '"dataset": "synthetic-seed7"' in out


def test_info_on_missing_and_corrupt_files(tmp_path, capsys):
    assert main(["info", str(tmp_path / "nope.sasse")]) == 2
    assert "nope.sasse: No such file or directory (ENOENT)" in capsys.readouterr().err
    bad = tmp_path / "bad.sasse"
    bad.write_bytes(b"not a model")
    assert main(["info", str(bad)]) == 2
    assert 'bad magic: expected "SASS"' in capsys.readouterr().err


def _run_with_stderr_tty(args, tmp_path):
    """Run the CLI in a subprocess whose stderr is a pseudo-terminal; returns what it drew."""
    import fcntl
    import os
    import pty
    import struct
    import termios

    master, slave = pty.openpty()
    fcntl.ioctl(slave, termios.TIOCSWINSZ, struct.pack("HHHH", 24, 100, 0, 0))   # a 100-column terminal
    proc = subprocess.Popen([sys.executable, "-m", "sasse", *args], stdout=subprocess.DEVNULL, stderr=slave,
                            cwd=tmp_path)
    os.close(slave)
    chunks = []
    while True:
        try:
            data = os.read(master, 4096)
        except OSError:                     # EIO: the child closed the terminal
            break
        if not data:
            break
        chunks.append(data)
    os.close(master)
    assert proc.wait(timeout=120) == 0
    return b"".join(chunks).decode(errors="replace")


@pytest.mark.slow
def test_progress_bar_on_a_terminal_only_and_not_with_quiet(tmp_path):
    args = ["render", "--frames", "3", "--sequences", "2", "--jobs", "1"]
    drawn = _run_with_stderr_tty([*args, str(tmp_path / "a")], tmp_path)
    assert "render" in drawn and "6/6" in drawn                  # tqdm's bar on a terminal
    assert _run_with_stderr_tty([*args, "--quiet", str(tmp_path / "b")], tmp_path) == ""
    res = subprocess.run([sys.executable, "-m", "sasse", *args, str(tmp_path / "c")], capture_output=True,
                         text=True)
    assert res.returncode == 0 and res.stderr == ""              # a pipe is not a terminal: no bar


def test_progress_bar_helper():
    import io

    from sasse.progress import ProgressBar

    class Terminal(io.StringIO):
        def isatty(self):
            return True

    tty, pipe = Terminal(), io.StringIO()
    for stream, enabled in ((tty, True), (pipe, True)):
        with ProgressBar(4, desc="extract", enabled=enabled, stream=stream) as bar:
            bar.update(3)
            bar.update()
        assert bar.n == 4
    assert "extract" in tty.getvalue() and "4/4" in tty.getvalue()
    assert pipe.getvalue() == ""
    off = Terminal()
    with ProgressBar(2, enabled=False, stream=off) as bar:
        bar.update(2)
    assert off.getvalue() == "" and bar.n == 2


def test_render_refuses_a_non_empty_folder_without_force(tmp_path, capsys):
    (tmp_path / "mine.txt").write_text("keep me")
    assert main(["render", str(tmp_path), "--frames", "2", "--sequences", "1"]) == 2
    assert "not empty; pass --force" in capsys.readouterr().err
    assert (tmp_path / "mine.txt").read_text() == "keep me"
    assert main(["render", str(tmp_path), "--frames", "2", "--sequences", "1", "--force"]) == 0
    assert (tmp_path / "seq-01" / "frame-000001.color.png").is_file()
    assert (tmp_path / "mine.txt").read_text() == "keep me"


def test_render_scene_option_writes_the_hall(tmp_path, capsys):
    from sasse.datasets import load_7scenes

    assert main(["render", str(tmp_path / "h"), "--scene", "hall", "--frames", "2", "--sequences", "2",
                 "--jobs", "1"]) == 0
    assert "hall, 2 sequences x 2 frames" in capsys.readouterr().out
    P = load_7scenes(tmp_path / "h").poses
    x, y = P[:, 4], P[:, 5]                           # on the hall's loop (a superellipse 3 m inside)
    assert np.all((np.abs((x - 12) / 9) ** 4 + np.abs((y - 6) / 3) ** 4 > 0.6) & (x > 2.5) & (x < 21.5))
    with pytest.raises(SystemExit):
        main(["render", str(tmp_path / "c"), "--scene", "cave"])
    assert "invalid choice: 'cave'" in capsys.readouterr().err


@pytest.mark.slow
def test_no_command_is_an_error():
    res = subprocess.run([sys.executable, "-m", "sasse"], capture_output=True, text=True)
    assert res.returncode == 2 and "a command is required" in res.stderr


def test_train_selects_by_default_and_fixes_with_paper_or_explicit_options():
    from argparse import Namespace

    from sasse.cli import train_config
    from sasse.estimator import PAPER, RECOMMENDED
    from sasse.selection import DEFAULT_BUDGET, SearchSpace

    none = dict(encoding=None, precision=None, r=None, clusters=None, decoder=None, budget=None, objective="both")
    mode, (budget, space, decoder) = train_config(Namespace(paper=False, **none))
    assert (mode, budget, space, decoder) == ("select", DEFAULT_BUDGET, SearchSpace(), "sign")
    assert RECOMMENDED["encoding"] == "thermometer" and PAPER["encoding"] == "ieee" and PAPER["precision"] == 16
    assert train_config(Namespace(paper=True, **none)) == ("fixed", PAPER)
    got = train_config(Namespace(paper=True, **{**none, "r": 7, "decoder": "range"}))
    assert got == ("fixed", {**PAPER, "r": 7, "decoder": "range"})
    # explicit options alone fix the configuration, the rest from RECOMMENDED
    assert train_config(Namespace(paper=False, **{**none, "r": 30})) == ("fixed", {**RECOMMENDED, "r": 30})
    # with --budget they narrow the search instead
    mode, (budget, space, _) = train_config(Namespace(paper=False, **{**none, "budget": "100KB",
                                                                       "encoding": "thermometer", "clusters": 2}))
    assert mode == "select" and budget == 100_000 and space.n_clusters == (2,)
    assert {e for e, _ in space.codes} == {"thermometer"} and space.r == SearchSpace().r
    with pytest.raises(ValueError, match="--paper fixes the configuration and --budget selects"):
        train_config(Namespace(paper=True, **{**none, "budget": "100KB"}))
    for bad in ("12 parsecs", "-5KB", "KB", "0"):
        with pytest.raises(ValueError, match="storage size"):
            train_config(Namespace(paper=False, **{**none, "budget": bad}))


def test_train_help_names_both_configurations(capsys):
    with pytest.raises(SystemExit) as e:
        main(["train", "--help"])
    assert e.value.code == 0
    out = capsys.readouterr().out
    assert "--paper" in out and "thermometer" in out and "ieee" in out


def test_format_table_aligns_long_method_names():
    from sasse.cli import format_table

    row = dict(median_t_m=0.3, median_r_deg=7.0, **{"within_0.5m_5deg": 0.2}, storage_bytes=10, query_us=1.0,
               train_s=0.5)
    lines = format_table([{**row, "method": "a" * 45}, {**row, "method": "b"}]).splitlines()
    assert len({len(l) for l in lines}) == 1                     # every line equally wide
    assert lines[2].startswith("b" + " " * 44 + "  ")


@pytest.mark.parametrize("argv,msg", [
    (["train", "x", "-o", "y", "--objective", "speed"], "argument --objective: invalid choice: 'speed'"),
    (["frobnicate"], "argument COMMAND: invalid choice: 'frobnicate'"),
    (["train", "x"], "the following arguments are required: -o/--output"),
    (["info", "a.sasse", "--bogus"], "unrecognized arguments: --bogus"),
    (["train", "x", "-o", "y", "--r", "ten"], "argument --r: invalid int value: 'ten'"),
])
@pytest.mark.slow
def test_usage_errors_are_one_line(argv, msg):
    res = subprocess.run([sys.executable, "-m", "sasse", *argv], capture_output=True, text=True)
    assert res.returncode == 2 and res.stdout == ""
    assert res.stderr.count("\n") == 1 and msg in res.stderr and "usage:" not in res.stderr, res.stderr
