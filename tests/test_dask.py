"""sasse.scale on a Dask LocalCluster with 2 workers (threads in this process: fast).

Reference: the in-memory SASSE.fit and sasse.features.extract."""
import re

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
    # 1 GiB workers: test_worker_memory_is_checked reads the limit.  The workers are
    # threads of this test process, whose RSS the memory monitor would measure: it is
    # told not to pause, spill or terminate them.
    import dask

    with dask.config.set({"distributed.worker.memory.target": False, "distributed.worker.memory.spill": False,
                          "distributed.worker.memory.pause": False, "distributed.worker.memory.terminate": False}), \
            distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=False, dashboard_address=":0",
                                     memory_limit="1GiB") as cluster, distributed.Client(cluster) as c:
        yield c


@pytest.fixture(scope="module")
def data():
    sc = make_scene(1600, 400, d=64, n_regions=4, seed=3)
    return sc.X_train.astype(np.float32), sc.poses_train, sc.X_test.astype(np.float32)


@pytest.mark.slow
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
    # the router trained on the cluster route too: the in-memory one, bit for bit
    own = fit_store(st, SASSE(**KW), client=client)
    np.testing.assert_array_equal(own.router_, ref.router_)
    np.testing.assert_allclose(own.predict(Xte), ref.predict(Xte), rtol=0, atol=1e-6)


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


@pytest.mark.slow
def test_cli_train_on_a_scheduler_address_equals_the_in_process_train(tmp_path, capsys):
    """`sasse train --scheduler tcp://HOST:PORT`: a scheduler reached by its address (on
    loopback, with its workers in this process) trains the same model as `--scheduler none`."""
    from sasse import model_io
    from sasse.cli import main
    from sasse.datasets.render import render_dataset

    scene = tmp_path / "scene"
    render_dataset(scene, n_sequences=2, frames_per_sequence=30, seed=2, depth=False)
    common = ["--descriptor", "vlad-orb", "--clusters", "1", "--keep-stats", "-q"]
    assert main(["train", "--landmarks", "none", str(scene), "-o", str(tmp_path / "none.sasse"), "--scheduler", "none", *common]) == 0
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=False, protocol="tcp://",
                                  host="127.0.0.1", dashboard_address=":0", memory_limit=0) as cluster:
        address = cluster.scheduler_address
        assert address.startswith("tcp://127.0.0.1:")
        assert main(["train", "--landmarks", "none", str(scene), "-o", str(tmp_path / "tcp.sasse"), "--scheduler", address,
                     "--store", str(tmp_path / "tcp.store"), *common]) == 0
    capsys.readouterr()
    X = np.random.default_rng(0).standard_normal((20, model_io.load(tmp_path / "none.sasse").dim)).astype(np.float32)
    a = model_io.load(tmp_path / "none.sasse").predict_batch(X)
    b = model_io.load(tmp_path / "tcp.sasse").predict_batch(X)
    np.testing.assert_allclose(a, b, atol=1e-5)


# ------------------------------------------------------------------ scheduler probe
import contextlib
import socket
import threading
import time


@contextlib.contextmanager
def loopback(on_connect, lifetime=30.0):
    """A TCP server on 127.0.0.1 that calls ``on_connect(sock)`` for each connection
    (the sockets it returns are closed with it); it stops by itself after ``lifetime`` s."""
    srv = socket.socket()
    srv.bind(("127.0.0.1", 0))
    srv.listen(16)
    srv.settimeout(0.2)
    socks, stop = [], threading.Event()
    deadline = time.monotonic() + lifetime

    def serve():
        while not stop.is_set() and time.monotonic() < deadline:
            try:
                c, _ = srv.accept()
            except socket.timeout:
                continue
            socks.append(c)
            socks.extend(on_connect(c) or ())
        srv.close()

    t = threading.Thread(target=serve, daemon=True)
    t.start()
    try:
        yield f"tcp://127.0.0.1:{srv.getsockname()[1]}"
    finally:
        stop.set()
        t.join(5)
        for c in socks:
            with contextlib.suppress(OSError):
                c.shutdown(socket.SHUT_RDWR)
            c.close()


def loopback_server(behaviour):
    """'silent' accepts and never answers, 'junk' answers 64 bytes of 0xff (a frame count
    of 2^64 - 1 to Dask's reader), 'http' an HTTP error page (a dashboard's port)."""
    reply = {"silent": b"", "junk": b"\xff" * 64,
             "http": b"HTTP/1.1 400 Bad Request\r\nContent-Length: 0\r\n\r\n" + b" " * 64}[behaviour]

    def on_connect(c):
        with contextlib.suppress(OSError):
            c.sendall(reply)
    return loopback(on_connect)


def closed_port():
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()                                            # nothing listens there now
    return f"tcp://127.0.0.1:{port}"


@pytest.fixture(scope="module")
def tiny_scene(tmp_path_factory):
    from sasse.datasets.render import render_dataset

    out = tmp_path_factory.mktemp("probe") / "scene"
    render_dataset(out, n_sequences=2, frames_per_sequence=4, seed=2, depth=False)
    return out


