"""sasse.scale in this process (no cluster): the descriptor store, the out-of-core fit
against the in-memory one, the memory check, the STAT section, update and strip,
resumable extraction, and the error without the dask extra.

References: the in-memory SASSE.fit (scikit-learn KMeans / LinearSVC), numpy centred
products, sasse.features.extract (the existing serial extraction)."""
import re
import signal
import subprocess
import sys
import textwrap
import tracemalloc
from pathlib import Path

import numpy as np
import pytest

from sasse import model_io
from sasse.estimator import SASSE
from sasse.localizer import Localizer
from sasse.scale import MissingExtraError, require_dask
from sasse.scale.fit import fit_store
from sasse.scale.incremental import StatsSectionError, save_with_stats, stats_from_model, update
from sasse.scale.memory import InsufficientMemoryError, check_fit_memory, predict_memory
from sasse.scale.store import DescriptorStore, StoreError
from sasse.synthetic import make_scene

KW = dict(r=20, n_clusters=4, random_state=0, encoding="thermometer", precision=32)


@pytest.fixture(scope="module")
def data():
    sc = make_scene(1600, 400, d=64, n_regions=4, seed=3)
    return sc.X_train.astype(np.float32), sc.poses_train, sc.X_test.astype(np.float32), sc.poses_test


def make_store(root, X, P, shard=250):
    st = DescriptorStore.create(root, X.shape[1])
    for s in range(0, len(X), shard):
        st.append(X[s:s + shard], P[s:s + shard])
    return st


def assert_same_parts(a, b, tol=1e-8):
    assert len(a.parts_) == len(b.parts_)
    for p, q in zip(a.parts_, b.parts_):
        np.testing.assert_array_equal(p.columns, q.columns)
        for name in ("W", "c", "Z", "mu", "lo", "hi", "center", "mean_x"):
            np.testing.assert_allclose(getattr(p, name), getattr(q, name), rtol=0, atol=tol, err_msg=name)
        assert p.n_samples == q.n_samples


# ------------------------------------------------------------------ store
def test_store_round_trip_and_errors(tmp_path, data):
    X, P, _, _ = data
    st = make_store(tmp_path / "s", X, P, shard=333)
    again = DescriptorStore(tmp_path / "s")
    assert len(again) == len(X) and again.dim == X.shape[1]
    np.testing.assert_array_equal(again.descriptors(), X)
    np.testing.assert_array_equal(again.poses(), P)
    with pytest.raises(StoreError, match="manifest.json missing"):
        DescriptorStore(tmp_path / "nothing")
    with pytest.raises(StoreError, match="a descriptor store exists here"):
        DescriptorStore.create(tmp_path / "s", X.shape[1])
    with pytest.raises(ValueError, match=r"X must have shape \(n, 64\), got \(3, 5\)"):
        st.append(np.zeros((3, 5)), np.zeros((3, 7)))
    name = st.shards[1][0]
    (tmp_path / "s" / f"{name}.x.npy").write_bytes(b"\x93NUMPY garbage")
    with pytest.raises(StoreError, match=rf"{name}.x.npy: unreadable shard"):
        again.read(name)
    (tmp_path / "s" / "manifest.json").write_text('{"format": "other"}')
    with pytest.raises(StoreError, match="not a descriptor store manifest"):
        DescriptorStore(tmp_path / "s")


# ------------------------------------------------------------------ fit
@pytest.mark.slow
def test_store_fit_equals_in_memory_fit(tmp_path, data):
    """Same seed, the whole store as the partition's rows: the partition and the router
    are the in-memory ones (the k LinearSVCs trained one after the other are
    reproducible), every weight agrees to 1e-8 and the predictions to 1e-6."""
    X, P, Xte, _ = data
    ref = SASSE(**KW).fit(X, P)
    got = fit_store(make_store(tmp_path / "s", X, P), SASSE(**KW), router="svm")
    np.testing.assert_array_equal(got.train_parts_, ref.train_parts_)
    np.testing.assert_allclose(got.cluster_centers_, ref.cluster_centers_, atol=1e-6)
    assert_same_parts(got, ref)
    np.testing.assert_array_equal(got.router_, ref.router_)
    np.testing.assert_allclose(got.predict(Xte), ref.predict(Xte), rtol=0, atol=1e-6)


