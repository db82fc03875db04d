"""The command line and the dataset loaders: one top-level handler, every
check before extraction, strict JSON, metadata warnings, the PGO hint, eval --cache,
duplicate split entries and missing images, one storage figure (docs/bad-input.md)."""
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import time
import zlib

import numpy as np
import pytest

import sasse
from sasse import model_io
from sasse.cli import main, strict_json
from sasse.datasets import DatasetError, load_dataset
from sasse.datasets.base import DatasetWarning
from sasse.datasets.render import render_dataset


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    out = tmp_path_factory.mktemp("cli") / "sceneA"
    render_dataset(out, n_sequences=3, frames_per_sequence=30, seed=2, depth=False)
    return out


@pytest.fixture(scope="module")
def model(scene, tmp_path_factory):
    path = tmp_path_factory.mktemp("m") / "m.sasse"
    assert main(["train", "--landmarks", "none", str(scene), "-o", str(path), "--descriptor", "vlad-orb", "--clusters", "1",
                 "--jobs", "1", "-q"]) == 0
    return path


@pytest.fixture
def no_extraction(monkeypatch):
    """Any feature extraction fails the test: the checks must all come first."""
    def forbidden(*a, **k):
        raise AssertionError("extraction started before the checks")

    import importlib

    monkeypatch.setattr("sasse.localizer.Localizer.fit", forbidden)
    monkeypatch.setattr(importlib.import_module("sasse.features.extract"), "extract", forbidden)


def err_of(capsys):
    out = capsys.readouterr()
    return out.out, out.err


# ----------------------------------------------------- checks before extraction
@pytest.mark.parametrize("argv, pattern", [
    (["--r", "0"], r"r must be >= 1, got 0"),
    (["--clusters", "0"], r"n_clusters must be >= 1, got 0"),
    (["--encoding", "ieee", "--precision", "7"], r"precision"),
    (["--jobs", "0"], r"jobs must be an integer >= 1, got 0"),
    (["--r", "60", "--clusters", "9"], r"the training split has 60 images: r = 60 needs more than 60 training "
                                       r"images \(largest r allowed: 59\); k = 9 parts need at least 90 training "
                                       r"images, 10 per part \(largest k allowed: 6\)"),
])
@pytest.mark.slow
def test_train_checks_every_parameter_before_extraction(scene, tmp_path, capsys, no_extraction, argv, pattern):
    assert main(["train", str(scene), "-o", str(tmp_path / "m.sasse"), "--descriptor", "vlad-orb"] + argv) == 2
    out, err = err_of(capsys)
    assert out == "" and re.search(pattern, err) and err.count("\n") == 1, err
    assert not (tmp_path / "m.sasse").exists()


def test_train_checks_the_output_path_before_extraction(scene, tmp_path, capsys, no_extraction):
    assert main(["train", str(scene), "-o", str(tmp_path / "missing" / "x.sasse")]) == 2
    assert re.search(r"folder .*missing does not exist", err_of(capsys)[1])
    (tmp_path / "adir").mkdir()
    assert main(["train", str(scene), "-o", str(tmp_path / "adir"), "--force"]) == 2
    assert "is a directory, expected a model file path" in err_of(capsys)[1]
    os.mkfifo(tmp_path / "fifo")
    assert main(["train", str(scene), "-o", str(tmp_path / "fifo"), "--force"]) == 2
    assert "is a FIFO" in err_of(capsys)[1]


@pytest.mark.slow
def test_pgo_without_vo_names_relative_poses_before_extraction(model, scene, tmp_path, capsys, no_extraction):
    bare = tmp_path / "bare"
    shutil.copytree(scene, bare)
    for vo in bare.glob("seq-*/vo.txt"):
        vo.unlink()
    assert main(["eval", str(model), str(bare), "--pgo"]) == 2
    err = err_of(capsys)[1]
    assert "no visual-odometry file for --pgo" in err and "--relative-poses FILE" in err
    assert "'sequence frame qw qx qy qz tx ty tz'" in err


