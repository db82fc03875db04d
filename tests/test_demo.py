"""sasse demo, the first thing a new user runs: one tiny demo through the CLI, its
table, report and figures; the refined row, one model file holding SASSE and a landmark
map from the rendered depth, within the budget on disk, every test image localized
through the one query path (``sasse.load(file).localize(image)``); and the CLI's
folders and refusals.  The demo runs once, on one xdist worker (its group)."""
import contextlib
import csv
import io
from pathlib import Path

import numpy as np
import pytest

from sasse.cli import main

pytestmark = pytest.mark.xdist_group("demo")

PNG = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def demo_run(tmp_path_factory):
    """``(exit code, out folder, stdout, stderr, DemoResult, figure)`` of one tiny demo
    through the CLI (3 sequences of 40 frames, one process, the default features): the
    DemoResult that ``run_demo`` returned to the CLI and the map's top view as the figure
    object ``write_report`` drew, captured on their way."""
    from sasse import demo, plots

    out = tmp_path_factory.mktemp("demo") / "run"
    got = {}
    run_demo, topdown = demo.run_demo, plots.landmarks_topdown_figure

    def run(**kw):
        got["res"] = res = run_demo(**kw)
        return res

    def figure(*a, **kw):
        got["fig"] = fig = topdown(*a, **kw)
        return fig

    stdout, stderr = io.StringIO(), io.StringIO()
    with pytest.MonkeyPatch.context() as mp, contextlib.redirect_stdout(stdout), contextlib.redirect_stderr(stderr):
        mp.setattr(demo, "run_demo", run)
        mp.setattr(plots, "landmarks_topdown_figure", figure)
        code = main(["demo", "--sequences", "3", "--frames", "40", "--jobs", "1", "--keep-scene", "--out", str(out)])
    return code, out, stdout.getvalue(), stderr.getvalue(), got.get("res"), got.get("fig")


FIGURES = ["cdf_translation.png", "cdf_rotation.png", "trajectory.png", "errors_along_sequence.png"]
#: Median angle of a uniformly random rotation: F(t) = (t - sin t) / pi = 1/2.
RANDOM_ROTATION_MEDIAN_DEG = 132.346


def _read_poses(seq_dir):
    """Camera-to-world 4x4 matrices of a rendered sequence, read with numpy only."""
    return np.stack([np.loadtxt(f) for f in sorted(Path(seq_dir).glob("frame-*.pose.txt"))])


def _csv_rows(path):
    with open(path, newline="") as f:
        return {r["method"]: r for r in csv.DictReader(f)}


@pytest.mark.slow
def test_demo_writes_report_csv_and_pngs(demo_run):
    code, out, stdout = demo_run[:3]
    assert code == 0
    for name in FIGURES:
        data = (out / name).read_bytes()
        assert data[:8] == PNG and len(data) > 5000, name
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
    out = demo_run[1]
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
    out = demo_run[1]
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
    out = demo_run[1]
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


def _errors(P, truth):
    t = np.linalg.norm(P[:, 4:] - truth[:, 4:], axis=1)
    r = np.degrees(2 * np.arccos(np.clip(np.abs(np.sum(P[:, :4] * truth[:, :4], axis=1)), 0, 1)))
    return t, r


@pytest.mark.slow
def test_the_refined_row_is_a_file_within_budget_that_refines_to_centimetres(demo_run):
    from sasse.demo import REFINED, REFINED_PRIOR

    res = demo_run[4]
    by = {r["method"]: r for r in res.rows}
    row, prior = by[REFINED], by[REFINED_PRIOR]
    assert 0 < row["file_bytes"] <= res.facts["budget_bytes"] == 256_000
    assert res.facts["map"]["landmarks"] == len(res.landmarks) == 2000
    assert res.refined.shape == (40,) and row["refined"] == pytest.approx(res.refined.mean())
    t, r = _errors(res.predictions[REFINED], res.truth)
    assert row["within_0.05m_5deg"] == pytest.approx(np.mean((t <= 0.05) & (r <= 5)))
    assert row["within_0.02m_2deg"] == pytest.approx(np.mean((t <= 0.02) & (r <= 2)))
    assert row["median_t_m"] == pytest.approx(np.median(t))
    # Measured (seed 0): 100 % refined, 6 mm median; the file's own prior 0.27 m.
    assert row["refined"] >= 0.8 and row["within_0.05m_5deg"] >= 0.8 and row["median_t_m"] < 0.02
    assert prior["median_t_m"] > 5 * row["median_t_m"]
    # a frame that fell back keeps its prior: the refined row's pose is the prior's there
    np.testing.assert_array_equal(res.predictions[REFINED][~res.refined], res.predictions[REFINED_PRIOR][~res.refined])
    stages = [row[f"median_ms_{st}"] for st in ("features", "descriptor", "prior", "matching", "ransac", "total")]
    assert all(np.isfinite(v) and v >= 0 for v in stages) and stages[-1] >= max(stages[:-1])


@pytest.mark.slow
def test_the_report_shows_the_refined_file_and_the_map_from_above(demo_run):
    from sasse.demo import REFINED

    _, out, _, _, res, fig = demo_run
    report = (out / "report.md").read_text(encoding="utf-8")
    assert "## Centimetres: SASSE + landmarks in one file" in report
    assert f"| {REFINED} |" in report and "](landmarks_topdown.png)" in report
    for key in ("cdf_translation", "cdf_rotation", "landmarks_topdown"):
        data = (out / f"{key}.png").read_bytes()
        assert data[:8] == PNG and len(data) > 5000, key
    with open(out / "results.csv", newline="") as f:
        rows = {r["method"]: r for r in csv.DictReader(f)}
    assert float(rows[REFINED]["within_0.02m_2deg"]) == pytest.approx(
        next(r for r in res.rows if r["method"] == REFINED)["within_0.02m_2deg"])
    # the top view's points are the map's positions, on the floor plan's two axes
    a, b = sorted(np.argsort(res.landmarks.std(0))[::-1][:2])
    coll = {c.get_gid(): c for c in fig.axes[0].collections}
    np.testing.assert_allclose(coll["landmarks"].get_offsets(), res.landmarks[:, [a, b]])
    assert len(coll["refined"].get_offsets()) == int(res.refined.sum())