@pytest.fixture
def no_extraction(monkeypatch):
    """Any feature extraction fails the test: the scheduler must be checked first."""
    import importlib

    def forbidden(*a, **k):
        raise AssertionError("extraction started before the scheduler was checked")

    monkeypatch.setattr(importlib.import_module("sasse.features.extract"), "extract", forbidden)
    monkeypatch.setattr(importlib.import_module("sasse.scale.extract"), "extract_to_store", forbidden)


@pytest.mark.parametrize("kind, pattern, seconds", [
    ("closed", r"cannot connect \(Connection refused\); is a scheduler running there", 2.0),
    pytest.param("silent", r"no answer within 10 s \(the connection is accepted but the Dask handshake gets no "
                           r"reply", 13.0, marks=pytest.mark.slow),
    ("junk", r"answers something that is not the Dask protocol \(\w+Error: ", 5.0),
    ("http", r"answers something that is not the Dask protocol \(\w+Error: ", 5.0),
])
def test_train_checks_the_scheduler_before_extraction(tiny_scene, tmp_path, capsys, no_extraction, kind, pattern,
                                                      seconds):
    """tcp://127.0.0.1:PORT with nothing listening, a server that accepts and never
    answers (hung > 90 s before), one that answers junk (was MemoryError: Unable to
    allocate 3.07 EiB, exit 1): one line, exit 2, within the handshake deadline."""
    from sasse.cli import main

    with (contextlib.nullcontext(closed_port()) if kind == "closed" else loopback_server(kind)) as address:
        t0 = time.monotonic()
        code = main(["train", "--landmarks", "none", str(tiny_scene), "-o", str(tmp_path / "m.sasse"), "--scheduler", address,
                     "--descriptor", "vlad-orb", "--clusters", "1", "-q"])
        took = time.monotonic() - t0
    out, err = capsys.readouterr()
    assert code == 2 and out == "" and err.count("\n") == 1, err
    assert err.startswith(f"sasse train: error: Dask scheduler {address}: ") and re.search(pattern, err), err
    assert took < seconds, took
    assert not (tmp_path / "m.sasse").exists()


@contextlib.contextmanager
def freezable_proxy(upstream):
    """A loopback TCP proxy to ``upstream`` (tcp://host:port): forwards both ways until
    ``frozen`` is set, then swallows everything (a scheduler that stopped answering)."""
    host, port = upstream[len("tcp://"):].rsplit(":", 1)
    frozen = threading.Event()

    def pump(a, b):
        with contextlib.suppress(OSError):
            while data := a.recv(65536):
                if not frozen.is_set():
                    b.sendall(data)

    def on_connect(c):
        u = socket.create_connection((host, int(port)))
        for a, b in ((c, u), (u, c)):
            threading.Thread(target=pump, args=(a, b), daemon=True).start()
        return [u]

    with loopback(on_connect, lifetime=60.0) as address:
        yield address, frozen


_RELEASE = threading.Event()


def _blocked(seconds):
    """A task (on the in-process workers) that runs until the test releases it."""
    return _RELEASE.wait(seconds)


@pytest.mark.slow
def test_a_scheduler_that_stops_answering_fails_a_wait_in_one_line(monkeypatch):
    """Waits ping the scheduler: a task longer than the silence budget on a live
    scheduler finishes; once the scheduler (behind a proxy) stops answering, the wait
    fails with SchedulerError after the budget (60 s in use, 2 s here)."""
    from sasse.scale import workflow
    from sasse.scale.workflow import SchedulerError, completed

    monkeypatch.setattr(workflow, "PING_INTERVAL", 0.3)
    _RELEASE.clear()
    with distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=False, protocol="tcp://",
                                  host="127.0.0.1", dashboard_address=":0", memory_limit=0) as cluster, \
            freezable_proxy(cluster.scheduler_address) as (address, frozen):
        assert workflow.probe_scheduler(address)["type"] == "Scheduler"
        client = distributed.Client(address, timeout="10s")
        try:
            fut = client.submit(time.sleep, 2.0, pure=False)
            assert list(completed(client, [fut], silence=1.0)) == [fut]          # live: 2 s > 1 s is fine
            fut = client.submit(_blocked, 30.0, pure=False)
            frozen.set()
            t0 = time.monotonic()
            with pytest.raises(SchedulerError, match=r"Dask scheduler tcp://127\.0\.0\.1:\d+: no reply for 2 s "
                                                     r"\(the scheduler stopped answering\)"):
                list(completed(client, [fut], silence=2.0))
            assert 2.0 <= time.monotonic() - t0 < 8.0
        finally:
            _RELEASE.set()
            with contextlib.suppress(Exception):
                client.close(timeout=2)


def test_probe_refuses_a_scheduler_without_workers():
    """Tasks sent to a scheduler without workers would wait forever: refused at the probe."""
    from sasse.scale.workflow import SchedulerError, probe_scheduler

    with distributed.LocalCluster(n_workers=0, processes=False, protocol="tcp://", host="127.0.0.1",
                                  dashboard_address=":0") as cluster:
        with pytest.raises(SchedulerError, match=r"^Dask scheduler tcp://127\.0\.0\.1:\d+: has no workers; start "
                                                 r"some \(dask worker ADDRESS\)"):
            probe_scheduler(cluster.scheduler_address)
