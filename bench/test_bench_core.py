"""Inference and training speed at the paper's operating point (d=1024, r=50, b=16).

Run: python -m pytest bench --benchmark-only
"""
import numpy as np
import pytest

from sasse import _reference as reference
from sasse.estimator import SASSE


@pytest.mark.parametrize("k", [1, 10])
def test_cpp_single_query(benchmark, models, queries, k):
    core = models[k].core_model("float16")
    x = queries[0]
    benchmark.extra_info["kernel"] = core.kernel
    benchmark(core.predict, x)


@pytest.mark.parametrize("k", [1, 10])
def test_cpp_single_query_range_decoder(benchmark, models, queries, k):
    core = models[k].set_params(decoder="range").core_model("float16")
    models[k].set_params(decoder="sign")
    benchmark(core.predict, queries[0])


@pytest.mark.parametrize("k", [1, 10])
def test_cpp_single_query_with_confidence(benchmark, models, queries, k):
    core = models[k].core_model("float16")
    benchmark(core.predict_with_confidence, queries[0])


@pytest.mark.parametrize("k", [1, 10])
def test_numpy_reference_single_query(benchmark, models, queries, k):
    arrays = models[k].export_arrays("float16")
    x = queries[:1]
    benchmark(reference.predict, arrays, x)


@pytest.mark.parametrize("k", [1, 10])
def test_cpp_batch(benchmark, models, queries, k):
    core = models[k].core_model("float16")
    benchmark.extra_info["rows"] = len(queries)
    benchmark(core.predict_batch, queries)


def test_numpy_float32_matmul_same_shapes(benchmark, models, queries):
    """The yardstick of the batch target: X W + c, then (.) Z + mu, float32, no decode."""
    p = models[1].export_arrays("float32")["parts"][0]
    W, c, Z, mu = p["W"], p["c"], p["Z"], p["mu"]
    benchmark.extra_info["rows"] = len(queries)
    benchmark(lambda X: (X @ W + c) @ Z + mu, queries)


def test_numpy_reference_batch(benchmark, models, queries):
    arrays = models[10].export_arrays("float16")
    benchmark(reference.predict, arrays, queries)


def test_training_n7000_d1024_k10(benchmark, big_scene):
    est = SASSE(r=50, n_clusters=10, precision=16, random_state=0)
    benchmark.pedantic(est.fit, args=(big_scene.X_train, big_scene.poses_train), rounds=3, iterations=1)
