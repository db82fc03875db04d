"""sasse demo's refined row: one model file holding SASSE and a landmark map from the
rendered depth, within the budget on disk, every test image localized through the one
query path (``sasse.load(file).localize(image)``)."""
import csv

import numpy as np
import pytest

PNG = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def demo(tmp_path_factory):
    """A tiny demo (3 sequences of 40 frames, one process) and its report; the map's
    top view is captured as the figure object write_report drew."""
    from sasse import plots
    from sasse.demo import run_demo, write_report

    res = run_demo(n_sequences=3, frames=40, seed=0, n_jobs=1, log=lambda *_: None)
    out = tmp_path_factory.mktemp("demo")
    drawn = {}
    real = plots.landmarks_topdown_figure

    def capture(*a, **kw):
        drawn["fig"] = fig = real(*a, **kw)
        return fig

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(plots, "landmarks_topdown_figure", capture)
        paths = write_report(res, out, command="sasse demo --sequences 3 --frames 40 --jobs 1")
    return res, paths, drawn["fig"]


def _errors(P, truth):
    t = np.linalg.norm(P[:, 4:] - truth[:, 4:], axis=1)
    r = np.degrees(2 * np.arccos(np.clip(np.abs(np.sum(P[:, :4] * truth[:, :4], axis=1)), 0, 1)))
    return t, r


@pytest.mark.slow
def test_the_refined_row_is_a_file_within_budget_that_refines_to_centimetres(demo):
    from sasse.demo import REFINED, REFINED_PRIOR

    res, _, _ = demo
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
def test_the_report_shows_the_refined_file_and_the_map_from_above(demo):
    from sasse.demo import REFINED

    res, paths, fig = demo
    report = paths["report"].read_text(encoding="utf-8")
    assert "## Centimetres: SASSE + landmarks in one file" in report
    assert f"| {REFINED} |" in report and "](landmarks_topdown.png)" in report
    for key in ("cdf_translation", "cdf_rotation", "landmarks_topdown"):
        data = paths[key].read_bytes()
        assert data[:8] == PNG and len(data) > 5000, key
    with open(paths["csv"], newline="") as f:
        rows = {r["method"]: r for r in csv.DictReader(f)}
    assert float(rows[REFINED]["within_0.02m_2deg"]) == pytest.approx(
        next(r for r in res.rows if r["method"] == REFINED)["within_0.02m_2deg"])
    # the top view's points are the map's positions, on the floor plan's two axes
    a, b = sorted(np.argsort(res.landmarks.std(0))[::-1][:2])
    coll = {c.get_gid(): c for c in fig.axes[0].collections}
    np.testing.assert_allclose(coll["landmarks"].get_offsets(), res.landmarks[:, [a, b]])
    assert len(coll["refined"].get_offsets()) == int(res.refined.sum())
