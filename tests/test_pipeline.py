"""One training pipeline: `sasse train` gives the same model on every route.

The in-memory route (``--scheduler none``) against the out-of-core one through a
descriptor store, in this process (``--keep-stats``), on a LocalCluster
(``--scheduler local``) and on a scheduler reached by its tcp address.  Reference: the
in-memory model's predictions, compared with numpy on the same descriptors (sign-canonical
quaternions, metres), and the options each route refuses (one line, exit 2, no file)."""
from pathlib import Path

import distributed            # the sasse[dask] extra is part of the test extra: no skip
import numpy as np
import pytest

from sasse import model_io
from sasse.cli import main

#: One worker runs this module: the rendered scene and the in-memory model are built once.
pytestmark = pytest.mark.xdist_group("pipeline")

#: A dataset folder for the refusals, which come before the dataset is read (no rendering).
STAIRS = Path(__file__).parent / "data" / "7scenes_stairs_sample"
#: One fixed configuration, the same on every route.
FIXED = ["--descriptor", "vlad-orb", "--r", "20", "--clusters", "2", "--rotation", "quaternion", "-q"]


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    from sasse.datasets.render import render_dataset

    root = tmp_path_factory.mktemp("pipeline") / "scene"
    render_dataset(root, n_sequences=3, frames_per_sequence=30, seed=2, depth=True)   # 60 training frames
    return root


@pytest.fixture(scope="module")
def in_memory(scene, tmp_path_factory):
    out = tmp_path_factory.mktemp("none") / "none.sasse"
    assert main(["train", "--landmarks", "none", str(scene), "-o", str(out), "--scheduler", "none", *FIXED]) == 0
    return out


def canonical(P):
    P = np.array(P, dtype=np.float64)
    P[:, :4] *= np.where(P[:, :1] < 0, -1.0, 1.0)
    return P


def assert_same_predictions(a_path, b_path):
    a, b = model_io.load(a_path), model_io.load(b_path)
    assert a.dim == b.dim
    rng = np.random.default_rng(0)
    X = np.abs(rng.standard_normal((200, a.dim))).astype(np.float32)
    X /= np.linalg.norm(X, axis=1, keepdims=True)
    pa, pb = canonical(a.predict_batch(X)), canonical(b.predict_batch(X))
    assert np.abs(pa - pb).max() <= 1e-6, np.abs(pa - pb).max()
    # the descriptor (codebook) is the same too, so an image gives the same prior
    assert a.descriptor_kind == b.descriptor_kind


@pytest.mark.slow
def test_keep_stats_in_this_process_equals_in_memory(scene, in_memory, tmp_path, capsys):
    out = tmp_path / "store.sasse"
    assert main(["train", "--landmarks", "none", str(scene), "-o", str(out), "--scheduler", "none", "--keep-stats", *FIXED]) == 0
    assert "descriptors in" in capsys.readouterr().out
    assert_same_predictions(in_memory, out)


@pytest.mark.slow
def test_local_cluster_equals_in_memory(scene, in_memory, tmp_path, capsys):
    out = tmp_path / "local.sasse"
    assert main(["train", "--landmarks", "none", str(scene), "-o", str(out), "--scheduler", "local", *FIXED]) == 0
    assert_same_predictions(in_memory, out)


@pytest.mark.slow
def test_tcp_scheduler_equals_in_memory(scene, in_memory, tmp_path, capsys):
    # memory_limit=0: the workers are threads of this test process, whose RSS (every
    # earlier test of this xdist worker) a limit would measure, pausing them at 80 %
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=False, protocol="tcp://",
                                  host="127.0.0.1", dashboard_address=":0", memory_limit=0) as cluster:
        out = tmp_path / "tcp.sasse"
        assert main(["train", "--landmarks", "none", str(scene), "-o", str(out), "--scheduler", cluster.scheduler_address,
                     "--store", str(tmp_path / "tcp.store"), *FIXED]) == 0
    assert_same_predictions(in_memory, out)


