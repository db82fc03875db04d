"""Figures (valid PNGs of the requested content) and markdown/CSV reports."""
import csv

import numpy as np
import pytest

from sasse import plots
from sasse.report import Report, markdown_table, write_csv

PNG = b"\x89PNG\r\n\x1a\n"


def _is_png(p):
    return p.is_file() and p.read_bytes()[:8] == PNG and p.stat().st_size > 2000


def test_every_figure_is_written(tmp_path):
    rng = np.random.default_rng(0)
    e = {"a": rng.random(50), "b": rng.random(50) * 2}
    T = np.c_[np.zeros((60, 4)), np.cumsum(rng.standard_normal((60, 3)), 0)]
    assert _is_png(plots.error_cdf(e, tmp_path / "cdf.png"))
    assert _is_png(plots.trajectory_topdown(T, {"m": T + 0.1}, tmp_path / "traj.png",
                                            sequences=np.repeat([0, 1], 30)))
    assert _is_png(plots.errors_along_sequence(e, e, tmp_path / "seq.png", boundaries=[25]))
    assert _is_png(plots.lines([1, 2, 3], {"t": [3, 2, 1]}, tmp_path / "l.png", "r", "m",
                               y2={"r": [1, 2, 3]}, top_axis=([1, 3], ["1 kB", "3 kB"], "bytes")))
    assert _is_png(plots.frontier({"x": ([1e3, 1e4], [0.5, 0.2]), "y": ([5e4], [0.1])}, tmp_path / "f.png"))
    assert _is_png(plots.boxes({"q": rng.random(30) + 1, "r": rng.random(30) + 2}, tmp_path / "b.png",
                               "µs"))


def test_topdown_axes_drop_the_axis_of_least_spread():
    rng = np.random.default_rng(0)
    c = np.c_[rng.normal(0, 2, 100), rng.normal(0, 0.1, 100), rng.normal(0, 3, 100)]
    assert plots.topdown_axes(c) == (0, 2)


def test_plot_errors_name_the_problem(tmp_path):
    with pytest.raises(ValueError, match="nothing to plot"):
        plots.error_cdf({}, tmp_path / "x.png")
    with pytest.raises(ValueError, match="series 'a' is empty"):
        plots.boxes({"a": []}, tmp_path / "x.png", "s")
    with pytest.raises(ValueError, match="has 2 points but x has 3"):
        plots.lines([1, 2, 3], {"t": [1, 2]}, tmp_path / "x.png", "r", "m")
    with pytest.raises(ValueError, match=r"predictions 'm' have shape \(5, 7\); expected \(6, 7\)"):
        plots.trajectory_topdown(np.zeros((6, 7)), {"m": np.zeros((5, 7))}, tmp_path / "x.png")
    assert not (tmp_path / "x.png").exists()


def test_markdown_table_and_csv(tmp_path):
    rows = [{"method": "a", "median_t_m": 0.12345, "storage_bytes": 123456},
            {"method": "b", "median_t_m": float("nan"), "storage_bytes": 1}]
    md = markdown_table(rows)
    assert md.splitlines() == ["| method | median t (m) | storage (B) |", "|---|---:|---:|",
                               "| a | 0.123 | 123,456 |", "| b | – | 1 |"]
    p = write_csv(rows, tmp_path / "t.csv")
    with open(p) as f:
        back = list(csv.DictReader(f))
    assert back[0] == {"method": "a", "median_t_m": "0.12345", "storage_bytes": "123456"}


def test_report_links_images_relative(tmp_path):
    r = Report("demo")
    r.heading("results")
    r.table([{"method": "a", "median_t_m": 1.0}])
    r.image(tmp_path / "fig" / "cdf.png", "cdf", tmp_path)
    p = r.write(tmp_path / "report.md")
    text = p.read_text()
    assert text.startswith("# demo\n") and "![cdf](fig/cdf.png)" in text and "| a | 1.000 |" in text
    assert not (tmp_path / "report.md.tmp").exists()


