"""sasse train / sasse eval on a tiny rendered scene, and their bad-input paths."""
import json

import cv2
import numpy as np
import pytest

from sasse.cli import main
from sasse.datasets import DatasetError
from sasse.datasets.render import render_dataset
from sasse.datasets import detect_format


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    out = tmp_path_factory.mktemp("wf") / "scene"
    render_dataset(out, n_sequences=3, frames_per_sequence=40, seed=1, depth=False)
    return out


@pytest.mark.slow
def test_train_then_eval_with_pgo_and_json(scene, tmp_path, capsys):
    model = tmp_path / "m.sasse"
    assert main(["train", "--landmarks", "none", str(scene), "-o", str(model), "--descriptor", "vlad-orb", "--clusters", "1",
                 "--jobs", "1"]) == 0
    assert model.is_file() and "trained on 80 images" in capsys.readouterr().out
    assert main(["eval", str(model), str(scene), "--pgo", "--json", "--jobs", "1"]) == 0
    rows = json.loads(capsys.readouterr().out)
    assert [r["method"] for r in rows] == ["sasse", "sasse + PGO"]
    assert all(r["frames"] == 40 and np.isfinite(r["median_t_m"]) for r in rows)
    # refusing to overwrite without --force, and leaving the file as it was
    before = model.read_bytes()
    assert main(["train", str(scene), "-o", str(model), "--descriptor", "vlad-orb"]) == 2
    assert "exists; pass --force" in capsys.readouterr().err
    assert model.read_bytes() == before


@pytest.mark.slow
def test_eval_with_a_relative_pose_file_matches_vo_txt(scene, tmp_path, capsys):
    model = tmp_path / "m.sasse"
    assert main(["train", "--landmarks", "none", str(scene), "-o", str(model), "--descriptor", "vlad-orb", "--clusters", "1",
                 "--jobs", "1"]) == 0
    capsys.readouterr()
    # the same VO as the test sequence's vo.txt, in the one-file format
    lines = [f"seq-03 {ln}" for ln in (scene / "seq-03" / "vo.txt").read_text().splitlines()
             if not ln.startswith("#")]
    rel = tmp_path / "rel.txt"
    rel.write_text("# sequence frame qw qx qy qz tx ty tz\n" + "\n".join(lines) + "\n")
    assert main(["eval", str(model), str(scene), "--pgo", "--json", "--jobs", "1"]) == 0
    a = json.loads(capsys.readouterr().out)
    assert main(["eval", str(model), str(scene), "--pgo", "--relative-poses", str(rel), "--json", "--jobs", "1"]) == 0
    b = json.loads(capsys.readouterr().out)
    assert a[1]["median_t_m"] == b[1]["median_t_m"] and a[1]["mean_t_m"] == b[1]["mean_t_m"]
    rel.write_text("\n".join(lines[:10]) + "\n")
    assert main(["eval", str(model), str(scene), "--pgo", "--relative-poses", str(rel), "--jobs", "1"]) == 2
    assert "no relative pose for frame 11 of sequence 'seq-03'" in capsys.readouterr().err
    assert main(["eval", str(model), str(scene), "--relative-poses", str(rel)]) == 2
    assert "--relative-poses needs --pgo" in capsys.readouterr().err


def _centres(seq_dir):
    return np.stack([np.loadtxt(f)[:3, 3] for f in sorted(seq_dir.glob("frame-*.pose.txt"))])


