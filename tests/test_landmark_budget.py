"""The byte budget on disk and the one map search: the byte formula against the
written file, select_map's choice against its own candidate table recomputed
independently (the tie rule by hand), the whole-file split, and the CLI options."""
import json
import os

import numpy as np
import pytest

from sasse import model_io
from sasse.cli import main
from sasse.datasets import load_7scenes
from sasse.datasets import render as rd
from sasse.landmarks import budget
from sasse.landmarks.budget import PQ_GRID, MapSetting, landmarks_for_budget, map_bytes, parse_bytes, select_map
from sasse.landmarks.mapfile import LandmarkMapData


@pytest.mark.parametrize("text,value", [("128KiB", 131072), ("64 KiB", 65536), ("1MiB", 1 << 20), ("60000", 60000),
                                        (5000, 5000), ("0.5k", 500), ("128KB", 128_000)])
def test_parse_bytes(text, value):
    assert parse_bytes(text) == value


@pytest.mark.parametrize("text", ["", "12 apples", "-4KB", "0", True])
def test_parse_bytes_rejects(text):
    with pytest.raises(ValueError, match="storage size"):
        parse_bytes(text)


@pytest.mark.parametrize("m,bits", PQ_GRID)
def test_map_bytes_is_what_the_sections_take_on_disk(m, bits, tmp_path):
    from sasse.estimator import SASSE

    rng = np.random.default_rng(0)
    n = 301
    cb = rng.random((m, 1 << bits, 128 // m)).astype(np.float16)
    data = LandmarkMapData.from_arrays(rng.normal(size=(n, 3)), rng.integers(0, 1 << bits, (n, m)), cb,
                                       {"fx": 500, "fy": 500, "cx": 320, "cy": 240, "width": 640, "height": 480})
    # the reference: what the map adds to a file written with and without it
    X, P = rng.normal(size=(60, 8)), np.c_[np.ones(60), np.zeros((60, 3)), rng.normal(size=(60, 3))]
    est = SASSE(r=2, n_clusters=1, encoding="continuous", rotation="quaternion").fit(X, P)
    model_io.save(est, tmp_path / "a.sasse", metadata={"created_unix": 0})
    model_io.save(est, tmp_path / "b.sasse", metadata={"created_unix": 0}, extra_sections=data.sections())
    grown = os.path.getsize(tmp_path / "b.sasse") - os.path.getsize(tmp_path / "a.sasse")
    assert map_bytes(n, m, bits) == grown == model_io.sections_bytes(data.sections())
    budget = 100_000
    k = landmarks_for_budget(budget, m, bits)
    assert map_bytes(k, m, bits) <= budget < map_bytes(k + 1, m, bits)


def test_map_settings_and_the_tie_rule():
    with pytest.raises(ValueError, match=r"candidate mode must be one of \('prior', 'prior then all', 'all'\), "
                                         r"got 'nearest'"):
        MapSetting(16, 6, 1000, "nearest")
    # 40 frames: the best share 0.8 has a standard error sqrt(0.8 * 0.2 / 40) = 0.063, so
    # 0.75 ties with it and the cheaper mode wins; 0.7 does not tie.
    rows = [budget._row(MapSetting(16, 6, 2000, "all"), 0.8, 0.01, 40, 1000, within_2cm=0.5),
            budget._row(MapSetting(16, 6, 2000, "prior"), 0.75, 0.02, 40, 1000, within_2cm=0.5),
            budget._row(MapSetting(8, 4, 1000, "prior"), 0.70, 0.02, 40, 1000, within_2cm=0.5)]
    assert budget._choose(rows)["setting"] == MapSetting(16, 6, 2000, "prior")
    rows[1]["val_within_5cm_5deg"] = 0.73
    assert budget._choose(rows)["setting"] == MapSetting(16, 6, 2000, "all")
    # Saturated at 100 % within 5 cm / 5 deg (an empty band: all three tie), the share
    # within 2 cm / 2 deg decides: on 200 frames 0.95 has a standard error of 0.015, so
    # 0.94 ties with it and the cheaper of those two wins; 0.80 (the cheapest) does not.
    rows = [budget._row(MapSetting(16, 6, 4000, "all"), 1.0, 0.008, 200, 1000, within_2cm=0.95),
            budget._row(MapSetting(16, 6, 2000, "all"), 1.0, 0.010, 200, 1000, within_2cm=0.94),
            budget._row(MapSetting(8, 4, 1000, "prior"), 1.0, 0.015, 200, 1000, within_2cm=0.80)]
    assert budget._choose(rows)["setting"] == MapSetting(16, 6, 2000, "all")
    rows[1]["val_within_2cm_2deg"] = 0.93
    assert budget._choose(rows)["setting"] == MapSetting(16, 6, 4000, "all")
    with pytest.raises(ValueError, match=r"candidate modes \('prior',\) need a SASSE prior"):
        select_map({"images": [], "poses": np.zeros((0, 7)), "sequences": [], "intrinsics": {}, "depths": []},
                   10_000, modes=("prior",), features=[])


def _tie_by_hand(rows, v):
    """The rows within one standard error sqrt(p (1 - p) / v) of the best share within
    5 cm / 5 deg, and of those, within one of the best share within 2 cm / 2 deg."""
    for key in ("val_within_5cm_5deg", "val_within_2cm_2deg"):
        p = max(r[key] for r in rows)
        rows = [r for r in rows if r[key] >= p - np.sqrt(p * (1 - p) / v) - 1e-12]
    return rows


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    out = tmp_path_factory.mktemp("budget") / "depth"
    rd.render_dataset(out, n_sequences=4, frames_per_sequence=30, seed=2, depth=True)
    return out


@pytest.mark.slow
def test_select_map_fits_the_budget_and_takes_the_best_validation_candidate(scene):
    from sasse.landmarks.budget import _score
    from sasse.landmarks.build import landmark_pool, map_from_pool, rootsift

    tr = load_7scenes(scene).split("train")
    feats = [rootsift(p) for p in tr.image_paths]
    budget = 24 * 1024
    data, rep = select_map(tr, budget, source="depth", features=feats, max_validation=8)
    assert model_io.sections_bytes(data.sections()) == rep["chosen"]["bytes"] <= budget
    # three training sequences: the middle one (seq-02) validates, the other 60 fit
    assert rep["fit_frames"] == 60 and rep["source"] == "depth" and "seq-02" in rep["split"]
    ok = [r for r in rep["candidates"] if r["status"] == "ok"]
    assert ok and all(r["bytes"] <= budget for r in ok) and {r["mode"] for r in ok} == {"all"}
    # the choice recomputed: best share within 5 cm / 5 deg, then within 2 cm / 2 deg, each
    # tie within one standard error, to the fewest landmarks
    want = min(_tie_by_hand(ok, 8), key=lambda r: (r["n_landmarks"], r["pq_m"], r["pq_bits"],
                                                   -r["val_within_5cm_5deg"]))
    assert (rep["chosen"]["m"], rep["chosen"]["bits"]) == (want["pq_m"], want["pq_bits"])
    assert rep["line"].startswith("map search: PQ ") and "mode 'all'" in rep["line"]
    # one candidate recomputed by hand from the fit frames on the validation frames
    seq = np.asarray(tr.sequences)
    fit, val = np.flatnonzero(seq != "seq-02"), np.flatnonzero(seq == "seq-02")
    assert rep["validation_frames"] == 8
    val = val[np.unique(np.linspace(0, len(val) - 1, 8).round().astype(int))]
    pool = landmark_pool([feats[i] for i in fit], tr.poses[fit], tr.sequences[fit], tr.intrinsics,
                         depths=[str(p).replace(".color.png", ".depth.png") for p in np.array(tr.image_paths)[fit]])
    r0 = ok[0]
    m0, _ = map_from_pool(pool, len(fit), tr.intrinsics, n_landmarks=r0["n_landmarks"], pq_m=r0["pq_m"],
                          pq_bits=r0["pq_bits"])
    # ... localized by the C++ query under the acceptance the search chose for it (the
    # search read it off one loose localization per frame)
    assert _score(m0, [feats[i] for i in val], tr.poses[val],
                  acceptance=(r0["min_inliers"], r0["min_inlier_ratio"]))[0] == r0["val_within_5cm_5deg"]
    with pytest.raises(ValueError, match="no PQ layout"):
        select_map(tr, 3000, source="depth", features=feats)


@pytest.mark.slow
def test_the_map_search_splits_a_whole_file_budget_on_disk(scene, tmp_path):
    from sasse.features.descriptor import make_descriptor
    from sasse.landmarks.build import rootsift
    from sasse.selection import SearchSpace

    tr = load_7scenes(scene).split("train")
    feats = [rootsift(p) for p in tr.image_paths]
    budget = 100_000
    space = SearchSpace(codes=(("thermometer", 16),), r=(4, 8), n_clusters=(1,), rotations=("quaternion",))
    meta = {"descriptor_name": "vlad-orb"}
    data, rep = select_map(tr, budget, source="depth", features=feats, max_validation=6,
                           descriptor=make_descriptor("vlad-orb"), sasse_shares=(0.2, 0.4),
                           pq_grid=((8, 4), (16, 6)), metadata=meta, dataset="scene",
                           select_kw={"vlad_sizes": (4,), "space": space})
    rows = [r for r in rep["candidates"] if r["status"] == "ok"]
    assert {r["sasse_budget"] for r in rows} == {20_000, 40_000}
    assert {r["mode"] for r in rows} == {"prior", "prior then all", "all"}
    ch = rep["chosen"]
    assert (ch["mode"], ch["sasse_budget"]) in {(r["mode"], r["sasse_budget"]) for r in rows}
    loc, sel = rep["localizer"], rep["selection"]
    assert loc.landmarks is data and sel.budget_bytes == ch["sasse_budget"]
    path = tmp_path / "m.sasse"
    loc.save(path, dataset="scene", metadata={**meta, "selection": sel.metadata(), "map_search": rep["metadata"]})
    assert os.path.getsize(path) <= budget
    assert rep["line"].startswith("map search: SASSE <= ") and f"of {budget:,}" in rep["line"]


@pytest.mark.slow
def test_train_with_a_map_budget_and_eval_refines(scene, tmp_path, capsys):
    model = tmp_path / "m.sasse"
    assert main(["train", str(scene), "-o", str(model), "--landmarks", "depth", "--map-budget", "24KB",
                 "--r", "4", "--clusters", "1", "--jobs", "1"]) == 0
    out = capsys.readouterr().out
    assert "landmark map " in out and "in all)" in out
    assert main(["info", str(model)]) == 0
    info = capsys.readouterr().out
    lm_bytes = int(info.split("landmark map ")[1].split(" bytes")[0].replace(",", ""))
    assert lm_bytes <= 24 * 1024
    assert main(["eval", str(model), str(scene), "--json", "--jobs", "1"]) == 0
    rows = {r["method"]: r for r in json.loads(capsys.readouterr().out)}
    assert set(rows) == {"sasse", "sasse + landmarks"}
    assert rows["sasse + landmarks"]["storage_bytes"] == rows["sasse"]["storage_bytes"] + lm_bytes
    assert rows["sasse + landmarks"]["median_t_m"] < 0.05 < rows["sasse"]["median_t_m"]
    assert main(["eval", str(model), str(scene), "--json", "--jobs", "1", "--no-refine"]) == 0
    assert [r["method"] for r in json.loads(capsys.readouterr().out)] == ["sasse"]


def test_map_budget_needs_landmarks(scene, tmp_path, capsys):
    assert main(["train", str(scene), "-o", str(tmp_path / "m.sasse"), "--landmarks", "none",
                 "--map-budget", "24KB"]) != 0
    err = capsys.readouterr().err
    assert "--map-budget needs a landmark map: leave out --landmarks none" in err
    assert len(err.strip().splitlines()) == 1
    assert main(["train", str(scene), "-o", str(tmp_path / "m.sasse"), "--landmarks", "depth",
                 "--map-budget", "lots"]) != 0
    assert "storage size" in capsys.readouterr().err


@pytest.mark.slow
def test_refine_experiment_rows(scene, tmp_path):
    from sasse.experiments import run

    # quick: two budgets, two PQ layouts; ORB-VLAD priors (the map's RootSIFT is its own)
    res = run("refine", scene, tmp_path / "out", quick=True, seeds=1, n_jobs=1, descriptor="vlad-orb",
              log=lambda m: None)
    sec = res["sections"]["refine"]
    rows = sec.data["rows"]
    assert rows[0]["method"].startswith("SASSE alone") and rows[0]["bytes_map"] == 0
    maps = [r for r in rows if r["method"].startswith("SASSE + ")]
    # depth always; triangulation from 14 map frames may be too small for a budget (then a note)
    assert "depth" in {r["source"] for r in maps}
    assert "triangulate" in {r["source"] for r in maps} or any(n.startswith("triangulate") for n in sec.data["notes"])
    maps = [r for r in maps if r["source"] == "depth"]
    assert {r["budget_kb"] for r in maps} == {32, 64} and {r["restrict"] for r in maps} == {"prior", "all", "prior, then all"}
    for r in maps:
        assert r["bytes_map"] <= r["budget_kb"] * 1000 and r["bytes_total"] == r["bytes_sasse"] + r["bytes_map"]
    in_all = [r for r in rows if "in all" in r["method"]]
    assert in_all and all(r["bytes_total"] <= 256_000 for r in in_all)
    assert any(r["method"].startswith("uncompressed depth") for r in rows)
    assert any("sfm: not available" in n for n in sec.data["notes"])
    assert (tmp_path / "out" / "refine" / "refine.csv").is_file()
    # the depth map refines a rendered scene to centimetres
    best = min(maps, key=lambda r: r["median_cm"])
    assert best["median_cm"] < 2 and rows[0]["median_cm"] > 5


@pytest.mark.slow
def test_the_streamed_depth_pools_are_landmark_pool_of_the_fit_and_all_frames(scene):
    from sasse.landmarks.build import landmark_pool, rootsift
    from sasse.selection import validation_split

    tr = load_7scenes(scene).split("train")
    feats = [rootsift(p) for p in tr.image_paths]
    depths = [str(p).replace(".color.png", ".depth.png") for p in tr.image_paths]
    fit, _, _ = validation_split(len(tr), tr.sequences)
    got = budget._depth_pools(feats, depths, tr.poses, tr.intrinsics, fit, 0.02)
    want = {"fit": landmark_pool([feats[i] for i in fit], tr.poses[fit], tr.sequences[fit], tr.intrinsics,
                                 depths=[depths[i] for i in fit], counts=True),
            "all": landmark_pool(feats, tr.poses, tr.sequences, tr.intrinsics, depths=depths, counts=True)}
    for key in ("fit", "all"):
        (P, D, F, raw, C), (P0, D0, F0, raw0, C0) = got[key], want[key]
        assert raw == raw0 and len(F) == len(F0) > 0
        np.testing.assert_array_equal(C, C0)
        np.testing.assert_array_equal(P, P0)
        np.testing.assert_array_equal(D, D0)
        assert all(np.array_equal(a, b) for a, b in zip(F, F0))


@pytest.mark.slow
def test_successive_halving_localizes_the_survivors_on_every_validation_frame(scene):
    from sasse.landmarks.build import rootsift

    tr = load_7scenes(scene).split("train")
    feats = [rootsift(p) for p in tr.image_paths]
    grid = ((8, 4), (16, 4), (16, 6))
    _, full = select_map(tr, 24 * 1024, source="depth", features=feats, max_validation=8, pq_grid=grid)
    data, rep = select_map(tr, 24 * 1024, source="depth", features=feats, max_validation=8, pq_grid=grid,
                           first_rung=4, keep_final=2, n_jobs=2)
    ok = [r for r in rep["candidates"] if r["status"] == "ok"]
    pruned = [r for r in rep["candidates"] if r["status"].startswith("pruned on 4")]
    assert len(ok) == 2 and pruned and {r["validation_frames"] for r in ok} == {8}
    assert {r["validation_frames"] for r in pruned} == {4}
    # a survivor's share on all 8 frames is the one the search without halving measured
    by_key = {(r["pq_m"], r["pq_bits"], r["n_landmarks"], r["mode"]): r for r in full["candidates"]}
    for r in ok:
        f = by_key[(r["pq_m"], r["pq_bits"], r["n_landmarks"], r["mode"])]
        assert (r["val_within_5cm_5deg"], r["val_median_m"]) == (f["val_within_5cm_5deg"], f["val_median_m"])
    # the choice is the tie rule over the survivors
    want = min(_tie_by_hand(ok, 8), key=lambda r: (r["n_landmarks"], r["pq_m"], r["pq_bits"]))
    got = rep["chosen"]["setting"]
    assert (got["pq_m"], got["pq_bits"], got["n_landmarks"]) == (want["pq_m"], want["pq_bits"], want["n_landmarks"])
    assert rep["chosen"]["n"] == len(data)