# ------------------------------------------------------------ the one handler
def test_an_unexpected_error_is_one_line_and_debug_shows_it(model, capsys, monkeypatch):
    def bug(path):
        raise TypeError("boom")

    monkeypatch.setattr(model_io, "describe", bug)
    assert main(["info", str(model)]) == 1
    out, err = err_of(capsys)
    assert out == "" and err.count("\n") == 1
    assert "sasse info: internal error (TypeError: boom). This is a bug" in err and "--debug" in err
    with pytest.raises(TypeError, match="boom"):
        main(["--debug", "info", str(model)])


def test_ctrl_c_prints_interrupted_and_exits_130(model, capsys, monkeypatch):
    def interrupted(path):
        raise KeyboardInterrupt

    monkeypatch.setattr(model_io, "describe", interrupted)
    assert main(["info", str(model)]) == 130
    out, err = err_of(capsys)
    assert out == "" and err.strip() == "sasse info: interrupted"


def _default_sigint():
    # A test run started in the background of a non-interactive shell inherits SIGINT
    # ignored; the child must see Ctrl-C as a terminal user's process would.
    signal.signal(signal.SIGINT, signal.SIG_DFL)


@pytest.mark.slow
def test_ctrl_c_during_parallel_extraction_prints_one_line(model, scene, tmp_path):
    imgs = sorted(str(p) for p in scene.glob("seq-*/frame-*.color.png"))
    many = imgs * 20
    child = subprocess.Popen([sys.executable, "-m", "sasse", "localize", str(model), *many, "--jobs", "2"],
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True,
                             preexec_fn=_default_sigint)
    time.sleep(6)                                        # workers started and extracting
    assert child.poll() is None, child.communicate()
    os.killpg(child.pid, signal.SIGINT)                  # as a terminal's Ctrl-C: the whole group
    out, err = child.communicate(timeout=120)
    assert child.returncode == 130, err
    assert out == "" and "Traceback" not in err and err.strip() == "sasse localize: interrupted", err


# ------------------------------------------------------- images and descriptors
def test_localize_refuses_a_fifo_and_a_huge_image(model, tmp_path, capsys, monkeypatch):
    os.mkfifo(tmp_path / "fifo.png")
    assert main(["localize", str(model), str(tmp_path / "fifo.png")]) == 2    # hung forever before
    assert "fifo.png: cannot read image: not a regular file (a FIFO)" in err_of(capsys)[1]
    ihdr = (20000).to_bytes(4, "big") * 2 + bytes([8, 0, 0, 0, 0])
    (tmp_path / "big.png").write_bytes(b"\x89PNG\r\n\x1a\n" + (13).to_bytes(4, "big") + b"IHDR" + ihdr
                                       + zlib.crc32(b"IHDR" + ihdr).to_bytes(4, "big"))
    monkeypatch.setenv("SASSE_MAX_IMAGE_PIXELS", str(10**8))  # restored after the test
    assert main(["localize", str(model), str(tmp_path / "big.png")]) == 2    # a cv2.error traceback before
    assert "exceeds the cap of 100,000,000 (raise it with --max-image-pixels" in err_of(capsys)[1]
    assert main(["localize", str(model), str(tmp_path / "big.png"), "--max-image-pixels", "500000000"]) == 2
    out, err = err_of(capsys)
    assert out == "" and "big.png: cannot read image:" in err and "exceeds" not in err and err.count("\n") == 1


def test_localize_descriptor_files(model, tmp_path, capsys):
    m = sasse.Model.load(model)
    X = np.random.default_rng(0).random((3, m.dim)).astype(np.float32)
    np.savez(tmp_path / "x.npz", X=X)
    assert main(["localize", str(model), "--descriptors", str(tmp_path / "x.npz")]) == 0   # AttributeError before
    lines = err_of(capsys)[0].splitlines()
    assert len(lines) == 4
    np.testing.assert_allclose([[float(v) for v in ln.split()[1:]] for ln in lines[1:]], m.predict_batch(X),
                               atol=1e-6)
    (tmp_path / "t.npy").write_text("0.1 0.2\n")
    assert main(["localize", str(model), "--descriptors", str(tmp_path / "t.npy")]) == 2
    assert "not a .npy or .npz file (starts with text" in err_of(capsys)[1]          # "pickled data" before
    (tmp_path / "e.npy").write_bytes(b"")
    assert main(["localize", str(model), "--descriptors", str(tmp_path / "e.npy")]) == 2
    assert "empty file" in err_of(capsys)[1]                                           # EOFError before