@pytest.mark.slow
def test_the_store_route_builds_the_same_landmark_map(scene, tmp_path, capsys):
    """--landmarks on the out-of-core route: the map is built from the training images as
    the in-memory route builds it (section bytes equal), and kept with --keep-stats."""
    from sasse.localizer import Localizer

    cfg = ["--r", "20", "--clusters", "2", "--rotation", "quaternion", "--landmarks", "depth", "-q"]
    a, b = tmp_path / "a.sasse", tmp_path / "b.sasse"
    assert main(["train", str(scene), "-o", str(a), "--scheduler", "none", *cfg]) == 0
    assert main(["train", str(scene), "-o", str(b), "--scheduler", "none", "--keep-stats", *cfg]) == 0
    la, lb = Localizer.load(a), Localizer.load(b)
    # the query's candidate mode and acceptance, chosen on validation, are the same too
    ma, mb = la.core.metadata, lb.core.metadata
    assert "acceptance" in ma["map_search"] and ma["map_search"] == mb["map_search"]
    assert ma["landmark_source"] == mb["landmark_source"] == {"source": "depth", "reason": "asked for "
                                                                                        "(landmarks='depth')"}
    assert la.landmarks is not None and lb.landmarks is not None and len(la.landmarks) > 0
    assert [(t, bytes(body)) for t, body, *_ in la.landmarks.sections()] == \
        [(t, bytes(body)) for t, body, *_ in lb.landmarks.sections()]
    assert "STAT" in model_io.describe(b)["extra_sections"]
    # the pool the map was selected from is kept for `sasse update` (LMPL), on the frames
    # and at the count the map search chose
    from sasse.scale.incremental import pool_from_model

    (P, D, F, raw, C), kept = pool_from_model(model_io.load(b))
    assert kept["n_frames"] == 60 and kept["n_landmarks"] >= len(lb.landmarks) and kept["source"] == "depth"
    assert (kept["pq_m"], kept["pq_bits"]) == tuple(mb["map_search"]["pq"]) and len(P) >= len(lb.landmarks)
    assert kept["map_bytes"] == mb["map_search"]["budget_bytes"] >= model_io.sections_bytes(lb.landmarks.sections())
    assert "LMPL" not in model_io.describe(a)["extra_sections"]
    assert_same_predictions(a, b)


@pytest.mark.parametrize("extra, pattern", [
    ([], r"no configuration: the out-of-core route .* does not run the selection; give --paper or "
         r"--encoding/--precision/--r/--clusters/--rotation, or --scheduler none"),
    (["--r", "20", "--budget", "64KB"], r"--budget: the out-of-core route .* does not run the selection"),
    (["--r", "20", "--report", "REPORT"], r"--report: the out-of-core route .* does not run the selection"),
    (["--r", "20", "--vlad-sizes", "8"], r"--vlad-sizes: the out-of-core route .* does not run the selection"),
    (["--r", "20", "--cache", "CACHE"], r"--cache: the out-of-core route .* keeps its descriptors in its store"),
    (["--r", "20", "--landmarks", "none", "--map-budget", "64KB"],
     r"--map-budget needs a landmark map: leave out --landmarks none"),
    (["--r", "20", "--features", "FEATURES"], r"--features: the out-of-core route .* trains on the dataset's "
                                              r"images; leave out --scheduler, --store and --keep-stats"),
], ids=["no-configuration", "budget", "report", "vlad-sizes", "cache", "map-budget", "features"])
@pytest.mark.parametrize("route", [["--keep-stats"], ["--store", "STORE"], ["--scheduler", "local"]],
                         ids=["keep-stats", "store", "local"])
def test_an_option_the_store_route_cannot_honour_is_refused(tmp_path, capsys, extra, pattern, route):
    import re

    out = tmp_path / "m.sasse"
    sub = {"REPORT": str(tmp_path / "r.csv"), "CACHE": str(tmp_path / "cache"), "STORE": str(tmp_path / "st"),
           "FEATURES": str(tmp_path / "f.h5")}
    args = [sub.get(a, a) for a in ["train", str(STAIRS), "-o", str(out), *route, *extra]]
    assert main(args) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and re.search(pattern, err), err
    assert list(tmp_path.iterdir()) == []          # no model, no store, no cluster output


def test_the_default_command_above_the_auto_threshold_names_what_to_give(tmp_path, capsys, monkeypatch):
    """`sasse train DATA -o m.sasse` with no option: above the threshold --scheduler auto
    takes the out-of-core route, which does not select; one line says so and what to give
    (before: a silently different, fixed model)."""
    import sasse.scale.workflow

    monkeypatch.setattr(sasse.scale.workflow, "LOCAL_THRESHOLD_IMAGES", 1)
    assert main(["train", str(STAIRS), "-o", str(tmp_path / "m.sasse"), "-q"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "no configuration: --scheduler auto above 1 training images (the out-of-core " \
        "route) trains a fixed configuration and does not run the selection; give --paper or " \
        "--encoding/--precision/--r/--clusters/--rotation, or --scheduler none to select in memory" in err, err
    assert list(tmp_path.iterdir()) == []
