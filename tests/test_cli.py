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


PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
FIGURES = ["cdf_translation.png", "cdf_rotation.png", "trajectory.png", "errors_along_sequence.png"]
#: Median angle of a uniformly random rotation: F(t) = (t - sin t) / pi = 1/2.
RANDOM_ROTATION_MEDIAN_DEG = 132.346


def _read_poses(seq_dir):
    """Camera-to-world 4x4 matrices of a rendered sequence, read with numpy only."""
    return np.stack([np.loadtxt(f) for f in sorted(Path(seq_dir).glob("frame-*.pose.txt"))])


@pytest.fixture(scope="module")
def demo_run(tmp_path_factory):
    """One tiny demo (3 sequences of 40 frames, RootSIFT): seconds on a quiet machine."""
    out = tmp_path_factory.mktemp("demo") / "run"
    import contextlib
    import io

    stdout, stderr = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(stdout), contextlib.redirect_stderr(stderr):
        code = main(["demo", "--sequences", "3", "--frames", "40", "--features", "rootsift", "--jobs", "1",
                     "--keep-scene", "--out", str(out)])
    return code, out, stdout.getvalue(), stderr.getvalue()


def _csv_rows(path):
    import csv

    with open(path, newline="") as f:
        return {r["method"]: r for r in csv.DictReader(f)}


@pytest.mark.slow
def test_demo_writes_report_csv_and_pngs(demo_run):
    code, out, stdout, _ = demo_run
    assert code == 0
    for name in FIGURES:
        data = (out / name).read_bytes()
        assert data[:8] == PNG_MAGIC and len(data) > 5000, name
    report = (out / "report.md").read_text(encoding="utf-8")
    for name in FIGURES:
        assert f"]({name})" in report, name                 # linked relative to report.md
    assert "](results.csv)" in report
    rows = _csv_rows(out / "results.csv")
    from sasse.report import RESULT_COLUMNS

    keys = [k for k, _, _ in RESULT_COLUMNS]
    assert list(next(iter(rows.values())).keys()) == keys
    paper = next(k for k in rows if k.endswith("(paper)"))
    default = next(k for k in rows if k.endswith("(default)"))
    assert default.startswith("sasse thermometer b=16 r=20") and "matrix (positions)" in default
    selected = [k for k in rows if k.endswith("(selected at 256 kB)")]     # what sasse train would pick
    assert len(selected) == 1 and selected[0].startswith("sasse ")
    assert {"mean training pose", "random pose", "top-1 retrieval (fp16 db)", "direct ridge (7-D pose)",
            paper, paper.replace(" (paper)", "") + " + PGO", default.replace(" (default)", "") + " + PGO"} <= set(rows)
    for r in rows.values():
        assert all(r[k] != "" for k in keys), r
        shares = [float(r[k]) for k in keys if k.startswith("within_")]
        assert all(0 <= v <= 1 for v in shares) and shares[0] <= shares[2] <= shares[3]
    # every row of the CSV is in the report's table and in the printed table
    for m in rows:
        assert f"| {m} |" in report and m in stdout
    assert f"report: {out / 'report.md'}" in stdout
    # the stage timings and the facts
    for stage in ("render", "features", "vlad", "baselines", "sasse", "total"):
        assert f"| {stage} |" in report
    assert "80 training frames" in report and "40 test frames" in report and "d = 1024" in report


@pytest.mark.slow
def test_demo_beats_random_poses_by_a_wide_margin(demo_run):
    _, out, _, _ = demo_run
    rows = _csv_rows(out / "results.csv")
    paper = rows[next(k for k in rows if k.endswith("(paper)"))]
    # Chance level computed independently from the rendered ground truth: centres uniform
    # in the training bounding box, rotations uniform on SO(3).
    scene = out / "scene"
    train = np.concatenate([_read_poses(scene / s) for s in ("seq-01", "seq-02")])[:, :3, 3]
    test = _read_poses(scene / "seq-03")[:, :3, 3]
    rng = np.random.default_rng(0)
    draws = rng.uniform(train.min(0), train.max(0), (200, len(test), 3))
    chance_t = float(np.median(np.linalg.norm(draws - test, axis=2)))
    # the random-pose row is the chance level it claims to be
    assert abs(float(rows["random pose"]["median_t_m"]) - chance_t) < 0.25 * chance_t
    assert abs(float(rows["random pose"]["median_r_deg"]) - RANDOM_ROTATION_MEDIAN_DEG) < 15
    # Measured (seed 0): 0.18 m / 11.4 deg against 0.59 m / 133.6 deg for random poses.
    t, r = float(paper["median_t_m"]), float(paper["median_r_deg"])
    assert t < 0.5 * chance_t and r < 0.25 * RANDOM_ROTATION_MEDIAN_DEG, (t, r, chance_t)


