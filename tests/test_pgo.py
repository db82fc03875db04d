"""Translation-only PGO (Eq. pgo_translation) against independent references: dense
numpy lstsq on a stacked, whitened residual system built here, closed forms, and
(optionally) gtsam full PGO with rotations held fixed."""
import numpy as np
import pytest
from threadpoolctl import threadpool_limits

from sasse import pgo
from sasse.pose import quat_to_rotmat, rotmat_to_quat


@pytest.fixture(autouse=True)
def _one_blas_thread():
    """The small lstsq references are 10-100x slower with BLAS threads on a busy machine."""
    with threadpool_limits(1):
        yield


def random_rotations(rng, n):
    q = rng.normal(size=(n, 4))
    return quat_to_rotmat(q / np.linalg.norm(q, axis=1, keepdims=True))


def random_info(rng, n):
    """(n, 3, 3) symmetric positive definite information matrices."""
    A = rng.normal(size=(n, 3, 3))
    return np.einsum("nij,nkj->nik", A, A) + 0.1 * np.eye(3)


def random_graph(rng, T, E, matrix_weights, zero_priors=0):
    R = random_rotations(rng, T)
    t_hat = rng.normal(scale=3.0, size=(T, 3))
    # A spanning chain in random order plus random extra pairs keeps every frame linked.
    order = rng.permutation(T)
    edges = [(order[k], order[k + 1]) for k in range(T - 1)]
    while len(edges) < E:
        i, j = rng.choice(T, size=2, replace=False)
        edges.append((i, j))
    edges = np.array(edges, dtype=np.int64).reshape(-1, 2)
    t_rel = rng.normal(size=(len(edges), 3))
    if matrix_weights:
        pw, ew = random_info(rng, T), random_info(rng, len(edges))
    else:
        pw, ew = rng.uniform(0.1, 10.0, T), rng.uniform(0.1, 10.0, len(edges))
    if zero_priors:
        pw[rng.choice(T, size=zero_priors, replace=False)] = 0.0
    return R, t_hat, edges, t_rel, pw, ew


def sqrt_info(W):
    W = np.asarray(W, float)
    if W.ndim == 0:
        return np.sqrt(W) * np.eye(3)
    lam, V = np.linalg.eigh(W)
    return np.sqrt(np.maximum(lam, 0.0))[:, None] * V.T


def lstsq_reference(R, t_hat, edges, t_rel, pw, ew, estimate_scale=False, groups=None):
    """Dense whitened residual stack J x = b, x = [t_1..t_T (, s_0..s_G-1)], by lstsq."""
    T, E = len(t_hat), len(edges)
    groups = np.zeros(E, int) if groups is None else np.asarray(groups)
    G = (groups.max() + 1 if E else 1) if estimate_scale else 0
    n = 3 * T + G
    J = np.zeros((3 * (T + E), n))
    b = np.zeros(3 * (T + E))
    for i in range(T):
        L = sqrt_info(pw[i])
        J[3 * i:3 * i + 3, 3 * i:3 * i + 3] = L
        b[3 * i:3 * i + 3] = L @ t_hat[i]
    for e, (i, j) in enumerate(edges):
        L = sqrt_info(ew[e])
        r = 3 * (T + e)
        m = R[i] @ t_rel[e]
        J[r:r + 3, 3 * j:3 * j + 3] += L
        J[r:r + 3, 3 * i:3 * i + 3] -= L
        if estimate_scale:
            J[r:r + 3, 3 * T + groups[e]] = -L @ m
        else:
            b[r:r + 3] = L @ m
    x = np.linalg.lstsq(J, b, rcond=None)[0]
    if estimate_scale:
        return x[:3 * T].reshape(T, 3), (x[3 * T] if G == 1 else x[3 * T:])
    return x.reshape(T, 3)


# ---- equals the dense stacked least squares ------------------------------------------

