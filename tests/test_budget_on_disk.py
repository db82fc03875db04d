"""A budget bounds the bytes on disk: `sasse train` with a map searches the split of
its --budget and writes a file within it; a file kept for updates (--keep-stats)
carries its statistics beyond the model, `sasse info` shows both sizes and `sasse
strip` writes the model's size."""
import os

import pytest

from sasse import model_io
from sasse.cli import main


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    from sasse.datasets.render import render_dataset

    out = tmp_path_factory.mktemp("disk") / "scene"
    render_dataset(out, n_sequences=4, frames_per_sequence=30, seed=2, depth=True)
    return out


@pytest.mark.slow
def test_info_shows_both_sizes_and_strip_writes_the_model_size(scene, tmp_path, capsys):
    m = tmp_path / "m.sasse"
    assert main(["train", "--landmarks", "none", str(scene), "-o", str(m), "--descriptor", "vlad-orb", "--clusters", "1", "--r", "4",
                 "--scheduler", "none", "--keep-stats", "-q"]) == 0
    capsys.readouterr()
    assert main(["info", str(m)]) == 0
    out = capsys.readouterr().out
    line = next(x for x in out.splitlines() if x.strip().startswith("sizes: model "))
    model_bytes = int(line.split("sizes: model ")[1].split(" bytes")[0].replace(",", ""))
    file_bytes = int(line.split("file ")[1].split(" bytes")[0].replace(",", ""))
    assert file_bytes == os.path.getsize(m) > model_bytes
    stat = model_io.load(m).extra_sections["STAT"]
    assert file_bytes - model_bytes == 16 + len(stat) + (-len(stat)) % 8     # the STAT section on disk
    assert main(["strip", str(m), "-o", str(tmp_path / "s.sasse")]) == 0
    assert os.path.getsize(tmp_path / "s.sasse") == model_bytes


@pytest.mark.slow
def test_train_with_a_map_splits_the_budget_and_the_file_is_within_it(scene, tmp_path, capsys):
    m = tmp_path / "m.sasse"
    budget = 100_000
    cache = ["--cache", str(tmp_path / "cache")]          # the second train extracts nothing again
    assert main(["train", str(scene), "-o", str(m), "--descriptor", "vlad-orb", "--jobs", "1", "--budget",
                 str(budget), "--vlad-sizes", "4", "--landmarks", "depth", "-q", *cache]) == 0
    out = capsys.readouterr().out
    search = [x for x in out.splitlines() if x.startswith("map search: ")]
    assert len(search) == 1 and "mode '" in search[0] and f"of {budget:,}" in search[0]
    assert os.path.getsize(m) <= budget
    assert main(["info", str(m)]) == 0
    info = capsys.readouterr().out
    assert "map search: candidate mode '" in info and f"within the budget of {budget:,}" in info
    # a fixed split: the map's share on disk, the SASSE part the rest, the file within --budget
    m2 = tmp_path / "m2.sasse"
    assert main(["train", str(scene), "-o", str(m2), "--descriptor", "vlad-orb", "--jobs", "1", "--budget",
                 str(budget), "--vlad-sizes", "4", "--landmarks", "depth", "--map-budget", "60KB", "-q", *cache]) == 0
    assert os.path.getsize(m2) <= budget
    capsys.readouterr()
    assert main(["train", str(scene), "-o", str(tmp_path / "m3.sasse"), "--budget", "50KB", "--landmarks",
                 "depth", "--map-budget", "60KB"]) == 2
    err = capsys.readouterr().err
    assert "--map-budget (60,000 bytes) must leave room for the SASSE part" in err and len(err.splitlines()) == 1


@pytest.mark.slow
@pytest.mark.parametrize("route", [[], ["--keep-stats"]], ids=["in-memory", "store"])
def test_the_shared_extraction_refuses_mixed_image_sizes_in_one_line(scene, tmp_path, capsys, route):
    import shutil

    import cv2
    import numpy as np

    s = tmp_path / "s"
    shutil.copytree(scene, s)
    cv2.imwrite(str(s / "seq-02" / "frame-000004.color.png"), np.zeros((100, 120, 3), np.uint8))
    assert main(["train", str(s), "-o", str(tmp_path / "m.sasse"), "--paper", "--landmarks", "depth",
                 "--jobs", "1", "-q", *route]) == 2
    err = capsys.readouterr().err
    assert len(err.splitlines()) == 1 and "mixed image sizes: " in err
    assert "frame-000004.color.png is 120x100" in err and not (tmp_path / "m.sasse").exists()