def test_statistics_reduction_matches_numpy(tmp_path, data):
    X, P, _, _ = data
    st = make_store(tmp_path / "s", X, P, shard=170)
    labels = np.arange(len(X)) % 3
    est = fit_store(st, SASSE(r=10, n_clusters=3, encoding="continuous", random_state=0), labels=labels,
                    router=np.zeros((2, X.shape[1] + 1)), keep_stats=True)
    from sasse.pose import as_poses

    Pc = as_poses(P)
    for j, s in enumerate(est.training_stats_.stats):
        Xj, Yj = X[labels == j].astype(np.float64), Pc[labels == j]
        Xc, Yc = Xj - Xj.mean(0), Yj - Yj.mean(0)
        assert s.n == Xj.shape[0]
        np.testing.assert_allclose(s.Sxx, Xc.T @ Xc, rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(s.Sxy, Xc.T @ Yc, rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(s.Syy, Yc.T @ Yc, rtol=1e-10, atol=1e-12)


@pytest.mark.slow
def test_sampled_partition_is_the_in_memory_one_and_finds_kmeans(tmp_path, data, monkeypatch):
    """Beyond PARTITION_SAMPLE rows, k-means and the router train on a seeded sample on
    both routes: the store fit equals the in-memory fit (the same sample rule), and on
    clustered descriptors (Gaussian blobs) the sampled partition is scikit-learn's
    KMeans on all rows (ARI, objective) and its router routes as a LinearSVC on all rows."""
    import sasse.estimator
    from sklearn.cluster import KMeans
    from sklearn.datasets import make_blobs
    from sklearn.metrics import adjusted_rand_score
    from sklearn.multiclass import OneVsRestClassifier
    from sklearn.svm import LinearSVC

    _, P, _, _ = data
    X = make_blobs(len(P), n_features=64, centers=4, cluster_std=4.0, random_state=0)[0].astype(np.float32)
    st = make_store(tmp_path / "s", X, P)
    monkeypatch.setattr(sasse.estimator, "PARTITION_SAMPLE", 300)
    got = fit_store(st, SASSE(**KW))
    ref = SASSE(**KW).fit(X, P)
    np.testing.assert_array_equal(got.train_parts_, ref.train_parts_)
    np.testing.assert_array_equal(got.router_, ref.router_)
    np.testing.assert_allclose(got.predict(X[:200]), ref.predict(X[:200]), rtol=0, atol=1e-6)

    def inertia(lab):
        return sum(((X[lab == j] - X[lab == j].mean(0)) ** 2).sum() for j in range(4))
    km = KMeans(4, n_init="auto", random_state=0).fit(X).labels_
    assert adjusted_rand_score(km, got.train_parts_) > 0.95
    assert inertia(got.train_parts_) < 1.01 * inertia(km)
    full = OneVsRestClassifier(LinearSVC(dual=True, max_iter=20000, random_state=0)).fit(X, got.train_parts_)
    assert (full.predict(X) == got.route(X)).mean() > 0.97


def test_bad_options(tmp_path, data):
    X, P, _, _ = data
    st = make_store(tmp_path / "s", X, P)
    with pytest.raises(ValueError, match=r"router must be one of \('svm',\), got 'sgd'"):
        fit_store(st, SASSE(**KW), router="sgd")
    with pytest.raises(ValueError, match=r"router must have shape \(3, 65\), got \(2, 65\)"):
        fit_store(st, SASSE(**KW), router=np.zeros((2, 65)))
    with pytest.raises(ValueError, match=r"labels must be \(1600,\) integers in \[0, 4\)"):
        fit_store(st, SASSE(**KW), labels=np.full(1600, 4))


# ------------------------------------------------------------------ memory
def test_memory_check_refuses_an_impossible_fit_before_allocating(tmp_path):
    """d = 200,000 and k = 4: 320 GB of X^T X a part.  Refused at once, in memory and
    out of core, having allocated nothing of that size."""
    d = 200_000
    X = np.zeros((40, d), np.float32)
    P = np.tile([1.0, 0, 0, 0, 0, 0, 0], (40, 1))
    tracemalloc.start()
    with pytest.raises(InsufficientMemoryError, match=r"reduce d to at most [\d,]+ \(e\.g\. PCA") as e:
        SASSE(r=5, n_clusters=4).fit(X, P)
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    assert peak < 64 * 2**20
    assert e.value.d == d and e.value.k == 4 and e.value.where == "this process"
    assert e.value.needed > 4 * 8 * d * d > e.value.available > 0
    assert 0 < e.value.d_max < d
    st = DescriptorStore.create(tmp_path / "big", d)
    st.append(X, P)
    tracemalloc.start()
    with pytest.raises(InsufficientMemoryError, match=r"X\^T X alone is 298.02 GiB a part"):
        fit_store(st, SASSE(r=5, n_clusters=4))
    assert tracemalloc.get_traced_memory()[1] < 64 * 2**20
    tracemalloc.stop()


def test_memory_prediction_terms():
    p = predict_memory(1024, 4, 224, 8192, split_every=4)
    S = 8 * (1024**2 + 1024 * 224 + 224**2 + 1024 + 224)
    assert p.stats_bytes == S
    assert p.task_bytes == max(5 * S + 8192 * (20 * 1024 + 24 * 224), 5 * 4 * S)
    assert check_fit_memory(d=1024, k=4, L=224, chunk_rows=8192) == p


# ------------------------------------------------------------------ STAT, update, strip
@pytest.mark.slow
def test_update_equals_full_refit_on_the_union(tmp_path, data):
    """Old frames fitted with statistics kept; new frames added by `update`: equal (1e-8)
    to the fit on the union with the same partition (stored centres) and router."""
    X, P, Xte, _ = data
    for enc in ("ieee", "thermometer"):
        kw = dict(KW, encoding=enc, precision=16 if enc == "ieee" else 32)
        old = make_store(tmp_path / f"old-{enc}", X[:1100], P[:1100])
        a = fit_store(old, SASSE(**kw), keep_stats=True)
        model = save_with_stats(Localizer(a), tmp_path / f"m-{enc}.sasse")
        # new frames: those inside their part's range (thermometer keeps the range fixed)
        cen = a.training_stats_.centers
        lab = np.argmin(((X[1100:, None, :].astype(np.float64) - cen[None]) ** 2).sum(-1), axis=1)
        inside = np.array([np.all((P[1100 + i] >= a.parts_[j].lo) & (P[1100 + i] <= a.parts_[j].hi))
                           for i, j in enumerate(lab)])
        Xn, Pn = X[1100:][inside], P[1100:][inside]
        make_store(tmp_path / f"new-{enc}", Xn, Pn, shard=120)
        res = update(model, tmp_path / f"new-{enc}", tmp_path / f"m2-{enc}.sasse")
        assert res["added"] == len(Xn) and res["clamped"] == 0
        union = make_store(tmp_path / f"union-{enc}", np.r_[X[:1100], Xn], np.r_[P[:1100], Pn])
        ref = fit_store(union, SASSE(**kw), labels=np.r_[a.train_parts_, lab[inside]], router=a.router_)
        assert_same_parts(res["estimator"], ref)
        core = model_io.load(tmp_path / f"m2-{enc}.sasse")
        np.testing.assert_array_equal(core.predict_batch(Xte), ref.core_model("float16").predict_batch(Xte))
        again = stats_from_model(core)
        assert [s.n for s in again.stats] == [p.n_samples for p in ref.parts_]


def test_update_clamps_out_of_range_poses_for_range_encodings(tmp_path, data):
    X, P, _, _ = data
    a = fit_store(make_store(tmp_path / "old", X[:800], P[:800]), SASSE(**KW), keep_stats=True)
    model = save_with_stats(Localizer(a), tmp_path / "m.sasse")
    Pn = P[800:1000].copy()
    Pn[:5, 4] = 100.0                                      # far outside every part's range
    make_store(tmp_path / "new", X[800:1000], Pn)
    res = update(model, tmp_path / "new")
    assert res["clamped"] >= 5
    for p, q in zip(a.parts_, res["estimator"].parts_):
        np.testing.assert_array_equal(p.lo, q.lo)
        np.testing.assert_array_equal(p.hi, q.hi)


def test_strip_and_storage_report(tmp_path, data, capsys):
    from sasse.cli import main

    X, P, Xte, _ = data
    a = fit_store(make_store(tmp_path / "s", X, P), SASSE(**KW), keep_stats=True)
    m = save_with_stats(Localizer(a), tmp_path / "m.sasse")
    assert main(["info", str(m)]) == 0
    out = capsys.readouterr().out
    assert "training statistics (STAT)" in out and "not needed to localize" in out
    before = model_io.describe(m)
    assert main(["strip", str(m), "-o", str(tmp_path / "s.sasse")]) == 0
    after = model_io.describe(tmp_path / "s.sasse")
    assert "STAT" in before["extra_sections"] and after["extra_sections"] == {}
    assert after["file_bytes"] == before["file_bytes"] - 16 - before["extra_sections"]["STAT"] - \
        (-before["extra_sections"]["STAT"] % 8)
    np.testing.assert_array_equal(model_io.load(m).predict_batch(Xte),
                                  model_io.load(tmp_path / "s.sasse").predict_batch(Xte))
    with pytest.raises(StatsSectionError, match="has no training statistics"):
        update(tmp_path / "s.sasse", tmp_path / "s")
    assert main(["update", str(tmp_path / "s.sasse"), str(tmp_path / "s")]) == 2
    assert "has no training statistics" in capsys.readouterr().err


def test_damaged_stat_section_is_named(tmp_path, data):
    """A damaged STAT section is refused by the C++ reader at load, naming the section,
    the field and the absolute byte offset (the file's sections found with struct)."""
    import struct
    import zlib

    import sasse

    X, P, _, _ = data
    a = fit_store(make_store(tmp_path / "s", X, P), SASSE(**KW), keep_stats=True)
    m = save_with_stats(Localizer(a), tmp_path / "m.sasse")
    data_ = bytearray(m.read_bytes())
    off = 64
    while data_[off:off + 4] != b"STAT":
        off += 16 + struct.unpack_from("<Q", data_, off + 8)[0] + (-struct.unpack_from("<Q", data_, off + 8)[0] % 8)
    body = off + 16

    def refix(b):
        struct.pack_into("<I", b, 40, zlib.crc32(bytes(b[64:])))
        struct.pack_into("<I", b, 60, zlib.crc32(bytes(b[:60])))
        return bytes(b)

    bad = bytearray(data_)
    bad[body] = 2
    with pytest.raises(sasse.FormatError, match=rf"byte {body}: 'STAT' section: version: expected 1 <= version <= 1, "
                                                r"found 2"):
        model_io._core.Model.from_bytes(refix(bad), "m")
    J = struct.unpack_from("<Q", data_, body + 8)[0]
    bad = bytearray(data_)
    bad[body + 16 + J - 1:body + 16 + J] = b"]"             # the JSON object's closing brace
    with pytest.raises(sasse.FormatError, match=rf"byte {body + 16 + J - 1}: 'STAT' section: JSON header: expected "
                                                r"a JSON object"):
        model_io._core.Model.from_bytes(refix(bad), "m")
    with pytest.raises(StatsSectionError, match="has no training statistics"):
        stats_from_model(model_io._core.Model.from_bytes(model_io.encode_model(a.export_arrays("float16")), "x"))


# ------------------------------------------------------------------ extraction
@pytest.fixture(scope="module")
def images(tmp_path_factory):
    from sasse.synthetic import textured_canvas, write_crops

    paths = write_crops(tmp_path_factory.mktemp("imgs"), textured_canvas(0))
    rng = np.random.default_rng(0)
    poses = np.c_[np.ones(12), np.zeros((12, 3)), rng.normal(size=(12, 3))]
    return paths, poses


@pytest.fixture(scope="module")
def descriptor():
    from sasse.features import VLAD, ImageDescriptor, LocalFeatures
    from sasse.synthetic import sift_like_locals

    return ImageDescriptor(LocalFeatures("sift", 100), VLAD().set_codebook(sift_like_locals(10, 0)[1]))


@pytest.mark.slow
def test_killed_extraction_resumes_with_the_same_descriptors(tmp_path, images, descriptor, monkeypatch):
    """A run killed by SIGKILL after three shards, then resumed: only the other shards
    are computed, and the store equals the plain serial extraction."""
    import pickle

    from sasse.features import extract
    from sasse.scale import extract as sx

    paths, poses = images
    ref = extract(paths, descriptor, progress=False).stacked()
    (tmp_path / "job.pkl").write_bytes(pickle.dumps((paths, poses, descriptor)))
    script = textwrap.dedent(f"""
        import os, pickle, signal
        from sasse.scale import extract as sx
        paths, poses, desc = pickle.loads(open({str(tmp_path / 'job.pkl')!r}, 'rb').read())
        done, real = [], sx._extract_shard
        def shard(*a):
            done.append(real(*a))
            if len(done) == 3:
                os.kill(os.getpid(), signal.SIGKILL)
            return done[-1]
        sx._extract_shard = shard
        sx.extract_to_store(paths, poses, desc, {str(tmp_path / 'store')!r}, shard_size=2, progress=False)
    """)
    proc = subprocess.run([sys.executable, "-c", script], capture_output=True)
    assert proc.returncode == -signal.SIGKILL, proc.stderr.decode()
    finished = sorted((tmp_path / "store").glob("*.keys.json"))
    assert len(finished) == 3
    stamps = {p: p.stat().st_mtime_ns for p in (tmp_path / "store").glob("*.npy")}
    calls = []
    real = sx._extract_shard
    monkeypatch.setattr(sx, "_extract_shard", lambda *a: calls.append(a[3]) or real(*a))
    st = sx.extract_to_store(paths, poses, descriptor, tmp_path / "store", shard_size=2, progress=False)
    assert len(calls) == 3 and not {f"{c}.keys.json" for c in calls} & {p.name for p in finished}
    assert all(p.stat().st_mtime_ns == t for p, t in stamps.items())
    np.testing.assert_array_equal(st.descriptors(), ref)
    np.testing.assert_array_equal(DescriptorStore(tmp_path / "store").poses(), poses)


def test_interrupted_extraction_resumes(tmp_path, images, descriptor, monkeypatch):
    """Ctrl-C (KeyboardInterrupt) in the middle: finished shards stay, the rest resume."""
    from sasse.features import extract
    from sasse.scale.extract import extract_to_store

    paths, poses = images
    ref = extract(paths, descriptor, progress=False).stacked()
    seen = []
    real = type(descriptor).compute

    def compute(self, im):
        seen.append(im)
        if len(seen) == 7:
            raise KeyboardInterrupt
        return real(self, im)
    monkeypatch.setattr(type(descriptor), "compute", compute)
    with pytest.raises(KeyboardInterrupt):
        extract_to_store(paths, poses, descriptor, tmp_path / "st", shard_size=3, progress=False)
    assert len(list((tmp_path / "st").glob("*.keys.json"))) == 2
    seen.clear()
    st = extract_to_store(paths, poses, descriptor, tmp_path / "st", shard_size=3, progress=False)
    assert seen == paths[6:]
    np.testing.assert_array_equal(st.descriptors(), ref)


# ------------------------------------------------------------------ without the extra
def test_without_the_dask_extra_the_error_names_it(tmp_path, data, monkeypatch, capsys):
    from sasse.scale.workflow import connect

    X, P, _, _ = data
    st = make_store(tmp_path / "s", X, P)
    monkeypatch.setitem(sys.modules, "distributed", None)
    with pytest.raises(MissingExtraError, match=r"pip install 'sasse\[dask\]'"):
        require_dask()
    with pytest.raises(MissingExtraError, match=r"sasse\[dask\]"):
        fit_store(st, SASSE(**KW), client=object())
    with pytest.raises(MissingExtraError, match=r"sasse\[dask\]"):
        with connect("local"):
            pass
    assert fit_store(st, SASSE(**KW), client=None).parts_        # in-process needs no Dask
    from sasse.cli import main

    assert main(["update", str(tmp_path / "m.sasse"), str(tmp_path / "s"), "--scheduler", "local"]) == 2
    assert "sasse update: error: this needs Dask" in capsys.readouterr().err


# ------------------------------------------------------------------ CLI
@pytest.mark.slow
def test_cli_train_keep_stats_update_strip(tmp_path, capsys):
    """train --keep-stats through the store in this process, update with the same
    frames (doubling every part), strip; a bad scheduler name is a one-line error."""
    from sasse.cli import main
    from sasse.datasets.render import render_dataset

    scene = tmp_path / "scene"
    render_dataset(scene, n_sequences=2, frames_per_sequence=30, seed=2, depth=False)
    m = tmp_path / "m.sasse"
    assert main(["train", "--landmarks", "none", str(scene), "-o", str(m), "--descriptor", "vlad-orb", "--clusters", "1",
                 "--scheduler", "none", "--keep-stats", "-q"]) == 0
    assert "descriptors in" in capsys.readouterr().out
    n0 = stats_from_model(model_io.load(m)).stats[0].n
    assert n0 == 30
    assert main(["update", str(m), str(scene), "-o", str(tmp_path / "u.sasse"), "-q"]) == 0   # images
    assert "added 30 frames, 60 in all" in capsys.readouterr().out
    assert stats_from_model(model_io.load(tmp_path / "u.sasse")).stats[0].n == 60
    assert main(["strip", str(tmp_path / "u.sasse")]) == 0
    assert "STAT" not in model_io.describe(tmp_path / "u.sasse")["extra_sections"]
    # an existing -o file is replaced only with --force (update and strip alike)
    keep = tmp_path / "keep.sasse"
    keep.write_bytes(b"mine")
    capsys.readouterr()
    assert main(["strip", str(m), "-o", str(keep)]) == 2
    assert main(["update", str(m), str(scene), "-o", str(keep), "-q"]) == 2
    assert capsys.readouterr().err.count(f"{keep} exists; pass --force to overwrite it") == 2
    assert keep.read_bytes() == b"mine"
    assert main(["strip", str(m), "-o", str(keep), "--force"]) == 0
    assert "STAT" not in model_io.describe(keep)["extra_sections"]
    assert main(["train", str(scene), "-o", str(tmp_path / "x.sasse"), "--scheduler", "udp:/x"]) == 2
    assert "scheduler must be auto, none, local or an address" in capsys.readouterr().err
    # the store train wrote passes update's checks: same scene, same descriptor parameters
    # read back from the model file (codebook SHA-256 included)
    assert main(["update", str(m), f"{m}.store", "-o", str(tmp_path / "u2.sasse"), "-q"]) == 0
    assert "added 30 frames, 60 in all" in capsys.readouterr().out
    # a dataset folder of another scene (here: the same images under another name) is
    # refused before its extraction
    import shutil

    shutil.copytree(scene, tmp_path / "elsewhere")
    shutil.rmtree(f"{m}.update.store")
    assert main(["update", str(m), str(tmp_path / "elsewhere"), "-o", str(tmp_path / "u3.sasse"), "-q"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "frames of the scene 'elsewhere', the model was trained on 'scene'" in err, err
    assert not (tmp_path / "u3.sasse").exists() and not Path(f"{m}.update.store").exists()


def test_pose_summary_merge_equals_the_whole(data):
    """Merged pose summaries give the union's range and the chordal mean of
    sasse.pose.mean_rotation (numpy eigh on the stacked quaternions)."""
    from sasse.pose import as_poses, mean_rotation
    from sasse.stats import PoseSummary

    P = as_poses(data[1])
    m = PoseSummary.from_poses(P[:700]).merge(PoseSummary.from_poses(P[700:]))
    np.testing.assert_array_equal(m.lo, P.min(0))
    np.testing.assert_array_equal(m.hi, P.max(0))
    c = m.center()
    q = np.clip(mean_rotation(P[:, :4]), P[:, :4].min(0), P[:, :4].max(0))
    np.testing.assert_allclose(c[:4], q / np.linalg.norm(q), atol=1e-12)
    np.testing.assert_allclose(c[4:], P[:, 4:].mean(0), atol=1e-12)
    with pytest.raises(ValueError, match="empty part has no centre"):
        PoseSummary().center()


# ------------------------------------------------------------------ update refuses foreign frames
def _md5(path):
    import hashlib

    from pathlib import Path

    return hashlib.md5(Path(path).read_bytes()).hexdigest()


def _vlad_descriptor(seed, kind="sift"):
    from sasse.features import VLAD, ImageDescriptor, LocalFeatures
    from sasse.synthetic import sift_like_locals

    codebook = sift_like_locals(4, seed, n_centres=2)[1]
    if kind == "orb":
        codebook = codebook[:, :32]
    return ImageDescriptor(LocalFeatures(kind, 100), VLAD(n_clusters=2).set_codebook(codebook))


def test_update_refuses_another_scene_another_codebook_and_a_landmark_map(tmp_path, capsys):
    """The model's META dataset against the store manifest's dataset; the store's
    descriptor parameters (fitted_sha256: SHA-256 of the descriptor section) against
    the model's own descriptor (reference: hashlib over the VLAD section the model file
    holds); a store for a model with a landmark map (no local features to map).  Each refusal is one CLI line, exit 2,
    the model file unchanged (md5); --force merges (the map kept as it was)."""
    import hashlib
    import json

    from sasse.cli import main
    from sasse.scale.incremental import ForeignFramesError

    desc = _vlad_descriptor(0)
    rng = np.random.default_rng(0)
    X = rng.random((300, desc.dim)).astype(np.float32)
    P = make_scene(300, 10, d=8, seed=4).poses_train
    kw = dict(r=10, n_clusters=1, random_state=0)
    old = DescriptorStore.create(tmp_path / "old", desc.dim, params=desc.params(), dataset="sceneA")
    old.append(X[:200], P[:200])
    a = fit_store(old, SASSE(**kw), keep_stats=True)
    model = save_with_stats(Localizer(a, desc), tmp_path / "m.sasse", dataset="sceneA")
    loaded = Localizer.load(model)
    section = model_io.load(model).extra_sections["VLAD"]
    assert loaded.descriptor.params()["fitted_sha256"] == hashlib.sha256(bytes(section)).hexdigest()
    before = _md5(model)

    def store(name, params, dataset):
        st = DescriptorStore.create(tmp_path / name, desc.dim, params=params, dataset=dataset)
        st.append(X[200:], P[200:])
        assert json.loads((tmp_path / name / "manifest.json").read_text())["dataset"] == dataset
        return tmp_path / name

    cases = [
        (store("other-scene", desc.params(), "sceneB"), r"frames of the scene 'sceneB', the model was trained on "
                                                        r"'sceneA'"),
        (store("other-codebook", _vlad_descriptor(1).params(), "sceneA"),
         r"descriptors made with another codebook [0-9a-f]{12}, the model's is "
         + loaded.descriptor.params()["fitted_sha256"][:12] + r" \(SHA-256 of its descriptor section\)"),
        (store("other-descriptor", _vlad_descriptor(0, "orb").params(), "sceneA"),
         r"descriptors made with another descriptor: local \{.*\"kind\": \"orb\".*\}, the model's \{.*\"kind\": "
         r"\"sift\""),
        (store("no-params", None, "sceneA"), r"the store records no descriptor parameters"),
    ]
    for path, pattern in cases:
        with pytest.raises(ForeignFramesError, match=pattern + r".*pass --force to merge anyway\)$") as e:
            update(model, path)
        assert e.value.path == str(path)
        assert main(["update", str(model), str(path), "-q"]) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and re.search(pattern, err) and err.startswith("sasse update: error: "), err
        assert _md5(model) == before                      # the model is not replaced
    same = store("same", desc.params(), "sceneA")
    assert update(model, same, tmp_path / "ok.sasse")["added"] == 100          # the same source merges
    assert update(model, cases[0][0], tmp_path / "forced.sasse", force=True)["total"] == 300
    assert stats_from_model(model_io.load(tmp_path / "forced.sasse")).stats[0].n == 300

    # a landmark map: refused, and kept as it was with --force
    from sasse.landmarks.mapfile import LandmarkMapData
    from sasse.landmarks.pq import encode_pq, train_pq

    D = rng.normal(size=(50, 16)).astype(np.float32)
    C = train_pq(D, 4, 4)
    lm = LandmarkMapData.from_arrays(rng.uniform(-3, 3, (50, 3)), encode_pq(C, D), C,
                                     {"fx": 525.0, "fy": 525.0, "cx": 319.5, "cy": 239.5, "width": 640,
                                      "height": 480})
    with_map = Localizer(a, desc)
    with_map.set_landmarks(lm)
    mapped = save_with_stats(with_map, tmp_path / "map.sasse", dataset="sceneA")
    kept = _md5(mapped)
    from sasse.scale.incremental import MapUpdateError

    with pytest.raises(MapUpdateError, match=r"a descriptor store holds global descriptors only, no local features, "
                                             r"so the model's landmark map \(50 landmarks\) cannot take its frames"):
        update(mapped, same)
    assert _md5(mapped) == kept
    update(mapped, same, force=True)
    back = Localizer.load(mapped).landmarks
    np.testing.assert_array_equal(back.codes, lm.codes)
    np.testing.assert_array_equal(back.positions, lm.positions)
