"""sasse experiment: every experiment end to end (synthetic descriptors, and a tiny
rendered scene for the image descriptors and the CLI), the scaling fit, the crossover,
bad input."""
import csv

import numpy as np
import pytest

from sasse.cli import main
from sasse.experiments import Context, ExperimentError, fit_power_law, register, run_context
from sasse.experiments.registry import EXPERIMENTS
from sasse.experiments.standard import budget_winners, crossover, pareto_front
from sasse.synthetic import make_scene

#: One worker runs this module: its fixtures (every experiment on synthetic descriptors,
#: a rendered scene) are built once.
pytestmark = pytest.mark.xdist_group("experiments")

PNG = b"\x89PNG\r\n\x1a\n"
ROW_COLUMNS = {"experiment", "method", "family", "descriptor", "n_train", "r", "k", "b", "encoding", "seeds",
               "median_t_m", "median_r_deg", "median_t_min", "median_t_max", "storage_bytes", "status"}


def _png(p):
    return p.is_file() and p.read_bytes()[:8] == PNG and p.stat().st_size > 2000


def _csv(p):
    with open(p) as f:
        return list(csv.DictReader(f))


@pytest.fixture(scope="module")
def synthetic_all(tmp_path_factory):
    """`all` on synthetic descriptors (two descriptors, two seeds, quick grids)."""
    s = make_scene(240, 80, d=48, seed=3, noise=0.05)
    rng = np.random.default_rng(0)
    proj = rng.standard_normal((48, 32)) / 6
    ctx = Context.from_descriptors(s.X_train, s.poses_train, s.X_test, s.poses_test, seeds=2, quick=True,
                                   target=(1.5, 60.0), sizes=[60, 100, 140, 190, 240], log=lambda m: None,
                                   descriptors={"external": (s.X_train @ proj, s.X_test @ proj)})
    out = tmp_path_factory.mktemp("all")
    return run_context("all", ctx, out), out


@pytest.mark.slow
def test_all_writes_every_experiment(synthetic_all):
    res, out = synthetic_all
    assert list(res["sections"]) == list(EXPERIMENTS)
    for name in ("r", "k", "descriptors", "precision", "frontier"):
        rows = _csv(out / name / f"{name}.csv")
        assert ROW_COLUMNS <= set(rows[0]), name
        fams = {r["family"] for r in rows}
        assert {"sasse", "retrieval", "subsampled retrieval", "compressed retrieval", "direct ridge"} <= fams, name
        assert (out / name / f"{name}.md").read_text().startswith("## ")
        pngs = list((out / name).glob("*.png"))
        assert len(pngs) >= 2 and all(_png(p) for p in pngs), name
    r_rows = [r for r in _csv(out / "r" / "r.csv") if r["family"] == "sasse"]
    assert [int(r["r"]) for r in r_rows] == [5, 20, 50]
    assert all(r["seeds"] == "2" and float(r["median_t_min"]) <= float(r["median_t_m"]) <= float(r["median_t_max"])
               for r in r_rows)
    report = (out / "report.md").read_text()
    for e in EXPERIMENTS.values():
        assert f"## {e.title}" in report
    for link in [l.split("](")[1].rstrip(")") for l in report.splitlines() if l.startswith("![")]:
        assert (out / link).is_file(), link


@pytest.mark.slow
def test_scaling_outputs_and_fit(synthetic_all):
    res, out = synthetic_all
    rows = _csv(out / "scaling" / "scaling.csv")
    assert {"n_train", "method", "storage_bytes", "config", "median_t_m", "median_r_deg", "reached"} <= set(rows[0])
    assert sorted({int(r["n_train"]) for r in rows}) == [60, 100, 140, 190, 240]
    top1 = [r for r in rows if r["method"] == "top-1 retrieval fp16"]
    # Reached at every size with this loose target, and its storage is exactly affine in n:
    # n (fp16 descriptor + fp16 pose) plus one float32 centre.
    assert all(r["reached"] == "True" for r in top1)
    S = np.array([float(r["storage_bytes"]) for r in top1])
    assert np.allclose(np.diff(S) / np.diff([60, 100, 140, 190, 240]), (S[0] - 12) / 60)
    fit = res["sections"]["scaling"].data["fits"]["top-1 retrieval fp16"]
    assert fit.a == pytest.approx(1.0, abs=1e-3)
    assert _png(out / "scaling" / "scaling.png")
    assert "Crossover" in (out / "scaling" / "scaling.md").read_text()