def test_merge_identical_groups_equal_series_in_order():
    from sasse.plots import merge_identical

    a, b = np.arange(5.0), np.arange(5.0) + 1
    got = merge_identical({"sasse": a, "ridge": b, "sasse + PGO": a.copy(), "other": b[:4]})
    assert [names for names, _ in got] == [["sasse", "sasse + PGO"], ["ridge"], ["other"]]


def test_frontier_and_cdf_draw_peers_apart_without_reusing_colours(tmp_path):
    from matplotlib import image

    from sasse.plots import distinct_colors, error_cdf, frontier

    cols = [distinct_colors(n) for n in (3, 15, 27)]
    for c in cols:
        assert len(set(map(tuple, c))) == len(c)
    pts = {f"sasse {i}": ([1e3 * (i + 1), 2e3 * (i + 1)], [0.5, 0.4]) for i in range(8)}
    pts.update({f"peer {i}": ([5e3 * (i + 1)], [0.3]) for i in range(6)})
    p = frontier(pts, tmp_path / "f.png", peers={f"peer {i}" for i in range(6)})
    assert image.imread(p).shape[1] > 900               # room for the legend outside the axes
    e = np.linspace(0, 1, 50)
    error_cdf({"a": e, "a + PGO": e.copy(), "b": e ** 2}, tmp_path / "c.png")


def test_failure_regions_against_a_brute_force_scan():
    from sasse.evaluation import failure_regions

    rng = np.random.default_rng(0)
    n = 120
    seqs = np.array(["s1"] * 60 + ["s2"] * 60)
    frames = np.r_[np.arange(60), np.arange(60)]
    t = {m: rng.uniform(0, 0.5, n) for m in ("a", "b")}
    r = {m: rng.uniform(0, 10, n) for m in ("a", "b")}
    for m in ("a", "b"):                                # every method fails on s1 frames 20..29
        t[m][20:30] = 2.0 + rng.uniform(0, 1, 10)
    t["a"][70:80] = 3.0                                 # only one method fails on s2: not a region
    r["a"][100:103] = 90.0                              # too short
    r["b"][100:103] = 90.0
    got = failure_regions({m: (t[m], r[m]) for m in ("a", "b")}, seqs, frames)
    assert len(got) == 1
    g = got[0]
    assert (g["sequence"], g["first_frame"], g["last_frame"], g["frames"]) == ("s1", 20, 29, 10)
    assert g["t_range"] == (min(t["a"][20:30].min(), t["b"][20:30].min()),
                            max(t["a"][20:30].max(), t["b"][20:30].max()))
    # shuffled rows give the same regions (frames are ordered within each sequence)
    perm = rng.permutation(n)
    again = failure_regions({m: (t[m][perm], r[m][perm]) for m in ("a", "b")}, seqs[perm], frames[perm])
    assert again == got


def _numpy_cdf(e, floor):
    """The empirical CDF as a step line: (floor, 0), then each sorted error at i / n."""
    s = np.sort(np.maximum(np.asarray(e, float), floor))
    return np.r_[floor, s], np.r_[0.0, np.arange(1, s.size + 1) / s.size]


def _lines_by_label(fig):
    return {ln.get_label(): ln for ln in fig.axes[0].get_lines()}


def test_log_cdf_lines_are_the_numpy_cdf_of_the_errors():
    rng = np.random.default_rng(1)
    errors = {"refined": 10 ** rng.uniform(-3.5, -1.5, 80), "prior": 10 ** rng.uniform(-1.5, 0.5, 80)}
    fig = plots.error_cdf_figure(errors, "translation error (m)", xmax=10.0, log=True, xmin=1e-3)
    ax = fig.axes[0]
    assert ax.get_xscale() == "log" and ax.get_xlim() == pytest.approx((1e-3, 10.0))
    lines = _lines_by_label(fig)
    assert set(lines) == set(errors)
    for name, e in errors.items():
        x, y = _numpy_cdf(e, 1e-3)
        np.testing.assert_array_equal(lines[name].get_xdata(), x)
        np.testing.assert_array_equal(lines[name].get_ydata(), y)
        # each step's height is the share of errors at or below it (searchsorted, no ties)
        inside = np.asarray(e) >= 1e-3
        xs = np.sort(np.asarray(e)[inside])
        share = np.searchsorted(np.sort(e), xs, side="right") / len(e)
        np.testing.assert_allclose(lines[name].get_ydata()[1:][-len(xs):], share)