@pytest.mark.slow
def test_demo_report_says_where_sasse_loses(demo_run):
    _, out, _, _ = demo_run
    rows = _csv_rows(out / "results.csv")
    report = (out / "report.md").read_text(encoding="utf-8")
    paper = next(k for k in rows if k.endswith("(paper)"))
    peers = ["mean training pose", "random pose", "top-1 retrieval (fp16 db)",
             "top-3 interpolated retrieval (fp16 db)", "direct ridge (7-D pose)"]
    for key, what in (("median_t_m", "translation"), ("median_r_deg", "rotation")):
        better = [p for p in peers if float(rows[p][key]) < float(rows[paper][key])]
        # the paper configuration's paragraph (the default configuration has its own)
        para = next(ln for ln in report.splitlines() if f"`{paper}`" in ln and "the paper configuration" in ln)
        part = next((s for s in para.split(". ") if f"On median {what} error" in s), "")
        lost = [x.strip(" `.") for x in part.split("loses to:")[-1].split(",")] if part else []
        assert sorted(lost) == sorted(better), (what, para)


@pytest.mark.slow
def test_demo_refuses_to_overwrite_without_force(demo_run, capsys):
    _, out, _, _ = demo_run
    before = {p: (p.read_bytes(), p.stat().st_mtime_ns) for p in out.iterdir() if p.is_file()}
    assert main(["demo", "--sequences", "3", "--frames", "40", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert f"{out} is not empty; pass --force" in err
    after = {p: (p.read_bytes(), p.stat().st_mtime_ns) for p in out.iterdir() if p.is_file()}
    assert after == before


def _fake_result():
    """A DemoResult with the demo's row names, from noisy copies of random poses."""
    from sasse.demo import DemoResult
    from sasse.evaluation import summarize

    rng = np.random.default_rng(0)
    n = 30
    q = rng.standard_normal((n, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    truth = np.c_[q, rng.uniform(0, 3, (n, 3))]
    names = ["mean training pose", "random pose", "top-1 retrieval (fp16 db)", "direct ridge (7-D pose)",
             "sasse ieee b=16 r=50 k=1 (paper)", "sasse ieee b=16 r=50 k=1 + PGO"]
    preds, rows = {}, []
    for i, m in enumerate(names):
        P = truth.copy()
        P[:, 4:] += rng.normal(0, 0.1 * (i + 1), (n, 3))
        preds[m] = P
        rows.append({"method": m, "storage_bytes": 100 * (i + 1), "train_s": 0.1, "query_us": 1.0,
                     **summarize(P, truth)})
    facts = dict(room="6 x 5 x 3 m", seed=0, sequences=2, frames_per_sequence=n, train_sequences=["seq-01"],
                 test_sequences=["seq-02"], train_frames=n, test_frames=n, image_size="640 x 480",
                 local_features="orb", max_features=10, local_per_image_median=5.0, descriptor="VLAD",
                 dim=8, codebook_bytes=8, parts=1, jobs=1, pgo="none", machine="test")
    return DemoResult(rows, {"render": 1.0, "features": 1.0, "vlad": 1.0, "baselines": 0.1, "sasse": 0.1},
                      facts, truth, np.array(["seq-02"] * n), np.arange(n), preds, names[4], tuple(names[:4]))


@pytest.mark.slow
def test_demo_without_out_writes_a_fresh_numbered_folder(tmp_path, monkeypatch, capsys):
    import sasse.demo

    calls = []
    monkeypatch.setattr(sasse.demo, "run_demo", lambda **kw: calls.append(kw) or _fake_result())
    monkeypatch.chdir(tmp_path)
    (tmp_path / "sasse-demo" / "run-2").mkdir(parents=True)
    (tmp_path / "sasse-demo" / "run-2" / "mine.txt").write_text("keep me")
    assert main(["demo", "--quiet"]) == 0
    assert "report: sasse-demo/run-3/report.md" in capsys.readouterr().out
    assert main(["demo", "--quiet"]) == 0
    assert "report: sasse-demo/run-4/report.md" in capsys.readouterr().out
    assert (tmp_path / "sasse-demo" / "run-2" / "mine.txt").read_text() == "keep me"
    for run in ("run-3", "run-4"):
        assert sorted(p.name for p in (tmp_path / "sasse-demo" / run).iterdir()) == sorted(
            FIGURES + ["report.md", "results.csv"])
    assert calls[0]["scene_dir"] is None and calls[0]["progress"] is False     # temp scene; --quiet


def test_demo_failure_leaves_no_empty_run_folder(tmp_path, monkeypatch, capsys):
    import sasse.demo

    def boom(**kw):
        raise ValueError("no texture images")

    monkeypatch.setattr(sasse.demo, "run_demo", boom)
    monkeypatch.chdir(tmp_path)
    assert main(["demo", "--quiet"]) == 2
    assert "sasse demo: error: no texture images" in capsys.readouterr().err
    assert list((tmp_path / "sasse-demo").iterdir()) == []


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