@pytest.mark.slow
def test_scaling_says_when_nothing_reaches_the_target(tmp_path):
    s = make_scene(120, 40, d=24, seed=1)
    ctx = Context.from_descriptors(s.X_train, s.poses_train, s.X_test, s.poses_test, seeds=1, quick=True,
                                   target=(1e-4, 1e-3), sizes=[40, 60, 80, 100, 120], log=lambda m: None)
    sec = run_context("scaling", ctx, tmp_path)["sections"]["scaling"]
    md = (tmp_path / "scaling" / "scaling.md").read_text()
    assert md.count("not reached") >= 5 * 6
    assert "too few to fit" in md and "no crossover" in md
    assert sec.data["fits"] == {}
    assert _png(tmp_path / "scaling" / "scaling.png")


def test_power_law_fit_recovers_a_known_exponent():
    rng = np.random.default_rng(0)
    n = np.array([300, 400, 550, 700, 900, 1200, 1600, 2000], float)
    S = 4000 * n ** 0.3 + 1500
    f = fit_power_law(n, S * (1 + 0.005 * rng.standard_normal(n.size)))
    assert f.a == pytest.approx(0.3, abs=0.05)
    assert f.ci[0] < 0.3 < f.ci[1] and f.ci_bootstrap[0] < 0.3 < f.ci_bootstrap[1] and f.determined
    exact = fit_power_law(n, S, n_bootstrap=0)
    assert exact.a == pytest.approx(0.3, abs=1e-4) and exact.b == pytest.approx(1500, rel=1e-3)
    # The Wald interval covers the true exponent in most noisy replicates.
    cover = 0
    for k in range(40):
        noisy = S + 60 * np.random.default_rng(k).standard_normal(n.size)
        lo, hi = fit_power_law(n, noisy, n_bootstrap=0).ci
        cover += lo < 0.3 < hi
    assert cover >= 32


def test_power_law_fit_input_errors():
    with pytest.raises(ValueError, match="at least 3 points, got 2"):
        fit_power_law([1, 2], [1, 2])
    with pytest.raises(ValueError, match="same length, got 3 and 2"):
        fit_power_law([1, 2, 3], [1, 2])
    assert fit_power_law([1, 2, 3], [1, 2, 4]).ci is None        # 3 points, 3 parameters: no CI
    # Storage that does not grow is said to be so, never fitted as a power law.
    flat = fit_power_law([300, 400, 500, 600, 700], [5e5, 3e5, 5e5, 3e5, 2e5])
    assert flat.a0 == 0 and not flat.determined and "no growth" in flat.describe()


def test_crossover_cases():
    n = [100, 200, 300, 400, 500]
    nan = np.nan
    c = crossover(n, [5, 5, 5, 5, 5], [2, 4, 6, 8, 10])
    assert c["kind"] == "at" and c["n_star"] == 300 and c["n_interp"] == pytest.approx(250)
    assert crossover(n, [1, 1, 1, 1, 1], [2, 4, 6, 8, 10])["kind"] == "below range"
    assert crossover(n, [9, 9, 9, 9, 11], [2, 4, 6, 8, 10])["kind"] == "not in range"
    assert crossover(n, [nan] * 5, [2, 4, 6, 8, 10])["kind"] == "none"
    assert crossover(n, [nan, nan, 5, nan, 5], [2, 4, 6, 8, 10])["kind"] == "none"