def test_log_cdf_needs_a_positive_left_end(tmp_path):
    with pytest.raises(ValueError, match=r"a log axis needs xmin > 0, got 0.0"):
        plots.error_cdf({"a": [0.1, 0.2]}, tmp_path / "x.png", log=True, xmin=0.0)
    assert not (tmp_path / "x.png").exists()


def _demo_like(n=60, seed=0):
    """Test frames along two sequences, a refined method (millimetres), a prior
    (decimetres) and a map of landmarks spread over a 6 x 3 x 5 m room."""
    rng = np.random.default_rng(seed)
    q = rng.standard_normal((n, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    q[q[:, 0] < 0] *= -1
    truth = np.c_[q, np.linspace([1.0, 1.4, 1.0], [4.0, 1.6, 3.5], n)]
    refined, prior = truth.copy(), truth.copy()
    for P, t_sd, q_sd in ((refined, 0.004, 0.002), (prior, 0.3, 0.05)):
        P[:, 4:] += rng.normal(0, t_sd, (n, 3))
        P[:, :4] += rng.normal(0, q_sd, (n, 4))
        P[:, :4] /= np.linalg.norm(P[:, :4], axis=1, keepdims=True)
    ok = rng.random(n) > 0.15
    refined[~ok] = prior[~ok]                       # a fall-back keeps the prior
    positions = rng.uniform([0, 0, 0], [6, 3, 5], (500, 3))
    seqs = np.repeat(["seq-03", "seq-04"], n // 2)
    frames = np.tile(np.arange(n // 2), 2)
    return truth, {"sasse + landmarks": refined, "sasse": prior}, ok, positions, seqs, frames


def _numpy_errors(P, truth):
    """Translation (m) and rotation (deg) errors, computed here with numpy only."""
    t = np.linalg.norm(P[:, 4:] - truth[:, 4:], axis=1)
    dot = np.clip(np.abs(np.sum(P[:, :4] * truth[:, :4], axis=1)), 0, 1)
    return t, np.degrees(2 * np.arccos(dot))


def test_write_figures_draws_log_cdfs_and_the_map_from_above(tmp_path, monkeypatch):
    truth, preds, ok, positions, seqs, frames = _demo_like()
    made = {}
    real_cdf, real_top = plots.error_cdf_figure, plots.landmarks_topdown_figure

    def cdf(errors, xlabel, *a, **kw):
        made[xlabel] = fig = real_cdf(errors, xlabel, *a, **kw)
        return fig

    def top(*a, **kw):
        made["top"] = fig = real_top(*a, **kw)
        return fig

    monkeypatch.setattr(plots, "error_cdf_figure", cdf)
    monkeypatch.setattr(plots, "landmarks_topdown_figure", top)
    out = plots.write_figures(tmp_path, truth, preds, seqs, frames, landmarks=positions, refined=ok)
    assert set(out) == {"cdf_translation", "cdf_rotation", "trajectory", "errors_along_sequence",
                        "landmarks_topdown"}
    assert all(_is_png(p) for p in out.values())
    assert out["landmarks_topdown"] == tmp_path / "landmarks_topdown.png"
    t_fig, r_fig = made["translation error (m, log)"], made["rotation error (°, log)"]
    assert t_fig.axes[0].get_xscale() == "log" and t_fig.axes[0].get_xlim()[0] == pytest.approx(1e-3)
    assert t_fig.axes[0].get_xlim()[1] >= 1.0                      # millimetres to metres
    for fig, k, floor in ((t_fig, 0, plots.CDF_MIN_M), (r_fig, 1, plots.CDF_MIN_DEG)):
        lines = _lines_by_label(fig)
        for name, P in preds.items():
            x, y = _numpy_cdf(_numpy_errors(P, truth)[k], floor)
            np.testing.assert_allclose(lines[name].get_xdata(), x, rtol=1e-9, atol=1e-12)
            np.testing.assert_array_equal(lines[name].get_ydata(), y)
    # the map from above: the floor plan's axes (x, z: the room is 3 m high), every landmark
    ax = made["top"].axes[0]
    coll = {c.get_gid(): c for c in ax.collections}
    np.testing.assert_allclose(coll["landmarks"].get_offsets(), positions[:, [0, 2]])
    order = np.lexsort((frames, seqs))
    T, R, good = truth[order], preds["sasse + landmarks"][order], ok[order]
    np.testing.assert_allclose(coll["refined"].get_offsets(), R[good][:, [4, 6]])
    np.testing.assert_allclose(coll["fell back"].get_offsets(), T[~good][:, [4, 6]])
    assert f"fell back to SASSE ({int((~ok).sum())})" in coll["fell back"].get_label()


def test_landmark_view_names_bad_input(tmp_path):
    truth, preds, ok, positions, seqs, frames = _demo_like()
    P = preds["sasse + landmarks"]
    with pytest.raises(ValueError, match=r"landmark positions must have shape \(N, 3\) with N >= 1, got \(500, 2\)"):
        plots.landmarks_topdown(positions[:, :2], truth, P, ok, tmp_path / "x.png")
    with pytest.raises(ValueError, match=r"refined must be a boolean array of shape \(60,\), got bool \(59,\)"):
        plots.landmarks_topdown(positions, truth, P, ok[:-1], tmp_path / "x.png")
    with pytest.raises(ValueError, match=r"poses must have shape \(60, 7\), one per truth row, got \(59, 7\)"):
        plots.landmarks_topdown(positions, truth, P[:-1], ok, tmp_path / "x.png")
    with pytest.raises(ValueError, match=r"the landmark view needs refined= and the predictions 'sasse \+ landmarks'"):
        plots.write_figures(tmp_path, truth, preds, seqs, frames, landmarks=positions)
    assert not (tmp_path / "x.png").exists() and not list(tmp_path.glob("*.png"))


@pytest.mark.slow
def test_sasse_eval_plots_draws_the_models_map_from_above(tmp_path, monkeypatch, capsys):
    """``sasse eval --plots`` of a model with a landmark map: the map's view is written,
    its points are the file's landmark positions and its crosses the frames whose
    refinement fell back (the 'sasse + landmarks' row's refined share)."""
    import json

    import sasse
    from sasse.cli import main
    from sasse.datasets import render as rd

    scene = rd.render_dataset(tmp_path / "scene", n_sequences=2, frames_per_sequence=16, seed=2)   # with depth
    model = tmp_path / "m.sasse"
    assert main(["train", str(scene), "-o", str(model), "--landmarks", "depth", "--r", "8", "--clusters", "1",
                 "--jobs", "1", "--quiet"]) == 0
    drawn = {}
    real = plots.landmarks_topdown_figure

    def capture(*a, **kw):
        drawn["fig"] = fig = real(*a, **kw)
        return fig

    monkeypatch.setattr(plots, "landmarks_topdown_figure", capture)
    capsys.readouterr()
    out = tmp_path / "plots"
    assert main(["eval", str(model), str(scene), "--plots", str(out), "--json", "--jobs", "1"]) == 0
    rows = {r["method"]: r for r in json.loads(capsys.readouterr().out)}
    assert _is_png(out / "landmarks_topdown.png") and _is_png(out / "cdf_translation.png")
    P = sasse.load(model).landmarks.positions
    a, b = sorted(np.argsort(P.std(0))[::-1][:2])
    coll = {c.get_gid(): c for c in drawn["fig"].axes[0].collections}
    np.testing.assert_allclose(coll["landmarks"].get_offsets(), P[:, [a, b]])
    n = rows["sasse + landmarks"]["frames"]
    fell = len(coll["fell back"].get_offsets())
    assert fell + len(coll["refined"].get_offsets()) == n
    assert fell == round((1 - rows["sasse + landmarks"]["refined"]) * n)