def _poses_of_text(text):
    """The 7 numbers of each data line of the 'text' results table (header skipped)."""
    return np.array([[float(v) for v in ln.split()[1:8]] for ln in text.splitlines()[1:]])


def _localize_argv(model, tmp_path):
    m = sasse.Model.load(model)
    X = np.random.default_rng(1).random((4, m.dim)).astype(np.float32)
    np.save(tmp_path / "x.npy", X)
    return m, X, ["localize", str(model), "--descriptors", str(tmp_path / "x.npy"), "--format", "text"]


@pytest.mark.slow
def test_output_to_dev_stdout_is_written_in_place(model, tmp_path):
    """`--output /dev/stdout` (was: an error naming a temp file under /proc/PID/fd), to a
    pipe and redirected to a regular file (no --force, no rename over the shell's file)."""
    m, X, argv = _localize_argv(model, tmp_path)
    res = subprocess.run([sys.executable, "-m", "sasse", *argv, "--output", "/dev/stdout"], capture_output=True,
                         text=True, timeout=120)
    assert res.returncode == 0 and res.stderr == "", res.stderr
    np.testing.assert_allclose(_poses_of_text(res.stdout), m.predict_batch(X), atol=1e-6)   # no summary line
    with open(tmp_path / "redirected.txt", "w") as f:                # `... --output /dev/stdout > file`
        res = subprocess.run([sys.executable, "-m", "sasse", *argv, "--output", "/dev/stdout"], stdout=f,
                             stderr=subprocess.PIPE, text=True, timeout=120)
    assert res.returncode == 0 and res.stderr == "", res.stderr
    np.testing.assert_allclose(_poses_of_text((tmp_path / "redirected.txt").read_text()), m.predict_batch(X),
                               atol=1e-6)


def test_output_to_a_fifo_or_a_device_names_the_users_path(model, tmp_path, capsys):
    """A FIFO and /dev/null are written in place without --force; /dev/full's error names
    /dev/full (never the temporary file of an atomic write)."""
    import threading

    m, X, argv = _localize_argv(model, tmp_path)
    fifo = tmp_path / "poses.fifo"
    os.mkfifo(fifo)
    got = []
    reader = threading.Thread(target=lambda: got.append(fifo.read_text()), daemon=True)
    reader.start()
    assert main([*argv, "--output", str(fifo)]) == 0
    reader.join(30)
    np.testing.assert_allclose(_poses_of_text(got[0]), m.predict_batch(X), atol=1e-6)
    assert fifo.exists() and not fifo.is_file()                        # still the FIFO, not replaced
    assert err_of(capsys)[0] == f"{fifo}: 4 poses (text, camera-to-world)\n"
    assert main([*argv, "--output", os.devnull]) == 0
    assert main([*argv, "--output", "/dev/full"]) == 2
    out, err = err_of(capsys)
    assert err == "sasse localize: error: /dev/full: No space left on device\n" and "sasse-tmp" not in err