def test_pareto_and_budget_winners():
    rows = [{"method": m, "family": f, "storage_bytes": s, "median_t_m": e, "status": "ok"}
            for m, f, s, e in (("a", "sasse", 100, 0.5), ("b", "retrieval", 1000, 0.3), ("c", "sasse", 2000, 0.4),
                               ("d", "direct ridge", 50, 0.9))]
    assert [r["method"] for r in pareto_front(rows)] == ["d", "a", "b"]
    w = {b["budget"]: b["winner"] for b in budget_winners(rows)}
    assert w[50] == "peer" and w[100] == "sasse" and w[1000] == "peer"


def test_budget_winners_count_ties_as_ties():
    """The same estimator on both sides (continuous SASSE k = 1, direct ridge) differs in
    the fourth digit: a tie, not a win; a peer inside SASSE's range over seeds too."""
    def rows(sasse, peer, lo=None, hi=None):
        s = {"method": "s", "family": "sasse", "storage_bytes": 100, "median_t_m": sasse, "status": "ok"}
        if lo is not None:
            s.update(median_t_min=lo, median_t_max=hi)
        return [s, {"method": "p", "family": "direct ridge", "storage_bytes": 90, "median_t_m": peer, "status": "ok"}]

    def winner(rs):
        return {b["budget"]: b["winner"] for b in budget_winners(rs)}[100]

    assert winner(rows(0.34020829, 0.34024843)) == "tie"
    assert winner(rows(0.30, 0.34)) == "sasse"                # 12 % apart
    assert winner(rows(0.38, 0.34)) == "peer"
    assert winner(rows(0.30, 0.34, lo=0.29, hi=0.35)) == "tie"  # the peer inside the seeds' range
    assert winner(rows(0.30, 0.34, lo=0.29, hi=0.33)) == "sasse"


def test_registry_extension_point(tmp_path):
    s = make_scene(120, 30, d=16, seed=2)
    ctx = Context.from_descriptors(s.X_train, s.poses_train, s.X_test, s.poses_test, seeds=1, quick=True,
                                   log=lambda m: None)

    @register("_probe", "Probe")
    def probe(ctx, out):
        from sasse.experiments import Section

        sec = Section("Probe")
        row = ctx.evaluate_sasse(r=8, encoding="gray", precision=6)
        sec.table([row])
        sec.data["row"] = row
        return sec

    try:
        res = run_context("_probe", ctx, tmp_path)
        assert res["sections"]["_probe"].data["row"]["status"] == "ok"
        assert (tmp_path / "_probe" / "_probe.md").read_text().startswith("## Probe")
        with pytest.raises(ValueError, match="already registered"):
            register("_probe", "again")(probe)
    finally:
        EXPERIMENTS.pop("_probe")
    with pytest.raises(ValueError, match="'all' is reserved"):
        register("all", "x")
    with pytest.raises(ExperimentError, match="unknown experiment 'nope'"):
        run_context("nope", ctx, tmp_path)
    with pytest.raises(ExperimentError, match="descriptor 'vlad-orb' was not given"):
        ctx.descriptors("vlad-orb")


@pytest.fixture(scope="module")
def tiny_scene(tmp_path_factory):
    from sasse.datasets.render import render_dataset

    return render_dataset(tmp_path_factory.mktemp("scene"), n_sequences=2, frames_per_sequence=24, size=(160, 120), depth=False)


@pytest.mark.slow
def test_cli_descriptors_on_a_rendered_scene(tiny_scene, tmp_path, capsys):
    out = tmp_path / "out"
    assert main(["experiment", "descriptors", str(tiny_scene), "--out", str(out), "--quick", "--seeds", "1",
                 "--jobs", "1"]) == 0
    assert "descriptors:" in capsys.readouterr().out
    rows = _csv(out / "descriptors" / "descriptors.csv")
    assert {r["descriptor"] for r in rows} == {"vlad-sift", "vlad-rootsift", "vlad-orb", "fisher-rootsift",
                                              "external"}
    assert ROW_COLUMNS <= set(rows[0])
    assert _png(out / "descriptors" / "descriptors_cdf_t.png") and _png(out / "descriptors" / "descriptors_cdf_r.png")
    md = (out / "descriptors" / "descriptors.md").read_text()
    assert "tiny image" in md and "fisher-rootsift" in md
    assert list((out / "cache" / "descriptors").glob("tinyimage-*.npy"))
    # A user's .npy with the wrong number of rows is a clear error and exit code 2.
    bad = tmp_path / "bad.npy"
    np.save(bad, np.zeros((5, 8), np.float32))
    assert main(["experiment", "descriptors", str(tiny_scene), "--out", str(out), "--external", str(bad),
                 "--quick", "--seeds", "1"]) == 2
    assert "must have one row per frame of the dataset, shape (48, d); got (5, 8)" in capsys.readouterr().err


