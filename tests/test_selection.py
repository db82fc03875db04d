"""sasse.select and `sasse train --budget`: held-out validation, budget, shared fits."""
import csv
import json
import os
import shutil

import numpy as np
import pytest

import sasse
from sasse.baselines import MeanPose
from sasse.cli import main
from sasse import model_io
from sasse.model_io import storage
from sasse.pose import rotation_error_deg, translation_error
from sasse.selection import SELECTION_META_BYTES, SearchSpace, parse_bytes, select, validation_split
from sasse.stats import ridge_solver, ridge_solver_dual
from sasse.synthetic import make_scene


@pytest.fixture(scope="module")
def data():
    sc = make_scene(600, 10, d=96, seed=3)
    return sc.X_train, sc.poses_train


SMALL = SearchSpace(codes=(("thermometer", 16), ("gray", 8), ("continuous", 0)), r=(5, 20), n_clusters=(1, 2),
                    cluster_on=("descriptors", "positions"), position_clusters=(2,))


def test_validation_split_holds_out_whole_groups():
    groups = np.repeat(["a", "b", "c", "d", "e", "f", "g", "h", "i", "j"], 30)
    tr, va, text = validation_split(groups.size, groups)
    held = set(groups[va])
    assert len(held) == 2 and held.isdisjoint(groups[tr])          # whole sequences, 20 %
    assert np.array_equal(np.sort(np.r_[tr, va]), np.arange(groups.size))
    three = np.repeat(["x", "y", "z"], 20)                         # three: the middle one, whole
    tr, va, text = validation_split(60, three)
    assert np.array_equal(va, np.arange(20, 40)) and np.array_equal(tr, np.r_[0:20, 40:60])
    assert text == "held-out sequence(s) y (20 of 60 frames)"
    with pytest.raises(ValueError, match=r"groups must have one entry per row, shape \(60,\)"):
        validation_split(60, np.zeros(59))


def test_validation_split_blocks_are_contiguous_with_a_gap():
    n = 1000
    tr, va, text = validation_split(n)                               # one sequence: blocks 2 and 7
    assert np.array_equal(va, np.r_[200:300, 700:800]) and "200-299, 700-799" in text
    gap = n // 100
    dist = np.min(np.abs(tr[:, None] - va[None, :]), axis=1)
    assert dist.min() == gap + 1                                     # gap rows on each side left out
    assert tr.size == n - va.size - 4 * gap
    _, va1, _ = validation_split(n, np.zeros(n))                     # a single group: blocks too
    assert np.array_equal(va1, va)
    with pytest.raises(ValueError, match="at least 20 training frames"):
        validation_split(19)
    with pytest.raises(ValueError, match=r"gap must be an integer >= 0, got -1"):
        validation_split(n, gap=-1)


def test_validation_split_of_two_sequences_is_blocks_of_each_with_the_gap():
    # Hand-computed: sequences of 30 and 50 frames (rows 0-29, 30-79), gap 3.  Blocks of
    # tenths: 30 -> blocks 2 and 7 are frames 6-8 and 21-23; 50 -> frames 10-14, 35-39.
    seq = np.repeat(["b", "a"], [30, 50])                           # acquisition order, not sorted
    tr, va, text = validation_split(80, seq, gap=3)
    want_va = np.r_[6:9, 21:24, 30 + np.r_[10:15, 35:40]]
    want_drop = np.r_[3:12, 18:27, 30 + np.r_[7:18, 32:43]]
    assert np.array_equal(va, want_va)
    assert np.array_equal(tr, np.setdiff1d(np.arange(80), want_drop))
    assert "3 frames on each side left out" in text and "of each of 2 sequences" in text
    for s in ("a", "b"):                 # no training frame within 3 frames of a validation frame
        rows = np.flatnonzero(seq == s)
        pos = {r: i for i, r in enumerate(rows)}
        t = np.array([pos[r] for r in tr if r in pos])
        v = np.array([pos[r] for r in va if r in pos])
        assert np.min(np.abs(t[:, None] - v[None, :])) > 3
    # the default gap: max(2, frames of the sequence // 100)
    tr, va, _ = validation_split(80, seq)
    assert "2 frames on each side left out" in _