@pytest.mark.parametrize("solver", ["auto", "dense", "sparse"])
@pytest.mark.parametrize("matrix_weights", [False, True])
@pytest.mark.parametrize("T,E", [(1, 0), (2, 3), (5, 9), (10, 20), (40, 90)])
def test_matches_lstsq_random_graphs(rng, solver, matrix_weights, T, E):
    R, t_hat, edges, t_rel, pw, ew = random_graph(rng, T, E, matrix_weights,
                                                  zero_priors=T // 3)
    t = pgo.refine_translations(R, t_hat, edges, t_rel, pw, ew, solver=solver)
    np.testing.assert_allclose(t, lstsq_reference(R, t_hat, edges, t_rel, pw, ew),
                               rtol=0, atol=1e-9)


@pytest.mark.parametrize("matrix_weights", [False, True])
def test_chain_solver_matches_lstsq(rng, matrix_weights):
    T = 150
    R, t_hat, _, _, pw, _ = random_graph(rng, T, 0, matrix_weights, zero_priors=30)
    edges = pgo.chain_edges(T)[rng.permutation(T - 1)]
    edges[::3] = edges[::3, ::-1]  # either direction
    t_rel = rng.normal(size=(T - 1, 3))
    ew = random_info(rng, T - 1) if matrix_weights else rng.uniform(0.1, 10.0, T - 1)
    ref = lstsq_reference(R, t_hat, edges, t_rel, pw, ew)
    for solver in ("chain", "auto", "sparse"):
        t = pgo.refine_translations(R, t_hat, edges, t_rel, pw, ew, solver=solver)
        np.testing.assert_allclose(t, ref, rtol=0, atol=1e-9, err_msg=solver)


def test_unit_weights_default_and_scalar_broadcast(rng):
    R, t_hat, edges, t_rel, _, _ = random_graph(rng, 8, 12, False)
    ones = lstsq_reference(R, t_hat, edges, t_rel, np.ones(8), np.ones(12))
    np.testing.assert_allclose(pgo.refine_translations(R, t_hat, edges, t_rel), ones, atol=1e-9)
    np.testing.assert_allclose(pgo.refine_translations(R.reshape(8, 9), t_hat, edges, t_rel,
                                                       2.0, 2.0), ones, atol=1e-9)
    # Duplicate edges add up: doubling every edge equals edge weight 2.
    t2 = pgo.refine_translations(R, t_hat, np.vstack([edges, edges]), np.vstack([t_rel, t_rel]))
    np.testing.assert_allclose(
        t2, lstsq_reference(R, t_hat, edges, t_rel, np.ones(8), 2 * np.ones(12)), atol=1e-9)


def test_two_frame_closed_form(rng):
    """Unit weights, one edge, m = R_0 t_01: with d = t^_1 - t^_0 - m the minimizer is
    t_0 = t^_0 + d/3, t_1 = t^_1 - d/3 (set the gradient to zero)."""
    R = random_rotations(rng, 2)
    t_hat = rng.normal(size=(2, 3))
    t_rel = rng.normal(size=(1, 3))
    d = t_hat[1] - t_hat[0] - R[0] @ t_rel[0]
    t = pgo.refine_translations(R, t_hat, [[0, 1]], t_rel)
    np.testing.assert_allclose(t, [t_hat[0] + d / 3, t_hat[1] - d / 3], atol=1e-12)


# ---- scale -----------------------------------------------------------------------------

@pytest.mark.parametrize("solver", ["dense", "sparse"])
def test_scale_matches_lstsq(rng, solver):
    R, t_hat, edges, t_rel, pw, ew = random_graph(rng, 12, 25, True, zero_priors=3)
    t, s = pgo.refine_translations(R, t_hat, edges, t_rel, pw, ew, estimate_scale=True,
                                   solver=solver)
    t_ref, s_ref = lstsq_reference(R, t_hat, edges, t_rel, pw, ew, estimate_scale=True)
    np.testing.assert_allclose(t, t_ref, atol=1e-9)
    assert s == pytest.approx(s_ref, abs=1e-9)


def test_scale_groups_match_lstsq(rng):
    R, t_hat, edges, t_rel, pw, ew = random_graph(rng, 30, 60, True, zero_priors=5)
    groups = np.arange(60) % 4
    t, s = pgo.refine_translations(R, t_hat, edges, t_rel, pw, ew, estimate_scale=True,
                                   scale_groups=groups)
    t_ref, s_ref = lstsq_reference(R, t_hat, edges, t_rel, pw, ew, True, groups)
    assert s.shape == (4,)
    np.testing.assert_allclose(t, t_ref, atol=1e-9)
    np.testing.assert_allclose(s, s_ref, atol=1e-9)
    # One group equals the single-scale Schur-complement path.
    t1, s1 = pgo.refine_translations(R, t_hat, edges, t_rel, pw, ew, estimate_scale=True,
                                     scale_groups=np.zeros(60, int))
    t2, s2 = pgo.refine_translations(R, t_hat, edges, t_rel, pw, ew, estimate_scale=True)
    np.testing.assert_allclose(t1, t2, atol=1e-9)
    assert s1[0] == pytest.approx(s2, abs=1e-9)


def test_scale_groups_recover_drifting_scale(rng):
    """A monocular sequence whose VO unit changes per 100-frame segment."""
    T = 400
    R, t_true, t_rel = trajectory(rng, T)
    s_true = np.array([0.5, 1.0, 2.0, 4.0])
    groups = np.arange(T - 1) // 100
    vo = t_rel / s_true[groups][:, None]
    t, s = pgo.refine_sequence(R, t_true, vo, estimate_scale=True, scale_groups=groups)
    np.testing.assert_allclose(s, s_true, atol=1e-9)
    np.testing.assert_allclose(t, t_true, atol=1e-9)
    t_hat = t_true + rng.normal(scale=0.05, size=t_true.shape)
    _, s = pgo.refine_sequence(R, t_hat, vo, estimate_scale=True, scale_groups=groups)
    np.testing.assert_allclose(s, s_true, rtol=0.05)


def trajectory(rng, T, step=0.3):
    R = random_rotations(rng, T)
    t_true = np.cumsum(rng.normal(scale=step, size=(T, 3)), axis=0)
    t_rel = np.einsum("nji,nj->ni", R[:-1], t_true[1:] - t_true[:-1])  # R_i^T (t_j - t_i)
    return R, t_true, t_rel


def test_scale_recovers_known_scale(rng):
    T, s_true = 10, 0.37
    R, t_true, t_rel = trajectory(rng, T)
    vo = t_rel / s_true  # monocular VO: right direction, wrong unit
    # Exact absolutes: exact recovery.
    t, s = pgo.refine_translations(R, t_true, pgo.chain_edges(T), vo, estimate_scale=True)
    assert s == pytest.approx(s_true, abs=1e-9)
    np.testing.assert_allclose(t, t_true, atol=1e-9)
    # Noisy absolutes (5 cm) over a long sequence: close.
    R, t_true, t_rel = trajectory(rng, 2000)
    t_hat = t_true + rng.normal(scale=0.05, size=t_true.shape)
    _, s = pgo.refine_sequence(R, t_hat, t_rel / s_true, estimate_scale=True)
    assert s == pytest.approx(s_true, rel=0.02)
    # Without estimating it, the wrong unit biases the result.
    t_fixed = pgo.refine_sequence(R, t_hat, t_rel / s_true)
    t_est, _ = pgo.refine_sequence(R, t_hat, t_rel / s_true, estimate_scale=True)
    err = lambda t: np.linalg.norm(t - t_true, axis=1).mean()
    assert err(t_est) < 0.5 * err(t_fixed)


def test_smoother_estimates_scale_per_window(rng):
    R, t_true, t_rel = trajectory(rng, 30)
    sm = pgo.PoseSmoother(6, estimate_scale=True)
    assert sm.estimate_scale
    sm.push(R[0], t_true[0])
    assert sm.scale == 1.0  # a single frame does not determine it
    for k in range(1, 30):
        np.testing.assert_allclose(sm.push(R[k], t_true[k], t_rel[k - 1] / 2.5), t_true[k],
                                   atol=1e-9)
        assert sm.scale == pytest.approx(2.5, abs=1e-9)


# ---- window size, zero weights ----------------------------------------------------------

def test_error_falls_as_window_grows(rng):
    """Exact VO (edge weight 100), noisy absolutes (sigma = 0.2 m): the causal error falls
    as the window grows, and with near-rigid VO (weight 1e8) the estimate is the window mean of the noisy
    absolutes carried along the exact relatives (closed form, variance sigma^2 / n)."""
    T, sigma = 3000, 0.2
    R, t_true, t_rel = trajectory(rng, T)
    noise = rng.normal(scale=sigma, size=(T, 3))
    t_hat = t_true + noise
    errs = []
    for w in (1, 2, 5, 10, 20):
        est = pgo.refine_online(R, t_hat, t_rel, window=w, edge_weights=np.full(T - 1, 100.0))
        errs.append(np.sqrt(np.mean(np.sum((est - t_true) ** 2, axis=1))))
    assert all(a > b for a, b in zip(errs, errs[1:])), errs
    assert errs[0] == pytest.approx(sigma * np.sqrt(3), rel=0.05)  # window 1 = SASSE
    batch = pgo.refine_sequence(R, t_hat, t_rel, edge_weights=100.0)
    assert np.sqrt(np.mean(np.sum((batch - t_true) ** 2, axis=1))) < errs[-1]
    w = 7
    est = pgo.refine_online(R[:50], t_hat[:50], t_rel[:49], window=w,
                            edge_weights=np.full(49, 1e8))
    for k in range(w - 1, 50):
        np.testing.assert_allclose(est[k], t_true[k] + noise[k - w + 1:k + 1].mean(axis=0),
                                   atol=1e-6)


def test_zero_weight_vo_returns_input(rng):
    R, t_hat, edges, t_rel, pw, _ = random_graph(rng, 20, 40, True)
    t = pgo.refine_translations(R, t_hat, edges, t_rel, pw, np.zeros(len(edges)))
    np.testing.assert_allclose(t, t_hat, rtol=0, atol=1e-12)
    T = 20
    out = pgo.refine_online(R, t_hat, t_rel[:T - 1], window=5, edge_weights=np.zeros(T - 1))
    np.testing.assert_allclose(out, t_hat, rtol=0, atol=1e-12)


# ---- online smoother --------------------------------------------------------------------

@pytest.mark.parametrize("estimate_scale", [False, True])
def test_smoother_equals_window_solve(rng, estimate_scale):
    """Every push equals refine_translations on the last `window` frames with their links
    (a missing VO link included), for scalar and 3x3 weights."""
    T, w = 25, 6
    R, t_true, t_rel = trajectory(rng, T)
    t_hat = t_true + rng.normal(scale=0.1, size=(T, 3))
    vo = t_rel * 1.3 + rng.normal(scale=0.02, size=t_rel.shape)
    pw = random_info(rng, T)
    ew = rng.uniform(0.5, 5.0, T - 1)
    linked = np.ones(T - 1, bool)
    linked[[4, 15]] = False
    sm = pgo.PoseSmoother(w, estimate_scale=estimate_scale)
    for k in range(T):
        has = k > 0 and linked[k - 1]
        got = sm.push(R[k], t_hat[k], vo[k - 1] if has else None, pw[k],
                      ew[k - 1] if k > 0 else 1.0)
        lo = max(0, k - w + 1)
        ks = [e for e in range(lo, k) if linked[e]]
        edges = np.array([[e - lo, e + 1 - lo] for e in ks], dtype=np.int64).reshape(-1, 2)
        args = (R[lo:k + 1], t_hat[lo:k + 1], edges, vo[ks].reshape(-1, 3), pw[lo:k + 1],
                ew[ks])
        if estimate_scale and len(ks) > 0:
            ref, s = pgo.refine_translations(*args, estimate_scale=True, solver="dense")
            assert sm.scale == pytest.approx(s, abs=1e-9)
        else:
            ref = pgo.refine_translations(*args, solver="dense")
        assert sm.size == k + 1 - lo
        np.testing.assert_allclose(sm.window_estimate, ref, atol=1e-9)
        np.testing.assert_allclose(got, ref[-1], atol=1e-9)


def test_smoother_push_pose_and_reset(rng):
    R, t_true, t_rel = trajectory(rng, 8)
    poses = np.concatenate([rotmat_to_quat(R), t_true + 0.1], axis=1)
    a, b = pgo.PoseSmoother(4), pgo.PoseSmoother(4)
    for k in range(8):
        rel = t_rel[k - 1] if k else None
        p = a.push_pose(poses[k], rel)
        np.testing.assert_allclose(p[:4], poses[k, :4], atol=1e-12)
        np.testing.assert_allclose(p[4:], b.push(R[k], poses[k, 4:], rel), atol=1e-12)
    assert a.window == 4 and a.size == 4
    a.reset()
    assert a.size == 0 and a.window_estimate.shape == (0, 3)
    np.testing.assert_allclose(a.push_pose(poses[0]), poses[0], atol=1e-12)


def test_refine_poses_keeps_rotations(rng):
    R, t_true, t_rel = trajectory(rng, 6)
    poses = np.concatenate([rotmat_to_quat(R), t_true + rng.normal(scale=0.1, size=(6, 3))], 1)
    out = pgo.refine_poses(poses, pgo.chain_edges(6), t_rel)
    np.testing.assert_allclose(out[:, :4], poses[:, :4], atol=1e-12)
    np.testing.assert_allclose(out[:, 4:], pgo.refine_sequence(R, poses[:, 4:], t_rel),
                               atol=1e-9)
    out2, s = pgo.refine_poses(poses, pgo.chain_edges(6), t_rel, estimate_scale=True)
    assert out2.shape == (6, 7) and np.isfinite(s)


# ---- bad input ------------------------------------------------------------------------

def _good(rng, T=5):
    R, t_true, t_rel = trajectory(rng, T)
    return dict(R=R, t_hat=t_true.copy(), edges=pgo.chain_edges(T), t_rel=t_rel,
                prior_weights=np.ones(T), edge_weights=np.ones(T - 1))


def _set(d, key, idx, value):
    d[key] = np.array(d[key], dtype=float if key != "edges" else np.int64)
    d[key][idx] = value
    return d


BAD = {
    "disconnected": (lambda d: _set(_set(d, "prior_weights", 4, 0.0), "edge_weights", 3, 0.0),
                     r"frame 4 of 5 is unconstrained"),
    "no priors": (lambda d: {**d, "prior_weights": np.zeros(5)}, r"frame 0 of 5 is unconstrained"),
    "nan t_hat": (lambda d: _set(d, "t_hat", (2, 1), np.nan), r"t_hat must be finite"),
    "inf t_rel": (lambda d: _set(d, "t_rel", (0, 0), np.inf), r"t_rel must be finite"),
    "nan R": (lambda d: _set(d, "R", (1, 0, 0), np.nan), r"R\[1\] must be finite"),
    "scaled R": (lambda d: {**d, "R": d["R"] * 1.01}, r"R\[0\] is not a rotation"),
    "reflection": (lambda d: {**d, "R": -d["R"]}, r"R\[0\] is not a rotation.*det = -1"),
    "negative prior": (lambda d: _set(d, "prior_weights", 3, -1.0),
                       r"prior_weights\[3\] must be a finite weight >= 0, got -1"),
    "negative edge": (lambda d: _set(d, "edge_weights", 0, -0.5), r"edge_weights\[0\] must be"),
    "nan weight": (lambda d: _set(d, "edge_weights", 1, np.nan), r"edge_weights\[1\] must be"),
    "not PSD": (lambda d: {**d, "prior_weights": np.tile(np.diag([1.0, -1.0, 1.0]), (5, 1, 1))},
                r"prior_weights\[0\] must be positive semidefinite"),
    "not symmetric": (lambda d: {**d, "edge_weights": np.tile(np.triu(np.ones((3, 3))), (4, 1, 1))},
                      r"edge_weights\[0\] must be a symmetric"),
    "rank-deficient": (lambda d: {**d, "prior_weights": np.tile(np.diag([1.0, 1.0, 0.0]), (5, 1, 1))},
                       r"normal equations are singular"),
    "t_hat count": (lambda d: {**d, "t_hat": d["t_hat"][:4]},
                    r"t_hat must have shape \(T, 3\) with T = 5 \(rows of R\), got \(4, 3\)"),
    "t_hat columns": (lambda d: {**d, "t_hat": d["t_hat"][:, :2]},
                      r"t_hat must have shape \(T, 3\), got \(5, 2\)"),
    "t_rel count": (lambda d: {**d, "t_rel": d["t_rel"][:3]},
                    r"t_rel must have shape \(E, 3\) with E = 4"),
    "prior count": (lambda d: {**d, "prior_weights": np.ones(4)},
                    r"prior_weights must have shape \(T,\) or \(T, 3, 3\) with T = 5"),
    "edge weight shape": (lambda d: {**d, "edge_weights": np.ones((4, 2))},
                          r"edge_weights must be None, a scalar, or have shape"),
    "R shape": (lambda d: {**d, "R": d["R"][:, :2]}, r"R must have shape \(T, 3, 3\) or \(T, 9\), got \(5, 2, 3\)"),
    "edge range": (lambda d: _set(d, "edges", (2, 1), 5), r"edges\[2\] = \(2, 5\) must index frames in \[0, 5\)"),
    "negative index": (lambda d: _set(d, "edges", (0, 0), -1), r"edges\[0\] = \(-1, 1\)"),
    "self loop": (lambda d: _set(d, "edges", (1, 1), 1), r"edges\[1\] joins frame 1 to itself"),
    "float edges": (lambda d: {**d, "edges": d["edges"].astype(float)}, r"edges must be an integer array"),
    "string t_hat": (lambda d: {**d, "t_hat": np.array([["a"] * 3] * 5)}, r"t_hat must be numeric"),
    "empty": (lambda d: {**d, "R": np.zeros((0, 3, 3)), "t_hat": np.zeros((0, 3))},
              r"R must hold at least one frame"),
    "overflow": (lambda d: {**d, "t_hat": np.full((5, 3), 1e308), "prior_weights": np.full(5, 1e10)},
                 r"not finite"),
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_bad_input_raises_value_error(rng, case):
    make, pattern = BAD[case]
    d = make(_good(rng))
    with pytest.raises(ValueError, match=pattern):
        pgo.refine_translations(d["R"], d["t_hat"], d["edges"], d["t_rel"], d["prior_weights"],
                                d["edge_weights"])


def test_bad_options_and_unobservable_scale(rng):
    d = _good(rng)
    args = (d["R"], d["t_hat"], d["edges"], d["t_rel"])
    with pytest.raises(ValueError, match=r"solver must be 'auto', 'chain', 'dense' or 'sparse', got 'qr'"):
        pgo.refine_translations(*args, solver="qr")
    with pytest.raises(ValueError, match=r"solver 'chain' needs every edge to join consecutive"):
        pgo.refine_translations(d["R"], d["t_hat"], [[0, 2]], [[1.0, 0, 0]], solver="chain")
    with pytest.raises(ValueError, match=r"estimate_scale needs at least one edge"):
        pgo.refine_translations(d["R"], d["t_hat"], np.zeros((0, 2), int), np.zeros((0, 3)),
                                estimate_scale=True)
    with pytest.raises(ValueError, match=r"estimate_scale needs at least one edge"):
        pgo.refine_translations(*args[:3], np.zeros((4, 3)), estimate_scale=True)
    # Frame 4 has no prior: moving it absorbs any scale of its one edge.
    pw = np.ones(5)
    pw[4] = 0.0
    with pytest.raises(ValueError, match=r"the scale is not observable"):
        pgo.refine_translations(d["R"], d["t_hat"], [[3, 4]], d["t_rel"][3:], pw,
                                estimate_scale=True)
    with pytest.raises(TypeError):
        pgo.refine_translations(*args, scale=True)  # unknown keyword
    groups_bad = [
        (dict(scale_groups=[0, 0, 1, 1]), r"scale_groups needs estimate_scale=True"),
        (dict(estimate_scale=True, scale_groups=[0, 0, 1]), r"scale_groups must have E = 4 entries"),
        (dict(estimate_scale=True, scale_groups=[0, 0, -1, 1]), r"scale_groups\[2\] must be in"),
        (dict(estimate_scale=True, scale_groups=[0.0, 0, 1, 1]), r"scale_groups must be an integer"),
        (dict(estimate_scale=True, scale_groups=[0, 0, 2, 2]), r"scale group 1 has no edge"),
        (dict(estimate_scale=True, scale_groups=[0, 0, 1, 2**29]),
         r"scale_groups\[3\] must be in \[0, E\) = \[0, 4\), got 536870912"),
        (dict(estimate_scale=True, scale_groups=[0, 0, 1, 1], solver="chain"),
         r"solver must be 'auto' or 'sparse'"),
    ]
    for kw, pattern in groups_bad:
        with pytest.raises(ValueError, match=pattern):
            pgo.refine_translations(*args, **kw)
    pw = np.ones(5)
    pw[4] = 0.0
    with pytest.raises(ValueError, match=r"a scale of scale_groups is not observable"):
        pgo.refine_translations(*args, pw, estimate_scale=True, scale_groups=[0, 0, 0, 1])


def test_smoother_bad_input_leaves_state(rng):
    R, t_true, t_rel = trajectory(rng, 4)
    with pytest.raises(ValueError, match=r"window must be >= 1 frame, got 0"):
        pgo.PoseSmoother(0)
    sm = pgo.PoseSmoother(3)
    with pytest.raises(ValueError, match=r"t_rel was given but there is no previous frame"):
        sm.push(R[0], t_true[0], t_rel[0])
    sm.push(R[0], t_true[0])
    sm.push(R[1], t_true[1], t_rel[0])
    before = sm.window_estimate.copy()
    bad = [
        (dict(R=R[2] * 1.1), r"R is not a rotation"),
        (dict(R=np.full((3, 3), np.nan)), r"R must be finite"),
        (dict(R=np.eye(2)), r"R must have shape \(3, 3\), got \(2, 2\)"),
        (dict(t_hat=[np.nan, 0, 0]), r"t_hat must be finite"),
        (dict(t_hat=[0.0, 0.0]), r"t_hat must have shape \(3,\), got \(2,\)"),
        (dict(t_rel=[0.0, np.inf, 0.0]), r"t_rel must be finite"),
        (dict(prior_weight=-1.0), r"prior_weight must be a finite weight >= 0"),
        (dict(edge_weight=-np.eye(3)), r"edge_info must be positive semidefinite"),
        (dict(prior_weight=np.ones(2)), r"prior_weight must be a scalar or have shape \(3, 3\)"),
        (dict(t_rel=None, prior_weight=0.0), r"frame 2 of 3 is unconstrained"),
    ]
    for over, pattern in bad:
        kw = dict(R=R[2], t_hat=t_true[2], t_rel=t_rel[1], prior_weight=1.0, edge_weight=1.0)
        kw.update(over)
        with pytest.raises(ValueError, match=pattern):
            sm.push(**kw)
        assert sm.size == 2
        np.testing.assert_array_equal(sm.window_estimate, before)
    with pytest.raises(ValueError, match=r"pose quaternion must have unit norm"):
        sm.push_pose(np.r_[2.0, 0, 0, 0, 0, 0, 0], t_rel[1])
    with pytest.raises(ValueError, match=r"pose must have shape \(7,\)"):
        sm.push_pose(np.zeros(6), t_rel[1])
    # Frame without prior but linked: fine, it follows the VO.
    np.testing.assert_allclose(sm.push(R[2], t_true[2] + 5.0, t_rel[1], prior_weight=0.0),
                               t_true[2], atol=1e-9)


def test_python_helpers_validate():
    with pytest.raises(ValueError, match=r"n_frames must be >= 1"):
        pgo.chain_edges(0)
    with pytest.raises(ValueError, match=r"t_rel must have shape \(T - 1, 3\) = \(2, 3\)"):
        pgo.refine_online(np.tile(np.eye(3), (3, 1, 1)), np.zeros((3, 3)), np.zeros((3, 3)))
    assert pgo.chain_edges(1).shape == (0, 2)


# ---- optional: gtsam full PGO with rotations held fixed --------------------------------

def test_matches_gtsam_with_rotations_fixed(rng):
    gtsam = pytest.importorskip("gtsam")
    T = 12
    R, t_hat, edges, t_rel, _, _ = random_graph(rng, T, 20, False)
    pw, ew = rng.uniform(0.5, 4.0, T), rng.uniform(0.5, 4.0, len(edges))
    graph = gtsam.NonlinearFactorGraph()
    init = gtsam.Values()
    tight = 1e-7  # rotation sigma: rotations effectively fixed at SASSE's
    for i in range(T):
        noise = gtsam.noiseModel.Diagonal.Sigmas(np.r_[[tight] * 3, [1 / np.sqrt(pw[i])] * 3])
        pose = gtsam.Pose3(gtsam.Rot3(R[i]), t_hat[i])
        graph.add(gtsam.PriorFactorPose3(i, pose, noise))
        init.insert(i, pose)
    for e, (i, j) in enumerate(edges):
        # Isotropic translation noise: gtsam's body-frame residual has the same norm.
        noise = gtsam.noiseModel.Diagonal.Sigmas(np.r_[[tight] * 3, [1 / np.sqrt(ew[e])] * 3])
        rel = gtsam.Pose3(gtsam.Rot3(R[i].T @ R[j]), t_rel[e])
        graph.add(gtsam.BetweenFactorPose3(int(i), int(j), rel, noise))
    params = gtsam.LevenbergMarquardtParams()
    params.setRelativeErrorTol(1e-14)
    params.setAbsoluteErrorTol(1e-14)
    result = gtsam.LevenbergMarquardtOptimizer(graph, init, params).optimize()
    t_gtsam = np.array([result.atPose3(i).translation() for i in range(T)])
    t = pgo.refine_translations(R, t_hat, edges, t_rel, pw, ew)
    np.testing.assert_allclose(t, t_gtsam, atol=1e-6)