@pytest.mark.slow
def test_eval_with_baselines_and_plots(scene, tmp_path, capsys):
    model = tmp_path / "m.sasse"
    assert main(["train", "--landmarks", "none", str(scene), "-o", str(model), "--descriptor", "vlad-orb", "--clusters", "1",
                 "--jobs", "1", "--quiet"]) == 0
    capsys.readouterr()
    assert main(["eval", str(model), str(scene), "--json", "--jobs", "1"]) == 0
    alone = json.loads(capsys.readouterr().out)
    plots = tmp_path / "plots"
    assert main(["eval", str(model), str(scene), "--pgo", "--baselines", "--plots", str(plots), "--json",
                 "--jobs", "1"]) == 0
    rows = {r["method"]: r for r in json.loads(capsys.readouterr().out)}
    assert list(rows) == ["sasse", "sasse + PGO", "mean training pose", "random pose",
                          "top-1 retrieval (fp16 db)", "top-1 retrieval (fp16 db) + PGO",
                          "top-3 interpolated retrieval (fp16 db)", "top-3 interpolated retrieval (fp16 db) + PGO",
                          "direct ridge (7-D pose)", "direct ridge (7-D pose) + PGO"]
    assert rows["sasse"]["median_t_m"] == alone[0]["median_t_m"]       # the baselines change nothing of it
    # the mean-pose peer, recomputed from the pose files: mean training centre vs test centres
    mean_c = np.concatenate([_centres(scene / "seq-01"), _centres(scene / "seq-02")]).mean(0)
    ref = np.median(np.linalg.norm(_centres(scene / "seq-03") - mean_c, axis=1))
    assert rows["mean training pose"]["median_t_m"] == pytest.approx(ref, rel=1e-6)
    # retrieval stores the 80 training descriptors (fp16, d = 2048) and poses, plus the codebook
    assert rows["top-1 retrieval (fp16 db)"]["storage_bytes"] == 80 * 2048 * 2 + 80 * 14 + 12 + 8 * 256 * 4
    for name in ("cdf_translation.png", "cdf_rotation.png", "trajectory.png", "errors_along_sequence.png"):
        assert (plots / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", name
    before = (plots / "trajectory.png").read_bytes()
    assert main(["eval", str(model), str(scene), "--plots", str(plots), "--jobs", "1"]) == 2
    assert "plots is not empty; pass --force" in capsys.readouterr().err
    assert (plots / "trajectory.png").read_bytes() == before
    assert main(["eval", str(model), str(scene), "--plots", str(plots), "--force", "--jobs", "1"]) == 0


def test_bad_datasets_exit_non_zero(tmp_path, capsys):
    assert main(["train", str(tmp_path / "nope"), "-o", str(tmp_path / "m.sasse")]) == 2
    assert "no such dataset folder" in capsys.readouterr().err
    (tmp_path / "empty").mkdir()
    assert main(["train", str(tmp_path / "empty"), "-o", str(tmp_path / "m.sasse")]) == 2
    assert "not a 7-Scenes scene" in capsys.readouterr().err
    assert not (tmp_path / "m.sasse").exists()


def test_empty_split_mixed_sizes_and_corrupt_images(scene, tmp_path, capsys):
    import shutil

    s = tmp_path / "s"
    shutil.copytree(scene, s)
    (s / "TrainSplit.txt").write_text("")
    assert main(["train", str(s), "-o", str(tmp_path / "a.sasse")]) == 2
    assert "the train split of s is empty" in capsys.readouterr().err
    (s / "TrainSplit.txt").write_bytes(b"sequence1\r\n")
    img = s / "seq-01" / "frame-000005.color.png"
    cv2.imwrite(str(img), np.zeros((100, 120, 3), np.uint8))
    assert main(["train", str(s), "-o", str(tmp_path / "a.sasse")]) == 2
    assert "mixed image sizes" in capsys.readouterr().err
    img.write_bytes(b"not a png")
    assert main(["train", str(s), "-o", str(tmp_path / "a.sasse")]) == 2
    assert "frame-000005.color.png: cannot read image: not a decodable image" in capsys.readouterr().err


def test_detect_format(scene, tmp_path):
    assert detect_format(scene) == "7scenes"
    (tmp_path / "dataset_train.txt").write_text("a\nb\nc\n")
    assert detect_format(tmp_path) == "cambridge"
    with pytest.raises(DatasetError, match="must be a .csv or .json"):
        detect_format(tmp_path / "dataset_train.txt")


def test_vo_and_relative_pose_files_parse_and_name_bad_lines(tmp_path):
    import numpy as np

    from sasse.datasets import DatasetError
    from sasse.pgo import read_relative_poses, read_vo

    (tmp_path / "vo.txt").write_text("# frame qw qx qy qz tx ty tz\n1 1 0 0 0 0.5 0 0\n\n2 1 0 0 0 0 0.25 0\n")
    vo = read_vo(tmp_path, 3)
    assert np.isnan(vo[0]).all()
    np.testing.assert_array_equal(vo[1:], [[1, 0, 0, 0, 0.5, 0, 0], [1, 0, 0, 0, 0, 0.25, 0]])
    rel = tmp_path / "rel.txt"
    rel.write_text("seq-01 1 1 0 0 0 0.5 0 0\nseq-02 4 1 0 0 0 0 0 2\n")
    got = read_relative_poses(rel)
    assert set(got) == {"seq-01", "seq-02"} and set(got["seq-02"]) == {4}
    np.testing.assert_array_equal(got["seq-02"][4], [1, 0, 0, 0, 0, 0, 2])
    (tmp_path / "vo.txt").write_text("1 1 0 0 0 x 0 0\n")
    with pytest.raises(DatasetError, match=r"vo.txt:1: not a number in '1 1 0 0 0 x 0 0'"):
        read_vo(tmp_path, 3)
    (tmp_path / "vo.txt").write_text("1 1 0 0 0 0 0\n")
    with pytest.raises(DatasetError, match=r"vo.txt:1: expected 'frame qw qx qy qz tx ty tz'"):
        read_vo(tmp_path, 3)
    rel.write_text("# c\nseq-01 1 1 0 0 0 0.5 0\n")
    with pytest.raises(DatasetError, match=r"rel.txt:2: expected 'sequence frame qw qx qy qz tx ty tz'"):
        read_relative_poses(rel)
    rel.write_text("seq-01 one 1 0 0 0 0.5 0 0\n")
    with pytest.raises(DatasetError, match=r"rel.txt:1: not a number"):
        read_relative_poses(rel)
