"""Translation-only PGO speed (Eq. pgo_translation).

Run: python -m pytest bench/test_bench_pgo.py --benchmark-only
Targets: T = 10 window solve from Python <= 10 us; 5,000-frame batch <= 20 ms; the online
per-frame cost (PoseSmoother.push, window 10) is reported.
"""
import numpy as np
import pytest

from sasse import pgo
from sasse.pose import quat_to_rotmat


def _sequence(T, seed=0):
    rng = np.random.default_rng(seed)
    q = rng.normal(size=(T, 4))
    R = quat_to_rotmat(q / np.linalg.norm(q, axis=1, keepdims=True))
    t_true = np.cumsum(rng.normal(scale=0.3, size=(T, 3)), axis=0)
    t_rel = np.einsum("nji,nj->ni", R[:-1], t_true[1:] - t_true[:-1])
    t_hat = t_true + rng.normal(scale=0.2, size=(T, 3))
    return R, t_hat, t_rel


@pytest.mark.parametrize("solver", ["auto", "dense", "sparse"])
def test_window_T10_chain(benchmark, solver):
    R, t_hat, t_rel = _sequence(10)
    edges = pgo.chain_edges(10)
    benchmark.extra_info["solver"] = solver
    benchmark(pgo.refine_translations, R, t_hat, edges, t_rel, solver=solver)


def test_window_T10_chain_scalar_weights_and_scale(benchmark):
    R, t_hat, t_rel = _sequence(10)
    edges = pgo.chain_edges(10)
    pw, ew = np.full(10, 2.0), np.full(9, 5.0)
    benchmark(pgo.refine_translations, R, t_hat, edges, t_rel, pw, ew, estimate_scale=True)


def test_window_T10_all_pairs_within_3(benchmark):
    """General edges (each frame linked to the next 3): the dense solver (auto)."""
    R, t_hat, _ = _sequence(10)
    edges = np.array([(i, j) for i in range(10) for j in range(i + 1, min(10, i + 4))])
    t_rel = np.random.default_rng(1).normal(size=(len(edges), 3))
    benchmark.extra_info["edges"] = len(edges)
    benchmark(pgo.refine_translations, R, t_hat, edges, t_rel)


@pytest.mark.parametrize("solver", ["chain", "sparse"])
def test_batch_5000_frames(benchmark, solver):
    R, t_hat, t_rel = _sequence(5000)
    edges = pgo.chain_edges(5000)
    benchmark.extra_info["solver"] = solver
    benchmark(pgo.refine_translations, R, t_hat, edges, t_rel, solver=solver)


def test_batch_5000_frames_3x3_weights_and_skip_edges(benchmark):
    """Chain + every-other-frame edges (sparse solver), 3x3 information on every term."""
    T = 5000
    R, t_hat, t_rel = _sequence(T)
    skip = np.stack([np.arange(T - 2), np.arange(2, T)], axis=1)
    edges = np.vstack([pgo.chain_edges(T), skip])
    rng = np.random.default_rng(2)
    t_rel = np.vstack([t_rel, rng.normal(size=(T - 2, 3))])
    pw = np.tile(np.diag([1.0, 2.0, 3.0]), (T, 1, 1))
    ew = np.tile(np.eye(3) * 4.0, (len(edges), 1, 1))
    benchmark(pgo.refine_translations, R, t_hat, edges, t_rel, pw, ew)


def test_online_push_window10(benchmark):
    """Per-frame cost of the causal smoother: one push (window 10, full) from Python."""
    R, t_hat, t_rel = _sequence(2000)
    sm = pgo.PoseSmoother(10)
    sm.push(R[0], t_hat[0])
    state = {"k": 1}

    def push():
        k = state["k"] % 1999 + 1
        state["k"] += 1
        return sm.push(R[k], t_hat[k], t_rel[k - 1])

    for _ in range(20):
        push()
    benchmark(push)


def test_online_sequence_5000_window10(benchmark):
    """refine_online over 5,000 frames (Python loop over push): total / 5,000 per frame."""
    R, t_hat, t_rel = _sequence(5000)
    benchmark.extra_info["frames"] = 5000
    benchmark.pedantic(pgo.refine_online, args=(R, t_hat, t_rel, 10), rounds=5, iterations=1)


def test_batch_5000_frames_scale_groups_50(benchmark):
    """Monocular batch: one scale per 100-frame segment (bordered sparse solve)."""
    R, t_hat, t_rel = _sequence(5000)
    groups = np.arange(4999) // 100
    benchmark(pgo.refine_sequence, R, t_hat, t_rel, estimate_scale=True, scale_groups=groups)