def test_the_map_search_and_the_latency_study_use_the_one_rule():
    from types import SimpleNamespace

    from sasse.experiments.latency import carve_validation
    from sasse.landmarks import budget

    assert budget.validation_split is validation_split
    seq = np.repeat(["s1", "s2"], 40)
    ds = SimpleNamespace(sequences=np.r_[seq, np.repeat(["test"], 10)])
    train_idx = np.arange(80)
    fit, val = carve_validation(ds, train_idx)
    tr, va, _ = validation_split(80, seq)
    assert np.array_equal(fit, tr) and np.array_equal(val, va)


def test_parse_bytes():
    assert parse_bytes("200KB") == 200_000 and parse_bytes("256KiB") == 262_144
    assert parse_bytes("1.5MB") == 1_500_000 and parse_bytes(" 64 kb ") == 64_000 and parse_bytes(4096) == 4096
    for bad in ("", "KB", "12 parsecs", "-3KB", "0", "1e400", "nan", True):
        with pytest.raises(ValueError, match="storage size"):
            parse_bytes(bad)


def test_dual_ridge_solver_equals_the_primal_and_numpy(rng):
    Xc = rng.standard_normal((40, 120))                              # n < d
    B = Xc.T @ rng.standard_normal((40, 5))
    ref = np.linalg.solve(Xc.T @ Xc + 0.1 * np.eye(120), B)
    np.testing.assert_allclose(ridge_solver_dual(Xc, 0.1)(B), ref, rtol=1e-7, atol=1e-10)
    np.testing.assert_allclose(ridge_solver(Xc.T @ Xc, 0.1)(B), ref, rtol=1e-7, atol=1e-10)


