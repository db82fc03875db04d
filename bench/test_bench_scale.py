"""Overhead of the out-of-core fit and of Dask at n = 7,000.

The same fit three ways on the ``big_scene`` descriptors (n = 7,000, d = 1,024, four
rooms), ``sasse.RECOMMENDED`` (thermometer b = 32, r = 20, k = 4), seed 0:

- ``in_memory``: ``SASSE.fit(X, poses)``;
- ``store_none``: ``sasse.scale.fit_store`` on a descriptor store of 7 shards of 1,000
  rows, in this process (``--scheduler none``);
- ``store_dask``: the same on a ``LocalCluster`` of 2 single-threaded worker processes
  (started once, outside the timing).

All three train the same LinearSVC router on the same rows (the partition rule is one
for every route), so the difference is the statistics' path.

Run:  python -m pytest bench/test_bench_scale.py --benchmark-only
Out of core at 10^6 rows: bench/scale_out_of_core.py (bench/README.md).
"""
import numpy as np
import pytest

from sasse import RECOMMENDED
from sasse.estimator import SASSE
from sasse.scale.fit import fit_store
from sasse.scale.store import DescriptorStore


@pytest.fixture(scope="module")
def store(tmp_path_factory, big_scene):
    st = DescriptorStore.create(tmp_path_factory.mktemp("store"), big_scene.X_train.shape[1])
    for s in range(0, 7000, 1000):
        st.append(big_scene.X_train[s:s + 1000].astype(np.float32), big_scene.poses_train[s:s + 1000])
    return st


@pytest.fixture(scope="module")
def client():
    import distributed
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=":0") as c, \
            distributed.Client(c) as cl:
        yield cl


def est():
    return SASSE(random_state=0, **RECOMMENDED)


@pytest.mark.benchmark(group="scale-overhead")
def test_fit_in_memory_n7000(benchmark, big_scene):
    X = np.ascontiguousarray(big_scene.X_train, np.float32)
    benchmark.pedantic(lambda: est().fit(X, big_scene.poses_train), rounds=3, iterations=1)


@pytest.mark.benchmark(group="scale-overhead")
def test_fit_store_in_process_n7000(benchmark, store):
    benchmark.pedantic(lambda: fit_store(store, est(), router="svm"), rounds=3, iterations=1)


@pytest.mark.benchmark(group="scale-overhead")
def test_fit_store_dask_n7000(benchmark, store, client):
    benchmark.pedantic(lambda: fit_store(store, est(), client=client, router="svm"), rounds=3, iterations=1)

