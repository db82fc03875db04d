"""sasse.scale on a Dask LocalCluster with 2 workers (threads in this process: fast).

Reference: the in-memory SASSE.fit and sasse.features.extract."""
import distributed            # the sasse[dask] extra is part of the test extra: no skip
import numpy as np
import pytest

from sasse.estimator import SASSE
from sasse.scale.fit import fit_store
from sasse.scale.memory import InsufficientMemoryError, check_fit_memory
from sasse.scale.store import DescriptorStore
from sasse.synthetic import make_scene

KW = dict(r=20, n_clusters=4, random_state=0, encoding="thermometer", precision=32)


@pytest.fixture(scope="module")
def client():
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=False, dashboard_address=":0",
                                  memory_limit="1GiB") as cluster, distributed.Client(cluster) as c:
        yield c


@pytest.fixture(scope="module")
def data():
    sc = make_scene(1600, 400, d=64, n_regions=4, seed=3)
    return sc.X_train.astype(np.float32), sc.poses_train, sc.X_test.astype(np.float32)


def test_local_cluster_fit_equals_in_memory_fit(tmp_path, data, client):
    X, P, Xte = data
    st = DescriptorStore.create(tmp_path / "s", X.shape[1])
    for s in range(0, len(X), 150):                     # 11 shards: a tree of depth 2 at split_every 4
        st.append(X[s:s + 150], P[s:s + 150])
    ref = SASSE(**KW).fit(X, P)
    got = fit_store(st, SASSE(**KW), client=client, router=ref.router_, split_every=4)
    np.testing.assert_array_equal(got.train_parts_, ref.train_parts_)
    for p, q in zip(got.parts_, ref.parts_):
        np.testing.assert_array_equal(p.columns, q.columns)
        for name in ("W", "c", "Z", "mu", "lo", "hi", "center"):
            np.testing.assert_allclose(getattr(p, name), getattr(q, name), rtol=0, atol=1e-8, err_msg=name)
    np.testing.assert_array_equal(got.predict(Xte), ref.predict(Xte))
    # the streamed router on the cluster, as a check that the Dask paths all run
    sgd = fit_store(st, SASSE(**KW), client=client, partition="minibatch", router="sgd", router_epochs=1)
    assert (sgd.route(Xte) >= 0).all() and len(sgd.parts_) == 4


def test_worker_memory_is_checked(client):
    """Workers of 1 GiB cannot hold k = 4 parts of d = 8,192 (512 MiB of X^T X each)."""
    with pytest.raises(InsufficientMemoryError, match=r"on worker .* \(1 threads\)") as e:
        check_fit_memory(d=8192, k=4, L=224, chunk_rows=1000, client=client)
    assert e.value.where.startswith("worker ") and 0 < e.value.d_max < 8192
    assert check_fit_memory(d=64, k=4, L=224, chunk_rows=1000, client=client).task_bytes < 2**30


def test_extraction_on_the_cluster_equals_serial(tmp_path, client):
    from sasse.features import VLAD, ImageDescriptor, LocalFeatures, extract
    from sasse.scale.extract import extract_to_store
    from sasse.synthetic import sift_like_locals

    from sasse.synthetic import textured_canvas, write_crops

    paths = write_crops(tmp_path, textured_canvas(1), n=8, dx=25, dy=12)
    poses = np.c_[np.ones(8), np.zeros((8, 6))]
    desc = ImageDescriptor(LocalFeatures("sift", 100), VLAD().set_codebook(sift_like_locals(10, 0)[1]))
    st = extract_to_store(paths, poses, desc, tmp_path / "st", client=client, shard_size=3, progress=False)
    np.testing.assert_array_equal(st.descriptors(), extract(paths, desc, progress=False).stacked())
    assert [r for _, r in st.shards] == [3, 3, 2]


def test_cli_train_on_a_scheduler_address_equals_the_in_process_train(tmp_path, capsys):
    """`sasse train --scheduler tcp://HOST:PORT`: a scheduler reached by its address (on
    loopback, with its workers in this process) trains the same model as `--scheduler none`."""
    from sasse import model_io
    from sasse.cli import main
    from sasse.datasets.render import render_dataset

    scene = tmp_path / "scene"
    render_dataset(scene, n_sequences=2, frames_per_sequence=30, seed=2)
    common = ["--descriptor", "vlad-orb", "--clusters", "1", "--keep-stats", "-q"]
    assert main(["train", str(scene), "-o", str(tmp_path / "none.sasse"), "--scheduler", "none", *common]) == 0
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=False, protocol="tcp://",
                                  host="127.0.0.1", dashboard_address=":0", memory_limit="1GiB") as cluster:
        address = cluster.scheduler_address
        assert address.startswith("tcp://127.0.0.1:")
        assert main(["train", str(scene), "-o", str(tmp_path / "tcp.sasse"), "--scheduler", address,
                     "--store", str(tmp_path / "tcp.store"), *common]) == 0
    capsys.readouterr()
    X = np.random.default_rng(0).standard_normal((20, model_io.load(tmp_path / "none.sasse").dim)).astype(np.float32)
    a = model_io.load(tmp_path / "none.sasse").predict_batch(X)
    b = model_io.load(tmp_path / "tcp.sasse").predict_batch(X)
    np.testing.assert_allclose(a, b, atol=1e-5)