# ----------------------------------------------------------- eval and storage
@pytest.mark.slow
def test_storage_json_cache_and_metadata(model, scene, tmp_path, capsys):
    loc = sasse.Localizer.load(model)
    total = loc.storage_bytes()["total"]
    assert main(["info", str(model)]) == 0
    assert f"storage {total:,} bytes of parameters at float16" in err_of(capsys)[0]
    cache = tmp_path / "cache"
    assert main(["eval", str(model), str(scene), "--json", "--jobs", "1", "--cache", str(cache), "-q"]) == 0
    out, err = err_of(capsys)
    rows = json.loads(out)
    assert rows[0]["storage_bytes"] == total and rows[0]["train_s"] is None          # 0.0 before
    assert err == ""                                                                   # same scene: no warning
    assert len(list(cache.glob("*.npz"))) == 30
    assert main(["eval", str(model), str(scene), "--json", "--jobs", "1", "--cache", str(cache), "-q"]) == 0
    assert json.loads(err_of(capsys)[0])[0]["median_t_m"] == rows[0]["median_t_m"]
    # another scene, shifted 50 m: two warnings, one line each
    other = tmp_path / "sceneB"
    shutil.copytree(scene, other)
    for pf in other.glob("seq-*/frame-*.pose.txt"):
        T = np.loadtxt(pf)
        T[:3, 3] += 50.0
        np.savetxt(pf, T)
    assert main(["eval", str(model), str(other), "--jobs", "1", "-q"]) == 0
    err = err_of(capsys)[1].splitlines()
    assert err[0] == "sasse eval: warning: the model was trained on 'sceneA', evaluated on 'sceneB'"
    assert re.fullmatch(r"sasse eval: warning: 100% of the test positions lie more than 50% of the training "
                        r"extent \(.* m\) outside the model's training range", err[1])


@pytest.mark.slow
def test_train_prints_the_same_storage(scene, tmp_path, capsys):
    p = tmp_path / "m.sasse"
    assert main(["train", "--landmarks", "none", str(scene), "-o", str(p), "--descriptor", "vlad-orb", "--clusters", "1", "--jobs", "1",
                 "-q", "--dtype", "float32"]) == 0
    out = err_of(capsys)[0]
    st = model_io.storage(sasse.Localizer.load(p))
    assert st["dtype"] == "float32"
    assert f"storage {st['total']:,} bytes of parameters at float32 (pose model {st['model']:,} + descriptor " \
           f"{st['descriptor']:,})" in out


def test_strict_json_replaces_non_finite_values():
    rows = [{"a": float("inf"), "b": np.float64("nan"), "c": [1.5, -np.inf], "d": None, "e": np.int64(3)}]
    assert json.loads(json.dumps(strict_json(rows), allow_nan=False)) == [
        {"a": None, "b": None, "c": [1.5, None], "d": None, "e": 3}]


# ----------------------------------------------------------------- datasets
def test_7scenes_duplicate_split_entries_and_missing_images(scene, tmp_path):
    s = tmp_path / "s"
    shutil.copytree(scene, s)
    test_split = (s / "TestSplit.txt").read_text()
    (s / "TestSplit.txt").write_text(test_split + test_split)
    with pytest.raises(DatasetError, match=r"TestSplit.txt:2: sequence3 listed twice \(first at line 1\)"):
        load_dataset(s)
    (s / "TestSplit.txt").write_text(test_split + "sequence1\n")
    with pytest.raises(DatasetError, match="TestSplit.txt: sequence1 is also in TrainSplit.txt"):
        load_dataset(s)
    (s / "TestSplit.txt").write_text(test_split)
    n = len(load_dataset(s))
    (s / "seq-01" / "frame-000004.color.png").unlink()
    with pytest.raises(DatasetError, match=r"frame-000004.pose.txt: pose file without its image "
                                           r"frame-000004.color.png; pass --skip-missing"):
        load_dataset(s)
    with pytest.warns(DatasetWarning, match="frame-000004.pose.txt: pose file without its image .*; frame skipped"):
        assert len(load_dataset(s, skip_missing=True)) == n - 1