def test_cli_bad_input(tmp_path, capsys):
    with pytest.raises(SystemExit) as e:
        main(["experiment"])
    assert e.value.code == 2
    capsys.readouterr()
    assert main(["experiment", "nope", "demo", "--out", str(tmp_path)]) == 2
    assert "unknown experiment 'nope'; choose one of ['r', 'k', 'scaling'" in capsys.readouterr().err
    assert main(["experiment", "r", str(tmp_path / "missing"), "--out", str(tmp_path / "o")]) == 2
    assert "missing: no such dataset folder or file" in capsys.readouterr().err
    assert main(["experiment", "r", str(tmp_path), "--out", str(tmp_path / "o"), "--sizes", "1,x"]) == 2
    assert "--sizes must be comma-separated integers" in capsys.readouterr().err


def test_encodings_and_confidence_sections(synthetic_all):
    res, out = synthetic_all
    rows = _csv(out / "encodings" / "encodings.csv")
    sasse_rows = [r for r in rows if r["family"] == "sasse"]
    assert {r["encoding"] for r in sasse_rows} == {"ieee", "gray", "thermometer", "continuous"}
    assert {r["decoder"] for r in sasse_rows if r["encoding"] == "ieee"} == {"sign", "range"}
    assert {r["cluster_on"] for r in sasse_rows} == {"descriptors", "positions"}
    assert {"retrieval", "direct ridge", "compressed retrieval"} <= {r["family"] for r in rows}
    md = (out / "encodings" / "encodings.md").read_text()
    assert "At matched storage" in md and "Partitions" in md
    conf = _csv(out / "confidence" / "confidence.csv")
    assert {"method", "auc_t", "auc_r", "median_t_all", "median_t_top50", "status"} <= set(conf[0])
    ok = [r for r in conf if r["status"] == "ok"]
    assert len(ok) >= 8 and all(0.0 <= float(r["auc_t"]) <= 1.0 for r in ok)
    assert all(_png(p) for p in (out / "confidence").glob("*.png"))


def test_matched_storage_and_score_by_hand():
    from sasse.experiments.beyond import matched_storage, score, sparsification

    assert score({"median_t_m": 0.5, "median_r_deg": 8.0}) == 2.0
    rows = [{"family_label": "a", "method": "a: r=1", "storage_bytes": 10, "median_t_m": 1.0, "median_r_deg": 1.0},
            {"family_label": "a", "method": "a: r=2", "storage_bytes": 30, "median_t_m": 0.1, "median_r_deg": 1.0},
            {"family_label": "b", "method": "b: r=1", "storage_bytes": 50, "median_t_m": 0.1, "median_r_deg": 0.1}]
    table, fams = matched_storage(rows, budgets=(20, 40, 60))
    assert fams == ["a", "b"]
    assert [t["a"].split(" (")[1] for t in table] == ["r=1, 10 B)", "r=2, 30 B)", "r=2, 30 B)"]
    assert [t["b"] for t in table][:2] == ["–", "–"] and "r=1" in table[2]["b"]
    # Sparsification: the most confident half of the frames has the small errors.
    np.testing.assert_allclose(sparsification([4, 3, 2, 1], [0.1, 0.2, 5, 6], [0.5, 1.0]), [0.15, 2.6])


