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


def test_demo_runs_end_to_end_and_beats_a_random_pose(capsys, tmp_path):
    # A tiny rendered scene: 4 sequences of 100 frames, ORB to keep it to seconds.
    assert main(["demo", "--sequences", "4", "--frames", "100", "--features", "orb", "--jobs", "2",
                 "--out", str(tmp_path / "scene")]) == 0
    out = capsys.readouterr().out
    rows = {line[:34].strip(): line[34:].split() for line in out.splitlines()
            if line.startswith(("mean", "random", "sasse", "top-1"))}
    paper = next(k for k in rows if k.endswith("(paper)"))
    assert {"mean training pose", "random pose", "top-1 retrieval (fp16 db)", paper} <= set(rows)
    assert any(k.endswith("+ PGO") for k in rows)
    rand_t, rand_r = float(rows["random pose"][0]), float(rows["random pose"][1])
    t, r = float(rows[paper][0]), float(rows[paper][1])
    # Measured on this scene (seed 0): 0.40 m / 10.2 deg against 0.73 m / 132.5 deg for
    # random poses drawn in the training volume (a small one: the walk circles the room).
    assert t < 0.75 * rand_t and r < 0.25 * rand_r, (t, r, rand_t, rand_r)
    assert (tmp_path / "scene" / "TrainSplit.txt").is_file()


def test_render_refuses_a_non_empty_folder_without_force(tmp_path, capsys):
    (tmp_path / "mine.txt").write_text("keep me")
    assert main(["render", str(tmp_path), "--frames", "2", "--sequences", "1"]) == 2
    assert "not empty; pass --force" in capsys.readouterr().err
    assert (tmp_path / "mine.txt").read_text() == "keep me"
    assert main(["render", str(tmp_path), "--frames", "2", "--sequences", "1", "--force"]) == 0
    assert (tmp_path / "seq-01" / "frame-000001.color.png").is_file()
    assert (tmp_path / "mine.txt").read_text() == "keep me"


def test_no_command_is_an_error():
    res = subprocess.run([sys.executable, "-m", "sasse"], capture_output=True, text=True)
    assert res.returncode == 2 and "a command is required" in res.stderr
