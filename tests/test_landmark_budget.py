"""The landmark map's byte budget: the byte formula against the written
sections, the validation split carved from training sequences, select_map's choice
against its own candidate table recomputed independently, and the CLI options."""
import json

import numpy as np
import pytest

from sasse.cli import main
from sasse.datasets import load_7scenes
from sasse.datasets import render as rd
from sasse.landmarks.budget import (PQ_GRID, landmarks_for_budget, map_bytes, parse_bytes, select_map,
                                    validation_split)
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
def test_map_bytes_is_what_the_sections_take(m, bits):
    rng = np.random.default_rng(0)
    n = 300
    cb = rng.random((m, 1 << bits, 128 // m)).astype(np.float16)
    data = LandmarkMapData.from_arrays(rng.normal(size=(n, 3)), rng.integers(0, 1 << bits, (n, m)), cb,
                                       {"fx": 500, "fy": 500, "cx": 320, "cy": 240, "width": 640, "height": 480})
    body = sum(len(b) for _, b, _ in data.sections())
    assert map_bytes(n, m, bits) == body == data.storage_bytes()["total"]
    budget = 100_000
    k = landmarks_for_budget(budget, m, bits)
    assert map_bytes(k, m, bits) <= budget < map_bytes(k + 1, m, bits)


def test_validation_split_whole_sequence_or_blocks():
    seq = np.repeat(["a", "b", "c"], [10, 12, 8])
    fit, val = validation_split(seq)
    assert set(seq[val]) == {"c"} and len(val) == 8 and set(seq[fit]) == {"a", "b"}
    seq2 = np.repeat(["a", "b"], [10, 20])
    fit, val = validation_split(seq2, fraction=0.2)
    np.testing.assert_array_equal(val, np.r_[8:10, 26:30])       # the last 20% of each, contiguous
    assert np.intersect1d(fit, val).size == 0 and len(fit) + len(val) == 30
    with pytest.raises(ValueError, match="fraction"):
        validation_split(seq2, fraction=1.5)


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    out = tmp_path_factory.mktemp("budget") / "depth"
    rd.render_dataset(out, n_sequences=3, frames_per_sequence=14, seed=2, depth=True)
    return out


@pytest.mark.slow
def test_select_map_fits_the_budget_and_takes_the_best_validation_candidate(scene):
    from sasse.landmarks.budget import _score
    from sasse.landmarks.build import landmark_pool, map_from_pool, rootsift

    tr = load_7scenes(scene).split("train")
    feats = [rootsift(p) for p in tr.image_paths]
    budget = 24 * 1024
    data, rep = select_map(tr, budget, source="depth", features=feats, max_validation=8)
    assert data.storage_bytes()["total"] <= budget and rep["chosen"]["bytes"] <= budget
    # two training sequences: the last 3 of each 14 frames validate, the other 22 fit
    assert rep["fit_frames"] == 22 and rep["source"] == "depth"
    ok = [r for r in rep["candidates"] if r["status"] == "ok"]
    assert ok and all(r["bytes"] <= budget for r in ok)
    best = max(ok, key=lambda r: (r["val_within_5cm_5deg"], -r["val_median_m"], r["n"]))
    assert (rep["chosen"]["m"], rep["chosen"]["bits"]) == (best["m"], best["bits"])
    # one candidate recomputed by hand from the fit frames on the validation frames
    frame_in_seq = np.concatenate([np.arange(14), np.arange(14)])
    fit, val = np.flatnonzero(frame_in_seq < 11), np.flatnonzero(frame_in_seq >= 11)
    assert rep["validation_frames"] == len(val) == 6
    pool = landmark_pool([feats[i] for i in fit], tr.poses[fit], tr.sequences[fit], tr.intrinsics,
                         depths=[str(p).replace(".color.png", ".depth.png") for p in np.array(tr.image_paths)[fit]])
    r0 = ok[0]
    m0, _ = map_from_pool(pool, len(fit), tr.intrinsics, n_landmarks=r0["n"], pq_m=r0["m"], pq_bits=r0["bits"])
    assert _score(m0, [feats[i] for i in val], tr.poses[val])[0] == r0["val_within_5cm_5deg"]
    with pytest.raises(ValueError, match="no PQ layout"):
        select_map(tr, 3000, source="depth", features=feats)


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
    assert main(["train", str(scene), "-o", str(tmp_path / "m.sasse"), "--map-budget", "24KB"]) != 0
    err = capsys.readouterr().err
    assert "--map-budget needs --landmarks" in err and len(err.strip().splitlines()) == 1
    assert main(["train", str(scene), "-o", str(tmp_path / "m.sasse"), "--landmarks", "depth",
                 "--map-budget", "lots"]) != 0
    assert "storage size" in capsys.readouterr().err


@pytest.mark.slow
def test_refine_experiment_rows(scene, tmp_path):
    from sasse.experiments import run

    res = run("refine", scene, tmp_path / "out", quick=True, seeds=1, n_jobs=1, log=lambda m: None)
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
