import subprocess
import sys
from pathlib import Path

import pytest

from sasse.cli import main

GOLDEN = Path(__file__).parent / "data" / "golden_v1.sasse"


def test_info_on_golden_file(capsys):
    assert main(["info", str(GOLDEN)]) == 0
    out = capsys.readouterr().out
    assert "d = 16, k = 2, encoding = ieee, b = 16" in out
    # paper formula at float64 for k=2, r=6, d=16, b=16: 8 (2*6*(16+112) + 1*17) = 12,424
    assert "= 12,424 bytes at float64" in out
    assert f"file {GOLDEN.stat().st_size:,}" in out
    assert '"dataset": "synthetic-seed7"' in out


def test_info_on_missing_and_corrupt_files(tmp_path, capsys):
    assert main(["info", str(tmp_path / "nope.sasse")]) == 2
    assert "no such file" in capsys.readouterr().err
    bad = tmp_path / "bad.sasse"
    bad.write_bytes(b"not a model")
    assert main(["info", str(bad)]) == 2
    assert 'bad magic: expected "SASS"' in capsys.readouterr().err


def test_demo_runs_end_to_end_and_beats_the_mean_pose(capsys):
    assert main(["demo", "--n-train", "600", "--n-test", "100", "--dim", "64"]) == 0
    out = capsys.readouterr().out
    rows = {line[:30].strip(): line[30:].split() for line in out.splitlines() if line.startswith(("mean", "sasse", "top-1"))}
    assert set(rows) >= {"mean training pose", "top-1 retrieval (fp16 db)", "sasse continuous (7-D ridge)"}
    mean_t = float(rows["mean training pose"][0])
    assert float(rows["sasse continuous (7-D ridge)"][0]) < 0.6 * mean_t


def test_no_command_is_an_error():
    res = subprocess.run([sys.executable, "-m", "sasse"], capture_output=True, text=True)
    assert res.returncode == 2 and "a command is required" in res.stderr