def test_cambridge_and_generic_duplicates_and_skip_missing(tmp_path):
    head = "Cambridge\nImageFile X Y Z W P Q R\n\n"
    line = "seq1/frame00001.png 1 2 3 1 0 0 0\n"
    (tmp_path / "dataset_train.txt").write_text(head + line + line.replace("00001", "00002"))
    (tmp_path / "dataset_test.txt").write_text(head + line)
    with pytest.raises(DatasetError, match=r"dataset_test.txt:4: seq1/frame00001.png listed twice "
                                           r"\(first at dataset_train.txt:4\)"):
        load_dataset(tmp_path, "cambridge")
    (tmp_path / "dataset_test.txt").write_text(head + line.replace("00001", "00003"))
    (tmp_path / "seq1").mkdir()
    for i in (1, 3):
        (tmp_path / "seq1" / f"frame0000{i}.png").write_bytes(b"x")
    with pytest.warns(DatasetWarning, match=r"dataset_train.txt:5: image .*frame00002.png not found"):
        ds = load_dataset(tmp_path, "cambridge", skip_missing=True)
    assert len(ds) == 2
    csv = tmp_path / "list.csv"
    csv.write_text("image,split,qw,qx,qy,qz,tx,ty,tz\na.png,train,1,0,0,0,0,0,0\na.png,test,1,0,0,0,1,0,0\n")
    with pytest.raises(DatasetError, match=r"list.csv:3: a.png listed twice \(first at .*list.csv:2\)"):
        load_dataset(csv)



def test_review_findings_of_the_merged_cli(tmp_path, capsys):
    """Found by trying the merged CLI as a new user: a not-measured cell keeps the table's
    column, --seed is checked before any work, render names its options and warns on a
    lone sequence."""
    from sasse.cli import HEADERS, format_table

    row = {"method": "sasse", "median_t_m": 0.3, "median_r_deg": 7.0, "within_0.5m_5deg": 0.2,
           "storage_bytes": 1000, "query_us": 5.0, "train_s": None}
    lines = format_table([row, {**row, "train_s": 1.25}]).splitlines()
    assert len(HEADERS) == 7 and len(lines[1]) == len(lines[2]) == len(lines[0])
    assert lines[1].endswith("–") and lines[2].endswith("1.25")
    assert main(["train", str(tmp_path / "nowhere"), "-o", str(tmp_path / "m.sasse"), "--seed", "-1"]) == 2
    assert "--seed must be in [0, 4294967295], got -1" in capsys.readouterr().err
    assert main(["render", str(tmp_path / "r"), "--frames", "0"]) == 2
    assert "sasse render: error: --frames must be >= 1, got 0" in capsys.readouterr().err
    assert main(["demo", "--frames", "-1", "--out", str(tmp_path / "d")]) == 2
    assert "sasse demo: error: --frames must be >= 1, got -1" in capsys.readouterr().err
    assert not (tmp_path / "d").exists()
    assert main(["render", str(tmp_path / "r1"), "--frames", "2", "--sequences", "1", "--jobs", "1", "-q"]) == 0
    cap = capsys.readouterr()
    assert "the training split is empty" in cap.err and "1 sequence x 2 frames" in cap.out


@pytest.mark.slow
def test_a_closed_pipe_ends_quietly(tmp_path):
    """`sasse info m.sasse | head`: the reader has gone; no error line, exit 141 (SIGPIPE's)."""
    golden = os.path.join(os.path.dirname(__file__), "data", "golden_v1.sasse")
    r, w = os.pipe()
    os.close(r)                                   # every write to w fails with EPIPE
    try:
        res = subprocess.run([sys.executable, "-m", "sasse", "info", golden], stdout=w,
                             stderr=subprocess.PIPE, text=True, timeout=120)
    finally:
        os.close(w)
    assert res.returncode == 141 and res.stderr == ""



@pytest.mark.slow
def test_ctrl_c_during_render_leaves_no_partial_scene(tmp_path):
    """A render interrupted into a folder it created removes that folder; one line, 130."""
    out = tmp_path / "scene"
    code = ("import signal; signal.signal(signal.SIGINT, signal.default_int_handler); from sasse.cli import main; "
            f"raise SystemExit(main(['render', {str(out)!r}, '--frames', '400', '--jobs', '1']))")
    p = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.time() + 120
    while not (out / "seq-01").is_dir() and time.time() < deadline and p.poll() is None:
        time.sleep(0.1)
    time.sleep(1.0)                                     # some frames written
    p.send_signal(signal.SIGINT)
    _, err = p.communicate(timeout=120)
    assert p.returncode == 130 and err.strip() == "sasse render: interrupted"
    assert not out.exists()