def test_each_candidate_is_the_model_a_direct_fit_gives(data, tmp_path):
    """Shared partitions, Gram matrices and solvers change nothing: the validation errors
    of a candidate equal those of SASSE(**params).fit on the selection rows, with the
    medians computed here; d = 96 uses the primal solver, d = 288 the dual one at k = 2
    (parts of about 230 rows)."""
    X, P = data
    for Xs in (X, np.hstack([X, X[:, ::-1] * 0.5, X ** 2])):        # d = 96 (primal), 288 (dual at k = 2)
        sel = select(Xs, P, 10**7, space=SMALL, dtype="float32", refit=False)
        tr, va, _ = validation_split(len(P))
        fitted = [c for c in sel.candidates if c.evaluated]
        assert len(fitted) >= 10
        for c in fitted[:: max(1, len(fitted) // 6)]:
            est = sasse.SASSE(**c.params, random_state=0, dtype="float32").fit(Xs[tr], P[tr])
            pred = est.predict(Xs[va])
            t = np.median(np.linalg.norm(pred[:, 4:] - P[va, 4:], axis=1))
            R = np.median(rotation_error_deg(pred[:, :4], P[va, :4]))
            assert c.t_median == pytest.approx(t, rel=1e-4, abs=1e-6), c.label()
            assert c.R_median == pytest.approx(R, rel=1e-4, abs=1e-5), c.label()
            # bytes on disk: the file save writes, plus the selection's record; the
            # metadata's floats (part objectives) may print a digit longer or shorter
            path = tmp_path / "c.sasse"
            model_io.save(est, path)
            assert abs(c.storage_bytes - (os.path.getsize(path) + SELECTION_META_BYTES)) <= 32


@pytest.mark.slow
def test_best_candidate_is_the_lowest_score_within_budget_and_is_refitted(data):
    X, P = data
    budget = 8_000
    sel = select(X, P, budget, space=SMALL)
    tr, va, _ = validation_split(len(P))
    # the reference: the mean pose of the selection rows, by the MeanPose peer
    ref = MeanPose().fit(X[tr], P[tr]).predict(X[va])
    t_ref = np.median(translation_error(ref[:, 4:], P[va, 4:]))
    R_ref = np.median(rotation_error_deg(ref[:, :4], P[va, :4]))
    assert sel.t_ref == pytest.approx(t_ref, rel=1e-6) and sel.R_ref == pytest.approx(R_ref, rel=1e-4)
    within = [c for c in sel.candidates if c.within_budget]
    over = [c for c in sel.candidates if not c.within_budget]
    assert within and over and all(c.storage_bytes <= budget for c in within)
    assert all(c.storage_bytes > budget for c in over)
    assert sel.best is min(within, key=lambda c: (c.score, c.storage_bytes))
    # the refit: the chosen configuration on all rows, within the budget
    est = sel.estimator
    assert {k: getattr(est, k) for k in sel.params} == sel.params
    assert model_io.file_bytes(est, metadata={"selection": sel.metadata()}) <= budget
    direct = sasse.SASSE(**sel.params, random_state=0).fit(X, P)
    np.testing.assert_array_equal(est.predict(X[:50]), direct.predict(X[:50]))
    assert sel.best.label() in sel.reason() and "within 8.0 KB" in sel.reason()
    assert sel.table().count("\n") == len(sel.candidates) + 1
    meta = sel.metadata()
    assert meta["chosen"] == sel.best.label() and meta["budget_bytes"] == budget


@pytest.mark.slow
def test_every_candidate_within_the_budget_writes_a_file_within_it_on_disk(data, tmp_path):
    """Budget = bytes on disk: each candidate counted within the budget, fitted as the
    selection fitted it and written with the selection's record, is at most the budget
    on disk (header, sections, padding, metadata); each over it would be over."""
    X, P = data
    budget = 12_000
    sel = select(X, P, budget, space=SMALL, refit=False)
    tr, _, _ = validation_split(len(P))
    record = {"selection": sel.metadata()}
    assert len(json.dumps(record["selection"], sort_keys=True)) <= SELECTION_META_BYTES - 64
    fitted = [c for c in sel.candidates if c.evaluated]
    assert sum(c.within_budget for c in fitted) >= 3 and sum(not c.within_budget for c in fitted) >= 3
    for i, c in enumerate(fitted):
        est = sasse.SASSE(**c.params, random_state=0).fit(X[tr], P[tr])
        path = tmp_path / f"c{i}.sasse"
        model_io.save(est, path, metadata=record)
        if c.within_budget:
            assert os.path.getsize(path) <= budget, c.label()
        model_io.save(est, path)                  # without the record: what the count adds it to
        assert abs(c.storage_bytes - (os.path.getsize(path) + SELECTION_META_BYTES)) <= 32, c.label()
    # the refitted choice, written as a user would, is within the budget on disk
    sel = select(X, P, budget, space=SMALL)
    path = tmp_path / "chosen.sasse"
    model_io.save(sel.estimator, path, metadata={"selection": sel.metadata()})
    assert os.path.getsize(path) <= budget
    # a smaller budget answered from the same search: the best candidate within it
    small = sel.within(9_000, lambda c: (sasse.SASSE(**c.params, random_state=0).fit(X, P), c.storage_bytes))
    assert small.best.storage_bytes <= 9_000 and small.best is not None
    assert small.best.score == min(c.score for c in sel.candidates if c.evaluated and c.storage_bytes <= 9_000)
    with pytest.raises(ValueError, match=r"cannot answer for a larger budget"):
        sel.within(20_000, lambda c: None)


def test_objectives_rank_by_their_own_error(data):
    X, P = data
    for objective, key in (("translation", "t_median"), ("rotation", "R_median")):
        sel = select(X, P, 10**7, space=SMALL, objective=objective, refit=False)
        fitted = [c for c in sel.candidates if c.evaluated]
        assert getattr(sel.best, key) == min(getattr(c, key) for c in fitted)
    with pytest.raises(ValueError, match="objective must be one of"):
        select(X, P, objective="speed")


def test_a_budget_nothing_fits_names_the_smallest_candidate(data):
    X, P = data
    with pytest.raises(ValueError, match=r"no configuration fits the budget of 1.0 KB: the smallest, sasse "):
        select(X, P, 1000, space=SMALL)
    with pytest.raises(ValueError, match=r"no configuration fits the budget of 10 B: the smallest, k=1, takes at least 192 B"):
        select(X, P, 10, space=SMALL)


def test_bad_inputs_are_named(data):
    X, P = data
    with pytest.raises(ValueError, match="X has 599 rows but poses has 600"):
        select(X[:-1], P, space=SMALL)
    with pytest.raises(ValueError, match="descriptor_bytes has no entry for descriptor 'b'"):
        select({"a": X, "b": X}, P, space=SMALL, descriptor_bytes={"a": 0})
    with pytest.raises(ValueError, match="search space r must be"):
        SearchSpace(r=(0,))
    with pytest.raises(ValueError, match="encoding must be one of"):
        SearchSpace(codes=(("morse", 8),))


def test_a_part_too_small_skips_its_partition_not_the_search(data):
    X, P = data
    sel = select(X[:80], P[:80], 10**7, space=SearchSpace(codes=(("continuous", 0),), r=(7,), n_clusters=(1, 8)))
    assert any("k=8" in tag for tag, _ in sel.skipped)
    assert {c.params["n_clusters"] for c in sel.candidates} == {1}


# ------------------------------------------------------------------ sasse train
@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    from sasse.datasets.render import render_dataset

    out = tmp_path_factory.mktemp("sel") / "scene"
    render_dataset(out, n_sequences=3, frames_per_sequence=30, seed=2, depth=False)
    return out


TRAIN = ["--descriptor", "vlad-orb", "--jobs", "1", "--budget", "120KB", "--vlad-sizes", "4,8",
         "--clusters", "1", "--encoding", "thermometer"]


@pytest.mark.slow
def test_train_selection_never_reads_the_test_split(scene, tmp_path, capsys):
    """The same model, chosen and fitted the same, once the test sequence is deleted."""
    a, b = tmp_path / "a.sasse", tmp_path / "b.sasse"
    report = tmp_path / "cands.csv"
    assert main(["train", "--landmarks", "none", str(scene), "-o", str(a), "--report", str(report), *TRAIN]) == 0
    out = capsys.readouterr().out
    assert out.startswith("selected sasse thermometer") and "held-out contiguous blocks" in out
    with report.open() as f:
        rows = list(csv.DictReader(f))
    assert len(rows) > 1 and {r["descriptor"] for r in rows} == {"VLAD K=4", "VLAD K=8"}
    blind = tmp_path / "blind"
    shutil.copytree(scene, blind)
    shutil.rmtree(blind / "seq-03")                                   # the test sequence
    (blind / "TestSplit.txt").write_text("")
    assert main(["train", "--landmarks", "none", str(blind), "-o", str(b), *TRAIN]) == 0
    ma, mb = sasse.Model.load(a), sasse.Model.load(b)
    sa, sb = ma.metadata["selection"], mb.metadata["selection"]
    sa.pop("seconds"), sb.pop("seconds")
    assert sa == sb
    X = np.random.default_rng(0).standard_normal((20, ma.dim)).astype(np.float32)
    np.testing.assert_array_equal(ma.predict_batch(X), mb.predict_batch(X))
    capsys.readouterr()
    assert main(["info", str(a)]) == 0
    assert f"selected: {sa['chosen']}" in capsys.readouterr().out


@pytest.mark.slow
def test_train_selection_bad_input_is_one_line(scene, tmp_path, capsys):
    out = tmp_path / "m.sasse"
    cases = [(["--budget", "lots"], "storage size"),
             (["--budget", "1KB", "--vlad-sizes", "4"], "no configuration fits the budget of 1.0 KB"),
             (["--paper", "--budget", "100KB"], "--paper fixes the configuration and --budget selects"),
             (["--paper", "--vlad-sizes", "8"], "--vlad-sizes sets what the selection tries"),
             (["--objective", "speed"], "invalid choice")]
    for extra, msg in cases:
        try:
            code = main(["train", "--landmarks", "none", str(scene), "-o", str(out), "--descriptor", "vlad-orb", "--jobs", "1", "--quiet",
                         *extra])
        except SystemExit as e:                                       # argparse errors: one line, exit 2
            code = e.code
        err = capsys.readouterr().err
        assert code == 2 and msg in err and "Traceback" not in err and err.count("\n") == 1, (extra, err)
        assert not out.exists()
    existing = tmp_path / "cands.csv"
    existing.write_text("keep me")
    assert main(["train", str(scene), "-o", str(out), "--report", str(existing), *TRAIN]) == 2
    assert "exists; pass --force" in capsys.readouterr().err and existing.read_text() == "keep me"
    with pytest.raises(SystemExit):
        main(["train", str(scene), "-o", str(out), "--vlad-sizes", "8,x"])
    assert "expected positive integers" in capsys.readouterr().err


def test_later_partitions_try_the_best_codes_of_the_first(data):
    X, P = data
    sel = select(X, P, 10**7, space=SMALL, refit=False)          # 3 codes x 3 rotations, keep the best few
    keep = SMALL.keep_codes
    key = lambda c: (c.params["encoding"], c.params["precision"], c.params["rotation"])  # noqa: E731
    k1 = [c for c in sel.candidates if c.params["n_clusters"] == 1 and c.evaluated]
    best = {}
    for c in k1:
        best[key(c)] = min(best.get(key(c), np.inf), c.score)
    top = set(sorted(best, key=best.get)[:keep])
    later = {key(c) for c in sel.candidates if c.params["n_clusters"] > 1}
    assert len(best) == 9 and 1 <= keep < 9 and later == top
    assert any(f"outside the {keep} best of the first partition" in why for _, why in sel.skipped)
    full = select(X, P, 10**7, space=SearchSpace(**{**SMALL.__dict__, "keep_codes": None}), refit=False)
    assert {key(c) for c in full.candidates if c.params["n_clusters"] > 1} == set(best)


def test_the_chosen_space_refits_exactly_the_chosen_configuration(data):
    from sasse.estimator import SASSE
    from sasse.selection import chosen_space

    X, P = data
    sel = select(X, P, 10**7, space=SMALL, refit=False)
    space, sizes = chosen_space(sel)
    p = sel.best.params
    assert sizes is None and space.partitions() == [(p["n_clusters"], p["cluster_on"])]
    again = select(X, P, 10**7, space=space)
    assert len(again.candidates) == 1 and again.best.params == p
    # the refit is the direct fit of those parameters on every row
    ref = SASSE(**p, random_state=0, dtype="float16").fit(X, P)
    np.testing.assert_allclose(again.estimator.predict(X[:50]), ref.predict(X[:50]), atol=1e-6)


@pytest.mark.parametrize("max_samples", [50, 10**6])
def test_the_codebook_sample_is_the_rows_vlad_draws(max_samples):
    from sasse.features.vlad import sample_descriptors
    from sasse.selection import _codebook_sample

    rng = np.random.default_rng(4)
    locs = [rng.random((n, 8), np.float32) for n in (30, 0, 17, 41, 5)]
    np.testing.assert_array_equal(_codebook_sample(locs, max_samples, 7), sample_descriptors(locs, max_samples, 7))
    with pytest.raises(ValueError, match=r"shape \(n_i, D\) with one D"):
        _codebook_sample([rng.random((3, 8)), rng.random((3, 9))], 10, 0)