@pytest.mark.slow
def test_demo_cache_is_keyed_by_the_renderer_version(tmp_path):
    from sasse.datasets.render import RENDER_VERSION
    from sasse.experiments import open_dataset

    # A complete-looking cache of an older renderer (the name without the version) is ignored.
    old = tmp_path / "demo-2x12-seed0"
    old.mkdir()
    (old / ".complete").write_text("old renderer\n")
    ds = open_dataset("demo", tmp_path, demo_sequences=2, demo_frames=12, log=lambda m: None)
    assert ds.root == tmp_path / f"demo-2x12-seed0-r{RENDER_VERSION}"
    assert len(ds) == 24 and (ds.root / ".complete").is_file()
    assert sorted(p.name for p in old.iterdir()) == [".complete"]       # left as it was


def test_demo_colon_name_renders_that_built_in_scene(tmp_path):
    from sasse.datasets.render import RENDER_VERSION
    from sasse.experiments import ExperimentError, open_dataset

    ds = open_dataset("demo:hall", tmp_path, demo_sequences=2, demo_frames=3, log=lambda m: None)
    assert ds.root == tmp_path / f"demo-hall-2x3-seed0-r{RENDER_VERSION}" and ds.name == "demo-hall"
    x, y = ds.poses[:, 4], ds.poses[:, 5]            # on the hall's loop (a superellipse 3 m inside)
    assert np.all((np.abs((x - 12) / 9) ** 4 + np.abs((y - 6) / 3) ** 4 > 0.6) & (x > 2.5) & (x < 21.5))
    with pytest.raises(ExperimentError, match=r"demo:cave: scene must be one of"):
        open_dataset("demo:cave", tmp_path, log=lambda m: None)


def test_select_section_compares_the_selected_model_with_every_peer(synthetic_all):
    res, out = synthetic_all
    sec = res["sections"]["select"]
    rows = _csv(out / "select" / "select.csv")
    chosen, peers = rows[0], rows[1:]
    assert chosen["method"].endswith("(selected)") and chosen["family"] == "sasse"
    assert {"retrieval", "interpolated retrieval", "compressed retrieval", "direct ridge"} <= {p["family"] for p in peers}
    cands = _csv(out / "select" / "select_candidates.csv")
    assert cands[0]["configuration"] + " (selected)" == chosen["method"]
    assert all(int(c["storage_bytes"]) <= 256_000 for c in cands if c["within_budget"] == "True")
    # the verdicts, recomputed from the CSV
    by_name = {v["peer"]: v for v in sec.data["verdicts"]}
    for p in peers:
        v = by_name[p["method"]]
        both = float(chosen["median_t_m"]) < float(p["median_t_m"]) and \
            float(chosen["median_r_deg"]) < float(p["median_r_deg"])
        assert v["in both"] == ("yes" if both else "no"), p["method"]
        assert v["no larger"] == ("yes" if float(p["storage_bytes"]) <= float(chosen["storage_bytes"]) else "no")
    md = (out / "select" / "select.md").read_text()
    assert "| peer | family |" in md and md.count("| yes |") + md.count("| no |") >= len(peers)


def test_rotation_experiment_compares_every_representation_per_encoding(synthetic_all):
    res, out = synthetic_all
    rows = [r for r in _csv(out / "rotation" / "rotation.csv")]
    assert len(rows) == 4 * 2 * 3
    by = {(r["family_label"], r["k"], r["rotation"]): r for r in rows}
    assert {x[2] for x in by} == {"quaternion", "hemisphere", "matrix"}
    for (fam, k, rot), r in by.items():
        assert r["status"] == "ok", r
        if rot == "matrix" and fam != "continuous":
            q = by[fam, k, "quaternion"]
            assert float(r["storage_bytes"]) > float(q["storage_bytes"])    # L = 12 b against 7 b
    gains = res["sections"]["rotation"].data["gains"]
    for g in gains:
        base = by[g["encoding"], str(g["k"]), "quaternion"]
        if g["rotation"] != "quaternion":
            want = 100 * (g["median_r_deg"] / float(base["median_r_deg"]) - 1)
            assert g["gain_r"] == f"{want:+.1f}%"
    md = (out / "rotation" / "rotation.md").read_text()
    assert md.startswith("## Rotation representations") and "gain R" in md
